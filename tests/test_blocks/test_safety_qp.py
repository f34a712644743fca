"""blocks.safety against quadprog, the KKT conditions and docs/departures.md §16.

The active-set enumeration of :func:`blocks.safety.filter_velocity` is checked
three ways: against an independent QP solver (quadprog's dual method of
Goldfarb and Idnani), by the KKT conditions (which certify the minimiser of a
convex QP whatever solver produced it), and the array path against the float
path bit for bit.
"""

import math
import time

import numpy as np
import pytest
import quadprog
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import nnls

from blocks.safety import (
    OUTPUTS,
    PAD,
    SLACK,
    filter_velocity,
    make_safety_filter,
    margin,
    obstacle_barriers,
    pack_constraints,
    robot_barriers,
    safety_inputs,
)

TOL = 1e-9
M_MAX = 8


# ------------------------------------------------------------------ references

def quadprog_solution(nu, A, b):
    """argmin |x - nu|^2 s.t. A x >= b by quadprog (rows of A with a = 0 left out).

    Rows with the same direction are merged first, keeping the tightest
    (the same feasible set): quadprog can loop forever on repeated parallel
    rows. Its dual method also rejects a strip of width 0 (a . x >= b
    together with -a . x >= -b) as inconsistent; such a pair is passed to it
    as the equality a . x = b instead, again the same feasible set.
    """
    A = np.asarray(A, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float)
    nu = np.asarray(nu, dtype=float)
    keep = (np.abs(A).sum(axis=1) > 0) & np.isfinite(b)
    if not keep.any():
        return nu
    A, b = A[keep], b[keep]
    norm = np.hypot(A[:, 0], A[:, 1])
    A, b = A / norm[:, None], b / norm
    merged = []
    for k in range(len(b)):
        for m in merged:
            if np.abs(A[m] - A[k]).max() < 1e-12:
                b[m] = max(b[m], b[k])
                break
        else:
            merged.append(k)
    A, b = A[merged], b[merged]
    try:
        return quadprog.solve_qp(np.eye(2), nu, A.T, b, 0)[0]
    except ValueError:
        U, c = A, b
        eq = []
        for k in range(len(c)):
            for j in range(k + 1, len(c)):
                if np.abs(U[k] + U[j]).max() < 1e-12 and abs(c[k] + c[j]) < 1e-12:
                    eq.append((k, j))
        if eq:
            k, j = eq[0]
            rest = [i for i in range(len(c)) if i not in (k, j)]
            C = np.vstack([U[k], U[rest]])
            d = np.concatenate([[c[k]], c[rest]])
            try:
                return quadprog.solve_qp(np.eye(2), nu, C.T, d, 1)[0]
            except ValueError:
                pass
        if (b <= 0).all():
            # nu = 0 is feasible, yet quadprog gives up: a degenerate vertex
            # (e.g. three lines through 0 whose intersection is {0}). The KKT
            # certificate (assert_optimal) is then the only reference.
            return None
        raise


def kkt_residuals(nu_nom, nu, A, b):
    """(worst primal violation, stationarity residual, multipliers, active mask).

    Multipliers of the active rows (residual within 1e-9 scale) by
    non-negative least squares: stationarity nu - nu_nom = sum lambda_k a_k
    with lambda >= 0; inactive rows get lambda = 0 (complementary slackness
    by construction, checked by the caller through the active mask).
    """
    A = np.asarray(A, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float)
    nu, nu_nom = np.asarray(nu, dtype=float), np.asarray(nu_nom, dtype=float)
    real = (np.abs(A).sum(axis=1) > 0) & np.isfinite(b)
    if not real.any():
        return 0.0, float(np.hypot(*(nu - nu_nom))), np.zeros(0), np.zeros(0, dtype=bool)
    A, b = A[real], b[real]
    norm = np.hypot(A[:, 0], A[:, 1])
    scale = 1.0 + np.abs(nu).sum() + np.abs(nu_nom).sum() + np.abs(b / norm)
    slack = (A @ nu - b) / norm  # signed distance inside each half-plane
    violation = float(max(0.0, -slack.min()))
    active = slack <= 1e-9 * scale
    lam = np.zeros(len(b))
    if active.any():
        lam_a, res = nnls(A[active].T, nu - nu_nom)
        lam[active] = lam_a
    else:
        res = float(np.hypot(*(nu - nu_nom)))
    return violation, res, lam, active


