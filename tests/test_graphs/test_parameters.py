"""Per-robot values never share a parameter key (STYLE.md, "Parameters shared across blocks").

python-control merges the ``params`` of every block of an interconnect into
one dict, last one wins. Three robots with different omega1, omega2, wheel
radius, half axle, gamma, offset, pinning and P are built into one closed
loop; every block inside it, and the closed loop itself, must behave with
that robot's own values. The expectations are written here from (2), (3),
(5), (15) and the corrected (13) (docs/departures.md §3-§5, §10).
"""

import math

import numpy as np
import pytest

from graphs.builder import build_formation, initial_state
from graphs.scenario import parse_scenario

ROBOTS = {
    # name: omega1, omega2, wheel radius, half axle, gamma, offset, pose, zeta
    "r1": dict(omega1=0.1, omega2=1.0, wheel_radius=0.25, half_axle=0.75, gamma=4.0,
               offset=[2.0, 3.0], pose=[1.0, 1.0, 1.0], zeta=0.1),
    "r2": dict(omega1=0.35, omega2=0.4, wheel_radius=0.11, half_axle=0.3, gamma=1.7,
               offset=[-1.5, 0.5], pose=[0.2, -2.0, -2.4], zeta=2.0,
               a_hat=[0.9, 8.0], d_hat=[0.3, -0.6]),
    "r3": dict(omega1=0.6, omega2=1.45, wheel_radius=0.4, half_axle=1.1, gamma=6.5,
               offset=[3.0, -5.0], pose=[-3.0, 4.0, 2.9], zeta=-1.2,
               a_hat=[1.3, 11.0], d_hat=[-0.4, 0.2]),
}
# leader -> r1 (mu = 1.5) -> r2 <-> r3 (a cycle), r1 -> r3 (weight 2.5), r3 -> r2 (0.8)
EDGES = [["leader", "r1", 1.5], ["r1", "r2"], ["r2", "r3"], ["r1", "r3", 2.5], ["r3", "r2", 0.8]]
OBSTACLE = dict(center=[10.0, 3.0], inner_radius=0.5, outer_radius=2.5, strength=1.3)
K1, K2 = 1.7, 2.3


def scenario_doc():
    return {
        "simulation": {"t_final": 5.0, "output_step": 0.05},
        "gains": {"k1": K1, "k2": K2, "P": "alternative"},
        "reference": {"rho": ["t", "sin(0.1*t)"], "a": [1.0, 10.0], "d": [0.0, 0.0]},
        "graph": {"leader": "leader", "edges": EDGES},
        "robots": [{"name": n, **v} for n, v in ROBOTS.items()],
        "obstacles": [OBSTACLE],
    }


@pytest.fixture(scope="module")
def sys3():
    sc = parse_scenario(scenario_doc(), source="test_parameters")
    return build_formation(scenario=sc)


def block(sys, name):
    (b,) = [s for s in sys.syslist if s.name == name]
    return b


# ---------------------------------------------------------------- equations, written here

def h_ref(zeta, w1, w2):
    h3 = w2 * math.cos(zeta)
    return (w1 * math.sin(zeta) * math.sin(h3) / h3,
            w1 * math.sin(zeta) * (1 - math.cos(h3)) / h3, h3)


def dh_ref(zeta, w1, w2, d=1e-6):
    hp, hm = np.array(h_ref(zeta + d, w1, w2)), np.array(h_ref(zeta - d, w1, w2))
    return (hp - hm) / (2 * d)


