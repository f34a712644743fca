"""An animation of a run folder: the adapter to ``matplotlib.animation`` and ffmpeg.

It reads only what ``formation-sim run`` wrote (:func:`formation.run_folder.read_run`:
``scenario.toml`` and ``trajectory.csv``) and draws, frame by frame:

- each robot as its body (a circle of ``body_radius``; a robot whose
  ``body_radius`` is 0 is a point, drawn as a dot, and the legend says so)
  with a heading mark (its length the body radius, or the half axle for a
  point robot), its transformed point s̄ (the point the law controls, (5))
  and a fading trail;
- the reference s_r (the leader) and each robot's target slot s_r − q_i (q_i(t) where the
  offset changes, docs/departures.md §21: the slot moves);
- the communication digraph: an arrow from sender to receiver for each edge
  between robots, and from s_r to each pinned robot;
- the obstacles: r_o filled, R_o as a ring, and with ``[safety]`` CBF the
  radius that s̄_i is kept out of, ``r_o + ρ_i + δ_i`` or, with the field on
  too, the fold floor where it is larger (docs/departures.md §16);
- the walls (§20): polylines as lines, closed walls filled;
- the simulated time, and a panel with the formation errors |s_i − s_r + q_i|.

The view follows the formation (the mean of the robots and s_r) at one
scale for the whole run. Artists are created once and updated per frame.

``.gif`` is written by matplotlib's PillowWriter (Pillow comes with
matplotlib). ``.mp4`` by its FFMpegWriter with ``-pix_fmt yuv420p``, with the
``ffmpeg`` on PATH or the binary of the ``imageio-ffmpeg`` package (the
``[video]`` extra), imported here and nowhere else.

Examples
--------
>>> import tempfile
>>> from formation.cli import main
>>> d = tempfile.mkdtemp()
>>> main(["run", "--out", d, "--t-final", "1", "--quiet", "--no-plots"])
0
>>> anim = animate(d, max_frames=5)
>>> len(anim.scene.rows), int(anim.scene.rows[-1])      # 21 rows of 0.05 s: thinned to 5
(5, 20)
>>> html = anim.to_jshtml()      # what a notebook shows inline
"""

import math
import numbers
import os
import shutil
import tempfile

import numpy as np

from blocks.safety import barrier_pad, margin, obstacle_clearance
from graphs.builder import barrier_floors

__all__ = ["AnimationError", "FORMATS", "OBSTACLE_COLOR", "frame_rows", "Scene", "animate",
           "draw_frame", "save_animation", "find_ffmpeg"]

#: The file types :func:`save_animation` writes.
FORMATS = (".gif", ".mp4")
#: The fill of an obstacle's inner radius r_o.
OBSTACLE_COLOR = "#3c3c3c"
#: Robot colours: tab10 without its grey (kept for the obstacles).
ROBOT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                "#bcbd22", "#17becf")
#: Where the view sits in the figure (left, bottom, width, height, as figure fractions).
VIEW = (0.07, 0.09, 0.61, 0.83)
FFMPEG_HINT = ("install the [video] extra (pip install 'formation-tf[video]', which bundles "
               "an ffmpeg) or put ffmpeg on PATH; a .gif needs neither")


class AnimationError(ValueError):
    """An animation that cannot be made; ``str(err)`` is one line naming the option and the reason."""


def _check_options(fps, speed, max_frames):
    if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not (math.isfinite(fps)
                                                                          and fps > 0):
        raise AnimationError(f"--fps: must be a finite number > 0, got {fps!r}")
    if isinstance(speed, bool) or not isinstance(speed, numbers.Real) or not (
            math.isfinite(speed) and speed > 0):
        raise AnimationError(f"--speed: must be a finite number > 0, got {speed!r}")
    if isinstance(max_frames, bool) or not isinstance(max_frames, numbers.Integral) \
            or max_frames < 2:
        raise AnimationError(f"--max-frames: must be an integer >= 2, got {max_frames!r}")


