"""Figures 7 and 8: the paper's Section 4 without obstacles.

States   : per robot x, y, theta (robot), zeta (transformer); robot r2 also
           a_hat_x, a_hat_y, d_hat_x, d_hat_y (it does not hear the leader).
Inputs   : none (the reference generator drives the loop).
Outputs  : paths (Figure 7) and the formation errors s_i - s_r + q_i (Figure 8).
Params   : docs/departures.md §9 (k1 = k2 = 2, omega1 = 0.1, omega2 = 1, gamma = 4, ...).

    leader --> r1 --> r2        (edge u -> v: v receives u's data)

Run: python examples/fig07_08_no_obstacles.py [OUT_DIR]
"""

import sys

from _common import out_path

import matplotlib.pyplot as plt

from formation import simulate
from graphs import build_formation, default_scenario
from formation.metrics import formation_errors
from formation.plots import plot_errors, plot_trajectories


def main(out_dir="out/examples", t_final=None):
    scenario = default_scenario().without_obstacles()
    sys_ = build_formation(None, scenario)
    res = simulate(sys_, t_final)
    ax = plot_trajectories(res.response, scenario, title="Figure 7: formation without obstacles")
    ax.figure.savefig(out_path(out_dir, "fig07.png"), dpi=110, bbox_inches="tight")
    axes = plot_errors(res.response, scenario, title="Figure 8: tracking errors (no obstacles)")
    axes[0].figure.savefig(out_path(out_dir, "fig08.png"), dpi=110, bbox_inches="tight")
    plt.close("all")
    errs = formation_errors(res.response, scenario)
    return res, errs


if __name__ == "__main__":
    res, errs = main(*sys.argv[1:2])
    for name, e in errs.items():
        print(f"{name}: final |s - s_r + q| = {e[-1]:.4f}")
