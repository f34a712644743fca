"""formation.engines.build_system: one signature for every engine; a graph that replaces the
scenario's own is said so."""

import warnings

import networkx as nx
import numpy as np
import pytest

from formation.engines import GraphOverrideWarning, build_system
from graphs import default_scenario, parse_scenario
from graphs.topology import TopologyError

ENGINES = ["blocks", "fused"]


def _sampled():
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    return parse_scenario(doc, source="50 Hz")


# ---------------------------------------------------------------------------- kernel=


@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
@pytest.mark.parametrize("engine", ENGINES)
def test_kernel_auto_is_accepted_by_every_engine(engine, sampled):
    sc = _sampled() if sampled else default_scenario()
    eng = build_system(engine, None, sc, kernel="auto")
    assert eng.engine == engine
    plain = build_system(engine, None, sc)
    assert eng.state_labels == plain.state_labels
    np.testing.assert_array_equal(eng.x0, plain.x0)


@pytest.mark.parametrize("kernel", ["scalar", "numpy", "compiled"])
def test_a_kernel_with_the_blocks_engine_is_a_clear_refusal(kernel):
    with pytest.raises(ValueError, match=f"^kernel='{kernel}': the blocks engine evaluates "
                                         "python-control's block diagram"):
        build_system("blocks", kernel=kernel)
    with pytest.raises(ValueError, match="kernel must be one of"):
        build_system("fused", kernel="fast")


@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_the_fused_kernel_is_the_one_asked_for(sampled):
    sc = _sampled() if sampled else default_scenario()
    for kernel in ("scalar", "numpy"):
        assert build_system("fused", None, sc, kernel=kernel).kernel == kernel


# ---------------------------------------------------------------------------- graph=


#: The paper's scenario is leader -> r1 -> r2; this one pins both robots, r2 with weight 2.
STAR = nx.DiGraph([("leader", "r1"), ("leader", "r2", {"weight": 2.0})])


@pytest.mark.parametrize("engine", ENGINES)
def test_a_graph_that_differs_from_the_scenarios_is_built_and_said_so(engine):
    sc = default_scenario()
    with pytest.warns(GraphOverrideWarning) as record:
        eng = build_system(engine, STAR, sc)
    assert len(record) == 1
    msg = str(record[0].message)
    assert msg.startswith(f"build_system: the graph given replaces the [graph] of {sc.source}: ")
    assert "edges only in the graph: leader->r2" in msg
    assert "edges only in the scenario: r1->r2" in msg
    assert "scenario.with_graph(graph)" in msg
    assert record[0].filename == __file__  # points at the caller
    topo = eng.formation.topology
    assert topo.mu.tolist() == [1.0, 2.0] and topo.A_sparse.nnz == 0  # STAR, not the chain
    with warnings.catch_warnings():  # the scenario that says so itself: the same loop, no word
        warnings.simplefilter("error", GraphOverrideWarning)
        same = build_system(engine, None, sc.with_graph(STAR))
    x = np.asarray(eng.x0, float) + 0.1
    np.testing.assert_array_equal(eng.rhs(0.3, x), same.rhs(0.3, x))


def test_a_weight_or_a_leader_that_differs_is_said_so():
    sc = default_scenario()
    heavier = nx.DiGraph([("leader", "r1"), ("r1", "r2", {"weight": 0.5})])
    with pytest.warns(GraphOverrideWarning, match=r"weights differ: r1->r2 0\.5 \(scenario 1\)"):
        build_system("fused", heavier, sc)
    other_root = nx.DiGraph([("boss", "r1"), ("r1", "r2")])
    with pytest.warns(GraphOverrideWarning,
                      match="the scenario's leader 'leader' is not in the graph .its root: boss."):
        with pytest.raises(TopologyError, match="leader 'leader' is not a node of the graph"):
            build_system("fused", other_root, sc)  # and then the topology refuses the graph


@pytest.mark.parametrize("engine", ENGINES)
def test_the_scenarios_own_graph_or_no_scenario_is_no_warning(engine):
    sc = default_scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("error", GraphOverrideWarning)
        build_system(engine, sc.graph(), sc)  # the same edges and weights
        same = nx.DiGraph([("leader", "r1", {"weight": 1.0}), ("r1", "r2")])  # weight 1 spelt out
        build_system(engine, same, sc)
        build_system(engine, STAR)  # no scenario given: the graph is the point of the call
