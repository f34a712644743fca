"""Figures in the style of the paper's Figures 7-11 (paths) and 8/10 (errors)."""

import math

import numpy as np

__all__ = ["plot_trajectories", "plot_errors", "plot_estimates"]


def _plt():
    import matplotlib.pyplot as plt  # imported lazily: the CLI's --help stays fast

    return plt


def _sig(resp, label):
    return np.asarray(resp.outputs)[resp.output_labels.index(label)]


def plot_trajectories(response, scenario, ax=None, title=None, markers=4, show_field=True,
                      xlim=None, ylim=None):
    """Robot paths, the reference, the targets' offsets and the obstacles.

    Obstacles are drawn as a black cross with their r_o (solid) and R_o
    (dotted) circles; robot markers show the heading at a few times.
    ``xlim``/``ylim`` zoom (for example onto one obstacle). Returns the Axes.
    """
    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 5))
    t = np.asarray(response.time)
    ax.plot(_sig(response, "ref_sr_x"), _sig(response, "ref_sr_y"), "k--", lw=1, label="reference $s_r$")
    idx = np.linspace(0, t.size - 1, markers + 1).astype(int) if t.size > 1 else [0]
    for k, r in enumerate(scenario.robots):
        x, y, th = (_sig(response, f"{r.name}_{s}") for s in ("x", "y", "theta"))
        (line,) = ax.plot(x, y, lw=1.5, label=f"{r.name}")
        c = line.get_color()
        ax.plot(x[0], y[0], "o", color=c, ms=4)
        scale = 0.03 * max(1.0, np.ptp(_sig(response, "ref_sr_x")))
        for i in idx:
            ax.arrow(x[i], y[i], scale * math.cos(th[i]), scale * math.sin(th[i]),
                     color=c, width=0.15 * scale, length_includes_head=True)
    if show_field:
        for o in scenario.obstacles:
            cx, cy = o.center
            ax.plot(cx, cy, "kx", ms=8, mew=2)
            for rad, ls in ((o.inner_radius, "-"), (o.outer_radius, ":")):
                ax.add_patch(plt.Circle((cx, cy), rad, fill=False, ls=ls, color="k", lw=0.8))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if xlim is not None:
        ax.set_xlim(*xlim)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box" if (xlim or ylim) else "datalim")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return ax


def plot_errors(response, scenario, axes=None, title=None, bound=True, ylim=None):
    """Formation errors ``s_i - s_r + q_i`` in x and y over time (Figures 8, 10).

    With ``bound`` the offset bound ``±sqrt(2) omega1`` of (21) is drawn; the
    start-up transient is metres, so pass e.g. ``ylim=(-0.5, 0.5)`` to see it.
    Returns the array of two Axes.
    """
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    t = np.asarray(response.time)
    srx, sry = _sig(response, "ref_sr_x"), _sig(response, "ref_sr_y")
    for r in scenario.robots:
        ex = _sig(response, f"{r.name}_x") - srx + r.offset[0]
        ey = _sig(response, f"{r.name}_y") - sry + r.offset[1]
        axes[0].plot(t, ex, lw=1.2, label=r.name)
        axes[1].plot(t, ey, lw=1.2, label=r.name)
    if bound and scenario.robots:
        b = max(math.sqrt(2) * r.omega1 for r in scenario.robots)
        for ax in axes:
            ax.axhline(b, color="grey", ls=":", lw=1, label=r"offset bound $\pm\sqrt{2}\,\omega_1$ of (21)")
            ax.axhline(-b, color="grey", ls=":", lw=1)
    if ylim is not None:
        for ax in axes:
            ax.set_ylim(*ylim)
    axes[0].set_ylabel("x error (m)")
    axes[1].set_ylabel("y error (m)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend(loc="best", fontsize=8)
    if title:
        axes[0].set_title(title)
    return axes


def plot_estimates(response, scenario, estimating, axes=None):
    """Adaptive estimates â, d̂ over time against the true a, d."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(2, 2, figsize=(9, 5), sharex=True)
    t = np.asarray(response.time)
    truth = {"a_hat_x": scenario.reference.a[0], "a_hat_y": scenario.reference.a[1],
             "d_hat_x": scenario.reference.d[0], "d_hat_y": scenario.reference.d[1]}
    for ax, (s, true) in zip(np.ravel(axes), truth.items()):
        for name in estimating:
            ax.plot(t, _sig(response, f"{name}_{s}"), label=name)
        ax.axhline(true, color="k", ls="--", lw=1, label="true")
        ax.set_ylabel(s.replace("_hat", "̂"))
    np.ravel(axes)[0].legend(fontsize=8)
    return axes
