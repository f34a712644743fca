"""The compiled kernel (formation.engines.compiled) against the scalar kernel it is traced from.

The compiled kernel is the scalar kernel's own float code, recorded once on
traced values and compiled by numba. Through the engines' public interface
(build_fused / build_sampled with ``kernel=``) it must give the scalar
kernel's right-hand side, Jacobian, fault codes, trajectories and sampled
runs, with every option on, at faults and after them.
"""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from formation.engines.fused import build_fused
from formation.engines.sampled import build_sampled
from formation.simulate import simulate
from graphs.scenario import default_scenario, parse_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_sampled import four_robots, paper  # noqa: E402


def test_rhs_jacobian_and_faults_equal_the_scalar_kernel_everywhere():
    """Robot 1 anywhere from inside obstacle 1 to beyond its field, random headings,
    zetas and estimates: the same dx/dt, Jacobian and fault codes."""
    fs, fc = build_fused(kernel="scalar"), build_fused(kernel="compiled")
    assert fc.kernel == "compiled" and fc.jac_kernel == "compiled"
    obs = default_scenario().obstacle_set()
    c, r, R = obs.centers[0], obs.inner_radius[0], obs.outer_radius[0]
    rng = np.random.default_rng(5)
    codes_seen = set()
    ix = {s: fs.state_labels.index(s) for s in fs.state_labels}
    for k in range(200):
        x = fs.x0 + rng.normal(0.0, [1.0] * fs.nstates)
        L, phi = rng.uniform(0.2 * r, 1.3 * R), rng.uniform(-np.pi, np.pi)
        x[ix["robot_r1_x"]], x[ix["robot_r1_y"]] = c + L * np.array([np.cos(phi), np.sin(phi)])
        x[ix["transformer_r1_zeta"]] = rng.uniform(-10, 10)
        t = float(rng.uniform(0, 100))
        np.testing.assert_allclose(fc.rhs(t, x), fs.rhs(t, x), rtol=1e-11, atol=1e-11)
        (cc, dc), (cs, ds) = fc.fault_codes([t], x[:, None]), fs.fault_codes([t], x[:, None])
        np.testing.assert_array_equal(cc, cs)
        np.testing.assert_allclose(dc, ds, rtol=1e-12, atol=1e-12)
        codes_seen |= set(cs.ravel().tolist())
        Jc, Js = fc.jac_dense(t, x), fs.jac_dense(t, x)
        if cs.any():
            continue  # a faulty robot stops: its columns are differences across the stop
        scale = np.maximum(1.0, np.abs(Js))
        np.testing.assert_allclose(Jc / scale, Js / scale, rtol=0, atol=1e-5)
        np.testing.assert_array_equal(fc.jac(t, x).toarray() != 0, Jc != 0)
    assert {0.0, 1.0} <= codes_seen  # free states and collisions both visited


def test_non_finite_states_take_the_numpy_path():
    fs, fc = build_fused(kernel="scalar"), build_fused(kernel="compiled")
    x = fs.x0.copy()
    x[0] = np.nan
    np.testing.assert_array_equal(np.isnan(fc.rhs(1.0, x)), np.isnan(fs.rhs(1.0, x)))
    assert fc.fault_codes([1.0], x[:, None])[0].tolist() == \
        fs.fault_codes([1.0], x[:, None])[0].tolist()
    assert fc.jac(1.0, x).shape == (fs.nstates, fs.nstates)


def test_the_paper_run_equals_the_scalar_kernel():
    runs = [simulate(build_fused(kernel=k), 30.0, raise_on_fault=False)
            for k in ("scalar", "compiled")]
    assert all(r.complete for r in runs)
    # LSODA's steps move with the last bits of the right-hand side and the Jacobian: over
    # these 30 s the scalar and numpy kernels differ by 2.4e-6 (robot 1 passing obstacle 1),
    # the compiled and the scalar by as much
    np.testing.assert_allclose(runs[1].response.states, runs[0].response.states,
                               rtol=0, atol=1e-5)


@pytest.mark.parametrize("make, n", [
    (lambda: paper(delay_samples=2, zeta_step=0.3,
                   noise={"pose_std": [0.01, 0.01, 0.005], "seed": 3}), 1500),
    (four_robots, 500)], ids=["paper-delay-noise-zeta", "four-robots"])
def test_sampled_runs_equal_the_scalar_kernel(make, n):
    """Delay, noise, the zeta step limit, wheel limits, a cycle in the graph, weights."""
    sc = make()
    (X, Y, f), (Xc, Yc, fc) = (build_sampled(scenario=sc, kernel=k).run(n)
                               for k in ("scalar", "compiled"))
    assert f == fc  # the paper with delay 2 folds at sample 995, the four robots run through
    assert X.shape == Xc.shape
    np.testing.assert_allclose(Xc, X, rtol=0, atol=1e-10)
    np.testing.assert_allclose(Yc, Y, rtol=1e-10, atol=1e-10)


