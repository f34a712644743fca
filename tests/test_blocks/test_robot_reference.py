"""blocks.robot (1)-(2), blocks.reference (9) + docs/departures.md §7, blocks.estimator (15)."""

import math

import control as ct
import numpy as np
import pytest

from blocks.estimator import adaptive_law, make_estimator
from blocks.expressions import parse_expression
from blocks.reference import basis, heading, make_reference, reference_signals
from blocks.robot import body_velocity, euler_step, exact_arc, make_robot, unicycle_rates, wheel_speeds

SOLVER = dict(solve_ivp_method="RK45", solve_ivp_kwargs=dict(rtol=1e-11, atol=1e-12))


def run_robot(r, b, w_r, w_l, x0, T):
    robot = make_robot("robot_t", r, b)
    t = np.linspace(0.0, T, 801)
    U = np.vstack([np.full_like(t, w_r), np.full_like(t, w_l)])
    resp = ct.input_output_response(robot, t, U, X0=x0, **SOLVER)
    return resp.time, np.asarray(resp.states), np.asarray(resp.outputs)


@pytest.mark.parametrize("r,b,w_r,w_l", [(0.25, 0.75, 3.0, 1.0), (0.1, 0.4, -2.0, 5.0),
                                         (0.33, 1.2, 4.0, 3.7)])
def test_constant_wheel_speeds_give_a_circle(r, b, w_r, w_l):
    x0 = np.array([1.5, -0.7, 2.3])
    v, om = r * (w_r + w_l) / 2, r * (w_r - w_l) / (2 * b)
    rad = b * (w_r + w_l) / (w_r - w_l)  # = v/omega, signed
    centre = x0[:2] + rad * np.array([-math.sin(x0[2]), math.cos(x0[2])])
    T = 1.5 * 2 * math.pi / abs(om)  # one and a half turns
    t, X, Y = run_robot(r, b, w_r, w_l, x0, T)
    np.testing.assert_array_equal(X, Y)  # the pose is the output
    dist = np.hypot(X[0] - centre[0], X[1] - centre[1])
    np.testing.assert_allclose(dist, abs(rad), rtol=1e-8)
    np.testing.assert_allclose(X[2], x0[2] + om * t, rtol=1e-9, atol=1e-9)
    # and the closed-form arc
    th = x0[2] + om * t
    np.testing.assert_allclose(X[0], x0[0] + v / om * (np.sin(th) - math.sin(x0[2])), atol=1e-7)
    np.testing.assert_allclose(X[1], x0[1] - v / om * (np.cos(th) - math.cos(x0[2])), atol=1e-7)


