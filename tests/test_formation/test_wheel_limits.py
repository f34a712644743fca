"""Wheel-speed limits in continuous time: scale, never clip (docs/departures.md §13).

The law's factor c = min(1, w_max / max(|w_r|, |w_l|)) (and, in sampled time,
zeta_step rate / |zeta_dot|) multiplies w_r, w_l and zeta_dot. What the
robot does with the scaled wheel speeds is reconstructed here from (2) and
the derivative of (5), as tests/test_graphs/test_parameters.py does: the transformed
point's velocity (s_bar_dot, theta_bar_dot) must be c times the unlimited
one, so the direction is kept and every safety condition a . nu >= -beta
(beta >= 0) survives the scaling. Then the paper's data with 20 and 10 rad/s
wheels, in both engines.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from blocks.controller import ControllerGains, control_law, wheel_scaling
from blocks.transformer import transverse_function
from formation.engines import build_system
from formation.metrics import formation_errors, run_metrics
from formation.simulate import simulate
from graphs.scenario import default_scenario, parse_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.baseline_numpy import sinc_cosc  # noqa: E402  (the baselines' (3), not blocks/)

# ---------------------------------------------------------------- the robot's side, written here


def h_and_dh(zeta, w1, w2):
    """(3) and d/dzeta, from the formulas."""
    h3, dh3 = w2 * math.cos(zeta), -w2 * math.sin(zeta)
    S, dS, C, dC = sinc_cosc(h3)
    a, da = w1 * math.sin(zeta), w1 * math.cos(zeta)
    return (np.array([a * S, a * C]), h3,
            np.array([da * S + a * dS * dh3, da * C + a * dC * dh3]), dh3)


def rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def drot(a):
    return np.array([[-math.sin(a), -math.cos(a)], [math.cos(a), -math.sin(a)]])


def transformed_velocity(theta, zeta, w1, w2, r, b, w_r, w_l, zeta_dot):
    """(s_bar_dot, theta_bar_dot) of a robot driven by w_r, w_l, zeta_dot: (2) and d/dt (5)."""
    h12, h3, dh12, dh3 = h_and_dh(zeta, w1, w2)
    tb = theta - h3
    v = r * (w_r + w_l) / 2
    omega = r * (w_r - w_l) / (2 * b)
    tb_dot = omega - dh3 * zeta_dot
    s_dot = (v * np.array([math.cos(theta), math.sin(theta)]) + rot(tb) @ dh12 * zeta_dot
             + drot(tb) @ h12 * tb_dot)
    return np.array([*s_dot, tb_dot])


def wrap(a):
    return math.remainder(a, 2 * math.pi)


# ---------------------------------------------------------------- random states and gains

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def law_cases(draw):
    f = lambda lo, hi: draw(st.floats(lo, hi, **finite))  # noqa: E731
    c = dict(
        theta=f(-math.pi, math.pi), zeta=f(-6.0, 6.0), w1=f(0.05, 0.5), w2=f(0.2, 1.5),
        r=f(0.05, 0.5), b=f(0.1, 1.0), k1=f(0.3, 4.0), k2=f(0.3, 4.0), P=f(0.2, 3.0),
        pinned=draw(st.booleans()), gamma=f(0.1, 6.0), normalized=draw(st.booleans()),
        J=(f(-0.4, 0.4), f(-0.3, 0.3), f(-0.4, 0.4)),
        m=(f(-20.0, 20.0), f(-20.0, 20.0)), z=(f(-3.0, 3.0), f(-3.0, 3.0)),
        ref=[f(-20.0, 20.0), f(-20.0, 20.0), f(-3.0, 3.0), f(-3.0, 3.0), f(-math.pi, math.pi),
             f(-1.0, 1.0), f(-20.0, 20.0), f(-2.0, 2.0), f(-2.0, 2.0), f(-2.0, 2.0), 0.0, 0.0],
        est=(f(-5.0, 5.0), f(-5.0, 5.0), f(-2.0, 2.0), f(-2.0, 2.0)),
        frac=f(0.02, 3.0),  # w_max / the unlimited peak: binding below 1
        zfrac=draw(st.one_of(st.just(math.inf), st.floats(0.02, 3.0, **finite))),
    )
    return c


def evaluate(c, w_max=math.inf, zeta_dot_max=math.inf):
    h1, h2, h3, dh1, dh2, dh3 = transverse_function(c["zeta"], c["w1"], c["w2"])
    g = ControllerGains(k1=c["k1"], k2=c["k2"], P=c["P"], mu=1.0 if c["pinned"] else 0.0,
                        offset=(0.0, 0.0), wheel_radius=c["r"], half_axle=c["b"],
                        gamma=c["gamma"], max_wheel_speed=w_max, zeta_dot_max=zeta_dot_max,
                        normalized=c["normalized"])
    Jxx, Jxy, Jyy = c["J"]
    return control_law(c["theta"], c["theta"] - h3, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, 0.0,
                       *c["m"], *c["z"], tuple(c["ref"]), None if c["pinned"] else c["est"], g)


def velocity(c, law):
    wr, wl, zd = law[:3]
    return transformed_velocity(c["theta"], c["zeta"], c["w1"], c["w2"], c["r"], c["b"], wr, wl, zd)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(law_cases())
def test_scaling_preserves_the_direction_of_the_transformed_velocity(c):
    free = evaluate(c)
    assume(free[9] == 0.0)  # no fault
    wr, wl, zd = free[:3]
    peak = max(abs(wr), abs(wl))
    assume(peak > 1e-6 and abs(zd) > 1e-9)
    nu = velocity(c, free)
    # the unlimited law does what (13)-(14) say: theta_bar_dot = W, (I - J_E) s_bar_dot = Omega0
    W = -c["k2"] * wrap(c["theta"] - h_and_dh(c["zeta"], c["w1"], c["w2"])[1] - c["ref"][4]) + c["ref"][5]
    assert nu[2] == pytest.approx(W, rel=1e-8, abs=1e-9)
    assert free[12] == 1.0
    w_max = c["frac"] * peak
    zd_max = c["zfrac"] * abs(zd)
    lim = evaluate(c, w_max, zd_max)
    assert lim[9] == 0.0
    expected_c = min(1.0, w_max / peak, zd_max / abs(zd))
    assert lim[12] == pytest.approx(expected_c, rel=1e-12)
    np.testing.assert_allclose(lim[:3], np.multiply(expected_c, free[:3]), rtol=1e-12, atol=0)
    assert max(abs(lim[0]), abs(lim[1])) <= w_max * (1 + 1e-12)
    assert abs(lim[2]) <= zd_max * (1 + 1e-12)
    # the same direction, c times as fast
    np.testing.assert_allclose(velocity(c, lim), expected_c * nu, rtol=1e-9,
                               atol=1e-11 * (1 + np.abs(nu).max()))
    # the estimator and the error are not scaled
    np.testing.assert_array_equal(lim[3:9], free[3:9])


@settings(max_examples=200, deadline=None)
@given(law_cases(), st.floats(0.0, math.pi * 2, **finite), st.floats(0.0, 1.0, **finite))
def test_scaling_keeps_a_safety_condition(c, angle, slack):
    """If a . nu >= -beta with beta >= 0 holds for the unlimited command, it holds scaled."""
    free = evaluate(c)
    assume(free[9] == 0.0)
    peak = max(abs(free[0]), abs(free[1]))
    assume(peak > 1e-6)
    nu = velocity(c, free)[:2]
    a = np.array([math.cos(angle), math.sin(angle)]) * (0.5 + slack)
    beta = max(0.0, -(a @ nu)) + slack * np.linalg.norm(nu)  # the condition holds, maybe tightly
    assert a @ nu >= -beta - 1e-12
    lim = evaluate(c, c["frac"] * peak)
    nu_c = velocity(c, lim)[:2]
    assert a @ nu_c >= -beta - 1e-9 * (1 + np.linalg.norm(nu))


def test_clipping_each_wheel_would_turn_the_transformed_point():
    """The contrast that makes the property above non-trivial: clip w_r, w_l separately and
    the transformed point leaves the commanded direction (docs/departures.md §13)."""
    c = dict(theta=0.4, zeta=0.9, w1=0.1, w2=1.0, r=0.25, b=0.75, k1=2.0, k2=2.0, P=1.0,
             pinned=True, gamma=1.0, normalized=False, J=(0.0, 0.0, 0.0), m=(3.0, 1.0),
             z=(1.2, -0.7), ref=[2.0, 1.5, 1.0, 0.3, 0.29, 0.0, 2.0, 0.15, 1.0, 0.03, 0.0, 0.0],
             est=(0, 0, 0, 0))
    free = evaluate(c)
    wr, wl, zd = free[:3]
    w_max = 0.5 * (abs(wr) + abs(wl))
    assert min(abs(wr), abs(wl)) < w_max < max(abs(wr), abs(wl))  # only one wheel is clipped
    nu = velocity(c, free)
    scaled = velocity(c, evaluate(c, w_max))
    clipped = transformed_velocity(c["theta"], c["zeta"], c["w1"], c["w2"], c["r"], c["b"],
                                   np.clip(wr, -w_max, w_max), np.clip(wl, -w_max, w_max), zd)

    def angle(u, v):
        return math.atan2(np.linalg.norm(np.cross(u, v)), u @ v)

    assert angle(scaled, nu) < 1e-9
    assert angle(clipped, nu) > 0.05


def test_wheel_scaling_factor():
    assert wheel_scaling(30.0, -10.0, 2.0, 20.0, math.inf) == pytest.approx(2 / 3)
    assert wheel_scaling(-30.0, 45.0, 2.0, 20.0, math.inf) == pytest.approx(20 / 45)
    assert wheel_scaling(3.0, 1.0, 40.0, 20.0, 15.0) == pytest.approx(0.375)
    assert wheel_scaling(3.0, 1.0, 4.0, 20.0, 15.0) == 1.0
    assert wheel_scaling(0.0, 0.0, 0.0, 20.0, 15.0) == 1.0
    got = wheel_scaling(np.array([30.0, 1.0]), np.array([0.0, -50.0]), np.array([0.0, 1.0]),
                        np.array([20.0, 25.0]), np.array([math.inf, math.inf]))
    np.testing.assert_allclose(got, [2 / 3, 0.5])


# ---------------------------------------------------------------- the paper's data, continuous time


def limited_paper(w_max):
    doc = default_scenario().to_document()
    for r in doc["robots"]:
        r["max_wheel_speed"] = w_max
    return parse_scenario(doc, source=f"paper, w_max = {w_max:g}")


def late_errors(res, sc):
    err = formation_errors(res.response, sc)
    return {r: float(e[res.t >= 50.0].max()) for r, e in err.items()}


def peak_wheel(res):
    return max(float(np.abs(res.signal(f"{r}_{s}")).max()) for r in ("r1", "r2")
               for s in ("w_r", "w_l"))


def test_the_paper_needs_fast_wheels_without_a_limit():
    """The unlimited law asks for about 1,097 rad/s within 0.1 s (docs/departures.md §9)."""
    res = simulate(build_system("fused", scenario=default_scenario()), 0.2, output_step=0.001)
    assert peak_wheel(res) > 1000.0


@pytest.mark.parametrize("engine", ["fused", "blocks"])
def test_paper_with_20_rad_s_wheels_forms_as_without_a_limit(engine):
    """§13: late errors (t in [50, 100]) 0.100 and 0.252; measured 0.1000 and 0.2519."""
    sc = limited_paper(20.0)
    res = simulate(build_system(engine, scenario=sc), 100.0)
    assert res.complete
    err = late_errors(res, sc)
    assert err["r1"] <= 0.15 and err["r2"] <= 0.3
    assert err["r1"] == pytest.approx(0.1000, abs=1e-3)
    assert err["r2"] == pytest.approx(0.2519, abs=1e-3)
    assert peak_wheel(res) <= 20.0 + 1e-9
    m = run_metrics(res, sc)
    # the limit binds (r1 1.05 %, r2 7.65 % of the rows), the wheel speed reaches it
    assert m["robots"]["r1"]["saturated_fraction"] == pytest.approx(0.0105, abs=2e-3)
    assert m["robots"]["r2"]["saturated_fraction"] == pytest.approx(0.0765, abs=5e-3)
    assert peak_wheel(res) == pytest.approx(20.0, abs=1e-9)


def test_paper_with_10_rad_s_wheels_slows_robot_2():
    """§13: late maximum error 2.17 for robot 2 (measured 2.1719 over t in [50, 100])."""
    sc = limited_paper(10.0)
    res = simulate(build_system("fused", scenario=sc), 100.0)
    assert res.complete
    err = late_errors(res, sc)
    assert err["r2"] == pytest.approx(2.17, abs=0.01)
    assert err["r1"] == pytest.approx(0.1000, abs=1e-3)  # robot 1 still forms
    assert peak_wheel(res) <= 10.0 + 1e-9
    assert run_metrics(res, sc)["robots"]["r2"]["saturated_fraction"] > 0.3
