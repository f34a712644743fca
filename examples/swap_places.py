"""Five robots swap places across a pentagon: the potential field against the CBF filter.

The scenario is ``examples/swap_places.toml``: five robots on a pentagon of
radius 2.5 m, each starting at the point opposite its slot, so that all five
paths cross the middle, where one obstacle stands; every robot has a body
radius of 0.25 m, the control runs at 50 Hz with wheels limited to 30 rad/s.

It is run twice (docs/departures.md §16-§17):

- ``avoidance = "field"``: the paper's potential field, which acts around
  obstacles only. The robots go round the obstacle and through each other:
  red crosses mark the collisions (:func:`formation.metrics.collisions`, on
  the real positions), at the midpoint of the two robots when contact starts;
- ``avoidance = "cbf"``: the safety filter. No contact, and the formation
  still forms.

The figure shows the first seconds (the exchange) side by side; the numbers
printed are the closest approach of any two robots, the collisions, the late
errors (t >= 20 s), each robot's ``cbf_active_fraction`` and the deadlocks.

Run: python examples/swap_places.py [OUT_DIR]     (default: writes docs/swap_places.png)
"""

import os
import pathlib
import sys

from _common import out_path

import matplotlib.pyplot as plt
import numpy as np

from blocks.safety import obstacle_reach
from formation.engines import build_system
from formation.metrics import formation_errors, run_metrics
from formation.simulate import simulate
from graphs.scenario import SafetySpec, load_scenario

HERE = pathlib.Path(__file__).resolve().parent
SCENARIO = HERE / "swap_places.toml"
FIGURE = "swap_places.png"
#: The paths are drawn up to this time: the exchange is over by then.
SHOW_UNTIL = 5.0
#: The late errors are judged from here on (a shorter run: its last third).
LATE_FROM = 20.0


def scenario(avoidance="cbf", t_final=None, **safety):
    """The swap scenario with ``[safety] avoidance`` (and alpha, sensing_range) replaced."""
    sc = load_scenario(SCENARIO)
    keep = {"alpha": sc.safety.alpha, "sensing_range": sc.safety.sensing_range}
    sc = sc.replace(safety=SafetySpec(avoidance, **{**keep, **safety}),
                    source=f"{sc.source} [{avoidance}]")
    if t_final is not None:
        sc = sc.with_simulation(t_final=float(t_final))
    return sc


def positions(res, sc):
    return {r.name: (res.signal(f"{r.name}_x"), res.signal(f"{r.name}_y")) for r in sc.robots}


def closest_pair(metrics):
    """``(distance, robot, robot, t)``: the closest approach of two robots' centres.

    From the metrics' nearest robot of each robot (formation.metrics.run_metrics).
    """
    name, m = min(metrics["robots"].items(), key=lambda kv: kv[1]["min_distance_to_other_robots"])
    return m["min_distance_to_other_robots"], name, m["nearest_robot"], m["t_at_nearest_robot"]


def contact_points(res, sc, found):
    """Where each collision starts: the two robots' midpoint, or the robot at an obstacle."""
    pos = positions(res, sc)
    pts = []
    for c in found:
        k = int(np.argmin(np.abs(res.t - c["t"])))
        x, y = pos[c["robot"]][0][k], pos[c["robot"]][1][k]
        if c["with"] in pos:
            x = 0.5 * (x + pos[c["with"]][0][k])
            y = 0.5 * (y + pos[c["with"]][1][k])
        pts.append((float(x), float(y)))
    return pts


def summarize(res, sc, late_from=LATE_FROM):
    """The numbers the example prints (and the test checks)."""
    m = run_metrics(res, sc)
    err = formation_errors(res.response, sc)
    t = res.t
    late = t >= (late_from if t[-1] > late_from else 2.0 * t[-1] / 3.0)
    d, a, b, t_min = closest_pair(m)
    obstacle = min(min(c["min_distance_to_center"] for c in r["min_clearance_to_obstacles"])
                   for r in m["robots"].values())
    return {
        "avoidance": sc.safety.avoidance,
        "complete": res.complete,
        "fault": None if res.fault is None else str(res.fault),
        "min_pair_distance": d, "closest_pair": (a, b), "t_closest": t_min,
        "contact_distance": 2 * max(r.body_radius for r in sc.robots),
        "min_distance_to_obstacle": obstacle,
        "collisions": m["collisions"],
        "collision_points": contact_points(res, sc, m["collisions"]),
        "deadlocks": m["deadlocks"],
        "late_from": float(t[late][0]),
        "late_max_error": {k: float(v[late].max()) for k, v in err.items()},
        "cbf_active_fraction": {k: r["cbf_active_fraction"] for k, r in m["robots"].items()},
        "min_margin": {k: r.get("min_margin") for k, r in m["robots"].items()},
        "wall_seconds": res.wall_seconds,
    }


