"""Record trajectories of the code before the redesign (commit 452c71c)."""
import json, subprocess
import numpy as np
from formation import simulate
from graphs import default_scenario
from formation.engines import build_system
from tests.conftest import robot, scenario

def rec(engine, sc, obstacles=True, t_final=100.0, step=1.0):
    sys = build_system(engine, scenario=sc, obstacles=obstacles)
    res = simulate(sys, t_final, output_step=step)
    X = np.asarray(res.response.states)
    return {"engine": engine, "obstacles": obstacles, "t_final": t_final, "output_step": step,
            "state_labels": list(res.response.state_labels), "t": res.t.tolist(), "states": X.tolist()}

out = {"commit": subprocess.check_output(["git", "rev-parse", "HEAD"]).decode().strip(), "cases": {}}
sc = default_scenario()
out["cases"]["paper_obstacles_blocks"] = rec("blocks", sc)
out["cases"]["paper_obstacles_fused"] = rec("fused", sc)
out["cases"]["paper_no_obstacles_fused"] = rec("fused", sc, obstacles=False)
import dataclasses
# estimated heading, 40 s
from graphs.scenario import parse_scenario
doc = sc.to_document()
doc["reference"]["heading"] = "estimated"
sce = parse_scenario(doc, source="estimated")
out["cases"]["paper_estimated_heading_fused"] = rec("fused", sce, t_final=40.0)
out["cases"]["paper_estimated_heading_blocks"] = rec("blocks", sce, t_final=40.0)
# six robots, a tree with a cycle-free extra edge, obstacles, circle reference
rs = [robot(f"r{i}", (np.cos(i), np.sin(i), 0.3 * i), (2*np.cos(1.1*i), 2*np.sin(1.1*i)),
            gamma=2.0 + i, a_hat=[1.5, 1.5], d_hat=[0.2, -0.1]) for i in range(1, 7)]
edges = [("leader", "r1"), ("r1", "r2"), ("r1", "r3"), ("r2", "r4"), ("r3", "r4"), ("r4", "r5"), ("r5", "r6"), ("leader", "r6")]
sc6 = scenario(rs, edges, rho=("cos(0.2*t)", "sin(0.2*t)"), a=(8.0, 8.0), t_final=30.0,
               obstacles=[{"center": [6.0, 5.0], "inner_radius": 0.4, "outer_radius": 1.5, "strength": 1.5},
                          {"center": [-7.0, 3.0], "inner_radius": 0.5, "outer_radius": 2.0}])
out["cases"]["six_robots_obstacles_fused"] = rec("fused", sc6, t_final=30.0, step=0.5)
out["cases"]["six_robots_obstacles_blocks"] = rec("blocks", sc6, t_final=30.0, step=0.5)
out["scenarios"] = {"six_robots": sc6.to_document(), "estimated": doc}
for k, v in out["cases"].items():
    print(k, len(v["t"]), np.abs(np.array(v["states"])).max())
json.dump(out, open("tests/data/pre_redesign_trajectories.json", "w"))