def assert_optimal(nu_nom, nu, A, b, tol=TOL):
    violation, res, lam, active = kkt_residuals(nu_nom, nu, A, b)
    scale = 1.0 + np.abs(nu_nom).sum()
    assert violation <= tol * scale, ("primal", violation)
    assert res <= tol * scale, ("stationarity", res)
    assert (lam >= 0).all()  # nnls guarantees it; stated for the record
    assert (lam[~active] == 0).all()  # complementary slackness


# ------------------------------------------------------------------ problems

def random_problem(rng, M=None, degenerate=True):
    """A random problem whose half-planes contain nu = 0 (b <= 0).

    Normals of random lengths and directions; with ``degenerate`` some rows
    are replaced by duplicates, scaled or antiparallel copies, zero-length
    padding, and nu_nom may be put exactly on a boundary.
    """
    M = int(rng.integers(1, M_MAX + 1)) if M is None else M
    th = rng.uniform(0, 2 * np.pi, M)
    L = rng.choice([1.0, rng.uniform(0.1, 10.0)], M)
    A = np.column_stack([L * np.cos(th), L * np.sin(th)])
    b = -rng.exponential(rng.choice([0.01, 1.0, 10.0]), M) * L
    b[rng.random(M) < 0.1] = 0.0  # lines through the origin
    nu = rng.normal(0.0, rng.choice([0.1, 1.0, 10.0]), 2)
    if degenerate and M >= 2:
        for _ in range(int(rng.integers(0, 3))):
            k, j = rng.choice(M, 2, replace=False)
            kind = rng.integers(5)
            if kind == 0:  # duplicate
                A[j], b[j] = A[k], b[k]
            elif kind == 1:  # parallel, same direction, scaled (tighter or looser)
                s = rng.choice([0.5, 2.0, 3.0])
                A[j], b[j] = s * A[k], s * b[k] * rng.choice([0.5, 1.0, 2.0])
            elif kind == 2:  # antiparallel: a strip around the origin
                A[j], b[j] = -A[k], min(0.0, -b[k] * rng.uniform(0, 1)) if b[k] < 0 else 0.0
            elif kind == 3:  # padding
                A[j], b[j] = 0.0, -np.inf
            else:  # a zero row that is trivially satisfied
                A[j], b[j] = 0.0, -abs(rng.normal())
    if degenerate and rng.random() < 0.2:  # nu_nom exactly on line k (a = e_x or e_y)
        k = int(rng.integers(M))
        ax = int(rng.integers(2))
        A[k] = (1.0, 0.0) if ax == 0 else (0.0, 1.0)
        nu[ax] = -abs(nu[ax])
        b[k] = nu[ax]
    return nu, A, b


def padded(problems, M=M_MAX):
    """Stack per-robot problems into (N, M) arrays, unused slots padded with PAD."""
    N = len(problems)
    nx = np.array([p[0][0] for p in problems])
    ny = np.array([p[0][1] for p in problems])
    ax = np.full((N, M), PAD[0])
    ay = np.full((N, M), PAD[1])
    b = np.full((N, M), PAD[2])
    for i, (_, A, bb) in enumerate(problems):
        m = len(bb)
        ax[i, :m], ay[i, :m], b[i, :m] = A[:, 0], A[:, 1], bb
    return nx, ny, ax, ay, b


def solve_float(nu, A, b):
    out = filter_velocity(float(nu[0]), float(nu[1]), A[:, 0].tolist(), A[:, 1].tolist(),
                          list(b))
    return np.array(out[:2]), out[2], out[3]


# ------------------------------------------------------------------ vs quadprog

@pytest.mark.parametrize("seed", range(5))
def test_matches_quadprog_on_random_problems(seed):
    rng = np.random.default_rng(seed)
    worst = 0.0
    compared = 0
    for _ in range(1000):
        nu, A, b = random_problem(rng)
        x, active, feasible = solve_float(nu, A, b)
        assert feasible
        assert_optimal(nu, x, A, b)
        ref = quadprog_solution(nu, A, b)
        if ref is None:
            continue
        compared += 1
        err = float(np.abs(x - ref).max())
        worst = max(worst, err)
        assert err <= TOL * (1.0 + np.abs(nu).sum()), (nu, A, b, x, ref)
    assert worst <= TOL
    assert compared >= 990  # quadprog declines only a few degenerate vertices


