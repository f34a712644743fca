"""The CBF safety filter in closed loop (docs/departures.md §16-§17).

What is checked, on the fused engine, in continuous time and sampled at 50 Hz:

(a) randomized safe starts (hypothesis: 3-4 robots on a ring, each heading for
    the antipodal slot, one obstacle near the crossing point): no collision on
    the real positions, and the engine never faults;
(b) the wheel scaling of §13 keeps safety: with a binding ``max_wheel_speed``
    still no collision, and the barrier margin h >= -1e-6 in continuous time;
(c) the deadlock detector fires on an exactly symmetric head-on pair (Python
    and a CLI warning on stderr), not on the 4-robot crossing;
(d) an unsafe start is refused: ``build_system`` raises ValueError naming the
    robot and the obstacle or robot; the CLI exits 2 with one stderr line,
    no traceback, nothing written;
(e) the 4-robot crossing of §16: the field alone collides, the CBF does not;
(f) ``cbf_active`` and ``cbf_active_fraction``, and the QP bound
    ``|nu| <= 2 |nu_nom|``;
(g) ``avoidance = "field+cbf"`` runs.

The numbers pinned here were measured with this library; the margins quoted
in the comments are the measured ones.
"""

import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation.cli import main
from formation.engines import build_system
from formation.metrics import collisions, deadlocks, formation_errors, run_metrics
from formation.simulate import simulate
from blocks.safety import FOLD_MARGIN
from graphs.builder import barrier_floors, check_safe_start
from graphs.scenario import load_scenario, parse_scenario
from graphs.writer import dumps as toml_dumps

ROOT = Path(__file__).resolve().parents[2]
RATE = 50.0
#: Every robot of these tests (the 4-robot crossing's values, docs §16).
ROBOT = dict(wheel_radius=0.1, half_axle=0.2, omega1=0.1, omega2=1.0, body_radius=0.25,
             max_wheel_speed=30.0)
DELTA = math.sqrt(2.0) * ROBOT["omega1"]  # the margin |s - s_bar| <= sqrt(2) omega1 (§2)


# --------------------------------------------------------------------------- scenarios


def crossing_doc(av, rate=None, t_final=30.0, output_step=0.05, w_max=30.0, rtol=None):
    """The 4-robot exchange of docs §16: every robot heads for its mirror slot."""
    offs = [(2, 2), (-2, 2), (-2, -2), (2, -2)]
    robots = [dict(name=f"r{k + 1}", pose=[20.0 + q[0], q[1], 1.57], offset=list(q), zeta=0.1,
                   gamma=1.0, a_hat=[18.0, 18.0], **{**ROBOT, "max_wheel_speed": w_max})
              for k, q in enumerate(offs)]
    sim = dict(t_final=t_final, output_step=output_step)
    if rtol is not None:
        sim.update(rtol=rtol, atol=1e-2 * rtol)
    d = dict(simulation=sim, gains=dict(k1=1.0, k2=2.0),
             reference=dict(rho=["cos(0.05*t)", "sin(0.05*t)"], a=[20.0, 20.0]),
             graph=dict(leader="leader", edges=[["leader", "r1"], ["r1", "r2"], ["r2", "r3"],
                                                ["r3", "r4"], ["leader", "r3"]]),
             robots=robots, obstacles=[], safety=dict(avoidance=av, alpha=10.0))
    if rate:
        d["control"] = {"rate": rate, "adaptation": "normalized"}
    return d


def crossing(av, rate=None, **kw):
    return parse_scenario(crossing_doc(av, rate, **kw), source=f"cross-{av}")


