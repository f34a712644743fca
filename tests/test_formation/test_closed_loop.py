"""Acceptance of the closed loop (the closed-loop issue): the paper's data with
the default obstacles, and other N and digraphs."""

import math

import numpy as np
import pytest

from conftest import robot, scenario
from formation import simulate
from graphs import build_formation, default_scenario
from formation.metrics import formation_errors, run_metrics


@pytest.fixture(scope="module")
def paper_with_obstacles():
    sc = default_scenario()
    return sc, simulate(build_formation(None, sc))


def test_default_obstacles_clearance_and_recovery(paper_with_obstacles):
    sc, res = paper_with_obstacles
    assert res.complete and res.t[-1] == pytest.approx(100.0)
    m = run_metrics(res, sc)
    t = res.t
    errs = formation_errors(res.response, sc)
    # each obstacle is actually approached by a robot (inside its outer radius)
    for k, o in enumerate(sc.obstacles):
        closest = min(m["robots"][r.name]["min_clearance_to_obstacles"][k]["min_distance_to_center"]
                      for r in sc.robots)
        assert closest < o.outer_radius
    for r in sc.robots:
        for c in m["robots"][r.name]["min_clearance_to_obstacles"]:
            assert c["min_distance_to_center"] > c["inner_radius"]
    # after the last obstacle (target passes it near t = 40 s) the errors come
    # back within the acceptance bounds of the obstacle-free run
    last = max(o.center[0] for o in sc.obstacles) + 3.0 + 10.0
    late = t >= last
    assert errs["r1"][late].max() <= 0.15
    assert errs["r2"][late].max() <= 0.26  # README: 0.2529 (the obstacle-free value)


def test_obstacles_change_the_path(paper_with_obstacles):
    sc, res = paper_with_obstacles
    free = simulate(build_formation(None, sc, obstacles=False), 30.0)
    n = free.t.size
    dev = np.hypot(res.signal("r1_x")[:n] - free.signal("r1_x"), res.signal("r1_y")[:n] - free.signal("r1_y"))
    assert dev.max() > 0.5  # the field really pushed robot 1 around (18, 6.2)


def _shrinks(sc, res, first_max=None, last_bound=0.35):
    errs = formation_errors(res.response, sc)
    t, T = res.t, sc.simulation.t_final
    out = {}
    for name, e in errs.items():
        q1, q4 = e[t <= 0.25 * T], e[t >= 0.75 * T]
        out[name] = (q1.max(), q4.max())
        assert q4.max() < 0.2 * q1.max(), (name, q1.max(), q4.max())
        assert q4.max() <= last_bound, (name, q4.max())
    return out


def test_five_robots_tree_circle_reference():
    R = 10.0
    offs = [(0, 0), (2, 0), (-2, 0), (0, 2), (0, -2)]
    robots = [robot(f"r{k + 1}", (R - o[0] + 3.0 * (-1) ** k, -o[1] - 2.0, 1.5 + 0.3 * k), o,
                    gamma=2.0, a_hat=[8.0, 12.0], d_hat=[0.5, -0.5])
              for k, o in enumerate(offs)]
    edges = [("leader", "r1"), ("r1", "r2"), ("r1", "r3"), ("r2", "r4"), ("r2", "r5")]
    sc = scenario(robots, edges, rho=("cos(0.1*t)", "sin(0.1*t)"), a=(R, R), t_final=120.0)
    sys_ = build_formation(None, sc)
    assert sys_.formation.estimating == ("r2", "r3", "r4", "r5")
    res = simulate(sys_)
    _shrinks(sc, res)
    # the estimates move toward (a, d) (convergence is asymptotic and slow, docs/departures.md §5)
    for n in ("r2", "r4"):
        a_err = math.hypot(res.signal(f"{n}_a_hat_x")[-1] - R, res.signal(f"{n}_a_hat_y")[-1] - R)
        assert a_err < math.hypot(8.0 - R, 12.0 - R)


def test_four_robots_directed_cycle_two_pinned():
    robots = [robot(f"r{k + 1}", (k * 1.0, -1.0 * k, 0.3), (k * 1.5, 2.0 - k), gamma=3.0,
                    a_hat=[0.5, 5.0]) for k in range(4)]
    edges = [("r1", "r2"), ("r2", "r3"), ("r3", "r4"), ("r4", "r1"),
             ("leader", "r1"), ("leader", "r3")]
    sc = scenario(robots, edges, t_final=120.0)
    sys_ = build_formation(None, sc)
    assert sys_.formation.estimating == ("r2", "r4")
    res = simulate(sys_)
    assert res.complete
    _shrinks(sc, res)


def test_weighted_graph_where_lemma1_fails_uses_valid_P_and_converges():
    # docs/departures.md §11 counterexample: the builder warns and uses p = (L+U)^-T 1
    from graphs.lemma1 import Lemma1Warning

    robots = [robot(n, (k, -k, 0.5), (k, 1.0 - k), gamma=2.0, a_hat=[0.9, 9.0])
              for k, n in enumerate(("n1", "n2", "n3"))]
    edges = [("n3", "n1"), ("n1", "n2"), ("n3", "n2"), ("leader", "n2"), ("n1", "n3"), ("n2", "n3")]
    sc = scenario(robots, edges, t_final=80.0)
    with pytest.warns(Lemma1Warning):
        sys_ = build_formation(None, sc)
    assert not sys_.formation.lemma1.holds
    assert sys_.formation.lemma1.P_choice == "alternative"
    res = simulate(sys_)
    _shrinks(sc, res)
