"""blocks.transformer against (3)-(6), docs/departures.md §1 and §3, and finite differences.

Every expectation is written here from the equations with numpy; the
functions under test are only called to produce the values being checked.
"""

import math
from fractions import Fraction

import numpy as np
import pytest

from blocks.transformer import (
    _SERIES_BELOW,
    cosc1,
    input_matrix,
    make_transformer,
    printed_input_matrix,
    sinc1,
    transverse_function,
    transverse_point,
)

OMEGAS = [(0.1, 1.0), (0.3, 0.2), (1.0, 1.5), (0.05, 0.01)]


def zeta_grid(omega2):
    """[0, 2 pi) plus the points where cos zeta = 0 (h3 = 0, series branch)
    and points on both sides of |h3| = _SERIES_BELOW (the branch switch)."""
    z = list(np.linspace(0.0, 2 * np.pi, 73, endpoint=False))  # has pi/2, 3 pi/2
    z += [np.pi / 2, 3 * np.pi / 2, np.pi / 2 + 1e-9, 3 * np.pi / 2 - 1e-7, 0.123, 4.567]
    if omega2 > _SERIES_BELOW:
        z0 = math.acos(_SERIES_BELOW / omega2)  # h3 = +0.05 at z0, -0.05 at pi - z0
        for base in (z0, np.pi - z0, np.pi + z0, 2 * np.pi - z0):
            for d in (-1e-3, -1e-6, -1e-12, 0.0, 1e-12, 1e-6, 1e-3):
                z.append(base + d)
    return np.array(z)


# ---------------------------------------------------------------- (3), independently

def h_ref(zeta, w1, w2):
    """(3) with numpy: sin(u)/u = sinc(u/pi), (1 - cos u)/u = (u/2) sinc(u/(2 pi))^2."""
    zeta = np.asarray(zeta, dtype=float)
    h3 = w2 * np.cos(zeta)
    S = np.sinc(h3 / np.pi)
    C = 0.5 * h3 * np.sinc(h3 / (2 * np.pi)) ** 2
    return w1 * np.sin(zeta) * S, w1 * np.sin(zeta) * C, h3


