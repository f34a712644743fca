"""A waypoint leader, and what the others estimate: the paper's (15) against estimating d only.

The scenario is ``examples/waypoint_loop.toml`` (docs/departures.md §22): the leader
goes round a closed loop of five waypoints at 0.8 m/s (the periodic cubic spline
through them, period 56.695 s); three robots on a tree, r1 hears the leader, r2
and r3 hear r1 only, so they estimate the reference ``rho ⊙ a + d`` with
``rho`` = the spline, a = (1, 1), d = (0, 0). It runs five times, continuous time,
two laps:

- ``"d"``: a known, d estimated (``reference.estimate = "d"``, the default for
  waypoints): ``a_hat`` stays a, ``d_hat_dot = -gamma z``;
- ``"a+d"``: the paper's (15), a and d estimated, from the file's default
  ``a_hat(0) = (0, 0)``;
- ``"a+d from a"``: the same, started at the truth, ``a_hat(0) = a = (1, 1)``;
- ``"d normalized"`` and ``"a+d normalized"``: the same with the normalized law of
  §15 (``control.adaptation = "normalized"``).

States: each robot's pose and zeta, r2's and r3's a_hat and d_hat. Inputs: none
(the reference is a function of t). Outputs: the formation errors
|s_i - s_r + q_i|, printed at the end and as their largest value over the
second lap.

::

    leader (spline) --> r1 --> r2
                          \\--> r3

Run: python examples/waypoint_loop.py [OUT_DIR]    (default: writes docs/waypoint_loop.png)
"""

import os
import pathlib
import sys

from _common import out_path

import matplotlib.pyplot as plt
import numpy as np

from formation.engines import build_system
from formation.metrics import formation_errors
from formation.simulate import simulate
from graphs.scenario import load_scenario, parse_scenario

HERE = pathlib.Path(__file__).resolve().parent
SCENARIO = HERE / "waypoint_loop.toml"
FIGURE = "waypoint_loop.png"
#: The runs: (reference.estimate, a_hat(0) of the robots that estimate, or None for the
#: file's default, control.adaptation).
RUNS = {
    "d": ("d", None, "paper"),
    "a+d": ("a+d", None, "paper"),
    "a+d from a": ("a+d", (1.0, 1.0), "paper"),
    "d normalized": ("d", None, "normalized"),
    "a+d normalized": ("a+d", None, "normalized"),
}


def scenario(estimate="d", a_hat=None, adaptation="paper", t_final=None):
    """The loop with ``reference.estimate``, the initial ``a_hat`` and the adaptation set."""
    base = load_scenario(SCENARIO)
    doc = base.to_document()
    doc["reference"]["estimate"] = estimate
    for r in doc["robots"]:
        r.pop("a_hat", None)
        if a_hat is not None and r["name"] != "r1":
            r["a_hat"] = list(a_hat)
    if adaptation != "paper":
        doc["control"] = {"adaptation": adaptation}
    if t_final is not None:
        doc["simulation"]["t_final"] = float(t_final)
    return parse_scenario(doc, source=f"{base.source} [{estimate}, {adaptation}]")


