"""The fused engine's Jacobian: its exact sparsity pattern and grouped finite differences.

Robot i's pose rows (x, y, theta, zeta) depend on its own pose, on its
a_hat (through the feed-forward rho_dot ⊙ a_hat) and on the poses of the
robots it hears (through m_j); its estimator rows (15) on z_i only, that
is on the same poses. d_hat enters no derivative (only the outputs e_x,
e_y), so its columns are empty. Nothing else.

The pattern is filled by forward differences with column grouping (Curtis,
Powell and Reid): robots j, k conflict when some robot hears both (or one
hears the other); robots of one colour are perturbed in the same column,
and all the perturbed columns are evaluated in *one* call of the fused
right-hand side on an (N, K) array. A Jacobian then costs about one
right-hand side on K + 1 columns, whatever N is, where plain finite
differences cost one evaluation per state.

Every forward difference of the engine (this batched one, the scalar
kernel's column by column, the compiled kernel's) takes its step from
:func:`forward_step`.
"""

import math

import numpy as np
import scipy.sparse as sp

from blocks.numerics import ARRAYS, FLOATS

__all__ = ["JacobianPlan", "forward_step", "STEP"]

#: The relative step of a forward difference: sqrt(machine epsilon).
STEP = math.sqrt(np.finfo(float).eps)


def forward_step(x, xp=FLOATS):
    """Where a forward difference at ``x`` evaluates, and its step: ``(x + h, (x + h) - x)``.

    ``h = STEP max(1, |x|)``; the step returned is the difference of the two
    points as floats (so exactly what separates them), not ``h``. ``xp``: the
    namespace of :mod:`blocks.numerics` (``FLOATS``, ``ARRAYS`` or ``TRACE``,
    which the compiled Jacobian traces).

    Examples
    --------
    >>> xq, h = forward_step(3.0)
    >>> xq - 3.0 == h, h == STEP * 3.0
    (True, True)
    >>> forward_step(np.array([0.0, -2.0]), ARRAYS)[1] / STEP
    array([1., 2.])
    """
    xq = x + STEP * xp.maximum(1.0, xp.abs(x))
    return xq, xq - x


class JacobianPlan:
    """Pattern and column groups of a formation (its
    :class:`formation.engines.layout.FormationLayout`).

    Attributes
    ----------
    pattern : scipy.sparse.csc_array
        1 where the Jacobian may be non-zero.
    ncolours, ngroups : int
        Robot colours, and perturbed columns per Jacobian.
    senders, receivers : list of list of int
        For each robot, the robots it hears, and those that hear it.
    """

    def __init__(self, layout):
        N, nst = layout.n, layout.nstates
        idx = layout.index
        rows_, cols_, _ = layout.edges
        est_slot = {int(k): p for p, k in enumerate(layout.estimating.tolist())}
        pose = [[int(idx[s][k]) for s in ("x", "y", "theta", "zeta")] for k in range(N)]
        ahat = [[] for _ in range(N)]
        erows = [[] for _ in range(N)]
        own = [list(p) for p in pose]  # every state of robot k (for the colouring)
        for k, p in est_slot.items():
            ahat[k] = [int(idx["a_hat_x"][p]), int(idx["a_hat_y"][p])]
            erows[k] = ahat[k] + [int(idx["d_hat_x"][p]), int(idx["d_hat_y"][p])]
            own[k] += erows[k]
        senders = [[] for _ in range(N)]
        receivers = [[] for _ in range(N)]
        for i, j in zip(rows_.tolist(), cols_.tolist()):
            senders[i].append(j)
            if i not in receivers[j]:
                receivers[j].append(i)
        self.senders, self.receivers = senders, receivers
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
                               shape=(nst, nst))
        pattern.sum_duplicates()
        pattern.sort_indices()
        pattern.data[:] = 1.0
        self.pattern = pattern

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
        slot_of = np.empty(nst, dtype=np.intp)
        robot_of = np.empty(nst, dtype=np.intp)
        for k in range(N):
            for sl, st in enumerate(own[k]):
                slot_of[st], robot_of[st] = sl, k
        live = np.diff(pattern.indptr) > 0
        key = colour[robot_of] * 8 + slot_of
        uniq, group = np.unique(key[live], return_inverse=True)
        self.group = np.full(nst, -1, dtype=np.intp)
        self.group[live] = group
        self.ngroups = int(uniq.size)
        self.ncolours = int(colour.max()) + 1 if N else 0
        self.robot_of = robot_of
        self._indices = pattern.indices.astype(np.intp)
        self._indptr = pattern.indptr.astype(np.intp)
        self._cols = np.repeat(np.arange(nst), np.diff(pattern.indptr))
        self._gcols = self.group[self._cols]

    def batched(self, fz, t, x):
        """The sparse (CSC) Jacobian of ``fz.rhs`` at (t, x): one call on ngroups + 1 columns."""
        nst = fz.nstates
        xq, h = forward_step(x, ARRAYS)
        K = self.ngroups
        X = np.empty((nst, K + 1))
        X[:] = x[:, None]
        live = self.group >= 0  # columns with no entries are not perturbed
        X[np.flatnonzero(live), self.group[live]] = xq[live]
        F = fz.rhs_many(t, X)
        f0 = F[:, K]
        vals = (F[self._indices, self._gcols] - f0[self._indices]) / h[self._cols]
        return sp.csc_array((vals, self._indices, self._indptr), shape=(nst, nst))
