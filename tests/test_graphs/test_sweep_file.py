"""Sweep files (graphs/sweep_file.py): addressing, expansion, random draws, refusals.

The expected documents are built here by hand from the base (dict surgery written
out in each test), not by the module's own path walker; the draws are checked
against numpy's generator as the module's docstring specifies it.
"""

import copy
import importlib.resources
import itertools
import tomllib

import numpy as np
import pytest

from graphs.scenario import ScenarioError, parse_scenario
from graphs.sweep_file import (MAX_RUNS, canonical_path, expand_sweep, parse_path, parse_sweep,
                               read_sweep, set_path)
from graphs.writer import dumps, scenario_toml

PAPER = tomllib.loads(importlib.resources.files("graphs").joinpath("scenarios", "paper.toml")
                      .read_text())


def _base(t_final=2.0):
    doc = copy.deepcopy(PAPER)
    doc["simulation"]["t_final"] = t_final
    return doc


def _sweep(tmp_path, body, base=None, name="sweep.toml"):
    """Write base.toml and a sweep file whose base is it; return the sweep file's path."""
    (tmp_path / "base.toml").write_text(dumps(_base() if base is None else base))
    path = tmp_path / name
    path.write_text('base = "base.toml"\n' + body)
    return path


# --------------------------------------------------------------------------- paths


@pytest.mark.parametrize("key, steps", [
    ("gains.k1", (("key", "gains"), ("key", "k1"))),
    ("robots.r2.gamma", (("key", "robots"), ("key", "r2"), ("key", "gamma"))),
    ("obstacles[1].center[0]", (("key", "obstacles"), ("index", 1), ("key", "center"),
                                ("index", 0))),
    ("graph.edges", (("key", "graph"), ("key", "edges"))),
])
def test_parse_path(key, steps):
    assert parse_path(key) == steps


@pytest.mark.parametrize("key", ["", "gains.", ".k1", "gains..k1", "robots[-1].pose", "a b",
                                 "robots[x]", "obstacles[0]center", "1abc"])
def test_parse_path_refuses(key):
    with pytest.raises(ValueError, match="not a dotted path"):
        parse_path(key)


def test_set_path_by_name_index_and_new_tables():
    doc = _base()
    assert set_path(doc, "robots.r2.gamma", 3.5) == "robots[1].gamma"
    assert set_path(doc, "robots[0].pose[2]", 0.25) == "robots[0].pose[2]"
    assert set_path(doc, "obstacles[1].center", [30.0, 1.0]) == "obstacles[1].center"
    assert set_path(doc, "control.rate", 50.0) == "control.rate"
    assert set_path(doc, "robots.r1.max_wheel_speed", 20.0) == "robots[0].max_wheel_speed"
    expected = _base()
    expected["robots"][1]["gamma"] = 3.5
    expected["robots"][0]["pose"][2] = 0.25
    expected["obstacles"][1]["center"] = [30.0, 1.0]
    expected["control"] = {"rate": 50.0}
    expected["robots"][0]["max_wheel_speed"] = 20.0
    assert doc == expected


def test_set_path_copies_the_value():
    doc, edges = _base(), [["leader", "r1"], ["leader", "r2"]]
    set_path(doc, "graph.edges", edges)
    edges[0][0] = "changed"
    assert doc["graph"]["edges"] == [["leader", "r1"], ["leader", "r2"]]


@pytest.mark.parametrize("key, reason", [
    ("robots.r9.gamma", "no entry named 'r9' in robots (names: r1, r2)"),
    ("obstacles[2].center", "index 2 out of range: obstacles has 2 entries"),
    ("robots.r1.pose[3]", "index 3 out of range: robots[0].pose has 3 entries"),
    ("gains.k1.x", "gains.k1 is float, not a table"),
    ("gains[0]", "gains is a table, not a list"),
    ("obstacles.first.center", "obstacles is a list without names"),
    ("robots.r1.max_wheel_speed[0]", "robots[0].max_wheel_speed does not exist"),
])
def test_set_path_refuses(key, reason):
    doc = _base()
    with pytest.raises(ValueError) as exc:
        set_path(doc, key, 1.0)
    assert reason in str(exc.value)


def test_canonical_path_leaves_the_document_alone():
    doc = _base()
    before = copy.deepcopy(doc)
    assert canonical_path(doc, "noise.pose_std") == "noise.pose_std"
    assert canonical_path(doc, "robots.r2.pose[1]") == "robots[1].pose[1]"
    assert doc == before  # no [noise] table was created


# --------------------------------------------------------------------------- expansion


