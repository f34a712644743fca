"""The plant: what moves the robots of one run, behind the two calls the runner makes.

:func:`formation.runner.run_scenario` builds the closed loop, hands it to a
plant and judges what comes back. The plant is any object with

- ``name``: a short name (``"exact"``, ``"irsim"``, ...), written to
  ``metrics.json`` as ``plant`` by the plant's own result;
- ``refusal(system)``: why it cannot drive this built loop (one line), or
  None;
- ``simulate(system, *, progress=False)``: run the loop to its scenario's
  ``t_final`` and return a :class:`formation.simulate.SimulationResult`;
  a fault stops the run early and is returned (``complete`` False), never
  raised.

The core knows only this protocol (:class:`Plant`) and its own plant,
:class:`ExactPlant`: the library's robot model, integrated with the loop by
:func:`formation.simulate.simulate` (the exact arcs of the held wheel speeds
between the samples of a sampled loop). Another plant lives in the adapter
of the library that provides it (:class:`formation.irsim.IrsimPlant`, a live
robot next), so the core imports no outside library.

Examples
--------
>>> from formation.engines import build_system
>>> from graphs.scenario import default_scenario
>>> system = build_system("fused", None, default_scenario().with_simulation(t_final=0.5))
>>> plant = ExactPlant()
>>> isinstance(plant, Plant), plant.refusal(system)
(True, None)
>>> plant.simulate(system).complete
True
"""

from typing import Protocol, runtime_checkable

from .simulate import simulate

__all__ = ["Plant", "ExactPlant", "EXACT"]


@runtime_checkable
class Plant(Protocol):
    """What :func:`formation.runner.run_scenario` calls on a plant (see the module docstring)."""

    name: str

    def refusal(self, system):
        """Why this plant cannot drive ``system`` (one line), or None."""

    def simulate(self, system, *, progress=False):
        """Run ``system`` to its scenario's ``t_final``: a possibly partial
        :class:`formation.simulate.SimulationResult`, never raising on a fault."""


class ExactPlant:
    """The library's own robot model: (1) integrated with the loop, or the exact arcs
    (:func:`blocks.robot.exact_arc`) of the held wheel speeds between samples.

    Examples
    --------
    >>> ExactPlant().name
    'exact'
    """

    name = "exact"

    def refusal(self, system):
        """None: the built-in model drives every engine's loop."""
        return None

    def simulate(self, system, *, progress=False):
        """:func:`formation.simulate.simulate` with its scenario's settings, faults returned."""
        return simulate(system, progress=progress, raise_on_fault=False)

    def __repr__(self):
        return "ExactPlant()"


#: The default plant of a run.
EXACT = ExactPlant()
