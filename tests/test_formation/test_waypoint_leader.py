"""A waypoint leader, estimating d only, and a still reference in every engine (§22).

- the engines agree: the block diagram, the fused kernels (numpy, scalar, compiled),
  continuous and sampled, on a waypoint loop with "d" and "a+d" and on a still target;
- the estimator finding: on the loop, "d" forms the tree within the omega1 bound
  and the paper's (15) does not (continuous time, and sampled where it diverges);
- a still target: what the law does there (practical stabilization in the
  omega1-neighbourhood; the wheels die out at the rate the error dynamics give;
  with pose noise they keep moving, in proportion to the noise);
- the run folder's scenario.toml runs again; the bag, the animation and ir-sim take
  the new keys.
"""

import copy
import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocks.controller import wrap_angle
from blocks.reference import OUTPUTS, reference_tuple
from conftest import assert_robot_outputs_agree
from formation.cli import main
from formation.engines import build_system
from formation.metrics import formation_errors
from formation.simulate import simulate
from graphs.builder import initial_state, prepare
from graphs.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
LOOP_FILE = ROOT / "examples" / "waypoint_loop.toml"
KERNELS = ("numpy", "scalar", "compiled")


def loop(estimate="d", a_hat=None, rate=None, t_final=None, adaptation=None, **sim):
    """examples/waypoint_loop.toml with ``reference.estimate``, r2's and r3's a_hat, a rate."""
    doc = load_scenario(LOOP_FILE).to_document()
    doc["reference"]["estimate"] = estimate
    for r in doc["robots"]:
        r.pop("a_hat", None)
        if a_hat is not None and r["name"] != "r1":
            r["a_hat"] = list(a_hat)
    control = {}
    if rate is not None:
        control["rate"] = rate
    if adaptation is not None:
        control["adaptation"] = adaptation
    if control:
        doc["control"] = control
    if t_final is not None:
        doc["simulation"]["t_final"] = t_final
    doc["simulation"].update(sim)
    return parse_scenario(doc, source=f"loop[{estimate}]")


def still(estimate="a+d", rate=None, t_final=40.0, noise=None, k1=1.0, k2=2.5):
    """Three robots about a still target at (2, -1), theta_r = 0.5 rad: r1 and r2 pinned
    (weights 1 and 0.5), r3 hears r1 and r2 (it estimates)."""
    R = dict(wheel_radius=0.1, half_axle=0.2, omega2=1.0, zeta=0.1)
    robots = [dict(name="r1", pose=[-2.0, 1.0, 0.0], offset=[1.0, 0.0], omega1=0.1, **R),
              dict(name="r2", pose=[4.0, 2.0, 3.0], offset=[-1.0, 0.5], omega1=0.08, **R),
              dict(name="r3", pose=[1.0, -4.0, 1.0], offset=[0.0, 1.5], omega1=0.12, gamma=2.0,
                   d_hat=[0.3, -0.4], **R)]
    if estimate == "a+d":
        robots[2]["a_hat"] = [0.7, 1.3]
    doc = {"simulation": {"t_final": t_final, "output_step": 0.02},
           "gains": {"k1": k1, "k2": k2},
           "reference": {"rho": ["2.0", "-1.0"], "a": [1.0, 1.0], "theta": 0.5,
                         "estimate": estimate},
           "graph": {"leader": "leader", "edges": [["leader", "r1"], ["leader", "r2", 0.5],
                                                   ["r1", "r3"], ["r2", "r3"]]},
           "robots": robots, "obstacles": []}
    if rate is not None:
        doc["control"] = {"rate": rate}
    if noise is not None:
        doc["noise"] = {"pose_std": list(noise), "seed": 7}
    return parse_scenario(doc, source=f"still[{estimate}]")


def _random_states(eng, rng, k):
    x0 = initial_state(eng) if hasattr(eng, "formation") and hasattr(eng, "find_state") else eng.x0
    return [(float(rng.uniform(0.0, 60.0)), x0 + rng.normal(0.0, 0.7, x0.size)) for _ in range(k)]


# --------------------------------------------------------------------------- engines agree


CONTINUOUS = {"loop-d": lambda: loop("d"), "loop-a+d": lambda: loop("a+d", a_hat=(0.6, 1.4)),
              "loop-d-normalized": lambda: loop("d", adaptation="normalized"),
              "still-a+d": lambda: still("a+d"), "still-d": lambda: still("d")}


