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

    __module__ = "graphs.scenario"  # its public home, as tracebacks and doctests spell it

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


@dataclass(frozen=True)
class ReferenceSpec:
    """Reference (9): ``s_r = a ⊙ rho(t) + d`` (``[reference]``).

    ``rho`` holds two basis functions of t. In a :class:`graphs.scenario.Scenario`
    they are :class:`blocks.expressions.Expression` objects: expression strings
    given here are parsed (and probed on the horizon) when the scenario is built,
    exactly as a file's; a :func:`blocks.reference.basis` of your own callables
    is kept as it is, unprobed.
    """

    rho: tuple
    a: tuple
    d: tuple = (0.0, 0.0)
    heading: str = "broadcast"

    @property
    def rho_text(self):
        """The two basis functions as text (an expression string, or the basis's ``text``)."""
        return tuple(f if isinstance(f, str) else getattr(f, "text", repr(f)) for f in self.rho)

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


def _texts(pair):
    """A pair of numbers and expressions with each expression as its text (for equality)."""
    return tuple(f if isinstance(f, (int, float)) else getattr(f, "text", f) for f in pair)


@dataclass(frozen=True)
class RobotSpec:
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

    def __eq__(self, other):
        if other.__class__ is not self.__class__:
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


@dataclass(frozen=True)
class ObstacleSpec:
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

    def __eq__(self, other):
        if other.__class__ is not self.__class__:
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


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
