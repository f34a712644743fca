"""The new [reference] keys (docs/departures.md §22): waypoints, speed, closed, estimate, theta.

Read, checked, written back (the run folder's scenario.toml reads back to the same
scenario), built from Python, swept over; and every refusal is one line naming the
file, the key and the reason, exit 2 from the CLI, nothing written.
"""

import copy
import math
import tomllib
from pathlib import Path

import pytest

from conftest import BASE, assert_untouched, sentinel_out, toml_dumps, write_scenario_file
from formation.cli import main
from graphs.scenario import (ReferenceSpec, RobotSpec, ScenarioError, default_scenario,
                             load_scenario, parse_scenario)
from graphs.sweep_file import expand_sweep, parse_sweep
from graphs.writer import scenario_toml

ROOT = Path(__file__).resolve().parents[2]
LOOP = [[0.0, 0.0], [10.0, 0.0], [14.0, 6.0], [8.0, 12.0], [-2.0, 9.0]]
LOOP_LENGTH = sum(math.dist(LOOP[k], LOOP[(k + 1) % 5]) for k in range(5))
OPEN_LENGTH = LOOP_LENGTH - math.dist(LOOP[-1], LOOP[0])


def waypoint_doc(t_final=30.0, closed=True, **ref):
    """The paper's two robots behind a waypoint leader (no a_hat: a is known)."""
    doc = copy.deepcopy(BASE)
    doc["simulation"]["t_final"] = t_final
    doc["reference"] = {"waypoints": copy.deepcopy(LOOP), "speed": 0.8, "closed": closed, **ref}
    doc["obstacles"] = []
    for r in doc["robots"]:
        r.pop("a_hat", None)
    return doc


def still_doc(**ref):
    doc = copy.deepcopy(BASE)
    doc["reference"] = {"rho": ["2.0", "-1.5"], "a": [1.0, 1.0], "theta": 0.5, **ref}
    doc["obstacles"] = []
    if ref.get("estimate") == "d":
        for r in doc["robots"]:
            r.pop("a_hat", None)
    return doc


def paper_without_a_hat():
    """The paper's scenario without its obstacles, every a_hat at the default."""
    sc = default_scenario().without_obstacles()
    return sc.replace(robots=tuple(RobotSpec(**{**r.__dict__, "a_hat": (0.0, 0.0)})
                                   for r in sc.robots))


# --------------------------------------------------------------------------- reading


def test_a_waypoint_reference_is_rho_spline_a_one_d_zero_estimating_d():
    sc = parse_scenario(waypoint_doc(), source="wp")
    ref = sc.reference
    assert ref.is_waypoints and ref.closed and ref.speed == 0.8
    assert ref.a == (1.0, 1.0) and ref.d == (0.0, 0.0) and ref.estimate == "d"
    assert ref.path.duration == pytest.approx(LOOP_LENGTH / 0.8, rel=1e-14)
    assert ref.rho[0](12.5) == pytest.approx(10.0, abs=1e-12)  # W_1 at t_1 = 10 m / 0.8 m/s
    assert ref.rho[1](12.5) == pytest.approx(0.0, abs=1e-12)
    # a is known: the unpinned robot's a_hat is a
    assert sc.robot("r2").a_hat == (1.0, 1.0)


def test_estimate_defaults_by_kind_and_can_be_chosen():
    assert default_scenario().reference.estimate == "a+d"
    sc = parse_scenario(waypoint_doc(estimate="a+d"), source="wp")
    assert sc.reference.estimate == "a+d" and sc.robot("r2").a_hat == (0.0, 0.0)
    doc = copy.deepcopy(BASE)
    doc["reference"]["estimate"] = "d"
    for r in doc["robots"]:
        r.pop("a_hat", None)
    sc = parse_scenario(doc, source="paper-d")
    assert sc.reference.estimate == "d" and sc.robot("r2").a_hat == sc.reference.a == (1.0, 10.0)


@pytest.mark.parametrize("doc", [waypoint_doc(), waypoint_doc(estimate="a+d"),
                                 waypoint_doc(t_final=20.0, closed=False),
                                 still_doc(), still_doc(estimate="d")],
                         ids=["loop-d", "loop-a+d", "open", "still", "still-d"])
def test_written_back_it_reads_back_the_same(doc, tmp_path):
    sc = parse_scenario(doc, source="s.toml")
    text = scenario_toml(sc)
    back = parse_scenario(tomllib.loads(text), source="s.toml")
    assert back == sc and back.to_document() == sc.to_document()
    written = tomllib.loads(text)["reference"]
    # an estimate only where it is not its kind's default; theta where given
    default = "d" if sc.reference.is_waypoints else "a+d"
    assert ("estimate" in written) == (sc.reference.estimate != default)
    assert written.get("theta") == sc.reference.theta
    if sc.reference.estimate == "d":
        assert all("a_hat" not in r for r in tomllib.loads(text)["robots"])


def test_the_example_file_reads():
    sc = load_scenario(ROOT / "examples" / "waypoint_loop.toml")
    assert sc.reference.path.duration * 2 == pytest.approx(sc.simulation.t_final, abs=0.01)


