"""One scenario three ways: our sampled simulation, ir-sim driven by our controller, ir-sim's rvo.

The scenario (default ``examples/swap_places.toml``: five robots exchange
places across a pentagon at 50 Hz under the CBF) is run

- ``exact``: this library's sampled loop, the robots moved along the exact
  arcs of the held wheel speeds (the built-in plant,
  :class:`formation.plant.ExactPlant`);
- ``irsim``: the same controller (``SampledFormation.controller_step``)
  driving ir-sim's ``diff`` robots, which ir-sim moves by Euler steps
  (the ir-sim plant, :class:`formation.irsim.IrsimPlant`);
- ``rvo``: no formation controller at all: ir-sim's own ``rvo`` behaviour
  drives each robot straight to its final slot s_r(t_final) - q_i within its
  wheel limit (:func:`formation.irsim.run_rvo`), what an ir-sim user would
  otherwise do.

The figure overlays the paths (left: the whole run; right: the first seconds,
the exchange); the table printed has, per run, the formation error (the largest over the
robots of |s_i - s_r + q_i|, at t_final and RMS over the run), the closest
approach of two robot centres, the collisions of formation.metrics, the
collision episodes ir-sim flagged itself, and the wall time.

Needs the ``[irsim]`` extra (``pip install 'formation-tf[irsim]'``).

Run: python examples/irsim_side_by_side.py [SCENARIO.toml [OUT_DIR]] [--avoidance field]
     (default: examples/swap_places.toml, writes docs/irsim_side_by_side.png)
"""

import itertools
import math
import os
import pathlib
import sys

from _common import out_path

import matplotlib.pyplot as plt
import numpy as np

from formation import irsim
from formation.engines import build_system
from formation.metrics import collisions, formation_errors
from formation.plant import ExactPlant
from graphs.scenario import SafetySpec, load_scenario

HERE = pathlib.Path(__file__).resolve().parent
SCENARIO = HERE / "swap_places.toml"
FIGURE = "irsim_side_by_side.png"
#: The right panel shows the paths up to this time (the exchange).
SHOW_UNTIL = 5.0
STYLES = {"exact": dict(ls="-", lw=1.6), "irsim": dict(ls="--", lw=1.2),
          "rvo": dict(ls=":", lw=1.6)}
LABELS = {"exact": "ours, exact arcs", "irsim": "ir-sim, our controller",
          "rvo": "ir-sim, its rvo to the final slot"}


def run_three(sc):
    """``{"exact": result, "irsim": result, "rvo": RvoRun}`` of a sampled scenario: the
    same sampled loop on two plants (formation.plant), and ir-sim's own rvo."""
    runs = {name: plant.simulate(build_system("fused", None, sc))
            for name, plant in (("exact", ExactPlant()), ("irsim", irsim.IrsimPlant()))}
    runs["rvo"] = irsim.run_rvo(sc)
    return runs


def min_pair_distance(run, sc):
    """The closest approach of two robot centres over the run (m)."""
    pos = {r.name: (run.signal(f"{r.name}_x"), run.signal(f"{r.name}_y")) for r in sc.robots}
    return min((float(np.hypot(pos[a][0] - pos[b][0], pos[a][1] - pos[b][1]).min())
                for a, b in itertools.combinations(pos, 2)), default=math.inf)


def irsim_onsets(name, run, sc):
    """ir-sim's own collision episodes, or None for the run ir-sim took no part in."""
    if name == "exact":
        return None
    flags = (run.extra["plant_metrics"]["irsim_collisions"] if name == "irsim"
             else run.irsim_collisions)
    return irsim.collision_onsets(flags, sc, sc.control.period)


def table(runs, sc):
    """One row per run: the numbers the example prints (and its test checks)."""
    rows = {}
    for name, run in runs.items():
        err = formation_errors(run.response, sc)
        rows[name] = {
            "final_error": max(float(e[-1]) for e in err.values()),
            "rms_error": max(float(np.sqrt(np.mean(e ** 2))) for e in err.values()),
            "min_pair_distance": min_pair_distance(run, sc),
            "collisions": collisions(run.response, sc),
            "irsim_collisions": irsim_onsets(name, run, sc),
            "wall_seconds": float(run.wall_seconds),
        }
    exact, on_irsim = runs["exact"], runs["irsim"]
    rows["irsim"]["max_distance_to_exact"] = max(
        float(np.hypot(on_irsim.signal(f"{r.name}_x") - exact.signal(f"{r.name}_x"),
                       on_irsim.signal(f"{r.name}_y") - exact.signal(f"{r.name}_y")).max())
        for r in sc.robots)
    return rows