def _panel(ax, res, sc, numbers, title):
    t = res.t
    show = t <= SHOW_UNTIL
    o = sc.obstacles[0]
    body = sc.robots[0].body_radius
    ax.add_patch(plt.Circle(o.center, o.inner_radius, color="0.55", alpha=0.7, lw=0))
    ax.add_patch(plt.Circle(o.center, obstacle_reach(o.inner_radius, body), fill=False,
                            ls="--", color="0.3", lw=0.8))
    k_end = int(np.flatnonzero(show)[-1])
    srx, sry = res.signal("ref_sr_x"), res.signal("ref_sr_y")
    slots = np.array([(srx[k_end] - r.offset[0], sry[k_end] - r.offset[1]) for r in sc.robots])
    ring = np.vstack([slots, slots[:1]])  # the offsets go round the pentagon in order
    ax.plot(ring[:, 0], ring[:, 1], "-", color="0.75", lw=0.8, zorder=0)
    ax.plot(srx[show], sry[show], "k--", lw=0.8)
    for r in sc.robots:
        x, y = res.signal(f"{r.name}_x"), res.signal(f"{r.name}_y")
        (line,) = ax.plot(x[show], y[show], lw=1.4, label=r.name)
        c = line.get_color()
        ax.plot(x[0], y[0], "o", color=c, ms=5)
        ax.add_patch(plt.Circle((x[k_end], y[k_end]), r.body_radius, color=c, alpha=0.35, lw=0))
    pos = positions(res, sc)
    for c in numbers["collisions"]:  # the bodies in contact, when the contact starts
        k = int(np.argmin(np.abs(t - c["t"])))
        for name in (c["robot"], c["with"]):
            if name in pos:
                ax.add_patch(plt.Circle((pos[name][0][k], pos[name][1][k]), body, fill=False,
                                        color="red", lw=0.8, ls=":"))
    pts = numbers["collision_points"]
    if pts:
        xs, ys = zip(*pts)
        ax.plot(xs, ys, "x", color="red", ms=12, mew=2.5, zorder=5,
                label=f"collision ({len(pts)})")
    text = (f"closest two robots: {numbers['min_pair_distance']:.3f} m "
            f"(contact < {numbers['contact_distance']:.2f} m)\n"
            f"collisions: {len(numbers['collisions'])}, deadlocks: {len(numbers['deadlocks'])}\n"
            f"late max error (t >= {numbers['late_from']:g} s): "
            f"{max(numbers['late_max_error'].values()):.3f} m")
    ax.text(0.02, 0.02, text, transform=ax.transAxes, fontsize=8, va="bottom",
            bbox=dict(boxstyle="round", fc="white", ec="0.7"))
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_aspect("equal", adjustable="box")
    ax.legend(loc="upper left", fontsize=7, ncol=2)


def figure(runs, path):
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 7.2), sharex=True, sharey=True,
                             gridspec_kw={"wspace": 0.05})
    xs = np.concatenate([positions(r[0], r[1])[n][0][r[0].t <= SHOW_UNTIL]
                         for r in runs.values() for n in positions(r[0], r[1])])
    ys = np.concatenate([positions(r[0], r[1])[n][1][r[0].t <= SHOW_UNTIL]
                         for r in runs.values() for n in positions(r[0], r[1])])
    pad = 0.8
    axes[0].set_xlim(xs.min() - pad, xs.max() + pad)
    axes[0].set_ylim(ys.min() - pad - 1.4, ys.max() + pad + 1.0)  # room for the text and legend
    titles = {"field": "potential field only: the robots collide",
              "cbf": r"CBF safety filter ($\alpha$ = 10/s, 50 Hz): no contact"}
    for ax, (name, (res, sc, numbers)) in zip(axes, runs.items()):
        _panel(ax, res, sc, numbers, titles.get(name, name))
    axes[0].set_ylabel("y (m)")
    fig.suptitle(f"Five robots swap places across a pentagon (paths for t <= {SHOW_UNTIL:g} s;\n"
                 "dots: starts, discs: bodies at the end, grey: the slots then)", fontsize=10)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(out_dir=None, t_final=None):
    """Run the swap with the field and with the CBF; write the figure; return (result, numbers).

    ``out_dir`` None writes ``docs/swap_places.png`` (the committed figure).
    ``numbers`` holds the summary of each run under ``"field"`` and ``"cbf"``.
    """
    runs = {}
    for avoidance in ("field", "cbf"):
        sc = scenario(avoidance, t_final)
        res = simulate(build_system("fused", scenario=sc), raise_on_fault=False)
        runs[avoidance] = (res, sc, summarize(res, sc))
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    figure(runs, path)
    numbers = {k: v[2] for k, v in runs.items()}
    numbers["figure"] = str(path)
    return runs["cbf"][0], numbers


def report(numbers):
    lines = []
    for name in ("field", "cbf"):
        n = numbers[name]
        a, b = n["closest_pair"]
        lines.append(f"[{name}] complete: {n['complete']} (fault: {n['fault']}); "
                     f"{n['wall_seconds']:.2f} s")
        lines.append(f"  closest two robots: {a} and {b}, {n['min_pair_distance']:.4f} m apart at "
                     f"t = {n['t_closest']:.2f} s (contact below {n['contact_distance']:.2f} m); "
                     f"closest to the obstacle centre: {n['min_distance_to_obstacle']:.4f} m")
        lines.append("  collisions: " + (", ".join(
            f"{c['robot']} with {c['with']} at t = {c['t']:.2f} s" for c in n["collisions"])
            or "none"))
        lines.append(f"  late max error (t >= {n['late_from']:g} s): " + ", ".join(
            f"{k} {v:.4f}" for k, v in n["late_max_error"].items()))
        lines.append("  cbf_active_fraction: " + ", ".join(
            f"{k} {v:.3f}" for k, v in n["cbf_active_fraction"].items()))
        lines.append("  deadlocks: " + (", ".join(
            f"{d['robot']} {d['t_start']:.2f}-{d['t_end']:.2f} s" for d in n["deadlocks"])
            or "none"))
    lines.append(f"wrote {numbers['figure']}")
    return "\n".join(lines)


if __name__ == "__main__":
    _, numbers = main(*sys.argv[1:2])
    print(report(numbers))
