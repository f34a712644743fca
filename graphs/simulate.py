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

Two engines share this driver (``result.engine`` says which):

- ``"blocks"``: a ``control.InterconnectedSystem`` from
  :func:`graphs.builder.build_formation`, evaluated block by block;
- ``"fused"``: a :class:`graphs.fused.FusedFormation` from
  :func:`graphs.fused.build_fused`, one vectorised right-hand side with a
  sparse finite-difference Jacobian handed to the stiff solver.

Both have the same states and outputs; the stepping loop, the fault checks,
the partial results and the ``TimeResponseData`` are the same code. The
per-step fault check first asks a cheap, conservative question
(:meth:`graphs.fused.FusedFormation.quiet_many`: are all transformed points
clear of every obstacle's field or safely inside it, and is det Q far from
0? then no controller can report a fault) and evaluates the outputs only
where it cannot rule a fault out. It is asked for 32 accepted steps at a
time, vectorised; on a fault the steps after the first faulty one are
dropped, so the result is that of checking after every step. The output
grid is filled from each step's interpolant as the solver goes, so memory
is O(outputs x states), not O(steps x states).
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
from .scenario import MAX_OUTPUT_SAMPLES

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
    >>> output_times(1e300, 0.05)
    Traceback (most recent call last):
    ...
    ValueError: output grid: t_final = 1e+300 s at output_step = 0.05 s gives more than 1e+06 samples; raise output_step
    """
    if not (math.isfinite(t_final) and t_final >= 0 and math.isfinite(step) and step > 0):
        raise ValueError(f"output grid: need a finite t_final >= 0 and output_step > 0, got "
                         f"t_final = {t_final!r}, output_step = {step!r}")
    if t_final / step > MAX_OUTPUT_SAMPLES:
        raise ValueError(f"output grid: t_final = {t_final:g} s at output_step = {step:g} s gives "
                         f"more than {MAX_OUTPUT_SAMPLES:.0e} samples; raise output_step")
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


#: Accepted steps whose fault check is done in one vectorised call.
_CHECK_BATCH = 32

#: The fold seen from the solver (MATH-NOTES §10): near it s_bar_dot ~ 1/det(I - J_E),
#: the step size collapses and the solver would grind for minutes before det reaches
#: blocks.controller.FOLD_TOL. A step shorter than _STALL_STEP * max(1, t) while some
#: robot's det(I - J_E) is below _NEAR_FOLD (it is 1 away from obstacles) is the fold.
_STALL_STEP = 1e-7
_NEAR_FOLD = 1e-3


def _fold_stall(eng, t, x, h):
    """A fold Fault if the solver stalls next to a fold, else None."""
    try:
        if eng.engine == "fused":
            dets = list(zip(eng.sys.fault_codes(t, x)[1], eng.sys.formation.robots))
        else:
            y = eng.sys._out(t, x, eng.u0)
            dets = [(y[kd], r) for r, _, kd in eng.fidx]
    except Exception:
        return None
    d, robot = min((float(d), r) for d, r in dets)
    if not d < _NEAR_FOLD:
        return None
    return Fault(t, robot, FAULTS[2].split(":")[0],
                 f"robot {robot} at t = {t:.6g} s: {FAULTS[2]}; det(I - J_E) = {d:.3g} and "
                 f"the solver's step collapsed to {h:.3g} s")


def _fault_from_codes(t, robots, codes):
    for robot, c in zip(robots, codes):
        code = int(round(c))
        if code:
            return Fault(t, robot, FAULTS[code].split(":")[0],
                         f"robot {robot} at t = {t:.6g} s: {FAULTS[code]}")
    return None


def _nonfinite_state(sys_, t, x):
    bad = [sys_.state_labels[k] for k in np.flatnonzero(~np.isfinite(x))]
    return Fault(t, None, "non-finite state",
                 f"non-finite state at t = {t:.6g} s: {', '.join(bad[:5])}")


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


class _BlocksEngine:
    """The driver's view of a control.InterconnectedSystem."""

    engine = "blocks"

    def __init__(self, sys_):
        self.sys = sys_
        self.u0 = np.zeros(sys_.ninputs)
        self.fidx = _fault_indices(sys_)
        sys_._update_params(None)  # once, as input_output_response does; then the fast paths
        self.screen = _prescreen(sys_)

    def rhs(self, t, x):
        return self.sys._rhs(t, x, self.u0)

    def check(self, t, x):
        return self.first_fault(np.array([t]), np.asarray(x, dtype=float)[:, None])[1]

    def first_fault(self, ts, Y):
        """(index, Fault) of the first column of Y with a fault, or (None, None)."""
        quiet = (self.screen.quiet_many(ts, Y) if self.screen is not None
                 else np.zeros(ts.size, dtype=bool))
        for j in np.flatnonzero(~quiet):
            f = _check(self.sys, float(ts[j]), Y[:, j], self.u0, self.fidx)
            if f is not None:
                return int(j), f
        return None, None

    def solver_options(self, method, jac_sparsity):
        if jac_sparsity is not None and method in ("BDF", "Radau"):
            return {"jac_sparsity": jac_sparsity}
        return {}

    def outputs(self, t_out, X):
        Y = np.empty((self.sys.noutputs, t_out.size))
        for k, t in enumerate(t_out):
            Y[:, k] = self.sys._out(t, X[:, k], self.u0)
        return Y

    def nearest_fold(self, t, x):
        return _nearest_fold(self.sys, t, x, self.u0, self.fidx)

    def extra(self):
        return {}


