"""Figures: the paper's Figures 7-11 (paths) and 8/10 (errors), and the figures of a run folder.

``plot_trajectories``, ``plot_errors`` and ``plot_estimates`` draw a
simulation's response. ``plot_wheels``, ``plot_safety``,
``plot_run_estimates`` and ``plot_lyapunov`` draw a run folder
(:func:`formation.run_folder.read_run`, or its path); :func:`write_run_figures`
writes them as ``wheels.png``, ``safety.png``, ``estimates.png`` and
``lyapunov.png``. :func:`animate` is :func:`formation.animate.animate`.

Many robots: a figure draws at most :data:`FIGURE_MAX_ROBOTS` robots' lines,
an even sample in scenario order (:func:`robot_sample`), and says so in its
title; the time series shade the band between the smallest and the largest
value over *all* robots, and the paths figure draws the density of all
positions beneath the sample. Nothing in a figure costs more than O(N log N)
per output time.
"""

import math

import numpy as np

from blocks.safety import barrier_pad, margin, obstacle_clearance, obstacle_gap
from graphs.builder import barrier_floors

from .animate import animate

__all__ = ["FIGURE_MAX_ROBOTS", "robot_sample", "plot_trajectories", "plot_errors", "plot_estimates", "plot_wheels", "plot_safety",
           "plot_run_estimates", "plot_lyapunov", "write_run_figures", "RUN_FIGURES", "animate"]

#: The figures :func:`write_run_figures` writes, in order.
RUN_FIGURES = ("wheels.png", "safety.png", "estimates.png", "lyapunov.png")


def _plt():
    import matplotlib.pyplot as plt  # imported lazily: the CLI's --help stays fast

    return plt


#: A figure draws at most this many robots' lines (an even sample of the rest).
FIGURE_MAX_ROBOTS = 24


def robot_sample(n, most=FIGURE_MAX_ROBOTS):
    """Indices of the robots a figure draws: all ``n``, or ``most`` evenly spaced.

    Examples
    --------
    >>> robot_sample(5).tolist()
    [0, 1, 2, 3, 4]
    >>> robot_sample(10_000, 4).tolist()
    [0, 3333, 6666, 9999]
    """
    if n <= most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, most).round().astype(int))


def _sample_note(n, shown, band=True):
    """The title's note of what is drawn, or "" when every robot is."""
    if shown >= n:
        return ""
    return (f" — {shown} of {n:,} robots drawn (an even sample)"
            + ("; shaded: min–max over all robots" if band else ""))


def _band(ax, t, values, color="0.6"):
    """Shade min..max over the rows of ``values`` (all robots), with one legend entry."""
    lo, hi = np.nanmin(values, axis=0), np.nanmax(values, axis=0)
    ax.fill_between(t, lo, hi, color=color, alpha=0.25, lw=0, label="all robots: min–max")


class _Signals:
    """A response's outputs by label, indexed once (``list.index`` per label is O(N))."""

    def __init__(self, resp):
        self.Y = np.asarray(resp.outputs)
        self.row = {label: k for k, label in enumerate(resp.output_labels)}

    def __call__(self, label):
        return self.Y[self.row[label]]


def draw_walls(ax, scenario, color="0.25", **kw):
    """Draw the scenario's walls (docs/departures.md §20) on ``ax``: lines, closed ones filled.

    The first wall is labelled "walls" for the legend; returns the artists.

    Examples
    --------
    >>> import matplotlib; matplotlib.use("Agg")
    >>> import matplotlib.pyplot as plt
    >>> from types import SimpleNamespace as S
    >>> from graphs.specs import WallSpec
    >>> sc = S(walls=(WallSpec(((0, 0), (1, 0), (1, 1)), True), WallSpec(((2, 0), (3, 1)))))
    >>> [type(a).__name__ for a in draw_walls(plt.subplots()[1], sc)]
    ['Polygon', 'Line2D']
    """
    plt = _plt()
    out = []
    for w, wall in enumerate(getattr(scenario, "walls", ())):
        label = "walls" if w == 0 else None
        pts = np.array(wall.points, dtype=float)
        if wall.closed:
            out.append(ax.add_patch(plt.Polygon(pts, closed=True, facecolor=color, alpha=0.35,
                                                edgecolor=color, lw=1.5, label=label, **kw)))
        else:
            out.append(ax.plot(pts[:, 0], pts[:, 1], "-", color=color, lw=2.0, label=label,
                               solid_capstyle="butt", **kw)[0])
    return out


