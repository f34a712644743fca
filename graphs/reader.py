"""The strict reader of scenarios: every check, one-line refusals, nothing executed.

:func:`scenario_fields` checks a TOML document (a dict) and returns the fields of a
:class:`graphs.scenario.Scenario` (filled :mod:`graphs.specs`), refusing anything
unknown or out of range with a :class:`graphs.scenario.ScenarioError` that names the
file, the key and the reason. :func:`graphs.scenario.parse_scenario` wraps it; a
scenario built in Python runs through it too, at construction. The reader imports
the specs, never the scenario module (which imports the reader).

Examples
--------
>>> scenario_fields({"gains": {"k1": 1, "k_2": 2}}, source="s.toml")
Traceback (most recent call last):
...
graphs.scenario.ScenarioError: s.toml: gains.k_2: unknown key (allowed: P, k1, k2); did you mean `k2`?
"""

import difflib
import math
import numbers
import tomllib

import networkx as nx
import numpy as np

from blocks.expressions import Expression, ExpressionError, parse_expression
from blocks.waypoints import WaypointError, WaypointPath

from .specs import (  # the model the reader fills
    P_CHOICES,
    METHODS,
    ADAPTATIONS,
    AVOIDANCES,
    ESTIMATES,
    _NAME,
    ScenarioError,
    MAX_OUTPUT_SAMPLES,
    SimulationSpec,
    ControlSpec,
    NoiseSpec,
    NetworkSpec,
    SafetySpec,
    ReferenceSpec,
    RobotSpec,
    ObstacleSpec,
    WallSpec,
    ReshapeSpec,
)

__all__ = ["scenario_fields", "graph_section", "read_toml", "did_you_mean"]


class _Reader:
    """Typed access to a TOML table that remembers the key path for errors."""

    def __init__(self, source):
        self.source = source

    def fail(self, key, reason):
        raise ScenarioError(self.source, key, reason)

    def table(self, doc, key, path, allowed, required=True):
        if key not in doc:
            if required:
                self.fail(path, "missing required section")
            return None
        val = doc[key]
        if not isinstance(val, dict):
            self.fail(path, f"must be a table, got {_tname(val)}")
        self.no_unknown(val, path, allowed)
        return val

    def no_unknown(self, tbl, path, allowed):
        for k in tbl:
            if k not in allowed:
                where = f"{path}.{k}" if path else k
                self.fail(where, f"unknown key (allowed: {', '.join(sorted(allowed))})"
                          + did_you_mean(k, allowed))

    def number(self, tbl, key, path, default=None, lo=None, hi=None, lo_open=True, hi_open=True,
               required=False):
        p = f"{path}.{key}" if path else key
        if key not in tbl:
            if required or default is None:
                self.fail(p, "missing required key")
            return float(default)
        return self.check_number(tbl[key], p, lo, hi, lo_open, hi_open)

    def check_number(self, v, p, lo=None, hi=None, lo_open=True, hi_open=True):
        # numbers.Real: a file gives int or float; Python may also give numpy scalars
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            self.fail(p, f"must be a number, got {_tname(v)}")
        try:
            v = float(v)
        except OverflowError:  # an int beyond the float range (tomllib keeps them exact)
            self.fail(p, f"must be a finite number, got an integer of {len(str(abs(v)))} digits")
        if not math.isfinite(v):
            self.fail(p, f"must be finite, got {v}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            self.fail(p, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            self.fail(p, f"must be {'<' if hi_open else '<='} {hi:g}, got {v:g}")
        return v

    def limit(self, tbl, key, path, lo=0.0, lo_open=True, unlimited="unlimited"):
        """An optional finite number > lo; None when the key is absent (``unlimited``).

        An explicit ``inf`` is refused: the key is omitted for no limit.
        """
        p = f"{path}.{key}" if path else key
        if key not in tbl:
            return None
        v = tbl[key]
        if isinstance(v, float) and math.isinf(v):
            self.fail(p, f"must be finite, got {v} (omit the key for {unlimited})")
        return self.check_number(v, p, lo=lo, lo_open=lo_open)

    def integer(self, tbl, key, path, default, lo=0):
        """An optional integer >= lo (booleans and floats such as 2.0 are refused)."""
        p = f"{path}.{key}" if path else key
        if key not in tbl:
            return default
        v = tbl[key]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
            got = _short(v) if isinstance(v, (float, np.floating)) else _tname(v)
            self.fail(p, f"must be an integer >= {lo}, got {got}")
        v = int(v)
        if v < lo:
            self.fail(p, f"must be an integer >= {lo}, got {_short(v)}")
        return v

    def vector(self, tbl, key, path, n, default=None, lo=None, lo_open=True):
        p = f"{path}.{key}" if path else key
        if key not in tbl:
            if default is None:
                self.fail(p, "missing required key")
            return tuple(float(x) for x in default)
        v = tbl[key]
        if not isinstance(v, list) or len(v) != n:
            self.fail(p, f"must be a list of {n} numbers, got {_short(v)}")
        return tuple(self.check_number(x, f"{p}[{i}]", lo=lo, lo_open=lo_open) for i, x in enumerate(v))

    def string(self, tbl, key, path, default=None, choices=None):
        p = f"{path}.{key}" if path else key
        if key not in tbl:
            if default is None:
                self.fail(p, "missing required key")
            return default
        v = tbl[key]
        if not isinstance(v, str):
            self.fail(p, f"must be a string, got {_tname(v)}")
        if choices is not None and v not in choices:
            self.fail(p, f"must be one of {', '.join(choices)}, got {v!r}")
        return v


def _tname(v):
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(v), type(v).__name__
    )


