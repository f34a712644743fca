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

import warnings

from .fused import KERNELS, FusedFormation, build_fused
from .sampled import SampledFormation, build_sampled

__all__ = ["ENGINES", "BlocksEngine", "FusedFormation", "SampledFormation", "build_blocks",
           "build_fused", "build_sampled",
           "build_system", "as_engine", "GraphOverrideWarning", "graph_differences"]

#: Engine names accepted by :func:`build_system` (and ``formation-sim run --engine``).
ENGINES = ("blocks", "fused")


def __getattr__(name):
    """``BlocksEngine`` and ``build_blocks`` on first use: the blocks engine's module
    subclasses python-control's ``InterconnectedSystem``, and the fused engine's runs
    never import python-control (docs/speed.md, "Start-up")."""
    if name in ("BlocksEngine", "build_blocks"):
        from . import blocks

        return getattr(blocks, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class GraphOverrideWarning(UserWarning):
    """:func:`build_system` was given a graph and a scenario whose own ``[graph]`` differs
    from it: the graph given is the one built. The message says what differs."""


def _edges(G):
    return {(u, v): float(w) for u, v, w in G.edges(data="weight", default=1.0)}


def graph_differences(graph, scenario, most=3):
    """How ``graph`` differs from ``scenario``'s own ``[graph]`` (its edges, their weights,
    its leader), as short phrases; empty when they are the same.

    Examples
    --------
    >>> import networkx as nx
    >>> from graphs.scenario import default_scenario
    >>> sc = default_scenario()               # leader -> r1 -> r2, weights 1
    >>> graph_differences(sc.graph(), sc)
    []
    >>> graph_differences(nx.DiGraph([("leader", "r1"), ("leader", "r2", {"weight": 2.0})]), sc)
    ['edges only in the graph: leader->r2', 'edges only in the scenario: r1->r2']
    >>> graph_differences(nx.DiGraph([("boss", "r1"), ("r1", "r2", {"weight": 0.5})]), sc)
    ["the scenario's leader 'leader' is not in the graph (its root: boss)", 'edges only in the graph: boss->r1', 'edges only in the scenario: leader->r1', 'weights differ: r1->r2 0.5 (scenario 1)']
    """
    given, own = _edges(graph), _edges(scenario.graph())

    def listed(pairs):
        text = ", ".join(f"{u}->{v}" for u, v in pairs[:most])
        return text + (f" and {len(pairs) - most} more" if len(pairs) > most else "")

    out = []
    roots = sorted(str(n) for n in graph.nodes if graph.in_degree(n) == 0)
    if scenario.leader not in graph:
        out.append(f"the scenario's leader {scenario.leader!r} is not in the graph "
                   f"(its root: {', '.join(roots) or 'none'})")
    elif roots != [str(scenario.leader)]:
        out.append(f"the graph's root is {', '.join(roots) or 'none'}, not the scenario's "
                   f"leader {scenario.leader!r}")
    only_given = [e for e in given if e not in own]
    only_own = [e for e in own if e not in given]
    if only_given:
        out.append(f"edges only in the graph: {listed(only_given)}")
    if only_own:
        out.append(f"edges only in the scenario: {listed(only_own)}")
    weights = [e for e in given if e in own and given[e] != own[e]]
    if weights:
        shown = ", ".join(f"{u}->{v} {given[(u, v)]:g} (scenario {own[(u, v)]:g})"
                          for u, v in weights[:most])
        out.append(f"weights differ: {shown}"
                   + (f" and {len(weights) - most} more" if len(weights) > most else ""))
    return out


def build_system(engine="blocks", graph=None, scenario=None, *, obstacles=True, P=None,
                 kernel="auto", **options):
    """The closed loop for either engine; what ``formation-sim run --engine`` calls.

    Parameters
    ----------
    engine : {"blocks", "fused"}
    graph : networkx.DiGraph, optional
        The communication digraph to build (edge u -> v: v receives u's data;
        ``weight``, default 1). It **replaces** the scenario's own
        ``[graph]`` edges (the scenario's leader stays the root); default the
        scenario's. When both are given and the graph's edges, weights or
        root differ from the scenario's, a :class:`GraphOverrideWarning`
        says how; ``scenario.with_graph(graph)`` builds the same loop from a
        scenario that says so itself, without the warning.
    scenario : graphs.scenario.Scenario, optional
        Default :func:`graphs.scenario.default_scenario`.
    obstacles, P
        As for :func:`graphs.builder.build_formation`.
    kernel : str
        The fused engine's single-state evaluation (:data:`formation.engines.fused.KERNELS`).
        The blocks engine evaluates python-control's block diagram and has
        no kernel to choose: only ``"auto"`` is accepted for it.
    **options
        Passed to the engine's builder (``name=`` of the continuous loop).

    Raises
    ------
    ValueError
        An unknown engine, or a kernel other than ``"auto"`` with the blocks engine.

    Examples
    --------
    >>> build_system("fused").engine, build_system("blocks", kernel="auto").engine
    ('fused', 'blocks')
    >>> build_system("fast")
    Traceback (most recent call last):
    ...
    ValueError: engine must be one of blocks, fused; got 'fast'
    >>> build_system("blocks", kernel="compiled")
    Traceback (most recent call last):
    ...
    ValueError: kernel='compiled': the blocks engine evaluates python-control's block diagram and has no kernel to choose (kernel is the fused engine's: auto, scalar, numpy, compiled)
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")
    if engine == "blocks" and kernel != "auto":
        raise ValueError(f"kernel={kernel!r}: the blocks engine evaluates python-control's block "
                         f"diagram and has no kernel to choose (kernel is the fused engine's: "
                         f"{', '.join(KERNELS)})")
    if graph is not None and scenario is not None:
        differ = graph_differences(graph, scenario)
        if differ:
            warnings.warn(f"build_system: the graph given replaces the [graph] of "
                          f"{scenario.source}: {'; '.join(differ)} (scenario.with_graph(graph) "
                          f"says so without this warning)", GraphOverrideWarning, stacklevel=2)
    if engine == "blocks":
        from .blocks import build_blocks

        return build_blocks(graph, scenario, obstacles=obstacles, P=P, **options)
    sc = scenario
    if sc is None:
        from graphs.scenario import default_scenario

        sc = default_scenario()
    if getattr(sc, "control", None) is not None and sc.control.rate is not None:
        return build_sampled(graph, sc, obstacles=obstacles, P=P, kernel=kernel, **options)
    return build_fused(graph, sc, obstacles=obstacles, P=P, kernel=kernel, **options)


def as_engine(sys):
    """An engine for ``sys``: itself if it is one, a :class:`BlocksEngine` for a
    ``control.InterconnectedSystem`` from :func:`graphs.builder.build_formation`."""
    if hasattr(sys, "engine") and (hasattr(sys, "fault_codes") or getattr(sys, "sampled", False)):
        return sys
    if hasattr(sys, "formation"):
        from .blocks import BlocksEngine

        return BlocksEngine(sys)
    raise TypeError(f"not a formation system: {type(sys).__name__} (build one with "
                    f"formation.engines.build_system or graphs.build_formation)")
