"""A leader that follows waypoints: the C² cubic spline through them (docs/departures.md §22).

Waypoints W_0 ... W_n at a speed v (m/s) give knots at the cumulative chord
length over the speed, ``t_k = (|W_1 - W_0| + ... + |W_k - W_(k-1)|) / v``,
and the reference ``s_r(t)`` is the cubic spline through ``(t_k, W_k)``
(:class:`scipy.interpolate.CubicSpline`):

- open path (``closed=False``): natural end conditions (s_r'' = 0 at both
  ends), defined for 0 <= t <= t_n (a longer run is refused by the reader);
- closed path: W_0 is appended after W_n and the spline is periodic, so the
  leader goes round and round with period t_n (the closing segment included).

The spline is C², so s_r_dot and s_r_ddot are exact (its own derivatives),
and with them theta_r and theta_r_dot (:func:`blocks.reference.heading`).
For (9) and the estimator the path is ``rho(t) = spline(t)`` with
``a = (1, 1)`` and ``d = (0, 0)``: :attr:`WaypointPath.rho` is that pair of
basis functions, which the reference block takes like any other.

Examples
--------
>>> path = WaypointPath([[0.0, 0.0], [3.0, 4.0]], speed=0.5)    # 5 m at 0.5 m/s
>>> path.knots.tolist(), path.duration
([0.0, 10.0], 10.0)
>>> rx, ry = path.rho
>>> rx.jet(4.0), ry.jet(4.0)          # a straight segment: constant velocity (0.3, 0.4)
((1.2, 0.3, 0.0), (1.6, 0.4, 0.0))
>>> loop = WaypointPath([[0, 0], [4, 0], [4, 3]], speed=1.0, closed=True)
>>> loop.duration                     # 4 + 3 + 5 m, back to the start
12.0
>>> [round(v, 12) for v in loop(12.0 + 1.5)] == [round(v, 12) for v in loop(1.5)]
True
>>> WaypointPath([[0, 0], [1, 1], [1, 1]], speed=1.0)
Traceback (most recent call last):
...
blocks.waypoints.WaypointError: waypoints[2]: repeats waypoints[1] [1.0, 1.0]: a segment of length 0 has no direction
"""

import math

import numpy as np

__all__ = ["WaypointError", "WaypointPath"]

#: Samples per segment on which a path is checked for a reversal (a cusp, where the
#: velocity passes through 0 and theta_r is undefined).
CHECK_SAMPLES = 64


class WaypointError(ValueError):
    """Waypoints that make no path: ``where`` names the part (``waypoints[2]``, ``speed``,
    ``closed``) and ``reason`` says why; ``str()`` is ``"<where>: <reason>"``."""

    def __init__(self, where, reason):
        self.where, self.reason = str(where), str(reason)
        super().__init__(f"{self.where}: {self.reason}")

    def __reduce__(self):
        return (type(self), (self.where, self.reason))


