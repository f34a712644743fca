"""Scenario refusals: every bad input ends in one clear line, never a traceback.

Each case mutates the default scenario (``graphs/scenarios/paper.toml``,
loaded with ``tomllib``), writes it back as TOML text with the tiny
serializer below, and checks three doors:

(a) the Python API: ``load_scenario(path)`` raises :class:`ScenarioError`
    whose ``str()`` is one line naming the file, the exact key and the reason;
(b) the CLI, ``formation-sim run FILE --out DIR`` (in-process through
    :func:`formation.cli.main`, and for a few cases in a subprocess to see that
    no ``Traceback`` ever reaches stderr): exit code 2, the same line;
(c) ``--out DIR`` that already exists and holds a sentinel file is left
    exactly as it was.
"""

import copy
import datetime
import importlib.resources
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from formation.cli import main
from graphs.scenario import (RobotSpec, ScenarioError, default_scenario, load_scenario,
                             parse_scenario)

ROOT = Path(__file__).resolve().parents[2]
PAPER_TEXT = importlib.resources.files("graphs").joinpath("scenarios", "paper.toml").read_text()
BASE = tomllib.loads(PAPER_TEXT)
MARKER = "MARKER"
INJECTION = f"__import__('os').system('touch {MARKER}')"


from conftest import (  # noqa: E402  (the shared TOML writer and refusal harness)
    assert_untouched, sentinel_out, toml_dumps, write_scenario_file)


def test_writer_round_trips_the_default_scenario():
    assert tomllib.loads(toml_dumps(BASE)) == BASE
    odd = {"t": "a\"b\\c\n\x00é", "f": [math.inf, -0.0, 1e-300, 10**30], "x": {"y z": [True, {}]},
           "aot": [{"a": 1}, {"b": [[1], ["x"]]}], "e": []}
    back = tomllib.loads(toml_dumps(odd))
    assert back == odd


# --------------------------------------------------------------------------- the cases


def _set(path, value):
    """A mutation: set ``doc[path...] = value`` (creating nothing)."""
    def mutate(doc):
        node = doc
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value
    return mutate


def _del(path):
    def mutate(doc):
        node = doc
        for p in path[:-1]:
            node = node[p]
        del node[path[-1]]
    return mutate


def _reshape(then=None, **change):
    """A mutation: one ``[[reshape]]`` of r2 from t = 8 s over 4 s (keys changed, None removed),
    and a second table ``then``."""
    def mutate(doc):
        table = {"t": 8.0, "duration": 4.0, "offsets": {"r2": [1.2, 0.0]}, **change}
        doc["reshape"] = [{k: v for k, v in table.items() if v is not None}] + (
            [then] if then else [])
    return mutate


def _edges(*edges):
    return _set(("graph", "edges"), [list(e) for e in edges])


def _add_robots(*names, edges):
    def mutate(doc):
        for n in names:
            r = copy.deepcopy(doc["robots"][0])
            r["name"] = n
            r["pose"] = [float(10 + len(doc["robots"])), -10.0, 0.3]
            doc["robots"].append(r)
        doc["graph"]["edges"] = [list(e) for e in edges]
    return mutate


def _s_bar0(robot_table):
    keep = {k: robot_table[k] for k in ("name", "pose", "wheel_radius", "half_axle", "omega1",
                                        "omega2", "zeta")}
    return RobotSpec(**{**keep, "pose": tuple(keep["pose"])}).s_bar0()


def _obstacle_on_robot(i, k, r_in):
    """Obstacle k centred 0.4*r_in from robot i's transformed start point, inner radius r_in."""
    def mutate(doc):
        sx, sy = _s_bar0(doc["robots"][i])
        doc["obstacles"][k].update(center=[sx, sy + 0.4 * r_in], inner_radius=r_in,
                                   outer_radius=4 * r_in)
        for j, r in enumerate(doc["robots"]):  # the case must name robot i, not an earlier one
            if j < i:
                px, py = _s_bar0(r)
                assert math.hypot(px - sx, py - sy - 0.4 * r_in) > r_in
    return mutate


def _both(*mutations):
    def mutate(doc):
        for m in mutations:
            m(doc)
    return mutate


def _radio(**network):
    """A sampled run (50 Hz) with the ``[network]`` table ``network``."""
    return _both(_set(("control",), {"rate": 50.0}), _set(("network",), dict(network)))


