"""A lossy radio with the safety filter (docs/departures.md §23): the packet of edge i <- j
carries s_bar_j with m_j, and the filter's pair row of robot i with its neighbour j uses the
s_bar_j it last received on that edge; a robot that is not a neighbour is known as without
a radio.

- ``[network]`` at loss 0 with the CBF is the run without it, bit for bit (fused, blocks;
  with and without delay);
- the fused engine and the block diagram agree on a lossy CBF run (delay, range);
- what the filter was given, sample by sample, recomputed here from the run's own outputs
  (s_bar_j sent at k - d arrives at k; the chain of sample k decides; the hold), and each
  pair row against its formula written out here with that held value;
- the five-robot exchange under loss: no collision with the filter, one without it;
- another plant's plain link is put behind the radio with the filter too.
"""

import math
import warnings

import numpy as np
import pytest

from blocks.network import loss_states
from formation.engines import build_system
from formation.engines.barriers import BarrierGeometry
from formation.metrics import RadioSilenceWarning, collisions
from formation.runner import run_scenario
from formation.simulate import simulate
from graphs.scenario import load_scenario, parse_scenario

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"
NAMES = ["r1", "r2", "r3", "r4", "r5"]
LOSSY = {"loss": 0.5, "burst": 5.0, "seed": 3}


def swap_doc(network=None, delay=0, t_final=8.0, avoidance="cbf"):
    """examples/swap_places.toml: five robots cross the pentagon (ring graph r1 -> r2 -> ...
    -> r5 -> r1, everyone pinned), the filter's pair rows meet neighbours and others."""
    doc = load_scenario(EXAMPLES / "swap_places.toml").to_document()
    doc["simulation"]["t_final"] = t_final
    doc["control"] = dict(doc["control"], delay_samples=delay)
    doc["safety"] = dict(doc["safety"], avoidance=avoidance)
    if network is not None:
        doc["network"] = network
    return doc


def scenario(doc):
    return parse_scenario(doc, source="test_network_cbf")


def run(doc, engine="fused", n=400):
    return build_system(engine, scenario=scenario(doc)).run(n)


# ------------------------------------------------------------------ loss 0


def test_the_cbf_with_network_is_accepted():
    sc = scenario(swap_doc(LOSSY))
    assert sc.safety.cbf and sc.network.present and sc.network.loss == 0.5


@pytest.mark.parametrize("delay", [0, 2])
def test_loss_zero_with_the_cbf_is_the_run_without_network_bit_for_bit(delay):
    X0, Y0, f0 = run(swap_doc(None, delay))
    X1, Y1, f1 = run(swap_doc({"loss": 0.0, "seed": 9}, delay))
    assert np.array_equal(X0, X1) and np.array_equal(Y0, Y1, equal_nan=True) and f0 == f1
    assert np.abs(np.diff(X0, axis=1)).max() > 0  # it moved


def test_loss_zero_with_the_cbf_blocks_engine_is_the_run_without_network():
    X0, Y0, _ = run(swap_doc(None, 1), "blocks", n=120)
    X1, Y1, _ = run(swap_doc({"loss": 0.0}, 1), "blocks", n=120)
    assert np.array_equal(Y0, Y1, equal_nan=True)  # X1 has the radio blocks' states too
    assert np.array_equal(X0, X1[:X0.shape[0]])


# --------------------------------------------------------------- the engines agree


@pytest.mark.parametrize("delay,net", [(0, LOSSY), (2, {"loss": 0.4, "range": 4.5, "seed": 2})])
def test_fused_and_blocks_agree_on_a_lossy_cbf_run(delay, net):
    doc = swap_doc(net, delay)
    Xf, Yf, _ = run(doc, n=300)
    X0, _, _ = run(swap_doc(None, delay), n=300)
    assert np.abs(Xf - X0).max() > 1e-2  # the radio changed the run
    Xb, Yb, _ = run(doc, "blocks", n=300)
    assert np.allclose(Xb[:Xf.shape[0]], Xf, rtol=0, atol=1e-9)
    assert np.allclose(Yb, Yf, rtol=0, atol=1e-7)