def plot_trajectories(response, scenario, ax=None, title=None, markers=4, show_field=True,
                      xlim=None, ylim=None):
    """Robot paths, the reference, the targets' offsets, the obstacles and the walls.

    Where an offset changes (docs/departures.md §21) the robot's slot
    s_r - q_i(t) is drawn too, thin and dotted in its colour. Obstacles are
    drawn as a black cross with their r_o (solid) and R_o (dotted) circles (a moving one, docs/departures.md §18: its path, and its
    r_o disc where it is at the arrows' times), walls as grey lines (closed ones filled, :func:`draw_walls`); the arrows on each path show the robot's heading at a
    few times (their size is the figure's, not the robot's body). With more
    than :data:`FIGURE_MAX_ROBOTS` robots an even sample of paths is drawn
    over the density of all robots' positions, and the title says so.
    ``xlim``/``ylim`` zoom (for example onto one obstacle). Returns the Axes.
    """
    from .metrics import obstacle_paths, offset_paths

    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 5))
    sig = _Signals(response)
    t = np.asarray(response.time)
    slots = offset_paths(scenario, t) if scenario.changing_offsets else None  # §21
    ax.plot(sig("ref_sr_x"), sig("ref_sr_y"), "k--", lw=1, label="reference $s_r$")
    idx = np.linspace(0, t.size - 1, markers + 1).astype(int) if t.size > 1 else [0]
    robots = list(scenario.robots)
    shown = robot_sample(len(robots))
    if shown.size < len(robots):  # the density of every robot's positions beneath the sample
        X = sig.Y[[sig.row[f"{r.name}_x"] for r in robots]].ravel()
        Y = sig.Y[[sig.row[f"{r.name}_y"] for r in robots]].ravel()
        ok = np.isfinite(X) & np.isfinite(Y)
        ax.hexbin(X[ok], Y[ok], gridsize=120, bins="log", cmap="Greys", mincnt=1, lw=0,
                  alpha=0.6, zorder=0)
        ax.plot([], [], "s", color="0.6", label=f"all {len(robots):,} robots (density)")
    scale = 0.03 * max(1.0, np.ptp(sig("ref_sr_x")))
    for k in shown:
        r = robots[k]
        x, y, th = (sig(f"{r.name}_{s}") for s in ("x", "y", "theta"))
        (line,) = ax.plot(x, y, lw=1.5, label=f"{r.name}")
        c = line.get_color()
        ax.plot(x[0], y[0], "o", color=c, ms=4)
        if slots is not None and np.ndim(slots[0][k]):  # its slot s_r - q_i(t), §21
            ax.plot(sig("ref_sr_x") - slots[0][k], sig("ref_sr_y") - slots[1][k], ":", color=c,
                    lw=0.9, label=f"{r.name}'s slot $s_r - q(t)$")
        for i in idx:
            ax.arrow(x[i], y[i], scale * math.cos(th[i]), scale * math.sin(th[i]),
                     color=c, width=0.15 * scale, length_includes_head=True)
    draw_walls(ax, scenario)
    if show_field:
        paths = obstacle_paths(scenario, t) if scenario.moving_obstacles else None
        for k, o in enumerate(scenario.obstacles):
            if paths is not None and o.motion is not None:  # §18: its path, and where it is
                px, py = paths[0][k], paths[1][k]
                ax.plot(px, py, ":", color="tab:purple", lw=1)
                for i in idx:
                    ax.add_patch(plt.Circle((px[i], py[i]), o.inner_radius, color="tab:purple",
                                            alpha=0.25, lw=0))
                    ax.annotate(f"{t[i]:g} s", (px[i], py[i]), fontsize=7, color="tab:purple")
                continue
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
    if shown.size == len(robots):
        ax.legend(loc="best", fontsize=8)
    else:  # "best" would test every one of the many artists
        _legend(ax, loc="upper right")
    note = _sample_note(len(robots), shown.size, band=False)
    if title or note:
        ax.set_title((title or "") + note, fontsize=10 if note else None)
    return ax


