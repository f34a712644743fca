"""formation-sim compare: suite files, refusals, and one whole comparison on Dask."""

import copy
import json
import math
import sys

import numpy as np
import pytest

from formation.cli import main
from formation.compare.suite import expand_suite, goal_reference, parse_suite, read_suite
from graphs.scenario import ScenarioError

ROBOT = {"wheel_radius": 0.05, "half_axle": 0.15, "max_wheel_speed": 30.0, "body_radius": 0.2,
         "omega1": 0.1, "omega2": 1.0, "zeta": 0.1}
SUITE = {"suite": {"seeds": 2, "controllers": ["transverse", "nid", "barrier_certificate", "orca"],
                   "t_final": 10.0, "jitter": 0.3, "heading_jitter": 0.5},
         "robot": ROBOT, "control": {"rate": 20.0}, "safety": {"alpha": 10.0},
         "scenarios": [{"kind": "circle_swap", "n": [4], "radius": 2.5}]}


def _suite(**changes):
    doc = copy.deepcopy(SUITE)
    for path, value in changes.items():
        *head, last = path.split("__")
        d = doc
        for h in head:
            d = d[int(h)] if isinstance(d, list) else d[h]
        last = int(last) if isinstance(d, list) else last
        if value is None:
            del d[last]
        else:
            d[last] = value
    return doc


def _toml(doc):
    from graphs.writer import dumps

    return dumps(doc)


# ------------------------------------------------------------------ the suite


def test_expansion_is_reproducible_and_seeds_differ():
    suite = parse_suite(_suite(), source="s.toml")
    a, b = expand_suite(suite), expand_suite(suite)
    poses = [[r.pose for r in run.scenario.robots] for run in a]
    assert poses == [[r.pose for r in run.scenario.robots] for run in b]
    assert poses[0] != poses[1]  # seed 0 and seed 1
    run = a[0]
    assert (run.name, run.kind, run.n, run.seed) == ("circle_swap", "circle_swap", 4, 0)
    sc = run.scenario
    assert [r.name for r in sc.robots] == ["r1", "r2", "r3", "r4"]
    assert sc.safety.avoidance == "cbf" and sc.control.rate == 20.0
    assert all(e[0] == "leader" for e in sc.edges)  # every robot pinned
    # the slot of each robot is its antipode (s_r = 0), its start within
    # the jitter of its place on the circle
    for k, r in enumerate(sc.robots):
        phi = 2 * math.pi * k / 4
        assert np.allclose(-np.array(r.offset), -2.5 * np.array([math.cos(phi), math.sin(phi)]))
        assert abs(r.pose[0] - 2.5 * math.cos(phi)) <= 0.3 and abs(r.pose[1] - 2.5 * math.sin(phi)) <= 0.3


def test_the_goal_reference_is_still_with_its_heading():
    from graphs.scenario import parse_scenario
    from blocks.reference import reference_tuple

    table, note = goal_reference((1.5, -0.5), 0.3)
    assert "still reference" in note
    doc = {"reference": table, "gains": {"k1": 1.0, "k2": 2.0},
           "graph": {"leader": "leader", "edges": [["leader", "r1"]]},
           "robots": [{"name": "r1", "pose": [0.0, 0.0, 0.0], "offset": [0.0, 0.0],
                       "wheel_radius": 0.05, "half_axle": 0.15, "omega1": 0.1, "omega2": 1.0}]}
    ref = parse_scenario(doc, source="t").reference
    for t in (0.0, 7.0, 40.0):  # s_r = (1.5, -0.5), no velocity, theta_r = 0.3 at every t
        sig = reference_tuple(t, *ref.signal_args)
        assert sig[0] == pytest.approx(1.5) and sig[1] == pytest.approx(-0.5)
        assert sig[2] == 0.0 and sig[3] == 0.0 and sig[4] == pytest.approx(0.3)


def test_doorway_starts_go_through_the_gap_to_the_mirrored_block():
    suite = parse_suite(_suite(scenarios__0={"kind": "doorway", "n": [5], "gap": 1.2}),
                        source="s.toml")
    sc = expand_suite(suite)[0].scenario
    start = np.array([r.pose[:2] for r in sc.robots])
    goal = -np.array([r.offset for r in sc.robots])
    assert np.all(start[:, 0] < -2.5) and np.all(goal[:, 0] > 2.5)
    # every straight path start -> goal crosses x = 0 within the gap (the block mirrored
    # through the gap's centre, the starts jittered)
    y0 = start[:, 1] - start[:, 0] * (goal[:, 1] - start[:, 1]) / (goal[:, 0] - start[:, 0])
    assert np.all(np.abs(y0) < 0.6)
    assert [w.points for w in sc.walls] == [((0.0, 0.6), (0.0, sc.walls[0].points[1][1])),
                                           ((0.0, -sc.walls[0].points[1][1]), (0.0, -0.6))]


