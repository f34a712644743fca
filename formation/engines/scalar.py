"""The fused engine's kernel for a few robots: the blocks' equations on Python floats.

With two robots a numpy call costs more than the arithmetic in it.
:class:`ScalarKernel` evaluates one state robot by robot, calling the same
functions of :mod:`blocks` as the numpy kernel, only on floats (they pick
``math`` for floats, :mod:`blocks.numerics`):

    front(k): transverse_function -> transformed_pose -> field_sums -> exchanged_point
              (-> field_drift, with moving obstacles; -> known_rate, with offsets
              that change)
    z:        consensus_error over the rows of L + U
    back(k):  control_law -> unicycle_rates

Each method takes the kernel's *time inputs* ``u`` where it would take the
reference: the reference's 12 signals, then the layout's time signals
(:mod:`formation.engines.layout`, "Time signals"; the moving obstacles'
c_k(t), c_dot_k(t), the offsets' q_i(t), q_dot_i(t)), evaluated by the caller
from t alone. Without time signals u is the reference itself.

Its Jacobian (:meth:`ScalarKernel.jac`) is forward differences column by
column on the fused pattern, evaluating again only what a perturbed state
reaches: a robot's pose moves its own m, hence the z and control laws of
the robots that hear it; an a_hat moves its own robot's law only; x, y and
theta leave the transverse function (a function of zeta) unchanged.

Examples
--------
>>> from formation.engines.fused import build_fused
>>> fs, fv = build_fused(kernel="scalar"), build_fused(kernel="numpy")
>>> bool(np.allclose(fs.rhs(1.0, fs.x0), fv.rhs(1.0, fv.x0), rtol=1e-13, atol=1e-15))
True
"""

import math

import numpy as np

from blocks.controller import FaultCode, consensus_error, control_law, known_rate
from blocks.numerics import FLOATS
from blocks.obstacle_field import exchanged_point, field_drift, field_sums
from blocks.robot import unicycle_rates
from blocks.transformer import transformed_pose, transverse_function

from .jacobian import forward_step

__all__ = ["ScalarKernel"]

_NON_FINITE = float(FaultCode.NON_FINITE)


