"""``formation-sim fake-robots``: the scenario's robots as a ROS 2 node, for ``live``.

Each robot starts at its scenario pose, takes ``/<ns>/<robot>/cmd_vel``
(``Twist`` or ``TwistStamped``, ``[live] cmd_vel``) and moves along the
exact arc of the twist it holds (:func:`blocks.robot.exact_arc`, the
sampled engine's own plant, docs/departures.md §14), and publishes
``/<ns>/<robot>/odom`` (``nav_msgs/Odometry``: the pose, the held twist).

- **Real time** (default): odometry at the scenario's rate, stamped with
  this machine's ROS time; a twist is held from the moment it arrives
  until the next one (the arcs are cut at each arrival).
- **Lockstep** (``--lockstep``): odometry of sample k is stamped k T (from
  t = 0); the robots then wait for one twist per robot and move one
  period T along its arc. With ``live --lockstep`` a run is deterministic
  and equals ``formation-sim run`` of the scenario (the sampled engine).
- ``--noise``: the published pose is the true one plus the scenario's
  ``[noise]`` at sample k (:class:`blocks.sensor.NoiseTable`, the sampled
  engine's sensor), so a lockstep live run reads what the sampled
  engine's sensor reads. The robots themselves move without it.

It runs until SIGINT or SIGTERM (exit 0). No ``/tf``: the ROS 2 wheels
ship no ``tf2_msgs``; the odometry's ``child_frame_id`` names each robot's
frame (docs/live.md).
"""

import time

import numpy as np

from blocks.robot import exact_arc

from .live_ros import Session, _qos, quaternion_of, stamp_of

__all__ = ["twist_arc", "FakeRobots", "run_fake"]


def twist_arc(x, y, theta, v, omega, T):
    """The pose after T seconds at the twist ``(v, omega)``: the exact arc of (2).

    :func:`blocks.robot.exact_arc` of a robot with r = b = 1 driven at the
    wheel speeds ``v + omega`` and ``v - omega``, whose body velocity is
    ``(v, omega)`` (:func:`blocks.robot.body_velocity`). Floats or arrays.

    Examples
    --------
    >>> import math
    >>> x, y, th = twist_arc(0.0, 0.0, 0.0, 1.0, math.pi / 2, 1.0)   # a quarter circle
    >>> round(x, 12), round(y, 12), round(th, 12)
    (0.636619772368, 0.636619772368, 1.570796326795)
    """
    return exact_arc(x, y, theta, v + omega, v - omega, 1.0, 1.0, T)


class FakeRobots:
    """The robots' true poses and held twists, without ROS.

    :meth:`hold` gives robot i a new twist at time t (it first moves along
    the old one up to t), :meth:`advance` moves every robot up to a time,
    :meth:`measured` is what is published at sample k. Each robot keeps the
    time it was last moved to (:attr:`t`).

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> eng = S(layout=S(names=("a",), index={"x": [0], "y": [1], "theta": [2]}),
    ...         x0=np.array([0.0, 0.0, 0.0]))
    >>> fr = FakeRobots(eng)
    >>> fr.hold(0, 0.5, (2.0, 0.0)); fr.advance(1.5)
    >>> fr.pose.tolist(), fr.t.tolist()
    ([[2.0, 0.0, 0.0]], [1.5])
    """

    def __init__(self, eng, noise=False):
        lay = eng.layout
        self.names = tuple(lay.names)
        ix = lay.index
        self.pose = np.stack([eng.x0[ix["x"]], eng.x0[ix["y"]], eng.x0[ix["theta"]]], axis=1)
        self.twist = np.zeros((len(self.names), 2))
        self.noise = eng.noise_table if noise else None
        self.t = np.zeros(len(self.names))

    def advance(self, t, robots=None):
        """Move every robot (or those of ``robots``, indices) along its held twist up to time t."""
        sel = np.arange(len(self.names)) if robots is None else np.asarray(robots)
        P, W = self.pose[sel], self.twist[sel]
        x, y, th = twist_arc(P[:, 0], P[:, 1], P[:, 2], W[:, 0], W[:, 1], t - self.t[sel])
        self.pose[sel] = np.stack([x, y, th], axis=1)
        self.t[sel] = t

    def hold(self, i, t, twist):
        """Robot ``i`` takes ``twist`` (v, omega) at time t."""
        self.advance(t, [i])
        self.twist[i] = twist

    def measured(self, k):
        """The poses published at sample k: the true ones, plus sample k's noise."""
        return self.pose if self.noise is None else self.pose + self.noise[k]


