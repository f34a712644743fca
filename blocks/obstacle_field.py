"""Repulsive obstacle field, equations (7)-(8) and docs/departures.md §10.

For one obstacle with centre c, inner radius r_o, outer radius R_o and
strength zt (the paper's zeta tilde), at distance L = |p - c|:

    B(L) = exp(zt (L - r_o)/(L - R_o))   for r_o < L < R_o,   0 for L >= R_o   (7)
    E(L) = B/(1 - B)                                                        (8)

The field at a point is the vector sum over obstacles of ``E_n(L_n) n_n``
with ``n_n = (p - c_n)/L_n`` pointing away from the obstacle (the reading of
the paper's undefined E_ix, E_iy chosen in docs/departures.md §10). Its Jacobian is

    J_E = sum_n [ E_n'(L) n n^T + (E_n/L)(I - n n^T) ].

``L <= r_o`` is a collision, not a number: the block then outputs a finite
placeholder (E = J = 0) and counts the obstacle in its ``inside`` output;
the controller turns that into a fault flag, and ``formation.simulate`` stops
with the robot, the time and the cause.

Signals
-------
inputs  : ``px``, ``py`` (the point where the field is evaluated, s_bar); with an
          offset that changes also ``q_x``, ``q_y`` (q_i(t), :mod:`blocks.offsets`, §21)
outputs : ``Ex``, ``Ey``, ``Jxx``, ``Jxy``, ``Jyy`` (J_E is symmetric), ``inside``,
          ``m_x``, ``m_y``; with moving obstacles also ``w_x``, ``w_y``
          (:func:`field_drift`, docs/departures.md §18): the block evaluates
          the centres c_k(t) at its own time t.

``m = p + q - E`` is what the robot's neighbours receive (the terms
``s_bar_j + q_j - E_j`` of z_i). It comes out of this block, not out of the
controller, so that no controller reads another controller: the longest
chain of static blocks stays robot -> transformer -> field -> controller
whatever the number of robots (STYLE.md, "Wiring for speed").
"""

import math

import numpy as np

from .numerics import ARRAYS, FLOATS, namespace

__all__ = [
    "potential",
    "obstacle_terms",
    "field_sums",
    "field_drift",
    "field_terms",
    "exchanged_point",
    "Obstacles",
    "field_output",
    "make_obstacle_field",
    "INPUTS",
    "OUTPUTS",
    "MOVING_OUTPUTS",
]

INPUTS = ["px", "py"]
OUTPUTS = ["Ex", "Ey", "Jxx", "Jxy", "Jyy", "inside", "m_x", "m_y"]
#: With moving obstacles the block also outputs :func:`field_drift` (§18).
MOVING_OUTPUTS = ["w_x", "w_y"]

# exp(x) underflows to 0 below about -745; below this B is treated as exactly 0.
_EXP_FLOOR = -700.0


