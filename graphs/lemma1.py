"""Lemma 1 checked numerically, and the weights P_i the controller uses.

The paper's Lemma 1: under Assumption 2, with

    qbar = (L + U)^-1 1,   P = diag(1 / qbar),   Q = P (L + U) + (L + U)^T P,

qbar > 0 and Q is positive definite. The first part is true; the second is
false for general digraphs (docs/departures.md §11). :func:`lemma1_report` tests it
for a given graph, and also computes the P that always works,

    p = (L + U)^-T 1,   P_alt = diag(p),

for which Q 1 = P_alt mu + 1 > 0 with Q_ij <= 0 off the diagonal, so Q is
strictly diagonally dominant and positive definite (docs/departures.md §11).

Tolerance
---------
Q is computed in floating point and its eigenvalues by a backward-stable
solver, so lambda_min(Q) is only known to within about N * eps * ||Q||_2.
"Q is positive definite" is therefore decided as

    lambda_min(Q) > tol * ||Q||_2,      tol = DEFAULT_TOL = 1e-9,

and "qbar > 0" as ``qbar_i > tol * max(qbar)``. The test is relative because
scaling P by c > 0 scales Q by c and changes nothing in the proof. 1e-9 is
about four orders of magnitude above the rounding level for N ~ 1000
(1000 * 2.2e-16 ~ 2e-13), yet far below any margin of practical use: a Q
whose smallest eigenvalue is 1e-9 of its largest would give the closed loop
(19) a decay rate too small to matter. A value at or below the threshold is
never reported as holding.

Large graphs: the sparse method
-------------------------------
``method="dense"`` (the default for N <= DENSE_MAX_N = 500 followers) forms
Q as a dense array and computes all its eigenvalues: O(N^2) memory, O(N^3)
time. On a binary tree of N = 10,000 robots, ``topology`` plus this method
took 163 s and a 4.6 GB ``tracemalloc`` peak before the bundle went
sparse. ``method="sparse"`` (the default above 500) never forms an N x N
array; on the same tree both together take 0.4 s and peak at 9 MB
(2026-12-16):

- L + U is factored once by ``scipy.sparse.linalg.splu``; qbar and p are
  its two solves (with and without transpose);
- Q = P (L + U) + (L + U)^T P is a ``scipy.sparse.csr_array`` with the
  pattern of L + U + (L + U)^T, exactly symmetric as the dense one;
- lambda_min(Q) and lambda_max(Q) are computed by shift-invert Lanczos
  (``scipy.sparse.linalg.eigsh(Q, k=1, sigma=s, tol=0)``) about a shift s
  outside the spectrum (first just outside the Gershgorin interval
  [g_lo, g_hi] of Q, then closer, once a rough eigenvalue is known and an
  inertia test has confirmed that s is still outside), so the eigenvalue
  nearest s is the extreme one;
- each is then certified by an inertia test (Sylvester's law of inertia):
  the sparse LDL^T of Q - (lambda_min - delta) I, and of
  (lambda_max + delta) I - Q, computed by ``splu`` without pivoting
  (``diag_pivot_thresh=0``, symmetric ordering), must have only positive
  pivots, with delta = 1e-10 * max(|g_lo|, |g_hi|). So no eigenvalue lies
  more than delta beyond the one found. A failed certificate means a retry
  with another start vector and more Lanczos vectors, and after three an
  error. The shift-invert solves reuse these factorisations (three per
  eigenvalue, plus the one of L + U);
- ||Q||_2 = max(|lambda_min|, |lambda_max|), as for the dense method, so the
  rule above (lambda_min > tol * ||Q||_2) is the same. When lambda_min is
  within delta above the threshold, holding also needs Q - threshold * I to
  pass the inertia test.

Both methods agree on the verdict, and on lambda_min to about 1e-12 *
||Q||_2 (``tests/test_graphs/test_lemma1.py``). The sparse method costs what its
sparse LDL^T factorisations of Q - s I cost: O(N) for trees, chains and
cycles, but on random graphs they fill in (N = 3,000, mean degree 3:
2 million nonzeros, about 5 s for the whole report).

What the report holds differs only in ``Q``, ``Q_alternative`` (sparse),
``Q_eigenvalues`` and ``Q_alternative_eigenvalues`` (the two extremes
only) and in :meth:`Lemma1Report.to_dict`; see :class:`Lemma1Report`.
"""

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg

