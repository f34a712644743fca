"""The fused engine's right-hand side for a few robots, in Python floats.

With two robots a numpy call costs more than the arithmetic in it: the
vectorised right-hand side of :class:`graphs.fused.FusedFormation` spends
its time entering and leaving numpy. :class:`ScalarKernel` is the same
closed loop written robot by robot in Python floats and the ``math``
module, for formations of at most :data:`SCALAR_MAX_ROBOTS` robots
(``benchmarks/crossover.py`` measured the crossover; see the README):

- the transverse function (3) by :func:`blocks.transformer.transverse_function`
  itself, and the coordinate change (5);
- the field (7)-(8) over the obstacles, the formulas of
  :func:`blocks.obstacle_field.potential` and
  :func:`blocks.obstacle_field.field_terms`;
- ``m_i = s_bar_i + q_i - E_i`` and ``z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - m_j)``
  as :func:`blocks.controller.control_law` sums it;
- the corrected control law (13) of :func:`blocks.controller.control_law`,
  ending in :func:`blocks.controller.actuation` itself, with the adaptive
  law (15) by :func:`blocks.estimator.adaptive_law`.

It answers only when no robot can fault. Where a robot is at or inside an
inner radius, where exp underflows near an outer radius, where
``det(I - J_E) <= FOLD_TOL`` or ``|det Q| <= Q_TOL``, it returns None and
the fused engine's exact path (the blocks' order of checks and fault codes)
takes over; a non-finite result is left to the caller, which does the same.
``tests/test_fused.py`` compares it with the block diagram and with the
vectorised path.

Its Jacobian (:meth:`ScalarKernel.jac`) is forward differences column by
column on the fused engine's sparsity pattern, evaluating again only what a
perturbed state reaches: a robot's pose moves its own m and so the control
laws of the robots that hear it, nothing else.

Examples
--------
>>> from graphs.fused import build_fused
>>> fz = build_fused()
>>> k = ScalarKernel(fz)
>>> ref = fz._reference(1.0)
>>> bool(np.allclose(k.rhs(ref, fz.x0.tolist()), fz._core(ref, fz.x0, "rhs", safe=True),
...                  rtol=1e-13, atol=1e-15))
True
"""

import math

import numpy as np

from blocks.controller import FOLD_TOL, Q_TOL, actuation
from blocks.estimator import adaptive_law
from blocks.reference import heading
from blocks.obstacle_field import _EXP_FLOOR
from blocks.transformer import transverse_function

__all__ = ["ScalarKernel", "SCALAR_MAX_ROBOTS", "SCALAR_JAC_MAX_ROBOTS"]

#: Formations of at most this many robots use :meth:`ScalarKernel.rhs` for the
#: fused engine's single-state right-hand side (``kernel="auto"``).
SCALAR_MAX_ROBOTS = 10
#: ... and :meth:`ScalarKernel.jac` for its Jacobian up to this many: the
#: column-by-column Jacobian grows with N where the batched one does not.
SCALAR_JAC_MAX_ROBOTS = 4

_TWO_PI = 2.0 * math.pi

#: The fast paths decline within this relative distance of the fold threshold,
#: ``det(I - J_E) <= FOLD_TOL + FOLD_SLACK (|a11 a22| + a12^2)``: math.hypot and
#: math.exp may differ from numpy's by an ulp, so det(I - J_E) may too, and
#: a state exactly at the threshold must go to the exact path, which uses the
#: blocks' own arithmetic (``tests/test_fused.py`` scans the threshold).
FOLD_SLACK = 1e-9