def did_you_mean(key, allowed):
    """``"; did you mean `half_axle`?"`` for the allowed key closest to a misspelt one, or ``""``.

    Examples
    --------
    >>> did_you_mean("half_axel", {"half_axle", "wheel_radius"})
    '; did you mean `half_axle`?'
    >>> did_you_mean("colour", {"half_axle", "wheel_radius"})
    ''
    """
    close = difflib.get_close_matches(str(key), sorted(allowed), n=1)
    return f"; did you mean `{close[0]}`?" if close else ""


def _short(v):
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


_TOP = {"title", "description", "simulation", "gains", "reference", "graph", "robots", "obstacles",
        "control", "noise", "safety", "walls", "network", "reshape", "live"}
_SIM = {"t_final", "output_step", "method", "rtol", "atol"}
_GAINS = {"k1", "k2", "P"}
_REF = {"rho", "a", "d", "heading", "waypoints", "speed", "closed", "estimate", "theta"}
_GRAPH = {"leader", "edges"}
_ROBOT = {"name", "pose", "zeta", "offset", "wheel_radius", "half_axle", "omega1", "omega2",
          "gamma", "a_hat", "d_hat", "max_wheel_speed", "body_radius"}
_OBST = {"center", "inner_radius", "outer_radius", "strength"}
_CONTROL = {"rate", "adaptation", "zeta_step", "delay_samples"}
_NOISE = {"pose_std", "seed"}
_NETWORK = {"loss", "burst", "range", "seed"}
_SAFETY = {"avoidance", "alpha", "sensing_range"}
_WALL = {"points", "closed"}
_RESHAPE = {"t", "duration", "offsets"}
_NEEDS_RATE = "needs control.rate (sampled-data control)"


def _parse_control(rd, doc):
    """``[control]`` and ``[noise]``: ``(ControlSpec, NoiseSpec)``; absent tables give the defaults.

    Values are checked first, then whether they need a rate.
    """
    ct = rd.table(doc, "control", "control", _CONTROL, required=False) or {}
    rate = rd.check_number(ct["rate"], "control.rate", lo=0.0) if "rate" in ct else None
    control = ControlSpec(
        rate=rate,
        adaptation=rd.string(ct, "adaptation", "control", "paper", choices=ADAPTATIONS),
        zeta_step=rd.limit(ct, "zeta_step", "control", unlimited="no limit"),
        delay_samples=rd.integer(ct, "delay_samples", "control", 0),
    )
    if not control.sampled:
        if control.zeta_step is not None:
            rd.fail("control.zeta_step", f"{_NEEDS_RATE}, got {control.zeta_step:g}")
        if control.delay_samples > 0:
            rd.fail("control.delay_samples", f"{_NEEDS_RATE}, got {_short(control.delay_samples)}")

    nt = rd.table(doc, "noise", "noise", _NOISE, required=False)
    if nt is None:
        return control, NoiseSpec()
    noise = NoiseSpec(
        pose_std=rd.vector(nt, "pose_std", "noise", 3, default=(0.0, 0.0, 0.0), lo=0.0, lo_open=False),
        seed=rd.integer(nt, "seed", "noise", 0),
    )
    if not control.sampled:  # any [noise] table, even an all-zero one
        rd.fail("noise", f"{_NEEDS_RATE}; remove [noise] for continuous time")
    return control, noise