from .topology import Topology, TopologyError, _readonly_sparse, topology

__all__ = ["DEFAULT_TOL", "DENSE_MAX_N", "Lemma1Warning", "Lemma1Report", "lemma1_report",
           "choose_P"]

DEFAULT_TOL = 1e-9
#: ``method="auto"`` uses the dense method up to this many followers, the sparse one above.
DENSE_MAX_N = 500
_SPARSE_MIN_N = 200  # dense method: above this, factor L + U as a sparse matrix
_CHOICES = ("auto", "paper", "alternative")
_METHODS = ("auto", "dense", "sparse")
_CERT_SLACK = 1e-10  # delta of the inertia certificate, relative to the Gershgorin bound
_ATTEMPTS = 3        # Lanczos runs before the sparse method gives up


class Lemma1Warning(UserWarning):
    """The P in use does not come with a proof that dV/dt <= 0, or was swapped."""


@dataclass(frozen=True, eq=False, repr=False)
class Lemma1Report:
    """Lemma 1 for one graph: the paper's P, the alternative P and their Q.

    Vectors hold the diagonals of the diagonal matrices (P_i per robot).
    Build it with :func:`lemma1_report`. The fields marked *sparse method*
    change type when the report was computed with ``method="sparse"`` (the
    default above :data:`DENSE_MAX_N` followers); all others are the same
    for both methods.

    Attributes
    ----------
    topology : Topology
        The checked graph: followers, L and mu.
    qbar : ndarray
        (L + U)^-1 1.
    P_paper : ndarray
        1 / qbar, the paper's P_i.
    Q : ndarray or scipy.sparse.csr_array, shape (N, N)
        P (L + U) + (L + U)^T P for the paper's P. *Sparse method:* a
        ``csr_array`` with the same entries.
    Q_eigenvalues : ndarray
        Its eigenvalues, ascending (``numpy.linalg.eigvalsh``). *Sparse
        method:* only ``[lambda_min, lambda_max]`` (length 2), so
        ``Q_eigenvalues[0]`` and ``Q_eigenvalues[-1]`` still are the
        extremes.
    holds : bool
        qbar > 0 and lambda_min(Q) > tolerance * ||Q||_2 (see the module
        docstring).
    P_alternative, Q_alternative, Q_alternative_eigenvalues, holds_alternative
        The same for p = (L + U)^-T 1 (and the same changes for the sparse
        method). ``holds_alternative`` is true for every rooted graph unless
        rounding interferes.
    tolerance : float
        The relative tolerance used.
    P_used : ndarray or None
        The P_i the controller will use, if a choice was asked for.
    P_choice : {"paper", "alternative"} or None
        Which one `P_used` is.
    method : {"dense", "sparse"}
        How Q and its eigenvalues were computed (module docstring).
    """

    topology: Topology
    qbar: np.ndarray
    P_paper: np.ndarray
    Q: np.ndarray
    Q_eigenvalues: np.ndarray
    holds: bool
    P_alternative: np.ndarray
    Q_alternative: np.ndarray
    Q_alternative_eigenvalues: np.ndarray
    holds_alternative: bool
    tolerance: float
    P_used: np.ndarray | None = field(default=None)
    P_choice: str | None = field(default=None)
    method: str = field(default="dense")

    @property
    def followers(self):
        return self.topology.followers

    @property
    def lambda_min(self):
        """Smallest eigenvalue of the paper's Q."""
        return float(self.Q_eigenvalues[0])

    @property
    def lambda_max(self):
        """Largest eigenvalue of the paper's Q."""
        return float(self.Q_eigenvalues[-1])

    @property
    def lambda_min_alternative(self):
        return float(self.Q_alternative_eigenvalues[0])

    @property
    def lambda_max_alternative(self):
        return float(self.Q_alternative_eigenvalues[-1])

    @property
    def threshold(self):
        """tolerance * ||Q||_2: lambda_min(Q) must exceed this."""
        return _threshold(self.Q_eigenvalues, self.tolerance)

    def __repr__(self):
        return (f"Lemma1Report(followers={self.topology.n}, holds={self.holds}, "
                f"lambda_min={self.lambda_min:.3g}, "
                f"lambda_min_alternative={self.lambda_min_alternative:.3g}, "
                f"P_choice={self.P_choice!r})")

    def to_dict(self):
        """Plain JSON-able data; for the dense method, matrices in full.

        For the dense method the keys are ``leader``, ``followers``,
        ``laplacian``, ``pinning`` (U), ``qbar``, ``P``, ``Q``,
        ``Q_eigenvalues``, ``lambda_min``, ``holds``, ``tolerance``,
        ``threshold``, ``P_alternative``, ``Q_alternative_eigenvalues``,
        ``holds_alternative``, ``P_used`` and ``P_choice``; matrices,
        diagonal ones (U, P, ...) too, are lists of rows.

        For the sparse method (large N) the keys are the same plus
        ``method: "sparse"`` and ``lambda_max``, but no value is O(N^2):
        the matrices ``laplacian``, ``pinning``, ``P``, ``Q``,
        ``P_alternative`` and ``P_used`` are COO triplets
        ``{"shape": [N, N], "row": [...], "col": [...], "data": [...]}``
        (nonzero entries only; ``scipy.sparse.coo_array((data, (row, col)),
        shape)`` rebuilds them), and ``Q_eigenvalues`` and
        ``Q_alternative_eigenvalues`` are ``[lambda_min, lambda_max]``.

        Examples
        --------
        >>> from graphs.topology import chain
        >>> d = lemma1_report(chain(2), "leader").to_dict()
        >>> d["P"], d["P_used"], d["P_choice"], d["holds"]
        ([[1.0, 0.0], [0.0, 0.5]], [[1.0, 0.0], [0.0, 0.5]], 'paper', True)
        >>> import json; _ = json.dumps(d)
        >>> d = lemma1_report(chain(2), "leader", method="sparse").to_dict()
        >>> d["method"], d["P"]
        ('sparse', {'shape': [2, 2], 'row': [0, 1], 'col': [0, 1], 'data': [1.0, 0.5]})
        """
        t = self.topology
        if self.method == "sparse":
            matrix, diag = _coo, _coo_diag
        else:
            def matrix(S):
                return S.tolist()

            def diag(v):
                return None if v is None else np.diag(v).tolist()

        d = {
            "leader": _jsonable(t.leader),
            "followers": [_jsonable(f) for f in t.followers],
            "laplacian": matrix(t.L_sparse if self.method == "sparse" else t.L),
            "pinning": diag(t.mu),
            "qbar": self.qbar.tolist(),
            "P": diag(self.P_paper),
            "Q": matrix(self.Q),
            "Q_eigenvalues": self.Q_eigenvalues.tolist(),
            "lambda_min": self.lambda_min,
            "holds": bool(self.holds),
            "tolerance": float(self.tolerance),
            "threshold": self.threshold,
            "P_alternative": diag(self.P_alternative),
            "Q_alternative_eigenvalues": self.Q_alternative_eigenvalues.tolist(),
            "holds_alternative": bool(self.holds_alternative),
            "P_used": diag(self.P_used),
            "P_choice": self.P_choice,
        }
        if self.method == "sparse":
            d["lambda_max"] = self.lambda_max
            d["method"] = "sparse"
        return d


