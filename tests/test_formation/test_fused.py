"""formation.engines.fused: the fused engine reproduces the block diagram.

Labels first, then the right-hand side and outputs at random states
(including collisions and near-folds), the Jacobian pattern against finite
differences, whole trajectories at tight tolerances (paper scenario through
an obstacle's field; six robots with cycles, weights, two pinned robots and
four estimating ones), fault reports, and the benchmark baseline.
"""

import dataclasses
import importlib
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from formation.engines import BlocksEngine, build_system
from formation.engines.fused import SCALAR_JAC_MAX_ROBOTS, SCALAR_MAX_ROBOTS, build_fused
from formation.simulate import simulate
from graphs.builder import build_formation, initial_state
from graphs.scenario import ObstacleSpec, default_scenario, parse_scenario


def build_blocks(graph=None, scenario=None):
    return BlocksEngine(build_formation(graph, scenario))

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.baseline_numpy import PlainLoop, run_plain  # noqa: E402

TIGHT = dict(rtol=1e-10, atol=1e-12)


def six_robot_scenario(t_final=5.0):
    """Six robots: leader -> r1, r4 (weight 0.5); a follower cycle r2 -> r6 -> r2;
    weighted edges; r2, r3, r5, r6 estimate; three obstacles 1.1 m beside
    target paths (inside their outer radius, clear of the fold)."""
    offs = {"r1": (0, 0), "r2": (0, 3), "r3": (0, -3), "r4": (3, 0), "r5": (3, 3), "r6": (3, -3)}
    a = (1.0, 5.0)

    def target(name, t):
        q = offs[name]
        return a[0] * t - q[0], a[1] * math.sin(0.2 * t) - q[1]

    robots = []
    for k, (name, q) in enumerate(offs.items()):
        x, y = target(name, 0.0)
        robots.append(dict(name=name, pose=[x - 0.5 + 0.2 * k, y + 0.3, 0.6 + 0.1 * k],
                           zeta=0.1 * k, offset=[float(q[0]), float(q[1])], wheel_radius=0.25,
                           half_axle=0.75, omega1=0.1 + 0.02 * k, omega2=1.0 - 0.1 * k,
                           gamma=2.0 + k, a_hat=[0.9, 4.5 + 0.1 * k], d_hat=[0.3, -0.2]))
    edges = [["leader", "r1"], ["leader", "r4", 0.5], ["r1", "r2"], ["r1", "r3", 2.0],
             ["r2", "r3"], ["r3", "r5"], ["r4", "r5"], ["r5", "r6"], ["r2", "r6", 1.5],
             ["r6", "r2"]]
    obstacles = []
    for name, tk, side in (("r3", 4.0, 1), ("r5", 5.5, -1), ("r6", 3.0, 1)):
        x, y = target(name, tk)
        vx, vy = a[0], a[1] * 0.2 * math.cos(0.2 * tk)
        n = math.hypot(vx, vy)
        obstacles.append(dict(center=[x - side * 1.1 * vy / n, y + side * 1.1 * vx / n],
                              inner_radius=0.3, outer_radius=1.5, strength=1.0))
    doc = dict(simulation=dict(t_final=t_final, output_step=0.05),
               gains=dict(k1=2.0, k2=1.5, P="auto"),
               reference=dict(rho=["t", "sin(0.2*t)"], a=list(a)),
               graph=dict(leader="leader", edges=edges), robots=robots, obstacles=obstacles)
    return parse_scenario(doc, source="<six robots>")


def fold_scenario(t_pass=8.0):
    """The paper's data with one obstacle centred on robot r1's target at t_pass."""
    c = (t_pass - 2.0, 10 * math.sin(0.1 * t_pass) - 3.0)  # s_r(t) - q_1
    return default_scenario().replace(obstacles=(ObstacleSpec(c, 0.5, 2.0, 1.0),))


@pytest.fixture(scope="module", params=[("paper", "scalar"), ("paper", "numpy"),
                                        ("six", "scalar"), ("six", "numpy")],
                ids=lambda p: "-".join(p))
