"""The ROS 2 node of ``formation-sim live``: odometry in, velocity commands out.

The adapter between ROS 2 (``rclpy``: the ``[ros]`` extra's wheels on
Linux x86_64, or a system ROS 2) and the loops of :mod:`formation.live`.
It converts and schedules; the controller is the sampled engine's.

- **In:** ``/<ns>/<robot>/odom`` (``nav_msgs/Odometry``): x, y and the
  yaw of the quaternion, and the time the message arrived.
- **Out:** ``/<ns>/<robot>/cmd_vel``: ``geometry_msgs/Twist`` (or
  ``TwistStamped``, stamped with the sample's time) with ``linear.x = v``
  and ``angular.z = omega`` (:func:`blocks.robot.body_velocity` of the
  held wheel speeds).
- **Between robots** (distributed, ``--robot``): ``/<ns>/<robot>/formation/state``
  (``geometry_msgs/PoseArray``, stamped with the sample's time: poses[0]
  is m_i, poses[1] is s_bar_i, z = 0, identity orientation).

Real time (the default): sample k is due at ``t0 + k T`` on this
machine's monotonic clock; it uses each robot's latest odometry and goes
out at once. A sample that starts late is run late (never skipped, never
bunched: the next one is due on the grid again); falling behind by more
than ``odom_timeout`` stops the run. Lockstep (``--lockstep``): sample k
waits for every robot's odometry stamped k T (``fake-robots --lockstep``
stamps its odometry from t = 0), so a run is deterministic.

Whatever ends a run, every robot this node commands gets a zero twist:
the end of the horizon, SIGINT or SIGTERM (rclpy's own signal handling is
off, so the zero can still go out), odometry older than ``odom_timeout``
(**stale**: the robot is named), a controller fault, or a controller that
cannot keep up. It never commands from stale odometry.
"""

import math
import os
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .refusal import MissingExtra, require

__all__ = ["ROS_HINT", "load_rclpy", "topic_refusal", "yaw_of", "quaternion_of", "stamp_of",
           "seconds_of", "sample_of", "Stop", "Session", "run_central", "run_robot",
           "LOCKSTEP_TIMEOUT"]

#: How to get rclpy, for the refusal when it is missing.
ROS_HINT = ("pip install 'formation-tf[ros]' (rclpy wheels, Linux x86_64) or source a system "
            "ROS 2 (Humble or later) before running")
#: s: in lockstep, the wait for a sample's odometry (or state) before the run stops, at least.
LOCKSTEP_TIMEOUT = 10.0


def load_rclpy(what="formation-sim live"):
    """``rclpy`` with the message packages, or :class:`formation.refusal.MissingExtra`
    naming the ``[ros]`` extra and the system-ROS alternative."""
    try:
        rclpy = require("rclpy", "ros", what)
        require("geometry_msgs.msg", "ros", what)
        require("nav_msgs.msg", "ros", what)
    except MissingExtra as exc:
        raise MissingExtra(f"{what} needs rclpy: {ROS_HINT}") from exc
    return rclpy


def topic_refusal(settings, names, source, leaves=("odom", "cmd_vel", "formation/state")):
    """Why a topic of these robots would be refused by ROS 2 (one line), or None."""
    load_rclpy()
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    for r in names:
        for leaf in leaves:
            name = settings.topic(r, leaf)
            try:
                validate_full_topic_name(name)
            except InvalidTopicNameException as exc:
                why = str(exc).splitlines()[0].split(": ", 1)[-1]
                key = "live.namespace" if settings.namespace else "robots.name"
                return f"{source}: {key}: topic {name!r} is not a ROS 2 topic name: {why}"
    return None


