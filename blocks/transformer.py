"""Transverse-function transformer, equations (3)-(6).

The block turns the under-actuated unicycle into a fully actuated point
``(sx, sy, theta_bar)`` by the coordinate change (5),

    s_bar = s + R(theta_bar) h12(zeta),   theta_bar = theta - h3(zeta),

with the Morin-Samson transverse function (3) (MATH-NOTES §1)

    h3 = w2 cos(zeta)
    h1 = w1 sin(zeta) * sin(h3)/h3
    h2 = w1 sin(zeta) * (1 - cos(h3))/h3

and the *exact* input matrix of (6) (MATH-NOTES §3)

    Q = [ (cos theta, sin theta)^T ,  R(theta_bar) dh12/dzeta ].

The printed first column (cos theta_bar, sin theta_bar) makes Q singular four
times per turn of zeta; ``tests/test_transformer.py`` documents that.

Signals
-------
states  : ``zeta``
inputs  : ``x``, ``y``, ``theta`` (the robot's pose), ``zeta_dot``
outputs : ``sx``, ``sy``, ``theta_bar``, ``zeta``, ``h1``, ``h2``, ``h3``,
          ``dh1``, ``dh2``, ``dh3`` (derivatives with respect to zeta)
"""

import math

import control as ct
import numpy as np

__all__ = [
    "sinc1",
    "cosc1",
    "sinc1_array",
    "cosc1_array",
    "transverse_function",
    "transverse_arrays",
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


def _sinc_series(u):
    """Taylor series of sin(u)/u and its derivative (floats or arrays), for |u| < _SERIES_BELOW."""
    u2 = u * u
    return (1.0 - u2 / 6.0 * (1.0 - u2 / 20.0 * (1.0 - u2 / 42.0)),
            u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 - u2 * (1.0 / 840.0 - u2 / 45360.0))))


def _cosc_series(u):
    """Taylor series of (1 - cos u)/u and its derivative (floats or arrays), for |u| < _SERIES_BELOW."""
    u2 = u * u
    return (u * (0.5 - u2 / 24.0 * (1.0 - u2 / 30.0 * (1.0 - u2 / 56.0))),
            0.5 - u2 / 8.0 + u2 * u2 / 144.0 - u2 * u2 * u2 / 5760.0)


def sinc1(u):
    """Return ``(S, dS)`` with S(u) = sin(u)/u and its derivative, stable at 0.

    Examples
    --------
    >>> S, dS = sinc1(0.0)
    >>> float(S), float(dS)
    (1.0, -0.0)
    >>> S, dS = sinc1(1.0)
    >>> round(float(S), 12) == round(math.sin(1.0), 12)
    True
    """
    if abs(u) < _SERIES_BELOW:
        return _sinc_series(u)
    s, c = math.sin(u), math.cos(u)
    return s / u, (u * c - s) / (u * u)


def cosc1(u):
    """Return ``(C, dC)`` with C(u) = (1 - cos u)/u and its derivative, stable at 0.

    Examples
    --------
    >>> C, dC = cosc1(0.0)
    >>> float(C), float(dC)
    (0.0, 0.5)
    >>> C, dC = cosc1(1.2)
    >>> abs(C - (1 - math.cos(1.2)) / 1.2) < 1e-15
    True
    """
    if abs(u) < _SERIES_BELOW:
        return _cosc_series(u)
    s, c = math.sin(u), math.cos(u)
    omc = 2.0 * math.sin(0.5 * u) ** 2  # 1 - cos u without cancellation
    return omc / u, (u * s - omc) / (u * u)


def sinc1_array(u):
    """:func:`sinc1` elementwise on an array (the same series below ``_SERIES_BELOW``).

    Examples
    --------
    >>> u = np.array([0.0, 0.01, 0.3, -2.0])
    >>> bool(np.array_equal(np.array(sinc1_array(u)), np.array([sinc1(v) for v in u]).T))
    True
    """
    small = np.abs(u) < _SERIES_BELOW
    if not small.any():
        s, c = np.sin(u), np.cos(u)
        return s / u, (u * c - s) / (u * u)
    us = np.where(small, 1.0, u)
    s, c = np.sin(us), np.cos(us)
    Ss, dSs = _sinc_series(u)
    return np.where(small, Ss, s / us), np.where(small, dSs, (us * c - s) / (us * us))


def cosc1_array(u):
    """:func:`cosc1` elementwise on an array (the same series below ``_SERIES_BELOW``).

    Examples
    --------
    >>> u = np.array([0.0, 0.01, 0.3, -2.0])
    >>> bool(np.array_equal(np.array(cosc1_array(u)), np.array([cosc1(v) for v in u]).T))
    True
    """
    small = np.abs(u) < _SERIES_BELOW
    us = np.where(small, 1.0, u) if small.any() else u
    s = np.sin(us)
    omc = 2.0 * np.sin(0.5 * us) ** 2  # 1 - cos u without cancellation
    C = omc / us
    dC = (us * s - omc) / (us * us)
    if small.any():
        Cs, dCs = _cosc_series(u)
        C, dC = np.where(small, Cs, C), np.where(small, dCs, dC)
    return C, dC