def pair(request):
    """(blocks, fused) for one scenario and one forced single-state kernel."""
    which, kernel = request.param
    sc = default_scenario() if which == "paper" else six_robot_scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lemma 1 notes
        fz = build_fused(scenario=sc, kernel=kernel)
        assert fz.kernel == kernel
        return build_blocks(scenario=sc), fz


def _random_states(bl, rng, k, near_obstacles=True):
    """States around the initial one, a third of them with robot 1 near an obstacle."""
    x0 = initial_state(bl)
    sc = bl.formation.scenario
    obs = sc.obstacle_set()
    ix = bl.find_state(f"robot_{bl.formation.robots[0]}_x")
    out = []
    for j in range(k):
        t = float(rng.uniform(0.0, 30.0))
        x = x0 + rng.normal(0.0, 0.7, x0.size)
        if near_obstacles and len(obs) and j % 3 == 0:
            c = obs.centers[j % len(obs)]
            x[ix:ix + 2] = c + rng.normal(0.0, 0.9, 2)
        out.append((t, x))
    return out


# ----------------------------------------------------------------------------- structure


def test_labels_and_x0_match(pair):
    bl, fz = pair
    assert fz.state_labels == bl.state_labels
    assert fz.output_labels == bl.output_labels
    np.testing.assert_array_equal(fz.x0, initial_state(bl))
    assert fz.formation.P == bl.formation.P
    assert fz.formation.estimating == bl.formation.estimating


def test_build_system_engines():
    assert build_system("fused").engine == "fused"
    assert build_system("blocks", obstacles=False).formation.scenario.obstacles == ()
    with pytest.raises(ValueError, match="engine must be one of"):
        build_system("numba")


def test_graph_and_scenario_must_agree():
    sc = default_scenario()
    import networkx as nx
    G = nx.DiGraph([("leader", "r1")])
    with pytest.raises(ValueError, match="graph followers and scenario robots differ"):
        build_fused(G, sc)


def test_no_dense_n_squared_arrays():
    # Lemma 1 is dense once, inside formation.{topology, lemma1}; nothing else is.
    from benchmarks.cases import grid_scenario

    n = 400
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        G, sc = grid_scenario(n, "binary_tree", n_obstacles=3, t_final=2.0)
        fz = build_fused(G, sc)
    for name, val in vars(fz).items():
        if name == "formation":
            continue
        arrays = val if isinstance(val, tuple) else (val,)
        for arr in arrays:
            if isinstance(arr, np.ndarray):
                assert arr.size <= 150 * n < n * n / 2, name  # O(N + edges)
    assert isinstance(fz.LU, sp.sparray) and fz.LU.nnz < 4 * n
    J = fz.jac(0.5, fz.x0)
    assert sp.issparse(J) and J.nnz <= fz.jac_sparsity.nnz <= 150 * n


# ----------------------------------------------------------------------------- pointwise


def test_rhs_equals_blocks_at_random_states(pair):
    bl, fz = pair
    rng = np.random.default_rng(11)
    for t, x in _random_states(bl, rng, 60):
        want = bl.rhs(t, x)
        got = fz.rhs(t, x)
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * (1 + np.abs(want).max()))


def test_outputs_equal_blocks_at_random_states(pair):
    bl, fz = pair
    rng = np.random.default_rng(12)
    states = _random_states(bl, rng, 40)
    t = np.array([s[0] for s in states])
    X = np.column_stack([s[1] for s in states])
    Y = fz.outputs(t, X)
    for k, (tk, xk) in enumerate(states):
        want = bl.output(tk, xk)
        np.testing.assert_allclose(Y[:, k], want, rtol=1e-10, atol=1e-10)


