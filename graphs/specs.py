"""The parts of a scenario, as plain frozen data, and the one error a scenario is refused with.

:mod:`graphs.reader` checks a document and fills these; :class:`graphs.scenario.Scenario`
holds them and is checked at construction. Import them from :mod:`graphs` or
:mod:`graphs.scenario` (their public home); this module exists so that the reader
needs no import of the scenario module, which imports the reader.

Examples
--------
>>> r1 = RobotSpec("r1", (1.0, 1.0, 1.0), wheel_radius=0.25, half_axle=0.75, omega1=0.1,
...                omega2=1.0, zeta=0.1)
>>> [round(v, 6) for v in r1.s_bar0()]  # the transformed start point (5)
[1.008393, 1.004612]
>>> ReferenceSpec(rho=("t", "sin(0.1*t)"), a=(1.0, 10.0)).rho_text
('t', 'sin(0.1*t)')
"""

import math
import re
from dataclasses import dataclass

from blocks.transformer import transverse_point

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
    "DEFAULT_SCENARIO",
    "P_CHOICES",
    "METHODS",
    "ADAPTATIONS",
    "AVOIDANCES",
    "ESTIMATES",
]

P_CHOICES = ("auto", "paper", "alternative")
METHODS = ("LSODA", "BDF", "Radau", "RK45", "RK23", "DOP853")
#: ``control.adaptation``: the paper's adaptive law, or its normalized variant.
ADAPTATIONS = ("paper", "normalized")
#: ``reference.estimate``: the paper's (15) estimates a and d; "d": a is known (§22).
ESTIMATES = ("a+d", "d")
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

    __module__ = "graphs.scenario"  # its public home, as tracebacks and doctests spell it

    def __init__(self, source, key, reason):
        self.source, self.key, self.reason = str(source), str(key), str(reason)
        super().__init__(f"{self.source}: {self.key}: {self.reason}".replace("\n", " "))


#: At most this many output samples per run (t_final / output_step): the
#: output grid, the CSV and the plots are kept in memory.
MAX_OUTPUT_SAMPLES = 1_000_000


class _ComparedByKey:
    """Equality and hash from ``self._key()``, for specs holding expressions.

    An :class:`blocks.expressions.Expression` compares by identity; a spec that
    holds one compares by its text instead (so that
    ``parse_scenario(sc.to_document()) == sc``). The dataclasses using it are
    declared with ``eq=False``, so that dataclass does not replace these.
    """

    def __eq__(self, other):
        if other.__class__ is not self.__class__:
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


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
class NetworkSpec:
    """A lossy radio between the robots of a sampled loop (``[network]``, docs/departures.md §23).

    ``loss``: the long-run fraction p of robot-to-robot packets lost, in
    [0, 1); ``burst``: the mean length B of a loss run in samples (a
    Gilbert chain), None for independent loss (B = 1 / (1 - p)); ``range``
    (m): robots farther apart hear nothing, None for unlimited; ``seed``
    for the generator. ``present``: the table was given (a run with
    ``[network]`` reports its radio even at loss 0).

    Examples
    --------
    >>> NetworkSpec(loss=0.3).mean_burst, NetworkSpec(loss=0.3, burst=4.0).mean_burst
    (1.4285714285714286, 4.0)
    """

    loss: float = 0.0
    burst: float | None = None
    range: float | None = None
    seed: int = 0
    present: bool = False

    @property
    def mean_burst(self):
        """B: ``burst``, or 1 / (1 - loss) for independent loss."""
        return 1.0 / (1.0 - self.loss) if self.burst is None else self.burst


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


