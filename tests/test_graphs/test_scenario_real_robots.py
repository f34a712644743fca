"""The optional real-robot keys of a scenario: ``[control]``, ``[noise]``, ``[safety]``,
``robots[].max_wheel_speed`` and ``robots[].body_radius``.

Without them a scenario is exactly today's (the paper's continuous-time run);
with them every value is checked. Each refusal is checked through two doors,
as in tests/test_graphs/test_scenario_refusals.py (the TOML writer is the shared one of
tests/conftest.py):

(a) the Python API: ``parse_scenario`` / ``load_scenario`` raise
    :class:`ScenarioError` whose ``str()`` is exactly ``"<file>: <key>: <reason>"``;
(b) the CLI, ``formation-sim run FILE --out DIR --quiet`` in-process (and a few
    in a subprocess): exit code 2, that one line on stderr, no traceback, and
    nothing written (a missing ``--out`` is not created, an existing one is
    left exactly as it was).

The CLI does not use the new keys yet, so only refusals go through it here.
"""

import copy
import importlib.resources
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation.cli import main
from graphs.scenario import (ADAPTATIONS, AVOIDANCES, ControlSpec, NoiseSpec, RobotSpec,
                             SafetySpec, Scenario, ScenarioError, default_scenario, load_scenario,
                             parse_scenario)

ROOT = Path(__file__).resolve().parents[2]
PAPER_TEXT = importlib.resources.files("graphs").joinpath("scenarios", "paper.toml").read_text()
BASE = tomllib.loads(PAPER_TEXT)
NEEDS_RATE = "needs control.rate (sampled-data control)"


# --------------------------------------------------------------------------- TOML writer

from conftest import (  # noqa: E402  (the shared TOML writer and refusal harness)
    assert_untouched, sentinel_out, toml_dumps, write_scenario_file)



def test_writer_round_trips():
    assert tomllib.loads(toml_dumps(BASE)) == BASE
    doc = _doc(control={"rate": 50.0, "delay_samples": 2}, noise={"pose_std": [0.0, 1e-3, 0.5]},
               safety={"avoidance": "field+cbf", "sensing_range": math.inf})
    assert toml_dumps(tomllib.loads(toml_dumps(doc))) == toml_dumps(doc)


# --------------------------------------------------------------------------- building documents


def _doc(robots=None, **tables):
    """A copy of the paper document with some tables set (``None`` deletes one).

    ``robots``: ``{index: {key: value}}`` merged into those ``[[robots]]`` tables.
    """
    doc = copy.deepcopy(BASE)
    for name, tbl in tables.items():
        if tbl is None:
            doc.pop(name, None)
        else:
            doc[name] = copy.deepcopy(tbl)
    for i, extra in (robots or {}).items():
        doc["robots"][i].update(extra)
    return doc


def _sampled(**control):
    return {"rate": 50.0, **control}


# --------------------------------------------------------------------------- refusals