def plot_errors(response, scenario, axes=None, title=None, bound=True, ylim=None):
    """Formation errors ``s_i - s_r + q_i`` in x and y over time (Figures 8, 10), with the
    offset of that time where it changes (docs/departures.md §21).

    With ``bound`` the offset bound ``±sqrt(2) omega1`` of (21) is drawn; the
    start-up transient is metres, so pass e.g. ``ylim=(-0.5, 0.5)`` to see it.
    Returns the array of two Axes.
    """
    from .metrics import offset_paths

    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    t = np.asarray(response.time)
    sig = _Signals(response)
    srx, sry = sig("ref_sr_x"), sig("ref_sr_y")
    q = offset_paths(scenario, t)  # q_i(t): a constant offset is its two numbers
    robots = list(scenario.robots)
    shown = robot_sample(len(robots))
    if shown.size < len(robots):
        for ax, axis, ref in ((axes[0], "x", srx), (axes[1], "y", sry)):
            c = "xy".index(axis)
            E = np.array([sig(f"{r.name}_{axis}") - ref + q[c][i] for i, r in enumerate(robots)])
            _band(ax, t, E)
    for k in shown:
        r = robots[k]
        ex = sig(f"{r.name}_x") - srx + q[0][k]
        ey = sig(f"{r.name}_y") - sry + q[1][k]
        axes[0].plot(t, ex, lw=1.2, label=r.name)
        axes[1].plot(t, ey, lw=1.2, label=r.name)
    if bound and scenario.robots:
        b = max(margin(r.omega1) for r in scenario.robots)
        for ax in axes:
            ax.axhline(b, color="grey", ls=":", lw=1, label=r"offset bound $\pm\sqrt{2}\,\omega_1$ of (21)")
            ax.axhline(-b, color="grey", ls=":", lw=1)
    if ylim is not None:
        for ax in axes:
            ax.set_ylim(*ylim)
    axes[0].set_ylabel("x error (m)")
    axes[1].set_ylabel("y error (m)")
    axes[1].set_xlabel("t (s)")
    if shown.size == len(robots):
        axes[0].legend(loc="best", fontsize=8)
    else:
        _legend(axes[0], loc="upper right")
    note = _sample_note(len(robots), shown.size)
    if title or note:
        axes[0].set_title((title or "") + note, fontsize=10 if note else None)
    return axes


def _estimate_panels(axes, t, series, scenario, band=None):
    """``series(signal)`` -> [(name, array)]; one panel per estimate, the true value dashed.

    ``band(signal)``, when given, is the (N, T) array of every robot's values, shaded.
    """
    truth = {"a_hat_x": scenario.reference.a[0], "a_hat_y": scenario.reference.a[1],
             "d_hat_x": scenario.reference.d[0], "d_hat_y": scenario.reference.d[1]}
    label = {"a_hat_x": r"$\hat a_x$", "a_hat_y": r"$\hat a_y$", "d_hat_x": r"$\hat d_x$",
             "d_hat_y": r"$\hat d_y$"}
    for ax, (s, true) in zip(np.ravel(axes), truth.items()):
        if band is not None:
            _band(ax, t, band(s))
        for name, values in series(s):
            ax.plot(t, values, label=name)
        ax.axhline(true, color="k", ls="--", lw=1, label="true")
        ax.set_ylabel(label[s])
    if band is not None:
        _legend(np.ravel(axes)[0])
    else:
        np.ravel(axes)[0].legend(fontsize=8)
    return axes


