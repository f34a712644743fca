"""A scenario built in Python is checked exactly as a file is (graphs/scenario.py).

Each refusal is made twice: once as a file would say it (a mutated document through
``parse_scenario``), once as Python would (``Scenario.replace`` with specs), and the two
``ScenarioError`` lines must be the same. ``scenario_for`` is checked against the
hand-written helper notebook 02 used before it was part of the API.
"""

import ast
import dataclasses
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

import graphs
from blocks.expressions import Expression
from blocks.reference import basis
from graphs import (ControlSpec, NoiseSpec, ObstacleSpec, ReferenceSpec, RobotSpec, SafetySpec,
                    Scenario, ScenarioError, SimulationSpec, default_scenario, parse_scenario,
                    scenario_for)

ROOT = Path(__file__).resolve().parents[2]
SC = default_scenario()


def _refused(doc, source):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(doc, source=source)
    return exc.value


def _from_file(mutate):
    doc = SC.to_document()
    mutate(doc)
    return _refused(doc, SC.source)


def _from_python(build):
    with pytest.raises(ScenarioError) as exc:
        build()
    return exc.value


def _robot(i, **changes):
    robots = list(SC.robots)
    robots[i] = dataclasses.replace(robots[i], **changes)
    return SC.replace(robots=tuple(robots))


def _obstacle(i, **changes):
    obstacles = list(SC.obstacles)
    obstacles[i] = dataclasses.replace(obstacles[i], **changes)
    return SC.replace(obstacles=tuple(obstacles))


def _table(name, spec, **changes):
    return SC.replace(**{name: dataclasses.replace(getattr(SC, name), **changes)})


def _set(*path, value):
    def mutate(doc):
        node = doc
        for p in path[:-1]:
            node = node.setdefault(p, {}) if isinstance(node, dict) else node[p]
        node[path[-1]] = value
    return mutate


