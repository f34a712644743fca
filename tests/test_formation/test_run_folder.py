"""scenario.toml in every run folder, and reading run folders back (formation.run_folder)."""

import json
import tomllib

import numpy as np
import pytest

from formation.cli import main
from formation.run_folder import read_run
from graphs.scenario import ScenarioError, default_scenario, load_scenario


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "--out", str(out), "--t-final", "2", "--no-obstacles", "--quiet",
                 "--no-plots"]) == 0
    return out


def test_scenario_toml_is_the_scenario_as_run(run_dir):
    """Defaults and overrides resolved: --t-final 2 and --no-obstacles are in the file."""
    sc = load_scenario(run_dir / "scenario.toml")
    assert sc.simulation.t_final == 2.0 and sc.obstacles == ()
    want = default_scenario().with_simulation(t_final=2.0).without_obstacles()
    assert sc.replace(source=want.source) == want
    assert not list(run_dir.glob("*.png"))  # --no-plots


def test_scenario_toml_reruns_to_the_same_trajectory(run_dir, tmp_path):
    assert main(["run", str(run_dir / "scenario.toml"), "--out", str(tmp_path), "--quiet",
                 "--no-plots"]) == 0
    a = np.loadtxt(run_dir / "trajectory.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(a, b)
    assert tomllib.loads((tmp_path / "scenario.toml").read_text()) == \
        tomllib.loads((run_dir / "scenario.toml").read_text())


def test_read_run(run_dir):
    run = read_run(run_dir)
    assert run.robots == ("r1", "r2") and run.leader == "leader"
    np.testing.assert_allclose(run.time, np.arange(41) * 0.05, atol=1e-12)
    np.testing.assert_allclose(run.column("leader", "y"), 10 * np.sin(0.1 * run.time), atol=1e-8)
    assert run.has("r2", "a_hat_x") and not run.has("r1", "a_hat_x")
    assert run.metrics == json.loads((run_dir / "metrics.json").read_text())


@pytest.mark.parametrize("missing", ["trajectory.csv", "metrics.json", "scenario.toml"])
def test_incomplete_run_folder_is_refused(run_dir, tmp_path, missing):
    for f in ("trajectory.csv", "metrics.json", "scenario.toml"):
        if f != missing:
            (tmp_path / f).write_bytes((run_dir / f).read_bytes())
    with pytest.raises(ScenarioError) as exc:
        read_run(tmp_path)
    msg = str(exc.value)
    assert "\n" not in msg and missing in msg and str(tmp_path) in msg


def test_not_a_folder_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match="no such folder"):
        read_run(tmp_path / "nope")
