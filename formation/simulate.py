"""Simulating a built formation: stiff solver, faults reported, partial results kept.

:func:`simulate` integrates any engine (:mod:`formation.engines`) with a
scipy ``OdeSolver`` stepped by hand, which is what
``control.input_output_response`` does inside ``solve_ivp``, plus three things
it cannot do:

- it counts right-hand-side evaluations (``nfev``) and wall time;
- after every accepted step it asks the engine for the robots' fault codes
  (``engine.fault_codes``) and stops at the first fault, naming the robot,
  the time and the cause (:class:`formation.faults.Cause`: a collision with
  an inner radius, the potential-field fold, a singular Q, a non-finite
  value) instead of integrating garbage;
- when the solver fails or a fault is found it keeps everything computed up
  to the last good step and returns it, marked incomplete. What a step
  raises when the numbers fail (scipy's LU on a NaN, an overflow, ...:
  :func:`formation.faults.is_numerical_failure`) is such a fault,
  ``solver_error``, with the exception as its ``error`` and as the
  ``__cause__`` of :class:`SimulationFault`; any other exception is a bug
  and propagates unchanged.

The trajectory is the same as ``control.input_output_response`` with the same
method and tolerances (``tests/test_formation/test_simulate.py`` checks that). The fault
codes are asked for 32 accepted steps at a time; on a fault the steps after
the first faulty one are dropped, so the result is that of checking after
every step. The output grid is filled from each step's interpolant as the
solver goes, so memory is O(outputs x states), not O(steps x states).
"""

import inspect
import math
import warnings
import sys as _sys
import time
from dataclasses import dataclass, field

import numpy as np
import scipy
import scipy.sparse

from blocks.robot import exact_arc
from blocks.transformer import zeta_after_hold
from graphs.builder import initial_state
from graphs.scenario import MAX_OUTPUT_SAMPLES

from .engines import as_engine
from .engines.fused import LSODA_MAX_STATES, build_fused
from .engines.sampled import build_sampled
from .faults import NEAR_FOLD, Cause, Fault, first_fault, is_numerical_failure, nearest_fold

__all__ = ["Fault", "SimulationResult", "ResponseArrays", "SimulationFault", "simulate",
           "output_times",
           "check_scipy_bdf", "BarrierViolationWarning", "violation_message"]


class BarrierViolationWarning(UserWarning):
    """The applied nu broke a barrier row of a moving obstacle (docs/departures.md §19)."""


def violation_message(counts, unit):
    """One line: which robots broke a barrier row, how often (``counts``: name -> count)."""
    bad = {n: c for n, c in counts.items() if c}
    return (f"the wheel scaling (§13) broke a moving obstacle's barrier at "
            f"{sum(bad.values())} {unit} ("
            + ", ".join(f"{n}: {c}" for n, c in bad.items())
            + "; barrier_violations in metrics.json, docs/departures.md §19)")


def _warn_violations(counts, unit):
    if any(counts.values()):
        warnings.warn(violation_message(counts, unit), BarrierViolationWarning, stacklevel=3)


class ResponseArrays:
    """A run's outputs and states as arrays: what its ``control.TimeResponseData`` is made of.

    ``time`` (T,), ``outputs`` (noutputs, T), ``states`` (nstates, T),
    ``output_labels`` and ``state_labels``, the attributes of a
    ``TimeResponseData`` that the metrics, the CSV and the figures read.
    Reading them imports nothing; :meth:`response` makes the
    ``TimeResponseData`` (and imports python-control, with the scipy.signal
    and matplotlib it imports: most of a run's start, docs/speed.md).

    Examples
    --------
    >>> a = ResponseArrays([0.0, 0.5], [[1.0, 2.0]], [[3.0, 4.0]], ["y"], ["x"], "demo", "sys")
    >>> a.time.tolist(), a.outputs.tolist(), a.output_labels
    ([0.0, 0.5], [[1.0, 2.0]], ['y'])
    >>> r = a.response()
    >>> r.time.tolist(), r.outputs.tolist(), r.state_labels, r.title
    ([0.0, 0.5], [[1.0, 2.0]], ['x'], 'demo')
    """

    def __init__(self, time, outputs, states, output_labels, state_labels, title, sysname):
        self.time = np.atleast_1d(np.asarray(time, dtype=float))
        self.outputs = np.asarray(outputs, dtype=float)
        self.states = np.asarray(states, dtype=float)
        self.output_labels = list(output_labels)
        self.state_labels = list(state_labels)
        self.title, self.sysname = title, sysname

    def response(self):
        """The ``control.TimeResponseData`` of these arrays (a new one at each call)."""
        from control import TimeResponseData

        return TimeResponseData(
            self.time, self.outputs, self.states, np.zeros((0, self.time.size)),
            output_labels=self.output_labels, state_labels=self.state_labels, input_labels=[],
            title=self.title, sysname=self.sysname, return_x=True, issiso=False)