@dataclass(frozen=True, eq=False)
class ReferenceSpec(_ComparedByKey):
    """Reference (9): ``s_r = a ⊙ rho(t) + d`` (``[reference]``), or a waypoint path.

    ``rho`` holds two basis functions of t. In a :class:`graphs.scenario.Scenario`
    they are :class:`blocks.expressions.Expression` objects: expression strings
    given here are parsed (and probed on the horizon) when the scenario is built,
    exactly as a file's; a :func:`blocks.reference.basis` of your own callables
    is kept as it is, unprobed.

    A leader that follows waypoints (docs/departures.md §22) gives
    ``waypoints`` (>= 2 points ``(x, y)``), ``speed`` (m/s) and ``closed``
    in place of ``rho``, ``a`` and ``d``: in a scenario, ``rho`` is then the
    spline (:attr:`blocks.waypoints.WaypointPath.rho`), ``a = (1, 1)`` and
    ``d = (0, 0)``, and :attr:`path` is the :class:`blocks.waypoints.WaypointPath`.

    ``estimate``: what a robot that does not hear the leader estimates, ``"a+d"``
    (the paper's (15)) or ``"d"`` (a known, docs/departures.md §22); None
    (not given) is the default of the kind, ``"a+d"`` for ``rho`` and ``"d"``
    for waypoints. ``theta`` (rad): the heading of a reference that never
    moves, required exactly then (:meth:`still` builds one).

    Examples
    --------
    >>> ReferenceSpec(waypoints=[[0, 0], [10, 0], [10, 5]], speed=0.8).is_waypoints
    True
    >>> ReferenceSpec.still((2.0, -1.0), theta=0.5)
    ReferenceSpec(rho=('2.0', '-1.0'), a=(1.0, 1.0), d=(0.0, 0.0), heading='broadcast', theta=0.5)
    """

    rho: tuple = None
    a: tuple = None
    d: tuple = (0.0, 0.0)
    heading: str = "broadcast"
    waypoints: tuple = None
    speed: float = None
    closed: bool = False
    estimate: str = None
    theta: float = None

    @classmethod
    def still(cls, point, theta, estimate=None, heading="broadcast"):
        """A reference that stands at ``point`` (x, y) with heading ``theta`` (rad).

        ``rho = (x, y)`` as constant expressions, ``a = (1, 1)``, ``d = (0, 0)``:
        ``s_r_dot = 0``, ``theta_r = theta``, ``theta_r_dot = 0`` (docs/departures.md
        §22). The transverse-function law holds each robot practically still in
        the omega1-neighbourhood of its slot.
        """
        x, y = (float(v) for v in point)
        return cls(rho=(repr(x), repr(y)), a=(1.0, 1.0), d=(0.0, 0.0), heading=heading,
                   estimate=estimate, theta=float(theta))

    @property
    def is_waypoints(self):
        """True for a waypoint path (``waypoints`` given)."""
        return self.waypoints is not None

    @property
    def path(self):
        """The :class:`blocks.waypoints.WaypointPath` of a waypoint reference in a scenario
        (its ``rho``), else None."""
        return getattr(self.rho[0], "path", None) if self.is_waypoints and self.rho else None

    @property
    def signal_args(self):
        """``(rho, a, d, theta)``: what :func:`blocks.reference.reference_tuple` takes after t.

        Every consumer of the reference (the block, the fused engine, the metrics, the
        baselines) reads it through this one tuple, so a still reference's theta
        reaches them all.
        """
        return (self.rho, self.a, self.d, self.theta)

    @property
    def estimates(self):
        """What is estimated, ``"a+d"`` or ``"d"``: ``estimate``, or its kind's default."""
        if self.estimate is not None:
            return self.estimate
        return "d" if self.is_waypoints else "a+d"

    @property
    def rho_text(self):
        """The two basis functions as text (an expression string, or the basis's ``text``)."""
        if self.rho is None:
            return None
        return tuple(f if isinstance(f, str) else getattr(f, "text", repr(f)) for f in self.rho)

    # An Expression compares by identity; two references are the same when
    # their texts are (so that parse_scenario(sc.to_document()) == sc).
    def _key(self):
        if self.is_waypoints:
            pts = tuple(tuple(float(v) for v in q) for q in self.waypoints)
            return ("waypoints", pts, self.speed, bool(self.closed), self.heading,
                    self.estimates, self.theta)
        return (self.rho_text, self.a, self.d, self.heading, self.estimates, self.theta)

    def __repr__(self):
        # the fields of its kind; estimate where it is not the kind's default, theta if given
        if self.is_waypoints:
            parts = [f"waypoints={self.waypoints!r}", f"speed={self.speed!r}",
                     f"closed={self.closed!r}"]
        else:
            parts = [f"rho={self.rho!r}", f"a={self.a!r}", f"d={self.d!r}"]
        parts.append(f"heading={self.heading!r}")
        if self.estimate is not None and self.estimate != ("d" if self.is_waypoints else "a+d"):
            parts.append(f"estimate={self.estimate!r}")
        if self.theta is not None:
            parts.append(f"theta={self.theta!r}")
        return f"ReferenceSpec({', '.join(parts)})"


