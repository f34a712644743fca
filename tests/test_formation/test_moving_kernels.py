"""Moving obstacles in the float kernels (docs/departures.md §18): ``kernel="scalar"`` and
``"compiled"`` take the obstacles' centres c_k(t) and velocities c_dot_k(t) as time inputs
(formation.engines.layout, "Time signals") and give what the numpy kernel gives.

- dx/dt and the fault codes at a state where two robots sit in two moving obstacles'
  fields (several robots, headings and estimates away from 0), and the rows that the
  drift w = sum_k J_k c_dot_k must change do change (against the same centres frozen);
- the Jacobian of each kernel against central finite differences of the numpy rhs;
- whole runs, continuous and sampled at 50 Hz (with a delay);
- one compiled kernel for scenarios that differ only in the centre expressions;
- §19's barrier violations: counted in a sampled run of the blocks engine as in the fused
  one, and judged on the filter's own rows (one query per sample) with the answer of every
  row in range;
- a sweep whose [grid] varies the centre expressions, row by row against single runs.
"""

import warnings

import numpy as np
import pytest

from blocks.obstacle_field import field_drift
from formation.engines import build_system
from formation.engines.compiled import available as compiled_available
from formation.engines.sampled import build_sampled
from formation.simulate import simulate
from graphs.lemma1 import Lemma1Warning
from graphs.scenario import parse_scenario

from test_closed_loop_math import TIGHT, cycle3_doc

FLOAT_KERNELS = ["scalar", pytest.param("compiled", marks=pytest.mark.skipif(
    not compiled_available(), reason="numba is not installed"))]

#: Obstacle 0 crosses r3's path on a curve; obstacle 1 moves along r1's path.
FIRST = ["4.3 + 0.2*sin(0.7*t)", "8.2 - 0.5*t"]
SECOND = ["1.0 + 0.25*t", "2.5"]
T_STATE = 3.0  # the time of the state checks: c_0 = (4.47, 6.7), c_1 = (1.75, 2.5)


def moving_doc(first=FIRST, second=SECOND, control=None):
    """test_closed_loop_math's cycle3 (three robots, r2 and r3 estimating) among two
    obstacles given by ``first`` and ``second`` (numbers or expressions in t)."""
    doc = cycle3_doc()
    doc["obstacles"] = [
        {"center": list(first), "inner_radius": 0.4, "outer_radius": 1.8, "strength": 1.0},
        {"center": list(second), "inner_radius": 0.3, "outer_radius": 1.4, "strength": 0.8}]
    if control is not None:
        doc["control"] = dict(control)
    return doc


