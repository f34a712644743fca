"""Suite files of ``formation-sim compare``: read as strictly as a scenario, expanded into runs.

A suite names the controllers, one robot model, the control rate, and the
scenarios; each ``(scenario, n, seed)`` becomes one scenario of this library
(robots ``r1..rn``, every one pinned to the leader, walls where the kind has
them), which every controller runs. Nothing in a suite is executed, and a bad
suite is refused before anything runs, with one line naming the file, the key
and the reason (:class:`graphs.scenario.ScenarioError`).

::

    [suite]
    seeds = 20                  # runs per (scenario, n, controller): seeds 0 .. seeds-1
    controllers = ["transverse", "nid", "barrier_certificate", "orca"]
    t_final = 40.0              # s
    output_step = 0.05          # s, the rows every metric is computed from (default 0.05)
    jitter = 0.05               # m, starts moved by up to this in x and y (default 0.05)
    heading_jitter = 0.2        # rad, initial headings (toward the goal) moved by up to this
    look_ahead = 0.1414         # m, l of nid, orca, barrier_certificate (default sqrt(2) omega1)
    seed = 0                    # the generator's base seed (default 0)

    [robot]                     # the [[robots]] keys, one model for every run
    wheel_radius = 0.05
    half_axle = 0.15
    max_wheel_speed = 30.0      # needed by orca and barrier_certificate
    body_radius = 0.2
    omega1 = 0.1
    omega2 = 1.0

    [gains]                     # of (13): k1 also the goal gain of barrier_certificate
    k1 = 1.0                    # (default 1)
    k2 = 2.0                    # (default 2)

    [control]
    rate = 50.0                 # Hz, required: every controller is sampled

    [safety]                    # alpha (1/s) and sensing_range (m) of the CBF of transverse, nid
    alpha = 10.0

    [[scenarios]]
    kind = "circle_swap"        # n robots on a circle, each to its antipode
    n = [4, 8]
    radius = 3.0

Kinds: ``circle_swap`` (``radius``); ``random_swap`` (``area``, m^2: random
starts and goals in a square of that area); ``doorway`` (``gap``, m, and
``distance``, m, default 3: a block of robots passes a gap in a wall at x = 0
to the block mirrored through the gap's centre); ``formation_gap`` (``gap``,
m, and ``speed``, m/s, default 0.5: a wedge moving along +x becomes a column
through a gap between two blocks and a wedge again, by ``[[reshape]]``,
docs/departures.md §21); ``scenario`` (``file``: a scenario file, relative to the
suite, run as it is for every seed with the starts jittered). Every kind but
``scenario`` takes ``n`` (a list, or one integer >= 2) and an optional
``name`` (default: the kind, or the file's stem).

Examples
--------
>>> suite = parse_suite({"suite": {"seeds": 2, "controllers": ["nid"], "t_final": 5.0},
...                      "robot": {"wheel_radius": 0.05, "half_axle": 0.15, "omega1": 0.1,
...                                "omega2": 1.0, "body_radius": 0.2, "max_wheel_speed": 30.0},
...                      "control": {"rate": 20.0},
...                      "scenarios": [{"kind": "circle_swap", "n": [3], "radius": 2.0}]},
...                     source="s.toml")
>>> [(r.name, r.n, r.seed) for r in expand_suite(suite)]
[('circle_swap', 3, 0), ('circle_swap', 3, 1)]
>>> parse_suite({"suite": {"seeds": 0}}, source="s.toml")
Traceback (most recent call last):
...
graphs.scenario.ScenarioError: s.toml: suite.seeds: must be an integer >= 1, got 0
"""

import math
import numbers
import os
import tomllib
from dataclasses import dataclass, field

import numpy as np

from graphs.reader import did_you_mean
from graphs.scenario import ScenarioError, load_scenario, parse_scenario
from graphs.specs import ReferenceSpec

from ..baselines import CONTROLLERS, EXTRAS
from ..refusal import require

