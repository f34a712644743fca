"""Numerical faults: reported with the time, the robot and the cause; never a silent NaN.

1. The potential-field trap (docs/departures.md §10): an obstacle exactly on a robot's
   target path s_r - q_i. The robot reaches the tangential fold det(I - J_E) = 0
   as its target passes the centre; simulate() stops there and says so.
2. The CLI on the same scenario: exit 3, the trajectory up to the fault, and
   metrics.json with "complete": false and the fault.
3. A block that breaks (NaN or an exception from the reference at t = 1 s) and
   a reference that blows up in finite time: reported with the time, and the
   outputs that are handed back are finite.
4. python-control's zero-input first pass: every block factory gives finite
   outputs (and derivatives) at all-zero inputs and states, with numpy set to
   raise on any floating-point problem.
5. control.input_output_response on the plain InterconnectedSystem runs
   without "algebraic loop detected".
"""

import csv
import json
import math
import warnings

import control as ct
import numpy as np
import pytest

from formation.engines import build_system
from formation.engines.ordered import ordered

from blocks.controller import ControllerGains, controller_inputs, make_controller
from blocks.estimator import make_estimator
from blocks.expressions import parse_expression
from blocks.obstacle_field import Obstacles, make_obstacle_field
from blocks.reference import basis, make_reference
from blocks.robot import make_robot
from blocks.transformer import make_transformer
from graphs.builder import build_formation, initial_state
from formation.cli import main
from graphs.scenario import default_scenario, parse_scenario
from formation.simulate import SimulationFault, simulate
from conftest import toml_dumps

ROBOT = dict(zeta=0.1, wheel_radius=0.25, half_axle=0.75, omega1=0.1, omega2=1.0)
T_TRAP = 8.0  # r2's target (t - 1, -3) passes the obstacle's centre (7, -3) at t = 8 s


def trap_doc(t_final=12.0):
    """Two robots in a chain; the obstacle sits exactly on r2's target path.

    s_r(t) = (t, 0); r1 (pinned, q = 0) tracks it; r2 (estimating, q = (1, 3))
    tracks s_r - q = (t - 1, -3). Both start within a metre of their targets,
    so by t = 8 s r2 is in formation and its target drives it into the fold.
    """
    return {
        "title": "trap",
        "simulation": {"t_final": t_final, "output_step": 0.05, "method": "LSODA",
                       "rtol": 1e-6, "atol": 1e-8},
        "gains": {"k1": 2.0, "k2": 2.0},
        "reference": {"rho": ["t", "0"], "a": [1.0, 1.0]},
        "graph": {"leader": "leader", "edges": [["leader", "r1"], ["r1", "r2"]]},
        "robots": [
            {"name": "r1", "pose": [0.0, 0.5, 0.0], **ROBOT},
            {"name": "r2", "pose": [-1.0, -3.5, 0.0], "offset": [1.0, 3.0], "a_hat": [1.0, 1.0],
             **ROBOT},
        ],
        "obstacles": [{"center": [T_TRAP - 1.0, -3.0], "inner_radius": 0.5, "outer_radius": 2.0}],
    }


def _sig(resp, label):
    return np.asarray(resp.outputs)[resp.output_labels.index(label)]


def _assert_finite(resp):
    assert np.all(np.isfinite(resp.outputs)) and np.all(np.isfinite(resp.states))
    assert np.all(np.isfinite(resp.time))


# --------------------------------------------------------------------------- 1. the trap


@pytest.fixture(scope="module")
def trap():
    sc = parse_scenario(trap_doc(), source="trap")
    return sc, simulate(build_formation(None, sc), raise_on_fault=False)


def test_trap_is_reported(trap):
    sc, res = trap
    assert res.complete is False
    f = res.fault
    assert f.robot == "r2" and f.cause == "fold"
    assert T_TRAP - 0.3 < f.t <= T_TRAP + 0.3  # when the target reaches the centre
    assert "robot r2" in f.message and f"t = {f.t:.6g} s" in f.message and "fold" in f.message
    assert "\n" not in f.message


