"""Scenarios: from a strict TOML file, from Python, and the paper's built-in default.

A scenario fixes everything a run needs: the horizon and solver, the gains,
the reference (9), the digraph, the robots and the obstacles. The schema is
documented in the README ("Scenario files"). Every value is checked; any
problem raises :class:`ScenarioError` with a one-line message naming the
file, the key (``robots[1].omega2``) and the reason. Nothing in a file is
ever executed: the basis functions are parsed by
:func:`blocks.expressions.parse_expression`, an ``ast`` whitelist.

A scenario built in Python (``Scenario(...)``, :meth:`Scenario.replace`,
:func:`scenario_for`) is checked exactly as a file is, at construction, by
the same reader (:mod:`graphs.reader`) and with the same one-line
:class:`ScenarioError`; expression strings given for ``rho`` are parsed as a
file's are.

``[reference]`` gives either ``rho`` (expressions in t), ``a`` and ``d``, or a
leader that follows ``waypoints`` at a ``speed`` (``closed`` or not;
docs/departures.md §22); ``estimate`` ("a+d" or "d") says what the robots
that do not hear the leader estimate, and a reference that never moves
needs its heading ``theta`` (:meth:`ReferenceSpec.still`).

Optional tables describe a real robot rather than the paper's ideal one:
``[control]`` (sampled-data control: ``rate``, ``adaptation``,
``zeta_step``, ``delay_samples``), ``[noise]`` (what a sampled controller
reads: ``pose_std``, ``seed``), ``[safety]`` (``avoidance``, ``alpha``,
``sensing_range``) and, per robot, ``max_wheel_speed`` and ``body_radius``.
Without them a scenario is exactly the paper's continuous-time one, and
:meth:`Scenario.to_document` leaves them out. Decisions of the reader:

- ``[noise]``, ``control.zeta_step`` and ``control.delay_samples > 0`` need
  ``control.rate``; any ``[noise]`` table is refused without a rate, even an
  all-zero one (``delay_samples = 0`` is the default and always accepted).
- "unlimited" is spelt by omitting the key: an explicit ``inf`` for
  ``max_wheel_speed``, ``zeta_step`` or ``sensing_range`` is refused.
- ``delay_samples`` and ``seed`` are integers: ``2.0`` is refused.
- a control period longer than ``simulation.output_step`` is accepted.

Examples
--------
>>> sc = default_scenario()
>>> [r.name for r in sc.robots], sc.reference.a
(['r1', 'r2'], (1.0, 10.0))
>>> parse_scenario({"gains": {"k1": 1, "k2": -2}}, source="inline")
Traceback (most recent call last):
...
graphs.scenario.ScenarioError: inline: gains.k2: must be > 0, got -2
>>> sc.control.sampled, sc.safety.avoidance, sc.robots[0].max_wheel_speed
(False, 'field', inf)
>>> doc = sc.to_document()
>>> doc["control"] = {"rate": 50.0, "adaptation": "normalized", "delay_samples": 2}
>>> parse_scenario(doc, source="inline").describe_control()
'sampled at 50 Hz, normalized adaptation, delay 2 samples'
>>> del doc["control"]["rate"]
>>> parse_scenario(doc, source="inline")
Traceback (most recent call last):
...
graphs.scenario.ScenarioError: inline: control.delay_samples: needs control.rate (sampled-data control), got 2
"""

import dataclasses
import importlib.resources
import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property

import networkx as nx

from blocks.obstacle_field import Obstacles
from blocks.offsets import Offsets

from .reader import graph_section, read_toml, scenario_fields
from .specs import (
    ADAPTATIONS,
    AVOIDANCES,
    DEFAULT_SCENARIO,
    MAX_OUTPUT_SAMPLES,
    METHODS,
    P_CHOICES,
    ControlSpec,
    NetworkSpec,
    NoiseSpec,
    ObstacleSpec,
    ReferenceSpec,
    ReshapeSpec,
    RobotSpec,
    SafetySpec,
    ScenarioError,
    SimulationSpec,
    WallSpec,
)

