"""Live: the sampled controller of a scenario on robots, one sample at a time.

``formation-sim live SCENARIO`` runs this library's sampled controller on
robots that report their pose (``/<robot>/odom``) and take a velocity
command (``/<robot>/cmd_vel``) over ROS 2 (docs/live.md). This module is
the part without ROS: the ``[live]`` table, the checks before anything is
sent, and the two loops that turn measured poses into commands. The ROS 2
node around them is :mod:`formation.live_ros`, the stand-in robots
:mod:`formation.live_fake`.

**The same controller step as the sampled engine.** Each sample is
:meth:`formation.engines.sampled.SampledFormation.controller_step` on the
measured poses (the wheel scaling, the safety filter, the estimator, all of
it), then :meth:`~formation.engines.sampled.SampledFormation.advance_controller`
moves the controller's own states (zeta, a_hat, d_hat) over the period.
Only the plant is outside. The sensor is noise-free: the odometry carries
whatever noise the robots have (``fake-robots --noise`` adds the
scenario's ``[noise]`` to what it publishes, so a live run then reads what
the sampled engine's sensor reads).

- :class:`CentralLoop`: one controller for every robot (the default).
- :class:`RobotLoop`: one robot's controller (``live --robot NAME``): it
  sends its own m_i and s_bar_i (:meth:`RobotLoop.send`), then runs the law
  on what it heard of the others (:class:`HeardLink`). Robot i's row of the
  sampled step reads only its own pose, its own states and what it hears
  (the m_j of its in-neighbours in L + U; with the safety filter, the
  s_bar_j of every robot, since the filter sees robots, not graph edges),
  so the rows of the other robots, computed from their initial states, are
  never used.

The wheel speeds become ``(v, omega)`` by :func:`blocks.robot.body_velocity`.

Examples
--------
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["control"] = {"rate": 50.0}
>>> sc = parse_scenario(doc, source="s.toml")
>>> loop = CentralLoop(build_live_engine(sc))
>>> v, omega = loop.commands(loop.sample(0, loop.initial_poses()))
>>> v.shape, loop.k
((2,), 1)
>>> live_refusal(default_scenario(), "paper.toml")
'paper.toml: live: needs a sampled scenario ([control] rate): the controller runs at a rate'
"""

import math
from dataclasses import dataclass

import numpy as np

from blocks.numerics import ARRAYS, unwrap
from blocks.robot import body_velocity
from graphs.reader import did_you_mean, read_toml
from graphs.scenario import ScenarioError, parse_scenario
from graphs.specs import NoiseSpec

__all__ = ["CMD_VEL_KINDS", "LIVE_KEYS", "TIMEOUT_PERIODS", "LiveSettings", "parse_live",
           "load_live", "live_refusal", "build_live_engine", "needed_robots", "listeners",
           "HeardLink", "CentralLoop", "RobotLoop", "percentiles", "LoopStats", "live_result",
           "samples_table"]

#: ``[live] cmd_vel``: ``geometry_msgs/Twist`` or ``geometry_msgs/TwistStamped``.
CMD_VEL_KINDS = ("twist", "twist_stamped")
#: The keys of ``[live]``.
LIVE_KEYS = ("cmd_vel", "namespace", "odom_timeout")
#: ``odom_timeout`` by default: this many control periods.
TIMEOUT_PERIODS = 5


