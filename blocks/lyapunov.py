"""The Lyapunov function (16), with the corrections of docs/departures.md §5.

::

    V = 1/2 sum_i (e_ix^2 + e_iy^2 + xi_itheta^2)
        + k1/2 sum_{i: mu_i = 0} (P_i / gamma_i) (a~_ix^2 + a~_iy^2 + d~_ix^2 + d~_iy^2)

with ``e_i = m_i - s_hat_r,i`` the error of (14) (``m_i = s_bar_i + q_i - E_i``,
``s_hat_r,i = s_r`` for a pinned robot and ``rho ⊙ a_hat_i + d_hat_i``
otherwise), ``xi_itheta = wrap(theta_bar_i - theta_r)`` and the estimation
errors ``a~ = a - a_hat``, ``d~ = d - d_hat`` of the robots that estimate
(mu_i = 0; the paper's factor ``1 - mu_i``). P_i is the diagonal of the P
the controllers use (Lemma 1, or the valid P of docs/departures.md §11).
Along the law (13) with (15), ``dV/dt = -(k1/2)(xi_x^T Q xi_x + xi_y^T Q xi_y)
- k2 |xi_theta|^2 <= 0`` when Q is positive definite (docs/departures.md §5).
"""

import numpy as np

from .numerics import FLOATS, namespace

__all__ = ["lyapunov"]


def lyapunov(e_x, e_y, xi_theta, a_err_x, a_err_y, d_err_x, d_err_y, k1, P, gamma, estimates):
    """Each robot's term of V in (16); V is their sum over the robots.

    Parameters
    ----------
    e_x, e_y : float or array
        The error ``e_i = m_i - s_hat_r,i`` of (14).
    xi_theta : float or array
        ``wrap(theta_bar_i - theta_r)``.
    a_err_x, a_err_y, d_err_x, d_err_y : float or array
        ``a - a_hat_i`` and ``d - d_hat_i``; ignored where ``estimates`` is
        False (pass 0 there).
    k1 : float
        The gain of (13).
    P, gamma : float or array
        Robot i's entry of the diagonal P and its adaptation gain γ_i.
    estimates : bool or array of bool
        True for a robot that is not pinned (mu_i = 0) and runs (15).

    One robot as Python floats, or arrays whose first axis runs over the
    robots: shape (N,) for one instant, (N, K) for K instants (``P``,
    ``gamma`` and ``estimates`` then have shape (N,)).

    Returns
    -------
    float or numpy.ndarray
        Robot i's term, elementwise: a float for floats, an array of the
        shape of ``e_x`` for arrays. V itself is ``terms.sum(axis=0)``.

    Examples
    --------
    One robot that estimates: 1/2 (0.3² + 0.4² + 0.2²) + 2/2 · (0.5/4) · (1² + 0.5²)
    = 0.145 + 0.15625:

    >>> round(lyapunov(0.3, 0.4, 0.2, 1.0, 0.0, 0.5, 0.0, 2.0, 0.5, 4.0, True), 12)
    0.30125
    >>> lyapunov(0.3, 0.4, 0.2, 1.0, 0.0, 0.5, 0.0, 2.0, 0.5, 4.0, False)   # pinned: no estimates
    0.14500000000000002
    >>> e = np.array([[0.3, 0.0], [0.1, 0.0]])      # two robots, two instants
    >>> z = np.zeros((2, 2))
    >>> terms = lyapunov(e, z, z, z, z, z, z, 2.0, np.array([1.0, 0.5]), np.array([1.0, 4.0]),
    ...                  np.array([False, True]))
    >>> terms.round(12).tolist()                     # robot by robot
    [[0.045, 0.0], [0.005, 0.0]]
    >>> terms.sum(axis=0).round(12).tolist()         # V at each instant
    [0.05, 0.0]
    """
    xp = namespace(e_x, e_y, xi_theta)
    if xp is FLOATS:
        V = 0.5 * (e_x * e_x + e_y * e_y + xi_theta * xi_theta)
        if estimates:
            V += 0.5 * k1 * P / gamma * (a_err_x * a_err_x + a_err_y * a_err_y
                                         + d_err_x * d_err_x + d_err_y * d_err_y)
        return V
    e_x, e_y, xi_theta = np.asarray(e_x, float), np.asarray(e_y, float), np.asarray(xi_theta, float)
    shape = (-1,) + (1,) * (e_x.ndim - 1)  # per-robot constants along the first axis
    weight = np.where(np.reshape(estimates, shape), 0.5 * k1 * np.reshape(P, shape)
                      / np.reshape(gamma, shape), 0.0)
    est = sum(np.square(np.asarray(v, float)) for v in (a_err_x, a_err_y, d_err_x, d_err_y))
    # where(): a pinned robot's placeholders never enter, even if they are not finite
    terms = 0.5 * (e_x * e_x + e_y * e_y + xi_theta * xi_theta) + np.where(weight > 0, weight * est,
                                                                             0.0)
    return terms

