"""The redesign changed no trajectory: both engines against values recorded before it.

``tests/data/pre_redesign_trajectories.json`` holds states on a 1 s (0.5 s)
grid recorded, at rtol 1e-10 and atol 1e-12, by the code as it was before
the control law was written once (``tests/data/record_pre_redesign.py``; the
commit is in the file). The law is the same; only rounding may differ, and
an adaptive solver may then take other steps, whose error at these
tolerances is far below 1e-6. Every state must agree to 1e-6, relative to
the state's size (positions up to 98 m, angles, estimates).
"""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from formation.engines import build_system
from formation.simulate import simulate
from graphs.scenario import default_scenario, parse_scenario

DATA = json.loads((Path(__file__).resolve().parents[1] / "data" / "pre_redesign_trajectories.json").read_text())


def _scenario(name):
    if name.startswith("paper_estimated"):
        return parse_scenario(DATA["scenarios"]["estimated"], source="estimated")
    if name.startswith("six_robots"):
        return parse_scenario(DATA["scenarios"]["six_robots"], source="six")
    return default_scenario()


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(DATA["cases"]))
def test_trajectory_unchanged(name):
    case = DATA["cases"][name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lemma 1 notes of the six-robot graph
        sys_ = build_system(case["engine"], scenario=_scenario(name), obstacles=case["obstacles"])
    res = simulate(sys_, case["t_final"], output_step=case["output_step"], rtol=case["rtol"],
                   atol=case["atol"])
    assert res.complete
    assert list(res.response.state_labels) == case["state_labels"]
    np.testing.assert_array_equal(res.t, case["t"])
    X, R = np.asarray(res.response.states), np.asarray(case["states"])
    scale = np.maximum(1.0, np.abs(R).max(axis=1, keepdims=True))  # per state
    worst = float((np.abs(X - R) / scale).max())
    assert worst <= 1e-6, f"{name}: relative change {worst:.3g}"
