"""Communication topology of the formation: A, Delta, L, mu and Assumption 2.

Convention: arrows follow information. An edge ``u -> v`` of a
:class:`networkx.DiGraph` means robot ``v`` receives ``u``'s data, so the
leader is the root and has no incoming edges. The edge attribute ``weight``
(default 1) is a_vu for a follower sender, or mu_v for the leader.

The paper (Section 2.1) writes (i, j) in E for "i receives from j"; with the
arrows above that is the edge ``j -> i``, and

    A = [a_ij],  Delta = diag(A 1),  L = Delta - A,  U = diag(mu).

Followers are ordered as the nodes of the graph (insertion order), with the
leader left out; that order gives the rows of every matrix.

Every matrix function has a ``sparse=True`` option returning a
:class:`scipy.sparse.csr_array`, built in O(N + E) without any dense N x N
intermediate. :func:`topology` bundles everything together with per-robot
``neighbors`` lists for wiring controllers. It builds only sparse matrices
and O(N) vectors (a binary tree of 10,000 robots: a 6 MB peak); the
dense ``A`` and ``L`` of the bundle are made on first access, for users who
ask for them.
"""

import numbers
from dataclasses import dataclass, field
from functools import cached_property

import networkx as nx
import numpy as np
import scipy.sparse as sp

__all__ = [
    "TopologyError",
    "Topology",
    "check_topology",
    "followers",
    "adjacency",
    "in_degrees",
    "laplacian",
    "pinning",
    "pinned_laplacian",
    "topology",
    "random_rooted_digraph",
    "chain",
    "binary_tree",
    "directed_cycle",
]


class TopologyError(ValueError):
    """A graph the formation cannot use; the message is one line.

    Attributes
    ----------
    unreachable : list
        Followers the leader cannot reach (Assumption 2), in follower order.
        Empty for every other kind of error.
    """

    def __init__(self, message, unreachable=()):
        super().__init__(message)
        self.unreachable = list(unreachable)


# --------------------------------------------------------------------------
# checks


def _names(nodes):
    return ", ".join(str(n) for n in nodes)


def _valid_weight(w):
    return isinstance(w, numbers.Real) and np.isfinite(w) and w > 0


def _fmt_weight(w):
    return f"{float(w):g}" if isinstance(w, numbers.Real) else repr(w)


def _check_structure(G, leader):
    """Everything check_topology checks except reachability (Assumption 2)."""
    if not isinstance(G, nx.DiGraph) or G.is_multigraph():
        raise TopologyError(
            f"expected a networkx.DiGraph (edge u -> v: v receives u's data), "
            f"got {type(G).__name__}"
        )
    if len(G) == 0:
        raise TopologyError("graph is empty: it needs a leader and at least one follower")
    try:
        known = leader in G
    except TypeError:  # unhashable leader
        known = False
    if not known:
        raise TopologyError(f"leader {leader!r} is not a node of the graph")
    if len(G) == 1:
        raise TopologyError(f"graph has no followers, only leader {leader!r}")
    loops = [n for n in G if G.has_edge(n, n)]
    if loops:
        raise TopologyError(f"self-loops are not allowed (paper Section 2.1): {_names(loops)}")
    into = list(G.predecessors(leader))
    if into:
        edges = ", ".join(f"{u} -> {leader}" for u in into)
        raise TopologyError(
            f"edges into leader {leader!r} are not allowed (the leader receives no data): {edges}"
        )
    bad = [(u, v, w) for u, v, w in G.edges(data="weight", default=1) if not _valid_weight(w)]
    if bad:
        u, v, w = bad[0]
        more = f" (and {len(bad) - 1} more bad edges)" if len(bad) > 1 else ""
        raise TopologyError(
            f"edge {u} -> {v} has weight {_fmt_weight(w)}; "
            f"weights must be positive finite numbers{more}"
        )


