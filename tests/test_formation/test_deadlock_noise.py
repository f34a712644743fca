"""The deadlock detector with pose noise (docs/departures.md §20): a held robot whose filter
output jitters with the noise is still reported; a noisy robot that is free is not.

- the walls gap of examples/walls_gap.toml with ``[noise]``: both side robots, and only
  them, reported to the end of the run; the per-sample share test alone (recomputed here
  from the run's own outputs) finds no stretch of 2 s, which is why the window test exists;
- noisy free runs report nothing: robots at rest whose nominal speed jitters above
  DEADLOCK_SPEED with the filter idle (the filter-active condition is what keeps them out:
  without it both would be reported), and the five-robot exchange of places;
- :func:`formation.metrics.held_windows` on hand-made trajectories, against its definition;
- without noise the detector is the per-sample test, unchanged (its published numbers are
  pinned in test_walls.py and test_safety_filter.py).
"""

import math
import warnings

import numpy as np
import pytest
from control import TimeResponseData

import formation.metrics as metrics
from formation.engines import build_system
from formation.metrics import (DEADLOCK_NOISE_SIGMAS, DEADLOCK_SECONDS, DEADLOCK_SHARE,
                               DEADLOCK_SPEED, deadlock_allowance, deadlocks, held_windows)
from formation.runner import run_scenario
from formation.simulate import simulate
from graphs.scenario import load_scenario, parse_scenario

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"

#: docs/departures.md §20's case: the noise with which the per-sample test found nothing.
NOISE = {"pose_std": [0.01, 0.01, 0.005], "seed": 1}


def _noisy(path, noise=NOISE):
    doc = load_scenario(path).to_document()
    doc["noise"] = dict(noise)
    return parse_scenario(doc, source=f"noisy {path.name}")


def _share_stretches(res, name):
    """The per-sample test's stretches of >= 2 s, written out here: |nu| < 1 % |nu_nom|,
    |nu_nom| > 0.05 m/s."""
    t = res.t
    stuck = (res.signal(f"{name}_speed_nom") > 0.05) & (
        res.signal(f"{name}_speed") < 0.01 * res.signal(f"{name}_speed_nom"))
    out, start = [], None
    for k in range(t.size + 1):
        if k < t.size and stuck[k]:
            start = k if start is None else start
        elif start is not None:
            if t[min(k, t.size - 1)] - t[start] >= 2.0:
                out.append((t[start], t[min(k, t.size - 1)]))
            start = None
    return out


@pytest.fixture(scope="module")
def noisy_gap():
    sc = _noisy(EXAMPLES / "walls_gap.toml")
    run = run_scenario(sc, "fused")
    return sc, run


def test_walls_gap_with_noise_reports_both_side_robots_to_the_end(noisy_gap):
    sc, run = noisy_gap
    found = run.metrics["deadlocks"]
    assert sorted(d["robot"] for d in found) == ["r2", "r3"]
    for d in found:
        assert 13.0 < d["t_start"] < 15.0 and d["t_end"] == pytest.approx(40.0)
    assert run.metrics["collisions"] == []
    res = run.result
    # they are held: over the last 20 s the true position moves by centimetres at most
    late = res.t >= 20.0
    for name in ("r2", "r3"):
        x, y = res.signal(f"{name}_x")[late], res.signal(f"{name}_y")[late]
        assert np.ptp(x) < 0.05 and np.ptp(y) < 0.05
        # and the per-sample test alone sees no stretch of 2 s: the jitter breaks it
        assert _share_stretches(res, name) == []
    # the tip, which passes the gap, is not held
    assert "r1" not in {d["robot"] for d in found}


def test_walls_gap_without_noise_is_the_per_sample_test():
    sc = load_scenario(EXAMPLES / "walls_gap.toml")
    res = simulate(build_system("fused", None, sc))
    found = deadlocks(res.response, sc)
    assert [(d["robot"], d["t_start"], d["t_end"]) for d in found] == [
        (n, a, b) for n in ("r2", "r3") for a, b in _share_stretches(res, n)]
    assert len(found) == 2