def headon_doc(rate=RATE, t_final=5.0, theta=(0.0, 0.0), av="cbf"):
    """Two robots swap places along the x axis; nothing breaks the symmetry.

    Both start on y = 0, with zeta = pi/2 (h3 = 0: s_bar = s + omega1 (cos, sin)(theta))
    and headings along the line, so s_bar_y = 0 for both; the offsets lie on the
    line, both robots are pinned to the leader, and the reference creeps along the
    line at 1 mm/s (it must move: a still reference has no heading).
    """
    w1 = ROBOT["omega1"]
    robots = [dict(name=f"r{k + 1}", pose=[x, 0.0, th], zeta=math.pi / 2,
                   offset=[x + w1 * math.cos(th), 0.0], **ROBOT)
              for k, (x, th) in enumerate(zip((2.0, -2.0), theta))]
    d = dict(simulation=dict(t_final=t_final, output_step=0.05), gains=dict(k1=1.0, k2=2.0),
             reference=dict(rho=["0.001*t", "0"], a=[1.0, 1.0], d=[0.0, 0.0]),
             graph=dict(leader="leader", edges=[["leader", "r1"], ["leader", "r2"]]),
             robots=robots, obstacles=[], safety=dict(avoidance=av, alpha=10.0))
    if rate:
        d["control"] = {"rate": rate}
    return d


def run(sc, **kw):
    return simulate(build_system("fused", scenario=sc), sc.simulation.t_final,
                    raise_on_fault=False, **kw)


def gaps(res, sc):
    """Smallest real clearance (m) between robot bodies, and between bodies and obstacles.

    Negative means contact (§17); computed on the output grid from the robots' own s.
    """
    pos = {r.name: (res.signal(f"{r.name}_x"), res.signal(f"{r.name}_y")) for r in sc.robots}
    rr, ro = math.inf, math.inf
    robots = list(sc.robots)
    for i, a in enumerate(robots):
        ax, ay = pos[a.name]
        for b in robots[i + 1:]:
            bx, by = pos[b.name]
            rr = min(rr, float(np.hypot(ax - bx, ay - by).min()) - a.body_radius - b.body_radius)
        for o in sc.obstacles:
            d = np.hypot(ax - o.center[0], ay - o.center[1])
            ro = min(ro, float(d.min()) - o.inner_radius - a.body_radius)
    return rr, ro


def min_pair_distance(res, sc):
    return gaps(res, sc)[0] + 2 * ROBOT["body_radius"]


def min_margin(metrics):
    return min(m["min_margin"] for m in metrics["robots"].values())


_RUNS = {}


def cached(key, make):
    """Runs shared by several tests (each is a few seconds of continuous time)."""
    if key not in _RUNS:
        sc = make()
        res = run(sc)
        _RUNS[key] = (sc, res, run_metrics(res, sc))
    return _RUNS[key]


def cross_field():
    return cached("field", lambda: crossing("field", t_final=10.0))


def cross_cbf():
    return cached("cbf", lambda: crossing("cbf", t_final=10.0))


def cross_cbf_sampled():
    return cached("cbf50", lambda: crossing("cbf", RATE, t_final=30.0))


# --------------------------------------------------------------------------- TOML files
# Written by the library's TOML writer.


def write_toml(tmp_path, doc, name="scenario.toml"):
    path = tmp_path / name
    path.write_text(toml_dumps(doc), encoding="utf-8")
    assert tomllib.loads(path.read_text()) == doc
    return path


# --------------------------------------------------------------------------- (a) random safe starts