__all__ = [
    "MAX_OUTPUT_SAMPLES",
    "ScenarioError",
    "SimulationSpec",
    "ControlSpec",
    "NoiseSpec",
    "NetworkSpec",
    "SafetySpec",
    "ReferenceSpec",
    "RobotSpec",
    "ObstacleSpec",
    "WallSpec",
    "ReshapeSpec",
    "Scenario",
    "load_scenario",
    "read_toml",
    "graph_section",
    "parse_scenario",
    "scenario_for",
    "default_scenario",
    "DEFAULT_SCENARIO",
    "P_CHOICES",
    "METHODS",
    "ADAPTATIONS",
    "AVOIDANCES",
]

#: The spec each field of a Scenario must hold (a file's table).
_SPECS = {"simulation": SimulationSpec, "reference": ReferenceSpec, "control": ControlSpec,
          "noise": NoiseSpec, "safety": SafetySpec, "network": NetworkSpec}


@dataclass(frozen=True)
class Scenario:
    """A complete, validated scenario.

    Build one with :func:`load_scenario`, :func:`parse_scenario`,
    :func:`default_scenario` or :func:`scenario_for`; derive variants with
    :meth:`replace`, :meth:`without_obstacles`, :meth:`with_simulation` or
    :meth:`with_graph`. ``control``, ``noise`` and ``safety`` default to the
    absent tables (the paper's continuous-time run with the potential field);
    :meth:`describe_control` sums them up.

    Constructed directly (or by :meth:`replace`), a scenario is checked at
    once by the reader of files, so it is refused with the same one-line
    :class:`ScenarioError` a file would be, keys spelt as in a file
    (``robots[1].omega2``). The values are then those the reader gives:
    numbers as floats, lists as tuples, ``robots`` and ``obstacles`` given
    as tables (dicts) as specs, and ``reference.rho`` strings as parsed
    :class:`blocks.expressions.Expression` objects.

    Examples
    --------
    >>> sc = default_scenario()
    >>> sc.replace(reference=ReferenceSpec(rho=("cos(0.1*t)", "sin(0.1*t)"), a=(10, 10))).reference
    ReferenceSpec(rho=(Expression('cos(0.1*t)'), Expression('sin(0.1*t)')), a=(10.0, 10.0), d=(0.0, 0.0), heading='broadcast')
    >>> sc.replace(reference=ReferenceSpec(rho=("cos(0.1*t)", "sin(0.1*t"), a=(10, 10)))
    Traceback (most recent call last):
    ...
    graphs.scenario.ScenarioError: <default:paper.toml>: reference.rho[1]: ...
    >>> sc.replace(robots=(sc.robots[0], RobotSpec("r2", (1, 1.2, 1), 0.25, 0.75, 0.1, 2.0)))
    Traceback (most recent call last):
    ...
    graphs.scenario.ScenarioError: <default:paper.toml>: robots[1].omega2: must be < 1.5708, got 2
    """

    simulation: SimulationSpec
    k1: float
    k2: float
    reference: ReferenceSpec
    leader: str
    edges: tuple
    robots: tuple
    obstacles: tuple = ()
    P: str = "auto"
    source: str = "<scenario>"
    extra: dict = field(default_factory=dict, compare=False)
    control: ControlSpec = ControlSpec()
    noise: NoiseSpec = NoiseSpec()
    safety: SafetySpec = SafetySpec()
    walls: tuple = ()
    network: NetworkSpec = NetworkSpec()
    #: ``[[reshape]]`` (docs/departures.md §21): :class:`ReshapeSpec` in the file's order.
    reshapes: tuple = ()

    def __post_init__(self):
        # The reader of files checks it; its values replace the ones given.
        for name, value in scenario_fields(self._document(), self.source).items():
            object.__setattr__(self, name, value)

    @classmethod
    def _from_checked(cls, fields):
        """A scenario of fields the reader has just checked (not checked a second time)."""
        sc = object.__new__(cls)
        for f in dataclasses.fields(cls):
            object.__setattr__(sc, f.name, fields[f.name])
        return sc

    def _document(self):
        """The document the reader checks: :meth:`to_document`, with ``rho``'s own objects."""
        for name, spec in _SPECS.items():
            value = getattr(self, name)
            if not isinstance(value, spec):
                raise ScenarioError(self.source, name, f"must be a {spec.__name__}, "
                                    f"got {type(value).__name__}")
        for name, spec in (("robots", RobotSpec), ("obstacles", ObstacleSpec),
                           ("walls", WallSpec), ("reshapes", ReshapeSpec)):
            value = getattr(self, name)
            if not isinstance(value, (tuple, list)) or not all(isinstance(v, (spec, dict))
                                                               for v in value):
                raise ScenarioError(self.source, name, f"must be a sequence of {spec.__name__} "
                                    f"or tables (dict), got {_short(value)}")
        if not isinstance(self.extra, dict):
            raise ScenarioError(self.source, "extra", f"must be a dict, got {_short(self.extra)}")
        doc = self.to_document()
        if self.reference.is_waypoints:  # §22: the points, speed and closed, as given
            return doc
        rho = self.reference.rho
        if not isinstance(rho, (tuple, list)) or len(rho) != 2:
            raise ScenarioError(self.source, "reference.rho",
                                f"must be a list of 2 expression strings, got {_short(rho)}")
        doc["reference"]["rho"] = list(rho)  # strings, Expressions or bases, as given
        for rt, r in zip(doc["robots"], self.robots):  # offsets as given too (§21)
            if isinstance(r, RobotSpec):
                rt["offset"] = list(r.offset)
        return doc

    def graph(self):
        """The communication digraph (edge u -> v: v receives u's data)."""
        G = nx.DiGraph()
        G.add_node(self.leader)
        G.add_nodes_from(r.name for r in self.robots)
        for u, v, w in self.edges:
            G.add_edge(u, v, weight=w)
        return G

    def robot(self, name):
        """The :class:`RobotSpec` called ``name`` (a dict look-up: O(1), not a scan)."""
        return self._robots_by_name[name]

    @cached_property
    def _robots_by_name(self):
        # the first of a name, as the scan it replaces (the reader refuses duplicates)
        by_name = {}
        for r in self.robots:
            by_name.setdefault(r.name, r)
        return by_name

    def obstacle_set(self):
        """The obstacles as a vectorised :class:`blocks.obstacle_field.Obstacles`."""
        if not self.obstacles:
            return Obstacles.none()
        return Obstacles(
            [o.center for o in self.obstacles],
            [o.inner_radius for o in self.obstacles],
            [o.outer_radius for o in self.obstacles],
            [o.strength for o in self.obstacles],
            motion=_motions(self.obstacles),
        )

    def offset_set(self, order=None):
        """Every robot's offset q_i(t) with the reshapes, :class:`blocks.offsets.Offsets`
        (docs/departures.md §21), robots in ``order`` (names; default the scenario's).

        Examples
        --------
        >>> sc = default_scenario()
        >>> [q.tolist() for q in sc.offset_set().at(3.0)]      # the paper's: constant
        [[2.0, 3.0], [3.0, -5.0], [0.0, 0.0], [0.0, 0.0]]
        >>> sc.offset_set(["r2", "r1"]).at(3.0)[0].tolist()
        [3.0, 2.0]
        """
        names = [r.name for r in self.robots] if order is None else list(order)
        where = {n: i for i, n in enumerate(names)}
        moves = [(where[name], rs.t, rs.duration, q) for rs in self.reshapes
                 for name, q in rs.offsets]
        return Offsets([self.robot(n).offset for n in names], moves)

    @property
    def changing_offsets(self):
        """Whether some robot's offset changes with time (an expression in t or a reshape, §21)."""
        return bool(self.reshapes) or any(r.offset_moves for r in self.robots)

    @property
    def moving_obstacles(self):
        """Whether some obstacle's centre moves (docs/departures.md §18)."""
        return any(getattr(o, "motion", None) is not None for o in self.obstacles)

    def replace(self, **changes):
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def without_obstacles(self):
        """The same scenario with the field switched off (Figures 7, 8, 11)."""
        return dataclasses.replace(self, obstacles=())

    def to_document(self):
        """The scenario as a TOML-shaped dict that :func:`parse_scenario` reads back.

        Examples
        --------
        >>> sc = default_scenario()
        >>> parse_scenario(sc.to_document()).to_document() == sc.to_document()
        True
        """
        sim = self.simulation
        doc = {
            "simulation": {"t_final": sim.t_final, "output_step": sim.output_step,
                           "method": sim.method, "rtol": sim.rtol, "atol": sim.atol},
            "gains": {"k1": self.k1, "k2": self.k2, "P": self.P},
            "reference": _reference_doc(self.reference),
            "graph": {"leader": self.leader, "edges": _listed(self.edges)},
            "robots": [_robot_doc(r, self.reference) for r in self.robots],
            "obstacles": [_obstacle_doc(o) for o in self.obstacles],
        }
        if self.control != ControlSpec():
            c = self.control
            doc["control"] = {**({} if c.rate is None else {"rate": c.rate}),
                              "adaptation": c.adaptation,
                              **({} if c.zeta_step is None else {"zeta_step": c.zeta_step}),
                              "delay_samples": c.delay_samples}
        if self.noise != NoiseSpec():
            doc["noise"] = {"pose_std": _listed(self.noise.pose_std), "seed": self.noise.seed}
        if self.network != NetworkSpec():  # [network] as given, even at loss 0
            nw = self.network
            doc["network"] = {"loss": nw.loss, **({} if nw.burst is None else {"burst": nw.burst}),
                              **({} if nw.range is None else {"range": nw.range}),
                              "seed": nw.seed}
        if self.safety != SafetySpec():
            s = self.safety
            doc["safety"] = {"avoidance": s.avoidance, "alpha": s.alpha,
                             **({"sensing_range": s.sensing_range}
                                if s.sensing_range != math.inf else {})}
        if self.walls:
            doc["walls"] = [_wall_doc(w) for w in self.walls]
        if self.reshapes:
            doc["reshape"] = [_reshape_doc(r) for r in self.reshapes]
        doc.update(self.extra)
        return doc

    def describe_control(self):
        """A one-line summary of ``[control]`` and ``[noise]`` (for CLI output).

        Examples
        --------
        >>> default_scenario().describe_control()
        'continuous time'
        >>> sc = default_scenario().replace(control=ControlSpec(rate=50.0, adaptation="normalized",
        ...     zeta_step=0.3, delay_samples=1), noise=NoiseSpec((0.01, 0.01, 0.005)))
        >>> sc.describe_control()
        'sampled at 50 Hz, normalized adaptation, |zeta step| <= 0.3, delay 1 sample, pose noise (0.01, 0.01, 0.005)'
        """
        c = self.control
        parts = [f"sampled at {c.rate:g} Hz" if c.sampled else "continuous time"]
        if c.adaptation != "paper":
            parts.append(f"{c.adaptation} adaptation")
        if c.zeta_step is not None:
            parts.append(f"|zeta step| <= {c.zeta_step:g}")
        if c.delay_samples:
            parts.append(f"delay {c.delay_samples} sample{'s' if c.delay_samples != 1 else ''}")
        if self.noise.active:
            parts.append("pose noise (" + ", ".join(f"{s:g}" for s in self.noise.pose_std) + ")")
        if self.network.present:
            nw = self.network
            parts.append(f"radio loss {nw.loss:g}" + ("" if nw.burst is None else f" burst {nw.burst:g}")
                         + ("" if nw.range is None else f" range {nw.range:g} m"))
        return ", ".join(parts)

    def with_graph(self, graph, robots=None, leader=None):
        """A validated copy on another digraph, optionally with other robots.

        Parameters
        ----------
        graph : networkx.DiGraph
            Edge u -> v: v receives u's data; ``weight`` attribute, default 1.
        robots : sequence of RobotSpec or dict, optional
            The robots (``[[robots]]`` tables or specs); default: keep the
            current ones (then the graph's followers must be their names).
        leader : str, optional
            Default: the current leader.

        Every check of :func:`parse_scenario` runs again (Assumption 2, names,
        starting points inside obstacles), so the result is as trustworthy
        as a scenario read from a file. The basis functions are kept as they
        are (a :func:`blocks.reference.basis` too).

        Examples
        --------
        >>> import networkx as nx
        >>> sc = default_scenario()
        >>> G = nx.DiGraph([("leader", "r1"), ("leader", "r2")])
        >>> [e[:2] for e in sc.with_graph(G).edges]
        [('leader', 'r1'), ('leader', 'r2')]
        >>> sc.with_graph(nx.DiGraph([("leader", "r1"), ("r2", "r1")]))
        Traceback (most recent call last):
        ...
        graphs.scenario.ScenarioError: <default:paper.toml> (with_graph): graph.edges: robots not reachable from leader 'leader' (Assumption 2): r2
        """
        doc = self._document()
        doc["graph"] = {
            "leader": self.leader if leader is None else leader,
            "edges": [[u, v, float(d.get("weight", 1.0))] for u, v, d in graph.edges(data=True)],
        }
        if robots is not None:
            doc["robots"] = [_robot_doc(r, self.reference) if isinstance(r, RobotSpec) else dict(r) for r in robots]
        return parse_scenario(doc, source=f"{self.source} (with_graph)")

    def with_simulation(self, **changes):
        """A copy with some ``[simulation]`` values changed."""
        return dataclasses.replace(self, simulation=dataclasses.replace(self.simulation, **changes))