def frame_rows(t, fps=20, speed=1.0, max_frames=400):
    """The rows of the output grid ``t`` that become frames.

    At ``fps`` frames per second and ``speed`` simulated seconds per second
    of video, frame k shows the row nearest ``t[0] + k speed / fps``. Where
    that makes more than ``max_frames`` frames, they are spread evenly over
    the run instead (the video then runs faster). The last frame is the last
    row when the frames are spread; no row is shown twice.

    Examples
    --------
    >>> t = np.arange(0.0, 2.0001, 0.05)            # 41 rows, 2 s
    >>> frame_rows(t).size, frame_rows(t, fps=10).size, frame_rows(t, max_frames=5).tolist()
    (41, 21, [0, 10, 20, 30, 40])
    """
    _check_options(fps, speed, max_frames)
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return np.zeros(t.size, dtype=int)
    span = t[-1] - t[0]
    n = int(math.floor(span * fps / speed * (1 + 1e-12))) + 1
    times = (np.linspace(t[0], t[-1], max_frames) if n > max_frames
             else t[0] + np.arange(n) * (speed / fps))
    hi = np.clip(np.searchsorted(t, times), 1, t.size - 1)
    nearest = np.where(np.abs(t[hi - 1] - times) <= np.abs(t[hi] - times), hi - 1, hi)
    return np.unique(nearest)


def _as_run(run):
    from .run_folder import RunFolder, read_run

    return run if isinstance(run, RunFolder) else read_run(run)


def _robot_positions(run):
    names = run.robots
    X = np.array([run.column(n, "x") for n in names])
    Y = np.array([run.column(n, "y") for n in names])
    TH = np.array([run.column(n, "theta") for n in names])
    return X, Y, TH


def _canvas_class():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    class Canvas(FigureCanvasAgg):
        def draw_idle(self, *args, **kwargs):
            """Nothing: every frame is drawn once, by the writer's savefig."""

    return Canvas


def _Canvas(fig):
    return _canvas_class()(fig)


def _gif_writer(fps):
    """matplotlib's PillowWriter, quantizing each frame as it comes (fast octree, no dither):
    about 6 ms a frame against 40 for Pillow's adaptive palette at save time, and a smaller file."""
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class GifWriter(PillowWriter):
        def grab_frame(self, **savefig_kwargs):
            super().grab_frame(**savefig_kwargs)
            frame = self._frames[-1]
            if frame.mode == "RGB":  # an opaque frame (the figure's background is white)
                self._frames[-1] = frame.quantize(256, method=Image.Quantize.FASTOCTREE,
                                                  dither=Image.Dither.NONE)

    return GifWriter(fps=fps)


