"""Record trajectories with the code before the redesign (a checkout of 452c71c or b6f60fd).

    git worktree add /tmp/old 452c71c
    cd /tmp/old && PYTHONPATH=/tmp/old python /path/to/this/file OUT.json

Tight tolerances (rtol 1e-10, atol 1e-12), so that the solver's own error is
far below the 1e-6 that tests/test_formation/test_regression.py allows: a difference above
it is a change of behaviour, not of rounding.
"""
import json
import subprocess
import sys

import numpy as np

sys.path.insert(0, ".")
from graphs import default_scenario, simulate  # noqa: E402  (the old layout)
from graphs.fused import build_system  # noqa: E402
from graphs.scenario import parse_scenario  # noqa: E402
from tests.conftest import robot, scenario  # noqa: E402

TIGHT = dict(rtol=1e-10, atol=1e-12)


def rec(engine, sc, obstacles=True, t_final=100.0, step=1.0):
    sys_ = build_system(engine, scenario=sc, obstacles=obstacles)
    res = simulate(sys_, t_final, output_step=step, **TIGHT)
    assert res.complete
    return {"engine": engine, "obstacles": obstacles, "t_final": t_final, "output_step": step,
            **TIGHT, "state_labels": list(res.response.state_labels), "t": res.t.tolist(),
            "states": np.asarray(res.response.states).tolist()}


out = {"commit": subprocess.check_output(["git", "rev-parse", "HEAD"]).decode().strip(),
       "cases": {}}
sc = default_scenario()
out["cases"]["paper_obstacles_blocks"] = rec("blocks", sc, t_final=40.0)
out["cases"]["paper_obstacles_fused"] = rec("fused", sc)
out["cases"]["paper_no_obstacles_fused"] = rec("fused", sc, obstacles=False)
doc = sc.to_document()
doc["reference"]["heading"] = "estimated"
sce = parse_scenario(doc, source="estimated")
out["cases"]["paper_estimated_heading_fused"] = rec("fused", sce, t_final=40.0)
out["cases"]["paper_estimated_heading_blocks"] = rec("blocks", sce, t_final=20.0)
# six robots: a tree with a cross edge and two pinned robots, obstacles, circle reference
rs = [robot(f"r{i}", (np.cos(i), np.sin(i), 0.3 * i), (2 * np.cos(1.1 * i), 2 * np.sin(1.1 * i)),
            gamma=2.0 + i, a_hat=[1.5, 1.5], d_hat=[0.2, -0.1]) for i in range(1, 7)]
edges = [("leader", "r1"), ("r1", "r2"), ("r1", "r3"), ("r2", "r4"), ("r3", "r4"), ("r4", "r5"),
         ("r5", "r6"), ("leader", "r6")]
sc6 = scenario(rs, edges, rho=("cos(0.2*t)", "sin(0.2*t)"), a=(8.0, 8.0), t_final=30.0,
               obstacles=[{"center": [6.0, 5.0], "inner_radius": 0.4, "outer_radius": 1.5,
                           "strength": 1.5},
                          {"center": [-7.0, 3.0], "inner_radius": 0.5, "outer_radius": 2.0}])
out["cases"]["six_robots_obstacles_fused"] = rec("fused", sc6, t_final=30.0, step=0.5)
out["cases"]["six_robots_obstacles_blocks"] = rec("blocks", sc6, t_final=15.0, step=0.5)
out["scenarios"] = {"six_robots": sc6.to_document(), "estimated": doc}
json.dump(out, open(sys.argv[1], "w"))