# (id, document, key, reason): the message must be exactly "<file>: <key>: <reason>".
CASES = [
    # [control].rate
    ("rate-zero", _doc(control={"rate": 0.0}), "control.rate", "must be > 0, got 0"),
    ("rate-negative", _doc(control={"rate": -50}), "control.rate", "must be > 0, got -50"),
    ("rate-inf", _doc(control={"rate": math.inf}), "control.rate", "must be finite, got inf"),
    ("rate-nan", _doc(control={"rate": math.nan}), "control.rate", "must be finite, got nan"),
    ("rate-bool", _doc(control={"rate": True}), "control.rate", "must be a number, got a boolean"),
    ("rate-string", _doc(control={"rate": "50 Hz"}), "control.rate", "must be a number, got a string"),
    ("rate-list", _doc(control={"rate": [50.0]}), "control.rate", "must be a number, got a list"),
    ("rate-huge-integer", _doc(control={"rate": 10**400}), "control.rate",
     "must be a finite number, got an integer of 401 digits"),
    # [control].adaptation
    ("adaptation-unknown", _doc(control=_sampled(adaptation="fast")), "control.adaptation",
     "must be one of paper, normalized, got 'fast'"),
    ("adaptation-unknown-continuous", _doc(control={"adaptation": "Paper"}), "control.adaptation",
     "must be one of paper, normalized, got 'Paper'"),
    ("adaptation-not-string", _doc(control={"adaptation": 1}), "control.adaptation",
     "must be a string, got int"),
    # [control].zeta_step
    ("zeta-step-zero", _doc(control=_sampled(zeta_step=0.0)), "control.zeta_step", "must be > 0, got 0"),
    ("zeta-step-negative", _doc(control=_sampled(zeta_step=-0.3)), "control.zeta_step",
     "must be > 0, got -0.3"),
    ("zeta-step-inf", _doc(control=_sampled(zeta_step=math.inf)), "control.zeta_step",
     "must be finite, got inf (omit the key for no limit)"),
    ("zeta-step-nan", _doc(control=_sampled(zeta_step=math.nan)), "control.zeta_step",
     "must be finite, got nan"),
    ("zeta-step-bool", _doc(control=_sampled(zeta_step=False)), "control.zeta_step",
     "must be a number, got a boolean"),
    ("zeta-step-continuous", _doc(control={"zeta_step": 0.3}), "control.zeta_step",
     f"{NEEDS_RATE}, got 0.3"),
    # [control].delay_samples
    ("delay-negative", _doc(control=_sampled(delay_samples=-1)), "control.delay_samples",
     "must be an integer >= 0, got -1"),
    ("delay-float", _doc(control=_sampled(delay_samples=2.0)), "control.delay_samples",
     "must be an integer >= 0, got 2.0"),
    ("delay-fraction", _doc(control=_sampled(delay_samples=0.5)), "control.delay_samples",
     "must be an integer >= 0, got 0.5"),
    ("delay-bool", _doc(control=_sampled(delay_samples=True)), "control.delay_samples",
     "must be an integer >= 0, got a boolean"),
    ("delay-string", _doc(control=_sampled(delay_samples="2")), "control.delay_samples",
     "must be an integer >= 0, got a string"),
    ("delay-continuous", _doc(control={"delay_samples": 2}), "control.delay_samples",
     f"{NEEDS_RATE}, got 2"),
    ("delay-continuous-normalized", _doc(control={"adaptation": "normalized", "delay_samples": 1}),
     "control.delay_samples", f"{NEEDS_RATE}, got 1"),
    # [control] itself
    ("control-unknown-key", _doc(control=_sampled(period=0.02)), "control.period",
     "unknown key (allowed: adaptation, delay_samples, rate, zeta_step)"),
    ("control-unknown-key-continuous", _doc(control={"hold": "zoh"}), "control.hold",
     "unknown key (allowed: adaptation, delay_samples, rate, zeta_step)"),
    ("control-not-table", _doc(control=50.0), "control", "must be a table, got float"),
    # [noise]
    ("noise-continuous", _doc(noise={"pose_std": [0.01, 0.01, 0.005]}), "noise",
     f"{NEEDS_RATE}; remove [noise] for continuous time"),
    ("noise-continuous-all-zero", _doc(noise={"pose_std": [0.0, 0.0, 0.0], "seed": 0}), "noise",
     f"{NEEDS_RATE}; remove [noise] for continuous time"),
    ("noise-continuous-empty", _doc(noise={}), "noise",
     f"{NEEDS_RATE}; remove [noise] for continuous time"),
    ("noise-continuous-with-control", _doc(control={"adaptation": "normalized"}, noise={"seed": 3}),
     "noise", f"{NEEDS_RATE}; remove [noise] for continuous time"),
    ("pose-std-negative", _doc(control=_sampled(), noise={"pose_std": [0.01, -0.01, 0.0]}),
     "noise.pose_std[1]", "must be >= 0, got -0.01"),
    ("pose-std-negative-theta", _doc(control=_sampled(), noise={"pose_std": [0.0, 0.0, -1]}),
     "noise.pose_std[2]", "must be >= 0, got -1"),
    ("pose-std-two", _doc(control=_sampled(), noise={"pose_std": [0.01, 0.01]}), "noise.pose_std",
     "must be a list of 3 numbers, got [0.01, 0.01]"),
    ("pose-std-four", _doc(control=_sampled(), noise={"pose_std": [0.0, 0.0, 0.0, 0.0]}),
     "noise.pose_std", "must be a list of 3 numbers, got [0.0, 0.0, 0.0, 0.0]"),
    ("pose-std-scalar", _doc(control=_sampled(), noise={"pose_std": 0.01}), "noise.pose_std",
     "must be a list of 3 numbers, got 0.01"),
    ("pose-std-nan", _doc(control=_sampled(), noise={"pose_std": [0.0, 0.0, math.nan]}),
     "noise.pose_std[2]", "must be finite, got nan"),
    ("pose-std-inf", _doc(control=_sampled(), noise={"pose_std": [math.inf, 0.0, 0.0]}),
     "noise.pose_std[0]", "must be finite, got inf"),
    ("pose-std-string", _doc(control=_sampled(), noise={"pose_std": [0.0, "0.1", 0.0]}),
     "noise.pose_std[1]", "must be a number, got a string"),
    ("seed-negative", _doc(control=_sampled(), noise={"seed": -1}), "noise.seed",
     "must be an integer >= 0, got -1"),
    ("seed-float", _doc(control=_sampled(), noise={"seed": 1.5}), "noise.seed",
     "must be an integer >= 0, got 1.5"),
    ("seed-bool", _doc(control=_sampled(), noise={"seed": True}), "noise.seed",
     "must be an integer >= 0, got a boolean"),
    ("noise-unknown-key", _doc(control=_sampled(), noise={"std": [0.0, 0.0, 0.0]}), "noise.std",
     "unknown key (allowed: pose_std, seed)"),
    ("noise-not-table", _doc(control=_sampled(), noise=[0.01, 0.01, 0.0]), "noise",
     "must be a table, got a list"),
    # [safety]
    ("avoidance-unknown", _doc(safety={"avoidance": "potential"}), "safety.avoidance",
     "must be one of field, cbf, field+cbf, none, got 'potential'"),
    ("avoidance-spaced", _doc(safety={"avoidance": "field + cbf"}), "safety.avoidance",
     "must be one of field, cbf, field+cbf, none, got 'field + cbf'"),
    ("avoidance-bool", _doc(safety={"avoidance": False}), "safety.avoidance",
     "must be a string, got a boolean"),
    ("alpha-zero", _doc(safety={"avoidance": "cbf", "alpha": 0.0}), "safety.alpha", "must be > 0, got 0"),
    ("alpha-negative", _doc(safety={"alpha": -10}), "safety.alpha", "must be > 0, got -10"),
    ("alpha-inf", _doc(safety={"alpha": math.inf}), "safety.alpha", "must be finite, got inf"),
    ("alpha-nan", _doc(safety={"alpha": math.nan}), "safety.alpha", "must be finite, got nan"),
    ("alpha-string", _doc(safety={"alpha": "10"}), "safety.alpha", "must be a number, got a string"),
    ("sensing-range-zero", _doc(safety={"sensing_range": 0}), "safety.sensing_range",
     "must be > 0, got 0"),
    ("sensing-range-negative", _doc(safety={"sensing_range": -5.0}), "safety.sensing_range",
     "must be > 0, got -5"),
    ("sensing-range-inf", _doc(safety={"sensing_range": math.inf}), "safety.sensing_range",
     "must be finite, got inf (omit the key for unlimited)"),
    ("sensing-range-nan", _doc(safety={"sensing_range": math.nan}), "safety.sensing_range",
     "must be finite, got nan"),
    ("safety-unknown-key", _doc(safety={"avoidance": "cbf", "gamma": 1.0}), "safety.gamma",
     "unknown key (allowed: alpha, avoidance, sensing_range)"),
    ("safety-not-table", _doc(safety="cbf"), "safety", "must be a table, got a string"),
    # [[robots]]
    ("max-wheel-speed-zero", _doc(robots={1: {"max_wheel_speed": 0.0}}), "robots[1].max_wheel_speed",
     "must be > 0, got 0"),
    ("max-wheel-speed-negative", _doc(robots={0: {"max_wheel_speed": -20}}),
     "robots[0].max_wheel_speed", "must be > 0, got -20"),
    ("max-wheel-speed-inf", _doc(robots={1: {"max_wheel_speed": math.inf}}),
     "robots[1].max_wheel_speed", "must be finite, got inf (omit the key for unlimited)"),
    ("max-wheel-speed-minus-inf", _doc(robots={1: {"max_wheel_speed": -math.inf}}),
     "robots[1].max_wheel_speed", "must be finite, got -inf (omit the key for unlimited)"),
    ("max-wheel-speed-nan", _doc(robots={0: {"max_wheel_speed": math.nan}}),
     "robots[0].max_wheel_speed", "must be finite, got nan"),
    ("max-wheel-speed-bool", _doc(robots={0: {"max_wheel_speed": True}}),
     "robots[0].max_wheel_speed", "must be a number, got a boolean"),
    ("max-wheel-speed-string", _doc(robots={1: {"max_wheel_speed": "20 rad/s"}}),
     "robots[1].max_wheel_speed", "must be a number, got a string"),
    ("body-radius-negative", _doc(robots={1: {"body_radius": -0.1}}), "robots[1].body_radius",
     "must be >= 0, got -0.1"),
    ("body-radius-inf", _doc(robots={0: {"body_radius": math.inf}}), "robots[0].body_radius",
     "must be finite, got inf"),
    ("body-radius-nan", _doc(robots={0: {"body_radius": math.nan}}), "robots[0].body_radius",
     "must be finite, got nan"),
    ("body-radius-bool", _doc(robots={1: {"body_radius": False}}), "robots[1].body_radius",
     "must be a number, got a boolean"),
    ("robot-unknown-key-lists-new-keys", _doc(robots={0: {"max_speed": 1.0}}), "robots[0].max_speed",
     "unknown key (allowed: a_hat, body_radius, d_hat, gamma, half_axle, max_wheel_speed, name, "
     "offset, omega1, omega2, pose, wheel_radius, zeta); did you mean `max_wheel_speed`?"),
]
CASE_IDS = [c[0] for c in CASES]
assert len(set(CASE_IDS)) == len(CASE_IDS)