def _coo(S):
    """A sparse matrix as JSON-able COO triplets (nonzero entries only)."""
    C = sp.coo_array(S)
    keep = C.data != 0
    return {"shape": [int(k) for k in C.shape], "row": C.row[keep].tolist(),
            "col": C.col[keep].tolist(), "data": C.data[keep].tolist()}


def _coo_diag(v):
    if v is None:
        return None
    i = np.flatnonzero(v)
    return {"shape": [len(v), len(v)], "row": i.tolist(), "col": i.tolist(),
            "data": np.asarray(v)[i].tolist()}


def _jsonable(name):
    return name if isinstance(name, (str, int, float, bool)) or name is None else str(name)


def _threshold(eigenvalues, tol):
    return float(tol * max(abs(eigenvalues[0]), abs(eigenvalues[-1])))


def _solve_both(M):
    """(M^-1 1, M^-T 1) from one LU factorisation (M dense or sparse)."""
    ones = np.ones(M.shape[0])
    if sp.issparse(M) or M.shape[0] > _SPARSE_MIN_N:
        lu = scipy.sparse.linalg.splu(sp.csc_array(M))
        return lu.solve(ones), lu.solve(ones, trans="T")
    lu = scipy.linalg.lu_factor(M, check_finite=False)
    return scipy.linalg.lu_solve(lu, ones), scipy.linalg.lu_solve(lu, ones, trans=1)


