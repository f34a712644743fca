"""Which barriers each robot enforces: the safety filter's constraint rows for N robots.

The rows themselves are :func:`blocks.safety.obstacle_barriers` and
:func:`blocks.safety.robot_barriers` (docs/departures.md §16). This module
only decides which pairs enter each robot's QP, without ever looking at all
pairs:

- robots farther apart than ``sensing_range`` ignore each other;
- a row that cannot be active is left out, exactly: the QP's solution obeys
  ``|nu - nu_nom| <= |nu_nom|`` (nu = 0 is feasible while every h >= 0),
  so ``|nu| <= 2 |nu_nom|`` and a unit-normal row ``a . nu >= -g h`` with
  ``g h > 2 |nu_nom|`` holds strictly for every candidate. Robot i therefore
  needs only the obstacles within ``2 |nu_nom,i| / alpha + clearance`` and
  the robots within ``4 |nu_nom,i| / alpha + clearance`` of it, and the
  wall segments (§20) within ``2 |nu_nom,i| / alpha + pad_i`` (and within
  ``sensing_range``) of it.

Every search uses a ``scipy.spatial.cKDTree``: the cost grows like N log N,
not N^2. Wall segments are found through :class:`WallIndex` (a kd-tree over
pieces of the segments), never by looking at every segment for every robot.

Examples
--------
>>> geo = BarrierGeometry(np.zeros((0, 2)), np.zeros(0), np.array([0.1, 0.1]),
...                       np.array([0.1, 0.1]), alpha=10.0, sensing_range=5.0)
>>> s = np.array([0.0, 1.0]), np.array([0.0, 0.0])
>>> ax, ay, b, hmin = geo.rows(*s, *s, nu_x=np.array([2.0, 0.0]), nu_y=np.zeros(2))

h = 1 - 2 (0.1 + sqrt(2) 0.1) and b = -(alpha/2) h:

>>> ax.shape, float(ax[0, 0]), round(float(b[0, 0]), 6), hmin.round(6).tolist()
((2, 1), -1.0, -2.585786, [0.517157, inf])
"""

import copy

import numpy as np
from scipy.spatial import cKDTree

from blocks.barriers import barrier_broken
from blocks.safety import (barrier_pad, filter_velocity, obstacle_barriers, obstacle_clearance,
                           pack_constraints, robot_barriers, segment_distance, wall_barriers)
from graphs.builder import barrier_floors, wall_segments

__all__ = ["BarrierGeometry", "WallIndex", "geometry", "array_filter", "applied_broken"]


