"""What every kernel of the fused engine reads: the state layout and the per-robot constants.

:func:`formation_layout` builds one frozen :class:`FormationLayout` per
formation, from the scenario, the checked topology and Lemma 1's P. The
numpy kernel (:class:`formation.engines.fused.FusedFormation`), the scalar
one (:class:`formation.engines.scalar.ScalarKernel`), the compiled ones
(:mod:`formation.engines.compiled`), the sampled loop
(:mod:`formation.engines.sampled`) and the Jacobian's plan
(:class:`formation.engines.jacobian.JacobianPlan`) read it and nothing
else of each other: a new per-robot quantity is one field here and a term
in :mod:`blocks`.

Each quantity is held twice, once per kind of kernel:

- for the float kernels, robot by robot: :attr:`FormationLayout.robots`
  (:class:`RobotSlots`: where the robot's states sit, its amplitudes and
  gains), :attr:`FormationLayout.lu_rows` (the rows of L + U) and
  :attr:`FormationLayout.obstacles`;
- for the array kernels, over all robots: :attr:`FormationLayout.index`,
  :attr:`FormationLayout.omega1`, :attr:`FormationLayout.gains` (stacked),
  :attr:`FormationLayout.LU` (scipy.sparse) and the same obstacles.

The compiled kernels trace the float kernels on a copy whose numbers are
traced values (``dataclasses.replace`` of ``robots``, ``lu_rows`` and
``obstacles``): the structure stays, the numbers become the kernel's inputs.

Time signals
------------
Some numbers of a formation are functions of time only: the centres c_k(t)
and velocities c_dot_k(t) of moving obstacles (docs/departures.md §18), and
the offsets q_i(t) and their rates q_dot_i(t) where an offset changes (§21). They
are :attr:`FormationLayout.time_signals`, each a :class:`TimeSignal`
evaluated *outside* the kernels at every call (:meth:`FormationLayout.time_values`,
the jets of the scenario's expressions) and handed to them as inputs, after
the reference's 12 signals: a kernel's *time inputs* are

    u(t) = (the reference's 12 signals, then every time signal's values, in order)

and a kernel takes u where it took the reference. It places the values
(:meth:`FormationLayout.split_inputs`: a copy of the layout with them in
place) and runs the same blocks functions on that copy. In a traced kernel
the values are inputs like the reference's, so the traced structure does
not depend on them: scenarios that differ only in the centre expressions
share one compiled kernel.

A new time signal joins in two steps: a :class:`TimeSignal` in
:func:`time_signals` (its ``size``, its ``values(t)`` from the scenario's
jets, and ``place(layout, values)`` that puts the values, floats or traced,
into the layout fields the equations read); and, where the equations need a
rate of it (a known rate of m_i goes into the law's ``drift``), the blocks
function that turns it into that term, called where
:class:`formation.engines.scalar.ScalarKernel` and
:func:`formation.engines.sample_step.sample_floats` compute the drift. No
kernel signature changes. The offsets joined so: their signal places q_i in
each robot's ``gains.qx, gains.qy`` (where the constant offset sits) and
q_dot_i in its :attr:`RobotSlots.offset_rate`, which the drift takes through
:func:`blocks.controller.known_rate`.

Examples
--------
>>> from graphs.builder import prepare
>>> lay = formation_layout(*prepare())
>>> lay.names, lay.n, lay.nstates, lay.estimating.tolist()
(('r1', 'r2'), 2, 12, [1])
>>> r2 = lay.robots[1]
>>> lay.state_labels[r2.x], lay.state_labels[r2.estimate]
('robot_r2_x', 'estimator_r2_a_hat_x')
>>> lay.lu_rows             # row i of L + U: (column, entry)
(((0, 1.0),), ((0, -1.0), (1, 1.0)))
"""

import dataclasses
from typing import Any, Mapping

import numpy as np

from blocks.controller import ControllerGains
from blocks.estimator import STATES as ESTIMATOR_STATES
from blocks.reference import OUTPUTS as REFERENCE_OUTPUTS
from blocks.transformer import check_amplitudes
from graphs.builder import ROBOT_OUTPUTS, controller_gains, uses_field

from .barriers import geometry

__all__ = ["RobotSlots", "FormationLayout", "formation_layout", "POSE_STATES", "TimeSignal",
           "ObstaclesAt", "time_signals", "REFERENCE_SIZE"]