def test_fault_codes_equal_blocks_inside_and_near_obstacles():
    bl = build_blocks()
    x0 = initial_state(bl)
    obs = default_scenario().obstacle_set()
    rng = np.random.default_rng(5)
    cols = []
    for j in range(200):
        x = x0 + rng.normal(0.0, 0.3, x0.size)
        # put robot 1's transformed point at a random distance 0..2.2 from obstacle 1
        ang, L = rng.uniform(0, 2 * math.pi), rng.uniform(0.0, 2.2)
        x[0:2] = obs.centers[0] + L * np.array([math.cos(ang), math.sin(ang)])
        cols.append(x)
    X = np.column_stack(cols)
    t = np.full(X.shape[1], 3.0)
    want, det_b = bl.fault_codes(t, X)
    for kernel in ("scalar", "numpy"):
        codes, det = build_fused(kernel=kernel).fault_codes(t, X)
        np.testing.assert_array_equal(codes, want)
        np.testing.assert_allclose(det, det_b, rtol=1e-12)
    assert {0.0, 1.0, 2.0} <= set(want.ravel().tolist())


def _check_jacobian_against_blocks(bl, fz, t, x):
    """Forward differences of the blocks' rhs: zero outside fz's pattern, and ≈ fz.jac_dense."""
    f0 = bl.rhs(t, x)
    Jd = np.empty((x.size, x.size))
    for c in range(x.size):
        h = 1e-7 * max(1.0, abs(x[c]))
        xp = x.copy()
        xp[c] += h
        Jd[:, c] = (bl.rhs(t, xp) - f0) / h
    scale = 1e-6 * (1 + np.abs(Jd).max())
    assert not np.any((np.abs(Jd) > scale) & ~(fz.jac_sparsity.toarray() != 0))
    np.testing.assert_allclose(fz.jac_dense(t, x), Jd, rtol=1e-3, atol=1e-3 * scale / 1e-6)


def test_jacobian_pattern_covers_finite_differences(pair):
    bl, fz = pair
    rng = np.random.default_rng(13)
    for t, x in _random_states(bl, rng, 4):
        _check_jacobian_against_blocks(bl, fz, t, x)


