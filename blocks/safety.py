"""Safety filter: a control barrier function on s_bar, docs/departures.md §16.

The transformation makes robot i's point s_bar_i fully actuated,
``d/dt s_bar_i = nu_i`` (§4), so safety is a set of half-planes in the
2-vector nu_i:

* obstacle k (centre c_k, inner radius r_o,k)::

      h = |s_bar_i - c_k| - (r_o,k + rho_i + delta_i),   n = (s_bar_i - c_k)/|s_bar_i - c_k|,
      n . nu >= -alpha h                                                  (ḣ >= -alpha h)

* robot j within sensing range (the reciprocal split: j imposes the mirror
  constraint, and the two add up to ḣ >= -alpha h)::

      h = |s_bar_i - s_bar_j| - (rho_i + rho_j + delta_i + delta_j),
      n . nu >= -(alpha/2) h

with ``delta_i = sqrt(2) omega1_i`` (:func:`margin`, a bound on |s - s_bar|,
§2) and ``rho_i`` the body radius. Each constraint is a row ``a . nu >= b``.

The filtered velocity is the exact solution of the quadratic program

    nu = argmin |nu - nu_nom|^2   subject to   a_k . nu >= b_k   for every k,

computed by :func:`filter_velocity` without an iterative solver. In 2-D the
minimiser has at most two active constraints, so it is among the candidates

* ``nu_nom`` itself;
* the projection of ``nu_nom`` on each violated line,
  ``nu_nom + (b_k - a_k . nu_nom)/|a_k|^2 a_k``;
* the vertex of each pair of lines with independent normals whose two KKT
  multipliers are >= 0;

and it is the feasible candidate closest to ``nu_nom`` (a feasible point is
never closer than the minimiser, which is unique). The candidates are tried
in three stages, in that order: ``nu_nom`` if it is feasible; else the
closest feasible projection (a feasible projection on line k is the
minimiser: it is the point of half-plane k nearest to ``nu_nom``, and the
feasible set lies in that half-plane); else the closest feasible vertex.
While every h >= 0 every ``b = -alpha h <= 0``, so ``nu = 0`` is feasible
and the solution exists.

Rounding
--------
Feasibility of a candidate is decided with a slack for rounding only:
``a_k . nu >= b_k - SLACK (|a_k| sigma + |b_k|)`` with ``SLACK = 1e-12`` and
``sigma = |nu|_1 + |nu_nom|_1``. The rounding error of a computed residual
``a_k . nu - b_k`` (including the error of the candidate itself) is a few
machine epsilons (2.2e-16) times exactly that scale, so 1e-12 (~4500 eps)
covers it with a wide margin while staying far below anything physical
(1e-12 m/s). Equivalently: the result is the exact minimiser for data
perturbed by at most 1e-12 relative, a backward error. Without the slack a
minimiser lying on a line could be rejected for one ulp and the next best
candidate returned. The same slack, on the other side, decides ``active``.
Two normals are parallel when ``|sin|`` of their angle is at most
``PARALLEL`` (8 eps): below that the sign of the computed 2x2 determinant is
rounding noise.

Padding and degenerate rows
---------------------------
A row ``a = 0, b = -inf`` (:data:`PAD`) is always satisfied and never
active: use it for unused slots. A row with ``b = -inf`` is ignored whatever
``a``. A row ``a = 0, b <= 0`` is always satisfied, a row ``a = 0, b > 0``
can be satisfied by no ``nu``: it is ignored in the choice of ``nu`` and
makes ``feasible`` False.

Infeasible problems
-------------------
When some h < 0 the half-planes may have an empty intersection. Then no
candidate is feasible: :func:`filter_velocity` returns the candidate with the
smallest worst violation (signed distance outside its half-plane) and
``feasible = False``, never NaN. That is a fault to report, not a state the
filter can repair. Non-finite ``nu_nom`` or ``a``, or a NaN ``b``, give
``nu = NaN`` with ``active = feasible = False``.

Signals (:func:`make_safety_filter`)
------------------------------------
inputs  : ``nu_nom_x``, ``nu_nom_y``, then ``a_x_<k>``, ``a_y_<k>``, ``b_<k>``
          for each constraint slot k
outputs : ``nu_x``, ``nu_y``, ``cbf_active``, ``cbf_feasible`` (1.0 or 0.0)
"""

import math

import numpy as np

from .numerics import namespace

__all__ = [
    "SLACK",
    "PARALLEL",
    "PAD",
    "FOLD_MARGIN",
    "margin",
    "barrier_pad",
    "obstacle_reach",
    "obstacle_gap",
    "in_contact",
    "obstacle_clearance",
    "obstacle_barriers",
    "robot_barriers",
    "segment_closest",
    "segment_distance",
    "wall_barriers",
    "segments_cross",
    "inside_polygon",
    "pack_constraints",
    "filter_velocity",
    "safety_inputs",
    "safety_output",
    "make_safety_filter",
    "OUTPUTS",
]

OUTPUTS = ["nu_x", "nu_y", "cbf_active", "cbf_feasible"]

