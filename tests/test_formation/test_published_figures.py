"""The figures README.md publishes ("Results on the paper's scenario"), pinned to 1e-3.

Each figure is recomputed here from the closed loop's outputs alone: the robot's
actual position (``r<i>_x``, ``r<i>_y``; s, not the transformed point s_bar), the
reference ``ref_sr_x``/``ref_sr_y`` and the robot's offset q_i from the scenario.
Nothing comes from :mod:`formation.metrics`, so a bug there cannot hide a change
of the published numbers (nor the other way round).

Conditions of the README: the paper's scenario (``graphs/scenarios/paper.toml``),
100 s, LSODA with rtol = 1e-8 and atol = 1e-10, outputs every 0.05 s (the
scenario's defaults, checked below). The runs use the fused engine (seconds
each); one figure is also checked on the blocks engine.

=================================================  ==========  ==========
figure                                             r1          r2
=================================================  ==========  ==========
max |s_i - s_r + q_i|, t in [50, 100], no obstacles  0.1000      0.2529
the same with the alternative P = diag(2, 1)         0.1000      0.2256
the same with heading = "estimated" (no obstacles)   0.1000      0.2164
min distance to the obstacle centre (obstacles on)   1.092 (o1)  1.088 (o2)
=================================================  ==========  ==========

and the fold radius of the default obstacles, 1.091 m, that those distances sit at.
"""

import importlib.resources
import tomllib

import numpy as np
import pytest

from formation.engines import build_system
from formation.simulate import simulate
from graphs.scenario import default_scenario, parse_scenario

TOL = 1e-3
T_FINAL = 100.0
SOLVER = dict(method="LSODA", rtol=1e-8, atol=1e-10, output_step=0.05)
WINDOW = (50.0, 100.0)


def _paper_doc():
    text = importlib.resources.files("graphs").joinpath("scenarios", "paper.toml").read_text()
    return tomllib.loads(text)


def _run(engine, scenario=None, *, obstacles, P=None):
    sc = default_scenario() if scenario is None else scenario
    res = simulate(build_system(engine, scenario=sc, obstacles=obstacles, P=P), T_FINAL, **SOLVER)
    assert res.complete and res.fault is None
    assert res.t[-1] == pytest.approx(T_FINAL)
    assert (res.method, res.rtol, res.atol) == ("LSODA", 1e-8, 1e-10)
    return sc, res


def late_error(res, scenario, name):
    """max over WINDOW of |s_i - s_r + q_i| (Euclidean), from the outputs."""
    q = scenario.robot(name).offset
    ex = res.signal(f"{name}_x") - res.signal("ref_sr_x") + q[0]
    ey = res.signal(f"{name}_y") - res.signal("ref_sr_y") + q[1]
    w = (res.t >= WINDOW[0]) & (res.t <= WINDOW[1])
    assert w.sum() == 1001  # the whole window, every 0.05 s
    return float(np.hypot(ex, ey)[w].max())


def min_distance(res, name, centre):
    return float(np.hypot(res.signal(f"{name}_x") - centre[0],
                          res.signal(f"{name}_y") - centre[1]).min())


@pytest.fixture(scope="module")
def free():
    return _run("fused", obstacles=False)


@pytest.fixture(scope="module")
def obstacles():
    return _run("fused", obstacles=True)


def test_the_runs_are_the_readme_conditions():
    """The published figures are for the scenario's own solver settings and data."""
    sc = default_scenario()
    sim = sc.simulation
    assert (sim.t_final, sim.output_step, sim.method, sim.rtol, sim.atol) == (
        T_FINAL, SOLVER["output_step"], SOLVER["method"], SOLVER["rtol"], SOLVER["atol"])
    assert [r.name for r in sc.robots] == ["r1", "r2"]
    assert sc.robot("r1").offset == (2.0, 3.0) and sc.robot("r2").offset == (3.0, -5.0)
    assert [o.center for o in sc.obstacles] == [(18.0, 6.2), (37.0, -2.4)]
    assert sc.reference.heading == "broadcast"


def test_reference_output_is_s_r(free):
    """ref_sr is s_r(t) = (t, 10 sin 0.1 t), so the errors below use the paper's reference."""
    _, res = free
    np.testing.assert_allclose(res.signal("ref_sr_x"), res.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.signal("ref_sr_y"), 10 * np.sin(0.1 * res.t), rtol=0, atol=1e-12)


def test_no_obstacles_paper_P(free):
    sc, res = free
    eng_P = build_system("fused", scenario=sc, obstacles=False).formation.P
    assert eng_P == pytest.approx({"r1": 1.0, "r2": 0.5})  # the paper's P = diag(1, 1/2)
    assert late_error(res, sc, "r1") == pytest.approx(0.1000, abs=TOL)
    assert late_error(res, sc, "r2") == pytest.approx(0.2529, abs=TOL)


def test_no_obstacles_alternative_P():
    sys_ = build_system("fused", obstacles=False, P="alternative")
    assert sys_.formation.P == pytest.approx({"r1": 2.0, "r2": 1.0})  # P = diag(2, 1)
    sc, res = _run("fused", obstacles=False, P="alternative")
    assert late_error(res, sc, "r1") == pytest.approx(0.1000, abs=TOL)
    assert late_error(res, sc, "r2") == pytest.approx(0.2256, abs=TOL)


def test_no_obstacles_estimated_heading():
    doc = _paper_doc()
    doc["reference"]["heading"] = "estimated"  # as a scenario file would say it
    sc = parse_scenario(doc, source="paper.toml + heading = estimated")
    assert sc.reference.heading == "estimated"
    _, res = _run("fused", sc, obstacles=False)
    assert late_error(res, sc, "r1") == pytest.approx(0.1000, abs=TOL)
    assert late_error(res, sc, "r2") == pytest.approx(0.2164, abs=TOL)


def test_default_obstacles_min_distance_to_centres(obstacles):
    sc, res = obstacles
    o1, o2 = (o.center for o in sc.obstacles)
    assert min_distance(res, "r1", o1) == pytest.approx(1.092, abs=TOL)
    assert min_distance(res, "r2", o2) == pytest.approx(1.088, abs=TOL)
    # both stay outside the inner radius r_o = 0.5 of every obstacle
    for name in ("r1", "r2"):
        for o in sc.obstacles:
            assert min_distance(res, name, o.center) > o.inner_radius


def test_the_fold_lies_where_the_robots_stay():
    """README: the robots stay 1.09 m from the centres because their targets pass close to
    them and the field's fold lies at 1.091 m (docs/departures.md §10): E(L*) = L* for the
    default obstacles (r_o = 0.5, R_o = 2, strength 1)."""
    from blocks.obstacle_field import fold_radius, potential

    (o, _) = default_scenario().obstacles
    L = fold_radius(o.inner_radius, o.outer_radius, o.strength)
    assert (o.inner_radius, o.outer_radius, o.strength) == (0.5, 2.0, 1.0)
    assert abs(potential(L, 0.5, 2.0, 1.0)[0] - L) < 1e-12
    assert L == pytest.approx(1.091, abs=5e-4)


def test_blocks_engine_gives_the_headline_figure():
    """The block diagram (the default engine of formation-sim) on robot 2's 0.2529."""
    sc, res = _run("blocks", obstacles=False)
    assert res.engine == "blocks"
    assert late_error(res, sc, "r2") == pytest.approx(0.2529, abs=TOL)