def R(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def dR(a):
    return np.array([[-np.sin(a), -np.cos(a)], [np.cos(a), -np.sin(a)]])


def s_bar_ref(x, y, theta, zeta, w1, w2):
    """(5): s_bar = s + R(theta_bar) h12, theta_bar = theta - h3."""
    h1, h2, h3 = h_ref(zeta, w1, w2)
    tb = theta - h3
    return np.array([x, y]) + R(tb) @ np.array([h1, h2]), tb


@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_values_match_equation_3(w1, w2):
    for z in zeta_grid(w2):
        got = transverse_function(float(z), w1, w2)[:3]
        exp = h_ref(z, w1, w2)
        np.testing.assert_allclose(got, exp, rtol=1e-13, atol=1e-16 * max(w1, w2))


@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_derivatives_match_central_differences(w1, w2):
    delta = 1e-4  # truncation ~ delta^2/6 |h'''| ~ 2e-9 w; rounding ~ eps w / delta ~ 1e-12 w
    worst = 0.0
    assert len(zeta_grid(w2)) > 10  # the comparison below runs on a real grid
    for z in zeta_grid(w2):
        _, _, _, dh1, dh2, dh3 = transverse_function(float(z), w1, w2)
        hp = np.array(h_ref(z + delta, w1, w2))
        hm = np.array(h_ref(z - delta, w1, w2))
        fd = (hp - hm) / (2 * delta)
        scale = np.array([w1, w1, w2])
        err = np.abs(np.array([dh1, dh2, dh3]) - fd) / (np.abs(fd) + 1e-3 * scale)
        worst = max(worst, err.max())
        assert np.all(err < 1e-6), (z, [dh1, dh2, dh3], fd)


@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_dh3_closed_form(w1, w2):
    for z in zeta_grid(w2):
        assert transverse_function(float(z), w1, w2)[5] == pytest.approx(-w2 * math.sin(z),
                                                                        rel=1e-14, abs=1e-300)


# ---------------------------------------------------------------- sinc1, cosc1

def _series(u, which):
    """Exact rational Taylor series at the float u, rounded once to float.

    S = sum (-1)^k u^2k/(2k+1)!,  C = sum (-1)^k u^(2k+1)/(2k+2)!, and their
    derivatives term by term. 30 terms are far past convergence for |u| < 2
    (1.6^60/61! ~ 1e-72); 8 suffice for |u| < 0.1.
    """
    terms = 30 if abs(u) > 0.1 else 8
    q = Fraction(u)
    tot = Fraction(0)
    facts = [Fraction(math.factorial(n)) for n in range(2 * terms + 3)]
    for k in range(terms):
        sgn = -1 if k % 2 else 1
        if which == "S":
            tot += sgn * q ** (2 * k) / facts[2 * k + 1]
        elif which == "dS":
            if k:
                tot += sgn * (2 * k) * q ** (2 * k - 1) / facts[2 * k + 1]
        elif which == "C":
            tot += sgn * q ** (2 * k + 1) / facts[2 * k + 2]
        elif which == "dC":
            tot += sgn * (2 * k + 1) * q ** (2 * k) / facts[2 * k + 2]
    return float(tot)


U_TEST = [0.0, 1e-300, 1e-8, -3e-4, 0.01, -0.0312, 0.0499999, 0.05, -0.05, 0.0500001,
          0.07, -0.3, 0.77, 1.0, -1.2345, 1.5, 1.5707]


@pytest.mark.parametrize("u", U_TEST)
def test_sinc1_cosc1_against_exact_series(u):
    S, dS = sinc1(u)
    C, dC = cosc1(u)
    # Values: an ulp or two. The series branch is exact to rounding (its first
    # omitted terms are u^8/9! and u^9/10! ~ 1e-16 relative at 0.05). The closed
    # form of dS, (u cos u - sin u)/u^2, loses ~eps/u^2 to cancellation: 6e-14
    # relative just above the switch (measured), hence its looser bound.
    assert S == pytest.approx(_series(u, "S"), rel=3e-16, abs=0)
    assert C == pytest.approx(_series(u, "C"), rel=3e-16, abs=1e-320)
    assert dC == pytest.approx(_series(u, "dC"), rel=5e-16, abs=0)
    assert dS == pytest.approx(_series(u, "dS"), rel=2e-13 if abs(u) >= _SERIES_BELOW else 5e-16,
                               abs=1e-300)


def test_arrays_equal_floats_bitwise():
    # the same functions on an array (the fused engine) and on floats (the blocks),
    # on both sides of the series switch
    u = np.array(U_TEST + [-v for v in U_TEST[1:]])
    for fs in (sinc1, cosc1):
        got = np.array(fs(u))
        want = np.array([fs(float(v)) for v in u]).T
        np.testing.assert_array_equal(got, want)
    zeta = np.linspace(-4.0, 4.0, 401)  # h3 = 1.2 cos zeta crosses +-0.05 many times
    got = np.array(transverse_function(zeta, 0.15, 1.2))
    want = np.array([transverse_function(float(z), 0.15, 1.2) for z in zeta]).T
    np.testing.assert_array_equal(got, want)


def test_closed_forms_away_from_zero():
    for u in [0.06, 0.2, -0.9, 1.3, 1.57]:
        S, dS = sinc1(u)
        C, dC = cosc1(u)
        assert S == pytest.approx(math.sin(u) / u, rel=1e-15)
        assert C == pytest.approx((1 - math.cos(u)) / u, rel=1e-12)
        assert dS == pytest.approx((u * math.cos(u) - math.sin(u)) / u**2, rel=1e-11)
        assert dC == pytest.approx((u * math.sin(u) - 1 + math.cos(u)) / u**2, rel=1e-11)


def test_branch_switch_is_continuous():
    for sgn in (1.0, -1.0):
        a = sgn * math.nextafter(_SERIES_BELOW, 0.0)  # series side
        b = sgn * _SERIES_BELOW  # closed-form side
        for f in (sinc1, cosc1):
            (va, da), (vb, db) = f(a), f(b)
            assert abs(va - vb) <= 2.3e-16  # one ulp of S ~ 1
            assert abs(da - db) <= 2e-15
    # and the derivative of the code's own S and C matches its FD across the switch
    for f in (sinc1, cosc1):
        h = 1e-6
        for u in (_SERIES_BELOW, -_SERIES_BELOW, _SERIES_BELOW + 2e-7):
            fd = (f(u + h)[0] - f(u - h)[0]) / (2 * h)
            assert f(u)[1] == pytest.approx(fd, rel=1e-7, abs=1e-10)


# ---------------------------------------------------------------- (5), (6): the input matrix

def _random_states(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield dict(
            x=rng.uniform(-5, 5), y=rng.uniform(-5, 5), theta=rng.uniform(-np.pi, np.pi),
            zeta=rng.uniform(0, 2 * np.pi), v=rng.uniform(-2, 2),
            zeta_dot=rng.uniform(-3, 3), omega=rng.uniform(-1.5, 1.5),
        )


@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_Q_gives_s_bar_dot_along_a_motion(w1, w2):
    """d s_bar/dt by central differences of (5) along the exact unicycle arc equals
    Q [v, zeta_dot] + dR/dtheta_bar h12 theta_bar_dot, theta_bar_dot = omega - dh3 zeta_dot."""
    dt = 1e-5
    for st in _random_states(12, seed=int(1000 * w1 + 7 * w2)):
        x0, y0, th0, z0 = st["x"], st["y"], st["theta"], st["zeta"]
        v, zd, om = st["v"], st["zeta_dot"], st["omega"]

        def pose(t):  # exact solution of (1) with constant v, omega
            th = th0 + om * t
            return (x0 + v / om * (math.sin(th) - math.sin(th0)),
                    y0 - v / om * (math.cos(th) - math.cos(th0)), th, z0 + zd * t)

        sp, _ = s_bar_ref(*pose(dt), w1, w2)
        sm, _ = s_bar_ref(*pose(-dt), w1, w2)
        fd = (sp - sm) / (2 * dt)

        h1, h2, h3, dh1, dh2, dh3 = transverse_function(z0, w1, w2)
        tb = th0 - h3
        Q = input_matrix(th0, tb, dh1, dh2)
        tb_dot = om - (-w2 * math.sin(z0)) * zd
        got = Q @ np.array([v, zd]) + dR(tb) @ np.array([h1, h2]) * tb_dot
        np.testing.assert_allclose(got, fd, rtol=1e-7, atol=1e-8 * (1 + abs(v) + abs(zd)))
        # the printed first column (cos tb, sin tb) misses by |v| |e^{i th} - e^{i tb}|
        Qp = printed_input_matrix(tb, dh1, dh2)
        bad = Qp @ np.array([v, zd]) + dR(tb) @ np.array([h1, h2]) * tb_dot
        miss = abs(v) * 2 * abs(math.sin(h3 / 2))
        assert np.linalg.norm(bad - fd) == pytest.approx(miss, rel=1e-5, abs=1e-7)


def test_Q_columns_are_the_equation():
    th, tb, dh1, dh2 = 0.9, -0.4, 0.037, -0.061
    Q = input_matrix(th, tb, dh1, dh2)
    exp = np.column_stack([[np.cos(th), np.sin(th)], R(tb) @ [dh1, dh2]])
    np.testing.assert_allclose(Q, exp, rtol=1e-15, atol=1e-17)


@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_det_Q_bounded_away_from_zero(w1, w2):
    """det Q = cos h3 dh2 - sin h3 dh1 = -w1 w2 (1 - cos h3)/h3^2, in
    [-w1 w2 / 2, -w1 (1 - cos w2)/w2] (derived from (3); docs/departures.md §3)."""
    theta = 2.1  # det does not depend on theta, only on theta - theta_bar = h3
    dets = []
    for z in zeta_grid(w2):
        h1, h2, h3, dh1, dh2, dh3 = transverse_function(float(z), w1, w2)
        d = np.linalg.det(input_matrix(theta, theta - h3, dh1, dh2))
        closed = -w1 * w2 * (0.5 * np.sinc(h3 / (2 * np.pi)) ** 2)  # (1-cos h)/h^2 = sinc^2/2
        assert d == pytest.approx(closed, rel=1e-9)
        dets.append(d)
    dets = np.array(dets)
    lo, hi = -w1 * w2 / 2, -w1 * (1 - math.cos(w2)) / w2
    assert np.all(dets >= lo * (1 + 1e-12)) and np.all(dets <= hi * (1 - 1e-12))
    assert dets.min() == pytest.approx(lo, rel=1e-9)  # zeta = pi/2: h3 = 0
    assert dets.max() == pytest.approx(hi, rel=1e-9)  # zeta = 0: |h3| = w2
    assert np.abs(dets).min() > 0.4 * w1 * w2


def test_det_Q_paper_values():
    """At (0.1, 1): docs/departures.md §3 gives [-0.0500, -0.0460]. The exact range is
    [-0.05, -0.1 (1 - cos 1)] = [-0.05, -0.045970]: the upper end -0.0460 in
    the notes is rounded the wrong way (reported; not a code issue)."""
    w1, w2 = 0.1, 1.0
    dets = []
    for z in zeta_grid(w2):
        h1, h2, h3, dh1, dh2, dh3 = transverse_function(float(z), w1, w2)
        dets.append(np.linalg.det(input_matrix(0.3, 0.3 - h3, dh1, dh2)))
    assert -0.0500 - 1e-12 <= min(dets) and max(dets) <= -0.0459697
    assert max(dets) == pytest.approx(-0.1 * (1 - math.cos(1.0)), rel=1e-12)


@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_printed_Q_is_singular_on_the_grid(w1, w2):
    """The printed Q (first column cos/sin theta_bar) has det = dh2, which changes
    sign on the zeta grid: this is why input_matrix uses the exact column."""
    dets = []
    for z in np.linspace(0.0, 2 * np.pi, 2001):
        h1, h2, h3, dh1, dh2, dh3 = transverse_function(float(z), w1, w2)
        d = np.linalg.det(printed_input_matrix(1.3 - h3, dh1, dh2))
        assert d == pytest.approx(dh2, rel=1e-9, abs=1e-15 * w1)
        dets.append(d)
    dets = np.array(dets)
    n_roots = np.count_nonzero(np.diff(np.sign(dets)) != 0)
    assert np.abs(dets).min() < 1e-5 or n_roots > 0
    assert n_roots == 4  # four zeros of dh2 per turn of zeta (docs/departures.md §3)


# ---------------------------------------------------------------- bounds (4) and (21)

@pytest.mark.parametrize("w1,w2", OMEGAS)
def test_bounds_4_and_21(w1, w2):
    rng = np.random.default_rng(5)
    for z in np.concatenate([zeta_grid(w2), rng.uniform(-20, 20, 200)]):
        h1, h2, h3, *_ = transverse_function(float(z), w1, w2)
        assert abs(h1) <= w1 and abs(h2) <= w1 and abs(h3) <= w2  # (4)
        x, y, th = rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-4, 4)
        sx, sy, tb = transverse_point(x, y, th, float(z), w1, w2)
        exp, tb_exp = s_bar_ref(x, y, th, z, w1, w2)
        np.testing.assert_allclose([sx, sy, tb], [*exp, tb_exp], rtol=1e-13, atol=1e-13)
        dist = math.hypot(sx - x, sy - y)
        assert dist <= math.sqrt(2) * w1 + 1e-15  # (21)
        assert dist <= w1 * (1 + 1e-14)  # in fact |h12| = w1 |sin z| |2 sin(h3/2)/h3| <= w1
        assert abs(th - tb) <= w2 * (1 + 1e-15)  # (21)


def test_block_outputs_match_equations():
    w1, w2 = 0.23, 1.1
    tf = make_transformer("transformer_t", w1, w2)
    for z, pose in [(0.4, (1.5, -2.0, 2.8)), (np.pi / 2, (0.0, 3.0, -1.0)), (5.9, (-7, 4, 0.2))]:
        y = tf.output(0.0, [z], [*pose, 0.77])
        exp, tb = s_bar_ref(*pose, z, w1, w2)
        h = h_ref(z, w1, w2)
        np.testing.assert_allclose(y[:4], [*exp, tb, z], rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(y[4:7], h, rtol=1e-13, atol=1e-16)
        assert y[9] == pytest.approx(-w2 * math.sin(z), rel=1e-14, abs=1e-16)
        assert tf.dynamics(0.0, [z], [*pose, 0.77]).tolist() == [0.77]  # zeta_dot


@pytest.mark.parametrize("w1,w2", [(0.1, math.pi / 2), (0.1, 2.0), (0.1, 0.0), (0.1, -0.3),
                                   (0.0, 1.0), (-0.1, 1.0), (float("nan"), 1.0),
                                   (0.1, float("nan")), (float("inf"), 1.0)])
def test_make_transformer_refuses_bad_amplitudes(w1, w2):
    with pytest.raises(ValueError):
        make_transformer("transformer_bad", w1, w2)


def test_make_transformer_accepts_edge_values():
    make_transformer("transformer_ok", 1e-6, math.nextafter(math.pi / 2, 0.0))
