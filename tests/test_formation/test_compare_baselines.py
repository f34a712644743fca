"""The controllers of formation-sim compare: the look-ahead map, each controller on a
four-robot circle swap, the Robotarium method's published flaws, reproducibility."""

import copy
import math

import numpy as np
import pytest

from blocks.controller import nominal_rate
from blocks.robot import body_velocity, lookahead_inputs, lookahead_point, wheels_for
from formation.baselines import run_controller
from formation.compare.run import run_task, tasks_of
from formation.compare.scores import run_scores
from formation.compare.suite import expand_suite, parse_suite

SUITE = {"suite": {"seeds": 1, "controllers": ["transverse", "nid", "barrier_certificate", "orca"],
                   "t_final": 10.0, "jitter": 0.3, "heading_jitter": 0.5},
         "robot": {"wheel_radius": 0.05, "half_axle": 0.15, "max_wheel_speed": 30.0,
                   "body_radius": 0.2, "omega1": 0.1, "omega2": 1.0, "zeta": 0.1},
         "control": {"rate": 20.0}, "safety": {"alpha": 10.0},
         "scenarios": [{"kind": "circle_swap", "n": [4], "radius": 2.5}]}

pytest.importorskip("cvxopt")
pytest.importorskip("pyrvo")


def test_wheels_for_inverts_body_velocity():
    rng = np.random.default_rng(3)
    v, w = rng.normal(size=50), rng.normal(size=50)
    r, b = 0.033, 0.08
    assert np.allclose(body_velocity(*wheels_for(v, w, r, b), r, b), (v, w), atol=1e-12)


def test_lookahead_inputs_move_the_point_at_nu():
    """A finite difference of the look-ahead point along (v, omega) is nu."""
    rng = np.random.default_rng(4)
    x, y, th = rng.normal(size=3)
    l, h = 0.17, 1e-7
    for nu in ((0.3, -0.2), (-1.0, 0.5), (0.0, 0.0)):
        v, w = lookahead_inputs(nu[0], nu[1], th, l)
        p0 = np.array(lookahead_point(x, y, th, l))
        p1 = np.array(lookahead_point(x + h * v * math.cos(th), y + h * v * math.sin(th),
                                      th + h * w, l))
        assert (p1 - p0) / h == pytest.approx(nu, abs=1e-6)
    px, py = lookahead_point(1.0, 2.0, 0.3, 0.5)
    assert (px, py) == pytest.approx((1.0 + 0.5 * math.cos(0.3), 2.0 + 0.5 * math.sin(0.3)))


def test_nominal_rate_is_the_consensus_feedback_plus_feed_forward():
    ox, oy = nominal_rate(np.array([1.0, -2.0]), np.array([0.5, 0.0]), 0.3, -0.1, 1.5)
    assert ox.tolist() == [-1.5 + 0.3, 3.0 + 0.3] and oy.tolist() == [-0.75 - 0.1, -0.1]


def _circle4(rate=20.0, t_final=14.0):
    doc = copy.deepcopy(SUITE)
    doc["suite"].update(seeds=1, t_final=t_final)
    doc["control"]["rate"] = rate
    return expand_suite(parse_suite(doc, source="circle4"))[0].scenario


@pytest.fixture(scope="module")
def circle4():
    sc = _circle4()
    return sc, {c: run_scores(run_controller(c, sc)[0], sc) for c in
                ("transverse", "nid", "barrier_certificate", "orca")}


@pytest.mark.parametrize("controller", ["transverse", "barrier_certificate", "orca"])
def test_a_controller_swaps_four_robots_without_a_collision(circle4, controller):
    sc, scores = circle4
    row, det = scores[controller]
    assert row["success"] and row["collisions"] == 0 and row["min_separation"] > 0, det
    assert max(det["final_distance_to_slot"].values()) <= 0.25
    assert 0 < row["makespan"] < 14.0


def test_nid_holds_the_four_robots_apart_in_a_deadlock(circle4):
    """The CBF on the look-ahead point (single integrators) stops the symmetric exchange at
    the centre, as reciprocal barriers do; no contact, every robot reported stuck."""
    sc, scores = circle4
    row, det = scores["nid"]
    assert row["collisions"] == 0 and row["min_separation"] > 0
    assert not row["success"] and row["deadlocks"] == 4
    assert sorted(d["robot"] for d in det["deadlocks"]) == ["r1", "r2", "r3", "r4"]