# --------------------------------------------------------------------------- from Python


def test_python_reference_spec_of_waypoints():
    base = paper_without_a_hat().with_simulation(t_final=30.0)
    sc = base.replace(reference=ReferenceSpec(waypoints=LOOP, speed=0.8, closed=True))
    assert sc.reference.path is not None and sc.reference.estimate == "d"
    assert sc.robot("r2").a_hat == (1.0, 1.0)  # the default a_hat stands for "a is known"
    # an a_hat that is neither a nor the default is kept, and refused: a is not estimated
    with pytest.raises(ScenarioError) as exc:
        base.replace(reference=ReferenceSpec(waypoints=LOOP, speed=0.8, closed=True),
                     robots=tuple(RobotSpec(**{**r.__dict__, "a_hat": (0.8, 1.2)})
                                  for r in base.robots))
    assert exc.value.key == "robots[0].a_hat" and 'estimate = "d"' in exc.value.reason
    with pytest.raises(ScenarioError) as exc:  # the paper's own a_hat (0.8, 1.2) of r2
        default_scenario().replace(reference=ReferenceSpec(waypoints=LOOP, speed=0.8,
                                                           closed=True))
    assert exc.value.key == "robots[1].a_hat"


@pytest.mark.parametrize("extra, key", [({"rho": ("t", "t")}, "reference.rho"),
                                        ({"a": (2.0, 1.0)}, "reference.a"),
                                        ({"d": (0.0, 1.0)}, "reference.d")])
def test_python_waypoints_with_rho_a_or_d_are_refused_not_dropped(extra, key):
    with pytest.raises(ScenarioError) as exc:
        paper_without_a_hat().replace(reference=ReferenceSpec(waypoints=LOOP, speed=0.8,
                                                              closed=True, **extra))
    assert exc.value.key == key


def test_still_reference_helper():
    ref = ReferenceSpec.still((20.0, -3.5), theta=1.2)
    sc = default_scenario().without_obstacles().replace(reference=ref)
    assert sc.reference.theta == 1.2 and sc.reference.estimate == "a+d"
    assert sc.reference.rho[0](7.0) == 20.0 and sc.reference.rho[1].d1(7.0) == 0.0
    d = ReferenceSpec.still((0.0, 0.0), theta=0.0, estimate="d")
    assert paper_without_a_hat().replace(reference=d).reference.estimate == "d"


# --------------------------------------------------------------------------- sweeps


def test_a_grid_over_the_speed(tmp_path):
    (tmp_path / "loop.toml").write_text(toml_dumps(waypoint_doc()))
    sweep = parse_sweep('base = "loop.toml"\n[grid]\n"reference.speed" = [0.5, 0.8, 1.25]\n',
                        source="sw.toml", base_dir=tmp_path)
    runs = expand_sweep(sweep)
    assert [r.values["reference.speed"] for r in runs] == [0.5, 0.8, 1.25]
    for r in runs:
        v = r.values["reference.speed"]
        assert r.scenario.reference.path.duration == pytest.approx(LOOP_LENGTH / v, rel=1e-14)


def test_a_grid_over_the_speed_refuses_a_path_too_short(tmp_path):
    # open, 10 m + 7.2 m + ...: at 2 m/s the path ends before t_final = 30 s
    (tmp_path / "open.toml").write_text(toml_dumps(waypoint_doc(t_final=30.0, closed=False)))
    with pytest.raises(ScenarioError) as exc:
        parse_sweep('base = "open.toml"\n[grid]\n"reference.speed" = [0.8, 2.0]\n',
                    source="sw.toml", base_dir=tmp_path)
    msg = str(exc.value)
    assert msg.startswith("sw.toml: [grid] reference.speed = 2.0 (run 1)")
    assert "reference.waypoints" in msg and "before simulation.t_final" in msg


# --------------------------------------------------------------------------- refusals


def _with(doc_fn, **changes):
    def make():
        doc = doc_fn()
        for path, value in changes.items():
            node = doc
            keys = path.split("/")
            for k in keys[:-1]:
                node = node[int(k)] if isinstance(node, list) else node[k]
            last = int(keys[-1]) if isinstance(node, list) else keys[-1]
            if value is _DEL:
                del node[last]
            else:
                node[last] = value
        return doc
    return make