def ring_scenario(n, R, ph0, jitter, headings, zetas, radii, obstacle, rate=None, av="cbf"):
    """n robots on a ring of radius R about the reference, one obstacle near its centre.

    Robot k starts at s_r(0) + q_k, q_k = R (cos, sin)(ph0 + 2 pi k/n + jitter[k]),
    and its slot is s_r - q_k: every path crosses the middle, where the obstacle
    ``(distance from the centre, direction, r_o)`` stands. Every robot is pinned
    and hears the next one on the ring. 4 s; the reference turns at 0.4 m/s.
    """
    robots = []
    for k in range(n):
        ph = ph0 + 2 * math.pi * k / n + jitter[k]
        q = [R * math.cos(ph), R * math.sin(ph)]
        robots.append(dict(name=f"r{k + 1}", pose=[20.0 + q[0], q[1], headings[k]], offset=q,
                           zeta=zetas[k], **{**ROBOT, "body_radius": radii[k]}))
    rr, ra, ro = obstacle
    edges = ([["leader", f"r{k + 1}"] for k in range(n)]
             + [[f"r{k + 1}", f"r{(k + 1) % n + 1}"] for k in range(n)])
    d = dict(simulation=dict(t_final=4.0, output_step=0.02, rtol=1e-6, atol=1e-8),
             gains=dict(k1=1.0, k2=2.0),
             reference=dict(rho=["cos(0.02*t)", "sin(0.02*t)"], a=[20.0, 20.0]),
             graph=dict(leader="leader", edges=edges), robots=robots,
             obstacles=[dict(center=[20.0 + rr * math.cos(ra), rr * math.sin(ra)], inner_radius=ro,
                             outer_radius=3 * ro, strength=1.0)],
             safety=dict(avoidance=av, alpha=10.0))
    if rate:
        d["control"] = {"rate": rate}
    return parse_scenario(d, source="ring")


@st.composite
def safe_starts(draw, rate):
    """:func:`ring_scenario` with 3-4 robots, R 1.6-2.6 m, r_o 0.2-0.5 m within 0.5 m of the centre.

    Headings, zeta, body radii (0.15-0.3 m) and the ring's phase are random, each
    robot's angle jittered by up to 0.3 rad. By construction every barrier h >= 0
    at t = 0: the ring leaves >= 0.96 m between s_bar and the obstacle centre
    against a clearance <= 0.94 m, and >= 1.21 m between neighbours against <= 0.88 m.
    """
    n = draw(st.sampled_from([3, 4]))
    angle = st.floats(-math.pi, math.pi)
    each = lambda s: draw(st.lists(s, min_size=n, max_size=n))  # noqa: E731
    return ring_scenario(n, draw(st.floats(1.6, 2.6)), draw(angle), each(st.floats(-0.3, 0.3)),
                         each(angle), each(st.floats(0.0, 2 * math.pi)), each(st.floats(0.15, 0.3)),
                         (draw(st.floats(0.0, 0.5)), draw(angle), draw(st.floats(0.2, 0.5))),
                         rate=rate)


def _check_random_run(sc):
    check_safe_start(sc)  # the strategy's promise: a safe start
    res = run(sc)
    assert res.complete and res.fault is None, res.fault
    assert collisions(res.response, sc) == []
    rr, ro = gaps(res, sc)
    assert rr > 0.0 and ro > 0.0
    return res


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safe_starts(RATE))
def test_random_safe_starts_sampled(sc):
    res = _check_random_run(sc)
    # Sampled at 50 Hz the barrier on s_bar is enforced at the samples only: h dips
    # a little below 0 (measured down to -0.030 m over 60 random starts), which the
    # margin delta = 0.141 m of each robot absorbs (rr > 0 above).
    assert min_margin(run_metrics(res, sc)) > -0.06


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safe_starts(None))
def test_random_safe_starts_continuous(sc):
    res = _check_random_run(sc)
    assert min_margin(run_metrics(res, sc)) >= -1e-6  # ḣ >= -alpha h: h stays >= 0 (rtol 1e-6)


@pytest.mark.parametrize("rate", [None, RATE], ids=["continuous", "50Hz"])
def test_the_ring_paths_cross(rate):
    # the strategy's robots are on crossing paths: without avoidance, these ones collide
    args = (4, 2.0, 0.3, [0.1, -0.2, 0.0, 0.25], [0.0, 1.0, 2.0, -2.5], [0.1, 1.0, 2.0, 3.0],
            [0.25, 0.2, 0.3, 0.15], (0.3, 1.0, 0.4))
    sc = ring_scenario(*args, rate=rate, av="none")
    found = collisions(run(sc).response, sc)
    assert {c["with"] for c in found} - {"obstacle 0"}, found  # robots hit each other
    if rate:  # and the filter avoids it (continuous time: test_random_safe_starts_continuous)
        _check_random_run(ring_scenario(*args, rate=rate, av="cbf"))


