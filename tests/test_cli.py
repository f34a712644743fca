"""formation-sim: graph report, run outputs, equality with the builder."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from formation import simulate
from graphs import build_formation, default_scenario
from formation.cli import main

PAPER_GRAPH = """
[graph]
leader = "leader"
edges = [["leader", "r1"], ["r1", "r2"]]
[[robots]]
name = "r1"
[[robots]]
name = "r2"
"""


def test_graph_json_paper(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text(PAPER_GRAPH)
    assert main(["graph", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("followers", "laplacian", "pinning", "qbar", "P", "Q", "Q_eigenvalues", "holds", "P_used"):
        assert key in d
    assert d["followers"] == ["r1", "r2"]
    assert d["laplacian"] == [[0, 0], [-1, 1]]
    assert d["pinning"] == [[1, 0], [0, 0]]
    assert d["qbar"] == pytest.approx([1, 2])
    assert np.allclose(d["P"], [[1, 0], [0, 0.5]])
    assert np.allclose(d["Q"], [[2, -0.5], [-0.5, 1]])
    assert d["holds"] is True
    assert np.allclose(d["P_used"], d["P"])


def test_graph_text_report(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text(PAPER_GRAPH)
    assert main(["graph", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Lemma 1 holds" in out and "qbar" in out
    assert np.get_printoptions()["precision"] == 8  # the report must not change numpy's globals


def test_graph_unrooted_exits_2_naming_robots(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text(PAPER_GRAPH.replace('["r1", "r2"]', '["r2", "r1"]').replace('["leader", "r1"], ', '["leader", "r1"], ["r3", "r4"], ')
                 + '[[robots]]\nname = "r3"\n[[robots]]\nname = "r4"\n')
    assert main(["graph", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "r3, r4" in err and "Assumption 2" in err and str(f) in err


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "run", "--out", str(out),
                           "--t-final", "25", "--quiet"], capture_output=True, text=True)
    return out, proc


def test_run_writes_everything(cli_run):
    out, proc = cli_run
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""  # --quiet, and no progress bar off a terminal
    for f in ("trajectory.csv", "metrics.json", "trajectories.png", "errors.png"):
        assert (out / f).stat().st_size > 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["engine"] == "blocks" and m["method"] == "LSODA" and m["nfev"] > 0
    assert m["wall_seconds"] > 0 and m["complete"] is True and m["lemma1"]["holds"] is True
    r2 = m["robots"]["r2"]
    for key in ("final_error", "rms_error", "theorem1_bound", "min_clearance_to_obstacles",
                "min_distance_to_other_robots", "max_abs_w_r", "max_abs_w_l"):
        assert key in r2
    assert r2["theorem1_bound"] == pytest.approx(2 ** 0.5 * 0.1)
    assert len(r2["min_clearance_to_obstacles"]) == 2
    with open(out / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    assert header[:7] == ["t", "r1.x", "r1.y", "r1.theta", "r1.zeta", "r1.w_r", "r1.w_l"]
    assert "r2.a_hat_x" in header and "r1.a_hat_x" not in header  # only estimating robots


def test_run_trajectory_equals_builder(cli_run):
    out, _ = cli_run
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    with open(out / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    res = simulate(build_formation(None, default_scenario()), 25.0)
    np.testing.assert_allclose(data[:, 0], res.t, atol=1e-9)
    assert data[-1, 0] == pytest.approx(25.0)
    for k, col in enumerate(header[1:], start=1):
        name, sig = col.split(".")
        # CSV has 10 significant digits; wheel speeds are large early on
        np.testing.assert_allclose(data[:, k], res.signal(f"{name}_{sig}"), rtol=1e-8, atol=1e-8)


def test_run_no_obstacles_flag(tmp_path):
    assert main(["run", "--out", str(tmp_path), "--t-final", "2", "--no-obstacles", "--quiet"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["obstacles"] == 0


def test_bad_argument_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--engine", "warp"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--engine" in err


def test_run_creates_nested_out_dir(tmp_path):
    out = tmp_path / "a" / "b" / "c"
    assert main(["run", "--out", str(out), "--t-final", "1", "--quiet"]) == 0
    assert (out / "metrics.json").exists()


@pytest.mark.parametrize("t_final", ["1e300", "1e7"])
def test_t_final_with_too_many_samples_is_refused(tmp_path, capsys, t_final):
    # 1e300 s (or 1e7 s) at the paper's 0.05 s output step: more samples than
    # the grid may hold; refused in one line before any work, output untouched.
    out = tmp_path / "out"
    assert main(["run", "--out", str(out), "--t-final", t_final, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--t-final" in err and "output samples" in err
    assert "Traceback" not in err and not out.exists()


def test_simulate_refuses_an_oversized_grid():
    from graphs.builder import build_formation
    from formation.simulate import simulate

    with pytest.raises(ValueError, match="more than 1e\\+06 samples"):
        simulate(build_formation(), 1e300)
    with pytest.raises(ValueError, match="output_step > 0"):
        simulate(build_formation(), 1.0, output_step=0.0)
