"""formation.metrics on run folders: the formation error and V(t) of (16) from trajectory.csv."""

import numpy as np
import pytest

from formation.cli import main
from formation.engines import build_system
from formation.metrics import formation_errors, run_formation_errors, run_lyapunov
from formation.run_folder import read_run
from formation.simulate import simulate
from graphs.scenario import default_scenario


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def lyapunov_from_signals(res, info):
    """(16) from the closed loop's own outputs: the controllers' e, the transformers' theta_bar."""
    sc = info.scenario
    V = np.zeros_like(res.t)
    for n in info.robots:
        th = wrap(res.signal(f"{n}_theta_bar") - res.signal("ref_theta_r"))
        V += 0.5 * (res.signal(f"{n}_e_x") ** 2 + res.signal(f"{n}_e_y") ** 2 + th**2)
        if n in info.estimating:
            err = [sc.reference.a[0] - res.signal(f"{n}_a_hat_x"),
                   sc.reference.a[1] - res.signal(f"{n}_a_hat_y"),
                   sc.reference.d[0] - res.signal(f"{n}_d_hat_x"),
                   sc.reference.d[1] - res.signal(f"{n}_d_hat_y")]
            V += 0.5 * sc.k1 * info.P[n] / sc.robot(n).gamma * sum(e**2 for e in err)
    return V


@pytest.fixture(scope="module")
def past_obstacle(tmp_path_factory):
    """The paper with its obstacles, 0-25 s: robot 1 passes obstacle 1 near t = 20 s."""
    out = tmp_path_factory.mktemp("obst")
    assert main(["run", "--out", str(out), "--t-final", "25", "--engine", "fused", "--quiet",
                 "--no-plots"]) == 0
    sc = default_scenario().with_simulation(t_final=25.0)
    system = build_system("fused", None, sc)
    return read_run(out), simulate(system), system.formation


def test_formation_errors_of_the_folder_are_those_of_the_response(past_obstacle):
    run, res, info = past_obstacle
    want = formation_errors(res.response, info.scenario)
    got = run_formation_errors(run)
    for n in info.robots:
        np.testing.assert_allclose(got[n], want[n], rtol=1e-8, atol=1e-8)


def test_V_from_the_csv_is_V_from_the_loop_signals(past_obstacle):
    """The CSV holds x, y, theta, zeta, the estimates and the reference: recomputing s_bar,
    the field E and e from them gives the controllers' own e (to the CSV's 10 digits)."""
    run, res, info = past_obstacle
    E = np.hypot(res.signal("r1_Ex"), res.signal("r1_Ey"))
    assert E.max() > 0.05  # the field acts: E enters e through m = s_bar + q - E
    want = lyapunov_from_signals(res, info)
    V, tracking = run_lyapunov(run, parts=True)
    np.testing.assert_allclose(V, want, rtol=1e-7)
    assert np.all(tracking < V)  # robot 2 estimates: its term is > 0
    assert np.all(np.diff(V) <= 1e-8 * V[1:])  # the field keeps (14), so V still falls (§10)


def test_V_is_non_increasing_on_the_paper_run_without_obstacles(tmp_path):
    """docs/departures.md §5: V-dot = -(k1/2)(xi^T Q xi) - k2 |xi_theta|^2 <= 0 along the paper's law.

    From trajectory.csv of a 100 s run: 10 significant digits. The largest entries are
    near 100 (x and rho_x a_hat_x at t = 100), so each recomputed e carries about 1e-8 of
    rounding, and V = O(10) changes by |e| 1e-8 from it: increases up to 1e-8 V are
    rounding, anything above is a real increase.
    """
    out = tmp_path / "free"
    assert main(["run", "--no-obstacles", "--out", str(out), "--engine", "fused", "--quiet",
                 "--no-plots"]) == 0
    run = read_run(out)
    assert run.time[-1] == 100.0 and run.scenario.obstacles == ()
    V = run_lyapunov(run)
    dV = np.diff(V)
    k = int(np.argmax(dV / V[1:]))
    assert dV[k] <= 1e-8 * V[k + 1], f"V increases by {dV[k]:.3g} at t = {run.time[k + 1]:g}"
    assert V[0] > 30 and V[-1] < 0.6 * V[0]  # it falls, and not only at the start:
    one = int(np.searchsorted(run.time, 1.0))
    assert V[one] - V[-1] > 1.0


def test_V_with_estimated_heading_uses_the_heading_each_robot_tracks(tmp_path):
    """heading = "estimated" (docs/departures.md §7): robot 2 tracks atan2(rho_dot ⊙ a_hat),
    and W makes wrap(theta_bar - that) decay exactly, so V with it does not increase either;
    with the broadcast theta_r in its place it would (robot 2 does not track theta_r)."""
    import dataclasses

    sc = default_scenario().without_obstacles().with_simulation(t_final=30.0)
    sc = sc.replace(reference=dataclasses.replace(sc.reference, heading="estimated"))
    path = tmp_path / "est.toml"
    from graphs.writer import write_scenario

    write_scenario(sc, str(path))
    out = tmp_path / "est"
    assert main(["run", str(path), "--out", str(out), "--engine", "fused", "--quiet",
                 "--no-plots"]) == 0
    run = read_run(out)
    V = run_lyapunov(run)
    assert np.all(np.diff(V) <= 1e-8 * V[1:])
    broadcast = run.scenario.replace(reference=dataclasses.replace(run.scenario.reference,
                                                                   heading="broadcast"))
    W = run_lyapunov(dataclasses.replace(run, scenario=broadcast))
    assert np.max(np.diff(W) / W[1:]) > 1e-5