@dataclass(frozen=True)
class LiveSettings:
    """The ``[live]`` table: how the controller meets the robots.

    ``cmd_vel``: one of :data:`CMD_VEL_KINDS`; ``namespace``: a prefix of
    every topic (``"fleet"`` gives ``/fleet/r1/odom``), ``""`` for none;
    ``odom_timeout`` (s): odometry older than this stops every robot, None
    for :data:`TIMEOUT_PERIODS` periods.

    Examples
    --------
    >>> s = LiveSettings(namespace="fleet")
    >>> s.topic("r1", "odom"), s.timeout(0.02)
    ('/fleet/r1/odom', 0.1)
    >>> LiveSettings().topic("r1", "cmd_vel")
    '/r1/cmd_vel'
    """

    cmd_vel: str = "twist"
    namespace: str = ""
    odom_timeout: float = None

    def timeout(self, period):
        """``odom_timeout`` (s), or :data:`TIMEOUT_PERIODS` periods of ``period``."""
        return TIMEOUT_PERIODS * period if self.odom_timeout is None else self.odom_timeout

    def topic(self, robot, leaf):
        """The absolute topic ``/<namespace>/<robot>/<leaf>``."""
        ns = self.namespace.strip("/")
        return "/" + "/".join(p for p in (ns, robot, leaf) if p)


def parse_live(table, source="<scenario>"):
    """``[live]`` as :class:`LiveSettings`; a bad key or value is a one-line
    :class:`graphs.scenario.ScenarioError` naming ``live.<key>``.

    Examples
    --------
    >>> parse_live({"cmd_vel": "twist_stamped", "odom_timeout": 0.5}).cmd_vel
    'twist_stamped'
    >>> parse_live({"odom_timout": 0.5}, "s.toml")
    Traceback (most recent call last):
    ...
    graphs.scenario.ScenarioError: s.toml: live.odom_timout: unknown key (allowed: cmd_vel, namespace, odom_timeout); did you mean `odom_timeout`?
    """
    if table is None:
        return LiveSettings()
    if not isinstance(table, dict):
        raise ScenarioError(source, "live", f"must be a table, got {type(table).__name__}")
    for key in table:
        if key not in LIVE_KEYS:
            raise ScenarioError(source, f"live.{key}", f"unknown key (allowed: "
                                f"{', '.join(LIVE_KEYS)})" + did_you_mean(key, LIVE_KEYS))
    kind = table.get("cmd_vel", "twist")
    if kind not in CMD_VEL_KINDS:
        raise ScenarioError(source, "live.cmd_vel",
                            f"must be one of {', '.join(map(repr, CMD_VEL_KINDS))}, got {kind!r}")
    ns = table.get("namespace", "")
    if not isinstance(ns, str):
        raise ScenarioError(source, "live.namespace", f"must be a string, got {ns!r}")
    timeout = table.get("odom_timeout")
    if timeout is not None:
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) \
                or not (math.isfinite(timeout) and timeout > 0):
            raise ScenarioError(source, "live.odom_timeout",
                                f"must be a number of seconds > 0, got {timeout!r}")
        timeout = float(timeout)
    return LiveSettings(cmd_vel=kind, namespace=ns, odom_timeout=timeout)


def load_live(path):
    """A scenario file with its ``[live]`` table: ``(scenario, settings)``.

    ``[live]`` is read here; the rest of the file is read and checked as
    ``formation-sim run`` reads it (:func:`graphs.scenario.parse_scenario`).
    """
    doc = read_toml(path)
    settings = parse_live(doc.pop("live", None), str(path))
    return parse_scenario(doc, source=str(path)), settings


def live_refusal(scenario, source, robot=None, verb="live"):
    """Why ``scenario`` cannot run live (one line), or None: it must be sampled, and
    ``robot`` (``--robot``) one of its robots."""
    if scenario.control.rate is None:
        return (f"{source}: {verb}: needs a sampled scenario ([control] rate): the controller "
                "runs at a rate")
    names = [r.name for r in scenario.robots]
    if robot is not None and robot not in names:
        return (f"{source}: --robot: {robot!r} is not a robot of the scenario (robots: "
                f"{', '.join(names)})")
    return None


def build_live_engine(scenario):
    """The sampled loop whose controller runs live: the scenario's, with a noise-free
    sensor (the robots' odometry carries their own noise)."""
    from .engines import build_system

    return build_system("fused", None, scenario.replace(noise=NoiseSpec()))