def _Q(P, M):
    PM = P[:, None] * M
    return PM + PM.T  # exactly symmetric


def _Q_sparse(P, M):
    PM = sp.dia_array((P[None, :], [0]), shape=M.shape) @ M  # the same products P_i M_ij as _Q
    return sp.csr_array(PM + PM.T)  # exactly symmetric, as _Q


def _readonly(a):
    a.setflags(write=False)
    return a


def _ldlt(S):
    """S's sparse LDL^T if S is positive definite, else None: an inertia test.

    LDL^T without pivoting (``splu`` with ``diag_pivot_thresh=0`` and a
    symmetric fill-reducing ordering, so U = D L^T): S is positive definite
    iff every pivot is positive (Sylvester's law of inertia). As for a
    Cholesky factorisation the test is backward stable; a zero pivot, which
    makes SuperLU pivot off the diagonal, or an exactly singular S count as
    "no". The factorisation returned also solves with S (shift-invert).
    """
    try:
        lu = scipy.sparse.linalg.splu(sp.csc_array(S), permc_spec="MMD_AT_PLUS_A",
                                      diag_pivot_thresh=0.0,
                                      options={"SymmetricMode": True})
    except RuntimeError:  # exactly singular
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):  # pivoted: not an LDL^T
        return None
    return lu if np.all(lu.U.diagonal() > 0) else None


def _positive_definite(S):
    return _ldlt(S) is not None


def _gershgorin(Q):
    d = Q.diagonal()
    r = np.asarray(abs(Q).sum(axis=1)).ravel() - np.abs(d)
    return float(np.min(d - r)), float(np.max(d + r))


def _eigsh_nearest(S, sigma, lu, tol, attempt):
    """The eigenvalue of S nearest `sigma` by shift-invert Lanczos, or None.

    `lu` factors S - sigma I (from :func:`_ldlt`).
    """
    n = S.shape[0]
    v0 = np.random.default_rng(attempt).standard_normal(n)  # reproducible start
    k = 1 if attempt == 0 else min(n - 1, 3)
    inv = scipy.sparse.linalg.LinearOperator((n, n), matvec=lu.solve, dtype=float)
    try:
        w = scipy.sparse.linalg.eigsh(S, k=k, sigma=sigma, OPinv=inv, which="LM", v0=v0,
                                      tol=tol, ncv=min(n, 20 * (attempt + 1)),
                                      return_eigenvectors=False)
    except scipy.sparse.linalg.ArpackError:  # no convergence
        return None
    return float(np.min(w))