def _reference_doc(ref):
    """The ``[reference]`` table of a :class:`ReferenceSpec` (§22: waypoints or rho, the
    estimate where it is not its kind's default, theta where given)."""
    if ref.is_waypoints:
        doc = {"waypoints": _listed(ref.waypoints), "speed": ref.speed,
               "closed": bool(ref.closed), "heading": ref.heading}
        # rho, a, d given from Python beside the waypoints (not the path's own): kept, and
        # refused by the reader, rather than dropped
        if ref.rho is not None and getattr(ref.rho[0], "path", None) is None:
            doc["rho"] = _listed(ref.rho_text)
        if ref.a is not None and tuple(ref.a) != (1.0, 1.0):
            doc["a"] = _listed(ref.a)
        if tuple(ref.d) != (0.0, 0.0):
            doc["d"] = _listed(ref.d)
        default = "d"
    else:
        doc = {"rho": _listed(ref.rho_text), "a": _listed(ref.a), "d": _listed(ref.d),
               "heading": ref.heading}
        default = "a+d"
    if ref.estimate is not None and ref.estimate != default:
        doc["estimate"] = ref.estimate
    if ref.theta is not None:
        doc["theta"] = ref.theta
    return doc


def _robot_doc(r, reference=None):
    """A ``[[robots]]`` table from a :class:`RobotSpec` (a dict is one already).

    With ``reference.estimate = "d"`` (a known, §22) a robot has no ``a_hat``: it
    is left out where it is a (or the default 0), and kept, to be refused, otherwise.
    """
    if isinstance(r, dict):
        return {k: _listed(v) for k, v in r.items()}
    offset = [f if isinstance(f, (int, float)) else str(f) for f in r.offset]  # §21: as text
    doc = {"name": r.name, "pose": _listed(r.pose), "zeta": r.zeta, "offset": offset,
           "wheel_radius": r.wheel_radius, "half_axle": r.half_axle, "omega1": r.omega1,
           "omega2": r.omega2, "gamma": r.gamma, "a_hat": _listed(r.a_hat),
           "d_hat": _listed(r.d_hat)}
    if reference is not None and reference.estimates == "d":
        a = reference.a if reference.a is not None else (1.0, 1.0)
        if tuple(r.a_hat) in (tuple(float(v) for v in a), (0.0, 0.0)):
            del doc["a_hat"]
    if r.max_wheel_speed != math.inf:  # unlimited is spelt by omitting the key (NaN is refused)
        doc["max_wheel_speed"] = r.max_wheel_speed
    if r.body_radius != 0.0:
        doc["body_radius"] = r.body_radius
    return doc


