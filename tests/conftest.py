"""Shared helpers: small scenarios built from dicts (through the real reader)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import importlib.resources  # noqa: E402
import tomllib  # noqa: E402

from hypothesis import HealthCheck, settings  # noqa: E402

from graphs.scenario import parse_scenario  # noqa: E402

# CI runs the same examples every time (a red CI must be reproducible);
# local runs explore new ones, and replay earlier local failures from the
# .hypothesis database.
#
# The "ci" profile (derandomized) is loaded only when the environment variable
# CI is "true" or "1" (any case, surrounding blanks ignored), which is what CI
# services set (GitHub Actions, GitLab CI, ...: CI=true). Anything else (CI
# unset, empty, "false", "0", ...) loads "dev", which explores.
#
# Both profiles are built on Hypothesis' own profiles, not on the current default:
# Hypothesis itself loads its derandomized "ci" profile whenever CI is set at all,
# so a "dev" profile derived from the current default would inherit that.
CI_TRUE = ("true", "1")


def hypothesis_profile(environ=None):
    """The Hypothesis profile for ``environ`` (default os.environ): "ci" iff CI is true/1."""
    environ = os.environ if environ is None else environ
    return "ci" if environ.get("CI", "").strip().lower() in CI_TRUE else "dev"


# Hypothesis >= 6.116 registers "ci" itself; the same settings, spelled out, for older ones
_HYPOTHESIS_CI = settings(derandomize=True, deadline=None, database=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
_HYPOTHESIS_DEFAULT = settings.get_profile("default")  # random, 200 ms deadline, database
settings.register_profile("ci", _HYPOTHESIS_CI, derandomize=True, print_blob=True)
settings.register_profile("dev", _HYPOTHESIS_DEFAULT, derandomize=False, print_blob=True)
settings.load_profile(hypothesis_profile())


def robot(name, pose, offset, **kw):
    """A [[robots]] table with the paper's robot and transverse-function values."""
    d = dict(name=name, pose=list(pose), offset=list(offset), wheel_radius=0.25,
             half_axle=0.75, omega1=0.1, omega2=1.0, zeta=0.1)
    d.update(kw)
    return d


def scenario(robots, edges, rho=("t", "sin(0.1*t)"), a=(1.0, 10.0), d=(0.0, 0.0),
             t_final=60.0, output_step=0.1, rtol=1e-7, atol=1e-9, obstacles=(), k1=2.0, k2=2.0,
             method="LSODA", P="auto"):
    """A validated Scenario from Python values (the same path as a TOML file)."""
    return parse_scenario({
        "simulation": {"t_final": t_final, "output_step": output_step, "rtol": rtol,
                       "atol": atol, "method": method},
        "gains": {"k1": k1, "k2": k2, "P": P},
        "reference": {"rho": list(rho), "a": list(a), "d": list(d)},
        "graph": {"leader": "leader", "edges": [list(e) for e in edges]},
        "robots": list(robots),
        "obstacles": list(obstacles),
    }, source="test-scenario")

# tests/data/record_pre_redesign.py records reference data with the old code; never import it
collect_ignore = ["data"]


#: The built-in default scenario as a TOML document (a dict).
BASE = tomllib.loads(importlib.resources.files("graphs").joinpath("scenarios", "paper.toml")
                     .read_text())

# The library's TOML writer (graphs.writer): the refusal tests, the fuzz and the
# fault tests write scenario files with it.
from graphs.writer import dumps as toml_dumps  # noqa: E402,F401


# --------------------------------------------------------------------------- refusal harness
# The refusal tests (tests/test_graphs/test_scenario_refusals.py, test_scenario_real_robots.py):
# a bad scenario file, and an output folder that a refused run must leave as it was.


def write_scenario_file(tmp_path, doc, name="bad.toml"):
    """Write ``doc`` as TOML; check the file says what ``doc`` means (as text: nan != nan)."""
    import tomllib

    path = tmp_path / name
    path.write_text(toml_dumps(doc), encoding="utf-8")
    assert toml_dumps(tomllib.loads(path.read_text())) == toml_dumps(doc)
    return path


def sentinel_out(tmp_path, name="out"):
    """An existing output folder holding one file, SENTINEL."""
    out = tmp_path / name
    out.mkdir()
    (out / "SENTINEL").write_text("keep me\n")
    return out


def assert_untouched(out):
    """Nothing was written into ``out`` (from :func:`sentinel_out`)."""
    assert sorted(os.listdir(out)) == ["SENTINEL"]
    assert (out / "SENTINEL").read_text() == "keep me\n"


def assert_robot_outputs_agree(a, b, rel=1e-9):
    """Every robot output (labels starting with "r") of run ``a`` equal to run ``b``'s, to
    ``rel`` times max(1, the largest |value| of b's signal)."""
    import numpy as np

    for lbl in b.response.output_labels:
        if lbl.startswith("r"):
            ref = b.signal(lbl)
            np.testing.assert_allclose(a.signal(lbl), ref, rtol=0,
                                       atol=rel * max(1.0, np.abs(ref).max()), err_msg=lbl)
