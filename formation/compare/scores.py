"""The metrics of one compare run, from its trajectory at the output step.

Every row of ``results.csv`` is computed here from the run's own
:class:`formation.baselines.Trajectory` (the positions, headings and wheel
speeds on the output grid, the reference s_r), so a reader can recompute it
from the run folder (``--keep-runs``: ``trajectory.csv`` holds the same
columns, and the slot of robot i is ``<leader>.x, <leader>.y`` less its
offset q_i in ``scenario.toml``). The collisions are the library's judge
(:func:`formation.metrics.collisions`, docs/departures.md §17), on the real
positions.

- tolerance of robot i: ``2 omega1_i + 0.05`` m (:func:`tolerance`);
- ``success``: the run completed, no collision, and every robot within its
  tolerance of its slot at the end;
- ``makespan``: the first output time after which every robot stays within
  its tolerance (NaN if some robot is outside at the end);
- ``path_length_ratio``: the sum over robots of the path length (the
  polyline through the output rows) over the sum of the start-to-end
  distances;
- ``min_separation``: ``min |s_i - s_j| - rho_i - rho_j`` over pairs and
  rows (:func:`formation.metrics.nearest_gaps`; below 0 is a contact);
- ``ldj``: the log dimensionless jerk of each robot's speed over
  [0, its arrival] (the whole run if it never arrives), the mean over robots
  (:func:`log_dimensionless_jerk`);
- ``deadlocks``: episodes during which a robot outside its tolerance moved
  less than ``DEADLOCK_SPEED * DEADLOCK_SECONDS`` (net) over the last
  ``DEADLOCK_SECONDS`` (:func:`stuck_episodes`; the constants of
  :mod:`formation.metrics`);
- ``wheel_effort``: the mean of ``(|w_r| + |w_l|)/2`` over robots and rows,
  and ``wheel_effort_last10`` over the last 10 % of the run (what holding
  the slot costs: the transverse law's omega1-motion at rest);
- ``compute_ms_per_step``: the loop's wall time per control step.
"""

import math

import numpy as np

from ..metrics import DEADLOCK_SECONDS, DEADLOCK_SPEED, collisions, nearest_gaps
from ..simulate import ResponseArrays
from ..baselines.loop import slots

__all__ = ["ROW_METRICS", "tolerance", "arrival_times", "path_length_ratio",
           "log_dimensionless_jerk", "stuck_episodes", "run_scores", "TOLERANCE_PAD"]

#: The tolerance of a robot beyond 2 omega1 (m).
TOLERANCE_PAD = 0.05
#: The metric columns of a row, in order.
ROW_METRICS = ("success", "collisions", "deadlocks", "makespan", "path_length_ratio",
               "min_separation", "ldj", "wheel_effort", "wheel_effort_last10",
               "compute_ms_per_step")


def tolerance(omega1):
    """``2 omega1 + 0.05``: how near its slot a robot counts as arrived (m).

    Examples
    --------
    >>> round(float(tolerance(0.1)), 12)
    0.25
    """
    return 2.0 * np.asarray(omega1, dtype=float) + TOLERANCE_PAD


def arrival_times(t, dist, tol):
    """Per robot, the first row time after which ``dist <= tol`` holds to the end (NaN if not
    at the end). ``dist`` (N, T), ``tol`` (N,).

    Examples
    --------
    >>> d = np.array([[3.0, 0.1, 0.5, 0.1, 0.1], [3.0, 2.0, 0.2, 0.1, 0.3]])
    >>> arrival_times(np.arange(5.0), d, np.array([0.25, 0.25])).tolist()
    [3.0, nan]
    """
    t = np.asarray(t, dtype=float)
    out_ = np.asarray(dist) > np.asarray(tol, dtype=float)[:, None]
    arrive = np.full(out_.shape[0], np.nan)
    for i, row in enumerate(out_):
        if row[-1]:
            continue
        bad = np.flatnonzero(row)
        arrive[i] = t[0] if bad.size == 0 else t[bad[-1] + 1]
    return arrive


def path_length_ratio(X, Y):
    """Sum of the path lengths over the sum of the start-to-end distances (NaN if the latter is 0).

    Examples
    --------
    >>> X = np.array([[0.0, 3.0, 3.0], [0.0, 0.0, 0.0]])
    >>> Y = np.array([[0.0, 0.0, 4.0], [0.0, 1.0, 0.0]])
    >>> path_length_ratio(X, Y)        # (3 + 4 + 1 + 1) / (5 + 0)
    1.8
    """
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    length = np.hypot(np.diff(X, axis=1), np.diff(Y, axis=1)).sum()
    direct = np.hypot(X[:, -1] - X[:, 0], Y[:, -1] - Y[:, 0]).sum()
    return float(length / direct) if direct > 0 else math.nan


