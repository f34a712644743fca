"""Hypothesis: random small scenarios end in a correct result or a reported fault,
and the scenario reader never lets anything but a Scenario or a ScenarioError out.

Closed-loop property (random valid scenarios)
---------------------------------------------
2-5 robots on a random rooted digraph (graphs.topology.random_rooted_digraph:
1..n pinned robots, extra edges, optional weights), one of three references,
random formation offsets q_i, and 0-3 obstacles. Choices that make the
properties a fair expectation:

* every robot starts 1.5-3 m from its target s_r(0) - q_i with a random
  heading and zeta, so there is an error to remove that is well above the
  ultimate bound sqrt(2) omega1 (<= 0.21 m);
* unpinned robots start with the true a, d as estimates (a_hat = a,
  d_hat = d): the adaptation still runs (z != 0 moves them), but the run is
  not dominated by learning the reference from scratch;
* gains k1 = k2 = 2, omega1 in [0.05, 0.15], omega2 in [0.6, 1.2]: the
  paper's range. The slowest error mode decays like exp(-k1 lambda_min t)
  with lambda_min of P(L + U) at least ~0.2 for these graphs, so over a
  10-14 s horizon the last quarter is well below the first;
* the convergence test uses the two line-like references only. On the
  circle 5 (cos 0.15t, sin 0.15t) the estimates of robots that are not
  pinned wander (rho is large and keeps turning), and their error, though
  bounded and decaying over minutes, bumps up again around t = 10 s: found
  by this test while it was being written (an example had r1 at 0.1 m at
  t = 3 s and 0.42 m at t = 11 s), so "last quarter below first" is not a
  fair claim there on a 10-14 s horizon. The obstacle test uses all three;
* obstacles are placed away from the robots' starts, from the straight line
  start -> target, and from every target path s_r(t) - q_i (by R_o + 1),
  so the fold trap of docs/departures.md §10 is unlikely; a fault is still allowed,
  provided it is reported (robot, time, cause) and the outputs are finite.

Asserted for every example: finite outputs and states; the actual robot
position keeps |s - c| > r_o - sqrt(2) omega1 from every obstacle (s_bar
stays outside r_o and |s - s_bar| <= sqrt(2) omega1, docs/departures.md §10); and with
no obstacles, the run completes and each robot's mean formation error
|s_i - s_r + q_i| over the last quarter is below that over the first.

Reader fuzz
-----------
parse_scenario on random documents (TOML-like values under real schema keys
and junk keys, and random mutations of the default scenario), load_scenario
on random text and bytes, and random rho strings: each returns a Scenario or
raises ScenarioError with a one-line message naming the source, never
anything else.
"""

import copy
import datetime
import math
import os
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st

from graphs.builder import build_formation
from formation.metrics import formation_errors
from graphs.scenario import Scenario, ScenarioError, graph_section, load_scenario, parse_scenario
from formation.simulate import simulate
from graphs.topology import random_rooted_digraph
from conftest import BASE, toml_dumps

# Closed-loop examples take 0.2-2 s each: a fixed set (derandomize), no shrinking
# (a failing example is printed as found; shrinking one costs minutes).
SIM_SETTINGS = settings(max_examples=12, deadline=None, derandomize=True,
                        phases=[Phase.explicit, Phase.generate],
                        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FUZZ_SETTINGS = settings(max_examples=300, deadline=None,
                         suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

# ρ pairs and a, d ranges for which |ṡ_r| is about 0.5-1.5 m/s and never 0
REFERENCES = [
    (("t", "sin(0.1*t)"), (0.5, 1.5), (0.0, 8.0)),
    (("t", "0.5*t"), (0.5, 1.2), (0.5, 1.2)),
    (("5*cos(0.15*t)", "5*sin(0.15*t)"), (1.0, 1.5), (1.0, 1.5)),
]


def _rho(doc):
    from blocks.expressions import parse_expression

    return tuple(parse_expression(s) for s in doc["reference"]["rho"])


def _target_path(doc, robot, t):
    """s_r(t) - q_i for an array of times: shape (len(t), 2)."""
    f0, f1 = _rho(doc)
    (a0, a1), (d0, d1), (q0, q1) = doc["reference"]["a"], doc["reference"]["d"], robot["offset"]
    t = np.atleast_1d(np.asarray(t, dtype=float))
    return np.column_stack([a0 * f0(t) + d0 - q0, a1 * f1(t) + d1 - q1])


def _seg_dist(p, a, b):
    p, a, b = np.asarray(p), np.asarray(a), np.asarray(b)
    ab = b - a
    s = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + s * ab)))