_DEL = object()
CASES = [
    ("waypoints-and-rho", _with(waypoint_doc, **{"reference/rho": ["t", "t"]}), "reference.rho",
     ["cannot be given with reference.waypoints"]),
    ("waypoints-and-a", _with(waypoint_doc, **{"reference/a": [1.0, 1.0]}), "reference.a",
     ["cannot be given with reference.waypoints"]),
    ("waypoints-and-d", _with(waypoint_doc, **{"reference/d": [0.0, 1.0]}), "reference.d",
     ["cannot be given with reference.waypoints"]),
    ("one-waypoint", _with(waypoint_doc, **{"reference/waypoints": [[0.0, 0.0]]}),
     "reference.waypoints", ["at least 2"]),
    ("waypoints-not-a-list", _with(waypoint_doc, **{"reference/waypoints": "loop"}),
     "reference.waypoints", ["at least 2"]),
    ("waypoint-not-a-pair", _with(waypoint_doc, **{"reference/waypoints/2": [1.0]}),
     "reference.waypoints[2]", ["list of 2 numbers"]),
    ("waypoint-nan", _with(waypoint_doc, **{"reference/waypoints/1/1": math.nan}),
     "reference.waypoints[1][1]", ["must be finite"]),
    ("waypoint-string", _with(waypoint_doc, **{"reference/waypoints/1/0": "10"}),
     "reference.waypoints[1][0]", ["must be a number"]),
    ("repeated-waypoint", _with(waypoint_doc, **{"reference/waypoints/2": [10.0, 0.0]}),
     "reference.waypoints[2]", ["repeats waypoints[1]", "length 0"]),
    ("closed-repeats-first", _with(waypoint_doc, **{"reference/waypoints/4": [0.0, 0.0]}),
     "reference.waypoints[4]", ["repeats waypoints[0]", "do not repeat it"]),
    ("closed-two-points", _with(waypoint_doc, **{"reference/waypoints": [[0.0, 0.0], [5.0, 0.0]]}),
     "reference.waypoints", ["at least 3"]),
    ("reverses", _with(waypoint_doc, **{"reference/waypoints": [[0.0, 0.0], [5.0, 0.0],
                                                                [10.0, 0.0]]}),
     "reference.waypoints", ["reverses on itself"]),
    ("speed-zero", _with(waypoint_doc, **{"reference/speed": 0.0}), "reference.speed",
     ["must be > 0"]),
    ("speed-negative", _with(waypoint_doc, **{"reference/speed": -0.8}), "reference.speed",
     ["must be > 0"]),
    ("speed-missing", _with(waypoint_doc, **{"reference/speed": _DEL}), "reference.speed",
     ["missing required key"]),
    ("speed-inf", _with(waypoint_doc, **{"reference/speed": math.inf}), "reference.speed",
     ["must be finite"]),
    ("closed-not-bool", _with(waypoint_doc, **{"reference/closed": "yes"}), "reference.closed",
     ["true or false"]),
    ("open-path-too-short", lambda: waypoint_doc(t_final=60.0, closed=False),
     "reference.waypoints", [f"the open path ends at t = {OPEN_LENGTH / 0.8:.6g} s",
                             "before simulation.t_final = 60"]),
    ("speed-without-waypoints", _with(lambda: copy.deepcopy(BASE), **{"reference/speed": 0.8}),
     "reference.speed", ["only with reference.waypoints"]),
    ("closed-without-waypoints", _with(lambda: copy.deepcopy(BASE), **{"reference/closed": True}),
     "reference.closed", ["only with reference.waypoints"]),
    ("unknown-estimate", _with(waypoint_doc, **{"reference/estimate": "a"}),
     "reference.estimate", ["must be one of a+d, d", "'a'"]),
    ("estimate-not-string", _with(lambda: copy.deepcopy(BASE), **{"reference/estimate": 1}),
     "reference.estimate", ["must be a string"]),
    ("a-hat-with-waypoints", _with(waypoint_doc, **{"robots/1/a_hat": [1.0, 1.0]}),
     "robots[1].a_hat", ['estimate = "d"', "remove a_hat"]),
    ("a-hat-with-estimate-d", _with(lambda: copy.deepcopy(BASE), **{"reference/estimate": "d"}),
     "robots[1].a_hat", ['estimate = "d"', "a_hat = a = [1.0, 10.0]"]),
    ("theta-with-moving-rho", _with(lambda: copy.deepcopy(BASE), **{"reference/theta": 0.5}),
     "reference.theta", ["only for a reference that never moves", "this one moves"]),
    ("theta-with-waypoints", _with(waypoint_doc, **{"reference/theta": 0.5}),
     "reference.theta", ["a waypoint path moves"]),
    ("still-without-theta", _with(still_doc, **{"reference/theta": _DEL}), "reference",
     ["never moves", "reference.theta"]),
    ("theta-not-a-number", _with(still_doc, **{"reference/theta": "north"}), "reference.theta",
     ["must be a number"]),
    ("theta-nan", _with(still_doc, **{"reference/theta": math.nan}), "reference.theta",
     ["must be finite"]),
    ("still-estimated-heading", _with(still_doc, **{"reference/heading": "estimated"}),
     "reference.heading", ["a still reference has none"]),
    ("unknown-reference-key", _with(waypoint_doc, **{"reference/loop": True}), "reference.loop",
     ["unknown key", "waypoints"]),
]


@pytest.mark.parametrize("case_id, make, key, fragments", CASES, ids=[c[0] for c in CASES])
def test_refused(case_id, make, key, fragments, tmp_path, capsys):
    path = write_scenario_file(tmp_path, make())
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{path}: {key}: "), msg
    for frag in fragments:
        assert frag in msg, (frag, msg)
    assert exc.value.key == key
    out = sentinel_out(tmp_path)
    code = main(["run", str(path), "--out", str(out), "--quiet"])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == "" and cap.err.count("\n") == 1 and msg in cap.err
    assert "Traceback" not in cap.err
    assert_untouched(out)