class _MadeOnRead:
    """The ``response`` field of :class:`SimulationResult`: given a ``TimeResponseData`` or
    :class:`ResponseArrays`, read as a ``TimeResponseData`` (made once, on the first read)."""

    def __get__(self, obj, owner=None):
        if obj is None:  # the dataclass asks for a default: there is none
            raise AttributeError("response")
        got = obj.__dict__["_response"]
        if isinstance(got, ResponseArrays):
            obj.__dict__["_arrays"], got = got, got.response()
            obj.__dict__["_response"] = got
        return got

    def __set__(self, obj, value):
        obj.__dict__["_response"] = value
        obj.__dict__.pop("_arrays", None)


@dataclass
class SimulationResult:
    """A (possibly partial) run.

    Attributes
    ----------
    response : control.TimeResponseData
        Outputs and states at the output times reached. The simulators hand
        over :class:`ResponseArrays`, made into the ``TimeResponseData`` when
        ``response`` is first read: a run that is only judged and written
        (``formation-sim run --engine fused``, a sweep) never imports
        python-control.
    arrays : ResponseArrays or control.TimeResponseData
        The same outputs and states, read without making anything: what
        ``time``, ``outputs``, ``output_labels``, ``states`` and
        ``state_labels`` are read from.
    complete : bool
        True when ``t_final`` was reached without a fault.
    fault : Fault or None
    nfev : int
        Right-hand-side evaluations.
    wall_seconds : float
        Wall time of the integration and the output evaluation.
    method, rtol, atol, t_final : solver settings used
    """

    response: object = _MadeOnRead()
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
    def arrays(self):
        return self.__dict__.get("_arrays", self.__dict__["_response"])

    @property
    def t(self):
        return self.arrays.time

    def signal(self, label):
        """One output by its closed-loop label, e.g. ``"r1_x"``."""
        arrays = self.arrays
        k = list(arrays.output_labels).index(label)
        return np.asarray(arrays.outputs)[k]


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
    import scipy.integrate  # here, not at the top: a sampled run never integrates an ODE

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


#: Accepted steps whose fault check is done in one call of ``engine.fault_codes``.
_CHECK_BATCH = 32

#: The fold seen from the solver (docs/departures.md §10): near it s_bar_dot ~
#: 1/det(I - J_E), the step size collapses and the solver would grind for minutes
#: before det reaches blocks.controller.FOLD_TOL. A step shorter than
#: _STALL_STEP * max(1, t) while some robot's det(I - J_E) is below
#: formation.faults.NEAR_FOLD is the fold.
_STALL_STEP = 1e-7


def _nonfinite_state(eng, t, x):
    bad = [eng.state_labels[k] for k in np.flatnonzero(~np.isfinite(x))]
    return Fault(t, None, Cause.NON_FINITE_STATE,
                 f"non-finite state at t = {t:.6g} s: {', '.join(bad[:5])}")


#: The private parts of scipy's ``BDF`` that :func:`simulate` relies on to hand BDF the
#: engine's linear solver: the attributes it replaces or reads on the solver (with the
#: arguments the callables are called with), and what ``BDF._step_impl`` must call.
BDF_PRIVATE = {"lu": ["A"], "solve_lu": ["LU", "b"], "nlu": None, "J": None}
BDF_STEP_CALLS = ("self.lu(", "self.solve_lu")
#: The scipy versions whose BDF was read for :data:`BDF_PRIVATE` (pyproject caps scipy below
#: the next minor version after the last).
BDF_CHECKED = "1.11.1 and 1.17.1"
_BDF_STEP_READ = [None]  # the BDF._step_impl whose source passed the check