def _parse_network(rd, doc, control):
    """``[network]``: a :class:`NetworkSpec`; an absent table gives the default (a perfect radio).

    ``loss`` in [0, 1); ``burst`` >= 1 and >= loss / (1 - loss) (no chain of
    loss fraction p has shorter runs on average); ``range`` > 0; ``seed`` an
    integer >= 0. Needs ``control.rate``. With the safety filter the packet of
    an edge carries s_bar_j with m_j (docs/departures.md §23).
    """
    nt = rd.table(doc, "network", "network", _NETWORK, required=False)
    if nt is None:
        return NetworkSpec()
    loss = rd.number(nt, "loss", "network", 0.0, lo=0.0, hi=1.0, lo_open=False)
    burst = None
    if "burst" in nt:
        burst = rd.check_number(nt["burst"], "network.burst", lo=1.0, lo_open=False)
        if not math.isfinite(burst):
            rd.fail("network.burst", f"must be finite, got {burst}")
        if loss / (1.0 - loss) > burst * (1.0 + 1e-12):
            rd.fail("network.burst", f"must be >= loss / (1 - loss) = {loss / (1 - loss):.4g} "
                    f"(the mean loss run of a loss fraction {loss:g}), got {burst:g}")
    net = NetworkSpec(loss=loss, burst=burst, range=rd.limit(nt, "range", "network"),
                      seed=rd.integer(nt, "seed", "network", 0), present=True)
    if not control.sampled:
        rd.fail("network", f"{_NEEDS_RATE}; remove [network] for continuous time")
    return net


def _parse_safety(rd, doc):
    """``[safety]``: a :class:`SafetySpec`; an absent table gives the default (the field)."""
    st = rd.table(doc, "safety", "safety", _SAFETY, required=False) or {}
    sensing = rd.limit(st, "sensing_range", "safety")
    return SafetySpec(
        avoidance=rd.string(st, "avoidance", "safety", "field", choices=AVOIDANCES),
        alpha=rd.number(st, "alpha", "safety", 10.0, lo=0.0),
        sensing_range=math.inf if sensing is None else sensing,
    )


def _robot_tables(rd, doc):
    """The ``[[robots]]`` array: present, non-empty, every entry a table."""
    if "robots" not in doc:
        rd.fail("robots", "missing required section")
    robots_raw = doc["robots"]
    if not isinstance(robots_raw, list) or not robots_raw:
        rd.fail("robots", "must be a non-empty array of tables ([[robots]])")
    for i, rt in enumerate(robots_raw):
        if not isinstance(rt, dict):
            rd.fail(f"robots[{i}]", f"must be a table, got {_tname(rt)}")
    return robots_raw


def _robot_name(rd, rt, p, names):
    """A robot's ``name``: a string matching :data:`_NAME`, not already in ``names``."""
    name = rd.string(rt, "name", p)
    if not _NAME.match(name):
        rd.fail(f"{p}.name", f"must match {_NAME.pattern} (letters, digits, _), got {name!r}")
    if name in names:
        rd.fail(f"{p}.name", f"duplicate robot name {name!r}")
    return name


def _parse_graph(rd, doc, names, order):
    """Validate ``[graph]`` against the robot names; return ``(leader, edges)``."""
    graph_t = rd.table(doc, "graph", "graph", _GRAPH)
    leader = rd.string(graph_t, "leader", "graph")
    if leader in names:
        rd.fail("graph.leader", f"{leader!r} is also a robot name")
    if "edges" not in graph_t:
        rd.fail("graph.edges", "missing required key")
    edges_raw = graph_t["edges"]
    if not isinstance(edges_raw, list) or not edges_raw:
        rd.fail("graph.edges", "must be a non-empty list of [sender, receiver(, weight)]")
    edges, seen = [], set()
    for k, e in enumerate(edges_raw):
        p = f"graph.edges[{k}]"
        if not isinstance(e, list) or len(e) not in (2, 3):
            rd.fail(p, f"must be [sender, receiver] or [sender, receiver, weight], got {_short(e)}")
        u, v = e[0], e[1]
        for j, node in enumerate((u, v)):
            if not isinstance(node, str):
                rd.fail(f"{p}[{j}]", f"must be a robot name string, got {_tname(node)}")
            if node != leader and node not in names:
                rd.fail(f"{p}[{j}]", f"unknown robot {node!r} (not the leader and not in [[robots]])")
        if u == v:
            rd.fail(p, f"self-loop on {u!r} is not allowed")
        if v == leader:
            rd.fail(p, f"edge into the leader {leader!r} is not allowed (the leader is the root)")
        if (u, v) in seen:
            rd.fail(p, f"duplicate edge {u!r} -> {v!r}")
        seen.add((u, v))
        w = rd.check_number(e[2], f"{p}[2]", lo=0.0) if len(e) == 3 else 1.0
        edges.append((u, v, w))
    G = nx.DiGraph()
    G.add_nodes_from([leader, *names])
    G.add_edges_from((u, v) for u, v, _ in edges)
    reach = nx.descendants(G, leader)
    unreachable = [n for n in order if n not in reach]
    if unreachable:
        rd.fail("graph.edges", f"robots not reachable from leader {leader!r} (Assumption 2): "
                f"{', '.join(unreachable)}")

    return leader, tuple(edges)


