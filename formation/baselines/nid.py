"""``nid``: the near-identity (look-ahead) point, the same law and the same exact CBF.

The simplest alternative to transverse functions: steer the look-ahead point
``p = s + l (cos theta, sin theta)`` instead of the transformed point s_bar.
It is fully actuated for l > 0, so the consensus law (13) applies to it
unchanged (:class:`formation.baselines.consensus.LookAheadLaw`), and so does
the safety filter of docs/departures.md §16: the same barrier rows
(:class:`formation.engines.barriers.BarrierGeometry`: obstacles, robots within
sensing range, wall segments) and the same exact QP
(:func:`blocks.safety.filter_velocity`), with the margin l in place of
sqrt(2) omega1 (|s - p| = l exactly). The filtered velocity goes back to the
wheels through (v, omega), scaled to the wheel limits (§13).

What it gives up: at rest the robot's heading is free (p is held, theta is
not controlled), and p, not s, reaches the slot (the robot stops l behind it).

Examples
--------
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["graph"]["edges"] = [["leader", "r1"], ["leader", "r2"]]
>>> doc["control"] = {"rate": 20.0}
>>> doc["safety"] = {"avoidance": "cbf"}
>>> nid = Nid(parse_scenario(doc, source="s"))
>>> nid.name, nid.geometry.pad.round(6).tolist()
('nid', [0.141421, 0.141421])
"""

import numpy as np

from graphs.builder import wall_segments

from ..engines.barriers import BarrierGeometry, array_filter
from .consensus import LookAheadLaw
from .loop import UnsafeStart

__all__ = ["Nid"]


class Nid:
    """The ``nid`` controller (see the module docstring) for a scenario's robots.

    ``look_ahead`` l (m), default sqrt(2) omega1 of each robot. The barrier
    gain alpha and the sensing range are the scenario's ``[safety]``.
    """

    name = "nid"

    def __init__(self, scenario, look_ahead=None):
        self.law = law = LookAheadLaw(scenario, look_ahead)
        obs = [o for o in scenario.obstacles]
        safety = scenario.safety
        rho = np.array([r.body_radius for r in scenario.robots], dtype=float)
        # the pad of p_i is rho_i + l_i (|s - p| = l): given as the body, with no omega1 margin
        self.geometry = BarrierGeometry(
            np.array([o.center for o in obs], dtype=float).reshape(-1, 2),
            np.array([o.inner_radius for o in obs], dtype=float), rho + law.look_ahead,
            np.zeros_like(rho), safety.alpha, safety.sensing_range, walls=wall_segments(scenario))
        self.steps = 0
        self.active = 0

    def start(self, x, y, theta):
        """Refuse a start where some barrier h < 0 at the look-ahead points."""
        px, py = self.law.points(x, y, theta)
        h = self.geometry.margins(px, py, px, py)
        if (h < 0).any():
            i = int(np.argmin(h))
            raise UnsafeStart(f"unsafe start: robot {self.law.robots[i]}'s look-ahead point "
                                  f"is within a safety margin (h = {h[i]:.4g} m < 0)")

    def step(self, t, x, y, theta, ref):
        px, py, ox, oy = self.law.nominal(x, y, theta, ref, t)
        nu_x, nu_y, active = array_filter(self.geometry, px, py, px, py)(ox, oy)
        self.steps += 1
        self.active += int(np.count_nonzero(active))
        return self.law.wheels(nu_x, nu_y, theta)[:2]

    def facts(self):
        n = len(self.law.robots)
        return {"look_ahead": self.law.look_ahead.tolist(),
                "cbf_active_fraction": self.active / (self.steps * n) if self.steps else 0.0}
