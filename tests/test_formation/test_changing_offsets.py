"""Offsets that change (docs/departures.md §21) along whole runs: (14), the engines, the outputs.

- (14) along a run whose offsets change (an expression in t for r2, a reshape of r1) among
  a moving obstacle, by central finite differences of e_i (the helpers of
  test_closed_loop_math): q_dot_i and sum_k J_k c_dot_k add in the law; the same run with
  q_dot dropped from the law (a test-only construction) misses (14) by about |q_dot|;
- e and m against their definitions with q(t) evaluated here, independently;
- fused vs blocks, continuous and sampled, with the field and with the CBF; the float
  kernels take changing offsets (test_changing_offsets_kernels checks them against numpy),
  constant offsets on the kernels of before, to the bit;
- the formation error of metrics, figures, the animation's slots and the bag's
  ``/formation/error`` with the offset of that time;
- a run folder's scenario.toml runs again; a sweep over ``reshape[0].t``.
"""

import copy
import math
import warnings

import numpy as np
import pytest

import formation.engines.fused as fused_module
from formation.cli import main
from formation.engines import build_system
from formation.metrics import formation_errors, offset_paths, run_metrics
from formation.run_folder import read_run
from formation.simulate import simulate
from graphs.lemma1 import Lemma1Warning
from graphs.scenario import ScenarioError, parse_scenario
from graphs.sweep_file import expand_sweep, parse_sweep
from graphs.writer import write_scenario

from test_closed_loop_math import (STEP, TIGHT, Run, check_error_dynamics,
                                   error_dynamics_miss)
from test_moving_obstacles import moving_cycle3_doc

R2 = ("3*cos(0.25*t)", "-5 + 2*sin(0.25*t)")  # r2 turns about its old slot at 0.5 m/s
R1_TO, R1_AT, R1_FOR = (1.0, 4.5), 1.5, 3.0  # r1 moves 1.8 m over [1.5, 4.5] s


def q_here(t):
    """Every robot's offset over times t, written here from the scenario's numbers (§21)."""
    t = np.asarray(t, dtype=float)
    s = np.clip((t - R1_AT) / R1_FOR, 0.0, 1.0)
    sig = 10 * s**3 - 15 * s**4 + 6 * s**5
    q1 = [2.0 + (R1_TO[0] - 2.0) * sig, 3.0 + (R1_TO[1] - 3.0) * sig]
    q2 = [3 * np.cos(0.25 * t), -5 + 2 * np.sin(0.25 * t)]
    q3 = [np.full_like(t, 2.0), np.full_like(t, -1.0)]
    return {"r1": q1, "r2": q2, "r3": q3}


def changing_doc():
    doc = moving_cycle3_doc()
    doc["robots"][1]["offset"] = list(R2)
    doc["reshape"] = [{"t": R1_AT, "duration": R1_FOR, "offsets": {"r1": list(R1_TO)}}]
    return doc