def test_a_sampled_fault_stops_both_kernels_at_the_same_sample():
    sc = four_robots(obstacle_gap=0.9)  # r2 reaches the field's fold at sample 270
    (X, Y, f), (Xc, Yc, fc) = (build_sampled(scenario=sc, kernel=k).run(500)
                               for k in ("scalar", "compiled"))
    assert f == fc == 270
    assert X.shape == Xc.shape and Y.shape == Yc.shape
    np.testing.assert_allclose(Xc, X, rtol=0, atol=1e-9)
    kept = [build_sampled(scenario=sc, kernel=k).run(500, stop_on_fault=False)
            for k in ("scalar", "compiled")]
    assert kept[0][2] == kept[1][2] == 270 and kept[1][0].shape[1] == 501
    np.testing.assert_allclose(kept[1][0], kept[0][0], rtol=1e-9, atol=1e-9)


def test_scenarios_that_differ_in_numbers_share_one_kernel():
    """Gains, offsets, obstacle positions and the period are inputs of the kernel, not
    part of it: one compiled function, each scenario its own results."""
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    other = parse_scenario(doc, source="a")
    doc2 = default_scenario().to_document()
    doc2["control"] = {"rate": 40.0}
    doc2["gains"] = {"k1": 3.0, "k2": 1.5}
    doc2["robots"][0]["offset"] = [1.0, -2.0]
    doc2["obstacles"][0]["center"] = [doc2["obstacles"][0]["center"][0] + 0.5,
                                      doc2["obstacles"][0]["center"][1]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        second = parse_scenario(doc2, source="b")
    a, b = (build_sampled(scenario=s, kernel="compiled") for s in (other, second))
    assert a.sample_kernel.source == b.sample_kernel.source
    assert a.sample_kernel.fn is b.sample_kernel.fn
    for s, eng in ((other, a), (second, b)):
        X, Y, _ = build_sampled(scenario=s, kernel="scalar").run(200)
        Xc, Yc, _ = eng.run(200)
        np.testing.assert_allclose(Xc, X, rtol=0, atol=1e-10)
    assert not np.allclose(a.run(200)[0], b.run(200)[0])


def test_auto_compiles_only_short_kernels(monkeypatch):
    """numba's compile time grows faster than the code: "auto" compiles a traced kernel
    only up to AUTO_MAX_LINES lines and keeps the scalar kernel beyond."""
    import formation.engines.fused as fused

    assert build_fused().kernel == "compiled"  # the paper: about 780 lines
    monkeypatch.setattr(fused, "AUTO_MAX_LINES", 100)
    fz = build_fused()
    assert (fz.kernel, fz.jac_kernel) == ("scalar", "scalar")
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    assert build_sampled(scenario=parse_scenario(doc, source="50 Hz")).kernel == "scalar"
    assert build_fused(kernel="compiled").kernel == "compiled"  # asked for: no limit


def test_a_compiler_failure_falls_back_with_a_warning(monkeypatch):
    import formation.engines.compiled as compiled

    def broken(functions):
        raise OSError("no space left on device")

    monkeypatch.setattr(compiled, "compile_kernel", broken)
    with pytest.warns(compiled.CompileWarning, match="no space left on device"):
        fz = build_fused()
    assert fz.kernel == "scalar"
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    with pytest.warns(compiled.CompileWarning):
        assert build_sampled(scenario=parse_scenario(doc, source="50 Hz")).kernel == "scalar"
    with pytest.raises(OSError):
        build_fused(kernel="compiled")  # asked for: the failure is the answer


def test_a_non_finite_pose_reports_the_same_signals_in_both_kernels():
    """Fault 4 at sample 0 (a NaN heading), the run kept going: every output the same,
    speeds and flags 0 as the float path reports them, not NaN."""
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    sc = parse_scenario(doc, source="50 Hz")
    runs = []
    for k in ("scalar", "compiled"):
        sf = build_sampled(scenario=sc, kernel=k)
        X0 = sf.x0.copy()
        X0[sf.state_labels.index("robot_r1_theta")] = np.nan
        runs.append((sf, sf.run(3, X0=X0, stop_on_fault=False)))
    (sf, (X, Y, f)), (_, (Xc, Yc, fc)) = runs
    assert f == fc == 0
    np.testing.assert_array_equal(Yc, Y)  # NaN where NaN, the rest equal
    for name in ("speed", "speed_nom", "cbf_active"):
        row = sf.output_labels.index(f"r1_{name}")
        assert Y[row].tolist() == [0.0, 0.0, 0.0], name
