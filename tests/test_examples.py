"""Every example's main() runs headless and writes its figure."""

import importlib.util
import pathlib
import sys

import numpy as np
import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def _load(name):
    sys.path.insert(0, str(EXAMPLES))
    try:
        spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(EXAMPLES))


@pytest.mark.parametrize("name,figs,t_final", [
    ("fig07_08_no_obstacles", ["fig07.png", "fig08.png"], 100.0),
    ("fig09_10_obstacles", ["fig09.png", "fig10.png"], 30.0),
    ("fig11_field_off", ["fig11.png"], 30.0),
    ("interconnect_three_robots", ["interconnect_three_robots.png"], 30.0),
    ("turtlebot3", ["turtlebot3.png"], 60.0),
    ("swap_places", ["swap_places.png"], 30.0),
    ("bag_preview", ["bag_preview.png"], 10.0),
    ("irsim_side_by_side", ["irsim_side_by_side.png"], 6.0),
    ("animation_frame", ["animation_frame.png"], 25.0),
    ("person_crossing", ["person_crossing.png"], 12.0),
    ("doorway", ["doorway.png"], 40.0),
    ("waypoint_loop", ["waypoint_loop.png"], 113.4),
])
def test_example_runs(name, figs, t_final, tmp_path):
    res, extra = _load(name).main(str(tmp_path), t_final=t_final)
    for f in figs:
        assert (tmp_path / f).stat().st_size > 10_000
    if name == "fig07_08_no_obstacles":
        # Figures 7/8 acceptance: t in [50, 100], |s_i - s_r + q_i| <= 0.15 (r1), 0.26 (r2)
        late = res.t >= 50
        assert extra["r1"][late].max() <= 0.15
        assert extra["r2"][late].max() <= 0.26
    if name == "fig11_field_off":
        # with the field off, robot 1 drives right through obstacle 0 (inside R_o, near r_o)
        assert extra["robots"]["r1"]["min_clearance_to_obstacles"][0]["min_distance_to_center"] < 0.5
    if name == "interconnect_three_robots":
        for e in extra.values():
            assert np.all(np.isfinite(e)) and e[-1] < 0.5
    if name == "turtlebot3":
        # 30 Hz, pose noise, wheel limits: it forms, clears the obstacle, and the field is needed
        assert res.complete and extra["collisions"] == []
        for r in extra["robots"].values():
            assert r["late_max_error"] < 0.08 and r["min_clearance"] > 0.15
            assert r["max_abs_w"] <= 6.67 * (1 + 1e-9) and r["saturated_fraction"] < 0.3
        assert {c["robot"] for c in extra["field_off"]["collisions"]} == {"r1", "r2"}
    if name == "person_crossing":
        # docs/departures.md §19: with the c_dot term nobody touches the person (< 0.5 m);
        # without it (c_dot taken as 0, a construction for the comparison) r2 is hit
        assert extra["with"]["collisions"] == []
        assert min(extra["with"]["min_distance_to_person"].values()) > 0.5
        assert [c["robot"] for c in extra["without"]["collisions"]] == ["r2"]
    if name == "doorway":
        # docs/departures.md §21: reshaped into a column and back, the triangle passes the
        # 1.2 m gap with every error within 0.11 m (omega1 = 0.1 m is the floor, (21)), no
        # collision, no deadlock; never reshaped (walls_gap.toml), the side robots are held
        door, gap = extra["doorway"], extra["walls_gap"]
        assert door["complete"] and res.complete and door["collisions"] == []
        assert door["deadlocks"] == [] and max(door["max_error"].values()) <= 0.11
        assert min(door["max_error"].values()) >= 0.0999  # the floor is reached: not vacuous
        assert all(g > 0.3 for g in door["min_gap_to_walls"].values())
        assert gap["collisions"] == [] and sorted(d["robot"] for d in gap["deadlocks"]) == ["r2",
                                                                                          "r3"]
        assert gap["max_error"]["r2"] > 10.0 and gap["max_error"]["r1"] <= 0.11
    if name == "irsim_side_by_side":
        # the exchange of places under the CBF, three ways: ir-sim under our controller stays
        # within 0.3 m of our exact arcs (Euler against exact arcs at 50 Hz), and nobody collides
        # by our metrics or by ir-sim's own flags
        assert res.complete and res.extra["plant"] == "irsim"
        assert 0.0 < extra["irsim"]["max_distance_to_exact"] < 0.3
        for run in ("exact", "irsim", "rvo"):
            assert extra[run]["collisions"] == [] and extra[run]["min_pair_distance"] > 0.5
        assert extra["exact"]["irsim_collisions"] is None
        assert extra["irsim"]["irsim_collisions"] == [] and extra["rvo"]["irsim_collisions"] == []
    if name == "animation_frame":
        assert extra["t"] == 20.0  # the frame drawn is the row at t = 20 s
    if name == "swap_places":
        # five robots exchange places (50 Hz, body radius 0.25 m): the field alone lets two
        # collide (r1 and r2, 0.327 m apart); the CBF keeps every pair >= 0.842 m apart,
        # and the formation forms (late errors = omega1 = 0.1 m, as with the field)
        field, cbf = extra["field"], extra["cbf"]
        assert field["complete"] and cbf["complete"] and res.complete
        assert [(c["robot"], c["with"]) for c in field["collisions"]] == [("r1", "r2")]
        assert len(field["collision_points"]) == 1 and field["min_pair_distance"] < 0.4
        assert cbf["collisions"] == [] and cbf["deadlocks"] == []
        assert abs(cbf["min_pair_distance"] - 0.842) < 0.01
        assert cbf["min_distance_to_obstacle"] > 0.75  # r_o + body radius
        for run in (field, cbf):
            assert all(abs(e - 0.1) < 0.01 for e in run["late_max_error"].values())
        assert all(0.0 < f < 0.2 for f in cbf["cbf_active_fraction"].values())
        assert all(f == 0.0 for f in field["cbf_active_fraction"].values())
    if name == "bag_preview":
        # drawn from the bag: one odometry message per output row (10 s at 0.05 s), the
        # obstacles once, as two cylinders each
        assert (tmp_path / "run" / "rosbag2" / "metadata.yaml").is_file()
        assert extra["messages"]["/r1/odom"] == extra["messages"]["/formation/graph"] == 201
        assert extra["messages"]["/obstacles"] == 1 and extra["obstacle_markers"] == 4
    if name == "waypoint_loop":
        # docs/departures.md §22, two laps of the loop: "d" forms the tree to omega1 = 0.1 m;
        # the paper's (15) leaves r2 and r3 0.449 and 0.466 m off (0.290 and 0.309 m started
        # at the truth a_hat = a), normalized 1.844 and 1.676 m and growing
        for run in ("d", "d normalized"):
            assert all(abs(e - 0.1) < 1e-3 for e in extra[run]["final_error"].values())
            assert all(e < 0.1 + 1e-3 for e in extra[run]["late_max_error"].values())
            assert all(e["a_hat_x"] == 1.0 and e["a_hat_y"] == 1.0
                       for e in extra[run]["estimates"].values())
        published = {"a+d": (0.449, 0.466), "a+d from a": (0.290, 0.309),
                     "a+d normalized": (1.844, 1.676)}
        for run, (r2, r3) in published.items():
            final = extra[run]["final_error"]
            assert abs(final["r2"] - r2) < 0.01 and abs(final["r3"] - r3) < 0.01, (run, final)
            assert abs(final["r1"] - 0.1) < 1e-3
