"""Walls in runs (docs/departures.md §20): reader, engines, judges, outputs.

- the spatial index of segments against brute force, and the fused engine's
  pruned rows against every segment's row (the same QP solution);
- ``examples/walls_gap.toml``: §20's triangle at a 1.2 m gap: the side
  robots held at the blocks (a deadlock for each, no collision), equal in
  the blocks and fused engines, sampled and continuous;
- a robot sliding along a slanted wall and round its end (a convex corner);
- bad input refused in one line, exit 2, nothing written; unsafe starts;
- the collision judge and the gaps against matplotlib's point-in-polygon and
  a brute-force distance; the run folder, the figures, the bag, ir-sim.
"""

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from blocks.safety import filter_velocity, segment_distance, wall_barriers
from formation.cli import main
from formation.engines import build_system
from formation.engines.barriers import BarrierGeometry, WallIndex
from formation.metrics import run_metrics, wall_collisions, wall_gaps
from formation.simulate import simulate
from graphs.builder import check_safe_start, wall_segments
from graphs.scenario import ScenarioError, WallSpec, load_scenario, parse_scenario
from graphs.writer import scenario_toml

from conftest import assert_robot_outputs_agree, assert_untouched, sentinel_out, write_scenario_file

ROOT = Path(__file__).resolve().parents[2]
GAP = ROOT / "examples" / "walls_gap.toml"
RNG = np.random.default_rng(22)


def gap_doc():
    return tomllib.loads(GAP.read_text())


def gap_scenario(t_final=None, continuous=False):
    doc = gap_doc()
    if continuous:
        del doc["control"]
    if t_final is not None:
        doc["simulation"]["t_final"] = float(t_final)
    return parse_scenario(doc, source="walls_gap")


def run(sc, engine="fused"):
    return simulate(build_system(engine, None, sc), progress=False)


_RUNS = {}


def cached(key, make):
    if key not in _RUNS:
        sc = make()
        res = run(sc)
        _RUNS[key] = (sc, res, run_metrics(res, sc))
    return _RUNS[key]


# --------------------------------------------------------------------------- the index


def _floor_plan(n, long=3):
    """n short random segments and a few long ones (a long one must not widen every query)."""
    a = RNG.uniform(0, 30, (n, 2))
    b = a + RNG.uniform(-2, 2, (n, 2))
    la = RNG.uniform(0, 30, (long, 2))
    lb = la + RNG.uniform(-40, 40, (long, 2))
    return np.vstack([np.hstack([a, b]), np.hstack([la, lb])])


def _brute(seg, px, py):
    return segment_distance(px[:, None], py[:, None], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3])


def test_index_near_is_exact():
    seg = _floor_plan(150)
    idx = WallIndex(seg)
    px, py = RNG.uniform(-5, 35, 300), RNG.uniform(-5, 35, 300)
    radius = RNG.uniform(0, 4, 300)
    radius[:5] = np.inf
    i, k, d = idx.near(px, py, radius)
    D = _brute(seg, px, py)
    want = np.argwhere(D <= radius[:, None])
    assert want.shape[0] > 300
    np.testing.assert_array_equal(np.column_stack([i, k]), want)
    np.testing.assert_array_equal(d, D[want[:, 0], want[:, 1]])


def test_index_nearest_is_exact():
    seg = _floor_plan(150)
    px, py = RNG.uniform(-50, 80, 500), RNG.uniform(-50, 80, 500)
    px[0] = np.nan
    d, k = WallIndex(seg).nearest(px, py)
    D = _brute(seg, px, py)
    assert d[0] == np.inf and k[0] == -1
    np.testing.assert_array_equal(d[1:], D[1:].min(axis=1))
    np.testing.assert_array_equal(k[1:], D[1:].argmin(axis=1))
    assert WallIndex(np.zeros((0, 4))).nearest(px, py)[1].max() == -1