def _lambda_min(S, lo, bound, delta):
    """lambda_min of the sparse symmetric S, all of whose eigenvalues are >= lo.

    Shift-invert Lanczos about a shift below the spectrum, so the nearest
    eigenvalue is the smallest. Convergence is fast when the shift is close
    to lambda_min, so a rough value (tol 1e-6) about the Gershgorin edge
    gives a closer shift, which the inertia test must confirm is still below
    the spectrum; the accurate value (tol 0, machine precision) is computed
    there and certified: S - (lambda - delta) I must be positive definite.
    Three sparse LDL^T factorisations, each reused for the shift-invert
    solves.
    """
    eye = sp.identity(S.shape[0], format="csr")
    safe = lo - 1e-6 * bound  # S - safe I: diagonally dominant, positive definite
    safe_lu = _ldlt(S - safe * eye)
    if safe_lu is None:  # rounding at the Gershgorin edge
        safe = lo - 1e-2 * bound
        safe_lu = _ldlt(S - safe * eye)
    for attempt in range(_ATTEMPTS):
        sigma, lu = safe, safe_lu
        rough = _eigsh_nearest(S, sigma, lu, 1e-6, attempt)
        if rough is not None and rough > sigma:
            closer = rough - 1e-3 * (rough - sigma)
            closer_lu = _ldlt(S - closer * eye)
            if closer_lu is not None:
                sigma, lu = closer, closer_lu
        lam = _eigsh_nearest(S, sigma, lu, 0, attempt)
        del lu
        if lam is not None and _positive_definite(S - (lam - delta) * eye):
            return lam
    raise np.linalg.LinAlgError(
        f"could not certify an extreme eigenvalue of Q after {_ATTEMPTS} Lanczos runs; "
        f"method='dense' computes all eigenvalues instead")


def _sparse_eigenvalues(Q):
    """(array([lambda_min, lambda_max]), delta) of a sparse symmetric Q."""
    n = Q.shape[0]
    if n == 1:
        v = float(Q.toarray()[0, 0])
        return np.array([v, v]), 0.0
    lo, hi = _gershgorin(Q)
    bound = max(abs(lo), abs(hi))  # >= ||Q||_2
    if bound == 0:
        return np.zeros(2), 0.0
    delta = _CERT_SLACK * bound
    lam_min = _lambda_min(Q, lo, bound, delta)
    lam_max = -_lambda_min(-Q, -hi, bound, delta)
    return np.array([lam_min, max(lam_min, lam_max)]), delta


def _check(P_vec, M, tol, sparse):
    """(Q, its eigenvalues (all or extremes), lambda_min(Q) > threshold) for P = diag(P_vec)."""
    if not sparse:
        Q = _readonly(_Q(P_vec, M))
        eig = np.linalg.eigvalsh(Q)
        return Q, eig, eig[0] > _threshold(eig, tol)
    Q = _readonly_sparse(_Q_sparse(P_vec, M))  # read-only before use: the checks below run on it
    eig, delta = _sparse_eigenvalues(Q)
    thr = _threshold(eig, tol)
    above = eig[0] > thr
    if above and eig[0] - delta <= thr:  # too close to call from lambda_min alone
        above = _positive_definite(Q - thr * sp.identity(Q.shape[0], format="csr"))
    return Q, eig, above