def _obstacle_doc(o):
    """An ``[[obstacles]]`` table from an :class:`ObstacleSpec` (a dict is one already)."""
    if isinstance(o, dict):
        return {k: _listed(v) for k, v in o.items()}
    center = _listed(o.center) if o.motion is None else [  # §18: the expressions as text
        f if isinstance(f, float) else str(f) for f in o.motion]
    return {"center": center, "inner_radius": o.inner_radius,
            "outer_radius": o.outer_radius, "strength": o.strength}


def _motions(obstacles):
    """Each obstacle's centre as a pair of numbers or expressions, or None if none moves."""
    if not any(getattr(o, "motion", None) is not None for o in obstacles):
        return None
    return [o.center if o.motion is None else o.motion for o in obstacles]


def _wall_doc(w):
    """A ``[[walls]]`` table from a :class:`WallSpec` (a dict is one already)."""
    if isinstance(w, dict):
        return {k: _listed(v) for k, v in w.items()}
    return {"points": _listed(w.points), "closed": w.closed}


def _reshape_doc(r):
    """A ``[[reshape]]`` table from a :class:`ReshapeSpec` (a dict is one already)."""
    if isinstance(r, dict):
        return {k: _offsets_doc(v) if k == "offsets" else _listed(v) for k, v in r.items()}
    return {"t": r.t, "duration": r.duration, "offsets": _offsets_doc(r.offsets)}


