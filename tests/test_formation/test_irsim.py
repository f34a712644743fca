"""formation.irsim: ir-sim as the plant of the sampled controller.

ir-sim is installed by ``make test`` (the ``[irsim]`` extra); ``importorskip``
is only a safety net for a bare environment.
"""

import contextlib
import importlib.metadata
import io
import json
import math
import sys

import numpy as np
import pytest

irsim = pytest.importorskip("irsim")

from formation import irsim as adapter  # noqa: E402
from formation.cli import main  # noqa: E402
from formation.engines import build_system  # noqa: E402
from formation.engines.sampled import SAMPLE_SIGNALS, Link  # noqa: E402
from formation.metrics import collisions, formation_errors  # noqa: E402
from formation.run_folder import read_run  # noqa: E402
from formation.runner import RunRefused, run_scenario  # noqa: E402
from formation.simulate import simulate  # noqa: E402
from graphs.scenario import default_scenario, load_scenario, parse_scenario  # noqa: E402

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"


def _paper_50hz(**control):
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0, "adaptation": "normalized", **control}
    return doc


def _scenario(doc, name="test"):
    return parse_scenario(doc, source=name)


def _env(doc_world, tmp_path):
    path = adapter.write_world(doc_world, str(tmp_path))
    with contextlib.redirect_stdout(io.StringIO()):
        return irsim.make(path, headless=True, log_level="ERROR")


# ---------------------------------------------------------------------------- the world


def test_world_has_the_scenarios_robots_shapes_and_obstacles(tmp_path):
    sc = load_scenario(EXAMPLES / "turtlebot3.toml")  # 30 Hz, 3 Burgers, one obstacle
    order = ["r3", "r1", "r2"]
    env = _env(adapter.world_document(sc, order), tmp_path)
    try:
        assert env.step_time == pytest.approx(1 / 30.0, rel=1e-15)
        assert env.world_param.collision_mode == "unobstructed"
        robots = env.robot_list
        assert [r.name for r in robots] == order and [r.id for r in robots] == [0, 1, 2]
        for rob in robots:
            spec = sc.robot(rob.name)
            assert rob.kinematics == "diff" and rob.shape == "circle"
            assert rob.radius == pytest.approx(0.105, rel=1e-12)
            np.testing.assert_array_equal(rob.state[:3, 0], spec.pose)
            # above what 6.67 rad/s allows: v = r w = 0.220 m/s, omega = r w / b = 2.75 rad/s
            v_lim, w_lim = 0.033 * 6.67, 0.033 * 6.67 / 0.080
            vmax, vmin = rob.vel_max[:, 0], rob.vel_min[:, 0]
            assert vmax[0] > 1.5 * v_lim and vmax[1] > 1.5 * w_lim
            np.testing.assert_array_equal(vmin, -vmax)
        (obs,) = env.obstacle_list
        assert obs.name == "obstacle 0" and obs.shape == "circle" and obs.static
        assert obs.radius == pytest.approx(0.25, rel=1e-12)
        np.testing.assert_allclose(obs.state[:2, 0], [1.752, 0.920], rtol=1e-15)
    finally:
        env.end(0)


def test_world_of_point_robots_without_wheel_limits(tmp_path):
    sc = _scenario(_paper_50hz())  # body_radius 0, unlimited wheels, two obstacles
    env = _env(adapter.world_document(sc), tmp_path)
    try:
        assert env.step_time == pytest.approx(0.02, rel=1e-15)
        assert [r.radius for r in env.robot_list] == pytest.approx([0.05, 0.05])
        assert all(r.vel_max[0, 0] >= 1e6 and r.vel_max[1, 0] >= 1e6 for r in env.robot_list)
        assert [(o.name, o.radius) for o in env.obstacle_list] == [("obstacle 0", 0.5),
                                                                     ("obstacle 1", 0.5)]
        np.testing.assert_array_equal(env.obstacle_list[1].state[:2, 0], [37.0, -2.4])
    finally:
        env.end(0)


def test_world_needs_a_rate():
    with pytest.raises(ValueError, match=r"\[control\] rate"):
        adapter.world_document(default_scenario())


# ---------------------------------------------------------------------------- one step


def _euler(x, y, th, wr, wl, r, b, T):
    v, om = r * (wr + wl) / 2.0, r * (wr - wl) / (2.0 * b)
    return x + v * math.cos(th) * T, y + v * math.sin(th) * T, th + om * T