def test_trap_keeps_the_partial_result(trap):
    sc, res = trap
    t = res.response.time
    _assert_finite(res.response)
    assert t[0] == 0.0 and t[-1] <= res.fault.t and t[-1] > res.fault.t - 0.1  # up to the fault
    assert np.all(np.diff(t) > 0)
    assert res.nfev > 0 and res.nsteps > 0
    # the transformed point never entered the inner radius before the fault
    (cx, cy), r_in = sc.obstacles[0].center, sc.obstacles[0].inner_radius
    L = np.hypot(_sig(res.response, "r2_sx") - cx, _sig(res.response, "r2_sy") - cy)
    assert L.min() > r_in
    assert np.all(_sig(res.response, "r2_fault") == 0) and np.all(_sig(res.response, "r1_fault") == 0)


def test_trap_raises_by_default_with_the_partial_result(trap):
    sc, res = trap
    with pytest.raises(SimulationFault) as exc:
        simulate(build_formation(None, sc))
    part = exc.value.result
    assert part.complete is False and str(exc.value) == part.fault.message
    assert part.fault.robot == res.fault.robot and part.fault.cause == res.fault.cause
    assert part.fault.t == pytest.approx(res.fault.t)
    _assert_finite(part.response)
    np.testing.assert_array_equal(part.response.time, res.response.time)


def test_no_trap_without_the_obstacle():
    """Control: the same scenario with the field off runs to the end."""
    sc = parse_scenario(trap_doc(), source="trap").without_obstacles()
    res = simulate(build_formation(None, sc))
    assert res.complete and res.response.time[-1] == pytest.approx(12.0)
    _assert_finite(res.response)


def test_collision_is_reported_with_robot_and_time():
    """A file cannot start a robot inside an inner radius (the reader refuses it);
    an x0 override can, and the very first check names it."""
    sc = default_scenario().with_simulation(t_final=1.0)
    (cx, cy) = sc.obstacles[0].center
    res = simulate(build_formation(None, sc), x0={"robot_r2_x": cx, "robot_r2_y": cy},
                   raise_on_fault=False)
    assert res.complete is False
    f = res.fault
    assert f.robot == "r2" and f.cause == "collision" and f.t == 0.0
    assert "robot r2 at t = 0 s" in f.message and "inner radius" in f.message
    assert res.response.time.tolist() == [0.0]
    _assert_finite(res.response)
    assert _sig(res.response, "r2_inside")[0] == 1 and _sig(res.response, "r2_w_r")[0] == 0


# --------------------------------------------------------------------------- 2. the CLI


@pytest.mark.parametrize("t_final", [12.0, 20.0], ids=["fault-after-half", "fault-before-half"])
def test_cli_trap_exits_3_with_partial_outputs(t_final, tmp_path, capsys):
    # t_final = 20: the fault comes before t_final/2, so the second-half metrics are
    # undefined; they must be null in metrics.json, not a crash on NaN
    path = tmp_path / "trap.toml"
    path.write_text(toml_dumps(trap_doc(t_final)))
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 3, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "run incomplete" in lines[0] and "robot r2" in lines[0]
    assert "fold" in lines[0] and str(out) in lines[0]

    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False
    f = m["fault"]
    assert f["robot"] == "r2" and f["cause"] == "fold"
    assert T_TRAP - 0.3 < f["t"] <= T_TRAP + 0.3
    assert m["t_reached"] <= f["t"] and m["t_final"] == t_final
    if t_final == 20.0:
        assert m["robots"]["r2"]["max_error_second_half"] is None

    with open(out / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert header[0] == "t" and "r2.x" in header and "r2.a_hat_x" in header
    assert np.all(np.isfinite(data))
    assert data[0, 0] == 0.0 and data[-1, 0] == pytest.approx(m["t_reached"])
    assert f["t"] - 0.1 < data[-1, 0] <= f["t"]
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.05, atol=1e-9)
    for png in ("trajectories.png", "errors.png"):
        assert (out / png).stat().st_size > 0