class WallIndex:
    """A spatial index of wall segments: which segments lie within a distance of a point.

    Each segment is cut into pieces no longer than the median segment's
    length, and a ``cKDTree`` holds the pieces' midpoints. A segment within
    ``r`` of a point has a piece whose midpoint is within ``r + half`` of it
    (``half`` the longest piece's half-length), so a ball query of that
    radius followed by the exact distance (:func:`blocks.safety.segment_distance`)
    finds every such segment and no other: O(log E + hits) per point, and a
    few long segments among many short ones do not widen every query.

    Parameters
    ----------
    segments : array of shape (E, 4)
        ``(ax, ay, bx, by)`` per segment, none of length 0.

    Examples
    --------
    >>> idx = WallIndex(np.array([[0.0, 0.0, 10.0, 0.0], [0.0, 5.0, 1.0, 5.0]]))
    >>> i, k, d = idx.near(np.array([3.0, 0.5]), np.array([1.0, 4.0]), np.array([2.0, 1.5]))
    >>> i.tolist(), k.tolist(), d.tolist()
    ([0, 1], [0, 1], [1.0, 1.0])
    >>> d, k = idx.nearest(np.array([3.0, 0.5, 40.0]), np.array([1.0, 4.0, 3.0]))
    >>> d.round(6).tolist(), k.tolist()
    ([1.0, 1.0, 30.149627], [0, 1, 0])
    """

    def __init__(self, segments):
        seg = np.asarray(segments, dtype=float).reshape(-1, 4)
        self.segments = seg
        ax, ay, bx, by = seg.T
        length = np.hypot(bx - ax, by - ay)
        cell = float(np.median(length)) if seg.size else 1.0
        pieces = np.maximum(1, np.ceil(length / max(cell, 1e-12))).astype(np.intp)
        owner = np.repeat(np.arange(len(seg)), pieces)
        frac = (np.arange(owner.size) - np.repeat(np.cumsum(pieces) - pieces, pieces) + 0.5) \
            / pieces[owner]
        mids = np.column_stack([ax[owner] + frac * (bx - ax)[owner],
                                ay[owner] + frac * (by - ay)[owner]])
        self._owner = owner
        self._half = float((0.5 * length / pieces).max()) if seg.size else 0.0
        self._tree = cKDTree(mids) if seg.size else None
        lo, hi = (seg.reshape(-1, 2).min(axis=0), seg.reshape(-1, 2).max(axis=0)) if seg.size \
            else (np.zeros(2), np.zeros(2))
        self._center, self._diag = 0.5 * (lo + hi), 0.5 * float(np.hypot(*(hi - lo)))

    def __len__(self):
        return len(self.segments)

    def near(self, px, py, radius):
        """``(i, k, d)``: every point i and segment k at distance ``d <= radius[i]``.

        Sorted by i, then k. Points that are not finite find nothing; an
        infinite radius finds every segment.
        """
        px, py = np.asarray(px, dtype=float).reshape(-1), np.asarray(py, dtype=float).reshape(-1)
        radius = np.broadcast_to(np.asarray(radius, dtype=float), px.shape)
        none = (np.zeros(0, dtype=np.intp),) * 2 + (np.zeros(0),)
        ok = np.isfinite(px) & np.isfinite(py) & (radius >= 0.0)
        if self._tree is None or not ok.any():
            return none
        idx = np.flatnonzero(ok)
        # beyond the farthest segment end every segment is in: a finite radius for the tree
        far = np.hypot(px[idx] - self._center[0], py[idx] - self._center[1]) + self._diag
        r = np.minimum(radius[idx], far) + self._half
        lists = self._tree.query_ball_point(np.column_stack([px[idx], py[idx]]), r)
        i = np.repeat(idx, [len(v) for v in lists])
        piece = np.fromiter((v for lst in lists for v in lst), dtype=np.intp, count=i.size)
        E = len(self.segments)
        code = np.unique(i.astype(np.int64) * E + self._owner[piece])
        i, k = (code // E).astype(np.intp), (code % E).astype(np.intp)
        ax, ay, bx, by = self.segments[k].T
        d = segment_distance(px[i], py[i], ax, ay, bx, by)
        keep = d <= radius[i]
        return i[keep], k[keep], d[keep]

    def nearest(self, px, py):
        """``(distance, k)``: each point's nearest segment (inf, -1 when none or not finite).

        The segments of the few nearest pieces give a candidate D (the least
        exact distance among them). Every other segment is at least the
        farthest of those pieces' midpoint distance less ``half`` away; where
        that bound does not exceed D, a :meth:`near` query of radius D decides
        (ties included: the smallest k wins). Points are taken in chunks, so
        memory stays bounded for N x T positions.
        """
        px, py = np.asarray(px, dtype=float).reshape(-1), np.asarray(py, dtype=float).reshape(-1)
        dist = np.full(px.size, np.inf)
        which = np.full(px.size, -1, dtype=np.intp)
        if self._tree is None:
            return dist, which
        for lo in range(0, px.size, _NEAREST_CHUNK):
            sl = slice(lo, lo + _NEAREST_CHUNK)
            dist[sl], which[sl] = self._nearest(px[sl], py[sl])
        return dist, which

    def _nearest(self, px, py):
        dist = np.full(px.size, np.inf)
        which = np.full(px.size, -1, dtype=np.intp)
        ok = np.flatnonzero(np.isfinite(px) & np.isfinite(py))
        if ok.size == 0:
            return dist, which
        m = min(8, self._tree.n)
        dk, pk = self._tree.query(np.column_stack([px[ok], py[ok]]), k=m)
        dk, pk = dk.reshape(ok.size, m), pk.reshape(ok.size, m)
        k = self._owner[pk]
        ax, ay, bx, by = (self.segments[k, c] for c in range(4))
        d = segment_distance(px[ok, None], py[ok, None], ax, ay, bx, by)
        best = _argmin_ties(d, k)  # smallest d, then smallest k
        rows = np.arange(ok.size)
        dist[ok], which[ok] = d[rows, best], k[rows, best]
        unsure = ok[dk[:, -1] - self._half <= dist[ok]] if m < self._tree.n else ok[:0]
        if unsure.size:
            i, kk, dd = self.near(px[unsure], py[unsure], dist[unsure])
            order = np.lexsort((kk, dd, i))
            i, kk, dd = i[order], kk[order], dd[order]
            first = np.flatnonzero(np.concatenate([[True], i[1:] != i[:-1]]))
            dist[unsure[i[first]]], which[unsure[i[first]]] = dd[first], kk[first]
        return dist, which


#: Points per pass of :meth:`WallIndex.nearest`.
_NEAREST_CHUNK = 100_000


def _argmin_ties(d, k):
    """Per row, the column of the smallest ``d``, the smallest ``k`` among equal ``d``."""
    low = d == d.min(axis=1, keepdims=True)
    return np.argmin(np.where(low, k, np.iinfo(np.intp).max), axis=1)


class BarrierGeometry:
    """The fixed part of every robot's barriers: obstacles, radii, margins, alpha, range.

    Parameters
    ----------
    centers, inner_radius : arrays of shape (K, 2) and (K,)
        The obstacles (their inner radius r_o).
    body_radius, omega1 : arrays of shape (N,)
        rho_i and omega1_i of each robot: its pad is
        :func:`blocks.safety.barrier_pad` ``= rho_i + sqrt(2) omega1_i``.
    alpha : float
        The class-K gain (1/s).
    sensing_range : float
        Robots farther apart ignore each other (inf: unlimited); a robot
        ignores the wall segments farther than this from its s_bar.
    walls : array of shape (E, 4), optional
        Wall segments ``(ax, ay, bx, by)`` (§20), barriers with the robot's
        pad for clearance.
    """

    def __init__(self, centers, inner_radius, body_radius, omega1, alpha, sensing_range,
                 floor=None, walls=None):
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 2)
        self.r_o = np.asarray(inner_radius, dtype=float).reshape(-1)
        self.floor = (np.zeros_like(self.r_o) if floor is None
                      else np.asarray(floor, dtype=float).reshape(-1))
        self.pad = barrier_pad(np.asarray(body_radius, dtype=float), np.asarray(omega1, dtype=float))
        self.alpha = float(alpha)
        self.sensing_range = float(sensing_range)
        #: The cKDTree of the centres (None without obstacles); :meth:`at` rebuilds it.
        self.obstacle_tree = cKDTree(self.centers) if len(self.centers) else None
        # the largest clearance any robot can have from an obstacle's centre, less its pad
        self._r_o_max = (float(np.maximum(self.r_o, self.floor).max()) if self.r_o.size
                         else 0.0)
        self._pad_max = float(self.pad.max()) if self.pad.size else 0.0
        self.walls = WallIndex(np.zeros((0, 4)) if walls is None else walls)
        #: The centres' velocities (K, 2) at this geometry's time, or None (still, §19).
        self.velocities = None

    def at(self, obstacles):
        """This geometry with the centres and velocities of ``obstacles`` at one time (§19).

        ``obstacles`` is :meth:`blocks.obstacle_field.Obstacles.at` of the
        scenario's set (in the scenario's order); a still set returns ``self``.
        """
        if obstacles.velocities is None:
            return self
        geo = copy.copy(self)
        geo.centers = np.asarray(obstacles.centers, dtype=float)
        geo.velocities = np.asarray(obstacles.velocities, dtype=float)
        geo.obstacle_tree = cKDTree(geo.centers) if len(geo.centers) else None
        return geo

    def _wall_rows(self, sx, sy, radius):
        """``(i, ax, ay, b, h)`` of every segment within ``min(radius, sensing_range)``."""
        i, k, _ = self.walls.near(sx, sy, np.minimum(radius, self.sensing_range))
        seg = self.walls.segments[k]
        ax, ay, b, h = wall_barriers(sx[i], sy[i], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3],
                                     self.pad[i], self.alpha)
        return i, ax, ay, b, h

    def margins(self, sx, sy, hx, hy):
        """The smallest barrier value h per robot over every obstacle and every robot in range."""
        n = np.size(sx)
        out = np.full(n, np.inf)
        if len(self.centers):
            _, _, _, h = obstacle_barriers(np.asarray(sx)[:, None], np.asarray(sy)[:, None],
                                           self.centers[:, 0], self.centers[:, 1],
                                           obstacle_clearance(self.r_o, self.pad[:, None],
                                                              self.floor), self.alpha)
            out = np.minimum(out, h.min(axis=1))
        i, j = self._pairs(sx, sy, hx, hy, np.full(n, self.sensing_range))
        if i.size:
            _, _, _, h = robot_barriers(sx[i], sy[i], hx[j], hy[j], self.pad[i] + self.pad[j],
                                        self.alpha)
            np.minimum.at(out, i, h)
        if len(self.walls):
            d, _ = self.walls.nearest(sx, sy)
            out = np.minimum(out, np.where(d <= self.sensing_range, d - self.pad, np.inf))
        return out

    def _pairs(self, sx, sy, hx, hy, radius):
        """(i, j) index arrays: robot i sees robot j (as heard) within ``radius[i]``."""
        pts = np.column_stack([sx, sy])
        tree = cKDTree(np.column_stack([hx, hy]))
        lists = tree.query_ball_point(pts, np.minimum(radius, self.sensing_range))
        i = np.repeat(np.arange(len(lists)), [len(v) for v in lists])
        j = np.fromiter((v for lst in lists for v in lst), dtype=np.intp, count=i.size)
        keep = i != j
        return i[keep], j[keep]

    def _edge_pairs(self, i, j, ox, oy, sx, sy, radius, received):
        """The robot pairs with a radio (§23): ``(i, j, ox, oy)``, sorted by i, then j.

        A pair (i, j) that is a radio edge i <- j takes robot j's s_bar as
        robot i received it on that edge (``received``: ``(recv, send, ex,
        ey)``), found by its distance to that value within ``radius`` and the
        sensing range, as :meth:`_pairs` finds the others by the value heard;
        the pairs without an edge keep theirs. Sorted as :meth:`_pairs`
        returns them, so that with every packet delivered the rows are those
        of the run without a radio.
        """
        recv, send, ex, ey = received
        recv, send = np.asarray(recv, dtype=np.intp), np.asarray(send, dtype=np.intp)
        ex, ey = np.asarray(ex, dtype=float), np.asarray(ey, dtype=float)
        n = np.size(sx)
        other = ~np.isin(i.astype(np.int64) * n + j, recv.astype(np.int64) * n + send)
        d = np.hypot(sx[recv] - ex, sy[recv] - ey)
        near = d <= np.minimum(np.broadcast_to(radius, (n,))[recv], self.sensing_range)
        i = np.concatenate([i[other], recv[near]])
        j = np.concatenate([j[other], send[near]])
        ox, oy = np.concatenate([ox[other], ex[near]]), np.concatenate([oy[other], ey[near]])
        order = np.lexsort((j, i))
        return i[order], j[order], ox[order], oy[order]

    def rows(self, sx, sy, hx, hy, nu_x=None, nu_y=None, received=None):
        """Constraint rows ``(ax, ay, b, h_min)``, each robot's rows padded to a common width.

        ``sx, sy`` are the robots' own s_bar (N,), ``hx, hy`` the s_bar they
        hear from each other (delayed in sampled time; the same arrays
        otherwise). With ``nu_x, nu_y`` (nu_nom) the rows that cannot be
        active are left out (module docstring). ``received`` (a lossy radio,
        docs/departures.md §23): ``(recv, send, ex, ey)``, per radio edge
        recv <- send the s_bar_send that robot recv last received on it; the
        pair row of a receiver and its neighbour then uses that value
        (:meth:`_edge_pairs`), every other pair ``hx, hy``.
        """
        sx, sy, hx, hy = (np.asarray(v, dtype=float) for v in (sx, sy, hx, hy))
        n = sx.size
        speed = (np.full(n, np.inf) if nu_x is None else
                 np.hypot(np.asarray(nu_x, dtype=float), np.asarray(nu_y, dtype=float)))
        reach = 2.0 * speed / self.alpha  # beyond this h, a row cannot be active
        cols = []  # (i, ax, ay, b, h) of every kept row
        if self.obstacle_tree is not None:
            v = self.velocities  # §19: a row binds while alpha h < |nu_nom| + |c_dot|
            run = 0.0 if v is None else float(np.hypot(v[:, 0], v[:, 1]).max()) / self.alpha
            near = self.obstacle_tree.query_ball_point(np.column_stack([sx, sy]),
                                                    reach + run + self._r_o_max + self.pad)
            i = np.repeat(np.arange(n), [len(v) for v in near])
            k = np.fromiter((v for lst in near for v in lst), dtype=np.intp, count=i.size)
            if i.size:
                moving = {} if v is None else {"cdot_x": v[k, 0], "cdot_y": v[k, 1]}
                ax, ay, b, h = obstacle_barriers(sx[i], sy[i], self.centers[k, 0],
                                                 self.centers[k, 1],
                                                 obstacle_clearance(self.r_o[k], self.pad[i],
                                                                    self.floor[k]), self.alpha,
                                                 **moving)
                cols.append((i, ax, ay, b, h))
        radius = 2.0 * reach + 2.0 * self._pad_max
        i, j = self._pairs(sx, sy, hx, hy, radius)
        ox, oy = hx[j], hy[j]  # the other robot's s_bar as robot i knows it
        if received is not None:
            i, j, ox, oy = self._edge_pairs(i, j, ox, oy, sx, sy, radius, received)
        if i.size:
            ax, ay, b, h = robot_barriers(sx[i], sy[i], ox, oy, self.pad[i] + self.pad[j],
                                          self.alpha)
            cols.append((i, ax, ay, b, h))
        if len(self.walls):
            i, ax, ay, b, h = self._wall_rows(sx, sy, reach + self.pad)
            if i.size:
                cols.append((i, ax, ay, b, h))
        if not cols:
            empty = np.zeros((n, 0))
            return empty, empty, empty, np.full(n, np.inf)
        i, ax, ay, b, h = (np.concatenate(v) for v in zip(*cols))
        counts = np.bincount(i, minlength=n)
        width = int(counts.max())
        order = np.argsort(i, kind="stable")
        slot = np.arange(i.size) - np.repeat(np.cumsum(counts) - counts, counts)
        grid = [np.zeros((n, width)) for _ in range(3)] + [np.full((n, width), np.inf)]
        keep = np.zeros((n, width), dtype=bool)
        for g, v in zip(grid, (ax, ay, b, h)):
            g[i[order], slot] = v[order]
        keep[i[order], slot] = True
        ax, ay, b, _ = pack_constraints(*grid, keep, width)
        hmin = np.where(keep, grid[3], np.inf).min(axis=1)
        return ax, ay, b, hmin


