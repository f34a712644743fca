"""Sweeps on Dask (formation/sweep.py, ``formation-sim sweep``).

Every row is checked against ``formation-sim run`` on a scenario file written here by
hand (dict surgery on the base, not the sweep module's own path walker), through the
``metrics.json`` it writes. The clusters are real: a LocalCluster of processes, and a
``dask scheduler`` and ``dask worker`` started here on 127.0.0.1 for ``--scheduler``.

The base is two robots on s_r(t) = (t, 0) that start near their targets (about 0.1 s
of CPU per simulated second). An obstacle on r2's target path at (4, -3) drives r2 into
the field's fold at t = 5 s (tests/test_formation/test_faults.py explains the trap); at
(4, -6) it stays 3 m off the path.
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from formation.cli import main
from graphs.writer import dumps

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_faults import trap_doc  # noqa: E402  (the two-robot trap of the fault tests)

METRICS = ("final_error", "rms_error", "max_error_second_half", "min_obstacle_clearance",
           "max_abs_wheel")
TRAP, OFF_PATH = [4.0, -3.0], [4.0, -6.0]


def base_doc(t_final=1.0):
    """tests/test_formation/test_faults.py's trap, with the obstacle off r2's path (OFF_PATH)."""
    doc = trap_doc(t_final)
    doc["title"] = "sweep base"
    doc["simulation"]["output_step"] = 0.1
    doc["robots"][1]["body_radius"] = 0.2
    doc["obstacles"] = [{"center": OFF_PATH, "inner_radius": 0.5, "outer_radius": 2.0}]
    return doc


GRID = """base = "base.toml"
[grid]
"gains.k1" = [1.0, 3.0]
"robots.r2.gamma" = [1.0, 4.0]
"""


def _write_sweep(folder, text, base=None):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.toml").write_text(dumps(base_doc() if base is None else base))
    path = folder / "sweep.toml"
    path.write_text(text)
    return path


def _csv(path):
    """results.csv as written: floats read back exactly (pandas < 3 rounds the last digit
    unless told, pandas 3 deprecates telling it)."""
    exact = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
    return pd.read_csv(path, **exact)


def _single_run(tmp, doc, name):
    """``formation-sim run`` on ``doc``: (exit code, metrics.json)."""
    f = tmp / f"{name}.toml"
    f.write_text(dumps(doc))
    out = tmp / name
    code = main(["run", str(f), "--out", str(out), "--quiet", "--no-plots"])
    return code, json.loads((out / "metrics.json").read_text())


def _expected_row(m):
    """The row's columns from a metrics.json, spelled out here (formation/sweep.py's docstring)."""
    row = {"complete": m["complete"], "fault": None if m["fault"] is None else m["fault"]["cause"],
           "collisions": len(m["collisions"])}
    for name, r in m["robots"].items():
        row[f"{name}.final_error"] = r["final_error"]
        row[f"{name}.rms_error"] = r["rms_error"]
        row[f"{name}.max_error_second_half"] = r["max_error_second_half"]
        row[f"{name}.min_obstacle_clearance"] = min(
            c["min_distance_to_center"] - c["inner_radius"] - r["body_radius"]
            for c in r["min_clearance_to_obstacles"])
        row[f"{name}.max_abs_wheel"] = max(r["max_abs_w_r"], r["max_abs_w_l"])
    return row


def _assert_row_matches(row, m):
    for k, v in _expected_row(m).items():
        if isinstance(v, float) or v is None and k != "fault":
            want = math.nan if v is None else v  # null in metrics.json: NaN in the table
            assert row[k] == pytest.approx(want, rel=0, abs=1e-9, nan_ok=True), k
        elif k == "fault":
            assert row[k] == ("none" if v is None else v), k  # a completed run: "none"
        else:
            assert row[k] == v, k


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """The 2 x 2 grid through ``formation-sim sweep --workers 2``."""
    d = tmp_path_factory.mktemp("grid")
    path = _write_sweep(d, GRID)
    code = main(["sweep", str(path), "--out", str(d / "out"), "--workers", "2", "--quiet"])
    return d, path, code


# --------------------------------------------------------------------------- the grid


def test_grid_equals_four_single_runs(grid, tmp_path):
    d, path, code = grid
    assert code == 0
    table = _csv(d / "out" / "results.csv")
    assert list(table["run"]) == [0, 1, 2, 3]
    assert list(table.columns[:3]) == ["run", "gains.k1", "robots.r2.gamma"]
    assert list(table.columns[3:7]) == ["complete", "fault", "fault_message", "wall_seconds"]
    assert list(table.columns[7:]) == [f"{r}.{m}" for r in ("r1", "r2") for m in METRICS] + [
        "collisions"]
    for k1, gamma, row in zip([1.0, 1.0, 3.0, 3.0], [1.0, 4.0, 1.0, 4.0], table.to_dict("records")):
        assert (row["gains.k1"], row["robots.r2.gamma"]) == (k1, gamma)
        doc = base_doc()
        doc["gains"]["k1"] = k1
        doc["robots"][1]["gamma"] = gamma
        code, m = _single_run(tmp_path, doc, f"k1-{k1}-g-{gamma}")
        assert code == 0 and row["complete"]
        _assert_row_matches(row, m)
        assert row["wall_seconds"] > 0
    # the four runs differ (a sweep that ignored its overrides would pass the above only by luck)
    assert table["r2.rms_error"].nunique() == 4


def test_grid_writes_parquet_json_and_figure(grid):
    d, path, code = grid
    out = d / "out"
    csv = _csv(out / "results.csv")
    meta = json.loads((out / "sweep.json").read_text())
    try:
        import pyarrow  # noqa: F401
    except ImportError:  # then it says so, and writes none
        assert not (out / "results.parquet").exists()
        assert meta["parquet"] == "not written: pyarrow is not installed"
    else:
        pq = pd.read_parquet(out / "results.parquet")
        pd.testing.assert_frame_equal(pq, csv, check_dtype=False)
    assert meta["dask_address"].startswith("tcp://127.0.0.1:") and meta["workers"] == 2
    assert meta["engine"] == "blocks" and meta["interrupted"] is False
    assert meta["sweep"]["grid"] == {"gains.k1": [1.0, 3.0], "robots.r2.gamma": [1.0, 4.0]}
    assert meta["sweep"]["base_path"] == str(d / "base.toml")
    import dask
    import distributed

    assert meta["versions"]["dask"] == dask.__version__
    assert meta["versions"]["distributed"] == distributed.__version__
    assert meta["versions"]["formation-tf"] and meta["versions"]["numpy"] == np.__version__
    assert [r["values"] for r in meta["runs"]][1] == {"gains.k1": 1.0, "robots.r2.gamma": 4.0}
    assert (out / "summary.png").stat().st_size > 10_000
    assert not (out / "results.partial.jsonl").exists()


def test_one_and_two_workers_give_equal_tables(grid, tmp_path):
    from formation.sweep import run_sweep

    d, path, code = grid
    one = run_sweep(path, tmp_path / "one", workers=1, progress=False)
    assert one.attrs["sweep"]["workers"] == 1
    a = _csv(tmp_path / "one" / "results.csv").drop(columns="wall_seconds")
    b = _csv(d / "out" / "results.csv").drop(columns="wall_seconds")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    # the DataFrame returned is the CSV's content
    pd.testing.assert_frame_equal(one.drop(columns="wall_seconds"), a, check_dtype=False)


def test_fault_columns_of_a_sweep_without_faults_load_as_strings(grid):
    """Every run completed, so no cell holds a cause: "none", never an empty cell (NaN)."""
    d, path, code = grid
    table = pd.read_csv(d / "out" / "results.csv")  # plainly, as a user would
    assert table["complete"].all()
    for c in ("fault", "fault_message"):
        assert pd.api.types.is_string_dtype(table[c]) and not table[c].isna().any(), table[c]
        assert list(table[c]) == ["none"] * 4
    text = (d / "out" / "results.csv").read_text().splitlines()
    header = text[0].split(",")
    i = header.index("fault")
    assert [line.split(",")[i:i + 2] for line in text[1:]] == [["none", "none"]] * 4


# --------------------------------------------------------------------------- faults


FAULTS = """base = "base.toml"
[set]
"simulation.t_final" = 6.0
"simulation.output_step" = 0.5
"robots.r1.body_radius" = 4.0
[grid]
"obstacles[0].center" = [[4.0, -3.0], [4.0, -6.0]]
"safety.avoidance" = ["field", "cbf"]
[random]
samples = 2
seed = 3
"robots.r1.pose[2]" = { uniform = [-0.1, 0.1] }
"""


def test_faulting_points_are_rows_and_the_others_complete(tmp_path, capfd):
    path = _write_sweep(tmp_path, FAULTS)
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet"])
    err = capfd.readouterr().err
    assert code == 0, err
    # one line for the incomplete runs, and no Dask log noise
    assert err.strip().splitlines() == [
        f"formation-sim: 6 of 8 runs incomplete (refused: 4, fold: 2); see {out}/results.csv"], err
    table = _csv(out / "results.csv")
    assert list(table["run"]) == list(range(8))
    heading = np.random.default_rng(3).uniform(-0.1, 0.1, 2)  # the same draws at every point
    np.testing.assert_array_equal(table["robots.r1.pose[2]"], np.tile(heading, 4))
    centers = [json.loads(c) for c in table["obstacles[0].center"]]
    assert centers == [TRAP] * 4 + [OFF_PATH] * 4
    assert list(table["safety.avoidance"]) == ["field", "field", "cbf", "cbf"] * 2
    cbf = table["safety.avoidance"] == "cbf"
    assert (table.loc[cbf, "fault"] == "refused").all() and not table.loc[cbf, "complete"].any()
    # r1's body of 4 m: under the CBF the start is unsafe (the barriers need h >= 0 at t = 0)
    assert table.loc[cbf, "fault_message"].str.contains("unsafe start: robots r1 and r2").all()
    assert table.loc[cbf, "r1.final_error"].isna().all()
    trap = table[~cbf & (table["run"] < 4)]
    assert (trap["fault"] == "fold").all() and not trap["complete"].any()
    assert trap["fault_message"].str.contains("robot r2").all()
    fine = table[~cbf & (table["run"] >= 4)]
    assert fine["complete"].all() and (fine["fault"] == "none").all()
    assert (fine["fault_message"] == "none").all()
    assert (out / "summary.png").stat().st_size > 0  # histograms (random draws)

    # every field row is what formation-sim run says (exit 3 for the faults)
    for row in table[~cbf].to_dict("records"):
        doc = base_doc(6.0)
        doc["simulation"]["output_step"] = 0.5
        doc["obstacles"][0]["center"] = json.loads(row["obstacles[0].center"])
        doc["robots"][0]["pose"][2] = row["robots.r1.pose[2]"]
        doc["robots"][0]["body_radius"] = 4.0
        doc["safety"] = {"avoidance": "field"}
        code, m = _single_run(tmp_path, doc, f"run-{row['run']}")
        assert code == (0 if row["complete"] else 3)
        _assert_row_matches(row, m)
    # the fault stopped r2 near t = 5 s: its message says when
    assert all(" t = 4.9" in s or " t = 5" in s for s in trap["fault_message"])


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("body, args, words", [
    ('[grid]\n"gains.k1" = [1.0, -1.0]\n', [], "[grid] gains.k1 = -1.0 (run 1): must be > 0"),
    ('[grid]\n"robots.r5.gamma" = [1.0]\n', [], "[grid] robots.r5.gamma: no entry named 'r5'"),
    ('[grid]\n"gains.k1" = [1.0]\n', ["--workers", "0"], "--workers: must be an integer >= 1"),
    ('[grid]\n"gains.k1" = [1.0]\n', ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "--scheduler: give --workers or --scheduler, not both"),
])
def test_bad_input_is_refused_in_one_line_and_nothing_is_written(tmp_path, capsys, body, args,
                                                                 words):
    path = _write_sweep(tmp_path, 'base = "base.toml"\n' + body)
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--out", str(out), "--quiet", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert words in err[0] and err[0].startswith("formation-sim: ")
    if not args:
        assert err[0].startswith(f"formation-sim: {path}: ")
    assert not out.exists()


def test_unreachable_scheduler_is_refused(tmp_path, capsys, monkeypatch):
    import socket

    import formation.sweep

    monkeypatch.setattr(formation.sweep, "CONNECT_TIMEOUT", 2.0)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = _write_sweep(tmp_path, GRID)
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--out", str(out), "--quiet", "--scheduler",
                 f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"formation-sim: --scheduler: cannot connect to tcp://127.0.0.1:{port}")
    assert not out.exists()


# --------------------------------------------------------------------------- --scheduler


def _dask(*args, **kw):
    exe = Path(sys.executable).with_name("dask")
    return subprocess.Popen([str(exe), *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, **kw)


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_scheduler_and_worker_started_here(grid, tmp_path):
    d, path, _ = grid
    info = tmp_path / "scheduler.json"
    sched = _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                  "--scheduler-file", str(info))
    worker = None
    try:
        t0 = time.monotonic()
        while not info.exists() or not info.read_text().strip():
            assert sched.poll() is None, sched.stderr.read()
            assert time.monotonic() - t0 < 60, "the scheduler did not start"
            time.sleep(0.2)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _dask("worker", "--scheduler-file", str(info), "--nthreads", "1", "--nworkers", "1",
                       "--no-dashboard", "--host", "127.0.0.1")
        out = tmp_path / "out"
        code = main(["sweep", str(path), "--out", str(out), "--scheduler", address, "--quiet"])
        assert code == 0
        meta = json.loads((out / "sweep.json").read_text())
        assert meta["dask_address"] == address and meta["workers"] == 1
        a = _csv(out / "results.csv").drop(columns="wall_seconds")
        b = _csv(d / "out" / "results.csv").drop(columns="wall_seconds")
        pd.testing.assert_frame_equal(a, b, check_exact=True)
        # the fused engine on the same cluster: its rows are formation-sim run --engine fused
        fused = tmp_path / "fused"
        assert main(["sweep", str(path), "--out", str(fused), "--scheduler", address,
                     "--engine", "fused", "--quiet"]) == 0
        assert json.loads((fused / "sweep.json").read_text())["engine"] == "fused"
        row = _csv(fused / "results.csv").iloc[3]
        doc = base_doc()
        doc["gains"]["k1"], doc["robots"][1]["gamma"] = 3.0, 4.0
        f = tmp_path / "fused.toml"
        f.write_text(dumps(doc))
        assert main(["run", str(f), "--out", str(tmp_path / "one"), "--engine", "fused",
                     "--quiet", "--no-plots"]) == 0
        m = json.loads((tmp_path / "one" / "metrics.json").read_text())
        assert m["engine"] == "fused"
        _assert_row_matches(row, m)
    finally:
        if worker is not None:
            _stop(worker)
        _stop(sched)
    assert sched.returncode is not None and (worker is None or worker.returncode is not None)


# --------------------------------------------------------------------------- Ctrl-C


def test_sigint_keeps_the_finished_rows_and_exits_130(tmp_path):
    """Ctrl-C as a terminal sends it: SIGINT to the whole process group (the workers too)."""
    runs = 12
    path = _write_sweep(tmp_path, 'base = "base.toml"\n[set]\n"simulation.t_final" = 6.0\n'
                        '[grid]\n"gains.k1" = ' + str([1.0 + 0.25 * k for k in range(runs)]) + "\n")
    out = tmp_path / "out"
    journal = out / "results.partial.jsonl"
    env = dict(os.environ, MPLBACKEND="Agg")
    # SIGINT as a terminal leaves it to the sweep (default), even when this pytest was started
    # with SIGINT ignored (a background job of a script: its children would inherit that)
    proc = subprocess.Popen([sys.executable, "-m", "formation.cli", "sweep", str(path), "--out",
                             str(out), "--workers", "1", "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t0 = time.monotonic()
        seen = 0
        while seen < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 90, "no run finished"
            time.sleep(0.1)
            seen = len(journal.read_text().splitlines()) if journal.exists() else 0
        os.killpg(proc.pid, signal.SIGINT)  # its own session: the group is the sweep's
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("formation-sim: interrupted: "), stderr
    table = _csv(out / "results.csv")
    assert seen <= len(table) < runs
    assert table["complete"].all() and list(table["run"]) == sorted(table["run"])
    assert np.isfinite(table[[f"r2.{m}" for m in METRICS]].to_numpy()).all()
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["interrupted"] is True and meta["runs_finished"] == len(table)
    assert not journal.exists() and (out / "summary.png").stat().st_size > 0
