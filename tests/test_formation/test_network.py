"""A lossy radio in sampled time (docs/departures.md §23) through every engine.

- ``[network]`` at loss 0 is the run without it, bit for bit, in every kernel;
- the kernels (scalar, numpy, compiled) and the blocks diagram agree on a
  lossy run, with and without delay, with a range;
- what each robot used is recomputed from the run's own outputs by the
  definition (m_j sent at k - d arrives at k; the packet arriving at k is the
  one the chain of sample k decides; the hold), against the z the run reports;
- metrics.json's ``network`` object, the silence warning, the writer, sweeps;
- the paper's case at 50 Hz under loss, pinned.
"""

import math
import tomllib
import warnings

import numpy as np
import pytest

from blocks.network import loss_states
from formation.engines import build_system
from formation.metrics import RadioSilenceWarning
from formation.runner import run_scenario
from graphs.scenario import ScenarioError, default_scenario, parse_scenario
from graphs.sweep_file import expand_sweep, parse_sweep
from graphs.writer import scenario_toml

KERNELS = ("scalar", "numpy", "compiled")


def paper_doc(network=None, delay=0, t_final=100.0):
    """The paper's data at 50 Hz with normalized adaptation (benchmarks/run.py PAPER_SAMPLED)."""
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0, "adaptation": "normalized", "delay_samples": delay}
    doc["simulation"]["t_final"] = t_final
    for r in doc["robots"]:
        r["max_wheel_speed"] = 20.0
    if network is not None:
        doc["network"] = network
    return doc


def four_doc(network=None, delay=0):
    """Four robots, six robot-to-robot edges with weights (r3 and r4 hear two neighbours)."""
    doc = paper_doc(network, delay, t_final=20.0)
    r2 = doc["robots"][1]
    extra = [dict(r2, name="r3", pose=[0.0, -1.5, 0.3], offset=[-3.0, -5.0]),
             dict(r2, name="r4", pose=[-1.0, 0.5, -0.4], offset=[-6.0, 0.0])]
    doc["robots"] = doc["robots"] + extra
    doc["graph"]["edges"] = [["leader", "r1", 1.0], ["r1", "r2", 1.0], ["r1", "r3", 0.5],
                             ["r2", "r3", 1.5], ["r2", "r4", 1.0], ["r3", "r4", 2.0],
                             ["r4", "r2", 0.7]]
    return doc


def scenario(doc):
    return parse_scenario(doc, source="test_network")


def run(doc, engine="fused", kernel="scalar", n=600):
    kw = {} if engine == "blocks" else {"kernel": kernel}
    return build_system(engine, scenario=scenario(doc), **kw).run(n)


LOSSY = {"loss": 0.4, "burst": 3.0, "seed": 5}


# ------------------------------------------------------------------ loss 0


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("make", [paper_doc, four_doc])
def test_loss_zero_is_the_run_without_network_bit_for_bit(make, delay, kernel):
    X0, Y0, f0 = run(make(None, delay), kernel=kernel)
    X1, Y1, f1 = run(make({"loss": 0.0, "seed": 9}, delay), kernel=kernel)
    assert np.array_equal(X0, X1) and np.array_equal(Y0, Y1, equal_nan=True) and f0 == f1


def test_loss_zero_blocks_engine_is_the_run_without_network():
    X0, Y0, _ = run(four_doc(None, 1), "blocks", n=200)
    X1, Y1, _ = run(four_doc({"loss": 0.0}, 1), "blocks", n=200)
    assert np.array_equal(Y0, Y1, equal_nan=True)  # X1 has the radio blocks' states too
    assert np.array_equal(X0, X1[:X0.shape[0]])


# --------------------------------------------------------------- the engines agree


@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("net", [LOSSY, {"loss": 0.2, "range": 6.5, "seed": 2}])
def test_kernels_and_blocks_agree_on_a_lossy_run(delay, net):
    doc = four_doc(net, delay)
    Xs, Ys, _ = run(doc, kernel="scalar")
    X0, _, _ = run(four_doc(None, delay), kernel="scalar")
    assert np.abs(Xs - X0).max() > 1e-3  # the radio changed the run
    for kernel in ("numpy", "compiled"):
        Xk, Yk, _ = run(doc, kernel=kernel)
        assert np.allclose(Xk, Xs, rtol=0, atol=1e-11), kernel
    Xb, Yb, _ = run(doc, "blocks")
    assert np.allclose(Xb[:Xs.shape[0]], Xs, rtol=0, atol=1e-9)
    assert np.allclose(Yb, Ys, rtol=0, atol=1e-7)


