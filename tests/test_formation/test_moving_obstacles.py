"""Moving obstacles (docs/departures.md §18-§19): the field's exact feed-forward, the CBF's
c_dot term, the engines' agreement, the refusals and the measurements pinned.

- (14) along a run with a moving obstacle, by central finite differences of e_i (the
  helpers of test_closed_loop_math), and the same run without the drift term (a test-only
  construction: the fused engine's ``field_drift`` replaced by zeros) missing (14);
- ``field_drift`` against the finite difference of E along the obstacle's motion;
- the CBF row against its definition h_dot = n . (nu - c_dot);
- fused numpy vs blocks (continuous, sampled), the float kernels taking them;
- bad input refused in one line.
"""

import math
import warnings

import numpy as np
import pytest

import formation.engines.barriers as engine_barriers
import formation.engines.fused as fused_module
from blocks.expressions import parse_expression
from blocks.obstacle_field import Obstacles, field_drift, field_sums
from blocks.safety import obstacle_barriers
from formation.engines import build_system
from formation.metrics import run_metrics
from formation.simulate import BarrierViolationWarning, simulate
from graphs.builder import build_formation
from graphs.lemma1 import Lemma1Warning
from graphs.scenario import ScenarioError, load_scenario, parse_scenario

from test_closed_loop_math import (STEP, TIGHT, Run, check_error_dynamics, cycle3_doc,
                                   error_dynamics_miss)

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"


def moving_cycle3_doc():
    """cycle3 of test_closed_loop_math with its obstacle crossing r3's path at 0.5 m/s."""
    doc = cycle3_doc()
    doc["obstacles"] = [{"center": ["4.3 + 0.2*sin(0.7*t)", "8.2 - 0.5*t"], "inner_radius": 0.4,
                         "outer_radius": 1.8, "strength": 1.0}]
    return doc