@st.composite
def small_scenarios(draw, n_obstacles=st.integers(0, 3), references=REFERENCES):
    n = draw(st.integers(2, 5))
    G = random_rooted_digraph(n, p=draw(st.sampled_from([0.0, 0.15, 0.4])),
                              seed=draw(st.integers(0, 2**31 - 1)),
                              weighted=draw(st.booleans()), n_pinned=draw(st.integers(1, min(n, 2))))
    edges = [[u, v, round(float(w.get("weight", 1.0)), 3)] for u, v, w in G.edges(data=True)]
    rho, (alo, ahi), (blo, bhi) = draw(st.sampled_from(references))
    a = [round(draw(st.floats(alo, ahi)), 3), round(draw(st.floats(blo, bhi)), 3)]
    dd = [round(draw(st.floats(-3, 3)), 3), round(draw(st.floats(-3, 3)), 3)]
    # cost ~ 1 ms per RHS evaluation per 5 robots: keep the larger formations shorter
    t_final = 10.0 if n >= 4 else float(draw(st.sampled_from([10.0, 12.0, 14.0])))
    doc = {
        "simulation": {"t_final": t_final, "output_step": 0.1, "method": "LSODA",
                       "rtol": 1e-5, "atol": 1e-7},
        "gains": {"k1": 2.0, "k2": 2.0, "P": "auto"},
        "reference": {"rho": list(rho), "a": a, "d": dd},
        "graph": {"leader": "leader", "edges": edges},
        "robots": [],
        "obstacles": [],
    }
    for k in range(1, n + 1):
        q = [round(draw(st.floats(-4, 4)), 3), round(draw(st.floats(-4, 4)), 3)]
        gx, gy = _target_path(doc, {"offset": q}, 0.0)[0]
        dist, ang = draw(st.floats(1.5, 3.0)), draw(st.floats(-math.pi, math.pi))
        doc["robots"].append({
            "name": f"r{k}",
            "pose": [round(gx + dist * math.cos(ang), 3), round(gy + dist * math.sin(ang), 3),
                     round(draw(st.floats(-math.pi, math.pi)), 3)],
            "zeta": round(draw(st.floats(-1.5, 1.5)), 3),
            "offset": q,
            "wheel_radius": round(draw(st.floats(0.1, 0.3)), 3),
            "half_axle": round(draw(st.floats(0.3, 0.8)), 3),
            "omega1": round(draw(st.floats(0.05, 0.15)), 3),
            "omega2": round(draw(st.floats(0.6, 1.2)), 3),
            "gamma": round(draw(st.floats(0.5, 4.0)), 3),
            "a_hat": list(a),
            "d_hat": list(dd),
        })
    # obstacles: candidates beside the target paths, kept only if clear of everything
    tgrid = np.linspace(0.0, t_final, 200)
    paths = [_target_path(doc, r, tgrid) for r in doc["robots"]]
    starts = [np.array(r["pose"][:2]) for r in doc["robots"]]
    goals0 = [p[0] for p in paths]
    for _ in range(draw(n_obstacles)):
        r_in = round(draw(st.floats(0.3, 0.8)), 3)
        r_out = round(r_in + draw(st.floats(0.5, 2.0)), 3)
        who = draw(st.integers(0, n - 1))
        t_c = draw(st.floats(0.2 * t_final, t_final))
        side = draw(st.floats(r_out + 1.2, r_out + 4.0)) * draw(st.sampled_from([-1.0, 1.0]))
        (cx, cy), (ex, ey) = _target_path(doc, doc["robots"][who], [t_c, t_c + 1e-3])
        vx, vy = ex - cx, ey - cy
        nv = math.hypot(vx, vy)
        c = np.array([cx - side * vy / nv, cy + side * vx / nv])
        clear = (all(np.min(np.hypot(*(p - c).T)) > r_out + 1.0 for p in paths)
                 and all(np.linalg.norm(s - c) > r_out + 1.0 for s in starts)
                 and all(_seg_dist(c, s, g) > r_out + 0.5 for s, g in zip(starts, goals0))
                 and all(np.linalg.norm(c - np.array(o["center"])) > r_out + o["outer_radius"]
                         for o in doc["obstacles"]))
        if clear:
            doc["obstacles"].append({"center": [round(float(c[0]), 3), round(float(c[1]), 3)],
                                     "inner_radius": r_in, "outer_radius": r_out,
                                     "strength": round(draw(st.floats(0.5, 2.0)), 3)})
    return parse_scenario(doc, source="hypothesis")


