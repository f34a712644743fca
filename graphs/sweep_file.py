"""Sweep files: many scenarios from one base, strict like the scenario reader.

A sweep file (TOML) names a base scenario and the values to change::

    base = "paper.toml"              # relative to the sweep file, or "default"

    [set]                            # fixed overrides for every run
    "simulation.t_final" = 40.0

    [grid]                           # the Cartesian product of these lists
    "gains.k1" = [1.0, 2.0, 4.0]
    "robots.r2.gamma" = [1.0, 4.0]   # a robot by name
    "obstacles[0].center" = [[18.0, 6.2], [18.0, 5.0]]   # a list element by index

    [random]                         # optional: `samples` draws for every grid point
    samples = 20
    seed = 1
    "robots.r1.pose[2]" = { uniform = [0.0, 6.2832] }
    "robots.r2.pose[0]" = { normal = [1.0, 0.2] }    # mean, standard deviation

This module is pure (no execution engine): :func:`read_sweep` reads and checks
a file, :func:`expand_sweep` turns it into the list of runs, each with its
scenario document, and validates every one with
:func:`graphs.scenario.parse_scenario` before anything runs;
:func:`set_path` applies one override at a dotted path. The sweeps
themselves run in :mod:`formation.sweep`.

Decisions:

- **Addressing.** A key is a dotted path into the scenario document:
  ``gains.k1``, ``simulation.t_final``, ``robots.r2.gamma`` (a list of
  named tables, ``[[robots]]``, is indexed by name), ``robots[1].gamma`` (or
  by position), ``obstacles[0].center``, ``robots.r1.pose[2]``,
  ``graph.edges`` (its values are whole edge lists, so topologies are
  compared in one sweep). A missing last key or table is created
  (``control.rate`` on a continuous-time base, ``robots.r1.max_wheel_speed``)
  and then judged by the scenario reader, which refuses unknown keys; a
  missing list element, robot or index is refused here.
- **Order of application:** ``[set]``, then ``[grid]``, then ``[random]``,
  each in file order, so a ``[random]`` key may refine a ``[set]`` one
  (``robots.r1.pose`` fixed, ``robots.r1.pose[2]`` drawn). The same place
  addressed twice (``robots.r1.gamma`` and ``robots[0].gamma``) is refused.
- **Run order:** the grid points in the order of :func:`itertools.product`
  over the ``[grid]`` keys in file order (the last key varies fastest); with
  ``[random]``, the ``samples`` draws of each grid point follow it. Runs are
  numbered from 0.
- **Random draws** come from ``numpy.random.default_rng(seed)``: ``samples``
  values per key, key by key in file order, and the *same* draws at every
  grid point (common random numbers: two gains are compared on the same
  starts). ``seed`` is required.
- **Values are TOML values**, checked only by the scenario reader. A table
  as the value of a ``[set]`` key, or in place of a ``[grid]`` key's list,
  is refused: it is almost always an unquoted dotted key (``gains.k1 = 2``
  is the table ``gains``; write ``"gains.k1" = 2``). A ``[grid]`` list may
  hold tables (``"obstacles" = [[], [{ center = [4.0, 0.0], ... }]]``).

Every refusal is a :class:`graphs.scenario.ScenarioError`, one line naming
the sweep file, the key (``[grid] gains.k1``), the value and the reason.

Examples
--------
>>> text = '''
... base = "default"
... [set]
... "simulation.t_final" = 1.0
... [grid]
... "gains.k1" = [1.0, 2.0]
... "robots.r2.gamma" = [1.0, 4.0]
... '''
>>> sweep = parse_sweep(text, source="s.toml")
>>> runs = expand_sweep(sweep)
>>> [(r.run, r.values) for r in runs][:2]
[(0, {'gains.k1': 1.0, 'robots.r2.gamma': 1.0}), (1, {'gains.k1': 1.0, 'robots.r2.gamma': 4.0})]
>>> runs[3].scenario.k1, runs[3].scenario.robot("r2").gamma, runs[3].scenario.simulation.t_final
(2.0, 4.0, 1.0)
>>> parse_sweep(text.replace("[1.0, 4.0]", "[1.0, -4.0]"), source="s.toml")
Traceback (most recent call last):
...
graphs.scenario.ScenarioError: s.toml: [grid] robots.r2.gamma = -4.0 (runs 1, 3): must be > 0, got -4
"""