class Scene:
    """The figure of an animation: artists made once, :meth:`update` moves them to a row.

    Parameters
    ----------
    run : RunFolder or path
    rows : array of int, optional
        The rows that become frames (default: :func:`frame_rows` at 20 fps).
    figsize, dpi : the figure's size (in) and resolution; the frames are
        ``figsize * dpi`` pixels.
    trail : float
        Seconds of path drawn behind each robot, fading.

    Attributes
    ----------
    fig, ax : the figure and the view.
    panel : a bare Axes over the formation-error panel (drawn once, kept as an
        image), which carries the time cursor.
    rows : the frame rows.
    """

    def __init__(self, run, rows=None, figsize=(8.0, 4.5), dpi=100, trail=15.0):
        import matplotlib

        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle, FancyArrowPatch

        from blocks.transformer import transverse_point
        from .metrics import obstacle_paths, offset_paths, run_formation_errors

        run = _as_run(run)
        self.run = run
        sc = run.scenario
        t = run.time
        self.t = t
        self.rows = frame_rows(t) if rows is None else np.asarray(rows, dtype=int)
        X, Y, TH = _robot_positions(run)
        self.X, self.Y, self.TH = X, Y, TH
        srx, sry = run.column(run.leader, "x"), run.column(run.leader, "y")
        self.srx, self.sry = srx, sry
        robots = sc.robots
        self.radius = np.array([r.body_radius for r in robots], dtype=float)  # as the scenario says
        # the heading stroke's length: the body radius, or the half axle for a point robot
        self.glyph = np.where(self.radius > 0, self.radius,
                              np.array([r.half_axle for r in robots], dtype=float))
        # each robot's offset at every row, (N, T): its slot s_r - q_i(t) moves where q changes
        qx, qy = offset_paths(sc, t)
        self.QX = np.array([np.broadcast_to(q, t.shape) for q in qx], dtype=float).reshape(-1, t.size)
        self.QY = np.array([np.broadcast_to(q, t.shape) for q in qy], dtype=float).reshape(-1, t.size)
        SB = [transverse_point(X[i], Y[i], TH[i], run.column(r.name, "zeta"), r.omega1, r.omega2)
              if run.has(r.name, "zeta") else (X[i], Y[i], TH[i]) for i, r in enumerate(robots)]
        self.SX = np.array([s[0] for s in SB])
        self.SY = np.array([s[1] for s in SB])

        fig = Figure(figsize=figsize, dpi=dpi)
        # an Agg canvas of its own: savefig then keeps one renderer, and its text caches,
        # across frames (a bare Figure would get a new canvas per frame)
        _Canvas(fig)
        self.fig = fig
        ax = fig.add_axes(VIEW)
        self.ax = ax
        # one scale for the whole run: the largest spread of robots, s_r and slots about
        # the view's centre, the mean of the robots and s_r
        self.cx = (X.sum(0) + srx) / (len(robots) + 1)
        self.cy = (Y.sum(0) + sry) / (len(robots) + 1)
        px = np.concatenate([X, srx[None], srx[None] - self.QX])
        py = np.concatenate([Y, sry[None], sry[None] - self.QY])
        pad = 1.5 * float(self.glyph.max()) + 1.0
        ex = float(np.abs(px - self.cx).max()) + pad
        ey = float(np.abs(py - self.cy).max()) + pad
        w_in, h_in = figsize[0] * VIEW[2], figsize[1] * VIEW[3]
        self.hy = max(ey, ex * h_in / w_in)
        self.hx = self.hy * w_in / h_in
        ax.set_aspect("auto")  # the limits below have the box's aspect: equal scales
        # title and axis labels as figure text at fixed places: an Axes title or label is
        # placed from its tick labels' extents, which would be measured again every frame
        fig.text(VIEW[0], 0.935, str(sc.extra.get("title", os.path.basename(os.path.normpath(
            run.path)))), fontsize=9, ha="left", va="bottom")
        fig.text(VIEW[0] + VIEW[2] / 2, 0.005, "x (m)", fontsize=9, ha="center", va="bottom")
        fig.text(0.005, 0.505, "y (m)", fontsize=9, ha="left", va="center", rotation=90)
        ax.tick_params(labelsize=8)
        from matplotlib.ticker import MaxNLocator

        ax.xaxis.set_major_locator(MaxNLocator(7, steps=[1, 2, 5, 10]))
        ax.yaxis.set_major_locator(MaxNLocator(6, steps=[1, 2, 5, 10]))
        ax.grid(True, alpha=0.25)
        points_per_m = w_in * 72.0 / (2.0 * self.hx)

        ax.plot(srx, sry, color="0.55", ls="--", lw=0.8, zorder=1)
        handles = []
        # a waypoint leader (§22): its waypoints, numbered when there are few
        waypoints = getattr(sc.reference, "waypoints", None)
        if waypoints is not None:
            wp = np.array(waypoints, dtype=float)
            ax.plot(wp[:, 0], wp[:, 1], ls="none", marker="s", ms=5, mfc="white", mec="0.25",
                    mew=1.0, zorder=2)
            if len(wp) <= 12:
                for k, (x, y) in enumerate(wp):
                    ax.annotate(f"W{k}", (x, y), xytext=(4, 4), textcoords="offset points",
                                fontsize=7, color="0.25", zorder=2)
            handles.append(Line2D([], [], ls="none", marker="s", ms=5, mfc="white", mec="0.25",
                                  label="waypoint" + (" (closed path)" if sc.reference.closed
                                                      else "")))
        # obstacles: R_o ring, r_o filled, each distinct radius the CBF keeps s_bar out of:
        # r_o + rho_i + delta_i, or with field+cbf the fold floor where it is larger (§16)
        cbf = sc.safety.cbf
        pads = {float(barrier_pad(r.body_radius, r.omega1)) for r in robots}
        floors = barrier_floors(sc)
        field = sc.safety.field  # R_o means something only where the field acts
        #: A moving obstacle's circles and its centre over the rows (§18), moved each frame.
        self.moving = []
        paths = obstacle_paths(sc, t) if sc.moving_obstacles else None
        for k, (o, floor) in enumerate(zip(sc.obstacles, floors)):
            drawn = []
            if field:
                drawn.append(ax.add_patch(Circle(o.center, o.outer_radius, facecolor="0.5",
                                                 alpha=0.08, edgecolor="none", zorder=2)))
                drawn.append(ax.add_patch(Circle(o.center, o.outer_radius, fill=False,
                                                 edgecolor="0.35", ls="--", lw=0.9, zorder=2)))
            if cbf:
                for radius in sorted({round(float(obstacle_clearance(o.inner_radius, p, floor)), 12)
                                      for p in pads}):
                    drawn.append(ax.add_patch(Circle(o.center, radius, fill=False,
                                                     edgecolor="#c00000", ls=":", lw=1.0,
                                                     zorder=3)))
            drawn.append(ax.add_patch(Circle(o.center, o.inner_radius, facecolor=OBSTACLE_COLOR,
                                             edgecolor=OBSTACLE_COLOR, lw=0.5, zorder=3)))
            if paths is not None and o.motion is not None:
                self.moving.append((drawn, paths[0][k], paths[1][k]))
        if sc.obstacles:
            handles.append(Line2D([], [], ls="none", marker="o", ms=8, color=OBSTACLE_COLOR,
                                  label="obstacle $r_o$"))
            if field:
                handles.append(Line2D([], [], ls="--", color="0.35", label="field $R_o$"))
            if cbf:
                label = (r"CBF margin $r_o+\rho_i+\delta_i$" if not any(floors) else
                         r"CBF margin $\max(r_o+\rho_i+\delta_i$, fold floor$)$")
                handles.append(Line2D([], [], ls=":", color="#c00000", label=label))
        # walls (§20): lines, closed ones filled; they do not move
        from matplotlib.patches import Polygon

        for wall in getattr(sc, "walls", ()):
            pts = np.array(wall.points, dtype=float)
            if wall.closed:
                ax.add_patch(Polygon(pts, closed=True, facecolor=OBSTACLE_COLOR, alpha=0.6,
                                     edgecolor=OBSTACLE_COLOR, lw=1.2, zorder=3))
            else:
                ax.plot(pts[:, 0], pts[:, 1], color=OBSTACLE_COLOR, lw=2.0, zorder=3,
                        solid_capstyle="butt")
        if getattr(sc, "walls", ()):
            handles.append(Line2D([], [], lw=2.0, color=OBSTACLE_COLOR, label="wall"))

        # the digraph: sender -> receiver; the leader's arrows start at s_r
        index = {r.name: i for i, r in enumerate(robots)}
        self.edges = []
        for u, v, _w in sc.edges:
            from_leader = u == sc.leader
            arrow = FancyArrowPatch((0, 0), (1, 1), arrowstyle="-|>", mutation_scale=9,
                                    lw=0.9, color="black" if from_leader else "0.45",
                                    alpha=0.8, zorder=5,
                                    shrinkA=4.0 if from_leader else
                                    max(self.radius[index[u]] * points_per_m, 3.0),
                                    shrinkB=max(self.radius[index[v]] * points_per_m, 3.0))
            ax.add_patch(arrow)
            self.edges.append((None if from_leader else index[u], index[v], arrow))
        handles += [Line2D([], [], color="black", lw=0.9, marker=">", ms=4,
                           label=r"leader $\to$ pinned"),
                    Line2D([], [], color="0.45", lw=0.9, marker=">", ms=4,
                           label=r"sender $\to$ receiver")]

        # robots: trail, body, heading mark, s_bar, target slot
        self.colors = [ROBOT_COLORS[i % len(ROBOT_COLORS)] for i in range(len(robots))]
        step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        self.trail_rows = max(2, int(round(trail / step)) + 1) if step > 0 else 2
        self.trail_stride = max(1, self.trail_rows // 150)
        self.trails, self.bodies, self.marks, self.sbars = [], [], [], []
        for i, r in enumerate(robots):
            c = matplotlib.colors.to_rgb(self.colors[i])
            lc = LineCollection([], linewidths=1.6, zorder=4)
            ax.add_collection(lc)
            self.trails.append((lc, c))
            if self.radius[i] > 0:
                body = Circle((X[i, 0], Y[i, 0]), self.radius[i], facecolor=(*c, 0.35),
                              edgecolor=c, lw=1.2, zorder=6)
                ax.add_patch(body)
            else:  # body_radius 0: a point, not a disc of some other radius
                (body,) = ax.plot([X[i, 0]], [Y[i, 0]], ls="none", marker="o", ms=4, color=c,
                                  zorder=6)
            self.bodies.append(body)
            (mark,) = ax.plot([], [], color=c, lw=1.8, solid_capstyle="round", zorder=7)
            self.marks.append(mark)
            if len(robots) <= 4:
                handles.append(Line2D([], [], ls="none", marker="o", ms=7, mfc=(*c, 0.35),
                                      mec=c, label=r.name))
        if len(robots) > 4:
            handles.append(Line2D([], [], ls="none", marker="o", ms=7, mfc=(0.5, 0.5, 0.5, 0.35),
                                  mec="0.3", label=f"{len(robots)} robots, one colour each"))
        if np.any(self.radius == 0):
            handles.append(Line2D([], [], ls="-", marker="o", ms=4, color="0.3",
                                  label="body_radius 0: a point robot and its heading"))
        (self.sbar_pts,) = ax.plot([], [], ls="none", marker=".", ms=4, color="black", zorder=8)
        self.slots = [ax.plot([], [], ls="none", marker="x", ms=6, mew=1.5, color=c,
                              zorder=8)[0] for c in self.colors]
        (self.leader_pt,) = ax.plot([], [], ls="none", marker="*", ms=11, color="gold",
                                    mec="black", mew=0.7, zorder=9)
        handles += [Line2D([], [], ls="none", marker="*", ms=10, color="gold", mec="black",
                           label="reference $s_r$"),
                    Line2D([], [], ls="none", marker="x", ms=6, color="#444444",
                           label="slot $s_r - q_i$"),
                    Line2D([], [], ls="none", marker=".", ms=5, color="black",
                           label=r"$\bar s_i$ (controlled)")]
        self.clock = ax.text(0.015, 0.975, "", transform=ax.transAxes, va="top", ha="left",
                             fontsize=10, family="monospace", zorder=10,
                             bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"))

        # the formation error panel: whole curves once, a moving cursor
        panel = fig.add_axes([0.765, 0.6, 0.215, 0.32])
        self.panel = panel
        errs = run_formation_errors(run)
        floor = 1e-4
        for i, r in enumerate(robots):
            panel.semilogy(t, np.maximum(errs[r.name], floor), color=self.colors[i], lw=0.9)
        bound = margin(max(r.omega1 for r in robots))  # the offset bound of (21)
        panel.axhline(bound, color="0.4", ls=":", lw=0.8)
        panel.set_title(r"$|s_i - s_r + q_i|$ (m)", fontsize=8)
        panel.tick_params(labelsize=7)
        panel.set_xlabel("t (s)", fontsize=7, labelpad=1)
        panel.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)
        legend = fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.70, 0.47),
                            fontsize=7, frameon=False, handlelength=1.6)
        self.legend_labels = tuple(h.get_label() for h in handles)  # what the legend says
        # The panel and the legend do not change but for the cursor: drawn once, kept as an
        # image (their text is most of a frame's drawing time), the cursor on a bare overlay.
        ax.set_visible(False)
        fig.canvas.draw()
        ax.set_visible(True)
        W, H = fig.canvas.get_width_height()
        x0 = int(0.69 * W)
        snapshot = np.asarray(fig.canvas.buffer_rgba())[:, x0:].copy()
        xlim = panel.get_xlim()
        panel.remove()
        legend.remove()
        fig.figimage(snapshot, xo=x0, yo=0, origin="upper", zorder=-1)  # under the view
        overlay = fig.add_axes(panel.get_position(), frameon=False)
        overlay.set_axis_off()
        overlay.set_xlim(*xlim)
        overlay.set_ylim(0.0, 1.0)
        self.cursor = overlay.axvline(t[0], color="black", lw=0.8)
        self.panel = overlay

    def update(self, k):
        """Move every artist to frame ``k`` (row ``rows[k]``); returns the artists."""
        j = int(self.rows[k])
        X, Y, TH = self.X[:, j], self.Y[:, j], self.TH[:, j]
        cx, cy = self.cx[j], self.cy[j]
        self.ax.set_xlim(cx - self.hx, cx + self.hx)
        self.ax.set_ylim(cy - self.hy, cy + self.hy)
        lo = max(0, j - self.trail_rows + 1)
        ramp = None
        for i, (lc, c) in enumerate(self.trails):
            xs = self.X[i, lo:j + 1:self.trail_stride]
            ys = self.Y[i, lo:j + 1:self.trail_stride]
            xs, ys = np.append(xs, X[i]), np.append(ys, Y[i])  # the trail reaches the robot
            pts = np.column_stack([xs, ys])
            segs = np.stack([pts[:-1], pts[1:]], axis=1)
            if ramp is None or ramp.size != len(segs):
                ramp = np.linspace(0.0, 0.9, len(segs)) if len(segs) else np.zeros(0)
            lc.set_segments(segs)
            lc.set_color([(*c, a) for a in ramp])
            if self.radius[i] > 0:
                self.bodies[i].center = (X[i], Y[i])
            else:
                self.bodies[i].set_data([X[i]], [Y[i]])
            R = self.glyph[i]
            self.marks[i].set_data([X[i], X[i] + R * math.cos(TH[i])],
                                   [Y[i], Y[i] + R * math.sin(TH[i])])
        srx, sry = self.srx[j], self.sry[j]
        for u, v, arrow in self.edges:
            start = (srx, sry) if u is None else (X[u], Y[u])
            arrow.set_positions(start, (X[v], Y[v]))
        for drawn, ox, oy in self.moving:  # a moving obstacle where it is (§18)
            for patch in drawn:
                patch.center = (ox[j], oy[j])
        self.sbar_pts.set_data(self.SX[:, j], self.SY[:, j])
        for i, slot in enumerate(self.slots):
            slot.set_data([srx - self.QX[i, j]], [sry - self.QY[i, j]])  # s_r - q_i(t), §21
        self.leader_pt.set_data([srx], [sry])
        self.clock.set_text(f"t = {self.t[j]:7.2f} s")
        self.cursor.set_xdata([self.t[j], self.t[j]])
        return self.artists()

    def artists(self):
        return ([lc for lc, _ in self.trails] + self.bodies + self.marks
                + [p for drawn, _, _ in self.moving for p in drawn]
                + [a for *_, a in self.edges]
                + self.slots + [self.sbar_pts, self.leader_pt, self.clock, self.cursor])


