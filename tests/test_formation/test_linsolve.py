"""formation.engines.linsolve: block substitution for BDF's Newton systems on acyclic graphs.

Against scipy's sparse direct solver on random block lower triangular systems (block sizes
4 and 8 as the fused engine's robots have, random senders), on the engine's own Newton
matrix I - c J, and through a whole stiff run compared with SuperLU's.
"""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from formation.engines.fused import build_fused
from formation.engines.linsolve import BlockTriangularLU
from formation.simulate import simulate


def random_system(seed, n_rob=40, cyclic=False):
    rng = np.random.default_rng(seed)
    sizes = rng.choice([4, 8], n_rob)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    order = rng.permutation(n_rob)  # the robots' topological order is not their numbering
    rank = np.empty(n_rob, dtype=int)
    rank[order] = np.arange(n_rob)
    senders = [[int(j) for j in order[:rank[i]] if rng.random() < 3.0 / max(1, rank[i])]
               for i in range(n_rob)]
    if cyclic:
        i, j = order[-1], order[0]
        senders[j].append(int(i))
    n = int(sizes.sum())
    A = np.zeros((n, n))
    for i in range(n_rob):
        si = slice(starts[i], starts[i] + sizes[i])
        A[si, si] = rng.normal(size=(sizes[i], sizes[i])) + 4 * np.eye(sizes[i])
        for j in senders[i]:
            sj = slice(starts[j], starts[j] + sizes[j])
            A[si, sj] = rng.normal(size=(sizes[i], sizes[j])) * (rng.random((sizes[i], sizes[j])) < 0.5)
    return starts, sizes, senders, sp.csc_array(A)


@pytest.mark.parametrize("seed", range(8))
def test_solves_random_block_triangular_systems(seed):
    starts, sizes, senders, A = random_system(seed)
    lu = BlockTriangularLU(starts, sizes, senders)
    assert lu.levels is not None and sum(map(len, lu.levels)) == len(sizes)
    level_of = {k: n for n, lv in enumerate(lu.levels) for k in lv}
    assert all(level_of[j] < level_of[i] for i, s in enumerate(senders) for j in s)
    F = lu.factor(A)
    b = np.random.default_rng(seed + 100).normal(size=A.shape[0])
    np.testing.assert_allclose(F.solve(b), spsolve(sp.csc_matrix(A), b), rtol=1e-10, atol=1e-12)
    # a second matrix with the same structure reuses the plan; one with another structure not
    A2 = A.copy()
    A2.data = A2.data * 1.5
    np.testing.assert_allclose(lu.factor(A2).solve(b), spsolve(sp.csc_matrix(A2), b),
                               rtol=1e-10, atol=1e-12)
    A3 = sp.csc_array(A.toarray() * (np.abs(A.toarray()) > 0.3) + np.eye(A.shape[0]) * 4)
    np.testing.assert_allclose(lu.factor(A3).solve(b), spsolve(sp.csc_matrix(A3), b),
                               rtol=1e-10, atol=1e-12)


def test_a_cycle_and_a_bad_block_go_to_superlu():
    starts, sizes, senders, A = random_system(3, cyclic=True)
    lu = BlockTriangularLU(starts, sizes, senders)
    assert lu.levels is None
    b = np.ones(A.shape[0])
    np.testing.assert_allclose(A @ lu.factor(A).solve(b), b, rtol=1e-9, atol=1e-9)
    # a diagonal block that is singular or not finite: SuperLU decides, as without this
    # solver (a block triangular matrix with a singular block is singular: SuperLU says so)
    starts, sizes, senders, A = random_system(4)
    lu = BlockTriangularLU(starts, sizes, senders)
    for bad in ("nan", "singular"):
        D = A.toarray()
        k = starts[5]
        if bad == "nan":
            D[k, k] = np.nan
        else:
            D[k:k + sizes[5], k:k + sizes[5]] = 0.0
        with pytest.raises(RuntimeError, match="(?i)factor"):
            lu.factor(sp.csc_array(D))


def test_which_graphs_get_the_block_solver():
    """Acyclic graphs with wide levels (at least BLOCK_LU_MIN_WIDTH robots per level on
    average); a chain (one robot per level) and a graph with a cycle keep SuperLU."""
    from benchmarks.cases import grid_scenario
    from formation.engines.fused import BLOCK_LU_MIN_WIDTH

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tree = build_fused(*grid_scenario(1000, "binary_tree", 0, 1.0))
        chain = build_fused(*grid_scenario(300, "chain", 0, 1.0))
        small = build_fused(*grid_scenario(300, "binary_tree", 0, 1.0))
        loops = build_fused(*grid_scenario(1000, "random", 0, 1.0))
    assert len(tree.linear_solver().levels) == 10 and 1000 >= 10 * BLOCK_LU_MIN_WIDTH
    assert chain.linear_solver() is None and small.linear_solver() is None  # 9 levels of 300
    assert loops.linear_solver() is None


def test_the_engines_newton_matrix(monkeypatch):
    from benchmarks.cases import grid_scenario
    import formation.engines.fused as fused

    monkeypatch.setattr(fused, "BLOCK_LU_MIN_WIDTH", 1)  # the block solver at 300 robots
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fz = build_fused(*grid_scenario(300, "binary_tree", 6, 5.0))
    lin = fz.linear_solver()
    assert lin is not None and len(lin.levels) == 9  # a binary tree of 300: depth 8
    J = fz.jac(0.7, fz.x0 + 0.01)
    A = sp.csc_array(sp.identity(fz.nstates, format="csc") - 0.05 * J)
    b = np.random.default_rng(0).normal(size=fz.nstates)
    np.testing.assert_allclose(lin.factor(A).solve(b), spsolve(sp.csc_matrix(A), b),
                               rtol=1e-9, atol=1e-11)


def test_a_stiff_run_equals_superlu(monkeypatch):
    from benchmarks.cases import grid_scenario
    import formation.engines.fused as fused

    monkeypatch.setattr(fused, "BLOCK_LU_MIN_WIDTH", 1)  # the block solver at 300 robots

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        args = grid_scenario(300, "binary_tree", 6, 5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lemma 1's note on the tree
        assert build_fused(*args).linear_solver() is not None
        fast = simulate(build_fused(*args), 5.0, raise_on_fault=False)
        monkeypatch.setattr(type(build_fused(*args)), "linear_solver", lambda self: None)
        slow = simulate(build_fused(*args), 5.0, raise_on_fault=False)
    assert fast.complete and slow.complete and fast.method == slow.method == "BDF"
    np.testing.assert_allclose(fast.response.states, slow.response.states, rtol=0, atol=1e-6)


def test_an_entry_outside_the_block_triangle_goes_to_superlu():
    """A matrix that does not fit the graph given (a robot depending on a later one) is
    solved exactly all the same, by SuperLU."""
    starts, sizes, senders, A = random_system(6)
    lu = BlockTriangularLU(starts, sizes, senders)
    first, last = lu.levels[0][0], lu.levels[-1][0]
    D = A.toarray()
    D[starts[first], starts[last]] = 0.7  # the root hears the last level
    A2 = sp.csc_array(D)
    b = np.random.default_rng(1).normal(size=A.shape[0])
    np.testing.assert_allclose(lu.factor(A2).solve(b), spsolve(sp.csc_matrix(A2), b),
                               rtol=1e-10, atol=1e-12)