def _delayed_noisy():
    doc = _paper_50hz(delay_samples=2)
    doc["noise"] = {"pose_std": [0.02, 0.02, 0.01], "seed": 5}
    for r in doc["robots"]:
        r["max_wheel_speed"] = 20.0
    doc["robots"][1]["pose"] = [1.0, 1.2, 7.0]  # beyond 2 pi: ir-sim wraps it, the loop must not
    return _scenario(doc, "delayed")


def test_one_step_under_irsim_is_one_euler_step_of_our_model():
    sc = _delayed_noisy()
    T = sc.control.period
    res = adapter.simulate_irsim(build_system("fused", None, sc), T, output_step=T)
    assert res.complete and res.response.time.tolist() == [0.0, T]
    ref = simulate(build_system("fused", None, sc), T, output_step=T)  # the built-in plant
    for spec in sc.robots:
        n = spec.name
        wr, wl = res.signal(f"{n}_w_r")[0], res.signal(f"{n}_w_l")[0]
        # sample 0 is the same controller on the same pose: the same wheel speeds
        assert (wr, wl) == (ref.signal(f"{n}_w_r")[0], ref.signal(f"{n}_w_l")[0])
        x1 = _euler(*spec.pose, wr, wl, spec.wheel_radius, spec.half_axle, T)
        got = [res.signal(f"{n}_{s}")[1] for s in ("x", "y", "theta")]
        np.testing.assert_allclose(got, x1, rtol=0, atol=1e-12)


def test_irsim_plant_is_our_controller_on_euler_steps_with_noise_and_delay():
    """Thirty samples: controller_step on poses moved by Euler steps written here, with the
    noise table and the delay line, against the ir-sim run sample by sample."""
    sc = _delayed_noisy()
    T, K = sc.control.period, 30
    res = adapter.simulate_irsim(build_system("fused", None, sc), K * T, output_step=T)
    Y = res.extra["sample_outputs"]
    eng = build_system("fused", None, sc)
    link, X = Link(eng.delay), np.array(eng.x0, dtype=float)
    st, S = eng.state_labels.index, SAMPLE_SIGNALS.index
    names = list(eng.formation.robots)
    for k in range(K):
        sig = eng.controller_step(k, X, link)
        for i, n in enumerate(names):
            for s in ("w_r", "w_l"):
                assert Y[eng.output_labels.index(f"{n}_{s}"), k] == pytest.approx(
                    sig[S(s), i], rel=1e-9, abs=1e-9), (k, n, s)
        X = eng.advance_controller(X, sig, T)
        for i, n in enumerate(names):
            spec = sc.robot(n)
            j = [st(f"robot_{n}_{s}") for s in ("x", "y", "theta")]
            X[j] = _euler(*X[j], sig[S("w_r"), i], sig[S("w_l"), i], spec.wheel_radius,
                          spec.half_axle, T)
    assert res.signal("r2_theta")[K] > 1.5 * math.pi  # continuous: ir-sim holds it in (-pi, pi]
    for n in names:
        got = [res.signal(f"{n}_{s}")[K] for s in ("x", "y", "theta", "zeta")]
        want = [X[st(f"robot_{n}_{s}")] for s in ("x", "y", "theta")] + [
            X[st(f"transformer_{n}_zeta")]]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_irsim_plant_stays_near_the_exact_arcs_under_the_cbf():
    """The issue's expectation: Euler and exact arcs differ by about 0.1-0.3 m at 50 Hz;
    under the CBF ir-sim sees no collision."""
    sc = load_scenario(EXAMPLES / "swap_places.toml").with_simulation(t_final=6.0)
    ours = simulate(build_system("fused", None, sc), raise_on_fault=False)
    res = adapter.simulate_irsim(build_system("fused", None, sc))
    assert ours.complete and res.complete
    np.testing.assert_array_equal(res.t, ours.t)
    gap = max(np.hypot(res.signal(f"{r.name}_x") - ours.signal(f"{r.name}_x"),
                       res.signal(f"{r.name}_y") - ours.signal(f"{r.name}_y")).max()
              for r in sc.robots)
    assert 0.0 < gap < 0.3
    rep = res.extra["plant_metrics"]
    assert rep["irsim_collisions"] == [] and collisions(res.response, sc) == []


# ---------------------------------------------------------------------------- collisions


