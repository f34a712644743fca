"""Adaptive estimator of the reference parameters, equation (15).

For a robot that does not hear the leader (mu_i = 0) the estimated reference
is ``rho ⊙ a_hat + d_hat`` (docs/departures.md §5, plus sign) and the estimates follow

    a_hat_dot = -gamma rho ⊙ z,      d_hat_dot = -gamma z                  (15)

with z the robot's local consensus error from the controller.

With ``known_a`` (``[reference] estimate = "d"``, docs/departures.md §22) a
is known and only d is estimated: ``a_hat_dot = 0`` (a_hat stays at its
start, the true a) and ``d_hat_dot = -gamma z`` as above. The states stay
four, so every engine has the same layout either way.

Signals
-------
states, outputs : ``a_hat_x, a_hat_y, d_hat_x, d_hat_y``
inputs          : ``z_x, z_y, rho_x, rho_y``
"""

import numpy as np

from .numerics import namespace
from .transformer import _period

__all__ = ["estimated_reference", "adaptive_law", "estimate_after_hold", "estimator_update",
           "make_estimator", "STATES", "INPUTS"]

STATES = ["a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y"]
INPUTS = ["z_x", "z_y", "rho_x", "rho_y"]


def estimated_reference(rho_x, rho_y, a_hat_x, a_hat_y, d_hat_x, d_hat_y):
    """The estimated reference ``s_hat_r = rho ⊙ a_hat + d_hat`` (docs/departures.md §5, plus sign).

    (9) with the estimates in place of a and d. Floats or arrays.

    Examples
    --------
    >>> estimated_reference(2.0, 0.5, 0.8, 1.2, 0.5, -0.5)
    (2.1, 0.09999999999999998)
    """
    return rho_x * a_hat_x + d_hat_x, rho_y * a_hat_y + d_hat_y


def adaptive_law(rho_x, rho_y, z_x, z_y, gamma, normalized=False, known_a=False):
    """Right-hand side of (15): ``(a_hat_dot_x, a_hat_dot_y, d_hat_dot_x, d_hat_dot_y)``.

    The controller calls this same function for its feed-forward term, so the
    law is written once. ``normalized`` divides the gain by ``1 + |rho|^2``
    (docs/departures.md §15): the effective gain stays bounded when rho grows,
    which a sampled loop needs; (16)'s exact cancellation is then lost.
    ``known_a`` estimates d only (docs/departures.md §22): ``a_hat_dot = 0``,
    ``d_hat_dot = -gamma z`` (normalized or not, as above). Floats or arrays
    (``normalized`` and ``known_a`` may be boolean arrays over robots); for
    traced code both are structure (Python booleans).

    Examples
    --------
    >>> adaptive_law(2.0, 0.5, 0.1, -0.2, 4.0)
    (-0.8, 0.4, -0.4, 0.8)
    >>> [round(v, 12) for v in adaptive_law(2.0, 0.5, 0.1, -0.2, 4.0, normalized=True)]
    [-0.152380952381, 0.07619047619, -0.07619047619, 0.152380952381]
    >>> adaptive_law(2.0, 0.5, 0.1, -0.2, 4.0, known_a=True)
    (0.0, 0.0, -0.4, 0.8)
    """
    if normalized is not False:
        n = 1.0 + rho_x * rho_x + rho_y * rho_y
        gamma = gamma / (n if normalized is True else namespace(n, normalized).where(
            normalized, n, 1.0))
    d_x, d_y = -gamma * z_x, -gamma * z_y
    if known_a is True:  # a is known: it is not estimated (§22)
        return (z_x - z_x, z_y - z_y, d_x, d_y)  # 0 of z's shape (NaN where z is not finite)
    a_x, a_y = -gamma * rho_x * z_x, -gamma * rho_y * z_y
    if known_a is not False:  # a boolean array over robots
        where = namespace(a_x, known_a).where
        a_x, a_y = where(known_a, 0.0, a_x), where(known_a, 0.0, a_y)
    return (a_x, a_y, d_x, d_y)


def estimate_after_hold(estimate, rate, T):
    """An estimate ``T`` seconds after a sample that holds its rate (15): ``estimate + T rate``.

    Forward Euler (docs/departures.md §14): the sampled loop's a_hat+ and
    d_hat+. Floats, arrays (all four estimates at once) or traced values.

    Examples
    --------
    >>> estimate_after_hold(0.8, -0.5, 0.02)
    0.79
    """
    return estimate + T * rate


def estimator_update(t, x, u, params):
    """State equation (15) with ``params = {"gamma": ..., "normalized": ..., "known_a": ...}``."""
    return np.array(adaptive_law(float(u[2]), float(u[3]), float(u[0]), float(u[1]),
                                 params["gamma"], params.get("normalized", False),
                                 params.get("known_a", False)))


def _output(t, x, u, params):
    return np.array(x[:4], dtype=float)


def make_estimator(name, gamma, dt=None, normalized=False, known_a=False):
    """Adaptive estimator block, (15).

    Parameters
    ----------
    name : str
        System name, e.g. ``"estimator_r2"``.
    gamma : float
        Adaptation gain gamma_i > 0.
    dt : float, optional
        Sampling period T: a discrete-time block, ``a_hat+ = a_hat + T a_hat_dot``
        (forward Euler, docs/departures.md §14).
    normalized : bool
        The normalized law of docs/departures.md §15.
    known_a : bool
        Estimate d only (docs/departures.md §22): a_hat keeps its initial
        value, which must then be the true a.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``a_hat_x, a_hat_y, d_hat_x, d_hat_y``; inputs
        ``z_x, z_y, rho_x, rho_y``.

    Examples
    --------
    >>> est = make_estimator("estimator_r2", 4.0)
    >>> est.dynamics(0.0, [0.8, 1.2, 0.5, 0.5], [0.1, -0.2, 2.0, 0.5])
    array([-0.8,  0.4, -0.4,  0.8])
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    if not (np.isfinite(gamma) and gamma > 0):
        raise ValueError(f"{name}: gamma must be a finite number > 0, got {gamma!r}")
    local = {"gamma": float(gamma), "normalized": bool(normalized), "known_a": bool(known_a)}
    T = None if dt is None else _period(dt, name)

    def update(t, x, u, params):
        rates = estimator_update(t, x, u, local)
        return rates if T is None else estimate_after_hold(np.asarray(x, dtype=float)[:4], rates, T)

    sys = ct.nlsys(update, _output, inputs=INPUTS, outputs=STATES, states=STATES, name=name,
                   dt=0 if T is None else T)
    sys.feedthrough_inputs = []  # outputs are the states (formation.engines.ordered)
    return sys
