"""graphs.lemma1 against docs/departures.md §11, with Q rebuilt independently in numpy."""

import json
import time
import tracemalloc
import warnings

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from graphs.lemma1 import (
    DEFAULT_TOL,
    DENSE_MAX_N,
    Lemma1Report,
    Lemma1Warning,
    choose_P,
    lemma1_report,
)
from graphs.topology import (
    TopologyError,
    binary_tree,
    chain,
    directed_cycle,
    random_rooted_digraph,
    topology,
)


def rebuild(G, leader="leader"):
    """A, mu straight from the edge list, without graphs.topology."""
    names = [n for n in G if n != leader]
    idx = {n: i for i, n in enumerate(names)}
    A = np.zeros((len(names), len(names)))
    mu = np.zeros(len(names))
    for u, v, data in G.edges(data=True):
        w = data.get("weight", 1.0)
        if u == leader:
            mu[idx[v]] = w
        else:
            A[idx[v], idx[u]] = w
    return A, mu


def direct_Q(A, mu, which="paper"):
    M = np.diag(A.sum(axis=1) + mu) - A
    ones = np.ones(len(mu))
    v = np.linalg.solve(M, ones) if which == "paper" else np.linalg.solve(M.T, ones)
    P = np.diag(1.0 / v) if which == "paper" else np.diag(v)
    return v, P @ M + M.T @ P


def positive_definite(Q, tol=DEFAULT_TOL):
    lam = np.linalg.eigvalsh(Q)
    return lam[0] > tol * np.abs(lam).max(), lam


def counterexample():
    """docs/departures.md §11: n1 <- n3; n2 <- n1, n3, leader; n3 <- n1, n2."""
    G = nx.DiGraph()
    G.add_nodes_from(["leader", "n1", "n2", "n3"])
    G.add_edges_from([("n3", "n1"), ("n1", "n2"), ("n3", "n2"), ("leader", "n2"),
                      ("n1", "n3"), ("n2", "n3")])
    return G


# --------------------------------------------------------------------------
# the two worked examples of docs/departures.md §11


def test_paper_example():
    rep = lemma1_report(chain(2), "leader")
    np.testing.assert_allclose(rep.topology.L, [[0, 0], [-1, 1]])
    np.testing.assert_allclose(rep.topology.U, np.diag([1, 0]))
    np.testing.assert_allclose(rep.qbar, [1, 2], rtol=1e-14)
    np.testing.assert_allclose(rep.P_paper, [1, 0.5], rtol=1e-14)
    np.testing.assert_allclose(rep.Q, [[2, -0.5], [-0.5, 1]], rtol=1e-14)
    np.testing.assert_allclose(rep.Q_eigenvalues, np.linalg.eigvalsh([[2, -0.5], [-0.5, 1]]))
    assert rep.holds and rep.holds_alternative
    np.testing.assert_allclose(rep.P_alternative, [2, 1], rtol=1e-14)
    # alternative Q = [[4, -1], [-1, 2]]; Q1 = P mu + 1 = (3, 1)
    np.testing.assert_allclose(rep.Q_alternative, [[4, -1], [-1, 2]], rtol=1e-14)
    assert rep.P_choice == "paper"
    np.testing.assert_array_equal(rep.P_used, rep.P_paper)


def test_counterexample_fails_and_auto_switches():
    G = counterexample()
    rep = lemma1_report(G, "leader", which=None)
    assert rep.followers == ("n1", "n2", "n3")
    np.testing.assert_allclose(rep.qbar, [9, 6, 8], rtol=1e-13)
    assert rep.lambda_min == pytest.approx(-5.795e-4, rel=1e-3)
    assert not rep.holds
    assert rep.holds_alternative and rep.lambda_min_alternative > 0.1
    assert rep.P_used is None and rep.P_choice is None

    with pytest.warns(Lemma1Warning, match="Lemma 1 fails.*alternative"):
        P = choose_P(rep)
    np.testing.assert_allclose(P, rep.P_alternative)
    np.testing.assert_allclose(P, direct_Q(*rebuild(G), which="alt")[0], rtol=1e-12)

    with pytest.warns(Lemma1Warning, match="alternative"):
        rep2 = lemma1_report(G, "leader", which="auto")
    assert rep2.P_choice == "alternative"
    np.testing.assert_array_equal(rep2.P_used, rep.P_alternative)

    with pytest.warns(Lemma1Warning, match=r"dV/dt <= 0 is not guaranteed"):
        P = choose_P(G, "paper", leader="leader")
    np.testing.assert_allclose(P, 1 / np.array([9, 6, 8]), rtol=1e-13)