def _pair_in_t(rd, tbl, name, p, probe):
    """``tbl[name]``: two numbers, or numbers and expressions in t (§18, §21).

    Returns the pair of floats and :class:`blocks.expressions.Expression`, or
    None when both are numbers (then :meth:`_Reader.vector` reads it). An
    expression is parsed, never executed, and probed on the horizon like
    ``reference.rho``.
    """
    key = f"{p}.{name}"
    raw = tbl[name]
    if not isinstance(raw, list) or len(raw) != 2:
        rd.fail(key, f"must be a list of 2 numbers or expressions in t, got {_short(raw)}")
    if not any(isinstance(v, (str, Expression)) for v in raw):
        return None
    motion = []
    for j, v in enumerate(raw):
        kj = f"{key}[{j}]"
        if isinstance(v, (str, Expression)):
            try:
                f = v if isinstance(v, Expression) else parse_expression(v)
                f(probe), f.d1(probe)
            except ExpressionError as exc:
                rd.fail(kj, str(exc))
            motion.append(f)
        else:
            motion.append(rd.check_number(v, kj))
    return tuple(motion)


def _obstacle_center(rd, ot, p, probe):
    """``obstacles[k].center``: two numbers, or numbers and expressions in t (§18).

    Returns ``(center, motion)``: the centre at t = 0 as two floats, and the
    pair of floats and :class:`blocks.expressions.Expression` (None when both
    are numbers), :func:`_pair_in_t`.
    """
    if "center" not in ot:
        rd.fail(f"{p}.center", "missing required key")
    motion = _pair_in_t(rd, ot, "center", p, probe)
    if motion is None:
        return rd.vector(ot, "center", p, 2), None
    center = tuple(float(f(0.0)) if isinstance(f, Expression) else f for f in motion)
    return center, motion


def _robot_offset(rd, rt, p, probe):
    """``robots[i].offset``: two numbers, or numbers and expressions in t (§21), as a tuple."""
    if "offset" not in rt:
        return (0.0, 0.0)
    return _pair_in_t(rd, rt, "offset", p, probe) or rd.vector(rt, "offset", p, 2)


def _probe_moving_centers(rd, obstacles, sim, control, robots=()):
    """A moving centre, or an offset in t (§21), must be finite where the engines evaluate
    it: the output grid and, sampled, every sample time (on top of the horizon's probe of
    :func:`_pair_in_t`)."""
    pairs = [(f"obstacles[{k}].center", o.motion) for k, o in enumerate(obstacles)
             if o.motion is not None]
    pairs += [(f"robots[{i}].offset", r.offset) for i, r in enumerate(robots) if r.offset_moves]
    if not pairs:
        return
    times = [np.arange(0.0, sim.t_final + 0.5 * sim.output_step, sim.output_step)]
    if control.rate is not None:
        times.append(np.arange(0.0, sim.t_final + 0.5 * control.period, control.period))
    for key, pair in pairs:
        for j, f in enumerate(pair):
            if not isinstance(f, Expression):
                continue
            for grid in times:
                try:
                    f(grid), f.d1(grid)
                except ExpressionError as exc:
                    rd.fail(f"{key}[{j}]", str(exc))