# --------------------------------------------------------------------------- (b) wheel limits


@pytest.mark.parametrize("rate", [None, RATE], ids=["continuous", "50Hz"])
def test_binding_wheel_limit_keeps_safety(rate):
    # w_max = 10 rad/s (1 m/s at the rim): the scale c < 1 on 94-100% of the samples
    sc = crossing("cbf", rate, t_final=8.0, output_step=0.02, w_max=10.0,
                  rtol=1e-6 if rate is None else None)
    res = run(sc)
    m = run_metrics(res, sc)
    assert res.complete
    assert all(r["saturated_fraction"] > 0.9 for r in m["robots"].values())
    assert all(r["max_abs_w_r"] <= 10.0 * (1 + 1e-9) and r["max_abs_w_l"] <= 10.0 * (1 + 1e-9)
               for r in m["robots"].values())
    assert collisions(res.response, sc) == []
    # a.(c nu) >= -beta for c in (0, 1] (§13): the barrier holds. Measured: 0.0295 m in
    # continuous time, 0.0298 m at the 50 Hz samples (output_step = the period).
    assert min_margin(m) >= (-1e-6 if rate is None else 0.0)
    assert min_pair_distance(res, sc) == pytest.approx(0.838 if rate is None else 0.846, abs=0.005)


# --------------------------------------------------------------------------- (c) deadlock


def test_symmetric_head_on_pair_deadlocks(tmp_path, capsys):
    doc = headon_doc()
    sc = parse_scenario(doc, source="headon")
    res = run(sc)
    assert res.complete and collisions(res.response, sc) == []
    for r in ("r1", "r2"):  # on the line, up to rounding (measured 1.5e-9 m)
        assert np.abs(res.signal(f"{r}_sy")).max() < 1e-6
    found = deadlocks(res.response, sc)
    assert {d["robot"] for d in found} == {"r1", "r2"}
    for d in found:  # measured: held from t = 0.9 s to the end (5 s)
        assert d["t_start"] == pytest.approx(0.9, abs=0.1) and d["t_end"] == pytest.approx(5.0)
    # the robots stop at the barrier, 0.78 m apart, far from their slots
    assert min_pair_distance(res, sc) == pytest.approx(2 * ROBOT["body_radius"] + 2 * DELTA, abs=0.03)

    path = write_toml(tmp_path, doc, "headon.toml")
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--engine", "fused", "--quiet"])
    cap = capsys.readouterr()
    assert code == 0 and cap.out == ""
    lines = cap.err.splitlines()
    assert len(lines) == 2, cap.err
    for name, line in zip(("r1", "r2"), lines):
        assert line.startswith(f"formation-sim: warning: deadlock: the safety filter held robot {name} ")
        assert "§16" in line
    metrics = json.loads((out / "metrics.json").read_text())
    assert {d["robot"] for d in metrics["deadlocks"]} == {"r1", "r2"}
    assert metrics["collisions"] == []


@pytest.mark.parametrize("which", ["continuous", "50Hz"])
def test_crossing_does_not_deadlock(which):
    sc, res, m = cross_cbf() if which == "continuous" else cross_cbf_sampled()
    assert m["deadlocks"] == [] and deadlocks(res.response, sc) == []


# --------------------------------------------------------------------------- (d) unsafe starts


def _near_obstacle(doc):
    """An obstacle 0.1 m outside r_o from r2's transformed start: inside the CBF margin."""
    sc = parse_scenario(doc, source="probe")
    sx, sy = sc.robot("r2").s_bar0()
    doc["obstacles"] = [dict(center=[sx + 0.6, sy], inner_radius=0.5, outer_radius=1.5,
                             strength=1.0)]
    return doc