def yaw_of(q):
    """The yaw of a quaternion (x, y, z, w attributes), in (-pi, pi].

    Examples
    --------
    >>> from types import SimpleNamespace as Q
    >>> x, y, z, w = quaternion_of(2.5)
    >>> round(yaw_of(Q(x=x, y=y, z=z, w=w)), 12)
    2.5
    """
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion_of(yaw):
    """``(x, y, z, w)`` of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def stamp_of(seconds):
    """A ``builtin_interfaces/Time`` of ``seconds`` (to the nanosecond)."""
    from builtin_interfaces.msg import Time

    sec, nsec = divmod(int(round(seconds * 1e9)), 10 ** 9)
    return Time(sec=int(sec), nanosec=int(nsec))


def seconds_of(stamp):
    """A ``builtin_interfaces/Time`` in seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def sample_of(stamp, period):
    """The sample index k of a lockstep stamp ``k T`` (from t = 0).

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> sample_of(S(sec=4, nanosec=980000000), 0.02)
    249
    """
    return int(round((stamp.sec * 10 ** 9 + stamp.nanosec) / (period * 1e9)))


@dataclass
class Stop:
    """Why a live run ended: ``reason`` (``complete``, ``signal``, ``stale``, ``fault``,
    ``behind``, ``no_data``), the ``robot`` concerned (or None), the sample ``k`` and a
    one-line ``message``. :attr:`code` is the exit code: 0 for ``complete`` and
    ``signal`` (the operator stopped it), 3 otherwise."""

    reason: str
    message: str
    robot: object = None
    k: int = 0

    @property
    def code(self):
        return 0 if self.reason in ("complete", "signal") else 3

    def to_dict(self):
        return {"reason": self.reason, "robot": self.robot, "sample": self.k,
                "message": self.message}


def _log_dir():
    """ROS 2 writes its logs to ``$ROS_LOG_DIR`` or ``~/.ros/log``: a writable one, or a
    temporary folder (rclpy cannot start without one).

    The temporary folder is the process's own, made by :func:`tempfile.mkdtemp`
    (mode 0700, a name nobody can guess): never a fixed name in the shared
    temporary folder, where another user could have put a symbolic link first.
    It is set as ``$ROS_LOG_DIR``, so the process makes one at most.
    """
    if os.environ.get("ROS_LOG_DIR"):
        return
    home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    probe = home
    while probe and not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not (os.environ.get("HOME") and probe and os.access(probe, os.W_OK)):
        os.environ["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="formation-ros-log-")


class Session:
    """rclpy in a context of its own, with one node and its executor.

    rclpy's own signal handlers are off: SIGINT and SIGTERM set
    :attr:`stopped` (the signal's name) and the loops end themselves,
    after their zero twists (docs/live.md). The previous handlers come
    back at :meth:`close`. A session opened outside the main thread
    installs no handler (Python allows none there): whoever runs it stops
    it by setting :attr:`stopped`.
    """

    def __init__(self, name, domain_id=None):
        rclpy = load_rclpy()
        _log_dir()
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.stopped = None
        self._old = {}
        if threading.current_thread() is threading.main_thread():  # else the caller's to stop
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._on_signal)
        self.context = Context()
        kw = {} if domain_id is None else {"domain_id": int(domain_id)}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kw)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._publishers = []

    def _on_signal(self, signum, frame):
        self.stopped = signal.Signals(signum).name

    def publisher(self, kind, topic, qos):
        pub = self.node.create_publisher(kind, topic, qos)
        self._publishers.append(pub)
        return pub

    def spin(self, timeout):
        """Handle what has arrived, waiting at most ``timeout`` s for something."""
        self.executor.spin_once(timeout_sec=max(0.0, float(timeout)))

    def drain(self, counter, limit=10000):
        """Handle everything that has already arrived (``counter()`` counts what was handled)."""
        for _ in range(limit):
            before = counter()
            self.spin(0.0)
            if counter() == before:
                return

    def wait_for(self, ready, timeout, what):
        """Spin until ``ready()`` or a signal; None, ``"signal"``, or ``what`` on timeout."""
        end = time.monotonic() + timeout
        while not ready():
            if self.stopped:
                return "signal"
            if time.monotonic() > end:
                return what
            self.spin(0.02)
        return None

    def close(self, acked=0.5):
        """Let what was published be acknowledged (``acked`` s at most in all: a dead peer
        still counts as matched for a while and never acknowledges), then shut rclpy down."""
        from rclpy.duration import Duration

        end = time.monotonic() + acked
        for pub in self._publishers:
            left = end - time.monotonic()
            if left <= 0:
                break
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # a publisher of a context already gone: nothing to wait for
                pass
        try:
            self.node.destroy_node()
            self.rclpy.shutdown(context=self.context)
        finally:
            for s, h in self._old.items():
                signal.signal(s, h)