def scenario_fields(doc, source="<scenario>"):
    """Check a TOML document (a dict); return the fields of a :class:`graphs.scenario.Scenario`.

    A document built in Python may give, for ``reference.rho``, an
    :class:`blocks.expressions.Expression` (probed on the horizon as a parsed
    string is) or another basis with ``d1`` and ``d2`` (such as
    :func:`blocks.reference.basis`: your own code, kept as it is and not probed)
    in place of an expression string.

    Raises
    ------
    ScenarioError
        On the first problem, naming ``source``, the key and the reason.
    """
    rd = _Reader(source)
    if not isinstance(doc, dict):
        rd.fail("(document)", f"must be a table, got {_tname(doc)}")
    rd.no_unknown(doc, "", _TOP)
    # [live] is the ROS 2 node's (formation.live reads and checks it); the other verbs
    # run the same file and leave it unread
    if "live" in doc and not isinstance(doc["live"], dict):
        rd.fail("live", f"must be a table, got {_tname(doc['live'])}")
    for k in ("title", "description"):
        if k in doc and not isinstance(doc[k], str):
            rd.fail(k, f"must be a string, got {_tname(doc[k])}")

    sim_t = rd.table(doc, "simulation", "simulation", _SIM, required=False) or {}
    t_final = rd.number(sim_t, "t_final", "simulation", 100.0, lo=0.0)
    step = rd.number(sim_t, "output_step", "simulation", 0.05, lo=0.0)
    if step > t_final:
        rd.fail("simulation.output_step", f"must be <= t_final ({t_final:g}), got {step:g}")
    if t_final / step > MAX_OUTPUT_SAMPLES:
        rd.fail("simulation.output_step",
                f"gives more than {MAX_OUTPUT_SAMPLES:.0e} output samples ({t_final / step:.3g})")
    sim = SimulationSpec(
        t_final=t_final,
        output_step=step,
        method=rd.string(sim_t, "method", "simulation", "LSODA", choices=METHODS),
        rtol=rd.number(sim_t, "rtol", "simulation", 1e-8, lo=0.0, hi=1.0),
        atol=rd.number(sim_t, "atol", "simulation", 1e-10, lo=0.0, hi=1.0),
    )

    gains = rd.table(doc, "gains", "gains", _GAINS)
    k1 = rd.number(gains, "k1", "gains", lo=0.0, required=True)
    k2 = rd.number(gains, "k2", "gains", lo=0.0, required=True)
    pchoice = rd.string(gains, "P", "gains", "auto", choices=P_CHOICES)

    probe = np.linspace(0.0, t_final, 257)
    reference = _parse_reference(rd, doc, sim, probe)
    known_a = reference.estimates == "d"

    robots, names = [], set()
    stems = {}  # every part of a name before one of its '_', to the name: O(N) checks, not N^2
    for i, rt in enumerate(_robot_tables(rd, doc)):
        p = f"robots[{i}]"
        rd.no_unknown(rt, p, _ROBOT)
        name = _robot_name(rd, rt, p, names)
        cuts = [j for j, ch in enumerate(name) if ch == "_"]
        clash = [name[:j] for j in cuts if name[:j] in names] + ([stems[name]] if name in stems
                                                                  else [])
        if clash:  # signal labels are "<robot>_<signal>": keep them unambiguous
            rd.fail(f"{p}.name", f"{name!r} and {clash[0]!r}: one name may not be the other plus '_...'")
        names.add(name)
        for j in cuts:
            stems.setdefault(name[:j], name)
        robots.append(
            RobotSpec(
                name=name,
                pose=rd.vector(rt, "pose", p, 3),
                zeta=rd.number(rt, "zeta", p, 0.0),
                offset=_robot_offset(rd, rt, p, probe),
                wheel_radius=rd.number(rt, "wheel_radius", p, lo=0.0, required=True),
                half_axle=rd.number(rt, "half_axle", p, lo=0.0, required=True),
                omega1=rd.number(rt, "omega1", p, lo=0.0, required=True),
                omega2=rd.number(rt, "omega2", p, lo=0.0, hi=math.pi / 2, required=True),
                gamma=rd.number(rt, "gamma", p, 1.0, lo=0.0),
                a_hat=_a_hat(rd, rt, p, reference) if known_a else rd.vector(
                    rt, "a_hat", p, 2, default=(0.0, 0.0)),
                d_hat=rd.vector(rt, "d_hat", p, 2, default=(0.0, 0.0)),
                max_wheel_speed=_or_inf(rd.limit(rt, "max_wheel_speed", p)),
                body_radius=rd.number(rt, "body_radius", p, 0.0, lo=0.0, lo_open=False),
            )
        )

    leader, edges = _parse_graph(rd, doc, names, [r.name for r in robots])

    obstacles = []
    obs_raw = doc.get("obstacles", [])
    if not isinstance(obs_raw, list):
        rd.fail("obstacles", "must be an array of tables ([[obstacles]])")
    for i, ot in enumerate(obs_raw):
        p = f"obstacles[{i}]"
        if not isinstance(ot, dict):
            rd.fail(p, f"must be a table, got {_tname(ot)}")
        rd.no_unknown(ot, p, _OBST)
        center, motion = _obstacle_center(rd, ot, p, probe)
        r_in = rd.number(ot, "inner_radius", p, lo=0.0, required=True)
        r_out = rd.number(ot, "outer_radius", p, required=True)
        if r_out <= r_in:
            rd.fail(f"{p}.outer_radius", f"must be > inner_radius ({r_in:g}), got {r_out:g}")
        obstacles.append(ObstacleSpec(center, r_in, r_out, rd.number(ot, "strength", p, 1.0, lo=0.0),
                                      motion=motion))
    for i, r in enumerate(robots):
        sx, sy = r.s_bar0()
        for k, o in enumerate(obstacles):
            dist = math.hypot(sx - o.center[0], sy - o.center[1])
            if dist <= o.inner_radius:
                rd.fail(f"robots[{i}].pose", f"transformed start point ({sx:.4g}, {sy:.4g}) is inside "
                        f"obstacles[{k}]'s inner radius ({dist:.4g} <= {o.inner_radius:g})")

    reshapes = _parse_reshapes(rd, doc, robots)
    control, noise = _parse_control(rd, doc)
    _probe_moving_centers(rd, obstacles, sim, control, robots)
    safety = _parse_safety(rd, doc)
    walls = _parse_walls(rd, doc, safety)
    network = _parse_network(rd, doc, control)

    return dict(
        simulation=sim, k1=k1, k2=k2, reference=reference, leader=leader, edges=edges,
        robots=tuple(robots), obstacles=tuple(obstacles), P=pchoice, source=str(source),
        extra={k: doc[k] for k in ("title", "description") if k in doc},
        control=control, noise=noise, safety=safety, walls=walls, network=network,
        reshapes=reshapes,
    )