def check_topology(G, leader):
    """Check that `G` is a usable formation graph rooted at `leader`.

    Parameters
    ----------
    G : networkx.DiGraph
        Edge ``u -> v`` means ``v`` receives ``u``'s data; optional edge
        attribute ``weight`` > 0 (default 1).
    leader : node
        The root of the information flow.

    Raises
    ------
    TopologyError
        If `G` is not a DiGraph (a MultiDiGraph is refused too), is empty or
        has no followers, `leader` is not in `G`, `G` has self-loops or edges
        into the leader, a weight is not a positive finite number, or some
        follower is not reachable from the leader (Assumption 2). In the last
        case ``err.unreachable`` lists all such followers in follower order.

    Examples
    --------
    >>> G = nx.DiGraph([("leader", "r1"), ("r1", "r2")])
    >>> G.add_edges_from([("r4", "r3"), ("r3", "r4")])
    >>> try:
    ...     check_topology(G, "leader")
    ... except TopologyError as err:
    ...     print(err)
    ...     print(err.unreachable)
    robots not reachable from leader 'leader' (Assumption 2): r4, r3
    ['r4', 'r3']
    >>> check_topology(chain(3), "leader")  # passes silently
    """
    _check_structure(G, leader)
    reached = nx.descendants(G, leader)
    unreachable = [n for n in G if n != leader and n not in reached]
    if unreachable:
        raise TopologyError(
            f"robots not reachable from leader {leader!r} (Assumption 2): {_names(unreachable)}",
            unreachable=unreachable,
        )


# --------------------------------------------------------------------------
# matrices


def followers(G, leader):
    """The followers of `G` in node (insertion) order, leader excluded.

    Examples
    --------
    >>> G = nx.DiGraph([("leader", "b"), ("b", "a")])
    >>> followers(G, "leader")
    ['b', 'a']
    """
    _check_structure(G, leader)
    return [n for n in G if n != leader]


def _order(G, leader, order):
    nodes = followers(G, leader)
    if order is None:
        return nodes
    order = list(order)
    if len(order) != len(nodes) or set(order) != set(nodes):
        missing = [n for n in nodes if n not in set(order)]
        extra = [n for n in order if n not in set(nodes)]
        raise TopologyError(
            f"order must list each follower exactly once (missing: {_names(missing) or '-'}; "
            f"not followers: {_names(extra) or '-'}; given {len(order)} for {len(nodes)} followers)"
        )
    return order


def _triplets(G, leader, nodes):
    """(rows, cols, vals) of A and the vector mu, in O(N + E)."""
    index = {n: i for i, n in enumerate(nodes)}
    rows, cols, vals = [], [], []
    mu = np.zeros(len(nodes))
    for u, v, w in G.edges(data="weight", default=1):
        if u == leader:
            mu[index[v]] = w
        else:
            rows.append(index[v])
            cols.append(index[u])
            vals.append(w)
    return (np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp),
            np.asarray(vals, dtype=float), mu)


def _assemble(rows, cols, vals, n, sparse):
    if sparse:
        return sp.csr_array((vals, (rows, cols)), shape=(n, n))
    A = np.zeros((n, n))
    A[rows, cols] = vals
    return A


def adjacency(G, leader, order=None, sparse=False):
    """Follower adjacency matrix A, with a_ij = weight of edge j -> i.

    Row i lists whom follower i receives from. Edges from the leader are not
    in A (see :func:`pinning`).

    Parameters
    ----------
    G : networkx.DiGraph
    leader : node
    order : sequence of nodes, optional
        Row order; a permutation of :func:`followers` (the default order).
    sparse : bool
        Return a :class:`scipy.sparse.csr_array` instead of a dense array.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array, shape (N, N)

    Examples
    --------
    >>> G = nx.DiGraph([("leader", "r1"), ("r1", "r2"), ("r3", "r2")])
    >>> G.add_edge("r2", "r3", weight=2.5)
    >>> adjacency(G, "leader")
    array([[0. , 0. , 0. ],
           [1. , 0. , 1. ],
           [0. , 2.5, 0. ]])
    >>> adjacency(G, "leader", sparse=True).nnz
    3
    """
    nodes = _order(G, leader, order)
    rows, cols, vals, _ = _triplets(G, leader, nodes)
    return _assemble(rows, cols, vals, len(nodes), sparse)


def in_degrees(G, leader, order=None):
    """In-degree vector Delta_i = sum_j a_ij (row sums of A; leader edges excluded).

    Examples
    --------
    >>> G = nx.DiGraph([("leader", "r1"), ("r1", "r2"), ("r3", "r2")])
    >>> G.add_edge("r2", "r3", weight=2.5)
    >>> in_degrees(G, "leader")
    array([0. , 2. , 2.5])
    """
    nodes = _order(G, leader, order)
    rows, _, vals, _ = _triplets(G, leader, nodes)
    return np.bincount(rows, weights=vals, minlength=len(nodes)).astype(float)