def needed_robots(layout, i):
    """Robot indices whose state robot ``i``'s controller reads: its in-neighbours in L + U,
    and with the safety filter every other robot (it sees robots, not graph edges).

    Examples
    --------
    >>> from graphs.builder import prepare
    >>> from formation.engines.layout import formation_layout
    >>> lay = formation_layout(*prepare())     # leader -> r1 -> r2
    >>> needed_robots(lay, 0), needed_robots(lay, 1)
    ([], [0])
    """
    if layout.geometry is not None:
        return [j for j in range(layout.n) if j != i]
    return sorted({j for j, _ in layout.lu_rows[i] if j != i})


def listeners(layout, i):
    """Robot indices that read robot ``i``'s state (the converse of :func:`needed_robots`)."""
    return [j for j in range(layout.n) if j != i and i in needed_robots(layout, j)]


class _Poses:
    """The measured poses in the state vector: headings unwrapped against the last ones."""

    def __init__(self, eng):
        ix = eng.layout.index
        self.ix = (ix["x"], ix["y"], ix["theta"])

    def put(self, X, poses):
        """``X`` (a copy) with ``poses`` ((robots, 3) or (3,) for the one robot of ``ix``)."""
        X = X.copy()
        P = np.asarray(poses, dtype=float)
        ix, iy, it = self.ix
        X[ix], X[iy] = P[..., 0], P[..., 1]
        X[it] = unwrap(P[..., 2], X[it], ARRAYS)  # the yaw is wrapped; theta is not
        return X


class CentralLoop:
    """Every robot's controller, fed measured poses sample by sample.

    ``sample(k, poses)`` runs sample k on ``poses`` ((robots, 3): x, y, yaw
    in the engine's robot order, :attr:`names`) and returns its signals
    (len(SAMPLE_SIGNALS), robots); :meth:`commands` turns them into
    ``(v, omega)``. :meth:`record` gives what a run folder is made of.
    """

    def __init__(self, eng):
        self.eng = eng
        self.names = tuple(eng.layout.names)
        self.period = eng.period
        self.X = np.array(eng.x0, dtype=float)
        self._poses = _Poses(eng)
        from .engines.sampled import Link

        self.link = Link(eng.delay)
        self.k = 0
        self.states, self.signals, self.ks = [], [], []
        lay = eng.layout
        self._r = np.array([g.r for g in (r.gains for r in lay.robots)])
        self._b = np.array([g.b for g in (r.gains for r in lay.robots)])

    def warm_up(self):
        """Run the controller once on the initial state and forget it: the first call of a
        kernel costs more than the others (imports, caches), and sample 0 is due on time."""
        from .engines.sampled import Link

        eng = self.eng
        eng.exchanged(0, eng.x0)
        eng.controller_step(0, np.array(eng.x0, dtype=float), Link(eng.delay))
        eng.cbf_seconds, eng.barrier_violations = 0.0, np.zeros(eng.n, dtype=int)

    def initial_poses(self):
        """The scenario's initial poses, (robots, 3)."""
        ix, iy, it = self._poses.ix
        return np.stack([self.eng.x0[ix], self.eng.x0[iy], self.eng.x0[it]], axis=1)

    def sample(self, k, poses):
        """Sample ``k`` (the next one, :attr:`k`) on the measured ``poses``: its signals."""
        self._check(k)
        X = self._poses.put(self.X, poses)
        return self._step(k, X)

    #: The first sample may be any k (a distributed node joins a running formation there).
    joins_late = False

    def _check(self, k):
        if self.joins_late and not self.signals:
            self.k = k
        if k != self.k:
            raise ValueError(f"sample {k}: the next sample is {self.k}")

    def _step(self, k, X):
        eng = self.eng
        sig = eng.controller_step(k, X, self.link)
        self.states.append(X)
        self.signals.append(sig)
        self.ks.append(k)
        self.X = eng.advance_controller(X, sig, self.period)
        self.k = k + 1
        return sig

    def retune(self, eng):
        """From the next sample on, the controller is ``eng``'s: the same robots and states,
        other gains (the Foxglove view's parameters)."""
        if tuple(eng.layout.names) != self.names or eng.nstates != self.eng.nstates:
            raise ValueError("retune: another formation (robots or states differ)")
        self.eng = eng

    def commands(self, sig):
        """``(v, omega)`` of every robot from a sample's signals: (2) of the held wheels."""
        from .engines.sample_step import SAMPLE_SIGNALS

        return body_velocity(sig[SAMPLE_SIGNALS.index("w_r")], sig[SAMPLE_SIGNALS.index("w_l")],
                             self._r, self._b)

    def faults(self, sig):
        """The fault codes of a sample's signals, per robot (0: none)."""
        from .engines.sample_step import SAMPLE_SIGNALS

        return np.asarray(sig[SAMPLE_SIGNALS.index("fault")])

    def record(self):
        """``(ts, X, Y)``: the sample times run, the states (nstates, K + 1: the measured
        poses and the controller's states at each sample, then the state after the last)
        and the outputs (noutputs, K) of
        :meth:`~formation.engines.sampled.SampledFormation.outputs_at_samples`."""
        eng = self.eng
        ts = np.array(self.ks, dtype=float) * self.period
        if not self.signals:
            return ts, np.array(self.X)[:, None], np.zeros((eng.noutputs, 0))
        X = np.column_stack(self.states + [self.X])
        S = np.stack(self.signals, axis=2)
        return ts, X, eng.outputs_at_samples(ts, X[:, :-1], S)


