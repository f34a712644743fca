"""A sweep's rows are the single runs' numbers, whatever the batching (issue 26).

A sweep groups its runs by structure, traces a structure's sample kernel once
per worker (the other runs of the group take it with their own numbers) and
runs a task's sampled runs together in one compiled loop over runs and
samples. None of that may show in a row: each row is checked here against
``formation-sim run --engine fused`` of a scenario file written by hand
(dict surgery on the base, not the sweep's own path walker), to 1e-12, and
the tables of one worker with one run per task, of two workers with the
default tasks, and of two workers with every run in one group (tasks that mix
structures) are the same to the last bit.

The base is tests/test_formation/test_faults.py's trap at 20 Hz: the obstacle at
(7, -2.8) brings r2's transformed point to its inner radius near t = 7.9 s for
some starts, or into the field's fold (a fault that must stop that run only,
in the middle of its task), at (7, -6) nothing happens; with 2 samples of delay the neighbours'
messages go through the delay line of the compiled loop.
"""

import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from formation.cli import main
from graphs.scenario import parse_scenario
from graphs.writer import dumps

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_faults import trap_doc  # noqa: E402

METRICS = ("final_error", "rms_error", "max_error_second_half", "min_obstacle_clearance",
           "max_abs_wheel")
NEAR, FAR = [7.0, -2.8], [7.0, -6.0]


def base_doc():
    doc = trap_doc(8.0)
    doc["title"] = "sampled sweep base"
    doc["simulation"]["output_step"] = 0.1
    doc["control"] = {"rate": 20.0}
    doc["robots"][0]["max_wheel_speed"] = 30.0
    return doc


SWEEP = """base = "base.toml"
[grid]
"obstacles[0].center" = [[7.0, -2.8], [7.0, -6.0]]
"control.delay_samples" = [0, 2]
[random]
samples = 4
seed = 4
"robots.r1.pose[2]" = { uniform = [-0.1, 0.1] }
"robots.r2.pose[0]" = { uniform = [-1.15, -0.85] }
"""
RUNS = 16


def _csv(path):
    exact = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
    return pd.read_csv(path, **exact)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """The same sweep three ways: (1 worker, one run per task), (2 workers, default tasks),
    (2 workers, every run in one group)."""
    import formation.sweep
    import graphs.sweep_file

    d = tmp_path_factory.mktemp("batch")
    (d / "base.toml").write_text(dumps(base_doc()))
    path = d / "sweep.toml"
    path.write_text(SWEEP)
    mp = pytest.MonkeyPatch()
    out = {}
    try:
        mp.setattr(formation.sweep, "MAX_TASK_RUNS", 1)
        assert main(["sweep", str(path), "--out", str(d / "one"), "--workers", "1",
                     "--engine", "fused", "--quiet"]) == 0
        mp.undo()
        assert main(["sweep", str(path), "--out", str(d / "two"), "--workers", "2",
                     "--engine", "fused", "--quiet"]) == 0
        mp.setattr(graphs.sweep_file, "run_group", lambda document: "all in one")
        assert main(["sweep", str(path), "--out", str(d / "mixed"), "--workers", "2",
                     "--engine", "fused", "--quiet"]) == 0
    finally:
        mp.undo()
    for name in ("one", "two", "mixed"):
        out[name] = _csv(d / name / "results.csv")
    return d, out


def _single(tmp, row):
    """``formation-sim run --engine fused`` of the row's scenario, written by hand."""
    doc = base_doc()
    doc["obstacles"][0]["center"] = json.loads(row["obstacles[0].center"])
    doc["control"]["delay_samples"] = int(row["control.delay_samples"])
    doc["robots"][0]["pose"][2] = row["robots.r1.pose[2]"]
    doc["robots"][1]["pose"][0] = row["robots.r2.pose[0]"]
    f = tmp / f"run{row['run']}.toml"
    f.write_text(dumps(doc))
    out = tmp / f"run{row['run']}"
    code = main(["run", str(f), "--out", str(out), "--engine", "fused", "--quiet", "--no-plots"])
    return code, json.loads((out / "metrics.json").read_text())


def _close(a, b):
    if a is None or b is None or (isinstance(a, float) and math.isnan(a)):
        return (a is None or math.isnan(a)) and (b is None or math.isnan(b))
    return abs(a - b) <= 1e-12 * max(1.0, abs(b))


