"""The engines that run the closed loop, and what each of them offers the driver.

=========  ==============================================  =======================
engine     what it evaluates                               built by
=========  ==============================================  =======================
blocks     the python-control block diagram of the builder :func:`build_blocks`
fused      the same equations on arrays over all robots    :func:`build_fused`
=========  ==============================================  =======================

Every engine has ``engine`` (its name), ``name``, ``formation``
(:class:`graphs.builder.FormationInfo`), ``state_labels``,
``output_labels``, ``nstates``, ``noutputs``, ``x0`` and:

- ``rhs(t, x)``: dx/dt;
- ``fault_codes(t, X)``: per-robot fault codes
  (:class:`blocks.controller.FaultCode`) and det(I - J_E) at the columns of X;
- ``outputs(t, X)``: the closed loop's outputs at the columns of X;
- ``solver_options(method, jac_sparsity)``: what the solver is given;
- ``extra()``: engine facts for the run's metrics.

:func:`formation.simulate.simulate` drives any of them the same way.
"""

from .blocks import BlocksEngine, build_blocks
from .fused import FusedFormation, build_fused
from .sampled import SampledFormation, build_sampled

__all__ = ["ENGINES", "BlocksEngine", "FusedFormation", "SampledFormation", "build_blocks",
           "build_fused", "build_sampled",
           "build_system", "as_engine"]

#: Engine names accepted by :func:`build_system` (and ``formation-sim run --engine``).
ENGINES = ("blocks", "fused")


def build_system(engine="blocks", graph=None, scenario=None, *, obstacles=True, P=None,
                 **options):
    """The closed loop for either engine; what ``formation-sim run --engine`` calls.

    ``options`` go to the engine's builder (``kernel=`` for the fused one).

    Examples
    --------
    >>> build_system("fused").engine, build_system("blocks").engine
    ('fused', 'blocks')
    >>> build_system("fast")
    Traceback (most recent call last):
    ...
    ValueError: engine must be one of blocks, fused; got 'fast'
    """
    if engine == "blocks":
        return build_blocks(graph, scenario, obstacles=obstacles, P=P, **options)
    if engine == "fused":
        sc = scenario
        if sc is None:
            from graphs.scenario import default_scenario

            sc = default_scenario()
        if getattr(sc, "control", None) is not None and sc.control.rate is not None:
            return build_sampled(graph, sc, obstacles=obstacles, P=P, **options)
        return build_fused(graph, sc, obstacles=obstacles, P=P, **options)
    raise ValueError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")


def as_engine(sys):
    """An engine for ``sys``: itself if it is one, a :class:`BlocksEngine` for a
    ``control.InterconnectedSystem`` from :func:`graphs.builder.build_formation`."""
    if hasattr(sys, "engine") and (hasattr(sys, "fault_codes") or getattr(sys, "sampled", False)):
        return sys
    if hasattr(sys, "formation"):
        return BlocksEngine(sys)
    raise TypeError(f"not a formation system: {type(sys).__name__} (build one with "
                    f"formation.engines.build_system or graphs.build_formation)")
