"""Figure 11: the same controller with the potential field switched off.

The paper compares with an unspecified method [24] that "cannot avoid the
obstacles". The honest reproduction (docs/departures.md §12) is this library's own
controller with E = 0: it keeps the formation and drives straight through
the obstacles drawn at their places.

Run: python examples/fig11_field_off.py [OUT_DIR]
"""

import sys

from _common import out_path

import matplotlib.pyplot as plt

from formation import simulate
from graphs import build_formation, default_scenario
from formation.metrics import run_metrics
from formation.plots import plot_trajectories


def main(out_dir="out/examples", t_final=None):
    with_obstacles = default_scenario()
    res = simulate(build_formation(None, with_obstacles, obstacles=False), t_final)
    ax = plot_trajectories(res.response, with_obstacles,
                           title="Figure 11: field switched off (drives through the obstacles)")
    ax.figure.savefig(out_path(out_dir, "fig11.png"), dpi=110, bbox_inches="tight")
    plt.close("all")
    # clearances measured against the obstacles that were ignored
    return res, run_metrics(res, with_obstacles)


if __name__ == "__main__":
    res, m = main(*sys.argv[1:2])
    for name, r in m["robots"].items():
        clear = [round(c["min_distance_to_center"], 3) for c in r["min_clearance_to_obstacles"]]
        print(f"{name}: min distance to (ignored) obstacle centres {clear}")