def check_scipy_bdf(solver=None):
    """Fail loudly if scipy's ``BDF`` no longer has the private parts replaced here.

    :func:`simulate` replaces a sparse BDF's ``lu`` and ``solve_lu`` (counting
    ``nlu`` as scipy does) by the engine's own linear solver. A scipy release
    that renames them, calls them differently or stops calling them would make
    the replacement fail obscurely or do nothing; this names what changed.
    ``solver`` (a ``scipy.integrate.BDF``) is checked too: its attributes are
    made in ``__init__``.

    Examples
    --------
    >>> import numpy as np, scipy.integrate, scipy.sparse
    >>> check_scipy_bdf(scipy.integrate.BDF(lambda t, y: -y, 0.0, np.ones(2), 1.0,
    ...                                     jac=scipy.sparse.eye(2, format="csc")))
    """
    import scipy.integrate

    version = scipy.__version__
    where = f"formation.simulate replaces it (checked with scipy {BDF_CHECKED})"
    step = getattr(scipy.integrate.BDF, "_step_impl", None)
    if step is None or step is not _BDF_STEP_READ[0]:  # its source is read once per function
        try:
            source = inspect.getsource(step)
        except (OSError, TypeError) as exc:  # gone, or no source to read
            raise RuntimeError(f"scipy {version}: BDF._step_impl cannot be read ({exc}); "
                               f"{where}") from None
        for call in BDF_STEP_CALLS:
            if call not in source:
                raise RuntimeError(f"scipy {version}: BDF._step_impl no longer calls "
                                   f"{call.rstrip('(')}; {where}")
        _BDF_STEP_READ[0] = step
    if solver is None:
        return
    for name, args in BDF_PRIVATE.items():
        if not hasattr(solver, name):
            raise RuntimeError(f"scipy {version}: BDF has no attribute {name}; {where}")
        if args is None:
            continue
        got = list(inspect.signature(getattr(solver, name)).parameters)
        if got != args:
            raise RuntimeError(f"scipy {version}: BDF.{name}({', '.join(got)}) no longer takes "
                               f"({', '.join(args)}); {where}")
    if not isinstance(solver.nlu, int):
        raise RuntimeError(f"scipy {version}: BDF.nlu is a {type(solver.nlu).__name__}, not the "
                           f"count of LU factorisations; {where}")


def _use_linear_solver(eng, solver):
    """BDF's LU through the engine's own linear solver, where it offers one
    (:meth:`formation.engines.fused.FusedFormation.linear_solver`); scipy's private
    parts are checked first (:func:`check_scipy_bdf`)."""
    import scipy.integrate

    make = getattr(eng, "linear_solver", None)
    if make is None or not isinstance(solver, scipy.integrate.BDF):
        return
    check_scipy_bdf(solver)
    if not scipy.sparse.issparse(solver.J):
        return
    lin = make()
    if lin is None:
        return

    def lu(A):
        solver.nlu += 1
        return lin.factor(A)

    solver.lu = lu
    solver.solve_lu = lambda LU, b: LU.solve(b)


def _first_fault(eng, ts, Y):
    """(index, Fault) of the first column of Y (states at times ts) with a fault."""
    finite = np.isfinite(Y).all(axis=0)
    stop = int(np.argmin(finite)) if not finite.all() else Y.shape[1]
    k, f = first_fault(ts[:stop], eng.fault_codes(ts[:stop], Y[:, :stop])[0],
                       eng.formation.robots) if stop else (None, None)
    if f is None and stop < Y.shape[1]:
        return stop, _nonfinite_state(eng, float(ts[stop]), Y[:, stop])
    return k, f


def _dets(eng, t, x):
    try:
        return eng.fault_codes([t], np.asarray(x, dtype=float)[:, None])[1][:, 0]
    except (ArithmeticError, ValueError, RuntimeError) as exc:
        if not is_numerical_failure(exc):
            raise
        return np.zeros(0)  # diagnostics only: never hide the real failure behind another


def _fold_stall(eng, t, x, h):
    """A fold Fault if the solver stalls next to a fold, else None."""
    near = nearest_fold(_dets(eng, t, x), eng.formation.robots)
    if near is None or not near[0] < NEAR_FOLD:
        return None
    d, robot = near
    return Fault(t, robot, Cause.FOLD,
                 f"robot {robot} at t = {t:.6g} s: the potential field's fold (det(I - J_E) = "
                 f"{d:.3g}; the solver's step collapsed to {h:.3g} s)")


def _fold_note(eng, t, x):
    near = nearest_fold(_dets(eng, t, x), eng.formation.robots)
    if near is None:
        return ""
    return f"; robot {near[1]} is closest to a potential-field fold (det(I - J_E) = {near[0]:.3g})"


def _output_robot(label, robots):
    """The robot whose output ``label`` is (``<robot>_<signal>``), or None (``ref_...``).

    Robot names may contain ``_``: the longest name that prefixes the label wins.
    """
    best = None
    for r in robots:
        if label.startswith(f"{r}_") and (best is None or len(r) > len(best)):
            best = r
    return best