class ScalarKernel:
    """The closed loop of a :class:`graphs.fused.FusedFormation`, robot by robot.

    Parameters
    ----------
    fused : graphs.fused.FusedFormation
        Supplies the constants (gains, offsets, amplitudes, the graph, P,
        the obstacles) and the state layout; nothing is copied from the
        scenario a second time.
    """

    def __init__(self, fused):
        lay = fused._lay
        N = fused.n
        est_slot = {int(k): p for p, k in enumerate(lay.est.tolist())}
        rows, cols, vals = fused._edges
        senders = [[] for _ in range(N)]
        for i, j, w in zip(rows.tolist(), cols.tolist(), vals.tolist()):
            senders[i].append((j, w))
        self.robots = []
        for k in range(N):
            p = est_slot.get(k)
            self.robots.append((
                int(lay.ix[k]),                                   # first state (x, y, theta, zeta)
                float(fused._w1[k]), float(fused._w2[k]),
                float(fused._qx[k]), float(fused._qy[k]),
                float(fused._mu[k]), tuple(senders[k]),
                float(fused._kP[k]),                              # k1 P_i
                None if p is None else (int(lay.iax[p]), float(fused._gamma_est[p])),
                float(fused._r[k]), float(fused._b_over_r[k]),
                float(fused._half_r[k]), float(fused._half_r_over_b[k]),
            ))
        self.obstacles = tuple(
            (float(cx), float(cy), float(ri), float(ro), float(zz), float(ri - ro))
            for cx, cy, ri, ro, zz in zip(fused._cx, fused._cy, fused._R_in, fused._R_out,
                                          fused._Z)
        )
        self.k2 = float(fused._k2)
        self.est_heading = bool(fused._est_heading)
        self.n = N
        self.nstates = fused.nstates
        # Jacobian plan, one entry per non-empty column of the fused pattern:
        # (column, robot, is it a pose state, control laws to evaluate again, rows).
        receivers = [[] for _ in range(N)]
        for i in range(N):
            for j, _ in senders[i]:
                if i not in receivers[j]:
                    receivers[j].append(i)
        owner = {}
        for k in range(N):
            o = int(lay.ix[k])
            for c in range(o, o + 4):
                owner[c] = (k, True)
            if k in est_slot:
                ia = int(lay.iax[est_slot[k]])
                owner[ia], owner[ia + 1] = (k, False), (k, False)
        pat = fused.jac_sparsity
        self._jplan = []
        for c in range(pat.shape[1]):
            rows = pat.indices[pat.indptr[c]:pat.indptr[c + 1]].tolist()
            if not rows:
                continue
            k, is_pose = owner[c]
            again = [k] + [i for i in receivers[k] if i != k] if is_pose else [k]
            self._jplan.append((c, k, is_pose, tuple(again), tuple(rows), int(pat.indptr[c])))
        self._jindices = pat.indices.copy()
        self._jindptr = pat.indptr.copy()

    # ------------------------------------------------------------------ f(t, x)

    def _front(self, k, x):
        """Robot k's transformer (3), (5), field (7)-(8) and m_k; None if it may fault.

        Returns ``(mx, my, pieces)`` where ``pieces`` are what the control law needs.
        """
        o, w1, w2, qx, qy = self.robots[k][:5]
        sin, cos = math.sin, math.cos
        th, ze = x[o + 2], x[o + 3]
        h1, h2, h3, dh1, dh2, dh3 = transverse_function(ze, w1, w2)
        tb = th - h3
        c, s = cos(tb), sin(tb)
        sx = x[o] + c * h1 - s * h2
        sy = x[o + 1] + s * h1 + c * h2
        q12 = c * dh1 - s * dh2
        q22 = s * dh1 + c * dh2
        cth, sth = cos(th), sin(th)
        det_q = cth * q22 - q12 * sth
        if not abs(det_q) > Q_TOL:
            return None
        Ex = Ey = Jxx = Jxy = Jyy = 0.0
        near = False
        for cx, cy, r_in, r_out, zz, r_m_R in self.obstacles:
            dx, dy = sx - cx, sy - cy
            L = math.hypot(dx, dy)
            if L < r_out:
                if not L > r_in:
                    return None  # a collision: the exact path reports it
                den = L - r_out
                xarg = zz * (L - r_in) / den
                if not xarg > _EXP_FLOOR:
                    return None
                B = math.exp(xarg)
                omb = -math.expm1(xarg)
                if not omb > 1e-150:  # E = B / (1 - B) and dE/dL could overflow: exact path
                    return None
                e = B / omb
                de = e / omb * zz * r_m_R / (den * den)
                nx, ny = dx / L, dy / L
                eL = e / L
                nxx, nxy, nyy = nx * nx, nx * ny, ny * ny
                Ex += e * nx
                Ey += e * ny
                Jxx += de * nxx + eL * (1.0 - nxx)
                Jxy += de * nxy + eL * (0.0 - nxy)
                Jyy += de * nyy + eL * (1.0 - nyy)
                near = True
        return (sx + qx - Ex, sy + qy - Ey,
                (tb, c, s, h1, h2, dh3, q12, q22, cth, sth, det_q,
                 (Jxx, Jxy, Jyy) if near else None))

    def _back(self, k, fronts, ref, x, out):
        """Robot k's control law (13), (15) and state equations into ``out``; False if it may fault."""
        (o, _w1, _w2, _qx, _qy, mu, senders, kP, est, r, b_over_r, half_r,
         half_r_over_b) = self.robots[k]
        sr_x, sr_y, vr_x, vr_y, th_r, thd_r, rx, ry, rdx, rdy = ref[:10]
        mx, my, (tb, c, s, h1, h2, dh3, q12, q22, cth, sth, det_q, J) = fronts[k]
        zx = mu * (mx - sr_x)
        zy = mu * (my - sr_y)
        for j, a in senders:
            fj = fronts[j]
            zx += a * (mx - fj[0])
            zy += a * (my - fj[1])
        if est is None:
            ffx, ffy = vr_x, vr_y
        else:
            ie, gamma = est
            adx, ady, ddx, ddy = adaptive_law(rx, ry, zx, zy, gamma)
            ahx, ahy = x[ie], x[ie + 1]
            ffx = rdx * ahx + rx * adx + ddx
            ffy = rdy * ahy + ry * ady + ddy
            out[ie], out[ie + 1], out[ie + 2], out[ie + 3] = adx, ady, ddx, ddy
            ex = mx - (rx * ahx + x[ie + 2])  # e_x, e_y: the controller checks them
            ey = my - (ry * ahy + x[ie + 3])
            if not (ex - ex == 0.0 and ey - ey == 0.0):
                return False
            if self.est_heading:  # MATH-NOTES §7, as blocks.controller.control_law
                th_r, thd_r = heading(rdx * ahx, rdy * ahy, ref[10] * ahx + rdx * adx,
                                      ref[11] * ahy + rdy * ady)
        W = -self.k2 * math.remainder(tb - th_r, _TWO_PI) + thd_r
        o0x = -kP * zx + ffx
        o0y = -kP * zy + ffy
        if J is not None:
            Jxx, Jxy, Jyy = J
            a11, a12, a22 = 1.0 - Jxx, -Jxy, 1.0 - Jyy
            det_ij = a11 * a22 - a12 * a12
            if not det_ij > FOLD_TOL + FOLD_SLACK * (abs(a11 * a22) + a12 * a12):
                return False
            sdx = (a22 * o0x - a12 * o0y) / det_ij
            sdy = (a11 * o0y - a12 * o0x) / det_ij
        else:
            sdx, sdy = o0x, o0y
        u1, u2, zd = actuation(sdx, sdy, W, -s * h1 - c * h2, c * h1 - s * h2,
                               cth, sth, q12, q22, det_q, dh3, r, b_over_r)
        wr, wl = u1 + u2, u1 - u2
        vel = half_r * (wr + wl)
        out[o] = vel * cth
        out[o + 1] = vel * sth
        out[o + 2] = half_r_over_b * (wr - wl)
        out[o + 3] = zd
        return True

    def fronts(self, x):
        """Every robot's :meth:`_front` at x (a list of floats), or None."""
        fronts = []
        for k in range(self.n):
            f = self._front(k, x)
            if f is None:
                return None
            fronts.append(f)
        return fronts

    def rhs(self, ref, x, fronts=None):
        """dx/dt as a list of floats, or None when some robot may fault.

        ``ref`` is the reference block's 12 outputs
        (:func:`blocks.reference.reference_tuple`), ``x`` the state as a
        list of floats in the fused engine's order.
        """
        if fronts is None:
            fronts = self.fronts(x)
            if fronts is None:
                return None
        out = [0.0] * self.nstates
        for k in range(self.n):
            if not self._back(k, fronts, ref, x, out):
                return None
        return out

    # ------------------------------------------------------------------ Jacobian

    def jac(self, t, ref, x, dense=True):
        """Forward-difference Jacobian on the fused pattern, or None.

        ``dense=True``: an (nstates, nstates) array (for LSODA, which takes
        no other); ``dense=False``: ``(data, indices, indptr)`` of a CSC
        matrix with the pattern's structure, O(nnz) memory.

        A perturbed pose of robot k changes only m_k, so only robot k's
        front and the control laws of k and of the robots that hear it are
        evaluated again; a perturbed a_hat changes only robot k's control
        law; d_hat enters no derivative. The other entries are exact zeros
        (the sparsity pattern). None when the kernel cannot answer at x or
        at a perturbed point (the caller then uses the vectorised path).
        """
        xl = x.tolist()
        base = self.fronts(xl)
        if base is None:
            return None
        f0 = self.rhs(ref, xl, base)
        if f0 is None:
            return None
        n = self.nstates
        J = np.zeros((n, n)) if dense else np.zeros(self._jindices.size)
        eps = 1.4901161193847656e-08  # sqrt(machine epsilon)
        out = list(f0)
        for c, k, is_pose, again, rows, lo in self._jplan:
            xc = xl[c]
            xp = xc + eps * max(1.0, abs(xc))
            h = xp - xc  # exactly representable
            xl[c] = xp
            fr = base
            if is_pose:
                fk = self._front(k, xl)
                if fk is None:
                    return None
                fr = list(base)
                fr[k] = fk
            for i in again:
                if not self._back(i, fr, ref, xl, out):
                    return None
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
