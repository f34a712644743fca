"""blocks.lyapunov against (16) written out by hand, and against its derivative (19)."""

import math

import numpy as np
import pytest

from blocks.lyapunov import lyapunov

# three robots, one instant: robot 0 pinned, robots 1 and 2 estimate
E_X = [0.37, -1.25, 0.08]
E_Y = [-0.61, 0.44, 2.3]
XI = [0.9, -2.7, 0.015]
A_ERR = [(5.0, -3.0), (0.2, 8.8), (-0.35, 1.1)]  # robot 0's are placeholders: it is pinned
D_ERR = [(7.0, 7.0), (-0.5, -0.5), (0.42, -1.3)]
K1 = 1.7
P = [2.0, 0.8, 1.25]
GAMMA = [1.0, 4.0, 0.3]
EST = [False, True, True]


def by_hand():
    """(16) term by term with plain floats: 1/2 sum (e^2 + xi^2) + k1/2 sum_(mu=0) P/gamma |err|^2."""
    V = 0.0
    for i in range(3):
        V += (E_X[i] ** 2 + E_Y[i] ** 2 + XI[i] ** 2) / 2
        if EST[i]:
            sq = A_ERR[i][0] ** 2 + A_ERR[i][1] ** 2 + D_ERR[i][0] ** 2 + D_ERR[i][1] ** 2
            V += K1 / 2 * P[i] / GAMMA[i] * sq
    return V


def arrays():
    ax, ay = (np.array([a[k] for a in A_ERR]) for k in (0, 1))
    dx, dy = (np.array([d[k] for d in D_ERR]) for k in (0, 1))
    return (np.array(E_X), np.array(E_Y), np.array(XI), ax, ay, dx, dy, K1, np.array(P),
            np.array(GAMMA), np.array(EST))


def test_arrays_sum_the_hand_computation():
    terms = lyapunov(*arrays())
    assert terms.shape == (3,)  # one term per robot, never summed inside
    assert terms.sum() == pytest.approx(by_hand(), rel=1e-14)


def test_arrays_are_the_float_terms_elementwise():
    """One meaning for floats and arrays: robot i's term, at every entry."""
    terms = lyapunov(*arrays())
    for i in range(3):
        one = lyapunov(E_X[i], E_Y[i], XI[i], *A_ERR[i], *D_ERR[i], K1, P[i], GAMMA[i], EST[i])
        assert terms[i] == pytest.approx(one, rel=1e-15)


def test_floats_give_each_robot_its_term():
    total = sum(lyapunov(E_X[i], E_Y[i], XI[i], *A_ERR[i], *D_ERR[i], K1, P[i], GAMMA[i], EST[i])
                for i in range(3))
    assert total == pytest.approx(by_hand(), rel=1e-14)


def test_a_pinned_robot_has_no_estimation_term():
    args = list(arrays())
    args[3] = np.array([np.nan, 0.2, -0.35])  # a pinned robot's placeholder never enters
    assert np.all(np.isfinite(lyapunov(*args)))
    pinned_only = lyapunov(E_X[0], E_Y[0], XI[0], 1e3, 1e3, 1e3, 1e3, K1, P[0], GAMMA[0], False)
    assert pinned_only == pytest.approx((E_X[0] ** 2 + E_Y[0] ** 2 + XI[0] ** 2) / 2, rel=1e-15)


def test_time_series_shape_and_values():
    ex, ey, xi, ax, ay, dx, dy, k1, p, g, est = arrays()
    scale = np.array([1.0, 0.5, 2.0])  # the same robots at three instants, errors scaled
    terms = lyapunov(*(v[:, None] * scale for v in (ex, ey, xi, ax, ay, dx, dy)), k1, p, g, est)
    assert terms.shape == (3, 3)  # robots x instants
    series = terms.sum(axis=0)
    np.testing.assert_allclose(series, by_hand() * scale**2, rtol=1e-14)


def test_derivative_along_the_error_dynamics_is_19():
    """Along (14)-(15) with xi = e - rho ⊙ a~ - d~ (docs/departures.md §5), dV/dt is (19).

    Two robots, r1 pinned and r2 estimating (the paper's chain, L + U = [[1, 0], [-1, 1]]),
    one axis with rho = 3 and both axes' errors moving: the finite difference of V
    along the flow equals -(k1/2) xi^T Q xi - k2 |xi_theta|^2.
    """
    k1, k2 = 2.0, 1.5
    Pv = np.array([1.0, 0.5])
    gam = np.array([1.0, 4.0])
    M = np.array([[1.0, 0.0], [-1.0, 1.0]])
    rho = np.array([3.0, -0.7])  # (rho_x, rho_y), frozen over the tiny step
    est = np.array([False, True])

    def flow(state):
        e, at, dt, th = state  # e: (2 robots, 2 axes); at, dt: (2, 2) (robot 0 unused); th: (2,)
        xi = e - est[:, None] * (rho * at + dt)  # xi_i = e_i - (rho ⊙ a~_i + d~_i)
        z = M @ xi  # per axis: (L + U) xi
        de = -k1 * Pv[:, None] * z  # (14)
        dat = est[:, None] * gam[:, None] * rho * z  # a~' = -a_hat' = gamma rho z, (15)
        ddt = est[:, None] * gam[:, None] * z
        return (de, dat, ddt, -k2 * th), xi

    def V(state):
        e, at, dt, th = state
        return lyapunov(e[:, 0], e[:, 1], th, at[:, 0], at[:, 1], dt[:, 0], dt[:, 1], k1, Pv,
                        gam, est).sum()

    state = (np.array([[0.4, -0.3], [1.1, 0.6]]), np.array([[0.0, 0.0], [0.25, -2.0]]),
             np.array([[0.0, 0.0], [0.5, 0.3]]), np.array([0.2, -0.4]))
    (de, dat, ddt, dth), xi = flow(state)
    h = 1e-6
    plus = tuple(s + h * v for s, v in zip(state, (de, dat, ddt, dth)))
    minus = tuple(s - h * v for s, v in zip(state, (de, dat, ddt, dth)))
    fd = (V(plus) - V(minus)) / (2 * h)
    Q = Pv[:, None] * M + (Pv[:, None] * M).T
    rhs = -0.5 * k1 * sum(xi[:, a] @ Q @ xi[:, a] for a in range(2)) - k2 * (state[3] ** 2).sum()
    assert rhs < -0.1  # a real decrease, not 0 = 0
    assert fd == pytest.approx(rhs, rel=1e-7)