def sample_count(t_final, T):
    """Samples 0 .. n-1 of period T, the last at or before t_final: n."""
    return int(math.floor(t_final / T + 1e-9)) + 1


def sampled_result(eng, t_final, step, X, Y, kf, t0, motion=exact_arc, extra=None):
    """The :class:`SimulationResult` of a sampled run from its samples.

    ``X`` (nstates, k + 1) and ``Y`` (noutputs, k) are what ``eng.run`` returns:
    the states at samples 0..k and the outputs at samples 0..k-1; ``kf`` the
    index of the sample with a fault, or None; ``t0`` the ``perf_counter``
    time the run started. Row t (on the output grid) reports the state at t:
    from the last sample t_k <= t, the pose moves by ``motion(x, y, theta,
    w_r, w_l, r, b, t - t_k)`` (the plant's own motion under the held wheel
    speeds: :func:`blocks.robot.exact_arc` for the built-in plant), zeta
    along the hold (:func:`blocks.transformer.zeta_after_hold` over t - t_k),
    and every other signal (what the
    controller computed at t_k, the estimates) is held. ``extra`` is added
    to the result's ``extra``.
    """
    T = eng.period
    t_all = output_times(t_final, step)
    fault = None
    out = {label: i for i, label in enumerate(eng.output_labels)}.__getitem__  # O(1) each
    st = {label: i for i, label in enumerate(eng.state_labels)}.__getitem__
    if kf is not None:
        codes = Y[[out(f"{r}_fault") for r in eng.formation.robots]][:, [kf]]
        _, fault = first_fault([kf * T], codes, eng.formation.robots)
        t_all = t_all[t_all <= kf * T * (1 + 1e-12) + 1e-12]
    k_of = np.minimum(np.floor(t_all / T + 1e-9).astype(int), Y.shape[1] - 1)
    tau = t_all - k_of * T
    Yo, Xo = Y[:, k_of].copy(), X[:, k_of].copy()
    for spec in (eng.formation.scenario.robot(r) for r in eng.formation.robots):
        n_ = spec.name
        o = [out(f"{n_}_{s}") for s in ("x", "y", "theta", "zeta", "w_r", "w_l", "zeta_dot")]
        pose = motion(Yo[o[0]], Yo[o[1]], Yo[o[2]], Yo[o[4]], Yo[o[5]], spec.wheel_radius,
                      spec.half_axle, tau)
        zeta = zeta_after_hold(Yo[o[3]], Yo[o[6]], tau)
        for row, val in zip(o[:4], (*pose, zeta)):
            Yo[row] = val
        for s_, val in zip((f"robot_{n_}_x", f"robot_{n_}_y", f"robot_{n_}_theta",
                            f"transformer_{n_}_zeta"), (*pose, zeta)):
            Xo[st(s_)] = val
    wall = time.perf_counter() - t0
    resp = ResponseArrays(t_all, Yo, Xo, eng.output_labels, eng.state_labels,
                          f"Formation response ({1 / T:g} Hz)", eng.name)
    return SimulationResult(
        response=resp, complete=fault is None, fault=fault, nfev=int(Y.shape[1]),
        wall_seconds=wall, method=f"sampled at {1 / T:g} Hz", rtol=math.nan, atol=math.nan,
        t_final=t_final, nsteps=int(Y.shape[1]), engine=eng.engine,
        extra={"rate": 1 / T, "samples": int(Y.shape[1]),
               "sample_times": np.arange(Y.shape[1]) * T, "sample_outputs": Y, **(extra or {})})


def _barrier_violations(eng, t, X):
    """Per robot, the accepted steps ``(t, X)`` of a continuous run whose applied nu breaks a
    barrier row (§19).

    Counted by the fused numpy kernel on the run's own states (a blocks-engine
    run is mapped onto its state layout by label), so every engine is judged
    by the same rows.
    """
    fz = eng if hasattr(eng, "barrier_violations") else build_fused(
        scenario=eng.formation.scenario, kernel="numpy")
    if fz is not eng:
        rows = _rows_by_label(eng.state_labels, fz.state_labels)
        X = X[rows]
    return dict(zip(fz.formation.robots, fz.barrier_violations(t, X).tolist()))


def _rows_by_label(labels, wanted):
    """The position in ``labels`` of each label of ``wanted`` (one dict, not list.index: N^2)."""
    where = {label: k for k, label in enumerate(labels)}
    return [where[s] for s in wanted]


