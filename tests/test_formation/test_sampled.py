"""Sampled-data control (docs/departures.md §13-§15, §17): three implementations, one loop.

The plain loop of ``benchmarks/baseline_sampled.py`` is written from
docs/departures.md alone; the fused sampled loop (``formation.engines.sampled``)
and the discrete-time block diagram (``graphs.builder``, run by the blocks
engine and by ``control.input_output_response``) must give its states at
the samples to 1e-9. Then: the exact arc against a fine integration of (2),
seeds, the rows between samples, faults, the measured findings of §14 as
regressions, and the sampled metrics.
"""

import math
import sys
import warnings
from pathlib import Path

import control as ct
import numpy as np
import pytest
import scipy.integrate

from blocks.robot import exact_arc
from formation.engines import build_system
from formation.metrics import collisions, formation_errors, run_metrics, trajectory_columns
from formation.simulate import simulate
from graphs.builder import build_formation, initial_state
from graphs.scenario import default_scenario, parse_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.baseline_sampled import PlainSampledLoop, arc, run_plain_sampled  # noqa: E402

ENGINES = ("fused", "blocks")


# --------------------------------------------------------------------------- scenarios


def paper_doc(rate=50.0, w_max=20.0, adaptation="normalized", body_radius=None, **control):
    """The paper's data (docs/departures.md §9, with the default obstacles) at a control rate."""
    doc = default_scenario().to_document()
    doc["control"] = {"rate": rate, "adaptation": adaptation, **control}
    for r in doc["robots"]:
        if w_max is not None:
            r["max_wheel_speed"] = w_max
        if body_radius is not None:
            r["body_radius"] = body_radius
    return doc


def paper(rate=50.0, w_max=20.0, adaptation="normalized", noise=None, safety=None, **control):
    doc = paper_doc(rate, w_max, adaptation, **control)
    if noise is not None:
        doc["noise"] = noise
    if safety is not None:
        doc["safety"] = safety
    return parse_scenario(doc, source="test_sampled paper")


def paper_full():
    """The issue's case: 50 Hz, w_max 20, normalized adaptation, delay 2, pose noise, zeta_step."""
    return paper(delay_samples=2, zeta_step=0.3,
                 noise={"pose_std": [0.01, 0.01, 0.005], "seed": 3})


FOUR_OFFSETS = {"r1": (0.0, 0.0), "r2": (0.0, 3.0), "r3": (3.0, 0.0), "r4": (3.0, 3.0)}


