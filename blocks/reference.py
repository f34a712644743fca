"""Reference trajectory generator, equation (9) and docs/departures.md §7.

    s_r(t) = a ⊙ rho(t) + d                                  (9)
    theta_r = atan2(s_r_dot_y, s_r_dot_x)
    theta_r_dot = (s_x' s_y'' - s_y' s_x'') / (s_x'^2 + s_y'^2)

``rho`` is a pair of basis functions with exact first and second derivatives:
any objects with ``__call__(t)``, ``d1(t)`` and ``d2(t)``, such as those from
:func:`blocks.expressions.parse_expression` or :func:`basis`.

Where the reference stands still (``|s_r_dot| = 0``) the heading is
undefined; the block then reports ``theta_r = atan2(0, 0) = 0`` and
``theta_r_dot = 0`` instead of dividing by zero. A reference that never
moves (a still target, docs/departures.md §22) is given its heading:
``theta`` (rad), and then ``theta_r = theta``, ``theta_r_dot = 0``.

A leader that follows waypoints is ``rho = spline(t)`` with a = (1, 1),
d = (0, 0): :attr:`blocks.waypoints.WaypointPath.rho` is that basis.

Signals
-------
inputs  : none (time-varying)
outputs : ``sr_x, sr_y, vr_x, vr_y, theta_r, theta_r_dot,
          rho_x, rho_y, rho_dot_x, rho_dot_y, rho_ddot_x, rho_ddot_y``
"""

import math

import numpy as np

from .numerics import FLOATS, namespace

__all__ = ["basis", "heading", "reference_signals", "reference_tuple",
           "make_reference", "OUTPUTS"]

OUTPUTS = [
    "sr_x", "sr_y", "vr_x", "vr_y", "theta_r", "theta_r_dot",
    "rho_x", "rho_y", "rho_dot_x", "rho_dot_y", "rho_ddot_x", "rho_ddot_y",
]


class basis:
    """A basis function from three Python callables: value, d/dt and d²/dt².

    Examples
    --------
    >>> b = basis(math.sin, math.cos, lambda t: -math.sin(t))
    >>> b(0.0), b.d1(0.0), b.d2(0.0)
    (0.0, 1.0, -0.0)
    """

    __slots__ = ("_f", "_d1", "_d2", "text")

    def __init__(self, f, d1, d2, text=None):
        self._f, self._d1, self._d2 = f, d1, d2
        self.text = text or getattr(f, "__name__", "f")

    def __call__(self, t):
        return self._f(t)

    def d1(self, t):
        return self._d1(t)

    def d2(self, t):
        return self._d2(t)

    def jet(self, t):
        """``(f(t), f'(t), f''(t))``."""
        return self._f(t), self._d1(t), self._d2(t)

    def __repr__(self):
        return f"basis({self.text!r})"


def heading(vx, vy, ax, ay, xp=None):
    """Heading reference and its rate from velocity and acceleration (docs/departures.md §7).

    ``theta_r = atan2(vy, vx)`` and ``theta_r_dot = (vx ay - vy ax)/(vx^2 + vy^2)``,
    0 where the velocity is 0. Floats or arrays.

    Examples
    --------
    >>> th, thd = heading(0.0, 2.0, -2.0, 0.0)    # circle of radius 2, unit rate
    >>> round(th, 12), round(thd, 12)
    (1.570796326795, 1.0)
    >>> heading(0.0, 0.0, 1.0, 0.0)                 # standing still: no division
    (0.0, 0.0)
    >>> th, thd = heading(np.array([0.0, 0.0]), np.array([2.0, 0.0]),
    ...                   np.array([-2.0, 1.0]), np.array([0.0, 0.0]))
    >>> th.round(12).tolist(), thd.tolist()
    ([1.570796326795, 0.0], [1.0, 0.0])
    """
    xp = xp or namespace(vx, vy, ax, ay)
    v2 = vx * vx + vy * vy
    moving = v2 > 1e-300
    skip = xp is FLOATS and moving  # a moving float skips both where(True, a, b) = a
    rate = (vx * ay - vy * ax) / (v2 if skip else xp.where(moving, v2, 1.0))
    return xp.atan2(vy, vx), rate if skip else xp.where(moving, rate, 0.0)


def _jet(f, t):
    """(value, d/dt, d2/dt2) of a basis function at t, as Python floats."""
    jet = getattr(f, "jet", None)
    if jet is not None:
        v, d1, d2 = jet(t)
    else:
        v, d1, d2 = f(t), f.d1(t), f.d2(t)
    return float(v), float(d1), float(d2)


