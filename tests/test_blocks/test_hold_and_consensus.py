"""The sampled loop's updates and the delayed consensus error: one home each in blocks/.

``zeta_after_hold`` and ``estimate_after_hold`` are what the discrete-time
blocks, the sampled engine (arrays, floats, compiled) and the rows between
samples call; ``delayed_consensus_error`` is z of (13) with the neighbours'
m as heard. Each is checked against its definition at non-trivial values.
"""

import networkx as nx
import numpy as np
import pytest

from blocks.controller import ControllerGains, consensus_error, delayed_consensus_error, make_controller
from blocks.estimator import adaptive_law, estimate_after_hold, make_estimator
from blocks.transformer import make_transformer, zeta_after_hold
from graphs.topology import topology


def _weighted_graph():
    """Five followers, two pinned (weights 0.7 and 1.9), a cycle, weights that are not 1."""
    G = nx.DiGraph()
    G.add_edge("leader", "r1", weight=0.7)
    G.add_edge("leader", "r4", weight=1.9)
    for u, v, w in [("r1", "r2", 1.3), ("r2", "r3", 0.45), ("r3", "r2", 2.2), ("r4", "r3", 0.8),
                    ("r3", "r5", 1.1), ("r1", "r5", 0.35), ("r5", "r4", 0.6)]:
        G.add_edge(u, v, weight=w)
    return topology(G, "leader")


def _rows(M):
    M = M.tocsr()
    return [tuple(zip(M.indices[M.indptr[i]:M.indptr[i + 1]].tolist(),
                      M.data[M.indptr[i]:M.indptr[i + 1]].tolist())) for i in range(M.shape[0])]


def _by_definition(topo, m_x, heard_x, sr_x):
    """z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - heard_j), written from (13) and §14."""
    out = []
    for name in topo.followers:
        i = topo.index[name]
        z = topo.mu[i] * (m_x[i] - sr_x)
        for j, w in topo.neighbors[name]:
            z += w * (m_x[i] - heard_x[topo.index[j]])
        out.append(z)
    return np.array(out)


def test_delayed_consensus_error_is_the_definition_for_floats_and_arrays():
    topo = _weighted_graph()
    rng = np.random.default_rng(4)
    m_x, m_y, h_x, h_y = rng.normal(3.0, 2.0, (4, topo.n))
    sr_x, sr_y = 1.7, -0.6
    want_x, want_y = _by_definition(topo, m_x, h_x, sr_x), _by_definition(topo, m_y, h_y, sr_y)
    zx, zy = delayed_consensus_error(m_x, m_y, h_x, h_y, sr_x, sr_y, topo.M_sparse)
    np.testing.assert_allclose(zx, want_x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(zy, want_y, rtol=1e-13, atol=1e-13)
    fx, fy = delayed_consensus_error(m_x.tolist(), m_y.tolist(), h_x.tolist(), h_y.tolist(),
                                     sr_x, sr_y, _rows(topo.M_sparse))
    assert isinstance(fx, list)
    np.testing.assert_allclose(fx, want_x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(fy, want_y, rtol=1e-13, atol=1e-13)


def test_delayed_consensus_error_without_delay_is_consensus_error():
    topo = _weighted_graph()
    m_x, m_y = np.random.default_rng(5).normal(0.0, 4.0, (2, topo.n))
    z = consensus_error(m_x, m_y, 0.3, 2.1, topo.M_sparse)
    zd = delayed_consensus_error(m_x, m_y, m_x, m_y, 0.3, 2.1, topo.M_sparse)
    np.testing.assert_array_equal(zd[0], z[0])
    np.testing.assert_array_equal(zd[1], z[1])
    rows = _rows(topo.M_sparse)
    zf = delayed_consensus_error(m_x.tolist(), m_y.tolist(), m_x.tolist(), m_y.tolist(), 0.3, 2.1,
                                 rows)
    assert zf == consensus_error(m_x.tolist(), m_y.tolist(), 0.3, 2.1, rows)


def test_the_discrete_blocks_call_the_hold_updates():
    T = 0.037
    tf = make_transformer("transformer_r1", 0.35, 1.1, dt=T)
    assert tf.dynamics(0.0, [0.8], [1.0, -2.0, 0.4, -3.3])[0] == zeta_after_hold(0.8, -3.3, T)
    assert zeta_after_hold(0.8, -3.3, T) == pytest.approx(0.8 - 3.3 * T, rel=1e-15)
    est = make_estimator("estimator_r2", 2.5, dt=T)
    x, u = np.array([0.8, 1.2, -0.5, 0.25]), np.array([0.1, -0.2, 2.0, 0.5])
    rates = np.array(adaptive_law(2.0, 0.5, 0.1, -0.2, 2.5))
    np.testing.assert_array_equal(est.dynamics(0.0, x, u), estimate_after_hold(x, rates, T))
    np.testing.assert_allclose(estimate_after_hold(x, rates, T), x + T * rates, rtol=1e-15)


def test_controller_takes_its_row_of_l_plus_u_from_the_topology():
    topo = _weighted_graph()
    name = "r3"
    i = topo.index[name]
    nbrs = topo.neighbors[name]
    M = topo.M_sparse.toarray()
    row = [M[i, i]] + [M[i, topo.index[j]] for j, _ in nbrs]
    g = ControllerGains(2.0, 1.5, 0.8, float(topo.mu[i]), (1.0, -2.0), 0.25, 0.75, gamma=3.0)
    assert topo.lu_row(name) == tuple(row)  # the dense matrix's entries, read independently
    given = make_controller("controller_r3", g, nbrs, lu_row=topo.lu_row(name))
    u = np.random.default_rng(6).normal(0.0, 1.0, given.ninputs)
    doubled = make_controller("controller_r3", g, nbrs, lu_row=[2 * v for v in row])
    assert not np.allclose(doubled.output(0.0, [], u)[3:5], given.output(0.0, [], u)[3:5])
    with pytest.raises(ValueError, match="lu_row must have 3 entries"):
        make_controller("controller_r3", g, nbrs, lu_row=row[:2])
    with pytest.raises(ValueError, match="lu_row is required"):
        make_controller("controller_r3", g, nbrs)