def test_grid_is_the_cartesian_product_in_file_order(tmp_path):
    path = _sweep(tmp_path, """
[set]
"simulation.output_step" = 0.5
[grid]
"gains.k1" = [1.0, 2.0, 4.0]
"robots.r2.gamma" = [1.0, 4.0]
"obstacles[0].center" = [[18.0, 6.2], [18.0, 5.0]]
""")
    runs = expand_sweep(read_sweep(path))
    k1s, gammas, centers = [1.0, 2.0, 4.0], [1.0, 4.0], [[18.0, 6.2], [18.0, 5.0]]
    assert len(runs) == 12 and [r.run for r in runs] == list(range(12))
    for r, (k1, g, c) in zip(runs, itertools.product(k1s, gammas, centers)):
        assert r.values == {"gains.k1": k1, "robots.r2.gamma": g, "obstacles[0].center": c}
        doc = _base()
        doc["simulation"]["output_step"] = 0.5
        doc["gains"]["k1"] = k1
        doc["robots"][1]["gamma"] = g
        doc["obstacles"][0]["center"] = c
        assert r.document == doc
        assert r.scenario == parse_scenario(doc, source=r.scenario.source)
        assert r.scenario.source == f"{path} (run {r.run})"
        assert r.scenario.k1 == k1 and r.scenario.robot("r2").gamma == g
        assert r.scenario.obstacles[0].center == tuple(c)


def test_topologies_are_swept_as_edge_lists(tmp_path):
    chain = [["leader", "r1"], ["r1", "r2"]]
    star = [["leader", "r1"], ["leader", "r2"]]
    cycle = [["leader", "r1"], ["r1", "r2"], ["r2", "r1", 0.5]]
    path = _sweep(tmp_path, '[grid]\n"graph.edges" = ' + _toml_list([chain, star, cycle]) + "\n")
    runs = expand_sweep(read_sweep(path))
    assert [sorted(e[:2] for e in r.scenario.edges) for r in runs] == [
        [("leader", "r1"), ("r1", "r2")], [("leader", "r1"), ("leader", "r2")],
        [("leader", "r1"), ("r1", "r2"), ("r2", "r1")]]
    assert dict(((u, v), w) for u, v, w in runs[2].scenario.edges)[("r2", "r1")] == 0.5


def _toml_list(v):
    return dumps({"x": v}).split("=", 1)[1].strip()


def test_shipped_text_is_the_scenario(tmp_path):
    """What a worker receives (scenario_toml) reads back as the same scenario."""
    path = _sweep(tmp_path, """
[grid]
"control.rate" = [20.0, 50.0]
"robots.r1.max_wheel_speed" = [10.0]
"safety.avoidance" = ["field", "none"]
""")
    for r in expand_sweep(read_sweep(path)):
        back = parse_scenario(tomllib.loads(scenario_toml(r.scenario)), source=r.scenario.source)
        assert back == r.scenario and back.control.rate == r.values["control.rate"]


def test_set_applies_before_random_refines_it(tmp_path):
    path = _sweep(tmp_path, """
[set]
"robots.r1.pose" = [2.0, 2.0, 0.0]
[random]
samples = 3
seed = 5
"robots.r1.pose[2]" = { uniform = [-0.5, 0.5] }
""")
    runs = expand_sweep(read_sweep(path))
    draws = np.random.default_rng(5).uniform(-0.5, 0.5, 3)
    assert [r.scenario.robot("r1").pose for r in runs] == [(2.0, 2.0, float(d)) for d in draws]


