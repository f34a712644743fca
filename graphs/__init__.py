"""graphs: the topology, Lemma 1, and the system-level pieces built on them.

Modules
-------
topology   digraph -> followers, A, Delta, L, U; Assumption 2 checks; graph constructors
lemma1     Lemma 1 (q_bar, P, Q, holds) and the always-valid P (docs/departures.md §11)
specs      the parts of a scenario (RobotSpec, ObstacleSpec, ReferenceSpec, ...) and ScenarioError
reader     the strict checks of a scenario document (a file's, or one built in Python)
scenario   Scenario (checked at construction), files, scenario_for, the paper's default scenario
sweep_file sweep files: a base scenario, [set], [grid], [random] -> validated scenario documents
builder    build_formation: the one builder of the closed loop (control.interconnect)
"""

from .builder import FormationInfo, build_formation, initial_state, robot_signals
from .lemma1 import Lemma1Report, Lemma1Warning, choose_P, lemma1_report
from .scenario import (
    ControlSpec,
    NoiseSpec,
    ObstacleSpec,
    ReferenceSpec,
    ReshapeSpec,
    RobotSpec,
    SafetySpec,
    Scenario,
    ScenarioError,
    SimulationSpec,
    WallSpec,
    default_scenario,
    load_scenario,
    parse_scenario,
    scenario_for,
)
from .topology import (
    Topology,
    TopologyError,
    adjacency,
    binary_tree,
    chain,
    check_topology,
    directed_cycle,
    followers,
    in_degrees,
    laplacian,
    pinned_laplacian,
    pinning,
    random_rooted_digraph,
    topology,
)

__all__ = [
    "FormationInfo", "build_formation", "initial_state", "robot_signals",
    "Lemma1Report", "Lemma1Warning", "choose_P", "lemma1_report",
    "Scenario", "ScenarioError", "default_scenario", "load_scenario", "parse_scenario",
    "scenario_for", "SimulationSpec", "ReferenceSpec", "RobotSpec", "ObstacleSpec", "ControlSpec",
    "NoiseSpec", "SafetySpec", "WallSpec", "ReshapeSpec",
    "Topology", "TopologyError", "adjacency", "binary_tree", "chain", "check_topology",
    "directed_cycle", "followers", "in_degrees", "laplacian", "pinned_laplacian", "pinning",
    "random_rooted_digraph", "topology",
]