#: Relative slack of the feasibility and activity tests (rounding only).
SLACK = 1e-12
#: |sin| of the angle between two unit normals below which they count as parallel.
PARALLEL = 8.0 * 2.220446049250313e-16
#: An unused constraint slot ``(a_x, a_y, b)``: always satisfied, never active.
PAD = (0.0, 0.0, -math.inf)
#: With the field on too ("field+cbf"), an obstacle's barrier also keeps s_bar where
#: 1 - E/L >= FOLD_MARGIN: off the fold of docs/departures.md §10, where (I - J_E)^-1
#: blows up (:func:`blocks.obstacle_field.fold_radius`). At the floor the field at most
#: doubles Omega0 across the normal; 0.1 was too little at 50 Hz, where s_bar overshoots
#: a barrier by about a centimetre and nu_nom grows like 1/(1 - E/L) on the way in.
FOLD_MARGIN = 0.5

_SQRT2 = math.sqrt(2.0)
_INF = math.inf


# ------------------------------------------------------------------ barriers

def margin(omega1):
    """``delta = sqrt(2) omega1``: the bound on |s - s_bar| of §2 that the barriers add.

    Examples
    --------
    >>> margin(0.1)
    0.14142135623730953
    """
    return _SQRT2 * omega1


def barrier_pad(body_radius, omega1):
    """``rho_i + delta_i``: what robot i's barriers add to the distances they keep (§16).

    The body radius and the bound :func:`margin` on |s - s_bar|: an obstacle's
    barrier keeps s_bar at ``r_o + pad`` (:func:`obstacle_clearance`), two
    robots' at ``pad_i + pad_j``. Floats or arrays.

    Examples
    --------
    >>> round(barrier_pad(0.2, 0.1), 12)
    0.341421356237
    >>> barrier_pad(np.array([0.0, 0.2]), np.array([0.1, 0.0])).round(6).tolist()
    [0.141421, 0.2]
    """
    return body_radius + margin(omega1)


def obstacle_reach(inner_radius, body_radius):
    """``r_o + rho_i``: the contact reach of robot i against an obstacle (§17).

    Robot i touches obstacle k when the distance from its real position s
    (not s_bar) to the centre drops below this (:func:`in_contact`): the
    obstacle's inner radius plus the robot's body radius. It is the circle
    round the centre that a robot's centre must stay out of; the barrier
    keeps s_bar further out, by the margin as well (:func:`obstacle_clearance`
    of :func:`barrier_pad`). Floats or arrays (broadcasting).

    Examples
    --------
    >>> obstacle_reach(0.5, 0.25)
    0.75
    >>> obstacle_reach(0.5, np.array([[0.0], [0.1]])).tolist()
    [[0.5], [0.6]]
    """
    return inner_radius + body_radius


def in_contact(distance, reach):
    """The contact test of docs/departures.md §17: True while ``distance < reach``.

    ``distance`` is between real positions s (not s_bar): to an obstacle's
    centre with ``reach = r_o + rho_i`` (:func:`obstacle_reach`), to another
    robot with ``reach = rho_i + rho_j``. Touching (equality) is not a
    contact; with ``body_radius`` 0 two robots are in contact only at a
    distance below 0, never. A NaN distance is not a contact. Floats or
    arrays (elementwise).

    Examples
    --------
    >>> in_contact(0.29, 0.3), in_contact(0.3, 0.3)
    (True, False)
    >>> in_contact(np.array([0.1, np.nan, 0.0]), np.array([0.2, 0.2, 0.0])).tolist()
    [True, False, False]
    """
    return distance < reach


def obstacle_gap(x, y, cx, cy, inner_radius, body_radius, xp=None):
    """The gap between a robot's body and an obstacle: ``|s - c| - r_o - rho`` (§17).

    ``s = (x, y)`` is the real position (not s_bar), ``c = (cx, cy)`` the
    centre, ``rho`` the body radius. Below 0 is a contact, as
    :func:`in_contact` judges it from the distance. Floats or arrays.

    Examples
    --------
    >>> round(obstacle_gap(3.0, 4.0, 0.0, 0.0, 1.5, 0.25), 12)
    3.25
    >>> obstacle_gap(np.array([1.0, 0.5]), 0.0, 0.0, 0.0, 0.5, 0.2).round(6).tolist()
    [0.3, -0.2]
    """
    xp = namespace(x, y, cx, cy) if xp is None else xp
    return xp.hypot(x - cx, y - cy) - inner_radius - body_radius


def obstacle_clearance(inner_radius, pad, floor=0.0, xp=None):
    """The clearance of an obstacle's barrier: ``max(r_o + rho_i + delta_i, floor)``.

    ``floor`` is the obstacle's keep-out radius for s_bar when the field acts
    as well (:func:`blocks.obstacle_field.fold_radius` with
    :data:`FOLD_MARGIN`), 0 otherwise. Floats or arrays.

    Examples
    --------
    >>> obstacle_clearance(0.5, 0.39), obstacle_clearance(0.5, 0.39, floor=1.02)
    (0.89, 1.02)
    """
    xp = xp or namespace(inner_radius, pad, floor)
    return xp.maximum(inner_radius + pad, floor)


def _barrier(dx, dy, clearance, gain, xp):
    L = xp.hypot(dx, dy)
    pos = L > 0.0
    Ls = xp.where(pos, L, 1.0)
    h = L - clearance
    return xp.where(pos, dx / Ls, 1.0), xp.where(pos, dy / Ls, 0.0), -gain * h, h


