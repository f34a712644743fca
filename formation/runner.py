"""One run of a scenario: build, simulate, judge. What ``formation-sim run`` computes.

``formation-sim run`` calls :func:`run_scenario`; every task of a sweep
(:mod:`formation.sweep`) calls :func:`iter_scenarios`, which builds and
judges each run the same way (the same builder, :func:`formation.metrics.run_metrics`),
running the sampled runs of one compiled kernel together: a sweep's row is
the same numbers as the ``metrics.json`` of ``formation-sim run`` on the same
scenario.

What moves the robots is a plant object (:mod:`formation.plant`): the
library's own model by default, or one an adapter provides
(:class:`formation.irsim.IrsimPlant`). The runner calls only its
``refusal`` and ``simulate``, so this module imports no outside library.

Examples
--------
>>> from graphs.scenario import default_scenario
>>> run = run_scenario(default_scenario().with_simulation(t_final=0.5, output_step=0.25))
>>> run.result.complete, sorted(run.metrics["robots"]), run.metrics["t_reached"]
(True, ['r1', 'r2'], 0.5)
"""

import time
import warnings
from dataclasses import dataclass

from graphs.builder import initial_state
from graphs.lemma1 import Lemma1Warning
from graphs.topology import TopologyError

from .engines import build_system
from .engines.sampled import iter_many
from .metrics import run_metrics
from .plant import EXACT, Plant
from .simulate import sample_count, sampled_result

__all__ = ["Run", "RunRefused", "run_scenario", "run_scenarios", "iter_scenarios"]


class RunRefused(ValueError):
    """The scenario cannot be run: the engine refused to build it, or its initial
    state is unusable (nothing was computed). ``str(err)`` is one line."""


@dataclass
class Run:
    """A run: the built ``system``, the ``result`` of :func:`formation.simulate.simulate`
    (possibly partial, ``result.complete`` False) and its ``metrics.json`` document."""

    system: object
    result: object
    metrics: dict
    #: Wall seconds of the run: build, simulation and metrics (:func:`run_scenarios`).
    seconds: float = float("nan")


def run_scenario(scenario, engine="blocks", *, progress=False, on_warning=None, plant=None):
    """Build ``scenario`` with ``engine``, simulate it to its ``t_final`` and judge it.

    Parameters
    ----------
    scenario : graphs.scenario.Scenario
    engine : {"blocks", "fused"}
    progress : bool
        A bar in simulated time on stderr.
    on_warning : callable, optional
        Called with each warning of the build (such as a
        :class:`graphs.lemma1.Lemma1Warning`), before the simulation starts;
        by default they are re-issued.
    plant : formation.plant.Plant, optional
        What moves the robots: by default :data:`formation.plant.EXACT`, the
        library's own model; e.g. ``formation.irsim.IrsimPlant()`` for
        ir-sim's robots driven by the sampled controller (a sampled
        scenario, the fused engine).

    Returns
    -------
    Run
        A fault stops the run early: ``result.complete`` is False and the
        metrics are of the partial trajectory.

    Raises
    ------
    RunRefused
        If the engine refuses the scenario (a topology it cannot take, an
        unsafe start under the safety filter, ...), the plant refuses the
        built loop (its ``refusal``) or the initial state itself faults:
        ``"(initial state): <fault message>"``.
    """
    plant = EXACT if plant is None else plant
    if not isinstance(plant, Plant):
        raise TypeError(f"plant: need an object with name, refusal(system) and "
                        f"simulate(system, progress=...) (formation.plant.Plant), got {plant!r}")
    system = _build(scenario, engine, on_warning, plant)
    return _judged(system, plant.simulate(system, progress=progress), scenario)


def _build(scenario, engine, on_warning, plant):
    """The built loop of a run, its build warnings handed on; RunRefused if it cannot be had."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", Lemma1Warning)
            system = build_system(engine, None, scenario)
    except (TopologyError, ValueError) as exc:
        raise RunRefused(str(exc)) from None
    for w in caught:
        if on_warning is not None:
            on_warning(w)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    problem = plant.refusal(system)
    if problem:
        raise RunRefused(problem)
    return system


def _judged(system, result, scenario):
    """The Run of a simulated loop: RunRefused if the initial state itself faulted."""
    if result.response.time.size == 0 or (result.fault is not None and result.nsteps == 0
                                          and result.fault.t == 0.0):
        raise RunRefused(f"(initial state): {result.fault.message}")
    info = system.formation
    return Run(system, result, run_metrics(result, scenario, info.lemma1))


def _together(system):
    """Whether a built loop runs in :func:`formation.engines.sampled.run_many`'s compiled loop."""
    return (getattr(system, "sampled", False) and getattr(system, "sample_kernel", None) is not None
            and system.radio is None and not system.formation.scenario.safety.cbf)


