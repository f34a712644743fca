"""Differential-drive robot kinematics, equations (1)-(2).

    x_dot     = (r/2) (w_r + w_l) cos(theta)
    y_dot     = (r/2) (w_r + w_l) sin(theta)
    theta_dot = (r/(2b)) (w_r - w_l)

so ``v = r u1`` and ``omega = r u2 / b`` with ``u1 = (w_r + w_l)/2`` and
``u2 = (w_r - w_l)/2`` (docs/departures.md §4).

Signals
-------
states, outputs : ``x``, ``y``, ``theta``
inputs          : ``w_r``, ``w_l`` (wheel angular speeds, rad/s)
"""

import math

import numpy as np

from .numerics import FLOATS, namespace
from .transformer import _period as check_period, sinc_cosc, transformed_pose

__all__ = ["body_velocity", "wheels_for", "lookahead_point", "lookahead_inputs", "unicycle_rates", "exact_arc", "euler_step", "check_period", "robot_update", "robot_output", "wheel_speeds", "make_robot", "STATES", "INPUTS"]

STATES = ["x", "y", "theta"]
INPUTS = ["w_r", "w_l"]


def body_velocity(w_r, w_l, r, b):
    """(2): the forward speed and the turn rate ``(v, omega)`` from the wheel speeds.

    ``v = r (w_r + w_l)/2``, ``omega = r (w_r - w_l)/(2 b)``: what a simulator
    or a robot that takes ``(v, omega)`` commands is sent. Floats or arrays.

    Examples
    --------
    >>> body_velocity(3.0, 1.0, 0.25, 0.75)
    (0.5, 0.3333333333333333)
    """
    return 0.5 * r * (w_r + w_l), 0.5 * r / b * (w_r - w_l)


def wheels_for(v, omega, r, b):
    """The inverse of :func:`body_velocity`: ``(w_r, w_l)`` for a forward speed and turn rate.

    ``w_r = (v + b omega)/r``, ``w_l = (v - b omega)/r``. Floats or arrays.

    Examples
    --------
    >>> wheels_for(0.5, 1.0 / 3.0, 0.25, 0.75)
    (3.0, 1.0)
    >>> body_velocity(*wheels_for(-0.3, 2.0, 0.05, 0.15), 0.05, 0.15)  # round trip
    (-0.3, 2.0)
    """
    return (v + b * omega) / r, (v - b * omega) / r


def lookahead_point(x, y, theta, l, xp=None):
    """The look-ahead (near-identity) point ``p = s + l (cos theta, sin theta)``.

    The coordinate change (5) with the constant ``h = (l, 0, 0)``
    (:func:`blocks.transformer.transformed_pose`): the point a distance l
    ahead of the wheel axle, whose velocity the inputs (v, omega) set
    directly (:func:`lookahead_inputs`). The baselines of ``formation-sim
    compare`` steer it. Floats or arrays.

    Examples
    --------
    >>> px, py = lookahead_point(1.0, 2.0, math.pi / 2, 0.5)
    >>> round(px, 12), py
    (1.0, 2.5)
    """
    px, py, _ = transformed_pose(x, y, theta, l, 0.0, 0.0, xp)
    return px, py


def lookahead_inputs(nu_x, nu_y, theta, l, xp=None):
    """``(v, omega)`` that move the look-ahead point (:func:`lookahead_point`) at ``nu``.

    ``p_dot = v (cos, sin)(theta) + l omega (-sin, cos)(theta)``, an
    invertible map for l > 0, so ``v = cos theta nu_x + sin theta nu_y`` and
    ``omega = (-sin theta nu_x + cos theta nu_y)/l``. Floats or arrays.

    Examples
    --------
    >>> v, w = lookahead_inputs(0.0, 1.0, 0.0, 0.5)   # sideways: turn, no forward speed
    >>> v, w
    (0.0, 2.0)
    """
    xp = xp or namespace(nu_x, theta)
    c, s = xp.cos(theta), xp.sin(theta)
    return c * nu_x + s * nu_y, (c * nu_y - s * nu_x) / l


def unicycle_rates(theta, w_r, w_l, r, b, xp=None):
    """(2): ``(x_dot, y_dot, theta_dot)`` from the wheel speeds; floats or arrays.

    Examples
    --------
    >>> unicycle_rates(0.0, 2.0, 2.0, 0.25, 0.75)
    (0.5, 0.0, 0.0)
    """
    xp = xp or namespace(theta, w_r)
    v, omega = body_velocity(w_r, w_l, r, b)
    return v * xp.cos(theta), v * xp.sin(theta), omega