__all__ = ["Suite", "SuiteScenario", "CompareRun", "KINDS", "read_suite", "parse_suite",
           "expand_suite", "goal_reference", "GOAL_HEADING"]

_TOP = {"title", "description", "suite", "robot", "gains", "control", "safety", "scenarios"}
_SUITE = {"seeds", "controllers", "t_final", "output_step", "jitter", "heading_jitter",
          "look_ahead", "seed"}
_ROBOT = {"wheel_radius", "half_axle", "omega1", "omega2", "max_wheel_speed", "body_radius",
          "zeta", "gamma"}
_GAINS = {"k1", "k2"}
_CONTROL = {"rate", "zeta_step"}
_SAFETY = {"alpha", "sensing_range"}
#: Each kind's own keys (besides ``kind``, ``name`` and, but for ``scenario``, ``n``).
KINDS = {"circle_swap": {"radius"}, "random_swap": {"area"}, "doorway": {"gap", "distance"},
         "formation_gap": {"gap", "speed"}, "scenario": {"file"}}
#: The defaults of the kinds' optional keys.
_DEFAULTS = {"distance": 3.0, "speed": 0.5}
#: formation_gap: the reshapes' duration (s), the column's spacing (m), the wedge's ranks
#: (m behind, m aside per rank), the blocks' length (m), the time the column forms (s).
GAP_RESHAPE, GAP_COLUMN, GAP_WEDGE, GAP_BLOCKS, GAP_FORMED = 4.0, 1.0, (1.5, 1.0), 6.0, 12.0
#: The controllers that steer a look-ahead point (their start needs 2 l of room).
_POINT = ("nid", "barrier_certificate", "orca")
#: The heading (rad) of the still reference of the generated kinds (see :func:`goal_reference`).
GOAL_HEADING = 0.0
#: Tries of the random placement per robot before a random_swap is refused.
_TRIES = 2000


def goal_reference(center=(0.0, 0.0), theta=GOAL_HEADING):
    """The reference of a generated run: ``(the [reference] table, a note for the metadata)``.

    The one place the goal reference is made: a still reference with a heading,
    :meth:`graphs.specs.ReferenceSpec.still` (docs/departures.md §22), at
    ``center`` with heading ``theta``. Every robot's slot is ``s_r - q_i``;
    under the transverse law each robot comes to rest within omega1 of it and
    its wheels stop. Every controller tracks the same slots and is judged
    against them.

    Examples
    --------
    >>> table, note = goal_reference((1.0, -2.0), 0.5)
    >>> table["rho"], table["a"], table["d"], table["theta"]
    (['1.0', '-2.0'], [1.0, 1.0], [0.0, 0.0], 0.5)
    """
    spec = ReferenceSpec.still(center, theta)
    table = {"rho": list(spec.rho), "a": list(spec.a), "d": list(spec.d), "theta": spec.theta}
    note = (f"still reference at ({spec.rho[0]}, {spec.rho[1]}) m, heading {spec.theta:g} rad "
            "(docs/departures.md §22); every controller tracks the same slots s_r - q_i")
    return table, note


@dataclass(frozen=True)
class SuiteScenario:
    """One ``[[scenarios]]`` entry: its ``name``, ``kind``, robot counts ``n`` and own keys."""

    index: int
    name: str
    kind: str
    n: tuple
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Suite:
    """A checked suite file (see the module docstring)."""

    source: str
    title: str
    seeds: int
    controllers: tuple
    t_final: float
    output_step: float
    jitter: float
    heading_jitter: float
    look_ahead: object
    seed: int
    robot: dict
    gains: dict
    control: dict
    safety: dict
    scenarios: tuple

    def to_dict(self):
        """The suite as resolved, for ``compare.json``."""
        return {"source": self.source, "title": self.title, "seeds": self.seeds,
                "controllers": list(self.controllers), "t_final": self.t_final,
                "output_step": self.output_step, "jitter": self.jitter,
                "heading_jitter": self.heading_jitter, "look_ahead": self.look_ahead,
                "seed": self.seed, "robot": self.robot, "gains": self.gains,
                "control": self.control, "safety": self.safety,
                "scenarios": [{"name": s.name, "kind": s.kind, "n": list(s.n), **s.params}
                              for s in self.scenarios]}