# (file mutation, the same in Python, the key both must name)
SAME = [
    (_set("gains", "k2", value=-2.0), lambda: SC.replace(k2=-2.0), "gains.k2"),
    (_set("gains", "k1", value="2"), lambda: SC.replace(k1="2"), "gains.k1"),
    (_set("gains", "P", value="best"), lambda: SC.replace(P="best"), "gains.P"),
    (_set("simulation", "t_final", value=0.0),
     lambda: SC.with_simulation(t_final=0.0), "simulation.t_final"),
    (_set("simulation", "output_step", value=200.0),
     lambda: SC.with_simulation(output_step=200.0), "simulation.output_step"),
    (_set("simulation", "method", value="Euler"),
     lambda: SC.with_simulation(method="Euler"), "simulation.method"),
    (_set("simulation", "rtol", value=1.5), lambda: SC.with_simulation(rtol=1.5), "simulation.rtol"),
    (_set("robots", 1, "omega2", value=2.0), lambda: _robot(1, omega2=2.0), "robots[1].omega2"),
    (_set("robots", 0, "wheel_radius", value=-0.25),
     lambda: _robot(0, wheel_radius=-0.25), "robots[0].wheel_radius"),
    (_set("robots", 1, "gamma", value=math.nan), lambda: _robot(1, gamma=math.nan), "robots[1].gamma"),
    (_set("robots", 1, "max_wheel_speed", value=math.nan),
     lambda: _robot(1, max_wheel_speed=math.nan), "robots[1].max_wheel_speed"),
    (_set("robots", 1, "pose", value=[1.0, 1.2]), lambda: _robot(1, pose=(1.0, 1.2)),
     "robots[1].pose"),
    (_set("robots", 1, "name", value="r1"), lambda: _robot(1, name="r1"), "robots[1].name"),
    (_set("robots", 1, "name", value="r1_x"), lambda: _robot(1, name="r1_x"), "robots[1].name"),
    (_set("robots", 0, "pose", value=[18.0, 6.2, 1.0]), lambda: _robot(0, pose=(18.0, 6.2, 1.0)),
     "robots[0].pose"),  # its transformed start point inside obstacle 0
    (_set("obstacles", 0, "outer_radius", value=0.4),
     lambda: _obstacle(0, outer_radius=0.4), "obstacles[0].outer_radius"),
    (_set("obstacles", 1, "strength", value=-1.0),
     lambda: _obstacle(1, strength=-1.0), "obstacles[1].strength"),
    (_set("graph", "edges", value=[["leader", "r1"], ["r2", "r1"]]),
     lambda: SC.replace(edges=(("leader", "r1", 1.0), ("r2", "r1", 1.0))), "graph.edges"),
    (_set("graph", "edges", value=[["leader", "r1"], ["r1", "r3"]]),
     lambda: SC.replace(edges=(("leader", "r1", 1.0), ("r1", "r3", 1.0))), "graph.edges[1][1]"),
    (_set("graph", "leader", value="r1"), lambda: SC.replace(leader="r1"), "graph.leader"),
    (_set("reference", "rho", value=["t", "sin(0.1*t"]),
     lambda: SC.replace(reference=dataclasses.replace(SC.reference, rho=("t", "sin(0.1*t"))),
     "reference.rho[1]"),
    (_set("reference", "rho", value=["t", "1/(50-t)"]),
     lambda: SC.replace(reference=dataclasses.replace(SC.reference, rho=("t", "1/(50-t)"))),
     "reference.rho[1]"),
    (_set("reference", "a", value=[0.0, 0.0]),
     lambda: SC.replace(reference=dataclasses.replace(SC.reference, a=(0.0, 0.0))), "reference"),
    (_set("reference", "heading", value="north"),
     lambda: SC.replace(reference=dataclasses.replace(SC.reference, heading="north")),
     "reference.heading"),
    (_set("control", "delay_samples", value=2), lambda: _table("control", ControlSpec,
                                                                delay_samples=2),
     "control.delay_samples"),
    (_set("control", "rate", value=-50.0), lambda: _table("control", ControlSpec, rate=-50.0),
     "control.rate"),
    (_set("control", "adaptation", value="fast"),
     lambda: _table("control", ControlSpec, adaptation="fast"), "control.adaptation"),
    (_set("noise", "pose_std", value=[0.1, 0.1, 0.1]),
     lambda: _table("noise", NoiseSpec, pose_std=(0.1, 0.1, 0.1)), "noise"),
    (_set("safety", "avoidance", value="wall"),
     lambda: _table("safety", SafetySpec, avoidance="wall"), "safety.avoidance"),
    (_set("safety", "sensing_range", value=-1.0),
     lambda: _table("safety", SafetySpec, sensing_range=-1.0), "safety.sensing_range"),
    (_set("title", value=3), lambda: SC.replace(extra={"title": 3}), "title"),
    (_set("colour", value="red"), lambda: SC.replace(extra={"colour": "red"}), "colour"),
]


@pytest.mark.parametrize("mutate, build, key", SAME, ids=[k for _, _, k in SAME])
def test_python_is_refused_with_the_files_line(mutate, build, key):
    file_err, python_err = _from_file(mutate), _from_python(build)
    assert file_err.key == key, file_err
    assert str(python_err) == str(file_err)
    assert "\n" not in str(python_err)


def test_the_issues_example_is_parsed_as_the_file_would_be():
    """Strings for rho, from Python: parsed then, not a TypeError inside simulate."""
    sc = SC.replace(reference=ReferenceSpec(rho=("cos(0.1*t)", "sin(0.1*t)"), a=(10, 10)))
    doc = SC.to_document()
    doc["reference"] = {"rho": ["cos(0.1*t)", "sin(0.1*t)"], "a": [10, 10]}
    assert sc == parse_scenario(doc, source=SC.source)
    fx, fy = sc.reference.rho
    assert isinstance(fx, Expression) and isinstance(fy, Expression)
    t = 7.3
    assert (fx(t), fx.d1(t), fy.d2(t)) == pytest.approx(
        (math.cos(0.1 * t), -0.1 * math.sin(0.1 * t), -0.01 * math.sin(0.1 * t)), rel=1e-14)
    assert sc.reference.a == (10.0, 10.0) and type(sc.reference.a[0]) is float

    from formation.runner import run_scenario

    run = run_scenario(sc.with_simulation(t_final=0.2, output_step=0.1).without_obstacles())
    assert run.metrics["complete"] is True


