"""formation-sim compare: each metric against an independent small computation."""

import math

import numpy as np
import pytest

from formation.baselines.loop import Trajectory
from formation.compare.report import Z95, summary_rows, wilson_interval
from formation.compare.scores import (arrival_times, log_dimensionless_jerk, path_length_ratio,
                                      run_scores, stuck_episodes, tolerance)
from graphs.scenario import parse_scenario


def _scenario(offsets, body=0.2, omega1=0.1, poses=None):
    """Robots r1..rn pinned to a still reference at the origin (heading 0.7 rad)."""
    n = len(offsets)
    poses = poses or [[float(i), 5.0 * i, 0.0] for i in range(n)]
    doc = {"gains": {"k1": 1.0, "k2": 2.0},
           "reference": {"rho": ["0", "0"], "a": [1.0, 1.0], "theta": 0.7},
           "graph": {"leader": "leader", "edges": [["leader", f"r{i + 1}"] for i in range(n)]},
           "control": {"rate": 20.0},
           "robots": [{"name": f"r{i + 1}", "pose": poses[i], "offset": list(offsets[i]),
                       "wheel_radius": 0.05, "half_axle": 0.15, "omega1": omega1,
                       "omega2": 1.0, "body_radius": body} for i in range(n)]}
    return parse_scenario(doc, source="metrics test")


def _trajectory(t, X, Y, wr=None, wl=None, fault=None):
    X, Y = np.atleast_2d(X), np.atleast_2d(Y)
    z = np.zeros_like(X)
    return Trajectory(t, tuple(f"r{i + 1}" for i in range(X.shape[0])), X, Y, z,
                      z + 2.0 if wr is None else wr, z - 1.0 if wl is None else wl,
                      np.zeros(t.size), np.zeros(t.size), np.zeros(t.size), fault,
                      samples=10, loop_seconds=0.5)


def test_path_length_ratio_of_known_paths():
    # robot 1: a 3-4-5 corner (length 7, straight 5); robot 2 goes 2 m out and back 1 m
    X = np.array([[0.0, 3.0, 3.0], [0.0, 2.0, 1.0]])
    Y = np.array([[0.0, 0.0, 4.0], [0.0, 0.0, 0.0]])
    assert path_length_ratio(X, Y) == pytest.approx((7.0 + 3.0) / (5.0 + 1.0))


def test_makespan_of_robots_at_constant_speed():
    """Robot i runs at v_i along x to its slot at the origin; it arrives (and stays) once
    |x| <= tol, at t* = (x0 - tol)/v: the makespan is the later robot's first row past t*."""
    dt, tf = 0.05, 10.0
    t = np.round(np.arange(0.0, tf + dt / 2, dt), 12)
    x0, v = np.array([3.0, 5.0]), np.array([1.0, 0.8])
    X = np.maximum(x0[:, None] - v[:, None] * t, 0.0)
    Y = np.array([[0.0] * t.size, [4.0] * t.size])
    sc = _scenario([(0.0, 0.0), (0.0, -4.0)], poses=[[3.0, 0.0, 0.0], [5.0, 4.0, 0.0]])
    row, det = run_scores(_trajectory(t, X, Y), sc)
    tol = 2 * 0.1 + 0.05
    t_star = (x0 - tol) / v
    expect = [t[np.searchsorted(t, ts - 1e-12)] for ts in t_star]
    assert det["arrival"]["r1"] == pytest.approx(expect[0])
    assert row["makespan"] == pytest.approx(max(expect))
    assert row["success"] and row["collisions"] == 0 and row["deadlocks"] == 0
    assert row["compute_ms_per_step"] == pytest.approx(50.0)  # 0.5 s over 10 steps


def test_makespan_is_nan_when_a_robot_leaves_its_slot_at_the_end():
    d = np.array([[0.1, 0.1, 0.1, 0.4], [0.5, 0.2, 0.1, 0.1]])
    arrive = arrival_times(np.arange(4.0), d, np.array([0.25, 0.25]))
    assert np.isnan(arrive[0]) and arrive[1] == 1.0


def test_min_separation_of_two_robots_passing():
    """Two robots on parallel lines 0.7 m apart pass each other: the closest approach of
    the centres is 0.7 m (at t = 2), less the two bodies."""
    t = np.linspace(0.0, 4.0, 81)
    X = np.array([-2.0 + t, 2.0 - t])
    Y = np.array([0.0 * t, 0.7 + 0.0 * t])
    sc = _scenario([(-2.0, 0.0), (2.0, -0.7)], body=0.3,
                   poses=[[-2.0, 0.0, 0.0], [2.0, 0.7, math.pi]])
    row, det = run_scores(_trajectory(t, X, Y), sc)
    assert row["min_separation"] == pytest.approx(0.7 - 0.6)
    assert row["collisions"] == 0 and row["success"]


def test_a_contact_is_a_collision_and_not_a_success():
    t = np.linspace(0.0, 4.0, 81)
    X = np.array([-2.0 + t, 2.0 - t])
    Y = np.array([0.0 * t, 0.5 + 0.0 * t])  # centres 0.5 m apart, bodies 0.3 + 0.3
    sc = _scenario([(-2.0, 0.0), (2.0, -0.5)], body=0.3,
                   poses=[[-2.0, 0.0, 0.0], [2.0, 0.5, math.pi]])
    row, det = run_scores(_trajectory(t, X, Y), sc)
    assert row["collisions"] == 1 and not row["success"]
    assert det["collisions"][0]["robot"] == "r1" and det["collisions"][0]["with"] == "r2"
    assert row["min_separation"] == pytest.approx(0.5 - 0.6)