def test_no_warning_when_not_needed():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        choose_P(chain(4), leader="leader")              # Lemma 1 holds on a chain
        choose_P(counterexample(), "alternative", leader="leader")
        lemma1_report(counterexample(), "leader", which=None)


def test_choose_P_returns_a_copy():
    rep = lemma1_report(chain(3), "leader")
    P = choose_P(rep)
    P[0] = -1.0
    assert rep.P_paper[0] == 1.0


def test_bad_arguments():
    with pytest.raises(TopologyError, match="leader is required"):
        lemma1_report(chain(2))
    with pytest.raises(TopologyError, match="does not match"):
        lemma1_report(topology(chain(2), "leader"), leader="boss")
    with pytest.raises(TopologyError, match="not reachable"):
        lemma1_report(nx.DiGraph([("leader", "r1"), ("r2", "r3")]), "leader")
    with pytest.raises(ValueError, match="which"):
        lemma1_report(chain(2), "leader", which="best")
    with pytest.raises(ValueError, match="which"):
        choose_P(chain(2), "best", leader="leader")
    with pytest.raises(ValueError, match="tol"):
        lemma1_report(chain(2), "leader", tol=-1e-3)
    with pytest.raises(ValueError, match="method"):
        lemma1_report(chain(2), "leader", method="eig")


def test_to_dict_is_json_and_complete():
    d = lemma1_report(counterexample(), "leader", which="alternative").to_dict()
    json.dumps(d)
    required = {"followers", "laplacian", "pinning", "qbar", "P", "Q", "Q_eigenvalues", "holds",
                "P_used", "P_choice", "tolerance", "P_alternative", "Q_alternative_eigenvalues"}
    assert required <= set(d)
    assert d["followers"] == ["n1", "n2", "n3"]
    assert d["pinning"] == [[0, 0, 0], [0, 1, 0], [0, 0, 0]]
    np.testing.assert_allclose(d["P"], np.diag([1 / 9, 1 / 6, 1 / 8]), rtol=1e-13)
    assert d["holds"] is False and d["P_choice"] == "alternative"
    np.testing.assert_allclose(d["P_used"], d["P_alternative"])
    np.testing.assert_allclose(d["laplacian"], [[1, 0, -1], [-1, 2, -1], [-1, -1, 2]])
    assert d["tolerance"] == DEFAULT_TOL


def test_topology_input_and_tolerance_is_relative():
    T = topology(counterexample(), "leader")
    rep = lemma1_report(T, which=None)
    assert isinstance(rep, Lemma1Report) and rep.topology is T
    # scaling all weights scales Q by c**2 and must not change the verdict
    G = nx.DiGraph()
    G.add_nodes_from(counterexample())
    for c in (1e-4, 1e4):
        G.add_edges_from(counterexample().edges(), weight=c)
        rep_c = lemma1_report(G, "leader", which=None)
        assert not rep_c.holds
        assert rep_c.lambda_min == pytest.approx(c**2 * rep.lambda_min, rel=1e-8)
    # a Q whose smallest eigenvalue is within tol * ||Q|| of 0 is never said to hold
    # (chain(2): lambda = 0.79, 2.21 and qbar = 1, 2, so tol = 0.4 tests lambda alone)
    rep = lemma1_report(chain(2), "leader", tol=0.4, which=None)
    lam = rep.Q_eigenvalues
    assert np.all(rep.qbar > 0.4 * rep.qbar.max())
    assert 0 < lam[0] <= 0.4 * lam[-1] and rep.threshold == pytest.approx(0.4 * lam[-1])
    assert not rep.holds


# --------------------------------------------------------------------------
# claims of docs/departures.md §11 on families of graphs


def test_binary_tree_100_fails():
    # docs/departures.md §11 says Lemma 1 fails for a binary tree of 100 robots: it does.
    G = binary_tree(100)
    rep = lemma1_report(G, "leader", which=None)
    ok, lam = positive_definite(direct_Q(*rebuild(G))[1])
    assert not ok and not rep.holds
    assert rep.lambda_min == pytest.approx(lam[0], rel=1e-8)
    assert rep.lambda_min < -0.05          # about -0.0633: not a rounding artefact
    assert rep.holds_alternative and rep.lambda_min_alternative > 1


def test_chain_holds():
    # weight-balanced except at the ends; the lemma holds (why: docs/departures.md §11)
    assert lemma1_report(chain(30), "leader", which=None).holds


