"""blocks.obstacle_field against (7)-(8) and docs/departures.md §10, and finite differences."""

import math
import warnings

import numpy as np
import pytest

from blocks.obstacle_field import Obstacles, field_terms, make_obstacle_field, potential

# Several overlapping rings with different radii and strengths.
CENTERS = np.array([[0.0, 0.0], [1.8, 0.6], [0.4, 2.1]])
R_IN = np.array([0.5, 0.3, 0.7])
R_OUT = np.array([2.0, 1.7, 2.6])
STRENGTH = np.array([1.0, 2.5, 0.6])


def obstacles():
    return Obstacles(CENTERS, R_IN, R_OUT, STRENGTH)


def E_ref(L, r, R, zt):
    """(7)-(8) written directly: B = exp(zt (L - r)/(L - R)) in the ring, 0 beyond R.

    1 - B as -expm1 (docs/departures.md §10): near r_o the plain 1 - B loses digits."""
    if L >= R:
        return 0.0
    x = zt * (L - r) / (L - R)
    return math.exp(x) / -math.expm1(x)


def field_ref(p, centers=CENTERS, r=R_IN, R=R_OUT, zt=STRENGTH):
    """docs/departures.md §10: sum over obstacles of E_n(L_n) (p - c_n)/L_n."""
    out = np.zeros(2)
    for c, ri, Ri, zi in zip(centers, r, R, zt):
        d = np.asarray(p, dtype=float) - c
        L = math.hypot(*d)
        if L > ri:
            out += E_ref(L, ri, Ri, zi) * d / L
    return out