def test_many_robots_match_quadprog():
    rng = np.random.default_rng(123)
    problems = [random_problem(rng) for _ in range(3000)]
    nx, ny, ax, ay, b = padded(problems)
    ox, oy, active, feasible = filter_velocity(nx, ny, ax, ay, b)
    assert feasible.all()
    refs = [quadprog_solution(*p) for p in problems]
    got = np.column_stack([ox, oy])
    have = np.array([r is not None for r in refs])
    assert have.sum() >= 0.99 * len(problems)
    err = np.abs(got[have] - np.array([r for r in refs if r is not None])).max()
    assert err <= TOL
    for i in np.flatnonzero(~have):
        assert_optimal(np.array([nx[i], ny[i]]), got[i], *problems[i][1:])


# ------------------------------------------------------------------ hypothesis

finite = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
angle = st.floats(0.0, 2 * math.pi, allow_nan=False)
length = st.sampled_from([1.0, 0.25, 3.0, 1e-3, 1e3])
row = st.tuples(angle, length, st.floats(0.0, 20.0, allow_nan=False))


@st.composite
def problems(draw):
    nu = np.array([draw(finite), draw(finite)])
    rows = draw(st.lists(row, min_size=1, max_size=M_MAX))
    A = np.array([[L * math.cos(t), L * math.sin(t)] for t, L, _ in rows])
    b = np.array([-h * L for _, L, h in rows])
    M = len(rows)
    ops = draw(st.lists(st.tuples(st.sampled_from(["dup", "scale", "anti", "pad", "on"]),
                                  st.integers(0, M - 1), st.integers(0, M - 1)), max_size=3))
    for op, k, j in ops:
        if op == "dup":
            A[j], b[j] = A[k], b[k]
        elif op == "scale":
            A[j], b[j] = 2.0 * A[k], 2.0 * b[k]
        elif op == "anti":
            A[j], b[j] = -A[k], 0.0
        elif op == "pad":
            A[j], b[j] = 0.0, -np.inf
        else:  # nu_nom exactly on line k
            A[k], b[k] = (0.0, 1.0), -abs(nu[1])
            nu[1] = b[k]
    return nu, A, b


@given(problems())
def test_property_quadprog_and_kkt(problem):
    nu, A, b = problem
    x, active, feasible = solve_float(nu, A, b)
    assert feasible
    assert np.all(np.isfinite(x))
    assert_optimal(nu, x, A, b)
    ref = quadprog_solution(nu, A, b)
    if ref is not None:
        assert np.abs(x - ref).max() <= TOL * (1.0 + np.abs(nu).sum())


@given(st.lists(problems(), min_size=1, max_size=20))
def test_property_array_path_equals_float_path(batch):
    nx, ny, ax, ay, b = padded(batch)
    out = filter_velocity(nx, ny, ax, ay, b)
    for i, (nu, A, bb) in enumerate(batch):
        one = filter_velocity(float(nu[0]), float(nu[1]), A[:, 0].tolist(), A[:, 1].tolist(),
                              list(bb))
        assert (float(out[0][i]), float(out[1][i])) == one[:2]  # bit for bit
        assert (bool(out[2][i]), bool(out[3][i])) == one[2:]


@given(problems())
def test_property_active_flag(problem):
    nu, A, b = problem
    x, active, feasible = solve_float(nu, A, b)
    moved = not np.array_equal(x, nu)
    if moved:
        assert active  # a moved nu lies on some line
    real = (np.abs(A).sum(axis=1) > 0) & np.isfinite(b)
    if real.any():
        norm = np.hypot(A[real, 0], A[real, 1])
        dist = ((A[real] @ x) - b[real]) / norm
        scale = np.abs(x).sum() + np.abs(nu).sum() + np.abs(b[real] / norm)
        if active:  # some row within the slack of its line (2x for the rounding of this check)
            assert (dist <= 2 * SLACK * scale).any()
        else:
            assert (dist > 0.5 * SLACK * scale).all()


# ------------------------------------------------------------------ bitwise, many robots

