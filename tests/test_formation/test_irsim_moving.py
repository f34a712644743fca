"""formation.irsim with moving obstacles (docs/departures.md §18-§19): ir-sim's obstacle is
placed at c_k(t) before every step, its collision flags are judged there, and the run agrees
with the built-in (exact) plant as closely as the still-obstacle runs of test_irsim.py do.

The centres below are written out here by hand (``2.1``, ``-6 + 0.9 t``), not evaluated by
the library's expression code, so a wrong time (c(kT) instead of c((k + 1)T)) or a missed
``set_state`` fails.
"""

import contextlib
import io
import math
import warnings

import numpy as np
import pytest

irsim = pytest.importorskip("irsim")

from formation import irsim as adapter  # noqa: E402
from formation.engines import build_system  # noqa: E402
from formation.metrics import collisions  # noqa: E402
from formation.runner import run_scenario  # noqa: E402
from formation.simulate import BarrierViolationWarning, simulate  # noqa: E402
from graphs.scenario import load_scenario, parse_scenario  # noqa: E402

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"


def _person(t):
    """examples/person_crossing.toml's person: center = ["2.1", "-6 + 0.9*t"]."""
    return 2.1, -6.0 + 0.9 * t


def _crossing(t):
    """The obstacle of :func:`_runner_over`: center = ["3 + 0.1*sin(t)", "6 - 1.0*t"]."""
    return 3.0 + 0.1 * math.sin(t), 6.0 - 1.0 * t


def _runner_over(avoidance="none"):
    """One robot along y = 0 at 0.5 m/s; an obstacle (r_o 0.3) crosses its path downwards at
    1 m/s, reaching y = 0 at t = 6 s, when the robot is at x = 3: a collision far from c(0)."""
    doc = {
        "simulation": {"t_final": 9.0, "output_step": 0.02},
        "gains": {"k1": 1.0, "k2": 2.0},
        "reference": {"rho": ["t", "0"], "a": [0.5, 1.0]},
        "graph": {"leader": "leader", "edges": [["leader", "a"]]},
        "control": {"rate": 50.0},
        "safety": {"avoidance": avoidance},
        "robots": [{"name": "a", "pose": [0.0, 0.0, 0.0], "offset": [0.0, 0.0], "zeta": 0.1,
                    "wheel_radius": 0.1, "half_axle": 0.2, "omega1": 0.1, "omega2": 1.0,
                    "body_radius": 0.2, "max_wheel_speed": 30.0}],
        "obstacles": [{"center": ["3 + 0.1*sin(t)", "6 - 1.0*t"], "inner_radius": 0.3,
                       "outer_radius": 0.6}],
    }
    return parse_scenario(doc, source="runner-over")


@pytest.fixture
def recorded(monkeypatch):
    """Every ir-sim step's obstacle states, read from ir-sim right after the step."""
    from irsim.env.env_base import EnvBase

    steps = []
    step = EnvBase.step

    def recording(self, *args, **kwargs):
        step(self, *args, **kwargs)
        steps.append({o.name: o.state[:2, 0].astype(float).copy() for o in self.obstacle_list
                      if o.name.startswith("obstacle")})

    monkeypatch.setattr(EnvBase, "step", recording)
    return steps


def _crossing_scenario(t_final):
    return load_scenario(EXAMPLES / "person_crossing.toml").with_simulation(t_final=t_final)


def test_irsim_no_longer_refuses_moving_obstacles():
    sc = _crossing_scenario(1.0)
    assert sc.moving_obstacles
    assert adapter.refusal(sc, "p.toml") is None
    assert adapter.IrsimPlant().refusal(build_system("fused", None, sc)) is None


def test_the_obstacle_in_irsim_is_at_c_of_t_at_every_step(recorded):
    sc = _crossing_scenario(2.0)
    T = sc.control.period
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BarrierViolationWarning)
        res = adapter.simulate_irsim(build_system("fused", None, sc))
    assert res.complete and len(recorded) == 101  # samples 0..100, each held for one step
    for k, obs in enumerate(recorded):  # step k reaches t = (k + 1) T
        assert obs["obstacle 0"].tolist() == [4.0, 1.1]  # the box does not move
        np.testing.assert_allclose(obs["obstacle 1"], _person((k + 1) * T), rtol=0, atol=1e-12)
    assert recorded[-1]["obstacle 1"][1] == pytest.approx(-6.0 + 0.9 * 2.02, abs=1e-12)


def test_the_world_starts_with_the_obstacle_at_c_of_0_and_frames_its_path(tmp_path):
    sc = _crossing_scenario(10.0)
    doc = adapter.world_document(sc, slots=adapter.obstacle_path_points(sc, 10.0))
    ob = doc["obstacle"][1]
    assert ob["name"] == "obstacle 1" and ob["state"] == [2.1, -6.0, 0.0]
    assert "kinematics" not in ob and "behavior" not in ob  # ir-sim must not move it itself
    lo_y, hi_y = doc["world"]["offset"][1], doc["world"]["offset"][1] + doc["world"]["height"]
    assert lo_y <= -6.0 - 0.6 and hi_y >= _person(10.0)[1] + 0.6  # its whole path is inside