def test_nid_reaches_its_goals_where_the_paths_do_not_all_meet():
    doc = copy.deepcopy(SUITE)
    doc["suite"].update(seeds=1, t_final=14.0, controllers=["nid"])
    doc["scenarios"] = [{"kind": "random_swap", "n": [4], "area": 25.0}]
    sc = expand_suite(parse_suite(doc, source="random4"))[0].scenario
    row, det = run_scores(run_controller("nid", sc)[0], sc)
    assert row["success"] and row["collisions"] == 0 and row["deadlocks"] == 0, det


def test_transverse_and_nid_keep_their_barrier_margins(circle4):
    """transverse: |s_i - s_j| >= 2 rho at worst (the barrier on s_bar, |s - s_bar| <=
    sqrt(2) omega1); nid: |p_i - p_j| >= 2 (rho + l), so |s_i - s_j| >= 2 rho too."""
    sc, scores = circle4
    for c in ("transverse", "nid"):
        assert scores[c][0]["min_separation"] >= -1e-9


# ------------------------------------------------------------------ the Robotarium method


def _two_robots_and_an_obstacle():
    from graphs.scenario import parse_scenario

    robot = {"wheel_radius": 0.05, "half_axle": 0.15, "max_wheel_speed": 30.0,
             "body_radius": 0.2, "omega1": 0.1, "omega2": 1.0}
    doc = {"gains": {"k1": 1.0, "k2": 2.0}, "reference": {"rho": ["0", "0"], "a": [1.0, 1.0], "theta": 0.7},
           "graph": {"leader": "leader", "edges": [["leader", "r1"], ["leader", "r2"]]},
           "control": {"rate": 20.0}, "safety": {"avoidance": "cbf"},
           "obstacles": [{"center": [1.2, 0.0], "inner_radius": 0.3, "outer_radius": 1.0}],
           "robots": [{**robot, "name": "r1", "pose": [0.0, 0.0, 0.0], "offset": [-3.0, 0.0]},
                      {**robot, "name": "r2", "pose": [0.0, 8.0, 0.0], "offset": [-3.0, -8.0]}]}
    return parse_scenario(doc, source="bc test")


def test_an_obstacle_is_a_qp_variable_so_a_robot_takes_half_of_its_avoidance():
    """One row -2e.u_1 + 2e.u_o <= gamma h^3 over x = (u_1, u_o) with u_o,nom = 0: the
    projection moves u_1 by half of what it would move were the obstacle fixed."""
    from formation.baselines.barrier_certificate import BARRIER_GAIN, BarrierCertificate

    sc = _two_robots_and_an_obstacle()
    bc = BarrierCertificate(sc)
    px, py = np.array([0.55, 0.0]), np.array([0.0, 8.0])  # r1's point near the obstacle
    ux, uy = np.array([0.9, 0.0]), np.array([0.0, 0.0])   # toward it
    fx, fy = bc.certificate(ux, uy, px, py)
    e = np.array([px[0] - 1.2, 0.0])
    h = e @ e - (0.3 + bc.radius[0]) ** 2
    g1 = -2.0 * e
    excess = g1 @ np.array([0.9, 0.0]) - BARRIER_GAIN * h ** 3
    fixed = np.array([0.9, 0.0]) - excess / (g1 @ g1) * g1      # a fixed obstacle
    shared = np.array([0.9, 0.0]) - excess / (2 * (g1 @ g1)) * g1  # the obstacle moves too
    assert excess > 0
    got = np.array([fx[0], fy[0]])
    assert np.linalg.norm(got - shared) < 0.05 * np.linalg.norm(fixed - shared)
    assert fy[1] == pytest.approx(0.0, abs=1e-3)  # r2, far away, keeps its (zero) nominal


def test_one_robot_returns_the_nominal_and_skips_the_obstacles():
    from formation.baselines.barrier_certificate import BarrierCertificate

    bc = BarrierCertificate(_two_robots_and_an_obstacle())
    ux, uy = bc.certificate(np.array([5.0]), np.array([0.0]), np.array([1.0]), np.array([0.0]))
    assert (ux.tolist(), uy.tolist()) == ([5.0], [0.0])  # into the obstacle, not thresholded


