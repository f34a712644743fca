"""A triangle becomes a column to pass a 1.2 m gap, and a triangle again (docs/departures.md §21).

Two runs of the same three robots, the same reference (along +x at 0.5 m/s), the
same two blocks with a 1.2 m gap between them (``[[walls]]``) and the same safety
filter (``avoidance = "cbf"``, alpha = 10/s, 50 Hz, wheels <= 30 rad/s):

- ``examples/walls_gap.toml``: the triangle is never reshaped. The tip passes;
  the side robots, 1 m off the centre line, are held at the blocks' faces for the
  rest of the run (no collision, a deadlock, docs/departures.md §20);
- ``examples/doorway.toml``: the same file with two ``[[reshape]]`` tables. From
  t = 8 s over 4 s the side robots' offsets move along the quintic
  sigma(s) = 10 s^3 - 15 s^4 + 6 s^5 to a column behind the tip (1 m apart); from
  t = 30 s, when the last robot has left the blocks, back to the triangle. The
  law carries the offsets' rate, nu = (I - J_E)^-1 (Omega0 - q_dot).

::

    t = 0-8 s          8-12 s            12-30 s                30-34 s         34-40 s
      r2                 r2                                         r2              r2
    r1   --->     r1  ->   r3   --->   r3 r2 r1  |gap|  --->    r1    r3     r1
      r3                                                                      r3

The formation error of each robot is |s_i - s_r + q_i(t)|, with the offset of that
time (:func:`formation.metrics.formation_errors`). The figure shows the doorway
run's paths, the robots and their slots s_r - q_i(t) at a few times, and both runs'
errors over time. The numbers printed are each robot's largest error over the whole
run, its closest approach to a wall and to another robot, the collisions and the
deadlocks of both runs.

Run: python examples/doorway.py [OUT_DIR]   (default: writes docs/doorway.png)
"""

import os
import pathlib
import sys
import warnings

from _common import out_path

import matplotlib.pyplot as plt
import numpy as np

from formation.engines import build_system
from formation.metrics import formation_errors, offset_paths, run_metrics
from formation.plots import draw_walls
from formation.simulate import simulate
from graphs.scenario import load_scenario

HERE = pathlib.Path(__file__).resolve().parent
RUNS = {"doorway": HERE / "doorway.toml", "walls_gap": HERE / "walls_gap.toml"}
FIGURE = "doorway.png"
#: Where the robots and their slots are drawn (s).
MARKS = (4.0, 11.0, 20.0, 33.0, 40.0)


def run(path, t_final=None):
    """One run: ``(result, scenario, metrics, errors)`` (errors: {robot: (T,)})."""
    sc = load_scenario(path)
    if t_final is not None:
        sc = sc.with_simulation(t_final=float(t_final))
    with warnings.catch_warnings():  # the deadlocks are printed below, from the metrics
        warnings.simplefilter("ignore")
        res = simulate(build_system("fused", scenario=sc), raise_on_fault=False)
    return res, sc, run_metrics(res, sc), formation_errors(res.response, sc)


def numbers(res, m, err):
    rob = m["robots"]
    return {
        "complete": bool(res.complete),
        "max_error": {n: float(e.max()) for n, e in err.items()},
        "final_error": {n: r["final_error"] for n, r in rob.items()},
        "min_gap_to_walls": {n: r["min_gap_to_walls"] for n, r in rob.items()},
        "min_gap_to_other_robots": {n: r["min_gap_to_other_robots"] for n, r in rob.items()},
        "offset_bound": {n: r["offset_bound"] for n, r in rob.items()},
        "collisions": m["collisions"],
        "deadlocks": m["deadlocks"],
    }