def _qos(reliable, depth):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT)


class _Odometry:
    """Each robot's odometry as it arrives: the latest, and in lockstep by sample index."""

    def __init__(self, session, settings, names, period, lockstep):
        from nav_msgs.msg import Odometry

        self.period, self.lockstep = period, lockstep
        self.latest = {r: None for r in names}  # (pose, stamp seconds, arrival monotonic)
        self.by_sample = {r: {} for r in names}
        self.count = 0
        self.topics = {r: settings.topic(r, "odom") for r in names}
        qos = _qos(True, 100) if lockstep else _qos(False, 5)  # best effort takes any publisher
        self.subs = [session.node.create_subscription(
            Odometry, self.topics[r], (lambda msg, r=r: self._on(r, msg)), qos) for r in names]

    def _on(self, r, msg):
        p = msg.pose.pose
        pose = (float(p.position.x), float(p.position.y), yaw_of(p.orientation))
        self.latest[r] = (pose, seconds_of(msg.header.stamp), time.monotonic())
        self.count += 1
        if self.lockstep:
            self.by_sample[r][sample_of(msg.header.stamp, self.period)] = pose

    def missing(self):
        return [r for r, v in self.latest.items() if v is None]


class _Commands:
    """One ``cmd_vel`` publisher per robot."""

    def __init__(self, session, settings, names):
        from geometry_msgs.msg import Twist, TwistStamped

        self.stamped = settings.cmd_vel == "twist_stamped"
        self.kind = TwistStamped if self.stamped else Twist
        self.topics = {r: settings.topic(r, "cmd_vel") for r in names}
        self.pubs = {r: session.publisher(self.kind, self.topics[r], _qos(True, 10))
                     for r in names}
        self.clock = session.node.get_clock()

    def matched(self):
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def send(self, r, v, omega, stamp=None):
        msg = self.kind()
        tw = msg.twist if self.stamped else msg
        tw.linear.x, tw.angular.z = float(v), float(omega)
        if self.stamped:
            msg.header.stamp = self.clock.now().to_msg() if stamp is None else stamp_of(stamp)
            msg.header.frame_id = "base_link"
        self.pubs[r].publish(msg)

    def zero(self):
        for r in self.pubs:
            try:
                self.send(r, 0.0, 0.0)
            except Exception:  # the context died under us: nothing more can be sent
                pass


def _stale(latest, names, now, timeout):
    """The robot whose odometry is oldest, if older than ``timeout``: (name, age) or None."""
    ages = {r: now - latest[r][2] for r in names}
    r = max(names, key=ages.__getitem__)
    return (r, ages[r]) if ages[r] > timeout else None


def _fault_stop(loop, sig, k, only=None):
    """The controller's fault at sample k (of robot ``only``, or the first robot's)."""
    from .faults import first_fault

    codes = np.asarray(loop.faults(sig), dtype=float)
    names = list(loop.names)
    if only is not None:
        codes, names = codes[[only]], [names[only]]
    _, fault = first_fault([k * loop.period], codes[:, None], names)
    return Stop("fault", f"controller fault: {fault.message}; the run stops as formation-sim "
                "run does, zero twists sent", fault.robot, k)