def test_failure_fraction_on_random_rooted_graphs():
    """How often the paper's Lemma 1 fails; the rate depends on the random model.

    Model: random_rooted_digraph(n, p=0.3, seed=s), n = 2..6, one pinned
    robot, 0/1 weights. Measured: 12.0% over these 300 seeds (13.8% over
    3000). docs/departures.md §11 quotes about 22% for an unstated model.
    """
    fails = [s for s in range(300)
             if not lemma1_report(random_rooted_digraph(2 + s % 5, p=0.3, seed=s), "leader",
                                  which=None).holds]
    fraction = len(fails) / 300
    print(f"Lemma 1 fails for {fraction:.1%} of 300 random rooted 0/1 digraphs")
    assert 0.05 <= fraction <= 0.50
    # each failure is genuine: the independent eigenvalue check agrees
    G = random_rooted_digraph(2 + fails[0] % 5, p=0.3, seed=fails[0])
    ok, lam = positive_definite(direct_Q(*rebuild(G))[1])
    assert not ok and lam[0] < 0


# --------------------------------------------------------------------------
# properties on random rooted digraphs (built here, not with the library helper)


@st.composite
def rooted_digraphs(draw, weighted):
    n = draw(st.integers(2, 8))
    names = [f"r{k}" for k in range(1, n + 1)]
    order = draw(st.permutations(names))
    weight = st.floats(0.05, 20.0) if weighted else st.just(1.0)
    G = nx.DiGraph()
    G.add_node("leader")
    G.add_nodes_from(draw(st.permutations(names)))        # insertion order != names
    for k, v in enumerate(order):                          # spanning arborescence
        j = draw(st.integers(0, k))
        G.add_edge("leader" if j == 0 else order[j - 1], v, weight=draw(weight))
    for u in ["leader", *names]:
        for v in names:
            if u != v and not G.has_edge(u, v) and draw(st.integers(0, 3)) == 0:
                G.add_edge(u, v, weight=draw(weight))
    return G


def _check_properties(G):
    rep = lemma1_report(G, "leader", which=None)
    A, mu = rebuild(G)
    M = np.diag(A.sum(axis=1) + mu) - A
    # L + U is nonsingular and qbar > 0
    assert np.linalg.matrix_rank(M) == len(mu)
    assert np.all(rep.qbar > 0)
    np.testing.assert_allclose(M @ rep.qbar, 1.0, rtol=1e-9)
    # the alternative always works, and Q_alt 1 = P mu + 1
    p, Q_alt = direct_Q(A, mu, which="alt")
    ok_alt, _ = positive_definite(Q_alt)
    assert ok_alt and rep.holds_alternative
    np.testing.assert_allclose(Q_alt.sum(axis=1), p * mu + 1, rtol=1e-9)
    # holds agrees with an eigenvalue check of the Q rebuilt here
    qbar, Q = direct_Q(A, mu)
    ok, lam = positive_definite(Q)
    np.testing.assert_allclose(rep.Q, Q, rtol=1e-9, atol=1e-12 * np.abs(Q).max())
    if abs(lam[0] - DEFAULT_TOL * np.abs(lam).max()) > 1e-9 * np.abs(lam).max():
        assert rep.holds == (ok and np.all(qbar > 0))
    assert_methods_agree(G)
    return rep


@settings(max_examples=150, deadline=None)
@given(rooted_digraphs(weighted=False))
def test_properties_unit_weights(G):
    _check_properties(G)


@settings(max_examples=150, deadline=None)
@given(rooted_digraphs(weighted=True))
def test_properties_positive_weights(G):
    _check_properties(G)


def test_large_graph_uses_sparse_path_and_agrees():
    G = random_rooted_digraph(700, p=0.004, seed=5, weighted=True)
    rep = lemma1_report(G, "leader", which=None)
    assert rep.method == "sparse"
    A, mu = rebuild(G)
    qbar, Q = direct_Q(A, mu)
    np.testing.assert_allclose(rep.qbar, qbar, rtol=1e-9)
    p, _ = direct_Q(A, mu, which="alt")
    np.testing.assert_allclose(rep.P_alternative, p, rtol=1e-9)
    assert rep.holds == positive_definite(Q)[0]
    assert rep.holds_alternative


# --------------------------------------------------------------------------
# the sparse method against the dense one


