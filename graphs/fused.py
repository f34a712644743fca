"""The fused engine: the whole closed loop as one vectorised right-hand side.

:func:`build_formation` wires one set of blocks per robot; python-control
then evaluates them one by one. :func:`build_fused` builds the *same*
closed loop from the same scenario, graph and Lemma 1 P as one object whose
right-hand side works on arrays of shape (N,) over all robots at once:

- the transverse function (3), the coordinate change (5) and the exact Q
  (MATH-NOTES §3) with the series of :mod:`blocks.transformer` near h3 = 0;
- the obstacle field (7)-(8) on an (N robots x M obstacles) grid, through
  :func:`blocks.obstacle_field.potential` (already vectorised);
- the consensus errors ``z = (L + U)(m - 1 s_r)`` (L 1 = 0) with L + U a
  ``scipy.sparse`` CSR matrix (no dense N x N array);
- the corrected control law (13) of :mod:`blocks.controller`, with its
  fault codes (:data:`blocks.controller.FAULTS`, ``FOLD_TOL``, ``Q_TOL``,
  checked in the same order) and its fallback (zero wheel speeds and
  zeta_dot for a faulty robot);
- the adaptive law (15) of :mod:`blocks.estimator`.

States and outputs carry the block diagram's names in its order, so a
state vector or a ``TimeResponseData`` of one engine is valid for the other
(``tests/test_fused.py`` checks that the trajectories agree to 1e-6).

Speed at small N
----------------
With two robots a numpy call costs more than the arithmetic in it. For at
most :data:`graphs.fused_scalar.SCALAR_MAX_ROBOTS` robots the single-state
right-hand side is :class:`graphs.fused_scalar.ScalarKernel`: the same
formulas robot by robot in Python floats, and for at most
:data:`graphs.fused_scalar.SCALAR_JAC_MAX_ROBOTS` robots its Jacobian too
(``kernel="auto"``; ``benchmarks/crossover.py`` measured where each kernel
wins). Larger formations use ``_rhs1``, written for few numpy calls: pairs
as (N, 2) arrays, several sines in one call, the field only for the (robot,
obstacle) pairs within an outer radius. Both return None whenever some robot
might fault, and the exact path (``_core``, the blocks' order of checks)
takes over; ``_core`` also serves the batched Jacobian, the fault codes and
the outputs. ``tests/test_fused.py`` compares every path with the blocks.

Jacobian
--------
:attr:`FusedFormation.jac_sparsity` is the pattern of the Jacobian: robot
i's derivatives depend on its own pose and zeta and on those of the robots
it receives from (through m_j); its pose rows also on its a_hat (the
feed-forward rho_dot ⊙ a_hat); d_hat enters no derivative, only the outputs
e_x, e_y, so its columns are empty. Nothing else (``tests/test_fused.py``
checks the pattern against finite differences of the blocks). :meth:`FusedFormation.jac`
fills that pattern by finite differences with column grouping (Curtis,
Powell and Reid): robots that no robot hears together are perturbed in the
same column, and all the perturbed columns are evaluated in *one* batched
call of the vectorised right-hand side (arrays of shape (N, K)). The cost of
a Jacobian is therefore that of a few right-hand sides whatever N is, where
plain finite differences cost one evaluation per state (MATH-NOTES §8).

Memory is O(N + edges) in the right-hand side and the Jacobian. Lemma 1
(:func:`graphs.lemma1.lemma1_report`) is the only dense N x N computation,
done once at build time; the object keeps its report, as the block diagram
does, in ``formation``.

Examples
--------
>>> fz = build_fused()
>>> fz.engine, fz.nstates, fz.state_labels[:2]
('fused', 12, ['robot_r1_x', 'robot_r1_y'])
>>> fz.rhs(0.0, fz.x0).shape
(12,)
"""

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from blocks.controller import FOLD_TOL, Q_TOL, actuation
from blocks.estimator import STATES as ESTIMATOR_STATES
from blocks.obstacle_field import _EXP_FLOOR, potential
from blocks.reference import OUTPUTS as REFERENCE_OUTPUTS, heading_arrays, reference_tuple
from blocks.transformer import (_SERIES_BELOW, _sinc_series, check_amplitudes, cosc1_array,
                                sinc1_array, transverse_arrays)

from .builder import ROBOT_OUTPUTS, FormationInfo, build_formation, prepare
from .fused_scalar import FOLD_SLACK, SCALAR_JAC_MAX_ROBOTS, SCALAR_MAX_ROBOTS, ScalarKernel
from .scenario import default_scenario

__all__ = [
    "FusedFormation",
    "build_fused",
    "build_system",
    "transverse_arrays",
    "ENGINES",
    "LSODA_MAX_STATES",
]

#: Engine names accepted by :func:`build_system`.
ENGINES = ("blocks", "fused")

#: Single-state kernels of the fused engine: ``"scalar"``
#: (:class:`graphs.fused_scalar.ScalarKernel`, Python floats robot by robot),
#: ``"numpy"`` (vectorised over robots) or ``"auto"`` (scalar for at most
#: :data:`graphs.fused_scalar.SCALAR_MAX_ROBOTS` robots, and its Jacobian for
#: at most :data:`graphs.fused_scalar.SCALAR_JAC_MAX_ROBOTS`).
KERNELS = ("auto", "scalar", "numpy")

#: Above this many states, :func:`graphs.simulate.simulate` runs the fused
#: engine with BDF and the sparse Jacobian when no method is asked for
#: (scipy's LSODA only takes a dense Jacobian).
LSODA_MAX_STATES = 200

_TWO_PI = 2.0 * math.pi
_OUTPUT_BLOCK = 1 << 15  # robots x output times evaluated at once by outputs()
_SQRT_EPS = math.sqrt(np.finfo(float).eps)
_REF_CACHE = 256  # reference values kept by FusedFormation._reference


# --------------------------------------------------------------------------- vectorised pieces


def _wrap(a):
    """wrap_angle of blocks.controller (IEEE remainder by 2 pi), elementwise and exact."""
    r = np.fmod(a, _TWO_PI)
    r = np.where(r > math.pi, r - _TWO_PI, r)
    return np.where(r < -math.pi, r + _TWO_PI, r)


