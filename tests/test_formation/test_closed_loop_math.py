"""The closed loop against (14), the definition of e_i, the Lyapunov function (16)/(19)
and the paper's Section 4 result (docs/departures.md §4, §5, §9, §10).

Everything is computed from logged signals of ``formation.simulate.simulate``;
derivatives are central finite differences of those signals. The comparison
tolerance is tied to the two error sources:

- the finite-difference truncation, estimated pointwise by Richardson
  (the 4th-order stencil at steps h and 2h differ by 15x its error);
- the solver: a state error of rtol*|x| + atol in the logged signal becomes
  (rtol*|x| + atol)/h in its difference quotient.

Runs (module-scoped, shared by the tests):

- the paper's example without obstacles, 0-8 s at rtol 1e-10 (for (14));
- the paper's example without obstacles, 0-100 s at the scenario's solver
  settings (Lyapunov function, Section 4 result);
- three robots with a cycle r2 <-> r3 and an obstacle on r3's path, 0-9 s at
  rtol 1e-10 (for (14) with an active field).
"""

import math
import warnings

import numpy as np
import pytest

from graphs.builder import build_formation
from graphs.lemma1 import Lemma1Warning
from graphs.scenario import default_scenario, parse_scenario
from formation.simulate import simulate

STEP = 0.01
TIGHT = dict(rtol=1e-10, atol=1e-12)


def cycle3_doc():
    return {
        "simulation": {"t_final": 9.0, "output_step": STEP},
        "gains": {"k1": 2.0, "k2": 1.5},
        "reference": {"rho": ["t", "sin(0.1*t)"], "a": [1.0, 10.0]},
        "graph": {"leader": "leader",
                  "edges": [["leader", "r1"], ["r1", "r2"], ["r3", "r2"], ["r2", "r3"]]},
        "robots": [
            {"name": "r1", "pose": [-1.5, -2.5, 0.3], "zeta": 0.4, "offset": [2.0, 3.0],
             "wheel_radius": 0.25, "half_axle": 0.75, "omega1": 0.1, "omega2": 1.0},
            {"name": "r2", "pose": [-3.2, 4.6, 0.9], "zeta": -0.7, "offset": [3.0, -5.0],
             "wheel_radius": 0.2, "half_axle": 0.6, "omega1": 0.15, "omega2": 0.8,
             "gamma": 2.0, "a_hat": [0.9, 9.0], "d_hat": [0.2, -0.3]},
            {"name": "r3", "pose": [-2.0, 1.5, -0.4], "zeta": 1.9, "offset": [2.0, -1.0],
             "wheel_radius": 0.3, "half_axle": 0.7, "omega1": 0.12, "omega2": 1.2,
             "gamma": 3.0, "a_hat": [1.1, 10.5], "d_hat": [-0.1, 0.1]},
        ],
        # r3's target s_r - q3 = (t - 2, 10 sin(0.1 t) + 1) passes 0.5 m from it near t = 6
        "obstacles": [{"center": [4.3, 6.2], "inner_radius": 0.4, "outer_radius": 1.8,
                       "strength": 1.0}],
    }


class Run:
    """A simulation plus what the checks need, by name."""

    def __init__(self, sys, res, rtol, atol):
        self.sys, self.res, self.rtol, self.atol = sys, res, rtol, atol
        self.t = res.t
        self.sc = sys.formation.scenario
        self.X = np.asarray(res.response.states)

    def __getitem__(self, label):
        return self.res.signal(label)

    def state_scale(self):
        return float(np.abs(self.X).max())


def _run(sys, t_final, **solver):
    res = simulate(sys, t_final, output_step=STEP, **solver)
    assert res.complete
    return Run(sys, res, res.rtol, res.atol)


@pytest.fixture(scope="module")
def paper_short():
    return _run(build_formation(obstacles=False), 8.0, **TIGHT)


@pytest.fixture(scope="module")
def paper_long():
    return _run(build_formation(obstacles=False), 100.0)


@pytest.fixture(scope="module")
def cycle3():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Lemma1Warning)
        sys = build_formation(scenario=parse_scenario(cycle3_doc(), source="cycle3"))
    return _run(sys, 9.0, **TIGHT)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def d4(y, h, k):
    """4th-order central difference with spacing k h at the interior points 4..n-5."""
    i = np.arange(4, len(y) - 4)
    return (-y[i + 2 * k] + 8 * y[i + k] - 8 * y[i - k] + y[i - 2 * k]) / (12 * k * h), i


def assert_derivative(run, y, rhs, what, safety=10.0):
    """d y/dt (Richardson-extrapolated FD) equals rhs within the FD and solver errors."""
    D1, i = d4(y, STEP, 1)
    D2, _ = d4(y, STEP, 2)
    fd_err = np.abs(D1 - D2) / 15  # error estimate of D1
    D = D1 + (D1 - D2) / 15
    solver_err = (run.rtol * run.state_scale() + run.atol) / STEP
    tol = safety * (fd_err + solver_err)
    res = np.abs(D - rhs[i])
    k = int(np.argmax(res / tol))
    assert np.all(res <= tol), (
        f"{what}: |residual| {res[k]:.3g} > tol {tol[k]:.3g} at t = {run.t[i][k]:.3g} "
        f"(|rhs| up to {np.abs(rhs).max():.3g})")
    return res.max(), np.abs(rhs).max()