def test_equal_wheel_speeds_give_a_straight_line():
    r, b, w = 0.25, 0.75, 2.6
    x0 = np.array([-1.0, 2.0, -0.9])
    t, X, _ = run_robot(r, b, w, w, x0, 10.0)
    np.testing.assert_allclose(X[2], x0[2], atol=1e-14)
    np.testing.assert_allclose(X[0], x0[0] + r * w * t * math.cos(x0[2]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(X[1], x0[1] + r * w * t * math.sin(x0[2]), rtol=1e-9, atol=1e-9)


def test_robot_rhs_is_equation_2_and_wheel_speeds_invert_u():
    r, b = 0.31, 0.62
    robot = make_robot("robot_t", r, b)
    x = [0.4, -1.1, 2.2]
    for wr, wl in [(1.3, -0.4), (-2.0, -2.0), (0.0, 3.1)]:
        exp = (r / 2) * np.array([[math.cos(x[2])] * 2, [math.sin(x[2])] * 2, [1 / b, -1 / b]]) \
            @ np.array([wr, wl])
        np.testing.assert_allclose(robot.dynamics(0.0, x, [wr, wl]), exp, rtol=1e-15, atol=1e-16)
        u1, u2 = (wr + wl) / 2, (wr - wl) / 2
        assert wheel_speeds(u1, u2) == pytest.approx((wr, wl), abs=1e-15)
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError):
            make_robot("robot_bad", bad, 0.5)
        with pytest.raises(ValueError):
            make_robot("robot_bad", 0.5, bad)


# ---------------------------------------------------------------- reference

def paper_rho():
    return (parse_expression("t"), parse_expression("sin(0.1*t)"))


def _fd(f, t, h):
    return (f(t + h) - f(t - h)) / (2 * h)


def test_body_velocity_is_the_forward_speed_and_turn_rate_of_2():
    # (2) as x_dot = v cos(theta), y_dot = v sin(theta), theta_dot = omega
    r, b = 0.033, 0.08
    for wr, wl in [(6.1, -2.3), (-1.0, -4.5), (3.3, 3.3)]:
        v, om = body_velocity(wr, wl, r, b)
        assert v == pytest.approx(r * (wr + wl) / 2, rel=1e-15)
        assert om == pytest.approx(r * (wr - wl) / (2 * b), rel=1e-15, abs=1e-18)
        for th in (0.3, 2.9, -1.7):
            assert unicycle_rates(th, wr, wl, r, b) == pytest.approx(
                (v * math.cos(th), v * math.sin(th), om), rel=1e-15, abs=1e-18)
    w = np.array([[1.0, 2.0], [-3.0, 0.5]])
    v, om = body_velocity(w[0], w[1], r, b)
    np.testing.assert_allclose(v, r * (w[0] + w[1]) / 2, rtol=1e-15)


def test_euler_step_is_one_forward_euler_step_and_leaves_the_arc_by_T_squared():
    r, b, wr, wl = 0.1, 0.2, 7.0, 3.0
    x0, y0, th0 = 0.3, -1.2, 2.5
    v, om = r * (wr + wl) / 2, r * (wr - wl) / (2 * b)
    for T in (0.1, 0.02):
        x, y, th = euler_step(x0, y0, th0, wr, wl, r, b, T)
        assert (x, y, th) == pytest.approx((x0 + T * v * math.cos(th0), y0 + T * v * math.sin(th0),
                                            th0 + T * om), rel=1e-15)
    # one step leaves the exact arc by |v| omega T^2 / 2 to leading order
    errs = []
    for T in (0.04, 0.02, 0.01):
        e = np.hypot(*(np.subtract(euler_step(x0, y0, th0, wr, wl, r, b, T)[:2],
                                   exact_arc(x0, y0, th0, wr, wl, r, b, T)[:2])))
        assert e == pytest.approx(abs(v) * abs(om) * T ** 2 / 2, rel=0.05)
        errs.append(e)
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)


