"""blocks.offsets (docs/departures.md §21): the quintic, q_i(t) and q_dot_i(t), the block.

Derivatives are checked against central finite differences, the reshape against a
small independent implementation of §21's piecewise form (q = q_old + (q_new -
q_old) sigma, one reshape at a time), never against the module's own numbers.
"""

import math

import numpy as np
import pytest

from blocks.controller import ControllerGains, known_rate, make_controller
from blocks.expressions import parse_expression
from blocks.obstacle_field import exchanged_point, make_obstacle_field
from blocks.offsets import Offsets, make_offset, quintic


def fd(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


def sigma_by_hand(s):
    """10 s^3 - 15 s^4 + 6 s^5 on [0, 1], 0 before, 1 after (§21)."""
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


# ---------------------------------------------------------------- the quintic

def test_quintic_ends_and_derivatives():
    for s in (0.0, 1.0):
        sig, d = quintic(s)
        assert sig == s and d == 0.0
    for s in np.linspace(0.03, 0.97, 17):
        sig, d = quintic(float(s))
        assert sig == pytest.approx(sigma_by_hand(s), abs=1e-15)
        assert d == pytest.approx(fd(lambda u: sigma_by_hand(u), float(s)), abs=1e-8)
    # C^2 at both ends: sigma'' -> 0 (a finite difference of sigma' next to the ends)
    for s in (1e-4, 1 - 1e-4):
        assert abs(fd(lambda u: quintic(u)[1], s, 1e-6)) < 1e-2
    s = np.linspace(0, 1, 101)
    assert np.all(np.diff(quintic(s)[0]) > 0)  # rises monotonically
    assert quintic(-3.0) == (0.0, 0.0) and quintic(7.0) == (1.0, 0.0)  # clamped


# ---------------------------------------------------------------- q(t)

def _by_hand(q0, steps, t):
    """§21 as written: the steps one at a time, from the value q has."""
    q = np.array(q0, dtype=float)
    for t0, D, new in sorted(steps):
        if t < t0:
            break
        new = np.array(new, dtype=float)
        if t < t0 + D:
            return q + (new - q) * sigma_by_hand((t - t0) / D)
        q = new
    return q


def test_successive_reshapes_follow_the_piecewise_quintic():
    steps = [(2.0, 3.0, (1.5, -0.5)), (5.0, 1.5, (-0.7, 2.0)), (9.0, 0.4, (0.0, 0.3))]
    offs = Offsets([(0.4, 1.1), (3.0, -2.0)], reshapes=[(0, *s) for s in steps])
    assert offs.changes(0) and not offs.changes(1) and offs.changing
    for t in np.linspace(0.0, 12.0, 241):
        qx, qy, dx, dy = offs.at(float(t))
        np.testing.assert_allclose([qx[0], qy[0]], _by_hand((0.4, 1.1), steps, t), atol=1e-14)
        num = fd(lambda u: np.array(_by_hand((0.4, 1.1), steps, u)), float(t))
        np.testing.assert_allclose([dx[0], dy[0]], num, atol=1e-7)
        assert (qx[1], qy[1], dx[1], dy[1]) == (3.0, -2.0, 0.0, 0.0)
    # continuous where a reshape ends and the next begins (touching is allowed)
    touch = Offsets([(0.0, 0.0)], reshapes=[(0, 1.0, 1.0, (2.0, 0.0)), (0, 2.0, 1.0, (2.0, 5.0))])
    a, b = touch.at(2.0 - 1e-9), touch.at(2.0 + 1e-9)
    assert abs(a[0][0] - b[0][0]) < 1e-8 and abs(a[1][0] - b[1][0]) < 1e-8


def test_expression_offsets_are_differentiated_exactly():
    offs = Offsets([(parse_expression("1.5*cos(0.3*t)"), parse_expression("1.5*sin(0.3*t)")),
                    (2.0, parse_expression("t**2/10"))])
    for t in (0.0, 1.7, 8.25):
        qx, qy, dx, dy = offs.at(t)
        assert qx[0] == pytest.approx(1.5 * math.cos(0.3 * t), abs=1e-15)
        assert (dx[0], dy[0]) == pytest.approx((-0.45 * math.sin(0.3 * t), 0.45 * math.cos(0.3 * t)),
                                               abs=1e-15)
        assert (qx[1], qy[1], dx[1], dy[1]) == pytest.approx((2.0, t * t / 10, 0.0, t / 5), abs=1e-15)


def test_times_at_once_give_each_time():
    offs = Offsets([(parse_expression("sin(t)"), 1.0), (0.0, 0.0), (1.0, 2.0)],
                   reshapes=[(1, 1.0, 2.0, (0.5, -1.0)), (2, 0.5, 1.0, (0.0, 0.0))])
    times = np.array([0.0, 0.7, 1.3, 2.9, 4.0])
    many = offs.at(times)
    assert all(a.shape == (3, 5) for a in many)
    for k, t in enumerate(times.tolist()):
        one = offs.at(t)
        for a, b in zip(many, one):
            np.testing.assert_allclose(a[:, k], b, rtol=0, atol=2e-16)
    px, py = offs.paths(times)
    np.testing.assert_array_equal(px, many[0])


def test_one_robot_is_its_row_of_the_set_to_the_bit():
    offs = Offsets([(0.1, 0.2), (parse_expression("cos(t)"), 0.5), (1.0, 3.0)],
                   reshapes=[(0, 1.0, 2.0, (0.7, 0.3)), (0, 3.5, 1.0, (-0.2, 0.9)),
                             (2, 0.0, 5.0, (1.0 / 3.0, 2.0 / 7.0))])
    for i in range(3):
        mine = offs.robot(i)
        assert len(mine) == 1 and mine.changing == offs.changes(i)
        for t in (0.0, 1.37, 2.2, 3.9, 6.0):
            for a, b in zip(mine.at(t), offs.at(t)):
                assert a[0] == b[i]


@pytest.mark.parametrize("reshapes, offsets, why", [
    ([(0, 1.0, 2.0, (1.0, 0.0)), (0, 2.5, 1.0, (0.0, 0.0))], [(0.0, 0.0)], "overlap"),
    ([(0, 1.0, 0.0, (1.0, 0.0))], [(0.0, 0.0)], "duration > 0"),
    ([(0, 1.0, -1.0, (1.0, 0.0))], [(0.0, 0.0)], "duration > 0"),
    ([(0, 1.0, 1.0, (math.nan, 0.0))], [(0.0, 0.0)], "finite"),
    ([(0, 1.0, 1.0, (1.0, 0.0))], [(parse_expression("t"), 0.0)], "expression"),
    ([(3, 1.0, 1.0, (1.0, 0.0))], [(0.0, 0.0)], "there are 1 robots"),
])
def test_refused(reshapes, offsets, why):
    with pytest.raises(ValueError, match=why):
        Offsets(offsets, reshapes)


# ---------------------------------------------------------------- the blocks

def test_offset_block_outputs_q_and_q_dot():
    one = Offsets([(0.0, 1.0)], reshapes=[(0, 2.0, 4.0, (2.0, -1.0))])
    blk = make_offset("offset_r1", one, dt=0.02)
    assert blk.output_labels == ["q_x", "q_y", "q_dot_x", "q_dot_y"] and blk.ninputs == 0
    y = blk.output(4.0, [], [])  # half-way: q = q0 + (q1 - q0)/2, q_dot = (q1 - q0) 1.875/4
    np.testing.assert_allclose(y, [1.0, 0.0, 2.0 * 1.875 / 4, -2.0 * 1.875 / 4], rtol=1e-15)
    with pytest.raises(ValueError, match="one robot"):
        make_offset("offset_x", Offsets([(0.0, 0.0), (1.0, 1.0)]))


def test_known_rate_adds_the_two_and_keeps_none():
    assert known_rate(None, None) is None
    assert known_rate((1.0, 2.0), None) == (1.0, 2.0)
    wx, wy = known_rate((np.array([1.0, 2.0]), np.array([0.5, 0.0])), (np.array([0.25, -2.0]),
                                                                      np.array([1.0, 1.0])))
    assert wx.tolist() == [1.25, 0.0] and wy.tolist() == [1.5, 1.0]


def test_field_block_m_carries_the_offset_signal():
    blk = make_obstacle_field("field_r1", offset_inputs=True)
    assert blk.input_labels == ["px", "py", "q_x", "q_y"]
    y = blk.output(0.0, [], [1.0, 2.0, 0.3, -0.4])
    assert (y[6], y[7]) == exchanged_point(1.0, 2.0, 0.3, -0.4, 0.0, 0.0)


def _controller_inputs(rng, n):
    u = rng.normal(size=n)
    u[6] = 0.3  # dh3
    u[9:15] = 0.0  # no field: E = J = 0, not inside
    return u


def test_controller_with_an_offset_signal_asks_omega0_minus_q_dot():
    """The same robot, its offset a signal: with q_dot = 0 it is the constant-offset block;
    the q_dot it reads moves s_bar_dot = nu by -q_dot (no field: I - J_E = I), which the
    safety-stage outputs show directly."""
    rng = np.random.default_rng(4)
    q = (1.3, -0.7)
    g = ControllerGains(1.5, 2.0, 0.7, 1.0, q, 0.2, 0.6)
    plain = make_controller("controller_r1", g, lu_row=[1.0], safety=True)
    sig = make_controller("controller_r1", g, lu_row=[1.0], safety=True, offset=True)
    assert sig.input_labels[-4:] == ["q_x", "q_y", "q_dot_x", "q_dot_y"]
    u = _controller_inputs(rng, plain.ninputs)
    u[3] = 0.4  # theta
    base = plain.output(0.0, [], u)
    same = sig.output(0.0, [], np.concatenate([u, [*q, 0.0, 0.0]]))
    np.testing.assert_array_equal(base, same)
    qd = (0.9, -1.6)
    moved = sig.output(0.0, [], np.concatenate([u, [*q, *qd]]))
    names = sig.output_labels
    nu = [names.index("nu_nom_x"), names.index("nu_nom_y")]
    np.testing.assert_allclose(moved[nu], base[nu] - np.array(qd), rtol=1e-13)
    # and m = s_bar + q(t): another q moves m and z
    other = sig.output(0.0, [], np.concatenate([u, [0.0, 0.0, 0.0, 0.0]]))
    m = [names.index("m_x"), names.index("m_y")]
    np.testing.assert_allclose(base[m] - other[m], q, rtol=1e-13)