def test_values_are_what_the_reader_gives():
    """Ints, lists, numpy values and tables (dicts) become the floats, tuples and specs of a file."""
    r2 = SC.robots[1]
    table = {**SC.to_document()["robots"][1], "pose": np.array([1.0, 1.2, 1.0]), "gamma": np.int64(4)}
    sc = SC.replace(robots=(SC.robots[0], table), obstacles=[{"center": (18, 6.2),
                                                               "inner_radius": 0.5,
                                                               "outer_radius": 2}],
                    k1=np.float64(2.0), edges=[["leader", "r1"], ("r1", "r2", 1)])
    assert sc.robots[1] == r2 and isinstance(sc.robots[1], RobotSpec)
    assert sc.obstacles == (ObstacleSpec((18.0, 6.2), 0.5, 2.0, 1.0),)
    assert sc.edges == SC.edges and type(sc.k1) is float
    assert sc == SC.replace(obstacles=SC.obstacles[:1])


@pytest.mark.parametrize("build, key, words", [
    (lambda: SC.replace(reference=("t", "t")), "reference", "must be a ReferenceSpec, got tuple"),
    (lambda: SC.replace(simulation={"t_final": 5.0}), "simulation",
     "must be a SimulationSpec, got dict"),
    (lambda: SC.replace(robots=SC.robots[0]), "robots", "must be a sequence of RobotSpec"),
    (lambda: SC.replace(obstacles=(("c", 1.0),)), "obstacles", "must be a sequence of ObstacleSpec"),
    (lambda: SC.replace(reference=ReferenceSpec(rho="t", a=(1.0, 1.0))), "reference.rho",
     "must be a list of 2 expression strings"),
    (lambda: SC.replace(reference=ReferenceSpec(rho=(lambda t: t, "t"), a=(1.0, 1.0))),
     "reference.rho[0]", "must be an expression string, got function"),
    (lambda: SC.replace(robots=(dataclasses.replace(SC.robots[0], pose=5.0), SC.robots[1])),
     "robots[0].pose", "must be a list of 3 numbers, got 5.0"),
    (lambda: Scenario(SimulationSpec(), 1.0, 1.0, SC.reference, "leader", (("leader", "a", 1.0),),
                      ({"name": "a", "pose": [0, 0, 0], "wheel_radius": 0.25, "half_axel": 0.75,
                        "omega1": 0.1, "omega2": 1.0},)),
     "robots[0].half_axel", "did you mean `half_axle`?"),
])
def test_wrong_types_are_refused_in_one_line(build, key, words):
    err = _from_python(build)
    assert err.key == key and words in str(err) and "\n" not in str(err), str(err)


def test_a_scenario_from_scratch():
    robot = RobotSpec("a", (0, 0, 0), wheel_radius=0.25, half_axle=0.75, omega1=0.1, omega2=1.0)
    sc = Scenario(SimulationSpec(t_final=5.0), 2.0, 2.0,
                  ReferenceSpec(rho=("t", "0"), a=(1.0, 1.0)), "L", (("L", "a", 1.0),), (robot,))
    assert sc.source == "<scenario>" and sc.robots[0].pose == (0.0, 0.0, 0.0)
    assert parse_scenario(sc.to_document(), source=sc.source) == sc


def test_every_derived_copy_is_probed_on_its_own_horizon():
    """1/(10-t) is fine up to 5 s and refused on 20 s, from a file and from with_simulation."""
    doc = SC.to_document()
    doc["simulation"]["t_final"] = 5.0
    doc["reference"]["rho"] = ["t", "1/(10-t)"]
    short = parse_scenario(doc, source="s.toml")
    err = _from_python(lambda: short.with_simulation(t_final=20.0))
    doc["simulation"]["t_final"] = 20.0
    assert str(err) == str(_refused(doc, "s.toml"))
    assert err.key == "reference.rho[1]" and "not finite at t=10" in err.reason