class Obstacles:
    """Immutable, vectorised set of circular obstacles.

    Parameters
    ----------
    centers : array_like, shape (n, 2)
    inner_radius, outer_radius, strength : array_like, shape (n,) or scalar

    Examples
    --------
    >>> obs = Obstacles([[18.0, 6.2], [37.0, -2.4]], 0.5, 2.0, 1.0)
    >>> len(obs), obs.inner_radius.tolist()
    (2, [0.5, 0.5])
    >>> len(Obstacles.none())
    0
    """

    __slots__ = ("centers", "inner_radius", "outer_radius", "strength", "rows", "velocities",
                 "motion")

    def __init__(self, centers, inner_radius, outer_radius, strength=1.0, motion=None,
                 velocities=None):
        # motion: per obstacle a pair of floats or blocks.expressions.Expression in t
        # (docs/departures.md §18); centers are then c_k(0) and at(t) gives the set at t
        if motion is not None:
            motion = tuple(tuple(motion_k) for motion_k in motion)
            if not any(callable(getattr(f, "d1", None)) for row in motion for f in row):
                motion = None  # every coordinate a number: a still obstacle
        if motion is not None and velocities is None:
            centers, velocities = _motion_at(motion, 0.0)
        c = np.asarray(centers, dtype=float).reshape(-1, 2)
        n = c.shape[0]
        r = np.broadcast_to(np.asarray(inner_radius, dtype=float), (n,)).copy()
        R = np.broadcast_to(np.asarray(outer_radius, dtype=float), (n,)).copy()
        z = np.broadcast_to(np.asarray(strength, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(c)):
            raise ValueError("obstacle centers must be finite")
        if np.any(~np.isfinite(r) | (r <= 0)):
            raise ValueError("obstacle inner_radius must be finite and > 0")
        if np.any(~np.isfinite(R) | (R <= r)):
            raise ValueError("obstacle outer_radius must be finite and > inner_radius")
        if np.any(~np.isfinite(z) | (z <= 0)):
            raise ValueError("obstacle strength must be finite and > 0")
        for a in (c, r, R, z):
            a.setflags(write=False)
        self.centers, self.inner_radius, self.outer_radius, self.strength = c, r, R, z
        #: One tuple ``(cx, cy, r_o, R_o, strength)`` of Python floats per obstacle.
        self.rows = tuple(zip(c[:, 0].tolist(), c[:, 1].tolist(), r.tolist(), R.tolist(),
                              z.tolist()))
        #: The centres' velocities c_dot_k, (n, 2), or None for still obstacles.
        self.velocities = None
        if velocities is not None:
            v = np.array(velocities, dtype=float).reshape(n, 2)
            if not np.all(np.isfinite(v)):
                raise ValueError("obstacle velocities must be finite")
            v.setflags(write=False)
            self.velocities = v
        #: The centres as functions of t (pairs of floats or expressions), or None.
        self.motion = motion

    @property
    def moving(self):
        """Whether some centre moves (then :meth:`at` gives the set at a time)."""
        return self.motion is not None

    def paths(self, times):
        """The centres at ``times`` (T,): ``(cx, cy)``, each of shape (n, T).

        Examples
        --------
        >>> from blocks.expressions import parse_expression
        >>> obs = Obstacles([[0.0, 0.0]], 0.5, 2.0, motion=[(parse_expression("0.5*t"), 1.0)])
        >>> cx, cy = obs.paths([0.0, 2.0])
        >>> cx.tolist(), cy.tolist()
        ([[0.0, 1.0]], [[1.0, 1.0]])
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        n = len(self)
        if self.motion is None:
            return (np.repeat(self.centers[:, :1], times.size, axis=1),
                    np.repeat(self.centers[:, 1:], times.size, axis=1))
        out = [[np.broadcast_to(np.asarray(f(times) if callable(getattr(f, "d1", None)) else f,
                                           dtype=float), times.shape) for f in row]
               for row in self.motion]
        cx = np.array([r[0] for r in out], dtype=float).reshape(n, times.size)
        cy = np.array([r[1] for r in out], dtype=float).reshape(n, times.size)
        return cx, cy

    def at(self, t):
        """The obstacles at time ``t``: centres c_k(t) and velocities c_dot_k(t) (§18).

        A still set is returned as it is (the same object, the same numbers).

        Examples
        --------
        >>> from blocks.expressions import parse_expression
        >>> obs = Obstacles([[0.0, 0.0]], 0.5, 2.0, motion=[(parse_expression("3 - 0.5*t"), 1.0)])
        >>> snap = obs.at(2.0)
        >>> snap.centers.tolist(), snap.velocities.tolist(), snap.moving
        ([[2.0, 1.0]], [[-0.5, 0.0]], False)
        >>> still = Obstacles([[1.0, 2.0]], 0.5, 2.0)
        >>> still.at(5.0) is still
        True
        """
        if self.motion is None:
            return self
        c, v = _motion_at(self.motion, float(t))
        return Obstacles(c, self.inner_radius, self.outer_radius, self.strength, velocities=v)

    def motion_at(self, t):
        """The centres and velocities at ``t`` as lists of ``[x, y]`` Python floats (the
        numbers of :meth:`at`, without building a set: the float kernels' time inputs).

        Examples
        --------
        >>> from blocks.expressions import parse_expression
        >>> obs = Obstacles([[0.0, 0.0]], 0.5, 2.0, motion=[(parse_expression("3 - 0.5*t"), 1.0)])
        >>> obs.motion_at(2.0)
        ([[2.0, 1.0]], [[-0.5, 0.0]])
        >>> Obstacles([[1.0, 2.0]], 0.5, 2.0).motion_at(5.0)
        ([[1.0, 2.0]], [[0.0, 0.0]])
        """
        if self.motion is None:
            return self.centers.tolist(), [[0.0, 0.0] for _ in range(len(self))]
        return _motion_at(self.motion, float(t))

    @classmethod
    def none(cls):
        """The empty obstacle set."""
        return cls(np.zeros((0, 2)), np.zeros(0), np.ones(0), np.ones(0))

    def __len__(self):
        return self.centers.shape[0]

    def __repr__(self):
        return f"Obstacles(n={len(self)})"


def _motion_at(motion, t):
    """Centres and velocities ``(K, 2)`` of pairs of numbers or expressions at time t."""
    c = [[float(f(t)) if callable(getattr(f, "d1", None)) else float(f) for f in row]
         for row in motion]
    v = [[float(f.d1(t)) if callable(getattr(f, "d1", None)) else 0.0 for f in row]
         for row in motion]
    return c, v


def potential(L, inner_radius, outer_radius, strength=1.0, xp=None):
    """E(L) of (8) and dE/dL; floats or arrays (elementwise, broadcast), never NaN.

    Returns ``(E, dE, inside)`` where ``inside`` is True where ``L <= r_o``
    (there E and dE are set to 0: a collision is a flag, not a number).
    E is exactly 0 at and beyond R_o, and where exp underflows next to it.

    Examples
    --------
    >>> E, dE, inside = potential(np.array([0.4, 1.0, 2.0, 3.0]), 0.5, 2.0, 1.0)
    >>> inside.tolist()
    [True, False, False, False]
    >>> E[2:].tolist(), dE[2:].tolist()        # exactly 0 at and beyond R_o
    ([0.0, 0.0], [0.0, 0.0])
    >>> B = np.exp((1.0 - 0.5) / (1.0 - 2.0))
    >>> bool(np.isclose(E[1], B / (1 - B)))
    True
    >>> potential(1.0, 0.5, 2.0, 1.0)[0] == float(E[1])    # a float gives floats
    True
    """
    xp = xp or namespace(L, inner_radius, outer_radius, strength)
    r, R, z = inner_radius, outer_radius, strength
    inside = L <= r
    ring = (L > r) & (L < R)
    floats = xp is FLOATS
    if floats and not ring:
        return 0.0, 0.0, inside
    # A float skips each where() whose condition holds (it would return its first value).
    den = L - R  # < 0 in the ring
    if not floats:
        den = xp.where(ring, den, -1.0)
    xarg = z * (L - r) / den  # in (-inf, 0) in the ring
    live = ring & (xarg > _EXP_FLOOR)
    xa = xarg
    if not floats or not live:
        xa = xp.where(live, xarg, _EXP_FLOOR)
    B = xp.exp(xa)
    omb = -xp.expm1(xa)  # 1 - B without cancellation
    pos = omb > 0.0  # omb = 0 only where xarg rounds to 0 at L = r_o+: E = inf
    ombs = omb
    if not floats or not pos:
        ombs = xp.where(pos, omb, 1.0)
    e = B / ombs
    # dB/dL = B zt (r - R)/(L - R)^2 ;  dE/dL = dB/dL / (1 - B)^2
    de = e / ombs * z * (r - R) / (den * den)
    if not floats or not pos:
        e, de = xp.where(pos, e, math.inf), xp.where(pos, de, math.inf)
    if not floats or not live:
        e, de = xp.where(live, e, 0.0), xp.where(live, de, 0.0)
    return e, de, inside


def fold_radius(inner_radius, outer_radius, strength=1.0, margin=0.0):
    """The radius where ``E(L)/L = 1 - margin``: the fold L* of docs/departures.md §10 for 0.

    For one obstacle det(I - J_E) = (1 - E')(1 - E/L) with E' <= 0, and E/L
    decreases from +inf at r_o to 0 at R_o, so the equation has exactly one
    root in (r_o, R_o); beyond it ``1 - E/L > margin`` (for 0 <= margin < 1).
    Found by bisection on :func:`potential` (floats), to the last bit.

    Examples
    --------
    >>> L = fold_radius(0.5, 1.5, 1.0)
    >>> round(L, 3), abs(potential(L, 0.5, 1.5, 1.0)[0] - L) < 1e-12
    (0.923, True)
    >>> fold_radius(0.5, 1.5, 1.0, margin=0.1) > L
    True
    """
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must be in [0, 1), got {margin!r}")
    lo, hi = float(inner_radius), float(outer_radius)
    target = 1.0 - margin
    while True:  # 1 - margin - E(L)/L is < 0 at lo+ and > 0 at hi: bisect to adjacent floats
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            return hi
        e = potential(mid, inner_radius, outer_radius, strength)[0]
        if e / mid > target:
            lo = mid
        else:
            hi = mid


def obstacle_terms(dx, dy, inner_radius, outer_radius, strength, xp=None):
    """One obstacle's share of the field and its Jacobian at ``p = c + (dx, dy)``.

    Returns ``(ex, ey, jxx, jxy, jyy, inside)``: the vector ``E(L) n`` with
    ``n = (p - c)/L`` pointing away from the obstacle, the entries of
    ``E'(L) n n^T + (E/L)(I - n n^T)`` (symmetric: jyx = jxy) and whether
    ``L <= r_o``. Floats or arrays (one entry per robot-obstacle pair).

    Examples
    --------
    >>> ex, ey, jxx, jxy, jyy, inside = obstacle_terms(0.0, 1.0, 0.5, 2.0, 1.0)
    >>> ex == 0.0 and ey > 0 and jxy == 0.0 and not inside
    True
    """
    xp = xp or namespace(dx, dy, inner_radius)
    L = xp.hypot(dx, dy)
    e, de, inside = potential(L, inner_radius, outer_radius, strength, xp)
    if xp is FLOATS and e == 0.0 and de == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, inside
    Ls = L
    if xp is not FLOATS or not L > 0.0:  # no division by 0 (a float at L > 0 skips it)
        Ls = xp.where(L > 0.0, L, 1.0)
    nx, ny = dx / Ls, dy / Ls
    eL = e / Ls
    nxx, nxy, nyy = nx * nx, nx * ny, ny * ny
    terms = (e * nx, e * ny, de * nxx + eL * (1.0 - nxx), de * nxy + eL * (0.0 - nxy),
             de * nyy + eL * (1.0 - nyy))
    if xp is not FLOATS:  # no field: exactly 0, as for a float (even where n is not finite)
        zero = (e == 0.0) & (de == 0.0)
        terms = tuple(xp.where(zero, 0.0, v) for v in terms)
    return terms + (inside,)


def field_sums(px, py, obstacles, xp=None):
    """The field (7)-(8) at s_bar: ``(Ex, Ey, Jxx, Jxy, Jyy, inside)``, summed over obstacles.

    ``px, py`` are one point (floats) or points of any array shape; the
    results have the same shape; ``xp`` (:mod:`blocks.numerics`) may be given. ``inside`` counts the obstacles whose inner
    radius contains the point. For arrays only the (point, obstacle) pairs
    closer than the outer radius are evaluated: elsewhere every term is
    exactly 0.

    Examples
    --------
    >>> obs = Obstacles([[0.0, 0.0], [3.0, 0.0]], 0.5, 2.0, 1.0)
    >>> one = field_sums(1.0, 0.5, obs)
    >>> many = field_sums(np.array([1.0, 9.0]), np.array([0.5, 0.0]), obs)
    >>> bool(np.allclose([v[0] for v in many], one, rtol=1e-13, atol=0)), float(many[0][1])
    (True, 0.0)
    """
    xp = xp or namespace(px, py)
    if xp is not ARRAYS:  # one point (floats, or traced: blocks.trace)
        floats = xp is FLOATS
        Ex = Ey = Jxx = Jxy = Jyy = 0.0
        inside = 0
        for cx, cy, r, R, z in obstacles.rows:
            dx, dy = px - cx, py - cy
            if floats and dx * dx + dy * dy >= R * R:  # beyond R_o every term is exactly 0, (7)
                continue
            ex, ey, jxx, jxy, jyy, ins = obstacle_terms(dx, dy, r, R, z, xp)
            Ex += ex
            Ey += ey
            Jxx += jxx
            Jxy += jxy
            Jyy += jyy
            inside += ins
        return Ex, Ey, Jxx, Jxy, Jyy, inside
    px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
    if px.shape != py.shape:  # broadcast_arrays costs more than the rest on a few points
        px, py = np.broadcast_arrays(px, py)
    shape, n, M = px.shape, px.size, len(obstacles)
    zero = np.zeros(shape)
    if M == 0:
        return zero, zero, zero, zero, zero, zero
    c = obstacles.centers
    dx = px.reshape(-1, 1) - c[:, 0]
    dy = py.reshape(-1, 1) - c[:, 1]
    near = dx * dx + dy * dy < obstacles.outer_radius ** 2
    if not near.any():
        return zero, zero, zero, zero, zero, zero
    cell, ob = np.nonzero(near)
    terms = obstacle_terms(dx[cell, ob], dy[cell, ob], obstacles.inner_radius[ob],
                           obstacles.outer_radius[ob], obstacles.strength[ob], ARRAYS)
    return tuple(np.bincount(cell, weights=np.asarray(w, dtype=float), minlength=n).reshape(shape)
                 for w in terms)


def field_drift(px, py, obstacles, xp=None):
    """The rate of m = s_bar + q - E that nu does not cause: ``w = sum_k J_k c_dot_k`` (§18).

    With E = sum_k e_k(s_bar - c_k), dE/dt = sum_k J_k (nu - c_dot_k), so
    dm/dt = (I - J_E) nu + w; the law asks (I - J_E) nu = Omega0 - w
    (:func:`blocks.controller.law_nominal`, ``drift``). ``obstacles`` is a
    set at one time (:meth:`Obstacles.at`); a still set gives ``(0, 0)``.
    Floats or arrays of points, as :func:`field_sums`.

    Examples
    --------
    >>> obs = Obstacles([[0.0, 0.0]], 0.5, 2.0, velocities=[[0.0, -1.0]])
    >>> wx, wy = field_drift(1.0, 0.0, obs)    # J = diag(E', E/L): w = (0, -E/L)
    >>> E = field_sums(1.0, 0.0, obs)[0]
    >>> wx == 0.0 and abs(wy + E) < 1e-15
    True
    """
    xp = xp or namespace(px, py)
    v = obstacles.velocities
    if xp is not ARRAYS:
        floats = xp is FLOATS
        wx = wy = 0.0
        if v is None:
            return wx, wy
        for (cx, cy, r, R, z), (vx, vy) in zip(obstacles.rows, v.tolist()):
            dx, dy = px - cx, py - cy
            if floats and dx * dx + dy * dy >= R * R:  # traced: no branch on a value
                continue
            _, _, jxx, jxy, jyy, _ = obstacle_terms(dx, dy, r, R, z, xp)
            wx += jxx * vx + jxy * vy
            wy += jxy * vx + jyy * vy
        return wx, wy
    px, py = np.broadcast_arrays(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
    shape, n = px.shape, px.size
    zero = np.zeros(shape)
    if v is None or len(obstacles) == 0:
        return zero, zero
    c = obstacles.centers
    dx = px.reshape(-1, 1) - c[:, 0]
    dy = py.reshape(-1, 1) - c[:, 1]
    near = dx * dx + dy * dy < obstacles.outer_radius ** 2
    if not near.any():
        return zero, zero
    cell, ob = np.nonzero(near)
    _, _, jxx, jxy, jyy, _ = obstacle_terms(dx[cell, ob], dy[cell, ob], obstacles.inner_radius[ob],
                                            obstacles.outer_radius[ob], obstacles.strength[ob],
                                            ARRAYS)
    vx, vy = v[ob, 0], v[ob, 1]
    return tuple(np.bincount(cell, weights=np.asarray(w, dtype=float), minlength=n).reshape(shape)
                 for w in (jxx * vx + jxy * vy, jxy * vx + jyy * vy))


def field_terms(px, py, obstacles):
    """Field vector, Jacobian matrix and collision count at one point.

    :func:`field_sums` arranged as ``(E, J, inside)`` with ``E`` of shape (2,)
    and ``J`` of shape (2, 2).

    Examples
    --------
    >>> obs = Obstacles([[0.0, 0.0]], 0.5, 2.0, 1.0)
    >>> E, J, inside = field_terms(1.0, 0.0, obs)
    >>> bool(E[0] > 0 and E[1] == 0.0), inside   # pushes away from the centre
    (True, 0)
    >>> E, J, inside = field_terms(5.0, 0.0, obs)
    >>> E.tolist(), J.tolist(), inside
    ([0.0, 0.0], [[0.0, 0.0], [0.0, 0.0]], 0)
    """
    Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(float(px), float(py), obstacles)
    return np.array([Ex, Ey]), np.array([[Jxx, Jxy], [Jxy, Jyy]]), int(inside)


def exchanged_point(sx, sy, qx, qy, Ex, Ey):
    """``m = s_bar + q - E``: what a robot's neighbours receive (the terms of z in (13)).

    ``q`` is the robot's offset at that time: a constant, or q_i(t) of an offset
    that changes (:meth:`blocks.offsets.Offsets.at`, docs/departures.md §21), so
    m_j carries q_j(t). Floats or arrays.

    Examples
    --------
    >>> exchanged_point(1.0, 2.0, 3.0, -5.0, 0.5, 0.0)
    (3.5, -3.0)
    """
    return sx + qx - Ex, sy + qy - Ey


def field_output(t, x, u, params):
    """Outputs ``Ex, Ey, Jxx, Jxy, Jyy, inside, m_x, m_y`` at the input point."""
    px, py = float(u[0]), float(u[1])
    Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(px, py, params["obstacles"])
    mx, my = exchanged_point(px, py, *params["offset"], Ex, Ey)
    return np.array([Ex, Ey, Jxx, Jxy, Jyy, float(inside), mx, my])


def make_obstacle_field(name, obstacles=None, offset=(0.0, 0.0), dt=None, offset_inputs=False):
    """Static obstacle-field block, (7)-(8).

    Parameters
    ----------
    name : str
        System name, e.g. ``"field_r1"``.
    obstacles : Obstacles, optional
        The obstacles; none by default (then E = J = 0).
    offset : pair of float
        The robot's formation offset q_i, used only for the ``m`` outputs.
    offset_inputs : bool
        An offset that changes (docs/departures.md §21): the block reads q_i(t)
        as its inputs ``q_x, q_y`` (:func:`blocks.offsets.make_offset`) instead
        of ``offset``.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``px, py``; outputs ``Ex, Ey, Jxx, Jxy, Jyy, inside, m_x, m_y``.

    Examples
    --------
    >>> field = make_obstacle_field("field_r1", Obstacles([[0.0, 0.0]], 0.5, 2.0, 1.0))
    >>> y = field.output(0.0, [], [0.0, 1.0])
    >>> bool(y[1] > 0), float(y[5])
    (True, 0.0)
    >>> float(field.output(0.0, [], [0.1, 0.0])[5])    # inside r_o: flagged, no NaN
    1.0
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    obs = Obstacles.none() if obstacles is None else obstacles
    qx, qy = (float(v) for v in offset)
    local = {"obstacles": obs, "offset": (qx, qy)}
    outputs = OUTPUTS
    inputs = INPUTS + ["q_x", "q_y"] if offset_inputs else INPUTS

    def output(t, x, u, params):
        return field_output(t, x, u, local)

    if offset_inputs:  # §21: q_i(t) as a signal

        def output(t, x, u, params):
            return field_output(t, x, u, {"obstacles": obs, "offset": (float(u[2]), float(u[3]))})

    if obs.moving:  # §18: the set at the block's time t, and the drift w_x, w_y
        outputs = OUTPUTS + MOVING_OUTPUTS

        def output(t, x, u, params):
            q = (float(u[2]), float(u[3])) if offset_inputs else (qx, qy)
            now = {"obstacles": obs.at(t), "offset": q}
            w = field_drift(float(u[0]), float(u[1]), now["obstacles"])
            return np.concatenate([field_output(t, x, u, now), w])

    return ct.nlsys(None, output, inputs=inputs, outputs=outputs, name=name,
                    dt=0 if dt is None else dt)  # dt: a static block of a sampled loop