import copy
import itertools
import math
import os
import re
import tomllib
from dataclasses import dataclass, field

import numpy as np

from .reader import did_you_mean
from .scenario import DEFAULT_SCENARIO, ScenarioError, parse_scenario, read_toml

__all__ = ["MAX_RUNS", "DISTRIBUTIONS", "Sweep", "SweepRun", "parse_path", "set_path",
           "canonical_path", "read_sweep", "parse_sweep", "expand_sweep", "run_group",
           "GROUP_NUMBERS"]

#: At most this many runs in one sweep (each run's document is kept in memory).
MAX_RUNS = 100_000
#: ``[random]`` distributions and what their two numbers are.
DISTRIBUTIONS = {"uniform": "low, high", "normal": "mean, standard deviation"}

_TOP = {"base", "title", "description", "set", "grid", "random"}
_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[[0-9]+\])*)$")


def _short(v):
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _tname(v):
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(v), type(v).__name__)


# --------------------------------------------------------------------------- dotted paths


def parse_path(key):
    """The steps of a dotted path: ``("key", name)`` and ``("index", i)``.

    Raises ``ValueError`` with the reason for a malformed path.

    Examples
    --------
    >>> parse_path("robots.r1.pose[2]")
    (('key', 'robots'), ('key', 'r1'), ('key', 'pose'), ('index', 2))
    >>> parse_path("obstacles[0].center")
    (('key', 'obstacles'), ('index', 0), ('key', 'center'))
    >>> parse_path("gains..k1")
    Traceback (most recent call last):
    ...
    ValueError: not a dotted path: segment 2 of 'gains..k1' is empty
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"not a dotted path: {_short(key)}")
    steps = []
    for n, seg in enumerate(key.split("."), start=1):
        if not seg:
            raise ValueError(f"not a dotted path: segment {n} of {key!r} is empty")
        m = _SEGMENT.match(seg)
        if not m:
            raise ValueError(f"not a dotted path: {seg!r} in {key!r} (a name, then [i] indexes)")
        steps.append(("key", m.group(1)))
        steps += [("index", int(i)) for i in re.findall(r"\[([0-9]+)\]", m.group(2))]
    return tuple(steps)


def _named(lst):
    """A list of tables with unique string ``name`` keys (``[[robots]]``)."""
    return all(isinstance(x, dict) and isinstance(x.get("name"), str) for x in lst)


def _where(steps, k):
    """The path up to and including step k, spelled as in the reader (``robots[1].pose``)."""
    out = ""
    for kind, s in steps[:k + 1]:
        if kind == "index":
            out += f"[{s}]"
        elif kind == "pos":
            out += f"[{s}]"
        else:
            out += f".{s}" if out else s
    return out


def _resolve(doc, steps):
    """Walk ``steps`` in ``doc``; return ``(parent, last, canonical steps)``.

    ``parent[last]`` is the place the path names. Missing tables on the way are
    created; names in lists of named tables become positions. Raises
    ``ValueError`` with the reason.
    """
    node, canon = doc, []
    for k, (kind, s) in enumerate(steps):
        last = k == len(steps) - 1
        if kind == "key" and isinstance(node, list):
            if not _named(node):
                raise ValueError(f"{_where(canon, k - 1)} is a list without names: index it "
                                 f"with [i], not .{s}")
            pos = [i for i, x in enumerate(node) if x["name"] == s]
            if not pos:
                names = ", ".join(x["name"] for x in node)
                raise ValueError(f"no entry named {s!r} in {_where(canon, k - 1)} (names: {names})")
            kind, s = "pos", pos[0]
        if kind == "key":
            if not isinstance(node, dict):
                raise ValueError(f"{_where(canon, k - 1)} is {_tname(node)}, not a table: it has "
                                 f"no key {s!r}")
            canon.append(("key", s))
            if last:
                return node, s, tuple(canon)
            if s not in node:
                if steps[k + 1][0] == "index":
                    raise ValueError(f"{_where(canon, k)} does not exist, so it has no "
                                     f"[{steps[k + 1][1]}]")
                node[s] = {}
            node = node[s]
            continue
        # an index (given as [i], or a name turned into a position)
        if not isinstance(node, list):
            raise ValueError(f"{_where(canon, k - 1)} is {_tname(node)}, not a list: it has no "
                             f"[{s}]")
        if s >= len(node):
            raise ValueError(f"index {s} out of range: {_where(canon, k - 1)} has {len(node)} "
                             f"entr{'y' if len(node) == 1 else 'ies'}")
        canon.append(("index", s))
        if last:
            return node, s, tuple(canon)
        node = node[s]
    raise ValueError("empty path")  # pragma: no cover (parse_path never returns no steps)


def canonical_path(doc, key):
    """The reader's spelling of the place ``key`` names in ``doc`` (names become positions).

    ``doc`` is not changed. Raises ``ValueError`` as :func:`set_path` does.

    Examples
    --------
    >>> doc = {"robots": [{"name": "r1"}, {"name": "r2", "pose": [0, 0, 0]}]}
    >>> canonical_path(doc, "robots.r2.pose[2]")
    'robots[1].pose[2]'
    """
    _, _, canon = _resolve(copy.deepcopy(doc), parse_path(key))
    return _where(canon, len(canon) - 1)


def set_path(doc, key, value):
    """Set the place the dotted path ``key`` names in ``doc`` to a copy of ``value``.

    Missing tables are created (the scenario reader judges what they hold); a
    missing robot, list element or index is a ``ValueError`` with the reason.
    Returns the reader's spelling of the place (:func:`canonical_path`).

    Examples
    --------
    >>> doc = {"gains": {"k1": 2.0}, "robots": [{"name": "r1", "pose": [1.0, 1.0, 1.0]}]}
    >>> set_path(doc, "robots.r1.pose[2]", 0.5), doc["robots"][0]["pose"]
    ('robots[0].pose[2]', [1.0, 1.0, 0.5])
    >>> set_path(doc, "control.rate", 50.0), doc["control"]
    ('control.rate', {'rate': 50.0})
    >>> set_path(doc, "robots.r7.gamma", 1.0)
    Traceback (most recent call last):
    ...
    ValueError: no entry named 'r7' in robots (names: r1)
    """
    parent, last, canon = _resolve(doc, parse_path(key))
    parent[last] = copy.deepcopy(value)
    return _where(canon, len(canon) - 1)


# --------------------------------------------------------------------------- the file


@dataclass(frozen=True)
class Sweep:
    """A sweep file, read and checked (:func:`read_sweep`, :func:`parse_sweep`).

    ``base`` is the base as written (a path or ``"default"``), ``base_path``
    the file it resolved to (None for the default), ``base_doc`` its TOML
    document. ``set`` and ``grid`` map keys (as spelled in the file) to the
    value and to the list of values; ``random`` maps keys to
    ``(distribution, (a, b))``; ``samples`` is 0 without ``[random]``.
    """

    source: str
    base: str
    base_path: str | None
    base_doc: dict = field(repr=False)
    set: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)
    samples: int = 0
    seed: int | None = None
    extra: dict = field(default_factory=dict)

    @property
    def swept_keys(self):
        """The keys that change from run to run: the grid's, then the random ones."""
        return tuple(self.grid) + tuple(self.random)

    @property
    def n_grid(self):
        """The number of grid points (1 without ``[grid]``)."""
        return math.prod(len(v) for v in self.grid.values())

    @property
    def n_runs(self):
        """The number of runs."""
        return self.n_grid * max(self.samples, 1)

    def draws(self):
        """``{key: array of samples}``: the random draws (the same at every grid point)."""
        rng = np.random.default_rng(self.seed)
        out = {}
        for key, (dist, (a, b)) in self.random.items():
            out[key] = (rng.uniform(a, b, self.samples) if dist == "uniform"
                        else rng.normal(a, b, self.samples))
        return out

    def to_dict(self):
        """The resolved sweep as JSON-ready values (what ``sweep.json`` records)."""
        return {"source": self.source, "base": self.base, "base_path": self.base_path,
                "set": self.set, "grid": self.grid,
                "random": {"samples": self.samples, "seed": self.seed,
                           **{k: {d: list(ab)} for k, (d, ab) in self.random.items()}}
                if self.samples else None,
                "runs": self.n_runs, **self.extra}


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its number, the swept values, the document and the scenario."""

    run: int
    values: dict
    document: dict = field(repr=False)
    scenario: object = field(repr=False)


def read_sweep(path, validate=True):
    """Read and check the sweep file ``path`` (the base is read relative to it).

    ``validate`` as for :func:`parse_sweep`.

    Raises
    ------
    ScenarioError
        For an unreadable file, invalid TOML, an unknown key, a bad value, or
        a base the scenario reader refuses; every expanded run is validated
        too (:func:`expand_sweep`).
    """
    path = str(path)
    return parse_sweep(read_toml(path), source=path, base_dir=os.path.dirname(path) or ".",
                       validate=validate)


def parse_sweep(doc, source="<sweep>", base_dir=None, validate=True):
    """Check a sweep document (a dict, or TOML text) and return a :class:`Sweep`.

    ``base_dir`` (default the working directory) is where a relative ``base``
    is looked for. With ``validate`` (the default) every run is expanded and
    validated now, so a bad value is refused before anything runs.
    """
    src = str(source)

    def fail(key, reason):
        raise ScenarioError(src, key, reason)

    if isinstance(doc, str):
        try:
            doc = tomllib.loads(doc)
        except (tomllib.TOMLDecodeError, ValueError) as exc:
            fail("(toml)", f"invalid TOML: {exc}")
        except RecursionError:
            fail("(toml)", "invalid TOML: arrays or inline tables nested too deeply")
    if not isinstance(doc, dict):
        fail("(document)", f"must be a table, got {_tname(doc)}")
    for k in doc:
        if k not in _TOP:
            fail(k, f"unknown key (allowed: {', '.join(sorted(_TOP))})" + did_you_mean(k, _TOP))
    for k in ("title", "description"):
        if k in doc and not isinstance(doc[k], str):
            fail(k, f"must be a string, got {_tname(doc[k])}")
    if "base" not in doc:
        fail("base", 'missing required key (a scenario file relative to this one, or "default")')
    base = doc["base"]
    if not isinstance(base, str) or not base:
        fail("base", f'must be a scenario path or "default", got {_short(base)}')
    if base == "default":
        base_path = None
        base_doc = _default_doc()
    else:
        base_path = os.path.normpath(os.path.join(base_dir or ".", base))
        base_doc = read_toml(base_path)  # refusals name the base file
    parse_scenario(base_doc, source=base_path or f"<default:{DEFAULT_SCENARIO}>")

    tables = {}
    for name in ("set", "grid", "random"):
        t = doc.get(name, {})
        if not isinstance(t, dict):
            fail(name, f"must be a table ([{name}]), got {_tname(t)}")
        tables[name] = t

    sets, grid, rand = {}, {}, {}
    seen = {}  # canonical place -> "[section] key"
    fixed = copy.deepcopy(base_doc)  # the base with [set] applied: where later keys point

    def place(section, key):
        label = f"[{section}] {key}"
        try:
            canon = canonical_path(fixed, key)
        except ValueError as exc:
            fail(label, str(exc))
        if canon in seen:
            fail(label, f"the same place as {seen[canon]} ({canon})")
        seen[canon] = label
        return label

    for key, v in tables["set"].items():
        place("set", key)
        if isinstance(v, dict):
            fail(f"[set] {key}", _TABLE_HINT)
        set_path(fixed, key, v)
        sets[key] = v
    for key, v in tables["grid"].items():
        place("grid", key)
        if isinstance(v, dict):
            fail(f"[grid] {key}", _TABLE_HINT)
        if not isinstance(v, list) or not v:
            fail(f"[grid] {key}", f"must be a non-empty list of values, got {_short(v)}")
        grid[key] = list(v)
    samples, seed = 0, None
    rt = tables["random"]
    if rt:
        for k in ("samples", "seed"):
            if k not in rt:
                fail(f"random.{k}", "missing required key")
            v = rt[k]
            lo = 1 if k == "samples" else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                fail(f"random.{k}", f"must be an integer >= {lo}, got {_short(v)}")
        samples, seed = rt["samples"], rt["seed"]
        for key, v in rt.items():
            if key in ("samples", "seed"):
                continue
            label = place("random", key)
            if not isinstance(v, dict) or len(v) != 1 or next(iter(v)) not in DISTRIBUTIONS:
                kinds = " or ".join(f"{{ {d} = [{a}] }}" for d, a in DISTRIBUTIONS.items())
                fail(label, f"must be {kinds}, got {_short(v)}")
            (dist, ab), = v.items()
            try:
                if (not isinstance(ab, list) or len(ab) != 2
                        or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in ab)):
                    raise ValueError
                a, b = float(ab[0]), float(ab[1])  # an integer beyond the floats: OverflowError
                if not (math.isfinite(a) and math.isfinite(b)):
                    raise ValueError
            except (ValueError, OverflowError):
                fail(label, f"{dist} needs two finite numbers ({DISTRIBUTIONS[dist]}), got "
                     f"{_short(ab)}")
            if dist == "uniform" and not a < b:
                fail(label, f"uniform needs low < high, got [{a:g}, {b:g}]")
            if dist == "normal" and not b > 0:
                fail(label, f"normal needs a standard deviation > 0, got {b:g}")
            rand[key] = (dist, (a, b))
        if not rand:
            fail("random", "no key to draw (a run is deterministic: samples alone repeat it)")

    n = math.prod(len(v) for v in grid.values()) * max(samples, 1)
    if n > MAX_RUNS:
        fail("grid" if not samples else "random.samples",
             f"{n} runs, more than {MAX_RUNS}: split the sweep")
    sweep = Sweep(source=src, base=base, base_path=base_path, base_doc=base_doc, set=sets,
                  grid=grid, random=rand, samples=samples, seed=seed,
                  extra={k: doc[k] for k in ("title", "description") if k in doc})
    if validate:
        expand_sweep(sweep)
    return sweep


_TABLE_HINT = ("a table: quote a dotted key (\"gains.k1\" = 2, not gains.k1 = 2, which is the "
               "table gains)")


def _default_doc():
    import importlib.resources

    text = importlib.resources.files("graphs").joinpath("scenarios", DEFAULT_SCENARIO).read_text()
    return tomllib.loads(text)


def _matches(canon, reader_key):
    """Whether an override at ``canon`` is what the reader's ``reader_key`` is about."""
    return any(a == b or a.startswith(b + ".") or a.startswith(b + "[")
               for a, b in ((reader_key, canon), (canon, reader_key)))