#: The reference's signals at the head of a kernel's time inputs (module docstring).
REFERENCE_SIZE = len(REFERENCE_OUTPUTS)

#: A robot's own states, in the order they sit from :attr:`RobotSlots.x` on.
POSE_STATES = ("x", "y", "theta", "zeta")


@dataclasses.dataclass(frozen=True)
class RobotSlots:
    """One robot: where its states sit in the state vector, and its constants.

    Attributes
    ----------
    k : int
        The robot's row of L + U (its place in the topology's followers).
    name : str
    x : int
        Index of its x; y, theta and zeta follow (:data:`POSE_STATES`).
    estimate : int or None
        Index of its a_hat_x; a_hat_y, d_hat_x, d_hat_y follow. None for a
        pinned robot (it has no estimator).
    omega1, omega2 : float
        The amplitudes of its transverse function (3).
    gains : blocks.controller.ControllerGains
        Its constants of (13) and (15); with offsets that change, its ``qx, qy``
        are q_i at the time placed (:func:`time_signals`).
    offset_rate : tuple or None
        ``(q_dot_x, q_dot_y)`` at the time placed where offsets change
        (docs/departures.md §21, :func:`time_signals`); None: a constant offset
        (the layout as built, before any time is placed).
    """

    k: int
    name: str
    x: int
    estimate: Any
    omega1: Any
    omega2: Any
    gains: Any
    offset_rate: Any = None

    @property
    def pose(self):
        """Indices of x, y, theta, zeta."""
        return (self.x, self.x + 1, self.x + 2, self.x + 3)

    @property
    def estimates(self):
        """Indices of a_hat_x, a_hat_y, d_hat_x, d_hat_y, or None."""
        e = self.estimate
        return None if e is None else (e, e + 1, e + 2, e + 3)