def test_each_wheel_is_clipped_on_its_own():
    """A turn that asks more than the limit of one wheel: that wheel is clipped and the
    other is not scaled with it, so the turn changes (the scaling of §13 would keep it)."""
    from formation.baselines.barrier_certificate import BarrierCertificate

    bc = BarrierCertificate(_two_robots_and_an_obstacle())
    l, r, b = bc.l[0], 0.05, 0.15
    ux, uy = np.array([1.0, 0.5]), np.array([0.5, 0.0])
    th = np.array([0.0, 0.0])
    wr, wl = bc.unicycle_commands(ux, uy, th)
    v, w = 1.0, 0.5 / l                       # robot 1: v = u_x, omega = u_y / l at theta = 0
    want_r, want_l = (v + b * w) / r, (v - b * w) / r
    assert want_r > 30.0 and abs(want_l) < 30.0 and w < 1.5 / b
    assert (wr[0], wl[0]) == pytest.approx((30.0, want_l))  # clipped / untouched
    assert wl[0] != pytest.approx(want_l * 30.0 / want_r)   # not the direction-keeping scaling
    assert (wr[1], wl[1]) == pytest.approx((10.0, 10.0))    # robot 2: straight, within limits
    # a turn beyond omega_max = v_max / b is clipped first, on its own
    wr, wl = bc.unicycle_commands(np.array([0.0, 0.0]), np.array([5.0, 0.0]), th)
    assert (wr[0], wl[0]) == pytest.approx((30.0, -30.0))


# ------------------------------------------------------------------ reproducibility


def test_the_same_task_gives_the_same_row():
    doc = copy.deepcopy(SUITE)
    doc["suite"].update(seeds=1, t_final=4.0)
    suite = parse_suite(doc, source="repro")
    timing = {"wall_seconds", "compute_ms_per_step"}
    for task in tasks_of(suite, expand_suite(suite)):
        a, b = run_task(task), run_task(dict(task))
        a.pop("_paths"), b.pop("_paths")
        assert {k: v for k, v in a.items() if k not in timing} == \
            {k: v for k, v in b.items() if k not in timing}, task["controller"]
        assert a["complete"], a["fault_message"]


# ------------------------------------------------------------------ formation_gap: moving slots


def _formation_gap(controllers):
    doc = copy.deepcopy(SUITE)
    doc["suite"].update(controllers=controllers, t_final=40.0, jitter=0.05, heading_jitter=0.2)
    doc["control"]["rate"] = 50.0
    doc["scenarios"] = [{"kind": "formation_gap", "n": [3], "gap": 1.2}]
    return expand_suite(parse_suite(doc, source="gap.toml"))[0].scenario


def test_the_baselines_follow_the_reshaped_slots_through_the_gap():
    """nid feeds q_dot(t) forward (nu = Omega0 - q_dot), so its look-ahead point sits on the
    moving slot and each body rests l behind it: |s_i - slot_i| -> l = sqrt(2) omega1. The
    Robotarium's position controller k1 (g - p) has no feed-forward: a first-order lag
    behind goals moving at v, |p - g| -> v / k1, the body l further (its heading along +x)."""
    from formation.baselines.loop import slots

    sc = _formation_gap(["nid", "barrier_certificate"])
    t = np.array([0.0, 10.0, 33.0])
    gx, gy = slots(sc, 0.5 * t, 0 * t, t)  # s_r = (0.5 t, 0); q_i(t) of the reshapes
    q = np.array(sc.offset_set().at(t)[:2])
    assert np.allclose(gx, 0.5 * t - q[0]) and np.allclose(gy, -q[1])
    assert not np.allclose(q[:, :, 0], q[:, :, 1])  # the offsets do change
    l, v, k1 = math.sqrt(2) * 0.1, 0.5, 1.0
    walls_end = max(p[0] for w in sc.walls for p in w.points)
    for c, want in (("nid", l), ("barrier_certificate", v / k1 + l)):
        traj, _ = run_controller(c, sc)
        row, details = run_scores(traj, sc)
        assert traj.complete and row["collisions"] == 0, c
        assert np.all(traj.x[:, -1] > walls_end + 1.0), c  # every robot came through
        final = np.array(list(details["final_distance_to_slot"].values()))
        assert np.allclose(final, want, atol=5e-3), (c, final)
    assert not row["success"]  # barrier_certificate: its lag, 0.64 m, is beyond 2 omega1 + 0.05
