"""Simulating a built formation: stiff solver, faults reported, partial results kept.

:func:`simulate` integrates the system from :func:`graphs.builder.build_formation`
with a scipy ``OdeSolver`` stepped by hand, which is what
``control.input_output_response`` does inside ``solve_ivp``, plus three things
it cannot do:

- it counts right-hand-side evaluations (``nfev``) and wall time;
- after every accepted step it reads the settled ``<robot>_fault`` outputs
  of the controllers and stops at the first fault, naming the robot, the
  time and the cause (collision with an inner radius, the potential-field
  fold, a singular Q, a non-finite value) instead of integrating garbage;
- when the solver fails or a fault is found it keeps everything computed up
  to the last good step and returns it, marked incomplete.

The trajectory is the same as ``control.input_output_response`` with the same
method and tolerances (``tests/test_simulate.py`` checks that).
"""

import math
import sys as _sys
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.integrate
from control import TimeResponseData

from blocks.controller import FAULTS

from .builder import initial_state

__all__ = ["Fault", "SimulationResult", "SimulationFault", "simulate", "output_times"]


@dataclass(frozen=True)
class Fault:
    """Why a run stopped early: ``t`` (s), ``robot`` (or None), ``cause``, ``message``."""

    t: float
    robot: object
    cause: str
    message: str

    def __str__(self):
        return self.message


@dataclass
class SimulationResult:
    """A (possibly partial) run.

    Attributes
    ----------
    response : control.TimeResponseData
        Outputs and states at the output times reached.
    complete : bool
        True when ``t_final`` was reached without a fault.
    fault : Fault or None
    nfev : int
        Right-hand-side evaluations.
    wall_seconds : float
        Wall time of the integration and the output evaluation.
    method, rtol, atol, t_final : solver settings used
    """

    response: TimeResponseData
    complete: bool
    fault: object
    nfev: int
    wall_seconds: float
    method: str
    rtol: float
    atol: float
    t_final: float
    nsteps: int = 0
    engine: str = "blocks"
    extra: dict = field(default_factory=dict)

    @property
    def t(self):
        return self.response.time

    def signal(self, label):
        """One output by its closed-loop label, e.g. ``"r1_x"``."""
        k = self.response.output_labels.index(label)
        return np.asarray(self.response.outputs)[k]


class SimulationFault(RuntimeError):
    """Raised by :func:`simulate` on a fault when ``raise_on_fault`` is True.

    ``err.result`` holds the partial :class:`SimulationResult`.
    """

    def __init__(self, result):
        self.result = result
        super().__init__(str(result.fault))


def output_times(t_final, step):
    """Output grid ``0, step, 2 step, ...`` up to and including ``t_final``.

    Examples
    --------
    >>> output_times(1.0, 0.25).tolist()
    [0.0, 0.25, 0.5, 0.75, 1.0]
    >>> output_times(1.0, 0.3).round(12).tolist()
    [0.0, 0.3, 0.6, 0.9, 1.0]
    """
    n = int(math.floor(t_final / step + 1e-9))
    t = np.arange(n + 1) * step
    if t_final - t[-1] > 1e-9 * max(1.0, t_final):
        t = np.append(t, t_final)
    else:
        t[-1] = t_final
    return t


def _solver_class(method):
    cls = getattr(scipy.integrate, str(method), None)
    if not (isinstance(cls, type) and issubclass(cls, scipy.integrate.OdeSolver)):
        raise ValueError(f"unknown solve_ivp method {method!r}")
    return cls


class _Progress:
    def __init__(self, t_final, enabled):
        self.t_final, self.enabled, self.last = t_final, enabled, 0.0

    def update(self, t, force=False):
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self.last < 0.25:
            return
        self.last = now
        frac = min(1.0, t / self.t_final) if self.t_final > 0 else 1.0
        bar = "#" * int(30 * frac)
        _sys.stderr.write(f"\r[{bar:<30}] t = {t:8.2f} / {self.t_final:g} s")
        _sys.stderr.flush()

    def close(self):
        if self.enabled:
            _sys.stderr.write("\n")
            _sys.stderr.flush()


def _fault_indices(sys_):
    robots = sys_.formation.robots
    return [(r, sys_.find_output(f"{r}_fault"), sys_.find_output(f"{r}_det_IJ"))
            for r in robots]


def _check(sys_, t, x, u0, fidx):
    if not np.all(np.isfinite(x)):
        bad = [sys_.state_labels[k] for k in np.flatnonzero(~np.isfinite(x))]
        return Fault(t, None, "non-finite state",
                     f"non-finite state at t = {t:.6g} s: {', '.join(bad[:5])}")
    y = sys_._out(t, x, u0)
    for robot, kf, _ in fidx:
        code = int(round(y[kf]))
        if code:
            return Fault(t, robot, FAULTS[code].split(":")[0],
                         f"robot {robot} at t = {t:.6g} s: {FAULTS[code]}")
    return None