def _scenario(doc, source="moving"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        return parse_scenario(doc, source=source)


def _fused(sc, kernel):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        return build_system("fused", None, sc, kernel=kernel)


@pytest.fixture(scope="module")
def scenario():
    return _scenario(moving_doc())


@pytest.fixture(scope="module")
def engines(scenario):
    return {k: _fused(scenario, k) for k in ("numpy", "scalar")
            + (("compiled",) if compiled_available() else ())}


def _state(fz, t=T_STATE):
    """r3 and r1 inside the rings of obstacles 0 and 1 at time t; every heading, zeta and
    estimate off its start."""
    lay = fz.layout
    ix = lay.index
    c = lay.obstacles.at(t).centers
    x = fz.x0.copy()
    x[ix["x"][2]], x[ix["y"][2]] = c[0, 0] + 0.9, c[0, 1] - 0.5
    x[ix["x"][0]], x[ix["y"][0]] = c[1, 0] + 0.5, c[1, 1] + 0.8
    x[ix["theta"]] += [0.4, -0.7, 1.1]
    x[ix["zeta"]] += [0.3, 0.5, -0.2]
    for s in ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y"):
        x[ix[s]] += [0.05, -0.1]
    return x


def _rows(lay, k):
    """The state rows of robot ``k``: its pose and zeta, and its estimates if it has any."""
    rows = [lay.index[s][k] for s in ("x", "y", "theta", "zeta")]
    if k in lay.estimating.tolist():
        p = lay.estimating.tolist().index(k)
        rows += [lay.index[s][p] for s in ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")]
    return rows


def jacobian_and_central_differences(fz, fv, t, x):
    """``(J, fd)``: ``fz``'s Jacobian at (t, x), checked equal dense and sparse and against
    central differences of the numpy engine ``fv``'s rhs (entries scaled by max(1, |fd|),
    to 2e-5)."""
    J = fz.jac_dense(t, x)
    np.testing.assert_array_equal(fz.jac(t, x).toarray(), J)
    fd = np.empty_like(J)
    for c in range(x.size):
        h = 1e-6 * max(1.0, abs(x[c]))
        xp, xm = x.copy(), x.copy()
        xp[c] += h
        xm[c] -= h
        fd[:, c] = (fv.rhs(t, xp) - fv.rhs(t, xm)) / (2 * h)
    scale = np.maximum(1.0, np.abs(fd))
    np.testing.assert_allclose(J / scale, fd / scale, rtol=0, atol=2e-5)
    return J, fd


def test_the_state_puts_two_robots_in_moving_fields(engines):
    """The checks below are about the moving field: the drift is far from 0 for r1 and r3
    (and 0 for r2, outside every field)."""
    fz = engines["numpy"]
    x = _state(fz)
    sig = fz.signals(fz.reference(T_STATE), x, T_STATE)
    wx, wy = field_drift(sig["sx"], sig["sy"], fz.layout.obstacles.at(T_STATE))
    w = np.hypot(wx, wy)
    assert w[0] > 0.05 and w[2] > 0.05 and w[1] == 0.0
    assert not sig["fault"].any()


@pytest.mark.parametrize("kernel", FLOAT_KERNELS)
def test_rhs_and_fault_codes_equal_numpy(engines, kernel):
    fz, fv = engines[kernel], engines["numpy"]
    assert fz.kernel == kernel
    for t in (T_STATE, T_STATE + 0.37):
        x = _state(fv, t)
        f = fv.rhs(t, x)
        np.testing.assert_allclose(fz.rhs(t, x), f, rtol=1e-12, atol=1e-12 * np.abs(f).max())
        (cz, dz), (cv, dv) = fz.fault_codes([t], x[:, None]), fv.fault_codes([t], x[:, None])
        np.testing.assert_array_equal(cz, cv)
        np.testing.assert_allclose(dz, dv, rtol=1e-12)


@pytest.mark.parametrize("kernel", ["numpy"] + FLOAT_KERNELS)
def test_only_the_drift_separates_moving_centres_from_the_same_centres_frozen(engines, kernel):
    """The scenario with every centre frozen at c_k(t) (numbers) gives the same dx/dt
    except in the rows of the robots with a drift, r1 (pinned) and r3: the kernel reads the
    centres at t, and the velocities change exactly those rows."""
    fz = engines[kernel]
    c = fz.layout.obstacles.at(T_STATE).centers.tolist()
    frozen = _fused(_scenario(moving_doc(first=c[0], second=c[1]), source="frozen"), kernel)
    x = _state(fz)
    f, g = fz.rhs(T_STATE, x), frozen.rhs(T_STATE, x)
    lay = fz.layout
    for k, moved in ((0, True), (1, False), (2, True)):
        rows = _rows(lay, k)
        if moved:
            assert np.abs(f[rows] - g[rows]).max() > 1e-2
        else:
            np.testing.assert_allclose(f[rows], g[rows], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kernel", ["numpy"] + FLOAT_KERNELS)
def test_jacobian_equals_central_differences_of_the_numpy_rhs(engines, kernel):
    fz, fv = engines[kernel], engines["numpy"]
    t = T_STATE
    x = _state(fv)
    J, fd = jacobian_and_central_differences(fz, fv, t, x)
    # the moving fields couple r1 and r3 to their own poses: entries well away from 0
    assert np.abs(fd).max() > 1.0 and np.count_nonzero(J) > 3 * x.size
    assert not (J[~fz.jac_sparsity.toarray().astype(bool)]).any()


@pytest.mark.parametrize("kernel", FLOAT_KERNELS)
def test_continuous_runs_equal_numpy(scenario, kernel):
    """0-9 s at rtol 1e-10: the float kernels' trajectory is the numpy kernel's to the
    solver's own accuracy (their right-hand sides differ in the last bits, so the
    solver's steps may too)."""
    runs = {k: simulate(_fused(scenario, k), 9.0, raise_on_fault=False, **TIGHT)
            for k in ("numpy", kernel)}
    assert all(r.complete for r in runs.values())
    Xv, Xk = (np.asarray(runs[k].response.states) for k in ("numpy", kernel))
    np.testing.assert_allclose(Xk, Xv, rtol=1e-10, atol=1e-10)
    # the run goes through the moving fields (their drift acts), r1 within obstacle 1's R_o
    obs = scenario.obstacle_set()
    t = runs["numpy"].t
    cx, cy = obs.paths(t)
    d = np.hypot(runs["numpy"].signal("r1_x") - cx[1], runs["numpy"].signal("r1_y") - cy[1])
    assert d.min() < 1.4


@pytest.mark.parametrize("control", [
    {"rate": 50.0},
    # with the delay, plain (15) drives r3 onto the fold at 5.44 s; normalized does not
    {"rate": 50.0, "delay_samples": 1, "adaptation": "normalized"}])
@pytest.mark.parametrize("kernel", FLOAT_KERNELS)
def test_sampled_runs_equal_numpy(kernel, control):
    sc = _scenario(moving_doc(control=control))
    (Xv, Yv, fv), (Xk, Yk, fk) = (build_sampled(scenario=sc, kernel=k).run(450)
                                  for k in ("numpy", kernel))
    assert build_sampled(scenario=sc, kernel=kernel).kernel == kernel
    assert fv is None and fk is None and Xk.shape == Xv.shape
    np.testing.assert_allclose(Xk, Xv, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Yk, Yv, rtol=1e-12, atol=1e-12 * np.abs(Yv).max())


@pytest.mark.skipif(not compiled_available(), reason="numba is not installed")
def test_scenarios_that_differ_only_in_the_centre_expressions_share_one_kernel():
    """Other expressions (obstacle 1 even still) are other time inputs, not another trace:
    the same compiled function, continuous and sampled; each scenario its own numbers."""
    other = dict(first=["4.0 + 0.1*t", "8.5 - 0.7*t + 0.05*t**2"], second=[1.0, 2.5])
    a, b = _scenario(moving_doc()), _scenario(moving_doc(**other), source="other")
    fa, fb = _fused(a, "compiled"), _fused(b, "compiled")
    assert fa.compiled_kernel.source == fb.compiled_kernel.source
    assert fa.compiled_kernel.fn is fb.compiled_kernel.fn
    x = _state(fa)
    ra, rb = fa.rhs(T_STATE, x), fb.rhs(T_STATE, x)
    assert np.abs(ra - rb).max() > 1e-2
    for sc, fz in ((a, fa), (b, fb)):
        f = _fused(sc, "numpy").rhs(T_STATE, x)
        np.testing.assert_allclose(fz.rhs(T_STATE, x), f, rtol=1e-12,
                                   atol=1e-12 * np.abs(f).max())
    rate = {"rate": 50.0}
    sa, sb = (build_sampled(scenario=_scenario(moving_doc(control=rate, **kw)), kernel="compiled")
              for kw in ({}, other))
    assert sa.sample_kernel.source == sb.sample_kernel.source
    assert sa.sample_kernel.fn is sb.sample_kernel.fn
    assert not np.allclose(sa.run(100)[0], sb.run(100)[0])


def test_auto_picks_a_float_kernel_without_the_cbf_and_numpy_with_it(scenario):
    """No refusal any more: "auto" takes moving obstacles by the usual rules (a few robots:
    compiled or scalar); the CBF still runs on numpy."""
    assert _fused(scenario, "auto").kernel in ("compiled", "scalar")
    doc = moving_doc()
    doc["safety"] = {"avoidance": "field+cbf", "alpha": 10.0}
    assert _fused(_scenario(doc, source="cbf"), "auto").kernel == "numpy"


# ---------------------------------------------------------------- §19 in sampled runs

def test_a_sampled_blocks_run_counts_barrier_violations_as_the_fused_one():
    """examples/person_crossing.toml (50 Hz, CBF, a person crossing at 0.9 m/s): the wheel
    scaling breaks r2's moving barrier at some samples. The blocks engine's run counts,
    warns and reports them as the fused engine's does: the same samples."""
    from pathlib import Path

    from formation.metrics import run_metrics
    from formation.simulate import BarrierViolationWarning
    from graphs.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[2] / "examples" / "person_crossing.toml")
    counts = {}
    for engine in ("fused", "blocks"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = simulate(build_system(engine, None, sc), 12.0)
        assert any(issubclass(w.category, BarrierViolationWarning) for w in caught)
        m = run_metrics(res, sc)
        counts[engine] = {n: m["robots"][n]["barrier_violations"] for n in ("r1", "r2", "r3")}
        assert counts[engine] == res.extra["barrier_violations"]
    assert counts["blocks"] == counts["fused"]
    assert counts["fused"]["r2"] > 0 and counts["fused"]["r1"] == 0


def test_the_replay_counts_what_the_run_counted():
    """SampledFormation.replay_violations (the blocks run's count) on the fused loop's own
    states gives its own counter, and leaves that counter as it was."""
    from pathlib import Path

    from graphs.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[2] / "examples" / "person_crossing.toml")
    sf = build_sampled(scenario=sc)
    X, Y, _ = sf.run(500)
    ran = sf.barrier_violations.copy()
    assert ran.sum() > 0
    np.testing.assert_array_equal(sf.replay_violations(X, Y.shape[1]), ran)
    np.testing.assert_array_equal(sf.barrier_violations, ran)
    assert sf.replay_violations(X, 300).sum() < ran.sum()  # fewer samples, fewer counted


def _crowd(seed):
    """Forty robots' s_bar among six moving obstacles and five wall segments, the filter's
    rows for random nominal velocities kept (formation.engines.barriers)."""
    from blocks.obstacle_field import Obstacles
    from formation.engines.barriers import BarrierGeometry, array_filter

    rng = np.random.default_rng(seed)
    n, K = 40, 6
    c = rng.uniform(0.0, 10.0, (K, 2))
    walls = np.column_stack([rng.uniform(0, 10, (5, 2)), rng.uniform(0, 10, (5, 2))])
    geo = BarrierGeometry(c, np.full(K, 0.4), np.full(n, 0.15), np.full(n, 0.1), alpha=4.0,
                          sensing_range=3.0, walls=walls)
    geo = geo.at(Obstacles(c, 0.4, 1.0, velocities=rng.uniform(-2.0, 2.0, (K, 2))))
    # robots outside every margin: the filter's QP starts from h >= 0
    sx, sy = [], []
    while len(sx) < n:
        p = rng.uniform(0.0, 10.0, 2)
        if np.hypot(*(c - p).T).min() > 0.8 and all(np.hypot(p[0] - a, p[1] - b) > 0.5
                                                    for a, b in zip(sx, sy)):
            sx.append(p[0])
            sy.append(p[1])
    sx, sy = np.array(sx), np.array(sy)
    nom_x, nom_y = rng.normal(0.0, 0.8, n), rng.normal(0.0, 0.8, n)
    kept = {}
    ux, uy, _ = array_filter(geo, sx, sy, sx, sy, keep=kept)(nom_x, nom_y)
    return rng, geo, kept, sx, sy, ux, uy


def test_the_filters_rows_decide_what_every_row_decides(monkeypatch):
    """formation.engines.barriers.applied_broken (the check of §19 on the filter's own rows)
    against barrier_broken on every row in sensing range, for applied velocities scaled as
    §13 does and, for some robots, three times longer: the rows are queried again only
    when some applied nu is longer than the filter's bound 2 |nu_nom|, and the answer is
    the same either way."""
    import formation.engines.barriers as engine_barriers
    from blocks.barriers import barrier_broken
    from formation.engines.barriers import applied_broken

    calls = []
    real_rows = engine_barriers.BarrierGeometry.rows
    monkeypatch.setattr(engine_barriers.BarrierGeometry, "rows",
                        lambda self, *a, **k: calls.append(1) or real_rows(self, *a, **k))
    seen = {False: 0, True: 0}  # broken robots found, without and with a second query
    for seed in range(12):
        rng, geo, kept, sx, sy, ux, uy = _crowd(seed)
        every = real_rows(geo, sx, sy, sx, sy)[:3]  # no nu: nothing pruned
        bound = 2.0 * np.hypot(*kept["nu_nom"])
        scale = rng.uniform(0.1, 1.0, sx.size)
        longer = np.where(scale < 0.3, 3.0, scale)
        for nux, nuy in ((scale * ux, scale * uy), (longer * ux, longer * uy)):
            calls.clear()
            got = applied_broken(geo, kept, sx, sy, sx, sy, nux, nuy)
            np.testing.assert_array_equal(got, barrier_broken(nux, nuy, *every))
            again = bool((np.hypot(nux, nuy) > bound).any())
            assert len(calls) == int(again)
            seen[again] += int(got.sum())
    assert seen[False] > 0 and seen[True] > 0
    # where the second query matters: a slow robot (|nu_nom| = 0.01) before an obstacle
    # approaching at 0.9 m/s, alpha h = 1: beyond the filter's reach (alpha h < 2 |nu_nom| +
    # |c_dot| = 0.92), its row n . nu >= -1 + 0.9 is broken by nu = (0.2, 0)
    from blocks.obstacle_field import Obstacles
    from blocks.safety import barrier_pad
    from formation.engines.barriers import BarrierGeometry, array_filter

    alpha, pad = 4.0, float(barrier_pad(0.15, 0.1))
    d = 0.4 + pad + 1.0 / alpha
    geo = BarrierGeometry([[d, 0.0]], [0.4], [0.15], [0.1], alpha=alpha, sensing_range=3.0)
    geo = geo.at(Obstacles([[d, 0.0]], 0.4, 1.0, velocities=[[-0.9, 0.0]]))
    kept, zero = {}, np.zeros(1)
    ux, uy, _ = array_filter(geo, zero, zero, zero, zero, keep=kept)(np.array([0.01]), zero)
    assert kept["rows"][2].size == 0 and ux[0] == 0.01  # no row within the filter's reach
    calls.clear()
    assert applied_broken(geo, kept, zero, zero, zero, zero, np.array([0.2]), zero).tolist() \
        == [True] and len(calls) == 1


def test_a_sampled_run_queries_the_barrier_rows_once_per_sample(monkeypatch):
    """The person crossing: one BarrierGeometry.rows per sample (the filter's), and the
    violations still counted."""
    from pathlib import Path

    import formation.engines.barriers as engine_barriers
    from graphs.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[2] / "examples" / "person_crossing.toml")
    sf = build_sampled(scenario=sc)
    calls = []
    real_rows = engine_barriers.BarrierGeometry.rows
    monkeypatch.setattr(engine_barriers.BarrierGeometry, "rows",
                        lambda self, *a, **k: calls.append(1) or real_rows(self, *a, **k))
    X, Y, _ = sf.run(500)
    assert len(calls) == Y.shape[1] == 500
    assert sf.barrier_violations.sum() > 0


# ---------------------------------------------------------------- a sweep over the motion

MOVING_SWEEP = """base = "base.toml"
[set]
"simulation.t_final" = 6.0
"simulation.output_step" = 0.1
[grid]
"obstacles[0].center" = [["3.0", "-6.0 + 0.8*t"], ["3.0 - 0.2*t", "-6.0 + 1.6*t"]]
"gains.k1" = [2.0, 3.0]
"""


def test_a_sweep_over_centre_expressions_equals_the_single_runs(tmp_path):
    """A [grid] over an obstacle's centre expressions (two speeds across r2's path) and a
    gain, through formation.sweep.run_sweep on the fused engine (whose float kernels take
    the motion as time inputs): every row is what formation-sim run says of that scenario,
    written here by hand."""
    pytest.importorskip("dask.distributed")
    import json

    from formation.cli import main
    from formation.sweep import run_sweep
    from graphs.writer import dumps

    from test_faults import trap_doc
    from test_sweep import _assert_row_matches

    base = trap_doc(6.0)
    base["obstacles"][0]["center"] = [3.0, -6.0]
    (tmp_path / "base.toml").write_text(dumps(base))
    (tmp_path / "sweep.toml").write_text(MOVING_SWEEP)
    table = run_sweep(tmp_path / "sweep.toml", tmp_path / "out", workers=1, engine="fused",
                      progress=False)
    centres = [["3.0", "-6.0 + 0.8*t"], ["3.0 - 0.2*t", "-6.0 + 1.6*t"]]
    assert [json.loads(c) for c in table["obstacles[0].center"]] == [centres[0]] * 2 + \
        [centres[1]] * 2
    for row in table.to_dict("records"):
        doc = trap_doc(6.0)
        doc["simulation"]["output_step"] = 0.1
        doc["obstacles"][0]["center"] = json.loads(row["obstacles[0].center"])
        doc["gains"]["k1"] = row["gains.k1"]
        f = tmp_path / f"run-{row['run']}.toml"
        f.write_text(dumps(doc))
        out = tmp_path / f"run-{row['run']}"
        code = main(["run", str(f), "--out", str(out), "--engine", "fused", "--quiet",
                     "--no-plots"])
        m = json.loads((out / "metrics.json").read_text())
        assert code == (0 if row["complete"] else 3)
        _assert_row_matches(row, m)
    # the two motions are two runs (r2 meets the obstacle differently), not one run twice
    assert table["r2.min_obstacle_clearance"].nunique() == 4