def _offsets_doc(v):
    """A reshape's ``offsets`` as a table of lists: from a dict or ``((name, (x, y)), ...)``."""
    try:
        return {n: _listed(q) for n, q in dict(v).items()}
    except (TypeError, ValueError):  # not a table: the reader refuses it as it is
        return _listed(v)


def _listed(v):
    """Tuples and arrays as the lists a TOML document holds (nested too); the rest unchanged."""
    if hasattr(v, "tolist") and not isinstance(v, (str, bytes)):
        v = v.tolist()
    if isinstance(v, (tuple, list)):
        return [_listed(x) for x in v]
    return v


def _short(v):
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


# --------------------------------------------------------------------------- reading


def load_scenario(path):
    """Read and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        For a missing or unreadable file, invalid TOML, or any invalid value.
    """
    return parse_scenario(read_toml(path), source=str(path))


def default_scenario():
    """The built-in default: the paper's Section 4 (docs/departures.md §9) with two obstacles.

    The paper gives no obstacle data; the two obstacles of docs/departures.md §10 sit on
    robot 1's and robot 2's paths at (18, 6.2) and (37, -2.4).
    """
    text = importlib.resources.files("graphs").joinpath("scenarios", DEFAULT_SCENARIO).read_text()
    return parse_scenario(tomllib.loads(text), source=f"<default:{DEFAULT_SCENARIO}>")


