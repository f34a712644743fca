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
    """V from the CSV's columns (the law's own e, theta_bar and estimates, to 10 digits) is
    (16) written out here from the closed loop's signals, with the field acting."""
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


def test_V_of_a_folder_without_the_law_outputs_is_refused_naming_the_column(past_obstacle):
    """A folder written before trajectory.csv held e and theta_bar: one line, not a KeyError."""
    import dataclasses

    from graphs.scenario import ScenarioError

    run, _, _ = past_obstacle
    old = {k: v for k, v in run.columns.items() if not k.endswith((".e_x", ".e_y", ".theta_bar"))}
    with pytest.raises(ScenarioError, match=r"r1\.e_x.*column missing"):
        run_lyapunov(dataclasses.replace(run, columns=old))


# ------------------------------------------------- many robots: the spatial index against all pairs

class _Response:
    """What the metrics read of a response: time, outputs and their labels."""

    def __init__(self, t, signals):
        self.time = np.asarray(t)
        self.output_labels = list(signals)
        self.outputs = np.array([signals[k] for k in signals])


def _crowd(n=40, T=30, seed=3):
    """n robots random-walking in a 6 m square (many near passes), bodies of three sizes."""
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(0, 0.15, (n, T)), axis=1) + rng.uniform(0, 6, (n, 1))
    Y = np.cumsum(rng.normal(0, 0.15, (n, T)), axis=1) + rng.uniform(0, 6, (n, 1))
    rho = rng.choice([0.0, 0.12, 0.3], n)
    return np.linspace(0, 2.9, T), X, Y, rho


def test_nearest_robots_is_the_brute_force_minimum():
    t, X, Y, _ = _crowd()
    from formation.metrics import nearest_robots

    X[5, 7] = np.nan  # a robot without a position at one time is nobody's nearest
    d, j = nearest_robots(X, Y)
    D = np.hypot(X[:, None, :] - X[None, :, :], Y[:, None, :] - Y[None, :, :])
    D[np.arange(len(X)), np.arange(len(X)), :] = np.inf
    D = np.where(np.isnan(D), np.inf, D)
    np.testing.assert_allclose(d, D.min(axis=1), rtol=1e-12)
    ok = np.isfinite(d)
    at = np.take_along_axis(D, j[:, None, :].clip(0), axis=1)[:, 0]  # the distance to j
    np.testing.assert_allclose(at[ok], d[ok], rtol=1e-12)
    assert d[5, 7] == np.inf and j[5, 7] == -1 and not np.any(j[:, 7] == 5)


def test_collisions_are_the_brute_force_contact_episodes():
    """Every contact episode (robot-robot and robot-obstacle), each pair once, as all pairs
    judged with blocks.safety.in_contact would list them."""
    import types

    from blocks.safety import in_contact
    from formation.metrics import collisions

    t, X, Y, rho = _crowd()
    names = [f"r{i}" for i in range(len(X))]
    sig = {}
    for i, n in enumerate(names):
        sig[f"{n}_x"], sig[f"{n}_y"] = X[i], Y[i]
    obstacles = (types.SimpleNamespace(center=(3.0, 3.0), inner_radius=0.4),)
    sc = types.SimpleNamespace(robots=[types.SimpleNamespace(name=n, body_radius=float(r))
                                       for n, r in zip(names, rho)], obstacles=obstacles)
    got = collisions(_Response(t, sig), sc)
    want = []
    for i in range(len(X)):
        inside = in_contact(np.hypot(X[i] - 3.0, Y[i] - 3.0), 0.4 + rho[i])
        want += [{"t": float(t[k]), "robot": names[i], "with": "obstacle 0"}
                 for k in range(len(t)) if inside[k] and (k == 0 or not inside[k - 1])]
        for j in range(i + 1, len(X)):
            inside = in_contact(np.hypot(X[i] - X[j], Y[i] - Y[j]), rho[i] + rho[j])
            want += [{"t": float(t[k]), "robot": names[i], "with": names[j]}
                     for k in range(len(t)) if inside[k] and (k == 0 or not inside[k - 1])]
    want.sort(key=lambda c: (c["t"], c["robot"], c["with"]))
    assert len(want) > 10  # the crowd does collide, robot with robot and with the obstacle
    assert any(c["with"] == "obstacle 0" for c in want)
    assert got == want


def test_metrics_name_each_robots_nearest_robot_and_obstacle(past_obstacle):
    """metrics.json per robot: the nearest robot and obstacle, not a table of every pair."""
    run, res, info = past_obstacle
    from formation.metrics import pairwise_distances, run_metrics

    m = run_metrics(res, info.scenario)
    r1, r2 = m["robots"]["r1"], m["robots"]["r2"]
    assert "min_distance_to_each_robot" not in r1
    d = np.hypot(res.signal("r1_x") - res.signal("r2_x"), res.signal("r1_y") - res.signal("r2_y"))
    assert r1["nearest_robot"] == "r2" and r2["nearest_robot"] == "r1"
    assert r1["min_distance_to_other_robots"] == pytest.approx(d.min(), rel=1e-12)
    assert r1["t_at_nearest_robot"] == pytest.approx(res.t[int(np.argmin(d))])
    gaps = [c["min_distance_to_center"] - c["inner_radius"] - r1["body_radius"]
            for c in r1["min_clearance_to_obstacles"]]
    assert r1["nearest_obstacle"] == int(np.argmin(gaps))
    assert r1["min_gap_to_obstacles"] == pytest.approx(min(gaps))
    full = run_metrics(res, info.scenario, pairwise=True)
    assert full["robots"]["r1"]["min_distance_to_each_robot"] == {"r2": pytest.approx(d.min())}
    assert pairwise_distances(res.response, info.scenario)["r2"]["r1"] == pytest.approx(d.min())


def test_nearest_gaps_are_the_brute_force_minimum_with_unequal_bodies():
    """min_j |s_i - s_j| - rho_i - rho_j with bodies of three sizes: a bigger body a little
    farther than the nearest centre is found too."""
    from formation.metrics import nearest_gaps, nearest_robots

    t, X, Y, rho = _crowd()
    got = nearest_gaps(X, Y, rho)
    D = (np.hypot(X[:, None, :] - X[None, :, :], Y[:, None, :] - Y[None, :, :])
         - rho[:, None, None] - rho[None, :, None])
    D[np.arange(len(X)), np.arange(len(X)), :] = np.inf
    np.testing.assert_allclose(got, D.min(axis=1), rtol=1e-12, atol=1e-12)
    d, j = nearest_robots(X, Y)
    to_nearest = d - rho[:, None] - rho[j]
    assert np.any(to_nearest > got + 1e-3)  # the case the ball query is there for
