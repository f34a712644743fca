"""One run of a scenario: build, simulate, judge. What ``formation-sim run`` computes.

``formation-sim run`` and every task of a sweep (:mod:`formation.sweep`) call
:func:`run_scenario`, so a sweep's row is the same numbers as the
``metrics.json`` of ``formation-sim run`` on the same scenario.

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

import warnings
from dataclasses import dataclass

from graphs.lemma1 import Lemma1Warning
from graphs.topology import TopologyError

from .engines import build_system
from .metrics import run_metrics
from .plant import EXACT, Plant

__all__ = ["Run", "RunRefused", "run_scenario"]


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
    result = plant.simulate(system, progress=progress)
    if result.response.time.size == 0 or (result.fault is not None and result.nsteps == 0
                                          and result.fault.t == 0.0):
        raise RunRefused(f"(initial state): {result.fault.message}")
    info = system.formation
    return Run(system, result, run_metrics(result, scenario, info.lemma1))
