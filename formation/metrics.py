"""What a run is judged by: formation errors, clearances, wheel speeds.

All errors here are of the *actual* robot position ``s_i`` (not the
transformed point), ``|s_i - s_r + q_i|`` (docs/departures.md §9 for the
paper's measured values), with the offset of that time where it changes
(q_i(t), docs/departures.md §21: :func:`offset_paths`). Theorem 1 drives the *transformed* point's error to
zero; the robot itself stays within ``offset_bound = sqrt(2) omega1`` of its
transformed point ((21): ``|s - s_bar| <= sqrt(2) omega1``), so its error
settles at an offset of that order, not below it.

Scale: nothing here looks at all pairs of robots. Each robot's nearest robot,
its smallest body gap and the contacts between robots come from a
``scipy.spatial.cKDTree`` built at every output time (O(N log N) per row);
the table of every pair's distance is an option for small N
(:func:`pairwise_distances`, ``run_metrics(..., pairwise=True)``,
``formation-sim run --pairwise-distances``). Per obstacle the cost is O(N)
per row (K obstacles: O(N K)).
"""

import math

import numpy as np

from scipy.spatial import cKDTree

from blocks.safety import (in_contact, inside_polygon, margin, obstacle_gap, obstacle_reach,
                           segments_cross)
from blocks.transformer import transverse_point
from graphs.builder import wall_of_segment, wall_segments

from .engines.barriers import WallIndex, geometry

__all__ = ["formation_error", "formation_errors", "run_formation_errors", "offset_paths",
           "run_lyapunov",
           "collisions", "deadlocks", "held_windows", "deadlock_allowance", "nearest_robots", "nearest_gaps", "pairwise_distances", "run_metrics", "trajectory_columns",
           "PAIRWISE_MAX_ROBOTS", "network_metrics", "silence_message", "RadioSilenceWarning", "RADIO_SILENCE_SECONDS"]

#: A robot that heard none of its neighbours this long (s) is warned about (§23).
RADIO_SILENCE_SECONDS = 2.0


class RadioSilenceWarning(UserWarning):
    """A robot heard none of its neighbours for :data:`RADIO_SILENCE_SECONDS` or more (§23)."""

#: A robot is deadlocked while the filter leaves it less than this share of its
#: nominal speed, that speed is above DEADLOCK_SPEED (m/s), for DEADLOCK_SECONDS.
DEADLOCK_SHARE, DEADLOCK_SPEED, DEADLOCK_SECONDS = 0.01, 0.05, 2.0
#: With pose noise (:func:`held_windows`): the filter active for this share of a window,
#: and the noise's allowance this many of its standard deviations (:func:`deadlock_allowance`).
DEADLOCK_ACTIVE, DEADLOCK_NOISE_SIGMAS = 0.9, 4.0


#: Up to this many robots the robot-pair metrics (:func:`nearest_robots`, :func:`nearest_gaps`,
#: the robot-robot contacts of :func:`collisions`) take every pair at every output time at
#: once, on arrays of pairs x times, instead of a ``cKDTree`` per time: with a few robots the
#: tree costs more than the pairs (53 ms of the 54 ms of run_metrics for the paper's 2 robots
#: over 2,001 rows). The numbers are the tree's (the same distance formula).
DENSE_MAX_ROBOTS = 16
_DENSE_BLOCK = 1 << 18  # pairs x times per block of the dense path

#: ``run_metrics(..., pairwise=True)`` (``formation-sim run --pairwise-distances``) writes
#: every robot's minimum distance to every other robot, N^2 numbers: only up to this N.
PAIRWISE_MAX_ROBOTS = 500


class _Signals:
    """A response's outputs by label: one index built once (``list.index`` per label is O(N))."""

    def __init__(self, resp):
        self.Y = np.asarray(resp.outputs)
        self.time = resp.time
        self.row = {label: k for k, label in enumerate(resp.output_labels)}

    def __call__(self, label):
        return self.Y[self.row[label]]

    def stack(self, names, signal):
        """``(N, T)``: ``<name>_<signal>`` of each name, one row per robot."""
        return self.Y[[self.row[f"{n}_{signal}"] for n in names]].reshape(len(names), -1)


def formation_errors(response, scenario):
    """``{robot: |s_i - s_r + q_i(t)|}`` over the response's time grid (:func:`offset_paths`).

    Examples
    --------
    >>> from graphs.builder import build_formation
    >>> from formation.simulate import simulate
    >>> sys = build_formation()
    >>> res = simulate(sys, 1.0, output_step=0.5)
    >>> err = formation_errors(res.response, sys.formation.scenario)
    >>> sorted(err), err["r1"].shape
    (['r1', 'r2'], (3,))
    """
    sig = response if isinstance(response, _Signals) else _Signals(response)
    srx, sry = sig("ref_sr_x"), sig("ref_sr_y")
    qx, qy = offset_paths(scenario, sig.time)
    return {r.name: formation_error(sig(f"{r.name}_x"), sig(f"{r.name}_y"), srx, sry,
                                    (qx[i], qy[i])) for i, r in enumerate(scenario.robots)}


def formation_error(x, y, sr_x, sr_y, offset):
    """``|s_i - s_r + q_i|``: robot i's formation error from its position and the reference.

    Examples
    --------
    >>> float(formation_error(np.array([4.0]), np.array([1.0]), 0.0, 0.0, (-1.0, 3.0))[0])
    5.0
    """
    return np.hypot(np.asarray(x) - sr_x + offset[0], np.asarray(y) - sr_y + offset[1])


def run_formation_errors(run):
    """``{robot: |s_i - s_r + q_i(t)|}`` of a run folder (:func:`formation.run_folder.read_run`)."""
    srx, sry = run.column(run.leader, "x"), run.column(run.leader, "y")
    qx, qy = offset_paths(run.scenario, run.time)
    return {r.name: formation_error(run.column(r.name, "x"), run.column(r.name, "y"), srx, sry,
                                    (qx[i], qy[i])) for i, r in enumerate(run.scenario.robots)}