def reference_tuple(t, rho, a, d, theta=None):
    """All outputs of the reference block at time ``t`` as a tuple of Python floats.

    What :func:`reference_signals` returns, without the array (the scalar
    right-hand side of the fused engine reads it). ``theta`` (rad): the
    heading of a still reference (docs/departures.md §22), ``theta_r =
    theta`` and ``theta_r_dot = 0``; None: :func:`heading` of the velocity.

    Examples
    --------
    >>> rho = (basis(math.cos, lambda t: -math.sin(t), lambda t: -math.cos(t)),
    ...        basis(math.sin, math.cos, lambda t: -math.sin(t)))
    >>> y = reference_tuple(0.5, rho, (2.0, 3.0), (1.0, -1.0))
    >>> len(y), y == tuple(reference_signals(0.5, rho, (2.0, 3.0), (1.0, -1.0)).tolist())
    (12, True)
    >>> still = (basis(lambda t: 2.0, lambda t: 0.0, lambda t: 0.0),
    ...          basis(lambda t: -1.0, lambda t: 0.0, lambda t: 0.0))
    >>> reference_tuple(3.0, still, (1.0, 1.0), (0.0, 0.0), theta=0.5)[:6]
    (2.0, -1.0, 0.0, 0.0, 0.5, 0.0)
    """
    rx, ry = rho
    px, pdx, pddx = _jet(rx, t)
    py, pdy, pddy = _jet(ry, t)
    ax_, ay_ = a
    vx, vy = ax_ * pdx, ay_ * pdy
    if theta is None:
        th, thd = heading(vx, vy, ax_ * pddx, ay_ * pddy, FLOATS)  # _jet gives floats
    else:  # a still reference: its given heading (§22)
        th, thd = float(theta), 0.0
    return (ax_ * px + d[0], ay_ * py + d[1], vx, vy, th, thd, px, py, pdx, pdy, pddx, pddy)


def reference_signals(t, rho, a, d, theta=None):
    """All outputs of the reference block at time ``t`` as a numpy array.

    Examples
    --------
    >>> rho = (basis(lambda t: t, lambda t: 1.0, lambda t: 0.0),
    ...        basis(lambda t: math.sin(0.1 * t), lambda t: 0.1 * math.cos(0.1 * t),
    ...              lambda t: -0.01 * math.sin(0.1 * t)))
    >>> y = reference_signals(0.0, rho, (1.0, 10.0), (0.0, 0.0))
    >>> y[:6].tolist()      # s_r, s_r_dot, theta_r = atan2(1, 1), theta_r_dot
    [0.0, 0.0, 1.0, 1.0, 0.7853981633974483, -0.0]
    """
    return np.array(reference_tuple(t, rho, a, d, theta))


def make_reference(name, rho, a, d=(0.0, 0.0), dt=None, theta=None):
    """Reference generator block, (9).

    Parameters
    ----------
    name : str
        System name, usually ``"reference"``.
    rho : pair of basis functions
        Each with ``__call__``, ``d1`` and ``d2`` (exact derivatives).
    a, d : pair of float
        The true (leader's) parameters of (9).
    dt : float, optional
        The period of a sampled loop (the block is static either way).
    theta : float, optional
        The heading (rad) of a reference that never moves (docs/departures.md
        §22): ``theta_r = theta``, ``theta_r_dot = 0``. None: from the velocity.

    Returns
    -------
    control.NonlinearIOSystem
        A static, time-varying block with no inputs and the outputs listed in
        the module docstring.

    Examples
    --------
    >>> rho = (basis(math.cos, lambda t: -math.sin(t), lambda t: -math.cos(t)),
    ...        basis(math.sin, math.cos, lambda t: -math.sin(t)))
    >>> ref = make_reference("reference", rho, (2.0, 2.0))
    >>> y = ref.output(1.0, [], [])
    >>> round(float(y[5]), 12)     # a circle run at 1 rad/s turns at 1 rad/s
    1.0
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    if len(rho) != 2 or len(a) != 2 or len(d) != 2:
        raise ValueError(f"{name}: rho, a and d must each have 2 entries")
    for f in rho:
        for attr in ("d1", "d2"):
            if not callable(getattr(f, attr, None)):
                raise TypeError(f"{name}: basis function {f!r} has no {attr}() derivative")
    rho = tuple(rho)
    a = tuple(float(v) for v in a)
    d = tuple(float(v) for v in d)
    if theta is not None and not math.isfinite(theta):
        raise ValueError(f"{name}: theta must be a finite number (rad), got {theta!r}")

    def output(t, x, u, params):
        return reference_signals(t, rho, a, d, theta)

    return ct.nlsys(None, output, inputs=[], outputs=OUTPUTS, name=name,
                    dt=0 if dt is None else dt)  # dt: a static block of a sampled loop