def ring_points(n, seed, centers=CENTERS, r=R_IN, R=R_OUT):
    """Random points inside at least one ring and outside every inner disc."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        k = rng.integers(len(centers))
        L = rng.uniform(r[k] + 0.05, R[k] - 0.02)
        a = rng.uniform(0, 2 * np.pi)
        p = centers[k] + L * np.array([math.cos(a), math.sin(a)])
        if np.all(np.hypot(*(p - centers).T) > r + 0.05):
            pts.append(p)
    return np.array(pts)


# ---------------------------------------------------------------- E(L), dE/dL

@pytest.mark.parametrize("r,R,zt", [(0.5, 2.0, 1.0), (0.3, 1.7, 2.5), (1.2, 4.0, 0.37)])
def test_potential_matches_7_8(r, R, zt):
    L = np.concatenate([np.linspace(r + 1e-6, R - 1e-6, 301), [R, R + 0.1, 10 * R]])
    E, dE, inside = potential(L, r, R, zt)
    exp = np.array([E_ref(x, r, R, zt) for x in L])
    np.testing.assert_allclose(E, exp, rtol=1e-12, atol=1e-300)
    assert not inside.any()


@pytest.mark.parametrize("r,R,zt", [(0.5, 2.0, 1.0), (0.3, 1.7, 2.5), (1.2, 4.0, 0.37)])
def test_dE_matches_central_differences(r, R, zt):
    for L in np.linspace(r + 0.02, R - 0.05, 97):
        h = 1e-6 * (L - r)
        fd = (E_ref(L + h, r, R, zt) - E_ref(L - h, r, R, zt)) / (2 * h)
        _, dE, _ = potential(np.array([L]), r, R, zt)
        assert dE[0] == pytest.approx(fd, rel=1e-6, abs=1e-12)
        assert dE[0] < 0  # E increases as the robot approaches


def test_E_blows_up_at_inner_radius():
    r, R, zt = 0.5, 2.0, 1.0
    gaps = np.logspace(-1, -13, 49)
    E, dE, inside = potential(r + gaps, r, R, zt)
    assert not inside.any()
    assert np.all(np.diff(E) > 0)  # monotone increasing as L decreases to r_o
    assert E[-1] > 1e6 and potential(np.array([r + 1e-9]), r, R, zt)[0][0] > 1e6
    # near r_o, E ~ (R - r)/(zt (L - r)): B ~ 1 - zt (L - r)/(R - r)
    assert E[-1] == pytest.approx((R - r) / (zt * gaps[-1]), rel=1e-2)
    assert np.all(np.isfinite(E)) and np.all(np.isfinite(dE))
    # the very next float above r_o: finite, huge, no warning
    E1, dE1, ins1 = potential(np.array([math.nextafter(r, 1.0)]), r, R, zt)
    assert not ins1[0] and np.isfinite(E1[0]) and E1[0] > 1e15 and np.isfinite(dE1[0])


def test_zero_at_and_beyond_outer_radius_and_C1_from_inside():
    r, R, zt = 0.5, 2.0, 1.0
    E, dE, _ = potential(np.array([R, R + 1e-12, 3.0, 1e6]), r, R, zt)
    assert E.tolist() == [0.0] * 4 and dE.tolist() == [0.0] * 4
    gaps = np.array([0.3, 0.1, 0.05, 0.02, 1e-2, 1e-3, 1e-8])
    E, dE, _ = potential(R - gaps, r, R, zt)
    assert np.all(np.diff(E) <= 0) and np.all(np.diff(np.abs(dE)) <= 0)
    assert E[3] < 1e-30 and abs(dE[3]) < 1e-25  # exp(-74.)-small 2 cm inside
    assert E[-1] == 0.0 and dE[-1] == 0.0
    # the vector field and its Jacobian vanish outside every ring
    obs = obstacles()
    for p in [(10.0, 0.0), (-3.0, -3.0), (0.0, 4.75)]:
        Evec, J, n_in = field_terms(*p, obs)
        assert Evec.tolist() == [0.0, 0.0] and J.tolist() == [[0.0, 0.0], [0.0, 0.0]]
        assert n_in == 0


# ---------------------------------------------------------------- vector field and J_E

def test_field_vector_matches_definition():
    obs = obstacles()
    for p in ring_points(60, seed=1):
        E, J, n_in = field_terms(*p, obs)
        np.testing.assert_allclose(E, field_ref(p), rtol=1e-12, atol=1e-300)
        assert n_in == 0


def test_jacobian_matches_central_differences():
    obs = obstacles()
    n_overlap = 0
    for p in ring_points(80, seed=2):
        L = np.hypot(*(p - CENTERS).T)
        n_overlap += np.count_nonzero(L < R_OUT) > 1
        _, J, _ = field_terms(*p, obs)
        h = 1e-6
        fd = np.column_stack([(field_ref(p + h * e) - field_ref(p - h * e)) / (2 * h)
                              for e in np.eye(2)])
        scale = np.abs(fd).max() + 1e-9
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(J, J.T, rtol=0, atol=1e-12 * scale)  # a gradient field
    assert n_overlap > 10  # several rings overlap at many of the points


def test_superposition():
    one = [Obstacles(CENTERS[k], R_IN[k], R_OUT[k], STRENGTH[k]) for k in range(3)]
    both = Obstacles(CENTERS[:2], R_IN[:2], R_OUT[:2], STRENGTH[:2])
    for p in ring_points(40, seed=3):
        E_all, J_all, _ = field_terms(*p, obstacles())
        parts = [field_terms(*p, o) for o in one]
        np.testing.assert_allclose(E_all, sum(e for e, _, _ in parts), rtol=1e-13, atol=1e-300)
        np.testing.assert_allclose(J_all, sum(j for _, j, _ in parts), rtol=1e-13, atol=1e-300)
        E2, J2, _ = field_terms(*p, both)
        np.testing.assert_allclose(E2, parts[0][0] + parts[1][0], rtol=1e-13, atol=1e-300)


def test_field_pushes_away_from_each_obstacle():
    obs = Obstacles([[3.0, -1.0]], 0.4, 1.9, 1.7)
    for a in np.linspace(0, 2 * np.pi, 13):
        n = np.array([math.cos(a), math.sin(a)])
        E, J, _ = field_terms(*(np.array([3.0, -1.0]) + 1.1 * n), obs)
        assert E @ n > 0 and abs(E[0] * n[1] - E[1] * n[0]) < 1e-12 * np.linalg.norm(E)
        # J = E' n n^T + (E/L)(I - n n^T): eigenvalues E' along n, E/L across
        Ls, dEs, _ = potential(np.array([1.1]), 0.4, 1.9, 1.7)
        assert n @ J @ n == pytest.approx(dEs[0], rel=1e-12)
        t = np.array([-n[1], n[0]])
        assert t @ J @ t == pytest.approx(Ls[0] / 1.1, rel=1e-12)


# ---------------------------------------------------------------- collisions, NaN, warnings

def test_inside_inner_radius_is_flagged_and_finite():
    obs = obstacles()
    # inside obstacle 0 only; inside 0 and 1 (overlapping discs?); exactly at a centre
    pts = [(0.1, -0.2), (0.0, 0.0), (1.8, 0.6), (0.4, 2.1), (0.5, 0.0)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for p in pts:
            E, J, n_in = field_terms(*p, obs)
            d = np.hypot(*(np.array(p) - CENTERS).T)
            assert n_in == int(np.count_nonzero(d <= R_IN)) >= 1
            assert np.all(np.isfinite(E)) and np.all(np.isfinite(J))
        E, dE, inside = potential(np.array([0.0, 0.2, 0.5]), 0.5, 2.0, 1.0)
        assert inside.tolist() == [True, True, True]  # L <= r_o, L = r_o included
        assert np.all(np.isfinite(E)) and np.all(np.isfinite(dE))


def test_block_outputs_and_no_warnings():
    q = (2.0, -3.5)
    blk = make_obstacle_field("field_t", obstacles(), q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any RuntimeWarning (0/0, overflow) fails here
        for p in list(ring_points(20, seed=4)) + [(0.0, 0.0), (0.0, 0.5), (9.0, 9.0),
                                                  (math.nextafter(0.5, 1.0), 0.0)]:
            y = blk.output(0.0, [], list(p))
            assert np.all(np.isfinite(y))
            E, J, n_in = field_terms(p[0], p[1], obstacles())
            assert J[0, 1] == J[1, 0]  # J_E is symmetric: the block outputs Jxy once
            np.testing.assert_array_equal(y[:5], [*E, J[0, 0], J[0, 1], J[1, 1]])
            assert y[5] == n_in
            np.testing.assert_allclose(y[6:8], [p[0] + q[0] - E[0], p[1] + q[1] - E[1]],
                                       rtol=1e-15, atol=1e-15)
    # the zero input of python-control's first pass, with an obstacle at the origin
    y = blk.output(0.0, [], [0.0, 0.0])
    assert np.all(np.isfinite(y)) and y[5] == 1.0


def test_no_obstacles():
    blk = make_obstacle_field("field_none", None, (1.0, 2.0))
    y = blk.output(0.0, [], [3.0, 4.0])
    np.testing.assert_array_equal(y, [0, 0, 0, 0, 0, 0, 4.0, 6.0])


@pytest.mark.parametrize("kw", [dict(inner_radius=0.0), dict(inner_radius=-1.0),
                                dict(outer_radius=0.5), dict(outer_radius=0.2),
                                dict(strength=0.0), dict(strength=float("nan"))])
def test_obstacles_refuse_bad_values(kw):
    args = dict(centers=[[0.0, 0.0]], inner_radius=0.5, outer_radius=2.0, strength=1.0)
    args.update(kw)
    with pytest.raises(ValueError):
        Obstacles(**args)