def assert_methods_agree(G, leader="leader"):
    """Both methods: the same verdicts, lambda_min, lambda_max, qbar, p and Q."""
    T = topology(G, leader)
    dense = lemma1_report(T, which=None, method="dense")
    sparse = lemma1_report(T, which=None, method="sparse")
    assert (dense.method, sparse.method) == ("dense", "sparse")
    np.testing.assert_allclose(sparse.qbar, dense.qbar, rtol=1e-12)
    np.testing.assert_allclose(sparse.P_alternative, dense.P_alternative, rtol=1e-12)
    for Q_d, Q_s, eig_d, eig_s, holds_d, holds_s in (
            (dense.Q, sparse.Q, dense.Q_eigenvalues, sparse.Q_eigenvalues,
             dense.holds, sparse.holds),
            (dense.Q_alternative, sparse.Q_alternative, dense.Q_alternative_eigenvalues,
             sparse.Q_alternative_eigenvalues, dense.holds_alternative, sparse.holds_alternative)):
        assert isinstance(Q_s, sp.csr_array) and isinstance(Q_d, np.ndarray)
        assert (Q_s != Q_s.T).nnz == 0                      # exactly symmetric
        norm = np.abs(eig_d).max()
        np.testing.assert_allclose(Q_s.toarray(), Q_d, rtol=1e-12, atol=1e-14 * norm)
        assert eig_s.shape == (2,) and len(eig_d) == T.n
        # lambda_min and lambda_max to 1e-9 relative (1e-12 ||Q|| absolute near 0)
        np.testing.assert_allclose(eig_s, eig_d[[0, -1]], rtol=1e-9, atol=1e-12 * norm)
        if abs(eig_d[0] - DEFAULT_TOL * norm) > 1e-9 * norm:  # not within rounding of the threshold
            assert holds_s == holds_d
    assert sparse.threshold == pytest.approx(dense.threshold, rel=1e-9)
    return dense, sparse


def counterexample_with_chain(k):
    """docs/departures.md §11's counterexample, then a chain n3 -> c1 -> ... -> ck.

    The chain is downstream, so qbar on n1..n3 and that block of Q are the
    counterexample's: by interlacing lambda_min(Q) <= -5.8e-4 whatever k.
    """
    G = counterexample()
    nx.add_path(G, ["n3"] + [f"c{i}" for i in range(1, k + 1)])
    return G


@pytest.mark.parametrize("G", [
    chain(2),                                     # the paper's graph
    counterexample(),                             # docs/departures.md §11
    binary_tree(100),
    binary_tree(600),
    chain(30),
    directed_cycle(40, pinned=(1, 17)),
    counterexample_with_chain(40),
], ids=["paper", "counterexample", "tree100", "tree600", "chain30", "cycle40", "ce+chain40"])
def test_sparse_agrees_with_dense_on_named_graphs(G):
    assert_methods_agree(G)


@pytest.mark.parametrize("seed", range(24))
def test_sparse_agrees_with_dense_on_random_graphs(seed):
    n = (2 + seed, 30 + 7 * seed, 250)[seed % 3]
    G = random_rooted_digraph(n, p=min(0.3, 3.0 / n), seed=seed, weighted=seed % 2 == 0,
                              n_pinned=1 + seed % 3)
    assert_methods_agree(G)


def test_auto_takes_the_sparse_method_above_the_threshold():
    assert DENSE_MAX_N == 500
    at = lemma1_report(binary_tree(DENSE_MAX_N), "leader", which=None)
    above = lemma1_report(binary_tree(DENSE_MAX_N + 1), "leader", which=None)
    assert at.method == "dense" and isinstance(at.Q, np.ndarray)
    assert len(at.Q_eigenvalues) == DENSE_MAX_N
    assert above.method == "sparse" and isinstance(above.Q, sp.csr_array)
    assert isinstance(above.Q_alternative, sp.csr_array)
    assert above.Q_eigenvalues.shape == above.Q_alternative_eigenvalues.shape == (2,)
    assert above.lambda_min == above.Q_eigenvalues[0] < above.lambda_max == above.Q_eigenvalues[-1]
    assert above.Q.nnz == 3 * (DENSE_MAX_N + 1) - 2     # the tree's pattern, not N^2
    # the dense method on request, whatever N
    assert lemma1_report(binary_tree(DENSE_MAX_N + 1), "leader", which=None,
                         method="dense").method == "dense"
    with pytest.raises(ValueError):                     # read-only, like the dense arrays
        above.Q.data[0] = 0.0