def _parse_reference(rd, doc, sim, probe):
    """``[reference]``: a :class:`ReferenceSpec` whose ``rho`` are basis functions.

    Either ``rho`` (expressions in t), ``a`` and ``d`` (9), or ``waypoints``,
    ``speed`` and ``closed`` (docs/departures.md §22: ``rho`` = the spline,
    a = (1, 1), d = (0, 0)); never both. ``estimate`` is resolved to its
    kind's default. A reference that never moves needs ``theta`` (its
    heading), and only it may have one.
    """
    ref_t = rd.table(doc, "reference", "reference", _REF)
    estimate = None
    if "estimate" in ref_t:
        estimate = rd.string(ref_t, "estimate", "reference", choices=ESTIMATES)
    heading = rd.string(ref_t, "heading", "reference", "broadcast",
                        choices=("broadcast", "estimated"))
    if "waypoints" in ref_t:
        for k in ("rho", "a", "d"):
            if k in ref_t:
                rd.fail(f"reference.{k}", "cannot be given with reference.waypoints (a waypoint "
                        "path is rho = the spline, a = (1, 1), d = (0, 0))")
        if "theta" in ref_t:
            rd.fail("reference.theta", "a waypoint path moves (its heading is that of its "
                    "velocity): theta is only for a reference that never moves")
        path = _waypoint_path(rd, ref_t, sim)
        return ReferenceSpec(rho=path.rho, a=(1.0, 1.0), d=(0.0, 0.0), heading=heading,
                             waypoints=path.points, speed=path.speed, closed=path.closed,
                             estimate=estimate or "d")
    for k in ("speed", "closed"):
        if k in ref_t:
            rd.fail(f"reference.{k}", "only with reference.waypoints (a waypoint path)")
    if "rho" not in ref_t:
        rd.fail("reference.rho", "missing required key (or give reference.waypoints)")
    rho_raw = ref_t["rho"]
    if not isinstance(rho_raw, list) or len(rho_raw) != 2:
        rd.fail("reference.rho", f"must be a list of 2 expression strings, got {_short(rho_raw)}")
    rho = []
    for i, text in enumerate(rho_raw):
        key = f"reference.rho[{i}]"
        if _own_basis(text):  # from Python: the caller's own callables, not probed
            rho.append(text)
            continue
        if not isinstance(text, (str, Expression)):
            rd.fail(key, f"must be an expression string, got {_tname(text)}")
        try:
            f = text if isinstance(text, Expression) else parse_expression(text)
            # Probe the horizon: a basis that is not finite on [0, t_final]
            # is refused now, not mid-simulation.
            f(probe), f.d1(probe), f.d2(probe)
        except ExpressionError as exc:
            rd.fail(key, str(exc))
        rho.append(f)
    a = rd.vector(ref_t, "a", "reference", 2)
    d = rd.vector(ref_t, "d", "reference", 2, default=(0.0, 0.0))
    theta = rd.number(ref_t, "theta", "reference") if "theta" in ref_t else None
    moves = None if any(_own_basis(f) for f in rho) else np.hypot(
        a[0] * rho[0].d1(probe), a[1] * rho[1].d1(probe))
    still = moves is not None and bool(np.all(moves == 0))
    if still and theta is None:
        rd.fail("reference", "the reference never moves, so its heading theta_r is undefined: "
                "give it one, reference.theta (rad)")
    if theta is not None and moves is not None and not still:
        rd.fail("reference.theta", f"only for a reference that never moves (its heading is "
                f"then theta_r = theta); this one moves (|s_r_dot| up to {moves.max():.4g} m/s), "
                "and its heading is that of its velocity")
    if theta is not None and heading == "estimated":
        rd.fail("reference.heading", "\"estimated\" takes the heading of the estimated "
                "reference's velocity, and a still reference has none: use \"broadcast\" "
                "(theta_r = reference.theta)")
    return ReferenceSpec(rho=tuple(rho), a=a, d=d, heading=heading, estimate=estimate or "a+d",
                         theta=theta)