@dataclass
class LiveOutcome:
    """What a live run leaves: its :class:`Stop`, the loop (its record), the statistics."""

    stop: Stop
    loop: object
    stats: object
    extra: dict = field(default_factory=dict)


def run_central(loop, settings, *, n_samples, lockstep=False, wait=30.0, domain_id=None,
                observer=None):
    """Drive every robot of a :class:`formation.live.CentralLoop` for ``n_samples`` samples.

    ``wait`` (s): how long to wait for the first odometry of every robot
    (and in lockstep for the robots' command subscribers). ``observer``,
    if given, is called as ``observer(k, loop, sig)`` after each sample's
    commands went out (the Foxglove view). Returns a :class:`LiveOutcome`.
    """
    from .live import LoopStats

    names, T = loop.names, loop.period
    timeout = settings.timeout(T)
    stats = LoopStats(T, names)
    loop.warm_up()
    ses = Session("formation_live", domain_id)
    cmds = None
    try:
        odom = _Odometry(ses, settings, names, T, lockstep)
        cmds = _Commands(ses, settings, names)
        stop = _start(ses, odom, cmds, names, wait, lockstep)
        if stop is None:
            stop = (_lockstep_central if lockstep else _realtime_central)(
                ses, loop, odom, cmds, stats, n_samples, timeout, observer)
    finally:
        if cmds is not None:
            cmds.zero()  # whatever ended the run: every robot stops
        ses.close()
    return LiveOutcome(stop, loop, stats)


def _start(ses, odom, cmds, names, wait, lockstep):
    """Wait for every robot's first odometry (and in lockstep its command subscriber)."""
    why = ses.wait_for(lambda: not odom.missing(), wait, "no_data")
    if why is None and lockstep:
        why = ses.wait_for(cmds.matched, wait, "no_subscriber")
    if why == "signal":
        return Stop("signal", f"stopped by {ses.stopped} before the first sample; zero twists "
                    "sent to every robot")
    if why == "no_data":
        miss = odom.missing()
        return Stop("no_data", f"no odometry from {', '.join(miss)} on "
                    f"{', '.join(odom.topics[r] for r in miss)} within {wait:g} s; nothing was "
                    "commanded (zero twists sent)", miss[0])
    if why == "no_subscriber":
        miss = [r for r, p in cmds.pubs.items() if p.get_subscription_count() == 0]
        return Stop("no_data", f"--lockstep: nobody subscribes to "
                    f"{', '.join(cmds.topics[r] for r in miss)} within {wait:g} s", miss[0])
    return None


def _realtime_central(ses, loop, odom, cmds, stats, n, timeout, observer):
    names, T = loop.names, loop.period
    t0 = time.monotonic()
    k = 0
    while k < n:
        if ses.stopped:
            return Stop("signal", f"stopped by {ses.stopped} at sample {k} (t = {k * T:g} s); "
                        "zero twists sent to every robot", None, k)
        due = t0 + k * T
        now = time.monotonic()
        if now < due:
            ses.spin(due - now)
            continue
        ses.drain(lambda: odom.count)  # the freshest odometry, not the oldest in the queue
        start, now = now, time.monotonic()
        stale = _stale(odom.latest, names, now, timeout)
        if stale:
            r, age = stale
            return Stop("stale", f"robot {r} went silent: its odometry ({odom.topics[r]}) is "
                        f"{age:.3g} s old at sample {k} (t = {k * T:g} s), odom_timeout "
                        f"{timeout:g} s; zero twists sent to every robot", r, k)
        if start - due > timeout:
            return Stop("behind", f"the controller fell {start - due:.3g} s behind its rate at "
                        f"sample {k} (more than odom_timeout {timeout:g} s): it cannot keep up; "
                        "zero twists sent to every robot", None, k)
        poses = np.array([odom.latest[r][0] for r in names])
        wall = time.time()
        ages = {r: now - odom.latest[r][2] for r in names}
        stamp_ages = {r: wall - odom.latest[r][1] for r in names}
        sig = loop.sample(k, poses)
        if loop.faults(sig).any():
            return _fault_stop(loop, sig, k)
        v, w = loop.commands(sig)
        for i, r in enumerate(names):
            cmds.send(r, v[i], w[i])
        stats.add(due, start, time.monotonic(), ages, stamp_ages)
        if observer is not None:
            observer(k, loop, sig)
        k += 1
    return Stop("complete", f"{n} samples at {1 / T:g} Hz", None, n)