def laplacian(G, leader, order=None, sparse=False):
    """Laplacian L = diag(Delta) - A of the followers.

    Parameters are as for :func:`adjacency`. Reachability (Assumption 2) is
    not required here; :func:`check_topology` tests it.

    Examples
    --------
    The paper's example, leader -> r1 -> r2:

    >>> laplacian(chain(2), "leader")
    array([[ 0.,  0.],
           [-1.,  1.]])
    >>> laplacian(chain(2), "leader", sparse=True).toarray()
    array([[ 0.,  0.],
           [-1.,  1.]])
    """
    nodes = _order(G, leader, order)
    rows, cols, vals, _ = _triplets(G, leader, nodes)
    return _laplacian_from(rows, cols, vals, np.zeros(len(nodes)), sparse)


def _laplacian_from(rows, cols, vals, diag_extra, sparse):
    n = len(diag_extra)
    deg = np.bincount(rows, weights=vals, minlength=n) + diag_extra
    idx = np.arange(n)
    r = np.concatenate([idx, rows])
    c = np.concatenate([idx, cols])
    v = np.concatenate([deg, -vals])
    if sparse:
        return sp.csr_array((v, (r, c)), shape=(n, n))  # duplicates cannot occur
    M = np.zeros((n, n))
    M[r, c] = v
    return M


def pinning(G, leader, order=None):
    """Pinning vector mu: mu_i = weight of leader -> i, or 0. U = diag(mu).

    Examples
    --------
    >>> G = chain(3)
    >>> G.add_edge("leader", "r3", weight=0.5)
    >>> pinning(G, "leader")
    array([1. , 0. , 0.5])
    """
    nodes = _order(G, leader, order)
    return _triplets(G, leader, nodes)[3]


def pinned_laplacian(G, leader, order=None, sparse=False):
    """L + U, the matrix of Lemma 1 (nonsingular under Assumption 2).

    Examples
    --------
    >>> pinned_laplacian(chain(2), "leader")
    array([[ 1.,  0.],
           [-1.,  1.]])
    """
    nodes = _order(G, leader, order)
    rows, cols, vals, mu = _triplets(G, leader, nodes)
    return _laplacian_from(rows, cols, vals, mu, sparse)


# --------------------------------------------------------------------------
# the bundle


@dataclass(frozen=True, eq=False)
class Topology:
    """A checked formation graph, ready for Lemma 1 and controller wiring.

    Built by :func:`topology`. The arrays, sparse and dense, are read-only;
    do not mutate the dicts either.

    Attributes
    ----------
    leader : node
    followers : tuple
        Follower names; position = matrix row.
    index : dict
        Follower name -> row.
    A_sparse, L_sparse : scipy.sparse.csr_array, shape (N, N)
        Adjacency and Laplacian (as :func:`adjacency` and :func:`laplacian`
        with ``sparse=True``), built once in O(N + E).
    M_sparse : scipy.sparse.csr_array, shape (N, N)
        L + U, the matrix of Lemma 1 (as :func:`pinned_laplacian`).
    mu : numpy.ndarray, shape (N,)
        Pinning weights; U = diag(mu).
    neighbors : dict
        Follower -> tuple of ``(sender, a_ij)`` over its follower senders, in
        follower order. Enough to wire controllers without touching A.
    pinned : tuple of bool
        ``mu > 0``, per follower.

    The dense ``A`` and ``L`` (numpy.ndarray, shape (N, N)) are properties,
    built from the sparse ones on first access and then kept: that costs
    8 N^2 bytes each (800 MB at N = 10,000), so nothing in the library reads
    them. ``U`` is dense too and built on every access.
    """

    leader: object
    followers: tuple
    index: dict = field(repr=False)
    A_sparse: sp.csr_array = field(repr=False)
    L_sparse: sp.csr_array = field(repr=False)
    M_sparse: sp.csr_array = field(repr=False)
    mu: np.ndarray = field(repr=False)
    neighbors: dict = field(repr=False)
    pinned: tuple = field(repr=False)

    @property
    def n(self):
        """Number of followers N."""
        return len(self.followers)

    @cached_property
    def A(self):
        """Adjacency matrix, dense (built on first access, read-only)."""
        return _readonly(self.A_sparse.toarray())

    @cached_property
    def L(self):
        """Laplacian, dense (built on first access, read-only)."""
        return _readonly(self.L_sparse.toarray())

    @property
    def U(self):
        """diag(mu), dense."""
        return np.diag(self.mu)

    def lu_row(self, name):
        """Row ``name`` of L + U on the robot and its neighbours, in ``neighbors`` order.

        ``((L + U)_ii, (L + U)_ij1, (L + U)_ij2, ...)`` read from
        :attr:`M_sparse`: what :func:`blocks.controller.make_controller` takes
        as ``lu_row``, so that the block uses the topology's matrix.

        Examples
        --------
        >>> import networkx as nx
        >>> G = nx.DiGraph([("leader", "r1"), ("r1", "r2"), ("r3", "r2"), ("leader", "r3")])
        >>> G["r3"]["r2"]["weight"] = 2.0
        >>> T = topology(G, "leader")
        >>> T.neighbors["r2"], T.lu_row("r2")
        ((('r1', 1.0), ('r3', 2.0)), (3.0, -1.0, -2.0))
        """
        i = self.index[name]
        M = self.M_sparse
        lo, hi = M.indptr[i], M.indptr[i + 1]
        entry = dict(zip(M.indices[lo:hi].tolist(), M.data[lo:hi].tolist()))
        return (float(entry.get(i, 0.0)),) + tuple(float(entry[self.index[j]])
                                                   for j, _ in self.neighbors[name])

    def __repr__(self):
        edges = sum(len(s) for s in self.neighbors.values())
        return (f"Topology(leader={self.leader!r}, followers={self.n}, "
                f"follower_edges={edges}, pinned={sum(self.pinned)})")