def _write(tmp_path, doc, name="bad.toml"):
    return write_scenario_file(tmp_path, doc, name)


def _sentinel_out(tmp_path):
    return sentinel_out(tmp_path, "kept")


def _cli_refuses(argv, capsys, message):
    code = main(argv)
    cap = capsys.readouterr()
    assert code == 2, cap
    assert cap.out == ""
    assert "Traceback" not in cap.err
    assert cap.err.endswith("\n") and cap.err.count("\n") == 1, cap.err
    assert message in cap.err, (message, cap.err)
    return cap.err


@pytest.mark.parametrize("case_id, doc, key, reason", CASES, ids=CASE_IDS)
def test_refused(case_id, doc, key, reason, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = _write(tmp_path, doc)
    expected = f"{path}: {key}: {reason}"
    # (a) Python API: parse_scenario on the dict, and load_scenario on the file
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(tomllib.loads(path.read_text()), source=str(path))
    assert str(exc.value) == expected
    assert (exc.value.source, exc.value.key, exc.value.reason) == (str(path), key, reason)
    with pytest.raises(ScenarioError) as exc2:
        load_scenario(path)
    assert str(exc2.value) == expected
    # the document built in Python (before TOML) is refused the same way
    with pytest.raises(ScenarioError) as exc3:
        parse_scenario(copy.deepcopy(doc), source=str(path))
    assert str(exc3.value) == expected
    # (b) CLI: exit 2, exactly that line, no --out folder created ...
    out = tmp_path / "out"
    err = _cli_refuses(["run", str(path), "--out", str(out), "--quiet"], capsys, expected)
    assert err.endswith(expected + "\n")
    assert not out.exists()
    # ... and an existing one left as it was
    kept = _sentinel_out(tmp_path)
    _cli_refuses(["run", str(path), "--out", str(kept), "--quiet"], capsys, expected)
    assert_untouched(kept)
    assert sorted(os.listdir(tmp_path)) == ["bad.toml", "kept"]  # no default out/<stem> either


def _cli_subprocess(args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "formation.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=120)


@pytest.mark.parametrize("case_id", ["rate-nan", "noise-continuous", "delay-float",
                                     "max-wheel-speed-inf", "avoidance-unknown"])
def test_subprocess_refuses_without_traceback(case_id, tmp_path):
    _, doc, key, reason = CASES[CASE_IDS.index(case_id)]
    path = _write(tmp_path, doc)
    out = tmp_path / "out"
    proc = _cli_subprocess(["run", str(path), "--out", str(out), "--quiet"], cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == "" and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.endswith(f"{path}: {key}: {reason}\n")
    assert not out.exists()


def test_first_problem_wins_and_names_one_key():
    # a bad robot key is reported before the new tables, which are read last
    doc = _doc(robots={1: {"omega2": 2.0}}, control={"rate": -1.0})
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(doc, source="s.toml")
    assert exc.value.key == "robots[1].omega2"
    # the value of a key is checked before whether it needs a rate
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_doc(control={"delay_samples": -1}), source="s.toml")
    assert str(exc.value) == "s.toml: control.delay_samples: must be an integer >= 0, got -1"
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_doc(noise={"pose_std": [-1.0, 0.0, 0.0]}), source="s.toml")
    assert str(exc.value) == "s.toml: noise.pose_std[0]: must be >= 0, got -1"


# --------------------------------------------------------------------------- accepted values


def _parse(doc, source="ok.toml"):
    return parse_scenario(doc, source=source)


def test_default_scenario_is_continuous_with_the_field():
    sc = default_scenario()
    assert sc.control == ControlSpec() and sc.control.rate is None
    assert not sc.control.sampled and sc.control.period is None
    assert sc.control.adaptation == "paper" and sc.control.zeta_step is None
    assert sc.control.delay_samples == 0
    assert sc.noise == NoiseSpec() and sc.noise.pose_std == (0.0, 0.0, 0.0) and sc.noise.seed == 0
    assert not sc.noise.active
    assert sc.safety == SafetySpec() and sc.safety.avoidance == "field"
    assert sc.safety.field and not sc.safety.cbf
    assert sc.safety.alpha == 10.0 and sc.safety.sensing_range == math.inf
    for r in sc.robots:
        assert r.max_wheel_speed == math.inf and r.body_radius == 0.0
    doc = sc.to_document()
    assert not {"control", "noise", "safety"} & set(doc)
    for rd in doc["robots"]:
        assert "max_wheel_speed" not in rd and "body_radius" not in rd
    assert sc.describe_control() == "continuous time"


def test_default_document_is_todays():
    """to_document() of the paper file has exactly the keys it had before the new ones."""
    doc = default_scenario().to_document()
    assert set(doc) == {"title", "simulation", "gains", "reference", "graph", "robots", "obstacles"}
    assert [set(r) for r in doc["robots"]] == [
        {"name", "pose", "zeta", "offset", "wheel_radius", "half_axle", "omega1", "omega2", "gamma",
         "a_hat", "d_hat"}] * 2
    # and it is the file, value for value (the file spells every default out except these)
    for k in ("simulation", "gains", "obstacles"):
        assert doc[k] == BASE[k]


def test_full_sampled_scenario():
    doc = _doc(control={"rate": 50.0, "adaptation": "normalized", "zeta_step": 0.3, "delay_samples": 2},
               noise={"pose_std": [0.01, 0.01, 0.005], "seed": 7},
               safety={"avoidance": "field+cbf", "alpha": 5.0, "sensing_range": 3.0},
               robots={0: {"max_wheel_speed": 20.0, "body_radius": 0.2}, 1: {"body_radius": 0.3}})
    sc = _parse(doc)
    assert sc.control == ControlSpec(rate=50.0, adaptation="normalized", zeta_step=0.3, delay_samples=2)
    assert sc.control.sampled and sc.control.period == pytest.approx(0.02)
    assert sc.noise == NoiseSpec(pose_std=(0.01, 0.01, 0.005), seed=7) and sc.noise.active
    assert sc.safety == SafetySpec(avoidance="field+cbf", alpha=5.0, sensing_range=3.0)
    assert sc.safety.field and sc.safety.cbf
    r1, r2 = sc.robots
    assert (r1.max_wheel_speed, r1.body_radius) == (20.0, 0.2)
    assert (r2.max_wheel_speed, r2.body_radius) == (math.inf, 0.3)
    assert sc.describe_control() == ("sampled at 50 Hz, normalized adaptation, |zeta step| <= 0.3, "
                                     "delay 2 samples, pose noise (0.01, 0.01, 0.005)")
    # everything else is the paper's
    base = default_scenario()
    assert sc.replace(control=base.control, noise=base.noise, safety=base.safety,
                      robots=base.robots, source=base.source) == base
    back = sc.to_document()
    assert back["control"] == doc["control"] and back["noise"] == doc["noise"]
    assert back["safety"] == doc["safety"]
    assert back["robots"][0]["max_wheel_speed"] == 20.0 and "max_wheel_speed" not in back["robots"][1]
    assert parse_scenario(back, source="ok.toml") == sc


def test_types_are_normalised():
    sc = _parse(_doc(control={"rate": 50, "zeta_step": 1, "delay_samples": 3},
                     noise={"pose_std": [0, 0, 1], "seed": 2**70},
                     safety={"alpha": 2, "sensing_range": 4},
                     robots={0: {"max_wheel_speed": 20, "body_radius": 0}}))
    assert type(sc.control.rate) is float and sc.control.rate == 50.0
    assert type(sc.control.zeta_step) is float
    assert type(sc.control.delay_samples) is int and sc.control.delay_samples == 3
    assert sc.noise.pose_std == (0.0, 0.0, 1.0) and all(type(s) is float for s in sc.noise.pose_std)
    assert type(sc.noise.seed) is int and sc.noise.seed == 2**70
    assert type(sc.safety.alpha) is float and type(sc.safety.sensing_range) is float
    assert type(sc.robots[0].max_wheel_speed) is float and type(sc.robots[0].body_radius) is float


@pytest.mark.parametrize("tables", [
    {"control": {}},
    {"control": {"adaptation": "paper", "delay_samples": 0}},
    {"safety": {}},
    {"safety": {"avoidance": "field", "alpha": 10.0}},
    {"control": {}, "safety": {"alpha": 10}},
], ids=["empty-control", "explicit-control-defaults", "empty-safety", "explicit-safety-defaults",
        "both"])
def test_explicit_defaults_equal_absent(tables):
    """A table that spells out the defaults is the same scenario as no table (and is written back as none)."""
    base = default_scenario()
    sc = parse_scenario(_doc(**tables), source=base.source)
    assert sc == base
    assert sc.to_document() == base.to_document()


def test_explicit_robot_defaults_equal_absent():
    base = default_scenario()
    sc = parse_scenario(_doc(robots={0: {"body_radius": 0.0}, 1: {"body_radius": 0}}), source=base.source)
    assert sc == base and sc.to_document() == base.to_document()


def test_sampled_scenario_with_all_zero_noise():
    sc = _parse(_doc(control={"rate": 20.0}, noise={"pose_std": [0.0, 0.0, 0.0], "seed": 0}))
    assert sc.control.sampled and sc.noise == NoiseSpec() and not sc.noise.active
    assert "noise" not in sc.to_document()  # equal to "no noise": written back as no table
    assert sc.describe_control() == "sampled at 20 Hz"


def test_noise_seed_alone_is_kept():
    sc = _parse(_doc(control={"rate": 20.0}, noise={"seed": 5}))
    assert sc.noise == NoiseSpec(seed=5)
    assert sc.to_document()["noise"] == {"pose_std": [0.0, 0.0, 0.0], "seed": 5}


def test_continuous_time_may_use_normalized_adaptation():
    sc = _parse(_doc(control={"adaptation": "normalized", "delay_samples": 0}))
    assert not sc.control.sampled and sc.control.adaptation == "normalized"
    assert sc.describe_control() == "continuous time, normalized adaptation"
    assert sc.to_document()["control"] == {"adaptation": "normalized", "delay_samples": 0}


def test_rate_period_longer_than_output_step_is_allowed():
    sc = _parse(_doc(control={"rate": 2.0}))  # period 0.5 s, output_step 0.05 s
    assert sc.control.period == 0.5 > sc.simulation.output_step
    sc = _parse(_doc(control={"rate": 1e-3}))  # period 1000 s, longer than the horizon
    assert sc.control.period == pytest.approx(1000.0)


@pytest.mark.parametrize("avoidance, field, cbf", [
    ("field", True, False), ("cbf", False, True), ("field+cbf", True, True), ("none", False, False)])
def test_avoidance_choices(avoidance, field, cbf):
    assert set(AVOIDANCES) == {"field", "cbf", "field+cbf", "none"}
    sc = _parse(_doc(safety={"avoidance": avoidance}))
    assert (sc.safety.avoidance, sc.safety.field, sc.safety.cbf) == (avoidance, field, cbf)
    assert len(sc.obstacles) == 2  # the obstacles stay; avoidance says how they are avoided
    assert SafetySpec(avoidance=avoidance).field == field and SafetySpec(avoidance=avoidance).cbf == cbf


def test_adaptation_choices():
    assert ADAPTATIONS == ("paper", "normalized")
    for a in ADAPTATIONS:
        assert _parse(_doc(control={"rate": 10.0, "adaptation": a})).control.adaptation == a


def test_delay_zero_needs_no_rate_and_is_the_default():
    assert _parse(_doc(control={"delay_samples": 0})).control == ControlSpec()


def test_describe_control():
    sc = default_scenario()
    cases = [
        (ControlSpec(), NoiseSpec(), "continuous time"),
        (ControlSpec(rate=50.0), NoiseSpec(), "sampled at 50 Hz"),
        (ControlSpec(rate=12.5, delay_samples=1), NoiseSpec(), "sampled at 12.5 Hz, delay 1 sample"),
        (ControlSpec(rate=50.0, adaptation="normalized", delay_samples=2),
         NoiseSpec(pose_std=(0.01, 0.01, 0.005), seed=3),
         "sampled at 50 Hz, normalized adaptation, delay 2 samples, pose noise (0.01, 0.01, 0.005)"),
        (ControlSpec(rate=100.0, zeta_step=0.25), NoiseSpec(pose_std=(0.0, 0.0, 0.01)),
         "sampled at 100 Hz, |zeta step| <= 0.25, pose noise (0, 0, 0.01)"),
    ]
    for control, noise, text in cases:
        line = sc.replace(control=control, noise=noise).describe_control()
        assert line == text and "\n" not in line


def test_control_spec_properties():
    assert ControlSpec().sampled is False and ControlSpec().period is None
    c = ControlSpec(rate=40.0)
    assert c.sampled is True and c.period == 0.025
    with pytest.raises(AttributeError):
        c.rate = 10.0  # frozen


def test_dataclass_defaults():
    assert ControlSpec() == ControlSpec(rate=None, adaptation="paper", zeta_step=None, delay_samples=0)
    assert NoiseSpec() == NoiseSpec(pose_std=(0.0, 0.0, 0.0), seed=0)
    assert SafetySpec() == SafetySpec(avoidance="field", alpha=10.0, sensing_range=math.inf)
    r = RobotSpec(name="r", pose=(0.0, 0.0, 0.0), wheel_radius=0.25, half_axle=0.75, omega1=0.1,
                  omega2=1.0)
    assert r.max_wheel_speed == math.inf and r.body_radius == 0.0
    fields = {f.name: f.default for f in Scenario.__dataclass_fields__.values()}
    assert fields["control"] == ControlSpec() and fields["noise"] == NoiseSpec()
    assert fields["safety"] == SafetySpec()


def test_derived_scenarios_keep_the_new_values():
    import networkx as nx

    doc = _doc(control={"rate": 50.0, "delay_samples": 1}, noise={"pose_std": [0.01, 0.0, 0.0]},
               safety={"avoidance": "cbf", "sensing_range": 6.0},
               robots={0: {"max_wheel_speed": 15.0}, 1: {"body_radius": 0.4}})
    sc = _parse(doc)
    for derived in (sc.without_obstacles(), sc.with_simulation(t_final=5.0),
                    sc.with_graph(nx.DiGraph([("leader", "r1"), ("leader", "r2")])),
                    sc.replace(k1=3.0)):
        assert (derived.control, derived.noise, derived.safety) == (sc.control, sc.noise, sc.safety)
        assert [(r.max_wheel_speed, r.body_radius) for r in derived.robots] == [(15.0, 0.0), (math.inf, 0.4)]
    assert sc.without_obstacles().obstacles == () and sc.without_obstacles().safety.cbf
    # a derived copy is checked as a file is: a delay without a rate is refused at once
    with pytest.raises(ScenarioError) as exc:
        sc.replace(control=ControlSpec(delay_samples=2))
    assert exc.value.key == "control.delay_samples"


# --------------------------------------------------------------------------- round trip


def test_round_trip_default():
    sc = default_scenario()
    assert parse_scenario(sc.to_document(), source=sc.source) == sc
    assert parse_scenario(tomllib.loads(toml_dumps(sc.to_document())), source=sc.source) == sc


def test_round_trip_sampled_file(tmp_path):
    doc = _doc(control={"rate": 25.0, "adaptation": "normalized", "zeta_step": 0.1, "delay_samples": 4},
               noise={"pose_std": [0.02, 0.03, 0.001], "seed": 11},
               safety={"avoidance": "none", "alpha": 1.5},
               robots={1: {"max_wheel_speed": 8.0, "body_radius": 0.35}})
    path = _write(tmp_path, doc, "ok.toml")
    sc = load_scenario(path)
    again = _write(tmp_path, sc.to_document(), "again.toml")
    assert load_scenario(again).replace(source=sc.source) == sc
    assert parse_scenario(sc.to_document(), source=sc.source) == sc


_pos = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)
_nonneg = st.one_of(st.just(0.0), st.floats(min_value=0.0, max_value=10.0, allow_nan=False))


