"""Estimating d only (``reference.estimate = "d"``, docs/departures.md §22).

The law: a_hat_dot = 0, d_hat_dot = -gamma z (normalized: / (1 + |rho|^2)), written
once in blocks.estimator.adaptive_law and read by the estimator block, the
controller's feed-forward and the traced kernels alike.
"""

import numpy as np
import pytest

from blocks.controller import ControllerGains, control_law
from blocks.estimator import adaptive_law, estimate_after_hold, make_estimator
from blocks.numerics import FLOATS
from blocks.trace import TRACE, Tape

RHO, Z, GAMMA = (7.5, -3.25), (0.4, -0.15), 2.5


@pytest.mark.parametrize("normalized", [False, True])
def test_d_only_is_the_d_half_of_15(normalized):
    n = 1.0 + RHO[0] ** 2 + RHO[1] ** 2 if normalized else 1.0
    got = adaptive_law(*RHO, *Z, GAMMA, normalized, known_a=True)
    assert got[:2] == (0.0, 0.0)
    assert got[2:] == pytest.approx((-GAMMA * Z[0] / n, -GAMMA * Z[1] / n), rel=1e-15)
    # the same d_hat_dot as the paper's law, which also moves a_hat
    full = adaptive_law(*RHO, *Z, GAMMA, normalized)
    assert got[2:] == full[2:] and full[0] == pytest.approx(-GAMMA * RHO[0] * Z[0] / n)


def test_arrays_with_a_flag_per_robot():
    rho_x, rho_y = np.array([7.5, -2.0, 0.3]), np.array([-3.25, 1.0, 4.0])
    z_x, z_y = np.array([0.4, -0.1, 0.2]), np.array([-0.15, 0.3, -0.5])
    gamma = np.array([2.5, 1.0, 4.0])
    known = np.array([True, False, True])
    norm = np.array([False, True, True])
    got = adaptive_law(rho_x, rho_y, z_x, z_y, gamma, norm, known)
    for i in range(3):
        want = adaptive_law(float(rho_x[i]), float(rho_y[i]), float(z_x[i]), float(z_y[i]),
                            float(gamma[i]), bool(norm[i]), bool(known[i]))
        assert [float(g[i]) for g in got] == pytest.approx(want, rel=1e-15, abs=0)


@pytest.mark.parametrize("normalized", [False, True])
def test_traced_law_is_the_float_law(normalized):
    tape = Tape()
    args = tape.inputs(0, 5)
    tape.output(adaptive_law(*args, normalized, True))
    kern = tape.function()
    got = [0.0] * 4
    kern([*RHO, *Z, GAMMA], got)
    assert got == list(adaptive_law(*RHO, *Z, GAMMA, normalized, True))


def test_estimator_block_keeps_a_hat_and_moves_d_hat():
    est = make_estimator("estimator_r2", GAMMA, known_a=True)
    x = [1.0, 1.0, 0.3, -0.2]
    u = [Z[0], Z[1], RHO[0], RHO[1]]
    assert est.dynamics(0.0, x, u).tolist() == [0.0, 0.0, -GAMMA * Z[0], -GAMMA * Z[1]]
    T = 0.02
    sampled = make_estimator("estimator_r2", GAMMA, dt=T, known_a=True, normalized=True)
    n = 1.0 + RHO[0] ** 2 + RHO[1] ** 2
    want = [1.0, 1.0, 0.3 - T * GAMMA * Z[0] / n, -0.2 - T * GAMMA * Z[1] / n]
    assert sampled.dynamics(0.0, x, u).tolist() == pytest.approx(want, rel=1e-15)
    assert estimate_after_hold(0.3, -GAMMA * Z[0] / n, T) == pytest.approx(want[2], rel=1e-15)


def test_feed_forward_of_an_unpinned_robot_is_rho_dot_a_plus_d_hat_dot():
    """(13)'s ff = rho_dot ⊙ a_hat + rho ⊙ a_hat_dot + d_hat_dot with a_hat_dot = 0: the law
    returns the rates it used, and a_hat_dot is 0 only with known_a."""
    ref = (8.0, -3.0, 0.7, 0.2, 0.28, 0.05, *RHO, 0.7, 0.2, 0.01, -0.03)
    est = (1.0, 1.0, 0.4, -0.3)
    kw = dict(k1=2.0, k2=1.5, P=0.5, mu=0.0, offset=(1.5, -1.0), wheel_radius=0.25,
              half_axle=0.75, gamma=GAMMA)
    g_d, g_ad = ControllerGains(**kw, known_a=True), ControllerGains(**kw)
    args = (0.4, 0.35, 0.03, 0.02, 0.09, -0.01, 0.05, 0.0, 0.0, 0.0, 0.0,
            9.1, -2.7, *Z, ref, est)
    out_d = control_law(*args, g_d, xp=FLOATS)
    out_ad = control_law(*args, g_ad, xp=FLOATS)
    assert out_d[3:5] == (0.0, 0.0) and out_d[5:7] == pytest.approx((-GAMMA * Z[0],
                                                                      -GAMMA * Z[1]))
    assert out_ad[3] == pytest.approx(-GAMMA * RHO[0] * Z[0])
    assert out_d[:3] != out_ad[:3]  # the feed-forward differs by rho ⊙ a_hat_dot
    # the estimated reference's error e = m - (rho ⊙ a_hat + d_hat) is the same
    assert out_d[7:9] == pytest.approx((9.1 - (RHO[0] + 0.4), -2.7 - (RHO[1] - 0.3)))