class ScalarKernel:
    """The closed loop of a formation, robot by robot.

    Parameters
    ----------
    layout : formation.engines.layout.FormationLayout
        The state layout, gains, amplitudes, obstacles and L + U (its float
        forms: ``robots``, ``lu_rows``, ``obstacles``); nothing is read from
        the scenario a second time.
    plan : formation.engines.jacobian.JacobianPlan, optional
        The fused pattern; without it the kernel has no :meth:`jac`.
    xp : namespace
        Of :mod:`blocks.numerics`, what the equations get: ``FLOATS``, or
        ``TRACE`` for the copy of the layout with traced numbers that
        :mod:`formation.engines.compiled` records.
    """

    def __init__(self, layout, plan=None, xp=FLOATS):
        self.layout = layout
        self.xp = xp
        self.n = layout.n
        self.nstates = layout.nstates
        self.robots = self._robot_rows(layout)
        self.obstacles = layout.obstacles
        self._rates = None  # each robot's q_dot where offsets change (placed by at), else None
        self._timed = bool(layout.time_signals)
        self._u = self._ref = None  # the time inputs placed last, their reference
        self.LU = layout.lu_rows
        self.estimated_heading = layout.estimated_heading
        self._last = None  # (state bytes, u, fronts, rhs, z_x, z_y) of the last keyed rhs
        #: The Jacobian's non-empty columns, in the order :meth:`jac` fills them (None
        #: without a plan).
        self.jacobian_columns = None
        if plan is not None:
            self._plan_jacobian(plan)

    @staticmethod
    def _robot_rows(layout):
        return [(r.x, r.omega1, r.omega2, r.gains, r.estimate) for r in layout.robots]

    def at(self, u):
        """The reference's 12 signals of the time inputs ``u``, with the time signals'
        values placed for :meth:`front` (the same ``u`` again: nothing to do)."""
        if not self._timed:
            return u
        if u is not self._u:
            ref, lay = self.layout.split_inputs(u)
            self._u, self._ref = u, ref
            self.obstacles = lay.obstacles
            if lay.robots is not self.layout.robots:  # §21: q_i(t) in the gains, q_dot_i
                self.robots = self._robot_rows(lay)
                self._rates = [r.offset_rate for r in lay.robots]
        return self._ref

    def _plan_jacobian(self, plan):
        # one entry per non-empty column of the fused pattern:
        # (column, robot, what it moves, robots to evaluate again, their rows of L + U)
        pat = plan.pattern
        owner = {}
        for k, (o, *_rest, ie) in enumerate(self.robots):
            for c in range(o, o + 3):
                owner[c] = (k, _POSE)
            owner[o + 3] = (k, _ZETA)
            if ie is not None:
                owner[ie], owner[ie + 1] = (k, _AHAT), (k, _AHAT)
        self._jplan = []
        flat, take = [], []
        for c in range(pat.shape[1]):
            rows = pat.indices[pat.indptr[c]:pat.indptr[c + 1]].tolist()
            if not rows:
                continue
            k, kind = owner[c]
            again = [k] + [i for i in plan.receivers[k] if i != k] if kind != _AHAT else [k]
            take += [len(self._jplan) * self.nstates + r for r in rows]
            flat += [r * self.nstates + c for r in rows]
            self._jplan.append((c, k, kind, tuple(again), [self.LU[i] for i in again]))
        self._jindices = pat.indices.copy()
        self._jindptr = pat.indptr.copy()
        # the pattern's entries, in CSC order: in the (columns, states) array of perturbed
        # right-hand sides, and in the dense Jacobian
        self._jtake = np.asarray(take, dtype=np.intp)
        self._jflat = np.asarray(flat, dtype=np.intp)
        self.jacobian_columns = np.array([c for c, *_ in self._jplan], dtype=np.intp)

    def transverse(self, k, x):
        """Robot k's transverse function (3) at the state list ``x``."""
        o, w1, w2, _g, _ie = self.robots[k]
        return transverse_function(x[o + 3], w1, w2, self.xp)

    def front(self, k, x, tf=None):
        """Robot k's transformer (3), (5), field (7)-(8) and m_k at the state list ``x``.

        Returns ``(theta, theta_bar, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, m_x,
        m_y, drift)``: the first arguments of :func:`blocks.controller.control_law`, and
        its ``drift`` (:func:`blocks.controller.known_rate` of the offset's q_dot and
        :func:`blocks.obstacle_field.field_drift`, with offsets that change and moving
        obstacles, placed by :meth:`at`; else None). ``tf`` is robot k's
        :meth:`transverse` at x when the caller has it.
        """
        o, w1, w2, g, _ie = self.robots[k]
        th = x[o + 2]
        xp = self.xp
        h1, h2, h3, dh1, dh2, dh3 = tf or transverse_function(x[o + 3], w1, w2, xp)
        sx, sy, tb = transformed_pose(x[o], x[o + 1], th, h1, h2, h3, xp)
        obs = self.obstacles
        Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(sx, sy, obs, xp)
        mx, my = exchanged_point(sx, sy, g.qx, g.qy, Ex, Ey)
        drift = None if obs.velocities is None else field_drift(sx, sy, obs, xp)  # §18
        if self._rates is not None:  # §21: q_dot_k joins the drift
            drift = known_rate(self._rates[k], drift)
        return th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my, drift

    def fronts(self, x):
        """Every robot's :meth:`front` at the state list ``x``, and the lists of their m."""
        fronts, mx, my = [], [], []
        front = self.front
        for k in range(self.n):
            f = front(k, x)
            fronts.append(f)
            mx.append(f[11])
            my.append(f[12])
        return fronts, mx, my

    def consensus(self, fronts, ref, rows=None):
        """z of every robot (or of the given rows of L + U), as two lists of floats."""
        return consensus_error([f[11] for f in fronts], [f[12] for f in fronts], ref[0], ref[1],
                               self.LU if rows is None else rows)

    def law(self, k, front, zx, zy, ref, x):
        """Robot k's :func:`blocks.controller.control_law` (13), (15) from its :meth:`front`
        (``ref``: the reference's 12 signals, :meth:`at`)."""
        ie = self.robots[k][4]
        return control_law(*front[:13], zx, zy, ref, None if ie is None else x[ie:ie + 4],
                           self.robots[k][3], self.estimated_heading, self.xp, None, front[13])

    def back(self, k, front, zx, zy, ref, x, out):
        """Robot k's control law (13), (15) and state equations, written into ``out``."""
        o, _w1, _w2, g, ie = self.robots[k]
        xp = self.xp
        wr, wl, zd, adx, ady, ddx, ddy = control_law(
            *front[:13], zx, zy, ref, None if ie is None else x[ie:ie + 4], g,
            self.estimated_heading, xp, None, front[13])[:7]  # a slice: cheaper than *_
        out[o], out[o + 1], out[o + 2] = unicycle_rates(front[0], wr, wl, g.r, g.b, xp)
        out[o + 3] = zd
        if ie is not None:
            out[ie], out[ie + 1], out[ie + 2], out[ie + 3] = adx, ady, ddx, ddy

    def fault_codes(self, u, x):
        """``(codes, det_IJ)`` per robot at the state list ``x`` (floats, as :meth:`rhs`);
        ``u`` the time inputs."""
        ref = self.at(u) if self._timed else u
        fronts, mx, my = self.fronts(x)
        zx, zy = consensus_error(mx, my, ref[0], ref[1], self.LU)
        codes, dets = [], []
        law = self.law
        where = self.xp.where
        for k in range(self.n):
            code, det_ij = law(k, fronts[k], zx[k], zy[k], ref, x)[9:11]
            codes.append(code)
            dets.append(where(code == _NON_FINITE, 0.0, det_ij))
        return codes, dets

    def rhs(self, u, x, fronts=None, key=None):
        """dx/dt as a list of floats; ``x`` is the state as a list of finite floats, ``u``
        the time inputs (module docstring).

        With ``key`` (the state's bytes) the fronts and the result are kept for
        :meth:`jac` (LSODA asks for the Jacobian at the state it has just
        evaluated) and for a second call at the same state (the list is shared:
        do not modify it).
        """
        if key is not None:
            last = self._last
            if last is not None and last[0] == key and (last[1] is u or last[1] == u):
                return last[3]  # asked again at the same state
        ref = self.at(u) if self._timed else u
        if fronts is None:
            fronts, mx, my = self.fronts(x)
            zx, zy = consensus_error(mx, my, ref[0], ref[1], self.LU)
        else:
            zx, zy = self.consensus(fronts, ref)
        out = [0.0] * self.nstates
        back = self.back
        for k in range(self.n):
            back(k, fronts[k], zx[k], zy[k], ref, x, out)
        if key is not None:
            self._last = (key, u, fronts, out, zx, zy)
        return out

    def jac(self, u, x, dense=True):
        """Forward-difference Jacobian on the fused pattern, or None if x is not finite.

        ``dense=True``: an (nstates, nstates) array (for LSODA, which takes
        no other); ``dense=False``: ``(data, indices, indptr)`` of a CSC
        matrix with the pattern's structure, O(nnz) memory. Each column
        evaluates again only the front of the robot it moves (without the
        transverse function for x, y, theta), the z of the robots in its
        plan and their control laws: the same arithmetic as :meth:`rhs` at
        the perturbed state, so the same values.
        """
        xl = x.tolist()
        if not math.isfinite(sum(xl)):
            return None
        ref = self.at(u) if self._timed else u
        tf0 = [self.transverse(k, xl) for k in range(self.n)]
        last = self._last
        if last is not None and last[0] == x.tobytes() and last[1] == u:
            _key, _u, base, f0, zx0, zy0 = last  # the rhs just evaluated here: the same values
        else:
            base = [self.front(k, xl, tf0[k]) for k in range(self.n)]
            f0 = self.rhs(u, xl, base)
            zx0, zy0 = self.consensus(base, ref)
        mx0, my0 = [f[11] for f in base], [f[12] for f in base]
        sr_x, sr_y = ref[0], ref[1]
        back, front = self.back, self.front
        cols, steps = [], []  # each column's perturbed rhs and its step
        for c, k, kind, again, lu_rows in self._jplan:
            xc = xl[c]
            xq, h = forward_step(xc)
            steps.append(h)
            xl[c] = xq
            out = list(f0)
            if kind == _AHAT:  # an a_hat moves only its own robot's law
                back(k, base[k], zx0[k], zy0[k], ref, xl, out)
            else:
                fk = front(k, xl, tf0[k] if kind == _POSE else None)
                mx, my = list(mx0), list(my0)
                mx[k], my[k] = fk[11], fk[12]
                zx, zy = consensus_error(mx, my, sr_x, sr_y, lu_rows)
                for p, i in enumerate(again):
                    back(i, fk if i == k else base[i], zx[p], zy[p], ref, xl, out)
            xl[c] = xc
            cols.append(out)
        # the pattern's entries (out[row] - f0[row]) / h, in CSC order, in one numpy pass
        # (quiet, as the float arithmetic it replaces: an overflow gives inf, then None)
        with np.errstate(all="ignore"):
            D = (np.array(cols) - np.array(f0)) / np.array(steps)[:, None]
        return self.on_pattern(D, dense)

    def on_pattern(self, D, dense=True):
        """The Jacobian from ``D`` (columns of the plan, states): dense, or ``(data,
        indices, indptr)`` of the pattern in CSC order; None if an entry is not finite."""
        data = D.ravel()[self._jtake]
        if not np.isfinite(data).all():
            return None
        if not dense:
            return data, self._jindices, self._jindptr
        n = self.nstates
        J = np.zeros((n, n))
        J.flat[self._jflat] = data
        return J


# what a Jacobian column perturbs: x, y or theta; zeta; an a_hat
_POSE, _ZETA, _AHAT = 0, 1, 2
