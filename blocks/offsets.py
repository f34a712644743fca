"""Formation offsets that change (docs/departures.md §21): q_i(t) and its rate q_dot_i(t).

Robot i's target is s_r - q_i (§6). Its offset q_i(t) is one of

- two numbers: a constant offset, q_dot = 0 (the paper's case);
- numbers and expressions in t (:mod:`blocks.expressions`, differentiated
  exactly by its jets): ``("1.5*cos(0.1*t)", "1.5*sin(0.1*t)")`` turns the
  formation;
- a numeric offset reshaped: at t_k, over a duration D_k > 0, it goes from
  the value it has to a new one along the quintic

      sigma(s) = 10 s^3 - 15 s^4 + 6 s^5,   sigma'(s) = 30 s^2 (1 - s)^2,
      s_k = (t - t_k) / D_k clamped to [0, 1],

      q(t)     = q_0 + sum_k (q_k - q_{k-1}) sigma(s_k)
      q_dot(t) = sum_k (q_k - q_{k-1}) sigma'(s_k) / D_k

  (C^2: q, q_dot and q_ddot are continuous). The reshapes of one robot do not
  overlap, so each term is 0 before its start and the whole step after its end:
  during reshape k, q = q_{k-1} + (q_k - q_{k-1}) sigma(s_k), as §21 writes it.

A robot knows its own q_i(t). Its neighbours receive
m_i = s_bar_i + q_i(t) - E_i (:func:`blocks.obstacle_field.exchanged_point`),
and dm_i/dt gains q_dot_i, which the law takes out with the moving
obstacles' term: (I - J_E) nu_i = Omega0 - w, w = q_dot_i + sum_k J_k c_dot_k
(:func:`blocks.controller.known_rate`).

:class:`Offsets` holds every robot's offset, like
:class:`blocks.obstacle_field.Obstacles` holds the obstacles:
:meth:`Offsets.at` gives q and q_dot of all robots at a time (or at many
times), with numpy over robots and reshapes; :func:`make_offset` is the
block of one robot.

Signals
-------
inputs  : none (time-varying)
outputs : ``q_x, q_y, q_dot_x, q_dot_y``

Examples
--------
>>> from blocks.expressions import parse_expression
>>> offs = Offsets([(1.0, 0.0), (parse_expression("cos(t)"), 2.0)],
...                reshapes=[(0, 4.0, 4.0, (3.0, 0.0))])
>>> offs.changing, offs.changes(0), offs.changes(1)
(True, True, True)
>>> qx, qy, qdx, qdy = offs.at(6.0)          # r0 half-way through its reshape, r1 turning
>>> qx.tolist(), qdx.tolist()                # q = 1 + 2 sigma(1/2), q_dot = 2 sigma'(1/2) / 4
([2.0, 0.960170286650366], [0.9375, 0.27941549819892586])
"""

import itertools
import math

import numpy as np

from .numerics import kept, namespace

__all__ = ["quintic", "Offsets", "make_offset", "OUTPUTS"]

OUTPUTS = ["q_x", "q_y", "q_dot_x", "q_dot_y"]

_CACHE = 8  # times whose q, q_dot Offsets.at keeps


def quintic(s, xp=None):
    """``(sigma(s), sigma'(s))`` of the reshape, with s clamped to [0, 1]; floats or arrays.

    sigma(s) = 10 s^3 - 15 s^4 + 6 s^5 rises from 0 to 1 with zero first and
    second derivatives at both ends; sigma'(s) = 30 s^2 (1 - s)^2.

    Examples
    --------
    >>> quintic(0.5), quintic(-1.0), quintic(2.0)
    ((0.5, 1.875), (0.0, 0.0), (1.0, 0.0))
    >>> sig, dsig = quintic(np.array([0.25, 0.75]))
    >>> (sig + sig[::-1]).tolist()           # symmetric about s = 1/2
    [1.0, 1.0]
    """
    xp = xp or namespace(s)
    s = xp.minimum(xp.maximum(s, 0.0), 1.0)
    s2, r = s * s, 1.0 - s
    return s2 * s * (10.0 + s * (-15.0 + 6.0 * s)), 30.0 * s2 * r * r


def _is_expression(f):
    return callable(getattr(f, "d1", None))


