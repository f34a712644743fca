"""The estimated-heading option (docs/departures.md §7): theta_bar tracks atan2(rho_dot ⊙ a_hat)."""

import dataclasses

import numpy as np

from formation import simulate
from graphs import build_formation, default_scenario


def _wrap(a):
    return np.remainder(a + np.pi, 2 * np.pi) - np.pi


def test_estimated_heading_obeys_14_against_the_estimated_reference():
    sc = default_scenario().without_obstacles()
    sc = sc.replace(reference=dataclasses.replace(sc.reference, heading="estimated"))
    sys_ = build_formation(None, sc)
    assert "rho_ddot_x" in sys_.syslist[[s.name for s in sys_.syslist].index("controller_r2")].input_labels
    h = 0.002
    res = simulate(sys_, 6.0, output_step=h, rtol=1e-11, atol=1e-13)
    t = res.t
    rdx = 1.0                                  # rho_x = t
    rdy = 0.1 * np.cos(0.1 * t)                # rho_y = sin(0.1 t)
    ahx, ahy = res.signal("r2_a_hat_x"), res.signal("r2_a_hat_y")
    th_hat = np.unwrap(np.arctan2(rdy * ahy, rdx * ahx))  # independent of the controller code
    tb = np.unwrap(res.signal("r2_theta_bar"))
    k2 = sc.k2
    d_tb = (tb[2:] - tb[:-2]) / (2 * h)
    d_th = (th_hat[2:] - th_hat[:-2]) / (2 * h)
    resid = d_tb - d_th + k2 * _wrap(tb[1:-1] - th_hat[1:-1])
    scale = np.abs(d_tb).max()
    assert np.abs(resid[10:]).max() < 1e-4 * max(1.0, scale)
    # and it is NOT the broadcast heading that r2 tracks (the test can tell them apart)
    th_b = np.unwrap(res.signal("ref_theta_r"))
    resid_b = d_tb - (th_b[2:] - th_b[:-2]) / (2 * h) + k2 * _wrap(tb[1:-1] - th_b[1:-1])
    assert np.abs(resid_b[10:]).max() > 1e-2
    # the pinned robot r1 still tracks the broadcast heading
    tb1 = np.unwrap(res.signal("r1_theta_bar"))
    r1 = (tb1[2:] - tb1[:-2]) / (2 * h) - (th_b[2:] - th_b[:-2]) / (2 * h) + k2 * _wrap(tb1[1:-1] - th_b[1:-1])
    assert np.abs(r1[10:]).max() < 1e-4 * max(1.0, np.abs(tb1).max())