def check_error_dynamics(run):
    k1, k2 = run.sc.k1, run.sc.k2
    worst = []
    for n in run.sys.formation.robots:
        P = run.sys.formation.P[n]
        for ax in "xy":
            worst.append(assert_derivative(run, run[f"{n}_e_{ax}"], -k1 * P * run[f"{n}_z_{ax}"],
                                           f"{n}: d e_{ax}/dt = -k1 P z_{ax} (14)"))
        tb = np.unwrap(run[f"{n}_theta_bar"])
        rhs = run["ref_theta_r_dot"] - k2 * wrap(run[f"{n}_theta_bar"] - run["ref_theta_r"])
        worst.append(assert_derivative(run, tb, rhs, f"{n}: d theta_bar/dt = W (14)"))
    return worst


def error_dynamics_miss(sys, robot, axis, t_final=9.0):
    """How far d e/dt of ``robot``'s ``axis`` misses -k1 P z (14) in a tight run of ``sys``
    to ``t_final``: the largest |difference| on the output grid (d4's derivative)."""
    res = simulate(sys, t_final, output_step=STEP, **TIGHT)
    run = Run(sys, res, res.rtol, res.atol)
    P = run.sys.formation.P[robot]
    D, i = d4(run[f"{robot}_e_{axis}"], STEP, 1)
    return np.abs(D - (-run.sc.k1 * P * run[f"{robot}_z_{axis}"])[i]).max()


# ---------------------------------------------------------------- (14)

def test_error_dynamics_14_without_obstacles(paper_short):
    worst = check_error_dynamics(paper_short)
    # the check is not vacuous: the right-hand sides are O(1) over the window
    assert max(r for _, r in worst) > 1.0
    assert max(res for res, _ in worst) < 1e-5


def test_error_dynamics_14_with_obstacle_and_cycle(cycle3):
    run = cycle3
    E = np.hypot(run["r3_Ex"], run["r3_Ey"])
    assert E.max() > 0.01  # the field is active for r3 inside the window
    active = run.t[E > 0.01]
    assert 1.0 < active[0] and active[-1] < 8.0  # and the window covers entry and exit
    assert np.all(run["r3_inside"] == 0)
    assert run.sys.formation.topology.neighbors["r3"]  # r3 hears r2, r2 hears r3
    worst = check_error_dynamics(run)
    assert max(res for res, _ in worst) < 1e-5


def test_obstacle_term_is_far_above_the_tolerance(cycle3):
    """d/dt E_3 along the run: an implementation that dropped the field from the
    feed-forward (the paper's "sum grad E", docs/departures.md §10) would miss (14) by this."""
    run = cycle3
    dEx, _ = d4(run["r3_Ex"], STEP, 1)
    dEy, _ = d4(run["r3_Ey"], STEP, 1)
    assert np.hypot(dEx, dEy).max() > 0.1  # vs residuals < 1e-5 above


# ---------------------------------------------------------------- e_i against its definition

@pytest.mark.parametrize("which", ["paper_long", "cycle3"])
def test_e_is_its_definition(which, request):
    """e = s_bar + q - E - s_hat_r, s_hat_r = s_r (pinned) or rho ⊙ a_hat + d_hat (§5)."""
    run = request.getfixturevalue(which)
    topo = run.sys.formation.topology
    for spec in run.sc.robots:
        n = spec.name
        pinned = topo.mu[topo.index[n]] > 0
        for k, ax in enumerate("xy"):
            if pinned:
                s_hat = run[f"ref_sr_{ax}"]
            else:
                s_hat = run[f"ref_rho_{ax}"] * run[f"{n}_a_hat_{ax}"] + run[f"{n}_d_hat_{ax}"]
            exp = run[f"{n}_s{ax}"] + spec.offset[k] - run[f"{n}_E{ax}"] - s_hat
            np.testing.assert_allclose(run[f"{n}_e_{ax}"], exp, rtol=1e-12, atol=1e-11)
            # and m = s_bar + q - E, the value neighbours receive
            np.testing.assert_allclose(run[f"{n}_m_{ax}"],
                                       run[f"{n}_s{ax}"] + spec.offset[k] - run[f"{n}_E{ax}"],
                                       rtol=1e-13, atol=1e-13)
    assert run.sys.formation.estimating  # at least one robot is not pinned


# ---------------------------------------------------------------- Lyapunov function (16)