def _odometry(kind, name, pose, twist, stamp, std):
    msg = kind()
    msg.header.stamp = stamp
    msg.header.frame_id = "odom"
    msg.child_frame_id = f"{name}/base_link"
    p = msg.pose.pose
    p.position.x, p.position.y = float(pose[0]), float(pose[1])
    q = quaternion_of(float(pose[2]))
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
    if std is not None:
        cov = [0.0] * 36
        cov[0], cov[7], cov[35] = (float(s) ** 2 for s in std)
        msg.pose.covariance = cov
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(twist[0]), float(twist[1])
    return msg


def run_fake(eng, settings, *, lockstep=False, noise=False, domain_id=None, on_ready=None):
    """Play the robots of ``eng`` (a sampled loop) until SIGINT or SIGTERM: the signal's name.

    ``on_ready(names)`` is called once the node is up (the CLI prints a line).
    """
    from geometry_msgs.msg import Twist, TwistStamped
    from nav_msgs.msg import Odometry

    fake = FakeRobots(eng, noise)
    T = eng.period
    names = fake.names
    n = len(names)
    std = eng.noise_table.pose_std if noise else None
    ses = Session("formation_fake_robots", domain_id)
    stamped = settings.cmd_vel == "twist_stamped"
    kind = TwistStamped if stamped else Twist
    depth = 100 if lockstep else 10
    pubs = [ses.publisher(Odometry, settings.topic(r, "odom"), _qos(True, depth)) for r in names]
    inbox = {i: [] for i in range(n)}  # lockstep: each robot's twists, in order
    t0 = time.monotonic()

    def on_cmd(i, msg):
        tw = msg.twist if stamped else msg
        w = (float(tw.linear.x), float(tw.angular.z))
        if lockstep:
            inbox[i].append(w)
        else:
            fake.hold(i, time.monotonic() - t0, w)

    for i, r in enumerate(names):
        ses.node.create_subscription(kind, settings.topic(r, "cmd_vel"),
                                     (lambda msg, i=i: on_cmd(i, msg)), _qos(True, depth))
    clock = ses.node.get_clock()
    try:
        if on_ready is not None:
            on_ready(names)
        k = 0
        if lockstep:  # nothing is published before someone listens: it would be lost
            while not ses.stopped and not all(p.get_subscription_count() > 0 for p in pubs):
                ses.spin(0.02)
        while not ses.stopped:
            if lockstep:
                P = fake.measured(k)
                for i, r in enumerate(names):
                    pubs[i].publish(_odometry(Odometry, r, P[i], fake.twist[i],
                                              stamp_of(k * T), std))
                while not ses.stopped and not all(inbox.values()):
                    ses.spin(0.05)
                if ses.stopped:
                    break
                fake.t[:] = 0.0  # each period from 0 to T exactly, as the sampled engine steps
                for i in range(n):  # one twist per robot, held over the period
                    fake.hold(i, 0.0, inbox[i].pop(0))
                fake.advance(T)
            else:
                due = t0 + k * T
                now = time.monotonic()
                if now < due:
                    ses.spin(due - now)
                    continue
                fake.advance(now - t0)
                stamp = clock.now().to_msg()
                P = fake.measured(k)
                for i, r in enumerate(names):
                    pubs[i].publish(_odometry(Odometry, r, P[i], fake.twist[i], stamp, std))
            k += 1
    finally:
        ses.close()
    return ses.stopped
