"""The figures formation-sim run writes into a run folder (formation.plots)."""

import math
import pathlib

import numpy as np
import pytest
from PIL import Image

from formation.cli import main
from formation.plots import RUN_FIGURES, plot_safety, plot_wheels
from formation.run_folder import read_run

EXAMPLES = pathlib.Path(__file__).resolve().parents[2] / "examples"
ALL_FIGURES = ("trajectories.png", "errors.png") + RUN_FIGURES


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["run", "--out", str(out), "--t-final", "2", "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def swap_run(tmp_path_factory):
    """Five robots with bodies, wheel limits and the CBF, 3 s."""
    out = tmp_path_factory.mktemp("swap")
    assert main(["run", str(EXAMPLES / "swap_places.toml"), "--out", str(out), "--t-final", "3",
                 "--engine", "fused", "--quiet"]) == 0
    return out


def test_the_new_figures_are_in_the_list():
    assert set(RUN_FIGURES) == {"wheels.png", "safety.png", "estimates.png", "lyapunov.png"}


@pytest.mark.parametrize("which", ["paper_run", "swap_run"])
def test_every_figure_is_written_and_not_empty(which, request):
    out = request.getfixturevalue(which)
    for name in ALL_FIGURES:
        path = out / name
        assert path.stat().st_size > 1000, name
        with Image.open(path) as im:
            w, h = im.size
            px = np.asarray(im.convert("L"))
        assert w > 300 and h > 200, name
        assert px.min() < 100, f"{name}: nothing dark drawn"  # lines and text, not a blank page


def test_no_plots_writes_no_figure(tmp_path):
    assert main(["run", "--out", str(tmp_path), "--t-final", "0.5", "--quiet", "--no-plots"]) == 0
    assert not list(tmp_path.glob("*.png"))


def _hlines(ax):
    """y of the horizontal lines (axhline) of an Axes."""
    out = []
    for line in ax.get_lines():
        x, y = line.get_xdata(), line.get_ydata()
        if len(y) == 2 and y[0] == y[1] and list(x) == [0, 1]:
            out.append(float(y[0]))
    return out


def test_wheels_log_scale_where_the_range_is_wide(paper_run):
    """The paper's start-up reaches about 1,000 rad/s, the cruise about 5: a log axis."""
    run = read_run(paper_run)
    peak = max(np.abs(run.column(r.name, s)).max() for r in run.scenario.robots
               for s in ("w_r", "w_l"))
    assert peak > 500
    ax = plot_wheels(run).axes[0]
    assert ax.get_yscale() == "log"
    assert _hlines(ax) == []  # no max_wheel_speed in the paper


def test_wheels_draw_the_limit(swap_run):
    run = read_run(swap_run)
    ax = plot_wheels(run).axes[0]
    limits = {r.max_wheel_speed for r in run.scenario.robots}
    assert limits == {30.0}
    assert _hlines(ax) == [30.0]


def test_safety_thresholds_and_clearances(swap_run):
    run = read_run(swap_run)
    sc = run.scenario
    fig = plot_safety(run)
    obstacles, robots = fig.axes
    delta = math.sqrt(2) * sc.robots[0].omega1  # every robot has omega1 = 0.1
    assert sorted(_hlines(obstacles)) == pytest.approx([0.0, delta])
    assert sorted(_hlines(robots)) == pytest.approx([0.0, 2 * delta])
    # robot 1's curve is its gap to the nearest robot, computed here from the CSV
    r1 = sc.robots[0]
    gaps = [np.hypot(run.column("r1", "x") - run.column(o.name, "x"),
                     run.column("r1", "y") - run.column(o.name, "y")) - r1.body_radius
            - o.body_radius for o in sc.robots[1:]]
    curve = next(line for line in robots.get_lines() if line.get_label() == "r1")
    np.testing.assert_allclose(curve.get_ydata(), np.min(gaps, axis=0), rtol=1e-12)


def test_safety_obstacle_line_is_the_fold_floor_with_field_and_cbf(tmp_path):
    """With field+cbf the barrier keeps s_bar at max(r_o + rho + delta, fold floor) from an
    obstacle (docs/departures.md §16); in the clearance panel (|s - c| - r_o - rho) the
    dotted line is that radius less r_o + rho, here the floor's."""
    import sys

    from blocks.obstacle_field import potential
    from graphs.writer import dumps

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from test_safety_filter import _with_obstacle, crossing_doc

    path = tmp_path / "s.toml"
    path.write_text(dumps(_with_obstacle(crossing_doc("field+cbf", 50.0, t_final=0.5), 1.0)))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet", "--no-plots",
                 "--engine", "fused"]) == 0
    run = read_run(tmp_path / "o")
    r = run.scenario.robots[0]
    o = run.scenario.obstacles[0]
    # the floor from its definition: 1 - E(L)/L = 1/2, by bisection here
    lo, hi = o.inner_radius, o.outer_radius
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(potential(mid, o.inner_radius, o.outer_radius,
                                                o.strength)[0]) / mid > 0.5 else (lo, mid)
    delta = math.sqrt(2) * r.omega1
    assert hi > o.inner_radius + r.body_radius + delta  # the floor is the larger one
    obstacles = plot_safety(run).axes[0]
    assert sorted(_hlines(obstacles)) == pytest.approx(
        [0.0, hi - o.inner_radius - r.body_radius], abs=1e-9)


