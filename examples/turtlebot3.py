"""Three TurtleBot3 Burgers: 30 Hz control, pose noise, wheel limits, one obstacle.

The scenario is ``examples/turtlebot3.toml`` (every number in it is explained
there; docs/real_robots.md is the guide):

    leader --> r1 --> r2
                 \\
                  +--> r3        (r2 and r3 estimate the reference, (15))

- robots: wheel radius 0.033 m, half axle 0.080 m, wheels limited to
  6.67 rad/s (0.22 m/s), body radius 0.105 m;
- control at 30 Hz with a zero-order hold, pose noise 0.01 m, 0.01 m, 0.01 rad;
- reference: a circle of radius 3 m at 0.105 m/s; a triangle formation;
- one obstacle (r_o = 0.25 m) between r1's and r2's lanes: both targets pass
  0.28 m from its centre, inside the 0.355 m at which a Burger touches it.

The run is made twice: with the field, and with the field switched off (the
obstacle still counts for the collision check), which shows that the obstacle
is on the path. The figure shows the paths, the formation errors and the
wheel speeds against the limit.

Run: python examples/turtlebot3.py [OUT_DIR]     (default: writes docs/turtlebot3.png)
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
from formation.plots import plot_trajectories
from formation.simulate import simulate
from graphs.scenario import load_scenario

HERE = pathlib.Path(__file__).resolve().parent
SCENARIO = HERE / "turtlebot3.toml"
FIGURE = "turtlebot3.png"
#: The errors are judged over the last 20 s: the obstacle is passed by t = 30 s.
LATE_FROM = 40.0


def _sig(res, label):
    return res.signal(label)


def summarize(res, scenario, late_from=LATE_FROM):
    """The numbers the example prints: one dict per robot, plus the collisions."""
    m = run_metrics(res, scenario)
    err = formation_errors(res.response, scenario)
    t = res.t
    late = t >= (late_from if t[-1] > late_from else 0.5 * t[-1])  # a short run: its second half
    robots = {}
    for r in scenario.robots:
        mr = m["robots"][r.name]
        clear = mr["min_clearance_to_obstacles"]
        d = min((c["min_distance_to_center"] for c in clear), default=float("nan"))
        robots[r.name] = {
            "late_max_error": float(err[r.name][late].max()),
            "max_error_second_half": mr["max_error_second_half"],
            "min_distance_to_obstacle_centre": d,
            # the gap between the robot's body and the nearest obstacle's surface (§17)
            "min_clearance": mr["min_gap_to_obstacles"] if scenario.obstacles else float("nan"),
            "min_distance_to_other_robots": mr["min_distance_to_other_robots"],
            "max_abs_w": max(mr["max_abs_w_r"], mr["max_abs_w_l"]),
            "saturated_fraction": mr["saturated_fraction"],
        }
    return {"robots": robots, "collisions": m["collisions"], "complete": res.complete,
            "fault": None if res.fault is None else str(res.fault), "late_from": float(t[late][0]),
            "wall_seconds": res.wall_seconds}


def _figure(res, off, scenario, path):
    fig = plt.figure(figsize=(12, 6.2))
    gs = fig.add_gridspec(2, 2, width_ratios=[1.35, 1.0], hspace=0.35, wspace=0.25)
    ax = fig.add_subplot(gs[:, 0])
    plot_trajectories(res.response, scenario, ax=ax, markers=6,
                      title="Three TurtleBot3 Burgers, 30 Hz, pose noise 0.01 m / 0.01 rad")
    o = scenario.obstacles[0]
    body = scenario.robots[0].body_radius
    ax.add_patch(plt.Circle(o.center, o.inner_radius, color="0.6", alpha=0.6, lw=0))
    ax.add_patch(plt.Circle(o.center, obstacle_reach(o.inner_radius, body), fill=False,
                            ls="--", color="r", lw=0.8, label="contact: $r_o$ + body radius"))
    colors = [line.get_color() for line in ax.get_lines()[1:1 + 2 * len(scenario.robots):2]]
    for r, c in zip(scenario.robots, colors):
        ax.plot(_sig(off, f"{r.name}_x"), _sig(off, f"{r.name}_y"), ":", color=c, lw=1.0)
    ax.plot([], [], "k:", lw=1.0, label="field off (collides)")
    # the formation triangle at a few times
    t = res.t
    for tk in (0.0, 10.0, 20.0, 30.0, 45.0, 60.0):
        k = int(np.searchsorted(t, min(tk, t[-1])))
        k = min(k, t.size - 1)
        xs = [_sig(res, f"{r.name}_x")[k] for r in scenario.robots]
        ys = [_sig(res, f"{r.name}_y")[k] for r in scenario.robots]
        ax.plot(xs + xs[:1], ys + ys[:1], "-", color="0.5", lw=0.6)
    ax.legend(loc="upper left", fontsize=8)

    err = formation_errors(res.response, scenario)
    ax1 = fig.add_subplot(gs[0, 1])
    for r, c in zip(scenario.robots, colors):
        ax1.semilogy(t, err[r.name], color=c, lw=1.0, label=r.name)
    ax1.axhline(scenario.robots[0].omega1, color="grey", ls=":", lw=1, label=r"$\omega_1$")
    ax1.axvspan(LATE_FROM, t[-1], color="0.9", zorder=0, label="late window")
    ax1.set_ylabel(r"$|s_i - s_r + q_i|$ (m)")
    ax1.set_title("formation error")
    ax1.legend(loc="upper right", fontsize=7, ncol=2)

    ax2 = fig.add_subplot(gs[1, 1], sharex=ax1)
    for r, c in zip(scenario.robots, colors):
        w = np.maximum(np.abs(_sig(res, f"{r.name}_w_r")), np.abs(_sig(res, f"{r.name}_w_l")))
        ax2.plot(t, w, color=c, lw=0.6, label=r.name)
    w_max = scenario.robots[0].max_wheel_speed
    ax2.axhline(w_max, color="r", ls="--", lw=1, label=f"limit {w_max:g} rad/s")
    ax2.set_ylim(0, 1.15 * w_max)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel(r"max($|w_r|, |w_l|$) (rad/s)")
    ax2.set_title("wheel speeds (scaled, never clipped)")
    ax2.legend(loc="lower right", fontsize=7, ncol=2)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(out_dir=None, t_final=None):
    """Run the scenario with and without the field; write the figure; return (result, numbers).

    ``out_dir`` None writes ``docs/turtlebot3.png`` (the committed figure).
    """
    scenario = load_scenario(SCENARIO)
    if t_final is not None:
        scenario = scenario.with_simulation(t_final=float(t_final))
    res = simulate(build_system("fused", scenario=scenario), raise_on_fault=False)
    off = simulate(build_system("fused", scenario=scenario, obstacles=False), raise_on_fault=False)
    numbers = summarize(res, scenario)
    numbers["field_off"] = summarize(off, scenario)
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    _figure(res, off, scenario, path)
    numbers["figure"] = str(path)
    return res, numbers


def report(numbers):
    lines = [f"complete: {numbers['complete']}  (fault: {numbers['fault']})"]
    lines.append(f"{'robot':6} {'late max err':>12} {'2nd-half max':>12} {'min |s-o|':>10} "
                 f"{'clearance':>10} {'min robot gap':>13} {'max |w|':>8} {'saturated':>9}")
    for name, r in numbers["robots"].items():
        lines.append(f"{name:6} {r['late_max_error']:12.4f} {r['max_error_second_half']:12.4f} "
                     f"{r['min_distance_to_obstacle_centre']:10.4f} {r['min_clearance']:10.4f} "
                     f"{r['min_distance_to_other_robots']:13.4f} {r['max_abs_w']:8.4f} "
                     f"{r['saturated_fraction']:9.4f}")
    lines.append(f"(late: t >= {numbers['late_from']:g} s; clearance: |s - o| - r_o - body radius)")
    lines.append(f"collisions: {numbers['collisions']}")
    off = numbers["field_off"]
    lines.append("field off: min |s - o| " + ", ".join(
        f"{n} {r['min_distance_to_obstacle_centre']:.4f}" for n, r in off["robots"].items())
        + "; collisions: " + ", ".join(f"{c['robot']} with {c['with']} at t = {c['t']:.2f} s"
                                       for c in off["collisions"]))
    lines.append(f"wrote {numbers['figure']}")
    return "\n".join(lines)


if __name__ == "__main__":
    _, numbers = main(*sys.argv[1:2])
    print(report(numbers))
