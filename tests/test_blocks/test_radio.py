"""The lossy radio of docs/departures.md §23 (blocks.network): the chain, the hold, z, the report.

The chain is checked against an independent loop written from the
docstring (one uniform per sample and edge, in that order), then
statistically: the long-run loss fraction p and the mean loss run B, with
tolerances of five standard errors of a two-state Markov chain.
"""

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from blocks.controller import delayed_consensus_error
from blocks.network import (LossTable, Radio, chain_rates, held, held_consensus_error, in_range,
                            loss_states, make_radio_link, radio_edges, radio_report)


def spec(loss=0.0, burst=None, range=None, seed=0):
    return NS(loss=loss, burst=burst, range=range, seed=seed)


# ------------------------------------------------------------------- the chain


@pytest.mark.parametrize("p, B", [(0.3, 4.0), (0.6, 4.0), (0.3, 1.0), (0.05, 2.5)])
def test_chain_rates_are_the_two_formulas(p, B):
    a, b = chain_rates(p, B)
    assert a == pytest.approx(p / (B * (1 - p)), rel=1e-15) and b == pytest.approx(1 / B)
    assert a / (a + b) == pytest.approx(p, rel=1e-12)  # the stationary P(bad)


def test_independent_loss_is_the_chain_with_b_one_over_one_minus_p():
    a, b = chain_rates(0.6)
    assert a == pytest.approx(0.6) and 1 - b == pytest.approx(0.6)  # P(lost | anything) = p


@pytest.mark.parametrize("p, B, why", [(1.0, 2.0, "loss"), (-0.1, 2.0, "loss"),
                                       (0.3, 0.99, "burst"), (0.6, 1.0, "1.5"),
                                       (0.9, 8.0, "9")])
def test_chains_that_do_not_exist_are_refused(p, B, why):
    with pytest.raises(ValueError, match=why):
        chain_rates(p, B)


def _chain_by_hand(seed, p, B, K, E):
    """The docstring's chain, one draw at a time."""
    a, b = p / (B * (1 - p)), 1 / B
    rng = np.random.default_rng(seed)
    bad = np.zeros((K, E), dtype=bool)
    for k in range(1, K):
        for e in range(E):
            u = rng.random()
            if k == 1:
                bad[k, e] = u < p
            elif bad[k - 1, e]:
                bad[k, e] = not u < b
            else:
                bad[k, e] = u < a
    return bad


def test_chain_equals_an_independent_loop():
    assert np.array_equal(loss_states(11, 0.3, 4.0, 300, 5), _chain_by_hand(11, 0.3, 4.0, 300, 5))


def test_table_rows_do_not_depend_on_its_length():
    tab = LossTable(5, 0.4, 3.0, 7)
    full = loss_states(5, 0.4, 3.0, 1000, 7)
    assert np.array_equal(tab[999], full[999]) and np.array_equal(tab.rows(65), full[:65])


def _runs(bad):
    """Lengths of the runs of True, edge by edge (excluding runs cut by the end)."""
    out = []
    for col in bad.T:
        n = 0
        for v in col.tolist():
            if v:
                n += 1
            elif n:
                out.append(n)
                n = 0
    return np.array(out)


@pytest.mark.parametrize("p, B", [(0.3, 4.0), (0.6, 4.0), (0.3, None), (0.3, 1.0)])
def test_long_run_fraction_and_mean_burst(p, B):
    K, E = 4001, 50
    bad = loss_states(3, p, B, K, E)[1:]
    a, b = chain_rates(p, B)
    lam = 1 - a - b  # the chain's second eigenvalue: the lag-1 correlation
    se = math.sqrt(p * (1 - p) / bad.size * (1 + lam) / (1 - lam))
    assert abs(bad.mean() - p) < 5 * se
    runs = _runs(bad)
    Bm = 1 / b  # run lengths are geometric: mean 1/b, variance (1 - b)/b^2
    assert abs(runs.mean() - Bm) < 5 * math.sqrt((1 - b) / b ** 2 / runs.size) + 1e-12
    if B is None:  # independent: the loss of the next packet does not depend on this one
        assert abs(bad[1:][bad[:-1]].mean() - p) < 5 * math.sqrt(p * (1 - p) / bad[:-1].sum())


def test_first_sample_is_drawn_from_the_stationary_law():
    first = loss_states(8, 0.3, 4.0, 2, 20000)[1]
    assert abs(first.mean() - 0.3) < 5 * math.sqrt(0.3 * 0.7 / 20000)


# ------------------------------------------------------------ the hold and z


ROWS = ((((0, 1.0),), ((0, -1.5), (1, 2.0), (2, -0.5)), ((0, -2.0), (1, -1.0), (2, 3.0)),
         ((2, -1.0), (3, 1.0))))


def test_radio_edges_order_receiver_then_sender():
    recv, send, lu = radio_edges(ROWS)
    assert list(zip(recv, send)) == [(1, 0), (1, 2), (2, 0), (2, 1), (3, 2)]
    assert lu == (-1.5, -0.5, -2.0, -1.0, -1.0)


def _z_by_definition(m, rec, sr, rows):
    """z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - rec_ij), a_ij = -(L + U)_ij, mu_i the row sum."""
    edges = list(zip(*radio_edges(rows)))
    z = []
    for i, row in enumerate(rows):
        mu = sum(w for _, w in row)
        zi = mu * (m[i] - sr)
        for e, (r, j, w) in enumerate(edges):
            if r == i:
                zi += -w * (m[i] - rec[e])
        z.append(zi)
    return np.array(z)