@dataclasses.dataclass(frozen=True)
class FormationLayout:
    """The state layout and per-robot constants of one formation (module docstring).

    Attributes
    ----------
    names : tuple of str
        The followers, in the topology's order (row i of L + U is robot i).
    state_labels, output_labels : tuple of str
        The block diagram's labels, in its order.
    x0 : numpy.ndarray
        The initial state, (nstates,).
    initial : Mapping
        The same, by state label.
    index : Mapping of str to numpy.ndarray
        State indices: ``x``, ``y``, ``theta``, ``zeta`` over all robots,
        ``a_hat_x`` .. ``d_hat_y`` over the robots of :attr:`estimating`.
    estimating : numpy.ndarray
        The robots (rows) with an estimator, in order.
    output_rows : Mapping of str to numpy.ndarray
        Rows of :attr:`output_labels`: each robot output over all robots,
        each estimate over :attr:`estimating`, and ``"ref"`` for the
        reference's 12 signals.
    robots : tuple of RobotSlots
        Robot by robot, for the float kernels.
    gains : blocks.controller.ControllerGains
        :meth:`ControllerGains.stack` of the robots' gains: (N,) arrays.
    omega1, omega2 : numpy.ndarray
        The amplitudes over robots.
    LU : scipy.sparse.csr_array
        L + U (``graphs.topology.Topology.M_sparse``).
    lu_rows : tuple
        Its rows as ``((j, (L + U)_ij), ...)`` in column order, for the
        float kernels.
    edges : tuple of numpy.ndarray
        ``(receivers, senders, weights)`` of the robots' graph, row by row.
    obstacles : blocks.obstacle_field.ObstacleSet
        The obstacles of the potential field (none with ``[safety]
        avoidance = "cbf"``).
    estimated_heading : bool
        ``[reference] heading = "estimated"`` (docs/departures.md §7).
    geometry : object or None
        The safety filter's geometry (:func:`formation.engines.barriers.geometry`,
        docs/departures.md §16), or None without the CBF.
    moving : blocks.obstacle_field.Obstacles or None
        Every obstacle of the scenario (field or barrier) when some centre
        moves (docs/departures.md §18-§19): the kernels take
        :meth:`~blocks.obstacle_field.Obstacles.at` of it, and of
        :attr:`obstacles`, at each time. None when every obstacle is still.
    time_signals : tuple of TimeSignal
        The numbers the kernels read that are functions of time only, in the
        order they follow the reference in the kernels' time inputs (module
        docstring); empty when nothing moves.
    offsets : blocks.offsets.Offsets or None
        Every robot's offset q_i(t) with the reshapes, in :attr:`names` order,
        when some offset changes (docs/departures.md §21): the numpy kernel and
        the sampled loop on arrays take :meth:`~blocks.offsets.Offsets.at` of it
        at each time, in place of the gains' constant offset; the float kernels
        take the same numbers as the time signal ``"offsets"``
        (:func:`time_signals`). None when every offset is constant.
    """

    names: tuple
    state_labels: tuple
    output_labels: tuple
    x0: np.ndarray
    initial: Mapping
    index: Mapping
    estimating: np.ndarray
    output_rows: Mapping
    robots: tuple
    gains: Any
    omega1: np.ndarray
    omega2: np.ndarray
    LU: Any
    lu_rows: tuple
    edges: tuple
    obstacles: Any
    estimated_heading: bool
    geometry: Any
    moving: Any = None
    time_signals: tuple = ()
    offsets: Any = None

    @property
    def n(self):
        """The number of robots N."""
        return len(self.names)

    @property
    def estimating_names(self):
        """The names of the robots with an estimator, in order."""
        return tuple(self.names[k] for k in self.estimating.tolist())

    @property
    def nstates(self):
        return len(self.state_labels)

    @property
    def noutputs(self):
        return len(self.output_labels)

    @property
    def time_size(self):
        """How many values the time signals hand the kernels (0: none)."""
        return sum(s.size for s in self.time_signals)

    def time_values(self, t):
        """The time signals' values at ``t``, in order: a tuple of Python floats."""
        out = ()
        for s in self.time_signals:
            out += tuple(s.values(t))
        return out

    def split_inputs(self, u):
        """``(ref, layout)`` of the time inputs ``u`` (module docstring): the reference's
        12 signals, and this layout with the time signals' values ``u[12:]`` in place
        (floats or traced values). Without time signals ``(u, self)``.
        """
        if not self.time_signals:
            return u, self
        lay, at = self, REFERENCE_SIZE
        for s in self.time_signals:
            lay = s.place(lay, u[at:at + s.size])
            at += s.size
        return u[:REFERENCE_SIZE], lay

    def __repr__(self):
        return (f"FormationLayout(robots={self.n}, estimating={self.estimating.size}, "
                f"states={self.nstates}, obstacles={len(self.obstacles)})")


@dataclasses.dataclass(frozen=True)
class TimeSignal:
    """Numbers of the formation that are functions of time only: kernel inputs per call.

    Attributes
    ----------
    name : str
    size : int
        How many values it hands the kernels.
    values : callable
        ``values(t)``: its ``size`` values at time t, Python floats.
    place : callable
        ``place(layout, values)``: a copy of ``layout`` with ``values`` (floats
        or traced values) where the equations read them.
    """

    name: str
    size: int
    values: Any
    place: Any


class ObstaclesAt:
    """What the float kernels read of the field's obstacles at one time.

    ``rows``: ``(cx, cy, r_o, R_o, strength)`` per obstacle, as
    :attr:`blocks.obstacle_field.Obstacles.rows`; ``velocities``: the
    centres' ``(vx, vy)`` per obstacle, or None (still). Floats or traced
    values; :func:`blocks.obstacle_field.field_sums` and
    :func:`~blocks.obstacle_field.field_drift` read it as they read
    :class:`~blocks.obstacle_field.Obstacles`.
    """

    __slots__ = ("rows", "velocities")

    def __init__(self, rows, velocities=None):
        self.rows = tuple(rows)
        self.velocities = None if velocities is None else _Pairs(velocities)

    def __len__(self):
        return len(self.rows)

    def __repr__(self):
        return f"ObstaclesAt(n={len(self)}, moving={self.velocities is not None})"


class _Pairs(tuple):
    """The velocities as a tuple of pairs, read like the array they replace (``tolist``)."""

    def tolist(self):
        return [list(p) for p in self]