# ------------------------------------------------- what the filter used, by definition


@pytest.fixture
def rows_calls(monkeypatch):
    """Every BarrierGeometry.rows call of a run: its arguments and its rows."""
    calls = []
    rows = BarrierGeometry.rows

    def recording(self, sx, sy, hx, hy, nu_x=None, nu_y=None, received=None):
        out = rows(self, sx, sy, hx, hy, nu_x, nu_y, received)
        calls.append({"geo": self, "s": (np.array(sx), np.array(sy)),
                      "heard": (np.array(hx), np.array(hy)), "nu": (np.array(nu_x),
                                                                    np.array(nu_y)),
                      "received": None if received is None else
                      tuple(np.array(v) for v in received), "rows": out})
        return out

    monkeypatch.setattr(BarrierGeometry, "rows", recording)
    return calls


def _has_row(ax, ay, b, a_x, a_y, b_):
    return bool(np.any((np.abs(ax - a_x) < 1e-12) & (np.abs(ay - a_y) < 1e-12)
                       & (np.abs(b - b_) < 1e-12)))


@pytest.mark.parametrize("delay", [0, 2])
def test_pair_rows_use_the_s_bar_last_received_on_the_edge(rows_calls, delay):
    """s_bar_j(k - d) arrives at k (s_bar_j(0) before); received = delivered(k) ? arrived :
    last, the chain of sample k deciding; the pair row of i with neighbour j is
    a = (s_bar_i - received)/|.|, b = -(alpha/2)(|.| - pad_i - pad_j), and with a
    non-neighbour the value heard (not lost)."""
    doc = swap_doc(LOSSY, delay)
    sc = scenario(doc)
    eng = build_system("fused", scenario=sc)
    K = 300
    _, Y, _ = eng.run(K)
    assert len(rows_calls) == K  # one filter per sample (no moving obstacle)
    lab = {n: i for i, n in enumerate(eng.output_labels)}
    sbar = np.array([[Y[lab[f"{r}_s{c}"]] for r in NAMES] for c in "xy"])  # (2, N, K)
    pad = {r.name: r.body_radius + math.sqrt(2) * r.omega1 for r in sc.robots}
    alpha = sc.safety.alpha
    # the radio's edges: by receiver, then sender (the ring: r1 <- r5, r2 <- r1, ...)
    edges = sorted((NAMES.index(v), NAMES.index(u)) for u, v, *_ in doc["graph"]["edges"]
                   if u != "leader")
    assert edges == [(0, 4), (1, 0), (2, 1), (3, 2), (4, 3)]
    bad = loss_states(3, 0.5, 5.0, K, len(edges))
    last = {}
    stale_rows = 0
    for k, call in enumerate(rows_calls):
        sx, sy = call["s"]
        np.testing.assert_array_equal(sx, sbar[0, :, k])
        arrived = sbar[:, :, max(k - delay, 0)]  # the heard s_bar of every sender
        np.testing.assert_array_equal(call["heard"][0], arrived[0])
        recv, send, ex, ey = call["received"]
        assert recv.tolist() == [i for i, _ in edges] and send.tolist() == [j for _, j in edges]
        ax, ay, b, _ = call["rows"]
        speed = np.hypot(*call["nu"])
        radius = 2.0 * (2.0 * speed / alpha) + 2.0 * max(pad.values())
        for e, (i, j) in enumerate(edges):
            if k == 0 or not bad[k, e]:
                last[e] = arrived[:, j].copy()
            assert (ex[e], ey[e]) == (last[e][0], last[e][1]), (k, e)
            dx, dy = sx[i] - last[e][0], sy[i] - last[e][1]
            d = math.hypot(dx, dy)
            if d > radius[i]:
                continue
            want = (dx / d, dy / d, -0.5 * alpha * (d - pad[NAMES[i]] - pad[NAMES[j]]))
            assert _has_row(ax[i], ay[i], b[i], *want), (k, i, j)
            cx, cy = sx[i] - arrived[0, j], sy[i] - arrived[1, j]
            if math.hypot(cx - dx, cy - dy) > 1e-3:  # a stale value: not the current one
                c = math.hypot(cx, cy)
                assert not _has_row(ax[i], ay[i], b[i], cx / c, cy / c,
                                    -0.5 * alpha * (c - pad[NAMES[i]] - pad[NAMES[j]]))
                stale_rows += 1
        for i in range(5):  # the others: as heard, whatever the radio does
            for j in range(5):
                if j == i or (i, j) in edges:
                    continue
                dx, dy = sx[i] - arrived[0, j], sy[i] - arrived[1, j]
                d = math.hypot(dx, dy)
                if d <= radius[i]:
                    want = (dx / d, dy / d, -0.5 * alpha * (d - pad[NAMES[i]] - pad[NAMES[j]]))
                    assert _has_row(ax[i], ay[i], b[i], *want), (k, i, j)
    assert stale_rows > 20  # the test saw many rows with a held, stale s_bar_j