def animate(run, fps=20, speed=1.0, max_frames=400, **scene):
    """The animation of a run folder, as a ``matplotlib.animation.FuncAnimation``.

    Parameters
    ----------
    run : formation.run_folder.RunFolder or path
        A run folder (:func:`formation.run_folder.read_run` reads a path).
    fps : float
        Frames per second of the video.
    speed : float
        Simulated seconds per second of video; frames beyond ``max_frames``
        are thinned out evenly (:func:`frame_rows`).
    max_frames : int
        At most this many frames (>= 2).
    **scene
        ``figsize``, ``dpi``, ``trail``: see :class:`Scene`.

    Returns
    -------
    matplotlib.animation.FuncAnimation
        Its ``scene`` attribute is the :class:`Scene`. In a notebook, show it
        with ``IPython.display.HTML(anim.to_jshtml())``.

    Raises
    ------
    AnimationError
        fps or speed not > 0, max_frames < 2.
    graphs.scenario.ScenarioError
        The run folder is missing or incomplete.
    """
    from matplotlib.animation import FuncAnimation

    _check_options(fps, speed, max_frames)
    run = _as_run(run)
    s = Scene(run, rows=frame_rows(run.time, fps, speed, max_frames), **scene)
    anim = FuncAnimation(s.fig, s.update, frames=len(s.rows), interval=1000.0 / fps,
                         blit=False, repeat=True, cache_frame_data=False)
    anim.scene = s
    return anim