def _texts(pair):
    """A pair of numbers and expressions with each expression as its text (for equality)."""
    return tuple(f if isinstance(f, (int, float)) else getattr(f, "text", f) for f in pair)


@dataclass(frozen=True, eq=False)
class RobotSpec(_ComparedByKey):
    """One robot (``[[robots]]``): pose, transverse function, offset, estimator.

    ``offset`` is two numbers, or numbers and :class:`blocks.expressions.Expression`
    in t (docs/departures.md §21; expression strings given in Python are parsed
    when the scenario is built): :meth:`offset_at` is its value at a time,
    :meth:`graphs.scenario.Scenario.offset_set` every robot's q_i(t) with the
    reshapes. Two robots are the same when their offsets' texts are.

    Examples
    --------
    >>> RobotSpec("r1", (0.0, 0.0, 0.0), 0.1, 0.2, 0.1, 1.0, offset=(1.0, 2.0)).offset_at(0.0)
    (1.0, 2.0)
    """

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

    @property
    def offset_moves(self):
        """Whether the offset has an expression in t (§21; a reshape is the scenario's)."""
        return any(callable(getattr(f, "d1", None)) for f in self.offset)

    def offset_at(self, t):
        """The offset's own value at ``t`` (floats), without the scenario's reshapes."""
        return tuple(float(f(t)) if callable(getattr(f, "d1", None)) else float(f)
                     for f in self.offset)

    def _key(self):
        return tuple(_texts(v) if f == "offset" else v
                     for f, v in ((f, getattr(self, f)) for f in self.__dataclass_fields__))


@dataclass(frozen=True, eq=False)
class ObstacleSpec(_ComparedByKey):
    """One circular obstacle (``[[obstacles]]``)."""

    center: tuple
    inner_radius: float
    outer_radius: float
    strength: float = 1.0
    #: A moving centre (docs/departures.md §18): two numbers or
    #: :class:`blocks.expressions.Expression` in t; ``center`` is then its value at t = 0.
    motion: tuple = None

    # An Expression compares by identity; two obstacles are the same when their motions'
    # texts are (so that parse_scenario(sc.to_document()) == sc with a moving obstacle).
    def _key(self):
        return (self.center, self.inner_radius, self.outer_radius, self.strength,
                None if self.motion is None else _texts(self.motion))


@dataclass(frozen=True)
class WallSpec:
    """One wall (``[[walls]]``): a polyline, or a closed polygon (docs/departures.md §20).

    ``points`` are the vertices in order, as ``(x, y)`` tuples; ``closed``
    joins the last to the first (a polygon, >= 3 points; the first point is
    not repeated). A wall acts only through the safety filter.

    Examples
    --------
    >>> WallSpec(((0.0, 0.0), (2.0, 0.0), (2.0, 1.0)), closed=True).segments()
    (((0.0, 0.0), (2.0, 0.0)), ((2.0, 0.0), (2.0, 1.0)), ((2.0, 1.0), (0.0, 0.0)))
    """

    points: tuple
    closed: bool = False

    def segments(self):
        """The wall's segments ``((ax, ay), (bx, by))`` in order (closing one last)."""
        pts = tuple(self.points)
        ends = pts[1:] + (pts[:1] if self.closed else ())
        return tuple(zip(pts, ends))


@dataclass(frozen=True)
class ReshapeSpec:
    """One reshape (``[[reshape]]``, docs/departures.md §21).

    From ``t`` (s) over ``duration`` (s, > 0), each robot named in
    ``offsets`` goes from the numeric offset it has to the one given, along
    the quintic of :func:`blocks.offsets.quintic`; the robots not named keep
    theirs. ``offsets`` is ``((name, (x, y)), ...)`` in the file's order (a
    dict given in Python becomes that).

    Examples
    --------
    >>> ReshapeSpec(8.0, 4.0, (("r2", (1.2, 0.0)),)).end
    12.0
    """

    t: float
    duration: float
    offsets: tuple

    @property
    def end(self):
        """When the reshape ends, ``t + duration``."""
        return self.t + self.duration