def time_signals(obstacles, offsets=None):
    """The :class:`TimeSignal` s of a formation whose field obstacles are ``obstacles`` and
    whose offsets are ``offsets`` (:class:`blocks.offsets.Offsets` in the robots' order, or
    None: every offset constant), in this order:

    - with a moving centre among the obstacles, ``"obstacles"``: 4 values per
      obstacle (cx, cy, vx, vy at t, from :meth:`blocks.obstacle_field.Obstacles.motion_at`;
      a still obstacle's velocity is 0), every obstacle's, so that which one moves
      is not structure. Placed, the layout's ``obstacles`` is an :class:`ObstaclesAt`.
    - with an offset that changes, ``"offsets"``: 4 values per robot (q_x, q_y,
      q_dot_x, q_dot_y at t, from :meth:`blocks.offsets.Offsets.at`), every robot's,
      so that which offset changes, its expressions and the reshapes are not
      structure. Placed, each robot's ``gains.qx, gains.qy`` are q_i and its
      :attr:`RobotSlots.offset_rate` is q_dot_i (docs/departures.md §21).

    Examples
    --------
    >>> from blocks.expressions import parse_expression
    >>> from blocks.obstacle_field import Obstacles
    >>> obs = Obstacles([[0.0, 0.0], [5.0, 1.0]], 0.5, 2.0,
    ...                 motion=[(parse_expression("3 - 0.5*t"), 1.0), (5.0, 1.0)])
    >>> (sig,) = time_signals(obs)
    >>> sig.name, sig.size, sig.values(2.0)
    ('obstacles', 8, (2.0, 1.0, -0.5, 0.0, 5.0, 1.0, 0.0, 0.0))
    >>> time_signals(Obstacles([[0.0, 0.0]], 0.5, 2.0))
    ()
    >>> from blocks.offsets import Offsets
    >>> (sig,) = time_signals(Obstacles([[0.0, 0.0]], 0.5, 2.0),
    ...                       Offsets([(1.0, 0.0), (parse_expression("2*t"), 3.0)]))
    >>> sig.name, sig.size, sig.values(0.5)
    ('offsets', 8, (1.0, 0.0, 0.0, 0.0, 1.0, 3.0, 2.0, 0.0))
    """
    out = ()
    if getattr(obstacles, "moving", False):
        out += (_obstacle_signal(obstacles),)
    if offsets is not None and offsets.changing:
        out += (_offset_signal(offsets),)
    return out


def _obstacle_signal(obstacles):
    K = len(obstacles)

    def values(t):
        c, v = obstacles.motion_at(t)  # the numbers of obstacles.at(t)
        return tuple(q for k in range(K) for q in (c[k][0], c[k][1], v[k][0], v[k][1]))

    def place(layout, vals):
        rows = tuple((vals[4 * k], vals[4 * k + 1]) + tuple(row[2:])
                     for k, row in enumerate(layout.obstacles.rows))
        vel = tuple((vals[4 * k + 2], vals[4 * k + 3]) for k in range(K))
        return dataclasses.replace(layout, obstacles=ObstaclesAt(rows, vel))

    return TimeSignal("obstacles", 4 * K, values, place)


def _offset_signal(offsets):
    N = len(offsets)

    def values(t):
        # robot by robot: q_x, q_y, q_dot_x, q_dot_y (the numbers of offsets.at(t))
        return tuple(np.column_stack(offsets.at(float(t))).ravel().tolist())

    def place(layout, vals):
        robots = tuple(
            dataclasses.replace(r, gains=_with_offset(r.gains, vals[4 * i], vals[4 * i + 1]),
                                offset_rate=(vals[4 * i + 2], vals[4 * i + 3]))
            for i, r in enumerate(layout.robots))
        return dataclasses.replace(layout, robots=robots)

    return TimeSignal("offsets", 4 * N, values, place)


def _with_offset(g, qx, qy):
    """A copy of the gains ``g`` with the offset ``(qx, qy)`` (floats or traced values)."""
    out = object.__new__(type(g))
    for name in type(g).__slots__:
        setattr(out, name, getattr(g, name))
    out.qx, out.qy = qx, qy
    return out


