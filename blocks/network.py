"""A lossy radio between the robots of a sampled loop (docs/departures.md §23).

At each sample k every robot-to-robot edge (i <- j) of the graph carries one
packet: robot j's m_j (and s_bar_j with the safety filter) as it arrives at robot i (through the delay line of
:mod:`blocks.delay` when ``delay_samples > 0``). The packet is delivered
or not; robot i uses

    received_ij(k) = delivered_ij(k) ? arrived_j(k) : received_ij(k - 1)

(:func:`held`). Sample 0 is always delivered: the formation starts from the
first message, as the delay line does. The leader's broadcast is never lost.

A packet is lost by a two-state Gilbert chain per edge, bad = lost, with

    P(bad -> good) = 1 / B,    P(good -> bad) = p / (B (1 - p)),

whose long-run loss fraction is p and mean loss run B. The chain of sample 1
is drawn from that stationary law (bad with probability p): the run is
stationary from its first sample. Independent loss (each packet lost with
probability p on its own) is the chain with B = 1 / (1 - p); the chain exists
for B >= max(1, p / (1 - p)) only (:func:`chain_rates`). Out of ``range``
(the true distance of the two robots at sample k, what the radio sees)
nothing is delivered, whatever the chain says.

The uniforms come from ``numpy.random.default_rng(seed)``, one per sample and
edge, sample by sample (samples 1, 2, ...), and within a sample in edge order
(:func:`radio_edges`: by receiver, then by sender, the order of L + U's rows),
so every engine and every kernel sees the same chain.

With the safety filter the same packet carries s_bar_j (``sx``, ``sy``):
delivered or held together with m_j (docs/departures.md §23).

Signals of :func:`make_radio_link`
----------------------------------
states  : ``m_x``, ``m_y`` (the last value received), and with the filter ``sx``, ``sy``
inputs  : ``m_x``, ``m_y`` (as arrived), with the filter ``sx``, ``sy``, and with a
          range ``x_i``, ``y_i``, ``x_j``, ``y_j`` (the two robots' true positions)
outputs : ``m_x``, ``m_y`` (as received), with the filter ``sx``, ``sy``
"""

import math

import numpy as np

from .numerics import FLOATS
from .transformer import _period

__all__ = ["chain_rates", "loss_states", "LossTable", "radio_edges", "csr_rows", "in_range", "held",
           "held_consensus_error", "Radio", "radio_report", "make_radio_link"]


def chain_rates(loss, burst=None):
    """``(P(good -> bad), P(bad -> good))`` of the chain with loss fraction p and mean run B.

    ``burst`` None is independent loss: B = 1 / (1 - p). Raises ValueError
    where no chain exists (p outside [0, 1), B < 1, or B < p / (1 - p): the
    loss runs of a fraction p cannot be shorter on average, each needs a good
    sample after it).

    Examples
    --------
    >>> chain_rates(0.3, 4.0)            # (0.3 / (4 * 0.7), 1 / 4)
    (0.10714285714285715, 0.25)
    >>> [round(v, 12) for v in chain_rates(0.3)]   # independent: both rates make P(lost) = 0.3
    [0.3, 0.7]
    >>> chain_rates(0.6, 1.0)
    Traceback (most recent call last):
    ...
    ValueError: burst must be >= loss / (1 - loss) = 1.5 for loss 0.6, got 1
    """
    p = float(loss)
    if not 0.0 <= p < 1.0:
        raise ValueError(f"loss must be in [0, 1), got {loss!r}")
    B = 1.0 / (1.0 - p) if burst is None else float(burst)
    if not B >= 1.0 or not math.isfinite(B):
        raise ValueError(f"burst must be a finite number >= 1, got {burst!r}")
    if p / (1.0 - p) > B * (1.0 + 1e-12):
        raise ValueError(f"burst must be >= loss / (1 - loss) = {p / (1 - p):.4g} for loss "
                         f"{p:g}, got {B:g}")
    return min(1.0, p / (B * (1.0 - p))), 1.0 / B