def test_held_consensus_error_is_the_definition():
    rng = np.random.default_rng(2)
    m, heard = rng.normal(size=4), rng.normal(size=4)
    rec = rng.normal(size=5)
    zx, zy = delayed_consensus_error(m.tolist(), m.tolist(), heard.tolist(), heard.tolist(),
                                     0.7, 0.7, ROWS)
    zx, _ = held_consensus_error(zx, zy, heard.tolist(), heard.tolist(), rec.tolist(),
                                 rec.tolist(), radio_edges(ROWS))
    assert np.allclose(zx, _z_by_definition(m, rec, 0.7, ROWS), rtol=0, atol=1e-13)
    import scipy.sparse as sp
    LU = sp.csr_array(np.array([[1.0, 0, 0, 0], [-1.5, 2, -0.5, 0], [-2, -1, 3, 0],
                                [0, 0, -1, 1]]))
    ax, ay = delayed_consensus_error(m, m, heard, heard, 0.7, 0.7, LU)
    edges = tuple(np.asarray(v) for v in radio_edges(ROWS))
    ax, _ = held_consensus_error(ax, ay, heard, heard, rec, rec, edges)
    assert np.allclose(ax, zx, rtol=0, atol=1e-13)


def test_all_delivered_changes_z_not_a_bit():
    rng = np.random.default_rng(4)
    m, heard = rng.normal(size=4).tolist(), rng.normal(size=4).tolist()
    z = delayed_consensus_error(m, m, heard, heard, 0.3, -0.2, ROWS)
    arrived = [heard[j] for j in radio_edges(ROWS)[1]]
    assert held_consensus_error(*z, heard, heard, arrived, arrived, radio_edges(ROWS)) == \
        (list(z[0]), list(z[1]))


def test_held_keeps_the_last_value_where_lost():
    assert held([True, False, False], [1.0, 2.0, 3.0], [7.0, 8.0, 9.0]) == [1.0, 8.0, 9.0]


def test_in_range_is_the_true_distance_at_most_the_range():
    assert in_range(0.0, 0.0, 3.0, 4.0, 5.0) and not in_range(0.0, 0.0, 3.0, 4.0001, 5.0)
    assert in_range(0.0, 0.0, 1e9, 0.0, None)


# ------------------------------------------------------------------ the report


def test_report_counts_against_brute_force():
    rows = ROWS
    rd = Radio(radio_edges(rows), spec(0.4, 3.0, 2.5, seed=9))
    K = 400
    rng = np.random.default_rng(1)
    PX, PY = rng.uniform(0, 3, size=(4, K)), rng.uniform(0, 3, size=(4, K))
    rep = radio_report(rd, PX, PY, 0.02, 4, silence=0.1)
    bad = loss_states(9, 0.4, 3.0, K, 5)
    sent = lost = out = 0
    runs = 0
    got = np.zeros(4)
    recv, send, _ = radio_edges(rows)
    for e, (i, j) in enumerate(zip(recv, send)):
        prev = False
        for k in range(1, K):
            sent += 1
            near = math.hypot(PX[i, k] - PX[j, k], PY[i, k] - PY[j, k]) <= 2.5
            out += not near
            ls = near and bool(bad[k, e])
            lost += ls
            runs += ls and not prev
            prev = ls
            got[i] += near and not bad[k, e]
    assert (rep["packets_sent"], rep["packets_lost"], rep["packets_out_of_range"]) == \
        (sent, lost, out)
    assert rep["mean_burst"] == pytest.approx(lost / runs)
    assert rep["robots"][0] is None  # no neighbour: the leader's broadcast only
    assert rep["robots"][1]["received_fraction"] == pytest.approx(got[1] / (2 * (K - 1)))


def test_report_longest_silence_and_silent_robots():
    rd = Radio(radio_edges(((((0, 1.0),), ((0, -1.0), (1, 1.0))))), spec(range=1.0))
    x1 = np.array([0.0, 2, 2, 2, 0, 2, 0, 0])  # out of range at samples 1-3 and 5
    rep = radio_report(rd, np.vstack([np.zeros(8), x1]), np.zeros((2, 8)), 0.5, 2, silence=1.5)
    assert rep["robots"][1]["longest_silence_seconds"] == 1.5 and rep["silent"] == [1]
    assert rep["packets_lost"] == 0 and rep["mean_burst"] is None
    assert rep["packets_out_of_range"] == 4


# ------------------------------------------------------------------ the block


def test_radio_block_holds_and_updates():
    rd = Radio(radio_edges(((((0, 1.0),), ((0, -1.0), (1, 1.0))))), spec(0.5, 3.0, seed=4))
    blk = make_radio_link("radio_r2_r1", rd, 0, 0.1)
    bad = loss_states(4, 0.5, 3.0, 30, 1)[:, 0]
    x = np.zeros(2)
    last = None
    for k in range(30):
        u = [float(k), -float(k)]
        y = blk.output(k * 0.1, x, u)
        last = u if last is None or not bad[k] else last
        assert y.tolist() == last
        x = blk.dynamics(k * 0.1, x, u)
        assert x.tolist() == last
    assert bad.any() and not bad.all()