@dataclass(frozen=True)
class CompareRun:
    """One ``(scenario, n, seed)``: the library scenario every controller runs."""

    name: str
    kind: str
    n: int
    seed: int
    scenario: object
    note: str = ""


class _Reader:
    def __init__(self, source):
        self.source = source

    def fail(self, key, reason):
        raise ScenarioError(self.source, key, reason)

    def table(self, doc, key, allowed, required=False):
        if key not in doc:
            if required:
                self.fail(key, "missing required section")
            return {}
        val = doc[key]
        if not isinstance(val, dict):
            self.fail(key, f"must be a table, got {_tname(val)}")
        self.known(val, key, allowed)
        return val

    def known(self, tbl, path, allowed):
        for k in tbl:
            if k not in allowed:
                self.fail(f"{path}.{k}" if path else k, f"unknown key (allowed: "
                          f"{', '.join(sorted(allowed))})" + did_you_mean(k, allowed))

    def number(self, tbl, key, path, default=None, lo=None, lo_open=True):
        p = f"{path}.{key}"
        if key not in tbl:
            if default is None:
                self.fail(p, "missing required key")
            return float(default)
        v = tbl[key]
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            self.fail(p, f"must be a finite number, got {_short(v)}")
        v = float(v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            self.fail(p, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
        return v

    def integer(self, v, p, lo):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
            self.fail(p, f"must be an integer >= {lo}, got {_short(v)}")
        return int(v)


def _tname(v):
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(v), type(v).__name__)


def _short(v):
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def read_suite(path):
    """Read and check a suite file; see :func:`parse_suite`."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ScenarioError(path, "(file)", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(path, "(file)", f"cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "(file)", f"not valid TOML: {exc}") from None
    return parse_suite(doc, source=path, base_dir=os.path.dirname(os.path.abspath(path)))


def _probe(doc_robot, gains, control, safety, source):
    """The [robot], [gains], [control] and [safety] tables, checked by the scenario reader."""
    doc = {"gains": {"k1": 1.0, "k2": 2.0, **gains},
           "reference": {"rho": ["t", "0"], "a": [1.0, 1.0]},
           "graph": {"leader": "leader", "edges": [["leader", "r1"]]},
           "control": control, "safety": {"avoidance": "cbf", **safety},
           "robots": [{"name": "r1", "pose": [0.0, 0.0, 0.0], **doc_robot}]}
    try:
        parse_scenario(doc, source=source)
    except ScenarioError as exc:
        key = exc.key.replace("robots[0].", "robot.")
        raise ScenarioError(source, key, exc.reason) from None


def parse_suite(doc, source="<suite>", base_dir=None):
    """Check a suite document (a dict); return a :class:`Suite`.

    Raises
    ------
    graphs.scenario.ScenarioError
        The first problem, naming ``source``, the key and the reason.
    formation.refusal.MissingExtra
        A controller whose extra is not installed.
    """
    rd = _Reader(source)
    if not isinstance(doc, dict):
        rd.fail("(document)", f"must be a table, got {_tname(doc)}")
    rd.known(doc, "", _TOP)
    st = rd.table(doc, "suite", _SUITE, required=True)
    if "seeds" not in st:
        rd.fail("suite.seeds", "missing required key")
    seeds = rd.integer(st["seeds"], "suite.seeds", 1)
    ctl = st.get("controllers")
    if not isinstance(ctl, list) or not ctl or not all(isinstance(c, str) for c in ctl):
        rd.fail("suite.controllers", f"must be a non-empty list of controller names "
                f"({', '.join(CONTROLLERS)}), got {_short(ctl)}")
    for c in ctl:
        if c not in CONTROLLERS:
            rd.fail("suite.controllers", f"unknown controller {c!r} (one of "
                    f"{', '.join(CONTROLLERS)})" + did_you_mean(c, CONTROLLERS))
    if len(set(ctl)) != len(ctl):
        rd.fail("suite.controllers", f"lists a controller twice: {_short(ctl)}")
    for c in ctl:  # a missing extra is refused now, naming it
        if c in EXTRAS:
            module, extra = EXTRAS[c]
            require(module, extra, f"the {c} controller")
    t_final = rd.number(st, "t_final", "suite", lo=0.0)
    step = rd.number(st, "output_step", "suite", 0.05, lo=0.0)
    if step > t_final:
        rd.fail("suite.output_step", f"must be <= t_final ({t_final:g}), got {step:g}")
    jitter = rd.number(st, "jitter", "suite", 0.05, lo=0.0, lo_open=False)
    hjitter = rd.number(st, "heading_jitter", "suite", 0.2, lo=0.0, lo_open=False)
    look = rd.number(st, "look_ahead", "suite", lo=0.0) if "look_ahead" in st else None
    seed = rd.integer(st.get("seed", 0), "suite.seed", 0)

    robot = dict(rd.table(doc, "robot", _ROBOT, required=True))
    gains = dict(rd.table(doc, "gains", _GAINS))
    control = dict(rd.table(doc, "control", _CONTROL, required=True))
    safety = dict(rd.table(doc, "safety", _SAFETY))
    if "rate" not in control:
        rd.fail("control.rate", "missing required key (every controller runs sampled)")
    _probe(robot, gains, control, safety, source)
    limited = [c for c in ctl if c in ("orca", "barrier_certificate")]
    if limited and "max_wheel_speed" not in robot:
        rd.fail("robot.max_wheel_speed", f"missing: {limited[0]} needs a wheel limit (its "
                "maximum speed)")
    gains = {"k1": float(gains.get("k1", 1.0)), "k2": float(gains.get("k2", 2.0))}

    raw = doc.get("scenarios")
    if not isinstance(raw, list) or not raw:
        rd.fail("scenarios", "missing: give at least one [[scenarios]] table")
    scenarios, names = [], {}
    for k, entry in enumerate(raw):
        p = f"scenarios[{k}]"
        if not isinstance(entry, dict):
            rd.fail(p, f"must be a table, got {_tname(entry)}")
        kind = entry.get("kind")
        if kind not in KINDS:
            rd.fail(f"{p}.kind", f"must be one of {', '.join(KINDS)}, got {_short(kind)}"
                    + (did_you_mean(kind, KINDS) if isinstance(kind, str) else ""))
        allowed = KINDS[kind] | {"kind", "name"} | (set() if kind == "scenario" else {"n"})
        rd.known(entry, p, allowed)
        name = entry.get("name", kind if kind != "scenario" else None)
        params, ns = {}, (None,)
        if kind == "scenario":
            params["file"] = _scenario_file(rd, entry, p, base_dir, ctl)
            name = name or os.path.splitext(os.path.basename(entry["file"]))[0]
        else:
            if "n" not in entry:
                rd.fail(f"{p}.n", "missing required key")
            n_raw = entry["n"] if isinstance(entry["n"], list) else [entry["n"]]
            if not n_raw:
                rd.fail(f"{p}.n", "must list at least one robot count")
            ns = tuple(rd.integer(v, f"{p}.n", 2) for v in n_raw)
            for key in sorted(KINDS[kind]):
                if key in _DEFAULTS:
                    params[key] = rd.number(entry, key, p, _DEFAULTS[key], lo=0.0)
                else:
                    params[key] = rd.number(entry, key, p, lo=0.0)
        if not isinstance(name, str) or not name:
            rd.fail(f"{p}.name", f"must be a non-empty string, got {_short(name)}")
        if name in names:
            rd.fail(f"{p}.name", f"{name!r} is the name of scenarios[{names[name]}] too; give "
                    "each entry its own name")
        names[name] = k
        scenarios.append(SuiteScenario(k, name, kind, ns, params))
    suite = Suite(source=str(source), title=str(doc.get("title", "")), seeds=seeds,
                  controllers=tuple(ctl), t_final=t_final, output_step=step, jitter=jitter,
                  heading_jitter=hjitter, look_ahead=look, seed=seed, robot=robot, gains=gains,
                  control=control, safety=safety, scenarios=tuple(scenarios))
    for sc in suite.scenarios:
        _check_geometry(rd, suite, sc)
    return suite


def _scenario_file(rd, entry, p, base_dir, controllers):
    f = entry.get("file")
    if not isinstance(f, str) or not f:
        rd.fail(f"{p}.file", f"must be a scenario file name, got {_short(f)}")
    path = f if os.path.isabs(f) else os.path.join(base_dir or os.getcwd(), f)
    sc = load_scenario(path)  # its own refusals name that file
    if sc.control.rate is None:
        rd.fail(f"{p}.file", f"{f}: needs [control] rate (every controller runs sampled)")
    if len(sc.robots) < 2:
        rd.fail(f"{p}.file", f"{f}: has {len(sc.robots)} robot; a comparison needs n >= 2")
    base = [c for c in controllers if c != "transverse"]
    if base:
        c = base[0]
        from graphs.topology import topology

        topo = topology(sc.graph(), sc.leader)
        loose = [n for n, pin in zip(topo.followers, topo.pinned) if not pin]
        why = (f"robot {loose[0]} is not pinned (only transverse estimates the reference)"
               if loose else "it has moving obstacles" if sc.moving_obstacles
               else "it has [noise]" if sc.noise.active
               else "it has [network]" if sc.network.present
               else "it has control.delay_samples" if sc.control.delay_samples else "")
        if not why and any(math.isinf(r.max_wheel_speed) for r in sc.robots) and c != "nid":
            why = "a robot has no max_wheel_speed"
        if why:
            rd.fail(f"{p}.file", f"{f}: controller {c} cannot run it: {why}")
    return path


def _look(suite):
    """l of the point-based controllers (m): the suite's, or sqrt(2) omega1."""
    return suite.look_ahead if suite.look_ahead is not None else math.sqrt(2.0) * float(
        suite.robot["omega1"])


def _spacing(suite, jittered=True):
    """How far apart two starts must be for every controller of the suite to start safely.

    The bodies (2 rho) plus, each side, the larger of the transverse margin
    (the barrier's sqrt(2) omega1 plus |s - s_bar| <= omega1 at the start)
    and the look-ahead points' 2 l, plus (``jittered``) the jitter of both,
    plus 5 cm.
    """
    rho, w1 = float(suite.robot.get("body_radius", 0.0)), float(suite.robot["omega1"])
    margin = max(w1 + math.sqrt(2.0) * w1, 2.0 * _look(suite))
    spread = 2.0 * math.sqrt(2.0) * suite.jitter if jittered else 0.0
    return 2.0 * rho + 2.0 * margin + spread + 0.05


def _check_gap(rd, p, sc, suite, what):
    """Refuse ``sc``'s ``gap`` narrower than two bodies plus margins (:func:`_least_gap`)."""
    least = _least_gap(suite)
    if sc.params["gap"] < least:
        rd.fail(f"{p}.gap", f"{sc.params['gap']:g} m is narrower than two bodies plus "
                f"margins, 2 (body_radius + max(sqrt(2) omega1, look_ahead)) = "
                f"{least:.3g} m: {what}")


def _least_gap(suite):
    """The narrowest gap a robot fits through: 2 (rho + max(sqrt(2) omega1, l)) (m)."""
    rho = float(suite.robot.get("body_radius", 0.0))
    return 2.0 * (rho + max(math.sqrt(2.0) * float(suite.robot["omega1"]), _look(suite)))


def _gap_times(speed, n):
    """formation_gap: ``(where the blocks start (m), when the wedge forms again (s))``.

    The reference moves along +x at ``speed``; the column forms over
    [GAP_FORMED - GAP_RESHAPE, GAP_FORMED] and the tip reaches the blocks at
    GAP_FORMED; the wedge forms again once the last robot of the column,
    (n - 1) GAP_COLUMN behind the tip, is 1 m past the blocks' end.
    """
    x0 = speed * GAP_FORMED
    return x0, (x0 + GAP_BLOCKS + (n - 1) * GAP_COLUMN + 1.0) / speed


def _check_geometry(rd, suite, sc):
    p = f"scenarios[{sc.index}]"
    need = _spacing(suite)
    if sc.kind == "circle_swap":
        # A controller that cannot start from these poses gives rows of unsafe_start; only
        # bodies that may overlap (no controller can start) are refused.
        R, rho = sc.params["radius"], float(suite.robot.get("body_radius", 0.0))
        bodies = 2.0 * rho + 2.0 * math.sqrt(2.0) * suite.jitter
        for n in sc.n:
            chord = 2.0 * R * math.sin(math.pi / n)
            if chord <= bodies:
                rd.fail(f"{p}.n", f"{n} robots on a circle of radius {R:g} m start "
                        f"{chord:.3g} m apart: their bodies (2 body_radius + the jitter of "
                        f"both, {bodies:.3g} m) may overlap; a radius of more than "
                        f"{bodies / (2.0 * math.sin(math.pi / n)):.3g} m fits them")
    elif sc.kind == "random_swap":
        side, need = math.sqrt(sc.params["area"]), _spacing(suite, jittered=False)
        for n in sc.n:
            if n * need * need > 0.35 * side * side:
                rd.fail(f"{p}.area", f"{sc.params['area']:g} m^2 is too small for {n} random "
                        f"starts {need:.3g} m apart (at least {n * need * need / 0.35:.3g} m^2)")
    elif sc.kind == "formation_gap":
        _check_gap(rd, p, sc, suite, "the column does not fit through")
        for n in sc.n:
            end = _gap_times(sc.params["speed"], n)[1] + GAP_RESHAPE + 2.0
            if suite.t_final < end:
                rd.fail("suite.t_final", f"{suite.t_final:g} s is too short for scenarios[{sc.index}] "
                        f"with n = {n}: its wedge forms again at "
                        f"{end - 2.0:g} s; give t_final >= {end:g} s (or a larger speed)")
    elif sc.kind == "doorway":
        _check_gap(rd, p, sc, suite, "no robot fits through")
        if sc.params["distance"] < need:
            rd.fail(f"{p}.distance", f"{sc.params['distance']:g} m puts the robots within "
                    f"{need:.3g} m of the wall")


# --------------------------------------------------------------------------- expansion


def _rng(suite, sc, n, seed):
    return np.random.default_rng([suite.seed, sc.index, n, seed])


def _jittered(rng, pts, jitter):
    return pts + rng.uniform(-jitter, jitter, size=pts.shape)


def _circle(suite, sc, n, rng):
    phi = 2.0 * math.pi * np.arange(n) / n
    R = sc.params["radius"]
    start = R * np.column_stack([np.cos(phi), np.sin(phi)])
    return _jittered(rng, start, suite.jitter), -start, ()


def _random(suite, sc, n, rng, name, seed):
    side, need = math.sqrt(sc.params["area"]), _spacing(suite, jittered=False)

    def place():
        pts = []
        for _ in range(n):
            for _ in range(_TRIES):
                c = rng.uniform(-side / 2, side / 2, size=2)
                if all(math.dist(c, q) >= need for q in pts):
                    pts.append(c)
                    break
            else:
                raise ScenarioError(suite.source, f"scenarios[{sc.index}].area",
                                    f"no room for {n} random starts {need:.3g} m apart in "
                                    f"{sc.params['area']:g} m^2 (seed {seed})")
        return np.array(pts)

    return place(), place(), ()


def _doorway(suite, sc, n, rng):
    s, D, gap = 1.2 * _spacing(suite), sc.params["distance"], sc.params["gap"]
    m = math.ceil(math.sqrt(n))  # robots per rank across y
    pts = []
    for i in range(n):
        rank, j = divmod(i, m)
        in_rank = min(m, n - rank * m)
        pts.append((-D - rank * s, (j - (in_rank - 1) / 2.0) * s))
    start = np.array(pts)
    top = float(np.abs(start[:, 1]).max()) + D + 2.0
    walls = ({"points": [[0.0, gap / 2.0], [0.0, top]]},
             {"points": [[0.0, -top], [0.0, -gap / 2.0]]})
    return _jittered(rng, start, suite.jitter), -start, walls  # mirrored through the gap


def _formation_gap(suite, sc, n, rng):
    """The wedge -> column -> wedge of the missions issue (examples/doorway.toml), n robots.

    ``(start, offsets, walls, reference table, reshape tables, note)``: the tip
    r1 on the reference, robot k (k >= 1) of the wedge at rank j = ceil(k / 2),
    GAP_WEDGE[0] j behind and GAP_WEDGE[1] j to the left (k odd) or right; the
    column puts robot k GAP_COLUMN k behind the tip. Two blocks GAP_BLOCKS long
    leave a gap ``gap`` wide on the reference's line. The starts are the slots
    at t = 0, jittered, heading along +x.
    """
    v, gap = sc.params["speed"], sc.params["gap"]
    back, side = GAP_WEDGE
    wedge, column = [(0.0, 0.0)], [(0.0, 0.0)]
    for k in range(1, n):
        j = (k + 1) // 2
        wedge.append((back * j, -side * j if k % 2 else side * j))
        column.append((GAP_COLUMN * k, 0.0))
    wedge, column = np.array(wedge), np.array(column)
    x0, t_back = _gap_times(v, n)
    top = gap / 2.0 + max(3.4, float(np.abs(wedge[:, 1]).max()) + 2.0)
    x1 = x0 + GAP_BLOCKS
    walls = ({"points": [[x0, gap / 2.0], [x1, gap / 2.0], [x1, top], [x0, top]], "closed": True},
             {"points": [[x0, -top], [x1, -top], [x1, -gap / 2.0], [x0, -gap / 2.0]],
              "closed": True})
    names = [f"r{k + 1}" for k in range(n)]
    reshape = [{"t": GAP_FORMED - GAP_RESHAPE, "duration": GAP_RESHAPE,
                "offsets": {nm: [float(q[0]), float(q[1])] for nm, q in zip(names[1:], column[1:])}},
               {"t": t_back, "duration": GAP_RESHAPE,
                "offsets": {nm: [float(q[0]), float(q[1])] for nm, q in zip(names[1:], wedge[1:])}}]
    ref = {"rho": ["t", "0"], "a": [float(v), 1.0]}
    note = (f"formation_gap: the reference moves along +x at {v:g} m/s; the wedge becomes a "
            f"column {GAP_COLUMN:g} m apart over [{GAP_FORMED - GAP_RESHAPE:g}, {GAP_FORMED:g}] s "
            f"and a wedge again from {t_back:g} s (docs/departures.md §21); every controller "
            "tracks the same moving slots s_r(t) - q_i(t)")
    return _jittered(rng, -wedge, suite.jitter), wedge, walls, ref, reshape, note


def _run_doc(suite, name, n, seed, start, goal, walls, rng, moving=None):
    """One generated run's scenario document; ``moving`` = (offsets, reference, reshape,
    note) for a formation that moves (formation_gap), else still goals ``goal``."""
    if moving is None:
        ref, note = goal_reference()
        cx, cy = (float(v) for v in ref["rho"])  # s_r: each slot s_r - q_i is its goal
        offsets = np.column_stack([cx - goal[:, 0], cy - goal[:, 1]])
        heading = np.arctan2(goal[:, 1] - start[:, 1], goal[:, 0] - start[:, 0])
    else:
        offsets, ref, reshape, note = moving
        heading = np.zeros(n)  # along the reference
    heading = heading + rng.uniform(-suite.heading_jitter, suite.heading_jitter, size=n)
    robots = [{**suite.robot, "name": f"r{i + 1}",
               "pose": [float(start[i, 0]), float(start[i, 1]), float(heading[i])],
               "offset": [float(offsets[i, 0]), float(offsets[i, 1])]}
              for i in range(n)]
    doc = {"title": f"{name}, n = {n}, seed {seed} ({suite.source})",
           "simulation": {"t_final": suite.t_final, "output_step": suite.output_step},
           "gains": dict(suite.gains), "reference": ref,
           "graph": {"leader": "leader", "edges": [["leader", r["name"]] for r in robots]},
           "control": dict(suite.control),
           "safety": {"avoidance": "cbf", **suite.safety}, "robots": robots}
    if walls:
        doc["walls"] = [dict(w) for w in walls]
    if moving is not None:
        doc["reshape"] = [dict(r) for r in reshape]
    return doc, note


def _from_file(suite, sc, seed, rng):
    base = load_scenario(sc.params["file"])
    doc = base.to_document()
    doc["simulation"] = {**doc.get("simulation", {}), "t_final": suite.t_final,
                         "output_step": suite.output_step}
    for r in doc["robots"]:
        x, y, th = r["pose"]
        dx, dy = rng.uniform(-suite.jitter, suite.jitter, size=2)
        dth = rng.uniform(-suite.heading_jitter, suite.heading_jitter)
        r["pose"] = [float(x + dx), float(y + dy), float(th + dth)]
    return doc, "the scenario file's own reference"


def expand_suite(suite):
    """Every ``(scenario, n, seed)`` of the suite as a :class:`CompareRun`, checked.

    Each run's scenario goes through the scenario reader before anything runs.
    A controller whose own margins the start already violates is not a refusal:
    its rows say ``unsafe_start`` (:class:`formation.baselines.UnsafeStart`). The starts of seed k are the same for every
    controller (``numpy.random.default_rng([suite seed, scenario index, n, k])``).

    Raises
    ------
    graphs.scenario.ScenarioError
        Naming the suite, the scenario entry, n, the seed and the reason.
    """
    runs = []
    for sc in suite.scenarios:
        for n in sc.n:
            for seed in range(suite.seeds):
                rng = _rng(suite, sc, 0 if n is None else n, seed)
                where = f"scenarios[{sc.index}]" + ("" if n is None else f" (n = {n}") + \
                    (f", seed {seed})" if n is not None else f" (seed {seed})")
                if sc.kind == "scenario":
                    doc, note = _from_file(suite, sc, seed, rng)
                else:
                    if sc.kind == "circle_swap":
                        start, goal, walls = _circle(suite, sc, n, rng)
                    elif sc.kind == "random_swap":
                        start, goal, walls = _random(suite, sc, n, rng, sc.name, seed)
                    elif sc.kind == "doorway":
                        start, goal, walls = _doorway(suite, sc, n, rng)
                    if sc.kind == "formation_gap":
                        start, offs, walls, ref, reshape, note = _formation_gap(suite, sc, n, rng)
                        doc, note = _run_doc(suite, sc.name, n, seed, start, None, walls, rng,
                                             (offs, ref, reshape, note))
                    else:
                        doc, note = _run_doc(suite, sc.name, n, seed, start, goal, walls, rng)
                try:
                    scenario = parse_scenario(doc, source=f"{suite.source} {where}")
                except ScenarioError as exc:
                    raise ScenarioError(suite.source, where, f"{exc.key}: {exc.reason}") from None
                except ValueError as exc:
                    raise ScenarioError(suite.source, where, str(exc)) from None
                runs.append(CompareRun(sc.name, sc.kind, len(scenario.robots), seed, scenario,
                                       note))
    return runs