class WaypointPath:
    """The reference ``s_r(t)``: the cubic spline through waypoints at a speed.

    Parameters
    ----------
    points : sequence of (x, y)
        The waypoints W_0 ... W_n (m): at least 2, finite, no two consecutive
        equal (a closed path: nor the last and the first, and at least 3).
    speed : float
        v > 0 (m/s): the knots are the cumulative chord lengths over v.
    closed : bool
        Periodic through W_0 again (period :attr:`duration`); else natural ends.

    Raises
    ------
    WaypointError
        For any of the above, and for a path that reverses on itself (its
        velocity passes through 0: theta_r is undefined there).

    Attributes
    ----------
    points : tuple of (float, float)
        The waypoints as given (a closed path without the appended W_0).
    knots : numpy.ndarray
        t_0 = 0 ... t_n (a closed path: one more, the return to W_0).
    duration : float
        The last knot: an open path's end, a closed path's period (s).
    length : float
        The polyline's length through the waypoints (m), ``speed * duration``.
    rho : (basis, basis)
        x(t) and y(t) as basis functions (``__call__``, ``d1``, ``d2``,
        ``jet``), for :func:`blocks.reference.reference_tuple` with a = (1, 1).
    """

    def __init__(self, points, speed, closed=False):
        from scipy.interpolate import CubicSpline

        pts = _points(points)
        if isinstance(speed, bool) or not isinstance(speed, (int, float, np.floating,
                                                             np.integer)):
            raise WaypointError("speed", f"must be a number, got {type(speed).__name__}")
        speed = float(speed)
        if not (math.isfinite(speed) and speed > 0):
            raise WaypointError("speed", f"must be a finite number > 0 (m/s), got {speed:g}")
        closed = bool(closed)
        if closed and len(pts) < 3:
            raise WaypointError("waypoints", f"a closed path needs at least 3 waypoints (it "
                                f"would go back on itself), got {len(pts)}")
        if closed and pts[-1] == pts[0]:
            raise WaypointError(f"waypoints[{len(pts) - 1}]", f"repeats waypoints[0] "
                                f"{list(pts[0])}: a closed path returns to its first point "
                                "itself (do not repeat it)")
        self.points, self.speed, self.closed = pts, speed, closed
        nodes = np.array(pts + (pts[:1] if closed else ()), dtype=float)
        chords = np.hypot(*np.diff(nodes, axis=0).T)
        self.length = float(chords.sum())
        self.knots = np.concatenate([[0.0], np.cumsum(chords)]) / speed
        self.knots.setflags(write=False)
        self.duration = float(self.knots[-1])
        self.spline = CubicSpline(self.knots, nodes, bc_type="periodic" if closed else "natural",
                                  extrapolate="periodic" if closed else True)
        self._d1, self._d2 = self.spline.derivative(1), self.spline.derivative(2)
        self._at, self._jet = None, None
        self.rho = (_Coordinate(self, 0), _Coordinate(self, 1))
        self._check_no_reversal()

    def __call__(self, t):
        """s_r(t): two floats for a float t, an array (2, K) for (K,) times."""
        if isinstance(t, np.ndarray):
            return self.spline(t).T
        p = self.spline(float(t))
        return float(p[0]), float(p[1])

    def jet(self, t):
        """``((x, y), (x', y'), (x'', y''))`` at a float time t, as Python floats (cached)."""
        t = float(t)
        if t != self._at:
            p, v, a = self.spline(t), self._d1(t), self._d2(t)
            self._jet = ((float(p[0]), float(p[1])), (float(v[0]), float(v[1])),
                         (float(a[0]), float(a[1])))
            self._at = t
        return self._jet

    def derivative(self, t, nu):
        """The ``nu``-th derivative (0, 1, 2) at times t: (2,) or (2, K)."""
        f = (self.spline, self._d1, self._d2)[nu]
        return f(np.asarray(t, dtype=float)).T

    def _check_no_reversal(self):
        # theta_r = atan2 of the velocity: a path whose velocity passes through 0 (it goes
        # back on itself) has no heading there. Between two samples 1/64 of a segment apart
        # a smooth turn is small; a turn of more than 90 degrees is the velocity reversing.
        k = self.knots
        t = np.concatenate([np.linspace(k[i], k[i + 1], CHECK_SAMPLES, endpoint=False)
                            for i in range(len(k) - 1)] + [k[-1:]])
        vx, vy = self.derivative(t, 1)
        sp = np.hypot(vx, vy)
        dot = vx[1:] * vx[:-1] + vy[1:] * vy[:-1]
        bad = np.flatnonzero((sp[1:] <= 1e-9 * self.speed) | (sp[:-1] <= 1e-9 * self.speed)
                             | (dot <= 0.0))
        if bad.size:
            at = float(t[bad[0]])
            seg = int(np.searchsorted(k, at, side="right")) - 1
            raise WaypointError("waypoints", f"the spline reverses on itself near t = {at:.4g} s "
                                f"(between waypoints[{seg}] and the next): its velocity passes "
                                "through 0, where the heading theta_r is undefined; do not go "
                                "back along the same line")

    def __repr__(self):
        kind = "closed" if self.closed else "open"
        return (f"WaypointPath({len(self.points)} waypoints, {kind}, {self.length:.4g} m at "
                f"{self.speed:g} m/s, {self.duration:.4g} s)")

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_at"] = state["_jet"] = None
        return state


class _Coordinate:
    """One coordinate of a :class:`WaypointPath` as a basis function of t."""

    __slots__ = ("path", "c", "text")

    def __init__(self, path, c):
        self.path, self.c = path, c
        self.text = f"waypoints.{'xy'[c]}"

    def __call__(self, t):
        if isinstance(t, np.ndarray):
            return self.path.derivative(t, 0)[self.c]
        return self.path.jet(t)[0][self.c]

    def d1(self, t):
        if isinstance(t, np.ndarray):
            return self.path.derivative(t, 1)[self.c]
        return self.path.jet(t)[1][self.c]

    def d2(self, t):
        if isinstance(t, np.ndarray):
            return self.path.derivative(t, 2)[self.c]
        return self.path.jet(t)[2][self.c]

    def jet(self, t):
        """``(value, d/dt, d²/dt²)`` at a float t."""
        p, v, a = self.path.jet(t)
        c = self.c
        return p[c], v[c], a[c]

    def __repr__(self):
        return f"{self.text} of {self.path!r}"


def _points(points):
    """The waypoints as a tuple of float pairs, checked (WaypointError naming the point)."""
    if isinstance(points, np.ndarray):
        points = points.tolist()
    if not isinstance(points, (list, tuple)) or len(points) < 2:
        n = len(points) if isinstance(points, (list, tuple)) else None
        raise WaypointError("waypoints", "needs at least 2 waypoints [x, y]" +
                            ("" if n is None else f", got {n}"))
    pts = []
    for j, q in enumerate(points):
        if not isinstance(q, (list, tuple)) or len(q) != 2:
            raise WaypointError(f"waypoints[{j}]", f"must be a list of 2 numbers [x, y], got "
                                f"{_short(q)}")
        xy = []
        for c, v in enumerate(q):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise WaypointError(f"waypoints[{j}][{c}]", f"must be a number, got "
                                    f"{type(v).__name__}")
            if not math.isfinite(float(v)):
                raise WaypointError(f"waypoints[{j}][{c}]", f"must be finite, got {float(v)}")
            xy.append(float(v))
        pts.append(tuple(xy))
        if j and pts[j] == pts[j - 1]:
            raise WaypointError(f"waypoints[{j}]", f"repeats waypoints[{j - 1}] "
                                f"{list(pts[j - 1])}: a segment of length 0 has no direction")
    return tuple(pts)


def _short(v):
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."
