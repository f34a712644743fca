"""``summary.md`` and the figures of a comparison, from its results table.

The table by scenario, n and controller: the success rate with its Wilson
interval (95 %), then the median and quartiles of each metric over the runs
that have it; ``success.png`` and ``makespan.png`` against n per controller;
``paths.png``, the paths of seed 0 side by side (each scenario at its largest n).
"""

import math
import os

import numpy as np

__all__ = ["wilson_interval", "summary_rows", "summary_markdown", "write_report", "Z95"]

#: The normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054
#: The metrics summarised by median [quartiles], with their column titles.
_MEDIANS = (("makespan", "makespan (s)"), ("path_length_ratio", "path length ratio"),
            ("min_separation", "min separation (m)"), ("ldj", "LDLJ"),
            ("wheel_effort", "mean abs(w) (rad/s)"),
            ("wheel_effort_last10", "mean abs(w), last 10 % (rad/s)"),
            ("compute_ms_per_step", "ms per step"))


def wilson_interval(k, m, z=Z95):
    """The Wilson score interval of k successes in m trials: ``(low, high)``.

    Examples
    --------
    >>> lo, hi = wilson_interval(0, 20)
    >>> lo, round(hi, 4)               # z^2 / (m + z^2)
    (0.0, 0.1611)
    >>> wilson_interval(3, 0)
    (nan, nan)
    """
    if m == 0:
        return math.nan, math.nan
    p = k / m
    z2 = z * z
    center = (p + z2 / (2 * m)) / (1 + z2 / m)
    half = z * math.sqrt(p * (1 - p) / m + z2 / (4 * m * m)) / (1 + z2 / m)
    return max(0.0, center - half), min(1.0, center + half)


def _quartiles(v):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return tuple(float(q) for q in np.percentile(v, [50, 25, 75]))


def summary_rows(table):
    """One dict per (scenario, n, controller), in the table's order."""
    out = []
    keys = list(dict.fromkeys(zip(table["scenario"], table["n"], table["controller"])))
    for sc, n, c in keys:
        g = table[(table["scenario"] == sc) & (table["n"] == n) & (table["controller"] == c)]
        m, k = len(g), int(g["success"].sum())
        row = {"scenario": sc, "n": int(n), "controller": c, "runs": m, "successes": k,
               "success_rate": k / m if m else math.nan, "wilson": wilson_interval(k, m),
               "collisions": int(g["collisions"].fillna(0).sum()),
               "runs_with_collisions": int((g["collisions"].fillna(0) > 0).sum()),
               "deadlocks": int(g["deadlocks"].fillna(0).sum()),
               "incomplete": int((~g["complete"]).sum()),
               "faults": {f: int(k) for f, k in g.loc[g["fault"] != "none", "fault"]
                          .value_counts(sort=False).items()},
               "fault_example": next((m for m in g.loc[g["fault"] != "none", "fault_message"]),
                                     "")}
        for col, _ in _MEDIANS:
            row[col] = _quartiles(g[col])
        out.append(row)
    return out


def _fmt(q, digits=3):
    if q is None:
        return "–"
    return f"{q[0]:.{digits}g} [{q[1]:.{digits}g}, {q[2]:.{digits}g}]"