@pytest.mark.parametrize("which", CONTINUOUS)
def test_every_kernel_is_the_block_diagram_at_random_states(which):
    sc = CONTINUOUS[which]()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bl = build_system("blocks", scenario=sc)
        kernels = [build_system("fused", scenario=sc, kernel=k) for k in KERNELS]
    rng = np.random.default_rng(12)
    for t, x in _random_states(bl, rng, 12):
        want = bl.rhs(t, x)
        for fz in kernels:
            got = fz.rhs(t, x)
            np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * (1 + np.abs(want).max()),
                                       err_msg=fz.kernel)
    # the reference reaches every engine the same way: its 12 signals at t
    t = 17.3
    ref_b = bl.outputs(t, initial_state(bl)[:, None])[[bl.output_labels.index(f"ref_{s}")
                                                       for s in OUTPUTS], 0]
    np.testing.assert_array_equal(ref_b, kernels[0].reference(t))
    # with "d" a_hat does not move, in any engine
    if sc.reference.estimate == "d":
        ia = [bl.state_labels.index(f"estimator_r{k}_a_hat_{c}") for k in (2, 3)
              if f"estimator_r{k}_a_hat_x" in bl.state_labels for c in "xy"]
        assert ia and np.all(bl.rhs(t, initial_state(bl))[ia] == 0.0)


def test_a_trajectory_on_the_loop_is_the_same_in_both_engines():
    sc = loop("a+d", a_hat=(0.6, 1.4), t_final=8.0, rtol=1e-10, atol=1e-12)
    rb = simulate(build_system("blocks", scenario=sc))
    rf = simulate(build_system("fused", scenario=sc, kernel="numpy"))
    assert rb.complete and rf.complete
    assert_robot_outputs_agree(rf, rb, rel=1e-6)


SAMPLED = {"loop-d": lambda: loop("d", rate=50.0),
           "loop-a+d": lambda: loop("a+d", a_hat=(0.6, 1.4), rate=50.0),
           "still-a+d": lambda: still("a+d", rate=50.0), "still-d": lambda: still("d", rate=20.0)}


@pytest.mark.parametrize("which", SAMPLED)
def test_sampled_every_kernel_and_the_blocks_agree(which):
    sc = SAMPLED[which]()
    n = 200
    ref = build_system("fused", scenario=sc, kernel="scalar")
    Xr, Yr, fault = ref.run(n)
    assert fault is None
    for engine, kernel in (("fused", "numpy"), ("fused", "compiled"), ("blocks", None)):
        eng = build_system(engine, scenario=sc, **({} if kernel is None else {"kernel": kernel}))
        X, Y, fault = eng.run(n)
        assert fault is None
        order = [eng.state_labels.index(s) for s in ref.state_labels]
        # the fused kernels agree to the last bit; the blocks round in another order, and
        # r3's zeta, which spins early in the still runs, amplifies that about tenfold per
        # sample at first (a moving reference does the same): 4e-9 after 50 samples
        np.testing.assert_allclose(X[order], Xr, rtol=0, atol=1e-8 if engine == "blocks" else 0,
                                   err_msg=f"{engine} {kernel}")
    if sc.reference.estimate == "d":  # a_hat stays a, exactly, sample after sample
        for k in ("r2", "r3"):
            lbl = f"estimator_{k}_a_hat_x"
            if lbl in ref.state_labels:
                assert np.all(Xr[ref.state_labels.index(lbl)] == sc.reference.a[0])


# --------------------------------------------------------------------------- the estimator finding


def _errors(sc):
    res = simulate(build_system("fused", scenario=sc), raise_on_fault=False)
    assert res.complete
    err = formation_errors(res.response, sc)
    lap2 = res.t >= sc.reference.path.duration
    return ({k: float(v[-1]) for k, v in err.items()},
            {k: float(v[lap2].max()) for k, v in err.items()})