def test_jacobian_colouring_is_valid():
    # no row of J may see two columns of the same group
    from benchmarks.cases import grid_scenario

    for kind in ("chain", "binary_tree", "random"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            G, sc = grid_scenario(40, kind, t_final=2.0)
            fz = build_fused(G, sc)
        S = fz.jac_sparsity.tocsr()
        for r in range(S.shape[0]):
            groups = fz.jac_groups[S.indices[S.indptr[r]:S.indptr[r + 1]]]
            assert groups.size == np.unique(groups).size


def test_kernels_pick_by_size_and_refuse_unknown():
    from benchmarks.cases import grid_scenario

    fz = build_fused()
    assert (fz.kernel, fz.jac_kernel) == ("compiled", "compiled")  # 2 robots
    assert (build_fused(kernel="scalar").jac_kernel) == "scalar"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mid = build_fused(*grid_scenario(SCALAR_JAC_MAX_ROBOTS + 1, "chain"), kernel="scalar")
        top = build_fused(*grid_scenario(SCALAR_MAX_ROBOTS, "chain"))
        big = build_fused(*grid_scenario(SCALAR_MAX_ROBOTS + 1, "chain"))
    assert (mid.kernel, mid.jac_kernel) == ("scalar", "scalar")  # asked for: its own Jacobian
    # 10 robots trace to about 2,700 lines, beyond what auto compiles (AUTO_MAX_LINES)
    assert (top.kernel, top.jac_kernel) == ("scalar", "batched")
    assert (big.kernel, big.jac_kernel) == ("numpy", "batched")
    with pytest.raises(ValueError,
                       match="kernel must be one of auto, scalar, numpy, compiled; got 'fast'"):
        build_fused(kernel="fast")


def test_auto_takes_the_scalar_kernel_without_numba(monkeypatch):
    """numba missing: "auto" falls back to the scalar kernel, "compiled" is refused."""
    import formation.engines.fused as fused

    monkeypatch.setattr(fused, "compiled_available", lambda: False)
    fz = build_fused()
    assert (fz.kernel, fz.jac_kernel) == ("scalar", "scalar")
    with pytest.raises(ValueError, match="needs numba"):
        build_fused(kernel="compiled")


def test_kernels_agree_everywhere_including_faults():
    # The scalar and numpy kernels evaluate the same equations of blocks/ on floats
    # and on arrays: equal right-hand sides and Jacobians at states with robot 1
    # anywhere from inside obstacle 1 to outside its field, faults included
    # (a faulty robot's command is 0 in both), and a Jacobian equal to central
    # differences of the blocks' own right-hand side where no robot is near a fold.
    fs, fv, bl = build_fused(kernel="scalar"), build_fused(kernel="numpy"), build_blocks()
    obs = default_scenario().obstacle_set()
    rng = np.random.default_rng(21)
    faulty = checked = 0
    for _ in range(300):
        x = fs.x0 + rng.normal(0.0, 0.3, fs.nstates)
        ang, L = rng.uniform(0, 2 * math.pi), rng.uniform(0.0, 2.2)
        x[0:2] = obs.centers[0] + L * np.array([math.cos(ang), math.sin(ang)])
        t = float(rng.uniform(0, 50))
        got, want = fs.rhs(t, x), fv.rhs(t, x)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max()))
        codes, det_ij = fv.fault_codes([t], x[:, None])
        faulty += bool(codes.any())
        if codes.any():
            continue
        Js, Jv = fs.jac_dense(t, x), fv.jac_dense(t, x)
        np.testing.assert_allclose(Js, Jv, rtol=1e-6, atol=1e-6 * (1 + np.abs(want).max()))
        if det_ij.min() > 0.2 and checked < 40:
            checked += 1
            Jc = np.empty_like(Js)
            for c in range(x.size):
                h = 1e-6 * max(1.0, abs(x[c]))
                xp, xm = x.copy(), x.copy()
                xp[c] += h
                xm[c] -= h
                Jc[:, c] = (bl.rhs(t, xp) - bl.rhs(t, xm)) / (2 * h)
            np.testing.assert_allclose(Js, Jc, rtol=1e-4, atol=1e-5 * (1 + np.abs(Jc).max()))
    assert faulty > 20 and checked == 40


def test_kernels_agree_with_the_blocks_at_the_fold_threshold():
    # Scan floats across det(I - J_E) = FOLD_TOL on rays out of obstacle 1: the
    # fault codes of both kernels equal the blocks', and so do the commands.
    from blocks.controller import FOLD_TOL
    from blocks.obstacle_field import field_terms

    sc = default_scenario()
    bl = build_blocks(scenario=sc)
    fs, fv = build_fused(scenario=sc, kernel="scalar"), build_fused(scenario=sc, kernel="numpy")
    obs = fs.obstacles
    cx, cy = obs.centers[0]

    def det_blocks(px, py):
        _, J, _ = field_terms(px, py, obs)
        return (1 - J[0, 0]) * (1 - J[1, 1]) - J[0, 1] * J[1, 0]

    x0 = fs.x0.copy()
    x0[3] = 0.0  # zeta_1 = 0: r1's transformed point is its position
    states = [(17.901819460294224, 7.286743839589034)]
    rng = np.random.default_rng(8)
    for _ in range(40):
        u = rng.normal(size=2)
        u /= np.hypot(*u)
        lo, hi = 0.51, 1.99
        if not det_blocks(cx + lo * u[0], cy + lo * u[1]) <= FOLD_TOL < det_blocks(cx + hi * u[0], cy + hi * u[1]):
            continue
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if det_blocks(cx + mid * u[0], cy + mid * u[1]) <= FOLD_TOL else (lo, mid)
        px, py = cx + lo * u[0], cy + lo * u[1]
        states += [(px + dk * 2.0 ** -48, py) for dk in range(-20, 21)]
    X = np.column_stack([np.r_[px, py, x0[2:]] for px, py in states])
    t = np.ones(X.shape[1])
    codes, det = bl.fault_codes(t, X)
    assert 100 < int(codes.any(axis=0).sum()) < X.shape[1] - 100  # both sides of the threshold
    # the scalar kernel runs the blocks' float arithmetic: equal to the last ulp
    np.testing.assert_array_equal(fs.fault_codes(t, X)[0], codes)
    # numpy's exp and hypot may differ from math's by an ulp, hence det(I - J_E)
    # too: within a few ulp of the threshold the numpy kernel may decide either way
    far = np.abs(det[0] - FOLD_TOL) > 1e-13  # det is a difference of O(1) terms
    assert far.sum() > 100 and (~far).sum() > 0
    cv, dv = fv.fault_codes(t, X)
    np.testing.assert_array_equal(cv[:, far], codes[:, far])
    np.testing.assert_allclose(dv, det, rtol=1e-12, atol=1e-14)
    for fz, c in ((fs, codes), (fv, cv)):
        for k in range(X.shape[1]):  # each engine's command agrees with its own fault code
            got = fz.rhs(1.0, X[:, k])
            assert (got[:4] == 0).all() == bool(c[0, k]), k
            if c[0, k] == codes[0, k]:  # s_bar_dot ~ 1/det: rounding grows by 1/FOLD_TOL here
                np.testing.assert_allclose(got, bl.rhs(1.0, X[:, k]), rtol=1e-6, atol=1e-6)