def loss_states(seed, loss, burst, n_samples, n_edges):
    """The chain's states, (n_samples, n_edges) booleans, True = lost; row 0 all False.

    Row k >= 1 from the uniforms ``u = default_rng(seed).random((n_samples - 1,
    n_edges))[k - 1]``: row 1 is ``u < p`` (the stationary law), then a bad
    edge stays bad where ``u >= 1/B`` and a good one turns bad where
    ``u < p / (B (1 - p))``. Nothing is drawn for p = 0.

    Examples
    --------
    >>> s = loss_states(3, 0.3, 4.0, 6, 2)
    >>> s.shape, bool(s[0].any()), bool(np.array_equal(s, loss_states(3, 0.3, 4.0, 6, 2)[:6]))
    ((6, 2), False, True)
    >>> bool(loss_states(3, 0.0, None, 50, 3).any())
    False
    """
    a, b = chain_rates(loss, burst)
    out = np.zeros((max(n_samples, 0), n_edges), dtype=bool)
    if n_samples < 2 or n_edges == 0 or not loss > 0:
        return out
    u = np.random.default_rng(seed).random((n_samples - 1, n_edges))
    out[1] = u[0] < loss
    for k in range(2, n_samples):
        out[k] = np.where(out[k - 1], u[k - 1] >= b, u[k - 1] < a)
    return out


class LossTable:
    """:func:`loss_states` grown on demand; row k is the same whatever the table's length.

    Examples
    --------
    >>> tab = LossTable(3, 0.3, 4.0, 2)
    >>> bool(np.array_equal(tab[70], loss_states(3, 0.3, 4.0, 71, 2)[70]))
    True
    """

    def __init__(self, seed, loss, burst, n_edges):
        self.seed, self.loss, self.burst, self.n_edges = seed, loss, burst, n_edges
        chain_rates(loss, burst)  # refused here, not at the first sample
        self._table = loss_states(seed, loss, burst, 64, n_edges)

    def rows(self, n):
        """Samples 0..n-1, (n, edges)."""
        if n > self._table.shape[0]:
            self._table = loss_states(self.seed, self.loss, self.burst,
                                      max(n, 2 * self._table.shape[0]), self.n_edges)
        return self._table[:n]

    def __getitem__(self, k):
        return self.rows(k + 1)[k]


def radio_edges(lu_rows):
    """The robot-to-robot edges in the radio's order: ``(receivers, senders, entries)``.

    From the rows of L + U (``((j, (L + U)_ij), ...)`` per robot i): every
    off-diagonal entry, row by row, in the row's order; the entry is
    (L + U)_ij = -a_ij. Works on traced rows too (the entries stay traced).

    Examples
    --------
    >>> radio_edges([((0, 1.0),), ((0, -1.0), (1, 1.0)), ((1, -2.0), (2, 2.0))])
    ((1, 2), (0, 1), (-1.0, -2.0))
    """
    recv, send, lu = [], [], []
    for i, row in enumerate(lu_rows):
        for j, w in row:
            if j != i:
                recv.append(i)
                send.append(j)
                lu.append(w)
    return tuple(recv), tuple(send), tuple(lu)


def csr_rows(LU):
    """The rows of a CSR matrix (L + U) as ``((j, value), ...)`` in its storage order,
    what :func:`radio_edges` takes.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> csr_rows(sp.csr_array(np.array([[1.0, 0.0], [-1.0, 1.0]])))
    (((0, 1.0),), ((0, -1.0), (1, 1.0)))
    """
    ind, val, ptr = LU.indices.tolist(), LU.data.tolist(), LU.indptr.tolist()
    return tuple(tuple(zip(ind[ptr[i]:ptr[i + 1]], val[ptr[i]:ptr[i + 1]]))
                 for i in range(LU.shape[0]))


def in_range(xi, yi, xj, yj, limit):
    """True where the robots at (xi, yi) and (xj, yj) are at most ``limit`` apart (None: always).

    Examples
    --------
    >>> in_range(np.array([0.0, 0.0]), 0.0, np.array([3.0, 6.0]), 4.0, 5.0).tolist()
    [True, False]
    """
    d = np.hypot(np.asarray(xi, float) - xj, np.asarray(yi, float) - yj)
    return np.ones(d.shape, dtype=bool) if limit is None else d <= limit


def held(delivered, arrived, last, xp=FLOATS):
    """The hold of the radio: ``arrived`` where ``delivered``, else ``last``, element by element.

    Lists (floats, or traced values with ``xp`` = TRACE) or arrays.

    Examples
    --------
    >>> held([True, False], [1.0, 2.0], [5.0, 6.0])
    [1.0, 6.0]
    >>> held(np.array([False, True]), np.array([1.0, 2.0]), np.array([5.0, 6.0])).tolist()
    [5.0, 2.0]
    """
    if isinstance(arrived, np.ndarray):
        return np.where(delivered, arrived, last)
    return [xp.where(d, a, b) for d, a, b in zip(delivered, arrived, last)]