def offset_paths(scenario, t):
    """Each robot's offset over the times ``t``: ``(q_x, q_y)``, one entry per robot each.

    A constant offset is its two floats (the numbers of the file, as always);
    one that changes (an expression in t or a reshape, docs/departures.md §21)
    an array q_i(t) of shape (T,), from :meth:`graphs.scenario.Scenario.offset_set`.
    The formation error, the figures, the animation's slots and the bag's
    targets are judged against the offset of that time.

    Examples
    --------
    >>> from graphs.scenario import default_scenario
    >>> offset_paths(default_scenario(), [0.0, 1.0])
    ([2.0, 3.0], [3.0, -5.0])
    """
    if not getattr(scenario, "changing_offsets", False):
        return [r.offset[0] for r in scenario.robots], [r.offset[1] for r in scenario.robots]
    offs = scenario.offset_set()
    qx, qy = offs.paths(t)
    keep = [offs.changes(i) for i in range(len(offs))]
    return ([q if c else r.offset[0] for q, c, r in zip(qx, keep, scenario.robots)],
            [q if c else r.offset[1] for q, c, r in zip(qy, keep, scenario.robots)])


def run_lyapunov(run, parts=False):
    """V(t) of (16) along a run folder's trajectory (:func:`blocks.lyapunov.lyapunov`).

    The inputs of (16) are the law's own outputs, as ``trajectory.csv`` holds
    them: each robot's error ``e_i = m_i - s_hat_r,i`` of (14) (columns
    ``e_x``, ``e_y``), its heading ``theta_bar`` and, for the robots that
    estimate, ``a_hat``, ``d_hat`` (so ``a - a_hat``, ``d - d_hat``). The
    heading term is ``wrap(theta_bar_i - theta_r)`` with the heading robot i
    tracks (:func:`blocks.reference.heading` of its estimate for
    ``heading = "estimated"``, docs/departures.md §7; the leader's
    ``theta`` column otherwise). P is the one the controllers used (Lemma 1,
    as the builder chooses it).

    V is non-increasing along the paper's law (docs/departures.md §5); with wheel
    limits, sampling, noise, delays, the normalized adaptation or the safety
    filter it need not be, and this shows it as it is.

    Returns
    -------
    numpy.ndarray, or (V, tracking) with ``parts``
        V at the run's output times ``run.time``; with ``parts`` also its
        tracking part ``1/2 sum_i (|e_i|^2 + xi_itheta^2)`` (V less the
        estimation errors' term).

    Raises
    ------
    graphs.scenario.ScenarioError
        If ``trajectory.csv`` lacks a robot's ``e_x``, ``e_y`` or
        ``theta_bar`` column (a folder written before they were).
    """
    import warnings

    from blocks.controller import wrap_angle
    from blocks.lyapunov import lyapunov
    from blocks.reference import OUTPUTS, heading, reference_tuple
    from graphs.builder import prepare
    from graphs.lemma1 import Lemma1Warning
    from graphs.scenario import ScenarioError

    sc = run.scenario
    with warnings.catch_warnings():  # the run already warned about Lemma 1
        warnings.simplefilter("ignore", Lemma1Warning)
        _, topo, _, pvec = prepare(scenario=sc)
    t = run.time
    a, d = sc.reference.a, sc.reference.d
    th_r = run.column(run.leader, "theta")
    estimated = sc.reference.heading == "estimated"
    if estimated:
        ref = np.array([reference_tuple(float(tk), *sc.reference.signal_args) for tk in t]).T
        rho_dx, rho_dy = (ref[OUTPUTS.index(s)] for s in ("rho_dot_x", "rho_dot_y"))
    spec = {r.name: r for r in sc.robots}
    rows = {k: [] for k in ("ex", "ey", "xi", "ax", "ay", "dx", "dy")}
    zero = np.zeros_like(t)
    for name in topo.followers:
        for sig in ("e_x", "e_y", "theta_bar"):
            if not run.has(name, sig):
                raise ScenarioError(run.path, f"trajectory.csv: {name}.{sig}",
                                    "column missing (a run folder written before V's inputs "
                                    "were; run the scenario again)")
        heading_r = th_r
        if topo.pinned[topo.index[name]]:
            est = (zero, zero, zero, zero)
        else:
            ah = [run.column(name, s) for s in ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")]
            est = (a[0] - ah[0], a[1] - ah[1], d[0] - ah[2], d[1] - ah[3])
            if estimated:
                heading_r = heading(rho_dx * ah[0], rho_dy * ah[1], zero, zero)[0]
        xi = wrap_angle(run.column(name, "theta_bar") - heading_r)
        for key, v in zip(rows, (run.column(name, "e_x"), run.column(name, "e_y"), xi, *est)):
            rows[key].append(v)
    gamma = np.array([spec[n].gamma for n in topo.followers])
    estimates = ~np.array(topo.pinned, dtype=bool)
    args = [np.array(rows[k]).reshape(len(topo.followers), t.size) for k in rows]
    V = lyapunov(*args, sc.k1, np.asarray(pvec), gamma, estimates).sum(axis=0)
    if not parts:
        return V
    return V, lyapunov(*args, sc.k1, np.asarray(pvec), gamma, np.zeros_like(estimates)).sum(axis=0)


def collisions(response, scenario):
    """Contacts judged on the real positions s (docs/departures.md §17).

    Robot i hits obstacle k while :func:`blocks.safety.in_contact` of
    ``|s_i - c_k|`` and ``r_o,k + body_radius_i``
    (:func:`blocks.safety.obstacle_reach`), and robot j while that of
    ``|s_i - s_j|`` and ``body_radius_i + body_radius_j``. One entry
    ``{t, robot, with}`` per contact episode, at its first row of the output
    grid; a pair of robots is listed once (``robot`` first in scenario order).
    ``with`` is ``"obstacle <k>"`` or the other robot's name.

    The robots near each other are found with a ``scipy.spatial.cKDTree``
    at each output time: O(N log N) per row, never N x N.

    Examples
    --------
    >>> from formation.simulate import simulate
    >>> from graphs.builder import build_formation
    >>> res = simulate(build_formation(), 1.0, output_step=0.5)
    >>> collisions(res.response, build_formation().formation.scenario)
    []
    """
    sig = response if isinstance(response, _Signals) else _Signals(response)
    t = np.asarray(sig.time)
    robots = list(scenario.robots)
    names = [r.name for r in robots]
    X, Y = sig.stack(names, "x"), sig.stack(names, "y")
    rho = np.array([r.body_radius for r in robots], dtype=float)
    out = []
    cx, cy = obstacle_paths(scenario, t)
    for k, o in enumerate(scenario.obstacles):
        reach_k = obstacle_reach(o.inner_radius, rho[:, None])
        inside = in_contact(np.hypot(X - cx[k], Y - cy[k]), reach_k)
        for i, j in zip(*np.nonzero(_starts(inside))):
            out.append({"t": float(t[j]), "robot": names[i], "with": f"obstacle {k}"})
    reach = 2.0 * float(rho.max(initial=0.0))
    if reach > 0.0 and 1 < len(robots) <= DENSE_MAX_ROBOTS:  # every pair, all rows at once
        i_, k_ = np.triu_indices(len(robots), 1)
        reach_ik = (rho[i_] + rho[k_])[:, None]
        before = np.zeros((i_.size, 1), dtype=bool)  # in contact at the row before the block
        for lo, hi in _blocks(i_.size, t.size):
            with np.errstate(invalid="ignore"):  # a position that is not finite: no contact
                d = np.hypot(X[i_, lo:hi] - X[k_, lo:hi], Y[i_, lo:hi] - Y[k_, lo:hi])
                hit = in_contact(d, reach_ik)
            start = hit & ~np.concatenate([before, hit[:, :-1]], axis=1)
            before = hit[:, -1:]
            for p, j in zip(*np.nonzero(start)):
                out.append({"t": float(t[lo + j]), "robot": names[i_[p]], "with": names[k_[p]]})
    elif reach > 0.0 and len(robots) > 1:
        n = len(robots)
        before = np.zeros(0, dtype=np.int64)
        for j in range(t.size):
            i_, k_ = _pairs_within(X[:, j], Y[:, j], reach)
            d = np.hypot(X[i_, j] - X[k_, j], Y[i_, j] - Y[k_, j])
            hit = in_contact(d, rho[i_] + rho[k_])
            now = np.sort(i_[hit].astype(np.int64) * n + k_[hit])
            for code in np.setdiff1d(now, before, assume_unique=True):
                out.append({"t": float(t[j]), "robot": names[code // n],
                            "with": names[code % n]})
            before = now
    out += wall_collisions(X, Y, t, scenario)
    return sorted(out, key=lambda c: (c["t"], c["robot"], c["with"]))


def _inside_closed_walls(X, Y, scenario):
    """``(i, j, w)`` index arrays: robot i at output row j is inside closed wall w.

    Only the points within a wall's bounding box are tested
    (:func:`blocks.safety.inside_polygon`).
    """
    parts = []
    for w, wall in enumerate(scenario.walls):
        if not wall.closed:
            continue
        px, py = np.array(wall.points, dtype=float).T
        box = (X >= px.min()) & (X <= px.max()) & (Y >= py.min()) & (Y <= py.max())
        i, j = np.nonzero(box)
        ins = inside_polygon(X[i, j], Y[i, j], px, py)
        parts.append((i[ins], j[ins], np.full(int(ins.sum()), w, dtype=np.intp)))
    if not parts:
        return (np.zeros(0, dtype=np.intp),) * 3
    return tuple(np.concatenate(v) for v in zip(*parts))


def wall_collisions(X, Y, t, scenario):
    """Contacts with walls (docs/departures.md §20): one ``{t, robot, with}`` per episode.

    Robot i touches wall w while its real position s_i is within its body
    radius of one of the wall's segments (:func:`blocks.safety.in_contact`
    of the distance to the segment and ``body_radius_i``), or inside w when
    w is closed. So that a thin wall cannot be passed between two output
    rows unseen (a robot of body radius 0 is never within 0 of a line), the
    straight move from one row to the next that crosses a segment
    (:func:`blocks.safety.segments_cross`) is a contact at the later row too.
    ``with`` is ``"wall <w>"``. Segments near each robot come from
    :class:`formation.engines.barriers.WallIndex`: O(log E) per point.

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> from graphs.specs import WallSpec
    >>> sc = S(walls=(WallSpec(((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)), True),),
    ...        robots=(S(name="a", body_radius=0.2),))
    >>> X, Y = np.array([[-1.0, -0.1, -1.0, 1.0]]), np.array([[1.0, 1.0, 1.0, 1.0]])
    >>> wall_collisions(X, Y, np.arange(4.0), sc)       # touched at t = 1, inside at t = 3
    [{'t': 1.0, 'robot': 'a', 'with': 'wall 0'}, {'t': 3.0, 'robot': 'a', 'with': 'wall 0'}]
    >>> line = S(walls=(WallSpec(((0.0, -1.0), (0.0, 1.0))),), robots=(S(name="p", body_radius=0.0),))
    >>> wall_collisions(np.array([[-0.1, 0.1, 0.3]]), np.zeros((1, 3)), np.arange(3.0), line)
    [{'t': 1.0, 'robot': 'p', 'with': 'wall 0'}]
    """
    walls = getattr(scenario, "walls", ())
    if not walls:
        return []
    names = [r.name for r in scenario.robots]
    rho = np.array([r.body_radius for r in scenario.robots], dtype=float)
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    n, T = X.shape
    idx, owner = WallIndex(wall_segments(scenario)), wall_of_segment(scenario)
    p, k, d = idx.near(X.reshape(-1), Y.reshape(-1), np.repeat(rho, T))
    hit = in_contact(d, rho[p // T])
    i_in, j_in, w_in = _inside_closed_walls(X, Y, scenario)
    i_x, j_x, w_x = _crossings(X, Y, idx, owner)
    i = np.concatenate([p[hit] // T, i_in, i_x])
    j = np.concatenate([p[hit] % T, j_in, j_x])
    w = np.concatenate([owner[k[hit]], w_in, w_x])
    W = len(walls)
    code = np.unique((i.astype(np.int64) * W + w) * T + j)
    pair, row = code // T, code % T
    start = np.concatenate([[True], (pair[1:] != pair[:-1]) | (row[1:] != row[:-1] + 1)]) \
        if code.size else np.zeros(0, dtype=bool)
    return [{"t": float(t[r]), "robot": names[int(c // W)], "with": f"wall {int(c % W)}"}
            for c, r in zip(pair[start], row[start])]


def _crossings(X, Y, idx, owner):
    """``(i, j, w)``: robot i's move from row j - 1 to row j crosses a segment of wall w.

    A segment that meets the move is within half its length of its midpoint:
    one :meth:`WallIndex.near` query per move, then the exact test.
    """
    none = (np.zeros(0, dtype=np.intp),) * 3
    n, T = X.shape
    if T < 2:
        return none
    x0, y0, x1, y1 = X[:, :-1], Y[:, :-1], X[:, 1:], Y[:, 1:]
    half = 0.5 * np.hypot(x1 - x0, y1 - y0)
    p, k, _ = idx.near((0.5 * (x0 + x1)).reshape(-1), (0.5 * (y0 + y1)).reshape(-1),
                       half.reshape(-1))
    if p.size == 0:
        return none
    seg = idx.segments[k]
    a, b = p // (T - 1), p % (T - 1)
    cross = segments_cross(x0[a, b], y0[a, b], x1[a, b], y1[a, b], seg[:, 0], seg[:, 1],
                           seg[:, 2], seg[:, 3])
    return a[cross], b[cross] + 1, owner[k[cross]]


def wall_gaps(X, Y, scenario):
    """Each robot's signed gap to the nearest wall over time, and that wall: ``(gap, wall)``.

    ``gap = |s_i - p*| - body_radius_i`` with p* the closest point of the
    nearest segment (below 0: a contact), and ``-|s_i - p*| - body_radius_i``
    inside a closed wall. Arrays of shape (N, T); ``wall`` is -1 where no
    wall (or a position that is not finite).

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> from graphs.specs import WallSpec
    >>> sc = S(walls=(WallSpec(((0.0, 0.0), (4.0, 0.0))), WallSpec(((0.0, 5.0), (4.0, 5.0)))),
    ...        robots=(S(name="a", body_radius=0.25),))
    >>> gap, wall = wall_gaps(np.array([[1.0, 2.0]]), np.array([[1.0, 4.0]]), sc)
    >>> gap.tolist(), wall.tolist()
    ([[0.75, 0.75]], [[0, 1]])
    """
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    n, T = X.shape
    rho = np.array([r.body_radius for r in scenario.robots], dtype=float)
    d, k = WallIndex(wall_segments(scenario)).nearest(X.reshape(-1), Y.reshape(-1))
    d, k = d.reshape(n, T), k.reshape(n, T)
    i_in, j_in, _ = _inside_closed_walls(X, Y, scenario)
    d[i_in, j_in] = -d[i_in, j_in]
    owner = wall_of_segment(scenario)
    wall = np.where(k >= 0, owner[np.maximum(k, 0)] if owner.size else -1, -1)
    return d - rho[:, None], wall


def _starts(inside):
    """``(N, T)`` bool: True where a contact episode starts (inside now, not one row before)."""
    inside = np.asarray(inside, dtype=bool)
    return inside & ~np.concatenate([np.zeros_like(inside[:, :1]), inside[:, :-1]], axis=1)


def _blocks(pairs, T):
    """``(lo, hi)`` ranges of output rows: about :data:`_DENSE_BLOCK` pairs x rows each."""
    step = max(1, _DENSE_BLOCK // max(pairs, 1))
    return [(lo, min(lo + step, T)) for lo in range(0, T, step)]


def _tree_distance(dx, dy):
    """The distance as ``cKDTree`` computes it (``sqrt(dx^2 + dy^2)``, not ``hypot``), so that
    the dense path and the tree's give the same numbers."""
    return np.sqrt(dx * dx + dy * dy)


def _finite_points(x, y):
    ok = np.isfinite(x) & np.isfinite(y)
    return np.flatnonzero(ok), np.column_stack([x[ok], y[ok]])


def _pairs_within(x, y, r):
    """Index arrays ``(i, j)``, ``i < j``, of the points (finite ones) closer than ``r``."""
    idx, pts = _finite_points(x, y)
    if idx.size < 2:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    pairs = cKDTree(pts).query_pairs(r, output_type="ndarray")
    i, j = idx[pairs[:, 0]], idx[pairs[:, 1]]
    return np.minimum(i, j), np.maximum(i, j)


def nearest_robots(X, Y):
    """Each robot's nearest other robot at each output time, with a ``cKDTree`` per time.

    Parameters
    ----------
    X, Y : arrays of shape (N, T)
        The robots' positions.

    Returns
    -------
    distance : array (N, T)
        ``min_j |s_i - s_j|`` (inf with fewer than two robots, or at a time
        where robot i's position is not finite).
    which : array of int (N, T)
        The j that attains it (-1 where ``distance`` is inf).

    Examples
    --------
    >>> X = np.array([[0.0, 0.0], [3.0, 1.0], [0.0, 5.0]])
    >>> Y = np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 0.0]])
    >>> d, j = nearest_robots(X, Y)
    >>> d.round(6).tolist()
    [[1.0, 1.0], [4.242641, 1.0], [1.0, 4.0]]
    >>> j.tolist()
    [[2, 1], [2, 0], [0, 1]]
    """
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    n, T = X.shape
    dist = np.full((n, T), np.inf)
    which = np.full((n, T), -1, dtype=np.intp)
    if 1 < n <= DENSE_MAX_ROBOTS:  # every pair at every row (module docstring)
        own = np.eye(n, dtype=bool)[:, :, None]
        for lo, hi in _blocks(n * n, T):
            x, y = X[:, lo:hi], Y[:, lo:hi]
            with np.errstate(invalid="ignore", over="ignore"):
                D = _tree_distance(x[:, None] - x[None], y[:, None] - y[None])
            D[np.broadcast_to(own, D.shape) | ~np.isfinite(D)] = np.inf
            k = D.argmin(axis=1)
            d = np.take_along_axis(D, k[:, None], axis=1)[:, 0]
            dist[:, lo:hi] = d
            which[:, lo:hi] = np.where(np.isfinite(d), k, -1)
        return dist, which
    for j in range(T):
        idx, pts = _finite_points(X[:, j], Y[:, j])
        if idx.size < 2:
            continue
        d, k = cKDTree(pts).query(pts, k=2)
        # column 1 is the nearest other point (column 0 the point itself, or a twin at 0)
        own = idx[k[:, 0]] == idx
        other = np.where(own, k[:, 1], k[:, 0])
        dist[idx, j] = np.where(own, d[:, 1], d[:, 0])
        which[idx, j] = idx[other]
    return dist, which


def deadlocks(response, scenario):
    """Where the safety filter holds a robot still against its will (docs/departures.md §16, §20).

    A deadlock is a stretch of at least DEADLOCK_SECONDS during which the
    controller asks to move and the filter allows almost nothing (the known
    limit of reciprocal barriers in symmetric exchanges, and of a robot held
    at a wall). One entry ``{robot, t_start, t_end}`` per stretch. A row is
    held when

    - (every run) ``|nu| < DEADLOCK_SHARE |nu_nom|`` while ``|nu_nom| >
      DEADLOCK_SPEED``: the filter's output, sample by sample; or
    - (runs with pose noise, ``[noise]``) it lies in a window of
      DEADLOCK_SECONDS that is held by :func:`held_windows`: the filter is
      active on most of the window and the robot's transformed point has
      made no progress there beyond what the noise explains. With noise the
      filter's output jitters (its rows are computed from a noisy s_bar), so
      the first test breaks at every other sample; the net displacement over
      the window does not.

    Without noise only the first test applies, and its results are those of
    the detector before the second existed.
    """
    sig = response if isinstance(response, _Signals) else _Signals(response)
    t = np.asarray(sig.time, dtype=float)
    noise = getattr(scenario, "noise", None)
    noisy = noise is not None and noise.active and t.size > 1
    out = []
    for r in scenario.robots:
        v, v0 = sig(f"{r.name}_speed"), sig(f"{r.name}_speed_nom")
        stuck = (v0 > DEADLOCK_SPEED) & (v < DEADLOCK_SHARE * v0)
        if noisy:
            stuck = stuck | held_windows(sig, r, noise.pose_std)
        if not stuck.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], stuck.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            t0, t1 = float(t[a]), float(t[min(b, t.size - 1)] if b < t.size else t[-1])
            if t1 - t0 >= DEADLOCK_SECONDS:
                out.append({"robot": r.name, "t_start": t0, "t_end": t1})
    return out


def deadlock_allowance(robot, pose_std):
    """How far (m) pose noise alone moves a held robot's s_bar over a window: the
    allowance of :func:`held_windows`.

    The filter keeps the *measured* s_bar at its barrier. The measured point is
    s_bar + e, with e the error the pose noise causes: (sigma_x, sigma_y) of
    the position, and theta's sigma_theta turns R(theta_bar) h12, of length
    at most delta = sqrt(2) omega1 (§2), by the same angle. So each coordinate
    of e has a standard deviation of at most sigma = sqrt(max(sigma_x,
    sigma_y)^2 + (delta sigma_theta)^2), and the true s_bar of a held robot
    moves between two times by the difference of two such errors: per
    coordinate at most sqrt(2) sigma, its length Rayleigh-distributed, beyond
    DEADLOCK_NOISE_SIGMAS times that with probability exp(-k^2 / 2) (3e-4 for
    k = 4). The allowance is ``DEADLOCK_NOISE_SIGMAS * sqrt(2) * sigma``.

    Examples
    --------
    >>> from types import SimpleNamespace as R
    >>> round(deadlock_allowance(R(omega1=0.1), (0.01, 0.01, 0.0)), 6)   # 4 sqrt(2) 0.01
    0.056569
    >>> deadlock_allowance(R(omega1=0.1), (0.0, 0.0, 0.0))
    0.0
    """
    sx, sy, sth = (float(v) for v in pose_std)
    sigma = math.hypot(max(sx, sy), margin(robot.omega1) * sth)
    return DEADLOCK_NOISE_SIGMAS * math.sqrt(2.0) * sigma


def held_windows(response, robot, pose_std):
    """Per output row: does it lie in a window of DEADLOCK_SECONDS over which ``robot`` is held?

    A window [t_j, t_k] (t_k - t_j >= DEADLOCK_SECONDS, the shortest such) is
    held when, over it (each row holding until the next),

    - the filter is active (``cbf_active``) for at least DEADLOCK_ACTIVE of the time,
    - the nominal path length L = int |nu_nom| dt exceeds DEADLOCK_SPEED times the
      window's length, and
    - the robot's true transformed point (from its true pose and zeta by (5),
      :func:`blocks.transformer.transverse_point`) moved less than
      ``DEADLOCK_SHARE * L + deadlock_allowance(robot, pose_std)``.

    Without noise the allowance is 0 and the test asks for less progress than
    the per-sample share test of :func:`deadlocks` allows. A robot sliding
    along a barrier, or one at rest whose nominal only jitters with the noise
    (the filter inactive), is not held. Slower than about the allowance over
    DEADLOCK_SECONDS, a crawl cannot be told from a stop at this noise level:
    it is reported as held.

    Returns
    -------
    numpy.ndarray of bool, one per output row.
    """
    sig = response if isinstance(response, _Signals) else _Signals(response)
    t = np.asarray(sig.time, dtype=float)
    n = t.size
    held = np.zeros(n, dtype=bool)
    if n < 2:
        return held
    name = robot.name
    sx, sy, _ = transverse_point(sig(f"{name}_x"), sig(f"{name}_y"), sig(f"{name}_theta"),
                                 sig(f"{name}_zeta"), robot.omega1, robot.omega2)
    dt = np.append(np.diff(t), 0.0)  # each row holds until the next one
    active = np.concatenate([[0.0], np.cumsum(dt * (sig(f"{name}_cbf_active") > 0))])
    path = np.concatenate([[0.0], np.cumsum(dt * sig(f"{name}_speed_nom"))])
    k = np.arange(n)
    j = np.searchsorted(t, t - DEADLOCK_SECONDS * (1.0 - 1e-9), side="right") - 1
    ok = t - t[0] >= DEADLOCK_SECONDS * (1.0 - 1e-9)
    k, j = k[ok], j[ok]
    if not k.size:
        return held
    span = t[k] - t[j]
    on = (active[k] - active[j]) >= DEADLOCK_ACTIVE * span
    L = path[k] - path[j]
    moved = np.hypot(sx[k] - sx[j], sy[k] - sy[j])
    win = on & (L > DEADLOCK_SPEED * span) & (
        moved < DEADLOCK_SHARE * L + deadlock_allowance(robot, pose_std))
    mark = np.zeros(n + 1, dtype=np.int64)  # rows j..k of every held window
    np.add.at(mark, j[win], 1)
    np.add.at(mark, k[win] + 1, -1)
    return np.cumsum(mark[:n]) > 0


def pairwise_distances(response, scenario):
    """``{robot: {other: min_t |s_i - s_j|}}``: the full table, N^2 numbers, for small N.

    Raises
    ------
    ValueError
        With more than :data:`PAIRWISE_MAX_ROBOTS` robots.

    Examples
    --------
    >>> from formation.simulate import simulate
    >>> from graphs.builder import build_formation
    >>> sys = build_formation()
    >>> table = pairwise_distances(simulate(sys, 1.0, output_step=0.5).response, sys.formation.scenario)
    >>> sorted(table), sorted(table["r1"]), table["r1"]["r2"] == table["r2"]["r1"]
    (['r1', 'r2'], ['r2'], True)
    """
    names = [r.name for r in scenario.robots]
    if len(names) > PAIRWISE_MAX_ROBOTS:
        raise ValueError(f"pairwise distances: {len(names)} robots is more than "
                         f"{PAIRWISE_MAX_ROBOTS} (N^2 numbers)")
    sig = response if isinstance(response, _Signals) else _Signals(response)
    X, Y = sig.stack(names, "x"), sig.stack(names, "y")
    table = {n: {} for n in names}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            d = float(np.min(np.hypot(X[i] - X[j], Y[i] - Y[j]), initial=np.inf))
            table[names[i]][names[j]] = table[names[j]][names[i]] = d
    return table


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def nearest_gaps(X, Y, body_radius, nearest=None):
    """Each robot's smallest gap between bodies, ``min_j |s_i - s_j| - rho_i - rho_j``, per time.

    Below 0 is a contact (:func:`blocks.safety.in_contact`). With equal bodies
    it is the gap to the nearest robot; with unequal ones a bigger body a little
    farther may be closer, so every robot within ``nearest + (rho_max - rho_min)``
    is looked at (a ``cKDTree`` ball query per time), never all pairs.

    Parameters
    ----------
    X, Y : arrays of shape (N, T)
    body_radius : array of shape (N,)
    nearest : (distance, which) of :func:`nearest_robots`, optional
        Passed when already computed.

    Examples
    --------
    Robot 1 is nearest to robot 0, but robot 2's larger body is closer to it:

    >>> X, Y = np.array([[0.0], [1.0], [-1.5]]), np.zeros((3, 1))
    >>> nearest_gaps(X, Y, np.array([0.0, 0.0, 1.0])).round(6).tolist()
    [[0.5], [1.0], [0.5]]
    """
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    rho = np.asarray(body_radius, dtype=float)
    d, j = nearest_robots(X, Y) if nearest is None else nearest
    gap = np.where(j >= 0, d - rho[:, None] - rho[np.maximum(j, 0)], np.inf)
    spread = float(rho.max(initial=0.0) - rho.min(initial=0.0))
    if spread == 0.0:
        return gap
    n, T = X.shape
    if n <= DENSE_MAX_ROBOTS:  # every pair at every row, the ball query's formula
        for lo, hi in _blocks(n * n, T):
            x, y = X[:, lo:hi], Y[:, lo:hi]
            with np.errstate(invalid="ignore", over="ignore"):
                G = (np.hypot(x[:, None] - x[None], y[:, None] - y[None])
                     - rho[:, None, None] - rho[None, :, None])
            G[np.broadcast_to(np.eye(n, dtype=bool)[:, :, None], G.shape) | np.isnan(G)] = np.inf
            gap[:, lo:hi] = np.minimum(gap[:, lo:hi], G.min(axis=1))
        return gap
    for t in range(X.shape[1]):
        idx, pts = _finite_points(X[:, t], Y[:, t])
        if idx.size < 2:
            continue
        lists = cKDTree(pts).query_ball_point(pts, d[idx, t] + spread)
        i = np.repeat(np.arange(idx.size), [len(v) for v in lists])
        k = np.fromiter((v for lst in lists for v in lst), dtype=np.intp, count=i.size)
        keep = i != k
        i, k = idx[i[keep]], idx[k[keep]]
        g = np.hypot(X[i, t] - X[k, t], Y[i, t] - Y[k, t]) - rho[i] - rho[k]
        col = gap[:, t].copy()
        np.minimum.at(col, i, g)
        gap[:, t] = col
    return gap


def network_metrics(result, scenario):
    """The run-level ``network`` object of ``metrics.json`` (docs/departures.md §23), or None.

    Recomputed from the run's samples (``result.extra["sample_outputs"]``:
    the robots' true positions at samples 0..K-1) and the scenario's radio,
    the same :class:`blocks.network.Radio` every engine used:
    ``packets_sent``, ``packets_lost``, ``packets_out_of_range``,
    ``mean_burst`` and, per robot, ``received_fraction`` of its neighbours'
    packets and ``longest_silence_seconds`` (None for a robot with no
    neighbour: it hears only the leader's broadcast, never lost). Warns
    (:class:`RadioSilenceWarning`) for each robot that heard nobody for
    :data:`RADIO_SILENCE_SECONDS`.
    """
    import warnings

    from blocks.network import Radio, csr_rows, radio_edges, radio_report
    from graphs.topology import topology

    Y = result.extra.get("sample_outputs")
    if not scenario.network.present or Y is None:
        return None
    topo = topology(scenario.graph(), scenario.leader)
    names = list(topo.followers)
    radio = Radio(radio_edges(csr_rows(topo.M_sparse)), scenario.network)
    row = {label: k for k, label in enumerate(result.arrays.output_labels)}  # not list.index: N^2
    PX = Y[[row[f"{r}_x"] for r in names]]
    PY = Y[[row[f"{r}_y"] for r in names]]
    rep = radio_report(radio, PX, PY, float(scenario.control.period), len(names),
                       silence=RADIO_SILENCE_SECONDS)
    rep["robots"] = {names[i]: v for i, v in rep["robots"].items()}
    rep["silent"] = [names[i] for i in rep["silent"]]
    if rep["silent"]:
        warnings.warn(silence_message(rep), RadioSilenceWarning, stacklevel=3)
    return rep


def silence_message(network, most=5):
    """One line on the robots of a ``network`` object that heard nobody for a sustained time.

    Examples
    --------
    >>> net = {"silent": ["r2"], "robots": {"r2": {"longest_silence_seconds": 2.5}}}
    >>> silence_message(net)
    'radio: robot r2 heard none of its neighbours for 2.5 s (docs/departures.md §23)'
    """
    silent = network["silent"]
    listed = ", ".join(f"{n} {network['robots'][n]['longest_silence_seconds']:.6g} s"
                       for n in silent[:most])
    if len(silent) == 1:
        return (f"radio: robot {silent[0]} heard none of its neighbours for "
                f"{network['robots'][silent[0]]['longest_silence_seconds']:.6g} s "
                f"(docs/departures.md §23)")
    more = f", and {len(silent) - most} more" if len(silent) > most else ""
    return (f"radio: {len(silent)} robots heard none of their neighbours for "
            f"{RADIO_SILENCE_SECONDS:g} s or more ({listed}{more}; metrics.json network.silent "
            f"lists them; docs/departures.md §23)")


def obstacle_paths(scenario, t):
    """Each obstacle's centre over the times ``t``: ``(cx, cy)``, K entries each.

    A still centre is its two floats (the numbers of the file, as always); a
    moving one (docs/departures.md §18) an array c_k(t) of shape (T,).
    Collisions and clearances are judged against where the obstacle is.
    """
    if not getattr(scenario, "moving_obstacles", False):
        return [o.center[0] for o in scenario.obstacles], [o.center[1] for o in scenario.obstacles]
    cx, cy = scenario.obstacle_set().paths(t)
    return list(cx), list(cy)


def _at(c, k):
    """A still centre's coordinate, or a moving one's at row k."""
    return c if np.ndim(c) == 0 else float(c[k])


def run_metrics(result, scenario, lemma1=None, pairwise=False):
    """The ``metrics.json`` document of a run (see README, "Outputs").

    Every step is O(N log N) per output time or less: each robot's nearest
    robot is found with a ``scipy.spatial.cKDTree`` at every output time
    (:func:`nearest_robots`), never from all pairs.

    Parameters
    ----------
    result : formation.simulate.SimulationResult
    scenario : graphs.scenario.Scenario
    lemma1 : graphs.lemma1.Lemma1Report, optional
    pairwise : bool
        Also write each robot's ``min_distance_to_each_robot`` (N^2 numbers):
        at most :data:`PAIRWISE_MAX_ROBOTS` robots.

    Raises
    ------
    ValueError
        With ``pairwise`` and more than :data:`PAIRWISE_MAX_ROBOTS` robots.
    """
    robots_ = list(scenario.robots)
    resp = result.arrays  # not result.response: nothing is made, python-control not imported
    sig = _Signals(resp)
    t = np.asarray(resp.time)
    errs = formation_errors(sig, scenario)
    half = t >= 0.5 * scenario.simulation.t_final
    names = [r.name for r in robots_]
    X, Y = sig.stack(names, "x"), sig.stack(names, "y")
    rho = np.array([r.body_radius for r in robots_], dtype=float)
    near_d, near_j = nearest_robots(X, Y)
    gaps_r = nearest_gaps(X, Y, rho, (near_d, near_j))
    zd_max = _zeta_dot_max(scenario)
    dt = np.diff(t)  # each row holds until the next one
    cx_t, cy_t = obstacle_paths(scenario, t)  # c_k(t) (a still centre: its two numbers)
    robots = {}
    for i, r in enumerate(robots_):
        e = errs[r.name]
        x, y = X[i], Y[i]
        clear, gaps = [], []
        for k, o in enumerate(scenario.obstacles):
            d = np.hypot(x - cx_t[k], y - cy_t[k])
            kmin = int(np.argmin(d))
            clear.append({
                "obstacle": k,
                "min_distance_to_center": float(d[kmin]),
                "inner_radius": o.inner_radius,
                "outer_radius": o.outer_radius,
                "t_at_min": float(t[kmin]),
            })
            gaps.append(float(obstacle_gap(x[kmin], y[kmin], _at(cx_t[k], kmin),
                                           _at(cy_t[k], kmin), o.inner_radius, r.body_radius)))
        kn = int(np.argmin(near_d[i])) if t.size else 0
        has_near = t.size and np.isfinite(near_d[i, kn])
        wr, wl = sig(f"{r.name}_w_r"), sig(f"{r.name}_w_l")
        scale = sig(f"{r.name}_scale")
        at_limit = (np.abs(sig(f"{r.name}_zeta_dot")) >= zd_max * (1.0 - 1e-9)
                    if math.isfinite(zd_max) else np.zeros(t.size, dtype=bool))
        robots[r.name] = {
            "final_error": float(e[-1]),
            "rms_error": _rms(e),
            "rms_error_second_half": _rms(e[half]),
            "max_error_second_half": float(e[half].max()) if np.any(half) else float("nan"),
            "offset_bound": margin(r.omega1),  # |s - s_bar| <= sqrt(2) omega1, (21)
            "min_clearance_to_obstacles": clear,
            "nearest_obstacle": int(np.argmin(gaps)) if gaps else None,
            "min_gap_to_obstacles": min(gaps) if gaps else None,
            "min_distance_to_other_robots": float(near_d[i, kn]) if has_near else None,
            "nearest_robot": names[int(near_j[i, kn])] if has_near else None,
            "t_at_nearest_robot": float(t[kn]) if has_near else None,
            "min_gap_to_other_robots": float(np.min(gaps_r[i])) if has_near else None,
            "max_abs_w_r": float(np.abs(wr).max()),
            "max_abs_w_l": float(np.abs(wl).max()),
            "max_wheel_speed": r.max_wheel_speed if math.isfinite(r.max_wheel_speed) else None,
            "body_radius": r.body_radius,
            "saturated_fraction": float(np.mean(scale < 1.0)) if t.size else 0.0,
            "cbf_active_fraction": float(np.mean(sig(f"{r.name}_cbf_active") > 0))
            if t.size else 0.0,
            "zeta_dot_at_limit_seconds": float(dt[at_limit[:-1]].sum()) if t.size > 1 else 0.0,
        }
    if getattr(scenario, "walls", ()) and t.size:  # §20
        wgap, wall = wall_gaps(X, Y, scenario)
        for i, n in enumerate(names):
            kw = int(np.argmin(np.where(np.isnan(wgap[i]), np.inf, wgap[i])))
            robots[n]["min_gap_to_walls"] = float(wgap[i, kw])
            robots[n]["nearest_wall"] = int(wall[i, kw]) if wall[i, kw] >= 0 else None
            robots[n]["t_at_nearest_wall"] = float(t[kw])
    geo = geometry(scenario, robots_)
    if geo is not None and t.size:  # the smallest barrier value h of each robot over the run
        SX, SY = sig.stack(names, "sx"), sig.stack(names, "sy")
        worst = np.full(len(names), np.inf)
        moving = scenario.obstacle_set() if scenario.moving_obstacles else None
        for k in range(t.size):
            g = geo if moving is None else geo.at(moving.at(float(t[k])))
            worst = np.minimum(worst, g.margins(SX[:, k], SY[:, k], SX[:, k], SY[:, k]))
        for n, h in zip(names, worst):
            robots[n]["min_margin"] = float(h)
    broken = result.extra.get("barrier_violations")
    if broken is not None:  # §19: moving obstacles with the CBF
        for n in names:
            robots[n]["barrier_violations"] = int(broken.get(n, 0))
    if pairwise:
        for n, table in pairwise_distances(sig, scenario).items():
            robots[n]["min_distance_to_each_robot"] = table
    fault = result.fault
    doc = {
        "scenario": scenario.source,
        "engine": result.engine,
        "method": result.method,
        "rtol": result.rtol,
        "atol": result.atol,
        "t_final": result.t_final,
        "t_reached": float(t[-1]) if t.size else 0.0,
        "complete": bool(result.complete),
        "fault": None if fault is None else fault.to_dict(),
        "control": scenario.describe_control(),
        "plant": result.extra.get("plant", "exact"),
        "collisions": collisions(sig, scenario),
        "deadlocks": deadlocks(sig, scenario),
        "wall_seconds": result.wall_seconds,
        "nfev": int(result.nfev),
        "steps": int(result.nsteps),
        "obstacles": len(scenario.obstacles),
        **({"walls": len(scenario.walls)} if getattr(scenario, "walls", ()) else {}),
        "robots": robots,
    }
    if scenario.network.present:
        doc["network"] = network_metrics(result, scenario)
    doc.update(result.extra.get("plant_metrics", {}))  # what another plant reports of itself
    if lemma1 is not None:
        doc["lemma1"] = lemma1.to_dict()
    return doc


def _zeta_dot_max(scenario):
    ctl = scenario.control
    if ctl.rate is None or ctl.zeta_step is None:
        return math.inf
    return ctl.zeta_step * ctl.rate


def trajectory_columns(response, scenario, estimating):
    """Column names and data of ``trajectory.csv`` (README, "Outputs")."""
    sig = _Signals(response)
    names = ["t"]
    rows = []
    for r in scenario.robots:
        sigs = ROBOT_COLUMNS + (ESTIMATE_COLUMNS if r.name in estimating else ())
        names += [f"{r.name}.{s}" for s in sigs]
        rows += [sig.row[f"{r.name}_{s}"] for s in sigs]
    for col, label in REFERENCE_COLUMNS.items():  # the reference s_r, theta_r, as the leader
        names.append(f"{scenario.leader}.{col}")
        rows.append(sig.row[label])
    data = np.empty((np.size(response.time), len(names)))
    data[:, 0] = response.time
    data[:, 1:] = sig.Y[rows].T
    return names, data


#: trajectory.csv's columns of every robot: its pose, zeta, wheels, and the law's own error
#: e = m - s_hat_r of (14) and heading theta_bar, from which V of (16) is taken.
ROBOT_COLUMNS = ("x", "y", "theta", "zeta", "w_r", "w_l", "scale", "cbf_active", "e_x", "e_y",
                 "theta_bar")
#: and of a robot that estimates the reference (15).
ESTIMATE_COLUMNS = ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")


#: trajectory.csv's ``<leader>.<column>`` columns and the reference outputs they hold.
REFERENCE_COLUMNS = {"x": "ref_sr_x", "y": "ref_sr_y", "theta": "ref_theta_r"}