def report(rows, sc):
    contact = " ".join(f"{r.body_radius:g}" for r in sc.robots[:1])
    lines = [f"{sc.source}: {len(sc.robots)} robots at {sc.control.rate:g} Hz, "
             f"t_final {sc.simulation.t_final:g} s, body radius {contact} m",
             "| run | formation error: final, RMS (m) | min distance between robots (m) | "
             "collisions (our metrics) | collisions seen by ir-sim | wall time (s) |",
             "|---|---|---|---|---|---|"]
    for name, r in rows.items():
        seen = "n/a" if r["irsim_collisions"] is None else str(len(r["irsim_collisions"]))
        lines.append(f"| {LABELS[name]} | {r['final_error']:.3f}, {r['rms_error']:.3f} | "
                     f"{r['min_pair_distance']:.3f} | "
                     f"{len(r['collisions'])} | {seen} | {r['wall_seconds']:.2f} |")
    lines.append(f"ir-sim under our controller stays within {rows['irsim']['max_distance_to_exact']:.3f} m "
                 "of the exact-arc run")
    return "\n".join(lines)


def figure(runs, sc, path):
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.8), gridspec_kw={"width_ratios": [1.1, 1]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, until in zip(axes, (math.inf, SHOW_UNTIL)):
        for o in sc.obstacles:
            ax.add_patch(plt.Circle(o.center, o.inner_radius, color="0.55", alpha=0.7, lw=0))
        for name, run in runs.items():
            show = run.t <= until
            for k, r in enumerate(sc.robots):
                x, y = run.signal(f"{r.name}_x")[show], run.signal(f"{r.name}_y")[show]
                ax.plot(x, y, color=colors[k % len(colors)], **STYLES[name],
                        label=LABELS[name] if k == 0 else None)
                if name == "exact":
                    ax.plot(x[0], y[0], "o", color=colors[k % len(colors)], ms=4)
        srx, sry = runs["exact"].signal("ref_sr_x"), runs["exact"].signal("ref_sr_y")
        show = runs["exact"].t <= until
        ax.plot(srx[show], sry[show], color="k", lw=0.6, alpha=0.6, label="reference $s_r$")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
    show = runs["exact"].t <= SHOW_UNTIL  # the exchange: frame our paths, rvo leaves the frame
    xs = np.concatenate([runs[k].signal(f"{r.name}_x")[show] for k in ("exact",) for r in sc.robots])
    ys = np.concatenate([runs[k].signal(f"{r.name}_y")[show] for k in ("exact",) for r in sc.robots])
    axes[1].set_xlim(xs.min() - 1.0, xs.max() + 1.0)
    axes[1].set_ylim(ys.min() - 1.0, ys.max() + 1.0)
    axes[0].set_ylabel("y (m)")
    axes[0].set_title(f"the whole run (t <= {sc.simulation.t_final:g} s)", fontsize=10)
    axes[1].set_title(f"the exchange (t <= {SHOW_UNTIL:g} s)", fontsize=10)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{sc.extra.get('title', sc.source)}; avoidance = {sc.safety.avoidance!r}: "
                 "three ways (one colour per robot)", fontsize=10)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(out_dir=None, t_final=None, scenario=None, avoidance=None):
    """Run the three; write the figure; return ``(irsim result, rows)``.

    ``out_dir`` None writes ``docs/irsim_side_by_side.png``; ``scenario`` a
    TOML path with ``[control] rate`` (default ``examples/swap_places.toml``);
    ``avoidance`` replaces its ``[safety] avoidance`` (``"field"``: the
    robots of the exchange collide).
    """
    sc = load_scenario(scenario or SCENARIO)
    if avoidance is not None:
        sc = sc.replace(safety=SafetySpec(avoidance, alpha=sc.safety.alpha,
                                          sensing_range=sc.safety.sensing_range),
                        source=f"{sc.source} [{avoidance}]")
    if t_final is not None:
        sc = sc.with_simulation(t_final=float(t_final))
    runs = run_three(sc)
    rows = table(runs, sc)
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    figure(runs, sc, path)
    rows["figure"] = str(path)
    rows["scenario"] = sc
    return runs["irsim"], rows


if __name__ == "__main__":
    args = sys.argv[1:]
    avoid = None
    if "--avoidance" in args:
        k = args.index("--avoidance")
        avoid = args[k + 1]
        del args[k:k + 2]
    res, rows = main(*(args[1:2] or [None]), scenario=(args[0:1] or [None])[0], avoidance=avoid)
    sc = rows.pop("scenario")
    fig = rows.pop("figure")
    print(report(rows, sc))
    print(f"wrote {fig}")