def _quintic_offset(t, t0, D, q0, q1):
    """docs/departures.md §21 written out: q0 + (q1 - q0) sigma((t - t0) / D), clamped."""
    s = min(max((t - t0) / D, 0.0), 1.0)
    return np.asarray(q0) + (np.asarray(q1) - np.asarray(q0)) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def test_formation_gap_is_a_wedge_a_column_and_a_wedge_through_the_gap():
    suite = parse_suite(_suite(suite__t_final=40.0, scenarios__0={
        "kind": "formation_gap", "n": [5], "gap": 1.3, "speed": 0.6}), source="s.toml")
    run = expand_suite(suite)[0]
    sc = run.scenario
    assert len(sc.robots) == 5 and len(sc.reshapes) == 2 and "formation_gap" in run.note
    # the reference moves along +x at 0.6 m/s
    from blocks.reference import reference_tuple
    sig = reference_tuple(10.0, *sc.reference.signal_args)
    assert sig[0] == pytest.approx(6.0) and sig[2] == pytest.approx(0.6) and sig[4] == 0.0
    wedge = [(0, 0), (1.5, -1.0), (1.5, 1.0), (3.0, -2.0), (3.0, 2.0)]
    column = [(k * 1.0, 0.0) for k in range(5)]
    # the blocks: the tip reaches them at 12 s; the last robot of the column (4 m behind)
    # is 1 m past their 6 m when the wedge forms again
    x0 = 0.6 * 12.0
    t_back = (x0 + 6.0 + 4.0 + 1.0) / 0.6
    offs = sc.offset_set()
    for t in (0.0, 9.3, 12.0, 20.0, t_back + 1.7, 40.0):
        q = np.array(offs.at(t)[:2]).T
        for k in range(5):
            want = _quintic_offset(t, t_back, 4.0, _quintic_offset(t, 8.0, 4.0, wedge[k],
                                                                   column[k]), wedge[k]) \
                if t >= t_back else _quintic_offset(t, 8.0, 4.0, wedge[k], column[k])
            assert q[k] == pytest.approx(want, abs=1e-12), (t, k)
    ys = sorted(p[1] for w in sc.walls for p in w.points)
    assert all(w.closed for w in sc.walls) and -0.65 in ys and 0.65 in ys
    assert min(p[0] for w in sc.walls for p in w.points) == pytest.approx(x0)
    assert max(p[0] for w in sc.walls for p in w.points) == pytest.approx(x0 + 6.0)
    for r, q in zip(sc.robots, wedge):  # each starts at its slot s_r(0) - q_i, jittered
        assert abs(r.pose[0] + q[0]) <= 0.3 and abs(r.pose[1] + q[1]) <= 0.3


def test_random_swap_keeps_its_robots_apart():
    suite = parse_suite(_suite(scenarios__0={"kind": "random_swap", "n": [5], "area": 60.0}),
                        source="s.toml")
    for run in expand_suite(suite):
        p = np.array([r.pose[:2] for r in run.scenario.robots])
        g = -np.array([r.offset for r in run.scenario.robots])
        for pts in (p, g):
            d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
            assert d[np.triu_indices(5, 1)].min() >= 0.966


def test_a_scenario_file_runs_for_every_seed(tmp_path):
    from graphs.scenario import load_scenario

    from pathlib import Path

    # the checkout's example, wherever pytest is started from
    src = str(Path(__file__).resolve().parents[2] / "examples" / "swap_places.toml")
    doc = _suite(scenarios__0={"kind": "scenario", "file": src})
    suite = parse_suite(doc, source="s.toml")
    runs = expand_suite(suite)
    base = load_scenario(src)
    assert [r.name for r in runs] == ["swap_places", "swap_places"] and runs[0].n == 5
    assert runs[0].scenario.simulation.t_final == 10.0
    moved = np.array([r.pose for r in runs[0].scenario.robots]) - np.array([r.pose for r in
                                                                            base.robots])
    assert np.all(np.abs(moved[:, :2]) <= 0.3) and np.any(moved != 0)