def parse_scenario(doc, source="<scenario>"):
    """Check a TOML document (a dict) and return the :class:`Scenario` it describes.

    Raises
    ------
    ScenarioError
        On the first problem, naming ``source``, the key and the reason
        (:func:`graphs.reader.scenario_fields` does the checking).

    Examples
    --------
    >>> doc = default_scenario().to_document()
    >>> doc["robots"][1]["half_axel"] = 0.75
    >>> parse_scenario(doc, source="s.toml")
    Traceback (most recent call last):
    ...
    graphs.scenario.ScenarioError: s.toml: robots[1].half_axel: unknown key (allowed: ...); did you mean `half_axle`?
    """
    return Scenario._from_checked(scenario_fields(doc, source))


def scenario_for(graph, leader, offsets, poses, *, estimates=None, base=None, robot=None,
                 obstacles=()):
    """A checked scenario on the digraph ``graph``: one robot per follower, all alike.

    Every node of ``graph`` but ``leader`` becomes a robot: a copy of
    ``robot`` with the node's name, its pose and its formation offset. The
    gains, reference, horizon, solver, ``[control]``, ``[noise]`` and
    ``[safety]`` are ``base``'s. The result is checked as a file is
    (Assumption 2, names, start points inside obstacles), and refused with
    the same one-line :class:`ScenarioError`.

    Parameters
    ----------
    graph : networkx.DiGraph
        Edge u -> v: v receives u's data; ``weight`` attribute, default 1.
    leader : str
        The node that is the leader (the root); not a robot.
    offsets, poses : mapping
        Per robot name, its offset ``(o_x, o_y)`` (m) and its start
        ``(x, y, theta)`` (m, m, rad). Every robot needs both; a name that is
        not a robot is refused.
    estimates : (a_hat, d_hat), optional
        Every robot's initial estimates of the reference's ``a`` and ``d``;
        default: the true ``(a, d)`` of ``base``'s reference.
    base : Scenario, optional
        Default: :func:`default_scenario` (the paper's Section 4).
    robot : RobotSpec, optional
        The template: wheel radius, half axle, omega1, omega2, zeta, gamma,
        wheel limit and body radius. Default: ``base``'s last robot (in the
        paper's scenario ``r2``: r = 0.25, b = 0.75, omega = (0.1, 1), gamma = 4).
    obstacles : sequence of ObstacleSpec, optional
        Default: none.

    Returns
    -------
    Scenario

    Examples
    --------
    >>> import networkx as nx
    >>> G = nx.DiGraph([("leader", "a"), ("a", "b"), ("leader", "b", {"weight": 2.0})])
    >>> sc = scenario_for(G, "leader", {"a": (2, 0), "b": (-2, 0)},
    ...                   {"a": (1, 1, 0), "b": (1, -1, 0)})
    >>> [(r.name, r.pose, r.offset, r.gamma) for r in sc.robots]
    [('a', (1.0, 1.0, 0.0), (2.0, 0.0), 4.0), ('b', (1.0, -1.0, 0.0), (-2.0, 0.0), 4.0)]
    >>> sc.edges  # in networkx's order: by sender
    (('leader', 'a', 1.0), ('leader', 'b', 2.0), ('a', 'b', 1.0))
    >>> scenario_for(nx.DiGraph([("leader", "a"), ("b", "a")]), "leader",
    ...              {"a": (0, 0), "b": (0, 0)}, {"a": (0, 0, 0), "b": (1, 0, 0)})
    Traceback (most recent call last):
    ...
    graphs.scenario.ScenarioError: <default:paper.toml> (scenario_for): graph.edges: robots not reachable from leader 'leader' (Assumption 2): b
    """
    base = default_scenario() if base is None else base
    template = base.robots[-1] if robot is None else robot
    source = f"{base.source} (scenario_for)"
    if not isinstance(graph, nx.DiGraph) or leader not in graph:
        raise ScenarioError(source, "graph", f"must be a networkx.DiGraph with the leader "
                            f"{leader!r} as a node, got {_short(graph)}")
    names = [n for n in graph if n != leader]
    for what, table in (("offsets", offsets), ("poses", poses)):
        missing = [str(n) for n in names if n not in table]
        extra = [str(n) for n in table if n not in graph or n == leader]
        if missing or extra:
            raise ScenarioError(source, what, f"no entry for robot {missing[0]!r}" if missing
                                else f"{extra[0]!r} is not a robot of the graph")
    a_hat, d_hat = (base.reference.a, base.reference.d) if estimates is None else estimates
    robots = tuple(dataclasses.replace(template, name=n, pose=poses[n], offset=offsets[n],
                                       a_hat=a_hat, d_hat=d_hat) for n in names)
    edges = tuple((u, v, w) for u, v, w in graph.edges(data="weight", default=1.0))
    return base.replace(leader=leader, robots=robots, edges=edges, obstacles=tuple(obstacles),
                        source=source)
