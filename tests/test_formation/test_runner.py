"""formation/runner.py: one run, as ``formation-sim run`` and every sweep task compute it."""

import copy
import warnings

import numpy as np
import pytest

from formation.engines import build_system
from formation.metrics import run_metrics
from formation.runner import RunRefused, run_scenario
from formation.simulate import simulate
from graphs import Lemma1Warning, default_scenario, parse_scenario

ROBOT = dict(zeta=0.1, wheel_radius=0.25, half_axle=0.75, omega1=0.1, omega2=1.0)


def _three(edges, t_final=0.5):
    return parse_scenario({
        "simulation": {"t_final": t_final, "output_step": 0.25, "rtol": 1e-6, "atol": 1e-8},
        "gains": {"k1": 2.0, "k2": 2.0},
        "reference": {"rho": ["t", "0"], "a": [1.0, 1.0]},
        "graph": {"leader": "leader", "edges": edges},
        "robots": [{"name": n, "pose": [0.0, 2.0 * k, 0.0], "offset": [0.0, -2.0 * k],
                    "a_hat": [1.0, 1.0], **ROBOT} for k, n in enumerate(("r1", "r2", "r3"))],
    }, source="three")


#: docs/departures.md §11: Lemma 1 fails, "auto" falls back to the valid P and warns.
COUNTEREXAMPLE = [["r3", "r1"], ["r1", "r2"], ["r3", "r2"], ["leader", "r2"], ["r1", "r3"],
                  ["r2", "r3"]]


@pytest.mark.parametrize("engine", ["blocks", "fused"])
def test_the_run_is_build_simulate_judge(engine):
    sc = default_scenario().with_simulation(t_final=0.5, output_step=0.1)
    run = run_scenario(sc, engine)
    system = build_system(engine, None, sc)
    result = simulate(system, progress=False, raise_on_fault=False)
    expected = run_metrics(result, sc, system.formation.lemma1)
    assert run.system.engine == engine and run.result.complete
    for name in ("r1", "r2"):
        for key in ("final_error", "rms_error", "max_abs_w_r", "max_abs_w_l"):
            assert run.metrics["robots"][name][key] == expected["robots"][name][key]
    np.testing.assert_array_equal(run.result.response.states, result.response.states)
    assert run.metrics["lemma1"] == expected["lemma1"]


def test_lemma1_warnings_go_to_on_warning_before_the_run():
    seen = []
    run = run_scenario(_three(COUNTEREXAMPLE), on_warning=seen.append)
    assert [w.category for w in seen] == [Lemma1Warning]
    assert run.metrics["lemma1"]["holds"] is False
    with pytest.warns(Lemma1Warning):  # without a callback they are issued as warnings
        run_scenario(_three(COUNTEREXAMPLE))
    seen.clear()
    run_scenario(_three([["leader", "r1"], ["r1", "r2"], ["r2", "r3"]]), on_warning=seen.append)
    assert seen == []  # a chain: Lemma 1 holds, nothing to say


def test_engine_refusals_are_run_refused():
    chain = [["leader", "r1"], ["r1", "r2"], ["r2", "r3"]]
    cbf = parse_scenario({**_three(chain).to_document(), "safety": {"avoidance": "cbf"}})
    for engine in ("blocks", "fused"):  # both engines run the safety filter
        assert run_scenario(cbf, engine).result.complete
    # the paper's robots start 0.2 m apart: closer than the CBF's margins allow
    paper = default_scenario().with_simulation(t_final=0.5, output_step=0.1)
    paper = parse_scenario({**paper.to_document(), "safety": {"avoidance": "cbf"}})
    with pytest.raises(RunRefused, match="unsafe start: robots r1 and r2"):
        run_scenario(paper, "fused")


def test_an_unusable_initial_state_is_run_refused():
    doc = copy.deepcopy(_three([["leader", "r1"], ["r1", "r2"], ["r2", "r3"]]).to_document())
    doc["robots"][0]["pose"] = [1e308, 0.5, 0.0]  # a valid number that overflows at t = 0
    sc = parse_scenario(doc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the overflow itself
        with pytest.raises(RunRefused) as exc:
            run_scenario(sc)
    assert str(exc.value).startswith("(initial state): ") and "t = 0 s" in str(exc.value)
    assert "\n" not in str(exc.value)


class RecordingPlant:
    """A plant of its own (formation.plant.Plant): it records the runner's calls and runs the
    loop for a quarter of the scenario's time, so that its result is recognisably its own."""

    name = "recording"

    def __init__(self, problem=None):
        self.problem, self.calls = problem, []

    def refusal(self, system):
        self.calls.append(("refusal", system))
        return self.problem

    def simulate(self, system, *, progress=False):
        self.calls.append(("simulate", system, progress))
        self.result = simulate(system, 0.25 * system.formation.scenario.simulation.t_final,
                               output_step=0.05, raise_on_fault=False)
        return self.result


@pytest.mark.parametrize("engine", ["blocks", "fused"])
def test_the_runner_drives_any_plant_object(engine):
    sc = default_scenario().with_simulation(t_final=0.8, output_step=0.1)
    plant = RecordingPlant()
    run = run_scenario(sc, engine, plant=plant, progress=False)
    assert [c[0] for c in plant.calls] == ["refusal", "simulate"]
    assert plant.calls[0][1] is run.system and plant.calls[1][1] is run.system
    assert run.system.engine == engine and plant.calls[1][2] is False
    assert run.result is plant.result  # judged as the plant returned it
    assert run.metrics["t_reached"] == pytest.approx(0.2) and run.result.response.time[-1] == 0.2
    default = run_scenario(sc, engine)  # the built-in plant runs to t_final
    assert default.metrics["t_reached"] == pytest.approx(0.8)
    assert default.metrics["plant"] == "exact"


def test_a_plant_refusal_is_run_refused_and_nothing_runs():
    plant = RecordingPlant(problem="recording: this loop is not mine")
    with pytest.raises(RunRefused, match="^recording: this loop is not mine$"):
        run_scenario(default_scenario().with_simulation(t_final=0.5), plant=plant)
    assert [c[0] for c in plant.calls] == ["refusal"]


def test_a_plant_name_is_not_a_plant():
    with pytest.raises(TypeError, match="formation.plant.Plant"):
        run_scenario(default_scenario().with_simulation(t_final=0.5), plant="irsim")


def test_the_runner_imports_no_adapter():
    """The core path (runner, plant, simulate) loads neither ir-sim nor its adapter."""
    import subprocess
    import sys

    code = ("import sys, formation.runner, formation.plant\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'irsim'"
            " or m == 'formation.irsim'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