def held_consensus_error(zx, zy, heard_x, heard_y, rec_x, rec_y, edges):
    """z of (13) with each neighbour's m as received on its edge, from z as arrived.

    ``zx, zy`` are :func:`blocks.controller.delayed_consensus_error` of the
    values as arrived (``heard``, one per sender); robot i's term for
    neighbour j becomes a_ij (m_i - received_ij), so

        z_i += sum_(i <- j) (L + U)_ij (received_ij - heard_j).

    Where everything is delivered the added terms are exactly 0: the same
    z bit for bit. ``edges`` is :func:`radio_edges`' triple (arrays for the
    array form). Lists or arrays.

    Examples
    --------
    >>> rows = [((0, 1.0),), ((0, -2.0), (1, 2.0))]    # robot 1 hears robot 0 with a_10 = 2
    >>> held_consensus_error([0.5, 1.0], [0.0, 0.0], [0.7, 0.0], [0.0, 0.0],
    ...                      [0.5], [0.0], radio_edges(rows))[0]   # 1 - 2 (0.5 - 0.7)
    [0.5, 1.4]
    """
    recv, send, lu = edges
    if isinstance(zx, np.ndarray):
        n = zx.shape[0]
        cx = np.bincount(recv, weights=lu * (rec_x - heard_x[send]), minlength=n)
        cy = np.bincount(recv, weights=lu * (rec_y - heard_y[send]), minlength=n)
        return zx + cx, zy + cy
    zx, zy = list(zx), list(zy)
    for e, (i, j, w) in enumerate(zip(recv, send, lu)):
        zx[i] += w * (rec_x[e] - heard_x[j])
        zy[i] += w * (rec_y[e] - heard_y[j])
    return zx, zy


class Radio:
    """The radio of one formation: its edges, its chain and its range.

    ``edges`` is :func:`radio_edges` of L + U's rows; ``spec`` a
    :class:`graphs.specs.NetworkSpec` (``loss``, ``burst``, ``range``, ``seed``).

    Examples
    --------
    >>> from types import SimpleNamespace as NS
    >>> rd = Radio(radio_edges([((0, 1.0),), ((0, -1.0), (1, 1.0))]),
    ...            NS(loss=0.0, burst=None, range=2.0, seed=0))
    >>> rd.delivered(0, [0.0, 5.0], [0.0, 0.0]).tolist(), rd.delivered(1, [0.0, 5.0], [0.0, 0.0]).tolist()
    ([True], [False])
    """

    def __init__(self, edges, spec):
        self.edges = edges
        self.recv = np.asarray(edges[0], dtype=np.intp)
        self.send = np.asarray(edges[1], dtype=np.intp)
        self.lu = np.asarray(edges[2], dtype=float)
        self.range = spec.range
        self.table = LossTable(spec.seed, spec.loss, spec.burst, len(self.recv))

    @property
    def n_edges(self):
        return len(self.recv)

    def reach(self, px, py):
        """Which edges are within range at the robots' true positions ``px, py`` (N,)."""
        px, py = np.asarray(px, float), np.asarray(py, float)
        return in_range(px[self.recv], py[self.recv], px[self.send], py[self.send], self.range)

    def delivered(self, k, px, py):
        """Which edges deliver at sample k (always all at sample 0), (edges,) booleans."""
        if k == 0:
            return np.ones(self.n_edges, dtype=bool)
        return ~self.table[k] & self.reach(px, py)