def obstacle_barriers(sx, sy, cx, cy, clearance, alpha, xp=None, cdot_x=None, cdot_y=None):
    """Barrier rows ``(a_x, a_y, b, h)`` of robot points against obstacle centres.

    ``h = |s - c| - clearance`` with ``clearance = r_o + rho + delta``, the
    unit normal ``a = (s - c)/|s - c|`` (pointing away from the obstacle) and
    ``b = -alpha h``: the row ``a . nu >= b`` is ``ḣ >= -alpha h``. Floats
    or arrays, elementwise with broadcasting (e.g. ``sx`` of shape (N, 1)
    against ``cx`` of shape (K,) gives (N, K) rows). At ``s = c`` the
    direction is undefined: the normal is then (1, 0), never NaN, and
    ``h = -clearance < 0`` marks the point unsafe anyway.

    A moving centre (docs/departures.md §19) with velocity ``cdot_x, cdot_y``:
    ``ḣ = a . (nu - c_dot)``, so the row is ``a . nu >= -alpha h + a . c_dot``
    (the obstacle does not cooperate: it takes no share).

    >>> ax, ay, b, h = obstacle_barriers(3.0, 4.0, 0.0, 0.0, 1.5, 10.0, cdot_x=1.0, cdot_y=0.5)
    >>> round(b, 12)    # -35 + 0.6 * 1 + 0.8 * 0.5
    -34.0

    Examples
    --------
    >>> ax, ay, b, h = obstacle_barriers(3.0, 4.0, 0.0, 0.0, 1.5, 10.0)
    >>> ax, ay, h, b
    (0.6, 0.8, 3.5, -35.0)
    >>> obstacle_barriers(1.0, 2.0, 1.0, 2.0, 0.5, 10.0)    # s = c: unsafe, finite
    (1.0, 0.0, 5.0, -0.5)
    >>> ax, ay, b, h = obstacle_barriers(np.array([[3.0], [0.0]]), np.array([[4.0], [-2.0]]),
    ...                                  np.array([0.0, 1.0]), np.array([0.0, 0.0]), 1.5, 10.0)
    >>> h.shape, float(h[1, 0])
    ((2, 2), 0.5)
    """
    xp = xp or namespace(sx, sy, cx, cy, clearance, alpha)
    ax, ay, b, h = _barrier(sx - cx, sy - cy, clearance, alpha, xp)
    if cdot_x is not None:  # §19: the centre moves
        b = b + ax * cdot_x + ay * cdot_y
    return ax, ay, b, h


def robot_barriers(sx, sy, ox, oy, clearance, alpha, xp=None):
    """Barrier rows ``(a_x, a_y, b, h)`` of robot i's point against neighbours' points.

    As :func:`obstacle_barriers` with the neighbour's s_bar_j for the centre,
    ``clearance = rho_i + rho_j + delta_i + delta_j`` and the reciprocal
    split ``b = -(alpha/2) h``: robot j imposes the mirror row, and the two
    together give ``ḣ >= -alpha h``. Exclude a robot's own pair (its h is
    ``-clearance``) before filtering.

    Examples
    --------
    >>> robot_barriers(0.0, 0.0, 0.0, 2.0, 1.0, 10.0)
    (0.0, -1.0, -5.0, 1.0)
    >>> robot_barriers(0.0, 2.0, 0.0, 0.0, 1.0, 10.0)    # the mirror row
    (0.0, 1.0, -5.0, 1.0)
    """
    xp = xp or namespace(sx, sy, ox, oy, clearance, alpha)
    return _barrier(sx - ox, sy - oy, clearance, 0.5 * alpha, xp)


def segment_closest(px, py, ax, ay, bx, by, xp=None):
    """The point ``p*`` of the segment [a, b] closest to ``p`` (docs/departures.md §20).

    ``p* = a + t (b - a)`` with ``t = (p - a).(b - a) / |b - a|^2`` clipped to
    [0, 1]. A zero-length segment (which the reader refuses) gives ``p* = a``,
    never NaN. Floats or arrays, elementwise with broadcasting.

    Examples
    --------
    >>> segment_closest(1.0, 2.0, 0.0, 0.0, 4.0, 0.0)      # over the inside: the foot
    (1.0, 0.0)
    >>> segment_closest(-3.0, 1.0, 0.0, 0.0, 4.0, 0.0)     # beyond a: the end point
    (0.0, 0.0)
    >>> segment_closest(5.0, 5.0, 1.0, 1.0, 1.0, 1.0)      # degenerate: a, not NaN
    (1.0, 1.0)
    >>> segment_closest(np.array([2.0, 9.0]), 3.0, 0.0, 0.0, 4.0, 4.0)[0].tolist()
    [2.5, 4.0]
    """
    xp = xp or namespace(px, py, ax, ay, bx, by)
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = ((px - ax) * dx + (py - ay) * dy) / xp.where(L2 > 0.0, L2, 1.0)
    t = xp.minimum(xp.maximum(t, 0.0), 1.0)
    return ax + t * dx, ay + t * dy


def segment_distance(px, py, ax, ay, bx, by, xp=None):
    """``|p - p*|``: the distance from ``p`` to the segment [a, b] (:func:`segment_closest`).

    Examples
    --------
    >>> segment_distance(1.0, 2.0, 0.0, 0.0, 4.0, 0.0), segment_distance(7.0, 4.0, 0.0, 0.0, 4.0, 0.0)
    (2.0, 5.0)
    """
    xp = xp or namespace(px, py, ax, ay, bx, by)
    qx, qy = segment_closest(px, py, ax, ay, bx, by, xp)
    return xp.hypot(px - qx, py - qy)