def test_sparse_method_detects_the_failures():
    # binary trees of 100 and 600 robots: the paper's P fails (docs/departures.md §11)
    for n, method in ((100, "sparse"), (600, "auto")):
        rep = lemma1_report(binary_tree(n), "leader", which=None, method=method)
        assert rep.method == "sparse" and not rep.holds and rep.lambda_min < -0.05
        assert rep.holds_alternative and rep.lambda_min_alternative > 1
    # the counterexample of docs/departures.md §11 inside a graph too large for the dense method
    G = counterexample_with_chain(DENSE_MAX_N)
    with pytest.warns(Lemma1Warning, match="Lemma 1 fails.*alternative"):
        rep = lemma1_report(G, "leader", which="auto")
    assert rep.method == "sparse" and not rep.holds
    assert rep.lambda_min <= -5.79e-4        # interlacing: the block alone has -5.795e-4
    assert rep.P_choice == "alternative" and rep.holds_alternative
    np.testing.assert_array_equal(rep.P_used, rep.P_alternative)
    dense = lemma1_report(G, "leader", which=None, method="dense")
    assert rep.lambda_min == pytest.approx(dense.lambda_min, rel=1e-9)
    with pytest.warns(Lemma1Warning, match=r"dV/dt <= 0 is not guaranteed"):
        P = choose_P(G, "paper", leader="leader", method="sparse")
    np.testing.assert_allclose(P[:3], 1 / np.array([9, 6, 8]), rtol=1e-13)


def test_sparse_tolerance_rule():
    # chain(2) (lambda = 0.79, 2.21): tol = 0.4 puts the threshold above lambda_min
    rep = lemma1_report(chain(2), "leader", tol=0.4, which=None, method="sparse")
    assert not rep.holds and rep.threshold == pytest.approx(0.4 * rep.lambda_max)
    assert lemma1_report(chain(2), "leader", tol=0.3, which=None, method="sparse").holds
    # scaling the weights scales Q and keeps the verdict
    for c in (1e-4, 1e4):
        G = nx.DiGraph()
        G.add_nodes_from(counterexample_with_chain(30))
        G.add_edges_from(counterexample_with_chain(30).edges(), weight=c)
        rep = lemma1_report(G, "leader", which=None, method="sparse")
        assert not rep.holds and rep.holds_alternative
    # one follower: Q is 1 x 1
    rep = lemma1_report(chain(1), "leader", which=None, method="sparse")
    assert rep.holds and rep.Q_eigenvalues.tolist() == [2.0, 2.0]


def test_sparse_to_dict_is_json_and_small():
    G = counterexample_with_chain(DENSE_MAX_N)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        rep = lemma1_report(G, "leader", which="auto")
    d = rep.to_dict()
    text = json.dumps(d)
    n = rep.topology.n
    assert len(text) < 2000 * n                        # O(N + E), not O(N^2)
    dense_keys = set(lemma1_report(chain(2), "leader").to_dict())
    assert dense_keys | {"method", "lambda_max"} == set(d)
    assert d["method"] == "sparse" and d["holds"] is False and d["P_choice"] == "alternative"
    assert d["Q_eigenvalues"] == [rep.lambda_min, rep.lambda_max]

    def rebuild_coo(m):
        assert m["shape"] == [n, n]
        return sp.coo_array((m["data"], (m["row"], m["col"])), shape=m["shape"]).toarray()

    np.testing.assert_array_equal(rebuild_coo(d["Q"]), rep.Q.toarray())
    np.testing.assert_array_equal(rebuild_coo(d["laplacian"]), rep.topology.L_sparse.toarray())
    np.testing.assert_array_equal(rebuild_coo(d["pinning"]), np.diag(rep.topology.mu))
    np.testing.assert_array_equal(rebuild_coo(d["P"]), np.diag(rep.P_paper))
    np.testing.assert_array_equal(rebuild_coo(d["P_used"]), np.diag(rep.P_alternative))
    assert rebuild_coo(d["pinning"]).sum() == 1.0        # only n2 hears the leader


def test_ten_thousand_robots_are_cheap():
    """topology + lemma1_report on a binary tree of 10,000 robots: no dense N x N.

    Measured (2026-12-16, 2 cores): 0.4 s and a tracemalloc peak of 9 MB; the
    dense method took 163 s and 4.6 GB. One dense 10,000 x 10,000 array is
    800 MB, so the bound of 100 MB excludes any.
    """
    G = binary_tree(10_000)
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        T = topology(G, "leader")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Lemma1Warning)
            rep = lemma1_report(T, which="auto")
        wall = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100 * 2**20, f"peak {peak / 2**20:.0f} MB"
    assert wall < 5.0, f"{wall:.1f} s"
    assert rep.method == "sparse" and not rep.holds and rep.P_choice == "alternative"
    assert rep.lambda_min == pytest.approx(-0.0833816, rel=1e-6)         # dense: -0.0833816
    assert rep.lambda_min_alternative == pytest.approx(1.07883, rel=1e-5)  # dense: 1.07883
    assert "A" not in T.__dict__ and "L" not in T.__dict__  # the dense properties stayed unbuilt
    assert rep.P_used.shape == (10_000,)