class _FusedEngine:
    """The driver's view of a graphs.fused.FusedFormation."""

    engine = "fused"

    def __init__(self, fused):
        self.sys = fused
        self.nfev0, self.njev0 = fused.nfev, fused.njev

    def rhs(self, t, x):
        return self.sys.rhs(t, x)

    def check(self, t, x):
        return self.first_fault(np.array([t]), np.asarray(x, dtype=float)[:, None])[1]

    def first_fault(self, ts, Y):
        """(index, Fault) of the first column of Y with a fault, or (None, None)."""
        look = np.flatnonzero(~self.sys.quiet_many(ts, Y))
        if look.size == 0:
            return None, None
        codes, _ = self.sys.fault_codes_many(ts[look], Y[:, look])
        finite = np.isfinite(Y[:, look]).all(axis=0)
        for c, j in enumerate(look):
            t = float(ts[j])
            if not finite[c]:
                return int(j), _nonfinite_state(self.sys, t, Y[:, j])
            f = _fault_from_codes(t, self.sys.formation.robots, codes[:, c])
            if f is not None:
                return int(j), f
        return None, None

    def solver_options(self, method, jac_sparsity):
        if method == "LSODA":
            return {"jac": self.sys.jac_dense}
        if method in ("BDF", "Radau"):
            return {"jac": self.sys.jac}
        return {}

    def outputs(self, t_out, X):
        return self.sys.outputs(t_out, X)

    def nearest_fold(self, t, x):
        try:
            _, det = self.sys.fault_codes(t, x)
        except Exception:
            return ""
        k = int(np.argmin(det))
        if det[k] < 0.1:
            return (f"; robot {self.sys.formation.robots[k]} is closest to a potential-field "
                    f"fold (det(I - J_E) = {det[k]:.3g})")
        return ""

    def extra(self):
        return {"njev": self.sys.njev - self.njev0, "jac_groups": self.sys._ngroups}


def _engine(sys_):
    if getattr(sys_, "engine", None) == "fused":
        return _FusedEngine(sys_)
    return _BlocksEngine(sys_)


def _prescreen(sys_):
    """A FusedFormation of the same loop, used only for its cheap ``quiet`` test."""
    from .fused import FusedFormation  # late: graphs.fused imports graphs.builder

    info = sys_.formation
    try:
        pvec = np.array([info.P[r] for r in info.topology.followers])
        screen = FusedFormation(info.scenario, info.topology, info.lemma1, pvec)
    except Exception:  # an unusual system: fall back to evaluating the outputs
        return None
    return screen if screen.state_labels == list(sys_.state_labels) else None


