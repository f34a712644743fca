"""A person crosses a column of three robots: the CBF with and without its c_dot term.

The scenario is ``examples/person_crossing.toml``: three robots in a column drive
along +x at 0.5 m/s past a box, and a person (a moving obstacle of radius 0.3 m,
``center = ["2.1", "-6 + 0.9*t"]``) walks across their line at 0.9 m/s, reaching
it when the middle robot is there. The safety filter runs at 50 Hz with
alpha = 10/s; the wheels are limited to 2 m/s at the rim; body radius 0.2 m, so a
robot touches the person when their centres are closer than 0.5 m.

It is run twice (docs/departures.md §19):

- **with the term** (the library): the person's barrier is
  ``n . nu >= -alpha h + n . c_dot``: the robot gets out of the way;
- **without it**: the same barriers at c(t) but with c_dot taken as 0, the row
  of a still obstacle re-placed at each sample. This is a construction for the
  comparison only (it replaces ``BarrierGeometry.at`` for the duration of the
  run), never a user option: the person walks into the middle robot.

The figure shows the paths near the crossing, the person's path and where it is
at a few times, and each run's closest approach to the person. The numbers
printed are the closest approach of each robot to the person and to the box, the
collisions and the samples where the wheel scaling broke a barrier row
(``barrier_violations``).

Run: python examples/person_crossing.py [OUT_DIR]   (default: writes docs/person_crossing.png)
"""

import contextlib
import os
import pathlib
import sys
import warnings

from _common import out_path

import matplotlib.pyplot as plt
import numpy as np

import formation.engines.barriers as engine_barriers
from formation.engines import build_system
from formation.metrics import obstacle_paths, run_metrics
from formation.simulate import simulate
from graphs.scenario import load_scenario

HERE = pathlib.Path(__file__).resolve().parent
SCENARIO = HERE / "person_crossing.toml"
FIGURE = "person_crossing.png"
PERSON = 1  # the moving obstacle's index
#: Where the person is drawn (s).
MARKS = (4.0, 5.5, 6.5, 7.5, 9.0)


@contextlib.contextmanager
def without_cdot_term():
    """For the comparison only: the barriers at c(t) with c_dot taken as 0."""
    orig = engine_barriers.BarrierGeometry.at

    def at(self, obstacles):
        geo = orig(self, obstacles)
        if geo is not self:
            geo.velocities = np.zeros_like(geo.velocities)
        return geo

    engine_barriers.BarrierGeometry.at = at
    try:
        yield
    finally:
        engine_barriers.BarrierGeometry.at = orig


def run(t_final=None, term=True):
    """One run: ``(result, scenario, metrics)``."""
    sc = load_scenario(SCENARIO)
    if t_final is not None:
        sc = sc.with_simulation(t_final=float(t_final))
    with contextlib.ExitStack() as stack:
        if not term:
            stack.enter_context(without_cdot_term())
        with warnings.catch_warnings():  # the violations are printed below, from the metrics
            warnings.simplefilter("ignore")
            res = simulate(build_system("fused", scenario=sc), raise_on_fault=False)
    return res, sc, run_metrics(res, sc)


def numbers(m):
    rob = m["robots"]
    return {
        "min_distance_to_person": {n: r["min_clearance_to_obstacles"][PERSON]
                                   ["min_distance_to_center"] for n, r in rob.items()},
        "min_distance_to_box": {n: r["min_clearance_to_obstacles"][0]["min_distance_to_center"]
                                for n, r in rob.items()},
        "collisions": m["collisions"],
        "barrier_violations": {n: r.get("barrier_violations", 0) for n, r in rob.items()},
    }


def _panel(ax, res, sc, num, title):
    t = res.t
    o_box, o_p = sc.obstacles[0], sc.obstacles[PERSON]
    ax.add_patch(plt.Circle(o_box.center, o_box.inner_radius, color="0.55", alpha=0.7, lw=0))
    cx, cy = obstacle_paths(sc, t)
    ax.plot(cx[PERSON], cy[PERSON], ":", color="tab:purple", lw=1)
    for tm in MARKS:
        k = int(np.argmin(np.abs(t - tm)))
        ax.add_patch(plt.Circle((cx[PERSON][k], cy[PERSON][k]), o_p.inner_radius,
                                color="tab:purple", alpha=0.25, lw=0))
        ax.annotate(f"{tm:g} s", (cx[PERSON][k] + 0.35, cy[PERSON][k]), fontsize=7,
                    color="tab:purple")
        for r in sc.robots:
            ax.plot(res.signal(f"{r.name}_x")[k], res.signal(f"{r.name}_y")[k], ".", color="0.3",
                    ms=3)
    for r in sc.robots:
        ax.plot(res.signal(f"{r.name}_x"), res.signal(f"{r.name}_y"), lw=1.3, label=r.name)
    for c in num["collisions"]:
        k = int(np.argmin(np.abs(t - c["t"])))
        ax.plot(res.signal(f"{c['robot']}_x")[k], res.signal(f"{c['robot']}_y")[k], "x",
                color="red", ms=12, mew=2.5, zorder=5)
    d = num["min_distance_to_person"]
    who = min(d, key=d.get)
    ax.text(0.02, 0.02, f"closest to the person: {who}, {d[who]:.3f} m (contact < 0.5 m)\n"
            f"collisions: {len(num['collisions'])}", transform=ax.transAxes, fontsize=8,
            bbox=dict(boxstyle="round", fc="white", ec="0.7"))
    ax.set_title(title, fontsize=10)
    ax.set_xlim(-1.0, 7.5)
    ax.set_ylim(-3.5, 3.0)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.legend(loc="upper left", fontsize=7)


def main(out_dir=None, t_final=None):
    """Run with and without the c_dot term; write the figure; return (result, numbers)."""
    runs = {"with": run(t_final, True), "without": run(t_final, False)}
    nums = {k: numbers(v[2]) for k, v in runs.items()}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), sharey=True)
    _panel(axes[0], *runs["with"][:2], nums["with"],
           r"CBF with the $\dot c$ term: $n\cdot\nu \geq -\alpha h + n\cdot\dot c$")
    _panel(axes[1], *runs["without"][:2], nums["without"],
           r"without it ($\dot c$ taken as 0; comparison only)")
    axes[0].set_ylabel("y (m)")
    fig.suptitle("A person (purple, 0.9 m/s) crosses a column of three robots (50 Hz, "
                 r"$\alpha$ = 10/s, wheels $\leq$ 2 m/s)", fontsize=10)
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    nums["figure"] = str(path)
    return runs["with"][0], nums


def report(nums):
    lines = []
    for k in ("with", "without"):
        n = nums[k]
        lines.append(f"{k} the c_dot term:")
        for r, d in n["min_distance_to_person"].items():
            lines.append(f"  {r}: closest to the person {d:.4f} m, to the box "
                         f"{n['min_distance_to_box'][r]:.4f} m, barrier rows broken at "
                         f"{n['barrier_violations'][r]} samples")
        lines.append(f"  collisions: {n['collisions'] or 'none'}")
    lines.append(f"wrote {nums['figure']}")
    return "\n".join(lines)


if __name__ == "__main__":
    _, nums = main(sys.argv[1] if len(sys.argv) > 1 else None)
    print(report(nums))