def _waypoint_path(rd, ref_t, sim):
    """``reference.waypoints``, ``speed`` and ``closed``: the checked
    :class:`blocks.waypoints.WaypointPath`; an open path must last the run."""
    raw = ref_t["waypoints"]
    if not isinstance(raw, (list, tuple)) or len(raw) < 2:
        rd.fail("reference.waypoints", f"needs at least 2 waypoints [x, y], got {_short(raw)}")
    pts = []
    for j, q in enumerate(raw):
        if not isinstance(q, (list, tuple)) or len(q) != 2:
            rd.fail(f"reference.waypoints[{j}]", f"must be a list of 2 numbers [x, y], got "
                    f"{_short(q)}")
        pts.append(tuple(rd.check_number(v, f"reference.waypoints[{j}][{c}]")
                         for c, v in enumerate(q)))
    if "speed" not in ref_t:
        rd.fail("reference.speed", "missing required key (m/s, the leader's speed along the "
                "waypoints)")
    speed = rd.check_number(ref_t["speed"], "reference.speed", lo=0.0)
    closed = ref_t.get("closed", False)
    if not isinstance(closed, (bool, np.bool_)):
        rd.fail("reference.closed", f"must be true or false, got {_tname(closed)}")
    try:
        path = WaypointPath(pts, speed, bool(closed))
    except WaypointError as exc:
        rd.fail(f"reference.{exc.where}", exc.reason)
    if not path.closed and sim.t_final > path.duration * (1.0 + 1e-12):
        rd.fail("reference.waypoints", f"the open path ends at t = {path.duration:.6g} s "
                f"({path.length:.6g} m at {path.speed:g} m/s), before simulation.t_final = "
                f"{sim.t_final:g} s: shorten the run, slow down, add waypoints or close the path "
                "(closed = true)")
    return path


def _a_hat(rd, rt, p, reference):
    """With ``reference.estimate = "d"`` a is known: no ``a_hat`` (it is a)."""
    if "a_hat" in rt:
        rd.fail(f"{p}.a_hat", f"with reference.estimate = \"d\" a is known and not "
                f"estimated (a_hat = a = {list(reference.a)}): remove a_hat")
    return reference.a


def _parse_walls(rd, doc, safety):
    """``[[walls]]``: a tuple of :class:`WallSpec` (docs/departures.md §20).

    Each wall has ``points`` (>= 2 finite ``[x, y]``, >= 3 when ``closed``), no
    two consecutive points equal (a zero-length segment has no normal), and
    needs the safety filter: a wall is a barrier only.
    """
    raw = doc.get("walls", [])
    if not isinstance(raw, list):
        rd.fail("walls", "must be an array of tables ([[walls]])")
    walls = []
    for i, wt in enumerate(raw):
        p = f"walls[{i}]"
        if not isinstance(wt, dict):
            rd.fail(p, f"must be a table, got {_tname(wt)}")
        rd.no_unknown(wt, p, _WALL)
        closed = wt.get("closed", False)
        if not isinstance(closed, (bool, np.bool_)):
            rd.fail(f"{p}.closed", f"must be true or false, got {_tname(closed)}")
        closed = bool(closed)
        if "points" not in wt:
            rd.fail(f"{p}.points", "missing required key")
        pts_raw = wt["points"]
        need = 3 if closed else 2
        if not isinstance(pts_raw, list) or len(pts_raw) < need:
            what = "a closed wall (a polygon)" if closed else "a wall (a polyline)"
            rd.fail(f"{p}.points", f"{what} needs at least {need} points [x, y], got "
                    f"{_short(pts_raw)}")
        pts = []
        for j, q in enumerate(pts_raw):
            if not isinstance(q, list) or len(q) != 2:
                rd.fail(f"{p}.points[{j}]", f"must be a list of 2 numbers [x, y], got {_short(q)}")
            pts.append(tuple(rd.check_number(v, f"{p}.points[{j}][{c}]") for c, v in enumerate(q)))
        ends = list(zip(range(len(pts)), range(1, len(pts))))
        if closed:
            ends.append((len(pts) - 1, 0))
        for a, b in ends:
            if pts[a] == pts[b]:
                hint = (" (a closed wall joins its last point to its first: do not repeat it)"
                        if closed and (a, b) == (len(pts) - 1, 0) else "")
                rd.fail(f"{p}.points[{b}]", f"repeats points[{a}] {list(pts[a])}: a segment of "
                        f"length 0 has no normal{hint}")
        walls.append(WallSpec(tuple(pts), closed))
    if walls and not safety.cbf:
        rd.fail("walls", f"need [safety] avoidance = \"cbf\" or \"field+cbf\", got "
                f"{safety.avoidance!r}: a wall acts only through the safety filter (it has no "
                "potential field)")
    return tuple(walls)