def log_dimensionless_jerk(t, x, y):
    """LDLJ of a path's speed (Balasubramanian et al. 2012), from positions on a uniform grid.

    ``-ln((t_f - t_s)^3 / v_peak^2 * integral (d^2 v / dt^2)^2 dt)`` with v the
    speed: v from the positions' differences (at the midpoints of the rows),
    its second derivative from second differences, the integral by the
    midpoint rule. NaN with fewer than 4 rows or a path that never moves.
    Smoother movements give values nearer 0 (a minimum-jerk reach:
    ``-ln(204.8) = -5.32``).
    """
    t, x, y = (np.asarray(v, dtype=float) for v in (t, x, y))
    if t.size < 4:
        return math.nan
    dt = float(t[1] - t[0])
    v = np.hypot(np.diff(x), np.diff(y)) / dt
    peak = float(v.max())
    if not peak > 0:
        return math.nan
    jerk = np.diff(v, 2) / dt ** 2
    integral = float(np.sum(jerk ** 2) * dt)
    if not integral > 0:
        return math.nan
    return -math.log((t[-1] - t[0]) ** 3 / peak ** 2 * integral)


def stuck_episodes(t, X, Y, dist, tol, names):
    """Deadlocks judged from the trajectory: ``[{robot, t_start, t_end}]``.

    Robot i is stuck at row k when it is outside its tolerance and its net
    displacement over the last ``DEADLOCK_SECONDS`` is below
    ``DEADLOCK_SPEED * DEADLOCK_SECONDS``; an episode is a run of such rows,
    dated from the start of its first window.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return []
    lag = int(round(DEADLOCK_SECONDS / float(t[1] - t[0])))
    if lag < 1 or lag >= t.size:
        return []
    moved = np.hypot(X[:, lag:] - X[:, :-lag], Y[:, lag:] - Y[:, :-lag])
    stuck = (moved < DEADLOCK_SPEED * DEADLOCK_SECONDS) & (dist[:, lag:] > tol[:, None])
    out = []
    for i, row in enumerate(stuck):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            out.append({"robot": names[i], "t_start": float(t[a]), "t_end": float(t[b - 1 + lag])})
    return out


def _response(traj):
    """The trajectory as a response with ``<robot>_x``, ``<robot>_y`` outputs (for the judge:
    :class:`formation.simulate.ResponseArrays`, which imports no python-control)."""
    labels = [f"{n}_{s}" for s in ("x", "y") for n in traj.robots]
    return ResponseArrays(traj.time, np.vstack([traj.x, traj.y]), np.zeros((0, len(traj.time))),
                          labels, [], "", "compare")


def run_scores(traj, scenario):
    """The metrics of :data:`ROW_METRICS` and what they were judged from: ``(row, details)``.

    ``details`` holds the collisions and deadlocks (lists of episodes) and
    each robot's arrival time, for the run's ``metrics.json``.
    """
    names = list(traj.robots)
    gx, gy = slots(scenario, traj.ref_x, traj.ref_y, traj.time)  # q_i(t) of each row (§21)
    dist = np.hypot(traj.x - gx, traj.y - gy)
    tol = tolerance([r.omega1 for r in scenario.robots])
    t = traj.time
    arrive = arrival_times(t, dist, tol)
    hits = collisions(_response(traj), scenario)
    stuck = stuck_episodes(t, traj.x, traj.y, dist, tol, names)
    rho = np.array([r.body_radius for r in scenario.robots], dtype=float)
    gaps = nearest_gaps(traj.x, traj.y, rho) if len(names) > 1 else np.full((1, t.size), np.inf)
    ldj = []
    for i in range(len(names)):
        end = arrive[i] if np.isfinite(arrive[i]) else t[-1]
        keep = t <= end + 1e-9
        ldj.append(log_dimensionless_jerk(t[keep], traj.x[i, keep], traj.y[i, keep]))
    effort = 0.5 * (np.abs(traj.w_r) + np.abs(traj.w_l))
    late = t >= t[0] + 0.9 * (t[-1] - t[0])
    arrived = bool(np.all(dist[:, -1] <= tol))
    row = {
        "success": bool(traj.complete and not hits and arrived),
        "collisions": len(hits),
        "deadlocks": len(stuck),
        "makespan": float(np.max(arrive)) if np.all(np.isfinite(arrive)) else math.nan,
        "path_length_ratio": path_length_ratio(traj.x, traj.y),
        "min_separation": float(np.min(gaps)) if np.isfinite(gaps).any() else math.nan,
        "ldj": float(np.nanmean(ldj)) if np.isfinite(ldj).any() else math.nan,
        "wheel_effort": float(effort.mean()),
        "wheel_effort_last10": float(effort[:, late].mean()),
        "compute_ms_per_step": float(traj.compute_ms_per_step),
    }
    details = {"collisions": hits, "deadlocks": stuck,
               "arrival": {n: (None if not np.isfinite(a) else float(a))
                           for n, a in zip(names, arrive)},
               "final_distance_to_slot": {n: float(d) for n, d in zip(names, dist[:, -1])},
               "tolerance": {n: float(v) for n, v in zip(names, tol)}}
    return row, details