class Offsets:
    """Every robot's offset q_i(t): constant, expressions in t, or reshaped (module docstring).

    Parameters
    ----------
    offsets : sequence of pairs
        Per robot, ``(q_x, q_y)``: numbers or expressions in t (objects with
        ``__call__``, ``d1`` and ``jet``, :func:`blocks.expressions.parse_expression`).
    reshapes : sequence of (i, t, duration, (q_x, q_y))
        Robot i's numeric offset goes to ``(q_x, q_y)`` from ``t`` over
        ``duration`` > 0. A robot's reshapes must not overlap; a robot whose
        offset has an expression is not reshaped (ValueError).

    Examples
    --------
    >>> offs = Offsets([(1.0, -1.0), (0.0, 0.0)], reshapes=[(1, 2.0, 1.0, (0.0, 2.0))])
    >>> [q.tolist() for q in offs.at(10.0)]      # after the reshape: the new offset
    [[1.0, 0.0], [-1.0, 2.0], [0.0, 0.0], [0.0, 0.0]]
    >>> Offsets([(1.0, 2.0)]).changing
    False
    """

    __slots__ = ("n", "base", "expressions", "who", "start", "duration", "target", "step",
                 "_changes", "_distinct", "_where", "_cache")

    def __init__(self, offsets, reshapes=()):
        offsets = [tuple(q) for q in offsets]
        n = self.n = len(offsets)
        base = np.zeros((n, 2))
        exprs = []  # (robot, coordinate, expression)
        for i, q in enumerate(offsets):
            if len(q) != 2:
                raise ValueError(f"offset of robot {i} must have 2 entries, got {q!r}")
            for c, f in enumerate(q):
                if _is_expression(f):
                    exprs.append((i, c, f))
                else:
                    base[i, c] = float(f)
        if not np.all(np.isfinite(base)):
            raise ValueError("offsets must be finite")
        with_expr = {i for i, _, _ in exprs}
        steps = sorted(((int(i), float(t0), float(D), tuple(float(v) for v in q))
                        for i, t0, D, q in reshapes), key=lambda s: (s[0], s[1]))
        who, start, dur, target, step = [], [], [], [], []
        now = {}  # robot -> (its offset after its last reshape so far, when that one ends)
        for i, t0, D, q in steps:
            if not 0 <= i < n:
                raise ValueError(f"reshape of robot {i}: there are {n} robots")
            if i in with_expr:
                raise ValueError(f"robot {i}'s offset is an expression in t: it is not reshaped")
            if not (math.isfinite(t0) and math.isfinite(D) and D > 0 and len(q) == 2
                    and all(map(math.isfinite, q))):
                raise ValueError(f"reshape of robot {i}: t, duration > 0 and the new offset must "
                                 f"be finite, got {t0!r}, {D!r}, {q!r}")
            last, end = now.get(i, (tuple(base[i].tolist()), -math.inf))
            if t0 < end:
                raise ValueError(f"reshapes of robot {i} overlap (one starts at {t0:g} s, before "
                                 f"the previous ends at {end:g} s)")
            who.append(i)
            start.append(t0)
            dur.append(D)
            target.append(q)
            step.append((q[0] - last[0], q[1] - last[1]))
            now[i] = (q, t0 + D)
        base.setflags(write=False)
        self.base = base
        #: The expression coordinates: ``(robot, 0 or 1, expression)``.
        self.expressions = tuple(exprs)
        self.who = np.array(who, dtype=np.intp)
        self.start = np.array(start, dtype=float)
        self.duration = np.array(dur, dtype=float)
        self.target = np.array(target, dtype=float).reshape(-1, 2)  # q_k
        self.step = np.array(step, dtype=float).reshape(-1, 2)  # q_k - q_{k-1}
        for a in (self.who, self.start, self.duration, self.target, self.step):
            a.setflags(write=False)
        self._changes = frozenset(with_expr) | frozenset(who)
        # the distinct expressions (one text, one jet per time however many robots share
        # it), and per coordinate the robots that read one and which
        distinct, key_of = [], {}
        where = ([], [], [], [])  # robots of q_x, their expressions; robots of q_y, theirs
        for i, c, f in exprs:
            text = getattr(f, "text", None)
            key = ("text", text) if isinstance(text, str) else ("object", id(f))
            if key not in key_of:
                key_of[key] = len(distinct)
                distinct.append(f)
            where[2 * c].append(i)
            where[2 * c + 1].append(key_of[key])
        self._distinct = tuple(distinct)
        self._where = tuple(np.array(w, dtype=np.intp) for w in where)
        self._cache = {}  # t -> at(t), the last _CACHE times asked for

    @property
    def changing(self):
        """Whether some robot's offset changes with time (q_dot not identically 0)."""
        return bool(self._changes)

    def changes(self, i):
        """Whether robot i's offset changes with time."""
        return i in self._changes

    def at(self, t):
        """``(q_x, q_y, q_dot_x, q_dot_y)`` of every robot at ``t``.

        ``t`` a float: arrays of shape (N,) (expressions evaluated on floats,
        as :meth:`blocks.expressions.Expression.jet` does for one time); an
        array of times (K,): arrays (N, K).

        Each distinct expression is evaluated once per call, however many
        coordinates share it. For a float t the result is kept for the last
        few times asked (an engine asks again at one t: the solver's Newton
        iterations, the Jacobian, the kernels' time inputs), read-only.
        """
        if np.ndim(t) == 0:
            return kept(self._cache, float(t), _CACHE, self._read_only_at)
        return self._at(np.asarray(t, dtype=float).reshape(-1))

    def _read_only_at(self, t):
        got = self._at(t)
        for a in got:
            a.setflags(write=False)
        return got

    def _at(self, t):
        scalar = type(t) is float
        shape = (self.n,) if scalar else (self.n, t.size)
        qx = np.array(np.broadcast_to(self.base[:, 0].reshape(-1, *(() if scalar else (1,))), shape))
        qy = np.array(np.broadcast_to(self.base[:, 1].reshape(-1, *(() if scalar else (1,))), shape))
        dx, dy = np.zeros(shape), np.zeros(shape)
        if self.who.size:
            D = self.duration if scalar else self.duration[:, None]
            s = (t - (self.start if scalar else self.start[:, None])) / D
            sig, dsig = quintic(s, namespace(s))
            rate = dsig / D
            step = self.step if scalar else self.step[:, :, None]
            for out, c in ((qx, 0), (qy, 1)):
                np.add.at(out, self.who, step[:, c] * sig)
            for out, c in ((dx, 0), (dy, 1)):
                np.add.at(out, self.who, step[:, c] * rate)
        if self._distinct:
            # (U, 3) jets at one time, (U, 3, K) at K times
            jets = [f.jet(t) for f in self._distinct]
            jets = (np.fromiter(itertools.chain.from_iterable(jets), float, 3 * len(jets))
                    .reshape(-1, 3) if scalar else np.array(jets, dtype=float))
            rows_x, use_x, rows_y, use_y = self._where
            qx[rows_x], dx[rows_x] = jets[use_x, 0], jets[use_x, 1]
            qy[rows_y], dy[rows_y] = jets[use_y, 0], jets[use_y, 1]
        return qx, qy, dx, dy

    def paths(self, times):
        """q over ``times`` (T,): ``(q_x, q_y)``, each (N, T)."""
        return self.at(np.asarray(times, dtype=float).reshape(-1))[:2]

    def robot(self, i):
        """Robot i's offset alone, as an :class:`Offsets` of one robot."""
        q = [self.base[i, 0], self.base[i, 1]]
        for j, c, f in self.expressions:
            if j == i:
                q[c] = f
        mine = self.who == i
        rs = [(0, t0, D, tuple(q_new)) for t0, D, q_new in zip(
            self.start[mine].tolist(), self.duration[mine].tolist(), self.target[mine].tolist())]
        return Offsets([tuple(q)], rs)

    def __len__(self):
        return self.n

    def __repr__(self):
        return (f"Offsets(n={self.n}, expressions={len(self.expressions)}, "
                f"reshapes={self.who.size})")


def make_offset(name, offset, dt=None):
    """Offset block of one robot: its q_i(t) and q_dot_i(t), a time signal (§21).

    Parameters
    ----------
    name : str
        System name, e.g. ``"offset_r2"``.
    offset : Offsets
        One robot's (:meth:`Offsets.robot`).
    dt : None, 0, True or float
        The block's time base (a static block of a sampled loop takes its T).

    Returns
    -------
    control.NonlinearIOSystem
        A static, time-varying block with no inputs and the outputs
        ``q_x, q_y, q_dot_x, q_dot_y``.

    Examples
    --------
    >>> from blocks.expressions import parse_expression
    >>> blk = make_offset("offset_r1", Offsets([(parse_expression("2*t"), 1.0)]))
    >>> blk.output(3.0, [], []).tolist()
    [6.0, 1.0, 2.0, 0.0]
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    if len(offset) != 1:
        raise ValueError(f"{name}: one robot's offset (Offsets.robot), got {len(offset)}")

    def output(t, x, u, params):
        return np.array([float(v[0]) for v in offset.at(float(t))])

    return ct.nlsys(None, output, inputs=[], outputs=OUTPUTS, name=name,
                    dt=0 if dt is None else dt)  # dt: a static block of a sampled loop