def test_estimating_d_forms_the_tree_and_the_papers_estimator_does_not():
    """Two laps of the loop, continuous time. The formation error is
    |s_i - s_r + q_i| <= |s_i - s_bar_i| + |s_bar_i + q_i - s_r|, and |s_i - s_bar_i| =
    |h12| <= omega1 (3): formed means within omega1 (plus what is left of the
    exponential transient). "d" is; the paper's (15), from a_hat(0) = (0, 0) or even
    from the truth a_hat(0) = a, is still several omega1 off after two laps."""
    om = max(r.omega1 for r in loop().robots)
    final, lap2 = _errors(loop("d"))
    assert max(lap2.values()) <= 1.02 * om and max(final.values()) <= 1.001 * om
    for a_hat in ((0.0, 0.0), (1.0, 1.0)):
        final, lap2 = _errors(loop("a+d", a_hat=a_hat))
        for k in ("r2", "r3"):  # the robots that estimate
            assert lap2[k] > 3.0 * om, (a_hat, k, lap2)
            assert final[k] > 2.0 * om, (a_hat, k, final)
        assert final["r1"] <= 1.001 * om  # the pinned robot is not affected


def _linear_rate_misfit(sc):
    """The largest |d(m_i - s_r)/dt + (k1 P_i + gamma_i) z_i| of a run (central differences
    of its own outputs), relative to 1 + the largest |(k1 P_i + gamma_i) z_i|."""
    _, topo, _, pvec = prepare(scenario=sc)
    res = simulate(build_system("fused", scenario=sc))
    h = res.t[1] - res.t[0]
    worst = 0.0
    for r in sc.robots:
        i = topo.index[r.name]
        gain = sc.k1 * float(pvec[i]) + (0.0 if topo.mu[i] > 0 else r.gamma)
        for c in "xy":
            xi = res.signal(f"{r.name}_m_{c}") - res.signal(f"ref_sr_{c}")
            rate = (xi[2:] - xi[:-2]) / (2 * h)
            want = -gain * res.signal(f"{r.name}_z_{c}")[1:-1]
            worst = max(worst, float(np.abs(rate - want).max() / (1 + np.abs(want).max())))
    return worst


TIGHT_DENSE = dict(t_final=4.0, output_step=0.002, rtol=1e-11, atol=1e-12)


def test_with_d_the_formation_error_is_linear_whatever_the_path():
    """Why "d" works (docs/departures.md §22): with a known, s_hat_r,i = s_r + d_hat_i - d,
    so xi_i = m_i - s_r = e_i + d_hat_i - d, and (14) with d_hat_dot = -gamma z give
    d xi_i/dt = -(k1 P_i + gamma_i) z_i (pinned: -k1 P_i z_i): rho is gone. Checked on the
    run's own outputs, on the loop and at a still target; with "a+d" the relation is false."""
    assert _linear_rate_misfit(loop("d", **TIGHT_DENSE)) < 2e-4
    still_d = still("d", t_final=4.0).with_simulation(**{k: v for k, v in TIGHT_DENSE.items()
                                                         if k != "t_final"})
    assert _linear_rate_misfit(still_d) < 2e-4
    assert _linear_rate_misfit(loop("a+d", a_hat=(1.0, 1.0), **TIGHT_DENSE)) > 1e-2


def test_normalized_d_forms_and_normalized_a_plus_d_grows():
    om = 0.1
    final, lap2 = _errors(loop("d", adaptation="normalized"))
    assert max(lap2.values()) <= 1.02 * om
    final, lap2 = _errors(loop("a+d", adaptation="normalized"))
    assert min(final["r2"], final["r3"]) > 10 * om


def test_sampled_the_papers_estimator_diverges_and_d_forms():
    """50 Hz, one lap: (15) with rho = the position has the discrete gain gamma |rho|^2 T
    (docs/departures.md §14) and runs away; estimating d does not see rho at all."""
    T = 56.0
    d = loop("d", rate=50.0, t_final=T)
    ad = loop("a+d", rate=50.0, t_final=T)
    res_d = simulate(build_system("fused", scenario=d), raise_on_fault=False)
    res_ad = simulate(build_system("fused", scenario=ad), raise_on_fault=False)
    err_d, err_ad = formation_errors(res_d.response, d), formation_errors(res_ad.response, ad)
    late = res_d.t >= T / 2
    assert max(float(v[late].max()) for v in err_d.values()) <= 0.102
    assert min(float(err_ad[k][-1]) for k in ("r2", "r3")) > 10.0


# --------------------------------------------------------------------------- a still target