def test_exchange_with_the_field_irsim_sees_the_collision_our_metrics_report():
    """The issue's expectation: with avoidance = "field" the exchange of places has a
    collision (r1 with r2, examples/swap_places.py); ir-sim flags the same pair, at the
    same time to within one output step."""
    sc = load_scenario(EXAMPLES / "swap_places.toml")
    sc = sc.replace(safety=type(sc.safety)("field", alpha=sc.safety.alpha,
                                           sensing_range=sc.safety.sensing_range))
    sc = sc.with_simulation(t_final=3.0)
    ours = simulate(build_system("fused", None, sc), raise_on_fault=False)
    res = adapter.simulate_irsim(build_system("fused", None, sc))
    seen = res.extra["plant_metrics"]["irsim_collision_onsets"]
    for mine in (collisions(ours.response, sc), collisions(res.response, sc)):
        assert [(c["robot"], c["with"]) for c in mine] == [(c["robot"], c["with"]) for c in seen]
        assert len(mine) >= 1
        for a, b in zip(mine, seen):
            assert abs(a["t"] - b["t"]) <= sc.simulation.output_step + 1e-9


def _head_on(avoidance="none"):
    """Two robots drive head-on through each other and through an obstacle on the line."""
    body = 0.2
    doc = {
        "simulation": {"t_final": 6.0, "output_step": 0.02},
        "gains": {"k1": 1.0, "k2": 1.0},
        "reference": {"rho": ["t", "0"], "a": [0.01, 1.0]},
        "graph": {"leader": "leader", "edges": [["leader", "a"], ["leader", "b"]]},
        "control": {"rate": 50.0, "adaptation": "normalized"},
        "safety": {"avoidance": avoidance},
        "robots": [
            {"name": "a", "pose": [-2.0, 0.013, 0.0], "offset": [-2.0, 0.0],
             "wheel_radius": 0.1, "half_axle": 0.2, "omega1": 0.05, "omega2": 1.0, "zeta": 1.5708,
             "max_wheel_speed": 12.0, "body_radius": body},
            {"name": "b", "pose": [2.0, -0.011, math.pi], "offset": [2.0, 0.0],
             "wheel_radius": 0.1, "half_axle": 0.2, "omega1": 0.05, "omega2": 1.0, "zeta": 1.5708,
             "max_wheel_speed": 12.0, "body_radius": body},
        ],
        "obstacles": [{"center": [1.0, 0.0], "inner_radius": 0.2, "outer_radius": 0.6}],
    }
    return _scenario(doc, "head-on")


def test_irsim_collisions_agree_with_our_metrics_head_on():
    sc = _head_on()
    res = adapter.simulate_irsim(build_system("fused", None, sc))
    ours = collisions(res.response, sc)  # the metrics on the same trajectory, at every step
    rep = res.extra["plant_metrics"]
    onsets = adapter.collision_onsets(rep["irsim_collisions"], sc, sc.control.period)
    assert onsets == rep["irsim_collision_onsets"]
    assert {(c["robot"], c["with"]) for c in ours} == {("a", "b"), ("a", "obstacle 0"),
                                                      ("b", "obstacle 0")}
    assert len(onsets) == len(ours)
    for mine, theirs in zip(ours, onsets):
        assert (mine["robot"], mine["with"]) == (theirs["robot"], theirs["with"])
        assert theirs["t"] == pytest.approx(mine["t"], abs=1e-9)
    # every flagged step is a step at which the discs overlap
    for c in rep["irsim_collisions"]:
        k = int(round(c["t"] / 0.02))
        p = np.array([res.signal(f"{c['robot']}_x")[k], res.signal(f"{c['robot']}_y")[k]])
        if c["with"] == "obstacle 0":
            q, reach = np.array([1.0, 0.0]), 0.4
        else:
            q = np.array([res.signal(f"{c['with']}_x")[k], res.signal(f"{c['with']}_y")[k]])
            reach = 0.4
        assert np.hypot(*(p - q)) < reach
    # ir-sim flags a pair from both sides
    pair = [c for c in rep["irsim_collisions"] if c["with"] in ("a", "b")]
    assert {(c["robot"], c["with"]) for c in pair} == {("a", "b"), ("b", "a")}


def test_logs_stay_off_stdout_unless_verbose(capsys):
    sc = _head_on().with_simulation(t_final=2.0)
    adapter.simulate_irsim(build_system("fused", None, sc))
    out = capsys.readouterr()
    assert out.out == "" and "collided" not in out.err
    adapter.simulate_irsim(build_system("fused", None, sc), verbose=True)
    assert "collided with" in capsys.readouterr().out  # ir-sim's own warning