def lyapunov(run):
    """V of (16) and the right-hand side of (19), from logged signals."""
    sc, f = run.sc, run.sys.formation
    topo = f.topology
    a_true = np.array(sc.reference.a)
    d_true = np.array(sc.reference.d)
    k1, k2 = sc.k1, sc.k2
    V = np.zeros_like(run.t)
    xi = {"x": [], "y": []}
    xi_th = []
    for spec in sc.robots:  # graph order == scenario order (checked below)
        n = spec.name
        th = wrap(run[f"{n}_theta_bar"] - run["ref_theta_r"])
        V += 0.5 * (run[f"{n}_e_x"] ** 2 + run[f"{n}_e_y"] ** 2 + th**2)
        xi_th.append(th)
        if topo.mu[topo.index[n]] == 0:
            at = a_true[:, None] - np.array([run[f"{n}_a_hat_x"], run[f"{n}_a_hat_y"]])
            dt = d_true[:, None] - np.array([run[f"{n}_d_hat_x"], run[f"{n}_d_hat_y"]])
            V += 0.5 * k1 * f.P[n] / spec.gamma * ((at**2).sum(0) + (dt**2).sum(0))
        for ax in "xy":
            xi[ax].append(run[f"{n}_m_{ax}"] - run[f"ref_sr_{ax}"])
    assert [r.name for r in sc.robots] == list(f.robots)
    P = np.array([f.P[n] for n in f.robots])
    M = topo.L + np.diag(topo.mu)
    Q = P[:, None] * M + (P[:, None] * M).T
    rep = f.lemma1
    Q_rep = rep.Q if rep.P_choice == "paper" else rep.Q_alternative
    np.testing.assert_allclose(Q, Q_rep, rtol=1e-14)
    Vdot = -k2 * (np.array(xi_th) ** 2).sum(0)
    for ax in "xy":
        X = np.array(xi[ax])
        Vdot -= 0.5 * k1 * np.einsum("it,ij,jt->t", X, Q, X)
    return V, Vdot, Q


def test_lyapunov_non_increasing(paper_long):
    run = paper_long
    V, _, Q = lyapunov(run)
    assert np.linalg.eigvalsh(Q)[0] > 0  # Lemma 1 holds for the paper's graph
    w = run.t <= 60.0
    dV = np.diff(V[w])
    print(f"V(0) = {V[0]:.6g}, V(60) = {V[w][-1]:.6g}, largest increase {dV.max():.3g}")
    assert V[0] > 1.0
    assert dV.max() <= 1e-6 * V[0]
    assert V[w][-1] < 0.7 * V[0]  # and it really decreases (slowly: the estimates, §5)


@pytest.mark.parametrize("which", ["paper_short", "cycle3"])
def test_lyapunov_derivative_19(which, request):
    """dV/dt = -(k1/2) sum_axes xi^T Q xi - k2 |xi_theta|^2 with xi_i = m_i - s_r, obstacles
    included (the field enters through m_i and (14) holds with it, docs/departures.md §5, §10)."""
    run = request.getfixturevalue(which)
    V, Vdot, _ = lyapunov(run)
    assert np.all(Vdot <= 1e-12)
    res, scale = assert_derivative(run, V, Vdot, f"{which}: dV/dt (19)", safety=30.0)
    assert scale > 0.5


# ---------------------------------------------------------------- the paper's Section 4

def test_paper_formation_error_without_obstacles(paper_long):
    """|s_i - s_r + q_i| over t in [50, 100]: <= 0.15 for r1, <= 0.26 for r2
    (an independent implementation measured 0.100 and 0.243, docs/departures.md §9)."""
    run = paper_long
    assert run.sc.robots[0].offset == (2.0, 3.0) and run.sc.robots[1].offset == (3.0, -5.0)
    w = (run.t >= 50.0) & (run.t <= 100.0)
    worst = {}
    for spec in run.sc.robots:
        n = spec.name
        err = np.hypot(run[f"{n}_x"] - run["ref_sr_x"] + spec.offset[0],
                       run[f"{n}_y"] - run["ref_sr_y"] + spec.offset[1])
        worst[n] = float(err[w].max())
    print(f"max |s_i - s_r + q_i| on [50, 100]: r1 {worst['r1']:.4f}, r2 {worst['r2']:.4f}")
    assert worst["r1"] <= 0.15
    assert worst["r2"] <= 0.26  # README: 0.2529 (tests/test_formation/test_published_figures.py pins it)
    # bound (21): the real robot stays within omega1 of s_bar, so r1's error is omega1-sized
    assert worst["r1"] >= 0.05


def test_default_scenario_is_the_paper():
    sc = default_scenario()
    assert (sc.k1, sc.k2) == (2.0, 2.0)
    assert sc.reference.a == (1.0, 10.0) and sc.reference.d == (0.0, 0.0)
    r1, r2 = sc.robots
    assert (r1.omega1, r1.omega2, r2.omega1, r2.omega2) == (0.1, 1.0, 0.1, 1.0)
    assert r2.gamma == 4.0 and r2.a_hat == (0.8, 1.2) and r2.d_hat == (0.5, 0.5)
    assert r1.pose == (1.0, 1.0, 1.0) and r2.pose == (1.0, 1.2, 1.0)
    assert (r1.zeta, r2.zeta) == (0.1, 0.1)
    assert (r1.wheel_radius, r1.half_axle) == (0.25, 0.75)
    assert math.isclose(sc.reference.rho[1](10.0), math.sin(1.0))