def test_a_basis_of_your_own_is_kept_and_not_probed():
    """blocks.reference.basis: the caller's own callables; the run's fault detection covers them."""
    own = basis(lambda t: 1.0 / (1.5 - t), lambda t: 1.0 / (1.5 - t) ** 2,
                lambda t: 2.0 / (1.5 - t) ** 3, text="1/(1.5-t)")
    sc = SC.with_simulation(t_final=3.0).replace(
        reference=dataclasses.replace(SC.reference, rho=(SC.reference.rho[0], own)))
    assert sc.reference.rho[1] is own
    assert sc.with_graph(sc.graph()).reference.rho[1] is own  # with_graph keeps it too
    as_text = dataclasses.replace(SC.reference, rho=(SC.reference.rho[0], "1/(1.5-t)"))
    err = _from_python(lambda: SC.with_simulation(t_final=3.0).replace(reference=as_text))
    assert err.key == "reference.rho[1]"  # the same function as text is probed, and refused


# --------------------------------------------------------------------------- scenario_for


def _notebook_scenario_for(G, leader, offsets, poses, estimates=None):
    """notebooks/02_custom_topology.ipynb's helper before it was part of the API, verbatim."""
    paper = default_scenario()
    a_hat, d_hat = estimates or (paper.reference.a, paper.reference.d)
    template = paper.robots[1]  # r = 0.25, b = 0.75, omega = (0.1, 1), gamma = 4
    robots = tuple(dataclasses.replace(template, name=n, pose=poses[n], offset=offsets[n],
                                       a_hat=a_hat, d_hat=d_hat)
                   for n in G if n != leader)
    edges = tuple((u, v, float(w)) for u, v, w in G.edges(data="weight", default=1.0))
    return paper.replace(leader=leader, robots=robots, edges=edges, obstacles=())


def _three():
    G = nx.DiGraph()
    G.add_edge("leader", "f1", weight=1.5)
    G.add_edge("f1", "f2")
    G.add_edge("f1", "f3", weight=0.5)
    G.add_edge("f2", "f3")
    offsets = {"f1": (2.0, 3.0), "f2": (3.0, -5.0), "f3": (-1.0, 0.5)}
    poses = {"f1": (1.0, 1.0, 1.0), "f2": (1.0, 1.2, 0.9), "f3": (-2.0, 0.3, -0.4)}
    return G, offsets, poses


@pytest.mark.parametrize("estimates", [None, ((0.8, 8.0), (0.5, 0.5))])
def test_scenario_for_is_the_notebooks_helper(estimates):
    G, offsets, poses = _three()
    sc = scenario_for(G, "leader", offsets, poses, estimates=estimates)
    want = _notebook_scenario_for(G, "leader", offsets, poses, estimates)
    assert sc.replace(source=want.source) == want
    assert sc.source == "<default:paper.toml> (scenario_for)"
    assert [r.name for r in sc.robots] == ["f1", "f2", "f3"]
    assert sc.robot("f3").offset == (-1.0, 0.5) and sc.robot("f3").gamma == 4.0


def test_scenario_for_keeps_the_base_and_takes_a_template():
    G, offsets, poses = _three()
    base = SC.replace(k1=3.0, safety=SafetySpec("cbf", alpha=4.0))
    robot = dataclasses.replace(SC.robots[0], body_radius=0.2, max_wheel_speed=12.0)
    obstacle = ObstacleSpec((30.0, 0.0), 0.5, 2.0)
    sc = scenario_for(G, "leader", offsets, poses, base=base, robot=robot, obstacles=[obstacle])
    assert (sc.k1, sc.safety, sc.obstacles, sc.reference) == (3.0, base.safety, (obstacle,),
                                                               base.reference)
    assert all((r.body_radius, r.max_wheel_speed, r.gamma) == (0.2, 12.0, 1.0) for r in sc.robots)


