"""graphs.topology: checks first (edge cases), then matrices, then constructors."""

import math
import time
import tracemalloc

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp

from graphs.topology import (
    Topology,
    TopologyError,
    adjacency,
    binary_tree,
    chain,
    check_topology,
    directed_cycle,
    followers,
    in_degrees,
    laplacian,
    pinned_laplacian,
    pinning,
    random_rooted_digraph,
    topology,
)


def _with(G, *edges, **attrs):
    G = G.copy()
    G.add_edges_from(edges, **attrs)
    return G


def _weighted_chain(w):
    G = chain(3)
    G["r1"]["r2"]["weight"] = w
    return G


def _unreachable():
    # node order differs from name order: the error must follow node order
    G = nx.DiGraph()
    G.add_nodes_from(["leader", "r1", "r4", "r2", "r3", "r5"])
    G.add_edges_from([("leader", "r1"), ("r1", "r2"), ("r2", "r5"), ("r4", "r3"), ("r3", "r4")])
    return G


# (graph factory, leader, pieces the one-line message must contain, unreachable)
MALFORMED = {
    "empty": (nx.DiGraph, "leader", ["empty"], []),
    "only leader": (lambda: nx.empty_graph(["leader"], create_using=nx.DiGraph), "leader",
                    ["no followers", "'leader'"], []),
    "unknown leader": (lambda: chain(2), "boss", ["'boss'", "not a node"], []),
    "unhashable leader": (lambda: chain(2), ["leader"], ["not a node"], []),
    "self-loop": (lambda: _with(chain(3), ("r2", "r2")), "leader", ["self-loop", "r2"], []),
    "edge into leader": (lambda: _with(chain(3), ("r2", "leader"), ("r3", "leader")), "leader",
                         ["into leader 'leader'", "r2 -> leader, r3 -> leader"], []),
    "zero weight": (lambda: _weighted_chain(0), "leader", ["r1 -> r2", "weight 0;"], []),
    "negative weight": (lambda: _weighted_chain(-1.5), "leader", ["r1 -> r2", "weight -1.5"], []),
    "nan weight": (lambda: _weighted_chain(math.nan), "leader", ["r1 -> r2", "weight nan"], []),
    "inf weight": (lambda: _weighted_chain(np.inf), "leader", ["r1 -> r2", "weight inf"], []),
    "string weight": (lambda: _weighted_chain("2"), "leader", ["r1 -> r2", "weight '2'"], []),
    "unreachable": (_unreachable, "leader",
                    ["not reachable from leader 'leader'", "Assumption 2", ": r4, r3"],
                    ["r4", "r3"]),
    "undirected": (lambda: nx.Graph([("leader", "r1")]), "leader", ["DiGraph", "got Graph"], []),
    "multigraph": (lambda: nx.MultiDiGraph([("leader", "r1")]), "leader",
                   ["got MultiDiGraph"], []),
    "not a graph": (lambda: {"leader": ["r1"]}, "leader", ["got dict"], []),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_check_topology_refuses(case):
    make, leader, pieces, unreachable = MALFORMED[case]
    with pytest.raises(TopologyError) as info:
        check_topology(make(), leader)
    msg = str(info.value)
    assert "\n" not in msg
    for piece in pieces:
        assert piece in msg
    assert info.value.unreachable == unreachable
    with pytest.raises(TopologyError, match="."):  # topology() runs the same check
        topology(make(), leader)


def test_topology_error_is_value_error():
    with pytest.raises(ValueError):
        check_topology(nx.DiGraph(), "leader")


def test_all_bad_edges_counted():
    G = chain(4)
    G["r1"]["r2"]["weight"] = 0
    G["r2"]["r3"]["weight"] = -2
    with pytest.raises(TopologyError, match=r"r1 -> r2 has weight 0; .*\(and 1 more"):
        check_topology(G, "leader")


def test_matrices_do_not_need_reachability():
    # L is defined for any digraph; only check_topology/topology demand Assumption 2
    G = _unreachable()
    L = laplacian(G, "leader")
    assert L.shape == (5, 5)
    np.testing.assert_array_equal(L.sum(axis=1), 0)
    with pytest.raises(TopologyError, match="self-loop"):
        laplacian(_with(chain(2), ("r1", "r1")), "leader")


# --------------------------------------------------------------------------
# matrices at non-trivial weights


@pytest.fixture
def weighted():
    """Followers in insertion order c, a, b (not sorted); weights all different.

    c receives from a (0.7) and b (1.3); a from c (2.0); b from the leader
    (0.4) and a (3.0); a from the leader (1.1).
    """
    G = nx.DiGraph()
    G.add_nodes_from(["c", "leader", "a", "b"])
    G.add_edge("a", "c", weight=0.7)
    G.add_edge("b", "c", weight=1.3)
    G.add_edge("c", "a", weight=2.0)
    G.add_edge("leader", "b", weight=0.4)
    G.add_edge("a", "b", weight=3.0)
    G.add_edge("leader", "a", weight=1.1)
    return G


A_W = np.array([[0.0, 0.7, 1.3],   # c
                [2.0, 0.0, 0.0],   # a
                [0.0, 3.0, 0.0]])  # b
MU_W = np.array([0.0, 1.1, 0.4])


def test_followers_order(weighted):
    assert followers(weighted, "leader") == ["c", "a", "b"]


def test_matrices(weighted):
    np.testing.assert_array_equal(adjacency(weighted, "leader"), A_W)
    np.testing.assert_array_equal(in_degrees(weighted, "leader"), [2.0, 2.0, 3.0])
    L = np.diag(A_W.sum(axis=1)) - A_W
    np.testing.assert_allclose(laplacian(weighted, "leader"), L, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(pinning(weighted, "leader"), MU_W)
    np.testing.assert_allclose(pinned_laplacian(weighted, "leader"), L + np.diag(MU_W),
                               rtol=0, atol=1e-15)


def test_sparse_matches_dense(weighted):
    for fn in (adjacency, laplacian, pinned_laplacian):
        S = fn(weighted, "leader", sparse=True)
        assert isinstance(S, sp.csr_array)
        np.testing.assert_array_equal(S.toarray(), fn(weighted, "leader"))


def test_order_permutes_rows_and_columns(weighted):
    order = ["a", "b", "c"]
    perm = [1, 2, 0]
    np.testing.assert_array_equal(adjacency(weighted, "leader", order=order),
                                  A_W[np.ix_(perm, perm)])
    np.testing.assert_array_equal(pinning(weighted, "leader", order=order), MU_W[perm])
    with pytest.raises(TopologyError, match="missing: b; not followers: leader"):
        laplacian(weighted, "leader", order=["a", "c", "leader"])
    with pytest.raises(TopologyError, match="exactly once"):
        laplacian(weighted, "leader", order=["a", "a", "b", "c"])


def test_topology_bundle(weighted):
    T = topology(weighted, "leader")
    assert isinstance(T, Topology)
    assert T.followers == ("c", "a", "b") and T.n == 3
    assert T.index == {"c": 0, "a": 1, "b": 2}
    np.testing.assert_array_equal(T.A, A_W)
    np.testing.assert_array_equal(T.mu, MU_W)
    np.testing.assert_array_equal(T.U, np.diag(MU_W))
    np.testing.assert_allclose(T.L, np.diag(A_W.sum(axis=1)) - A_W, atol=1e-15)
    assert T.pinned == (False, True, True)
    assert list(T.neighbors) == list(T.followers)
    assert T.neighbors == {"c": (("a", 0.7), ("b", 1.3)), "a": (("c", 2.0),), "b": (("a", 3.0),)}
    # neighbors reproduce A, which is all a controller needs
    for name, senders in T.neighbors.items():
        for sender, w in senders:
            assert T.A[T.index[name], T.index[sender]] == w
    with pytest.raises(ValueError):
        T.A[0, 0] = 1.0
    with pytest.raises(AttributeError):
        T.leader = "x"


def test_topology_bundle_sparse(weighted):
    T = topology(weighted, "leader")
    # built sparse; the dense A and L only on first access
    assert "A" not in T.__dict__ and "L" not in T.__dict__
    for S, fn in ((T.A_sparse, adjacency), (T.L_sparse, laplacian), (T.M_sparse, pinned_laplacian)):
        assert isinstance(S, sp.csr_array) and S.has_canonical_format
        np.testing.assert_array_equal(S.toarray(), fn(weighted, "leader"))
        with pytest.raises(ValueError):
            S.data[0] = 1.0
    np.testing.assert_array_equal(T.M_sparse.toarray(), T.L + T.U)
    assert T.A is T.A and T.L is T.L                          # built once, then kept
    with pytest.raises(ValueError):
        T.L[0, 0] = 1.0
    # the read-only sparse matrices still take part in ordinary arithmetic
    v = np.arange(1.0, 4.0)
    np.testing.assert_allclose(T.M_sparse @ v, (T.L + T.U) @ v)
    np.testing.assert_allclose((T.L_sparse + T.L_sparse.T).toarray(), T.L + T.L.T)


def test_topology_of_ten_thousand_robots_is_sparse():
    """No N x N array: one dense 10,000 x 10,000 array would be 800 MB.

    Measured (2026-12-16): 0.2 s and a tracemalloc peak of 6 MB (the dense
    bundle took 5.5 s and 1.5 GB).
    """
    n = 10_000
    G = binary_tree(n)
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        T = topology(G, "leader")
        wall = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50 * 2**20, f"peak {peak / 2**20:.0f} MB"
    assert wall < 3.0, f"{wall:.1f} s"
    assert "A" not in T.__dict__ and "L" not in T.__dict__
    assert T.n == n and T.A_sparse.nnz == n - 1 and T.M_sparse.nnz == 2 * n - 1
    assert T.neighbors["r10000"] == (("r5000", 1.0),) and T.pinned[0] and sum(T.pinned) == 1


def test_large_sparse_is_cheap():
    n = 1500
    G = random_rooted_digraph(n, p=2.0 / n, seed=3, weighted=True)
    S = pinned_laplacian(G, "leader", sparse=True)
    assert S.shape == (n, n)
    assert S.nnz <= n + G.number_of_edges()
    np.testing.assert_allclose(S.sum(axis=1), pinning(G, "leader"), atol=1e-12)


# --------------------------------------------------------------------------
# constructors


def test_chain_binary_tree_cycle():
    assert list(chain(4)) == ["leader", "r1", "r2", "r3", "r4"]
    np.testing.assert_array_equal(laplacian(chain(3), "leader"),
                                  [[0, 0, 0], [-1, 1, 0], [0, -1, 1]])
    T = binary_tree(7)
    assert sorted(T.successors("r3")) == ["r6", "r7"]
    assert list(T.predecessors("r7")) == ["r3"]
    assert T.number_of_edges() == 7 and nx.is_arborescence(T)
    C = directed_cycle(4, pinned=(2, 4))
    check_topology(C, "leader")
    np.testing.assert_array_equal(pinning(C, "leader"), [0, 1, 0, 1])
    assert C.has_edge("r4", "r1")
    with pytest.raises(ValueError, match="pinned"):
        directed_cycle(4, pinned=(5,))
    with pytest.raises(ValueError, match="pinned"):
        directed_cycle(4, pinned=())
    with pytest.raises(ValueError, match=">= 2"):
        directed_cycle(1)
    with pytest.raises(ValueError, match="clashes"):
        chain(3, leader="r2")
    with pytest.raises(ValueError, match="integer"):
        chain(0)


@pytest.mark.parametrize("seed", range(40))
def test_random_rooted_digraph_is_rooted(seed):
    n = 1 + seed % 9
    k = 1 + seed % n
    G = random_rooted_digraph(n, p=0.4, seed=seed, weighted=seed % 2 == 1, n_pinned=k)
    check_topology(G, "leader")
    assert list(G) == ["leader"] + [f"r{i}" for i in range(1, n + 1)]
    assert G.out_degree("leader") == k
    assert nx.number_of_selfloops(G) == 0
    weights = [w for *_, w in G.edges(data="weight")]
    if seed % 2:
        assert all(0.2 <= w <= 3.0 for w in weights)
    else:
        assert all(w is None for w in weights)


def test_random_rooted_digraph_seeded_and_dense():
    G1 = random_rooted_digraph(8, p=0.5, seed=11, weighted=True)
    G2 = random_rooted_digraph(8, p=0.5, seed=11, weighted=True)
    assert nx.utils.graphs_equal(G1, G2)
    assert not nx.utils.graphs_equal(G1, random_rooted_digraph(8, p=0.5, seed=12, weighted=True))
    # p = 1: every follower pair is joined both ways, plus the single leader edge
    assert random_rooted_digraph(6, p=1.0, seed=0).number_of_edges() == 6 * 5 + 1
    # p = 0: just the arborescence
    assert nx.is_arborescence(random_rooted_digraph(6, p=0.0, seed=0))
    with pytest.raises(ValueError, match="probability"):
        random_rooted_digraph(3, p=1.5)
    with pytest.raises(ValueError, match="n_pinned"):
        random_rooted_digraph(3, n_pinned=4)


def test_random_rooted_digraph_keeps_its_graphs():
    # recorded with the N x N draw rng.random((n, n)) < p; the row-by-row draw
    # consumes the same stream, so every seeded graph is unchanged
    G = random_rooted_digraph(5, p=0.3, seed=2)
    assert list(G.edges()) == [
        ("leader", "r3"), ("r1", "r3"), ("r1", "r4"), ("r1", "r5"), ("r2", "r3"),
        ("r3", "r5"), ("r3", "r4"), ("r4", "r1"), ("r5", "r2")]
    W = random_rooted_digraph(40, p=0.1, seed=4, weighted=True)
    assert W.number_of_edges() == 194
    assert list(W.edges())[:3] == [("leader", "r32"), ("r1", "r4"), ("r1", "r20")]
    assert sum(w for *_, w in W.edges(data="weight")) == pytest.approx(296.78934726322666, rel=1e-14)