def lemma1_report(G_or_topology, leader=None, tol=DEFAULT_TOL, which="auto", method="auto"):
    """Evaluate Lemma 1 (and the alternative P) for a formation graph.

    Parameters
    ----------
    G_or_topology : networkx.DiGraph or Topology
        A graph is checked with :func:`graphs.topology.check_topology`.
    leader : node, optional
        Required with a graph; with a Topology it must match if given.
    tol : float
        Relative tolerance, see the module docstring. 0 <= tol < 1.
    which : {"auto", "paper", "alternative"} or None
        Fill ``P_used`` and ``P_choice`` as :func:`choose_P` would (and warn
        as it does). None leaves them empty and never warns.
    method : {"auto", "dense", "sparse"}
        ``"dense"``: Q as a dense array and all its eigenvalues, O(N^2)
        memory and O(N^3) time. ``"sparse"``: sparse Q and only its two
        extreme eigenvalues, O(N + E) memory (module docstring).
        ``"auto"``: dense up to :data:`DENSE_MAX_N` followers, else sparse.

    Returns
    -------
    Lemma1Report
        ``report.method`` says which method ran; it decides the type of
        ``Q`` and the length of ``Q_eigenvalues`` (:class:`Lemma1Report`).

    Warns
    -----
    Lemma1Warning
        See :func:`choose_P`.

    Examples
    --------
    The paper's example, leader -> r1 -> r2:

    >>> from graphs.topology import chain
    >>> rep = lemma1_report(chain(2), "leader")
    >>> rep.qbar, rep.P_paper
    (array([1., 2.]), array([1. , 0.5]))
    >>> rep.Q
    array([[ 2. , -0.5],
           [-0.5,  1. ]])
    >>> rep.holds, rep.P_choice
    (True, 'paper')
    >>> rep.P_alternative
    array([2., 1.])

    The 3-robot counterexample of docs/departures.md §11:

    >>> import networkx as nx
    >>> G = nx.DiGraph()
    >>> G.add_nodes_from(["leader", "n1", "n2", "n3"])
    >>> G.add_edges_from([("n3", "n1"), ("n1", "n2"), ("n3", "n2"), ("leader", "n2"),
    ...                   ("n1", "n3"), ("n2", "n3")])
    >>> rep = lemma1_report(G, "leader", which=None)
    >>> rep.followers, rep.qbar
    (('n1', 'n2', 'n3'), array([9., 6., 8.]))
    >>> rep.holds, round(rep.lambda_min, 6)
    (False, -0.00058)

    The sparse method gives the same verdict and lambda_min, with a sparse Q
    and only the two extreme eigenvalues:

    >>> sparse = lemma1_report(G, "leader", which=None, method="sparse")
    >>> sparse.method, sparse.holds, round(sparse.lambda_min, 6), sparse.Q.nnz
    ('sparse', False, -0.00058, 9)
    >>> bool(abs(sparse.lambda_max - rep.Q_eigenvalues[-1]) < 1e-12)
    True
    """
    if isinstance(G_or_topology, Topology):
        topo = G_or_topology
        if leader is not None and leader != topo.leader:
            raise TopologyError(f"leader {leader!r} does not match the topology's {topo.leader!r}")
    else:
        if leader is None:
            raise TopologyError("leader is required when a graph is given")
        topo = topology(G_or_topology, leader)
    if not (isinstance(tol, (int, float)) and 0 <= tol < 1):
        raise ValueError(f"tol must be a number in [0, 1), got {tol!r}")
    if which is not None and which not in _CHOICES:
        raise ValueError(f"which must be one of {_CHOICES} or None, got {which!r}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if method == "auto":
        method = "dense" if topo.n <= DENSE_MAX_N else "sparse"
    sparse = method == "sparse"

    # dense: the same values as L + diag(mu), bit for bit
    M = topo.M_sparse if sparse else topo.M_sparse.toarray()
    qbar, p = _solve_both(M)
    if np.any(qbar == 0) or not np.all(np.isfinite(qbar)):
        # impossible for a rooted graph (L + U is a nonsingular M-matrix)
        raise np.linalg.LinAlgError("L + U is numerically singular; cannot form P = diag(1/qbar)")
    P = 1.0 / qbar
    Q, eig, holds = _check(P, M, tol, sparse)
    holds = bool(holds and np.all(qbar > tol * np.max(qbar)))
    Q_alt, eig_alt, holds_alt = _check(p, M, tol, sparse)
    holds_alt = bool(holds_alt and np.all(p > tol * np.max(p)))

    report = Lemma1Report(
        topology=topo,
        qbar=_readonly(qbar), P_paper=_readonly(P),
        Q=Q, Q_eigenvalues=_readonly(eig), holds=holds,
        P_alternative=_readonly(p), Q_alternative=Q_alt,
        Q_alternative_eigenvalues=_readonly(eig_alt), holds_alternative=holds_alt,
        tolerance=float(tol), method=method,
    )
    if which is None:
        return report
    P_used, choice = _choose(report, which)
    return Lemma1Report(**{**report.__dict__, "P_used": P_used, "P_choice": choice})


def _fails(report, alternative=False):
    if alternative:
        return (f"lambda_min(Q_alt) = {report.lambda_min_alternative:.3g} <= "
                f"{_threshold(report.Q_alternative_eigenvalues, report.tolerance):.3g}")
    if not np.all(report.qbar > report.tolerance * np.max(report.qbar)):
        return "qbar is not positive"
    return f"lambda_min(Q) = {report.lambda_min:.3g} <= {report.threshold:.3g}"


def _choose(report, which, stacklevel=3):
    """(P vector, "paper" | "alternative"), warning as documented in choose_P."""
    if which not in _CHOICES:
        raise ValueError(f"which must be one of {_CHOICES}, got {which!r}")
    if which == "paper" or (which == "auto" and report.holds):
        if not report.holds:
            warnings.warn(
                f"Lemma 1 fails for this graph ({_fails(report)}); using the paper's P "
                f"as asked, so dV/dt <= 0 is not guaranteed (docs/departures.md §11)",
                Lemma1Warning, stacklevel=stacklevel)
        return report.P_paper, "paper"
    if which == "auto":
        warnings.warn(
            f"Lemma 1 fails for this graph ({_fails(report)}); using the alternative "
            f"P = diag((L+U)^-T 1), for which Q is positive definite (docs/departures.md §11)",
            Lemma1Warning, stacklevel=stacklevel)
    if not report.holds_alternative:
        warnings.warn(
            f"the alternative P's Q is not numerically positive definite "
            f"({_fails(report, alternative=True)}); rounding dominates for this graph",
            Lemma1Warning, stacklevel=stacklevel)
    return report.P_alternative, "alternative"


def choose_P(report_or_graph, which="auto", leader=None, tol=DEFAULT_TOL, method="auto"):
    """The controller's weights P_i (one per follower, in follower order).

    Parameters
    ----------
    report_or_graph : Lemma1Report, Topology or networkx.DiGraph
    which : {"auto", "paper", "alternative"}
        ``"auto"``: the paper's P when Lemma 1 holds, else the alternative.
        ``"paper"``: the paper's P, always. ``"alternative"``: p = (L+U)^-T 1.
    leader, tol, method
        Passed to :func:`lemma1_report` when a report is not given.

    Returns
    -------
    numpy.ndarray
        A fresh copy of the P_i.

    Warns
    -----
    Lemma1Warning
        ``"auto"`` when Lemma 1 fails (the alternative is used instead);
        ``"paper"`` when Lemma 1 fails (dV/dt <= 0 is then not guaranteed).

    Examples
    --------
    >>> from graphs.topology import chain, binary_tree
    >>> choose_P(chain(2), leader="leader")
    array([1. , 0.5])
    >>> choose_P(chain(2), "alternative", leader="leader")
    array([2., 1.])
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     P = choose_P(binary_tree(100), leader="leader")
    >>> caught[0].category.__name__, str(caught[0].message)[:29]
    ('Lemma1Warning', 'Lemma 1 fails for this graph ')
    """
    if isinstance(report_or_graph, Lemma1Report):
        report = report_or_graph
    else:
        report = lemma1_report(report_or_graph, leader, tol=tol, which=None, method=method)
    return np.array(_choose(report, which, stacklevel=3)[0])