def expand_sweep(sweep):
    """Every run of ``sweep``: a list of :class:`SweepRun`, each validated by the reader.

    Raises
    ------
    ScenarioError
        For the first value the reader refuses: one line naming the sweep
        file, the key, the value, the runs that have it and the reason.
    """
    draws = sweep.draws() if sweep.samples else {}
    points = list(itertools.product(*sweep.grid.values()))
    runs, refused = [], []
    for g, point in enumerate(points):
        for j in range(max(sweep.samples, 1)):
            k = len(runs)
            doc = copy.deepcopy(sweep.base_doc)
            applied = []  # (label, key, value, canonical place)
            overrides = [("set", key, v) for key, v in sweep.set.items()]
            overrides += [("grid", key, v) for key, v in zip(sweep.grid, point)]
            overrides += [("random", key, float(draws[key][j])) for key in sweep.random]
            for section, key, v in overrides:
                try:
                    canon = set_path(doc, key, v)
                except ValueError as exc:  # a [set] key moved what a later key addresses
                    raise ScenarioError(sweep.source, f"[{section}] {key}", str(exc)) from None
                applied.append((section, key, v, canon))
            try:
                sc = parse_scenario(doc, source=f"{sweep.source} (run {k})")
            except ScenarioError as exc:
                refused.append((k, exc, applied))
                runs.append(None)
                continue
            values = dict(zip(sweep.grid, point))
            values.update((key, float(draws[key][j])) for key in sweep.random)
            runs.append(SweepRun(k, values, doc, sc))
    if refused:
        _refuse(sweep, refused)
    return runs