def radio_report(radio, PX, PY, period, n_robots, silence=2.0):
    """What the radio did over a run: counts, the mean loss run, each robot's reception.

    ``PX, PY`` are the robots' true positions at samples 0..K-1, (N, K).
    The packets counted are those of samples 1..K-1 (sample 0 is the first
    message, always heard): ``packets_sent`` = (K - 1) * edges, of which
    ``packets_out_of_range`` (beyond ``range``) and ``packets_lost`` (in
    range, lost by the chain). A loss run is a maximal run of consecutive
    lost packets on one edge; ``mean_burst`` = lost / runs (None without a
    loss). Per robot with neighbours: ``received_fraction`` of its
    neighbours' packets and ``longest_silence_seconds``, the longest time
    it heard none of them; ``silent`` lists the robots silent >= ``silence``
    seconds.

    Examples
    --------
    >>> from types import SimpleNamespace as NS
    >>> rd = Radio(radio_edges([((0, 1.0),), ((0, -1.0), (1, 1.0))]),
    ...            NS(loss=0.0, burst=None, range=2.0, seed=0))
    >>> rep = radio_report(rd, np.array([[0.0] * 4, [1.0, 3.0, 3.0, 1.0]]), np.zeros((2, 4)), 1.0, 2)
    >>> rep["packets_sent"], rep["packets_out_of_range"], rep["robots"][1]
    (3, 2, {'received_fraction': 0.3333333333333333, 'longest_silence_seconds': 2.0})
    """
    K = PX.shape[1] if PX.ndim == 2 else 0
    E, N = radio.n_edges, n_robots
    recv = radio.recv
    incoming = np.bincount(recv, minlength=N)
    # sample by sample: O(edges + robots) memory besides the chain's table
    prev_lost = np.zeros(E, dtype=bool)
    got = np.zeros(N)
    run, longest = np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64)
    n_lost = n_out = runs = 0
    table = radio.table.rows(max(K, 1))
    for k in range(1, K):
        reach = radio.reach(PX[:, k], PY[:, k])
        lost = table[k] & reach
        ok = reach & ~table[k]
        n_out += int(E - reach.sum())
        n_lost += int(lost.sum())
        runs += int((lost & ~prev_lost).sum())
        prev_lost = lost
        heard = np.bincount(recv, weights=ok, minlength=N)
        got += heard
        run = np.where(heard > 0, 0, run + 1)
        np.maximum(longest, run, out=longest)
    robots, silent = {}, []
    for i in range(N):
        if not incoming[i]:
            robots[i] = None
            continue
        secs = float(longest[i]) * period
        robots[i] = {"received_fraction": float(got[i] / (incoming[i] * (K - 1))) if K > 1
                     else 1.0, "longest_silence_seconds": secs}
        if secs >= silence * (1.0 - 1e-9):
            silent.append(i)
    return {"packets_sent": int((K - 1) * E) if K > 1 else 0, "packets_lost": n_lost,
            "packets_out_of_range": n_out,
            "mean_burst": n_lost / runs if runs else None, "robots": robots, "silent": silent}


def make_radio_link(name, radio, edge, dt, signals=("m_x", "m_y")):
    """The radio on edge ``edge`` (:func:`radio_edges` order) for a block diagram.

    A discrete-time block: at ``t = k T`` its output is :func:`held` of its
    inputs ``signals`` (as arrived: ``m_x, m_y``, and with the safety filter
    ``sx, sy``, the sender's s_bar in the same packet) and its state (the
    last received), by :meth:`Radio.delivered` at the true positions of its
    inputs ``x_i, y_i, x_j, y_j`` (inputs only when the radio has a range);
    the state becomes the output.

    Examples
    --------
    >>> from types import SimpleNamespace as NS
    >>> rd = Radio(radio_edges([((0, 1.0),), ((0, -1.0), (1, 1.0))]),
    ...            NS(loss=0.0, burst=None, range=None, seed=0))
    >>> link = make_radio_link("radio_r2_r1", rd, 0, 0.1)
    >>> link.output(0.1, [5.0, 6.0], [1.0, 2.0]).tolist()
    [1.0, 2.0]
    >>> both = make_radio_link("radio_r2_r1", rd, 0, 0.1, ("m_x", "m_y", "sx", "sy"))
    >>> both.output_labels, both.output(0.1, [5.0, 6.0, 7.0, 8.0], [1.0, 2.0, 3.0, 4.0]).tolist()
    (['m_x', 'm_y', 'sx', 'sy'], [1.0, 2.0, 3.0, 4.0])
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    T = _period(dt, name)
    ranged = radio.range is not None
    signals = list(signals)
    n = len(signals)
    inputs = signals + (["x_i", "y_i", "x_j", "y_j"] if ranged else [])

    def delivered(t, u):
        k = max(0, int(round(float(t) / T)))
        if k == 0:
            return True
        if bool(radio.table[k][edge]):
            return False
        return not ranged or bool(in_range(u[n], u[n + 1], u[n + 2], u[n + 3], radio.range))

    def output(t, x, u, params):
        u = np.asarray(u, dtype=float)
        ok = delivered(t, u)
        return np.array(held([ok] * n, u[:n].tolist(), np.asarray(x, float).tolist()))

    def update(t, x, u, params):
        return output(t, x, u, params)

    return ct.nlsys(update, output, inputs=inputs, outputs=signals, states=signals, name=name,
                    dt=T)