def _sig(resp, label):
    return np.asarray(resp.outputs)[resp.output_labels.index(label)]


def _check_run(sc):
    res = simulate(build_formation(None, sc), raise_on_fault=False)
    resp = res.response
    assert resp.time.size >= 1
    assert np.all(np.isfinite(resp.outputs)) and np.all(np.isfinite(resp.states))
    if not res.complete:  # allowed only with obstacles, and only when reported
        f = res.fault
        assert f is not None and f.cause and math.isfinite(f.t) and f"{f.t:.6g}" in f.message
        assert resp.time[-1] <= f.t
    for r in sc.robots:
        x, y = _sig(resp, f"{r.name}_x"), _sig(resp, f"{r.name}_y")
        for o in sc.obstacles:
            d = np.hypot(x - o.center[0], y - o.center[1])
            assert d.min() > o.inner_radius - math.sqrt(2.0) * r.omega1, (r.name, o, d.min())
    return res


# Lemma 1 fails on ~22% of random rooted digraphs (docs/departures.md §11); the builder then
# warns and uses the P that always works. Expected here, so not shown.
@pytest.mark.filterwarnings("ignore::graphs.lemma1.Lemma1Warning")
@SIM_SETTINGS
@given(small_scenarios(n_obstacles=st.just(0), references=REFERENCES[:2]))
def test_random_scenarios_without_obstacles_converge(sc):
    res = _check_run(sc)
    assert res.complete, res.fault
    errs = formation_errors(res.response, sc)
    q = res.response.time.size // 4
    for name, e in errs.items():
        first, last = float(np.mean(e[:q])), float(np.mean(e[-q:]))
        assert last < first, (name, first, last)


@pytest.mark.filterwarnings("ignore::graphs.lemma1.Lemma1Warning")
@SIM_SETTINGS
@given(small_scenarios(n_obstacles=st.integers(1, 3)))
def test_random_scenarios_with_obstacles_are_finite_and_clear(sc):
    _check_run(sc)


# --------------------------------------------------------------------------- the reader fuzz

SCHEMA_KEYS = sorted({
    "title", "description", "simulation", "gains", "reference", "graph", "robots", "obstacles",
    "t_final", "output_step", "method", "rtol", "atol", "k1", "k2", "P", "rho", "a", "d", "heading",
    "leader", "edges", "name", "pose", "zeta", "offset", "wheel_radius", "half_axle", "omega1",
    "omega2", "gamma", "a_hat", "d_hat", "center", "inner_radius", "outer_radius", "strength",
})
TOP_KEYS = {"title", "description", "simulation", "gains", "reference", "graph", "robots", "obstacles"}
keys = st.one_of(st.sampled_from(SCHEMA_KEYS), st.text(max_size=6))
scalars = st.one_of(
    st.booleans(),
    st.integers(),
    st.sampled_from([0, -1, 1, 2, 10**19, 10**400, -10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e308, math.pi / 2, 0.5, 2.0, math.nan, math.inf]),
    st.text(max_size=12),
    st.sampled_from(["leader", "r1", "r2", "LSODA", "auto", "t", "sin(0.1*t)", "broadcast"]),
    st.dates(),
)
toml_values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(keys, inner, max_size=4)), max_leaves=12)
documents = st.dictionaries(keys, toml_values, max_size=8)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


ALL_PATHS = [p for p in _paths(BASE) if p]


@st.composite
def mutated_documents(draw):
    doc = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(ALL_PATHS))
        parent = doc
        try:
            for p in path[:-1]:
                parent = parent[p]
            last = path[-1]
            parent[last]  # still there after earlier mutations?
        except (KeyError, IndexError, TypeError):
            continue
        if not isinstance(parent, (dict, list)):
            continue  # an earlier "set" put a string where a table was: str[0] reads but cannot be written
        op = draw(st.sampled_from(["set", "set", "perturb", "perturb", "delete", "junk"]))
        old = parent[last]
        if (op == "perturb" and isinstance(old, (int, float)) and not isinstance(old, bool)
                and abs(old) < 1e300):  # an earlier "set" may have left a 400-digit int
            parent[last] = old * draw(st.floats(0.5, 1.5)) + draw(st.sampled_from([0.0, 0.1, -0.1]))
        elif op in ("set", "perturb"):
            parent[last] = draw(toml_values)
        elif op == "delete":
            del parent[last]
        elif isinstance(parent, dict):
            parent[draw(keys)] = draw(toml_values)
        else:
            parent.append(draw(toml_values))
    return doc


