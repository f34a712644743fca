"""Shared helpers: small scenarios built from dicts (through the real reader)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings  # noqa: E402

from graphs.scenario import parse_scenario  # noqa: E402

# CI runs the same examples every time (a red CI must be reproducible);
# local runs explore new ones. Failures found locally are replayed from
# the .hypothesis database either way.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def robot(name, pose, offset, **kw):
    """A [[robots]] table with the paper's robot and transverse-function values."""
    d = dict(name=name, pose=list(pose), offset=list(offset), wheel_radius=0.25,
             half_axle=0.75, omega1=0.1, omega2=1.0, zeta=0.1)
    d.update(kw)
    return d


def scenario(robots, edges, rho=("t", "sin(0.1*t)"), a=(1.0, 10.0), d=(0.0, 0.0),
             t_final=60.0, output_step=0.1, rtol=1e-7, atol=1e-9, obstacles=(), k1=2.0, k2=2.0,
             method="LSODA", P="auto"):
    """A validated Scenario from Python values (the same path as a TOML file)."""
    return parse_scenario({
        "simulation": {"t_final": t_final, "output_step": output_step, "rtol": rtol,
                       "atol": atol, "method": method},
        "gains": {"k1": k1, "k2": k2, "P": P},
        "reference": {"rho": list(rho), "a": list(a), "d": list(d)},
        "graph": {"leader": "leader", "edges": [list(e) for e in edges]},
        "robots": list(robots),
        "obstacles": list(obstacles),
    }, source="test-scenario")