def test_index_nearest_ties_go_to_the_first_segment():
    """Off a convex corner two segments are equally near (the shared vertex): the first wins."""
    box = np.array([[0.0, 0.0, 2.0, 0.0], [2.0, 0.0, 2.0, 2.0], [2.0, 2.0, 0.0, 2.0],
                    [0.0, 2.0, 0.0, 0.0]])
    many = np.vstack([RNG.uniform(20, 40, (60, 4)), box])  # the box's segments are 60..63
    px = np.array([-0.3, 2.5, 2.2, -1.0])
    py = np.array([-0.4, -0.1, 2.9, 3.0])
    d, k = WallIndex(many).nearest(px, py)
    D = _brute(many, px, py)
    np.testing.assert_array_equal(d, D.min(axis=1))
    np.testing.assert_array_equal(k, D.argmin(axis=1))  # numpy's argmin: the first of a tie
    assert k.tolist() == [60, 60, 61, 62]


def test_pruned_rows_give_the_unpruned_solution():
    """The fused rows (index, exact pruning) give the QP of every segment within range."""
    seg = _floor_plan(120)
    N, alpha, rng_ = 400, 10.0, 6.0
    px, py = RNG.uniform(0, 30, 3 * N), RNG.uniform(0, 30, 3 * N)
    pad = 0.25 + math.sqrt(2) * 0.1
    ok = _brute(seg, px, py).min(axis=1) > pad + 0.01  # safe starts only
    px, py = px[ok][:N], py[ok][:N]
    N = px.size
    geo = BarrierGeometry(np.zeros((0, 2)), np.zeros(0), np.full(N, 0.25), np.full(N, 0.1),
                          alpha, rng_, walls=seg)
    nx, ny = RNG.normal(0, 2, N), RNG.normal(0, 2, N)
    # no robot rows: put the robots far apart in what they hear
    far = 1e6 + np.arange(N) * 1e4  # heard points far from every robot: no robot rows
    ax, ay, b, _ = geo.rows(px, py, far, far, nx, ny)
    got = filter_velocity(nx, ny, ax, ay, b)
    D = _brute(seg, px, py)
    full = wall_barriers(px[:, None], py[:, None], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3],
                         pad, alpha)
    keep = D <= rng_
    A, B, C = (np.where(keep, v, p) for v, p in zip(full[:3], (0.0, 0.0, -np.inf)))
    want = filter_velocity(nx, ny, A, B, C)
    assert got[2].sum() > 20  # the walls acted on many robots
    np.testing.assert_allclose(got[0], want[0], atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], atol=1e-12)
    assert ax.shape[1] < 20  # each robot's rows stay few, not all 123 segments
    # margins: the smallest h over the segments within range
    np.testing.assert_allclose(geo.margins(px, py, far, far),
                               np.where(keep, D - pad, np.inf).min(axis=1), atol=1e-15)


# --------------------------------------------------------------------------- §20's deadlock


def test_walls_gap_holds_the_side_robots():
    """§20: the side robots are held at the blocks to the end, reported, no collision."""
    sc, res, m = cached("gap", lambda: gap_scenario())
    assert res.complete
    assert m["collisions"] == []
    held = {d["robot"]: d for d in m["deadlocks"]}
    assert sorted(held) == ["r2", "r3"]  # every robot concerned, and only them
    for r in ("r2", "r3"):
        assert held[r]["t_start"] < 16.0 and held[r]["t_end"] == sc.simulation.t_final
        assert m["robots"][r]["final_error"] > 12.5  # measured 12.991 m
        assert m["robots"][r]["min_gap_to_walls"] > 0.0
        assert m["robots"][r]["min_margin"] >= -1e-9  # s_bar at the face, h = 0
        x = res.signal(f"{r}_x")
        assert x.max() < 6.0 - 0.25  # never reached the blocks' face x = 6
    assert m["robots"]["r2"]["nearest_wall"] == 0 and m["robots"]["r3"]["nearest_wall"] == 1
    assert m["robots"]["r1"]["final_error"] < 0.2  # the tip went through the gap
    assert res.signal("r1_x")[-1] > 15.0
    # the tip's barrier h in the gap: 0.6 - (0.25 + sqrt(2) 0.1)
    assert m["robots"]["r1"]["min_margin"] == pytest.approx(0.6 - 0.25 - math.sqrt(2) * 0.1,
                                                            abs=1e-6)
    assert m["walls"] == 2


def test_walls_gap_continuous_also_deadlocks():
    sc, res, m = cached("gap-ct", lambda: gap_scenario(t_final=25.0, continuous=True))
    assert res.complete and m["collisions"] == []
    assert sorted(d["robot"] for d in m["deadlocks"]) == ["r2", "r3"]
    assert min(r["min_margin"] for r in m["robots"].values()) >= -1e-6