def geometry(scenario, robots):
    """The :class:`BarrierGeometry` of a scenario with the CBF on, else None.

    ``robots`` are the RobotSpecs in engine order. Every obstacle is a
    barrier (its inner radius r_o), whether or not the field acts.
    """
    safety = getattr(scenario, "safety", None)
    if safety is None or not safety.cbf:
        return None
    obs = scenario.obstacles
    return BarrierGeometry(np.array([o.center for o in obs], dtype=float).reshape(-1, 2),
                           np.array([o.inner_radius for o in obs], dtype=float),
                           np.array([r.body_radius for r in robots], dtype=float),
                           np.array([r.omega1 for r in robots], dtype=float),
                           safety.alpha, safety.sensing_range,
                           floor=np.array(barrier_floors(scenario), dtype=float),
                           walls=wall_segments(scenario))


def array_filter(geo, sx, sy, hx, hy, received=None, keep=None):
    """The law's ``safety`` hook for all robots at once: (N,) or (N, K) points.

    ``sx, sy`` are the robots' own s_bar, ``hx, hy`` what they hear of each
    other's. Each column of an (N, K) batch is filtered on its own.
    ``received``: a lossy radio's s_bar per edge (:meth:`BarrierGeometry.rows`,
    (N,) points only). With ``keep`` (a dict) the hook of (N,) points leaves
    there the rows it built, ``keep["rows"] = (ax, ay, b)``, the nominal
    ``keep["nu_nom"] = (nu_x, nu_y)`` they were pruned for and
    ``keep["received"]``, for :func:`applied_broken`.
    """
    def safe(nu_x, nu_y):
        if np.ndim(sx) == 1:
            ax, ay, b, _ = geo.rows(sx, sy, hx, hy, nu_x, nu_y, received)
            if keep is not None:
                keep.update(rows=(ax, ay, b), nu_nom=(nu_x, nu_y), received=received)
            ux, uy, active, _ = filter_velocity(np.asarray(nu_x, dtype=float),
                                                np.asarray(nu_y, dtype=float), ax, ay, b)
            return ux, uy, active.astype(float)
        cols = [safe_col(k, nu_x, nu_y) for k in range(np.shape(sx)[1])]
        return tuple(np.stack(v, axis=1) for v in zip(*cols))

    def safe_col(k, nu_x, nu_y):
        ax, ay, b, _ = geo.rows(sx[:, k], sy[:, k], hx[:, k], hy[:, k], nu_x[:, k], nu_y[:, k])
        ux, uy, active, _ = filter_velocity(np.ascontiguousarray(nu_x[:, k]),
                                            np.ascontiguousarray(nu_y[:, k]), ax, ay, b)
        return ux, uy, active.astype(float)

    return safe