def _sampled_violations(eng, X, n_samples):
    """Per robot, the samples of another engine's sampled run (the blocks engine's) whose
    held nu breaks a barrier row (§19): replayed by the fused loop on arrays on the run's
    own states (mapped by label), so every engine is judged by the same rows."""
    sf = build_sampled(scenario=eng.formation.scenario, kernel="numpy")
    rows = _rows_by_label(eng.state_labels, sf.state_labels)
    return sf.replay_violations(np.asarray(X)[rows], n_samples)


def _simulate_sampled(eng, t_final, step, X0, raise_on_fault):
    """A sampled-data run: the engine steps sample by sample; rows come from the exact arcs
    (:func:`sampled_result`)."""
    t0 = time.perf_counter()
    X, Y, kf = eng.run(sample_count(t_final, eng.period), X0)
    sc = eng.formation.scenario
    cbf = sc.safety.cbf and hasattr(eng, "cbf_seconds")  # the fused loop's
    extra = {"cbf_seconds": eng.cbf_seconds} if cbf else {}
    if getattr(sc, "moving_obstacles", False) and sc.safety.cbf:  # §19, per sample
        counts = eng.barrier_violations if cbf else _sampled_violations(eng, X, Y.shape[1])
        extra["barrier_violations"] = dict(zip(eng.formation.robots, counts.tolist()))
        _warn_violations(extra["barrier_violations"], "samples")
    res = sampled_result(eng, t_final, step, X, Y, kf, t0, extra=extra or None)
    if res.fault is not None and raise_on_fault:
        raise SimulationFault(res) from res.fault.error
    return res