try:  # the kernel behind ``csr_array @ dense``, without its per-call checks
    from scipy.sparse._sparsetools import csr_matvecs as _csr_matvecs
except ImportError:  # pragma: no cover - a future scipy without it
    _csr_matvecs = None


def _spmm(A, B):
    """``A @ B`` for a CSR matrix and a C-contiguous float array of shape (N, k)."""
    if _csr_matvecs is None:
        return A @ B
    out = np.zeros((A.shape[0], B.shape[1]))
    _csr_matvecs(A.shape[0], A.shape[1], B.shape[1], A.indptr, A.indices, A.data,
                 B.ravel(), out.ravel())
    return out


# --------------------------------------------------------------------------- the object


@dataclass(frozen=True)
class _Layout:
    """Index arrays of the state vector (block-diagram order)."""

    ix: np.ndarray
    iy: np.ndarray
    ith: np.ndarray
    iz: np.ndarray
    est: np.ndarray  # robot positions (0..N-1) of the estimating robots
    iax: np.ndarray
    iay: np.ndarray
    idx: np.ndarray
    idy: np.ndarray


class FusedFormation:
    """The closed loop of :func:`graphs.builder.build_formation` as one vectorised system.

    Build one with :func:`build_fused`. The attributes mirror the block
    diagram where :func:`graphs.simulate.simulate` needs them:
    ``state_labels``, ``output_labels``, ``nstates``, ``noutputs``,
    ``ninputs`` (0), ``name``, ``formation`` (a
    :class:`graphs.builder.FormationInfo`) and ``engine = "fused"``.

    Methods
    -------
    rhs(t, x)
        dx/dt, shape (nstates,).
    jac(t, x)
        Sparse (CSC) Jacobian, finite differences on :attr:`jac_sparsity`.
    jac_dense(t, x)
        The same as a dense array (for LSODA).
    outputs(t, X)
        The closed loop's outputs on a time grid, shape (noutputs, len(t)).
    fault_codes(t, x)
        Per-robot fault codes and det(I - J_E) at one state.
    quiet(t, x)
        A cheap test that no robot can report a fault at (t, x).
    """

    engine = "fused"
    ninputs = 0

    def __init__(self, scenario, topo, report, pvec, name="formation", kernel="auto"):
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}; got {kernel!r}")
        sc = scenario
        self.name = name
        robots = [sc.robot(r) for r in topo.followers]
        N = len(robots)
        self.n = N
        for spec in robots:
            check_amplitudes(spec.omega1, spec.omega2, who=f"transformer_{spec.name}")

        # --- state layout and labels, exactly as build_formation assembles them
        labels, x0, est_pos = [], {}, []
        ix, iy, ith, iz, iax, iay, idx_, idy = ([] for _ in range(8))
        estimating = []
        for k, spec in enumerate(robots):
            rb, tf, es = f"robot_{spec.name}", f"transformer_{spec.name}", f"estimator_{spec.name}"
            o = len(labels)
            ix.append(o), iy.append(o + 1), ith.append(o + 2), iz.append(o + 3)
            labels += [f"{rb}_x", f"{rb}_y", f"{rb}_theta", f"{tf}_zeta"]
            x0.update({f"{rb}_x": spec.pose[0], f"{rb}_y": spec.pose[1],
                       f"{rb}_theta": spec.pose[2], f"{tf}_zeta": spec.zeta})
            if not topo.mu[k] > 0:
                estimating.append(spec.name)
                est_pos.append(k)
                o = len(labels)
                iax.append(o), iay.append(o + 1), idx_.append(o + 2), idy.append(o + 3)
                labels += [f"{es}_{s}" for s in ESTIMATOR_STATES]
                x0.update({f"{es}_a_hat_x": spec.a_hat[0], f"{es}_a_hat_y": spec.a_hat[1],
                           f"{es}_d_hat_x": spec.d_hat[0], f"{es}_d_hat_y": spec.d_hat[1]})
        a = lambda v: np.asarray(v, dtype=np.intp)  # noqa: E731
        self._lay = _Layout(a(ix), a(iy), a(ith), a(iz), a(est_pos), a(iax), a(iay), a(idx_), a(idy))
        self._G4 = np.array([ix, iy, ith, iz], dtype=np.intp).reshape(4, -1)
        self._Gah = np.array([iax, iay], dtype=np.intp).reshape(2, -1).T.copy()
        self._Gest = np.array([iax, iay, idx_, idy], dtype=np.intp).reshape(4, -1).T.copy()
        self.state_labels = labels
        self.nstates = len(labels)
        self.x0 = np.array([x0[s] for s in labels], dtype=float)
        self.formation = FormationInfo(
            scenario=sc, topology=topo, lemma1=report,
            P={r: float(pvec[topo.index[r]]) for r in topo.followers},
            robots=tuple(topo.followers), estimating=tuple(estimating), x0=x0,
        )

        # --- output labels, exactly as build_formation names them
        olabels = []
        for spec in robots:
            olabels += [f"{spec.name}_{s}" for s in ROBOT_OUTPUTS]
            if spec.name in set(estimating):
                olabels += [f"{spec.name}_{s}" for s in ESTIMATOR_STATES]
        olabels += [f"ref_{s}" for s in REFERENCE_OUTPUTS]
        self.output_labels = olabels
        self.noutputs = len(olabels)

        # --- per-robot constants, (N,) arrays
        col = lambda attr: np.array([float(getattr(s, attr)) for s in robots])  # noqa: E731
        self._w1, self._w2 = col("omega1"), col("omega2")
        self._r, self._b = col("wheel_radius"), col("half_axle")
        self._qx = np.array([s.offset[0] for s in robots], dtype=float)
        self._qy = np.array([s.offset[1] for s in robots], dtype=float)
        self._gamma_est = col("gamma")[self._lay.est]
        self._mu = np.asarray(topo.mu, dtype=float).copy()
        self._kP = sc.k1 * np.asarray(pvec, dtype=float)  # -k1 P_i z_i, as (k1 * P) * z
        self._k1, self._k2 = float(sc.k1), float(sc.k2)
        self._pinned = self._mu > 0
        self._b_over_r = self._b / self._r           # (b/r) of u2, as blocks.controller
        self._half_r = 0.5 * self._r                 # (r/2) of (2)
        self._half_r_over_b = 0.5 * self._r / self._b
        self._ref = (sc.reference.rho, sc.reference.a, sc.reference.d)
        # MATH-NOTES §7: with heading = "estimated" a robot that is not pinned
        # tracks atan2(rho_dot ⊙ a_hat) instead of the broadcast theta_r.
        self._est_heading = sc.reference.heading == "estimated"
        self._ref_cache = {}
        # layouts and constants of the single-state fast path (_rhs1)
        self._nw2 = -self._w2
        self._ngam2 = -self._gamma_est[:, None]
        self._nkP2 = -self._kP[:, None]

        # --- obstacles
        obs = sc.obstacle_set()
        self.obstacles = obs
        self._M = len(obs)
        self._cx, self._cy = obs.centers[:, 0].copy(), obs.centers[:, 1].copy()
        self._R_in, self._R_out = obs.inner_radius, obs.outer_radius
        self._Z, self._RmR = obs.strength, obs.inner_radius - obs.outer_radius

        # --- graph: L + U as sparse CSR (O(N + E)); edges as (receiver, sender, weight)
        rows, cols, vals = [], [], []
        for rname in topo.followers:
            i = topo.index[rname]
            for j, w in topo.neighbors[rname]:
                rows.append(i), cols.append(topo.index[j]), vals.append(float(w))
        rows, cols, vals = a(rows), a(cols), np.asarray(vals, dtype=float)
        deg = np.bincount(rows, weights=vals, minlength=N) if rows.size else np.zeros(N)
        d = np.arange(N)
        self.LU = sp.csr_array(
            (np.concatenate([deg + self._mu, -vals]), (np.concatenate([d, rows]),
                                                       np.concatenate([d, cols]))),
            shape=(N, N))
        self._edges = (rows, cols, vals)
        self._build_jacobian_structure()
        # The single-state kernel (module docstring, "Speed at small N").
        # "auto" takes each kernel where benchmarks/crossover.py measured it faster.
        use = kernel if kernel != "auto" else ("scalar" if N <= SCALAR_MAX_ROBOTS else "numpy")
        self.kernel = use
        self._scalar = ScalarKernel(self) if use == "scalar" else None
        self._scalar_jac = use == "scalar" and (kernel == "scalar" or N <= SCALAR_JAC_MAX_ROBOTS)

        self.nfev = 0
        self.njev = 0

    def __repr__(self):
        return (f"FusedFormation(robots={self.n}, estimating={self._lay.est.size}, "
                f"obstacles={self._M}, states={self.nstates})")

    # ------------------------------------------------------------------ core

    @staticmethod
    def _ref_ok(ref):
        return math.isfinite(sum(ref))

    def _core(self, ref, X, mode, safe=False):
        """Evaluate the loop at the states ``X`` (nstates,) or (nstates, K).

        ``ref`` is the 12 reference signals (scalars, or arrays broadcasting
        against the trailing axis). ``mode`` is "rhs" (return dx/dt),
        "codes" (fault codes and det(I - J_E)) or "outputs" (a dict of
        per-robot signals). ``safe`` evaluates every fault case exactly
        (the blocks' order of checks, no division by a singular matrix);
        otherwise a fast path is tried and the safe one taken only when the
        fast path cannot vouch that no robot faults.
        """
        lay = self._lay
        batch = X.ndim == 2
        P = (lambda v: v[:, None]) if batch else (lambda v: v)  # noqa: E731
        xs, ys, th, ze = X[lay.ix], X[lay.iy], X[lay.ith], X[lay.iz]
        sr_x, sr_y, vr_x, vr_y, th_r, thd_r, rx, ry, rdx, rdy = ref[:10]

        # transformer (3), (5)
        h1, h2, h3, dh1, dh2, dh3 = transverse_arrays(ze, P(self._w1), P(self._w2))
        tb = th - h3
        c, s = np.cos(tb), np.sin(tb)
        sx = xs + c * h1 - s * h2
        sy = ys + s * h1 + c * h2

        # obstacle field (7)-(8), N x M
        M = self._M
        if M:
            Ex, Ey, Jxx, Jxy, Jyy, inside = self._field(sx, sy)
            mx = sx + P(self._qx) - Ex
            my = sy + P(self._qy) - Ey
        else:
            mx = sx + P(self._qx)
            my = sy + P(self._qy)

        # consensus errors: z = (L + U)(m - 1 s_r), as L 1 = 0
        zx = self.LU @ (mx - sr_x)
        zy = self.LU @ (my - sr_y)

        # feed-forward: s_r_dot (pinned) or the estimate's derivative (§5, (15))
        est = lay.est
        if est.size:
            ahx, ahy, dhx, dhy = X[lay.iax], X[lay.iay], X[lay.idx], X[lay.idy]
            g = P(self._gamma_est)
            zex, zey = zx[est], zy[est]
            adx, ady, ddx, ddy = -g * rx * zex, -g * ry * zey, -g * zex, -g * zey
            ffx = np.empty_like(zx)
            ffy = np.empty_like(zy)
            ffx[...] = vr_x
            ffy[...] = vr_y
            ffx[est] = rdx * ahx + rx * adx + ddx
            ffy[est] = rdy * ahy + ry * ady + ddy
        else:
            ffx, ffy = vr_x, vr_y

        if self._est_heading and est.size:
            th_r = np.array(np.broadcast_to(th_r, tb.shape))
            thd_r = np.array(np.broadcast_to(thd_r, tb.shape))
            rddx, rddy = ref[10], ref[11]
            th_r[est], thd_r[est] = heading_arrays(rdx * ahx, rdy * ahy, rddx * ahx + rdx * adx,
                                                    rddy * ahy + rdy * ady)
        W = -self._k2 * _wrap(tb - th_r) + thd_r
        kP = P(self._kP)
        o0x = -kP * zx + ffx
        o0y = -kP * zy + ffy

        q12 = c * dh1 - s * dh2
        q22 = s * dh1 + c * dh2
        q11, q21 = np.cos(th), np.sin(th)
        det_q = q11 * q22 - q12 * q21
        if M:
            a11, a12, a21, a22 = 1.0 - Jxx, -Jxy, -Jxy, 1.0 - Jyy
            det_ij = a11 * a22 - a12 * a21
        else:
            det_ij = np.ones_like(det_q)

        if mode == "rhs" and not safe:
            # Fast path: valid when no robot can fault (then the blocks' code is 0).
            ok = np.all(np.abs(det_q) > Q_TOL)
            if M:
                slack = FOLD_SLACK * (np.abs(a11 * a22) + a12 * a12)
                ok = ok and not inside.any() and np.all((det_ij > FOLD_TOL + slack)
                                                        & np.isfinite(det_ij))
            if est.size and ok:  # e_x, e_y (the controller checks them)
                with np.errstate(over="ignore", invalid="ignore"):
                    ok = (np.isfinite(mx[est] - (rx * ahx + dhx)).all()
                          and np.isfinite(my[est] - (ry * ahy + dhy)).all())
            if not ok:
                return None
            if M:
                sdx = (a22 * o0x - a12 * o0y) / det_ij
                sdy = (a11 * o0y - a21 * o0x) / det_ij
            else:
                sdx, sdy = o0x, o0y
            u1, u2, zd = actuation(sdx, sdy, W, -s * h1 - c * h2, c * h1 - s * h2, q11, q21,
                                   q12, q22, det_q, dh3, P(self._r), P(self._b_over_r))
            return self._derivatives(X, th, u1 + u2, u1 - u2, zd, zx, zy, rx, ry, P)

        # e = m - s_r, or m - (rho ⊙ a_hat + d_hat) for an estimating robot
        ex, ey = mx - sr_x, my - sr_y
        if est.size:
            ex = np.array(np.broadcast_to(ex, mx.shape))
            ey = np.array(np.broadcast_to(ey, my.shape))
            ex[est] = mx[est] - (rx * ahx + dhx)
            ey[est] = my[est] - (ry * ahy + dhy)

        # Exact fault codes, in blocks.controller's order of checks: a non-finite
        # input or intermediate (4), then inside (1), the fold (2), singular Q (3).
        finite = np.ones(det_q.shape, dtype=bool)
        for v in (sx, sy, tb, th, h1, h2, dh1, dh2, dh3, ffx, ffy, zx, zy,
                  W, o0x, o0y, mx, my, ex, ey, det_ij, det_q):
            finite &= np.isfinite(v)
        for v in (sr_x, sr_y, vr_x, vr_y, th_r, thd_r):
            finite &= np.isfinite(v)
        if M:
            for v in (Ex, Ey, Jxx, Jxy, Jyy):
                finite &= np.isfinite(v)
        code = np.zeros(det_q.shape)
        code[np.abs(det_q) <= Q_TOL] = 3
        code[det_ij <= FOLD_TOL] = 2
        if M:
            code[inside > 0] = 1
        code[~finite] = 4
        if mode == "codes":
            return code, det_ij, det_q

        bad = code != 0
        one = lambda v: np.where(bad, 1.0, v)  # noqa: E731
        if M:
            dij = one(det_ij)
            sdx = (a22 * o0x - a12 * o0y) / dij
            sdy = (a11 * o0y - a21 * o0x) / dij
        else:
            sdx, sdy = o0x, o0y
        u1, u2, zd = actuation(sdx, sdy, W, -s * h1 - c * h2, c * h1 - s * h2, q11, q21,
                               q12, q22, one(det_q), dh3, P(self._r), P(self._b_over_r))
        u1, u2, zd = (np.where(bad, 0.0, v) for v in (u1, u2, zd))  # a faulty robot stops
        wr, wl = u1 + u2, u1 - u2
        if mode == "rhs":
            return self._derivatives(X, th, wr, wl, zd, zx, zy, rx, ry, P)

        # outputs
        zeros = np.zeros(sx.shape)
        sig = dict(x=xs, y=ys, theta=th, zeta=ze, sx=sx, sy=sy, theta_bar=tb,
                   w_r=wr, w_l=wl, zeta_dot=zd, z_x=zx, z_y=zy, m_x=mx, m_y=my,
                   e_x=ex, e_y=ey, fault=code, det_IJ=det_ij, det_Q=det_q,
                   Ex=Ex if M else zeros, Ey=Ey if M else zeros,
                   inside=inside.astype(float) if M else zeros)
        return sig

    def _field(self, sx, sy):
        """E, J_E (Jyx = Jxy) and the collision count at the points (sx, sy), any shape.

        Only the (robot, obstacle) pairs closer than the outer radius are
        evaluated (elsewhere E = J_E = 0 exactly, (7)); their contributions are
        summed per robot in obstacle order, as blocks.obstacle_field does.
        """
        shape = sx.shape
        M = self._M
        dx = sx[..., None] - self._cx
        dy = sy[..., None] - self._cy
        L = np.hypot(dx, dy)
        near = L < self.obstacles.outer_radius
        if not near.any():
            z = np.zeros(shape)
            return z, z, z, z, z, z
        cell, ob = np.nonzero(near.reshape(-1, M))
        Ln = L.reshape(-1, M)[cell, ob]
        e, de, ins = potential(Ln, self.obstacles.inner_radius[ob],
                               self.obstacles.outer_radius[ob], self.obstacles.strength[ob])
        Ls = np.where(Ln > 0, Ln, 1.0)
        nx_ = dx.reshape(-1, M)[cell, ob] / Ls
        ny_ = dy.reshape(-1, M)[cell, ob] / Ls
        eL = e / Ls
        nxx, nxy, nyy = nx_ * nx_, nx_ * ny_, ny_ * ny_
        n = sx.size
        acc = lambda w: np.bincount(cell, weights=w, minlength=n).reshape(shape)  # noqa: E731
        return (acc(e * nx_), acc(e * ny_), acc(de * nxx + eL * (1.0 - nxx)),
                acc(de * nxy + eL * (0.0 - nxy)), acc(de * nyy + eL * (1.0 - nyy)),
                acc(ins.astype(float)))

    def _front1(self, x):
        """Transformer (3), (5) and the pieces of Q at one state, in few numpy calls.

        Closed forms throughout, except d/du (sin u / u), whose closed form
        cancels near u = 0: there the series of :func:`blocks.transformer.sinc1`.
        (The other closed forms are accurate to a few ulp at any u != 0.)
        """
        N = self.n
        S4 = x[self._G4]                       # rows x, y, theta, zeta
        th = S4[2]
        sin2, cos2 = np.sin(S4[2:]), np.cos(S4[2:])
        sth, sze = sin2
        cth, cze = cos2
        U = np.empty((3, N))                   # h3, theta_bar, h3/2
        h3 = np.multiply(self._w2, cze, out=U[0])
        np.subtract(th, h3, out=U[1])
        np.multiply(0.5, h3, out=U[2])
        dh3 = self._nw2 * sze
        sU, cU = np.sin(U), np.cos(U)
        s3, st, shalf = sU
        c3, ct = cU[0], cU[1]
        h3sq = h3 * h3
        au = np.abs(h3)
        if not au.min() > 0.0:  # h3 = 0 exactly: the blocks' series everywhere
            S, dS = sinc1_array(h3)
            C, dC = cosc1_array(h3)
        else:
            S = s3 / h3
            dS = (h3 * c3 - s3) / h3sq
            omc = 2.0 * shalf ** 2
            C = omc / h3
            dC = (h3 * s3 - omc) / h3sq
            small = au < _SERIES_BELOW
            if small.any():
                dS = np.where(small, _sinc_series(h3)[1], dS)
        a = self._w1 * sze
        da = self._w1 * cze
        h1, h2 = a * S, a * C
        dh1 = da * S + a * dS * dh3
        dh2 = da * C + a * dC * dh3
        ch1, sh2, sh1, ch2 = ct * h1, st * h2, st * h1, ct * h2
        sx = S4[0] + ch1 - sh2
        sy = S4[1] + sh1 + ch2
        q12 = ct * dh1 - st * dh2
        q22 = st * dh1 + ct * dh2
        det_q = cth * q22 - q12 * sth
        return (U[1], sth, cth, dh3, ch1, sh2, sh1, ch2, sx, sy, q12, q22, det_q)

    def _field1(self, dx, dy, L, near):
        """E and J_E over the (robot, obstacle) pairs within the outer radius, (7)-(8).

        :func:`blocks.obstacle_field.potential` and the sums of
        :func:`blocks.obstacle_field.field_terms`, written for the pairs that
        matter at one state. None when a point is at or inside an inner
        radius, or so close to an outer radius that exp underflows: the exact
        path (:meth:`_core`, which calls ``potential`` itself) decides then.
        """
        i, k = np.nonzero(near)
        Ln = L[i, k]
        if not (Ln > self._R_in[k]).all():
            return None
        den = Ln - self._R_out[k]
        xarg = self._Z[k] * (Ln - self._R_in[k]) / den
        if not xarg.min() > _EXP_FLOOR:
            return None
        B = np.exp(xarg)
        omb = -np.expm1(xarg)
        if not omb.min() > 1e-150:  # E = B / (1 - B) and dE/dL could overflow: exact path
            return None
        e = B / omb
        de = e / omb * self._Z[k] * self._RmR[k] / (den * den)
        nx_, ny_ = dx[i, k] / Ln, dy[i, k] / Ln
        eL = e / Ln
        nxx, nxy, nyy = nx_ * nx_, nx_ * ny_, ny_ * ny_
        n = self.n
        return (np.bincount(i, e * nx_, n), np.bincount(i, e * ny_, n),
                np.bincount(i, de * nxx + eL * (1.0 - nxx), n),
                np.bincount(i, de * nxy + eL * (0.0 - nxy), n),
                np.bincount(i, de * nyy + eL * (1.0 - nyy), n))

    def _rhs1(self, ref, x):
        """dx/dt at one finite state by the shortest route, or None when a robot may fault.

        The same formulas as :meth:`_core` with fewer, larger numpy operations
        (pairs as (N, 2) arrays; sin and cos of several signals in one call),
        because at small N the cost of a right-hand side is the number of
        numpy calls, not the arithmetic.
        """
        lay, N = self._lay, self.n
        sr_x, sr_y, vr_x, vr_y, th_r, thd_r, rx, ry, rdx, rdy = ref[:10]
        tb, sth, cth, dh3, ch1, sh2, sh1, ch2, sx, sy, q12, q22, det_q = self._front1(x)
        if not np.abs(det_q).min() > Q_TOL:
            return None
        mm = np.empty((N, 2))
        np.add(sx, self._qx, out=mm[:, 0])
        np.add(sy, self._qy, out=mm[:, 1])
        field = None
        if self._M:
            dx = sx[:, None] - self._cx
            dy = sy[:, None] - self._cy
            L = np.hypot(dx, dy)
            near = L < self._R_out
            if near.any():
                field = self._field1(dx, dy, L, near)
                if field is None:
                    return None
                Ex, Ey, Jxx, Jxy, Jyy = field
                mm[:, 0] -= Ex
                mm[:, 1] -= Ey
        sr2 = np.array([sr_x, sr_y])
        z2 = _spmm(self.LU, mm - sr2)
        ff2 = np.empty((N, 2))
        ff2[:] = (vr_x, vr_y)
        est = lay.est
        if est.size:
            ze2 = z2[est]
            rho2 = np.array([rx, ry])
            ad2 = self._ngam2 * rho2 * ze2      # (15), as blocks.estimator.adaptive_law
            dd2 = self._ngam2 * ze2
            rd2 = np.array([rdx, rdy])
            ah2 = x[self._Gah]
            ff2[est] = rd2 * ah2 + rho2 * ad2 + dd2
            # e = m - (rho ⊙ a_hat + d_hat): the controller checks it is finite
            with np.errstate(over="ignore", invalid="ignore"):
                e_ok = np.isfinite(mm[est] - (rho2 * ah2 + x[self._Gest[:, 2:]])).all()
            if not e_ok:
                return None
            if self._est_heading:
                v2 = rd2 * ah2
                a2 = np.array(ref[10:12]) * ah2 + rd2 * ad2
                th_e, thd_e = heading_arrays(v2[:, 0], v2[:, 1], a2[:, 0], a2[:, 1])
                th_r, thd_r = np.full(N, th_r), np.full(N, thd_r)
                th_r[est], thd_r[est] = th_e, thd_e
        d = np.fmod(tb - th_r, _TWO_PI)
        if np.abs(d).max() > math.pi:
            d = _wrap(d)
        W = -self._k2 * d + thd_r
        o0 = self._nkP2 * z2 + ff2
        o0x, o0y = o0[:, 0], o0[:, 1]
        if field is not None:
            a11, a12, a22 = 1.0 - Jxx, -Jxy, 1.0 - Jyy
            det_ij = a11 * a22 - a12 * a12
            if not (det_ij > FOLD_TOL + FOLD_SLACK * (np.abs(a11 * a22) + a12 * a12)).all():
                return None
            sdx = (a22 * o0x - a12 * o0y) / det_ij
            sdy = (a11 * o0y - a12 * o0x) / det_ij
        else:
            sdx, sdy = o0x, o0y
        u1, u2, zd = actuation(sdx, sdy, W, -sh1 - ch2, ch1 - sh2, cth, sth, q12, q22, det_q,
                               dh3, self._r, self._b_over_r)
        wr, wl = u1 + u2, u1 - u2
        out = np.empty(self.nstates)
        D4 = np.empty((4, N))
        vel = self._half_r * (wr + wl)
        np.multiply(vel, cth, out=D4[0])
        np.multiply(vel, sth, out=D4[1])
        np.multiply(self._half_r_over_b, wr - wl, out=D4[2])
        D4[3] = zd
        out[self._G4] = D4
        if est.size:
            out[self._Gest] = np.concatenate([ad2, dd2], axis=1)
        return out

    def _derivatives(self, X, th, wr, wl, zd, zx, zy, rx, ry, P):
        """Robot (2), transformer and estimator (15) state equations into one vector."""
        lay = self._lay
        vel = P(self._half_r) * (wr + wl)
        out = np.empty_like(X)
        out[lay.ix] = vel * np.cos(th)
        out[lay.iy] = vel * np.sin(th)
        out[lay.ith] = P(self._half_r_over_b) * (wr - wl)
        out[lay.iz] = zd
        est = lay.est
        if est.size:
            g = P(self._gamma_est)
            zex, zey = zx[est], zy[est]
            out[lay.iax] = -g * rx * zex
            out[lay.iay] = -g * ry * zey
            out[lay.idx] = -g * zex
            out[lay.idy] = -g * zey
        return out

    def _reference(self, t):
        # A small cache: the solver repeats t (Jacobians, corrector iterations),
        # and the per-step fault check asks again at the accepted steps' times.
        t = float(t)
        cache = self._ref_cache
        val = cache.get(t)
        if val is None:
            if len(cache) >= _REF_CACHE:
                cache.clear()
            val = cache[t] = reference_tuple(t, *self._ref)
        return val

    def _eval(self, t, X, mode):
        ref = self._reference(t)
        if mode == "rhs" and self._scalar is not None and X.ndim == 1:
            xl = X.tolist()  # finiteness checked on the lists: cheaper than numpy at this size
            if math.isfinite(sum(xl)) and self._ref_ok(ref):
                out = self._scalar.rhs(ref, xl)
                if out is not None and math.isfinite(sum(out)):
                    return np.array(out)
        elif mode == "rhs" and np.isfinite(X).all() and self._ref_ok(ref):
            out = self._rhs1(ref, X) if X.ndim == 1 else self._core(ref, X, "rhs")
            # A non-finite z, ff or E always reaches dx/dt (IEEE arithmetic), so a
            # finite result here means the blocks' "non-finite input" check passes.
            if out is not None and np.isfinite(out).all():
                return out
        with np.errstate(all="ignore"):
            return self._core(ref, X, mode, safe=True)

    # ------------------------------------------------------------------ public API

    def rhs(self, t, x):
        """dx/dt of the closed loop at (t, x); x in :attr:`state_labels` order.

        Examples
        --------
        >>> from graphs.builder import build_formation, initial_state
        >>> fz, bl = build_fused(), build_formation()
        >>> x = initial_state(bl)
        >>> bool(np.allclose(fz.rhs(1.0, x), bl._rhs(1.0, x, []), rtol=1e-12, atol=1e-12))
        True
        """
        self.nfev += 1
        return self._eval(t, np.asarray(x, dtype=float), "rhs")

    def fault_codes(self, t, x):
        """``(codes, det_IJ)``: per-robot fault codes (:data:`blocks.controller.FAULTS`) and det(I - J_E).

        Examples
        --------
        >>> fz = build_fused()
        >>> codes, det = fz.fault_codes(0.0, fz.x0)
        >>> codes.tolist(), det.tolist()
        ([0.0, 0.0], [1.0, 1.0])
        """
        code, det_ij, _ = self._eval(t, np.asarray(x, dtype=float), "codes")
        return code, det_ij

    def quiet(self, t, x):
        """True when no robot can report a fault at (t, x); see :meth:`quiet_many`.

        Examples
        --------
        >>> fz = build_fused()
        >>> fz.quiet(0.0, fz.x0)
        True
        """
        return bool(self.quiet_many([t], np.asarray(x, dtype=float)[:, None])[0])

    def quiet_many(self, t, X, margin=1e-9):
        """For each column of ``X`` (states at times ``t``): can no robot fault there?

        A cheap, conservative test: every state and reference value is finite
        and moderate (so no signal of the control law can overflow), ``|det Q|``
        is far above ``Q_TOL``, and each transformed point is either outside
        every obstacle's outer radius (there E = J_E = 0 exactly) or clearly
        outside the inner radii with a finite field and ``det(I - J_E)`` well
        above ``FOLD_TOL``. The margins absorb any rounding difference from the
        blocks' scalar evaluation, so :func:`graphs.simulate.simulate` skips the
        exact check of either engine where this is True. False means "look
        closer", not "fault".

        Returns
        -------
        numpy.ndarray of bool, shape (len(t),)
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X = np.asarray(X, dtype=float).reshape(self.nstates, t.size)
        R = np.array([self._reference(float(tk)) for tk in t]).T  # (12, k)
        with np.errstate(all="ignore"):
            ok = (np.abs(X).max(axis=0, initial=0.0) < 1e30) & (np.abs(R).max(axis=0) < 1e30)
            if not ok.any():
                return ok
            X = np.where(ok, X, 0.0)
            lay = self._lay
            h1, h2, h3, dh1, dh2, _ = transverse_arrays(X[lay.iz], self._w1[:, None],
                                                         self._w2[:, None])
            th = X[lay.ith]
            tb = th - h3
            c, s = np.cos(tb), np.sin(tb)
            det_q = np.cos(th) * (s * dh1 + c * dh2) - (c * dh1 - s * dh2) * np.sin(th)
            ok &= (np.abs(det_q) > 1e3 * Q_TOL).all(axis=0)
            if self._M:
                sx = X[lay.ix] + c * h1 - s * h2
                sy = X[lay.iy] + s * h1 + c * h2
                L = np.hypot(sx[..., None] - self._cx, sy[..., None] - self._cy)  # (N, k, M)
                far = (L >= self._R_out * (1.0 + margin) + margin).all(axis=(0, 2))
                if not far.all():
                    ok &= (L > self._R_in * (1.0 + margin) + margin).all(axis=(0, 2))
                    Ex, Ey, Jxx, Jxy, Jyy, inside = self._field(sx, sy)
                    det_ij = (1.0 - Jxx) * (1.0 - Jyy) - Jxy * Jxy
                    ok &= far | (np.isfinite(Ex + Ey).all(axis=0)
                                 & (det_ij > 10.0 * FOLD_TOL).all(axis=0)
                                 & (inside == 0).all(axis=0))
        return ok

    def fault_codes_many(self, t, X):
        """Per-robot fault codes at each column of ``X``, shape (N, len(t)), exactly."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X = np.asarray(X, dtype=float).reshape(self.nstates, t.size)
        R = np.array([self._reference(float(tk)) for tk in t]).T
        with np.errstate(all="ignore"):
            code, det_ij, _ = self._core(tuple(R), X, "codes", safe=True)
        return code, det_ij

    def jac(self, t, x):
        """Sparse (CSC) Jacobian of :meth:`rhs` at (t, x), finite differences on the pattern."""
        if self._scalar_jac:
            J = self._jac_scalar(t, x, dense=False)
            if J is not None:
                return sp.csc_array(J, shape=(self.nstates,) * 2)
        return self._jac_batched(t, x)

    def jac_dense(self, t, x):
        """:meth:`jac` as a dense array (scipy's LSODA takes no sparse Jacobian)."""
        if self._scalar_jac:
            J = self._jac_scalar(t, x)
            if J is not None:
                return J
        return self._jac_batched(t, x).toarray()

    def _jac_scalar(self, t, x, dense=True):
        x = np.asarray(x, dtype=float)
        if not np.isfinite(x).all():
            return None
        ref = self._reference(t)
        if not self._ref_ok(ref):
            return None
        J = self._scalar.jac(t, ref, x, dense=dense)
        if J is not None:  # otherwise _jac_batched answers, and counts
            self.njev += 1
        return J

    def _jac_batched(self, t, x):
        self.njev += 1
        x = np.asarray(x, dtype=float)
        shape = (self.nstates,) * 2
        h = _SQRT_EPS * np.maximum(1.0, np.abs(x))
        h = (x + h) - x  # exactly representable steps
        K = self._ngroups
        X = np.empty((self.nstates, K + 1))
        X[:] = x[:, None]
        live = self._group >= 0  # columns with no entries are not perturbed
        X[np.flatnonzero(live), self._group[live]] += h[live]
        F = self._eval(t, X, "rhs")
        f0 = F[:, K]
        vals = (F[self._jrows, self._jgroup] - f0[self._jrows]) / h[self._jcols]
        return sp.csc_array((vals, self._jindices, self._jindptr), shape=shape)

    def outputs(self, t, X):
        """The closed loop's outputs (:attr:`output_labels`) at times ``t`` and states ``X``.

        Parameters
        ----------
        t : array_like, shape (T,)
        X : array_like, shape (nstates, T)

        Returns
        -------
        numpy.ndarray, shape (noutputs, T)
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X = np.asarray(X, dtype=float).reshape(self.nstates, t.size)
        Y = np.empty((self.noutputs, t.size))
        block = max(1, _OUTPUT_BLOCK // max(1, self.n))  # bounded temporaries
        for lo in range(0, t.size, block):
            hi = min(t.size, lo + block)
            self._outputs_into(Y[:, lo:hi], t[lo:hi], X[:, lo:hi])
        return Y

    def _outputs_into(self, Y, t, X):
        R = np.array([self._reference(float(tk)) for tk in t]).T  # (12, T)
        with np.errstate(all="ignore"):
            sig = self._core(tuple(R), X, "outputs", safe=True)
        lay = self._lay
        for s in ROBOT_OUTPUTS:
            Y[self._out_rows[s]] = np.broadcast_to(sig[s], (self.n, t.size))
        if lay.est.size:
            for s, idx in zip(ESTIMATOR_STATES, (lay.iax, lay.iay, lay.idx, lay.idy)):
                Y[self._out_rows[s]] = X[idx]
        Y[self._out_rows["ref"]] = R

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

    # ------------------------------------------------------------------ structure

    def _build_jacobian_structure(self):
        lay, N = self._lay, self.n
        rows_, cols_, _ = self._edges
        # Robot i's rows: its pose (x, y, theta, zeta) rows depend on its pose,
        # its a_hat (through the feed-forward rho_dot ⊙ a_hat) and the poses of
        # the robots it hears (through m_j); its estimator rows (15) on z_i
        # only, that is on the same poses. d_hat enters no derivative (only
        # the outputs e_x, e_y), so its columns are empty.
        pose = [[lay.ix[k], lay.iy[k], lay.ith[k], lay.iz[k]] for k in range(N)]
        ahat = [[] for _ in range(N)]
        erows = [[] for _ in range(N)]
        own = [list(p) for p in pose]  # every state of robot k (for the colouring)
        for p, k in enumerate(lay.est):
            ahat[k] = [lay.iax[p], lay.iay[p]]
            erows[k] = [lay.iax[p], lay.iay[p], lay.idx[p], lay.idy[p]]
            own[k] += erows[k]
        senders = [[] for _ in range(N)]
        for i, j in zip(rows_.tolist(), cols_.tolist()):
            senders[i].append(j)
        jr, jc = [], []
        for i in range(N):
            heard = list(pose[i])
            for j in senders[i]:
                heard += pose[j]
            for r in pose[i]:
                jr += [r] * (len(heard) + len(ahat[i]))
                jc += heard + ahat[i]
            for r in erows[i]:
                jr += [r] * len(heard)
                jc += heard
        pattern = sp.csc_array((np.ones(len(jr)), (np.asarray(jr, dtype=np.intp),
                                                   np.asarray(jc, dtype=np.intp))),
                               shape=(self.nstates,) * 2)
        pattern.sum_duplicates()
        pattern.sort_indices()
        pattern.data[:] = 1.0
        self.jac_sparsity = pattern

        # Robot-level colouring: robots j, k conflict when some robot hears both
        # (or one hears the other); then no row of J sees two columns of a colour.
        conflict = [set() for _ in range(N)]
        for i in range(N):
            grp = [i] + senders[i]
            for a in grp:
                conflict[a].update(grp)
        colour = np.full(N, -1)
        for k in range(N):  # greedy, in robot order
            used = {colour[j] for j in conflict[k] if colour[j] >= 0}
            c = 0
            while c in used:
                c += 1
            colour[k] = c
        # column group = (colour, slot within the robot's states); empty columns: -1
        slot_of = np.empty(self.nstates, dtype=np.intp)
        robot_of = np.empty(self.nstates, dtype=np.intp)
        for k in range(N):
            for sl, st in enumerate(own[k]):
                slot_of[st], robot_of[st] = sl, k
        live = np.diff(pattern.indptr) > 0
        key = colour[robot_of] * 8 + slot_of
        uniq, group = np.unique(key[live], return_inverse=True)
        self._group = np.full(self.nstates, -1, dtype=np.intp)
        self._group[live] = group
        self._ngroups = int(uniq.size)
        self.ncolours = int(colour.max()) + 1 if N else 0
        self._jindices = pattern.indices.astype(np.intp)
        self._jindptr = pattern.indptr.astype(np.intp)
        self._jcols = np.repeat(np.arange(self.nstates), np.diff(pattern.indptr))
        self._jrows = self._jindices
        self._jgroup = self._group[self._jcols]

        # output rows by signal kind
        index = {lbl: k for k, lbl in enumerate(self.output_labels)}
        names = self.formation.robots
        self._out_rows = {s: np.array([index[f"{r}_{s}"] for r in names], dtype=np.intp)
                          for s in ROBOT_OUTPUTS}
        est_names = [names[k] for k in lay.est]
        for s in ESTIMATOR_STATES:
            self._out_rows[s] = np.array([index[f"{r}_{s}"] for r in est_names], dtype=np.intp)
        self._out_rows["ref"] = np.array([index[f"ref_{s}"] for s in REFERENCE_OUTPUTS],
                                         dtype=np.intp)


# --------------------------------------------------------------------------- builders


def build_fused(graph=None, scenario=None, *, obstacles=True, P=None, name="formation",
                kernel="auto"):
    """Build the closed loop as one :class:`FusedFormation` (engine ``"fused"``).

    Same arguments and checks as :func:`graphs.builder.build_formation`; the
    same scenario, graph and P give the same states, outputs and trajectory.
    ``kernel`` (:data:`KERNELS`) picks the single-state right-hand side:
    ``"auto"`` (default) by the number of robots, or ``"scalar"`` /
    ``"numpy"`` to force one (the results agree to rounding).

    Examples
    --------
    >>> fz = build_fused()
    >>> fz.formation.robots, fz.formation.estimating, fz.formation.P
    (('r1', 'r2'), ('r2',), {'r1': 1.0, 'r2': 0.5})
    >>> fz.jac_sparsity.shape, fz.ncolours, fz.kernel
    ((12, 12), 2, 'scalar')
    """
    sc = default_scenario() if scenario is None else scenario
    sc, topo, report, pvec = prepare(graph, sc, obstacles=obstacles, P=P)
    return FusedFormation(sc, topo, report, pvec, name=name, kernel=kernel)


def build_system(engine="blocks", graph=None, scenario=None, *, obstacles=True, P=None):
    """The closed loop for either engine; what ``--engine`` selects.

    Parameters
    ----------
    engine : {"blocks", "fused"}
        ``"blocks"``: :func:`graphs.builder.build_formation` (a
        ``control.InterconnectedSystem``); ``"fused"``: :func:`build_fused`.
    graph, scenario, obstacles, P
        As for :func:`graphs.builder.build_formation`.

    Both results go to :func:`graphs.simulate.simulate`, which returns the
    same kind of result (``result.engine`` says which).

    Examples
    --------
    >>> build_system("fused").engine
    'fused'
    >>> type(build_system("blocks")).__name__
    'OrderedInterconnectedSystem'
    >>> build_system("fast")
    Traceback (most recent call last):
    ...
    ValueError: engine must be one of blocks, fused; got 'fast'
    """
    if engine == "blocks":
        return build_formation(graph, scenario, obstacles=obstacles, P=P)
    if engine == "fused":
        return build_fused(graph, scenario, obstacles=obstacles, P=P)
    raise ValueError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")