def _lockstep_central(ses, loop, odom, cmds, stats, n, timeout, observer):
    names, T = loop.names, loop.period
    limit = max(timeout, LOCKSTEP_TIMEOUT)
    k, since = 0, time.monotonic()
    while k < n:
        if ses.stopped:
            return Stop("signal", f"stopped by {ses.stopped} at sample {k}; zero twists sent "
                        "to every robot", None, k)
        missing = [r for r in names if k not in odom.by_sample[r]]
        if missing:
            if time.monotonic() - since > limit:
                r = missing[0]
                return Stop("stale", f"robot {r} went silent: no odometry stamped for sample "
                            f"{k} (t = {k * T:g} s) on {odom.topics[r]} within {limit:g} s "
                            "(--lockstep); zero twists sent to every robot", r, k)
            ses.spin(0.05)
            continue
        now = time.monotonic()
        poses = np.array([odom.by_sample[r].pop(k) for r in names])
        for r in names:  # anything older is of no use now
            for old in [j for j in odom.by_sample[r] if j < k]:
                del odom.by_sample[r][old]
        ages = {r: now - odom.latest[r][2] for r in names}
        sig = loop.sample(k, poses)
        if loop.faults(sig).any():
            return _fault_stop(loop, sig, k)
        v, w = loop.commands(sig)
        for i, r in enumerate(names):
            cmds.send(r, v[i], w[i], stamp=k * T)
        stats.add(now, now, time.monotonic(), ages)
        if observer is not None:
            observer(k, loop, sig)
        k += 1
        since = time.monotonic()
    return Stop("complete", f"{n} samples in lockstep", None, n)


# ------------------------------------------------------------------ one robot (--robot)


class _States:
    """The other robots' ``formation/state`` as it arrives: latest and by sample."""

    def __init__(self, session, settings, names, period, lockstep, epoch=0.0):
        from geometry_msgs.msg import PoseArray

        self.period, self.lockstep, self.epoch = period, lockstep, epoch
        self.latest = {j: None for j in names}  # (values, k, arrival monotonic)
        self.by_sample = {j: {} for j in names}
        self.topics = {j: settings.topic(r, "formation/state") for j, r in names.items()}
        qos = _qos(True, 100) if lockstep else _qos(False, 5)
        self.subs = [session.node.create_subscription(
            PoseArray, self.topics[j], (lambda msg, j=j: self._on(j, msg)), qos) for j in names]

    def _on(self, j, msg):
        if len(msg.poses) < 2:
            return
        m, s = msg.poses[0].position, msg.poses[1].position
        vals = (float(m.x), float(m.y), float(s.x), float(s.y))
        k = int(round((seconds_of(msg.header.stamp) - self.epoch) / self.period)) \
            if self.epoch else sample_of(msg.header.stamp, self.period)
        self.latest[j] = (vals, k, time.monotonic())
        if self.lockstep:
            self.by_sample[j][k] = vals


def _state_message(kind, values, stamp, frame):
    msg = kind()
    msg.header.stamp = stamp_of(stamp)
    msg.header.frame_id = frame
    from geometry_msgs.msg import Pose

    for x, y in ((values[0], values[1]), (values[2], values[3])):
        p = Pose()
        p.position.x, p.position.y = float(x), float(y)
        msg.poses.append(p)
    return msg