def _accepts_or_refuses(fn, *args, source):
    try:
        out = fn(*args)
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(f"{source}: "), msg
        where = exc.key.split("[")[0].split(".")[0]
        event(f"{fn.__name__}: refused at {where if where in TOP_KEYS or where.startswith('(') else 'junk'}")
        return None
    event(f"{fn.__name__}: accepted")
    return out


def _toml_safe(doc):
    """Only documents the writer can express (no lists of tables mixed with values at top level)."""
    try:
        text = toml_dumps(doc)
        return text if toml_dumps(tomllib.loads(text)) == text else None
    except Exception:
        return None


@FUZZ_SETTINGS
@given(st.one_of(documents, mutated_documents()))
def test_parse_scenario_fuzz(doc):
    sc = _accepts_or_refuses(parse_scenario, doc, "fuzz", source="fuzz")
    assert sc is None or isinstance(sc, Scenario)
    g = _accepts_or_refuses(graph_section, doc, "fuzz", source="fuzz")
    assert g is None or (isinstance(g, tuple) and len(g) == 3)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(documents, mutated_documents()))
def test_load_scenario_fuzz_on_written_documents(tmp_path_factory, doc):
    text = _toml_safe(doc)
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    if text is None:
        text = repr(doc)  # not TOML at all: must be refused as such
    path.write_text(text, encoding="utf-8")
    sc = _accepts_or_refuses(load_scenario, path, source=str(path))
    assert sc is None or isinstance(sc, Scenario)


PAPER_TEXT = toml_dumps(BASE)


@st.composite
def corrupted_text(draw):
    text = PAPER_TEXT
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(text)))
        j = min(len(text), i + draw(st.integers(0, 8)))
        text = text[:i] + draw(st.text(max_size=6)) + text[j:]
    return text


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200), corrupted_text()))
def test_load_scenario_fuzz_on_random_files(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("raw") / "s.toml"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8", errors="surrogatepass")
    sc = _accepts_or_refuses(load_scenario, path, source=str(path))
    assert sc is None or isinstance(sc, Scenario)


# random ρ: free text over the expression alphabet, grammar-built expressions, and attacks
EXPR_ALPHABET = "t0123456789.+-*/()eE ,_sincoexpqrtpi[]{}'\"=:;!@#\\\n\tλ"
ATTACKS = ["__import__('os').system('touch MARKER')", "open('MARKER','w')", "().__class__", "t.real",
           "(lambda: 1)()", "[t]", "{t}", "t if t else t", "t and t", "t == t", "~t", "t % 2", "t // 2",
           "t @ t", "1j*t", "True*t", "None", "...", "f'{t}'", "'t'", "sin(t, t)", "sin(x=t)", "sin(*t)",
           "math.sin(t)", "sin", "sin(t)(t)", "1e999*t", "t**1e6", "exp(exp(exp(t)))", "sqrt(t-1)",
           "1/(t-5)", "0/0", "t" * 600, "(" * 150 + "t" + ")" * 150, "-" * 500 + "t"]


def _expressions():
    leaf = st.one_of(st.just("t"), st.just("pi"), st.floats(-50, 50, allow_nan=False).map(lambda v: f"{v:g}"),
                     st.integers(-5, 5).map(str))
    return st.recursive(leaf, lambda e: st.one_of(
        st.tuples(e, st.sampled_from(["+", "-", "*", "/", "**"]), e).map(lambda p: f"({p[0]}{p[1]}{p[2]})"),
        st.tuples(st.sampled_from(["sin", "cos", "exp", "sqrt", "-"]), e).map(lambda p: f"{p[0]}({p[1]})"),
    ), max_leaves=8)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=st.one_of(st.text(EXPR_ALPHABET, max_size=40), st.text(max_size=20), _expressions(),
                      st.sampled_from(ATTACKS)), which=st.integers(0, 1))
def test_rho_fuzz(text, which, tmp_path_factory):
    cwd = os.getcwd()
    work = tmp_path_factory.mktemp("rho")
    os.chdir(work)
    try:
        doc = copy.deepcopy(BASE)
        doc["reference"]["rho"][which] = text
        doc["simulation"]["t_final"] = 20.0
        sc = _accepts_or_refuses(parse_scenario, doc, "rho-fuzz", source="rho-fuzz")
        if sc is not None:  # accepted: finite with its derivatives on the reader's probe grid
            f = sc.reference.rho[which]
            tt = np.linspace(0.0, 20.0, 257)
            assert all(np.all(np.isfinite(g(tt))) for g in (f, f.d1, f.d2))
        assert not os.path.exists("MARKER")
    finally:
        os.chdir(cwd)