def test_every_row_is_the_single_run(sweeps, tmp_path, capsys):
    d, tables = sweeps
    table = tables["two"]
    assert list(table["run"]) == list(range(RUNS))
    faulted = table[~table["complete"]]
    assert len(faulted) >= 1 and table["complete"].sum() >= 8  # faults in the middle of tasks
    assert set(faulted["fault"]) <= {"collision", "fold"}  # r2 at the near obstacle
    assert (faulted["obstacles[0].center"] == json.dumps(NEAR)).all()
    for row in table.to_dict("records"):
        code, m = _single(tmp_path, row)
        assert code == (0 if row["complete"] else 3)
        assert row["fault"] == ("none" if m["fault"] is None else m["fault"]["cause"])
        assert row["collisions"] == len(m["collisions"])
        for name, r in m["robots"].items():
            want = {"final_error": r["final_error"], "rms_error": r["rms_error"],
                    "max_error_second_half": r["max_error_second_half"],
                    "min_obstacle_clearance": min(
                        c["min_distance_to_center"] - c["inner_radius"] - r["body_radius"]
                        for c in r["min_clearance_to_obstacles"]),
                    "max_abs_wheel": max(r["max_abs_w_r"], r["max_abs_w_l"])}
            for k, v in want.items():
                assert _close(row[f"{name}.{k}"], v), (row["run"], name, k, row[f"{name}.{k}"], v)
    capsys.readouterr()
    # the runs differ: a sweep that ignored its draws would pass the above only by luck
    assert table["r2.rms_error"].nunique() == RUNS


def test_the_tables_are_the_same_whatever_the_tasks_and_workers(sweeps):
    d, tables = sweeps
    base = tables["two"].drop(columns="wall_seconds")
    for name in ("one", "mixed"):
        pd.testing.assert_frame_equal(tables[name].drop(columns="wall_seconds"), base,
                                      check_exact=True)
    meta = json.loads((d / "two" / "sweep.json").read_text())
    assert meta["workers"] == 2 and meta["runs_finished"] == RUNS
    assert (tables["two"]["wall_seconds"] > 0).all()


# --------------------------------------------------------------------------- in one process


def _scenarios():
    """Sampled runs of two structures (with and without an obstacle), one of them faulting,
    three with a moving obstacle (two paths), a radio (sample by sample), a continuous run
    and one the engine refuses."""
    out = []
    for center, delay, x in [(NEAR, 0, -0.9), (FAR, 0, -0.95), (NEAR, 2, -0.9), (FAR, 2, -0.85)]:
        doc = base_doc()  # r2 starting at x = -0.9 meets the near obstacle's fold
        doc["obstacles"][0]["center"] = center
        doc["control"]["delay_samples"] = delay
        doc["robots"][1]["pose"][0] = x
        out.append(doc)
    bare = base_doc()
    bare["obstacles"] = []
    out.append(bare)
    for centre, k1 in ((["3.0 - 0.2*t", "-6.0 + 1.6*t"], 2.0), (["3.0 - 0.2*t", "-6.0 + 1.6*t"],
                                                                3.0), (["3.0", "-6.0 + 0.8*t"], 2.0)):
        moving = base_doc()  # the obstacle's path: time inputs of the compiled kernel
        moving["obstacles"][0]["center"] = centre
        moving["gains"]["k1"] = k1
        out.append(moving)
    radio = base_doc()
    radio["network"] = {"loss": 0.3, "seed": 2}
    out.append(radio)
    cont = base_doc()
    del cont["control"]
    cont["simulation"]["t_final"] = 2.0
    out.append(cont)
    unsafe = base_doc()
    unsafe["safety"] = {"avoidance": "cbf"}
    unsafe["robots"][0]["body_radius"] = 4.0
    unsafe["robots"][1]["body_radius"] = 0.2
    out.append(unsafe)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [parse_scenario(doc, source=f"s{k}") for k, doc in enumerate(out)]


def test_run_scenarios_is_run_scenario_run_by_run():
    from formation.runner import RunRefused, run_scenario, run_scenarios

    scs = _scenarios()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        together = run_scenarios(scs, "fused")
    assert isinstance(together[-1], RunRefused)
    with pytest.raises(RunRefused, match=str(together[-1])[:30]):
        run_scenario(scs[-1], "fused")
    assert not together[0].result.complete and together[1].result.complete  # its own fault
    for sc, got in zip(scs[:-1], together[:-1]):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            one = run_scenario(sc, "fused")
        a, b = got.result.response, one.result.response
        np.testing.assert_array_equal(a.time, b.time)
        np.testing.assert_array_equal(np.asarray(a.outputs), np.asarray(b.outputs))
        np.testing.assert_array_equal(np.asarray(a.states), np.asarray(b.states))
        drop = ("wall_seconds",)
        assert ({k: v for k, v in got.metrics.items() if k not in drop}
                == {k: v for k, v in one.metrics.items() if k not in drop}), sc.source
        assert got.seconds > 0