def _minimum_jerk(D, T, dt):
    t = np.arange(0.0, T + dt / 2, dt)
    s = t / T
    return t, D * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)


def test_ldlj_of_a_minimum_jerk_reach():
    """x = D (10 s^3 - 15 s^4 + 6 s^5): v_peak = 15 D / (8 T), int (d^2v/dt^2)^2 = 720 D^2/T^5,
    so LDLJ = -ln(T^3 / v_peak^2 * 720 D^2 / T^5) = -ln(720 * 64 / 225), whatever D and T."""
    expect = -math.log(720.0 * 64.0 / 225.0)
    for D, T in ((2.0, 5.0), (0.5, 1.3)):
        t, x = _minimum_jerk(D, T, T / 2000)
        assert log_dimensionless_jerk(t, x, 0.0 * x) == pytest.approx(expect, rel=2e-3)
        # rotated and sampled in the plane, the same
        c, s = math.cos(0.7), math.sin(0.7)
        assert log_dimensionless_jerk(t, c * x + 1.0, s * x - 2.0) == pytest.approx(expect, rel=2e-3)


def test_ldlj_falls_for_a_reach_with_a_stop_in_it():
    t1, x1 = _minimum_jerk(1.0, 2.0, 0.001)
    t = np.concatenate([t1, t1[1:] + 2.0])
    x = np.concatenate([x1, x1[1:] + 1.0])  # two sub-movements, the speed back to 0 between
    t0, x0 = _minimum_jerk(2.0, 4.0, 0.001)
    assert log_dimensionless_jerk(t, x, 0 * x) < log_dimensionless_jerk(t0, x0, 0 * x0) - 0.5


def test_stuck_episodes():
    """r1 stops 3 m short of its slot from t = 2 on (stuck from its first 2 s window at rest);
    r2 arrives and rests: not stuck."""
    t = np.round(np.arange(0.0, 10.0001, 0.1), 10)
    X = np.vstack([np.minimum(t, 2.0), np.minimum(t, 5.0)])
    Y = np.zeros_like(X)
    dist = np.abs(np.array([[5.0], [5.0]]) - X)
    out = stuck_episodes(t, X, Y, dist, np.array([0.25, 0.25]), ["r1", "r2"])
    assert out == [{"robot": "r1", "t_start": pytest.approx(2.0), "t_end": 10.0}]


def test_wheel_effort_and_its_last_tenth():
    t = np.linspace(0.0, 10.0, 101)
    wr = np.vstack([np.where(t < 9.0, 4.0, 1.0)])
    wl = -wr
    sc = _scenario([(0.0, 0.0)], poses=[[0.0, 0.0, 0.0]])
    row, _ = run_scores(_trajectory(t, np.zeros((1, t.size)), np.zeros((1, t.size)), wr, wl), sc)
    late = t >= 9.0
    assert row["wheel_effort"] == pytest.approx(np.mean(np.abs(wr)))
    assert row["wheel_effort_last10"] == pytest.approx(1.0) and late.sum() == 11


def test_tolerance_is_two_omega1_and_five_centimetres():
    assert tolerance([0.1, 0.3]).tolist() == pytest.approx([0.25, 0.65])


def test_wilson_interval_against_its_quadratic():
    """The Wilson bounds are the roots p of (p - k/m)^2 = z^2 p (1 - p) / m."""
    for k, m in ((0, 20), (7, 20), (20, 20), (1, 3)):
        ph, z2 = k / m, Z95 ** 2
        roots = np.sort(np.roots([1 + z2 / m, -(2 * ph + z2 / m), ph ** 2]).real)
        lo, hi = wilson_interval(k, m)
        assert (lo, hi) == pytest.approx((max(0.0, roots[0]), min(1.0, roots[1])), abs=1e-12)


def test_summary_rows_count_successes_and_quartiles():
    pd = pytest.importorskip("pandas")
    table = pd.DataFrame({"scenario": ["a"] * 4, "n": [4] * 4, "controller": ["nid"] * 4,
                          "success": [True, False, True, True], "collisions": [0, 1, 0, 0],
                          "deadlocks": [0, 0, 2, 0], "complete": [True] * 4,
                          "makespan": [4.0, np.nan, 6.0, 8.0], "path_length_ratio": [1.0] * 4,
                          "min_separation": [0.1, -0.1, 0.2, 0.3], "ldj": [-5.0] * 4,
                          "wheel_effort": [1.0] * 4, "wheel_effort_last10": [0.0] * 4,
                          "compute_ms_per_step": [1.0] * 4,
                          "fault": ["none", "none", "none", "unsafe_start"],
                          "fault_message": ["none", "none", "none", "unsafe start: r2"]})
    (r,) = summary_rows(table)
    assert r["faults"] == {"unsafe_start": 1} and r["fault_example"] == "unsafe start: r2"
    assert (r["runs"], r["successes"], r["runs_with_collisions"], r["deadlocks"]) == (4, 3, 1, 2)
    assert r["makespan"] == (6.0, 5.0, 7.0)  # the median and quartiles of the finite values
    assert r["wilson"] == wilson_interval(3, 4)