def _robots_too_close(doc):
    """r2 starts 0.6 m to the right of r1: the bodies are clear, the margins overlap."""
    doc["robots"][1]["pose"] = [doc["robots"][0]["pose"][0] + 0.6, doc["robots"][0]["pose"][1], 1.57]
    return doc


UNSAFE = [
    ("obstacle", _near_obstacle, ["unsafe start", "robot r2", "obstacle 0"]),
    ("robots", _robots_too_close, ["unsafe start", "robots r1 and r2"]),
]


@pytest.mark.parametrize("case,mutate,words", UNSAFE, ids=[c[0] for c in UNSAFE])
@pytest.mark.parametrize("rate", [None, RATE], ids=["continuous", "50Hz"])
def test_unsafe_start_is_refused(case, mutate, words, rate, tmp_path, capsys):
    doc = mutate(crossing_doc("cbf", rate, t_final=1.0))
    path = write_toml(tmp_path, doc, "unsafe.toml")
    sc = load_scenario(path)
    with pytest.raises(ValueError) as exc:
        build_system("fused", scenario=sc)
    for w in words:
        assert w in str(exc.value)
    # without the CBF there is no barrier to violate: the same start is accepted
    build_system("fused", scenario=parse_scenario({**doc, "safety": {"avoidance": "field"}},
                                                  source="ok"))

    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--engine", "fused", "--quiet"])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == ""
    assert cap.err.count("\n") == 1 and cap.err.endswith("\n"), cap.err
    assert cap.err.startswith(f"formation-sim: {path}: unsafe start: ")
    for w in words:
        assert w in cap.err
    assert "Traceback" not in cap.err
    assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ["unsafe.toml"]


def test_unsafe_start_subprocess_has_no_traceback(tmp_path):
    path = write_toml(tmp_path, _near_obstacle(crossing_doc("cbf", t_final=1.0)), "unsafe.toml")
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "run", str(path), "--out",
                           str(out), "--engine", "fused", "--quiet"], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert f"{path}: unsafe start: robot r2 is within the safety margin of obstacle 0" in proc.stderr
    assert not out.exists()


# --------------------------------------------------------------------------- (e) docs §16's crossing


def test_crossing_field_alone_collides():
    sc, res, m = cross_field()
    assert res.complete
    # measured: r1 and r4 pass 0.0804 m apart (centre to centre), contact from t = 3.0 s
    assert min_pair_distance(res, sc) == pytest.approx(0.0804, abs=0.005)
    assert [(c["robot"], c["with"]) for c in m["collisions"]] == [("r1", "r4")]
    assert m["collisions"][0]["t"] == pytest.approx(3.0, abs=0.1)


@pytest.mark.parametrize("which,expected", [("continuous", 0.8400), ("50Hz", 0.8628)])
def test_crossing_cbf_does_not_collide(which, expected):
    sc, res, m = cross_cbf() if which == "continuous" else cross_cbf_sampled()
    assert res.complete and m["collisions"] == []
    # measured: every pair >= 0.8400 m apart (continuous), 0.8628 m (50 Hz, w_max 30)
    assert min_pair_distance(res, sc) == pytest.approx(expected, abs=0.005)
    assert min_margin(m) >= (-1e-6 if which == "continuous" else 0.0)


def test_crossing_cbf_still_forms():
    # 50 Hz, 30 s: the late errors (t >= 20 s) are those of the field alone, within 0.04 m.
    # Measured, CBF: 0.100, 0.099, 0.083, 0.694; field alone: 0.100, 0.099, 0.083, 0.657
    # (r4, last of the chain, still estimating the reference with (15) normalized).
    def late(sc, res):
        err = formation_errors(res.response, sc)
        return {k: float(v[res.t >= 20.0].max()) for k, v in err.items()}

    sc, res, _ = cross_cbf_sampled()
    worst = late(sc, res)
    base = late(*cached("field50", lambda: crossing("field", RATE, t_final=30.0))[:2])
    assert worst["r1"] == pytest.approx(0.100, abs=0.005)
    assert max(worst["r2"], worst["r3"]) < 0.11
    assert worst["r4"] == pytest.approx(0.694, abs=0.02)
    for k in worst:
        assert abs(worst[k] - base[k]) < 0.04