def test_extreme_estimates_and_strengths_are_faults_not_crashes():
    from graphs.scenario import ObstacleSpec

    # e_y = m_y - (rho_y a_hat_y + d_hat_y) overflows: the blocks report fault 4
    sc = default_scenario()
    bl = build_blocks(scenario=sc)
    x = initial_state(bl)
    x[bl.find_state("estimator_r2_a_hat_y")] = 1e306
    x[bl.find_state("estimator_r2_d_hat_y")] = 1.79e308
    for kernel in ("scalar", "numpy"):
        fz = build_fused(scenario=sc, kernel=kernel)
        codes = fz.fault_codes([10.0], x[:, None])[0]
        np.testing.assert_array_equal(codes, bl.fault_codes([10.0], x[:, None])[0])
        assert codes[:, 0].tolist() == [0.0, 4.0]
        np.testing.assert_allclose(fz.rhs(10.0, x), bl.rhs(10.0, x), rtol=1e-12)
    # a strength so small that E = B / (1 - B) overflows: fault 4, no exception or warning
    sc2 = sc.replace(obstacles=(ObstacleSpec((18.0, 6.2), 0.5, 2.0, 5e-324),))
    b2 = build_blocks(scenario=sc2)
    x = initial_state(b2)
    x[0], x[1] = 19.0, 6.2
    want = b2.fault_codes([1.0], x[:, None])[0]
    assert want[:, 0].tolist() == [4.0, 4.0]  # r2 hears r1's non-finite m
    for kernel in ("scalar", "numpy"):
        f2 = build_fused(scenario=sc2, kernel=kernel)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            f2.rhs(1.0, x)
        np.testing.assert_array_equal(f2.fault_codes([1.0], x[:, None])[0], want)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_scalar_jacobian_on_random_digraphs(seed):
    # cycles, several receivers per robot, weights, one or two pinned robots
    from graphs.topology import random_rooted_digraph

    G = random_rooted_digraph(4, p=0.6, seed=seed)
    rng = np.random.default_rng(seed)
    for u, v in G.edges:
        G[u][v]["weight"] = float(rng.uniform(0.5, 2.0))
    if seed % 2:
        G.add_edge("leader", "r3", weight=0.7)
    sc = six_robot_scenario()
    robots = [r for r in sc.robots if r.name in G.nodes]
    doc = sc.to_document()
    doc["robots"] = [d for d in doc["robots"] if d["name"] in G.nodes]
    doc["graph"] = {"leader": "leader", "edges": [[u, v, w] for u, v, w in G.edges(data="weight")]}
    sc = parse_scenario(doc, source="<random 4>")
    assert len(robots) == 4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fz = build_fused(G, sc, kernel="scalar")
        fv = build_fused(G, sc, kernel="numpy")
    assert fz.jac_kernel == "scalar" and fv.jac_kernel == "batched"
    assert max(len(set(G.successors(r))) for r in fz.formation.robots) >= 2
    for _ in range(3):
        x = fz.x0 + rng.normal(0.0, 0.3, fz.nstates)
        t = float(rng.uniform(0, 5))
        Js = fz.jac(t, x)
        assert sp.issparse(Js) and Js.nnz <= fz.jac_sparsity.nnz
        Jb = fv.jac(t, x).toarray()  # the batched differences of the numpy kernel
        np.testing.assert_allclose(Js.toarray(), Jb, rtol=1e-6, atol=1e-6 * (1 + np.abs(Jb).max()))
        assert np.abs(Jb).max() > 0 and np.count_nonzero(Jb) > 2 * fz.nstates