# ------------------------------------------------------------------ safety


def test_the_exchange_under_loss_keeps_every_pair_apart_with_the_filter():
    """The radio at loss 0.5 (mean runs of 5 samples): with the filter no collision and the
    formation forms; without avoidance the same radio lets r1 and r2 collide."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RadioSilenceWarning)
        safe = run_scenario(scenario(swap_doc(LOSSY, t_final=30.0)), "fused").metrics
        bare = simulate(build_system("fused", scenario=scenario(
            swap_doc(LOSSY, avoidance="field"))), raise_on_fault=False)
    assert safe["collisions"] == [] and safe["deadlocks"] == []
    # docs/departures.md §23's table (0.342 m, 0.100 m without the radio)
    assert min(r["min_gap_to_other_robots"] for r in safe["robots"].values()) == \
        pytest.approx(0.292108, abs=1e-5)
    assert max(r["max_error_second_half"] for r in safe["robots"].values()) == \
        pytest.approx(0.225620, abs=1e-5)
    assert safe["network"]["packets_lost"] > 0
    bad = collisions(bare.response, scenario(swap_doc(LOSSY, avoidance="field")))
    assert ("r1", "r2") in {(c["robot"], c["with"]) for c in bad}


def test_long_loss_runs_can_defeat_the_reciprocal_rows_and_the_collision_is_reported():
    """docs/departures.md §23: at loss 0.9 with mean runs of 100 samples (2 s) r3 last heard
    r2 at t = 0.46 s; its row is computed against where r2 was then (r2, which does not hear
    r3, does its half against r3's current s_bar), and the two touch at 1.15 s: reported as
    a collision, with the radio's silence warning."""
    with pytest.warns(RadioSilenceWarning):
        m = run_scenario(scenario(swap_doc({"loss": 0.9, "burst": 100.0, "seed": 2})),
                         "fused").metrics
    assert [(c["robot"], c["with"]) for c in m["collisions"]] == [("r2", "r3")]
    assert m["collisions"][0]["t"] == pytest.approx(1.15, abs=1e-9)
    lost = loss_states(2, 0.9, 100.0, 58, 5)[:, 2]  # edge 2 is r3 <- r2 (receiver order)
    assert max(k for k in range(58) if k == 0 or not lost[k]) == 23  # t = 0.46 s


def test_another_plants_plain_link_is_put_behind_the_radio_with_the_filter():
    from formation.engines.sampled import Link

    eng = build_system("fused", scenario=scenario(swap_doc(LOSSY, 2)))
    X1, _, _ = eng.run(200)
    X, link, xs = eng.x0.copy(), Link(eng.delay), []
    for k in range(200):
        xs.append(X)
        X = eng.advance(X, eng.controller_step(k, X, link), eng.period)
    assert np.array_equal(np.column_stack(xs + [X]), X1)
