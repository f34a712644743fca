"""formation-sim: graph report; run outputs checked against the published figures, against
metrics computed here from the CSV, and against the other engine."""

import csv
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from formation import simulate
from formation.cli import main
from formation.engines import build_system
from graphs import default_scenario

def _paper_file(tmp_path, name="g.toml", replace=(), append=""):
    """The paper's scenario as a TOML file, with text replacements and lines appended."""
    from graphs.writer import write_scenario

    f = tmp_path / name
    write_scenario(default_scenario(), str(f))
    text = f.read_text()
    for old, new in replace:
        assert old in text
        text = text.replace(old, new)
    f.write_text(text + append)
    return f


#: ``graph --json``'s keys: the dense report (N <= 500) and the sparse one (README, "CLI").
GRAPH_KEYS_DENSE = {"leader", "followers", "laplacian", "pinning", "qbar", "P", "Q",
                    "Q_eigenvalues", "lambda_min", "holds", "threshold", "tolerance", "P_choice",
                    "P_used", "P_alternative", "Q_alternative_eigenvalues", "holds_alternative"}
GRAPH_KEYS_SPARSE = GRAPH_KEYS_DENSE | {"method", "lambda_max"}


def test_graph_json_paper(tmp_path, capsys):
    f = _paper_file(tmp_path)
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
    assert set(d) == GRAPH_KEYS_DENSE and d["leader"] == "leader"