def _parse_reshapes(rd, doc, robots):
    """``[[reshape]]``: a tuple of :class:`ReshapeSpec` (docs/departures.md §21).

    Each table has ``t`` (s, >= 0), ``duration`` (s, > 0) and ``offsets``, a
    non-empty table of robot names to their new offsets ``[x, y]``. A name
    that is not a robot, a robot whose offset is an expression in t, and two
    reshapes of one robot that overlap in time (one starting before the
    other ends; touching is allowed) are refused.
    """
    raw = doc.get("reshape", [])
    if not isinstance(raw, list):
        rd.fail("reshape", "must be an array of tables ([[reshape]])")
    index = {r.name: i for i, r in enumerate(robots)}
    out, spans = [], {}
    for k, rt in enumerate(raw):
        p = f"reshape[{k}]"
        if not isinstance(rt, dict):
            rd.fail(p, f"must be a table, got {_tname(rt)}")
        rd.no_unknown(rt, p, _RESHAPE)
        t0 = rd.number(rt, "t", p, lo=0.0, lo_open=False, required=True)
        dur = rd.number(rt, "duration", p, lo=0.0, required=True)
        if not math.isfinite(t0 + dur):
            rd.fail(f"{p}.duration", f"t + duration must be finite, got {t0:g} + {dur:g}")
        if "offsets" not in rt:
            rd.fail(f"{p}.offsets", "missing required key")
        offs = rt["offsets"]
        if isinstance(offs, (tuple, list)) and all(isinstance(e, (tuple, list)) and len(e) == 2
                                                   for e in offs):
            offs = dict(offs)  # from Python: ReshapeSpec's ((name, (x, y)), ...)
        if not isinstance(offs, dict) or not offs:
            rd.fail(f"{p}.offsets", "must be a non-empty table of robot names to new offsets "
                    f"[x, y], got {_short(offs)}")
        pairs = []
        for name in offs:
            q = f"{p}.offsets.{name}"
            if name not in index:
                rd.fail(q, f"unknown robot {name!r} (not in [[robots]])"
                        + did_you_mean(name, index))
            i = index[name]
            if robots[i].offset_moves:
                rd.fail(q, f"robot {name!r}'s offset is an expression in t (robots[{i}].offset): "
                        "only a numeric offset is reshaped")
            value = offs[name]
            if isinstance(value, tuple):
                value = list(value)
            pairs.append((name, rd.vector({name: value}, name, f"{p}.offsets", 2)))
            for k0, a, b in spans.get(name, ()):
                if t0 < b and a < t0 + dur:
                    rd.fail(q, f"overlaps reshape[{k0}] ({name!r} reshapes over [{a:g}, {b:g}] "
                            f"s there, over [{t0:g}, {t0 + dur:g}] s here): one robot's reshapes "
                            "must not overlap")
            spans.setdefault(name, []).append((k, t0, t0 + dur))
        out.append(ReshapeSpec(t0, dur, tuple(pairs)))
    return tuple(out)


def _own_basis(f):
    """A basis function built in Python from callables (not text, not a parsed Expression)."""
    return (not isinstance(f, (str, Expression)) and callable(f)
            and callable(getattr(f, "d1", None)) and callable(getattr(f, "d2", None)))


def _or_inf(v):
    return math.inf if v is None else v


def graph_section(doc, source="<scenario>"):
    """Only ``[graph]`` and the ``[[robots]]`` names: ``(leader, names, edges)``.

    What ``formation-sim graph`` needs; the rest of the file is not read.

    Examples
    --------
    >>> doc = {"graph": {"leader": "L", "edges": [["L", "a"], ["a", "b", 2.0]]},
    ...        "robots": [{"name": "a"}, {"name": "b"}]}
    >>> graph_section(doc)
    ('L', ('a', 'b'), (('L', 'a', 1.0), ('a', 'b', 2.0)))
    """
    rd = _Reader(source)
    if not isinstance(doc, dict):
        rd.fail("(document)", f"must be a table, got {_tname(doc)}")
    names = []
    for i, rt in enumerate(_robot_tables(rd, doc)):
        names.append(_robot_name(rd, rt, f"robots[{i}]", names))
    leader, edges = _parse_graph(rd, doc, set(names), names)
    return leader, tuple(names), edges


def read_toml(path):
    """Read a TOML file; every failure is a :class:`ScenarioError` naming the file."""
    path = str(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise ScenarioError(path, "(file)", "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(path, "(file)", "is a directory, not a scenario file") from None
    except OSError as exc:
        raise ScenarioError(path, "(file)", f"cannot be read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(path, "(file)", f"is not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "(toml)", f"invalid TOML: {exc}") from None
    except ValueError as exc:  # tomllib lets int('9' * 5000) through: the digit limit
        raise ScenarioError(path, "(toml)", f"invalid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses once per nesting level of arrays/inline tables
        raise ScenarioError(path, "(toml)", "invalid TOML: arrays or inline tables nested too deeply") from None
