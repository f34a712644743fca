"""Packaging: the core runs without the optional extras, and pytest runs however it is called.

The extras are hidden from a fresh interpreter by a meta-path finder that refuses to import
them (and records every attempt), so these tests need no second virtual environment: the
core's ``formation-sim run`` must work, and never even try to import them, and a verb that
needs one is refused in one line naming the ``pip install`` to run.
"""

import json
import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXTRAS = ("dask", "distributed", "pandas", "tqdm", "rosbags", "rclpy", "geometry_msgs", "nav_msgs",
          "foxglove")

# Runs `formation.cli.main(argv)` with EXTRAS unimportable; prints the exit code and the
# extras something tried to import, as JSON, on the last line of stdout.
WRAPPER = textwrap.dedent("""
    import json, sys

    BLOCKED = set(json.loads(sys.argv[1]))
    tried = []

    class Blocker:
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                tried.append(name)
                raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, Blocker())
    from formation.cli import main

    code = main(json.loads(sys.argv[2]))
    print(json.dumps({"code": code, "tried": tried}))
""")


def _core_only(argv, cwd):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-c", WRAPPER, json.dumps(EXTRAS), json.dumps(argv)],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def test_the_blocker_blocks(tmp_path):
    """The harness itself: an extra the wrapper blocks cannot be imported by the code it runs."""
    code = WRAPPER.replace("from formation.cli import main", "import pandas  # noqa")
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(EXTRAS), "[]"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "No module named 'pandas' (blocked)" in proc.stderr


def test_core_run_works_without_the_extras_and_never_imports_them(tmp_path):
    out = tmp_path / "run"
    res, err = _core_only(["run", "--t-final", "2", "--no-plots", "--quiet", "--out", str(out)],
                          tmp_path)
    assert res == {"code": 0, "tried": []}, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is True and set(metrics["robots"]) == {"r1", "r2"}


def test_sweep_without_its_extra_is_refused_in_one_line(tmp_path):
    (tmp_path / "s.toml").write_text('base = "default"\n[grid]\n"gains.k1" = [1.0, 2.0]\n')
    out = tmp_path / "out"
    res, err = _core_only(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--quiet"],
                          tmp_path)
    assert res["code"] == 2 and res["tried"], (res, err)
    assert err.splitlines() == ["formation-sim: formation-sim sweep needs the [sweep] extra: "
                                "pip install 'formation-tf[sweep]'"], err
    assert not out.exists()


def test_a_bag_without_its_extra_is_refused_in_one_line(tmp_path):
    out = tmp_path / "run"
    res, err = _core_only(["run", "--t-final", "1", "--no-plots", "--quiet", "--bag", "--out",
                           str(out)], tmp_path)
    assert res["code"] == 2 and [t.partition(".")[0] for t in res["tried"]] == ["rosbags"]
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("formation-sim: "), err
    assert lines[0].endswith("needs the [ros] extra: pip install 'formation-tf[ros]'"), err


def test_pyproject_keeps_the_extras_out_of_the_core():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {d.split(">")[0].split("<")[0].split("[")[0] for d in project["dependencies"]}
    assert core == {"control", "numpy", "scipy", "networkx", "matplotlib", "numba"}
    extras = project["optional-dependencies"]
    named = {k: {d.split(">")[0].split("<")[0].split("[")[0] for d in v} for k, v in extras.items()}
    assert named["sweep"] == {"dask", "pandas", "tqdm"}
    assert named["ros"] == {"rosbags", "ros-rclpy", "ros-geometry-msgs", "ros-nav-msgs"}
    assert named["live"] == {"foxglove-sdk"}
    assert {"test", "sweep", "ros", "irsim", "video", "live"} <= set(named)


def test_the_lower_bounds_file_pins_every_lower_bound():
    """constraints/lower-bounds.txt (make test-lower) pins each ``>=`` bound of pyproject.toml."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"] + [d for v in project["optional-dependencies"].values() for d in v]
    pins = {}
    for line in (ROOT / "constraints" / "lower-bounds.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[name.strip()] = version.strip()
    for d in deps:
        name = d.split(">=")[0].split("[")[0].strip()
        low = d.split(">=")[1].split(",")[0].split(";")[0].strip()
        assert name in pins, name
        assert pins[name] in (low, low + ".0"), (name, pins[name], low)
    assert pins["distributed"] == pins["dask"]  # dask[distributed] pins both


@pytest.mark.parametrize("how", ["console script from the root", "python -m from elsewhere"])
def test_plain_pytest_runs_a_test_file(tmp_path, how):
    """tests/test_graphs/ cannot shadow the graphs package, however pytest is started."""
    target = "tests/test_graphs/test_parameters.py"
    if how.startswith("console"):
        cmd, cwd = [str(Path(sys.executable).with_name("pytest")), target], ROOT
    else:
        cmd, cwd = [sys.executable, "-m", "pytest", str(ROOT / target)], tmp_path
    proc = subprocess.run([*cmd, "-q", "-p", "no:cacheprovider"], cwd=cwd, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert " passed" in proc.stdout and "error" not in proc.stdout.lower(), proc.stdout


def test_pytest_on_the_checkout_from_elsewhere_collects_the_suite_and_nothing_else(tmp_path):
    """`python -m pytest ROOT` from another folder collects what plain `pytest` does (the
    testpaths), not benchmarks/ (whose modules import `benchmarks.*`: a collection error)."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p",
                           "no:cacheprovider", str(ROOT)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr
    ids = [line for line in proc.stdout.splitlines() if "::" in line]
    testpaths = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"][
        "ini_options"]["testpaths"]
    assert ids and {Path(i.split("::")[0]).parts[0] for i in ids} == set(testpaths)


def test_make_test_and_make_test_lower_install_every_extra():
    """README: `make test` installs every extra, and `make test-lower` installs them all on
    constraints/lower-bounds.txt (which pins every extra's lower bound)."""
    import re

    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"])
    make = (ROOT / "Makefile").read_text().replace("\\\n", " ")
    installs = {}
    for target, body in re.findall(r"^(\S+):[^\n]*\n((?:\t[^\n]*\n)+)", make, re.M):
        found = re.findall(r"pip install [^\n]*?-e '\.\[([^\]]*)\]'", body)
        if found:
            installs[target] = set(found[0].split(","))
    assert installs["test-lower"] == extras, installs
    assert installs["$(VENV)/.installed-test"] == extras, installs