def run_robot(loop, settings, *, n_samples, lockstep=False, start=None, wait=30.0,
              domain_id=None, observer=None):
    """Drive robot ``loop.robot`` of a :class:`formation.live.RobotLoop` for ``n_samples``.

    It publishes its state (m_i, s_bar_i) each sample and reads the
    others' (:attr:`formation.live.RobotLoop.needs`). In real time
    ``start`` is the ROS time (epoch seconds) of sample 0, the same for
    every node; the node publishes its state at each sample time, waits at
    most half a period for the others' of that sample and runs the law on
    the latest it has. Until it has heard every robot it needs, its robot
    gets zero twists. A robot whose state is older than ``odom_timeout``
    stops it, as stale odometry does.
    """
    from geometry_msgs.msg import PoseArray

    from .live import LoopStats, listeners

    r, i, T = loop.robot, loop.i, loop.period
    lay = loop.eng.layout
    names = {j: loop.names[j] for j in loop.needs}
    timeout = settings.timeout(T)
    stats = LoopStats(T, [r])
    loop.warm_up()
    ses = Session(f"formation_live_{r}", domain_id)
    cmds = None
    extra = {"needs": list(names.values()), "heard_lag": {n: [] for n in names.values()},
             "waiting_samples": 0}
    try:
        odom = _Odometry(ses, settings, [r], T, lockstep)
        cmds = _Commands(ses, settings, [r])
        states = _States(ses, settings, names, T, lockstep,
                         0.0 if lockstep or start is None else float(start))
        state_pub = ses.publisher(PoseArray, settings.topic(r, "formation/state"),
                                  _qos(True, 100 if lockstep else 10))
        n_listen = len(listeners(lay, i))
        stop = _start(ses, odom, cmds, [r], wait, lockstep)
        if stop is None and lockstep:
            why = ses.wait_for(lambda: state_pub.get_subscription_count() >= n_listen, wait,
                               "no_data")
            if why:
                stop = Stop("signal" if why == "signal" else "no_data",
                            f"--lockstep: {n_listen} robots read {r}'s state, "
                            f"{state_pub.get_subscription_count()} subscribed within {wait:g} s"
                            if why != "signal" else f"stopped by {ses.stopped}", r)
        if stop is None:
            args = (ses, loop, odom, cmds, states, state_pub, stats, n_samples, timeout, extra,
                    observer)
            stop = _lockstep_robot(*args) if lockstep else _realtime_robot(*args, start)
    finally:
        if cmds is not None:
            cmds.zero()
        ses.close()
    return LiveOutcome(stop, loop, stats, extra)


def _lockstep_robot(ses, loop, odom, cmds, states, state_pub, stats, n, timeout, extra,
                    observer):
    from geometry_msgs.msg import PoseArray

    r, T = loop.robot, loop.period
    limit = max(timeout, LOCKSTEP_TIMEOUT)
    k = 0
    while k < n:
        why = ses.wait_for(lambda: k in odom.by_sample[r], limit, "stale")
        if why:
            return _robot_stop(ses, why, f"robot {r} went silent: no odometry stamped for sample "
                               f"{k} on {odom.topics[r]} within {limit:g} s (--lockstep)", r, k)
        now = time.monotonic()
        pose = odom.by_sample[r].pop(k)
        sent = loop.send(k, pose)
        state_pub.publish(_state_message(PoseArray, sent, k * T, "world"))
        missing = lambda: [j for j in states.by_sample if k not in states.by_sample[j]]  # noqa
        why = ses.wait_for(lambda: not missing(), limit, "stale")
        if why:
            j = missing()[0] if why == "stale" else None
            return _robot_stop(ses, why, f"robot {_name(loop, j)} went silent: no state "
                               f"for sample {k} on {states.topics.get(j)} within {limit:g} s "
                               "(--lockstep)", _name(loop, j), k)
        heard = {j: states.by_sample[j].pop(k) for j in states.by_sample}
        sig = loop.sample(k, heard)
        if loop.faults(sig)[loop.i]:
            return _fault_stop_robot(loop, sig, k)
        v, w = loop.commands(sig)
        cmds.send(r, v[loop.i], w[loop.i], stamp=k * T)
        stats.add(now, now, time.monotonic(), {})
        if observer is not None:
            observer(k, loop, sig)
        k += 1
    return Stop("complete", f"{n} samples in lockstep", None, n)