# ------------------------------------------------------------------ refusals


@pytest.mark.parametrize("changes, key, reason", [
    ({"colour": 1}, "colour", "unknown key"),
    ({"suite__seeds": 0}, "suite.seeds", "must be an integer >= 1, got 0"),
    ({"suite__seeds": None}, "suite.seeds", "missing required key"),
    ({"suite__controllers": ["transverse", "mpc"]}, "suite.controllers",
     "unknown controller 'mpc'"),
    ({"suite__controllers": ["nid", "nid"]}, "suite.controllers", "twice"),
    ({"suite__t_final": -1.0}, "suite.t_final", "must be > 0"),
    ({"robot__omega2": 2.0}, "robot.omega2", "must be < 1.5708"),
    ({"robot__half_axel": 0.1}, "robot.half_axel", "did you mean `half_axle`?"),
    ({"robot__max_wheel_speed": None}, "robot.max_wheel_speed", "barrier_certificate needs a wheel limit"),
    ({"control__rate": None}, "control.rate", "missing required key"),
    ({"control__delay_samples": 2}, "control.delay_samples", "unknown key"),
    ({"safety__avoidance": "field"}, "safety.avoidance", "unknown key"),
    ({"scenarios__0__kind": "circle"}, "scenarios[0].kind", "did you mean `circle_swap`?"),
    ({"scenarios__0__n": [4, 1]}, "scenarios[0].n", "must be an integer >= 2, got 1"),
    ({"scenarios__0__n": [4.0]}, "scenarios[0].n", "must be an integer >= 2, got 4.0"),
    ({"scenarios__0__radius": None}, "scenarios[0].radius", "missing required key"),
    ({"scenarios__0__gap": 1.0}, "scenarios[0].gap", "unknown key"),
    ({"scenarios__0__n": [32]}, "scenarios[0].n", "32 robots on a circle of radius 2.5 m "
     "start 0.49 m apart: their bodies (2 body_radius + the jitter of both, 1.25 m) may overlap"),
    ({"scenarios__0": {"kind": "doorway", "n": [4], "gap": 0.5}}, "scenarios[0].gap",
     "narrower than two bodies plus margins"),
    ({"scenarios__0": {"kind": "formation_gap", "n": [3], "gap": 0.5}}, "scenarios[0].gap",
     "the column does not fit through"),
    ({"scenarios__0": {"kind": "formation_gap", "n": [3], "gap": 1.2}}, "suite.t_final",
     "10 s is too short for scenarios[0] with n = 3: its wedge forms again at 34 s; give "
     "t_final >= 36 s"),
    ({"scenarios__0": {"kind": "formation_gap", "n": [3]}}, "scenarios[0].gap",
     "missing required key"),
    ({"scenarios__0": {"kind": "random_swap", "n": [20], "area": 4.0}}, "scenarios[0].area",
     "too small"),
    ({"scenarios": [{"kind": "doorway", "n": [4], "gap": 1.2},
                    {"kind": "doorway", "n": [6], "gap": 1.5}]}, "scenarios[1].name",
     "'doorway' is the name of scenarios[0] too"),
    ({"scenarios": []}, "scenarios", "at least one"),
])
def test_a_bad_suite_is_refused_naming_the_key(changes, key, reason):
    with pytest.raises(ScenarioError) as err:
        parse_suite(_suite(**changes), source="bad.toml")
    assert err.value.key == key and reason in err.value.reason, str(err.value)


def test_a_scenario_file_the_baselines_cannot_run_is_refused(tmp_path):
    from graphs.scenario import default_scenario
    from graphs.writer import write_scenario

    write_scenario(default_scenario(), tmp_path / "paper.toml")  # no [control] rate
    with pytest.raises(ScenarioError, match=r"scenarios\[0\].file: paper.toml: needs \[control\] rate"):
        parse_suite(_suite(scenarios__0={"kind": "scenario", "file": "paper.toml"}),
                    source="s.toml", base_dir=str(tmp_path))
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    from graphs.scenario import parse_scenario

    write_scenario(parse_scenario(doc), tmp_path / "paper50.toml")  # r2 hears r1 only
    with pytest.raises(ScenarioError, match="controller nid cannot run it: robot r2 is not pinned"):
        parse_suite(_suite(scenarios__0={"kind": "scenario", "file": "paper50.toml"}),
                    source="s.toml", base_dir=str(tmp_path))