def formation_layout(scenario, topo, report=None, pvec=None):
    """The :class:`FormationLayout` of a prepared formation.

    Parameters
    ----------
    scenario, topo, report, pvec
        What :func:`graphs.builder.prepare` returns: the scenario, its
        checked topology, Lemma 1's report (unused here) and the P vector.
    """
    sc = scenario
    robots = [sc.robot(r) for r in topo.followers]
    for spec in robots:
        check_amplitudes(spec.omega1, spec.omega2, who=f"transformer_{spec.name}")
    labels, initial, olabels = [], {}, []
    index = {s: [] for s in POSE_STATES + tuple(ESTIMATOR_STATES)}
    firsts, est = [], []
    for k, spec in enumerate(robots):
        rb, tf, es = f"robot_{spec.name}", f"transformer_{spec.name}", f"estimator_{spec.name}"
        firsts.append(len(labels))
        for s, v in zip(POSE_STATES, tuple(spec.pose) + (spec.zeta,)):
            index[s].append(len(labels))
            label = f"{tf}_{s}" if s == "zeta" else f"{rb}_{s}"
            labels.append(label)
            initial[label] = v
        olabels += [f"{spec.name}_{s}" for s in ROBOT_OUTPUTS]
        if not topo.mu[k] > 0:
            est.append(k)
            for s, v in zip(ESTIMATOR_STATES, tuple(spec.a_hat) + tuple(spec.d_hat)):
                index[s].append(len(labels))
                labels.append(f"{es}_{s}")
                initial[f"{es}_{s}"] = v
            olabels += [f"{spec.name}_{s}" for s in ESTIMATOR_STATES]
    olabels += [f"ref_{s}" for s in REFERENCE_OUTPUTS]
    index = {k: _readonly(np.asarray(v, dtype=np.intp)) for k, v in index.items()}
    estimating = _readonly(np.asarray(est, dtype=np.intp))
    est_names = [robots[k].name for k in est]
    where = {lbl: k for k, lbl in enumerate(olabels)}
    names = [s.name for s in robots]
    out_rows = {s: np.array([where[f"{r}_{s}"] for r in names], dtype=np.intp)
                for s in ROBOT_OUTPUTS}
    for s in ESTIMATOR_STATES:
        out_rows[s] = np.array([where[f"{r}_{s}"] for r in est_names], dtype=np.intp)
    out_rows["ref"] = np.array([where[f"ref_{s}"] for s in REFERENCE_OUTPUTS], dtype=np.intp)

    gains = [controller_gains(sc, spec, pvec[k], topo.mu[k]) for k, spec in enumerate(robots)]
    est_first = {k: int(index["a_hat_x"][p]) for p, k in enumerate(est)}
    slots = tuple(RobotSlots(k=k, name=spec.name, x=firsts[k], estimate=est_first.get(k),
                             omega1=float(spec.omega1), omega2=float(spec.omega2), gains=g)
                  for k, (spec, g) in enumerate(zip(robots, gains)))
    LU = topo.M_sparse  # L + U, built once by the topology
    A = topo.A_sparse.tocsr()
    edges = tuple(_readonly(a) for a in (
        np.repeat(np.arange(A.shape[0], dtype=np.intp), np.diff(A.indptr)),
        A.indices.astype(np.intp), A.data.astype(float)))
    field = (sc if uses_field(sc) else sc.without_obstacles()).obstacle_set()
    offsets = sc.offset_set(names) if sc.changing_offsets else None
    return FormationLayout(
        names=tuple(names), state_labels=tuple(labels), output_labels=tuple(olabels),
        x0=_readonly(np.array([initial[s] for s in labels], dtype=float)), initial=initial,
        index=index, estimating=estimating, output_rows=out_rows, robots=slots,
        gains=ControllerGains.stack(gains),
        omega1=_readonly(np.array([s.omega1 for s in slots])),
        omega2=_readonly(np.array([s.omega2 for s in slots])),
        LU=LU, lu_rows=_rows(LU), edges=edges,
        obstacles=field,
        estimated_heading=sc.reference.heading == "estimated",
        geometry=geometry(sc, robots),
        moving=sc.obstacle_set() if sc.moving_obstacles else None,
        time_signals=time_signals(field, offsets),
        offsets=offsets)


def _rows(LU):
    """The rows of a CSR matrix as ``((j, value), ...)``, in its storage order."""
    ind, val, ptr = LU.indices.tolist(), LU.data.tolist(), LU.indptr.tolist()
    return tuple(tuple(zip(ind[ptr[i]:ptr[i + 1]], val[ptr[i]:ptr[i + 1]]))
                 for i in range(LU.shape[0]))


def _readonly(a):
    a.setflags(write=False)
    return a