def test_run_many_is_run_with_and_without_stopping_at_the_fault():
    from formation.engines import build_system
    from formation.engines.sampled import run_many

    scs = _scenarios()[:8]
    loops = [build_system("fused", None, sc) for sc in scs]
    assert loops[0].sample_kernel.fn is loops[1].sample_kernel.fn  # one structure, one code
    assert loops[0].sample_kernel.source != loops[4].sample_kernel.source  # no obstacle
    assert all(lp.sample_kernel is not None for lp in loops)  # moving ones compiled too
    assert loops[5].sample_kernel.fn is loops[7].sample_kernel.fn  # two paths, one code
    for stop in (True, False):
        for (X, Y, kf), lp in zip(run_many(loops, 161, stop_on_fault=stop), loops):
            X1, Y1, kf1 = lp.run(161, stop_on_fault=stop)
            assert kf == kf1
            np.testing.assert_array_equal(X, X1)
            np.testing.assert_array_equal(Y, Y1)
    assert run_many(loops[:1], 161)[0][2] is not None  # the near obstacle's fault


def test_a_kept_kernel_takes_the_numbers_of_its_new_layout():
    """The kernel kept for a structure gives a new layout its own inputs, and a layout of
    another structure a kernel of its own."""
    from formation.engines import build_system
    from formation.engines.compiled import layout_structure, sample_kernel

    lays = [build_system("fused", None, sc).layout for sc in _scenarios()[:5]]
    a, b, bare = lays[0], lays[1], lays[4]
    assert layout_structure(a) == layout_structure(b) != layout_structure(bare)
    ka, kb = sample_kernel(a, 0.05), sample_kernel(b, 0.05)
    assert ka.source == kb.source and ka.fn is kb.fn
    tail = slice(-20, None)  # the last inputs: the obstacle, the weights of L + U, the period
    assert not np.array_equal(ka.inp[tail], kb.inp[tail])  # the obstacle's centre
    assert sample_kernel(bare, 0.05).source != ka.source
    k2 = sample_kernel(a, 0.025)
    assert np.flatnonzero(k2.inp[tail] != ka.inp[tail]).tolist() == [19]  # the period, last
    assert (k2.inp[-1], ka.inp[-1]) == (0.025, 0.05)


@pytest.mark.parametrize("sampled", [True, False])
def test_a_kept_kernel_runs_as_a_freshly_traced_one(sampled, monkeypatch):
    """Scenario b built after a (the same structure: a's kernel kept, b's numbers given to it,
    nothing traced) runs exactly as b built alone with nothing kept (traced for itself)."""
    import formation.engines.compiled as compiled
    from formation.engines import build_system
    from formation.simulate import simulate

    docs = []
    for k1, pose in ((2.0, [-1.0, -3.5, 0.0]), (3.5, [-0.7, -3.2, 0.3])):
        doc = base_doc()
        doc["gains"]["k1"] = k1
        doc["robots"][1]["pose"] = pose
        doc["simulation"]["t_final"] = 3.0
        if not sampled:
            del doc["control"]
        docs.append(doc)
    a, b = (parse_scenario(d, source=f"s{k}") for k, d in enumerate(docs))
    cls = compiled.SampleKernel if sampled else compiled.ContinuousKernel
    traced = []
    init = cls.__init__
    monkeypatch.setattr(cls, "__init__", lambda self, *a, **k: (traced.append(1),
                                                                init(self, *a, **k))[1])
    compiled.forget_kernels()
    want = simulate(build_system("fused", None, b), raise_on_fault=False)
    assert len(traced) == 1
    compiled.forget_kernels()
    build_system("fused", None, a)
    kept = build_system("fused", None, b)
    assert len(traced) == 2  # a's, kept for b
    got = simulate(kept, raise_on_fault=False)
    np.testing.assert_array_equal(np.asarray(got.response.outputs),
                                  np.asarray(want.response.outputs))
    assert got.nfev == want.nfev and got.complete == want.complete