HALF_PI = math.pi / 2
# (id, mutation, key, reason fragments). The key must appear in the message as
# "<file>: <key>: <reason>".
CASES = [
    # unknown and missing keys
    ("unknown-top-key", _set(("colour",), "red"), "colour", ["unknown key"]),
    ("live-not-a-table", _set(("live",), 3), "live", ["must be a table"]),
    ("unknown-simulation-key", _set(("simulation", "tfinal"), 10.0), "simulation.tfinal", ["unknown key"]),
    ("unknown-robot-key", _set(("robots", 1, "omega3"), 1.0), "robots[1].omega3", ["unknown key", "omega2"]),
    ("unknown-obstacle-key", _set(("obstacles", 0, "radius"), 1.0), "obstacles[0].radius", ["unknown key"]),
    ("missing-gains", _del(("gains",)), "gains", ["missing required section"]),
    ("missing-gains-k1", _del(("gains", "k1")), "gains.k1", ["missing required key"]),
    ("missing-reference-a", _del(("reference", "a")), "reference.a", ["missing required key"]),
    ("missing-reference-rho", _del(("reference", "rho")), "reference.rho", ["missing required key"]),
    ("missing-graph", _del(("graph",)), "graph", ["missing required section"]),
    ("missing-graph-leader", _del(("graph", "leader")), "graph.leader", ["missing required key"]),
    ("missing-graph-edges", _del(("graph", "edges")), "graph.edges", ["missing required key"]),
    ("missing-robots-section", _del(("robots",)), "robots", ["missing required section"]),
    ("empty-robots", _set(("robots",), []), "robots", ["non-empty"]),
    ("missing-robot-name", _del(("robots", 0, "name")), "robots[0].name", ["missing required key"]),
    ("missing-robot-omega2", _del(("robots", 1, "omega2")), "robots[1].omega2", ["missing required key"]),
    ("missing-robot-pose", _del(("robots", 1, "pose")), "robots[1].pose", ["missing required key"]),
    ("missing-inner-radius", _del(("obstacles", 1, "inner_radius")), "obstacles[1].inner_radius",
     ["missing required key"]),
    # wrong types
    ("string-for-number", _set(("gains", "k1"), "2.0"), "gains.k1", ["must be a number", "a string"]),
    ("bool-for-number", _set(("robots", 0, "wheel_radius"), True), "robots[0].wheel_radius",
     ["must be a number", "a boolean"]),
    ("bool-in-vector", _set(("reference", "a"), [1.0, False]), "reference.a[1]", ["must be a number", "a boolean"]),
    ("table-for-number", _set(("gains", "k2"), {"value": 2.0}), "gains.k2", ["must be a number", "a table"]),
    ("date-for-number", _set(("simulation", "t_final"), datetime.date(2020, 1, 1)), "simulation.t_final",
     ["must be a number"]),
    ("string-for-list", _set(("robots", 1, "pose"), "1, 1.2, 1"), "robots[1].pose", ["must be a list of 3"]),
    ("wrong-list-length", _set(("robots", 0, "pose"), [1.0, 1.0]), "robots[0].pose", ["must be a list of 3"]),
    ("wrong-list-length-offset", _set(("robots", 1, "offset"), [1.0, 2.0, 3.0]), "robots[1].offset",
     ["must be a list of 2"]),
    # (a string in obstacles[].center or robots[].offset is an expression in t: §18, §21)
    ("string-in-vector", _set(("robots", 1, "a_hat"), [0.8, "1.2"]), "robots[1].a_hat[1]",
     ["must be a number"]),
    # offsets that change and [[reshape]] (docs/departures.md §21)
    ("offset-unknown-function", _set(("robots", 1, "offset"), ["3*cosh(t)", "-5"]),
     "robots[1].offset[0]", ["'cosh' is not allowed"]),
    ("offset-unknown-name", _set(("robots", 0, "offset"), ["2", "3 + w*t"]), "robots[0].offset[1]",
     ["unsupported name 'w'"]),
    ("offset-injection", _set(("robots", 0, "offset"), [INJECTION, "3"]), "robots[0].offset[0]",
     ["'__import__' is not allowed"]),
    ("offset-not-finite", _set(("robots", 0, "offset"), ["1/(t - 50)", "3"]), "robots[0].offset[0]",
     ["not finite at t=50.0"]),
    ("offset-boolean", _set(("robots", 0, "offset"), [True, "t"]), "robots[0].offset[0]",
     ["must be a number"]),
    ("reshape-unknown-robot", _reshape(offsets={"r9": [1.0, 0.0]}), "reshape[0].offsets.r9",
     ["unknown robot 'r9'"]),
    ("reshape-misspelt-robot", _reshape(offsets={"r_2": [1.0, 0.0]}), "reshape[0].offsets.r_2",
     ["unknown robot", "did you mean `r2`?"]),
    ("reshape-zero-duration", _reshape(duration=0.0), "reshape[0].duration", ["must be > 0"]),
    ("reshape-negative-duration", _reshape(duration=-2.0), "reshape[0].duration", ["must be > 0"]),
    ("reshape-negative-t", _reshape(t=-1.0), "reshape[0].t", ["must be >= 0"]),
    ("reshape-missing-t", _reshape(t=None), "reshape[0].t", ["missing required key"]),
    ("reshape-overlap", _reshape(then={"t": 11.0, "duration": 2.0, "offsets": {"r2": [0.0, 1.0]}}),
     "reshape[1].offsets.r2", ["overlaps reshape[0]", "[8, 12]", "[11, 13]"]),
    ("reshape-overlap-earlier", _reshape(then={"t": 7.0, "duration": 2.0,
                                               "offsets": {"r2": [0.0, 1.0]}}),
     "reshape[1].offsets.r2", ["overlaps reshape[0]"]),
    ("reshape-of-an-expression", _both(_set(("robots", 1, "offset"), ["3*cos(0.1*t)", "-5"]),
                                       _reshape()), "reshape[0].offsets.r2",
     ["offset is an expression in t", "robots[1].offset"]),
    ("reshape-unknown-key", _reshape(speed=2.0), "reshape[0].speed",
     ["unknown key (allowed: duration, offsets, t)"]),
    ("reshape-offsets-empty", _reshape(offsets={}), "reshape[0].offsets", ["non-empty table"]),
    ("reshape-offset-three", _reshape(offsets={"r2": [1.0, 2.0, 3.0]}), "reshape[0].offsets.r2",
     ["must be a list of 2"]),
    ("reshape-offset-expression", _reshape(offsets={"r2": ["t", 0.0]}), "reshape[0].offsets.r2[0]",
     ["must be a number"]),
    ("reshape-not-array", _set(("reshape",), {"t": 1.0}), "reshape", ["array of tables"]),
    ("center-unknown-name", _set(("obstacles", 0, "center"), [18.0, "6.2 + speed*t"]),
     "obstacles[0].center[1]", ["speed"]),
    ("string-for-table", _set(("simulation",), "fast"), "simulation", ["must be a table", "a string"]),
    ("number-for-string", _set(("graph", "leader"), 3), "graph.leader", ["must be a string"]),
    ("number-for-robot-name", _set(("robots", 1, "name"), 2), "robots[1].name", ["must be a string"]),
    ("title-not-string", _set(("title",), 3), "title", ["must be a string"]),
    ("robots-not-array", _set(("robots",), "r1"), "robots", ["array of tables"]),
    ("obstacles-not-array", _set(("obstacles",), 3), "obstacles", ["array of tables"]),
    ("robot-not-table", _set(("robots",), [5]), "robots[0]", ["must be a table"]),
    # non-finite numbers (TOML allows nan and inf)
    ("nan-omega2", _set(("robots", 1, "omega2"), math.nan), "robots[1].omega2", ["must be finite", "nan"]),
    ("inf-t-final", _set(("simulation", "t_final"), math.inf), "simulation.t_final", ["must be finite", "inf"]),
    ("minus-inf-pose", _set(("robots", 0, "pose"), [-math.inf, 1.0, 1.0]), "robots[0].pose[0]",
     ["must be finite"]),
    ("nan-center", _set(("obstacles", 1, "center"), [37.0, math.nan]), "obstacles[1].center[1]",
     ["must be finite"]),
    ("nan-gain", _set(("gains", "k2"), math.nan), "gains.k2", ["must be finite"]),
    ("inf-weight", _edges(("leader", "r1", math.inf), ("r1", "r2")), "graph.edges[0][2]", ["must be finite"]),
    ("nan-a-hat", _set(("robots", 1, "a_hat"), [0.8, math.nan]), "robots[1].a_hat[1]", ["must be finite"]),
    ("huge-integer", _set(("gains", "k1"), 10**400), "gains.k1", ["must be a finite number"]),
    ("huge-integer-in-vector", _set(("robots", 0, "pose"), [1, 10**400, 0]), "robots[0].pose[1]",
     ["must be a finite number"]),
    # robot geometry
    ("zero-wheel-radius", _set(("robots", 0, "wheel_radius"), 0.0), "robots[0].wheel_radius", ["must be > 0"]),
    ("negative-wheel-radius", _set(("robots", 1, "wheel_radius"), -0.25), "robots[1].wheel_radius",
     ["must be > 0", "-0.25"]),
    ("zero-half-axle", _set(("robots", 1, "half_axle"), 0), "robots[1].half_axle", ["must be > 0"]),
    ("negative-half-axle", _set(("robots", 0, "half_axle"), -1.0), "robots[0].half_axle", ["must be > 0"]),
    ("zero-omega1", _set(("robots", 0, "omega1"), 0.0), "robots[0].omega1", ["must be > 0"]),
    ("negative-omega1", _set(("robots", 1, "omega1"), -0.1), "robots[1].omega1", ["must be > 0"]),
    ("zero-omega2", _set(("robots", 1, "omega2"), 0.0), "robots[1].omega2", ["must be > 0"]),
    ("negative-omega2", _set(("robots", 0, "omega2"), -1.0), "robots[0].omega2", ["must be > 0"]),
    ("omega2-pi-half", _set(("robots", 1, "omega2"), HALF_PI), "robots[1].omega2", ["must be < 1.5708"]),
    ("omega2-too-large", _set(("robots", 1, "omega2"), 2.0), "robots[1].omega2", ["must be < 1.5708", "got 2"]),
    ("zero-gamma", _set(("robots", 1, "gamma"), 0.0), "robots[1].gamma", ["must be > 0"]),
    ("bad-robot-name", _set(("robots", 0, "name"), "r 1"), "robots[0].name", ["must match"]),
    ("duplicate-robot-names", _set(("robots", 1, "name"), "r1"), "robots[1].name", ["duplicate robot name 'r1'"]),
    ("leader-is-a-robot", _set(("graph", "leader"), "r1"), "graph.leader", ["also a robot name"]),
    # obstacles
    ("zero-inner-radius", _set(("obstacles", 0, "inner_radius"), 0.0), "obstacles[0].inner_radius",
     ["must be > 0"]),
    ("negative-inner-radius", _set(("obstacles", 1, "inner_radius"), -0.5), "obstacles[1].inner_radius",
     ["must be > 0"]),
    ("outer-equals-inner", _set(("obstacles", 0, "outer_radius"), 0.5), "obstacles[0].outer_radius",
     ["must be > inner_radius"]),
    ("outer-below-inner", _set(("obstacles", 1, "outer_radius"), 0.2), "obstacles[1].outer_radius",
     ["must be > inner_radius"]),
    ("zero-strength", _set(("obstacles", 0, "strength"), 0.0), "obstacles[0].strength", ["must be > 0"]),
    ("robot0-starts-inside-obstacle", _obstacle_on_robot(0, 1, 0.5), "robots[0].pose",
     ["inside obstacles[1]'s inner radius"]),
    ("robot1-starts-inside-obstacle", _obstacle_on_robot(1, 0, 0.15), "robots[1].pose",
     ["inside obstacles[0]'s inner radius"]),
    # the graph
    ("edge-unknown-receiver", _edges(("leader", "r1"), ("r1", "r9")), "graph.edges[1][1]",
     ["unknown robot 'r9'"]),
    ("edge-unknown-sender", _edges(("leader", "r1"), ("boss", "r2")), "graph.edges[1][0]",
     ["unknown robot 'boss'"]),
    ("edge-into-leader", _edges(("leader", "r1"), ("r1", "r2"), ("r2", "leader")), "graph.edges[2]",
     ["edge into the leader"]),
    ("self-loop", _edges(("leader", "r1"), ("r1", "r2"), ("r2", "r2")), "graph.edges[2]", ["self-loop", "'r2'"]),
    ("duplicate-edge", _edges(("leader", "r1"), ("r1", "r2"), ("r1", "r2", 2.0)), "graph.edges[2]",
     ["duplicate edge 'r1' -> 'r2'"]),
    ("zero-weight", _edges(("leader", "r1"), ("r1", "r2", 0.0)), "graph.edges[1][2]", ["must be > 0"]),
    ("negative-weight", _edges(("leader", "r1"), ("r1", "r2", -1.0)), "graph.edges[1][2]", ["must be > 0"]),
    ("bool-weight", _edges(("leader", "r1"), ("r1", "r2", True)), "graph.edges[1][2]", ["must be a number"]),
    ("edge-too-short", _edges(("leader", "r1"), ("r1",)), "graph.edges[1]", ["[sender, receiver]"]),
    ("edge-too-long", _edges(("leader", "r1"), ("r1", "r2", 1.0, 2.0)), "graph.edges[1]", ["[sender, receiver]"]),
    ("edges-empty", _edges(), "graph.edges", ["non-empty list"]),
    ("edge-not-list", _set(("graph", "edges"), ["leader -> r1"]), "graph.edges[0]", ["[sender, receiver]"]),
    ("not-rooted-one", _edges(("leader", "r1")), "graph.edges", ["not reachable from leader", ": r2"]),
    ("not-rooted-cycle",
     _add_robots("r3", "r4", edges=[("leader", "r1"), ("r1", "r2"), ("r3", "r4"), ("r4", "r3")]),
     "graph.edges", ["not reachable from leader 'leader'", "Assumption 2", "r3, r4"]),
    ("leader-sends-nothing", _edges(("r1", "r2"), ("r2", "r1")), "graph.edges", ["not reachable", "r1, r2"]),
    # simulation and gains
    ("zero-t-final", _set(("simulation", "t_final"), 0.0), "simulation.t_final", ["must be > 0"]),
    ("negative-t-final", _set(("simulation", "t_final"), -5), "simulation.t_final", ["must be > 0"]),
    ("zero-output-step", _set(("simulation", "output_step"), 0.0), "simulation.output_step", ["must be > 0"]),
    ("output-step-above-t-final", _set(("simulation", "output_step"), 200.0), "simulation.output_step",
     ["must be <= t_final"]),
    ("unknown-method", _set(("simulation", "method"), "Euler"), "simulation.method",
     ["must be one of", "'Euler'"]),
    ("rtol-one", _set(("simulation", "rtol"), 1.0), "simulation.rtol", ["must be < 1"]),
    ("negative-atol", _set(("simulation", "atol"), -1e-9), "simulation.atol", ["must be > 0"]),
    ("zero-k1", _set(("gains", "k1"), 0.0), "gains.k1", ["must be > 0"]),
    ("negative-k2", _set(("gains", "k2"), -2), "gains.k2", ["must be > 0", "got -2"]),
    ("bad-P-choice", _set(("gains", "P"), "best"), "gains.P", ["must be one of", "'best'"]),
    ("P-not-string", _set(("gains", "P"), 1.0), "gains.P", ["must be a string"]),
    # the reference and rho
    ("rho-injection", _set(("reference", "rho"), [INJECTION, "sin(0.1*t)"]), "reference.rho[0]",
     ["'__import__' is not allowed"]),
    ("rho-attribute", _set(("reference", "rho"), ["t", "().__class__.__bases__"]), "reference.rho[1]",
     ["not allowed"]),
    ("rho-syntax", _set(("reference", "rho"), ["sin(t", "t"]), "reference.rho[0]", []),
    ("rho-unknown-function", _set(("reference", "rho"), ["t", "sec(t)"]), "reference.rho[1]", ["'sec'"]),
    ("rho-not-finite", _set(("reference", "rho"), ["1/t", "t"]), "reference.rho[0]", ["not finite"]),
    ("rho-overflow-on-horizon", _set(("reference", "rho"), ["t", "exp(10*t)"]), "reference.rho[1]",
     ["not finite"]),
    ("rho-empty", _set(("reference", "rho"), ["", "t"]), "reference.rho[0]", []),
    ("rho-number", _set(("reference", "rho"), [1.0, "t"]), "reference.rho[0]", ["expression string"]),
    ("rho-three", _set(("reference", "rho"), ["t", "t", "t"]), "reference.rho", ["list of 2"]),
    ("rho-string", _set(("reference", "rho"), "t"), "reference.rho", ["list of 2"]),
    ("reference-still", _set(("reference", "rho"), ["1", "2"]), "reference",
     ["never moves", "reference.theta"]),
    ("bad-heading", _set(("reference", "heading"), "north"), "reference.heading", ["must be one of"]),
    # [network] (§23)
    ("network-loss-one", _radio(loss=1.0), "network.loss", ["must be < 1"]),
    ("network-loss-negative", _radio(loss=-0.1), "network.loss", ["must be >= 0"]),
    ("network-burst-below-one", _radio(loss=0.2, burst=0.5), "network.burst", ["must be >= 1"]),
    ("network-burst-no-chain", _radio(loss=0.6, burst=1.0), "network.burst",
     ["loss / (1 - loss) = 1.5"]),
    ("network-range-zero", _radio(range=0.0), "network.range", ["must be > 0"]),
    ("network-range-inf", _radio(range=math.inf), "network.range", ["must be finite"]),
    ("network-seed-float", _radio(seed=2.0), "network.seed", ["integer"]),
    ("network-seed-negative", _radio(seed=-3), "network.seed", ["integer >= 0"]),
    ("network-unknown-key", _radio(los=0.3), "network.los", ["unknown key", "`loss`"]),
    ("network-continuous", _set(("network",), {"loss": 0.3}), "network", ["needs control.rate"]),
    ("network-not-a-table", _both(_set(("control",), {"rate": 50.0}), _set(("network",), 0.3)),
     "network", []),
]
CASE_IDS = [c[0] for c in CASES]
assert len(set(CASE_IDS)) == len(CASE_IDS)