def test_array_path_equals_float_path_bitwise():
    rng = np.random.default_rng(7)
    problems_ = [random_problem(rng) for _ in range(2000)]
    # infeasible ones too (b > 0 where the half-planes cannot all hold)
    for _ in range(200):
        nu, A, b = random_problem(rng, degenerate=False)
        b = b + rng.exponential(2.0, len(b)) * np.hypot(A[:, 0], A[:, 1])
        problems_.append((nu, A, b))
    nx, ny, ax, ay, b = padded(problems_)
    ox, oy, active, feasible = filter_velocity(nx, ny, ax, ay, b)
    one = np.array([filter_velocity(float(p[0][0]), float(p[0][1]), p[1][:, 0].tolist(),
                                    p[1][:, 1].tolist(), list(p[2])) for p in problems_],
                   dtype=object)
    assert np.array_equal(ox, one[:, 0].astype(float))
    assert np.array_equal(oy, one[:, 1].astype(float))
    assert np.array_equal(active, one[:, 2].astype(bool))
    assert np.array_equal(feasible, one[:, 3].astype(bool))
    assert not feasible[-200:].all()  # some of the shifted problems are infeasible


def test_padding_position_does_not_matter():
    rng = np.random.default_rng(3)
    for _ in range(200):
        nu, A, b = random_problem(rng, M=5, degenerate=False)
        ref = solve_float(nu, A, b)
        A2 = np.vstack([np.zeros((2, 2)), A[:3], np.zeros((1, 2)), A[3:]])
        b2 = np.concatenate([[-np.inf, -np.inf], b[:3], [-np.inf], b[3:]])
        got = solve_float(nu, A2, b2)
        np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-12)
        assert got[1:] == ref[1:]


# ------------------------------------------------------------------ closed forms and edge cases

def test_single_constraint_closed_form():
    rng = np.random.default_rng(11)
    for _ in range(500):
        nu = rng.normal(0, 3, 2)
        a = rng.normal(0, 2, 2)
        b = -rng.exponential(1.0)
        x, active, feasible = solve_float(nu, a[None], np.array([b]))
        lam = max(0.0, b - a @ nu) / (a @ a)
        np.testing.assert_allclose(x, nu + lam * a, rtol=1e-13, atol=1e-13)
        assert active == (lam > 0) and feasible


def test_degenerate_families():
    inf = math.inf
    cases = [
        # (nu_nom, rows (ax, ay, b), expected nu)
        ((-3.0, 0.0), [(1, 0, -1), (1, 0, -1)], (-1.0, 0.0)),                 # duplicate
        ((-3.0, 0.0), [(1, 0, -1), (2, 0, -2)], (-1.0, 0.0)),                 # parallel, scaled
        ((-3.0, 0.0), [(1, 0, -1), (1, 0, -2)], (-1.0, 0.0)),                 # parallel, looser
        ((-3.0, 5.0), [(1, 0, -1), (-1, 0, -1)], (-1.0, 5.0)),                # antiparallel strip
        ((0.5, 5.0), [(1, 0, -1), (-1, 0, -1)], (0.5, 5.0)),                  # inside the strip
        ((-3.0, 0.0), [(1, 0, 0), (-1, 0, 0)], (0.0, 0.0)),                   # strip of width 0
        ((-3.0, -3.0), [(1, 0, -1), (0, 1, -1), (1, 1, -2)], (-1.0, -1.0)),   # 3 lines, 1 point
        ((-1.0, 4.0), [(1, 0, -1), (0, 0, -inf)], (-1.0, 4.0)),               # on the line
        ((2.0, 3.0), [(0, 0, -inf)] * 4, (2.0, 3.0)),                         # padding only
        ((2.0, 3.0), [(0, 0, 0.0), (0, 0, -1.0)], (2.0, 3.0)),                # zero rows, b <= 0
        ((2.0, 3.0), [(1, 0, -inf)], (2.0, 3.0)),                             # b = -inf, a != 0
    ]
    for nu, rows, expected in cases:
        ax, ay, b = (list(map(float, c)) for c in zip(*rows))
        x, y, active, feasible = filter_velocity(*nu, ax, ay, b)
        assert (x, y) == pytest.approx(expected, abs=1e-15), (nu, rows)
        assert feasible
        A = np.column_stack([ax, ay])
        assert_optimal(np.array(nu), np.array([x, y]), A, np.array(b))