def R(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def dR(a):
    return np.array([[-math.sin(a), -math.cos(a)], [math.cos(a), -math.sin(a)]])


def field_ref(p):
    c = np.array(OBSTACLE["center"])
    r, Ro, zt = OBSTACLE["inner_radius"], OBSTACLE["outer_radius"], OBSTACLE["strength"]
    d = np.asarray(p) - c
    L = np.hypot(*d)
    if not r < L < Ro:
        return np.zeros(2)
    x = zt * (L - r) / (L - Ro)
    return math.exp(x) / -math.expm1(x) * d / L  # (7)-(8), E n


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def P_alternative():
    """p = (L + U)^-T 1 (docs/departures.md §11) from the edge list."""
    names = list(ROBOTS)
    A = np.zeros((3, 3))
    mu = np.zeros(3)
    for e in EDGES:
        w = e[2] if len(e) == 3 else 1.0
        if e[0] == "leader":
            mu[names.index(e[1])] = w
        else:
            A[names.index(e[1]), names.index(e[0])] = w
    M = np.diag(A.sum(1) + mu) - A
    return dict(zip(names, np.linalg.solve(M.T, np.ones(3)))), A, mu


# ---------------------------------------------------------------- the merged params

def test_interconnect_params_have_no_per_robot_keys(sys3):
    params = dict(getattr(sys3, "params", {}) or {})
    for b in sys3.syslist:
        params.update({f"{b.name}:{k}": v for k, v in (b.params or {}).items()})
    # no block publishes a parameter at all, so nothing can be merged over
    assert params == {}, params


def test_each_transformer_uses_its_own_omegas(sys3):
    u = [0.7, -1.3, 0.45, 0.9]  # the same input to every robot's transformer
    zeta = 0.83
    outs = {}
    for n, spec in ROBOTS.items():
        y = block(sys3, f"transformer_{n}").output(0.0, [zeta], u)
        h1, h2, h3 = h_ref(zeta, spec["omega1"], spec["omega2"])
        tb = u[2] - h3
        s = np.array(u[:2]) + R(tb) @ [h1, h2]
        np.testing.assert_allclose(y[:7], [*s, tb, zeta, h1, h2, h3], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(y[7:], dh_ref(zeta, spec["omega1"], spec["omega2"]),
                                   rtol=1e-7, atol=1e-10)
        outs[n] = y
    assert len({tuple(np.round(y, 12)) for y in outs.values()}) == 3


def test_each_robot_uses_its_own_wheel_radius_and_axle(sys3):
    x, u = [0.5, -0.2, 1.1], [2.2, 0.6]
    for n, spec in ROBOTS.items():
        r, b = spec["wheel_radius"], spec["half_axle"]
        exp = [r * (u[0] + u[1]) / 2 * math.cos(x[2]), r * (u[0] + u[1]) / 2 * math.sin(x[2]),
               r * (u[0] - u[1]) / (2 * b)]
        np.testing.assert_allclose(block(sys3, f"robot_{n}").dynamics(0.0, x, u), exp,
                                   rtol=1e-14)


def test_each_estimator_uses_its_own_gamma(sys3):
    u = [0.12, -0.31, 7.0, 0.4]  # z_x, z_y, rho_x, rho_y
    for n in ("r2", "r3"):
        g = ROBOTS[n]["gamma"]
        exp = [-g * u[2] * u[0], -g * u[3] * u[1], -g * u[0], -g * u[1]]
        np.testing.assert_allclose(block(sys3, f"estimator_{n}").dynamics(0.0, np.zeros(4), u),
                                   exp, rtol=1e-15)
    assert "estimator_r1" not in [b.name for b in sys3.syslist]  # r1 is pinned


def test_each_field_uses_its_own_offset(sys3):
    p = [11.1, 4.2]  # inside the obstacle's ring
    E = field_ref(p)
    assert np.linalg.norm(E) > 0.01
    for n, spec in ROBOTS.items():
        y = block(sys3, f"field_{n}").output(0.0, [], p)
        np.testing.assert_allclose(y[:2], E, rtol=1e-12)
        np.testing.assert_allclose(y[6:8], np.array(p) + spec["offset"] - E, rtol=1e-13)


def controller_input_values(ctrl, spec, zeta, seed):
    """A consistent, non-trivial input vector for one controller, by input label."""
    rng = np.random.default_rng(seed)
    w1, w2 = spec["omega1"], spec["omega2"]
    th = 0.6
    h1, h2, h3 = h_ref(zeta, w1, w2)
    dh1, dh2, dh3 = dh_ref(zeta, w1, w2)
    J = np.array([[0.21, -0.07], [-0.07, 0.13]])  # symmetric, as every J_E (a Hessian-like sum)
    t = 3.3
    vals = dict(sx=10.4, sy=4.1, theta_bar=th - h3, theta=th, h1=h1, h2=h2, dh1=dh1, dh2=dh2,
                dh3=dh3, Ex=0.31, Ey=-0.12, Jxx=J[0, 0], Jxy=J[0, 1], Jyy=J[1, 1],
                inside=0.0, sr_x=t, sr_y=10 * math.sin(0.1 * t), vr_x=1.0,
                vr_y=math.cos(0.1 * t), theta_r=math.atan2(math.cos(0.1 * t), 1.0) + 2.9,
                theta_r_dot=-0.07, rho_x=t, rho_y=math.sin(0.1 * t), rho_dot_x=1.0,
                rho_dot_y=0.1 * math.cos(0.1 * t), a_hat_x=0.93, a_hat_y=7.7, d_hat_x=0.21,
                d_hat_y=-0.35)
    for lbl in ctrl.input_labels:
        if lbl.startswith("m_"):
            vals[lbl] = rng.uniform(-3, 3) + (10.0 if lbl.startswith("m_x") else 3.0)
    return vals


def expected_controller(vals, spec, P, mu, neigh, J):
    """The defining properties of the corrected (13), written from the equations."""
    q = np.array(spec["offset"])
    m = np.array([vals["sx"], vals["sy"]]) + q - np.array([vals["Ex"], vals["Ey"]])
    sr = np.array([vals["sr_x"], vals["sr_y"]])
    z = mu * (m - sr)
    for j, a in neigh:
        z = z + a * (m - np.array([vals[f"m_x_{j}"], vals[f"m_y_{j}"]]))
    rho = np.array([vals["rho_x"], vals["rho_y"]])
    if mu > 0:
        ff, e = np.array([vals["vr_x"], vals["vr_y"]]), m - sr
    else:
        ah = np.array([vals["a_hat_x"], vals["a_hat_y"]])
        dh = np.array([vals["d_hat_x"], vals["d_hat_y"]])
        g = spec["gamma"]
        rho_dot = np.array([vals["rho_dot_x"], vals["rho_dot_y"]])
        ff = rho_dot * ah + rho * (-g * rho * z) + (-g * z)  # d/dt (rho ⊙ a_hat + d_hat)
        e = m - (rho * ah + dh)
    W = -K2 * wrap(vals["theta_bar"] - vals["theta_r"]) + vals["theta_r_dot"]
    Omega0 = -K1 * P * z + ff
    return m, z, e, W, Omega0


def test_each_controller_uses_its_own_constants(sys3):
    """For each controller at a common input: its wheel speeds, fed to robot i's
    (2) with robot i's r and b, give theta_bar_dot = W and (I - J_E) s_bar_dot = Omega0."""
    Pd, A, mu = P_alternative()
    names = list(ROBOTS)
    np.testing.assert_allclose([sys3.formation.P[n] for n in names], [Pd[n] for n in names],
                               rtol=1e-12)
    zeta = 0.83
    wheel = {}
    for i, (n, spec) in enumerate(ROBOTS.items()):
        ctrl = block(sys3, f"controller_{n}")
        vals = controller_input_values(ctrl, spec, zeta, seed=i)
        u = np.array([vals[lbl] for lbl in ctrl.input_labels])
        y = dict(zip(ctrl.output_labels, ctrl.output(0.0, [], u)))
        assert y["fault"] == 0.0
        neigh = [(names[k], A[i, k]) for k in range(3) if A[i, k] > 0]
        J = np.array([[vals["Jxx"], vals["Jxy"]], [vals["Jxy"], vals["Jyy"]]])
        m, z, e, W, Omega0 = expected_controller(vals, spec, Pd[n], mu[i], neigh, J)
        np.testing.assert_allclose([y["m_x"], y["m_y"]], m, rtol=1e-14)
        np.testing.assert_allclose([y["z_x"], y["z_y"]], z, rtol=1e-13)
        np.testing.assert_allclose([y["e_x"], y["e_y"]], e, rtol=1e-13)
        # what the robot does with these commands, from (2) and the derivative of (5)
        r, b = spec["wheel_radius"], spec["half_axle"]
        v = r * (y["w_r"] + y["w_l"]) / 2
        om = r * (y["w_r"] - y["w_l"]) / (2 * b)
        zd = y["zeta_dot"]
        th, tb = vals["theta"], vals["theta_bar"]
        tb_dot = om - vals["dh3"] * zd
        s_bar_dot = (v * np.array([math.cos(th), math.sin(th)])
                     + R(tb) @ [vals["dh1"], vals["dh2"]] * zd
                     + dR(tb) @ [vals["h1"], vals["h2"]] * tb_dot)
        assert tb_dot == pytest.approx(W, rel=1e-12)
        np.testing.assert_allclose((np.eye(2) - J) @ s_bar_dot, Omega0, rtol=1e-10, atol=1e-12)
        wheel[n] = (y["w_r"], y["w_l"])
    assert len(set(wheel.values())) == 3


def test_closed_loop_evaluates_each_robot_with_its_own_values(sys3):
    """Through the interconnect (whose evaluation pushes the merged params into
    every block, as a simulation does): outputs and state derivatives of every
    robot at one state vector match the independent formulas with that robot's
    constants. Robot r2 is moved into the obstacle's ring so J_E matters."""
    x0 = initial_state(sys3, {"robot_r2_x": 11.0, "robot_r2_y": 4.3})
    poses = {n: list(spec["pose"]) for n, spec in ROBOTS.items()}
    poses["r2"][:2] = [11.0, 4.3]
    sys3._update_params(None)  # what simulate() and input_output_response do
    y = dict(zip(sys3.output_labels, sys3.output(0.7, x0, [])))
    dx = dict(zip(sys3.state_labels, sys3.dynamics(0.7, x0, [])))
    Pd, A, mu = P_alternative()
    names = list(ROBOTS)
    m_all = {}
    for n, spec in ROBOTS.items():
        xr, yr, th = poses[n]
        h1, h2, h3 = h_ref(spec["zeta"], spec["omega1"], spec["omega2"])
        tb = th - h3
        s = np.array([xr, yr]) + R(tb) @ [h1, h2]
        np.testing.assert_allclose([y[f"{n}_sx"], y[f"{n}_sy"], y[f"{n}_theta_bar"]],
                                   [*s, tb], rtol=1e-12)
        E = field_ref(s)
        np.testing.assert_allclose([y[f"{n}_Ex"], y[f"{n}_Ey"]], E, rtol=1e-12, atol=1e-15)
        m_all[n] = s + spec["offset"] - E
        np.testing.assert_allclose([y[f"{n}_m_x"], y[f"{n}_m_y"]], m_all[n], rtol=1e-13)
    assert np.linalg.norm([y["r2_Ex"], y["r2_Ey"]]) > 0.01  # the field is active for r2
    for i, (n, spec) in enumerate(ROBOTS.items()):
        th = poses[n][2]
        zeta = spec["zeta"]
        h1, h2, h3 = h_ref(zeta, spec["omega1"], spec["omega2"])
        dh1, dh2, dh3 = dh_ref(zeta, spec["omega1"], spec["omega2"])
        tb = th - h3
        r, b = spec["wheel_radius"], spec["half_axle"]
        wr, wl = y[f"{n}_w_r"], y[f"{n}_w_l"]
        v, om = r * (wr + wl) / 2, r * (wr - wl) / (2 * b)
        np.testing.assert_allclose(
            [dx[f"robot_{n}_x"], dx[f"robot_{n}_y"], dx[f"robot_{n}_theta"]],
            [v * math.cos(th), v * math.sin(th), om], rtol=1e-13)
        zd = dx[f"transformer_{n}_zeta"]
        assert zd == pytest.approx(y[f"{n}_zeta_dot"], rel=1e-15)
        # (14): theta_bar_dot = W
        W = -K2 * wrap(tb - y["ref_theta_r"]) + y["ref_theta_r_dot"]
        assert om - dh3 * zd == pytest.approx(W, rel=1e-8)
        # z_i with this robot's weights and pinning gain
        sr = np.array([y["ref_sr_x"], y["ref_sr_y"]])
        z = mu[i] * (m_all[n] - sr) + sum(A[i, k] * (m_all[n] - m_all[names[k]]) for k in range(3))
        np.testing.assert_allclose([y[f"{n}_z_x"], y[f"{n}_z_y"]], z, rtol=1e-12)
        # (I - J_E) s_bar_dot = Omega0 with this robot's P_i, gamma_i (docs/departures.md §10)
        s_bar = np.array([y[f"{n}_sx"], y[f"{n}_sy"]])
        hh = 1e-6
        J = np.column_stack([(field_ref(s_bar + hh * e) - field_ref(s_bar - hh * e)) / (2 * hh)
                             for e in np.eye(2)])
        s_bar_dot = (v * np.array([math.cos(th), math.sin(th)]) + R(tb) @ [dh1, dh2] * zd
                     + dR(tb) @ [h1, h2] * (om - dh3 * zd))
        rho = np.array([y["ref_rho_x"], y["ref_rho_y"]])
        if mu[i] > 0:
            ff = np.array([y["ref_vr_x"], y["ref_vr_y"]])
        else:
            g = spec["gamma"]
            ah = np.array([y[f"{n}_a_hat_x"], y[f"{n}_a_hat_y"]])
            ff = np.array([y["ref_rho_dot_x"], y["ref_rho_dot_y"]]) * ah - g * rho * rho * z - g * z
            np.testing.assert_allclose(
                [dx[f"estimator_{n}_{k}"] for k in ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")],
                [*(-g * rho * z), *(-g * z)], rtol=1e-13)
        Omega0 = -K1 * Pd[n] * z + ff
        np.testing.assert_allclose((np.eye(2) - J) @ s_bar_dot, Omega0, rtol=1e-6,
                                   atol=1e-6 * np.abs(Omega0).max())