#: The numbers of a scenario document that :func:`run_group` keeps: they set how many
#: samples a run has (runs of a group run sample for sample together).
GROUP_NUMBERS = (("simulation", "t_final"), ("simulation", "output_step"), ("control", "rate"))


def run_group(document):
    """A run's group: its scenario document with every float a mark, as a string.

    Runs of one group have the same structure (the robots, the graph's edges,
    the number of obstacles and walls, every option, which keys are given)
    and differ only in numbers (gains, starts, offsets, positions, radii,
    weights), except :data:`GROUP_NUMBERS`, which are kept. The engines
    decide for themselves what they can share (a compiled kernel is shared by
    layouts of one structure, :func:`formation.engines.compiled.sample_kernel`):
    the group only puts the runs likely to share it side by side.

    Examples
    --------
    >>> a = {"gains": {"k1": 1.0}, "control": {"rate": 50.0}, "graph": {"edges": [["l", "r1"]]}}
    >>> b = {"gains": {"k1": 2.5}, "control": {"rate": 50.0}, "graph": {"edges": [["l", "r1"]]}}
    >>> c = {"gains": {"k1": 1.0}, "control": {"rate": 40.0}, "graph": {"edges": [["l", "r1"]]}}
    >>> run_group(a) == run_group(b), run_group(a) == run_group(c)
    (True, False)
    """
    import json

    def mark(v, path=()):
        if isinstance(v, dict):
            return {k: (x if (*path, k) in GROUP_NUMBERS else mark(x, (*path, k)))
                    for k, x in v.items()}
        if isinstance(v, list):
            return [mark(x, path) for x in v]
        if isinstance(v, float):
            return "#"
        return v

    return json.dumps(mark(document), sort_keys=True, default=str)


def _refuse(sweep, refused):
    """Raise the one-line refusal of the first refused run.

    It names the override the reader's key points at (or, when none does,
    every override of that run), its value, the runs refused for the same
    reason, and the reader's reason.
    """
    k, exc, applied = refused[0]
    matched = [a for a in applied if _matches(a[3], exc.key)]
    section, key, v, canon = (matched or applied)[-1]
    same = [r for r, e, _ in refused if (e.key, e.reason) == (exc.key, exc.reason)]
    where = (f"run {k}" if len(same) == 1 else
             f"runs {', '.join(map(str, same[:6]))}" + (", ..." if len(same) > 6 else ""))
    label = f"[{section}] {key} = {_short(v)} ({where})"
    if matched:
        reason = exc.reason if exc.key == canon else f"{exc.key}: {exc.reason}"
    else:  # no override is the reader's key: name them all
        others = "; ".join(f"[{s}] {kk} = {_short(vv)}" for s, kk, vv, _ in applied[:-1])
        reason = f"{exc.key}: {exc.reason}" + (f" (with {others})" if others else "")
    raise ScenarioError(sweep.source, label, reason) from None