def test_active_flags_exact_cases():
    assert filter_velocity(-1.0, 4.0, [1.0], [0.0], [-1.0])[2] is True      # on the line
    assert filter_velocity(-0.5, 4.0, [1.0], [0.0], [-1.0])[2] is False     # inside
    assert filter_velocity(-5.0, 4.0, [1.0], [0.0], [-1.0])[2] is True      # projected
    assert filter_velocity(2.0, 3.0, [0.0], [0.0], [0.0])[2] is False       # zero row
    assert filter_velocity(2.0, 3.0, [], [], [])[2:] == (False, True)       # no rows


def test_infeasible_problems_are_flagged_not_nan():
    # nu_x >= 1 and nu_x <= -1: the least-violating candidate is nu_nom
    assert filter_velocity(0.0, 2.0, [1.0, -1.0], [0.0, 0.0], [1.0, 1.0]) == (0.0, 2.0, True, False)
    # a = 0 with b > 0 is unsatisfiable: ignored in the choice, flagged
    assert filter_velocity(-3.0, 0.0, [1.0, 0.0], [0.0, 0.0], [-1.0, 0.5]) == (-1.0, 0.0, True,
                                                                               False)
    rng = np.random.default_rng(5)
    batch = []
    for _ in range(1000):
        nu, A, b = random_problem(rng, degenerate=False)
        b = b + rng.exponential(3.0, len(b)) * np.hypot(A[:, 0], A[:, 1])  # some h < 0
        batch.append((nu, A, b))
    nx, ny, ax, ay, b = padded(batch)
    ox, oy, active, feasible = filter_velocity(nx, ny, ax, ay, b)
    assert np.isfinite(ox).all() and np.isfinite(oy).all()
    n_bad = 0
    for i, (nu, A, bb) in enumerate(batch):
        norm = np.hypot(A[:, 0], A[:, 1])

        def worst_violation(p):
            return float(np.max((bb - A @ p) / norm))

        x = np.array([ox[i], oy[i]])
        if feasible[i]:
            assert_optimal(nu, x, A, bb)
            np.testing.assert_allclose(x, quadprog_solution(nu, A, bb), atol=TOL)
        else:
            n_bad += 1
            assert active[i]
            # no worse than nu_nom or any single projection
            assert worst_violation(x) <= worst_violation(nu) + 1e-12
            for k in range(len(bb)):
                p = nu + max(0.0, bb[k] - A[k] @ nu) / (A[k] @ A[k]) * A[k]
                assert worst_violation(x) <= worst_violation(p) + 1e-12
            with pytest.raises(ValueError):  # quadprog agrees there is no solution
                quadprog_solution(nu, A, bb)
    assert n_bad > 50


def test_non_finite_inputs_give_nan_and_flags():
    nan, inf = math.nan, math.inf
    assert np.isnan(filter_velocity(nan, 0.0, [1.0], [0.0], [-1.0])[0])
    assert filter_velocity(0.0, 0.0, [inf], [0.0], [-1.0])[2:] == (False, False)
    assert filter_velocity(0.0, 0.0, [1.0], [0.0], [nan])[2:] == (False, False)
    nx = np.array([nan, -3.0, 0.0])
    ox, oy, active, feasible = filter_velocity(nx, np.zeros(3), np.array([[1.0], [1.0], [inf]]),
                                               np.zeros((3, 1)), np.array([[-1.0], [-1.0], [0.0]]))
    assert np.isnan(ox[[0, 2]]).all() and ox[1] == -1.0
    assert active.tolist() == [False, True, False] and feasible.tolist() == [False, True, False]


def test_no_constraints_and_shapes():
    ox, oy, active, feasible = filter_velocity(np.array([1.0, 2.0]), np.array([3.0, 4.0]),
                                               np.zeros((2, 0)), np.zeros((2, 0)), np.zeros((2, 0)))
    assert ox.tolist() == [1.0, 2.0] and oy.tolist() == [3.0, 4.0]
    assert not active.any() and feasible.all()
    with pytest.raises(ValueError):
        filter_velocity(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError):
        filter_velocity(np.zeros(2), np.zeros(2), np.zeros((3, 1)), np.zeros((3, 1)),
                        np.zeros((3, 1)))
    with pytest.raises(ValueError):
        filter_velocity(0.0, 0.0, [1.0], [0.0, 1.0], [0.0])
    out = filter_velocity(np.float64(-3.0), 0.0, np.array([1.0]), np.array([0.0]),
                          np.array([-1.0]))  # numpy scalars take the float path
    assert out == (-1.0, 0.0, True, True) and type(out[0]) is float


