"""The stiff solver's linear algebra when the robots' graph has no cycle: block substitution.

BDF solves ``(I - c J) d = r`` at every Newton iteration and factors
``I - c J`` whenever its step changes. A robot's rows of J depend on its
own states and on those of the robots it hears, nothing else
(:mod:`formation.engines.jacobian`). When the relation "hears" has no cycle
(a tree rooted at the pinned robots, any DAG), the robots can be ordered so
that everyone comes after those it hears: then ``I - c J`` is block lower
triangular, with one dense block per robot (4 states if pinned, 8 if it
estimates) on the diagonal, and

    d_i = D_i^-1 (r_i - sum_{j heard by i} C_ij d_j)

solves it level by level (the robots whose senders are all solved), each
level in a few numpy calls. Factoring is inverting the diagonal blocks.
This is exact Gaussian elimination in that order, without fill and
without pivoting between robots (each block is inverted with partial
pivoting), in O(states + non-zeros). SuperLU, general-purpose, costs
12-15 times more at 10,000 robots than at 1,000 for 10 times the
non-zeros (measured on the benchmark's binary-tree Newton matrices:
factorisation 4.5 and 55 ms, solve 0.27 and 3.0 ms; docs/speed.md).

A diagonal block that is singular or not finite, or an entry outside the
block triangle, falls back to SuperLU for that factorisation. A graph with a
cycle uses SuperLU throughout.

Examples
--------
>>> import scipy.sparse as sp
>>> lu = BlockTriangularLU(starts=[0, 2, 4], sizes=[2, 2, 2], senders=[[], [0], [0, 1]])
>>> lu.levels
[[0], [1], [2]]
>>> A = sp.csc_array(np.array([[2., 1, 0, 0, 0, 0], [0, 3, 0, 0, 0, 0],
...                            [1, 0, 4, 0, 0, 0], [0, 2, 1, 5, 0, 0],
...                            [0, 1, 1, 0, 2, 0], [1, 0, 0, 3, 1, 1]]))
>>> b = np.arange(1.0, 7.0)
>>> bool(np.allclose(A @ lu.factor(A).solve(b), b, rtol=1e-14))
True
>>> BlockTriangularLU([0, 1], [1, 1], [[1], [0]]).levels is None   # a cycle
True
"""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

__all__ = ["BlockTriangularLU"]


