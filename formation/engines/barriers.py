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
  the robots within ``4 |nu_nom,i| / alpha + clearance`` of it.

Both searches use a ``scipy.spatial.cKDTree``: the cost grows like N log N,
not N^2.

Examples
--------
>>> import numpy as np
>>> geo = BarrierGeometry(np.zeros((0, 2)), np.zeros(0), np.array([0.1, 0.1]),
...                       np.array([0.1, 0.1]), alpha=10.0, sensing_range=5.0)
>>> s = np.array([0.0, 1.0]), np.array([0.0, 0.0])
>>> ax, ay, b, hmin = geo.rows(*s, *s, nu_x=np.array([2.0, 0.0]), nu_y=np.zeros(2))

h = 1 - 2 (0.1 + sqrt(2) 0.1) and b = -(alpha/2) h:

>>> ax.shape, float(ax[0, 0]), round(float(b[0, 0]), 6), hmin.round(6).tolist()
((2, 1), -1.0, -2.585786, [0.517157, inf])
"""

import numpy as np
from scipy.spatial import cKDTree

from blocks.safety import (barrier_pad, filter_velocity, obstacle_barriers, obstacle_clearance,
                           pack_constraints, robot_barriers)
from graphs.builder import barrier_floors

__all__ = ["BarrierGeometry", "geometry", "array_filter"]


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
        Robots farther apart ignore each other (inf: unlimited).
    """

    def __init__(self, centers, inner_radius, body_radius, omega1, alpha, sensing_range,
                 floor=None):
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 2)
        self.r_o = np.asarray(inner_radius, dtype=float).reshape(-1)
        self.floor = (np.zeros_like(self.r_o) if floor is None
                      else np.asarray(floor, dtype=float).reshape(-1))
        self.pad = barrier_pad(np.asarray(body_radius, dtype=float), np.asarray(omega1, dtype=float))
        self.alpha = float(alpha)
        self.sensing_range = float(sensing_range)
        self._obstacles = cKDTree(self.centers) if len(self.centers) else None
        # the largest clearance any robot can have from an obstacle's centre, less its pad
        self._r_o_max = (float(np.maximum(self.r_o, self.floor).max()) if self.r_o.size
                         else 0.0)
        self._pad_max = float(self.pad.max()) if self.pad.size else 0.0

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

    def rows(self, sx, sy, hx, hy, nu_x=None, nu_y=None):
        """Constraint rows ``(ax, ay, b, h_min)``, each robot's rows padded to a common width.

        ``sx, sy`` are the robots' own s_bar (N,), ``hx, hy`` the s_bar they
        hear from each other (delayed in sampled time; the same arrays
        otherwise). With ``nu_x, nu_y`` (nu_nom) the rows that cannot be
        active are left out (module docstring).
        """
        sx, sy, hx, hy = (np.asarray(v, dtype=float) for v in (sx, sy, hx, hy))
        n = sx.size
        speed = (np.full(n, np.inf) if nu_x is None else
                 np.hypot(np.asarray(nu_x, dtype=float), np.asarray(nu_y, dtype=float)))
        reach = 2.0 * speed / self.alpha  # beyond this h, a row cannot be active
        cols = []  # (i, ax, ay, b, h) of every kept row
        if self._obstacles is not None:
            near = self._obstacles.query_ball_point(np.column_stack([sx, sy]),
                                                    reach + self._r_o_max + self.pad)
            i = np.repeat(np.arange(n), [len(v) for v in near])
            k = np.fromiter((v for lst in near for v in lst), dtype=np.intp, count=i.size)
            if i.size:
                ax, ay, b, h = obstacle_barriers(sx[i], sy[i], self.centers[k, 0],
                                                 self.centers[k, 1],
                                                 obstacle_clearance(self.r_o[k], self.pad[i],
                                                                    self.floor[k]), self.alpha)
                cols.append((i, ax, ay, b, h))
        i, j = self._pairs(sx, sy, hx, hy, 2.0 * reach + 2.0 * self._pad_max)
        if i.size:
            ax, ay, b, h = robot_barriers(sx[i], sy[i], hx[j], hy[j], self.pad[i] + self.pad[j],
                                          self.alpha)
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
                           floor=np.array(barrier_floors(scenario), dtype=float))


def array_filter(geo, sx, sy, hx, hy):
    """The law's ``safety`` hook for all robots at once: (N,) or (N, K) points.

    ``sx, sy`` are the robots' own s_bar, ``hx, hy`` what they hear of each
    other's. Each column of an (N, K) batch is filtered on its own.
    """
    def safe(nu_x, nu_y):
        if np.ndim(sx) == 1:
            ax, ay, b, _ = geo.rows(sx, sy, hx, hy, nu_x, nu_y)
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