def _scenario(doc, source="offsets"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        return parse_scenario(doc, source=source)


def _build(engine, sc, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        return build_system(engine, None, sc, **kw)


@pytest.fixture(scope="module")
def changing():
    sys = _build("fused", _scenario(changing_doc()))
    res = simulate(sys, 9.0, output_step=STEP, **TIGHT)
    assert res.complete
    return Run(sys, res, res.rtol, res.atol)


# ---------------------------------------------------------------- the scenario

def test_the_scenario_holds_the_expressions_and_the_reshape():
    sc = _scenario(changing_doc())
    assert [str(f) for f in sc.robot("r2").offset] == list(R2) and sc.robot("r2").offset_moves
    assert sc.robot("r1").offset == (2.0, 3.0) and not sc.robot("r1").offset_moves
    assert sc.changing_offsets and len(sc.reshapes) == 1
    rs = sc.reshapes[0]
    assert (rs.t, rs.duration, rs.offsets) == (R1_AT, R1_FOR, (("r1", R1_TO),))
    again = parse_scenario(sc.to_document(), source=sc.source)
    assert again == sc  # expressions compare by their text
    assert not _scenario(moving_cycle3_doc()).changing_offsets


def test_offsets_are_q_of_t():
    sc = _scenario(changing_doc())
    t = np.linspace(0.0, 9.0, 91)
    qx, qy = offset_paths(sc, t)
    mine = q_here(t)
    for i, r in enumerate(sc.robots):
        np.testing.assert_allclose(np.broadcast_to(qx[i], t.shape), mine[r.name][0], atol=1e-14)
        np.testing.assert_allclose(np.broadcast_to(qy[i], t.shape), mine[r.name][1], atol=1e-14)
    assert qx[2] == 2.0 and qy[2] == -1.0  # a constant offset stays its two numbers


# ---------------------------------------------------------------- (14) along a run

def test_error_dynamics_14_with_changing_offsets_and_a_moving_obstacle(changing):
    run = changing
    E = np.hypot(run["r3_Ex"], run["r3_Ey"])
    assert E.max() > 0.01 and np.all(run["r3_inside"] == 0)  # the moving field acts too
    worst = check_error_dynamics(run)
    assert max(res for res, _ in worst) < 1e-5


def test_without_q_dot_14_fails(monkeypatch):
    """The test-only construction: the law without q_dot (the drift of the field alone).
    Then d e_2/dt misses -k1 P z_2 by about |q_dot_2| = 0.5 m/s."""
    monkeypatch.setattr(fused_module, "known_rate", lambda offset_rate, field_rate: field_rate)
    sys = _build("fused", _scenario(changing_doc()), kernel="numpy")  # the patched call
    assert error_dynamics_miss(sys, "r2", "x") > 0.2


def test_e_and_m_carry_q_of_t(changing):
    """m = s_bar + q(t) - E and e = m - s_hat_r, with q(t) computed in this file."""
    run = changing
    topo = run.sys.formation.topology
    q = q_here(run.t)
    for spec in run.sc.robots:
        n = spec.name
        for k, ax in enumerate("xy"):
            m = run[f"{n}_s{ax}"] + q[n][k] - run[f"{n}_E{ax}"]
            np.testing.assert_allclose(run[f"{n}_m_{ax}"], m, rtol=1e-13, atol=1e-12)
            if topo.mu[topo.index[n]] > 0:
                s_hat = run[f"ref_sr_{ax}"]
            else:
                s_hat = run[f"ref_rho_{ax}"] * run[f"{n}_a_hat_{ax}"] + run[f"{n}_d_hat_{ax}"]
            np.testing.assert_allclose(run[f"{n}_e_{ax}"], m - s_hat, rtol=1e-12, atol=1e-11)


def test_metrics_judge_the_offset_of_that_time(changing):
    run = changing
    m = run_metrics(run.res, run.sc)
    q = q_here(run.t)
    for n in ("r1", "r2", "r3"):
        e = np.hypot(run[f"{n}_x"] - run["ref_sr_x"] + q[n][0], run[f"{n}_y"] - run["ref_sr_y"]
                     + q[n][1])
        assert m["robots"][n]["final_error"] == pytest.approx(e[-1], rel=1e-12)
        assert m["robots"][n]["max_error_second_half"] == pytest.approx(
            e[run.t >= 4.5].max(), rel=1e-12)
    # with the constant offsets of t = 0 instead, r2's error would be metres off: not vacuous
    fixed = np.hypot(run["r2_x"] - run["ref_sr_x"] + 3.0, run["r2_y"] - run["ref_sr_y"] - 5.0)
    assert fixed[-1] > 1.0 > m["robots"]["r2"]["final_error"]


# ---------------------------------------------------------------- the engines

def test_continuous_fused_equals_blocks_with_field_and_cbf():
    doc = changing_doc()
    doc["safety"] = {"avoidance": "field+cbf", "alpha": 5.0}
    doc["simulation"]["t_final"] = 5.0
    sc = _scenario(doc)
    fz, bl = _build("fused", sc), _build("blocks", sc)
    assert fz.kernel == "numpy"
    x = fz.x0.copy()
    for t in (0.0, 2.7, 4.1):
        np.testing.assert_allclose(fz.rhs(t, x), bl.rhs(t, x), rtol=1e-11, atol=1e-11)
    rf = simulate(fz, 5.0, output_step=0.05)
    rb = simulate(bl, 5.0, output_step=0.05)
    for n in ("r1", "r2", "r3"):
        for s in ("x", "y", "theta", "m_x", "e_y"):
            np.testing.assert_allclose(rf.signal(f"{n}_{s}"), rb.signal(f"{n}_{s}"), atol=1e-5)


@pytest.mark.parametrize("avoidance", ["field", "cbf", "field, radio"])
def test_sampled_fused_equals_blocks(avoidance):
    doc = changing_doc()
    doc["control"] = {"rate": 50.0, "delay_samples": 1}
    doc["safety"] = {"avoidance": avoidance.split(",")[0], "alpha": 10.0}
    if "radio" in avoidance:  # m_j with q_j(t) through a lossy radio (§23)
        doc["network"] = {"loss": 0.3, "burst": 2.0, "seed": 3}
    sc = _scenario(doc)
    fz, bl = _build("fused", sc), _build("blocks", sc)
    # without the CBF "auto" runs a float kernel (the offsets are a time signal), with it numpy
    assert fz.floats == (avoidance != "cbf") and (fz.kernel == "numpy") == (avoidance == "cbf")
    rf, rb = simulate(fz, 4.0), simulate(bl, 4.0)
    assert rf.complete and rb.complete
    for n in ("r1", "r2", "r3"):
        for s in ("x", "y", "theta", "w_r", "e_x", "m_y"):
            np.testing.assert_allclose(rf.signal(f"{n}_{s}"), rb.signal(f"{n}_{s}"), rtol=1e-9,
                                       atol=1e-9)


@pytest.mark.parametrize("kernel", ["scalar", "compiled"])
@pytest.mark.parametrize("rate", [None, 50.0])
def test_float_kernels_take_changing_offsets(kernel, rate):
    """Once refused, now run: asked for by name, the float kernels take q_i(t) as a time
    signal and give the numpy kernel's numbers (still world: the offsets alone)."""
    if kernel == "compiled":
        pytest.importorskip("numba")
    doc = changing_doc()
    del doc["obstacles"]
    if rate:
        doc["control"] = {"rate": rate}
    sc = _scenario(doc)
    fz, fv = _build("fused", sc, kernel=kernel), _build("fused", sc, kernel="numpy")
    assert fz.kernel == kernel and [s.name for s in fz.layout.time_signals] == ["offsets"]
    if rate:
        (Xk, Yk, fk), (Xv, Yv, fv_) = fz.run(150), fv.run(150)
        assert fk is None and fv_ is None
        np.testing.assert_allclose(Xk, Xv, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Yk, Yv, rtol=1e-12, atol=1e-12 * np.abs(Yv).max())
    else:
        x = fv.x0 + 0.1 * np.sin(np.arange(fv.nstates))
        for t in (0.7, 2.5, 6.0):  # before, during and after r1's reshape; r2 turns
            f = fv.rhs(t, x)
            np.testing.assert_allclose(fz.rhs(t, x), f, rtol=1e-12, atol=1e-12 * np.abs(f).max())


def test_constant_offsets_keep_todays_kernels_and_numbers():
    """Offsets written as constant expressions ("2", "3") take the time-signal path; its
    right-hand side is the constant offsets' one, to the bit, kernel for kernel."""
    const = copy.deepcopy(moving_cycle3_doc())
    del const["obstacles"]  # still world
    sc = _scenario(const)
    auto = _build("fused", sc)
    assert auto.kernel in ("compiled", "scalar") and auto.layout.offsets is None
    assert auto.layout.time_signals == ()
    as_text = copy.deepcopy(const)
    for r in as_text["robots"]:
        r["offset"] = [repr(v) for v in r["offset"]]
    same = copy.deepcopy(const)
    same["reshape"] = [{"t": 1.0, "duration": 2.0, "offsets": {"r2": [3.0, -5.0]}}]
    for kernel in ("numpy", "scalar") + (("compiled",) if auto.kernel == "compiled" else ()):
        ref = _build("fused", sc, kernel=kernel)
        for other in (as_text, same):
            fz = _build("fused", _scenario(other), kernel=kernel)
            assert fz.kernel == kernel and fz.layout.offsets is not None
            for t in (0.0, 1.6, 4.0):
                x = ref.x0 + 0.1 * np.sin(np.arange(ref.nstates) + t)
                np.testing.assert_array_equal(fz.rhs(t, x), ref.rhs(t, x))


# ---------------------------------------------------------------- the outputs

@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A 50 Hz run of the changing scenario (no obstacle) through the CLI, with its bag."""
    pytest.importorskip("rosbags")
    tmp = tmp_path_factory.mktemp("offsets")
    doc = changing_doc()
    doc["control"] = {"rate": 50.0}
    doc["simulation"]["t_final"] = 6.0
    del doc["obstacles"]  # at 50 Hz the field's fold catches r3 at 5.4 s (§14 on the field)
    path = tmp / "changing.toml"
    write_scenario(_scenario(doc), path)
    out = tmp / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        assert main(["run", str(path), "--out", str(out), "--quiet", "--bag"]) == 0
    return out


def test_a_run_folder_runs_again(folder, tmp_path):
    text = (folder / "scenario.toml").read_text()
    assert "[[reshape]]" in text and R2[0] in text
    again = tmp_path / "again"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        assert main(["run", str(folder / "scenario.toml"), "--out", str(again), "--quiet",
                     "--no-plots"]) == 0
    assert (again / "trajectory.csv").read_text() == (folder / "trajectory.csv").read_text()


def test_the_bag_and_the_animation_follow_q_of_t(folder):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from formation.animate import Scene

    run = read_run(folder)
    t = run.time
    q = q_here(t)
    srx, sry = run.column("leader", "x"), run.column("leader", "y")
    errors, targets = [], {}
    with open(folder / "rosbag2" / "rosbag2.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic == "/formation/error":
                errors.append(list(msg.data))
            elif channel.topic == "/r1/target":
                targets.setdefault("r1", []).append((msg.pose.position.x, msg.pose.position.y))
    errors, names = np.array(errors), [r.name for r in run.scenario.robots]
    assert errors.shape == (t.size, 3)
    for i, n in enumerate(names):
        e = np.hypot(run.column(n, "x") - srx + q[n][0], run.column(n, "y") - sry + q[n][1])
        np.testing.assert_allclose(errors[:, i], e, rtol=1e-12, atol=1e-12)
    tgt = np.array(targets["r1"])
    np.testing.assert_allclose(tgt[:, 0], srx - q["r1"][0], atol=1e-12)
    np.testing.assert_allclose(tgt[:, 1], sry - q["r1"][1], atol=1e-12)
    # the animation draws each slot s_r - q_i(t) where it is at the frame's row
    rows = [int(np.argmin(np.abs(t - tm))) for tm in (0.5, 3.0, 5.5)]
    scene = Scene(run, rows=rows)
    for f, j in enumerate(rows):
        scene.update(f)
        for i, n in enumerate(names):
            x, y = scene.slots[i].get_data()
            assert (x[0], y[0]) == pytest.approx((srx[j] - q[n][0][j], sry[j] - q[n][1][j]),
                                                 abs=1e-12)


def test_a_sweep_over_the_reshape_time():
    text = f'''
base = "b.toml"
[grid]
"reshape[0].t" = [1.0, 2.5]
'''
    import tempfile, pathlib

    with tempfile.TemporaryDirectory() as d:
        write_scenario(_scenario(changing_doc()), pathlib.Path(d) / "b.toml")
        (pathlib.Path(d) / "s.toml").write_text(text)
        sweep = parse_sweep(text, source=str(pathlib.Path(d) / "s.toml"), base_dir=d)
        runs = expand_sweep(sweep)
        assert [r.scenario.reshapes[0].t for r in runs] == [1.0, 2.5]
        bad = text.replace("[1.0, 2.5]", "[1.0, -2.0]")
        with pytest.raises(ScenarioError) as exc:
            expand_sweep(parse_sweep(bad, source="s.toml", base_dir=d))
    msg = str(exc.value)
    assert "\n" not in msg and "reshape[0].t" in msg and "must be >= 0" in msg


def test_formation_errors_of_a_response_use_q_of_t(changing):
    err = formation_errors(changing.res.response, changing.sc)
    q = q_here(changing.t)
    e = np.hypot(changing["r1_x"] - changing["ref_sr_x"] + q["r1"][0],
                 changing["r1_y"] - changing["ref_sr_y"] + q["r1"][1])
    np.testing.assert_allclose(err["r1"], e, rtol=1e-13)
    assert math.isfinite(err["r2"].max())
