"""blocks.waypoints: the leader's spline through waypoints (docs/departures.md §22).

Checked against an independent natural cubic spline (its tridiagonal system solved
here), finite differences of the values, the end and periodicity conditions, and
the reference block's heading; then what a path refuses.
"""

import math
import pickle

import numpy as np
import pytest

from blocks.reference import OUTPUTS, reference_tuple
from blocks.waypoints import WaypointError, WaypointPath

LOOP = [[0.0, 0.0], [10.0, 0.0], [14.0, 6.0], [8.0, 12.0], [-2.0, 9.0]]
OPEN = [[0.0, 0.0], [3.0, 1.0], [5.0, 4.5], [4.0, 8.0], [7.5, 9.0]]


def natural_spline(tk, yk, t):
    """An independent natural cubic spline: second derivatives M from the tridiagonal
    system (M_0 = M_n = 0), then the cubic on each interval; value, d1, d2 at t."""
    n = len(tk) - 1
    h = np.diff(tk)
    A = np.zeros((n + 1, n + 1))
    b = np.zeros(n + 1)
    A[0, 0] = A[n, n] = 1.0
    for i in range(1, n):
        A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
        b[i] = 6 * ((yk[i + 1] - yk[i]) / h[i] - (yk[i] - yk[i - 1]) / h[i - 1])
    M = np.linalg.solve(A, b)
    i = int(np.clip(np.searchsorted(tk, t, side="right") - 1, 0, n - 1))
    a, c = t - tk[i], tk[i + 1] - t
    hi = h[i]
    val = (M[i] * c**3 + M[i + 1] * a**3) / (6 * hi) + (yk[i] / hi - M[i] * hi / 6) * c \
        + (yk[i + 1] / hi - M[i + 1] * hi / 6) * a
    d1 = (-M[i] * c**2 + M[i + 1] * a**2) / (2 * hi) - (yk[i] / hi - M[i] * hi / 6) \
        + (yk[i + 1] / hi - M[i + 1] * hi / 6)
    d2 = (M[i] * c + M[i + 1] * a) / hi
    return val, d1, d2


def test_knots_are_the_cumulative_chord_lengths_over_the_speed():
    path = WaypointPath(OPEN, speed=0.7)
    chords = [math.dist(OPEN[k], OPEN[k + 1]) for k in range(len(OPEN) - 1)]
    want = [sum(chords[:k]) / 0.7 for k in range(len(OPEN))]
    np.testing.assert_allclose(path.knots, want, rtol=1e-14)
    assert path.duration == pytest.approx(sum(chords) / 0.7, rel=1e-14)
    assert path.length == pytest.approx(sum(chords), rel=1e-14)
    loop = WaypointPath(LOOP, speed=0.8, closed=True)
    closing = math.dist(LOOP[-1], LOOP[0])
    assert len(loop.knots) == len(LOOP) + 1
    assert loop.duration == pytest.approx((sum(math.dist(LOOP[k], LOOP[k + 1])
                                               for k in range(4)) + closing) / 0.8, rel=1e-14)