@pytest.fixture(scope="module")
def crowd_run(tmp_path_factory):
    """60 robots on a binary tree (more than FIGURE_MAX_ROBOTS), 1 s, every figure."""
    import sys

    sys.path.insert(0, str(EXAMPLES.parent))
    from benchmarks.cases import grid_scenario
    from graphs.writer import write_scenario

    base = tmp_path_factory.mktemp("crowd")
    path = base / "crowd.toml"
    write_scenario(grid_scenario(60, "binary_tree", 0, 1.0, body_radius=0.3)[1], str(path))
    out = base / "run"
    assert main(["run", str(path), "--out", str(out), "--engine", "fused", "--quiet"]) == 0
    return out


def test_a_figure_of_many_robots_draws_a_sample_and_says_so(crowd_run):
    from formation.plots import FIGURE_MAX_ROBOTS, plot_run_estimates

    run = read_run(crowd_run)
    n = len(run.scenario.robots)
    assert n > FIGURE_MAX_ROBOTS
    estimating = sum(run.has(r.name, "a_hat_x") for r in run.scenario.robots)  # all but r1
    for fig, of in ((plot_wheels(run), n), (plot_safety(run), n),
                    (plot_run_estimates(run), estimating)):
        text = " ".join([a.get_title() for a in fig.axes]
                        + [fig._suptitle.get_text() if fig._suptitle else ""])
        assert f"{FIGURE_MAX_ROBOTS} of {of} robots drawn" in text
        for ax in fig.axes:
            names = {ln.get_label().split()[0] for ln in ax.get_lines()
                     if ln.get_label().startswith("r")}
            assert len(names) <= FIGURE_MAX_ROBOTS
        assert all(fig.axes[0].collections)  # the band of all robots is drawn beneath


def test_many_robots_safety_curve_is_the_nearest_robot_gap(crowd_run):
    """The robot panel is drawn however many robots there are; its band's lower edge is the
    smallest gap over all pairs at each time, computed here from all pairs."""
    run = read_run(crowd_run)
    robots = run.scenario.robots
    X = np.array([run.column(r.name, "x") for r in robots])
    Y = np.array([run.column(r.name, "y") for r in robots])
    rho = np.array([r.body_radius for r in robots])
    D = (np.hypot(X[:, None] - X[None, :], Y[:, None] - Y[None, :])
         - rho[:, None, None] - rho[None, :, None])
    D[np.arange(len(X)), np.arange(len(X))] = np.inf
    ax = plot_safety(run).axes[-1]
    band = ax.collections[0].get_paths()[0].vertices
    lower = band[1:len(run.time) + 1, 1]  # fill_between's path: the lower edge first
    np.testing.assert_allclose(lower, D.min(axis=(0, 1)), rtol=1e-9)
    curve = next(line for line in ax.get_lines() if line.get_label() == "r1")
    np.testing.assert_allclose(curve.get_ydata(), D[0].min(axis=0), rtol=1e-9)
