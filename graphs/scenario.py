"""Scenario files: a strict TOML reader and the paper's built-in default.

A scenario fixes everything a run needs: the horizon and solver, the gains,
the reference (9), the digraph, the robots and the obstacles. The schema is
documented in the README ("Scenario files"). Every value is checked; any
problem raises :class:`ScenarioError` with a one-line message naming the
file, the key (``robots[1].omega2``) and the reason. Nothing in a file is
ever executed: the basis functions are parsed by
:func:`blocks.expressions.parse_expression`, an ``ast`` whitelist.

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
import re
import tomllib
from dataclasses import dataclass, field

import networkx as nx

from blocks.obstacle_field import Obstacles
from blocks.transformer import transverse_point

__all__ = [
    "MAX_OUTPUT_SAMPLES",
    "ScenarioError",
    "SimulationSpec",
    "ControlSpec",
    "NoiseSpec",
    "SafetySpec",
    "ReferenceSpec",
    "RobotSpec",
    "ObstacleSpec",
    "Scenario",
    "load_scenario",
    "read_toml",
    "graph_section",
    "parse_scenario",
    "default_scenario",
    "DEFAULT_SCENARIO",
    "P_CHOICES",
    "METHODS",
    "ADAPTATIONS",
    "AVOIDANCES",
]

P_CHOICES = ("auto", "paper", "alternative")
METHODS = ("LSODA", "BDF", "Radau", "RK45", "RK23", "DOP853")
#: ``control.adaptation``: the paper's adaptive law, or its normalized variant.
ADAPTATIONS = ("paper", "normalized")
#: ``safety.avoidance``: the potential field (the paper), a control barrier
#: function, both, or nothing.
AVOIDANCES = ("field", "cbf", "field+cbf", "none")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")

#: File name of the built-in default (the paper's Section 4 with two obstacles).
DEFAULT_SCENARIO = "paper.toml"


class ScenarioError(ValueError):
    """A scenario could not be accepted.

    ``str(err)`` is one line: ``"<source>: <key>: <reason>"``.

    Examples
    --------
    >>> err = ScenarioError("s.toml", "robots[1].omega2", "must be in (0, pi/2), got 2.0")
    >>> str(err)
    's.toml: robots[1].omega2: must be in (0, pi/2), got 2.0'
    >>> err.key
    'robots[1].omega2'
    """

    def __init__(self, source, key, reason):
        self.source, self.key, self.reason = str(source), str(key), str(reason)
        super().__init__(f"{self.source}: {self.key}: {self.reason}".replace("\n", " "))


#: At most this many output samples per run (t_final / output_step): the
#: output grid, the CSV and the plots are kept in memory.
MAX_OUTPUT_SAMPLES = 1_000_000


@dataclass(frozen=True)
class SimulationSpec:
    """Horizon, output grid and solver settings (``[simulation]``)."""

    t_final: float = 100.0
    output_step: float = 0.05
    method: str = "LSODA"
    rtol: float = 1e-8
    atol: float = 1e-10


@dataclass(frozen=True)
class ControlSpec:
    """How the controller runs (``[control]``); the default is the paper's continuous time.

    ``rate`` (Hz) None: continuous time. Otherwise sampled-data control with a
    zero-order hold: the inputs are recomputed every ``period`` s and held.
    ``zeta_step`` (sampled only): ``|zeta_dot| <= zeta_step * rate``, None for
    no limit. ``delay_samples`` (sampled only): neighbours' data arrive that
    many samples late.

    Examples
    --------
    >>> ControlSpec().sampled, ControlSpec(rate=50.0).period
    (False, 0.02)
    """

    rate: float | None = None
    adaptation: str = "paper"
    zeta_step: float | None = None
    delay_samples: int = 0

    @property
    def sampled(self):
        """True for sampled-data control (``rate`` is given)."""
        return self.rate is not None

    @property
    def period(self):
        """The sampling period ``1 / rate`` (s), or None in continuous time."""
        return None if self.rate is None else 1.0 / self.rate


@dataclass(frozen=True)
class NoiseSpec:
    """Measurement noise on what a sampled controller reads (``[noise]``).

    ``pose_std``: standard deviations of x, y (m) and theta (rad); ``seed``
    for the generator (an integer >= 0).
    """

    pose_std: tuple = (0.0, 0.0, 0.0)
    seed: int = 0

    @property
    def active(self):
        """True when some standard deviation is > 0."""
        return any(s > 0 for s in self.pose_std)


@dataclass(frozen=True)
class SafetySpec:
    """Collision avoidance (``[safety]``); the default is the paper's potential field.

    ``avoidance`` is one of :data:`AVOIDANCES`; ``alpha`` (1/s) is the class-K
    gain of the barrier condition; robots farther apart than
    ``sensing_range`` (m, default unlimited) ignore each other.

    Examples
    --------
    >>> SafetySpec().field, SafetySpec().cbf, SafetySpec("field+cbf").cbf
    (True, False, True)
    """

    avoidance: str = "field"
    alpha: float = 10.0
    sensing_range: float = math.inf

    @property
    def field(self):
        """True when the potential field (7) is used."""
        return self.avoidance in ("field", "field+cbf")

    @property
    def cbf(self):
        """True when the control barrier function filter is used."""
        return self.avoidance in ("cbf", "field+cbf")


@dataclass(frozen=True)
class ReferenceSpec:
    """Reference (9): ``s_r = a ⊙ rho(t) + d`` (``[reference]``)."""

    rho: tuple
    a: tuple
    d: tuple = (0.0, 0.0)
    heading: str = "broadcast"

    @property
    def rho_text(self):
        return tuple(getattr(f, "text", repr(f)) for f in self.rho)

    # An Expression compares by identity; two references are the same when
    # their texts are (so that parse_scenario(sc.to_document()) == sc).
    def _key(self):
        return (self.rho_text, self.a, self.d, self.heading)

    def __eq__(self, other):
        if other.__class__ is not self.__class__:
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


@dataclass(frozen=True)
class RobotSpec:
    """One robot (``[[robots]]``): pose, transverse function, offset, estimator."""

    name: str
    pose: tuple
    wheel_radius: float
    half_axle: float
    omega1: float
    omega2: float
    zeta: float = 0.0
    offset: tuple = (0.0, 0.0)
    gamma: float = 1.0
    a_hat: tuple = (0.0, 0.0)
    d_hat: tuple = (0.0, 0.0)
    #: rad/s; ``inf`` (key omitted): unlimited.
    max_wheel_speed: float = math.inf
    #: m; the robot is a disc of this radius around (x, y).
    body_radius: float = 0.0

    def s_bar0(self):
        """The transformed point (5) at the initial state."""
        x, y, th = self.pose
        sx, sy, _ = transverse_point(x, y, th, self.zeta, self.omega1, self.omega2)
        return sx, sy


@dataclass(frozen=True)
class ObstacleSpec:
    """One circular obstacle (``[[obstacles]]``)."""

    center: tuple
    inner_radius: float
    outer_radius: float
    strength: float = 1.0


@dataclass(frozen=True)
class Scenario:
    """A complete, validated scenario.

    Build one with :func:`load_scenario`, :func:`parse_scenario` or
    :func:`default_scenario`; derive variants with :meth:`replace`,
    :meth:`without_obstacles` or :meth:`with_graph`. ``control``, ``noise``
    and ``safety`` default to the absent tables (the paper's continuous-time
    run with the potential field); :meth:`describe_control` sums them up.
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

    def graph(self):
        """The communication digraph (edge u -> v: v receives u's data)."""
        G = nx.DiGraph()
        G.add_node(self.leader)
        G.add_nodes_from(r.name for r in self.robots)
        for u, v, w in self.edges:
            G.add_edge(u, v, weight=w)
        return G

    def robot(self, name):
        """The :class:`RobotSpec` called ``name``."""
        for r in self.robots:
            if r.name == name:
                return r
        raise KeyError(name)

    def obstacle_set(self):
        """The obstacles as a vectorised :class:`blocks.obstacle_field.Obstacles`."""
        if not self.obstacles:
            return Obstacles.none()
        return Obstacles(
            [o.center for o in self.obstacles],
            [o.inner_radius for o in self.obstacles],
            [o.outer_radius for o in self.obstacles],
            [o.strength for o in self.obstacles],
        )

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
            "reference": {"rho": list(self.reference.rho_text), "a": list(self.reference.a),
                          "d": list(self.reference.d), "heading": self.reference.heading},
            "graph": {"leader": self.leader, "edges": [[u, v, w] for u, v, w in self.edges]},
            "robots": [_robot_doc(r) for r in self.robots],
            "obstacles": [{"center": list(o.center), "inner_radius": o.inner_radius,
                           "outer_radius": o.outer_radius, "strength": o.strength}
                          for o in self.obstacles],
        }
        if self.control != ControlSpec():
            c = self.control
            doc["control"] = {**({} if c.rate is None else {"rate": c.rate}),
                              "adaptation": c.adaptation,
                              **({} if c.zeta_step is None else {"zeta_step": c.zeta_step}),
                              "delay_samples": c.delay_samples}
        if self.noise != NoiseSpec():
            doc["noise"] = {"pose_std": list(self.noise.pose_std), "seed": self.noise.seed}
        if self.safety != SafetySpec():
            s = self.safety
            doc["safety"] = {"avoidance": s.avoidance, "alpha": s.alpha,
                             **({"sensing_range": s.sensing_range}
                                if math.isfinite(s.sensing_range) else {})}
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
        as a scenario read from a file.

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
        doc = self.to_document()
        doc["graph"] = {
            "leader": self.leader if leader is None else leader,
            "edges": [[u, v, float(d.get("weight", 1.0))] for u, v, d in graph.edges(data=True)],
        }
        if robots is not None:
            doc["robots"] = [_robot_doc(r) if isinstance(r, RobotSpec) else dict(r) for r in robots]
        return parse_scenario(doc, source=f"{self.source} (with_graph)")

    def with_simulation(self, **changes):
        """A copy with some ``[simulation]`` values changed."""
        return dataclasses.replace(self, simulation=dataclasses.replace(self.simulation, **changes))


def _robot_doc(r):
    doc = {"name": r.name, "pose": list(r.pose), "zeta": r.zeta, "offset": list(r.offset),
           "wheel_radius": r.wheel_radius, "half_axle": r.half_axle, "omega1": r.omega1,
           "omega2": r.omega2, "gamma": r.gamma, "a_hat": list(r.a_hat), "d_hat": list(r.d_hat)}
    if math.isfinite(r.max_wheel_speed):  # unlimited is spelt by omitting the key
        doc["max_wheel_speed"] = r.max_wheel_speed
    if r.body_radius != 0.0:
        doc["body_radius"] = r.body_radius
    return doc


# --------------------------------------------------------------------------- reading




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


# The reader fills the model above; imported last, as it imports the model.
from .reader import graph_section, parse_scenario  # noqa: E402