def wall_barriers(sx, sy, ax, ay, bx, by, clearance, alpha, xp=None):
    """Barrier rows ``(a_x, a_y, b, h)`` of robot points against wall segments [a, b] (§20).

    With ``p*`` the point of the segment closest to s_bar
    (:func:`segment_closest`): ``h = |s - p*| - clearance`` with ``clearance
    = rho_i + delta_i`` (:func:`barrier_pad`), the unit normal ``a = (s -
    p*)/|s - p*|`` and ``b = -alpha h``: the row ``a . nu >= b`` is ``ḣ >=
    -alpha h`` (the distance to a segment has that gradient wherever it is
    positive). A wall does not cooperate: no split. One row per segment, so
    a concave corner is two rows; at a convex corner the two segments' rows
    coincide (same ``p*``, the shared vertex). On the segment (``s = p*``) the
    normal is (1, 0), never NaN, and ``h = -clearance < 0`` marks it unsafe.

    Examples
    --------
    >>> ax, ay, b, h = wall_barriers(1.0, 2.0, 0.0, 0.0, 4.0, 0.0, 0.5, 10.0)
    >>> ax, ay, h, b
    (0.0, 1.0, 1.5, -15.0)
    >>> wall_barriers(7.0, 4.0, 0.0, 0.0, 4.0, 0.0, 0.0, 1.0)   # beyond b: away from the end
    (0.6, 0.8, -5.0, 5.0)
    >>> wall_barriers(2.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.5, 10.0)  # on the wall: unsafe, finite
    (1.0, 0.0, 5.0, -0.5)
    """
    xp = xp or namespace(sx, sy, ax, ay, bx, by, clearance, alpha)
    qx, qy = segment_closest(sx, sy, ax, ay, bx, by, xp)
    return _barrier(sx - qx, sy - qy, clearance, alpha, xp)


def segments_cross(p0x, p0y, p1x, p1y, ax, ay, bx, by):
    """True where the segment [p0, p1] meets the segment [a, b] (touching included).

    The orientation test: each segment's end points are not strictly on one
    side of the other's line, and their bounding boxes overlap (which
    decides the collinear case). Exact signs for the products of floats up
    to rounding. Floats or arrays (elementwise with broadcasting).

    Examples
    --------
    >>> segments_cross(0.0, -1.0, 0.0, 1.0, -1.0, 0.0, 1.0, 0.0)       # an X
    True
    >>> segments_cross(0.0, 0.5, 0.0, 1.0, -1.0, 0.0, 1.0, 0.0)        # above: no
    False
    >>> segments_cross(np.array([2.0, 0.5]), 0.0, np.array([3.0, 1.5]), 0.0,
    ...                0.0, 0.0, 1.0, 0.0).tolist()                    # collinear
    [False, True]
    """
    def orient(ux, uy, vx, vy, wx, wy):
        return (vx - ux) * (wy - uy) - (vy - uy) * (wx - ux)

    o1 = orient(ax, ay, bx, by, p0x, p0y)
    o2 = orient(ax, ay, bx, by, p1x, p1y)
    o3 = orient(p0x, p0y, p1x, p1y, ax, ay)
    o4 = orient(p0x, p0y, p1x, p1y, bx, by)
    lo, hi = np.minimum, np.maximum
    boxes = ((lo(p0x, p1x) <= hi(ax, bx)) & (lo(ax, bx) <= hi(p0x, p1x))
             & (lo(p0y, p1y) <= hi(ay, by)) & (lo(ay, by) <= hi(p0y, p1y)))
    out = (o1 * o2 <= 0.0) & (o3 * o4 <= 0.0) & boxes
    return bool(out) if np.ndim(out) == 0 else out