def _judged_sampled(system, got, scenario, loop_seconds):
    """The Run of a sampled loop run by :func:`formation.engines.sampled.iter_many`, or the
    exception judging it raised; its integration took ``loop_seconds`` so far."""
    sim = scenario.simulation
    try:
        result = sampled_result(system, float(sim.t_final), float(sim.output_step), *got,
                                time.perf_counter() - loop_seconds)
        return _judged(system, result, scenario)
    except Exception as exc:  # noqa: BLE001  (returned: the caller decides)
        return exc


def run_scenarios(scenarios, engine="blocks", *, on_warning=None):
    """:func:`run_scenario` of each scenario (the built-in plant), the sampled ones together.

    Each run is built as :func:`run_scenario` builds it: a scenario of the same
    structure as one before it (only numbers differ: gains, starts, obstacle
    positions, period) takes the sample kernel already traced
    (:func:`formation.engines.compiled.sample_kernel`). The sampled runs of a
    compiled kernel (no radio) then run together, in one compiled loop over
    runs and samples (:func:`formation.engines.sampled.iter_many`), each
    stopped at its own first fault, and each is judged as soon as it is done
    (one run's outputs held at a time); the others run one by one. Every run is
    judged by :func:`formation.metrics.run_metrics`, as :func:`run_scenario`
    judges it: the same numbers.

    Parameters
    ----------
    scenarios : sequence of graphs.scenario.Scenario
    engine : {"blocks", "fused"}
    on_warning : callable, optional
        As for :func:`run_scenario`.

    Returns
    -------
    list
        Per scenario, in order: its :class:`Run`, or the exception its run
        raised (a :class:`RunRefused`, or any other: one run's failure never
        stops the others). ``run.seconds`` is the run's own wall time (its
        build, its share of the loop it ran in, its metrics).

    Examples
    --------
    >>> from graphs.scenario import default_scenario, parse_scenario
    >>> doc = default_scenario().to_document()
    >>> doc["control"] = {"rate": 50.0}
    >>> doc["simulation"] = {"t_final": 2.0}
    >>> scs = [parse_scenario(doc, source="a")]
    >>> doc["gains"] = {"k1": 3.0, "k2": 2.0}
    >>> scs.append(parse_scenario(doc, source="b"))
    >>> a, b = run_scenarios(scs, "fused")
    >>> one = run_scenario(scs[1], "fused")
    >>> bool((b.result.response.outputs == one.result.response.outputs).all())
    True
    >>> b.metrics["robots"] == one.metrics["robots"], a.metrics["robots"] == b.metrics["robots"]
    (True, False)
    """
    out = [None] * len(scenarios)
    for i, run, _ in iter_scenarios(scenarios, engine, on_warning=on_warning):
        out[i] = run
    return out


def iter_scenarios(scenarios, engine="blocks", *, on_warning=None):
    """:func:`run_scenarios` as ``(index, Run or exception, seconds)``, each as soon as it is
    judged (``seconds``: the run's own wall time, as ``Run.seconds``): a caller who keeps
    only what it needs of each holds one run at a time."""
    together = {}  # number of samples -> [(index, system, build seconds)]
    for i, sc in enumerate(scenarios):
        t0 = time.perf_counter()
        try:
            system = _build(sc, engine, on_warning, EXACT)
            if _together(system):
                n = sample_count(float(sc.simulation.t_final), system.period)
                together.setdefault(n, []).append((i, system, time.perf_counter() - t0))
                continue
            run = _judged(system, EXACT.simulate(system), sc)
        except Exception as exc:  # noqa: BLE001  (returned: the caller decides)
            run = exc
        yield i, run, _timed(run, time.perf_counter() - t0)
    for n, members in together.items():
        done = set()
        try:
            for j, got, loop in iter_many([s for _, s, _ in members], n,
                                          [initial_state(s, None) for _, s, _ in members]):
                t0 = time.perf_counter()
                i, system, built = members[j]
                run = _judged_sampled(system, got, scenarios[i], loop)
                done.add(j)
                yield i, run, _timed(run, built + loop + time.perf_counter() - t0)
        except Exception:  # noqa: BLE001  (the rest one by one: a run's failure is its own)
            pass
        for j, (i, system, built) in enumerate(members):
            if j not in done:
                t0 = time.perf_counter()
                try:
                    run = _judged(system, EXACT.simulate(system), scenarios[i])
                except Exception as exc:  # noqa: BLE001
                    run = exc
                yield i, run, _timed(run, built + time.perf_counter() - t0)


def _timed(run, seconds):
    if isinstance(run, Run):
        run.seconds = seconds
    return seconds