def test_a_sweep_over_loss_runs_the_same_compiled_kernel():
    a = build_system("fused", scenario=scenario(four_doc(LOSSY)), kernel="compiled")
    b = build_system("fused", scenario=scenario(four_doc({"loss": 0.1, "range": 3.0})),
                     kernel="compiled")
    assert a.sample_kernel.source == b.sample_kernel.source
    assert np.array_equal(a.sample_kernel.inp[-8:], b.sample_kernel.inp[-8:])


# ------------------------------------------------- what each robot used, by definition


@pytest.mark.parametrize("delay", [0, 3])
def test_z_is_the_definition_on_the_runs_own_m(delay):
    """m_j(k - d) arrives at k (m_j(0) before); received = delivered(k) ? arrived : last;
    z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - received_ij), a loss decided at arrival."""
    net = {"loss": 0.5, "burst": 4.0, "range": 7.0, "seed": 1}
    doc = four_doc(net, delay)
    sc = scenario(doc)
    eng = build_system("fused", scenario=sc, kernel="scalar")
    K = 500
    X, Y, _ = eng.run(K)
    lab = list(eng.output_labels)
    names = ["r1", "r2", "r3", "r4"]
    row = {n: lab.index(n) for n in lab}
    m = np.array([[Y[row[f"{r}_m_{c}"]] for r in names] for c in "xy"])  # (2, N, K)
    px = np.array([Y[row[f"{r}_x"]] for r in names])
    py = np.array([Y[row[f"{r}_y"]] for r in names])
    sr = np.array([Y[row["ref_sr_x"]], Y[row["ref_sr_y"]]])
    w = {(v, u): wt for u, v, wt in doc["graph"]["edges"]}  # receiver, sender
    mu = {r: w.get((r, "leader"), 0.0) for r in names}
    # the radio's edges: by receiver, then sender, in the robots' order
    edges = sorted(((names.index(v), names.index(u)) for (v, u) in w if u != "leader"))
    bad = loss_states(1, 0.5, 4.0, K, len(edges))
    last = {}
    for k in range(K):
        for c in range(2):
            z = np.array([mu[r] * (m[c, i, k] - sr[c, k]) for i, r in enumerate(names)])
            for e, (i, j) in enumerate(edges):
                arrived = m[c, j, max(k - delay, 0)]
                near = math.hypot(px[i, k] - px[j, k], py[i, k] - py[j, k]) <= 7.0
                ok = k == 0 or (near and not bad[k, e])
                if ok:
                    last[e, c] = arrived
                z[i] += w[names[i], names[j]] * (m[c, i, k] - last[e, c])
            got = Y[[row[f"{r}_z_{'xy'[c]}"] for r in names], k]
            assert np.allclose(got, z, rtol=0, atol=1e-9), (k, c)
    assert bad[1:].any()


# ------------------------------------------------------------- metrics and warnings


def test_metrics_network_object_is_the_same_from_both_engines():
    doc = four_doc({"loss": 0.3, "burst": 4.0, "range": 7.0, "seed": 3})
    doc["simulation"]["t_final"] = 8.0
    docs = {}
    for engine in ("fused", "blocks"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RadioSilenceWarning)
            docs[engine] = run_scenario(scenario(doc), engine).metrics["network"]
    net = docs["fused"]
    assert net == docs["blocks"]
    assert net["packets_sent"] == 400 * 6  # samples 1..400 of 8 s at 50 Hz, six edges
    assert net["packets_lost"] > 0 and net["robots"]["r1"] is None
    assert set(net["robots"]) == {"r1", "r2", "r3", "r4"}
    assert 0 < net["robots"]["r3"]["received_fraction"] < 1


def test_a_long_silence_is_warned_about():
    doc = paper_doc({"loss": 0.6, "burst": 60.0, "seed": 3}, t_final=30.0)
    with pytest.warns(RadioSilenceWarning, match="robot r2 heard none"):
        m = run_scenario(scenario(doc), "fused").metrics
    assert m["network"]["silent"] == ["r2"]
    assert m["network"]["robots"]["r2"]["longest_silence_seconds"] >= 2.0


def test_no_network_no_network_object():
    doc = paper_doc(t_final=1.0)
    assert "network" not in run_scenario(scenario(doc), "fused").metrics


# ------------------------------------------------------------- writer, sweeps, refusals


def test_writer_round_trips_network():
    for net in ({"loss": 0.3, "burst": 4.0, "range": 8.0, "seed": 3}, {"loss": 0.0}):
        sc = scenario(paper_doc(net))
        back = parse_scenario(tomllib.loads(scenario_toml(sc)), source=sc.source)
        assert back == sc and back.network.present