def simulate(sys, t_final=None, *, output_step=None, method=None, rtol=None, atol=None,
             x0=None, progress=False, raise_on_fault=True, jac_sparsity=None):
    """Integrate a built formation.

    Parameters
    ----------
    sys : control.InterconnectedSystem or graphs.fused.FusedFormation
        From :func:`graphs.builder.build_formation` (engine ``"blocks"``) or
        :func:`graphs.fused.build_fused` (engine ``"fused"``); its
        ``formation.scenario`` supplies every default below.
    t_final, output_step : float, optional
    method : str, optional
        Any ``scipy.integrate`` solver (``"LSODA"``, ``"BDF"``, ...). The
        default comes from the scenario (LSODA; RK45 is hopeless on the
        paper's stiff example, MATH-NOTES §8). The fused engine hands the
        solver its Jacobian (dense to LSODA, sparse to BDF and Radau); when
        the method is left to the scenario and the fused system has more than
        :data:`graphs.fused.LSODA_MAX_STATES` states, it uses BDF instead of
        LSODA, which cannot take a sparse Jacobian (``result.extra`` says so).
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
        Passed to BDF/Radau (engine ``"blocks"``; the fused engine supplies
        its own Jacobian).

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
    t_all = output_times(t_final, step)  # refuses a bad or oversized grid before any work
    eng = _engine(sys)
    extra = {}
    if method is None:
        method = sim.method
        if eng.engine == "fused" and method == "LSODA" and sys.nstates > _lsoda_max_states():
            method = "BDF"
            extra["method_note"] = (f"BDF with the sparse Jacobian instead of the scenario's LSODA "
                                    f"({sys.nstates} states)")
    rtol = float(sim.rtol if rtol is None else rtol)
    atol = float(sim.atol if atol is None else atol)
    if isinstance(x0, dict) or x0 is None:
        X0 = initial_state(sys, x0)
    else:
        X0 = np.asarray(x0, dtype=float)
    cls = _solver_class(method)
    nfev = [0]

    def rhs(t, x):
        nfev[0] += 1
        return eng.rhs(t, x)

    kwargs = dict(rtol=rtol, atol=atol, **eng.solver_options(method, jac_sparsity))
    bar = _Progress(t_final, progress)
    t0 = time.perf_counter()
    fault = eng.check(0.0, X0)
    # Output times are filled step by step from each step's interpolant, which
    # is then dropped: memory O(outputs x states), not O(steps x states).
    t_tol = 1e-12 * max(1.0, t_final)
    ts, chunks = [0.0], []  # chunks[k]: (lo, hi, X at t_all[lo:hi]) from step k
    pending = []  # accepted steps (t_prev, t, y) whose fault check is still due

    def flush():
        # Check the pending steps in one vectorised call. On a fault, forget
        # that step and the later ones: the result is that of checking after
        # every step and stopping at the first fault.
        if not pending:
            return None
        k, f = eng.first_fault(np.array([p[1] for p in pending]),
                               np.column_stack([p[2] for p in pending]))
        t_last_good = pending[k][0] if f is not None else None
        if f is not None:
            drop = len(pending) - k
            del ts[-drop:], chunks[-drop:]
        pending.clear()
        if f is None:
            return None
        return Fault(f.t, f.robot, f.cause, f.message + f" (last good step t = {t_last_good:.6g} s)")

    if fault is None:
        solver = cls(rhs, 0.0, X0, t_final, **kwargs)
        while solver.status == "running":
            t_prev = solver.t
            try:
                msg = solver.step()
            except Exception as exc:  # a block or the solver broke: keep what we have
                fault = flush() or Fault(t_prev, None, "solver error",
                                         f"solver {method} raised at t = {t_prev:.6g} s: "
                                         f"{type(exc).__name__}: {exc}")
                break
            if solver.status == "failed":
                fault = flush() or Fault(solver.t, None, "solver failure",
                                         f"solver {method} failed at t = {solver.t:.6g} s: {msg}"
                                         + eng.nearest_fold(solver.t, solver.y))
                break
            lo = chunks[-1][1] if chunks else 1
            hi = int(np.searchsorted(t_all, solver.t + t_tol, side="right"))
            cols = solver.dense_output()(t_all[lo:hi]) if hi > lo else None
            chunks.append((lo, max(lo, hi), cols))
            ts.append(solver.t)
            pending.append((t_prev, solver.t, solver.y.copy()))
            h = solver.step_size
            if h is not None and h < _STALL_STEP * max(1.0, abs(solver.t)):
                fault = flush() or _fold_stall(eng, solver.t, solver.y, h)
                if fault is None and h <= 10 * np.spacing(abs(solver.t)):  # LSODA would loop forever
                    fault = Fault(solver.t, None, "solver failure",
                                  f"solver {method} stalled at t = {solver.t:.6g} s: its step fell to "
                                  f"{h:.3g} s" + eng.nearest_fold(solver.t, solver.y))
                if fault is not None:
                    break
            if len(pending) >= _CHECK_BATCH or solver.status != "running":
                fault = flush()
                if fault is not None:
                    break
            bar.update(solver.t)
    nsteps = len(chunks)
    bar.update(ts[-1], force=True)
    bar.close()

    n_out = chunks[-1][1] if chunks else 1
    t_out = t_all[:n_out]
    X = np.empty((X0.size, n_out))
    X[:, 0] = X0
    for lo, hi, cols in chunks:
        if cols is not None:
            X[:, lo:hi] = cols
    del chunks
    Y = eng.outputs(t_out, X)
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
    extra.update(eng.extra())
    res = SimulationResult(
        response=resp, complete=fault is None, fault=fault, nfev=nfev[0], wall_seconds=wall,
        method=str(method), rtol=rtol, atol=atol, t_final=t_final, nsteps=nsteps,
        engine=eng.engine, extra=extra,
    )
    if fault is not None and raise_on_fault:
        raise SimulationFault(res)
    return res


def _lsoda_max_states():
    from .fused import LSODA_MAX_STATES

    return LSODA_MAX_STATES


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