class HeardLink:
    """What one robot's controller hears, as the sampled step asks it of its link.

    Robot ``i`` knows its own m_i and s_bar_i (:meth:`own`, this sample's);
    ``received`` maps another robot's index to the ``(m_x, m_y, s_bar_x,
    s_bar_y)`` last received from it. Robots it has not heard keep the
    values of :meth:`own` (their rows of the step are not used).
    The sampled step reads it through ``heard`` (on arrays over robots) or
    ``hear`` (robot by robot on floats), never ``send``: the node sends.

    Examples
    --------
    >>> link = HeardLink(1)
    >>> link.own((np.array([1.0, 2.0]), np.array([0.0, 0.5]), np.zeros(2), np.zeros(2)))
    >>> link.received[0] = (7.0, 8.0, 0.0, 0.0)
    >>> [v.tolist() for v in link.heard(3)[:2]]
    [[7.0, 2.0], [8.0, 0.5]]
    >>> link.hear(3, ([9.0, 2.5], [9.0, 0.25]))     # floats: robot 1's own m is kept
    ([7.0, 2.5], [8.0, 0.25])
    """

    def __init__(self, i):
        self.i = i
        self.received = {}
        self._own = None

    def own(self, sent):
        """This sample's ``(m_x, m_y, s_bar_x, s_bar_y)`` of every robot (arrays): the robot's
        own entries, and a filler for robots never heard."""
        self._own = tuple(np.array(v, dtype=float) for v in sent)

    def heard(self, k):
        out = tuple(v.copy() for v in self._own)
        for j, vals in self.received.items():
            for arr, val in zip(out, vals):
                arr[j] = val
        return out

    def hear(self, k, own):
        hx, hy = list(own[0]), list(own[1])
        for j, vals in self.received.items():
            hx[j], hy[j] = vals[0], vals[1]
        return hx, hy

    def send(self, k, m):
        """Nothing: the node publishes its robot's state itself."""

    def receive(self, k, hx, hy, x, layout, *s_bar):
        """None: what arrived is what the network delivered (no simulated radio)."""
        return None

    def kernel_inputs(self, k, x, layout):
        return None