def test_scale_invariance():
    """Scaling every row of a problem by c > 0 leaves the solution (almost) unchanged."""
    rng = np.random.default_rng(9)
    for _ in range(300):
        nu, A, b = random_problem(rng, degenerate=False)
        x = solve_float(nu, A, b)[0]
        c = rng.uniform(0.01, 100.0, len(b))
        y = solve_float(nu, A * c[:, None], b * c)[0]
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * (1 + np.abs(nu).sum()))


# ------------------------------------------------------------------ barriers

def test_obstacle_reach_is_where_the_gap_changes_sign_and_inside_the_barriers_clearance():
    """§17: a robot whose centre is nearer an obstacle's centre than r_o + rho (and only
    then) is in contact, which is where the body-to-surface gap is negative; the barrier
    keeps s_bar out by the margin more (§16)."""
    from blocks.safety import (barrier_pad, in_contact, obstacle_clearance, obstacle_gap,
                               obstacle_reach)

    rng = np.random.default_rng(4)
    r_o = rng.uniform(0.1, 1.0, 200)
    rho = rng.choice([0.0, 0.105, 0.25], 200)
    d = rng.uniform(0.0, 2.5, 200)
    ang = rng.uniform(-math.pi, math.pi, 200)
    x, y = 1.0 + d * np.cos(ang), -2.0 + d * np.sin(ang)
    reach = obstacle_reach(r_o, rho)
    np.testing.assert_array_equal(reach, r_o + rho)
    gap = obstacle_gap(x, y, 1.0, -2.0, r_o, rho)
    far = np.abs(gap) > 1e-9  # off the boundary, where rounding decides
    assert 20 < int((gap < 0).sum()) < 180 and far.sum() > 190
    np.testing.assert_array_equal(in_contact(np.hypot(x - 1.0, y + 2.0), reach)[far],
                                  (gap < 0)[far])
    assert obstacle_reach(0.5, 0.25) == 0.75
    assert obstacle_clearance(0.5, barrier_pad(0.25, 0.1)) == pytest.approx(
        obstacle_reach(0.5, 0.25) + math.sqrt(2) * 0.1, rel=1e-15)


def test_obstacle_barrier_formulas():
    s, c = (2.3, -1.7), (0.4, 0.9)
    r_o, rho, omega1, alpha = 0.5, 0.25, 0.1, 7.5
    clearance = r_o + rho + margin(omega1)
    ax, ay, b, h = obstacle_barriers(*s, *c, clearance, alpha)
    d = math.dist(s, c)
    assert margin(omega1) == math.sqrt(2) * omega1
    assert h == pytest.approx(d - (r_o + rho + math.sqrt(2) * omega1), rel=1e-15)
    assert (ax, ay) == pytest.approx(((s[0] - c[0]) / d, (s[1] - c[1]) / d), rel=1e-15)
    assert b == pytest.approx(-alpha * h, rel=1e-15)
    assert math.hypot(ax, ay) == pytest.approx(1.0, rel=1e-15)


def test_robot_barrier_formulas_and_reciprocity():
    si, sj = (1.1, 4.2), (-0.6, 2.9)
    rho_i, rho_j, w_i, w_j, alpha = 0.25, 0.4, 0.1, 0.05, 10.0
    clearance = rho_i + rho_j + margin(w_i) + margin(w_j)
    ax, ay, b, h = robot_barriers(*si, *sj, clearance, alpha)
    d = math.dist(si, sj)
    assert h == pytest.approx(d - clearance, rel=1e-15)
    assert (ax, ay) == pytest.approx(((si[0] - sj[0]) / d, (si[1] - sj[1]) / d), rel=1e-15)
    assert b == pytest.approx(-(alpha / 2) * h, rel=1e-15)
    mx, my, mb, mh = robot_barriers(*sj, *si, clearance, alpha)  # j's mirror row
    assert (mx, my, mb, mh) == (-ax, -ay, b, h)


