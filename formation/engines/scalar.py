"""The fused engine's kernel for a few robots: the blocks' equations on Python floats.

With two robots a numpy call costs more than the arithmetic in it.
:class:`ScalarKernel` evaluates one state robot by robot, calling the same
functions of :mod:`blocks` as the numpy kernel, only on floats (they pick
``math`` for floats, :mod:`blocks.numerics`):

    front(k): transverse_function -> transformed_pose -> field_sums -> exchanged_point
    z:        consensus_error over the rows of L + U
    back(k):  control_law -> unicycle_rates

Its Jacobian (:meth:`ScalarKernel.jac`) is forward differences column by
column on the fused pattern, evaluating again only what a perturbed state
reaches: a robot's pose moves its own m, hence the control laws of the
robots that hear it; an a_hat moves its own robot's law only.

Examples
--------
>>> from formation.engines.fused import build_fused
>>> fs, fv = build_fused(kernel="scalar"), build_fused(kernel="numpy")
>>> bool(np.allclose(fs.rhs(1.0, fs.x0), fv.rhs(1.0, fv.x0), rtol=1e-13, atol=1e-15))
True
"""

import math

import numpy as np

from blocks.controller import consensus_error, control_law
from blocks.numerics import FLOATS
from blocks.obstacle_field import exchanged_point, field_sums
from blocks.robot import unicycle_rates
from blocks.transformer import transformed_pose, transverse_function

__all__ = ["ScalarKernel"]

_EPS = math.sqrt(np.finfo(float).eps)