class RobotLoop(CentralLoop):
    """One robot's controller (``live --robot``): sample by sample, in two halves.

    :meth:`send` takes the robot's measured pose at sample k and returns
    what it sends, ``(m_x, m_y, s_bar_x, s_bar_y)``; :meth:`sample` then
    runs the law on what was heard (``{robot index: (m_x, m_y, s_bar_x,
    s_bar_y)}``) and returns the signals (len(SAMPLE_SIGNALS), robots), of
    which only column :attr:`i` is this robot's. The other robots' states
    stay at their initial values: their rows are never used.
    """

    joins_late = True

    def __init__(self, eng, robot):
        super().__init__(eng)
        self.robot = robot
        self.i = self.names.index(robot)
        self.heard_link = HeardLink(self.i)
        self.link = self.heard_link
        lay = eng.layout
        self.needs = needed_robots(lay, self.i)
        slots = lay.robots[self.i]
        own = list(range(slots.x, slots.x + 4))
        if slots.estimate is not None:
            own += list(range(slots.estimate, slots.estimate + 4))
        self._own = np.array(own)
        self._pending = None
        ix, iy, it = self._poses.ix
        self._poses.ix = (ix[self.i], iy[self.i], it[self.i])

    def _with_own(self, X):
        """The initial state with this robot's entries of ``X``."""
        out = np.array(self.eng.x0, dtype=float)
        out[self._own] = X[self._own]
        return out

    def send(self, k, pose):
        """Sample ``k``'s first half: the robot's own ``(m_x, m_y, s_bar_x, s_bar_y)`` from its
        measured ``pose`` (x, y, yaw). The first sample may be any k (a node that starts late
        joins the running formation there, from its initial states)."""
        self._check(k)
        X = self._with_own(self._poses.put(self.X, pose))
        sent = self.eng.exchanged(k, X)
        self.heard_link.own(sent)
        self._pending = (k, X)
        return tuple(float(v[self.i]) for v in sent)

    def heard_point(self, j):
        """The s_bar last heard from robot index ``j``, or None."""
        vals = self.heard_link.received.get(j)
        return None if vals is None else (vals[2], vals[3])

    def sample(self, k, heard):
        """Sample ``k``'s second half: the law on ``heard`` (what arrived from the robots of
        :attr:`needs`); the signals of the step."""
        if self._pending is None or self._pending[0] != k:
            raise ValueError(f"sample {k}: send() first")
        _, X = self._pending
        self._pending = None
        self.heard_link.received = {j: heard[j] for j in self.needs if j in heard}
        sig = self._step(k, X)
        self.X = self._with_own(self.X)
        return sig


