"""Transverse-function transformer, equations (3)-(6).

The block turns the under-actuated unicycle into a fully actuated point
``(sx, sy, theta_bar)`` by the coordinate change (5),

    s_bar = s + R(theta_bar) h12(zeta),   theta_bar = theta - h3(zeta),

with the Morin-Samson transverse function (3) (docs/departures.md §1)

    h3 = w2 cos(zeta)
    h1 = w1 sin(zeta) * sin(h3)/h3
    h2 = w1 sin(zeta) * (1 - cos(h3))/h3

and the *exact* input matrix of (6) (docs/departures.md §3)

    Q = [ (cos theta, sin theta)^T ,  R(theta_bar) dh12/dzeta ].

The printed first column (cos theta_bar, sin theta_bar) makes Q singular four
times per turn of zeta; ``tests/test_blocks/test_transformer.py`` documents that.

Signals
-------
states  : ``zeta``
inputs  : ``x``, ``y``, ``theta`` (the robot's pose), ``zeta_dot``
outputs : ``sx``, ``sy``, ``theta_bar``, ``zeta``, ``h1``, ``h2``, ``h3``,
          ``dh1``, ``dh2``, ``dh3`` (derivatives with respect to zeta)
"""

import math

import numpy as np

from .numerics import FLOATS, namespace

__all__ = [
    "sinc_cosc",
    "sinc1",
    "cosc1",
    "transverse_function",
    "zeta_after_hold",
    "transformed_pose",
    "input_matrix_entries",
    "transverse_point",
    "input_matrix",
    "printed_input_matrix",
    "check_amplitudes",
    "transformer_update",
    "transformer_output",
    "make_transformer",
    "INPUTS",
    "OUTPUTS",
    "STATES",
]

STATES = ["zeta"]
INPUTS = ["x", "y", "theta", "zeta_dot"]
OUTPUTS = ["sx", "sy", "theta_bar", "zeta", "h1", "h2", "h3", "dh1", "dh2", "dh3"]

# Below this |u| the closed forms of sin(u)/u and (1-cos u)/u lose digits to
# cancellation; the Taylor series truncated after u**7 is exact to ~1e-17 there.
_SERIES_BELOW = 0.05


def sinc_cosc(u, xp=None):
    """``(S, dS, C, dC)``: S(u) = sin(u)/u, C(u) = (1 - cos u)/u and their derivatives.

    Stable at 0: below ``|u| = 0.05`` the Taylor series (to u**7) replace
    the closed forms, which cancel there. A float gives floats, an array
    gives arrays (elementwise); ``xp`` is the namespace
    (:mod:`blocks.numerics`) when the caller knows it.

    Examples
    --------
    >>> S, dS, C, dC = sinc_cosc(0.0)
    >>> float(S), float(dS), float(C), float(dC)
    (1.0, -0.0, 0.0, 0.5)
    >>> S, dS, C, dC = sinc_cosc(1.2)
    >>> abs(S - math.sin(1.2) / 1.2) < 1e-15 and abs(C - (1 - math.cos(1.2)) / 1.2) < 1e-15
    True
    >>> u = np.array([0.0, 0.01, 0.3, -2.0])
    >>> bool(np.array_equal(np.array(sinc_cosc(u)), np.array([sinc_cosc(float(v)) for v in u]).T))
    True
    """
    xp = xp or namespace(u)
    floats = xp is FLOATS
    small = xp.abs(u) < _SERIES_BELOW
    if not floats or small:  # a float takes one branch; where() would evaluate both
        u2 = u * u
        series = (1.0 - u2 / 6.0 * (1.0 - u2 / 20.0 * (1.0 - u2 / 42.0)),
                  u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 - u2 * (1.0 / 840.0 - u2 / 45360.0))),
                  u * (0.5 - u2 / 24.0 * (1.0 - u2 / 30.0 * (1.0 - u2 / 56.0))),
                  0.5 - u2 / 8.0 + u2 * u2 / 144.0 - u2 * u2 * u2 / 5760.0)
        if floats:
            return series
    us = u if floats else xp.where(small, 1.0, u)  # no division by 0 in the branch not taken
    s, c, half = xp.sin(us), xp.cos(us), xp.sin(0.5 * us)
    omc = 2.0 * half * half  # 1 - cos u without cancellation
    uu = us * us
    closed = s / us, (us * c - s) / uu, omc / us, (us * s - omc) / uu
    if floats:
        return closed
    w = xp.where
    return tuple(w(small, a, b) for a, b in zip(series, closed))