def _readonly(a):
    a.setflags(write=False)
    return a


def _readonly_sparse(S):
    S.sum_duplicates()  # canonical (sorted, no duplicates): nothing left to fix in place
    for a in (S.data, S.indices, S.indptr):
        a.setflags(write=False)
    return S


def topology(G, leader):
    """Check `G` (:func:`check_topology`) and bundle its matrices.

    O(N + E) time and memory: the matrices are sparse (see :class:`Topology`).

    Examples
    --------
    >>> G = nx.DiGraph([("leader", "r1"), ("r1", "r2"), ("r3", "r2")])
    >>> G.add_edge("r2", "r3", weight=2.5)
    >>> T = topology(G, "leader")
    >>> T
    Topology(leader='leader', followers=3, follower_edges=3, pinned=1)
    >>> T.neighbors["r2"]
    (('r1', 1.0), ('r3', 1.0))
    >>> T.pinned
    (True, False, False)
    >>> T.M_sparse.toarray()          # L + U, as a sparse matrix
    array([[ 1. ,  0. ,  0. ],
           [-1. ,  2. , -1. ],
           [ 0. , -2.5,  2.5]])
    >>> T.L                           # dense, built on first access
    array([[ 0. ,  0. ,  0. ],
           [-1. ,  2. , -1. ],
           [ 0. , -2.5,  2.5]])
    """
    check_topology(G, leader)
    nodes = [n for n in G if n != leader]
    index = {n: i for i, n in enumerate(nodes)}
    rows, cols, vals, mu = _triplets(G, leader, nodes)
    senders = {n: [] for n in nodes}
    for r, c, v in zip(rows.tolist(), cols.tolist(), vals.tolist()):
        senders[nodes[r]].append((c, v))
    neighbors = {n: tuple((nodes[c], v) for c, v in sorted(s)) for n, s in senders.items()}
    n = len(nodes)
    # sparse only: no N x N array on this path (the dense A, L are lazy properties)
    A = _assemble(rows, cols, vals, n, sparse=True)
    L = _laplacian_from(rows, cols, vals, np.zeros(n), sparse=True)
    M = _laplacian_from(rows, cols, vals, mu, sparse=True)
    return Topology(
        leader=leader,
        followers=tuple(nodes),
        index=index,
        A_sparse=_readonly_sparse(A),
        L_sparse=_readonly_sparse(L),
        M_sparse=_readonly_sparse(M),
        mu=_readonly(mu),
        neighbors=neighbors,
        pinned=tuple(bool(m > 0) for m in mu),
    )


# --------------------------------------------------------------------------
# constructors: nodes are the leader, then r1..rn


def _check_n(n, minimum=1):
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < minimum:
        raise ValueError(f"n must be an integer >= {minimum}, got {n!r}")
    return int(n)


def _empty(n, leader):
    names = [f"r{k}" for k in range(1, n + 1)]
    if leader in names:
        raise ValueError(f"leader name {leader!r} clashes with a follower name r1..r{n}")
    G = nx.DiGraph()
    G.add_node(leader)
    G.add_nodes_from(names)
    return G, names