def inside_polygon(x, y, px, py):
    """True where ``(x, y)`` is strictly inside the closed polygon of vertices ``(px, py)``.

    The even-odd rule: a horizontal ray from the point crosses the boundary
    an odd number of times. A point exactly on the boundary may fall either
    way (a contact is judged on the distance to the segments anyway,
    :func:`segment_distance`). ``x, y`` floats or arrays (any shape); the
    polygon's vertices in order, not repeating the first. NaN is outside.

    Examples
    --------
    >>> sq = [0.0, 2.0, 2.0, 0.0], [0.0, 0.0, 2.0, 2.0]
    >>> inside_polygon(np.array([1.0, 3.0, np.nan]), np.array([1.0, 1.0, 1.0]), *sq).tolist()
    [True, False, False]
    >>> u = [0.0, 3.0, 3.0, 2.0, 2.0, 1.0, 1.0, 0.0], [0.0, 0.0, 3.0, 3.0, 1.0, 1.0, 3.0, 3.0]
    >>> inside_polygon(np.array([1.5, 0.5, 2.5]), np.array([2.0, 2.0, 2.0]), *u).tolist()  # a U
    [False, True, True]
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    odd = np.zeros(np.broadcast(x, y).shape, dtype=bool)
    n = px.size
    for k in range(n):
        x0, y0, x1, y1 = px[k], py[k], px[(k + 1) % n], py[(k + 1) % n]
        if y0 == y1:
            continue  # a horizontal edge is never crossed by the horizontal ray
        crosses = (y0 > y) != (y1 > y)
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        odd ^= crosses & (x < xc)
    return odd


def pack_constraints(ax, ay, b, h, keep, n_constraints):
    """Keep, per robot, the ``n_constraints`` kept rows of smallest h, padded with :data:`PAD`.

    ``ax, ay, b, h, keep`` have shape (N, K) (e.g. obstacles and neighbours
    side by side; ``keep`` False for a robot's own pair and for neighbours
    beyond sensing range). Returns ``(ax, ay, b, dropped)``: arrays of shape
    (N, n_constraints), the rows of each robot in increasing h (ties in
    column order), and the number of kept rows that did not fit (shape (N,)).
    A dropped row is not enforced: choose ``n_constraints`` so that
    ``dropped`` stays 0, or accept that the farthest barriers go unchecked.

    Examples
    --------
    >>> h = np.array([[3.0, 1.0, 2.0]])
    >>> ax, ay, b, dropped = pack_constraints(h * 0 + 1, h * 0, -h, h, h < 2.5, 3)
    >>> b.tolist(), ax.tolist(), dropped.tolist()
    ([[-1.0, -2.0, -inf]], [[1.0, 1.0, 0.0]], [0])
    >>> pack_constraints(h * 0 + 1, h * 0, -h, h, h > 0, 1)[2:]
    (array([[-1.]]), array([2]))
    """
    ax, ay, b, h, keep = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (ax, ay, b, h)),
                                             np.asarray(keep, dtype=bool))
    if ax.ndim != 2:
        raise ValueError("pack_constraints expects arrays of shape (N, K)")
    N, K = ax.shape
    n = int(n_constraints)
    if n < 0:
        raise ValueError("n_constraints must be >= 0")
    key = np.where(keep, h, _INF)
    order = np.argsort(key, axis=1, kind="stable")[:, :n]
    used = np.take_along_axis(keep, order, axis=1)
    out = [np.where(used, np.take_along_axis(v, order, axis=1), pad)
           for v, pad in zip((ax, ay, b), PAD)]
    if order.shape[1] < n:
        extra = n - order.shape[1]
        out = [np.concatenate([v, np.full((N, extra), pad)], axis=1) for v, pad in zip(out, PAD)]
    dropped = keep.sum(axis=1) - used.sum(axis=1)
    return out[0], out[1], out[2], dropped


# ---------------------------------------------------------------- the QP

def filter_velocity(nu_x, nu_y, ax, ay, b):
    """The exact minimiser of ``|nu - nu_nom|^2`` subject to ``a_k . nu >= b_k``.

    Parameters
    ----------
    nu_x, nu_y : float or ndarray, shape (N,)
        The nominal velocity nu_nom of one robot (floats) or of N robots.
    ax, ay, b : sequence of float, or ndarray of shape (N, M)
        The constraint rows: for one robot, M floats each; for N robots,
        arrays of shape (N, M), one row per robot, with unused slots padded
        by :data:`PAD` (``a = 0, b = -inf``).

    Returns
    -------
    nu_x, nu_y : float or ndarray, shape (N,)
        The filtered velocity.
    active : bool or ndarray of bool
        True where some constraint is active at ``nu`` (at its boundary up to
        the rounding slack, or violated when infeasible).
    feasible : bool or ndarray of bool
        False where no candidate satisfies every row: then ``nu`` is the
        least-violating candidate (see the module docstring), never NaN.

    Notes
    -----
    The candidates are tried in three stages, each returning the closest
    feasible candidate of its kind: nu_nom; the projections on the violated
    lines (a feasible projection on line k is the minimiser, since the
    feasible set lies in half-plane k); the vertices with KKT multipliers
    >= 0. Floats (one robot) take a pure-Python path, arrays a vectorised
    numpy path over robots; both evaluate the same expressions in the same
    order and give the same bits. The array path costs about 2 ms for
    N = 1000 robots with M = 8 rows when nearly every nu_nom is infeasible,
    a fraction of that when few are; one robot on floats about 40 us.

    Examples
    --------
    One half-plane ``nu_x >= -1``: the projection.

    >>> filter_velocity(-3.0, 2.0, [1.0], [0.0], [-1.0])
    (-1.0, 2.0, True, True)
    >>> filter_velocity(0.5, 2.0, [1.0], [0.0], [-1.0])     # nu_nom is feasible
    (0.5, 2.0, False, True)

    A wedge: the vertex of the two lines.

    >>> filter_velocity(-2.0, -2.0, [1.0, 0.0], [0.0, 1.0], [-1.0, -0.5])
    (-1.0, -0.5, True, True)

    Many robots at once, unused slots padded:

    >>> inf = float("inf")
    >>> out = filter_velocity(np.array([-3.0, 0.5]), np.array([2.0, 2.0]),
    ...                       np.array([[1.0, 0.0], [1.0, 0.0]]), np.zeros((2, 2)),
    ...                       np.array([[-1.0, -inf], [-1.0, -inf]]))
    >>> [v.tolist() for v in out]
    [[-1.0, 0.5], [2.0, 2.0], [True, False], [True, True]]

    An empty intersection (``nu_x >= 1`` and ``nu_x <= -1``): flagged, not NaN.

    >>> filter_velocity(0.0, 0.0, [1.0, -1.0], [0.0, 0.0], [1.0, 1.0])
    (0.0, 0.0, True, False)
    """
    if isinstance(nu_x, np.ndarray) or isinstance(nu_y, np.ndarray):
        return _filter_arrays(nu_x, nu_y, ax, ay, b)
    return _filter_floats(float(nu_x), float(nu_y), [float(v) for v in ax],
                          [float(v) for v in ay], [float(v) for v in b])


def _first(c):
    return c[0]


def _filter_floats(nx, ny, ax, ay, b):
    """One robot, Python floats: the expressions of :func:`_filter_arrays`, in its order."""
    M = len(ax)
    if len(ay) != M or len(b) != M:
        raise ValueError("ax, ay and b must have the same length")
    isfin = math.isfinite
    if not (isfin(nx) and isfin(ny)) or not all(
            isfin(x) and isfin(y) and z == z for x, y, z in zip(ax, ay, b)):
        return math.nan, math.nan, False, False
    ux, uy, ug, live, lo, hi = [], [], [], [], [], []
    unsat = False  # some row a = 0, b > 0
    for x, y, z in zip(ax, ay, b):
        n2 = x * x + y * y
        usable = n2 > 0.0
        inv = 1.0 / math.sqrt(n2) if usable else 1.0
        x, y, z = x * inv, y * inv, z * inv
        fin = isfin(z)
        g = z if fin else 0.0
        ux.append(x)
        uy.append(y)
        ug.append(g)
        live.append(usable and fin)
        lo.append((z - SLACK * abs(g) if fin else z) if usable else -_INF)
        hi.append((g + SLACK * abs(g) if fin else z) if usable else -_INF)  # -inf: never active
        unsat = unsat or (not usable and z > 0.0)
    s_nom = abs(nx) + abs(ny)
    rows = range(M)

    def worst(cx, cy):  # min_k (u_k . c - lo_k); +inf if no row binds
        m = _INF
        for k in rows:
            v = ux[k] * cx + uy[k] * cy - lo[k]
            if v < m:
                m = v
        return m

    def finish(cx, cy, found):
        tol = SLACK * (abs(cx) + abs(cy) + s_nom)
        active = False
        for k in rows:
            if ux[k] * cx + uy[k] * cy - hi[k] <= tol:
                active = True
                break
        return cx, cy, active, found and not unsat

    w0 = worst(nx, ny)
    if w0 >= -SLACK * (abs(nx) + abs(ny) + s_nom):
        return finish(nx, ny, True)
    r = [ug[k] - (ux[k] * nx + uy[k] * ny) if live[k] else 0.0 for k in rows]
    singles = []  # (distance^2, cx, cy) of the projections on violated lines
    for k in rows:
        if live[k] and r[k] > 0.0:
            t = r[k]
            singles.append((t * t, nx + t * ux[k], ny + t * uy[k]))
    for _, cx, cy in sorted(singles, key=_first):  # stable: ties keep the order of k
        if worst(cx, cy) >= -SLACK * (abs(cx) + abs(cy) + s_nom):
            return finish(cx, cy, True)
    pairs = []  # (distance^2, cx, cy, kkt) of every vertex, pairs k < l
    for k in rows:
        if not live[k]:
            continue
        for l in range(k + 1, M):
            if not live[l]:
                continue
            det = ux[k] * uy[l] - uy[k] * ux[l]
            if not abs(det) > PARALLEL:
                continue
            cos = ux[k] * ux[l] + uy[k] * uy[l]
            kkt = (r[k] - cos * r[l] >= 0.0) and (r[l] - cos * r[k] >= 0.0)
            vx = (ug[k] * uy[l] - ug[l] * uy[k]) / det
            vy = (ux[k] * ug[l] - ux[l] * ug[k]) / det
            dx, dy = vx - nx, vy - ny
            pairs.append((dx * dx + dy * dy, vx, vy, kkt))
    for _, cx, cy, kkt in sorted(pairs, key=_first):
        if kkt and worst(cx, cy) >= -SLACK * (abs(cx) + abs(cy) + s_nom):
            return finish(cx, cy, True)
    # infeasible: the candidate of largest worst residual, first on ties (nu_nom first)
    best, bx, by = w0, nx, ny
    for c in singles + pairs:
        m = worst(c[1], c[2])
        if m > best:
            best, bx, by = m, c[1], c[2]
    return finish(bx, by, False)


def _filter_arrays(nu_x, nu_y, ax, ay, b):
    """N robots at once: numpy, vectorised over robots and candidates.

    Works on transposed copies of shape (M, N): each constraint slot is a
    contiguous row, and every pass is over contiguous memory.
    """
    nx = np.asarray(nu_x, dtype=float)
    ny = np.asarray(nu_y, dtype=float)
    if nx.ndim != 1 or ny.shape != nx.shape:
        raise ValueError("nu_x and nu_y must be arrays of the same shape (N,)")
    N = nx.shape[0]
    ax, ay, b = (np.asarray(v, dtype=float) for v in (ax, ay, b))
    if ax.ndim != 2 or ay.ndim != 2 or b.ndim != 2:
        raise ValueError("ax, ay and b must be arrays of shape (N, M)")
    ax, ay, b = np.broadcast_arrays(ax, ay, b)
    if ax.shape[0] != N:
        raise ValueError(f"ax, ay and b have {ax.shape[0]} rows, nu_x has {N} entries")
    M = ax.shape[1]
    ax, ay, b = (np.ascontiguousarray(v.T) for v in (ax, ay, b))  # (M, N)

    good = (np.isfinite(nx) & np.isfinite(ny)
            & (np.isfinite(ax) & np.isfinite(ay) & ~np.isnan(b)).all(axis=0))
    all_good = bool(good.all())
    if not all_good:  # replace bad robots by a harmless problem, output NaN below
        nx, ny = np.where(good, nx, 0.0), np.where(good, ny, 0.0)
        ax, ay, b = np.where(good, ax, 0.0), np.where(good, ay, 0.0), np.where(good, b, -_INF)

    n2 = ax * ax + ay * ay
    usable = n2 > 0.0
    inv = 1.0 / np.sqrt(np.where(usable, n2, 1.0))
    ux, uy, ub = ax * inv, ay * inv, b * inv
    fin = np.isfinite(ub)
    live = usable & fin
    ug = np.where(fin, ub, 0.0)
    absg = np.abs(ug)
    lo = np.where(usable, np.where(fin, ub - SLACK * absg, ub), -_INF)
    hi = np.where(usable, np.where(fin, ug + SLACK * absg, ub), -_INF)  # -inf: never active
    unsat = (~usable & (ub > 0.0)).any(axis=0)
    s_nom = np.abs(nx) + np.abs(ny)

    ox, oy = nx.copy(), ny.copy()
    found = np.ones(N, dtype=bool)
    if M > 0:
        w0 = _worst(ux, uy, lo, nx, ny)
        todo = np.flatnonzero(~(w0 >= -SLACK * (np.abs(nx) + np.abs(ny) + s_nom)))
        step = max(16, _CHUNK // max(1, M * (M - 1) // 2))
        for j in range(0, todo.size, step):
            idx = todo[j:j + step]
            sub = [v[:, idx] for v in (ux, uy, ug, live, lo)]
            ox[idx], oy[idx], found[idx] = _candidates(nx[idx], ny[idx], *sub, s_nom[idx],
                                                       w0[idx])

    s = np.abs(ox) + np.abs(oy) + s_nom
    active = (ux * ox + uy * oy - hi <= SLACK * s).any(axis=0)
    feasible = found & ~unsat
    if not all_good:
        ox, oy = np.where(good, ox, math.nan), np.where(good, oy, math.nan)
        active, feasible = active & good, feasible & good
    return ox, oy, active, feasible


def _worst(ux, uy, lo, cx, cy):
    """``min_k (u_k . c - lo_k)`` for rows of shape (M, n) and candidates of shape (..., n).

    A loop over the few k into preallocated buffers: M passes over contiguous
    arrays are several times faster than a reduction over a short axis.
    """
    out = ux[0] * cx
    v = uy[0] * cy
    out += v
    out -= lo[0]
    w = np.empty_like(out)
    for x, y, z in zip(ux[1:], uy[1:], lo[1:]):
        np.multiply(x, cx, out=w)
        np.multiply(y, cy, out=v)
        w += v
        w -= z
        np.minimum(out, w, out=out)
    return out


_PAIRS = {}
#: Elements (pairs x robots) per pass of the candidate stage. Its temporaries
#: then stay small (<= 96 kB): larger ones are fresh pages from the system at
#: every numpy operation, several times slower per element.
_CHUNK = 12000


def _pairs(M):
    """The pairs k < l of M rows in the order of :func:`numpy.triu_indices`, cached."""
    if M not in _PAIRS:
        _PAIRS[M] = np.triu_indices(M, 1)
    return _PAIRS[M]


def _candidates(nx, ny, ux, uy, ug, live, lo, s_nom, w0):
    """Stages 2-3 and the fallback for robots whose nu_nom is infeasible.

    Rows have shape (M, n). Returns ``(nu_x, nu_y, found)``; ``w0`` is the
    worst residual at nu_nom (for the fallback). Only the candidates that can
    win (projections on violated lines, vertices with KKT multipliers >= 0)
    are checked against every row: they are gathered into flat arrays first.
    """
    M, n = ux.shape
    cols = np.arange(n)
    r = np.where(live, ug - (ux * nx + uy * ny), 0.0)
    single = live & (r > 0.0)

    # stage 2: the projections on the violated lines
    ks, cs = np.nonzero(single)
    t = r[ks, cs]
    px, py = nx[cs] + t * ux[ks, cs], ny[cs] + t * uy[ks, cs]
    ok = (_worst(ux[:, cs], uy[:, cs], lo[:, cs], px, py)
          >= -SLACK * (np.abs(px) + np.abs(py) + s_nom[cs]))
    key = np.full((M, n), _INF)
    key[ks[ok], cs[ok]] = (t * t)[ok]
    CX, CY = np.zeros((M, n)), np.zeros((M, n))
    CX[ks, cs], CY[ks, cs] = px, py
    best = np.argmin(key, axis=0)
    found = key[best, cols] < _INF
    cx, cy = np.where(found, CX[best, cols], nx), np.where(found, CY[best, cols], ny)
    rest = np.flatnonzero(~found)
    ik, il = _pairs(M)
    if rest.size == 0 or ik.size == 0:
        lost = rest
    else:
        # stage 3: the vertices, for the robots that no projection served
        n3 = rest.size
        ux3, uy3, ug3, lo3, r3 = ux[:, rest], uy[:, rest], ug[:, rest], lo[:, rest], r[:, rest]
        pair, kkt = _pair_masks(ux3, uy3, r3, live[:, rest], ik, il)
        ps, cs = np.nonzero(kkt)
        k, l = ik[ps], il[ps]
        vx, vy = _vertex(ux3[k, cs], uy3[k, cs], ux3[l, cs], uy3[l, cs], ug3[k, cs], ug3[l, cs])
        dx, dy = vx - nx[rest][cs], vy - ny[rest][cs]
        ok = (_worst(ux3[:, cs], uy3[:, cs], lo3[:, cs], vx, vy)
              >= -SLACK * (np.abs(vx) + np.abs(vy) + s_nom[rest][cs]))
        key = np.full((ik.size, n3), _INF)
        key[ps[ok], cs[ok]] = (dx * dx + dy * dy)[ok]
        VX, VY = np.zeros((ik.size, n3)), np.zeros((ik.size, n3))
        VX[ps, cs], VY[ps, cs] = vx, vy
        c3 = np.arange(n3)
        best = np.argmin(key, axis=0)
        got = key[best, c3] < _INF
        found[rest] = got
        cx[rest] = np.where(got, VX[best, c3], cx[rest])
        cy[rest] = np.where(got, VY[best, c3], cy[rest])
        lost = rest[~got]
    if lost.size == 0:
        return cx, cy, found

    # infeasible: the candidate of largest worst residual, first on ties (nu_nom first)
    uxa, uya, uga, loa, ra = ux[:, lost], uy[:, lost], ug[:, lost], lo[:, lost], r[:, lost]
    nxa, nya, sa = nx[lost], ny[lost], single[:, lost]
    t = np.where(sa, ra, 0.0)
    px, py = nxa + t * uxa, nya + t * uya
    parts_w = [w0[lost][None], np.where(sa, _worst(uxa, uya, loa, px, py), -_INF)]
    parts_x, parts_y = [nxa[None], px], [nya[None], py]
    if ik.size:
        pair, _ = _pair_masks(uxa, uya, ra, live[:, lost], ik, il)
        vx, vy = _vertex(uxa[ik], uya[ik], uxa[il], uya[il], uga[ik], uga[il], pair)
        parts_w.append(np.where(pair, _worst(uxa, uya, loa, vx, vy), -_INF))
        parts_x.append(vx)
        parts_y.append(vy)
    pick = np.argmax(np.concatenate(parts_w), axis=0)
    ca = np.arange(lost.size)
    cx[lost] = np.concatenate(parts_x)[pick, ca]
    cy[lost] = np.concatenate(parts_y)[pick, ca]
    return cx, cy, found


def _pair_masks(ux, uy, r, live, ik, il):
    """Pairs with independent normals, and those of them with KKT multipliers >= 0.

    For unit normals a_k, a_l with cos = a_k . a_l, the multipliers of the
    vertex are (r_k - cos r_l, r_l - cos r_k)/det^2, r the residuals at nu_nom.
    """
    uxk, uyk, uxl, uyl = ux[ik], uy[ik], ux[il], uy[il]
    det = uxk * uyl - uyk * uxl
    cos = uxk * uxl + uyk * uyl
    rk, rl = r[ik], r[il]
    pair = live[ik] & live[il] & (np.abs(det) > PARALLEL)
    return pair, pair & (rk - cos * rl >= 0.0) & (rl - cos * rk >= 0.0)


def _vertex(uxk, uyk, uxl, uyl, bk, bl, pair=None):
    """The intersection of the lines a_k . nu = b_k and a_l . nu = b_l (Cramer's rule).

    ``pair`` (optional) marks the entries with independent normals; the others
    get a finite placeholder, never a division by zero.
    """
    det = uxk * uyl - uyk * uxl
    if pair is not None:
        det = np.where(pair, det, 1.0)
    return (bk * uyl - bl * uyk) / det, (uxk * bl - uxl * bk) / det


# ---------------------------------------------------------------- the block

def safety_inputs(n_constraints):
    """Input names of :func:`make_safety_filter`: nu_nom, then ``a_x_k, a_y_k, b_k`` per slot.

    Examples
    --------
    >>> safety_inputs(2)
    ['nu_nom_x', 'nu_nom_y', 'a_x_0', 'a_y_0', 'b_0', 'a_x_1', 'a_y_1', 'b_1']
    """
    names = ["nu_nom_x", "nu_nom_y"]
    for k in range(int(n_constraints)):
        names += [f"a_x_{k}", f"a_y_{k}", f"b_{k}"]
    return names


def safety_output(t, x, u, params=None):
    """Outputs ``nu_x, nu_y, cbf_active, cbf_feasible`` for the inputs of :func:`safety_inputs`."""
    u = [float(v) for v in u]
    nx, ny, active, feasible = filter_velocity(u[0], u[1], u[2::3], u[3::3], u[4::3])
    return np.array([nx, ny, float(active), float(feasible)])


def make_safety_filter(name, n_constraints, dt=None):
    """Static safety-filter block, docs/departures.md §16.

    Parameters
    ----------
    name : str
        System name, e.g. ``"cbf_r1"``.
    n_constraints : int
        The number of constraint slots; wire an unused slot to :data:`PAD`
        (``a = 0, b = -inf``).
    dt : None, 0, True or float
        The block's time base: 0 (continuous) unless given, as for the other
        static blocks of a sampled loop.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs :func:`safety_inputs`; outputs ``nu_x, nu_y, cbf_active,
        cbf_feasible`` (the flags as 1.0 or 0.0), from :func:`filter_velocity`.

    Examples
    --------
    >>> cbf = make_safety_filter("cbf_r1", 2)
    >>> cbf.output(0.0, [], [-3.0, 2.0, 1.0, 0.0, -1.0, 0.0, 0.0, -np.inf]).tolist()
    [-1.0, 2.0, 1.0, 1.0]
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    n = int(n_constraints)
    if n < 0:
        raise ValueError("n_constraints must be >= 0")
    return ct.nlsys(None, safety_output, inputs=safety_inputs(n), outputs=OUTPUTS, name=name,
                    dt=0 if dt is None else dt)  # dt: a static block of a sampled loop
