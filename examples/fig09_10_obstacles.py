"""Figures 9 and 10: the paper's Section 4 with two obstacles.

The paper gives no obstacle data; the default scenario puts two (docs/departures.md
§10) on the robots' paths: centres (18, 6.2) and (37, -2.4), r_o = 0.5,
R_o = 2, strength 1. Each obstacle acts through (7)-(8) on the transformed
point s_bar, and d/dt E enters the control law through (I - J_E)^{-1}.

    leader --> r1 --> r2

Run: python examples/fig09_10_obstacles.py [OUT_DIR]
"""

import sys

from _common import out_path

import matplotlib.pyplot as plt

from formation import simulate
from graphs import build_formation, default_scenario
from formation.metrics import run_metrics
from formation.plots import plot_errors, plot_trajectories


def main(out_dir="out/examples", t_final=None):
    scenario = default_scenario()
    sys_ = build_formation(None, scenario)
    res = simulate(sys_, t_final)
    ax = plot_trajectories(res.response, scenario, title="Figure 9: formation with obstacles")
    ax.figure.savefig(out_path(out_dir, "fig09.png"), dpi=110, bbox_inches="tight")
    axes = plot_errors(res.response, scenario, title="Figure 10: tracking errors (obstacles)")
    axes[0].figure.savefig(out_path(out_dir, "fig10.png"), dpi=110, bbox_inches="tight")
    plt.close("all")
    return res, run_metrics(res, scenario)


if __name__ == "__main__":
    res, m = main(*sys.argv[1:2])
    for name, r in m["robots"].items():
        clear = [round(c["min_distance_to_center"], 3) for c in r["min_clearance_to_obstacles"]]
        print(f"{name}: min distance to obstacle centres {clear}")
