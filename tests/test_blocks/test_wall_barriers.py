"""Walls as barriers (docs/departures.md §20): the geometry and the rows in blocks/.

The closest point of a segment, its distance and barrier row are checked
against independent computations: a dense sampling of the segment, finite
differences of the distance, matplotlib's point-in-polygon for
:func:`blocks.safety.inside_polygon`, and scipy's SLSQP for the QP at convex
and concave corners.
"""

import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy.optimize import minimize

from blocks.barriers import make_barriers
from blocks.safety import (filter_velocity, inside_polygon, segment_closest, segment_distance,
                           wall_barriers)

RNG = np.random.default_rng(20)


def _segments(n):
    a = RNG.uniform(-5, 5, (n, 2))
    b = a + RNG.uniform(-4, 4, (n, 2))
    return a, b


def test_closest_point_is_the_minimum_over_the_segment():
    """p* against the best of 20,001 points along the segment (error <= length / 20,000)."""
    a, b = _segments(200)
    p = RNG.uniform(-9, 9, (200, 2))
    qx, qy = segment_closest(p[:, 0], p[:, 1], a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    d = segment_distance(p[:, 0], p[:, 1], a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    s = np.linspace(0.0, 1.0, 20001)
    for k in range(200):
        pts = a[k] + s[:, None] * (b[k] - a[k])
        brute = np.hypot(*(pts - p[k]).T).min()
        length = math.dist(a[k], b[k])
        assert brute - length / 20000 - 1e-12 <= d[k] <= brute + 1e-12
        assert d[k] == pytest.approx(math.dist(p[k], (qx[k], qy[k])), abs=1e-12)
    # p* lies on the segment: collinear with a and b, between them
    cross = (b[:, 0] - a[:, 0]) * (qy - a[:, 1]) - (b[:, 1] - a[:, 1]) * (qx - a[:, 0])
    assert np.abs(cross).max() < 1e-9
    t = ((qx - a[:, 0]) * (b[:, 0] - a[:, 0]) + (qy - a[:, 1]) * (b[:, 1] - a[:, 1])) \
        / ((b[:, 0] - a[:, 0]) ** 2 + (b[:, 1] - a[:, 1]) ** 2)
    assert t.min() >= -1e-12 and t.max() <= 1 + 1e-12


def test_the_row_is_the_gradient_of_the_distance():
    """a = grad |s - p*| (central differences), h = |s - p*| - clearance, b = -alpha h."""
    a, b = _segments(100)
    p = RNG.uniform(-9, 9, (100, 2))
    clear, alpha, eps = 0.37, 7.5, 1e-6
    ax, ay, bb, h = wall_barriers(p[:, 0], p[:, 1], a[:, 0], a[:, 1], b[:, 0], b[:, 1], clear,
                                  alpha)
    d = segment_distance(p[:, 0], p[:, 1], a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    far = d > 1e-3
    assert far.sum() > 90

    def dist(x, y):
        return segment_distance(x, y, a[:, 0], a[:, 1], b[:, 0], b[:, 1])

    gx = (dist(p[:, 0] + eps, p[:, 1]) - dist(p[:, 0] - eps, p[:, 1])) / (2 * eps)
    gy = (dist(p[:, 0], p[:, 1] + eps) - dist(p[:, 0], p[:, 1] - eps)) / (2 * eps)
    np.testing.assert_allclose(ax[far], gx[far], atol=1e-6)
    np.testing.assert_allclose(ay[far], gy[far], atol=1e-6)
    np.testing.assert_allclose(h, d - clear, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(bb, -alpha * h)
    np.testing.assert_allclose(np.hypot(ax, ay), 1.0, atol=1e-15)


@pytest.mark.parametrize("where", [(2.0, 0.0), (0.0, 0.0), (4.0, 0.0)], ids=["inside", "a", "b"])
def test_a_point_on_the_wall_is_finite_and_unsafe(where):
    row = wall_barriers(*where, 0.0, 0.0, 4.0, 0.0, 0.5, 10.0)
    assert all(math.isfinite(v) for v in row)
    assert row[:2] == (1.0, 0.0) and row[3] == -0.5
    arr = wall_barriers(np.array([where[0]]), np.array([where[1]]), 0.0, 0.0, 4.0, 0.0, 0.5, 10.0)
    assert all(np.isfinite(v).all() for v in arr)


def test_a_zero_length_segment_gives_no_nan():
    """The reader refuses it; the law still never divides by zero."""
    assert segment_closest(3.0, 4.0, 1.0, 1.0, 1.0, 1.0) == (1.0, 1.0)
    assert segment_distance(3.0, 4.0, 1.0, 1.0, 1.0, 1.0) == math.hypot(2.0, 3.0)
    assert all(math.isfinite(v) for v in wall_barriers(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 1.0))


def _star(n):
    """A simple polygon: vertices at increasing angles about the origin, random radii."""
    ang = np.sort(RNG.uniform(0, 2 * np.pi, n))
    r = RNG.uniform(0.5, 3.0, n)
    return r * np.cos(ang), r * np.sin(ang)


@pytest.mark.parametrize("n", [3, 5, 12, 40])
def test_inside_polygon_agrees_with_matplotlib(n):
    px, py = _star(n)
    pts = RNG.uniform(-3.5, 3.5, (4000, 2))
    # points within 1e-9 of the boundary may go either way: leave them out
    d = np.min([segment_distance(pts[:, 0], pts[:, 1], px[k], py[k], px[(k + 1) % n],
                                 py[(k + 1) % n]) for k in range(n)], axis=0)
    pts = pts[d > 1e-9]
    ours = inside_polygon(pts[:, 0], pts[:, 1], px, py)
    theirs = MplPath(np.column_stack([px, py])).contains_points(pts)
    assert 0 < ours.sum() < ours.size
    np.testing.assert_array_equal(ours, theirs)


def test_inside_polygon_shapes_and_nan():
    sq = [0.0, 2.0, 2.0, 0.0], [0.0, 0.0, 2.0, 2.0]
    X, Y = np.array([[1.0, 3.0], [np.nan, 0.5]]), np.array([[1.0, 1.0], [1.0, 1.9]])
    assert inside_polygon(X, Y, *sq).tolist() == [[True, False], [False, True]]
    assert bool(inside_polygon(1.0, 1.0, *sq)) is True


def _qp(nu, rows):
    """The QP min |v - nu|^2 s.t. a.v >= b by SLSQP (an independent solver)."""
    cons = [{"type": "ineq", "fun": (lambda v, a=a, b=b: a[0] * v[0] + a[1] * v[1] - b)}
            for a, b in rows]
    res = minimize(lambda v: (v[0] - nu[0]) ** 2 + (v[1] - nu[1]) ** 2, np.zeros(2),
                   constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 200})
    assert res.success
    return res.x


def _rows(s, segs, clear=0.39, alpha=10.0):
    out = []
    for a, b in segs:
        ax, ay, bb, h = wall_barriers(s[0], s[1], *a, *b, clear, alpha)
        out.append(((ax, ay), bb))
    return out


def test_convex_corner_two_equal_rows():
    """s_bar off a box's corner: both segments' closest point is the corner, the rows coincide."""
    box = [((0.0, 0.0), (2.0, 0.0)), ((2.0, 0.0), (2.0, 2.0)), ((2.0, 2.0), (0.0, 2.0)),
           ((0.0, 2.0), (0.0, 0.0))]
    s = (-0.3, -0.4)  # |s - corner| = 0.5
    rows = _rows(s, box)
    assert rows[0] == rows[3]  # the corner's two segments: the same row, bit for bit
    (ax, ay), b = rows[0]
    assert (ax, ay) == pytest.approx((-0.6, -0.8)) and b == pytest.approx(-10 * (0.5 - 0.39))
    for nu in [(3.0, 4.0), (2.0, 0.5), (0.4, 2.0), (-1.0, 1.0)]:
        R = [r for r in rows]
        got = filter_velocity(*nu, [r[0][0] for r in R], [r[0][1] for r in R], [r[1] for r in R])
        assert got[3]  # feasible
        want = _qp(nu, R)
        assert got[:2] == pytest.approx(tuple(want), abs=1e-6)
        # the projection on the corner's single row, written out
        a = np.array([ax, ay])
        v = np.array(nu)
        ref = v + max(0.0, b - a @ v) * a
        if all(a2[0] * ref[0] + a2[1] * ref[1] >= b2 - 1e-12 for a2, b2 in R):
            assert got[:2] == pytest.approx(tuple(ref), abs=1e-12)
    # the array path gives the same bits
    nus = np.array([[3.0, 4.0], [2.0, 0.5], [0.4, 2.0]])
    A = np.array([[r[0][0] for r in rows]] * 3)
    B = np.array([[r[0][1] for r in rows]] * 3)
    C = np.array([[r[1] for r in rows]] * 3)
    arr = filter_velocity(nus[:, 0], nus[:, 1], A, B, C)
    for k, nu in enumerate(nus):
        one = filter_velocity(*nu, A[k], B[k], C[k])
        assert (arr[0][k], arr[1][k]) == one[:2]


def test_concave_corner_vertex():
    """s_bar in an inside corner: two distinct rows, the solution at their vertex."""
    corner = [((-5.0, 0.0), (0.0, 0.0)), ((0.0, 0.0), (0.0, 5.0))]
    s = (-0.5, 0.6)
    rows = _rows(s, corner)
    assert rows[0][0] == pytest.approx((0.0, 1.0)) and rows[1][0] == pytest.approx((-1.0, 0.0))
    nu = (2.0, -3.0)  # into the corner
    got = filter_velocity(*nu, [r[0][0] for r in rows], [r[0][1] for r in rows],
                          [r[1] for r in rows])
    # the vertex: nu_y = -alpha (0.6 - 0.39), -nu_x = -alpha (0.5 - 0.39)
    assert got[:2] == pytest.approx((10 * 0.11, -10 * 0.21), abs=1e-12)
    assert got[:2] == pytest.approx(tuple(_qp(nu, rows)), abs=1e-6)
    assert got[2] and got[3]


def test_random_wall_qps_agree_with_slsqp():
    for _ in range(60):
        a, b = _segments(4)
        s = RNG.uniform(-6, 6, 2)
        rows = _rows(s, [(tuple(a[k]), tuple(b[k])) for k in range(4)], clear=0.2)
        if min(-r[1] for r in rows) < 0:  # some h < 0: unsafe, skip
            continue
        nu = RNG.normal(0, 3, 2)
        got = filter_velocity(*nu, [r[0][0] for r in rows], [r[0][1] for r in rows],
                              [r[1] for r in rows])
        assert got[3]
        assert got[:2] == pytest.approx(tuple(_qp(nu, rows)), abs=1e-5)


def test_barrier_block_takes_the_walls():
    """make_barriers: obstacles, robots, then walls, ordered by h; far walls padded."""
    from types import SimpleNamespace as R

    me = R(name="r1", body_radius=0.2, omega1=0.1)
    you = R(name="r2", body_radius=0.2, omega1=0.1)
    pad = 0.2 + math.sqrt(2) * 0.1
    walls = [[-3.0, -1.0, 3.0, -1.0], [2.0, -5.0, 2.0, 5.0], [40.0, 0.0, 41.0, 0.0]]
    blk = make_barriers("barriers_r1", me, [you], [], 4.0, sensing_range=10.0, walls=walls)
    assert len(blk.output_labels) == 3 * (1 + 3)  # one robot, three segments
    s = (0.3, 0.2)
    rows = np.asarray(blk.output(0.0, [], [*s, 0.3, 3.9])).reshape(-1, 3)
    want = []
    d = 3.7
    want.append((d - 2 * pad, 0.0, -1.0, 2.0))  # the robot, split alpha / 2
    want.append((1.2 - pad, 0.0, 1.0, 4.0))  # the wall y = -1
    want.append((1.7 - pad, -1.0, 0.0, 4.0))  # the wall x = 2
    want.sort()
    for (h, ax, ay, g), row in zip(want, rows):
        assert tuple(row) == pytest.approx((ax, ay, -g * h), abs=1e-12)
    assert rows[3].tolist() == [0.0, 0.0, -math.inf]  # 40 m away, beyond sensing range


def test_segments_cross_against_the_crossing_point():
    """segments_cross against solving p0 + s (p1 - p0) = a + t (b - a) for s, t in [0, 1]."""
    from blocks.safety import segments_cross

    p0, p1 = RNG.uniform(-3, 3, (3000, 2)), RNG.uniform(-3, 3, (3000, 2))
    a, b = RNG.uniform(-3, 3, (3000, 2)), RNG.uniform(-3, 3, (3000, 2))
    got = segments_cross(p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1], a[:, 0], a[:, 1], b[:, 0],
                         b[:, 1])
    d, e = p1 - p0, b - a
    M = np.stack([np.column_stack([d[:, 0], -e[:, 0]]), np.column_stack([d[:, 1], -e[:, 1]])],
                 axis=1)
    st = np.linalg.solve(M, (a - p0)[..., None])[..., 0]
    want = (st >= 0).all(axis=1) & (st <= 1).all(axis=1)
    assert 300 < want.sum() < 2700
    np.testing.assert_array_equal(got, want)
    # touching at an end point, and collinear overlap or not
    assert segments_cross(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 5.0)
    assert segments_cross(0.0, 0.0, 2.0, 0.0, 1.0, 0.0, 3.0, 0.0)
    assert not segments_cross(0.0, 0.0, 1.0, 0.0, 1.5, 0.0, 3.0, 0.0)