def exact_arc(x, y, theta, w_r, w_l, r, b, T, xp=None):
    """The pose after T seconds of constant wheel speeds: the exact arc of (2).

    With ``v = r (w_r + w_l)/2`` and ``omega = r (w_r - w_l)/(2 b)`` held
    (docs/departures.md §14)::

        theta+ = theta + omega T
        s+     = s + v T sinc(omega T / 2) (cos, sin)(theta + omega T / 2)

    which is ``x + (v/omega)(sin theta+ - sin theta)``, ``y - (v/omega)(cos
    theta+ - cos theta)`` written without the division, so straight motion
    (omega = 0) needs no special case. Floats or arrays.

    Examples
    --------
    >>> x, y, th = exact_arc(0.0, 0.0, 0.0, 4.0, 4.0, 0.25, 0.75, 2.0)   # straight at 1 m/s
    >>> (x, y, th)
    (2.0, 0.0, 0.0)
    >>> x, y, th = exact_arc(0.0, 0.0, 0.0, 1.0, -1.0, 0.5, 0.5, math.pi / 2)  # spin in place
    >>> round(x, 15), round(y, 15), round(th, 12)
    (0.0, 0.0, 1.570796326795)
    """
    xp = xp or namespace(x, theta, w_r)
    v = 0.5 * r * (w_r + w_l)
    half = 0.25 * r / b * (w_r - w_l) * T  # omega T / 2
    S = sinc_cosc(half, xp)[0]
    mid = theta + half
    step = v * T * S
    return x + step * xp.cos(mid), y + step * xp.sin(mid), theta + 2.0 * half


def euler_step(x, y, theta, w_r, w_l, r, b, T, xp=None):
    """The pose after one forward-Euler step of T seconds of (2): ``pose + T rates``.

    What a simulator that integrates (2) by Euler steps (ir-sim's ``diff``
    robot, :mod:`formation.irsim`) does with held wheel speeds; it leaves
    the exact arc (:func:`exact_arc`) by O((omega T)^2 v T) per step.
    Floats or arrays.

    Examples
    --------
    >>> euler_step(0.0, 0.0, 0.0, 4.0, 4.0, 0.25, 0.75, 2.0)   # straight at 1 m/s
    (2.0, 0.0, 0.0)
    >>> x, y, th = euler_step(1.0, 2.0, 0.5, 3.0, 1.0, 0.25, 0.75, 0.1)
    >>> x == 1.0 + 0.1 * 0.5 * math.cos(0.5), th == 0.5 + 0.1 * (0.25 / 0.75)
    (True, True)
    """
    xd, yd, thd = unicycle_rates(theta, w_r, w_l, r, b, xp)
    return x + T * xd, y + T * yd, theta + T * thd


def robot_update(t, x, u, params):
    """Right-hand side of (2) with ``params = {"r": ..., "b": ...}``.

    Examples
    --------
    >>> robot_update(0.0, [0.0, 0.0, 0.0], [2.0, 2.0], {"r": 0.25, "b": 0.75})
    array([0.5, 0. , 0. ])
    """
    return np.array(unicycle_rates(float(x[2]), float(u[0]), float(u[1]), params["r"], params["b"]))


def robot_output(t, x, u, params):
    """The pose is the output (no feed-through)."""
    return np.array(x[:3], dtype=float)


def wheel_speeds(u1, u2):
    """Wheel speeds from ``u1 = (w_r+w_l)/2`` and ``u2 = (w_r-w_l)/2``: ``(u1+u2, u1-u2)``.

    Examples
    --------
    >>> wheel_speeds(3.0, 0.5)
    (3.5, 2.5)
    """
    return u1 + u2, u1 - u2


def make_robot(name, wheel_radius, half_axle, dt=None):
    """Unicycle robot block, (1)-(2); with ``dt``, its exact sampled-data version.

    Parameters
    ----------
    name : str
        System name, e.g. ``"robot_r1"``.
    wheel_radius : float
        Wheel radius r > 0 (m).
    half_axle : float
        Half the distance between the wheels, b > 0 (m).
    dt : float, optional
        Sampling period T (s). Given, the block is discrete-time
        (``dt = T``): the wheel speeds are held over each period and the pose
        moves by :func:`exact_arc`. Absent, it is the continuous-time (2).

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``x, y, theta``; inputs ``w_r, w_l``.

    Examples
    --------
    >>> robot = make_robot("robot_r1", 0.25, 0.75)
    >>> robot.state_labels, robot.input_labels
    (['x', 'y', 'theta'], ['w_r', 'w_l'])
    >>> robot.dynamics(0.0, [0.0, 0.0, 0.0], [1.0, -1.0])   # spin in place
    array([0.        , 0.        , 0.33333333])
    >>> sampled = make_robot("robot_r1", 0.25, 0.75, dt=0.5)
    >>> sampled.dt, sampled.dynamics(0.0, [0.0, 0.0, 0.0], [4.0, 4.0]).tolist()  # x+ after 0.5 s
    (0.5, [0.5, 0.0, 0.0])
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    for key, val in (("wheel_radius", wheel_radius), ("half_axle", half_axle)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name}: {key} must be a finite number > 0, got {val!r}")
    local = {"r": float(wheel_radius), "b": float(half_axle)}

    if dt is None:
        def update(t, x, u, params):
            return robot_update(t, x, u, local)
    else:
        T = check_period(dt, name)

        def update(t, x, u, params):
            return np.array(exact_arc(float(x[0]), float(x[1]), float(x[2]), float(u[0]),
                                      float(u[1]), local["r"], local["b"], T, FLOATS))

    sys = ct.nlsys(
        update, robot_output, inputs=INPUTS, outputs=STATES, states=STATES, name=name,
        dt=0 if dt is None else T,
    )
    sys.feedthrough_inputs = []  # outputs are the states (formation.engines.ordered)
    return sys