def percentiles(values, scale=1.0):
    """``{"p50", "p99", "max"}`` of ``values`` times ``scale``; None for none.

    Examples
    --------
    >>> {k: round(v, 9) for k, v in percentiles([1.0, 2.0, 3.0, 4.0], scale=1000.0).items()}
    {'p50': 2500.0, 'p99': 3970.0, 'max': 4000.0, 'n': 4}
    >>> percentiles([]) is None
    True
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return None
    p50, p99 = np.percentile(v, [50, 99])
    return {"p50": float(p50 * scale), "p99": float(p99 * scale), "max": float(v.max() * scale),
            "n": int(v.size)}


class LoopStats:
    """The real-time statistics of a live run.

    Per sample: ``deadline`` (when it was due), ``start`` (when it began),
    ``sent`` (when its commands were published), all on one clock (s), and
    per robot the age of the odometry used (``ages``: now minus the time
    it arrived) and its stamp age (now minus its header stamp: meaningful
    when the robots' clocks are synchronised with this one).

    :meth:`summary` gives, in milliseconds, the period jitter
    ``|start_k - start_(k-1) - T|``, the lateness ``start - deadline``,
    the compute time ``sent - start`` and the ages, each as p50, p99 and
    max, and ``late_commands``: the samples whose commands went out more
    than one period after they were due.

    Examples
    --------
    >>> st = LoopStats(0.02, ["r1"])
    >>> for k, jitter in enumerate([0.0, 0.001, 0.0, 0.03]):
    ...     t = 0.02 * k + jitter
    ...     st.add(0.02 * k, t, t + 0.0005, {"r1": 0.004}, {"r1": 0.005})
    >>> s = st.summary()
    >>> s["samples"], s["late_commands"], round(s["jitter_ms"]["max"], 9)
    (4, 1, 30.0)
    >>> sorted(st.summary(lockstep=True))
    ['compute_ms', 'interval_ms', 'period_ms', 'samples']
    """

    def __init__(self, period, robots):
        self.period = float(period)
        self.robots = list(robots)
        self.deadline, self.start, self.sent = [], [], []
        self.ages = {r: [] for r in self.robots}
        self.stamp_ages = {r: [] for r in self.robots}

    def add(self, deadline, start, sent, ages, stamp_ages=None):
        self.deadline.append(deadline)
        self.start.append(start)
        self.sent.append(sent)
        for r, a in ages.items():
            self.ages[r].append(a)
        for r, a in (stamp_ages or {}).items():
            self.stamp_ages[r].append(a)

    def summary(self, lockstep=False):
        """The statistics as a dict (milliseconds), what ``metrics.json`` holds under ``live``.

        In lockstep nothing is due at a time: only the compute time and the
        interval between samples (``interval_ms``: the rate reached) are given.
        """
        start, dl, sent = (np.asarray(v, dtype=float) for v in (self.start, self.deadline,
                                                                self.sent))
        doc = {"samples": int(start.size), "period_ms": self.period * 1e3,
               "compute_ms": percentiles(sent - start, 1e3)}
        if lockstep:
            doc["interval_ms"] = percentiles(np.diff(start), 1e3)
            return doc
        doc.update({
            "jitter_ms": percentiles(np.abs(np.diff(start) - self.period), 1e3),
            "lateness_ms": percentiles(start - dl, 1e3),
            "late_commands": int(np.count_nonzero(sent - dl > self.period)),
            "odom_age_ms": {r: percentiles(v, 1e3) for r, v in self.ages.items()},
            "stamp_age_ms": {r: percentiles(v, 1e3) for r, v in self.stamp_ages.items() if v},
        })
        return doc

def live_result(loop, wall_seconds, t_final, *, complete, mode):
    """The :class:`formation.simulate.SimulationResult` of a live run, at its sample times.

    Rows are the samples run (``trajectory.csv`` of ``--out``): the poses
    as measured, and what the controller computed from them. A fault at the
    last sample is the run's fault, as in :func:`formation.simulate.sampled_result`.
    ``t_final`` is the horizon asked for; ``complete`` whether the run got
    there (False for a run stopped early, whatever stopped it). None when
    no sample was run.
    """
    import time

    from .simulate import sampled_result

    ts, X, Y = loop.record()
    if ts.size == 0:
        return None
    kf = ts.size - 1 if loop.faults(loop.signals[-1]).any() else None
    res = sampled_result(loop.eng, float(ts[-1]), loop.period, X, Y, kf,
                         time.perf_counter() - wall_seconds, extra={"plant": "live"})
    res.t_final = float(t_final)
    res.complete = bool(complete and res.fault is None)
    res.method = f"live at {1 / loop.period:g} Hz ({mode})"
    return res


def samples_table(loop):
    """``(names, data)`` of ``live_samples.csv``: per sample k and t, then per robot (the
    loop's robot alone for a :class:`RobotLoop`) the pose the controller read (x, y,
    theta: the yaw unwrapped) and the twist it sent (v, omega)."""
    ts, X, _ = loop.record()
    K, n = ts.size, len(loop.names)
    cmds = [loop.commands(s) for s in loop.signals]
    V = np.array([c[0] for c in cmds], dtype=float).reshape(K, n)
    W = np.array([c[1] for c in cmds], dtype=float).reshape(K, n)
    ix = loop.eng.layout.index
    names, cols = ["k", "t"], [np.array(loop.ks, dtype=float), ts]
    for i, r in enumerate(loop.names):
        if isinstance(loop, RobotLoop) and r != loop.robot:
            continue
        names += [f"{r}.{c}" for c in ("x", "y", "theta", "v", "omega")]
        cols += [X[ix["x"][i], :K], X[ix["y"][i], :K], X[ix["theta"][i], :K], V[:, i], W[:, i]]
    return names, np.column_stack(cols)