def _name(loop, j):
    return None if j is None else loop.names[j]


def _robot_stop(ses, why, message, robot, k):
    if why == "signal":
        return Stop("signal", f"stopped by {ses.stopped} at sample {k}; zero twist sent", None, k)
    return Stop("stale", message + "; zero twist sent", robot, k)


def _fault_stop_robot(loop, sig, k):
    return _fault_stop(loop, sig, k, only=loop.i)


def _realtime_robot(ses, loop, odom, cmds, states, state_pub, stats, n, timeout, extra,
                    observer, start):
    from geometry_msgs.msg import PoseArray

    r, T = loop.robot, loop.period
    wall0 = time.time() if start is None else float(start)
    mono0 = time.monotonic() + (wall0 - time.time())  # sample 0 on the monotonic clock
    k = max(0, int(math.ceil((time.monotonic() - mono0) / T)))  # a node started late joins in
    if k >= n:
        return Stop("no_data", f"--start: sample 0 was {time.monotonic() - mono0:.3g} s ago, "
                    f"after the run's {n} samples: this node started too late", r, k)
    while k < n:
        if ses.stopped:
            return _robot_stop(ses, "signal", "", None, k)
        due = mono0 + k * T
        now = time.monotonic()
        if now < due:
            ses.spin(due - now)
            continue
        if now - due > timeout:
            return Stop("behind", f"the controller fell {now - due:.3g} s behind its rate at "
                        f"sample {k}: it cannot keep up; zero twist sent", None, k)
        ses.drain(lambda: odom.count)
        start, now = now, time.monotonic()
        stale = _stale(odom.latest, [r], now, timeout)
        if stale:
            return Stop("stale", f"robot {r} went silent: its odometry ({odom.topics[r]}) is "
                        f"{stale[1]:.3g} s old at sample {k}, odom_timeout {timeout:g} s; zero "
                        "twist sent", r, k)
        pose, stamp, arrived = odom.latest[r]
        sent = loop.send(k, pose)
        state_pub.publish(_state_message(PoseArray, sent, wall0 + k * T, "world"))
        # the others' state of this sample, for half a period at most
        end = due + 0.5 * T
        while any(v is None or v[1] < k for v in states.latest.values()) and \
                time.monotonic() < end and not ses.stopped:
            ses.spin(end - time.monotonic())
        unheard = [j for j, v in states.latest.items() if v is None]
        if unheard:  # not yet heard: the robot waits, still
            extra["waiting_samples"] += 1
            cmds.send(r, 0.0, 0.0)
            k += 1
            continue
        now2 = time.monotonic()
        old = [(j, now2 - v[2]) for j, v in states.latest.items() if now2 - v[2] > timeout]
        if old:
            j, age = old[0]
            return Stop("stale", f"robot {loop.names[j]} went silent: its state "
                        f"({states.topics[j]}) is {age:.3g} s old at sample {k}, odom_timeout "
                        f"{timeout:g} s; zero twist sent", loop.names[j], k)
        for j, v in states.latest.items():
            extra["heard_lag"][loop.names[j]].append(k - v[1])
        sig = loop.sample(k, {j: v[0] for j, v in states.latest.items()})
        if loop.faults(sig)[loop.i]:
            return _fault_stop_robot(loop, sig, k)
        v, w = loop.commands(sig)
        cmds.send(r, v[loop.i], w[loop.i])
        stats.add(due, start, time.monotonic(), {r: now - arrived}, {r: time.time() - stamp})
        if observer is not None:
            observer(k, loop, sig)
        k += 1
    return Stop("complete", f"{n} samples at {1 / T:g} Hz", None, n)