def sinc1(u):
    """``(S, dS)`` of :func:`sinc_cosc`: S(u) = sin(u)/u and its derivative.

    Examples
    --------
    >>> S, dS = sinc1(1.0)
    >>> round(float(S), 12) == round(math.sin(1.0), 12)
    True
    """
    return sinc_cosc(u)[:2]


def cosc1(u):
    """``(C, dC)`` of :func:`sinc_cosc`: C(u) = (1 - cos u)/u and its derivative.

    Examples
    --------
    >>> C, dC = cosc1(0.0)
    >>> float(C), float(dC)
    (0.0, 0.5)
    """
    return sinc_cosc(u)[2:]


def _period(dt, who):
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"{who}: the sampling period dt must be a finite number > 0, got {dt!r}")
    return float(dt)


def check_amplitudes(omega1, omega2, who="transformer"):
    """Refuse amplitudes outside ``omega1 > 0`` and ``0 < omega2 < pi/2`` (docs/departures.md §1).

    Examples
    --------
    >>> check_amplitudes(0.1, 1.0)
    >>> check_amplitudes(0.1, 2.0)
    Traceback (most recent call last):
    ...
    ValueError: transformer: omega2 must satisfy 0 < omega2 < pi/2, got 2.0
    """
    if not (np.isfinite(omega1) and omega1 > 0):
        raise ValueError(f"{who}: omega1 must be a finite number > 0, got {omega1!r}")
    if not (np.isfinite(omega2) and 0 < omega2 < math.pi / 2):
        raise ValueError(f"{who}: omega2 must satisfy 0 < omega2 < pi/2, got {omega2!r}")


def transverse_function(zeta, omega1, omega2, xp=None):
    """Transverse function (3) and its zeta-derivative.

    Returns ``(h1, h2, h3, dh1, dh2, dh3)`` where ``dhk = d hk / d zeta``.
    ``zeta`` is a float (one robot) or an array (robots); ``omega1`` and
    ``omega2`` broadcast against it. ``xp`` (:mod:`blocks.numerics`) may be
    given when the caller knows it, here and in every equation of :mod:`blocks`.

    Examples
    --------
    >>> h1, h2, h3, dh1, dh2, dh3 = transverse_function(0.3, 0.1, 1.0)
    >>> abs(h3 - math.cos(0.3)) < 1e-15 and abs(dh3 + math.sin(0.3)) < 1e-15
    True
    >>> bool(abs(h1) < 0.1 and abs(h2) < 0.1)   # bounds (4)
    True
    >>> z = np.array([0.3, 1.5707963, 2.0])
    >>> got = np.array(transverse_function(z, 0.1, 1.0))
    >>> want = np.array([transverse_function(float(v), 0.1, 1.0) for v in z]).T
    >>> bool(np.array_equal(got, want))
    True
    """
    xp = xp or namespace(zeta)
    sz, cz = xp.sin(zeta), xp.cos(zeta)
    h3 = omega2 * cz
    dh3 = -omega2 * sz
    S, dS, C, dC = sinc_cosc(h3, xp)
    a = omega1 * sz
    da = omega1 * cz
    return a * S, a * C, h3, da * S + a * dS * dh3, da * C + a * dC * dh3, dh3