def four_robots(obstacle_gap=1.1, rate=50.0, seed=11):
    """Four robots on s_r = (t, 5 sin 0.2t): leader -> r1; r2 <-> r3 (a cycle), r3 -> r4 -> r2,
    r1 -> r4; weights; three estimating robots with their own gains, wheel limits
    (20, 25, 30, 35 rad/s) and transverse amplitudes; 50 Hz, delay 1, pose noise,
    zeta_step 0.5, normalized adaptation. Three obstacles ``obstacle_gap`` outside
    the targets of r2, r3, r4 (1.1: every field acts, no fold; 0.9: r2 folds)."""
    a = (1.0, 5.0)

    def target(name, t):
        q = FOUR_OFFSETS[name]
        return a[0] * t - q[0], a[1] * math.sin(0.2 * t) - q[1]

    robots = []
    for k, (name, q) in enumerate(FOUR_OFFSETS.items()):
        x, y = target(name, 0.0)
        r = dict(name=name, pose=[x - 0.4 + 0.2 * k, y + 0.3, 0.7 + 0.1 * k], zeta=0.1 + 0.2 * k,
                 offset=list(q), wheel_radius=0.25, half_axle=0.75, omega1=0.1 + 0.02 * k,
                 omega2=1.0 - 0.1 * k, max_wheel_speed=20.0 + 5 * k, body_radius=0.2)
        if name != "r1":
            r.update(gamma=2.0 + k, a_hat=[0.9, 4.5 + 0.1 * k], d_hat=[0.3, -0.2])
        robots.append(r)
    edges = [["leader", "r1"], ["r1", "r2"], ["r2", "r3"], ["r3", "r2", 0.7], ["r3", "r4", 1.5],
             ["r4", "r2", 0.5], ["r1", "r4", 0.5]]
    obstacles = []
    for name, tk, side in (("r2", 4.0, -1), ("r3", 6.0, 1), ("r4", 8.0, -1)):
        x, y = target(name, tk)
        obstacles.append(dict(center=[x, y + obstacle_gap * side], inner_radius=0.3,
                              outer_radius=1.5, strength=1.0))
    doc = {"simulation": {"t_final": 10.0, "output_step": 0.02},
           "gains": {"k1": 2.0, "k2": 2.0},
           "reference": {"rho": ["t", "sin(0.2*t)"], "a": list(a)},
           "graph": {"leader": "leader", "edges": edges},
           "robots": robots, "obstacles": obstacles,
           "control": {"rate": rate, "adaptation": "normalized", "delay_samples": 1,
                       "zeta_step": 0.5},
           "noise": {"pose_std": [0.005, 0.005, 0.002], "seed": seed}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lemma 1 notes, if any
        return parse_scenario(doc, source="test_sampled four robots")


def crossing(zeta_step=None):
    """Docs §14/§16's crossing: four robots swap sides of a 4 m square formation.

    Each starts at s_r(0) + q_i, its target mirrored through the formation's
    centre; circle reference s_r = 20 (cos 0.05t, sin 0.05t) (1 m/s); body
    radius 0.25; wheel limits 20 rad/s; 20 Hz; leader -> r1 -> r2, r3, r4.
    """
    R, side = 20.0, 2.0
    robots = []
    for k, q in enumerate([(side, side), (-side, side), (-side, -side), (side, -side)]):
        robots.append(dict(name=f"r{k + 1}", pose=[R + q[0], q[1], math.pi / 2], zeta=0.1,
                           offset=list(q), wheel_radius=0.25, half_axle=0.75, omega1=0.1,
                           omega2=1.0, gamma=1.0, a_hat=[R, R], d_hat=[0.0, 0.0],
                           max_wheel_speed=20.0, body_radius=0.25))
    control = {"rate": 20.0}
    if zeta_step is not None:
        control["zeta_step"] = zeta_step
    return parse_scenario({
        "simulation": {"t_final": 80.0, "output_step": 0.05},
        "gains": {"k1": 2.0, "k2": 2.0},
        "reference": {"rho": ["cos(0.05*t)", "sin(0.05*t)"], "a": [R, R]},
        "graph": {"leader": "leader",
                  "edges": [["leader", "r1"], ["r1", "r2"], ["r1", "r3"], ["r1", "r4"]]},
        "robots": robots, "control": control}, source="test_sampled crossing")


def by_label(X, labels, wanted):
    """Rows of X (states x samples) in the order of the labels ``wanted``."""
    return X[[list(labels).index(lbl) for lbl in wanted]]


def states(res):
    return np.asarray(res.response.states)


# --------------------------------------------------------------------------- three implementations


@pytest.mark.parametrize("make, n", [(paper_full, 500), (four_robots, 500)], ids=["paper", "four"])
def test_plain_loop_equals_fused_and_blocks(make, n):
    """States at samples 0..n (10 s at 50 Hz) agree to 1e-9 in the three implementations."""
    sc = make()
    plain = PlainSampledLoop(sc).run(n)
    assert plain.fault is None and plain.X.shape == (len(plain.state_labels), n + 1)
    # the options matter in this run: wheel limits bind, zeta_dot reaches its bound, the noise is on
    assert (plain.scale < 1.0).any()
    assert (np.abs(plain.zeta_dot) >= sc.control.zeta_step * sc.control.rate * (1 - 1e-9)).any()
    assert sc.noise.active and sc.control.delay_samples > 0
    for engine in ENGINES:
        eng = build_system(engine, scenario=sc)
        assert eng.sampled and eng.period == pytest.approx(1 / sc.control.rate)
        X, Y, fault = eng.run(n)
        assert fault is None
        Xe = by_label(X, eng.state_labels, plain.state_labels)
        np.testing.assert_allclose(Xe, plain.X, rtol=0, atol=1e-9, err_msg=engine)
        # what each sample held: the wheel speeds and the factor c
        for i, name in enumerate(PlainSampledLoop(sc).names):
            for sig, ref in (("w_r", plain.w_r), ("w_l", plain.w_l), ("scale", plain.scale)):
                row = Y[eng.output_labels.index(f"{name}_{sig}")]
                np.testing.assert_allclose(row, ref[i], rtol=0, atol=1e-8, err_msg=f"{engine} {name} {sig}")


@pytest.mark.parametrize("make, n", [(paper_full, 500), (four_robots, 500)], ids=["paper", "four"])
def test_every_kernel_and_blocks_agree_on_a_lossy_radio(make, n):
    """§23: the same run, with a lossy radio (bursts, a range that cuts links), in the fused
    kernels and the block diagram, to 1e-9; both cases have delay_samples > 0."""
    from graphs.specs import NetworkSpec

    sc = make()
    lossy = sc.replace(network=NetworkSpec(loss=0.4, burst=3.0, range=3.5, seed=2))
    assert lossy.control.delay_samples > 0 and lossy.network.present
    ref = build_system("fused", scenario=lossy, kernel="scalar")
    Xr, Yr, fault = ref.run(n)
    assert fault is None
    X0, _, _ = build_system("fused", scenario=sc, kernel="scalar").run(n)
    assert np.abs(Xr - X0).max() > 1e-3  # the radio matters in this run
    for engine, kernel in (("fused", "numpy"), ("fused", "compiled"), ("blocks", None)):
        eng = build_system(engine, scenario=lossy, **({} if kernel is None else {"kernel": kernel}))
        X, Y, fault = eng.run(n)
        assert fault is None
        Xe = by_label(X, eng.state_labels, ref.state_labels)
        np.testing.assert_allclose(Xe, Xr, rtol=0, atol=1e-9, err_msg=f"{engine} {kernel}")
        np.testing.assert_allclose(Y, Yr, rtol=0, atol=1e-7, err_msg=f"{engine} {kernel}")


@pytest.mark.parametrize("kernel", ["scalar", "numpy"])
def test_run_is_controller_step_then_advance(kernel):
    """SampledFormation.run is controller_step (what another plant, formation.irsim,
    calls) and advance, sample by sample, in both kernels: the same numbers exactly."""
    from formation.engines.sampled import SAMPLE_SIGNALS, Link

    eng = build_system("fused", None, four_robots(), kernel=kernel)
    X_run, Y_run, _ = eng.run(60)
    link, X = Link(eng.delay), np.array(eng.x0, dtype=float)
    states, sigs = [X], []
    for k in range(60):
        sig = eng.controller_step(k, X, link)
        sigs.append(sig)
        X = eng.advance(X, sig, eng.period)
        states.append(X)
    assert sigs[0].shape == (len(SAMPLE_SIGNALS), 4)
    S = np.stack(sigs, axis=2)
    np.testing.assert_allclose(np.column_stack(states), X_run, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(eng.outputs_at_samples(np.arange(60) * eng.period,
                                                      np.column_stack(states)[:, :60], S),
                               Y_run, rtol=1e-13, atol=1e-13)


def test_four_robot_run_exercises_every_option():
    """The four-robot case is not trivial: every field acts, zeta_dot rides its bound, wheels bind."""
    sc = four_robots()
    eng = build_system("fused", scenario=sc)
    X, Y, _ = eng.run(500)
    out = eng.output_labels.index
    for name in ("r2", "r3", "r4"):
        assert np.hypot(Y[out(f"{name}_Ex")], Y[out(f"{name}_Ey")]).max() > 0.03, name
    zd_max = 0.5 * 50.0
    assert (np.abs(Y[out("r4_zeta_dot")]) >= zd_max * (1 - 1e-9)).any()
    assert (Y[out("r2_scale")] < 1.0).any()


def test_run_plain_sampled_returns_states_and_time():
    X, wall = run_plain_sampled(paper(), 25)
    assert X.shape == (12, 26) and 0 < wall < 10
    np.testing.assert_array_equal(X[:, 0], PlainSampledLoop(paper()).x0)
    assert np.abs(X[:, -1] - X[:, 0]).max() > 0.1  # the robots moved


def test_input_output_response_on_the_discrete_diagram_equals_the_fused_loop():
    """``control.input_output_response`` on the dt = T diagram = the fused sampled loop, 1e-9.

    The diagram has the delay lines' states after the robots' (compared by label).
    """
    sc = paper_full()
    n = 500
    sys_ = build_formation(scenario=sc)
    assert sys_.dt == pytest.approx(0.02)
    T = np.arange(n + 1) * 0.02
    resp = ct.input_output_response(sys_, T, X0=initial_state(sys_))
    fused = build_system("fused", scenario=sc)
    X, _, fault = fused.run(n)
    assert fault is None
    assert len(sys_.state_labels) > len(fused.state_labels)  # the delay states
    assert all(lbl.startswith("delay_") for lbl in sys_.state_labels[len(fused.state_labels):])
    Xd = by_label(np.asarray(resp.states), sys_.state_labels, fused.state_labels)
    np.testing.assert_allclose(Xd, X, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- the exact arc


@pytest.mark.parametrize("w_r, w_l, T", [
    (4.0, 4.0, 0.7),        # straight
    (3.0, -3.0, 0.9),       # spinning in place
    (7.3, 2.1, 0.05),       # a gentle arc over one sample
    (-11.0, 5.5, 0.4),      # backwards and turning
    (19.0, -6.0, 2.5),      # more than a full turn
    (5.0, 5.0 + 1e-7, 1.0), # nearly straight: omega T tiny
])
def test_exact_arc_agrees_with_rk45(w_r, w_l, T):
    r, b = 0.25, 0.75
    x0 = (1.3, -0.4, 2.2)

    def rhs(t, s):
        v = r * (w_r + w_l) / 2
        return [v * math.cos(s[2]), v * math.sin(s[2]), r * (w_r - w_l) / (2 * b)]

    sol = scipy.integrate.solve_ivp(rhs, (0.0, T), x0, method="RK45", rtol=1e-12, atol=1e-13)
    got = exact_arc(*x0, w_r, w_l, r, b, T)
    np.testing.assert_allclose(got, sol.y[:, -1], rtol=0, atol=1e-10)
    np.testing.assert_allclose(arc(x0, w_r, w_l, r, b, T), sol.y[:, -1], rtol=0, atol=1e-10)
    assert np.abs(np.array(got) - x0).max() > 0.01  # the robot moved


def test_exact_arc_spinning_in_place_keeps_the_position():
    x, y, th = exact_arc(2.0, -1.0, 0.3, 6.0, -6.0, 0.25, 0.75, 0.8)
    assert (x, y) == pytest.approx((2.0, -1.0), abs=1e-15)
    assert th == pytest.approx(0.3 + 0.25 * 6.0 / 0.75 * 0.8, rel=1e-14)


# --------------------------------------------------------------------------- seeds


def noisy(seed):
    return paper(delay_samples=1, noise={"pose_std": [0.02, 0.02, 0.01], "seed": seed})


@pytest.mark.parametrize("engine", ENGINES)
def test_the_same_seed_gives_the_same_run_and_another_seed_another(engine):
    n = 150
    runs = [build_system(engine, scenario=noisy(s)).run(n)[0] for s in (5, 5, 6)]
    assert np.array_equal(runs[0], runs[1])  # bitwise
    assert np.abs(runs[0][:12] - runs[2][:12]).max() > 1e-4


def test_both_engines_read_the_documented_noise_table():
    """Row k of default_rng(seed).standard_normal((samples, robots, 3)) * pose_std, in every sensor."""
    sc = noisy(5)
    n = 80
    expected = np.random.default_rng(5).standard_normal((n, 2, 3)) * np.array([0.02, 0.02, 0.01])
    fused = build_system("fused", scenario=sc)
    np.testing.assert_array_equal(fused.noise(n), expected)
    blocks = build_system("blocks", scenario=sc)
    pose = np.array([3.0, -2.0, 0.5])
    for i, name in enumerate(("r1", "r2")):
        (sensor,) = [s for s in blocks.system.syslist if s.name == f"sensor_{name}"]
        for k in (0, 1, 17, n - 1):
            np.testing.assert_array_equal(sensor.output(k * 0.02, [], pose), pose + expected[k, i])
    assert np.abs(expected).max() > 0.01


# --------------------------------------------------------------------------- between samples


@pytest.mark.parametrize("engine", ENGINES)
def test_rows_between_samples_follow_the_exact_arc(engine):
    """A row at t_k + tau: the pose on the arc of the held wheel speeds, zeta + tau zeta_dot."""
    sc = paper(zeta_step=0.3)
    T, n = 0.02, 60
    plain = PlainSampledLoop(sc).run(n)
    res = simulate(build_system(engine, scenario=sc), n * T, output_step=0.005,
                   raise_on_fault=False)
    assert res.complete
    t = res.t
    np.testing.assert_allclose(t[::4], np.arange(n + 1) * T, atol=1e-12)
    # the sample where robot 2's path bends most (|v omega| largest)
    omega = 0.25 * (plain.w_r[1] - plain.w_l[1]) / (2 * 0.75)
    v = 0.25 * (plain.w_r[1] + plain.w_l[1]) / 2
    k = int(np.argmax(np.abs(v * omega)[:-1]))
    assert abs(omega[k]) > 0.5 and abs(v[k]) > 0.5
    row = 4 * k + 3  # t_k + 0.015
    tau = t[row] - k * T
    assert tau == pytest.approx(0.015, abs=1e-12)
    o = plain.state_labels.index("robot_r2_x")
    pose = arc(plain.X[o:o + 3, k], plain.w_r[1, k], plain.w_l[1, k], 0.25, 0.75, tau)
    zeta = plain.X[o + 3, k] + tau * plain.zeta_dot[1, k]
    got = [res.signal(f"r2_{s}")[row] for s in ("x", "y", "theta", "zeta")]
    np.testing.assert_allclose(got, [*pose, zeta], rtol=0, atol=1e-10)
    S = states(res)
    got_states = by_label(S[:, [row]], res.response.state_labels,
                          ["robot_r2_x", "robot_r2_y", "robot_r2_theta", "transformer_r2_zeta"])
    np.testing.assert_allclose(got_states[:, 0], [*pose, zeta], rtol=0, atol=1e-10)
    # not a straight line between the samples, not the sample's value
    lin = plain.X[o:o + 2, k] + (tau / T) * (plain.X[o:o + 2, k + 1] - plain.X[o:o + 2, k])
    assert np.hypot(*(np.array(pose[:2]) - lin)) > 1e-4  # 3.1e-4 here; the arc matches to 1e-10
    assert np.hypot(*(np.array(pose[:2]) - plain.X[o:o + 2, k])) > 0.01
    # the controller's signals are held: the estimates of sample k, its wheel speeds
    assert res.signal("r2_a_hat_y")[row] == pytest.approx(
        plain.X[plain.state_labels.index("estimator_r2_a_hat_y"), k], abs=1e-10)
    assert res.signal("r2_w_r")[row] == pytest.approx(plain.w_r[1, k], abs=1e-8)


# --------------------------------------------------------------------------- faults


def _fault_tuple(res):
    f = res.fault
    return (f.robot, str(f.cause))


CAUSE = {"collision": "collision", "fold": "fold", "singular Q": "singular_q",
         "non-finite": "non_finite"}


def test_a_robot_starting_inside_an_obstacle_stops_every_engine_at_sample_0():
    sc = paper()
    inside = {"robot_r2_x": 37.1, "robot_r2_y": -2.3}  # 0.14 m from obstacle 2's centre (r_o 0.5)
    loop = PlainSampledLoop(sc)
    X0 = loop.x0.copy()
    X0[loop.state_labels.index("robot_r2_x")] = 37.1
    X0[loop.state_labels.index("robot_r2_y")] = -2.3
    plain = loop.run(50, X0=X0)
    assert plain.fault == (0, "r2", "collision")
    for engine in ENGINES:
        res = simulate(build_system(engine, scenario=sc), 1.0, output_step=0.02, x0=inside,
                       raise_on_fault=False)
        assert not res.complete
        assert res.fault.t == 0.0 and _fault_tuple(res) == ("r2", "collision"), engine
        assert res.t[-1] == 0.0


def test_a_fold_mid_run_stops_every_engine_at_the_same_sample():
    """Obstacle 0.9 m outside r2's target path: r2 reaches the field's fold at sample 270."""
    sc = four_robots(obstacle_gap=0.9)
    plain = PlainSampledLoop(sc).run(500)
    k, robot, cause = plain.fault
    assert (k, robot, cause) == (270, "r2", "fold")
    for engine in ENGINES:
        eng = build_system(engine, scenario=sc)
        X, Y, kf = eng.run(500)
        assert kf == k, engine
        np.testing.assert_allclose(by_label(X, eng.state_labels, plain.state_labels), plain.X,
                                   rtol=0, atol=1e-9)
        res = simulate(build_system(engine, scenario=sc), 10.0, output_step=0.02,
                       raise_on_fault=False)
        assert not res.complete and res.fault.t == pytest.approx(k * 0.02, abs=1e-12)
        assert _fault_tuple(res) == (robot, CAUSE[cause]), engine
        assert res.t[-1] == pytest.approx(k * 0.02, abs=1e-12)


def test_an_overridden_initial_pose_is_the_first_message_in_both_engines():
    sc = paper(delay_samples=2)
    override = {"robot_r1_x": 1.5, "robot_r1_y": 0.5}
    loop = PlainSampledLoop(sc)
    X0 = loop.x0.copy()
    X0[loop.state_labels.index("robot_r1_x")] = 1.5
    X0[loop.state_labels.index("robot_r1_y")] = 0.5
    plain = loop.run(50, X0=X0)
    for engine in ENGINES:
        res = simulate(build_system(engine, scenario=sc), 1.0, output_step=0.02, x0=override)
        got = by_label(states(res), res.response.state_labels, plain.state_labels)
        np.testing.assert_allclose(got, plain.X, rtol=0, atol=1e-9, err_msg=engine)


# --------------------------------------------------------------------------- docs §14 findings


@pytest.fixture(scope="module")
def paper50():
    """The paper's data at 50 Hz, w_max = 20, normalized adaptation, field on; 100 s."""
    sc = paper()
    return sc, {e: simulate(build_system(e, scenario=sc), 100.0, output_step=0.02,
                            raise_on_fault=False) for e in ENGINES}


@pytest.fixture(scope="module")
def plain50(paper50):
    """The plain loop on the same scenario: samples 0..5000 (t = 0..100 s)."""
    loop = PlainSampledLoop(paper50[0])
    return loop, loop.run(5001)


def late_max_error(res, sc, t0):
    err = formation_errors(res.response, sc)
    return {r: float(e[res.t >= t0].max()) for r, e in err.items()}


def test_paper_at_50_hz_forms_with_the_documented_errors(paper50, plain50):
    """§14: late max errors 0.100 (r1) and 0.666 (r2), t in [50, 100]; measured 0.1002, 0.6660."""
    sc, runs = paper50
    for engine, res in runs.items():
        assert res.complete, engine
        err = late_max_error(res, sc, 50.0)
        assert err["r1"] == pytest.approx(0.100, abs=1e-3), engine
        assert err["r2"] == pytest.approx(0.666, abs=1e-3), engine
        w = max(np.abs(res.signal(f"{r}_{s}")).max() for r in ("r1", "r2") for s in ("w_r", "w_l"))
        assert w == pytest.approx(20.0, abs=1e-9)
    # the plain loop at the samples
    loop, out = plain50
    t = out.t
    srx, sry = t, 10 * np.sin(0.1 * t)
    late = (t >= 50) & (t <= 100 + 1e-9)
    for rb, expected in zip(loop.robots, (0.100, 0.666)):
        o = rb["offset"]
        e = np.hypot(out.X[o] - srx + rb["q"][0], out.X[o + 1] - sry + rb["q"][1])
        assert e[late].max() == pytest.approx(expected, abs=1e-3), rb["name"]


def crossing_summary(sc):
    eng = build_system("fused", scenario=sc)
    res = simulate(eng, 80.0, output_step=0.05, raise_on_fault=False)
    assert res.complete
    zeta = {r: float(np.abs(res.signal(f"{r}_zeta")).max()) for r in eng.formation.robots}
    return res, zeta, late_max_error(res, sc, 60.0)


def test_crossing_at_20_hz_needs_the_zeta_step_limit():
    """§14: without the limit a robot's zeta runs away and it never forms; with 0.3 all form.

    Measured: without, r3's zeta reaches 746 rad and its error over [60, 80] s is
    18.2 m (r1 88 rad, r2 65 rad, both formed); with zeta_step = 0.3, |zeta| <= 11.7
    and every error over [60, 80] s is <= 0.21 m.
    """
    _, zeta, err = crossing_summary(crossing())
    runaway = [r for r in zeta if zeta[r] > 300.0]
    assert runaway, zeta
    assert all(err[r] > 5.0 for r in runaway), err
    res, zeta, err = crossing_summary(crossing(zeta_step=0.3))
    assert max(zeta.values()) < 20.0, zeta
    assert max(err.values()) < 0.3, err
    # the limit did bind: zeta_dot sat on 0.3 * 20 rad/s for a while
    m = run_metrics(res, crossing(zeta_step=0.3))
    assert max(v["zeta_dot_at_limit_seconds"] for v in m["robots"].values()) > 0.5


def test_paper_at_100_hz_without_wheel_limits_robot_1_passes_obstacle_1():
    """§14 says the paper's data at 100 Hz without wheel limits diverge near t = 19.6 s, when
    robot 1 reaches obstacle 1. Measured here, they do not: robot 1 (pinned, so the same
    with either adaptation) passes obstacle 1 at t = 19.98 s with a peak wheel speed of
    79.55 rad/s (38.82 in the first 18 s, 5.5 while cruising), det(I - J_E) >= 0.4545,
    closest approach 1.0908 m, and the run goes on. What does diverge at 100 Hz is
    robot 2 under the paper's (unnormalized) adaptation, from t = 7.9 s (the forward-Euler
    bound gamma rho_x^2 T < 2 of §8/§14 is crossed at t = 7.07 s)."""
    sc = paper(rate=100.0, w_max=None)
    eng = build_system("fused", scenario=sc)
    X, Y, fault = eng.run(2500)
    assert fault is None
    out = eng.output_labels.index
    t = np.arange(Y.shape[1]) / 100.0
    w1 = np.maximum(np.abs(Y[out("r1_w_r")]), np.abs(Y[out("r1_w_l")]))
    win = (t >= 19.0) & (t <= 21.0)
    assert w1[t <= 18.0].max() == pytest.approx(38.82, abs=0.01)
    assert w1[win].max() == pytest.approx(79.55, abs=0.05)
    assert t[win][np.argmax(w1[win])] == pytest.approx(19.98, abs=0.03)
    assert w1[win].max() < 3 * w1[t <= 18.0].max()  # no explosion (docs: 1e3 x)
    det = Y[out("r1_det_IJ")]
    assert det.min() == pytest.approx(0.4545, abs=1e-3)
    assert t[np.argmin(det)] == pytest.approx(19.98, abs=0.03)
    d = np.hypot(X[0] - 18.0, X[1] - 6.2)
    assert d.min() == pytest.approx(1.0908, abs=1e-3)
    # robot 2 with the paper's adaptation: the explosion is there, but near 8 s
    eng = build_system("fused", scenario=paper(rate=100.0, w_max=None, adaptation="paper"))
    _, Y, _ = eng.run(1000)
    w2 = np.maximum(np.abs(Y[out("r2_w_r")]), np.abs(Y[out("r2_w_l")]))
    t = np.arange(Y.shape[1]) / 100.0
    assert w2[(t >= 1) & (t <= 6)].max() < 40.0
    onset = t[np.argmax(w2 > 1e4)]
    assert 7.5 <= onset <= 9.0, onset
    assert w2[t >= 8.0].max() > 1e3 * w2[(t >= 1) & (t <= 6)].max()


# --------------------------------------------------------------------------- metrics


def test_saturated_fraction_and_the_scale_column(paper50, plain50):
    sc, runs = paper50
    plain = plain50[1]
    for engine, res in runs.items():
        m = run_metrics(res, sc)
        for i, name in enumerate(("r1", "r2")):
            frac = m["robots"][name]["saturated_fraction"]
            assert frac > 0.005, (engine, name)
            # the rows are the samples 0..5000 (output_step = T)
            assert frac == pytest.approx(np.mean(plain.scale[i] < 1.0), abs=1e-12)
        names, data = trajectory_columns(res.response, sc, ("r2",))
        for i, name in enumerate(("r1", "r2")):
            col = data[:, names.index(f"{name}.scale")]
            assert 0 < col.min() < 1 and col.max() == 1.0
            np.testing.assert_allclose(col, plain.scale[i], rtol=0, atol=1e-9)
    # no limit: never scaled
    sc = paper(w_max=None)
    res = simulate(build_system("fused", scenario=sc), 5.0, output_step=0.02)
    m = run_metrics(res, sc)
    assert all(m["robots"][r]["saturated_fraction"] == 0.0 for r in ("r1", "r2"))
    assert max(np.abs(res.signal("r2_w_r")).max(), np.abs(res.signal("r2_w_l")).max()) > 100


def test_zeta_dot_at_limit_seconds():
    """The crossing with zeta_step = 0.3 at 20 Hz, rows at the samples: the metric counts the
    samples whose |zeta_dot| sits on 0.3 * 20 rad/s (checked against the plain loop)."""
    sc = crossing(zeta_step=0.3)
    res = simulate(build_system("fused", scenario=sc), 30.0, output_step=0.05)
    m = run_metrics(res, sc)
    plain = PlainSampledLoop(sc).run(600)
    for i, name in enumerate(("r1", "r2", "r3", "r4")):
        expected = 0.05 * np.sum(np.abs(plain.zeta_dot[i]) >= 6.0 * (1 - 1e-9))
        assert m["robots"][name]["zeta_dot_at_limit_seconds"] == pytest.approx(expected, abs=1e-9)
    assert m["robots"]["r1"]["zeta_dot_at_limit_seconds"] > 0.5
    sc = crossing()
    m = run_metrics(simulate(build_system("fused", scenario=sc), 5.0, output_step=0.05), sc)
    assert all(v["zeta_dot_at_limit_seconds"] == 0.0 for v in m["robots"].values())


def test_collisions_are_judged_on_the_real_positions(paper50):
    """§17 on a sampled run: robots and obstacles with body radii, positions s (not s_bar)."""
    sc, runs = paper50
    res = runs["fused"]
    assert collisions(res.response, sc) == []  # body radius 0, field on: clear
    # r1's real position comes within 1.0923 m of obstacle 1's centre, its s_bar only 1.1131:
    # a body radius of 0.6 (threshold 0.5 + 0.6 = 1.1) is a contact for s, not for s_bar
    d = np.hypot(res.signal("r1_x") - 18.0, res.signal("r1_y") - 6.2)
    d_bar = np.hypot(res.signal("r1_sx") - 18.0, res.signal("r1_sy") - 6.2)
    assert d.min() < 1.1 < d_bar.min()
    doc = paper_doc()
    doc["robots"][0]["body_radius"] = 0.6
    big = parse_scenario(doc, source="r1 body 0.6")
    res_big = simulate(build_system("fused", scenario=big), 100.0, output_step=0.02)
    np.testing.assert_array_equal(states(res_big), states(res))  # the body radius is a metric only
    hits = collisions(res_big.response, big)
    # the robots start 0.2 m apart (< 0.6 + 0): one contact at t = 0, then r1 and obstacle 1
    assert [(h["robot"], h["with"]) for h in hits] == [("r1", "r2"), ("r1", "obstacle 0")]
    assert hits[0]["t"] == 0.0
    t_in = res.t[np.argmax(d < 1.1)]
    assert hits[1]["t"] == pytest.approx(t_in) and 19.0 < t_in < 21.0
    assert run_metrics(res_big, big)["collisions"] == hits


def test_collisions_with_the_field_off():
    """Without the field (avoidance "none") both robots drive through their obstacles."""
    sc = paper(safety={"avoidance": "none"})
    res = simulate(build_system("fused", scenario=sc), 45.0, output_step=0.02)
    hits = collisions(res.response, sc)
    assert [(h["robot"], h["with"]) for h in hits] == [("r1", "obstacle 0"), ("r2", "obstacle 1")]
    assert hits[0]["t"] == pytest.approx(19.62, abs=0.05)
    assert hits[1]["t"] == pytest.approx(39.92, abs=0.05)
    d = np.hypot(res.signal("r1_x") - 18.0, res.signal("r1_y") - 6.2)
    assert d.min() < 0.2