def test_rhs_accepts_numpy_scalars_for_t():
    fz = build_fused()
    want = fz.rhs(1.0, fz.x0)
    np.testing.assert_array_equal(fz.rhs(np.float64(1.0), fz.x0), want)
    np.testing.assert_array_equal(fz.rhs(np.array(1.0), fz.x0), want)


def test_d_hat_enters_no_derivative():
    # The pattern leaves the d_hat columns empty: the blocks' rhs must not move at all.
    bl = build_blocks()
    x = initial_state(bl) + 0.1
    base = bl.rhs(2.0, x)
    for s in ("estimator_r2_d_hat_x", "estimator_r2_d_hat_y"):
        xp = x.copy()
        xp[bl.find_state(s)] += 0.37
        np.testing.assert_array_equal(bl.rhs(2.0, xp), base)
        assert not np.array_equal(bl.output(2.0, xp), bl.output(2.0, x))  # it moves e_x, e_y
        assert build_fused().jac_sparsity[:, [bl.find_state(s)]].nnz == 0


def _estimated_heading(sc):
    return sc.replace(reference=dataclasses.replace(sc.reference, heading="estimated"))


@pytest.mark.parametrize("kernel", ["scalar", "numpy"])
@pytest.mark.parametrize("which", ["paper", "six"])
def test_estimated_heading_equals_blocks(which, kernel):
    # docs/departures.md §7's option: the robots that are not pinned track atan2(rho_dot ⊙ a_hat).
    sc = _estimated_heading(default_scenario() if which == "paper" else six_robot_scenario())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bl = build_blocks(scenario=sc)
        fz = build_fused(scenario=sc, kernel=kernel)
        fb = build_fused(scenario=sc.replace(reference=dataclasses.replace(
            sc.reference, heading="broadcast")), kernel=kernel)
    rng = np.random.default_rng(31)
    for k, (t, x) in enumerate(_random_states(bl, rng, 30)):
        want = bl.rhs(t, x)
        got = fz.rhs(t, x)
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * (1 + np.abs(want).max()))
        assert not np.allclose(fb.rhs(t, x), got)  # the broadcast heading is another loop
        if k < 3:
            _check_jacobian_against_blocks(bl, fz, t, x)


def test_estimated_heading_trajectory():
    sc = _estimated_heading(default_scenario())
    rb = simulate(build_formation(scenario=sc), 23.0, **TIGHT)
    rf = simulate(build_fused(scenario=sc), 23.0, **TIGHT)
    assert rb.complete and rf.complete
    assert np.abs(rb.signal("r1_Ex")).max() > 0.5  # through obstacle 1's field
    assert np.abs(rf.response.states - rb.response.states).max() < 1e-6


# ----------------------------------------------------------------------------- trajectories


@pytest.fixture(scope="module")
def paper_blocks():
    return simulate(build_formation(), 23.0, **TIGHT)