def test_barrier_derivative_is_the_row():
    """d/dt h(s + t nu) at t = 0 is a . nu: the row a . nu >= b is hdot >= -alpha h."""
    rng = np.random.default_rng(2)
    for _ in range(100):
        s, c, nu = rng.normal(0, 3, 2), rng.normal(0, 3, 2), rng.normal(0, 1, 2)
        ax, ay, b, h = obstacle_barriers(*s, *c, 0.7, 3.0)
        eps = 1e-6
        hp = obstacle_barriers(*(s + eps * nu), *c, 0.7, 3.0)[3]
        hm = obstacle_barriers(*(s - eps * nu), *c, 0.7, 3.0)[3]
        assert (hp - hm) / (2 * eps) == pytest.approx(ax * nu[0] + ay * nu[1], abs=1e-7)


def test_barriers_arrays_match_floats_and_degenerate_direction():
    rng = np.random.default_rng(4)
    sx, sy = rng.normal(0, 5, (6, 1)), rng.normal(0, 5, (6, 1))
    cx, cy = rng.normal(0, 5, 4), rng.normal(0, 5, 4)
    cl = rng.uniform(0.5, 2.0, 4)
    for fn, gain in ((obstacle_barriers, 4.0), (robot_barriers, 2.0)):
        many = fn(sx, sy, cx, cy, cl, 4.0)
        assert all(v.shape == (6, 4) for v in many)
        for i in range(6):
            for k in range(4):
                one = fn(float(sx[i, 0]), float(sy[i, 0]), float(cx[k]), float(cy[k]),
                         float(cl[k]), 4.0)
                assert [float(v[i, k]) for v in many] == pytest.approx(one, rel=1e-15, abs=1e-15)
                assert one[2] == pytest.approx(-gain * one[3], rel=1e-15)
    # s = c: a fixed unit normal, h < 0, no NaN, for floats and arrays
    assert obstacle_barriers(1.0, 2.0, 1.0, 2.0, 0.5, 10.0) == (1.0, 0.0, 5.0, -0.5)
    out = robot_barriers(np.array([1.0, -2.0]), np.array([2.0, -2.0]), 1.0, 2.0, 0.5, 10.0)
    assert [v.tolist() for v in out] == [[1.0, -0.6], [0.0, -0.8], [2.5, -22.5], [-0.5, 4.5]]


def test_pack_constraints():
    h = np.array([[3.0, 1.0, 2.0, 0.5], [9.0, 8.0, 7.0, 6.0]])
    keep = np.array([[True, True, True, False], [False, False, False, False]])
    ax = np.arange(8.0).reshape(2, 4) + 1
    ay, b = -ax, -h
    pax, pay, pb, dropped = pack_constraints(ax, ay, b, h, keep, 2)
    assert pax.tolist() == [[2.0, 3.0], [0.0, 0.0]]
    assert pay.tolist() == [[-2.0, -3.0], [-0.0, -0.0]]
    assert pb.tolist() == [[-1.0, -2.0], [-math.inf, -math.inf]]
    assert dropped.tolist() == [1, 0]
    wide = pack_constraints(ax, ay, b, h, keep, 6)
    assert wide[0].shape == (2, 6) and wide[3].tolist() == [0, 0]
    assert np.isneginf(wide[2][0, 3:]).all()
    # the packed problem gives the same filtered velocity as all kept rows
    nu = np.array([-5.0, 1.0])
    full = filter_velocity(float(nu[0]), float(nu[1]), ax[0, :3], ay[0, :3], b[0, :3])
    packed = filter_velocity(nu[:1], nu[1:], wide[0][:1], wide[1][:1], wide[2][:1])
    assert (float(packed[0][0]), float(packed[1][0])) == pytest.approx(full[:2], abs=1e-15)