class ScalarKernel:
    """The closed loop of a :class:`formation.engines.fused.FusedFormation`, robot by robot.

    Parameters
    ----------
    fused : FusedFormation
        Supplies the gains, amplitudes, obstacles, L + U and the state
        layout; nothing is read from the scenario a second time.
    """

    def __init__(self, fused):
        N = self.n = fused.n
        self.nstates = fused.nstates
        idx = fused._idx
        est_slot = {int(k): p for p, k in enumerate(fused._est.tolist())}
        self.robots = []
        for k, g in enumerate(fused.gains):
            p = est_slot.get(k)
            self.robots.append((int(idx["x"][k]), float(fused._w1[k]), float(fused._w2[k]), g,
                                None if p is None else int(idx["a_hat_x"][p])))
        self.obstacles = fused.obstacles
        LU = fused.LU.tocsr()
        self.LU = [tuple(zip(LU.indices[LU.indptr[i]:LU.indptr[i + 1]].tolist(),
                             LU.data[LU.indptr[i]:LU.indptr[i + 1]].tolist())) for i in range(N)]
        self.estimated_heading = fused._est_heading
        # Jacobian plan: (column, robot, is it a pose state, robots to evaluate again, rows)
        plan = fused._plan
        pat = fused.jac_sparsity
        owner = {}
        for k, (o, *_rest, ie) in enumerate(self.robots):
            for c in range(o, o + 4):
                owner[c] = (k, True)
            if ie is not None:
                owner[ie], owner[ie + 1] = (k, False), (k, False)
        self._jplan = []
        for c in range(pat.shape[1]):
            rows = pat.indices[pat.indptr[c]:pat.indptr[c + 1]].tolist()
            if not rows:
                continue
            k, is_pose = owner[c]
            again = [k] + [i for i in plan.receivers[k] if i != k] if is_pose else [k]
            self._jplan.append((c, k, is_pose, tuple(again), tuple(rows), int(pat.indptr[c])))
        self._jindices = pat.indices.copy()
        self._jindptr = pat.indptr.copy()

    def front(self, k, x):
        """Robot k's transformer (3), (5), field (7)-(8) and m_k at the state list ``x``."""
        o, w1, w2, g, _ = self.robots[k]
        th = x[o + 2]
        h1, h2, h3, dh1, dh2, dh3 = transverse_function(x[o + 3], w1, w2, FLOATS)
        sx, sy, tb = transformed_pose(x[o], x[o + 1], th, h1, h2, h3, FLOATS)
        Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(sx, sy, self.obstacles)
        mx, my = exchanged_point(sx, sy, g.qx, g.qy, Ex, Ey)
        return mx, my, (th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside)

    def consensus(self, fronts, ref):
        """Every robot's z, as two lists of floats."""
        mx, my = zip(*[f[:2] for f in fronts])
        return consensus_error(mx, my, ref[0], ref[1], self.LU)

    def back(self, k, fronts, z, ref, x, out):
        """Robot k's control law (13), (15) and state equations, written into ``out``."""
        o, _w1, _w2, g, ie = self.robots[k]
        mx, my, (th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside) = fronts[k]
        est = None if ie is None else x[ie:ie + 4]
        wr, wl, zd, adx, ady, ddx, ddy, *_ = control_law(
            th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my, z[0][k], z[1][k],
            ref, est, g, self.estimated_heading, FLOATS)
        out[o], out[o + 1], out[o + 2] = unicycle_rates(th, wr, wl, g.r, g.b, FLOATS)
        out[o + 3] = zd
        if ie is not None:
            out[ie], out[ie + 1], out[ie + 2], out[ie + 3] = adx, ady, ddx, ddy

    def fault_codes(self, ref, x):
        """``(codes, det_IJ)`` per robot at the state list ``x`` (floats, as :meth:`rhs`)."""
        fronts = [self.front(k, x) for k in range(self.n)]
        z = self.consensus(fronts, ref)
        codes, dets = [], []
        for k in range(self.n):
            _o, _w1, _w2, g, ie = self.robots[k]
            mx, my, (th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside) = fronts[k]
            law = control_law(th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my,
                              z[0][k], z[1][k], ref, None if ie is None else x[ie:ie + 4], g,
                              self.estimated_heading, FLOATS)
            codes.append(law[9])
            dets.append(law[10] if law[9] != 4.0 else 0.0)
        return codes, dets

    def rhs(self, ref, x, fronts=None):
        """dx/dt as a list of floats; ``x`` is the state as a list of finite floats."""
        if fronts is None:
            fronts = [self.front(k, x) for k in range(self.n)]
        z = self.consensus(fronts, ref)
        out = [0.0] * self.nstates
        for k in range(self.n):
            self.back(k, fronts, z, ref, x, out)
        return out

    def jac(self, ref, x, dense=True):
        """Forward-difference Jacobian on the fused pattern, or None if x is not finite.

        ``dense=True``: an (nstates, nstates) array (for LSODA, which takes
        no other); ``dense=False``: ``(data, indices, indptr)`` of a CSC
        matrix with the pattern's structure, O(nnz) memory.
        """
        xl = x.tolist()
        if not math.isfinite(sum(xl)):
            return None
        base = [self.front(k, xl) for k in range(self.n)]
        z0 = self.consensus(base, ref)
        f0 = self.rhs(ref, xl, base)
        n = self.nstates
        J = np.zeros((n, n)) if dense else np.zeros(self._jindices.size)
        out = list(f0)
        for c, k, is_pose, again, rows, lo in self._jplan:
            xc = xl[c]
            xp = xc + _EPS * max(1.0, abs(xc))
            h = xp - xc  # exactly representable
            xl[c] = xp
            fr, z = base, z0  # an a_hat moves only its own robot's law
            if is_pose:
                fr = list(base)
                fr[k] = self.front(k, xl)
                z = self.consensus(fr, ref)
            for i in again:
                self.back(i, fr, z, ref, xl, out)
            xl[c] = xc
            for p, rw in enumerate(rows):
                if dense:
                    J[rw, c] = (out[rw] - f0[rw]) / h
                else:
                    J[lo + p] = (out[rw] - f0[rw]) / h
                out[rw] = f0[rw]
        if not np.isfinite(J).all():
            return None
        return J if dense else (J, self._jindices, self._jindptr)