def random_rooted_digraph(n, p=0.3, seed=None, weighted=False, leader="leader", n_pinned=1):
    """A random digraph satisfying Assumption 2, followers r1..rn.

    First a random spanning arborescence rooted at the leader: the followers
    are shuffled; the first `n_pinned` of them receive from the leader, and
    each later one from a uniformly chosen earlier follower. Then every
    ordered pair of distinct followers gets an extra edge with probability
    `p`. The leader's out-edges are exactly the `n_pinned` tree edges.
    That takes one random draw per ordered pair, O(n^2) time, but only
    O(n + edges) memory.

    Parameters
    ----------
    n : int
        Number of followers, >= 1.
    p : float
        Probability of each extra follower -> follower edge.
    seed : int, numpy.random.Generator or None
        Passed to :func:`numpy.random.default_rng`.
    weighted : bool
        If true every edge gets ``weight`` uniform in [0.2, 3]; otherwise no
        weight attribute (weight 1).
    leader : node
    n_pinned : int
        Number of robots receiving from the leader, 1..n. With one (the
        default, as in the paper's example) Lemma 1 fails most often.

    Examples
    --------
    >>> G = random_rooted_digraph(5, p=0.2, seed=1)
    >>> list(G)
    ['leader', 'r1', 'r2', 'r3', 'r4', 'r5']
    >>> check_topology(G, "leader")
    >>> nx.utils.graphs_equal(G, random_rooted_digraph(5, p=0.2, seed=1))
    True
    """
    n = _check_n(n)
    if not (isinstance(p, numbers.Real) and 0 <= p <= 1):
        raise ValueError(f"p must be a probability in [0, 1], got {p!r}")
    if isinstance(n_pinned, bool) or not isinstance(n_pinned, numbers.Integral) \
            or not 1 <= n_pinned <= n:
        raise ValueError(f"n_pinned must be an integer in 1..{n}, got {n_pinned!r}")
    rng = np.random.default_rng(seed)
    G, names = _empty(n, leader)
    perm = rng.permutation(n)
    parent = rng.integers(0, np.maximum(np.arange(n), 1))  # index into perm
    for k in range(n):
        u = leader if k < n_pinned else names[perm[parent[k]]]
        G.add_edge(u, names[perm[k]])
    for i in range(n):  # row by row: the same draws as rng.random((n, n)), in O(n) memory
        extra = rng.random(n) < p
        extra[i] = False
        for j in np.flatnonzero(extra):
            G.add_edge(names[i], names[j])  # no-op where a tree edge exists
    if weighted:
        w = rng.uniform(0.2, 3.0, size=G.number_of_edges())
        for (u, v), wk in zip(G.edges(), w):
            G[u][v]["weight"] = float(wk)
    return G


def chain(n, leader="leader"):
    """leader -> r1 -> r2 -> ... -> rn. ``chain(2)`` is the paper's example.

    Examples
    --------
    >>> list(chain(3).edges())
    [('leader', 'r1'), ('r1', 'r2'), ('r2', 'r3')]
    """
    n = _check_n(n)
    G, names = _empty(n, leader)
    nx.add_path(G, [leader, *names])
    return G


def binary_tree(n, leader="leader"):
    """leader -> r1, and r_k -> r_{2k}, r_{2k+1} (heap order) up to rn.

    Examples
    --------
    >>> sorted(binary_tree(5).edges())
    [('leader', 'r1'), ('r1', 'r2'), ('r1', 'r3'), ('r2', 'r4'), ('r2', 'r5')]
    """
    n = _check_n(n)
    G, names = _empty(n, leader)
    G.add_edge(leader, names[0])
    for child in range(2, n + 1):
        G.add_edge(names[child // 2 - 1], names[child - 1])
    return G


def directed_cycle(n, pinned=(1,), leader="leader"):
    """r1 -> r2 -> ... -> rn -> r1, plus leader -> r_k for each k in `pinned`.

    Parameters
    ----------
    n : int
        Number of followers, >= 2.
    pinned : iterable of int
        1-based indices k of the robots r_k that receive from the leader.

    Examples
    --------
    >>> G = directed_cycle(3, pinned=(1, 3))
    >>> sorted(G.edges())
    [('leader', 'r1'), ('leader', 'r3'), ('r1', 'r2'), ('r2', 'r3'), ('r3', 'r1')]
    """
    n = _check_n(n, minimum=2)
    pinned = tuple(pinned)
    bad = [k for k in pinned
           if isinstance(k, bool) or not isinstance(k, numbers.Integral) or not 1 <= k <= n]
    if not pinned or bad:
        raise ValueError(f"pinned must be a non-empty set of indices in 1..{n}, got {pinned!r}")
    G, names = _empty(n, leader)
    nx.add_cycle(G, names)
    G.add_edges_from((leader, names[k - 1]) for k in pinned)
    return G