@st.composite
def _real_robot_documents(draw):
    """A paper document with a random choice of the new tables and keys (all valid)."""
    doc = copy.deepcopy(BASE)
    rate = draw(st.one_of(st.none(), _pos))
    control = {}
    if rate is not None:
        control["rate"] = rate
    if draw(st.booleans()):
        control["adaptation"] = draw(st.sampled_from(ADAPTATIONS))
    if rate is not None and draw(st.booleans()):
        control["zeta_step"] = draw(_pos)
    if draw(st.booleans()):
        control["delay_samples"] = draw(st.integers(0, 50)) if rate is not None else 0
    if control or draw(st.booleans()):
        doc["control"] = control
    if rate is not None and draw(st.booleans()):
        noise = {}
        if draw(st.booleans()):
            noise["pose_std"] = draw(st.lists(_nonneg, min_size=3, max_size=3))
        if draw(st.booleans()):
            noise["seed"] = draw(st.integers(0, 2**128))
        doc["noise"] = noise
    if draw(st.booleans()):
        safety = {}
        if draw(st.booleans()):
            safety["avoidance"] = draw(st.sampled_from(AVOIDANCES))
        if draw(st.booleans()):
            safety["alpha"] = draw(_pos)
        if draw(st.booleans()):
            safety["sensing_range"] = draw(_pos)
        doc["safety"] = safety
    for r in doc["robots"]:
        if draw(st.booleans()):
            r["max_wheel_speed"] = draw(_pos)
        if draw(st.booleans()):
            r["body_radius"] = draw(_nonneg)
    return doc


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_real_robot_documents())
def test_round_trip_random(doc):
    sc = parse_scenario(doc, source="random.toml")
    # the values read are the values written
    c = doc.get("control", {})
    assert sc.control.rate == c.get("rate") and sc.control.zeta_step == c.get("zeta_step")
    assert sc.control.adaptation == c.get("adaptation", "paper")
    assert sc.control.delay_samples == c.get("delay_samples", 0)
    n = doc.get("noise", {})
    assert sc.noise == NoiseSpec(tuple(n.get("pose_std", (0.0, 0.0, 0.0))), n.get("seed", 0))
    s = doc.get("safety", {})
    assert sc.safety == SafetySpec(s.get("avoidance", "field"), s.get("alpha", 10.0),
                                   s.get("sensing_range", math.inf))
    for r, rd in zip(sc.robots, doc["robots"]):
        assert r.max_wheel_speed == rd.get("max_wheel_speed", math.inf)
        assert r.body_radius == rd.get("body_radius", 0.0)
    # and they survive to_document, as a dict and as TOML text
    back = sc.to_document()
    assert parse_scenario(back, source="random.toml") == sc
    assert parse_scenario(tomllib.loads(toml_dumps(back)), source="random.toml") == sc
    assert parse_scenario(back, source="random.toml").to_document() == back
    # absent (or default-valued) tables are left out
    assert ("control" in back) == (sc.control != ControlSpec())
    assert ("noise" in back) == (sc.noise != NoiseSpec())
    assert ("safety" in back) == (sc.safety != SafetySpec())