def test_a_still_target_is_held_in_the_omega1_neighbourhood_and_the_wheels_die_out():
    """Practical stabilization: s_bar_i reaches its slot exactly and theta_bar_i reaches
    theta_r, so the robot stops with |s_i - slot| = |h12| <= omega1 and
    theta_i - theta_r = h3(zeta) (|h3| <= omega2): a pose near the target, not on it.
    Without noise nothing keeps it moving: for a robot pinned only to the leader
    z_i = mu_i (m_i - s_r) obeys dz/dt = -k1 P_i mu_i z (13)-(14) and theta_bar - theta_r
    decays at k2, so the wheel speeds fall like exp(-min(k1 P_i mu_i, k2) t)."""
    sc = still("a+d", t_final=40.0)
    _, topo, _, pvec = prepare(scenario=sc)
    res = simulate(build_system("fused", scenario=sc))
    assert res.complete
    err = formation_errors(res.response, sc)
    t = res.t
    for r in sc.robots:
        assert err[r.name][-1] <= r.omega1 * (1 + 1e-6)
        tb = res.signal(f"{r.name}_theta_bar")[-1]
        assert abs(wrap_angle(tb - 0.5)) < 1e-6
        assert abs(wrap_angle(res.signal(f"{r.name}_theta")[-1] - 0.5)) <= r.omega2 + 1e-9
        w = np.abs(np.vstack([res.signal(f"{r.name}_w_r"), res.signal(f"{r.name}_w_l")])).max(0)
        assert w[-1] < 1e-3 * w[t >= 5.0][0]  # dying out (at the rates below)
    for name, weight in (("r1", 1.0), ("r2", 0.5)):  # pinned, no robot neighbours
        i = topo.index[name]
        rate = min(sc.k1 * float(pvec[i]) * weight, sc.k2)
        w = np.abs(np.vstack([res.signal(f"{name}_w_r"), res.signal(f"{name}_w_l")])).max(0)
        a, b = (t >= 12) & (t < 14), (t >= 22) & (t < 24)
        measured = math.log(w[a].max() / w[b].max()) / 10.0
        assert measured == pytest.approx(rate, rel=0.05), (name, measured, rate)


def test_with_pose_noise_the_wheels_keep_moving_in_proportion_to_it():
    """50 Hz with pose noise: z never settles, so the wheels keep moving; for small noise
    the loop is linear in it, so ten times the noise gives ten times the wheel speeds."""
    rms = {}
    for std in (0.001, 0.01):
        # r2's slowest mode decays at k1 P mu = 0.25/s: by t = 45 s its transient is ~1e-4 rad/s
        sc = still("d", rate=50.0, t_final=60.0, noise=(std, std, std / 2))
        res = simulate(build_system("fused", scenario=sc))
        assert res.complete
        late = res.t >= 45.0
        rms[std] = np.array([res.signal(f"{r.name}_w_r")[late].std() for r in sc.robots])
        err = formation_errors(res.response, sc)
        for r in sc.robots:
            assert err[r.name][late].max() <= r.omega1 + 6 * std
    ratio = rms[0.01] / rms[0.001]
    assert np.all(rms[0.001] > 1e-4)
    np.testing.assert_allclose(ratio, 10.0, rtol=0.25)


def test_a_still_exchange_of_places_built_in_python():
    """What a benchmark of exchanging places needs: a still target from Python
    (ReferenceSpec.still) on examples/swap_places.toml, no obstacle; with the CBF
    the five robots cross, nobody touches, and each ends within omega1 of its slot."""
    from formation.metrics import run_metrics
    from graphs.scenario import ReferenceSpec

    base = load_scenario(ROOT / "examples" / "swap_places.toml")
    sc = base.replace(reference=ReferenceSpec.still((20.0, 0.0), theta=math.pi / 2),
                      obstacles=(), source="swap-still").with_simulation(t_final=15.0)
    res = simulate(build_system("fused", scenario=sc))
    m = run_metrics(res, sc)
    assert res.complete and m["collisions"] == [] and m["deadlocks"] == []
    err = formation_errors(res.response, sc)
    assert all(err[r.name][-1] <= r.omega1 for r in sc.robots)
    assert min(r["min_distance_to_other_robots"] for r in m["robots"].values()) > 0.5


# --------------------------------------------------------------------------- everywhere a run goes


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("loop")
    assert main(["run", str(LOOP_FILE), "--out", str(out), "--t-final", "6", "--engine", "fused",
                 "--quiet", "--no-plots", "--bag"]) == 0
    return out