def applied_broken(geo, kept, sx, sy, hx, hy, nu_x, nu_y):
    """Which robots' applied ``nu`` (N,) breaks a barrier row (§19), from the filter's rows.

    ``kept`` is what :func:`array_filter` left in its ``keep`` dict at the same
    points. Its rows were pruned for nu_nom (module docstring), and they hold
    every row a velocity no longer than ``2 |nu_nom|`` can break: an obstacle's
    row ``n . nu >= -alpha h + n . c_dot`` breaks only while ``alpha h < |nu| +
    |c_dot|``, a neighbour's (``-(alpha/2) h``) while ``alpha h < 2 |nu|``, a
    wall's while ``alpha h < |nu|``, all within the pruning's reach for such a
    nu. So the rows are not queried a second time, unless some robot's applied
    nu is longer (nu = 0 infeasible against an approaching obstacle) or not
    finite: then they are queried again for that nu (with the same ``received``),
    exactly as :meth:`BarrierGeometry.rows` prunes them.
    """
    ax, ay, b = kept["rows"]
    nom_x, nom_y = kept["nu_nom"]
    longer = ~(np.hypot(nu_x, nu_y) <= 2.0 * np.hypot(nom_x, nom_y))
    if longer.any():
        ax, ay, b, _ = geo.rows(sx, sy, hx, hy, nu_x, nu_y, kept.get("received"))
    return barrier_broken(nu_x, nu_y, ax, ay, b)
