"""The fused engine: the whole closed loop as one right-hand side over all robots.

:func:`graphs.builder.build_formation` wires one set of blocks per robot,
and python-control evaluates them one by one. :func:`build_fused` builds
the *same* closed loop from the same scenario, graph and Lemma 1 P as one
object that evaluates the same equations of :mod:`blocks` on arrays of
shape (N,) over all robots at once (or (N, K) for K states together):

    transverse_function -> transformed_pose -> field_sums -> exchanged_point
    -> consensus_error (L + U as scipy.sparse CSR) -> control_law -> unicycle_rates

No formula is written here; the robots' places in the state vector and
their constants are one :class:`formation.engines.layout.FormationLayout`
(:attr:`FusedFormation.layout`), which every kernel reads, and this module
calls the blocks' functions on it. States and outputs carry the block
diagram's names in its order, so a state vector or a ``TimeResponseData``
of one engine is valid for the other.

Kernels
-------
One state is evaluated by one of three kernels (``kernel=``):

- ``"numpy"``: the functions above on (N,) arrays;
- ``"scalar"``: the same functions on Python floats, robot by robot
  (:class:`formation.engines.scalar.ScalarKernel`): with a few robots a numpy
  call costs more than the arithmetic in it;
- ``"compiled"``: the scalar kernel traced once into straight-line code and
  compiled by numba (:mod:`formation.engines.compiled`), with its Jacobian.

``"auto"`` takes the compiled kernel up to :data:`SCALAR_MAX_ROBOTS` robots
(the scalar one, with its Jacobian up to :data:`SCALAR_JAC_MAX_ROBOTS`, when
numba is missing), numpy beyond; ``benchmarks/crossover.py`` measures the
crossover. With the safety filter every kernel is numpy's. Moving obstacles
(docs/departures.md §18) and offsets that change (§21) run on every kernel:
the float kernels take the centres and velocities, the offsets and their
rates at t as time inputs (:meth:`FusedFormation.time_inputs`).

Jacobian
--------
:attr:`FusedFormation.jac_sparsity` is the exact pattern
(:mod:`formation.engines.jacobian`), filled by finite differences with
column grouping: all perturbed columns are evaluated in one call on an
(N, K) array, so a Jacobian costs a few right-hand sides whatever N is.
Memory is O(N + edges): no dense N x N array is built.

Examples
--------
>>> fz = build_fused()
>>> fz.engine, fz.nstates, fz.state_labels[:2]
('fused', 12, ['robot_r1_x', 'robot_r1_y'])
>>> fz.rhs(0.0, fz.x0).shape
(12,)
"""

import math

import numpy as np
import scipy.sparse as sp

from blocks.controller import (ControllerGains, FaultCode, consensus_error, control_law,
                               known_rate, reported_signals)
from blocks.estimator import STATES as ESTIMATOR_STATES
from blocks.numerics import kept
from blocks.obstacle_field import exchanged_point, field_drift, field_sums
from blocks.reference import reference_tuple
from blocks.robot import unicycle_rates
from blocks.transformer import transformed_pose, transverse_function
from graphs.builder import ROBOT_OUTPUTS, FormationInfo, prepare
from graphs.scenario import default_scenario

from .barriers import applied_broken, array_filter
from .compiled import AUTO_MAX_LINES, compiled_or_none, continuous_kernel
from .compiled import available as compiled_available
from .jacobian import JacobianPlan
from .layout import formation_layout
from .linsolve import BlockTriangularLU
from .scalar import ScalarKernel

__all__ = ["FusedFormation", "build_fused", "KERNELS", "LSODA_MAX_STATES",
           "SCALAR_MAX_ROBOTS", "SCALAR_JAC_MAX_ROBOTS", "BLOCK_LU_MIN_WIDTH"]

#: Single-state kernels: ``"auto"``, ``"scalar"`` or ``"numpy"`` (module docstring).
KERNELS = ("auto", "scalar", "numpy", "compiled")
#: ``kernel="auto"`` evaluates one state robot by robot in floats up to this many robots ...
SCALAR_MAX_ROBOTS = 10
#: ... and its Jacobian column by column up to this many.
SCALAR_JAC_MAX_ROBOTS = 4
#: Above this many states, :func:`formation.simulate.simulate` runs the fused
#: engine with BDF and the sparse Jacobian when no method is asked for
#: (scipy's LSODA only takes a dense Jacobian).
LSODA_MAX_STATES = 200