def test_open_path_is_the_natural_cubic_spline():
    path = WaypointPath(OPEN, speed=0.7)
    rx, ry = path.rho
    rng = np.random.default_rng(4)
    for t in np.r_[path.knots, rng.uniform(0.0, path.duration, 40)]:
        for c, f in enumerate((rx, ry)):
            want = natural_spline(path.knots, np.array(OPEN)[:, c], float(t))
            np.testing.assert_allclose(f.jet(float(t)), want, rtol=1e-11, atol=1e-11)
            np.testing.assert_allclose((f(float(t)), f.d1(float(t)), f.d2(float(t))), want,
                                       rtol=1e-11, atol=1e-11)
    # it passes through the waypoints at the knots, with s_r'' = 0 at both ends
    for k, tk in enumerate(path.knots):
        assert path(float(tk)) == pytest.approx(OPEN[k], abs=1e-12)
    assert path.jet(0.0)[2] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert path.jet(path.duration)[2] == pytest.approx((0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize("closed", [False, True])
def test_derivatives_are_those_of_the_values(closed):
    path = WaypointPath(LOOP if closed else OPEN, speed=0.8, closed=closed)
    h = 1e-5
    for t in np.linspace(0.3, path.duration - 0.3, 23):
        p0, v0, a0 = path.jet(t)
        pm, vm, _ = path.jet(t - h)
        pp, vp, _ = path.jet(t + h)
        fd1 = [(pp[c] - pm[c]) / (2 * h) for c in range(2)]
        fd2 = [(vp[c] - vm[c]) / (2 * h) for c in range(2)]
        assert v0 == pytest.approx(fd1, rel=1e-6, abs=1e-8)
        assert a0 == pytest.approx(fd2, rel=1e-5, abs=1e-7)


def test_arrays_give_what_floats_give():
    path = WaypointPath(LOOP, speed=0.8, closed=True)
    t = np.linspace(-3.0, 2.5 * path.duration, 37)
    for c, f in enumerate(path.rho):
        np.testing.assert_allclose(f(t), [f(float(s)) for s in t], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.d1(t), [f.d1(float(s)) for s in t], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.d2(t), [f.d2(float(s)) for s in t], rtol=0, atol=1e-12)
    xy = path(t)
    assert xy.shape == (2, t.size)


def test_closed_path_is_periodic_and_c2_through_the_start():
    path = WaypointPath(LOOP, speed=0.8, closed=True)
    T = path.duration
    for t in (0.0, 3.7, 20.1):
        for k in (1, 2, -1):
            a, b = path.jet(t), path.jet(t + k * T)
            for u, w in zip(a, b):
                assert u == pytest.approx(w, abs=1e-9)
    # C2 where the last segment meets the first: one-sided limits agree
    e = 1e-7
    for lo, hi in zip(path.jet(T - e), path.jet(T + e)):
        assert lo == pytest.approx(hi, abs=1e-5)
    assert path(0.0) == pytest.approx(LOOP[0], abs=1e-12)


def test_reference_block_heading_is_that_of_the_spline():
    """theta_r = atan2 of the finite-difference velocity; theta_r_dot its finite difference."""
    path = WaypointPath(LOOP, speed=0.8, closed=True)
    th, thd = OUTPUTS.index("theta_r"), OUTPUTS.index("theta_r_dot")
    h = 1e-5
    for t in (1.0, 13.0, 27.5, 44.0):
        y = reference_tuple(t, path.rho, (1.0, 1.0), (0.0, 0.0))
        (xm, ym), (xp, yp) = path(t - h), path(t + h)
        assert y[:2] == pytest.approx(path(t), abs=1e-12)
        assert y[th] == pytest.approx(math.atan2(yp - ym, xp - xm), abs=1e-8)
        tm = reference_tuple(t - h, path.rho, (1.0, 1.0), (0.0, 0.0))[th]
        tp = reference_tuple(t + h, path.rho, (1.0, 1.0), (0.0, 0.0))[th]
        assert y[thd] == pytest.approx((tp - tm) / (2 * h), rel=1e-5, abs=1e-8)
        assert y[thd] != 0.0


def test_a_path_pickles_for_sweep_workers():
    path = WaypointPath(LOOP, speed=0.8, closed=True)
    path.jet(3.0)
    back = pickle.loads(pickle.dumps(path))
    assert back.jet(7.0) == path.jet(7.0) and back.rho[1].d2(2.0) == path.rho[1].d2(2.0)


@pytest.mark.parametrize("points, speed, closed, where, fragment", [
    ([[0.0, 0.0]], 1.0, False, "waypoints", "at least 2"),
    ([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]], 1.0, False, "waypoints[2]", "repeats waypoints[1]"),
    ([[0.0, 0.0], [1.0]], 1.0, False, "waypoints[1]", "list of 2 numbers"),
    ([[0.0, 0.0], [1.0, math.nan]], 1.0, False, "waypoints[1][1]", "finite"),
    ([[0.0, 0.0], [1.0, 0.0]], 0.0, False, "speed", "> 0"),
    ([[0.0, 0.0], [1.0, 0.0]], -1.0, False, "speed", "> 0"),
    ([[0.0, 0.0], [1.0, 0.0]], 1.0, True, "waypoints", "at least 3"),
    ([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]], 1.0, True, "waypoints[3]",
     "repeats waypoints[0]"),
    ([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], 1.0, True, "waypoints", "reverses"),
    ([[0.0, 0.0], [2.0, 0.0], [0.0, 0.0]], 1.0, False, "waypoints", "reverses"),
])
def test_what_a_path_refuses(points, speed, closed, where, fragment):
    with pytest.raises(WaypointError) as exc:
        WaypointPath(points, speed, closed)
    assert exc.value.where == where and fragment in exc.value.reason
    assert str(exc.value) == f"{where}: {exc.value.reason}" and "\n" not in str(exc.value)


def test_a_sharp_turn_that_does_not_reverse_is_accepted():
    path = WaypointPath([[0.0, 0.0], [4.0, 0.0], [0.5, 1.0]], speed=1.0)
    t = np.linspace(0.0, path.duration, 2001)
    assert np.hypot(*path.derivative(t, 1)).min() > 0.0
