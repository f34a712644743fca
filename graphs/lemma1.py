"""Lemma 1 checked numerically, and the weights P_i the controller uses.

The paper's Lemma 1: under Assumption 2, with

    qbar = (L + U)^-1 1,   P = diag(1 / qbar),   Q = P (L + U) + (L + U)^T P,

qbar > 0 and Q is positive definite. The first part is true; the second is
false for general digraphs (MATH-NOTES §11). :func:`lemma1_report` tests it
for a given graph, and also computes the P that always works,

    p = (L + U)^-T 1,   P_alt = diag(p),

for which Q 1 = P_alt mu + 1 > 0 with Q_ij <= 0 off the diagonal, so Q is
strictly diagonally dominant and positive definite (MATH-NOTES §11).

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
"""

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg

from .topology import Topology, TopologyError, topology

__all__ = ["DEFAULT_TOL", "Lemma1Warning", "Lemma1Report", "lemma1_report", "choose_P"]

DEFAULT_TOL = 1e-9
_SPARSE_MIN_N = 200  # above this, factor L + U as a sparse matrix
_CHOICES = ("auto", "paper", "alternative")


class Lemma1Warning(UserWarning):
    """The P in use does not come with a proof that dV/dt <= 0, or was swapped."""


@dataclass(frozen=True, eq=False, repr=False)
class Lemma1Report:
    """Lemma 1 for one graph: the paper's P, the alternative P and their Q.

    Vectors hold the diagonals of the diagonal matrices (P_i per robot).
    Build it with :func:`lemma1_report`.

    Attributes
    ----------
    topology : Topology
        The checked graph: followers, L and mu.
    qbar : ndarray
        (L + U)^-1 1.
    P_paper : ndarray
        1 / qbar, the paper's P_i.
    Q, Q_eigenvalues : ndarray
        P (L + U) + (L + U)^T P for the paper's P, and its eigenvalues
        ascending (``numpy.linalg.eigvalsh``).
    holds : bool
        qbar > 0 and lambda_min(Q) > tolerance * ||Q||_2 (see the module
        docstring).
    P_alternative, Q_alternative, Q_alternative_eigenvalues, holds_alternative
        The same for p = (L + U)^-T 1. ``holds_alternative`` is true for every
        rooted graph unless rounding interferes.
    tolerance : float
        The relative tolerance used.
    P_used : ndarray or None
        The P_i the controller will use, if a choice was asked for.
    P_choice : {"paper", "alternative"} or None
        Which one `P_used` is.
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

    @property
    def followers(self):
        return self.topology.followers

    @property
    def lambda_min(self):
        """Smallest eigenvalue of the paper's Q."""
        return float(self.Q_eigenvalues[0])

    @property
    def lambda_min_alternative(self):
        return float(self.Q_alternative_eigenvalues[0])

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
        """Plain JSON-able data; diagonal matrices (U, P, ...) as full matrices.

        Examples
        --------
        >>> from graphs.topology import chain
        >>> d = lemma1_report(chain(2), "leader").to_dict()
        >>> d["P"], d["P_used"], d["P_choice"], d["holds"]
        ([[1.0, 0.0], [0.0, 0.5]], [[1.0, 0.0], [0.0, 0.5]], 'paper', True)
        >>> import json; _ = json.dumps(d)
        """
        t = self.topology

        def diag(v):
            return None if v is None else np.diag(v).tolist()

        return {
            "leader": _jsonable(t.leader),
            "followers": [_jsonable(f) for f in t.followers],
            "laplacian": t.L.tolist(),
            "pinning": diag(t.mu),
            "qbar": self.qbar.tolist(),
            "P": diag(self.P_paper),
            "Q": self.Q.tolist(),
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


def _jsonable(name):
    return name if isinstance(name, (str, int, float, bool)) or name is None else str(name)


def _threshold(eigenvalues, tol):
    return float(tol * max(abs(eigenvalues[0]), abs(eigenvalues[-1])))


def _solve_both(M):
    """(M^-1 1, M^-T 1) from one LU factorisation."""
    ones = np.ones(M.shape[0])
    if M.shape[0] > _SPARSE_MIN_N:
        lu = scipy.sparse.linalg.splu(sp.csc_array(M))
        return lu.solve(ones), lu.solve(ones, trans="T")
    lu = scipy.linalg.lu_factor(M, check_finite=False)
    return scipy.linalg.lu_solve(lu, ones), scipy.linalg.lu_solve(lu, ones, trans=1)


def _Q(P, M):
    PM = P[:, None] * M
    return PM + PM.T  # exactly symmetric


def _readonly(a):
    a.setflags(write=False)
    return a


def lemma1_report(G_or_topology, leader=None, tol=DEFAULT_TOL, which="auto"):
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

    Returns
    -------
    Lemma1Report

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

    The 3-robot counterexample of MATH-NOTES §11:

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

    M = topo.L + np.diag(topo.mu)
    qbar, p = _solve_both(M)
    if np.any(qbar == 0) or not np.all(np.isfinite(qbar)):
        # impossible for a rooted graph (L + U is a nonsingular M-matrix)
        raise np.linalg.LinAlgError("L + U is numerically singular; cannot form P = diag(1/qbar)")
    P = 1.0 / qbar
    Q = _Q(P, M)
    eig = np.linalg.eigvalsh(Q)
    holds = bool(np.all(qbar > tol * np.max(qbar)) and eig[0] > _threshold(eig, tol))

    Q_alt = _Q(p, M)
    eig_alt = np.linalg.eigvalsh(Q_alt)
    holds_alt = bool(np.all(p > tol * np.max(p)) and eig_alt[0] > _threshold(eig_alt, tol))

    report = Lemma1Report(
        topology=topo,
        qbar=_readonly(qbar), P_paper=_readonly(P),
        Q=_readonly(Q), Q_eigenvalues=_readonly(eig), holds=holds,
        P_alternative=_readonly(p), Q_alternative=_readonly(Q_alt),
        Q_alternative_eigenvalues=_readonly(eig_alt), holds_alternative=holds_alt,
        tolerance=float(tol),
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
                f"as asked, so dV/dt <= 0 is not guaranteed (MATH-NOTES §11)",
                Lemma1Warning, stacklevel=stacklevel)
        return report.P_paper, "paper"
    if which == "auto":
        warnings.warn(
            f"Lemma 1 fails for this graph ({_fails(report)}); using the alternative "
            f"P = diag((L+U)^-T 1), for which Q is positive definite (MATH-NOTES §11)",
            Lemma1Warning, stacklevel=stacklevel)
    if not report.holds_alternative:
        warnings.warn(
            f"the alternative P's Q is not numerically positive definite "
            f"({_fails(report, alternative=True)}); rounding dominates for this graph",
            Lemma1Warning, stacklevel=stacklevel)
    return report.P_alternative, "alternative"


def choose_P(report_or_graph, which="auto", leader=None, tol=DEFAULT_TOL):
    """The controller's weights P_i (one per follower, in follower order).

    Parameters
    ----------
    report_or_graph : Lemma1Report, Topology or networkx.DiGraph
    which : {"auto", "paper", "alternative"}
        ``"auto"``: the paper's P when Lemma 1 holds, else the alternative.
        ``"paper"``: the paper's P, always. ``"alternative"``: p = (L+U)^-T 1.
    leader, tol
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
        report = lemma1_report(report_or_graph, leader, tol=tol, which=None)
    return np.array(_choose(report, which, stacklevel=3)[0])