def test_the_run_folder_runs_again(loop_run, tmp_path):
    doc = tomllib.loads((loop_run / "scenario.toml").read_text())
    assert doc["reference"]["waypoints"][2] == [14.0, 6.0] and doc["reference"]["closed"] is True
    again = tmp_path / "again"
    assert main(["run", str(loop_run / "scenario.toml"), "--out", str(again), "--engine", "fused",
                 "--quiet", "--no-plots"]) == 0
    assert (again / "trajectory.csv").read_text() == (loop_run / "trajectory.csv").read_text()
    assert (again / "scenario.toml").read_text() == (loop_run / "scenario.toml").read_text()


def test_the_leader_column_and_the_bag_are_the_spline(loop_run):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    sc = load_scenario(loop_run / "scenario.toml")
    path = sc.reference.path
    rows = np.genfromtxt(loop_run / "trajectory.csv", delimiter=",", names=True)
    t = rows["t"]
    np.testing.assert_allclose(rows["leaderx"], path(t)[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows["leadery"], path(t)[1], rtol=0, atol=1e-9)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    seen = 0
    with Reader(loop_run / "rosbag2") as reader:
        for conn, stamp, raw in reader.messages():
            if conn.topic != "/formation/reference":
                continue
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            tk = float(t[seen])  # one message per output row, in order
            want = reference_tuple(tk, sc.reference.rho, (1.0, 1.0), (0.0, 0.0))
            assert msg.pose.position.x == pytest.approx(want[0], abs=1e-6)
            assert 2 * math.atan2(msg.pose.orientation.z, msg.pose.orientation.w) == \
                pytest.approx(want[4], abs=1e-6)
            seen += 1
    assert seen == t.size


def test_the_animation_draws_the_waypoints(loop_run):
    from formation.animate import draw_frame

    fig = draw_frame(loop_run, t=3.0)
    assert "waypoint (closed path)" in fig.scene.legend_labels
    squares = [ln for ln in fig.scene.ax.lines if ln.get_marker() == "s"]
    assert len(squares) == 1
    np.testing.assert_array_equal(np.column_stack(squares[0].get_data()),
                                  np.array(load_scenario(LOOP_FILE).reference.waypoints))


def test_a_still_reference_runs_from_a_file(tmp_path):
    from graphs.writer import write_scenario

    sc = still("d", t_final=3.0)
    path = write_scenario(sc, tmp_path / "still.toml")
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--no-plots"]) == 0
    doc = tomllib.loads((out / "scenario.toml").read_text())
    assert doc["reference"]["theta"] == 0.5 and doc["reference"]["estimate"] == "d"
    rows = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert np.all(rows["leadertheta"] == 0.5) and np.all(rows["leaderx"] == 2.0)


def test_irsim_plant_takes_a_waypoint_leader(tmp_path):
    pytest.importorskip("irsim")
    sc = loop("d", rate=50.0, t_final=2.0)
    doc = sc.to_document()
    for r in doc["robots"]:
        r["max_wheel_speed"] = 40.0
    from graphs.writer import dumps

    path = tmp_path / "loop50.toml"
    path.write_text(dumps(doc))
    out = tmp_path / "irsim"
    assert main(["run", str(path), "--out", str(out), "--plant", "irsim", "--engine", "fused",
                 "--quiet", "--no-plots"]) == 0
    rows = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    at_samples = np.abs(rows["t"] / 0.02 - np.round(rows["t"] / 0.02)) < 1e-9
    assert at_samples.sum() >= 20  # the plant reports the leader of its last sample between
    np.testing.assert_allclose(rows["leaderx"][at_samples],
                               sc.reference.path(rows["t"][at_samples])[0], atol=1e-9)


def test_every_reader_of_the_reference_gets_a_still_targets_heading():
    """The block, the fused engine, the metrics' reference and the baselines read the
    reference through ReferenceSpec.signal_args: theta_r = theta, theta_r_dot = 0."""
    from formation.baselines.loop import reference_at

    sc = still("d", t_final=2.0)
    want = reference_tuple(1.25, *sc.reference.signal_args)
    assert want[4:6] == (0.5, 0.0) and want[:4] == (2.0, -1.0, 0.0, 0.0)
    assert reference_at(sc)(1.25) == want
    assert build_system("fused", scenario=sc).reference(1.25) == want
    bl = build_system("blocks", scenario=sc)
    y = bl.outputs(1.25, initial_state(bl)[:, None])[:, 0]
    assert tuple(y[bl.output_labels.index(f"ref_{s}")] for s in OUTPUTS) == want