def plot_estimates(response, scenario, estimating, axes=None):
    """Adaptive estimates â, d̂ over time against the true a, d."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(2, 2, figsize=(9, 5), sharex=True)
    sig = _Signals(response)
    names = list(estimating)
    shown = [names[k] for k in robot_sample(len(names))]
    band = (None if len(shown) == len(names) else
            lambda s: np.array([sig(f"{n}_{s}") for n in names]))
    axes = _estimate_panels(axes, np.asarray(response.time),
                            lambda s: [(n, sig(f"{n}_{s}")) for n in shown], scenario, band)
    if band is not None:
        np.ravel(axes)[0].set_title(_sample_note(len(names), len(shown)).lstrip(" —"),
                                    fontsize=8)
    return axes


# ------------------------------------------------------------------ figures of a run folder

def _run(run):
    from .run_folder import RunFolder, read_run

    return run if isinstance(run, RunFolder) else read_run(run)


def _figure(figsize):
    from matplotlib.figure import Figure  # not pyplot: no global state, nothing shown

    return Figure(figsize=figsize)


def _legend(ax, **kw):
    handles, labels = ax.get_legend_handles_labels()
    if handles:  # many robots: the first 12 entries
        ax.legend(handles[:12], labels[:12], fontsize=7, **kw)


def plot_wheels(run):
    """|w_r| (solid) and |w_l| (dashed) of each robot over time, with its max_wheel_speed.

    A log axis where the speeds span more than two decades (the paper's
    start-up reaches 1,097 rad/s, docs/departures.md §13). Returns the Figure.
    """
    run = _run(run)
    fig = _figure((9, 4))
    ax = fig.add_subplot()
    t = run.time
    robots = list(run.scenario.robots)
    shown = robot_sample(len(robots))
    peaks, lows = [], []
    if shown.size < len(robots):  # every robot's larger wheel, as a band
        W = np.array([np.maximum(np.abs(run.column(r.name, "w_r")), np.abs(run.column(r.name, "w_l")))
                      for r in robots])
        _band(ax, t, W)
        peaks.append(float(np.nanmax(W)))
    for k in shown:
        r = robots[k]
        c = f"C{k % 10}"
        for sig, ls in (("w_r", "-"), ("w_l", "--")):
            w = np.abs(run.column(r.name, sig))
            ax.plot(t, w, color=c, ls=ls, lw=1.0, label=f"{r.name} |{sig}|")
            peaks.append(w.max())
            pos = w[w > 0]
            if pos.size:
                lows.append(np.percentile(pos, 5))
    limits = sorted({r.max_wheel_speed for r in run.scenario.robots
                     if math.isfinite(r.max_wheel_speed)})
    for w in limits:
        ax.axhline(w, color="k", ls=":", lw=1.2, label=f"max_wheel_speed {w:g} rad/s")
    hi, lo = max(peaks, default=0.0), min(lows, default=0.0)
    if lo > 0 and hi / lo > 100.0:
        ax.set_yscale("log")
        ax.set_ylim(bottom=lo / 2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("wheel speed (rad/s)")
    ax.set_title("wheel speeds |w_r| (solid), |w_l| (dashed)"
                 + _sample_note(len(robots), shown.size).replace("min–max", "min–max of max(|w_r|, |w_l|)"),
                 fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper right", ncol=2)
    return fig


def plot_safety(run):
    """Each robot's clearance to the obstacles, the walls and the other robots over time.

    Clearances are gaps between bodies, on the real positions s
    (docs/departures.md §17): to obstacle k, ``|s_i - c_k| - r_o,k - rho_i``;
    to robot j, ``|s_i - s_j| - rho_i - rho_j`` (rho: ``body_radius``). Below
    0 is a collision. With the CBF (§16), the transformed point keeps the
    margin ``delta_i = sqrt(2) omega1_i`` more (``delta_i + delta_j`` between
    robots), drawn dotted; with ``field+cbf`` an obstacle's line is its fold
    floor where that is larger (:func:`graphs.builder.barrier_floors`). A symmetric-log axis: metres far away, centimetres
    close. Each robot's nearest robot is found with a ``cKDTree`` per output
    time (:func:`formation.metrics.nearest_gaps`). To the walls (§20), the gap
    ``|s_i - p*| - rho_i`` to the nearest segment (negative inside a closed
    wall, :func:`formation.metrics.wall_gaps`). Returns the Figure.
    """
    from .metrics import nearest_gaps, obstacle_paths, wall_gaps

    run = _run(run)
    sc = run.scenario
    robots = sc.robots
    t = run.time
    X = np.array([run.column(r.name, "x") for r in robots])
    Y = np.array([run.column(r.name, "y") for r in robots])
    rho = np.array([r.body_radius for r in robots])
    delta = np.array([margin(r.omega1) for r in robots])
    pads = np.array([barrier_pad(r.body_radius, r.omega1) for r in robots])
    panels = []
    if sc.obstacles:
        panels.append("obstacles")
    if getattr(sc, "walls", ()):
        panels.append("walls")
    if len(robots) > 1:
        panels.append("robots")
    fig = _figure((9, 2.2 + 2.3 * max(1, len(panels))))
    if not panels:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no obstacles and one robot",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return fig
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    cbf = sc.safety.cbf
    for ax, what in zip(axes, panels):
        if what == "obstacles":
            gap = np.full(X.shape, np.inf)
            cx_t, cy_t = obstacle_paths(sc, t)  # c_k(t) for a moving one (§18)
            for o, cx_k, cy_k in zip(sc.obstacles, cx_t, cy_t):
                d = obstacle_gap(X, Y, cx_k, cy_k, o.inner_radius, rho[:, None])
                gap = np.minimum(gap, d)
            # s_bar is kept at max(r_o + rho_i + delta_i, fold floor) (§16): in this
            # panel's gap, that less r_o + rho_i
            kinds = sorted({(float(r_), float(p_)) for r_, p_ in zip(rho, pads)})  # few, not N
            margins = sorted({round(float(obstacle_clearance(o.inner_radius, p_, f)
                                          - o.inner_radius - r_), 12)
                              for o, f in zip(sc.obstacles, barrier_floors(sc))
                              for r_, p_ in kinds})
            title = r"clearance to the nearest obstacle $|s_i - c_k| - r_{o,k} - \rho_i$"
        elif what == "walls":  # §20: s_bar is kept rho_i + delta_i from every segment
            gap = wall_gaps(X, Y, sc)[0]
            margins = sorted(set(np.round(delta, 12)))
            title = r"clearance to the nearest wall $|s_i - p^*| - \rho_i$ (§20)"
        else:
            gap = nearest_gaps(X, Y, rho)  # min over j, from a cKDTree per time
            ds = sorted(set(np.round(delta, 12)))  # few distinct values, not N^2 pairs
            margins = sorted({round(a + b, 12) for i, a in enumerate(ds) for b in ds[i:]
                              if a != b or list(np.round(delta, 12)).count(a) > 1})
            title = r"clearance to the nearest robot $|s_i - s_j| - \rho_i - \rho_j$"
        shown = robot_sample(len(robots))
        if shown.size < len(robots):
            fin = np.where(np.isfinite(gap), gap, np.nan)
            ax.fill_between(t, np.nanmin(fin, axis=0), np.nanmax(fin, axis=0), color="0.6",
                            alpha=0.25, lw=0, label="all robots: min–max")
            title += _sample_note(len(robots), shown.size)
        for k in shown:
            ax.plot(t, gap[k], color=f"C{k % 10}", lw=1.0, label=robots[k].name)
        ax.axhline(0.0, color="#c00000", lw=1.2, label="collision (§17)")
        if cbf:
            for m in margins:
                ax.axhline(m, color="#c00000", ls=":", lw=1.0,
                           label=f"CBF margin {m:.3g} m, kept by $\\bar s$ (§16)")
        ax.set_yscale("symlog", linthresh=0.1)
        low = float(np.min(gap[np.isfinite(gap)], initial=0.0))
        ax.set_ylim(bottom=min(-0.02, 1.5 * low))  # the collision line in view, little below it
        ax.set_ylabel("m")
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        _legend(ax, loc="upper right", ncol=2)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def plot_run_estimates(run):
    """â and d̂ of each robot that estimates, against the true a and d. Returns the Figure."""
    run = _run(run)
    names = [r.name for r in run.scenario.robots if run.has(r.name, "a_hat_x")]
    fig = _figure((9, 5))
    if not names:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no robot estimates the reference: every robot hears the leader",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return fig
    axes = fig.subplots(2, 2, sharex=True)
    shown = [names[k] for k in robot_sample(len(names))]
    band = (None if len(shown) == len(names) else
            lambda s: np.array([run.column(n, s) for n in names]))
    _estimate_panels(axes, run.time, lambda s: [(n, run.column(n, s)) for n in shown],
                     run.scenario, band)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("adaptive estimates (15); dashed: the true a, d"
                 + _sample_note(len(names), len(shown)), fontsize=10)
    fig.tight_layout()
    return fig


def plot_lyapunov(run):
    """V(t) of (16) on a log axis (:func:`formation.metrics.run_lyapunov`). Returns the Figure.

    Along the paper's law V does not increase (docs/departures.md §5). With wheel
    limits, sampling, the normalized adaptation or the safety filter it need
    not, and the figure shows it as it is, saying which applies.
    """
    from .metrics import run_lyapunov

    run = _run(run)
    sc = run.scenario
    V, tracking = run_lyapunov(run, parts=True)
    fig = _figure((9, 3.6))
    ax = fig.add_subplot()
    tiny = np.finfo(float).tiny
    t = run.time
    ax.semilogy(t, np.maximum(V, tiny), color="k", lw=1.4, label="V")
    ax.semilogy(t, np.maximum(tracking, tiny), color="C0", ls="--", lw=1.0,
                label=r"$\frac{1}{2}\sum_i (|e_i|^2 + \xi_{i\theta}^2)$")
    if np.any(V - tracking > 0):
        ax.semilogy(t, np.maximum(V - tracking, tiny), color="C1", ls="--", lw=1.0,
                    label=r"$\frac{k_1}{2}\sum_{\mu_i=0} \frac{P_i}{\gamma_i}"
                          r"(|\tilde a_i|^2 + |\tilde d_i|^2)$")
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V")
    ax.legend(fontsize=8, loc="upper right")
    layers = []
    if sc.control.sampled or sc.control.adaptation != "paper":
        layers.append(sc.describe_control())
    if any(math.isfinite(r.max_wheel_speed) for r in sc.robots):
        layers.append("wheel limits")
    if sc.safety.cbf:
        layers.append("CBF filter")
    note = ("the paper's law: V is non-increasing (docs/departures.md §5)" if not layers else
            "with " + ", ".join(layers) + ": V need not decrease")
    ax.set_title(f"Lyapunov function (16); {note}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    return fig


def write_run_figures(run, out_dir=None, dpi=120):
    """Write :data:`RUN_FIGURES` into ``out_dir`` (default: the run folder); returns their paths."""
    import os

    run = _run(run)
    out_dir = run.path if out_dir is None else out_dir
    paths = []
    for name, draw in zip(RUN_FIGURES, (plot_wheels, plot_safety, plot_run_estimates,
                                        plot_lyapunov)):
        path = os.path.join(out_dir, name)
        draw(run).savefig(path, dpi=dpi, bbox_inches="tight")
        paths.append(path)
    return paths
