"""The sampled loop every baseline runs in: the same plant, the same output rows, faults kept.

A baseline of ``formation-sim compare`` is a controller object that, at each
sample t_k = k T, reads the robots' true poses and the reference and returns
the wheel speeds to hold over [t_k, t_k + T). :func:`run_baseline` drives it
on the library's own plant, the exact arc of the held wheel speeds
(:func:`blocks.robot.exact_arc`, what :class:`formation.plant.ExactPlant`
moves a sampled loop by, docs/departures.md §14), and builds the rows of the
output grid as :func:`formation.simulate.sampled_result` does: from the last
sample t_k <= t, the pose along the exact arc over t - t_k. Nothing here is a
control law; each controller brings its own (:mod:`formation.baselines.nid`,
:mod:`formation.baselines.barrier_certificate`, :mod:`formation.baselines.orca`).

A controller is any object with

- ``name``: its name in the results table;
- ``start(x, y, theta)``: checks the initial poses (arrays over robots) and
  raises :class:`BaselineRefused` (one line) when it cannot start, e.g. an
  unsafe start under a barrier;
- ``step(t, x, y, theta, ref)``: ``(w_r, w_l)``, arrays over robots, for the
  true poses at sample time t and the reference's 12 signals ``ref``
  (:func:`blocks.reference.reference_tuple`); raises :class:`ControllerFault`
  when it cannot command the robots (a solver that fails);
- ``facts()``: a dict of what the run's ``metrics.json`` should say about it.

Examples
--------
>>> import numpy as np
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["control"] = {"rate": 10.0}
>>> sc = parse_scenario(doc, source="10 Hz")
>>> class Still:
...     name = "still"
...     def start(self, x, y, theta): pass
...     def step(self, t, x, y, theta, ref): return np.ones_like(x), np.ones_like(x)
...     def facts(self): return {}
>>> run = run_baseline(Still(), sc, t_final=1.0, output_step=0.5)
>>> run.time.tolist(), run.complete, run.samples
([0.0, 0.5, 1.0], True, 11)
>>> bool(np.allclose(run.x[:, -1] - run.x[:, 0], 0.25 * np.cos(1.0)))  # v = r w = 0.25 m/s
True
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from blocks.reference import reference_tuple
from blocks.robot import exact_arc
from formation.faults import Cause, Fault
from formation.simulate import output_times, sample_count

__all__ = ["BaselineRefused", "UnsafeStart", "ControllerFault", "Trajectory", "run_baseline", "reference_at",
           "slots"]


class BaselineRefused(ValueError):
    """The controller cannot start from the initial state; ``str(err)`` is one line."""


class UnsafeStart(BaselineRefused):
    """The controller's own safety margins are already violated at the start.

    What one controller cannot start, others may: ``formation-sim compare``
    makes it a row (``fault = "unsafe_start"``, not a success, no metrics),
    never a refused suite.
    """


class ControllerFault(RuntimeError):
    """The controller cannot command the robots at this sample (a solver failed, ...).

    ``robot`` (a name, or None for all of them), ``cause`` (a
    :class:`formation.faults.Cause`) and the one-line ``message``.
    """

    def __init__(self, robot, cause, message):
        super().__init__(message)
        self.robot, self.cause, self.message = robot, Cause(cause), " ".join(str(message).split())


@dataclass
class Trajectory:
    """A run on the output grid, whichever controller drove it.

    ``x, y, theta, w_r, w_l`` have shape (robots, rows): the true poses and
    the wheel speeds applied (held since the last sample); ``ref_x, ref_y,
    ref_theta`` (rows,) the reference s_r and theta_r. ``fault`` stops the
    run early (None: it reached t_final); ``loop_seconds`` is the wall time
    from the first sample to the output rows; ``samples`` the control steps.
    """

    time: np.ndarray
    robots: tuple
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    w_r: np.ndarray
    w_l: np.ndarray
    ref_x: np.ndarray
    ref_y: np.ndarray
    ref_theta: np.ndarray
    fault: object = None
    samples: int = 0
    loop_seconds: float = 0.0
    facts: dict = field(default_factory=dict)

    @property
    def complete(self):
        return self.fault is None

    @property
    def compute_ms_per_step(self):
        """Wall milliseconds of the loop per control step (NaN without a step)."""
        return 1e3 * self.loop_seconds / self.samples if self.samples else math.nan


def reference_at(scenario):
    """``t -> reference_tuple(t, ...)``: the scenario's reference s_r (9), its rate, theta_r.

    The one place the baselines read the reference from (every robot knows
    it: a baseline runs only scenarios whose robots are all pinned).
    """
    args = scenario.reference.signal_args  # rho, a, d and a still reference's theta (§22)
    return lambda t: reference_tuple(float(t), *args)


def slots(scenario, ref_x, ref_y, t=None, offsets=None):
    """Each robot's slot ``s_r - q_i`` at the reference points given: ``(gx, gy)``.

    ``ref_x, ref_y`` floats or arrays of shape (T,); the slots have shape
    (N,) or (N, T). Where an offset changes (an expression in t or a
    ``[[reshape]]``, docs/departures.md §21) give the times ``t`` of those
    points: q_i(t) is :meth:`graphs.scenario.Scenario.offset_set`'s (or of
    ``offsets``, that object made once); without ``t`` the offsets of the file.

    Examples
    --------
    >>> from graphs.scenario import default_scenario
    >>> gx, gy = slots(default_scenario(), np.array([0.0, 1.0]), np.array([0.0, 0.0]))
    >>> gx.tolist(), gy.tolist()         # q_1 = (2, 3), q_2 = (3, -5)
    ([[-2.0, -1.0], [-3.0, -2.0]], [[-3.0, -3.0], [5.0, 5.0]])
    """
    rx, ry = np.asarray(ref_x, dtype=float), np.asarray(ref_y, dtype=float)
    if t is not None and getattr(scenario, "changing_offsets", False):
        offsets = scenario.offset_set() if offsets is None else offsets
        qx, qy = offsets.at(t if np.ndim(t) == 0 else np.asarray(t, dtype=float))[:2]
        return rx - qx, ry - qy
    q = np.array([r.offset for r in scenario.robots], dtype=float).reshape(-1, 2)
    shape = (-1,) + (1,) * rx.ndim
    return rx - q[:, 0].reshape(shape), ry - q[:, 1].reshape(shape)


def run_baseline(controller, scenario, t_final=None, output_step=None):
    """Drive ``controller`` on the exact-arc plant over the scenario's horizon.

    Parameters
    ----------
    controller
        See the module docstring.
    scenario : graphs.scenario.Scenario
        Needs ``[control] rate``; its robots, wheels and reference are read.
    t_final, output_step : float, optional
        Default: the scenario's ``[simulation]``.

    Returns
    -------
    Trajectory
        A :class:`ControllerFault`, or wheel speeds that are not finite, stop
        the run at that sample (``fault`` set, the rows up to it kept).

    Raises
    ------
    BaselineRefused
        From ``controller.start``, or when the fault is at the first sample.
    """
    sim = scenario.simulation
    t_final = float(sim.t_final if t_final is None else t_final)
    step = float(sim.output_step if output_step is None else output_step)
    T = float(scenario.control.period)
    robots = tuple(r.name for r in scenario.robots)
    r = np.array([s.wheel_radius for s in scenario.robots], dtype=float)
    b = np.array([s.half_axle for s in scenario.robots], dtype=float)
    x, y, th = (np.array([s.pose[k] for s in scenario.robots], dtype=float) for k in range(3))
    controller.start(x, y, th)
    ref = reference_at(scenario)
    t0 = time.perf_counter()
    poses, wheels, fault = [(x, y, th)], [], None
    for k in range(sample_count(t_final, T)):
        t = k * T
        try:
            with np.errstate(all="ignore"):
                wr, wl = controller.step(t, x, y, th, ref(t))
            wr, wl = np.asarray(wr, dtype=float), np.asarray(wl, dtype=float)
            bad = ~(np.isfinite(wr) & np.isfinite(wl))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ControllerFault(robots[i], Cause.NON_FINITE,
                                      f"robot {robots[i]} at t = {t:.6g} s: {controller.name} "
                                      "gave a wheel speed that is not finite")
        except ControllerFault as exc:
            fault = Fault(t, exc.robot, exc.cause, exc.message)
            break
        wheels.append((wr, wl))
        x, y, th = exact_arc(x, y, th, wr, wl, r, b, T)
        poses.append((x, y, th))
    if not wheels:
        raise BaselineRefused(f"(initial state): {fault.message}")
    t_all = output_times(t_final, step)
    if fault is not None:
        t_all = t_all[t_all <= fault.t * (1 + 1e-12) + 1e-12]
    K = len(wheels)
    k_of = np.minimum(np.floor(t_all / T + 1e-9).astype(int), K - 1)
    tau = t_all - k_of * T
    P = np.array(poses[:K])            # (K, 3, N): the pose at each sample
    W = np.array(wheels)               # (K, 2, N): what it held
    X, Y, TH = exact_arc(P[k_of, 0].T, P[k_of, 1].T, P[k_of, 2].T, W[k_of, 0].T, W[k_of, 1].T,
                         r[:, None], b[:, None], tau[None, :])
    refs = np.array([ref(t) for t in t_all]).reshape(-1, 12)
    loop = time.perf_counter() - t0
    return Trajectory(t_all, robots, X, Y, TH, W[k_of, 0].T.copy(), W[k_of, 1].T.copy(),
                      refs[:, 0], refs[:, 1], refs[:, 4], fault, K, loop, controller.facts())