def test_euler_closed_loop_keeps_every_barrier():
    """Single integrators s+ = s + T nu with alpha T <= 1 never cross a barrier.

    |s - c| and |s_i - s_j| are convex, so h(s + T nu) >= h + T a.nu >= (1 - alpha T) h:
    with every row enforced, every h stays >= 0 (up to rounding) however the
    nominal velocities push the robots into each other and into the obstacles.
    """
    rng = np.random.default_rng(8)
    N, T, alpha = 12, 0.05, 10.0
    rho, omega1 = 0.2, 0.05
    obst = np.array([[0.0, 0.0], [2.0, 1.0], [-1.5, 2.0]])
    r_o = np.array([0.6, 0.4, 0.5])
    ang = np.linspace(0, 2 * np.pi, N, endpoint=False)
    s = 4.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    goal = -s + rng.normal(0, 0.2, s.shape)  # swap sides: through the middle
    delta = margin(omega1)
    M = len(obst) + N - 1
    min_h = math.inf
    for _ in range(400):
        nom = np.clip(goal - s, -2.0, 2.0)
        oa = obstacle_barriers(s[:, :1], s[:, 1:], obst[:, 0], obst[:, 1], r_o + rho + delta,
                               alpha)
        ra = robot_barriers(s[:, :1], s[:, 1:], s[:, 0], s[:, 1], 2 * (rho + delta), alpha)
        keep = np.concatenate([np.ones((N, len(obst)), bool), ~np.eye(N, dtype=bool)], axis=1)
        rows = [np.concatenate([o, r], axis=1) for o, r in zip(oa, ra)]
        h_all = np.where(keep, rows[3], np.inf)
        min_h = min(min_h, float(h_all.min()))
        assert h_all.min() >= -1e-12
        ax, ay, b, dropped = pack_constraints(*rows, keep, M)
        assert not dropped.any()
        nx, ny, active, feasible = filter_velocity(nom[:, 0], nom[:, 1], ax, ay, b)
        assert feasible.all()
        s = s + T * np.column_stack([nx, ny])
    assert min_h < 0.05  # the barriers were actually reached
    # some robots got through; the others may be deadlocked, as §16 warns
    assert (np.hypot(*(s - goal).T) < 0.1).any()


# ------------------------------------------------------------------ the block

def test_block_equals_filter_velocity():
    rng = np.random.default_rng(6)
    n = 4
    blk = make_safety_filter("cbf_r1", n)
    assert blk.input_labels == safety_inputs(n)
    assert blk.output_labels == OUTPUTS == ["nu_x", "nu_y", "cbf_active", "cbf_feasible"]
    assert blk.nstates == 0 and blk.dt == 0
    for _ in range(300):
        nu, A, b = random_problem(rng, M=int(rng.integers(1, n + 1)))
        m = len(b)
        ax = np.concatenate([A[:, 0], np.zeros(n - m)])
        ay = np.concatenate([A[:, 1], np.zeros(n - m)])
        bb = np.concatenate([b, np.full(n - m, -np.inf)])
        u = [nu[0], nu[1]] + [v for k in range(n) for v in (ax[k], ay[k], bb[k])]
        y = blk.output(0.0, [], u)
        x, yv, active, feasible = filter_velocity(float(nu[0]), float(nu[1]), ax.tolist(),
                                                  ay.tolist(), bb.tolist())
        assert y.tolist() == [x, yv, float(active), float(feasible)]


def test_block_dt_and_no_constraints():
    assert make_safety_filter("cbf", 2, dt=0.02).dt == 0.02
    blk = make_safety_filter("cbf0", 0)
    assert blk.input_labels == ["nu_nom_x", "nu_nom_y"]
    assert blk.output(0.0, [], [1.5, -2.0]).tolist() == [1.5, -2.0, 0.0, 1.0]
    with pytest.raises(ValueError):
        make_safety_filter("bad", -1)


# ------------------------------------------------------------------ timing (informative only)

def test_timing_smoke(record_property):
    """Times N = 1000 and N = 100 robots with M = 8 rows; reports, never fails on time."""
    rng = np.random.default_rng(0)
    for N in (1000, 100):
        th = rng.uniform(0, 2 * np.pi, (N, 8))
        args = (rng.normal(0, 3, N), rng.normal(0, 3, N), np.cos(th), np.sin(th),
                -rng.exponential(1.0, (N, 8)))
        filter_velocity(*args)
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            out = filter_velocity(*args)
            best = min(best, time.perf_counter() - t0)
        assert out[3].all()
        record_property(f"filter_velocity_ms_N{N}_M8", round(best * 1e3, 3))