# --------------------------------------------------------------------------- (f) the filter's signals


@pytest.mark.parametrize("which", ["continuous", "50Hz"])
def test_cbf_signals(which):
    sc, res, m = cross_cbf() if which == "continuous" else cross_cbf_sampled()
    for r in sc.robots:
        act = res.signal(f"{r.name}_cbf_active")
        v, v0 = res.signal(f"{r.name}_speed"), res.signal(f"{r.name}_speed_nom")
        assert set(np.unique(act)) <= {0.0, 1.0}
        assert act.max() == 1.0  # every robot meets a barrier in the exchange
        assert 0.0 < m["robots"][r.name]["cbf_active_fraction"] < 1.0
        # the QP's solution is within |nu_nom| of nu_nom (nu = 0 is feasible)
        assert np.all(v <= 2.0 * v0 + 1e-9)
        # an inactive filter hands nu_nom through unchanged
        assert np.array_equal(v[act == 0.0], v0[act == 0.0])
    # without the filter nothing is reported active, and |nu| is |nu_nom|
    sc_f, res_f, m_f = cross_field()
    for r in sc_f.robots:
        assert not res_f.signal(f"{r.name}_cbf_active").any()
        assert m_f["robots"][r.name]["cbf_active_fraction"] == 0.0
        assert np.array_equal(res_f.signal(f"{r.name}_speed"), res_f.signal(f"{r.name}_speed_nom"))


# --------------------------------------------------------------------------- (g) field + cbf


def _with_obstacle(doc, strength):
    """One obstacle on the crossing's path, clear of every start (r_o 0.5 m, R_o 1.5 m)."""
    doc["obstacles"] = [dict(center=[20.5, 0.8], inner_radius=0.5, outer_radius=1.5,
                             strength=strength)]
    return doc


#: The CBF keeps |s_bar - c| >= r_o + body_radius + sqrt(2) omega1 = 0.891 m. The field's
#: fold L* (E(L*) = L*, docs §10) is 0.790 m at strength 2, inside that: the barrier keeps
#: s_bar off the fold. At strength 1 it is 0.923 m, outside it: the floor of field+cbf acts.
BARRIER_RADIUS = 0.5 + ROBOT["body_radius"] + DELTA


def fold_radius(strength, r_o=0.5, R_o=1.5):
    """L* with E(L*) = L* (docs §10), by bisection on (r_o, R_o)."""
    from scipy.optimize import brentq

    from blocks.obstacle_field import potential
    return brentq(lambda L: float(potential(L, r_o, R_o, strength)[0]) - L,
                  r_o + 1e-9, R_o - 1e-9, xtol=1e-12)


@pytest.mark.parametrize("rate", [None, RATE], ids=["continuous", "50Hz"])
def test_field_plus_cbf_runs(rate):
    assert BARRIER_RADIUS == pytest.approx(0.891, abs=1e-3)
    assert fold_radius(2.0) == pytest.approx(0.790, abs=1e-3)  # inside the barrier: used here
    assert fold_radius(1.0) == pytest.approx(0.923, abs=1e-3)  # outside: the known limit below
    doc = _with_obstacle(crossing_doc("field+cbf", rate, t_final=4.0,
                                      rtol=1e-6 if rate is None else None), 2.0)
    sc = parse_scenario(doc, source="cross-field+cbf")
    assert sc.safety.field and sc.safety.cbf
    res = run(sc)
    m = run_metrics(res, sc)
    assert res.complete and res.fault is None
    assert m["collisions"] == []
    rr, ro = gaps(res, sc)  # measured: 0.33 / 0.35 m between bodies, 0.05 / 0.04 m to the obstacle
    assert rr > 0.2 and ro > 0.02
    assert min_margin(m) >= (-1e-6 if rate is None else -0.06)
    assert all(r["cbf_active_fraction"] > 0 for r in m["robots"].values())
    if rate:  # the field acts too: with the barrier alone the paths differ (one run suffices)
        alone = run(parse_scenario({**doc, "safety": {"avoidance": "cbf", "alpha": 10.0}},
                                   source="cbf"))
        assert np.abs(alone.signal("r1_x") - res.signal("r1_x")).max() > 0.01