def summarize(res, sc):
    """Final and second-lap errors of each robot; the estimates at the end."""
    err = formation_errors(res.response, sc)
    t = res.t
    period = sc.reference.path.duration
    late = t >= (period if t[-1] > period else t[-1] / 2.0)  # the second lap
    est = {}
    for r in sc.robots:
        if r.name != "r1":
            est[r.name] = {s: float(res.signal(f"{r.name}_{s}")[-1])
                           for s in ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")}
    return {
        "estimate": sc.reference.estimates, "adaptation": sc.control.adaptation,
        "complete": res.complete, "t_final": float(t[-1]), "late_from": float(t[late][0]),
        "final_error": {k: float(v[-1]) for k, v in err.items()},
        "late_max_error": {k: float(v[late].max()) for k, v in err.items()},
        "estimates": est, "errors": err, "wall_seconds": res.wall_seconds,
    }


def figure(runs, path):
    fig, (ax, axe) = plt.subplots(1, 2, figsize=(11.5, 5.0), gridspec_kw={"width_ratios": [1, 1.25]})
    res_d, sc, _ = runs["d"]
    ref = sc.reference
    tt = np.linspace(0.0, ref.path.duration, 600)
    px, py = ref.path(tt)
    ax.plot(px, py, "-", color="0.6", lw=1.0, label="the spline $s_r(t)$")
    w = np.array(ref.waypoints)
    ax.plot(w[:, 0], w[:, 1], "s", color="black", ms=5, label="waypoints")
    colors = {"r1": "#1f77b4", "r2": "#ff7f0e", "r3": "#2ca02c"}
    for name, ls in (("d", "-"), ("a+d", ":")):
        res = runs[name][0]
        late = res.t >= runs[name][2]["late_from"]
        for r in sc.robots:
            if name == "a+d" and r.name == "r1":
                continue  # r1 is pinned: the same in both runs
            ax.plot(res.signal(f"{r.name}_x")[late], res.signal(f"{r.name}_y")[late], ls,
                    color=colors[r.name], lw=1.3,
                    label=f"{r.name}, estimate = \"{name}\"" if r.name != "r1" else "r1 (pinned)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("the second lap", fontsize=10)
    ax.legend(fontsize=7, loc="center")  # the middle of the loop is empty

    styles = {"d": "-", "a+d": ":", "a+d normalized": "--"}
    for name, ls in styles.items():
        res, _, numbers = runs[name]
        for r in ("r2", "r3"):
            axe.semilogy(res.t, np.maximum(numbers["errors"][r], 1e-3), ls, color=colors[r],
                         lw=1.1, label=f"{r}, \"{name}\"")
    om = sc.robots[0].omega1
    axe.axhline(om, color="0.3", lw=0.8, ls="-.", label=r"$\omega_1$ = %g m" % om)
    axe.axvline(ref.path.duration, color="0.7", lw=0.8)
    axe.set_xlabel("t (s)")
    axe.set_ylabel(r"$|s_i - s_r + q_i|$ (m)")
    axe.set_title("unpinned robots' errors (grey: the end of the first lap)", fontsize=10)
    axe.legend(fontsize=7, ncol=3, loc="lower center")
    axe.set_ylim(3e-3, 30.0)
    fig.suptitle("A waypoint leader: the paper's estimator of a and d against estimating d only "
                 "(continuous time)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(out_dir=None, t_final=None):
    """Run the five variants; write the figure; return (the "d" result, numbers).

    ``out_dir`` None writes ``docs/waypoint_loop.png`` (the committed figure).
    ``numbers[run]`` holds each run's summary (:func:`summarize`, without the
    error arrays).
    """
    runs = {}
    for name, (estimate, a_hat, adaptation) in RUNS.items():
        sc = scenario(estimate, a_hat, adaptation, t_final)
        res = simulate(build_system("fused", scenario=sc), raise_on_fault=False)
        runs[name] = (res, sc, summarize(res, sc))
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    figure(runs, path)
    numbers = {k: {kk: vv for kk, vv in v[2].items() if kk != "errors"} for k, v in runs.items()}
    numbers["figure"] = str(path)
    return runs["d"][0], numbers


def report(numbers):
    lines = []
    for name in RUNS:
        n = numbers[name]
        lines.append(f"[{name}] complete: {n['complete']}; {n['wall_seconds']:.2f} s")
        lines.append(f"  final error at t = {n['t_final']:g} s: " + ", ".join(
            f"{k} {v:.4f}" for k, v in n["final_error"].items()))
        lines.append(f"  largest error for t >= {n['late_from']:.2f} s: " + ", ".join(
            f"{k} {v:.4f}" for k, v in n["late_max_error"].items()))
        lines.append("  estimates at the end: " + "; ".join(
            f"{k} a_hat ({e['a_hat_x']:.3f}, {e['a_hat_y']:.3f}) d_hat ({e['d_hat_x']:.3f}, "
            f"{e['d_hat_y']:.3f})" for k, e in n["estimates"].items()))
    lines.append(f"wrote {numbers['figure']}")
    return "\n".join(lines)


if __name__ == "__main__":
    _, numbers = main(*sys.argv[1:2])
    print(report(numbers))