def test_sweeps_vary_network_loss():
    text = ('base = "default"\n[set]\n"control.rate" = 50.0\n"simulation.t_final" = 1.0\n'
            '[grid]\n"network.loss" = [0.0, 0.3]\n"network.burst" = [2.0, 4.0]\n')
    runs = expand_sweep(parse_sweep(text, source="s.toml"))
    assert [(r.scenario.network.loss, r.scenario.network.burst) for r in runs] == \
        [(0.0, 2.0), (0.0, 4.0), (0.3, 2.0), (0.3, 4.0)]
    with pytest.raises(ScenarioError, match="network.loss"):
        parse_sweep(text.replace("0.3]", "1.3]"), source="s.toml")


# ------------------------------------------------------------- the measurement


#: r2's late formation errors (m) in the paper's case at 50 Hz, normalized adaptation, wheel
#: limit 20 rad/s, 100 s, radio seed 3: (loss, burst) -> (rms, max) of |s - s_r + q| over the
#: second half. Only r2 hears anyone (r1; r1 hears only the leader, whose broadcast is never
#: lost: its error stays 0.100205 m throughout). burst None is independent loss (B = 1/(1-p));
#: loss 0.6 with burst 1 does not exist (B >= p/(1-p) = 1.5), so 1.5 stands in for it. The
#: tolerance, 1e-5 m, is rounding across platforms: the run is seeded (another seed moves the
#: max by up to 0.07 m, the rms by up to 0.03 m).
PAPER_LATE = {(0.0, None): (0.511221, 0.666009), (0.3, None): (0.522245, 0.682508),
              (0.3, 1.0): (0.518612, 0.675636), (0.3, 4.0): (0.553560, 0.867010),
              (0.6, None): (0.557310, 0.849147), (0.6, 1.5): (0.530905, 0.695436),
              (0.6, 4.0): (0.597018, 1.005074)}


@pytest.fixture(scope="module")
def paper_late():
    out = {}
    for (loss, burst) in PAPER_LATE:
        net = {"loss": loss, "seed": 3, **({} if burst is None else {"burst": burst})}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RadioSilenceWarning)
            m = run_scenario(scenario(paper_doc(net)), "fused").metrics
        r1, r2 = m["robots"]["r1"], m["robots"]["r2"]
        out[loss, burst] = (r2["rms_error_second_half"], r2["max_error_second_half"],
                            r1["max_error_second_half"])
    return out


def test_paper_late_error_under_loss(paper_late):
    for key, (rms, mx) in PAPER_LATE.items():
        got = paper_late[key]
        assert got[0] == pytest.approx(rms, abs=1e-5) and got[1] == pytest.approx(mx, abs=1e-5), key
        assert got[2] == pytest.approx(0.100205, abs=1e-6)  # r1: the leader's broadcast only
    rms = {k: v[0] for k, v in paper_late.items()}
    for p, short in ((0.3, 1.0), (0.6, 1.5)):  # longer loss runs cost more, at the same loss
        assert rms[0.0, None] < rms[p, short] < rms[p, None] < rms[p, 4.0]


def test_another_plants_plain_link_is_put_behind_the_radio():
    """formation.irsim steps controller_step with a plain Link: the radio still applies."""
    from formation.engines.sampled import Link

    eng = build_system("fused", scenario=scenario(four_doc(LOSSY, 2)), kernel="numpy")
    X1, _, _ = eng.run(300)
    X, link, xs = eng.x0.copy(), Link(eng.delay), []
    for k in range(300):
        xs.append(X)
        X = eng.advance(X, eng.controller_step(k, X, link), eng.period)
    assert np.array_equal(np.column_stack(xs + [X]), X1)


def test_cli_warns_of_a_silent_robot_in_one_line(tmp_path, capsys):
    from formation.cli import main
    from graphs.writer import dumps

    path = tmp_path / "radio.toml"
    path.write_text(dumps(paper_doc({"loss": 0.6, "burst": 60.0, "seed": 3}, t_final=30.0)))
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", "--no-plots",
                 "--engine", "fused"])
    err = capsys.readouterr().err
    assert code == 0
    assert err == ("formation-sim: warning: radio: robot r2 heard none of its neighbours for "
                   f"{_longest(tmp_path / 'out'):.6g} s (docs/departures.md §23)\n")


def _longest(out):
    import json

    return json.loads((out / "metrics.json").read_text())["network"]["robots"]["r2"][
        "longest_silence_seconds"]


def test_sweep_rows_carry_the_radio():
    from formation.sweep import NETWORK_COLUMNS, result_row

    sc = scenario(paper_doc({"loss": 0.3, "burst": 4.0, "seed": 3}, t_final=4.0))
    m = run_scenario(sc, "fused").metrics
    row = result_row(m, sc)
    assert [row[f"network.{k}"] for k in NETWORK_COLUMNS] == [m["network"][k] for k in
                                                             NETWORK_COLUMNS]
    plain = default_scenario().with_simulation(t_final=0.5, output_step=0.25)
    assert not any(k.startswith("network.") for k in result_row(run_scenario(plain).metrics,
                                                                plain))