# --------------------------------------------------------------------------- a known limit


def test_continuous_head_on_does_not_tunnel():
    # The same pair as the deadlock test, in continuous time with the default LSODA:
    # both robots drive straight along the x axis (r1 in reverse), the right-hand side affine
    # until the barrier acts, and LSODA's third step (t = 1.3e-4 .. 0.669 s) jumps over
    # it, unless the step is capped: the fused engine caps it at 1/alpha with the CBF on
    # (without the cap the output grid showed the robots 0.1 m apart at t = 0.6 s).
    sc = parse_scenario(headon_doc(rate=None, t_final=10.0), source="headon-continuous")
    res = run(sc)
    assert collisions(res.response, sc) == []


def test_library_fold_radius_is_the_root_of_E_equals_L():
    from blocks.obstacle_field import fold_radius as lib_fold_radius, potential
    for z in (0.5, 1.0, 2.0, 5.0):
        assert lib_fold_radius(0.5, 1.5, z) == pytest.approx(fold_radius(z), abs=1e-10)
        L = lib_fold_radius(0.5, 1.5, z, margin=FOLD_MARGIN)  # 1 - E/L = margin there
        assert 1.0 - float(potential(L, 0.5, 1.5, z)[0]) / L == pytest.approx(FOLD_MARGIN,
                                                                             abs=1e-9)


@pytest.mark.parametrize("rate", [None, RATE], ids=["continuous", "50Hz"])
def test_field_plus_cbf_keeps_off_the_fold(rate):
    # At strength 1 the fold L* = 0.923 m lies outside the barrier's 0.891 m: without a
    # floor the neighbours' barriers held r1 (cbf_active = 1) and drove s_bar onto the fold,
    # det(I - J_E) <= 1e-6, a fault at t = 0.98 s. With field+cbf the obstacle's barrier
    # keeps s_bar beyond the radius where 1 - E/L = FOLD_MARGIN (graphs.builder.barrier_floors).
    sc = parse_scenario(_with_obstacle(crossing_doc("field+cbf", rate, t_final=4.0), 1.0),
                        source="fold")
    floor = barrier_floors(sc)[0]
    assert floor > fold_radius(1.0) > BARRIER_RADIUS
    res = run(sc)
    assert res.complete, res.fault
    c = sc.obstacles[0].center
    closest = min(float(np.hypot(res.signal(f"{r.name}_sx") - c[0],
                                 res.signal(f"{r.name}_sy") - c[1]).min()) for r in sc.robots)
    assert closest >= floor - (1e-6 if rate is None else 0.04)  # 50 Hz: measured 0.028 m below
    assert closest < floor + 0.05  # the floor was reached: the case was exercised
    # strength 2: the fold lies inside the barrier, no floor acts (test_field_plus_cbf_runs)
    assert barrier_floors(parse_scenario(_with_obstacle(crossing_doc("field+cbf", rate), 2.0),
                                         source="s2"))[0] < BARRIER_RADIUS
    assert min(float(res.signal(f"{r.name}_det_IJ").min()) for r in sc.robots) > 0.05


def test_the_sampled_loop_reports_the_filters_time():
    """result.extra["cbf_seconds"]: the wall time inside the filter, part of the run's."""
    sc = crossing("cbf", RATE, t_final=2.0)
    res = run(sc)
    assert 0.0 < res.extra["cbf_seconds"] < res.wall_seconds
    assert "cbf_seconds" not in run(crossing("field", RATE, t_final=0.5)).extra