#: BDF's Newton systems go to :class:`formation.engines.linsolve.BlockTriangularLU` when the
#: robots' graph is acyclic with at least this many robots per level on average (a binary
#: tree of 1,000 robots has 10 levels, a chain one level per robot): measured on the
#: binary tree of 1,000 robots it factors twice as fast as SuperLU and solves 1.6 times as fast.
BLOCK_LU_MIN_WIDTH = 64

_OUTPUT_BLOCK = 1 << 18  # robots x output times evaluated at once by outputs(): temporaries
# of about 150 MB; at 1 << 15 the scattered row writes of 10,000 robots x 3 times cost 3x more
_REF_CACHE = 256  # reference values kept by FusedFormation.reference


class FusedFormation:
    """The closed loop of :func:`graphs.builder.build_formation` as one system over arrays.

    Build one with :func:`build_fused`. It offers what every engine offers
    (:mod:`formation.engines`): ``rhs``, ``fault_codes``, ``outputs``,
    ``solver_options``, the labels and ``formation``; and ``jac`` /
    ``jac_dense`` (sparse CSC / dense Jacobian), ``kernel`` (the kernel that
    runs), ``requested_kernel`` (the ``kernel=`` asked for) and ``layout``
    (:class:`formation.engines.layout.FormationLayout`).
    """

    engine = "fused"
    ninputs = 0

    def __init__(self, scenario, topo, report, pvec, name="formation", kernel="auto"):
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}; got {kernel!r}")
        sc = scenario
        self.name = name
        #: The state layout and per-robot constants every kernel reads
        #: (:class:`formation.engines.layout.FormationLayout`).
        self.layout = lay = formation_layout(sc, topo, report, pvec)
        N = self.n = lay.n
        self.state_labels, self.output_labels = list(lay.state_labels), list(lay.output_labels)
        self.nstates, self.noutputs = lay.nstates, lay.noutputs
        self.x0 = lay.x0.copy()
        self.formation = FormationInfo(
            scenario=sc, topology=topo, lemma1=report,
            P={r: float(pvec[topo.index[r]]) for r in topo.followers},
            robots=tuple(topo.followers), estimating=lay.estimating_names,
            x0=dict(lay.initial),
        )
        self.gains = [r.gains for r in lay.robots]
        self._G = lay.gains                               # (N,) arrays
        self._G2 = ControllerGains.stack(self.gains)      # (N, 1): against (N, K) states
        for attr in ControllerGains.__slots__:
            setattr(self._G2, attr, getattr(self._G, attr)[:, None])
        self._ref_args = sc.reference.signal_args
        self._ref_cache = {}
        self.obstacles = lay.obstacles
        self.LU = lay.LU  # L + U as sparse CSR, O(N + edges)
        self.edges = lay.edges  # (receiver, sender, weight)
        self._plan = JacobianPlan(lay)
        self.jac_sparsity = self._plan.pattern
        self.ncolours = self._plan.ncolours
        if kernel == "compiled" and not compiled_available():
            raise ValueError('kernel="compiled" needs numba (pip install numba)')
        #: The ``kernel=`` asked for (``"auto"`` or a name); :attr:`kernel` is the one running.
        self.requested_kernel = kernel
        #: The longest traced kernel compiled for this formation (continuous or per sample):
        #: :data:`formation.engines.compiled.AUTO_MAX_LINES` for ``"auto"``, else None (any).
        self.max_kernel_lines = AUTO_MAX_LINES if kernel == "auto" else None
        use = kernel
        if kernel == "auto":
            use = ("numpy" if N > SCALAR_MAX_ROBOTS else
                   "compiled" if compiled_available() else "scalar")
        if lay.geometry is not None:
            use = "numpy"  # the filter couples the robots' QPs through their s_bar: arrays
        # the float kernels' inputs per time: the reference, then the time signals (moving
        # obstacles, offsets that change: formation.engines.layout); the same cache when
        # there are none
        self._u_cache = {} if lay.time_signals else self._ref_cache
        self._scalar = ScalarKernel(lay, self._plan) if use in ("scalar", "compiled") else None
        #: The compiled kernel of continuous time (formation.engines.compiled), or None
        #: (a sampled scenario compiles its own, per sample).
        self._compiled = None
        if use == "compiled" and sc.control.rate is None:
            limit = self.max_kernel_lines
            self._compiled = compiled_or_none(
                lambda: continuous_kernel(self._scalar, max_lines=limit),  # kept, if any
                auto=kernel == "auto")
            use = "compiled" if self._compiled is not None else "scalar"
        self.kernel = use
        self._scalar_jac = use == "scalar" and (kernel == "scalar" or N <= SCALAR_JAC_MAX_ROBOTS)
        # the kernel that evaluates one state on floats (it decides faults, to the last ulp),
        # and the one that fills the Jacobian column by column, or None (numpy, batched)
        self._one = self._compiled if self._compiled is not None else self._scalar
        self._jac_one = self._compiled if self._compiled is not None else (
            self._scalar if self._scalar_jac else None)
        #: How the Jacobian is filled: ``"scalar"`` (column by column on floats) or
        #: ``"batched"`` (all column groups in one call on an (N, K) array).
        self.jac_kernel = ("compiled" if self._compiled is not None else
                           "scalar" if self._scalar_jac else "batched")
        #: The column group of each state in the batched Jacobian (-1: an empty column).
        self.jac_groups = self._plan.group
        self.nfev = 0
        self.njev = 0
        self._block_lu = None

    @property
    def compiled_kernel(self):
        """The compiled kernel of continuous time
        (:class:`formation.engines.compiled.ContinuousKernel`), or None."""
        return self._compiled

    def __repr__(self):
        return (f"FusedFormation(robots={self.n}, estimating={self.layout.estimating.size}, "
                f"obstacles={len(self.obstacles)}, states={self.nstates}, kernel={self.kernel!r})")

    # ------------------------------------------------------------------ the loop on arrays

    def reference(self, t):
        """The reference block's 12 outputs at ``t`` (Python floats), cached.

        The solver asks again at the same t (Jacobians, corrector iterations).
        """
        return kept(self._ref_cache, float(t), _REF_CACHE,
                    lambda t: reference_tuple(t, *self._ref_args))

    def time_inputs(self, t):
        """What the float kernels take at ``t`` besides the state: the reference's 12
        signals (:meth:`reference`), then the layout's time signals' values (the moving
        obstacles' c_k(t), c_dot_k(t), the offsets' q_i(t), q_dot_i(t);
        :mod:`formation.engines.layout`), cached.
        Without time signals, :meth:`reference` itself."""
        if self._u_cache is self._ref_cache:
            return self.reference(t)
        return kept(self._u_cache, float(t), _REF_CACHE,
                    lambda t: self.reference(t) + self.layout.time_values(t))

    def signals(self, ref, X, t=None):
        """Every signal of the closed loop at states ``X``, shape (nstates,) or (nstates, K).

        ``ref`` holds the 12 reference signals: floats, or arrays of shape (K,)
        (one time per column). ``t`` is the time (a float, or (K,) times of
        the columns); moving obstacles and offsets that change need it
        (docs/departures.md §18-§19, §21).
        Returns a dict of (N,) or (N, K) arrays: the
        robot's pose, the transformer's and the field's outputs, the law's
        outputs (:data:`blocks.controller.LAW_OUTPUTS`), ``z``, ``m`` and the
        state derivatives ``x_dot, y_dot, theta_dot``.
        """
        two = X.ndim == 2
        lay = self.layout
        obs, geo, drift = self.obstacles, lay.geometry, None
        if lay.moving is not None:
            if t is None:
                raise ValueError("moving obstacles: signals() needs the time t")
            if np.ndim(t) == 1 and two:  # one time per column: column by column
                cols = [self.signals(tuple(np.asarray(r)[k] for r in ref), X[:, k], float(tk))
                        for k, tk in enumerate(np.asarray(t, dtype=float).tolist())]
                return {key: np.stack([np.broadcast_to(c[key], (self.n,)) for c in cols], axis=-1)
                        for key in cols[0]}
            obs = obs.at(float(t))
            geo = None if geo is None else geo.at(lay.moving.at(float(t)))
        col = (lambda v: v[:, None]) if two else (lambda v: v)  # noqa: E731
        G = self._G2 if two else self._G
        ix, est_rows = lay.index, lay.estimating
        with np.errstate(all="ignore"):  # a non-finite value is a fault code, not a warning
            x, y, th, ze = X[ix["x"]], X[ix["y"]], X[ix["theta"]], X[ix["zeta"]]
            h1, h2, h3, dh1, dh2, dh3 = transverse_function(ze, col(lay.omega1), col(lay.omega2))
            sx, sy, tb = transformed_pose(x, y, th, h1, h2, h3)
            Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(sx, sy, obs)
            if obs.velocities is not None:  # §18: the known rate of m not caused by nu
                drift = field_drift(sx, sy, obs)
            qx, qy = G.qx, G.qy
            if lay.offsets is not None:  # §21: q_i(t), and q_dot_i joins the drift
                if t is None:
                    raise ValueError("offsets that change: signals() needs the time t")
                qx, qy, qdx, qdy = lay.offsets.at(t)  # (N,), or (N, K) for K times
                if two and np.ndim(t) == 0:
                    qx, qy, qdx, qdy = col(qx), col(qy), col(qdx), col(qdy)
                drift = known_rate((qdx, qdy), drift)
            mx, my = exchanged_point(sx, sy, qx, qy, Ex, Ey)
            zx, zy = consensus_error(mx, my, ref[0], ref[1], self.LU)
            est = None
            if est_rows.size:
                est = []
                for s in ESTIMATOR_STATES:
                    full = np.zeros(x.shape)
                    full[est_rows] = X[ix[s]]
                    est.append(full)
            applied = {}  # §19: the filter's rows and the nu it returns, for the check
            safety = None if geo is None else array_filter(geo, sx, sy, sx, sy, keep=applied)
            if safety is not None and lay.moving is not None:
                safety = _keeping(safety, applied)
            law = control_law(th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my, zx,
                              zy, ref, est, G, lay.estimated_heading, safety=safety, drift=drift)
            (wr, wl, zd, adx, ady, ddx, ddy, ex, ey, code, det_ij, det_q, scale, active, speed,
             speed_nom) = law
            if "nu" in applied and not two:  # the applied nu (scaled, §13) against the rows
                # the filter's rows: no new query
                applied["broken"] = (code == FaultCode.OK) & applied_broken(
                    geo, applied, sx, sy, sx, sy, scale * applied["nu"][0],
                    scale * applied["nu"][1])
            xd, yd, thd = unicycle_rates(th, wr, wl, G.r, G.b)
        return dict(x=x, y=y, theta=th, zeta=ze, sx=sx, sy=sy, theta_bar=tb, Ex=Ex, Ey=Ey,
                    inside=inside, m_x=mx, m_y=my, z_x=zx, z_y=zy, w_r=wr, w_l=wl, zeta_dot=zd,
                    a_hat_dot_x=adx, a_hat_dot_y=ady, d_hat_dot_x=ddx, d_hat_dot_y=ddy,
                    e_x=ex, e_y=ey, fault=code, det_IJ=det_ij, det_Q=det_q, scale=scale,
                    cbf_active=active, speed=speed, speed_nom=speed_nom,
                    x_dot=xd, y_dot=yd, theta_dot=thd,
                    **({"barrier_broken": applied["broken"]} if "broken" in applied else {}))

    def barrier_violations(self, t, X):
        """Per robot, how many columns of ``X`` (at times ``t``) break a barrier row (§19).

        The applied nu (the filter's, scaled by §13) against every row of
        :class:`formation.engines.barriers.BarrierGeometry` at that time that such
        a nu can break (:func:`formation.engines.barriers.applied_broken`). Zeros without moving
        obstacles or without the CBF (a still barrier is never broken).
        """
        t, X = self._columns(t, X)
        count = np.zeros(self.n, dtype=int)
        if self.layout.moving is None or self.layout.geometry is None:
            return count
        for k, tk in enumerate(t.tolist()):
            sig = self.signals(self.reference(tk), X[:, k], tk)
            count += np.asarray(sig["barrier_broken"], dtype=bool)
        return count

    def _derivatives(self, sig, shape):
        out = np.empty(shape)
        ix, est_rows = self.layout.index, self.layout.estimating
        for s, d in (("x", "x_dot"), ("y", "y_dot"), ("theta", "theta_dot"), ("zeta", "zeta_dot")):
            out[ix[s]] = sig[d]
        if est_rows.size:
            for s in ESTIMATOR_STATES:
                out[ix[s]] = sig[s.replace("_hat_", "_hat_dot_")][est_rows]
        return out

    # ------------------------------------------------------------------ engine interface

    def rhs(self, t, x):
        """dx/dt of the closed loop at (t, x); x in :attr:`state_labels` order.

        Examples
        --------
        >>> from formation.engines.blocks import build_blocks
        >>> fz, bl = build_fused(), build_blocks()
        >>> bool(np.allclose(fz.rhs(1.0, fz.x0), bl.rhs(1.0, fz.x0), rtol=1e-12, atol=1e-12))
        True
        """
        self.nfev += 1
        X = np.asarray(x, dtype=float)
        if self._one is not None:  # a float kernel: the time inputs (numpy takes t itself)
            # the cache first, without a call (the solver's t is a float)
            u = (self._u_cache.get(t) if type(t) is float else None) or self.time_inputs(t)
            if self._compiled is not None:
                if np.isfinite(X).all():
                    return self._compiled.rhs(u, X)
            else:
                xl = X.tolist()
                if math.isfinite(sum(xl)):  # math.cos(inf) raises; numpy handles the rest
                    return np.array(self._scalar.rhs(u, xl, key=X.tobytes()))
        return self._derivatives(self.signals(self.reference(t), X, t), X.shape)

    def rhs_many(self, t, X):
        """dx/dt at the columns of ``X`` (nstates, K), all at time ``t``."""
        X = np.asarray(X, dtype=float)
        return self._derivatives(self.signals(self.reference(t), X, t), X.shape)

    def fault_codes(self, t, X):
        """``(codes, det_IJ)``, each (robots, len(t)): fault codes and det(I - J_E) per column.

        Examples
        --------
        >>> fz = build_fused()
        >>> codes, det = fz.fault_codes([0.0], fz.x0[:, None])
        >>> codes.tolist(), det.tolist()
        ([[0.0], [0.0]], [[1.0], [1.0]])
        """
        t, X = self._columns(t, X)
        if self._one is not None and np.isfinite(X).all():
            # the kernel that computes rhs decides faults, to the last ulp
            codes, cache = self._one.fault_codes, self._u_cache
            cols = [codes(cache.get(tk) or self.time_inputs(tk), xk)
                    for tk, xk in zip(t.tolist(), X.T.tolist())]
            return (np.array([c for c, _ in cols], dtype=float).T.reshape(self.n, t.size),
                    np.array([d for _, d in cols], dtype=float).T.reshape(self.n, t.size))
        sig = self.signals(self._references(t), X, t)
        shape = (self.n, t.size)
        return (np.broadcast_to(sig["fault"], shape).copy(),
                np.broadcast_to(sig["det_IJ"], shape).copy())

    def _columns(self, t, X):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return t, np.asarray(X, dtype=float).reshape(self.nstates, t.size)

    def _references(self, t):
        return tuple(np.array([self.reference(tk) for tk in t.tolist()]).T)

    def jac(self, t, x):
        """Sparse (CSC) Jacobian of :meth:`rhs` at (t, x), finite differences on the pattern."""
        self.njev += 1
        if self._jac_one is not None:
            J = self._jac_one.jac(self.time_inputs(t), np.asarray(x, dtype=float), dense=False)
            if J is not None:
                return sp.csc_array(J, shape=(self.nstates,) * 2)
        return self._plan.batched(self, t, np.asarray(x, dtype=float))

    def jac_dense(self, t, x):
        """:meth:`jac` as a dense array (scipy's LSODA takes no sparse Jacobian)."""
        self.njev += 1
        if self._jac_one is not None:
            J = self._jac_one.jac(self.time_inputs(t), np.asarray(x, dtype=float), dense=True)
            if J is not None:
                return J
        return self._plan.batched(self, t, np.asarray(x, dtype=float)).toarray()

    def linear_solver(self):
        """:class:`formation.engines.linsolve.BlockTriangularLU` for BDF's Newton systems when
        the robots' graph has no cycle and its levels are wide (at least
        :data:`BLOCK_LU_MIN_WIDTH` robots on average: each level costs a few numpy
        calls), else None (SuperLU)."""
        if self._block_lu is None:
            sizes = np.full(self.n, 4, dtype=np.intp)
            sizes[self.layout.estimating] += len(ESTIMATOR_STATES)
            lu = BlockTriangularLU(self.layout.index["x"], sizes, self._plan.senders)
            wide = lu.levels is not None and self.n >= BLOCK_LU_MIN_WIDTH * len(lu.levels)
            self._block_lu = lu if wide else False
        return self._block_lu or None

    def solver_options(self, method, jac_sparsity=None):
        """The Jacobian handed to the solver: dense for LSODA, sparse for BDF and Radau.

        With the safety filter the step is capped at 1/alpha, the barriers' own
        time scale: a longer step could carry two robots through each other
        between two evaluations of the filter.
        """
        opts = {}
        if method == "LSODA":
            opts["jac"] = self.jac_dense
        elif method in ("BDF", "Radau"):
            opts["jac"] = self.jac
        if self.layout.geometry is not None:
            opts["max_step"] = 1.0 / self.layout.geometry.alpha
        return opts

    def outputs(self, t, X):
        """The closed loop's outputs (:attr:`output_labels`) at times ``t`` (T,) and states ``X``.

        Returns an array of shape (noutputs, T).
        """
        t, X = self._columns(t, X)
        Y = np.empty((self.noutputs, t.size))
        block = max(1, _OUTPUT_BLOCK // max(1, self.n))  # bounded temporaries
        rows, ix = self.layout.output_rows, self.layout.index
        for lo in range(0, t.size, block):
            hi = min(t.size, lo + block)
            R = self._references(t[lo:hi])
            sig = self.signals(R, X[:, lo:hi], t[lo:hi])
            rep = reported_signals(*(sig[k] for k in ("fault", "z_x", "z_y", "m_x", "m_y", "e_x",
                                                       "e_y", "det_IJ", "det_Q")))
            sig.update(zip(("z_x", "z_y", "m_x", "m_y", "e_x", "e_y", "fault", "det_IJ",
                            "det_Q"), rep))
            for s in ROBOT_OUTPUTS:
                Y[rows[s], lo:hi] = np.broadcast_to(sig[s], (self.n, hi - lo))
            for s in ESTIMATOR_STATES:
                Y[rows[s], lo:hi] = X[ix[s], lo:hi]
            Y[rows["ref"], lo:hi] = np.array(R)
        return Y

    def output(self, t, x):
        """The outputs at one (t, x), shape (noutputs,)."""
        return self.outputs([t], np.asarray(x, dtype=float)[:, None])[:, 0]

    def find_state(self, name):
        """Index of a state by name, as ``control.InterconnectedSystem.find_state``.

        Examples
        --------
        >>> build_fused().find_state("estimator_r2_a_hat_y")
        9
        """
        return self.state_labels.index(name) if name in self.state_labels else None

    def find_output(self, name):
        """Index of an output by name, as ``control.InterconnectedSystem.find_output``."""
        return self.output_labels.index(name) if name in self.output_labels else None

    def extra(self):
        return {"jac_groups": self._plan.ngroups, "kernel": self.kernel}


def _keeping(safety, into):
    """The filter hook ``safety``, keeping its output nu in ``into["nu"]``."""
    def keep(nu_x, nu_y):
        ux, uy, active = safety(nu_x, nu_y)
        into["nu"] = (ux, uy)
        return ux, uy, active
    return keep


def build_fused(graph=None, scenario=None, *, obstacles=True, P=None, name="formation",
                kernel="auto"):
    """Build the closed loop as one :class:`FusedFormation` (engine ``"fused"``).

    Same arguments and checks as :func:`graphs.builder.build_formation`; the
    same scenario, graph and P give the same states, outputs and trajectory.
    ``kernel`` (:data:`KERNELS`) picks the single-state evaluation.

    Examples
    --------
    >>> fz = build_fused()
    >>> fz.formation.robots, fz.formation.estimating, fz.formation.P
    (('r1', 'r2'), ('r2',), {'r1': 1.0, 'r2': 0.5})
    >>> fz.jac_sparsity.shape, fz.ncolours, fz.kernel
    ((12, 12), 2, 'compiled')
    """
    sc = default_scenario() if scenario is None else scenario
    sc, topo, report, pvec = prepare(graph, sc, obstacles=obstacles, P=P)
    return FusedFormation(sc, topo, report, pvec, name=name, kernel=kernel)
