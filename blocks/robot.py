"""Differential-drive robot kinematics, equations (1)-(2).

    x_dot     = (r/2) (w_r + w_l) cos(theta)
    y_dot     = (r/2) (w_r + w_l) sin(theta)
    theta_dot = (r/(2b)) (w_r - w_l)

so ``v = r u1`` and ``omega = r u2 / b`` with ``u1 = (w_r + w_l)/2`` and
``u2 = (w_r - w_l)/2`` (MATH-NOTES §4).

Signals
-------
states, outputs : ``x``, ``y``, ``theta``
inputs          : ``w_r``, ``w_l`` (wheel angular speeds, rad/s)
"""

import math

import control as ct
import numpy as np

from .numerics import namespace

__all__ = ["unicycle_rates", "robot_update", "robot_output", "wheel_speeds", "make_robot", "STATES", "INPUTS"]

STATES = ["x", "y", "theta"]
INPUTS = ["w_r", "w_l"]


def unicycle_rates(theta, w_r, w_l, r, b, xp=None):
    """(2): ``(x_dot, y_dot, theta_dot)`` from the wheel speeds; floats or arrays.

    Examples
    --------
    >>> unicycle_rates(0.0, 2.0, 2.0, 0.25, 0.75)
    (0.5, 0.0, 0.0)
    """
    xp = xp or namespace(theta, w_r)
    v = 0.5 * r * (w_r + w_l)
    return v * xp.cos(theta), v * xp.sin(theta), 0.5 * r / b * (w_r - w_l)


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


def make_robot(name, wheel_radius, half_axle):
    """Unicycle robot block, (1)-(2).

    Parameters
    ----------
    name : str
        System name, e.g. ``"robot_r1"``.
    wheel_radius : float
        Wheel radius r > 0 (m).
    half_axle : float
        Half the distance between the wheels, b > 0 (m).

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
    """
    for key, val in (("wheel_radius", wheel_radius), ("half_axle", half_axle)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name}: {key} must be a finite number > 0, got {val!r}")
    local = {"r": float(wheel_radius), "b": float(half_axle)}

    def update(t, x, u, params):
        return robot_update(t, x, u, local)

    sys = ct.nlsys(
        update, robot_output, inputs=INPUTS, outputs=STATES, states=STATES, name=name
    )
    sys.feedthrough_inputs = []  # outputs are the states (formation.engines.ordered)
    return sys