def test_seed_reproduces_the_draws_and_grid_points_share_them(tmp_path):
    body = """
[grid]
"gains.k1" = [1.0, 3.0]
[random]
samples = 4
seed = {seed}
"robots.r1.pose[2]" = {{ uniform = [0.0, 6.2832] }}
"robots.r2.pose[0]" = {{ normal = [1.0, 0.2] }}
"""
    a = expand_sweep(read_sweep(_sweep(tmp_path, body.format(seed=7), name="a.toml")))
    b = expand_sweep(read_sweep(_sweep(tmp_path, body.format(seed=7), name="b.toml")))
    c = expand_sweep(read_sweep(_sweep(tmp_path, body.format(seed=8), name="c.toml")))
    assert [r.values for r in a] == [r.values for r in b]
    assert [r.values for r in a] != [r.values for r in c]
    rng = np.random.default_rng(7)  # key by key, in file order (the module's docstring)
    heading, x = rng.uniform(0.0, 6.2832, 4), rng.normal(1.0, 0.2, 4)
    assert len(a) == 8
    for r in a:
        j = r.run % 4
        assert r.values == {"gains.k1": [1.0, 3.0][r.run // 4],
                            "robots.r1.pose[2]": heading[j], "robots.r2.pose[0]": x[j]}
        assert r.scenario.robot("r1").pose[2] == heading[j]
        assert r.scenario.robot("r2").pose[0] == x[j]


def test_default_base_and_no_grid(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('base = "default"\n[set]\n"simulation.t_final" = 3.0\n')
    runs = expand_sweep(read_sweep(path))
    assert len(runs) == 1 and runs[0].values == {}
    doc = copy.deepcopy(PAPER)
    doc["simulation"]["t_final"] = 3.0
    assert runs[0].scenario == parse_scenario(doc, source=runs[0].scenario.source)


def test_text_with_base_dir(tmp_path):
    (tmp_path / "base.toml").write_text(dumps(_base()))
    sw = parse_sweep('base = "base.toml"\n[grid]\n"gains.k2" = [1.0, 5.0]\n', base_dir=tmp_path)
    assert [r.scenario.k2 for r in expand_sweep(sw)] == [1.0, 5.0]
    assert sw.base_path == str(tmp_path / "base.toml") and sw.n_runs == 2


# --------------------------------------------------------------------------- refusals


REFUSALS = [
    # (sweep body after the base line, the key named, words of the reason)
    ("[grid]\n\"gains.k3\" = [1.0]\n", "[grid] gains.k3 = 1.0 (run 0)", "unknown key"),
    ("[grid]\n\"gains.k1\" = [1.0, -2.0]\n", "[grid] gains.k1 = -2.0 (run 1)", "must be > 0, got -2"),
    ("[grid]\n\"robots.r2.omega2\" = [1.0, 2.0]\n", "[grid] robots.r2.omega2 = 2.0 (run 1)",
     "must be < 1.5708, got 2"),
    ("[grid]\n\"robots.r9.gamma\" = [1.0]\n", "[grid] robots.r9.gamma", "no entry named 'r9'"),
    ("[grid]\n\"obstacles[5].center\" = [[1.0, 1.0]]\n", "[grid] obstacles[5].center",
     "out of range"),
    ("[grid]\n\"gains.k1\" = 2.0\n", "[grid] gains.k1", "must be a non-empty list"),
    ("[grid]\n\"gains.k1\" = []\n", "[grid] gains.k1", "must be a non-empty list"),
    ("[grid]\ngains.k1 = [1.0]\n", "[grid] gains", "quote a dotted key"),
    ("[set]\ngains.k1 = 1.0\n", "[set] gains", "quote a dotted key"),
    ("[set]\n\"simulation.method\" = \"Euler\"\n", "[set] simulation.method = 'Euler' (run 0)",
     "must be one of LSODA"),
    ("[grid]\n\"robots.r1.gamma\" = [1.0]\n\"robots[0].gamma\" = [2.0]\n", "[grid] robots[0].gamma",
     "the same place as [grid] robots.r1.gamma"),
    ("[grid]\n\"graph.edges\" = [[[\"leader\", \"r1\"]]]\n",
     "[grid] graph.edges = [['leader', 'r1']] (run 0)", "robots not reachable from leader"),
    ("[grid]\n\"simulation.t_final\" = [0.01]\n", "[grid] simulation.t_final = 0.01 (run 0)",
     "simulation.output_step: must be <= t_final"),
    ("[grid]\n\"obstacles[0].center\" = [[1.0, 1.1]]\n", "[grid] obstacles[0].center = [1.0, 1.1]",
     "robots[0].pose: transformed start point"),
    ("[random]\nsamples = 3\n\"gains.k1\" = { uniform = [1.0, 2.0] }\n", "random.seed",
     "missing required key"),
    ("[random]\nsamples = 0\nseed = 1\n\"gains.k1\" = { uniform = [1.0, 2.0] }\n",
     "random.samples", "must be an integer >= 1, got 0"),
    ("[random]\nsamples = 2\nseed = 1.5\n\"gains.k1\" = { uniform = [1.0, 2.0] }\n",
     "random.seed", "must be an integer >= 0, got 1.5"),
    ("[random]\nsamples = 2\nseed = 1\n", "random", "no key to draw"),
    ("[random]\nsamples = 2\nseed = 1\n\"gains.k1\" = { gamma = [1.0, 2.0] }\n",
     "[random] gains.k1", "must be { uniform"),
    ("[random]\nsamples = 2\nseed = 1\n\"gains.k1\" = { uniform = [2.0, 1.0] }\n",
     "[random] gains.k1", "low < high"),
    ("[random]\nsamples = 2\nseed = 1\n\"gains.k1\" = { normal = [2.0, 0.0] }\n",
     "[random] gains.k1", "standard deviation > 0"),
    ("[random]\nsamples = 2\nseed = 1\n\"gains.k1\" = { normal = [2.0, \"x\"] }\n",
     "[random] gains.k1", "two finite numbers"),
    ("[random]\nsamples = 2\nseed = 1\n\"gains.k1\" = { uniform = [1, " + "9" * 400 + "] }\n",
     "[random] gains.k1", "two finite numbers"),
    ("[random]\nsamples = 2\nseed = 1\n\"gains.k1\" = { uniform = [1.0, inf] }\n",
     "[random] gains.k1", "two finite numbers"),
    ("[random]\nsamples = 4\nseed = 1\n\"gains.k1\" = { normal = [0.0, 1.0] }\n",
     "[random] gains.k1 = ", "must be > 0"),  # a draw <= 0 (the next test)
    ("[grids]\n\"gains.k1\" = [1.0]\n", "grids", "unknown key (allowed: base, description"),
    ("[grids]\n\"gains.k1\" = [1.0]\n", "grids", "; did you mean `grid`?"),
    ("[grid]\n\"gains.k_1\" = [1.0]\n", "[grid] gains.k_1 = 1.0 (run 0)", "did you mean `k1`?"),
    ("[grid]\n\"gains.k1\" = [1.0, 2.0]\n\"gains.k2\" = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, "
     "9.0, 10.0]\n[random]\nsamples = 10000\nseed = 1\n\"robots.r1.zeta\" = { normal = [0.0, 1.0] }\n",
     "random.samples", f"more than {MAX_RUNS}"),
]


@pytest.mark.parametrize("body, key, reason", REFUSALS, ids=[f"{k} {r}"[:40] for _, k, r in REFUSALS])
def test_refusals_name_the_file_the_key_the_value_and_the_reason(tmp_path, body, key, reason):
    path = _sweep(tmp_path, body)
    with pytest.raises(ScenarioError) as exc:
        read_sweep(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: {key}"), msg
    assert reason in msg, msg


def test_normal_draws_can_be_refused_and_the_seed_decides(tmp_path):
    """The refusal above comes from a real draw: seed 1, four draws of N(0, 1), one <= 0."""
    draws = np.random.default_rng(1).normal(0.0, 1.0, 4)
    assert np.any(draws <= 0)
    path = _sweep(tmp_path, "[random]\nsamples = 4\nseed = 1\n\"gains.k1\" = { normal = [0.0, 1.0] }\n")
    with pytest.raises(ScenarioError) as exc:
        read_sweep(path)
    bad = np.flatnonzero(draws <= 0)
    where = f"run {bad[0]}" if bad.size == 1 else "runs " + ", ".join(map(str, bad))
    assert f"[random] gains.k1 = {float(draws[bad[0]])!r} ({where}): must be > 0" in str(exc.value)


def test_refusal_lists_the_runs_with_the_bad_value(tmp_path):
    path = _sweep(tmp_path, "[grid]\n\"robots.r2.gamma\" = [-1.0, 2.0]\n\"gains.k1\" = [1.0, 2.0]\n")
    with pytest.raises(ScenarioError, match=r"\[grid\] robots.r2.gamma = -1.0 \(runs 0, 1\): "):
        read_sweep(path)


@pytest.mark.parametrize("text, key, reason", [
    ("[grid]\n", "base", "missing required key"),
    ('base = 3\n', "base", "must be a scenario path"),
    ('base = "nowhere.toml"\n', "(file)", "no such file"),
    ('base = "default"\ntitle = 1\n', "title", "must be a string"),
    ('base = "default"\ngrid = 1\n', "grid", "must be a table"),
    ('base = "default"\n[grid\n', "(toml)", "invalid TOML"),
])
def test_file_level_refusals(tmp_path, text, key, reason):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        read_sweep(path)
    msg = str(exc.value)
    assert "\n" not in msg and f": {key}: " in msg and reason in msg, msg
    src = str(tmp_path / "nowhere.toml") if "nowhere" in text else str(path)
    assert msg.startswith(src), msg


def test_a_bad_base_is_refused_naming_the_base(tmp_path):
    base = _base()
    base["gains"]["k1"] = -1.0
    path = _sweep(tmp_path, "[grid]\n\"gains.k1\" = [1.0]\n", base=base)
    with pytest.raises(ScenarioError) as exc:
        read_sweep(path)
    assert str(exc.value).startswith(f"{tmp_path / 'base.toml'}: gains.k1: must be > 0")


def test_the_readme_example_is_a_valid_sweep():
    """README, "Sweeps": its example file (on the built-in default) expands as it says."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = readme.split("## Sweeps", 1)[1].split("```toml", 1)[1].split("```", 1)[0]
    assert 'base = "paper.toml"' in block
    sweep = parse_sweep(block.replace('base = "paper.toml"', 'base = "default"'))
    runs = expand_sweep(sweep)
    assert len(runs) == 3 * 2 * 2 * 2 * 20  # the grid's four keys, 20 draws per point
    assert runs[0].scenario.simulation.t_final == 40.0
    assert {len(r.scenario.edges) for r in runs} == {2}
    assert {r.scenario.robot("r2").gamma for r in runs} == {1.0, 4.0}