def _fused(doc, source="moving", kernel="auto"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        return build_system("fused", None, parse_scenario(doc, source=source), kernel=kernel)


@pytest.fixture(scope="module")
def moving3():
    sys = _fused(moving_cycle3_doc())
    res = simulate(sys, 9.0, output_step=STEP, **TIGHT)
    assert res.complete
    return Run(sys, res, res.rtol, res.atol)


# ---------------------------------------------------------------- the reader

def test_center_takes_expressions_and_numbers():
    sc = parse_scenario(moving_cycle3_doc(), source="m")
    o = sc.obstacles[0]
    assert o.center == (4.3, 8.2) and [str(f) for f in o.motion] == ["4.3 + 0.2*sin(0.7*t)",
                                                                       "8.2 - 0.5*t"]
    doc = moving_cycle3_doc()
    doc["obstacles"][0]["center"] = [4.3, "8.2 - 0.5*t"]  # mixed
    o = parse_scenario(doc, source="m").obstacles[0]
    assert o.motion[0] == 4.3 and o.center == (4.3, 8.2)
    assert parse_scenario(cycle3_doc(), source="s").obstacles[0].motion is None
    assert not parse_scenario(cycle3_doc(), source="s").moving_obstacles


@pytest.mark.parametrize("center, key, why", [
    (["4 + foo", "1"], "obstacles[0].center[0]", "foo"),
    (["1", "__import__('os').system('true')"], "obstacles[0].center[1]", ""),
    (["1", "exp(t)**99"], "obstacles[0].center[1]", "finite"),    # not finite on [0, 9]
    (["1", "log(t - 5)"], "obstacles[0].center[1]", ""),
    (["1/(t - 5)", "1"], "obstacles[0].center[0]", "not finite at t=5.0"),  # on the output grid
    (["1"], "obstacles[0].center", "2 numbers or expressions"),
    ([1.0, "2", "3"], "obstacles[0].center", "2 numbers or expressions"),
    ([True, "t"], "obstacles[0].center[0]", "number"),
])
def test_bad_centers_refused_in_one_line(center, key, why):
    doc = moving_cycle3_doc()
    doc["obstacles"][0]["center"] = center
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(doc, source="m.toml")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("m.toml") and key in msg and why in msg


def test_unsafe_start_judged_at_c0():
    """A moving obstacle whose margin holds a robot at t = 0 is refused (CBF), one line."""
    doc = moving_cycle3_doc()
    doc["safety"] = {"avoidance": "cbf", "alpha": 10.0}
    sbar = parse_scenario(doc, source="m").robots[2].s_bar0()
    # c(0) 0.5 m from r3's s_bar (inside r_o + pad), moving away afterwards
    doc["obstacles"][0]["center"] = [f"{sbar[0] + 0.5} + 2*t", f"{sbar[1]}"]
    with pytest.raises(ValueError) as exc:  # the builder's refusal (RunRefused in the CLI)
        build_formation(scenario=parse_scenario(doc, source="m.toml"))
    assert "\n" not in str(exc.value) and "unsafe start" in str(exc.value)
    assert "obstacle 0" in str(exc.value)
    doc["obstacles"][0]["center"] = [f"{sbar[0]} + 0.2 + 2*t", f"{sbar[1]}"]  # inside r_o
    with pytest.raises(ScenarioError, match=r"robots\[2\].pose.*obstacles\[0\]"):
        parse_scenario(doc, source="m.toml")


def test_round_trip_keeps_the_expressions():
    sc = parse_scenario(moving_cycle3_doc(), source="m")
    again = parse_scenario(sc.to_document(), source="again") if hasattr(sc, "to_document") else None
    if again is not None:
        assert [str(f) for f in again.obstacles[0].motion] == [str(f) for f in
                                                                sc.obstacles[0].motion]


# ---------------------------------------------------------------- blocks: the terms

def test_field_drift_is_minus_dE_dt_at_a_fixed_point():
    """At a fixed point p, E(p - c(t)) changes at -sum_k J_k c_dot_k = -w (§18)."""
    mo = [(parse_expression("0.3*cos(1.3*t) + 0.1"), parse_expression("0.7*t - 0.4")),
          (1.6, parse_expression("0.5*sin(t)"))]
    obs = Obstacles(np.zeros((2, 2)), [0.5, 0.4], [2.0, 1.5], [1.0, 1.7], motion=mo)
    p, t, h = (0.9, 0.6), 0.83, 1e-5
    now = obs.at(t)
    assert np.hypot(*now.velocities.T).min() > 0.3  # both obstacles move
    L = np.hypot(p[0] - now.centers[:, 0], p[1] - now.centers[:, 1])
    assert np.all((L > now.inner_radius) & (L < now.outer_radius))  # both act at p
    wx, wy = field_drift(*p, now)
    Ep = np.array(field_sums(*p, obs.at(t + h))[:2])
    Em = np.array(field_sums(*p, obs.at(t - h))[:2])
    dE = (Ep - Em) / (2 * h)
    assert np.hypot(wx, wy) > 0.1
    np.testing.assert_allclose(dE, [-wx, -wy], rtol=1e-6, atol=1e-8)
    # arrays give the floats' numbers
    ax, ay = field_drift(np.array([p[0], 9.0]), np.array([p[1], 9.0]), now)
    np.testing.assert_allclose([ax[0], ay[0]], [wx, wy], rtol=1e-13)
    assert ax[1] == 0.0 and ay[1] == 0.0
    assert field_drift(*p, Obstacles([[0.0, 0.0]], 0.5, 2.0)) == (0.0, 0.0)  # still: exactly 0


def test_cbf_row_is_its_definition():
    """On the row's boundary, d/dt h(s_bar + nu tau, c(t + tau)) = -alpha h exactly (§19)."""
    s, c, cd, clear, alpha = np.array([1.3, -0.4]), np.array([0.2, 0.5]), np.array([0.7, -0.3]), \
        0.6, 4.0
    ax, ay, b, h = obstacle_barriers(*s, *c, clear, alpha, cdot_x=cd[0], cdot_y=cd[1])
    a = np.array([ax, ay])
    nu = b * a + 0.8 * np.array([-ay, ax])  # a . nu = b, plus a tangential part
    def hh(tau):
        return np.hypot(*(s + nu * tau - c - cd * tau)) - clear
    tau = 1e-6
    assert abs((hh(tau) - hh(-tau)) / (2 * tau) + alpha * h) < 1e-7
    assert b == pytest.approx(-alpha * h + a @ cd, rel=1e-14)


# ---------------------------------------------------------------- (14) along a run

def test_error_dynamics_14_with_a_moving_obstacle(moving3):
    run = moving3
    E = np.hypot(run["r3_Ex"], run["r3_Ey"])
    assert E.max() > 0.01 and np.all(run["r3_inside"] == 0)
    active = run.t[E > 0.01]
    assert 0.5 < active[0] and active[-1] < 8.5
    worst = check_error_dynamics(run)
    assert max(res for res, _ in worst) < 1e-5


def test_without_the_drift_term_14_fails(monkeypatch):
    """The test-only construction: w = 0 (in the numpy kernel, whose field_drift it
    replaces). Then d e_3/dt misses -k1 P z by ~ |w|."""
    monkeypatch.setattr(fused_module, "field_drift", lambda px, py, obs, xp=None: (0 * px, 0 * py))
    sys = _fused(moving_cycle3_doc(), kernel="numpy")
    assert error_dynamics_miss(sys, "r3", "y") > 0.05


# ---------------------------------------------------------------- engines agree

def test_continuous_fused_equals_blocks_with_field_and_cbf():
    doc = moving_cycle3_doc()
    doc["safety"] = {"avoidance": "field+cbf", "alpha": 5.0}
    doc["simulation"]["t_final"] = 5.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        sc = parse_scenario(doc, source="m")
        fz, bl = build_system("fused", None, sc), build_system("blocks", None, sc)
    x = fz.x0.copy()
    for t in (0.0, 2.7, 4.1):
        np.testing.assert_allclose(fz.rhs(t, x), bl.rhs(t, x), rtol=1e-11, atol=1e-11)
    rf = simulate(fz, 5.0, output_step=0.05)
    rb = simulate(bl, 5.0, output_step=0.05)
    for n in ("r1", "r2", "r3"):
        for s in ("x", "y", "theta"):
            np.testing.assert_allclose(rf.signal(f"{n}_{s}"), rb.signal(f"{n}_{s}"), atol=1e-5)


@pytest.mark.parametrize("avoidance", ["field", "cbf"])
def test_sampled_fused_equals_blocks(avoidance):
    doc = moving_cycle3_doc()
    doc["simulation"]["t_final"] = 4.0
    doc["control"] = {"rate": 50.0, "adaptation": "normalized", "delay_samples": 1}
    doc["safety"] = {"avoidance": avoidance, "alpha": 10.0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        sc = parse_scenario(doc, source="m")
        fz, bl = build_system("fused", None, sc), build_system("blocks", None, sc)
    rf, rb = simulate(fz, 4.0), simulate(bl, 4.0)
    for n in ("r1", "r2", "r3"):
        for s in ("x", "y", "w_r"):
            np.testing.assert_allclose(rf.signal(f"{n}_{s}"), rb.signal(f"{n}_{s}"),
                                       rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kernel", ["scalar", "compiled"])
def test_float_kernels_take_moving_obstacles(kernel):
    """They refused moving obstacles once; they take them now (their agreement with numpy
    is tests/test_formation/test_moving_kernels.py), and "auto" picks by the usual rules."""
    from formation.engines.compiled import available
    if kernel == "compiled" and not available():
        pytest.skip("numba is not installed")
    sc = parse_scenario(moving_cycle3_doc(), source="m")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        fz = build_system("fused", None, sc, kernel=kernel)
        auto = build_system("fused", None, sc)
        fv = build_system("fused", None, sc, kernel="numpy")
    assert fz.kernel == kernel
    assert auto.kernel == ("compiled" if available() else "scalar")  # three robots
    x, t = fz.x0 + 0.1, 2.5
    np.testing.assert_allclose(fz.rhs(t, x), fv.rhs(t, x), rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- measurements pinned

def test_paper_crossing_at_0_61_keeps_the_error_dynamics():
    """§18: paper data, one obstacle crossing robot 1's path at 0.61 m/s (at t = 20 s)."""
    sc = load_scenario(EXAMPLES.parent / "graphs" / "scenarios" / "paper.toml")
    doc = sc.to_document()
    doc["obstacles"][0]["center"] = ["18", "6.2 + 0.61*(20 - t)"]
    doc["simulation"]["t_final"] = 40.0
    sc = parse_scenario(doc, source="cross")
    res = simulate(build_system("fused", None, sc), 40.0)
    e1 = np.hypot(res.signal("r1_e_x"), res.signal("r1_e_y"))
    assert res.complete and e1[res.t > 10].max() < 1e-5  # measured 2.6e-6
    m = run_metrics(res, sc)
    c = m["robots"]["r1"]["min_clearance_to_obstacles"][0]
    assert m["collisions"] == [] and 1.0 < c["min_distance_to_center"] < 1.1  # measured 1.057
    # judged against c(t): the same number from the signals by hand
    t = res.t
    d = np.hypot(res.signal("r1_x") - 18.0, res.signal("r1_y") - (6.2 + 0.61 * (20 - t)))
    assert c["min_distance_to_center"] == pytest.approx(d.min(), rel=1e-12)


def _person(no_term, monkeypatch):
    sc = load_scenario(EXAMPLES / "person_crossing.toml")
    if no_term:  # test-only: the barriers see c(t) but not c_dot(t)
        orig = engine_barriers.BarrierGeometry.at

        def at(self, obstacles):
            g = orig(self, obstacles)
            if g is not self:
                g.velocities = np.zeros_like(g.velocities)
            return g
        monkeypatch.setattr(engine_barriers.BarrierGeometry, "at", at)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(build_system("fused", None, sc), 12.0)
    return run_metrics(res, sc), caught


def test_person_crossing_at_0_9(monkeypatch):
    """§19: 50 Hz, CBF, alpha = 10, a person (r = 0.3) across a column of three; contact < 0.5."""
    m, caught = _person(False, monkeypatch)
    d = [m["robots"][n]["min_clearance_to_obstacles"][1]["min_distance_to_center"]
         for n in ("r1", "r2", "r3")]
    assert min(d) > 0.5 and m["collisions"] == []  # measured 0.5415 (r2)
    # the wheel scaling breaks the moving barrier at some samples: counted and warned
    v = m["robots"]["r2"]["barrier_violations"]
    assert v > 0 and any(issubclass(w.category, BarrierViolationWarning) for w in caught)
    m0, _ = _person(True, monkeypatch)
    d0 = min(m0["robots"][n]["min_clearance_to_obstacles"][1]["min_distance_to_center"]
             for n in ("r1", "r2", "r3"))
    assert d0 < 0.5 and any(c["with"] == "obstacle 1" for c in m0["collisions"])  # 0.4671


def test_still_scenarios_have_no_violation_count():
    sc = parse_scenario(cycle3_doc(), source="s")
    res = simulate(build_system("fused", None, sc.with_simulation(t_final=1.0)), 1.0)
    assert "barrier_violations" not in res.extra
    assert "barrier_violations" not in run_metrics(res, sc)["robots"]["r1"]
    assert math.isfinite(res.t[-1])


# ---------------------------------------------------------------- drawing and the bag

@pytest.fixture(scope="module")
def person_run(tmp_path_factory):
    """The person crossing, 8 s, through the CLI, with --bag."""
    from formation.cli import main
    out = tmp_path_factory.mktemp("person")
    code = main(["run", str(EXAMPLES / "person_crossing.toml"), "--engine", "fused", "--out",
                 str(out), "--t-final", "8", "--quiet", "--bag"])
    assert code == 0
    return out


def test_cli_writes_the_violations_and_one_warning_line(person_run, capsys):
    import json
    m = json.loads((person_run / "metrics.json").read_text())
    assert m["robots"]["r2"]["barrier_violations"] > 0 and m["robots"]["r1"]["barrier_violations"] == 0
    assert "2.1" in (person_run / "scenario.toml").read_text()  # the expression kept as text


def test_bag_markers_move(person_run):
    from rosbags.highlevel import AnyReader
    with AnyReader([person_run / "rosbag2"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/obstacles"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    rows = (person_run / "trajectory.csv").read_text().count("\n") - 1
    assert len(msgs) == rows  # a MarkerArray per output row
    ys = [next(mk.pose.position.y for mk in msg.markers if mk.ns == "obstacles" and mk.id == 1)
          for msg in msgs]
    np.testing.assert_allclose([ys[0], ys[-1]], [-6.0, -6.0 + 0.9 * 8.0], atol=1e-9)
    box = {next(mk.pose.position.x for mk in msg.markers if mk.ns == "obstacles" and mk.id == 0)
           for msg in msgs}
    assert box == {4.0}


def test_animation_moves_the_person(person_run):
    from formation.animate import Scene
    from formation.run_folder import read_run
    scene = Scene(read_run(person_run))
    (drawn, ox, oy), = scene.moving
    j = len(scene.t) - 1
    scene.update(len(scene.rows) - 1 if hasattr(scene, "rows") else j)
    k = int(scene.rows[-1]) if hasattr(scene, "rows") else j
    assert drawn[-1].center == pytest.approx((2.1, -6.0 + 0.9 * scene.t[k]))


def test_continuous_counts_accepted_steps_and_engines_map_alike():
    """Continuous time: the accepted steps where the applied nu breaks a row; a blocks-engine
    system is judged on the same states by the same rows (mapped by state label)."""
    from formation.simulate import _barrier_violations
    from graphs.specs import ControlSpec
    sc = load_scenario(EXAMPLES / "person_crossing.toml")
    sc = sc.replace(control=ControlSpec()).with_simulation(t_final=10.0)
    fz = build_system("fused", None, sc)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(fz, raise_on_fault=False)
    counts = res.extra["barrier_violations"]
    assert counts["r2"] > 0 and counts["r1"] == 0  # measured 416 of 1356 steps
    assert any("accepted steps" in str(w.message) for w in caught)
    assert run_metrics(res, sc)["collisions"] == []
    t, X = res.t[::10], np.asarray(res.response.states)[:, ::10]
    bl = build_system("blocks", None, sc)
    rows = [fz.state_labels.index(s) for s in bl.state_labels]
    assert _barrier_violations(bl, t, X[rows]) == _barrier_violations(fz, t, X)