def test_blocks_equal_fused_with_walls_sampled():
    sc = gap_scenario(t_final=20.0)
    a, b = run(sc, "blocks"), run(sc, "fused")
    assert a.complete and b.complete
    assert float(np.mean(b.signal("r2_cbf_active"))) > 0.1
    assert_robot_outputs_agree(a, b)
    ma, mb = run_metrics(a, sc), run_metrics(b, sc)
    assert ma["deadlocks"] == mb["deadlocks"] and ma["collisions"] == mb["collisions"] == []


@pytest.mark.slow
def test_blocks_agree_with_fused_with_walls_continuous():
    sc = gap_scenario(t_final=16.0, continuous=True)
    a, b = run(sc, "blocks"), run(sc, "fused")
    for r in ("r1", "r2", "r3"):
        for s in ("x", "y"):
            np.testing.assert_allclose(a.signal(f"{r}_{s}"), b.signal(f"{r}_{s}"), atol=1e-4)


def slide_doc(rate=50.0):
    """One robot along +x meets a slanted polyline and slides round its end (convex corner)."""
    doc = gap_doc()
    doc["robots"] = [doc["robots"][0]]
    doc["graph"]["edges"] = [["leader", "r1"]]
    doc["simulation"]["t_final"] = 30.0
    doc["walls"] = [{"points": [[5.0, -3.0], [8.0, 0.8], [9.0, 0.8]]}]
    if rate is None:
        del doc["control"]
    return doc


@pytest.mark.parametrize("rate", [50.0, None], ids=["50 Hz", "continuous"])
def test_a_robot_slides_round_a_wall_end(rate):
    sc = parse_scenario(slide_doc(rate), source="slide")
    res = run(sc)
    m = run_metrics(res, sc)
    assert res.complete and m["collisions"] == [] and m["deadlocks"] == []
    r = m["robots"]["r1"]
    # at 50 Hz the barrier holds at the samples: h dips a little between them (measured
    # -0.0014 m) into the margin delta = 0.141 m; in continuous time h >= 0 (rtol 1e-8)
    assert r["min_margin"] >= (-0.01 if rate else -1e-6)
    assert r["min_gap_to_walls"] > 0.0
    assert r["cbf_active_fraction"] > 0.05  # the wall held it for a while
    y = res.signal("r1_y")
    assert y.max() > 0.8 + 0.25  # it went over the wall's end
    assert r["final_error"] < 0.2  # and formed again


# --------------------------------------------------------------------------- bad input


def _gap_with(**wall):
    def mutate(doc):
        doc["walls"][0] = wall
        return doc
    return mutate


BAD = [
    ("one point", _gap_with(points=[[6.0, 0.6]]), "walls[0].points", "at least 2 points"),
    ("closed with two", _gap_with(points=[[6.0, 0.6], [12.0, 0.6]], closed=True),
     "walls[0].points", "at least 3 points"),
    ("nan point", _gap_with(points=[[6.0, 0.6], [math.nan, 0.6]]), "walls[0].points[1][0]",
     "finite"),
    ("inf point", _gap_with(points=[[6.0, 0.6], [12.0, math.inf]]), "walls[0].points[1][1]",
     "finite"),
    ("repeated point", _gap_with(points=[[6.0, 0.6], [12.0, 0.6], [12.0, 0.6], [6.0, 4.0]]),
     "walls[0].points[2]", "length 0"),
    ("closing repeats first", _gap_with(points=[[6.0, 0.6], [12.0, 0.6], [12.0, 4.0],
                                                [6.0, 0.6]], closed=True),
     "walls[0].points[0]", "do not repeat it"),
    ("point of 3", _gap_with(points=[[6.0, 0.6, 1.0], [12.0, 0.6]]), "walls[0].points[0]",
     "2 numbers"),
    ("string point", _gap_with(points=[[6.0, "a"], [12.0, 0.6]]), "walls[0].points[0][1]",
     "number"),
    ("closed not bool", _gap_with(points=[[6.0, 0.6], [12.0, 0.6]], closed="yes"),
     "walls[0].closed", "true or false"),
    ("unknown key", _gap_with(points=[[6.0, 0.6], [12.0, 0.6]], thickness=0.1),
     "walls[0].thickness", "unknown key"),
    ("no points", _gap_with(closed=False), "walls[0].points", "missing"),
    ("not a table", lambda d: {**d, "walls": [[1, 2]]}, "walls[0]", "must be a table"),
    ("field", lambda d: {**d, "safety": {"avoidance": "field"}}, "walls", '"cbf" or "field+cbf"'),
    ("none", lambda d: {**d, "safety": {"avoidance": "none"}}, "walls", '"cbf" or "field+cbf"'),
    ("default field", lambda d: {k: v for k, v in d.items() if k != "safety"}, "walls",
     "only through the safety filter"),
]