def test_graph_json_keys_of_the_sparse_report(tmp_path, capsys):
    """Above 500 robots the report is the sparse method's: two more keys, and only then."""
    from graphs.writer import write_scenario

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    from benchmarks.cases import grid_scenario

    f = tmp_path / "big.toml"
    write_scenario(grid_scenario(600, "binary_tree", 0, 1.0)[1], str(f))
    assert main(["graph", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d) == GRAPH_KEYS_SPARSE and d["method"] == "sparse"


@pytest.mark.parametrize("replace, key", [
    (("half_axle = 0.75", "half_axel = 0.75"), "half_axel"),   # a misspelt key
    (("k1 = 2.0", 'k1 = "2.0"'), "gains.k1"),                  # a string where a number goes
])
def test_graph_refuses_what_run_refuses(tmp_path, capsys, replace, key):
    """graph reads the whole file as run does: the same one-line refusal, exit 2."""
    f = _paper_file(tmp_path, replace=[replace])
    assert main(["graph", str(f)]) == 2
    graph_err = capsys.readouterr().err
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--quiet", "--no-plots"]) == 2
    run_err = capsys.readouterr().err
    assert graph_err == run_err and graph_err.count("\n") == 1
    assert key in graph_err and str(f) in graph_err
    assert not (tmp_path / "out").exists()


def test_quiet_help_says_what_quiet_does(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "no progress bar and no summary" in out


def test_quiet_drops_the_summary_but_not_the_collisions(tmp_path, capsys):
    """--quiet: nothing on stdout; warnings and collisions still on stderr."""
    assert main(["run", "--out", str(tmp_path / "q"), "--t-final", "1", "--quiet",
                 "--no-plots"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["run", "--out", str(tmp_path / "v"), "--t-final", "1", "--no-plots"]) == 0
    assert "wrote" in capsys.readouterr().out


def test_run_on_a_core_install(tmp_path):
    """formation-sim run (with its figures) works when dask, pandas, tqdm, rosbags, ir-sim and
    imageio-ffmpeg cannot be imported; --bag then is refused in one line naming the extra."""
    blocker = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in {'dask', 'distributed', 'pandas', 'tqdm', 'rosbags',\n"
        "                                  'irsim', 'imageio_ffmpeg'}:\n"
        "            raise ImportError(f'blocked: {name}')\n"
        "sys.meta_path.insert(0, Block())\n"
        "from formation.cli import main\n"
        "raise SystemExit(main(sys.argv[1:]))\n")
    env = {**__import__("os").environ, "MPLBACKEND": "Agg"}
    out = tmp_path / "core"
    proc = subprocess.run([sys.executable, "-c", blocker, "run", "--out", str(out), "--t-final",
                           "1", "--quiet"], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert (out / "metrics.json").exists() and (out / "lyapunov.png").exists()
    proc = subprocess.run([sys.executable, "-c", blocker, "run", "--out", str(tmp_path / "bag"),
                           "--t-final", "1", "--quiet", "--bag"], capture_output=True, text=True,
                          env=env)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "pip install 'formation-tf[ros]'" in proc.stderr
    assert not (tmp_path / "bag").exists()


def test_graph_text_report(tmp_path, capsys):
    f = _paper_file(tmp_path)
    assert main(["graph", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Lemma 1 holds" in out and "qbar" in out
    assert np.get_printoptions()["precision"] == 8  # the report must not change numpy's globals


def test_graph_unrooted_exits_2_naming_robots(tmp_path, capsys):
    robot = ('\n[[robots]]\nname = "{}"\npose = [{}, 0.0, 0.0]\nzeta = 0.1\noffset = [0.0, 0.0]\n'
             'wheel_radius = 0.25\nhalf_axle = 0.75\nomega1 = 0.1\nomega2 = 1.0\ngamma = 1.0\n'
             'a_hat = [0.0, 0.0]\nd_hat = [0.0, 0.0]\n')
    f = _paper_file(tmp_path, replace=[('["r1", "r2", 1.0]', '["r2", "r1", 1.0], ["r3", "r4", 1.0]')],
                    append=robot.format("r3", 30.0) + robot.format("r4", 40.0))
    assert main(["graph", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "r3, r4" in err and "Assumption 2" in err and str(f) in err


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """``formation-sim run`` on the default scenario, full length (100 s, blocks engine)."""
    out = tmp_path_factory.mktemp("run")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "run", "--out", str(out),
                           "--quiet"], capture_output=True, text=True)
    return out, proc, time.monotonic() - t0


def _csv(out):
    with open(out / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    return {name: data[:, k] for k, name in enumerate(header)}, header


def test_run_writes_everything(cli_run):
    out, proc, elapsed = cli_run
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""  # --quiet, and no progress bar off a terminal
    for f in ("trajectory.csv", "metrics.json", "trajectories.png", "errors.png"):
        assert (out / f).stat().st_size > 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["engine"] == "blocks" and m["method"] == "LSODA"
    assert (m["rtol"], m["atol"], m["t_final"], m["t_reached"]) == (1e-8, 1e-10, 100.0, 100.0)
    assert m["complete"] is True and m["fault"] is None and m["obstacles"] == 2
    assert m["lemma1"]["holds"] is True and np.allclose(m["lemma1"]["P_used"], [[1, 0], [0, 0.5]])
    # LSODA takes at least one RHS evaluation per step, and the run is timed in seconds
    assert m["nfev"] >= m["steps"] >= 100
    assert 0 < m["wall_seconds"] < elapsed
    r2 = m["robots"]["r2"]
    for key in ("final_error", "rms_error", "offset_bound", "min_clearance_to_obstacles",
                "min_distance_to_other_robots", "max_abs_w_r", "max_abs_w_l"):
        assert key in r2
    assert r2["offset_bound"] == pytest.approx(2 ** 0.5 * 0.1)  # (21): sqrt(2) omega1
    assert len(r2["min_clearance_to_obstacles"]) == 2
    _, header = _csv(out)
    assert header[:7] == ["t", "r1.x", "r1.y", "r1.theta", "r1.zeta", "r1.w_r", "r1.w_l"]
    assert "r2.a_hat_x" in header and "r1.a_hat_x" not in header  # only estimating robots


# The paper's data, written out here rather than read from the library (README, "Results").
OFFSETS = {"r1": (2.0, 3.0), "r2": (3.0, -5.0)}
CENTRES = [(18.0, 6.2), (37.0, -2.4)]


def _errors(cols):
    """|s_i - s_r + q_i| from the CSV, with s_r(t) = (t, 10 sin 0.1 t) computed here."""
    t = cols["t"]
    sr = (t, 10.0 * np.sin(0.1 * t))
    return {n: np.hypot(cols[f"{n}.x"] - sr[0] + q[0], cols[f"{n}.y"] - sr[1] + q[1])
            for n, q in OFFSETS.items()}


def test_run_csv_gives_the_published_figures(cli_run):
    """The CLI's trajectory.csv, evaluated here, gives README's figures (to 1e-3)."""
    out, _, _ = cli_run
    cols, _ = _csv(out)
    t = cols["t"]
    np.testing.assert_allclose(t, np.arange(2001) * 0.05, atol=1e-9)
    dist = {(n, k): np.hypot(cols[f"{n}.x"] - c[0], cols[f"{n}.y"] - c[1]).min()
            for n in OFFSETS for k, c in enumerate(CENTRES)}
    assert dist["r1", 0] == pytest.approx(1.092, abs=1e-3)
    assert dist["r2", 1] == pytest.approx(1.088, abs=1e-3)
    assert min(dist.values()) > 0.5  # nobody inside an inner radius
    # the obstacles are behind both robots by t = 50 s: the late error is the
    # obstacle-free run's (README: 0.1000 and 0.2529)
    # the leader's columns hold the reference: s_r = (t, 10 sin 0.1 t), heading atan2(cos 0.1 t, 1)
    np.testing.assert_allclose(cols["leader.x"], t, atol=1e-8)
    np.testing.assert_allclose(cols["leader.y"], 10.0 * np.sin(0.1 * t), atol=1e-8)
    np.testing.assert_allclose(cols["leader.theta"], np.arctan2(np.cos(0.1 * t), 1.0), atol=1e-8)
    late = t >= 50.0
    errs = _errors(cols)
    assert errs["r1"][late].max() == pytest.approx(0.1000, abs=1e-3)
    assert errs["r2"][late].max() == pytest.approx(0.2529, abs=1e-3)


def test_run_metrics_agree_with_the_csv(cli_run):
    """metrics.json against the same quantities computed here from trajectory.csv."""
    out, _, _ = cli_run
    cols, _ = _csv(out)
    m = json.loads((out / "metrics.json").read_text())
    t, errs = cols["t"], _errors(cols)
    half = t >= 50.0
    rel = dict(rel=1e-7, abs=1e-8)  # the CSV keeps 10 significant digits
    for n in OFFSETS:
        r = m["robots"][n]
        assert r["final_error"] == pytest.approx(errs[n][-1], **rel)
        assert r["max_error_second_half"] == pytest.approx(errs[n][half].max(), **rel)
        assert r["rms_error"] == pytest.approx(np.sqrt(np.mean(errs[n] ** 2)), **rel)
        assert r["max_abs_w_r"] == pytest.approx(np.abs(cols[f"{n}.w_r"]).max(), **rel)
        assert r["max_abs_w_l"] == pytest.approx(np.abs(cols[f"{n}.w_l"]).max(), **rel)
        for k, c in enumerate(CENTRES):
            d = np.hypot(cols[f"{n}.x"] - c[0], cols[f"{n}.y"] - c[1])
            got = r["min_clearance_to_obstacles"][k]
            assert got["obstacle"] == k
            assert got["min_distance_to_center"] == pytest.approx(d.min(), **rel)
            assert got["t_at_min"] == pytest.approx(t[np.argmin(d)], abs=1e-9)
    other = np.hypot(cols["r1.x"] - cols["r2.x"], cols["r1.y"] - cols["r2.y"]).min()
    for n in OFFSETS:
        assert m["robots"][n]["min_distance_to_other_robots"] == pytest.approx(other, **rel)


def test_run_trajectory_matches_the_fused_engine(cli_run):
    """Every CSV column (blocks engine, through the CLI) against the same signal of the
    other engine, run here through ``simulate``: catches a column written under the
    wrong name or from the wrong run. The engines agree to ~1e-5 of each signal's
    scale at these tolerances (wheel speeds reach ~1e3 rad/s in the first seconds)."""
    out, _, _ = cli_run
    cols, header = _csv(out)
    res = simulate(build_system("fused", scenario=default_scenario()), 100.0)
    assert res.complete and res.engine == "fused"
    np.testing.assert_allclose(cols["t"], res.t, atol=1e-9)
    for col in header[1:]:
        name, sig = col.split(".")
        label = {"x": "ref_sr_x", "y": "ref_sr_y", "theta": "ref_theta_r"}[sig] if name == "leader" \
            else f"{name}_{sig}"
        ref = res.signal(label)
        scale = max(1.0, float(np.abs(ref).max()))
        np.testing.assert_allclose(cols[col], ref, rtol=0, atol=3e-5 * scale, err_msg=col)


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


def test_verbose_without_irsim_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "--verbose", "--out", str(out), "--t-final", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--verbose" in err and "--plant irsim" in err
    assert not out.exists()


def test_pairwise_distances_only_on_request_and_for_small_n(tmp_path, capsys):
    """metrics.json holds each robot's nearest robot; the N^2 table only with
    --pairwise-distances, which is refused above PAIRWISE_MAX_ROBOTS (nothing written)."""
    from formation.metrics import PAIRWISE_MAX_ROBOTS
    from graphs.writer import write_scenario

    assert main(["run", "--out", str(tmp_path / "a"), "--t-final", "1", "--quiet",
                 "--no-plots"]) == 0
    plain = json.loads((tmp_path / "a" / "metrics.json").read_text())["robots"]
    assert "min_distance_to_each_robot" not in plain["r1"] and plain["r1"]["nearest_robot"] == "r2"
    assert main(["run", "--out", str(tmp_path / "b"), "--t-final", "1", "--quiet",
                 "--no-plots", "--pairwise-distances"]) == 0
    full = json.loads((tmp_path / "b" / "metrics.json").read_text())["robots"]
    assert full["r1"]["min_distance_to_each_robot"] == {
        "r2": pytest.approx(plain["r1"]["min_distance_to_other_robots"], rel=1e-12)}
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    from benchmarks.cases import grid_scenario

    big = tmp_path / "big.toml"
    write_scenario(grid_scenario(PAIRWISE_MAX_ROBOTS + 1, "chain", 0, 1.0)[1], str(big))
    capsys.readouterr()
    out = tmp_path / "c"
    assert main(["run", str(big), "--out", str(out), "--quiet", "--pairwise-distances"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--pairwise-distances" in err and str(big) in err
    assert not out.exists()