def draw_frame(run, t=None, **scene):
    """One frame, at the row nearest time ``t`` (default: the last), as a matplotlib Figure.

    The same view and scale as :func:`animate`.
    """
    run = _as_run(run)
    j = run.time.size - 1 if t is None else int(np.argmin(np.abs(run.time - t)))
    s = Scene(run, rows=[j], **scene)
    s.update(0)
    s.fig.scene = s
    return s.fig


def find_ffmpeg():
    """The ffmpeg to write .mp4 with: the one on PATH, else imageio-ffmpeg's; None if neither."""
    exe = shutil.which("ffmpeg")
    if exe:
        return exe
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the package is there without its binary
        return None


def save_animation(run, out=None, fps=20, speed=1.0, max_frames=400, **scene):
    """Write the animation of ``run`` to ``out`` (.gif or .mp4; default RUN_DIR/animation.gif).

    Every check runs before anything is written; the file appears whole or
    not at all (it is written beside ``out`` under a temporary name, then
    renamed).

    Returns
    -------
    (str, int)
        The file written and its number of frames.

    Raises
    ------
    AnimationError
        An unknown extension, fps or speed not > 0, max_frames < 2, no
        ffmpeg for an .mp4, an output folder that does not exist.
    graphs.scenario.ScenarioError
        The run folder is missing or incomplete.
    """
    _check_options(fps, speed, max_frames)
    run_path = run.path if hasattr(run, "path") else str(run)
    out = os.path.join(run_path, "animation.gif") if out is None else str(out)
    ext = os.path.splitext(out)[1].lower()
    if ext not in FORMATS:
        raise AnimationError(f"--out: {out}: unknown extension {ext or '(none)'!r}; "
                             f"use {' or '.join(FORMATS)}")
    run = _as_run(run)
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise AnimationError(f"--out: {out}: the folder {folder} does not exist")
    ffmpeg = None
    if ext == ".mp4":
        ffmpeg = find_ffmpeg()
        if ffmpeg is None:
            raise AnimationError(f"--out: {out}: no ffmpeg to write .mp4: {FFMPEG_HINT}")

    import matplotlib
    from matplotlib.animation import FFMpegWriter

    anim = animate(run, fps=fps, speed=speed, max_frames=max_frames, **scene)
    fd, tmp = tempfile.mkstemp(suffix=ext, prefix=".animation-", dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
    try:
        if ext == ".gif":
            anim.save(tmp, writer=_gif_writer(fps))
        else:
            with matplotlib.rc_context({"animation.ffmpeg_path": ffmpeg}):
                anim.save(tmp, writer=FFMpegWriter(fps=fps, extra_args=["-pix_fmt", "yuv420p"]))
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return out, len(anim.scene.rows)