class BlockTriangularLU:
    """Factor and solve ``I - c J`` block by block in an order of the robots' acyclic graph.

    Parameters
    ----------
    starts, sizes : sequence of int
        Robot k's states are ``starts[k] .. starts[k] + sizes[k] - 1``; the
        ranges cover the state vector.
    senders : sequence of sequence of int
        The robots each robot hears (its rows may depend on their states).

    ``levels`` is None when the graph has a cycle: then :meth:`factor` is SuperLU's.
    """

    def __init__(self, starts, sizes, senders):
        n_rob = len(sizes)
        starts = np.asarray(starts, dtype=np.intp)
        sizes = np.asarray(sizes, dtype=np.intp)
        self.n = int(sizes.sum())
        self.robot_of = np.repeat(np.arange(n_rob), sizes)
        self.local = np.arange(self.n) - np.repeat(starts, sizes)
        # levels by Kahn's algorithm on "i hears j"
        indeg = np.array([len(set(s) - {i}) for i, s in enumerate(senders)], dtype=np.intp)
        hearers = [[] for _ in range(n_rob)]
        for i, s in enumerate(senders):
            for j in set(s) - {i}:
                hearers[j].append(i)
        level = [i for i in range(n_rob) if indeg[i] == 0]
        levels, done = [], 0
        while level:
            levels.append(level)
            done += len(level)
            nxt = []
            for j in level:
                for i in hearers[j]:
                    indeg[i] -= 1
                    if indeg[i] == 0:
                        nxt.append(i)
            level = sorted(nxt)
        self.levels = levels if done == n_rob else None
        if self.levels is None:
            return
        # each level's robots grouped by block size (pinned robots have fewer states), the
        # rows of a level in that order: robot by robot, each robot's states in turn
        # (groups are numbered in this order; each robot has its group and its slot in it)
        self._plan = []
        self._level_of = np.empty(n_rob, dtype=np.intp)
        self._group_of = np.empty(n_rob, dtype=np.intp)
        self._slot = np.empty(n_rob, dtype=np.intp)
        group_sizes = []
        for n_l, lv in enumerate(self.levels):
            lv = np.asarray(lv, dtype=np.intp)
            self._level_of[lv] = n_l
            groups, rows = [], []
            for size in np.unique(sizes[lv]).tolist():
                g = lv[sizes[lv] == size]
                self._group_of[g], self._slot[g] = len(group_sizes), np.arange(len(g))
                group_sizes.append(size)
                groups.append((g, size, len(rows) and sum(len(r) for r in rows)))
                rows.append((starts[g][:, None] + np.arange(size)[None, :]).ravel())
            self._plan.append((groups, np.concatenate(rows)))
        self._group_sizes = np.asarray(group_sizes, dtype=np.intp)
        self._last = None

    def factor(self, A):
        """The factorisation of the sparse matrix A: an object with ``solve(b)``."""
        if self.levels is None:
            return splu(sp.csc_matrix(A))
        A = sp.csc_array(A)  # BDF's I - c J is CSC already: no copy
        A.sum_duplicates()  # (a no-op on scipy's results: they are canonical)
        plan = self._structure(A)
        if plan.upward:  # an entry outside the block triangle: not this solver's matrix
            return splu(sp.csc_matrix(A))
        d = A.data
        if not np.isfinite(d).all():
            return splu(sp.csc_matrix(A))
        steps = []
        try:
            for (groups, rows), C, dpos in zip(self._plan, plan.blocks, plan.dpos):
                inv = []
                for (g, size, at), pos in zip(groups, dpos):
                    D = np.zeros(len(g) * size * size)
                    D[pos[1]] = d[pos[0]]
                    inv.append((at, at + len(g) * size, size,
                                np.linalg.inv(D.reshape(len(g), size, size))))
                if C is not None:
                    Cl, take = C
                    C = sp.csr_array((d[take], Cl.indices, Cl.indptr), shape=Cl.shape)
                steps.append((rows, C, inv))
        except np.linalg.LinAlgError:
            return splu(sp.csc_matrix(A))
        return _Factor(self.n, steps)

    def _structure(self, A):
        """Where A's entries go (the diagonal blocks, each level's coupling rows), kept
        while A's sparsity structure stays the same (it changes only where an entry of
        I - c J is exactly 0)."""
        last = self._last
        if (last is not None and last.indptr.shape == A.indptr.shape
                and last.indices.shape == A.indices.shape
                and np.array_equal(last.indptr, A.indptr)
                and np.array_equal(last.indices, A.indices)):
            return last
        c = np.repeat(np.arange(self.n), np.diff(A.indptr))
        r = A.indices
        rob_r, rob_c = self.robot_of[r], self.robot_of[c]
        plan = _Structure()
        plan.indptr, plan.indices = A.indptr.copy(), A.indices.copy()
        own = rob_r == rob_c
        # diagonal blocks: for each group, (positions in A.data, positions in its block
        # stack), in one pass over the entries sorted by group
        keep = np.flatnonzero(own)
        gid = self._group_of[rob_r[keep]]
        order = np.argsort(gid, kind="stable")
        keep, gid = keep[order], gid[order]
        size = self._group_sizes[gid]
        flat = (self._slot[rob_r[keep]] * size + self.local[r[keep]]) * size + self.local[c[keep]]
        bounds = np.searchsorted(gid, np.arange(len(self._group_sizes) + 1))
        plan.dpos, q = [], 0
        for groups, _rows in self._plan:
            plan.dpos.append([(keep[bounds[q + k]:bounds[q + k + 1]],
                               flat[bounds[q + k]:bounds[q + k + 1]]) for k in range(len(groups))])
            q += len(groups)
        off = np.flatnonzero(~own)
        # every coupling must come from a robot of an earlier level, or the substitution
        # would use an unsolved value: anything else goes to SuperLU
        plan.upward = bool((self._level_of[rob_c[off]] >= self._level_of[rob_r[off]]).any())
        # the coupling entries, each holding its position in A.data (+ 1: never 0), so
        # that each level's rows can be gathered from A.data at every factorisation
        C = sp.csr_array((off.astype(float) + 1.0, (r[off], c[off])), shape=(self.n, self.n))
        plan.blocks = []
        for n_l, (_groups, rows) in enumerate(self._plan):
            Cl = C[rows]
            if n_l == 0 or Cl.nnz == 0:  # the first level hears nobody
                plan.blocks.append(None)
                continue
            plan.blocks.append((Cl, Cl.data.astype(np.intp) - 1))  # positions in A.data
        self._last = plan
        return plan


class _Structure:
    """A's sparsity structure and where its entries go (:meth:`BlockTriangularLU._structure`)."""


class _Factor:
    """``solve(b)`` by substitution, level by level (see :class:`BlockTriangularLU`)."""

    def __init__(self, n, steps):
        self.n, self.steps = n, steps

    def solve(self, b):
        b = np.asarray(b)
        x = np.zeros(self.n, dtype=np.result_type(b.dtype, float))
        for rows, C, inv in self.steps:
            rhs = b[rows] if C is None else b[rows] - C @ x
            for lo, hi, size, Dinv in inv:
                part = rhs[lo:hi].reshape(-1, size, 1)
                x[rows[lo:hi]] = np.matmul(Dinv, part).ravel()
        return x