@pytest.mark.parametrize("case, mutate, key, words", BAD, ids=[c[0] for c in BAD])
def test_bad_walls_are_refused(case, mutate, key, words, tmp_path, capsys):
    path = write_scenario_file(tmp_path, mutate(gap_doc()))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert exc.value.key == key, msg
    assert "\n" not in msg and words in msg and str(path) in msg
    out = sentinel_out(tmp_path)
    capsys.readouterr()
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and msg in err and "Traceback" not in err
    assert_untouched(out)


UNSAFE = [
    ("inside a closed wall", [[-3.0, 0.6], [12.0, 0.6], [12.0, 4.0], [-3.0, 4.0]], True,
     "inside closed wall 0"),
    ("within the margin", [[-3.0, 1.2], [12.0, 1.2], [12.0, 4.0], [-3.0, 4.0]], True,
     "within the safety margin of wall 0"),
    ("on a polyline", [[-3.0, 1.0], [0.0, 1.0]], False, "within the safety margin of wall 0"),
]


@pytest.mark.parametrize("case, points, closed, words", UNSAFE, ids=[c[0] for c in UNSAFE])
def test_unsafe_start_at_a_wall_is_refused(case, points, closed, words, tmp_path, capsys):
    doc = gap_doc()
    doc["walls"][0] = {"points": points, "closed": closed}
    sc = parse_scenario(doc, source="unsafe")
    with pytest.raises(ValueError, match=words):
        check_safe_start(sc)
    path = write_scenario_file(tmp_path, doc)
    out = sentinel_out(tmp_path)
    capsys.readouterr()
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and "robot r2" in err
    assert_untouched(out)


def test_a_safe_start_near_a_wall_is_accepted():
    doc = gap_doc()
    # r2's s_bar is at about (-1.49, 1.0): a wall 0.4 m above it is outside its pad 0.391
    doc["walls"][0] = {"points": [[-3.0, 1.0 + 0.4 + 0.01], [0.0, 1.41]]}
    check_safe_start(parse_scenario(doc, source="ok"))


# --------------------------------------------------------------------------- judges


def _crosses(x, y, seg):
    """Per move j-1 -> j: does it meet one of ``seg``? Solving p0 + s d = a + t e for s, t."""
    out = np.zeros(x.size - 1, dtype=bool)
    for j in range(1, x.size):
        p0, d = np.array([x[j - 1], y[j - 1]]), np.array([x[j] - x[j - 1], y[j] - y[j - 1]])
        for ax, ay, bx, by in seg:
            e = np.array([bx - ax, by - ay])
            M = np.column_stack([d, -e])
            if abs(np.linalg.det(M)) < 1e-14:
                continue  # parallel: a random walk is never exactly collinear with a wall
            st = np.linalg.solve(M, np.array([ax, ay]) - p0)
            out[j - 1] |= bool((0 <= st[0] <= 1) and (0 <= st[1] <= 1))
    return out