def transformed_pose(x, y, theta, h1, h2, h3, xp=None):
    """Coordinate change (5): ``(sx, sy, theta_bar)`` from the pose and (3).

    ``s_bar = s + R(theta_bar) h12`` and ``theta_bar = theta - h3``; floats or arrays.

    Examples
    --------
    >>> transformed_pose(1.0, 2.0, 0.5, 0.0, 0.0, 1.0)   # h12 = 0: s_bar = s
    (1.0, 2.0, -0.5)
    """
    xp = xp or namespace(x, theta, h1)
    tb = theta - h3
    c, s = xp.cos(tb), xp.sin(tb)
    return x + c * h1 - s * h2, y + s * h1 + c * h2, tb


def input_matrix_entries(theta, theta_bar, h1, h2, dh1, dh2, xp=None):
    """The two matrices of (6): the exact Q and ``dR/dtheta_bar h12``.

    Returns ``(q11, q21, q12, q22, det_q, dRh_x, dRh_y)`` with
    ``Q = [(cos theta, sin theta)^T, R(theta_bar) dh12/dzeta]`` (the first
    column is the robot's heading theta, not theta_bar as printed;
    docs/departures.md §3) and ``(dRh_x, dRh_y) = dR/dtheta_bar h12``, so that
    ``d s_bar/dt = Q [v, zeta_dot] + dR/dtheta_bar h12 theta_bar_dot``.
    Floats or arrays.

    Examples
    --------
    >>> q11, q21, q12, q22, det_q, _, _ = input_matrix_entries(0.7, 0.2, 0.01, 0.02, 0.05, -0.03)
    >>> (q11, q21) == (math.cos(0.7), math.sin(0.7))
    True
    >>> abs(det_q - (q11 * q22 - q12 * q21)) < 1e-18
    True
    """
    xp = xp or namespace(theta, theta_bar, dh1)
    c, s = xp.cos(theta_bar), xp.sin(theta_bar)
    q12 = c * dh1 - s * dh2
    q22 = s * dh1 + c * dh2
    q11, q21 = xp.cos(theta), xp.sin(theta)
    # dR/dtheta_bar = [[-s, -c], [c, -s]]
    return q11, q21, q12, q22, q11 * q22 - q12 * q21, -s * h1 - c * h2, c * h1 - s * h2


def transverse_point(x, y, theta, zeta, omega1, omega2):
    """Coordinate change (5) from the pose and zeta: return ``(sx, sy, theta_bar)``.

    Examples
    --------
    >>> sx, sy, tb = transverse_point(1.0, 2.0, 0.5, 0.0, 0.1, 1.0)
    >>> round(tb, 12)   # h3(0) = omega2, so theta_bar = theta - omega2
    -0.5
    >>> (sx, sy) == (1.0, 2.0)  # h1 = h2 = 0 at zeta = 0
    True
    """
    h1, h2, h3, *_ = transverse_function(zeta, omega1, omega2)
    return transformed_pose(x, y, theta, h1, h2, h3)


def input_matrix(theta, theta_bar, dh1, dh2):
    """Exact input matrix Q of (6) as a 2 x 2 array (docs/departures.md §3).

    ``Q @ [v, zeta_dot] + dR/dtheta_bar h12 * theta_bar_dot`` is ``d s_bar/dt``.
    Its first column is the heading ``(cos theta, sin theta)``.

    Examples
    --------
    >>> Q = input_matrix(0.7, 0.2, 0.05, -0.03)
    >>> Q.shape
    (2, 2)
    >>> bool(np.allclose(Q[:, 0], [math.cos(0.7), math.sin(0.7)]))
    True
    """
    q11, q21, q12, q22, *_ = input_matrix_entries(theta, theta_bar, 0.0, 0.0, dh1, dh2)
    return np.array([[q11, q12], [q21, q22]])