def test_rvo_drives_each_robot_to_its_final_slot():
    sc = _head_on().with_simulation(t_final=8.0)
    run = adapter.run_rvo(sc)
    assert run.t[-1] == pytest.approx(8.0) and run.irsim_version == irsim.__version__
    for r in sc.robots:
        gx, gy = run.goals[r.name]
        # s_r(8) - q_i, with s_r = (0.01 t, 0)
        assert (gx, gy) == pytest.approx((0.08 - r.offset[0], 0.0 - r.offset[1]))
        x, y = run.signal(f"{r.name}_x"), run.signal(f"{r.name}_y")
        assert np.hypot(x[-1] - gx, y[-1] - gy) < 0.3
        v = np.hypot(np.diff(x), np.diff(y)) / 0.02
        assert v.max() <= 0.1 * 12.0 * (1 + 1e-9)  # within the wheel limit r w_max
    # the metrics read it as a run: the errors against the slot at t = 8 s, the contacts
    err = formation_errors(run.response, sc)
    for r in sc.robots:
        gx, gy = run.goals[r.name]
        assert err[r.name][-1] == pytest.approx(np.hypot(run.signal(f"{r.name}_x")[-1] - gx,
                                                         run.signal(f"{r.name}_y")[-1] - gy))
    assert collisions(run.response, sc) == adapter.collision_onsets(
        run.irsim_collisions, sc, sc.control.period)


# ---------------------------------------------------------------------------- the CLI


def test_run_scenario_with_the_irsim_plant_is_simulate_irsim():
    """The runner is given the plant object; the run is the adapter's own, judged as any."""
    sc = load_scenario(EXAMPLES / "swap_places.toml").with_simulation(t_final=1.0)
    run = run_scenario(sc, "fused", plant=adapter.IrsimPlant())
    direct = adapter.simulate_irsim(build_system("fused", None, sc))
    np.testing.assert_array_equal(run.result.response.states, direct.response.states)
    assert run.metrics["plant"] == "irsim" and run.metrics["irsim_collision_mode"] == "unobstructed"
    with pytest.raises(RunRefused, match="not the blocks engine"):
        run_scenario(sc, "blocks", plant=adapter.IrsimPlant())
    with pytest.raises(RunRefused, match=r"needs a sampled scenario \(\[control\] rate\)"):
        run_scenario(default_scenario().with_simulation(t_final=0.5), "fused",
                     plant=adapter.IrsimPlant())


def _run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_run_on_irsim_writes_a_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = _run(["run", str(EXAMPLES / "swap_places.toml"), "--plant", "irsim",
                              "--t-final", "2", "--no-plots", "--out", str(out)], capsys)
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "irsim" and m["engine"] == "fused" and m["complete"]
    assert m["irsim_version"] == importlib.metadata.version("ir-sim")
    assert m["irsim_collision_mode"] == "unobstructed" and m["irsim_collisions"] == []
    run = read_run(str(out))
    sc = run.scenario
    direct = adapter.simulate_irsim(build_system("fused", None, sc))
    for r in sc.robots:
        np.testing.assert_allclose(run.column(r.name, "x"), direct.signal(f"{r.name}_x"),
                                   rtol=1e-9, atol=1e-9)


def test_cli_refuses_a_continuous_scenario(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = _run(["run", "--plant", "irsim", "--out", str(out)], capsys)
    assert code == 2 and not out.exists()
    assert err.count("\n") == 1 and "[control] rate" in err and "Traceback" not in err


def test_cli_refuses_the_blocks_engine(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = _run(["run", str(EXAMPLES / "swap_places.toml"), "--plant", "irsim",
                         "--engine", "blocks", "--out", str(out)], capsys)
    assert code == 2 and not out.exists() and err.count("\n") == 1 and "--engine" in err


def test_cli_without_irsim_says_which_extra_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "irsim", None)  # import irsim now raises ImportError
    out = tmp_path / "run"
    code, _, err = _run(["run", str(EXAMPLES / "swap_places.toml"), "--plant", "irsim",
                         "--out", str(out)], capsys)
    assert code == 2 and not out.exists() and err.count("\n") == 1
    assert "pip install 'formation-tf[irsim]'" in err and "Traceback" not in err