def _paths(ax, res, sc):
    t = res.t
    draw_walls(ax, sc)
    srx, sry = res.signal("ref_sr_x"), res.signal("ref_sr_y")
    qx, qy = offset_paths(sc, t)
    ax.plot(srx, sry, "k--", lw=0.8, label="reference $s_r$")
    for i, r in enumerate(sc.robots):
        x, y = res.signal(f"{r.name}_x"), res.signal(f"{r.name}_y")
        (line,) = ax.plot(x, y, lw=1.3, label=r.name)
        c = line.get_color()
        for tm in MARKS:
            k = int(np.argmin(np.abs(t - tm)))
            ax.add_patch(plt.Circle((x[k], y[k]), r.body_radius, color=c, alpha=0.35, lw=0))
            ax.plot(srx[k] - np.broadcast_to(qx[i], t.shape)[k],
                    sry[k] - np.broadcast_to(qy[i], t.shape)[k], "x", color=c, ms=5, mew=1.2)
    for tm in MARKS:
        k = int(np.argmin(np.abs(t - tm)))
        ax.annotate(f"{tm:g} s", (srx[k], sry[k] - 1.9), fontsize=7, ha="center")
    ax.plot([], [], "x", color="0.3", label="slots $s_r - q_i(t)$")
    ax.set_xlim(-2.5, 21.0)
    ax.set_ylim(-2.2, 2.2)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)


def _errors(ax, runs):
    for key, ls in (("doorway", "-"), ("walls_gap", ":")):
        res, sc, _, err = runs[key]
        for k, r in enumerate(sc.robots):
            ax.semilogy(res.t, err[r.name], ls, color=f"C{k}", lw=1.2,
                        label=f"{r.name}, {'reshaped' if key == 'doorway' else 'never reshaped'}")
    for rs in runs["doorway"][1].reshapes:
        ax.axvspan(rs.t, rs.end, color="0.85", lw=0)
    bound = max(runs["doorway"][2]["robots"][r.name]["offset_bound"] for r in sc.robots)
    ax.axhline(bound, color="grey", ls="--", lw=0.8)
    ax.annotate(r"$\sqrt{2}\,\omega_1$ of (21)", (res.t[-1], bound), fontsize=7, ha="right",
                va="bottom", color="grey")
    ax.set_ylim(0.01, 30.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$|s_i - s_r + q_i(t)|$ (m)")
    ax.legend(loc="upper left", fontsize=7, ncol=2)


def main(out_dir=None, t_final=None):
    """Both runs; write the figure; return (the doorway run's result, numbers)."""
    runs = {k: run(p, t_final) for k, p in RUNS.items()}
    nums = {k: numbers(v[0], v[2], v[3]) for k, v in runs.items()}
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.4), gridspec_kw={"height_ratios": [1.25, 1]})
    _paths(axes[0], *runs["doorway"][:2])
    d = nums["doorway"]
    axes[0].set_title("A triangle becomes a column to pass a 1.2 m gap, and a triangle again "
                      f"(50 Hz, CBF): every error <= {max(d['max_error'].values()):.3f} m, "
                      f"{len(d['collisions'])} collisions", fontsize=10)
    _errors(axes[1], runs)
    axes[1].set_title("Formation errors; grey: the reshapes. Never reshaped "
                      "(examples/walls_gap.toml), the side robots are held at the blocks",
                      fontsize=9)
    fig.tight_layout()
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    nums["figure"] = str(path)
    return runs["doorway"][0], nums


def report(nums):
    lines = []
    for k, what in (("doorway", "reshaped (doorway.toml)"),
                    ("walls_gap", "never reshaped (walls_gap.toml)")):
        n = nums[k]
        lines.append(f"{what}:")
        for r, e in n["max_error"].items():
            lines.append(f"  {r}: largest error {e:.4f} m (final {n['final_error'][r]:.4f} m), "
                         f"closest to a wall {n['min_gap_to_walls'][r]:.4f} m, to another robot "
                         f"{n['min_gap_to_other_robots'][r]:.4f} m")
        lines.append(f"  collisions: {n['collisions'] or 'none'}; deadlocks: "
                     f"{[d['robot'] for d in n['deadlocks']] or 'none'}")
    lines.append(f"wrote {nums['figure']}")
    return "\n".join(lines)


if __name__ == "__main__":
    _, nums = main(sys.argv[1] if len(sys.argv) > 1 else None)
    print(report(nums))