def printed_input_matrix(theta_bar, dh1, dh2):
    """Q exactly as printed in the paper (first column ``(cos theta_bar, sin theta_bar)``).

    Kept only so that a test can show why it is wrong (docs/departures.md §3): its
    determinant is ``dh2``, which vanishes four times per turn of zeta.
    """
    c, s = math.cos(theta_bar), math.sin(theta_bar)
    return np.array([[c, c * dh1 - s * dh2], [s, s * dh1 + c * dh2]])


def transformer_update(t, x, u, params):
    """State equation: ``d zeta/dt = zeta_dot`` (the controller's auxiliary input)."""
    return np.array([u[3]])


def transformer_output(t, x, u, params):
    """Outputs ``sx, sy, theta_bar, zeta, h1, h2, h3, dh1, dh2, dh3`` from (3) and (5)."""
    zeta = float(x[0])
    h1, h2, h3, dh1, dh2, dh3 = transverse_function(zeta, params["omega1"], params["omega2"])
    sx, sy, tb = transformed_pose(float(u[0]), float(u[1]), float(u[2]), h1, h2, h3)
    return np.array([sx, sy, tb, zeta, h1, h2, h3, dh1, dh2, dh3])


def zeta_after_hold(zeta, zeta_dot, T):
    """zeta ``T`` seconds after a sample that holds ``zeta_dot``: ``zeta + T zeta_dot``.

    Exact under the zero-order hold (docs/departures.md §14): zeta_dot is
    constant over the period. Floats, arrays or traced values.

    Examples
    --------
    >>> zeta_after_hold(0.1, 5.0, 0.02)
    0.2
    """
    return zeta + T * zeta_dot


def make_transformer(name, omega1, omega2, dt=None):
    """Transverse-function transformer block, (3)-(6).

    Parameters
    ----------
    name : str
        System name, e.g. ``"transformer_r1"``.
    omega1, omega2 : float
        Amplitudes of (3); ``omega1 > 0`` and ``0 < omega2 < pi/2``.
    dt : float, optional
        Sampling period T: a discrete-time block whose zeta advances exactly
        under the hold, ``zeta+ = zeta + T zeta_dot`` (docs/departures.md §14).

    Returns
    -------
    control.NonlinearIOSystem
        State ``zeta``; inputs ``x, y, theta, zeta_dot``; outputs
        ``sx, sy, theta_bar, zeta, h1, h2, h3, dh1, dh2, dh3``.

    Notes
    -----
    The amplitudes live in the update/output closure, never in the shared
    ``params`` namespace of an interconnect, so two robots cannot overwrite
    each other's values (python-control merges params, last one wins).

    Examples
    --------
    >>> tf = make_transformer("transformer_r1", 0.1, 1.0)
    >>> tf.nstates, tf.ninputs, tf.noutputs
    (1, 4, 10)
    >>> y = tf.output(0.0, [0.1], [1.0, 1.0, 1.0, 0.0])
    >>> bool(abs(y[2] - (1.0 - math.cos(0.1))) < 1e-12)   # theta_bar
    True
    >>> make_transformer("transformer_r1", 0.1, 1.0, dt=0.02).dynamics(0.0, [0.1], [0, 0, 0, 5.0])
    array([0.2])
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    check_amplitudes(omega1, omega2, who=name)
    local = {"omega1": float(omega1), "omega2": float(omega2)}
    T = None if dt is None else _period(dt, name)

    def update(t, x, u, params):
        if T is None:
            return transformer_update(t, x, u, local)
        return np.array([zeta_after_hold(x[0], u[3], T)])

    def output(t, x, u, params):
        return transformer_output(t, x, u, local)

    sys = ct.nlsys(update, output, inputs=INPUTS, outputs=OUTPUTS, states=STATES, name=name,
                   dt=0 if T is None else T)
    sys.feedthrough_inputs = ["x", "y", "theta"]  # not zeta_dot (formation.engines.ordered)
    return sys