def test_wall_collisions_against_brute_force():
    """Contacts: distance to any segment < rho, inside (matplotlib's contains_points), or
    a move between two rows that crosses a segment (solved for the crossing point)."""
    from types import SimpleNamespace as S

    walls = (WallSpec(((0.0, 0.0), (3.0, 0.0), (3.0, 2.0), (0.0, 2.0)), True),
             WallSpec(((5.0, -1.0), (5.0, 3.0), (7.0, 3.0))),
             WallSpec(((1.0, 4.0), (2.0, 6.0), (0.0, 6.0)), True))
    robots = tuple(S(name=f"r{k}", body_radius=rho) for k, rho in enumerate((0.0, 0.2, 0.5)))
    sc = S(walls=walls, robots=robots)
    T = 400
    t = np.arange(T) * 0.1
    X = np.cumsum(RNG.normal(0, 0.3, (3, T)), axis=1) + 3.0
    Y = np.cumsum(RNG.normal(0, 0.3, (3, T)), axis=1) + 2.0
    got = wall_collisions(X, Y, t, sc)
    seg = wall_segments(sc)
    owner = np.repeat(np.arange(3), [len(w.segments()) for w in walls])
    want = []
    for i, r in enumerate(robots):
        for w, wall in enumerate(walls):
            s = seg[owner == w]
            d = segment_distance(X[i][:, None], Y[i][:, None], s[:, 0], s[:, 1], s[:, 2],
                                 s[:, 3]).min(axis=1)
            hit = d < r.body_radius
            if wall.closed:
                hit |= MplPath(np.array(wall.points)).contains_points(
                    np.column_stack([X[i], Y[i]]))
            hit[1:] |= _crosses(X[i], Y[i], s)
            starts = np.flatnonzero(hit & ~np.concatenate([[False], hit[:-1]]))
            want += [{"t": float(t[j]), "robot": r.name, "with": f"wall {w}"} for j in starts]
    key = lambda c: (c["t"], c["robot"], c["with"])  # noqa: E731
    assert len(want) > 5
    # the point robot r0 meets wall 1 (a polyline) only by crossing it between rows
    assert any(c["robot"] == "r0" and c["with"] == "wall 1" for c in want)
    assert sorted(got, key=key) == sorted(want, key=key)
    # the gaps: signed distance to the nearest segment less rho, negative inside
    gap, wall = wall_gaps(X, Y, sc)
    D = segment_distance(X[..., None], Y[..., None], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3])
    inside = np.zeros(X.shape, dtype=bool)
    for w in (0, 2):
        for i in range(3):
            inside[i] |= MplPath(np.array(walls[w].points)).contains_points(
                np.column_stack([X[i], Y[i]]))
    want_gap = np.where(inside, -1, 1) * D.min(axis=2) - np.array([0.0, 0.2, 0.5])[:, None]
    np.testing.assert_allclose(gap, want_gap, atol=1e-12)
    np.testing.assert_array_equal(wall, owner[D.argmin(axis=2)])


def test_min_gap_to_walls_is_the_definition():
    sc, res, m = cached("gap", lambda: gap_scenario())
    seg = wall_segments(sc)
    owner = np.repeat(np.arange(2), 4)
    for r in sc.robots:
        x, y = res.signal(f"{r.name}_x"), res.signal(f"{r.name}_y")
        D = segment_distance(x[:, None], y[:, None], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3])
        k = np.unravel_index(np.argmin(D), D.shape)
        assert m["robots"][r.name]["min_gap_to_walls"] == pytest.approx(
            D.min() - r.body_radius, abs=1e-12)
        assert m["robots"][r.name]["nearest_wall"] == owner[k[1]]


# --------------------------------------------------------------------------- outputs


def test_walls_round_trip_through_the_writer_and_the_run_folder(tmp_path, capsys):
    sc = gap_scenario(t_final=1.0)
    back = parse_scenario(tomllib.loads(scenario_toml(sc)), source=sc.source)
    assert back == sc and back.walls == sc.walls and back.walls[0].closed
    assert sc.replace(walls=(WallSpec(((0, 5), (1, 5))),)).walls[0].points == ((0.0, 5.0),
                                                                              (1.0, 5.0))
    path = tmp_path / "gap.toml"
    path.write_text(scenario_toml(sc))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--no-plots"]) == 0
    text = (out / "scenario.toml").read_text()
    assert text.count("[[walls]]") == 2
    assert load_scenario(out / "scenario.toml").walls == sc.walls
    m = json.loads((out / "metrics.json").read_text())
    assert m["walls"] == 2 and "min_gap_to_walls" in m["robots"]["r1"]


def test_no_walls_no_wall_keys(tmp_path):
    """Without [[walls]] metrics.json is as before: no wall keys at all."""
    doc = gap_doc()
    del doc["walls"]
    sc = parse_scenario(doc, source="free")
    m = run_metrics(run(sc.with_simulation(t_final=1.0)), sc.with_simulation(t_final=1.0))
    assert "walls" not in m and "min_gap_to_walls" not in m["robots"]["r1"]
    assert "walls" not in sc.to_document()