def summary_markdown(table, suite, meta=None, command=None):
    """The text of ``summary.md``."""
    lines = [f"# {suite.title or os.path.basename(suite.source)}", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += [f"{len(table)} runs: {suite.seeds} seeds per scenario, n and controller; "
              f"t_final = {suite.t_final:g} s, {suite.control['rate']:g} Hz, rows every "
              f"{suite.output_step:g} s.", ""]
    for note in (meta or {}).get("reference", []):
        lines += [f"Reference: {note}.", ""]
    head = ["scenario", "n", "controller", "success [95 % Wilson]", "collisions (runs)",
            "deadlocks", "incomplete (why)"] + [t for _, t in _MEDIANS]
    lines += ["Medians [quartiles] over the runs that have the value.", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary_rows(table):
        lo, hi = r["wilson"]
        cells = [r["scenario"], str(r["n"]), r["controller"],
                 f"{r['successes']}/{r['runs']} [{lo:.2f}, {hi:.2f}]",
                 f"{r['collisions']} ({r['runs_with_collisions']})", str(r["deadlocks"]),
                 str(r["incomplete"]) + "".join(f", {f} {k}" for f, k in r["faults"].items())]
        cells += [_fmt(r[col]) for col, _ in _MEDIANS]
        lines.append("| " + " | ".join(cells) + " |")
    failed = [r for r in summary_rows(table) if r["faults"]]
    if failed:
        lines += ["", "Runs that did not run to the end (the fault of each row of "
                  "`results.csv`: `unsafe_start` the controller cannot start from these poses, "
                  "its own margins already violated; counted as no success, no metrics):", ""]
        for r in failed:
            kinds = ", ".join(f"{k} {f}" for f, k in r["faults"].items())
            lines.append(f"- {r['scenario']}, n = {r['n']}, {r['controller']}: {kinds} of "
                         f"{r['runs']} (e.g. {r['fault_example']})")
    lines += ["", "Figures: `success.png`, `makespan.png` (against n), `paths.png` (seed 0).",
              ""]
    return "\n".join(lines)


def _bars(y, lo, hi):
    """Error bars below and above y, never negative (an interval's end rounds past y)."""
    return [np.maximum(np.nan_to_num(y - lo), 0.0), np.maximum(np.nan_to_num(hi - y), 0.0)]


def _against_n(table, column, path, ylabel, rate=False):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(table["scenario"]))
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.4), squeeze=False)
    rows = summary_rows(table)
    for ax, sc in zip(axes[0], names):
        for c in dict.fromkeys(table["controller"]):
            rs = [r for r in rows if r["scenario"] == sc and r["controller"] == c]
            n = np.array([r["n"] for r in rs], dtype=float)
            if rate:
                y = np.array([r["success_rate"] for r in rs])
                lo = np.array([r["wilson"][0] for r in rs])
                hi = np.array([r["wilson"][1] for r in rs])
                ax.errorbar(n, y, yerr=_bars(y, lo, hi), marker="o", capsize=3, label=c)
            else:
                q = [r[column] for r in rs]
                y = np.array([np.nan if v is None else v[0] for v in q])
                lo = np.array([np.nan if v is None else v[1] for v in q])
                hi = np.array([np.nan if v is None else v[2] for v in q])
                ax.errorbar(n, y, yerr=_bars(y, lo, hi), marker="o", capsize=3, label=c)
        ax.set_title(sc, fontsize=10)
        ax.set_xlabel("n (robots)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _paths_figure(table, paths, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(table["scenario"]))
    ctl = list(dict.fromkeys(table["controller"]))
    fig, axes = plt.subplots(len(names), len(ctl), figsize=(3.4 * len(ctl), 3.4 * len(names)),
                             squeeze=False)
    for i, sc in enumerate(names):
        ns = [n for (s, n, _) in paths if s == sc]
        n = max(ns) if ns else None
        for j, c in enumerate(ctl):
            ax = axes[i, j]
            p = paths.get((sc, n, c))
            ax.set_title(f"{sc}, n = {n}: {c}", fontsize=8)
            ax.set_aspect("equal")
            if p is None:
                ax.text(0.5, 0.5, "no run", ha="center", transform=ax.transAxes)
                continue
            X, Y = np.array(p["x"]), np.array(p["y"])
            for k in range(X.shape[0]):
                line, = ax.plot(X[k], Y[k], lw=0.8)
                ax.add_patch(plt.Circle((X[k, -1], Y[k, -1]), max(p["rho"][k], 0.02),
                                        color=line.get_color(), alpha=0.5))
                ax.plot(X[k, 0], Y[k, 0], ".", color=line.get_color(), ms=3)
            for w in p["walls"]:
                w = np.array(w)
                ax.plot(w[:, 0], w[:, 1], "k-", lw=2)
            for cx, cy, r in p["obstacles"]:
                ax.add_patch(plt.Circle((cx, cy), r, color="0.6"))
            ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out, table, suite, paths, meta=None, command=None):
    """Write ``summary.md``, ``success.png``, ``makespan.png`` and ``paths.png`` into ``out``."""
    command = command or (meta or {}).get("command")
    with open(os.path.join(out, "summary.md"), "w", encoding="utf-8") as fh:
        fh.write(summary_markdown(table, suite, meta, command))
    if len(table):
        _against_n(table, "success", os.path.join(out, "success.png"), "success rate", rate=True)
        _against_n(table, "makespan", os.path.join(out, "makespan.png"), "makespan (s)")
        _paths_figure(table, paths, os.path.join(out, "paths.png"))