def simulate(sys, t_final=None, *, output_step=None, method=None, rtol=None, atol=None,
             x0=None, progress=False, raise_on_fault=True, jac_sparsity=None):
    """Integrate a built formation.

    Parameters
    ----------
    sys : engine or control.InterconnectedSystem
        An engine from :func:`formation.engines.build_system`, or the
        ``control.InterconnectedSystem`` of :func:`graphs.builder.build_formation`
        (run by the blocks engine); its ``formation.scenario`` supplies every
        default below.
    t_final, output_step : float, optional
    method : str, optional
        Any ``scipy.integrate`` solver (``"LSODA"``, ``"BDF"``, ...). The
        default comes from the scenario (LSODA; RK45 is hopeless on the
        paper's stiff example, docs/departures.md §8). The fused engine hands the
        solver its Jacobian (dense to LSODA, sparse to BDF and Radau); when
        the method is left to the scenario and the fused system has more than
        :data:`formation.engines.fused.LSODA_MAX_STATES` states, it uses BDF instead of
        LSODA, which cannot take a sparse Jacobian (``result.extra`` says so).
    rtol, atol : float, optional
    x0 : array_like or dict, optional
        Initial state (vector, or ``{state_name: value}`` overrides).
    progress : bool
        Draw a progress bar (simulated time) on stderr.
    raise_on_fault : bool
        If True (default) a fault or solver failure raises
        :class:`SimulationFault` carrying the partial result (chained to the
        solver's exception, if one was raised); otherwise the partial result
        is returned with ``complete = False``. An exception that is not a
        numerical failure (a ``TypeError`` in a block, ...) propagates either way.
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
    eng = as_engine(sys)
    if getattr(eng, "sampled", False):
        X0 = initial_state(eng, x0) if isinstance(x0, dict) or x0 is None else np.asarray(x0, float)
        return _simulate_sampled(eng, t_final, step, X0, raise_on_fault)
    extra = {}
    if method is None:
        method = sim.method
        if eng.engine == "fused" and method == "LSODA" and eng.nstates > LSODA_MAX_STATES:
            method = "BDF"
            extra["method_note"] = (f"BDF with the sparse Jacobian instead of the scenario's LSODA "
                                    f"({eng.nstates} states)")
    rtol = float(sim.rtol if rtol is None else rtol)
    atol = float(sim.atol if atol is None else atol)
    if isinstance(x0, dict) or x0 is None:
        X0 = initial_state(eng, x0)
    else:
        X0 = np.asarray(x0, dtype=float)
    cls = _solver_class(method)
    nfev = [0]
    njev0 = getattr(eng, "njev", None)

    def rhs(t, x):
        nfev[0] += 1
        return eng.rhs(t, x)

    kwargs = dict(rtol=rtol, atol=atol, **eng.solver_options(method, jac_sparsity))
    bar = _Progress(t_final, progress)
    t0 = time.perf_counter()
    fault = _first_fault(eng, np.array([0.0]), X0[:, None])[1]
    # Output times are filled step by step from each step's interpolant, which
    # is then dropped: memory O(outputs x states), not O(steps x states).
    t_tol = 1e-12 * max(1.0, t_final)
    ts, chunks = [0.0], []  # chunks[k]: (lo, hi, X at t_all[lo:hi]) from step k
    pending = []  # accepted steps (t_prev, t, y) whose fault check is still due
    sc_ = eng.formation.scenario  # §19: the accepted steps, to count the broken barriers
    accepted = [] if getattr(sc_, "moving_obstacles", False) and sc_.safety.cbf else None

    def flush():
        # Check the pending steps in one vectorised call. On a fault, forget
        # that step and the later ones: the result is that of checking after
        # every step and stopping at the first fault.
        if not pending:
            return None
        k, f = _first_fault(eng, np.array([p[1] for p in pending]),
                            np.array([p[2] for p in pending]).T)  # column_stack, faster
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
        _use_linear_solver(eng, solver)
        while solver.status == "running":
            t_prev = solver.t
            try:
                msg = solver.step()
            except (ArithmeticError, ValueError, RuntimeError) as exc:
                if not is_numerical_failure(exc):  # a bug stays a bug
                    raise
                # the numbers broke (formation.faults.is_numerical_failure): keep what we have
                fault = flush() or Fault(t_prev, None, Cause.SOLVER_ERROR,
                                         f"solver {method} raised at t = {t_prev:.6g} s: "
                                         f"{type(exc).__name__}: {exc}", error=exc)
                break
            if solver.status == "failed":
                fault = flush() or Fault(solver.t, None, Cause.SOLVER_FAILURE,
                                         f"solver {method} failed at t = {solver.t:.6g} s: {msg}"
                                         + _fold_note(eng, solver.t, solver.y))
                break
            lo = chunks[-1][1] if chunks else 1
            hi = int(np.searchsorted(t_all, solver.t + t_tol, side="right"))
            cols = solver.dense_output()(t_all[lo:hi]) if hi > lo else None
            chunks.append((lo, max(lo, hi), cols))
            ts.append(solver.t)
            pending.append((t_prev, solver.t, solver.y.copy()))
            if accepted is not None:
                accepted.append((solver.t, pending[-1][2]))
            h = solver.step_size
            if h is not None and h < _STALL_STEP * max(1.0, abs(solver.t)):
                fault = flush() or _fold_stall(eng, solver.t, solver.y, h)
                if fault is None and h <= 10 * np.spacing(abs(solver.t)):  # LSODA would loop forever
                    fault = Fault(solver.t, None, Cause.SOLVER_FAILURE,
                                  f"solver {method} stalled at t = {solver.t:.6g} s: its step fell to "
                                  f"{h:.3g} s" + _fold_note(eng, solver.t, solver.y))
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
        lbl = eng.output_labels[int(np.flatnonzero(~np.isfinite(Y[:, k]))[0])]
        if fault is None:  # otherwise the first fault stays the reported one
            fault = Fault(float(t_out[k]), _output_robot(lbl, eng.formation.robots),
                          Cause.NON_FINITE_OUTPUT,
                          f"non-finite output {lbl} at t = {t_out[k]:.6g} s")
        t_out, X, Y = t_out[:k], X[:, :k], Y[:, :k]
    wall = time.perf_counter() - t0

    resp = ResponseArrays(t_out, Y, X, eng.output_labels, eng.state_labels,
                          f"Formation response ({method})", eng.name)
    extra.update(eng.extra())
    if accepted is not None:  # the steps kept (a fault drops the later ones)
        kept = [(tk, yk) for tk, yk in accepted if ts and tk <= ts[-1]]
        extra["barrier_violations"] = _barrier_violations(
            eng, np.array([tk for tk, _ in kept]),
            np.array([yk for _, yk in kept]).T.reshape(X0.size, len(kept)))
        _warn_violations(extra["barrier_violations"], "accepted steps")
    if njev0 is not None:
        extra["njev"] = eng.njev - njev0
    res = SimulationResult(
        response=resp, complete=fault is None, fault=fault, nfev=nfev[0], wall_seconds=wall,
        method=str(method), rtol=rtol, atol=atol, t_final=t_final, nsteps=nsteps,
        engine=eng.engine, extra=extra,
    )
    if fault is not None and raise_on_fault:
        raise SimulationFault(res) from res.fault.error
    return res
