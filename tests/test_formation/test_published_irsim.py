"""README's figures of ir-sim on the paper's data ("ir-sim as the plant"), pinned to 1e-3 m.

The default scenario at 50 Hz with the normalized adaptation, every wheel limited to
20 rad/s, and to the TurtleBot3's 6.67 rad/s: how far ir-sim's robots, driven by this
library's sampled controller (Euler steps), get from the built-in sampled run (exact arcs),
per robot over the whole 100 s and from t = 50 s on. Print them with
``.venv/bin/python -m pytest -s -q tests/test_formation/test_published_irsim.py``.
"""

import numpy as np
import pytest

pytest.importorskip("irsim")  # the [irsim] extra; make test installs it

from formation import irsim as adapter  # noqa: E402
from formation.engines import build_system  # noqa: E402
from formation.simulate import simulate  # noqa: E402
from graphs.scenario import default_scenario, parse_scenario  # noqa: E402

TOL = 1e-3


def _paper_50hz(w_max):
    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0, "adaptation": "normalized"}
    for robot in doc["robots"]:
        robot["max_wheel_speed"] = w_max
    return parse_scenario(doc, source=f"paper at 50 Hz, wheels {w_max:g} rad/s")


@pytest.mark.parametrize("w_max,whole,late", [(20.0, {"r1": 0.133, "r2": 0.177}, 2e-3),
                                              (6.67, {"r1": 0.133, "r2": 0.193}, None)])
def test_irsim_stays_near_the_exact_arcs_on_the_paper(w_max, whole, late):
    sc = _paper_50hz(w_max)
    ours = simulate(build_system("fused", None, sc), raise_on_fault=False)
    res = adapter.simulate_irsim(build_system("fused", None, sc))
    assert ours.complete and res.complete
    np.testing.assert_array_equal(res.t, ours.t)
    second = res.t >= 50.0
    for r in sc.robots:
        gap = np.hypot(res.signal(f"{r.name}_x") - ours.signal(f"{r.name}_x"),
                       res.signal(f"{r.name}_y") - ours.signal(f"{r.name}_y"))
        print(f"{w_max:g} rad/s, {r.name}: within {gap.max():.3f} m, "
              f"{1e3 * gap[second].max():.1f} mm from t = 50 s")
        assert gap.max() == pytest.approx(whole[r.name], abs=TOL)
        if late is not None:
            assert gap[second].max() < late