def test_a_controller_without_its_extra_is_refused_naming_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "pyrvo", None)  # an import of it fails, as if absent
    path = tmp_path / "s.toml"
    path.write_text(_toml(_suite()))
    out = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["formation-sim: the orca controller needs the [baselines] extra: "
                   "pip install 'formation-tf[baselines]'"]
    assert not out.exists()


@pytest.mark.parametrize("text, key", [
    ("[suite]\nseeds = 2\n[[scenarios]]\nkind = 'circle_swap'\n", "suite.controllers"),
    ("this is not toml", "(file)"),
])
def test_the_command_refuses_in_one_line_and_writes_nothing(tmp_path, capsys, text, key):
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"formation-sim: {path}: {key}: "), err
    assert not out.exists()


def test_a_suite_that_does_not_exist_is_refused(tmp_path, capsys):
    assert main(["compare", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.toml: (file): no such file" in capsys.readouterr().err


# ------------------------------------------------------------------ a start one controller cannot take

ISSUE_SUITE = {"suite": {"seeds": 1, "controllers": ["transverse", "nid", "barrier_certificate",
                                                     "orca"], "t_final": 0.5},
               "robot": {k: v for k, v in ROBOT.items() if k != "zeta"},
               "control": {"rate": 50.0}, "safety": {"alpha": 10.0},
               "scenarios": [{"kind": "circle_swap", "n": [4, 8, 16, 32], "radius": 3.0}]}


def test_the_issues_suite_is_kept_though_transverse_cannot_start_n_32(tmp_path):
    """32 robots on a circle of radius 3 m start 2 R sin(pi/32) = 0.588 m apart: more than
    the bodies and jitter (0.4 + 2 sqrt(2) 0.05 = 0.541 m), less than the transverse barrier
    needs (2 rho + 2 (omega1 + sqrt(2) omega1) = 0.883 m between s_bar's at worst; its own
    check decides). The suite runs; those rows say unsafe_start, no success, no metrics."""
    pytest.importorskip("dask.distributed")
    chord = 2 * 3.0 * math.sin(math.pi / 32)
    assert 0.4 + 2 * math.sqrt(2) * 0.05 < chord < 0.4 + 2 * (0.1 + math.sqrt(2) * 0.1)
    suite = parse_suite(copy.deepcopy(ISSUE_SUITE), source="issue.toml")
    assert [len(r.scenario.robots) for r in expand_suite(suite)] == [4, 8, 16, 32]
    doc = copy.deepcopy(ISSUE_SUITE)
    doc["scenarios"][0]["n"] = [32]
    path, out = tmp_path / "issue.toml", tmp_path / "out"
    path.write_text(_toml(doc))
    assert main(["compare", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    pd = pytest.importorskip("pandas")
    table = pd.read_csv(out / "results.csv")
    by = {c: r for c, r in zip(table["controller"], table.to_dict("records"))}
    assert set(by) == set(ISSUE_SUITE["suite"]["controllers"])
    for c in ("transverse", "nid"):  # both barriers are violated at these starts
        r = by[c]
        assert r["fault"] == "unsafe_start" and not r["success"] and not r["complete"]
        assert "unsafe start" in r["fault_message"]
        assert all(math.isnan(r[k]) for k in ("makespan", "path_length_ratio", "min_separation",
                                               "ldj", "wheel_effort"))
    for c in ("barrier_certificate", "orca"):  # they check nothing at the start: they run
        assert by[c]["fault"] == "none" and by[c]["complete"]
    summary = (out / "summary.md").read_text()
    assert "circle_swap, n = 32, transverse: 1 unsafe_start of 1 (e.g. unsafe start" in summary
    assert "circle_swap, n = 32, nid: 1 unsafe_start of 1" in summary


# ------------------------------------------------------------------ a whole comparison


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    pytest.importorskip("dask.distributed")
    d = tmp_path_factory.mktemp("compare")
    doc = _suite(suite__seeds=1, suite__t_final=6.0,
                 scenarios=[{"kind": "circle_swap", "n": [2], "radius": 1.5},
                            {"kind": "doorway", "n": [3], "gap": 1.2, "name": "door"}])
    path = d / "suite.toml"
    path.write_text(_toml(doc))
    out = d / "out"
    code = main(["compare", str(path), "--out", str(out), "--workers", "1", "--keep-runs",
                 "--quiet"])
    return code, out, read_suite(path)


def test_the_results_have_one_complete_row_per_run(compared):
    pd = pytest.importorskip("pandas")
    code, out, suite = compared
    assert code == 0
    table = pd.read_csv(out / "results.csv")
    from formation.compare.run import COLUMNS

    assert list(table.columns) == list(COLUMNS)
    assert len(table) == 2 * 4
    assert sorted(set(zip(table["scenario"], table["n"]))) == [("circle_swap", 2), ("door", 3)]
    assert table["complete"].all() and (table["fault"] == "none").all()
    for c in ("collisions", "deadlocks", "path_length_ratio", "min_separation", "ldj",
              "wheel_effort", "wheel_effort_last10", "compute_ms_per_step", "wall_seconds"):
        assert table[c].notna().all(), c
    assert (table["collisions"] == 0).all()  # two robots swapping, three through a door
    parquet = pd.read_parquet(out / "results.parquet")
    assert parquet.shape == table.shape
    meta = json.loads((out / "compare.json").read_text())
    assert meta["runs"] == 8 and meta["runs_finished"] == 8 and meta["workers"] == 1
    assert "still reference" in meta["reference"][0]
    text = (out / "summary.md").read_text()
    assert "| circle_swap | 2 | transverse |" in text and "| door | 3 | orca |" in text
    assert text.splitlines()[3].startswith("formation-sim compare ")  # the command, with it
    for f in ("success.png", "makespan.png", "paths.png"):
        assert (out / f).stat().st_size > 1000


def test_a_row_can_be_recomputed_from_its_run_folder(compared):
    pd = pytest.importorskip("pandas")
    from formation.compare.scores import path_length_ratio
    from formation.run_folder import read_run

    code, out, suite = compared
    table = pd.read_csv(out / "results.csv")
    for _, row in table.iterrows():
        run = read_run(out / "runs" / row["run"])
        for r in run.robots:
            for s in ("x", "y", "theta", "w_r", "w_l"):
                assert run.has(r, s), (row["run"], r, s)
        X = np.array([run.column(r, "x") for r in run.robots])
        Y = np.array([run.column(r, "y") for r in run.robots])
        assert path_length_ratio(X, Y) == pytest.approx(row["path_length_ratio"], rel=1e-7)
        # the slots: the leader's columns (s_r) less each robot's offset
        q = np.array([sp.offset for sp in run.scenario.robots])
        gx = run.column(run.leader, "x")[-1] - q[:, 0]
        gy = run.column(run.leader, "y")[-1] - q[:, 1]
        final = np.hypot(X[:, -1] - gx, Y[:, -1] - gy)
        assert run.metrics["compare"]["metrics"]["success"] == bool(row["success"])
        assert list(final) == pytest.approx(list(run.metrics["compare"]
                                                 ["final_distance_to_slot"].values()), abs=1e-8)


def test_sweep_and_compare_write_one_no_fault_word_and_compare_imports_neither_dask_nor_pandas():
    """``fault`` of a completed row: the one formation.faults.NO_FAULT in both tables, a
    word pandas keeps as a string; importing formation.compare.run (which uses it) loads
    neither dask nor pandas, nor the sweep."""
    import io
    import os
    import subprocess
    from pathlib import Path

    import pandas as pd

    root = Path(__file__).resolve().parents[2]
    probe = ("import json, sys\n"
             "import formation.compare.run as c\n"
             "import formation.faults as f\n"
             "mods = [m for m in ('dask', 'distributed', 'pandas', 'formation.sweep')"
             " if m in sys.modules]\n"
             "print(json.dumps({'same': c.NO_FAULT is f.NO_FAULT, 'mods': mods}))\n")
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env,
                       cwd=root, timeout=300)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == {"same": True, "mods": []}

    import formation.compare.run as compare_run
    import formation.faults as faults
    import formation.sweep as sweep

    assert sweep.NO_FAULT is compare_run.NO_FAULT is faults.NO_FAULT
    # equal strings are often the same object anyway: the definitions are counted too
    import ast

    defined = sorted(str(f.relative_to(root)) for f in (root / "formation").rglob("*.py")
                     for node in ast.walk(ast.parse(f.read_text()))
                     if isinstance(node, ast.Assign)
                     and any(getattr(t, "id", None) == "NO_FAULT" for t in node.targets))
    assert defined == ["formation/faults.py"]
    table = pd.read_csv(io.StringIO(f"fault,fault_message\n{faults.NO_FAULT},{faults.NO_FAULT}\n"))
    assert table.isna().sum().sum() == 0 and list(table.iloc[0]) == [faults.NO_FAULT] * 2