def test_cli_initial_state_that_overflows_is_refused(tmp_path, capsys):
    """A pose of 1e308 is a valid number but overflows at t = 0: refused, nothing written."""
    doc = trap_doc(2.0)
    doc["robots"][0]["pose"] = [1e308, 0.5, 0.0]
    path = tmp_path / "huge.toml"
    path.write_text(toml_dumps(doc))
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the controller overflows (reported below)
        code = main(["run", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "Traceback" not in "".join(err)
    assert err[-1].startswith(f"formation-sim: {path}: (initial state): ") and "t = 0 s" in err[-1]
    assert not out.exists()


# --------------------------------------------------------------------------- 3. broken blocks, solver failure


def _rho_breaking_at(t_break, how):
    """rho_y = sin(0.1 t), which turns into NaN / raises after t_break."""
    def f(t):
        if t >= t_break:
            if how == "raise":
                raise ZeroDivisionError("rho broke")
            return math.nan
        return math.sin(0.1 * t)

    def d1(t):
        return f(t) * 0 + 0.1 * math.cos(0.1 * t)

    def d2(t):
        return f(t) * 0 - 0.01 * math.sin(0.1 * t)

    return basis(f, d1, d2, text=f"sin(0.1*t) until {t_break}")


def _with_rho(sc, rho_y):
    import dataclasses

    return sc.replace(reference=dataclasses.replace(sc.reference, rho=(sc.reference.rho[0], rho_y)))


def _small_paper(t_final=3.0):
    return default_scenario().with_simulation(t_final=t_final, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("how", ["nan", "raise"])
def test_block_breaking_is_reported_with_the_time(how):
    sc = _with_rho(_small_paper(), _rho_breaking_at(1.0, how))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and no numpy warning on the way
        res = simulate(build_formation(None, sc), raise_on_fault=False)
    assert res.complete is False
    f = res.fault
    assert 0.9 < f.t <= 1.0 + 0.05, f
    assert f"{f.t:.6g}" in f.message
    if how == "raise":
        assert f.cause == "solver_error" and "ZeroDivisionError" in f.message
    else:
        assert f.cause in ("non_finite", "non_finite_state", "non_finite_output")
    _assert_finite(res.response)
    assert 0.8 < res.response.time[-1] <= f.t


def test_scipy_lu_failing_on_nan_is_a_solver_error_with_its_cause():
    """BDF factors its Newton matrix with scipy.linalg.lu_factor (dense) or splu (sparse):
    on a NaN they raise ValueError / RuntimeError. That is the numbers failing: a
    solver_error fault, with scipy's exception chained as the cause."""
    import scipy.sparse as sp

    sc = _with_rho(_small_paper(), _rho_breaking_at(1.0, "nan"))
    n = build_formation(None, sc).nstates
    cases = [(None, ValueError, "array must not contain infs or NaNs"),
             (sp.csc_matrix(np.ones((n, n))), RuntimeError, "Factor is exactly singular")]
    for sparsity, kind, text in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            with pytest.raises(SimulationFault) as exc:
                simulate(build_formation(None, sc), method="BDF", jac_sparsity=sparsity)
        f = exc.value.result.fault
        assert f.cause == "solver_error" and 0.9 < f.t <= 1.0, f
        assert f"{kind.__name__}: {text}" in f.message
        assert type(exc.value.__cause__) is kind and str(exc.value.__cause__) == text
        assert f.error is exc.value.__cause__ and "error" not in f.to_dict()


def _rho_with_a_bug_at(t_break):
    def f(t):
        if t >= t_break:
            return "0.1" * math.sin(0.1 * t)  # TypeError: can't multiply sequence by float
        return math.sin(0.1 * t)

    return basis(f, lambda t: 0.1 * math.cos(0.1 * t), lambda t: -0.01 * math.sin(0.1 * t),
                 text=f"sin(0.1*t), a bug from {t_break}")


@pytest.mark.parametrize("raise_on_fault", [True, False])
def test_a_bug_in_a_block_propagates_and_is_no_fault(raise_on_fault):
    sc = _with_rho(_small_paper(), _rho_with_a_bug_at(1.0))
    with pytest.raises(TypeError, match="can't multiply sequence"):
        simulate(build_formation(None, sc), raise_on_fault=raise_on_fault)


@pytest.mark.parametrize("engine", ["blocks", "fused"])
@pytest.mark.parametrize("method", ["LSODA", "BDF"])
@pytest.mark.parametrize("bug", [TypeError, AttributeError, KeyError, NotImplementedError,
                                 ValueError, RuntimeError])
def test_a_bug_in_an_engines_rhs_propagates(engine, method, bug):
    """What the engine's own code raises (even a ValueError or RuntimeError: only scipy's LU
    and python-control raise those as numerical failures) reaches the caller unchanged."""
    eng = build_system(engine, None, _small_paper(2.0))
    rhs = eng.rhs

    def broken(t, x):
        if t > 0.5:
            raise bug("an engine bug")
        return rhs(t, x)

    eng.rhs = broken
    with pytest.raises(bug, match="an engine bug"):
        simulate(eng, method=method, raise_on_fault=False)


def test_finite_time_blow_up_is_a_solver_failure_not_nan():
    """rho_y = 1/(1.5 - t): the reference itself escapes to infinity at t = 1.5 s.

    (A file cannot say this: the reader probes rho on the horizon. From Python
    it can, and LSODA then takes zero-length steps forever unless stopped.)
    """
    rho_y = basis(lambda t: 1.0 / (1.5 - t), lambda t: 1.0 / (1.5 - t) ** 2,
                  lambda t: 2.0 / (1.5 - t) ** 3, text="1/(1.5-t)")
    sc = _with_rho(_small_paper(3.0), rho_y).without_obstacles()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow on the way is expected
        res = simulate(build_formation(None, sc), raise_on_fault=False)
    assert res.complete is False
    assert 1.0 < res.fault.t <= 1.5 + 1e-9, res.fault
    # With scipy 1.17 LSODA stalls first (zero-length steps); with scipy 1.11 it steps on
    # and the first non-finite value is caught in the outputs. Either is reported.
    assert ((res.fault.cause == "solver_failure" and "stalled" in res.fault.message)
            or res.fault.cause in ("non_finite_output", "non_finite_state")), res.fault
    assert f"t = {res.fault.t:.6g} s" in res.fault.message
    _assert_finite(res.response)
    assert res.response.time[-1] <= res.fault.t


# --------------------------------------------------------------------------- 4. zero-input first pass


def _gains(mu, gamma=1.0):
    return ControllerGains(k1=2.0, k2=2.0, P=0.5, mu=mu, offset=(3.0, -5.0), wheel_radius=0.25,
                           half_axle=0.75, gamma=gamma)


def _rho():
    return parse_expression("t"), parse_expression("sin(0.1*t)")


FACTORIES = {
    "robot": lambda: make_robot("robot_r1", 0.25, 0.75),
    "transformer": lambda: make_transformer("transformer_r1", 0.1, 1.0),
    "transformer-wide": lambda: make_transformer("transformer_r1", 2.0, 1.5),
    "field-none": lambda: make_obstacle_field("field_r1"),
    "field-at-origin": lambda: make_obstacle_field("field_r1", Obstacles([[0.0, 0.0]], 0.5, 2.0, 1.0)),
    "field-origin-and-others": lambda: make_obstacle_field(
        "field_r1", Obstacles([[0.0, 0.0], [1.0, 0.0], [0.0, -1.5]], [0.5, 0.2, 0.1], [2.0, 1.0, 3.0],
                              [1.0, 3.0, 0.5]), offset=(3.0, -5.0)),
    "controller-pinned": lambda: make_controller("controller_r1", _gains(1.0), lu_row=[1.0]),
    "controller-pinned-neighbours": lambda: make_controller("controller_r1", _gains(1.0),
                                                            [("r2", 1.0), ("r3", 2.5)],
                                                            lu_row=[4.5, -1.0, -2.5]),
    "controller-estimating": lambda: make_controller("controller_r2", _gains(0.0, 4.0), [("r1", 1.0)],
                                                     lu_row=[1.0, -1.0]),
    "controller-estimating-3-neighbours": lambda: make_controller(
        "controller_r2", _gains(0.0), [("r1", 1.0), ("r3", 0.3), ("r4", 2.0)],
        lu_row=[3.3, -1.0, -0.3, -2.0]),
    "controller-estimated-heading": lambda: make_controller(
        "controller_r2", _gains(0.0), [("r1", 1.0)], heading="estimated", lu_row=[1.0, -1.0]),
    "estimator": lambda: make_estimator("estimator_r2", 4.0),
    "reference": lambda: make_reference("reference", _rho(), (1.0, 10.0)),
    "reference-circle": lambda: make_reference(
        "reference", (parse_expression("cos(t)"), parse_expression("sin(t)")), (2.0, 2.0), (1.0, -1.0)),
}


@pytest.mark.parametrize("name", list(FACTORIES))
def test_zero_input_first_pass_is_finite(name):
    blk = FACTORIES[name]()
    x = np.zeros(blk.nstates)
    u = np.zeros(blk.ninputs)
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        y = blk.output(0.0, x, u)
        assert np.all(np.isfinite(y)), (name, y)
        if blk.nstates:
            dx = blk.dynamics(0.0, x, u)
            assert np.all(np.isfinite(dx)), (name, dx)
        # and a half-propagated pass: ones in some inputs, zeros elsewhere
        for k in range(blk.ninputs):
            u1 = u.copy()
            u1[k] = 1.0
            assert np.all(np.isfinite(blk.output(0.0, x, u1))), (name, k)


def test_controller_zero_pass_is_a_flag_not_a_number():
    g = _gains(0.0)
    ctl = make_controller("controller_r2", g, [("r1", 1.0)], lu_row=[1.0, -1.0])
    with np.errstate(all="raise"):
        y = ctl.output(0.0, [], np.zeros(len(controller_inputs(["r1"], pinned=False))))
    out = dict(zip(ctl.output_labels, y))
    assert out["fault"] == 3 and out["w_r"] == 0 and out["w_l"] == 0 and out["zeta_dot"] == 0


def test_field_at_the_centre_is_a_collision_flag():
    blk = make_obstacle_field("field_r1", Obstacles([[0.0, 0.0]], 0.5, 2.0, 1.0))
    with np.errstate(all="raise"):
        y = dict(zip(blk.output_labels, blk.output(0.0, [], [0.0, 0.0])))
    assert y["inside"] == 1 and y["Ex"] == 0 and y["Jxx"] == 0


def _four_robot_scenario():
    doc = trap_doc(1.0)
    doc["graph"]["edges"] = [["leader", "r1"], ["r1", "r2"], ["r2", "r3"], ["r3", "r2"],
                             ["r1", "r4", 0.5], ["r4", "r3", 2.0], ["leader", "r4"]]
    doc["robots"] += [{"name": "r3", "pose": [-2.0, 2.0, 1.0], "offset": [2.0, -2.0], **ROBOT},
                      {"name": "r4", "pose": [-1.0, 1.0, -1.0], "offset": [1.0, -1.0], **ROBOT}]
    doc["obstacles"].append({"center": [0.0, 0.0], "inner_radius": 0.05, "outer_radius": 0.08})
    return parse_scenario(doc, source="four")


@pytest.mark.parametrize("fast", [True, False], ids=["ordered", "plain"])
@pytest.mark.parametrize("which", ["paper", "four-robots-obstacle-at-origin"])
def test_whole_system_zero_state_pass_is_finite(fast, which):
    sc = default_scenario() if which == "paper" else _four_robot_scenario()
    sys_ = build_formation(None, sc)
    if fast:
        sys_ = ordered(sys_)
    sys_._update_params(None)
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        for x in (np.zeros(sys_.nstates), initial_state(sys_)):
            y = sys_._out(0.0, x, np.zeros(0))
            dx = sys_._rhs(0.0, x, np.zeros(0))
            assert np.all(np.isfinite(y)) and np.all(np.isfinite(dx))


# --------------------------------------------------------------------------- 5. no algebraic loop


@pytest.mark.parametrize("which", ["paper", "four-robots-obstacle-at-origin"])
def test_input_output_response_on_plain_system(which):
    sc = default_scenario() if which == "paper" else _four_robot_scenario()
    sys_ = build_formation(None, sc)
    assert type(sys_) is ct.InterconnectedSystem
    T = np.linspace(0.0, 0.1, 5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resp = ct.input_output_response(sys_, T, X0=initial_state(sys_), solve_ivp_method="LSODA",
                                        solve_ivp_kwargs=dict(rtol=1e-6, atol=1e-8))
    assert not [w for w in caught if "algebraic loop" in str(w.message)]
    assert resp.success is True
    assert np.all(np.isfinite(resp.outputs)) and resp.outputs.shape[1] == T.size
    # and the same trajectory as simulate() on the ordered system
    res = simulate(build_formation(None, sc), 0.1, output_step=0.025, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(res.response.states, resp.states, atol=1e-4)


# --------------------------------------------------------------------------- 6. robot names with "_"


def _underscore_names():
    """Robots named ``wing_left`` and ``wing_right``: the scenario reader allows
    ``_``, and no report may cut a name at it (both would read ``wing``)."""
    doc = trap_doc(2.0)
    doc["graph"]["edges"] = [["leader", "wing_left"], ["wing_left", "wing_right"]]
    doc["robots"][0]["name"], doc["robots"][1]["name"] = "wing_left", "wing_right"
    return parse_scenario(doc, source="names")


@pytest.mark.parametrize("engine", ["blocks", "fused"])
def test_faults_name_robots_with_underscores(engine):
    from formation.engines import build_system

    sc = _underscore_names()
    sys_ = build_system(engine, scenario=sc)
    c = sc.obstacles[0].center
    res = simulate(sys_, 1.0, x0={"robot_wing_right_x": c[0], "robot_wing_right_y": c[1],
                                  "transformer_wing_right_zeta": 0.0}, raise_on_fault=False)
    assert (res.fault.robot, res.fault.cause) == ("wing_right", "collision")


def test_non_finite_output_names_the_robot_with_underscores():
    # an engine (the driver's public protocol) whose output wing_right_x turns NaN at t >= 1
    from formation.engines import build_system

    inner = build_system("fused", scenario=_underscore_names())

    class Breaking:
        def __getattr__(self, name):
            return getattr(inner, name)

        def outputs(self, t, X):
            Y = inner.outputs(t, X)
            Y[inner.output_labels.index("wing_right_x"), np.asarray(t) >= 1.0] = np.nan
            return Y

    res = simulate(Breaking(), 2.0, output_step=0.5, raise_on_fault=False)
    f = res.fault
    assert (f.robot, f.cause, f.t) == ("wing_right", "non_finite_output", 1.0)
    assert "wing_right_x" in f.message and res.t.tolist() == [0.0, 0.5]


def _raised_from(module, exc):
    """``exc`` as raised by code whose module is ``module`` (its frame's ``__name__``)."""
    scope = {"__name__": module, "exc": exc}
    exec(compile("def boom():\n    raise exc\n", f"<{module}>", "exec"), scope)  # noqa: S102
    try:
        scope["boom"]()
    except BaseException as caught:  # noqa: BLE001 - handed back to be classified
        return caught
    raise AssertionError("boom did not raise")


@pytest.mark.parametrize("module, exc, numerical", [
    ("control.nlsys", RuntimeError("algebraic loop detected"), True),
    ("control.nlsys", ValueError("inconsistent shape"), False),  # python-control's bug report
    ("scipy.linalg._decomp_lu", ValueError("array must not contain infs or NaNs"), True),
    ("scipy.sparse.linalg._dsolve.linsolve", RuntimeError("Factor is exactly singular"), True),
    ("scipy.integrate._ivp.bdf", ValueError("`jac` is expected to have shape (4, 4)"), False),
    ("formation.engines.fused", RuntimeError("an engine's own check"), False),
    ("formation.engines.fused", NotImplementedError("not yet"), False),
    ("formation.engines.fused", ZeroDivisionError("float division by zero"), True),
    ("blocks.controller", OverflowError("math range error"), True),
    ("blocks.controller", np.linalg.LinAlgError("Singular matrix"), True),
    ("scipy.linalg._basic", TypeError("unsupported operand"), False),
])
def test_numerical_failures_are_told_from_bugs_by_kind_and_origin(module, exc, numerical):
    from formation.faults import is_numerical_failure

    assert is_numerical_failure(_raised_from(module, exc)) is numerical


def test_first_fault_takes_the_engines_float_codes_in_time_then_graph_order():
    """formation.faults.first_fault on the law's ``fault`` output as the engines give it
    (floats, robots x times): the first time with any robot not OK, and at that time the
    first robot in graph order; all OK (0.0) is no fault."""
    from blocks.controller import FaultCode
    from formation.faults import Cause, first_fault

    ok, fold, coll = float(FaultCode.OK), float(FaultCode.FOLD), float(FaultCode.COLLISION)
    codes = np.array([[ok, ok, fold, fold],
                      [ok, ok, ok, coll],
                      [ok, ok, coll, ok]])
    j, fault = first_fault([0.0, 0.5, 1.0, 1.5], codes, ["a", "b", "c"])
    assert (j, fault.t, fault.robot, fault.cause) == (2, 1.0, "a", Cause.FOLD)
    j, fault = first_fault([0.0, 0.5, 1.0, 1.5], codes[1:], ["b", "c"])
    assert (j, fault.robot, fault.cause) == (2, "c", Cause.COLLISION)
    assert first_fault([0.0, 0.5], np.zeros((3, 2)), ["a", "b", "c"]) == (None, None)