def test_paper_trajectory_through_a_field(paper_blocks):
    rb = paper_blocks
    rf = simulate(build_fused(), 23.0, **TIGHT)
    assert rf.engine == "fused" and rb.engine == "blocks" and rf.complete
    assert np.abs(rb.signal("r1_Ex")).max() > 0.5  # r1 went through obstacle 1's field
    np.testing.assert_array_equal(rf.t, rb.t)
    assert np.abs(rf.response.states - rb.response.states).max() < 1e-6
    assert rf.nfev < rb.nfev and rf.extra["njev"] > 0


def test_baseline_loop_reproduces_blocks(paper_blocks):
    rb = paper_blocks
    sol, nfev, _ = run_plain(23.0, t_eval=rb.t, **TIGHT)
    assert sol.status == 0 and nfev > 0
    assert np.abs(sol.y - rb.response.states).max() < 1e-6


def test_baseline_rhs_equals_blocks():
    sc = six_robot_scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bl, loop = build_blocks(scenario=sc), PlainLoop(scenario=sc)
    rng = np.random.default_rng(14)
    for t, x in _random_states(bl, rng, 20, near_obstacles=False):
        np.testing.assert_allclose(loop.rhs(t, x), bl.rhs(t, x), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kernel", ["scalar", "numpy"])
def test_six_robot_trajectory(kernel):
    sc = six_robot_scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bl, fz = build_formation(scenario=sc), build_fused(scenario=sc, kernel=kernel)
    rb = simulate(bl, **TIGHT)
    rf = simulate(fz, **TIGHT)
    assert rb.complete and rf.complete
    assert len(bl.formation.estimating) == 4
    fields = [np.abs(rb.signal(f"{r}_Ex")).max() for r in bl.formation.robots]
    assert sum(f > 0 for f in fields) >= 2
    assert np.abs(rf.response.states - rb.response.states).max() < 1e-6


# ----------------------------------------------------------------------------- faults


def test_fold_reported_alike():
    sc = fold_scenario(8.0)
    res = {}
    for build in (build_formation, build_fused):
        r = simulate(build(scenario=sc), 9.0, raise_on_fault=False)
        assert not r.complete
        res[r.engine] = r
    fb, ff = res["blocks"].fault, res["fused"].fault
    assert (fb.robot, fb.cause) == (ff.robot, ff.cause) == ("r1", "fold")
    assert abs(fb.t - ff.t) < 1e-3
    assert res["blocks"].t[-1] == res["fused"].t[-1]


def test_batched_checks_equal_per_step_checks(monkeypatch):
    sc = fold_scenario(8.0)
    a = simulate(build_fused(scenario=sc), 9.0, raise_on_fault=False)
    monkeypatch.setattr(importlib.import_module("formation.simulate"), "_CHECK_BATCH", 1)
    b = simulate(build_fused(scenario=sc), 9.0, raise_on_fault=False)
    assert a.fault.message == b.fault.message
    np.testing.assert_array_equal(a.response.states, b.response.states)


@pytest.mark.parametrize("engine", ["blocks", "fused"])
def test_collision_at_start_and_nonfinite_state(engine):
    sys_ = build_system(engine)
    obs = default_scenario().obstacle_set()
    r = simulate(sys_, 1.0, x0={"robot_r2_x": obs.centers[1][0], "robot_r2_y": obs.centers[1][1],
                                "transformer_r2_zeta": 0.0}, raise_on_fault=False)
    assert (r.fault.robot, r.fault.cause, r.fault.t) == ("r2", "collision", 0.0)
    r = simulate(sys_, 1.0, x0={"robot_r1_y": float("nan")}, raise_on_fault=False)
    assert r.fault.cause == "non_finite_state" and not r.complete
    assert r.fault.robot is None and "robot_r1_y" in r.fault.message


def test_fused_engine_simulate_result():
    r = simulate(build_fused(), 2.0, output_step=0.5)
    assert r.complete and r.engine == "fused" and r.method == "LSODA"
    assert r.response.time.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert r.response.outputs.shape == (len(r.response.output_labels), 5)
    assert r.extra["kernel"] == "compiled" and r.nfev > 0