def _at_rest(noise_seed=4):
    """Two robots with a 1 mm/s reference and k1 = 10: the noise makes |nu_nom| jitter above
    DEADLOCK_SPEED while the robots stay where they are, far from each other (filter idle)."""
    def robot(n, x, y):
        return {"name": n, "pose": [x, y, 0.0], "offset": [-x, -y], "zeta": 0.1,
                "wheel_radius": 0.1, "half_axle": 0.2, "omega1": 0.1, "omega2": 1.0,
                "body_radius": 0.25, "max_wheel_speed": 30.0}
    doc = {"simulation": {"t_final": 20.0, "output_step": 0.05}, "gains": {"k1": 10.0, "k2": 2.0},
           "reference": {"rho": ["t", "0"], "a": [0.001, 1.0]},
           "graph": {"leader": "leader", "edges": [["leader", "r1"], ["leader", "r2"],
                                                   ["r1", "r2"]]},
           "control": {"rate": 50.0}, "safety": {"avoidance": "cbf"},
           "noise": {"pose_std": [0.01, 0.01, 0.005], "seed": noise_seed},
           "robots": [robot("r1", 0.0, 0.0), robot("r2", -3.0, 1.0)]}
    return parse_scenario(doc, source="at rest")


def test_noisy_robots_at_rest_with_the_filter_idle_are_not_deadlocked(monkeypatch):
    sc = _at_rest()
    res = simulate(build_system("fused", None, sc))
    for r in sc.robots:
        assert np.median(res.signal(f"{r.name}_speed_nom")) > 2 * DEADLOCK_SPEED  # it jitters
        assert not res.signal(f"{r.name}_cbf_active").any()
    assert deadlocks(res.response, sc) == []
    monkeypatch.setattr(metrics, "DEADLOCK_ACTIVE", 0.0)  # the filter-active condition matters
    assert sorted(d["robot"] for d in deadlocks(res.response, sc)) == ["r1", "r2"]


def test_noisy_exchange_of_places_reports_no_deadlock():
    sc = _noisy(EXAMPLES / "swap_places.toml", {"pose_std": [0.03, 0.03, 0.01], "seed": 2})
    res = simulate(build_system("fused", None, sc), raise_on_fault=False)
    assert res.complete
    active = [res.signal(f"{r.name}_cbf_active").mean() for r in sc.robots]
    assert max(active) > 0.03  # the filter worked during the exchange
    assert deadlocks(res.response, sc) == []


# ---------------------------------------------------------------- the window test itself


def _response(t, x, y, speed_nom, active):
    """A hand-made run of one robot with zeta = 0 (then s_bar = s, (3)-(5))."""
    n = t.size
    labels = ["a_x", "a_y", "a_theta", "a_zeta", "a_speed", "a_speed_nom", "a_cbf_active"]
    Y = np.vstack([x, y, np.full(n, 0.3), np.zeros(n), np.zeros(n), speed_nom, active])
    return TimeResponseData(t, Y, None, None, output_labels=labels, issiso=False)


class _Robot:
    name, omega1, omega2 = "a", 0.1, 1.0


def test_allowance_is_k_sqrt2_sigma_of_the_measured_s_bar():
    sigma = math.hypot(0.02, math.sqrt(2) * 0.1 * 0.05)  # max(sx, sy), delta * s_theta
    assert deadlock_allowance(_Robot, (0.01, 0.02, 0.05)) == pytest.approx(
        DEADLOCK_NOISE_SIGMAS * math.sqrt(2) * sigma, rel=1e-12)


