"""The safety filter as blocks of the python-control diagram (docs/departures.md §16).

With ``[safety] avoidance = "cbf"`` the builder wires, per robot,
``barriers_<n> -> cbf_<n>`` between ``controller_<n>`` (which stops at nu_nom)
and ``actuation_<n>`` (which finishes the law). These tests check the
wiring, the barrier rows against the barrier formulas written out here, and
the closed loop against the fused engine, which applies the same law to arrays.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from formation.engines import build_system
from formation.engines.ordered import ordered
from formation.metrics import run_metrics
from formation.simulate import simulate
from graphs.builder import build_formation
from graphs.scenario import parse_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test_formation"))
from test_safety_filter import crossing_doc  # noqa: E402  (the 4-robot exchange of §16)

from conftest import assert_robot_outputs_agree  # noqa: E402  (the shared agreement check)


def crossing(av="cbf", rate=None, t_final=10.0, **control):
    doc = crossing_doc(av, rate, t_final=t_final)
    if control:
        doc["control"].update(control)
    return parse_scenario(doc, source=f"cross-{av}")


def test_the_diagram_has_the_safety_blocks_in_order():
    sc = crossing()
    sys_ = build_formation(scenario=sc)
    names = [s.name for s in sys_.syslist]
    for r in ("r1", "r2", "r3", "r4"):
        for blk in ("controller", "barriers", "cbf", "actuation"):
            assert f"{blk}_{r}" in names
    order = ordered(sys_).order  # no feed-through cycle: one ordered pass
    assert order is not None
    for r in ("r1", "r4"):
        i = {b: order.index(f"{b}_{r}") for b in ("transformer", "barriers", "controller", "cbf",
                                                  "actuation")}
        assert i["transformer"] < i["barriers"] < i["cbf"] < i["actuation"]
        assert i["controller"] < i["cbf"]
    # the controller stops at nu_nom: the wheel speeds come from the actuation block
    ctl = sys_.syslist[names.index("controller_r1")]
    act = sys_.syslist[names.index("actuation_r1")]
    assert "w_r" not in ctl.output_labels and "nu_nom_x" in ctl.output_labels
    assert "w_r" in act.output_labels


def test_barrier_rows_are_the_formulas_of_section_16():
    """barriers_r1's rows at a state, against h and the normals computed here."""
    doc = crossing_doc("cbf", 50.0)
    doc["obstacles"] = [dict(center=[21.0, 6.0], inner_radius=0.5, outer_radius=1.0,
                             strength=1.0)]
    doc["safety"]["sensing_range"] = 4.5  # r1 (2, 2) sees r2 (-2, 2) and r4 (2, -2), not r3
    sc = parse_scenario(doc, source="rows")
    sys_ = build_formation(scenario=sc)
    blk = sys_.syslist[[s.name for s in sys_.syslist].index("barriers_r1")]
    pts = {"r1": (22.1, 2.3), "r2": (18.2, 1.9), "r3": (18.0, -2.0), "r4": (21.7, -1.6)}
    u = [*pts["r1"]] + [v for j in ("r2", "r3", "r4") for v in pts[j]]
    rows = np.asarray(blk.output(0.0, [], u)).reshape(-1, 3)
    alpha, pad = 10.0, 0.25 + math.sqrt(2.0) * 0.1   # body radius + sqrt(2) omega1
    want = []
    c = (21.0, 6.0)
    d = math.dist(pts["r1"], c)
    want.append((d - (0.5 + pad), (pts["r1"][0] - c[0]) / d, (pts["r1"][1] - c[1]) / d, alpha))
    for j in ("r2", "r4"):
        d = math.dist(pts["r1"], pts[j])
        assert d <= 4.5
        want.append((d - 2 * pad, (pts["r1"][0] - pts[j][0]) / d, (pts["r1"][1] - pts[j][1]) / d,
                     alpha / 2))
    assert math.dist(pts["r1"], pts["r3"]) > 4.5
    want.sort()
    assert rows.shape == (4, 3)
    for (h, ax, ay, gain), (gx, gy, gb) in zip(want, rows[:3]):
        assert (gx, gy, gb) == pytest.approx((ax, ay, -gain * h), abs=1e-12)
    assert rows[3].tolist() == [0.0, 0.0, -math.inf]  # r3 out of range: a padded slot


@pytest.mark.parametrize("control", [{}, {"delay_samples": 2}], ids=["no delay", "delay 2"])
def test_sampled_blocks_equal_fused(control):
    """A sampled loop evaluates the same law at the same samples: equal to rounding."""
    sc = crossing("cbf", 50.0, t_final=12.0, **control)
    a = simulate(build_system("blocks", None, sc), progress=False)
    b = simulate(build_system("fused", None, sc), progress=False)
    assert a.complete and b.complete
    active = sum(float(np.mean(a.signal(f"{r}_cbf_active"))) for r in ("r1", "r2", "r3", "r4"))
    assert active > 0.01  # the filter acted in this run
    assert_robot_outputs_agree(a, b)
    ma, mb = run_metrics(a, sc), run_metrics(b, sc)
    assert ma["collisions"] == mb["collisions"] == []
    for r in ("r1", "r3"):
        assert ma["robots"][r]["min_margin"] == pytest.approx(mb["robots"][r]["min_margin"],
                                                                abs=1e-9)


@pytest.mark.slow
def test_continuous_blocks_agree_with_fused():
    """Continuous time: two integrations of the same law, within the solver's tolerance."""
    sc = crossing("cbf", None, t_final=10.0)
    a = simulate(build_system("blocks", None, sc), progress=False)
    b = simulate(build_system("fused", None, sc), progress=False)
    assert a.complete and b.complete
    assert max(float(np.mean(a.signal(f"{r}_cbf_active"))) for r in ("r1", "r2")) > 0.01
    for r in ("r1", "r2", "r3", "r4"):
        for s in ("x", "y"):
            np.testing.assert_allclose(a.signal(f"{r}_{s}"), b.signal(f"{r}_{s}"), atol=1e-4)
    ma = run_metrics(a, sc)
    assert ma["collisions"] == []