def test_figures_draw_the_walls():
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.patches import Polygon

    from formation.plots import plot_trajectories

    sc, res, _ = cached("gap", lambda: gap_scenario())
    ax = plot_trajectories(res.response, sc)
    polys = [p for p in ax.patches if type(p) is Polygon]  # not the arrows (a subclass)
    assert len(polys) == 2
    np.testing.assert_allclose(polys[0].get_xy()[:4], np.array(sc.walls[0].points))


def test_safety_figure_has_a_walls_panel(tmp_path, capsys):
    import matplotlib
    matplotlib.use("Agg")

    from formation.plots import plot_safety

    sc = gap_scenario(t_final=2.0)
    path = tmp_path / "gap.toml"
    path.write_text(scenario_toml(sc))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--no-plots"]) == 0
    fig = plot_safety(str(out))
    titles = [a.get_title() for a in fig.axes]
    assert any("nearest wall" in t for t in titles) and len(fig.axes) == 2


def test_bag_has_the_walls_as_line_strips(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader

    sc = gap_scenario(t_final=0.5)
    doc = sc.to_document()
    doc["walls"].append({"points": [[-3.0, 3.0], [0.0, 3.5], [1.0, 5.0]], "closed": False})
    path = write_scenario_file(tmp_path, doc, "gap.toml")
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--no-plots", "--bag"]) == 0
    with AnyReader([out / "rosbag2"]) as rd:
        con = [c for c in rd.connections if c.topic == "/obstacles"]
        (msg,) = [rd.deserialize(raw, c.msgtype) for c, _, raw in rd.messages(connections=con)]
    walls = [mk for mk in msg.markers if mk.ns == "walls"]
    assert [mk.id for mk in walls] == [0, 1, 2]
    assert all(mk.type == 4 for mk in walls)  # LINE_STRIP
    pts = [[(p.x, p.y) for p in mk.points] for mk in walls]
    assert pts[0] == [tuple(q) for q in doc["walls"][0]["points"]] + [(6.0, 0.6)]  # closed
    assert pts[2] == [tuple(q) for q in doc["walls"][2]["points"]]  # open: as given


def test_irsim_walls_where_ours_are(tmp_path):
    """ir-sim's polygon and linestring sit where our walls are: its flags against ours."""
    pytest.importorskip("irsim")
    from formation.irsim import _make_env, load_irsim, refusal, world_document

    doc = gap_doc()
    doc["walls"].append({"points": [[-3.0, 3.0], [0.0, 3.5], [1.0, 5.0]]})
    sc = parse_scenario(doc, source="gap")
    assert refusal(sc, "gap") is None
    world = world_document(sc)
    env = _make_env(load_irsim(), world, verbose=False)
    robot = env.robot_list[0]
    body = sc.robots[0].body_radius
    probes = [((9.0, 2.0), {"wall 0"}),            # inside block 0: a filled polygon
              ((9.0, 0.6 - body + 0.02), {"wall 0"}),  # the body over its lower edge
              ((9.0, 0.0), set()),                 # in the gap: nothing
              ((-1.5, 3.25 + 0.1), {"wall 2"}),    # across the polyline
              ((-1.0, 4.5), set())]                # beside the polyline, not inside anything
    for (x, y), want in probes:
        robot.set_state([x, y, 0.0])
        env.step([np.zeros((2, 1)) for _ in env.robot_list], action_id=[0, 1, 2])
        got = {o.name for o in robot.collision_obj} if robot.collision_flag else set()
        got = {g for g in got if g.startswith("wall")}
        assert got == want, ((x, y), got)
        ours = wall_collisions(np.array([[x], [-50.0], [-60.0]]), np.array([[y], [0.0], [0.0]]),
                               np.zeros(1), sc)
        assert {c["with"] for c in ours if c["robot"] == "r1"} == want


def test_irsim_refuses_a_self_intersecting_polygon():
    pytest.importorskip("irsim")
    from formation.irsim import refusal

    doc = gap_doc()
    doc["walls"][0] = {"points": [[6.0, 0.6], [12.0, 4.0], [12.0, 0.6], [6.0, 4.0]],
                       "closed": True}
    msg = refusal(parse_scenario(doc, source="bow"), "bow.toml")
    assert msg.startswith("bow.toml: --plant irsim: walls[0]") and "\n" not in msg