@pytest.mark.parametrize("change, key, words", [
    (lambda o, p: (o, {k: v for k, v in p.items() if k != "f2"}), "poses", "no entry for robot 'f2'"),
    (lambda o, p: ({**o, "f9": (0.0, 0.0)}, p), "offsets", "'f9' is not a robot of the graph"),
    (lambda o, p: (o, {**p, "f3": (1.0, 2.0)}), "robots[2].pose", "must be a list of 3 numbers"),
    (lambda o, p: (o, {**p, "f3": (18.0, 6.2 - 0.1, 0.0)}), "robots[2].pose", "inside obstacles[0]"),
])
def test_scenario_for_refuses_in_one_line(change, key, words):
    G, offsets, poses = _three()
    offsets, poses = change(offsets, poses)
    obstacles = [SC.obstacles[0]] if "obstacles" in words else ()
    err = _from_python(lambda: scenario_for(G, "leader", offsets, poses, obstacles=obstacles))
    assert err.key == key and words in str(err), str(err)
    assert str(err).startswith("<default:paper.toml> (scenario_for): ")


def test_scenario_for_refuses_a_leader_not_in_the_graph():
    G, offsets, poses = _three()
    err = _from_python(lambda: scenario_for(G, "boss", offsets, poses))
    assert err.key == "graph" and "'boss'" in str(err)


# --------------------------------------------------------------------------- did you mean


TABLES = [  # (path of the table in the document, a real key of it)
    ((), "simulation"), (("simulation",), "output_step"), (("gains",), "k1"),
    (("reference",), "heading"), (("graph",), "leader"), (("robots", 1), "half_axle"),
    (("obstacles", 0), "inner_radius"), (("control",), "delay_samples"), (("noise",), "pose_std"),
    (("safety",), "sensing_range"),
]


def _misspelt(key):
    return key + key[-1]  # the last letter typed twice


@pytest.mark.parametrize("path, key", TABLES, ids=[k for _, k in TABLES])
def test_a_misspelt_key_is_refused_with_the_closest_one(path, key):
    doc = SC.to_document()
    doc.update(control={"rate": 50.0}, noise={"seed": 1}, safety={"alpha": 2.0})
    node = doc
    for p in path:
        node = node[p]
    node[_misspelt(key)] = node.pop(key) if key in node else 1.0
    err = _refused(doc, "s.toml")
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
    assert err.key == f"{where}.{_misspelt(key)}".lstrip("."), err.key
    assert str(err).endswith(f"); did you mean `{key}`?"), str(err)
    assert "unknown key (allowed: " in str(err)


def test_a_key_like_none_gets_no_suggestion():
    err = _from_file(_set("robots", 0, "colour", value="red"))
    assert err.key == "robots[0].colour" and str(err).endswith("zeta)"), str(err)


# --------------------------------------------------------------------------- the API


def test_the_names_a_python_scenario_needs_are_exported_from_graphs():
    import graphs.scenario as scenario

    for name in ("Scenario", "ScenarioError", "RobotSpec", "ObstacleSpec", "ReferenceSpec",
                 "SimulationSpec", "ControlSpec", "NoiseSpec", "SafetySpec", "parse_scenario",
                 "load_scenario", "default_scenario", "scenario_for"):
        assert name in graphs.__all__ and getattr(graphs, name) is getattr(scenario, name), name
    assert callable(graphs.Scenario.with_graph)


def _imports(path):
    """The graphs modules a source file imports (relative or absolute)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                out |= {mod} if mod else {a.name for a in node.names}
            elif mod.startswith("graphs."):
                out.add(mod.removeprefix("graphs."))
        elif isinstance(node, ast.Import):
            out |= {a.name.removeprefix("graphs.") for a in node.names if a.name.startswith("graphs.")}
    return out


def test_no_import_cycle_between_scenario_and_reader():
    """specs <- reader <- scenario: the reader never imports the scenario module."""
    specs, reader, scenario = (_imports(ROOT / "graphs" / f"{m}.py")
                               for m in ("specs", "reader", "scenario"))
    assert "scenario" not in reader and "reader" not in specs and "scenario" not in specs
    assert {"reader", "specs"} <= scenario and "specs" in reader