def test_paper_reference_signals():
    ref = make_reference("reference", paper_rho(), (1.0, 10.0))
    ts = np.linspace(0.0, 100.0, 401)
    Y = np.array([ref.output(t, [], []) for t in ts]).T
    np.testing.assert_allclose(Y[0], ts, rtol=1e-15)
    np.testing.assert_allclose(Y[1], 10 * np.sin(0.1 * ts), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(Y[2], 1.0)
    np.testing.assert_allclose(Y[3], np.cos(0.1 * ts), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(Y[4], np.arctan2(np.cos(0.1 * ts), 1.0), rtol=1e-14, atol=1e-15)
    # theta_r_dot by central differences of theta_r
    h = 1e-4
    th = lambda t: math.atan2(math.cos(0.1 * t), 1.0)  # noqa: E731
    fd = np.array([_fd(th, t, h) for t in ts])
    np.testing.assert_allclose(Y[5], fd, rtol=1e-7, atol=1e-10)
    assert np.abs(Y[5]).max() > 0.05  # the paper's "s_r_dot is constant" is false (§7)
    np.testing.assert_allclose(Y[6:8], [ts, np.sin(0.1 * ts)], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(Y[10:12], [0 * ts, -0.01 * np.sin(0.1 * ts)], atol=1e-15)


def test_reference_theta_r_dot_is_fd_of_its_own_theta_r():
    """FD of the block's theta_r output (not of a formula) gives its theta_r_dot."""
    for rho, a, d in [(paper_rho(), (1.0, 10.0), (0.0, 0.0)),
                      ((parse_expression("3*cos(0.4*t) + 0.2*t"), parse_expression("sin(0.4*t)")),
                       (1.5, -2.0), (0.3, 4.0))]:
        ts = np.linspace(0.0, 60.0, 12001)
        Y = np.array([reference_signals(t, rho, a, d)[4:6] for t in ts]).T
        th, thd = Y
        thu = np.unwrap(th)
        dt = ts[1] - ts[0]
        fd = (thu[2:] - thu[:-2]) / (2 * dt)
        # error of the FD: dt^2/6 |theta'''| ; bound theta''' by FD of theta_dot twice
        d3 = np.abs(np.diff(thd, 2)).max() / dt**2
        tol = dt**2 / 6 * d3 * 1.5 + 1e-9
        np.testing.assert_allclose(thd[1:-1], fd, rtol=0, atol=tol)


def test_circle_reference_wraps_past_pi():
    # s_r = (1 + 3 cos(0.5 t), -2 + 3 sin(0.5 t)): theta_r = 0.5 t + pi/2, theta_r_dot = 0.5
    rho = (parse_expression("cos(0.5*t)"), parse_expression("sin(0.5*t)"))
    ref = make_reference("reference", rho, (3.0, 3.0), (1.0, -2.0))
    ts = np.linspace(0.0, 30.0, 3001)  # theta_r crosses +-pi at t = pi, 5 pi, 9 pi
    Y = np.array([ref.output(t, [], []) for t in ts]).T
    np.testing.assert_allclose(Y[0], 1 + 3 * np.cos(0.5 * ts), atol=1e-13)
    np.testing.assert_allclose(Y[1], -2 + 3 * np.sin(0.5 * ts), atol=1e-13)
    th = Y[4]
    assert th.max() <= math.pi and th.min() >= -math.pi
    assert np.count_nonzero(np.abs(np.diff(th)) > math.pi) >= 3  # wrapped
    thu = np.unwrap(th)
    np.testing.assert_allclose(thu, thu[0] + 0.5 * ts, atol=1e-12)
    assert thu[0] == pytest.approx(math.pi / 2, abs=1e-15)
    np.testing.assert_allclose(Y[5], 0.5, rtol=1e-13)
    dt = ts[1] - ts[0]
    np.testing.assert_allclose((thu[2:] - thu[:-2]) / (2 * dt), Y[5][1:-1], rtol=1e-10)


def test_heading_formula_and_standstill():
    vx, vy, ax, ay = -0.7, 1.9, 0.4, -2.2
    th, thd = heading(vx, vy, ax, ay)
    assert th == pytest.approx(math.atan2(1.9, -0.7), abs=1e-15)
    assert thd == pytest.approx((vx * ay - vy * ax) / (vx * vx + vy * vy), rel=1e-15)
    assert heading(0.0, 0.0, 3.0, -1.0) == (0.0, 0.0)


def test_basis_and_reference_refusals():
    with pytest.raises(TypeError):
        make_reference("reference", (math.sin, math.cos), (1.0, 1.0))
    with pytest.raises(ValueError):
        make_reference("reference", paper_rho(), (1.0, 1.0, 1.0))
    b = basis(math.exp, math.exp, math.exp)
    assert (b(1.0), b.d1(1.0), b.d2(1.0)) == (math.e, math.e, math.e)


# ---------------------------------------------------------------- estimator (15)

def test_estimator_is_equation_15():
    gamma = 3.7
    est = make_estimator("estimator_t", gamma)
    rng = np.random.default_rng(9)
    for _ in range(10):
        x = rng.normal(size=4)
        zx, zy, rx, ry = rng.normal(size=4) * [0.5, 0.5, 20, 1]
        exp = np.array([-gamma * rx * zx, -gamma * ry * zy, -gamma * zx, -gamma * zy])
        np.testing.assert_allclose(est.dynamics(0.0, x, [zx, zy, rx, ry]), exp, rtol=1e-15)
        np.testing.assert_array_equal(est.output(0.0, x, [zx, zy, rx, ry]), x)
        np.testing.assert_allclose(adaptive_law(rx, ry, zx, zy, gamma), exp, rtol=1e-15)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError):
            make_estimator("estimator_bad", bad)


def test_estimator_integrates_15():
    """Constant z and rho = (t, 1): a_hat_x(t) = a0 - gamma z_x t^2/2, d_hat(t) = d0 - gamma z t."""
    gamma = 2.5
    est = make_estimator("estimator_t", gamma)
    t = np.linspace(0.0, 4.0, 81)
    zx, zy = 0.3, -0.45
    U = np.vstack([np.full_like(t, zx), np.full_like(t, zy), t, np.ones_like(t)])
    x0 = [0.8, 1.2, 0.5, -0.5]
    resp = ct.input_output_response(est, t, U, X0=x0, **SOLVER)
    X = np.asarray(resp.states)
    np.testing.assert_allclose(X[0], 0.8 - gamma * zx * t**2 / 2, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(X[1], 1.2 - gamma * zy * t, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(X[2], 0.5 - gamma * zx * t, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(X[3], -0.5 - gamma * zy * t, rtol=1e-8, atol=1e-8)