def check_amplitudes(omega1, omega2, who="transformer"):
    """Refuse amplitudes outside ``omega1 > 0`` and ``0 < omega2 < pi/2`` (MATH-NOTES §1).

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


def _transverse(zeta, omega1, omega2, sin, cos, sinc, cosc):
    """(3) and its zeta-derivative, written once for floats and for arrays."""
    sz, cz = sin(zeta), cos(zeta)
    h3 = omega2 * cz
    dh3 = -omega2 * sz
    S, dS = sinc(h3)
    C, dC = cosc(h3)
    a = omega1 * sz
    da = omega1 * cz
    return a * S, a * C, h3, da * S + a * dS * dh3, da * C + a * dC * dh3, dh3


def transverse_function(zeta, omega1, omega2):
    """Transverse function (3) and its zeta-derivative.

    Returns ``(h1, h2, h3, dh1, dh2, dh3)`` where ``dhk = d hk / d zeta``.

    Examples
    --------
    >>> h1, h2, h3, dh1, dh2, dh3 = transverse_function(0.3, 0.1, 1.0)
    >>> abs(h3 - math.cos(0.3)) < 1e-15 and abs(dh3 + math.sin(0.3)) < 1e-15
    True
    >>> bool(abs(h1) < 0.1 and abs(h2) < 0.1)   # bounds (4)
    True
    """
    return _transverse(zeta, omega1, omega2, math.sin, math.cos, sinc1, cosc1)


def transverse_arrays(zeta, omega1, omega2):
    """:func:`transverse_function` elementwise over arrays (the fused engine's robots).

    ``omega1`` and ``omega2`` broadcast against ``zeta``.

    Examples
    --------
    >>> z = np.array([0.3, 1.5707963, 2.0])
    >>> got = np.array(transverse_arrays(z, 0.1, 1.0))
    >>> want = np.array([transverse_function(v, 0.1, 1.0) for v in z]).T
    >>> bool(np.allclose(got, want, rtol=1e-14, atol=1e-16))
    True
    """
    return _transverse(np.asarray(zeta, dtype=float), omega1, omega2, np.sin, np.cos,
                       sinc1_array, cosc1_array)


def transverse_point(x, y, theta, zeta, omega1, omega2):
    """Coordinate change (5): return ``(sx, sy, theta_bar)``.

    Examples
    --------
    >>> sx, sy, tb = transverse_point(1.0, 2.0, 0.5, 0.0, 0.1, 1.0)
    >>> round(tb, 12)   # h3(0) = omega2, so theta_bar = theta - omega2
    -0.5
    >>> (sx, sy) == (1.0, 2.0)  # h1 = h2 = 0 at zeta = 0
    True
    """
    h1, h2, h3, *_ = transverse_function(zeta, omega1, omega2)
    tb = theta - h3
    c, s = math.cos(tb), math.sin(tb)
    return x + c * h1 - s * h2, y + s * h1 + c * h2, tb


def input_matrix(theta, theta_bar, dh1, dh2):
    """Exact input matrix Q of (6), MATH-NOTES §3.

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
    c, s = math.cos(theta_bar), math.sin(theta_bar)
    return np.array(
        [
            [math.cos(theta), c * dh1 - s * dh2],
            [math.sin(theta), s * dh1 + c * dh2],
        ]
    )


def printed_input_matrix(theta_bar, dh1, dh2):
    """Q exactly as printed in the paper (first column ``(cos theta_bar, sin theta_bar)``).

    Kept only so that a test can show why it is wrong (MATH-NOTES §3): its
    determinant is ``dh2``, which vanishes four times per turn of zeta.
    """
    c, s = math.cos(theta_bar), math.sin(theta_bar)
    return np.array([[c, c * dh1 - s * dh2], [s, s * dh1 + c * dh2]])


def transformer_update(t, x, u, params):
    """State equation: ``d zeta/dt = zeta_dot`` (the controller's auxiliary input)."""
    return np.array([u[3]])


def transformer_output(t, x, u, params):
    """Outputs ``sx, sy, theta_bar, zeta, h1, h2, h3, dh1, dh2, dh3`` from (3) and (5)."""
    zeta = x[0]
    w1, w2 = params["omega1"], params["omega2"]
    h1, h2, h3, dh1, dh2, dh3 = transverse_function(zeta, w1, w2)
    tb = u[2] - h3
    c, s = math.cos(tb), math.sin(tb)
    return np.array(
        [u[0] + c * h1 - s * h2, u[1] + s * h1 + c * h2, tb, zeta, h1, h2, h3, dh1, dh2, dh3]
    )


def make_transformer(name, omega1, omega2):
    """Transverse-function transformer block, (3)-(6).

    Parameters
    ----------
    name : str
        System name, e.g. ``"transformer_r1"``.
    omega1, omega2 : float
        Amplitudes of (3); ``omega1 > 0`` and ``0 < omega2 < pi/2``.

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
    """
    check_amplitudes(omega1, omega2, who=name)
    local = {"omega1": float(omega1), "omega2": float(omega2)}

    def update(t, x, u, params):
        return transformer_update(t, x, u, local)

    def output(t, x, u, params):
        return transformer_output(t, x, u, local)

    sys = ct.nlsys(update, output, inputs=INPUTS, outputs=OUTPUTS, states=STATES, name=name)
    sys.feedthrough_inputs = ["x", "y", "theta"]  # not zeta_dot (graphs.ordered)
    return sys