def simulate(sys, t_final=None, *, output_step=None, method=None, rtol=None, atol=None,
             x0=None, progress=False, raise_on_fault=True, jac_sparsity=None):
    """Integrate a built formation.

    Parameters
    ----------
    sys : control.InterconnectedSystem
        From :func:`graphs.builder.build_formation`; its ``formation.scenario``
        supplies every default below.
    t_final, output_step : float, optional
    method : str, optional
        Any ``scipy.integrate`` solver (``"LSODA"``, ``"BDF"``, ...). The
        default comes from the scenario (LSODA; RK45 is hopeless on the
        paper's stiff example, MATH-NOTES §8).
    rtol, atol : float, optional
    x0 : array_like or dict, optional
        Initial state (vector, or ``{state_name: value}`` overrides).
    progress : bool
        Draw a progress bar (simulated time) on stderr.
    raise_on_fault : bool
        If True (default) a fault or solver failure raises
        :class:`SimulationFault` carrying the partial result; otherwise the
        partial result is returned with ``complete = False``.
    jac_sparsity : array_like or sparse matrix, optional
        Passed to BDF/Radau.

    Returns
    -------
    SimulationResult

    Examples
    --------
    >>> from graphs.builder import build_formation
    >>> res = simulate(build_formation(), 0.5, output_step=0.25)
    >>> res.complete, res.response.time.tolist()
    (True, [0.0, 0.25, 0.5])
    """
    sim = sys.formation.scenario.simulation
    t_final = float(sim.t_final if t_final is None else t_final)
    step = float(sim.output_step if output_step is None else output_step)
    method = sim.method if method is None else method
    rtol = float(sim.rtol if rtol is None else rtol)
    atol = float(sim.atol if atol is None else atol)
    if isinstance(x0, dict) or x0 is None:
        X0 = initial_state(sys, x0)
    else:
        X0 = np.asarray(x0, dtype=float)
    cls = _solver_class(method)
    u0 = np.zeros(sys.ninputs)
    fidx = _fault_indices(sys)
    nfev = [0]

    sys._update_params(None)  # once, as input_output_response does; then the fast paths

    def rhs(t, x):
        nfev[0] += 1
        return sys._rhs(t, x, u0)

    kwargs = dict(rtol=rtol, atol=atol)
    if jac_sparsity is not None and method in ("BDF", "Radau"):
        kwargs["jac_sparsity"] = jac_sparsity
    bar = _Progress(t_final, progress)
    t0 = time.perf_counter()
    fault = _check(sys, 0.0, X0, u0, fidx)
    ts, interps, nsteps = [0.0], [], 0
    if fault is None:
        solver = cls(rhs, 0.0, X0, t_final, **kwargs)
        while solver.status == "running":
            t_prev = solver.t
            try:
                msg = solver.step()
            except Exception as exc:  # a block or the solver broke: keep what we have
                fault = Fault(t_prev, None, "solver error",
                              f"solver {method} raised at t = {t_prev:.6g} s: "
                              f"{type(exc).__name__}: {exc}")
                break
            if solver.status == "failed":
                fault = Fault(solver.t, None, "solver failure",
                              f"solver {method} failed at t = {solver.t:.6g} s: {msg}"
                              + _nearest_fold(sys, solver.t, solver.y, u0, fidx))
                break
            f = _check(sys, solver.t, solver.y, u0, fidx)
            if f is not None:
                fault = Fault(f.t, f.robot, f.cause,
                              f.message + f" (last good step t = {t_prev:.6g} s)")
                break
            interps.append(solver.dense_output())
            ts.append(solver.t)
            nsteps += 1
            bar.update(solver.t)
    bar.update(ts[-1], force=True)
    bar.close()

    t_all = output_times(t_final, step)
    t_out = t_all[t_all <= ts[-1] + 1e-12 * max(1.0, t_final)]
    if interps:
        sol = scipy.integrate._ivp.common.OdeSolution(ts, interps)
        X = sol(t_out)
        X[:, 0] = X0
    else:
        t_out = t_out[:1]
        X = X0[:, None]
    Y = np.empty((sys.noutputs, t_out.size))
    for k, t in enumerate(t_out):
        Y[:, k] = sys._out(t, X[:, k], u0)
    bad = ~np.all(np.isfinite(Y), axis=0)
    if np.any(bad):  # never hand back a NaN without saying so
        k = int(np.argmax(bad))
        lbl = sys.output_labels[int(np.flatnonzero(~np.isfinite(Y[:, k]))[0])]
        fault = Fault(float(t_out[k]), lbl.split("_")[0], "non-finite output",
                      f"non-finite output {lbl} at t = {t_out[k]:.6g} s")
        t_out, X, Y = t_out[:k], X[:, :k], Y[:, :k]
    wall = time.perf_counter() - t0

    resp = TimeResponseData(
        t_out, Y, X, np.zeros((0, t_out.size)),
        output_labels=sys.output_labels, state_labels=sys.state_labels, input_labels=[],
        title=f"Formation response ({method})", sysname=sys.name, return_x=True, issiso=False,
    )
    res = SimulationResult(
        response=resp, complete=fault is None, fault=fault, nfev=nfev[0], wall_seconds=wall,
        method=str(method), rtol=rtol, atol=atol, t_final=t_final, nsteps=nsteps,
    )
    if fault is not None and raise_on_fault:
        raise SimulationFault(res)
    return res


def _nearest_fold(sys_, t, x, u0, fidx):
    try:
        y = sys_.output(t, x, u0)
    except Exception:
        return ""
    dets = [(float(y[kd]), r) for r, _, kd in fidx]
    d, r = min(dets)
    if d < 0.1:
        return f"; robot {r} is closest to a potential-field fold (det(I - J_E) = {d:.3g})"
    return ""