def test_irsim_flags_the_moving_obstacle_where_it_is():
    """The robot meets the obstacle at (3, 0) at t ~ 6 s; c(0) = (3, 6) is 6 m away: an
    obstacle left at c(0) would never be touched."""
    sc = _runner_over()
    res = adapter.simulate_irsim(build_system("fused", None, sc))
    assert res.complete
    rep = res.extra["plant_metrics"]
    ours = collisions(res.response, sc)  # judged against c(t), on the same trajectory
    assert [(c["robot"], c["with"]) for c in ours] == [("a", "obstacle 0")]
    assert 5.0 < ours[0]["t"] < 6.5
    assert [(c["robot"], c["with"]) for c in rep["irsim_collision_onsets"]] == [("a", "obstacle 0")]
    assert rep["irsim_collision_onsets"][0]["t"] == pytest.approx(ours[0]["t"], abs=0.02 + 1e-9)
    T = sc.control.period
    x, y = res.signal("a_x"), res.signal("a_y")
    flagged = {int(round(c["t"] / T)) for c in rep["irsim_collisions"]}
    assert flagged
    for k in range(x.size):  # every flagged step overlaps at c(kT); ir-sim's 64-gon is inside
        cx, cy = _crossing(k * T)
        d = math.hypot(x[k] - cx, y[k] - cy)
        if k in flagged:
            assert d < 0.5
        elif d < 0.5 * (1 - 2e-3):
            pytest.fail(f"step {k}: discs overlap by more than the 64-gon's error, unflagged")
    # the exact plant's run collides too, at the same time to within one output step
    exact = collisions(simulate(build_system("fused", None, sc), raise_on_fault=False).response,
                       sc)
    assert [(c["robot"], c["with"]) for c in exact] == [("a", "obstacle 0")]
    assert exact[0]["t"] == pytest.approx(ours[0]["t"], abs=0.02 + 1e-9)


def test_a_moving_obstacle_through_irsim_agrees_with_the_exact_plant():
    """As test_irsim's still-obstacle check: within 0.3 m of the exact arcs, the same verdict
    (the CBF with the c_dot term keeps every robot clear of the person), the same barrier
    violations reported."""
    sc = _crossing_scenario(12.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BarrierViolationWarning)
        ours = simulate(build_system("fused", None, sc), raise_on_fault=False)
        res = adapter.simulate_irsim(build_system("fused", None, sc))
    assert ours.complete and res.complete
    np.testing.assert_array_equal(res.t, ours.t)
    gap = max(np.hypot(res.signal(f"{r.name}_x") - ours.signal(f"{r.name}_x"),
                       res.signal(f"{r.name}_y") - ours.signal(f"{r.name}_y")).max()
              for r in sc.robots)
    assert 0.0 < gap < 0.3
    assert res.extra["plant_metrics"]["irsim_collisions"] == []
    assert collisions(res.response, sc) == [] and collisions(ours.response, sc) == []
    # the person passed close: within 1 m of r2's centre at some sample (the test is not idle)
    t = res.t
    px, py = _person(t)
    assert np.hypot(res.signal("r2_x") - px, res.signal("r2_y") - py).min() < 1.0
    assert set(res.extra["barrier_violations"]) == {"r1", "r2", "r3"}


def test_run_scenario_on_irsim_reports_barrier_violations_with_a_moving_obstacle():
    sc = _runner_over("cbf").with_simulation(t_final=3.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BarrierViolationWarning)
        m = run_scenario(sc, "fused", plant=adapter.IrsimPlant()).metrics
    assert m["plant"] == "irsim" and "barrier_violations" in m["robots"]["a"]


def test_rvo_places_the_moving_obstacle_too(recorded):
    sc = _runner_over().with_simulation(t_final=1.0)
    with contextlib.redirect_stdout(io.StringIO()):
        run = adapter.run_rvo(sc)
    assert run.t[-1] == pytest.approx(1.0) and len(recorded) == 50
    for k, obs in enumerate(recorded):
        np.testing.assert_allclose(obs["obstacle 0"], _crossing((k + 1) * 0.02), rtol=0,
                                   atol=1e-12)


def test_cli_refuses_a_centre_irsims_last_step_cannot_place(tmp_path, capsys):
    """ir-sim's last step ends at n T = 2.02 s, past t_final = 2 s: sqrt(2.01 - t) is finite
    on the run's own grids (so the scenario is accepted) but not there."""
    from formation.cli import main
    from graphs.writer import dumps

    doc = load_scenario(EXAMPLES / "person_crossing.toml").to_document()
    doc["simulation"]["t_final"] = 2.0
    doc["obstacles"][1]["center"] = ["2.1", "-6 + sqrt(2.01 - t)"]
    path = tmp_path / "late.toml"
    path.write_text(dumps(doc))
    out = tmp_path / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BarrierViolationWarning)
        assert main(["run", str(path), "--no-plots", "--quiet", "--out",
                     str(tmp_path / "exact")]) == 0  # the built-in plant runs it
    capsys.readouterr()
    code = main(["run", str(path), "--plant", "irsim", "--no-plots", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists() and err.count("\n") == 1 and "Traceback" not in err
    assert str(path) in err and "obstacles[1].center[1]" in err and "t = 2.02 s" in err