def test_held_windows_is_its_definition():
    T = 0.05
    t = np.arange(0.0, 10.0 + T / 2, T)
    rng = np.random.default_rng(7)
    std = (0.01, 0.01, 0.0)
    A = deadlock_allowance(_Robot, std)
    # 0-4 s: moving at 0.3 m/s (free); 4-10 s: held at x = 1.2 with noise-sized jitter
    x = np.where(t < 4.0, 0.3 * t, 1.2) + np.where(t >= 4.0, rng.normal(0, 0.2 * A, t.size), 0)
    y = np.zeros(t.size)
    nom = np.full(t.size, 2.0)
    act = (t >= 3.0).astype(float)
    got = held_windows(_response(t, x, y, nom, act), _Robot, std)
    # the definition, window by window, with plain loops
    want = np.zeros(t.size, dtype=bool)
    for k in range(t.size):
        j = max(i for i in range(k + 1) if t[i] <= t[k] - DEADLOCK_SECONDS + 1e-9) \
            if t[k] - t[0] >= DEADLOCK_SECONDS - 1e-9 else None
        if j is None:
            continue
        span = t[k] - t[j]
        on = sum((t[m + 1] - t[m]) * act[m] for m in range(j, k)) >= 0.9 * span
        L = sum((t[m + 1] - t[m]) * nom[m] for m in range(j, k))
        moved = math.hypot(x[k] - x[j], y[k] - y[j])
        if on and L > DEADLOCK_SPEED * span and moved < DEADLOCK_SHARE * L + A:
            want[j:k + 1] = True
    np.testing.assert_array_equal(got, want)
    # held from where the robot came within the allowance (plus 1 % of L) of its stop
    blur = (A + DEADLOCK_SHARE * 4.0) / 0.3
    assert not got[t < 4.0 - blur - T].any() and got[t >= 4.0].all()


def test_held_windows_tells_a_slow_slide_from_a_stop():
    """Moving along the barrier at 10 cm/s while asked for 0.5 m/s: 0.2 m per 2 s, beyond
    the allowance of 1 cm noise (0.057 m) and 1 % of the nominal path (0.01 m): not held."""
    T = 0.02
    t = np.arange(0.0, 6.0 + T / 2, T)
    std = (0.01, 0.01, 0.005)
    assert DEADLOCK_SHARE * 0.5 * 2.0 + deadlock_allowance(_Robot, std) < 0.1 * 2.0
    resp = _response(t, 0.1 * t, np.zeros(t.size), np.full(t.size, 0.5), np.ones(t.size))
    assert not held_windows(resp, _Robot, std).any()
    still = _response(t, np.full(t.size, 1.0), np.zeros(t.size), np.full(t.size, 0.5),
                      np.ones(t.size))
    assert held_windows(still, _Robot, std).all()
    slow = _response(t, np.full(t.size, 1.0), np.zeros(t.size), np.full(t.size, 0.02),
                     np.ones(t.size))  # the nominal itself is below DEADLOCK_SPEED
    assert not held_windows(slow, _Robot, std).any()


def test_deadlocks_uses_the_window_test_only_with_noise():
    sc = _at_rest()  # the hand-made run below: held by the window test, not per sample
    T = 0.05
    t = np.arange(0.0, 8.0 + T / 2, T)
    n = t.size
    labels, rows = [], []
    for r in sc.robots:
        for s, v in (("x", np.full(n, 1.0)), ("y", np.zeros(n)), ("theta", np.zeros(n)),
                     ("zeta", np.zeros(n)), ("speed", np.full(n, 0.1)),
                     ("speed_nom", np.full(n, 1.0)), ("cbf_active", np.ones(n))):
            labels.append(f"{r.name}_{s}")
            rows.append(v)
    resp = TimeResponseData(t, np.vstack(rows), None, None, output_labels=labels, issiso=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        found = deadlocks(resp, sc)
        quiet = deadlocks(resp, sc.replace(noise=type(sc.noise)()))
    assert [(d["robot"], d["t_start"], d["t_end"]) for d in found] == [
        ("r1", 0.0, pytest.approx(8.0)), ("r2", 0.0, pytest.approx(8.0))]
    assert quiet == []  # |nu| = 10 % of |nu_nom|: the per-sample test does not fire