def _write_case(tmp_path, mutate):
    doc = copy.deepcopy(BASE)
    mutate(doc)
    return write_scenario_file(tmp_path, doc)


def _assert_one_line(msg, path, key, fragments):
    assert "\n" not in msg and "\r" not in msg, msg
    assert msg.startswith(f"{path}: {key}: "), msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def _cli_refuses(argv, capsys, expected):
    code = main(argv)
    cap = capsys.readouterr()
    assert code == 2, cap
    assert cap.out == ""
    assert cap.err.endswith("\n") and cap.err.count("\n") == 1, cap.err
    assert "Traceback" not in cap.err
    assert expected in cap.err, (expected, cap.err)
    return cap.err


@pytest.mark.parametrize("case_id, mutate, key, fragments", CASES, ids=CASE_IDS)
def test_refused(case_id, mutate, key, fragments, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = _write_case(tmp_path, mutate)
    # (a) Python API
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    _assert_one_line(msg, path, key, fragments)
    assert exc.value.key == key and exc.value.source == str(path)
    # parse_scenario on the same dict says the same thing
    with pytest.raises(ScenarioError) as exc2:
        parse_scenario(tomllib.loads(path.read_text()), source=str(path))
    assert str(exc2.value) == msg
    # (b) CLI, (c) an existing --out folder is left alone
    out = sentinel_out(tmp_path)
    _cli_refuses(["run", str(path), "--out", str(out), "--quiet"], capsys, msg)
    assert_untouched(out)
    assert not (tmp_path / MARKER).exists()


def test_a_live_table_is_carried_unread_by_run(tmp_path):
    """``[live]`` belongs to ``formation-sim live``: ``run`` reads the same file and
    gives the same scenario as without it."""
    doc = copy.deepcopy(BASE)
    doc["live"] = {"odom_timeout": 0.5, "anything": "live checks it, not run"}
    with_live = load_scenario(write_scenario_file(tmp_path, doc))
    assert with_live.to_document() == parse_scenario(copy.deepcopy(BASE)).to_document()


def test_refusal_never_creates_a_missing_out_folder(tmp_path, capsys):
    path = _write_case(tmp_path, _set(("robots", 1, "omega2"), 2.0))
    out = tmp_path / "new" / "folder"
    _cli_refuses(["run", str(path), "--out", str(out)], capsys, "robots[1].omega2")
    assert not (tmp_path / "new").exists()


GRAPH_CASES = ["not-rooted-one", "not-rooted-cycle", "leader-sends-nothing", "edge-unknown-receiver",
               "edge-into-leader", "self-loop", "duplicate-edge", "zero-weight", "duplicate-robot-names",
               "missing-robots-section", "leader-is-a-robot", "missing-graph"]


@pytest.mark.parametrize("case_id", GRAPH_CASES)
def test_graph_command_refuses(case_id, tmp_path, capsys):
    _, mutate, key, fragments = CASES[CASE_IDS.index(case_id)]
    path = _write_case(tmp_path, mutate)
    err = _cli_refuses(["graph", str(path)], capsys, f"{path}: {key}: ")
    for frag in fragments:
        assert frag in err


def test_graph_command_names_unreachable_robots(tmp_path, capsys):
    path = _write_case(tmp_path, _add_robots("r3", "r4", "r5", edges=[
        ("leader", "r1"), ("r1", "r2"), ("r3", "r4"), ("r4", "r5"), ("r5", "r3")]))
    err = _cli_refuses(["graph", str(path), "--json"], capsys, "graph.edges")
    assert "not reachable from leader 'leader'" in err and "r3, r4, r5" in err
    assert "r1" not in err.split("Assumption 2")[1] and "r2" not in err.split("Assumption 2")[1]


def test_injection_never_runs(tmp_path, monkeypatch):
    """Nothing in a file is executed, whatever door it comes in through."""
    monkeypatch.chdir(tmp_path)
    variants = [INJECTION, f"exec(\"import os; os.system('touch {MARKER}')\")",
                f"eval(\"__import__('os').system('touch {MARKER}')\")",
                "[c for c in ().__class__.__base__.__subclasses__()]", f"sin(t) + {INJECTION}",
                f"(lambda: {INJECTION})()", f"t if {INJECTION} else t", f"t; {INJECTION}",
                f"t\n{INJECTION}", "{}.__class__", "globals()", "__builtins__", "breakpoint()"]
    for k, text in enumerate(variants):
        doc = copy.deepcopy(BASE)
        doc["reference"]["rho"] = ["t", text]
        path = tmp_path / f"inj{k}.toml"
        path.write_text(toml_dumps(doc))
        with pytest.raises(ScenarioError) as exc:
            load_scenario(path)
        assert exc.value.key == "reference.rho[1]" and "\n" not in str(exc.value)
        assert main(["graph", str(path)]) == 2  # graph checks the whole file, as run does
        assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert not (tmp_path / MARKER).exists() and not (ROOT / MARKER).exists()
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- file-level refusals


def _file_missing(tmp_path):
    return tmp_path / "nope.toml"


def _writes(name, content):
    """A case that writes ``content`` (str, or bytes written as they are) to ``name``."""

    def make(tmp_path):
        p = tmp_path / name
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
        return p

    return make


def _file_directory(tmp_path):
    p = tmp_path / "adir.toml"
    p.mkdir()
    return p


_file_empty = _writes("empty.toml", "")
_file_non_utf8 = _writes("latin1.toml", PAPER_TEXT.replace("Paper", "Caf\u00e9").encode(
    "latin-1", errors="replace"))
_file_not_toml = _writes("prose.toml", "This is not a scenario.\nIt is prose.\n")
_file_binary = _writes("zeros.toml", b"\x00" * 64)
_file_bad_toml_value = _writes("badval.toml", PAPER_TEXT.replace("k1 = 2.0", "k1 = 2.0.0"))
_file_duplicate_table = _writes("dup.toml", PAPER_TEXT + "\n[gains]\nk1 = 3.0\n")
# tomllib raises a plain ValueError (int-to-str digit limit) here, not TOMLDecodeError
_file_too_many_digits = _writes("digits.toml", PAPER_TEXT.replace("k1 = 2.0", "k1 = " + "9" * 5000))
# tomllib recurses per nesting level: RecursionError, not TOMLDecodeError
_file_too_deep = _writes("deep.toml", "junk = " + "[" * 5000 + "]" * 5000 + "\n" + PAPER_TEXT)


def _file_not_a_directory(tmp_path):
    # a path through a regular file: open() fails with ENOTDIR (an unreadable path, even as root)
    f = tmp_path / "plain"
    f.write_text("x")
    return f / "s.toml"


def _file_proc_mem(tmp_path):
    # exists, is a regular file to open(), and every read fails with EIO, even as root
    if not os.path.exists("/proc/self/mem"):
        pytest.skip("no /proc/self/mem on this platform")
    return Path("/proc/self/mem")


# (id, make the path, key, reason fragments)
FILE_CASES = [
    ("missing-file", _file_missing, "(file)", ["no such file"]),
    ("empty-file", _file_empty, "gains", ["missing required section"]),
    ("directory", _file_directory, "(file)", ["is a directory"]),
    ("non-utf8", _file_non_utf8, "(file)", ["not UTF-8"]),
    ("not-toml", _file_not_toml, "(toml)", ["invalid TOML"]),
    ("binary-zeros", _file_binary, "(toml)", ["invalid TOML"]),
    ("bad-toml-value", _file_bad_toml_value, "(toml)", ["invalid TOML"]),
    ("duplicate-table", _file_duplicate_table, "(toml)", ["invalid TOML"]),
    ("too-many-digits", _file_too_many_digits, "(toml)", ["invalid TOML"]),
    ("nested-too-deep", _file_too_deep, "(toml)", ["invalid TOML"]),
    ("path-through-file", _file_not_a_directory, "(file)", ["cannot be read"]),
    ("read-io-error", _file_proc_mem, "(file)", ["cannot be read", "Input/output error"]),
]


@pytest.mark.parametrize("case_id, make, key, fragments", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_file_refused(case_id, make, key, fragments, tmp_path, capsys):
    path = make(tmp_path)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    _assert_one_line(msg, path, key, fragments)
    out = sentinel_out(tmp_path)
    _cli_refuses(["run", str(path), "--out", str(out), "--quiet"], capsys, msg)
    assert_untouched(out)
    if case_id != "empty-file":  # graph reads the same file the same way
        _cli_refuses(["graph", str(path)], capsys, msg)


def test_unreadable_file_permission_denied(tmp_path, capsys, monkeypatch):
    """A scenario file this user may not read (EACCES): one line, exit 2, nothing written.

    The file is chmod 000. That stops every user but root, and CI runs as root; so
    when the mode does not stop this process, the ``open`` that
    ``graphs.reader.read_toml`` calls is made to fail for this one path exactly
    as the kernel fails it for anyone else, ``PermissionError(EACCES)``. Either
    way the reader's own handling of the error is what is tested; no skip.
    """
    import errno

    import graphs.reader as reader_module

    path = tmp_path / "locked.toml"
    path.write_text(PAPER_TEXT)
    path.chmod(0)
    denied = []
    if os.access(path, os.R_OK):  # root: chmod 000 does not stop reading
        real_open = open

        def open_denied(file, *args, **kwargs):
            if isinstance(file, (str, os.PathLike)) and os.fspath(file) == str(path):
                denied.append(os.fspath(file))
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fspath(file))
            return real_open(file, *args, **kwargs)

        # read_toml looks ``open`` up in its module's globals first
        monkeypatch.setattr(reader_module, "open", open_denied, raising=False)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    try:
        with pytest.raises(ScenarioError) as exc:
            load_scenario(path)
        msg = str(exc.value)
        _assert_one_line(msg, path, "(file)", ["cannot be read", "Permission denied"])
        assert exc.value.key == "(file)" and exc.value.source == str(path)
        out = sentinel_out(tmp_path)
        _cli_refuses(["run", str(path), "--out", str(out)], capsys, msg)
        assert_untouched(out)
        _cli_refuses(["run", str(path)], capsys, msg)  # no default out/<stem> either
        _cli_refuses(["graph", str(path)], capsys, msg)
        assert os.listdir(cwd) == []
        if denied:  # the patched open really was the reader's, and was asked for this file
            assert set(denied) == {str(path)} and len(denied) == 4
    finally:
        path.chmod(0o644)


# --------------------------------------------------------------------------- subprocess: no Traceback


def _cli(args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "formation.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=120)


SUBPROCESS_CASES = ["rho-injection", "nan-omega2", "not-rooted-cycle", "huge-integer",
                    "offset-injection", "reshape-overlap"]


@pytest.mark.parametrize("case_id", SUBPROCESS_CASES)
def test_subprocess_run_refuses_without_traceback(case_id, tmp_path):
    _, mutate, key, fragments = CASES[CASE_IDS.index(case_id)]
    path = _write_case(tmp_path, mutate)
    out = sentinel_out(tmp_path)
    proc = _cli(["run", str(path), "--out", str(out)], cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and f"{path}: {key}: " in proc.stderr
    for frag in fragments:
        assert frag in proc.stderr
    assert_untouched(out)
    assert not (tmp_path / MARKER).exists()


@pytest.mark.parametrize("make, cmd", [(_file_missing, "run"), (_file_missing, "graph"),
                                       (_file_non_utf8, "run"), (_file_too_deep, "graph")],
                         ids=["missing-run", "missing-graph", "non-utf8-run", "too-deep-graph"])
def test_subprocess_file_refusals(make, cmd, tmp_path):
    path = make(tmp_path)
    proc = _cli([cmd, str(path)], cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert f"{path}: (" in proc.stderr
    assert not (tmp_path / "out").exists()  # the default out/<stem> was not created


def test_subprocess_graph_unrooted_names_robots(tmp_path):
    path = _write_case(tmp_path, CASES[CASE_IDS.index("not-rooted-cycle")][1])
    proc = _cli(["graph", str(path)], cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and "r3, r4" in proc.stderr and "graph.edges" in proc.stderr


# --------------------------------------------------------------------------- arguments


@pytest.mark.parametrize("argv, fragment", [
    (["run", "--t-final", "nan"], "--t-final"),
    (["run", "--t-final", "inf"], "--t-final"),
    (["run", "--t-final", "0"], "--t-final"),
    (["run", "--t-final", "-3"], "--t-final"),
], ids=["t-final-nan", "t-final-inf", "t-final-zero", "t-final-negative"])
def test_bad_run_arguments(argv, fragment, tmp_path, capsys):
    out = sentinel_out(tmp_path)
    _cli_refuses(argv + ["--out", str(out)], capsys, fragment)
    assert_untouched(out)


@pytest.mark.parametrize("argv", [["run", "--method", "Euler"], ["run", "--engine", "warp"],
                                  ["graph"], ["frobnicate"], ["run", "--t-final", "soon"]],
                         ids=["method", "engine", "graph-no-file", "unknown-command", "t-final-text"])
def test_argparse_errors_are_one_line(argv, tmp_path, capsys):
    out = sentinel_out(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--out", str(out)] if argv[0] == "run" else argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert_untouched(out)


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    _cli_refuses(["run", "--out", str(f), "--t-final", "1"], capsys, "--out")
    assert f.read_text() == "x"


def test_base_document_is_valid(tmp_path):
    """The unmutated base passes, so every refusal above is due to its mutation."""
    path = tmp_path / "ok.toml"
    path.write_text(toml_dumps(BASE))
    sc = load_scenario(path)
    assert [r.name for r in sc.robots] == ["r1", "r2"]
    # and it is the built-in default scenario, value for value (not merely "a Scenario")
    assert sc.to_document() == default_scenario().to_document()
    assert sc.source == str(path)


@pytest.mark.parametrize("first, second", [("r1", "r1_a"), ("r1_a", "r1"), ("a_b_c", "a_b"),
                                           ("a_b", "a_b_c"), ("a", "a_b_c")])
def test_a_name_that_is_another_plus_underscore_is_refused(first, second):
    """Signal labels are "<robot>_<signal>": "r1" and "r1_a" would be ambiguous."""
    from conftest import robot, scenario
    with pytest.raises(ScenarioError) as exc:
        scenario([robot(first, (0, 0, 0), (0, 0)), robot(second, (5, 5, 0), (1, 1))],
                 [("leader", first), ("leader", second)])
    assert exc.value.key == "robots[1].name"
    assert repr(first) in str(exc.value) and repr(second) in str(exc.value)


def test_names_that_only_share_a_prefix_are_accepted():
    from conftest import robot, scenario
    sc = scenario([robot(n, (3 * k, 0, 0), (0, 0)) for k, n in enumerate(("r1", "r10", "r1a", "r_2"))],
                  [("leader", n) for n in ("r1", "r10", "r1a", "r_2")])
    assert [r.name for r in sc.robots] == ["r1", "r10", "r1a", "r_2"]
