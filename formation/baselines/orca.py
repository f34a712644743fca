"""``orca``: ORCA (the RVO2 library's own C++, through ``pyrvo``) on the look-ahead point.

ORCA is holonomic, so it steers each robot's look-ahead point p (as ``nid``
does). At each sample every agent of one ``pyrvo.RVOSimulator`` is put at
its robot's p with p's current velocity (what the held wheels give), its
preferred velocity is the library's consensus rate Omega0 of (13) on p
(:class:`formation.baselines.consensus.LookAheadLaw`), and one
``do_step`` gives each agent its new velocity: the collision-avoiding one
closest to the preferred, within the maximum speed. RVO2 moves its own
agents too; that is ignored: the plant moves the robots, and the next
sample puts the agents where the robots are. The velocity goes back to the
wheels through (v, omega), scaled to the wheel limits (§13).

Parameters (RVO2's own circle example, radius 1.5, maximum speed 2,
neighbour distance 15, time horizons 10, scaled to this robot): the agent's
radius is ``body_radius + l`` (so p's disc covers the body), its maximum
speed ``wheel_radius * max_wheel_speed``, neighbour distance 10 radii
(within ``[safety] sensing_range``), at most 10 neighbours, both time
horizons ``(10 * 2 / 1.5) radius / max speed``. Circle obstacles become
16-gons circumscribing r_o, closed walls polygons (counter-clockwise, as
RVO2 wants), open walls one two-point obstacle per segment.

Examples
--------
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["graph"]["edges"] = [["leader", "r1"], ["leader", "r2"]]
>>> doc["control"] = {"rate": 20.0}
>>> for r in doc["robots"]:
...     r.update(max_wheel_speed=8.0, body_radius=0.3)
>>> orca = Orca(parse_scenario(doc, source="s"))
>>> orca.radius.round(4).tolist(), orca.max_speed.tolist()
([0.4414, 0.4414], [2.0, 2.0])
"""

import math

import numpy as np

from ..refusal import require
from .consensus import LookAheadLaw

__all__ = ["Orca", "POLYGON_SIDES"]

#: Sides of the polygon that stands for a circle obstacle (circumscribed).
POLYGON_SIDES = 16
# RVO2's circle example: radius 1.5, max speed 2, neighbour distance 15, time horizon 10
_NEIGHBOUR_RADII = 15.0 / 1.5
_HORIZON = 10.0 * 2.0 / 1.5  # time horizon x max speed / radius
_MAX_NEIGHBOURS = 10


def _ccw(points):
    pts = [tuple(map(float, p)) for p in points]
    area = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1]))
    return pts if area > 0 else pts[::-1]


class Orca:
    """The ``orca`` controller for a scenario's robots (see the module docstring).

    Raises
    ------
    formation.refusal.MissingExtra
        Without ``pyrvo`` (the ``[baselines]`` extra).
    """

    name = "orca"

    def __init__(self, scenario, look_ahead=None):
        pyrvo = require("pyrvo", "baselines", "the orca controller")
        self.law = law = LookAheadLaw(scenario, look_ahead)
        g = law.gains
        self.radius = np.array([r.body_radius for r in scenario.robots]) + law.look_ahead
        self.max_speed = g.r * g.w_max
        reach = float(scenario.safety.sensing_range)
        self.sim = sim = pyrvo.RVOSimulator()
        sim.set_time_step(float(scenario.control.period))
        self.agents = []
        for rad, vmax, spec in zip(self.radius, self.max_speed, scenario.robots):
            horizon = _HORIZON * rad / vmax
            self.agents.append(sim.add_agent((float(spec.pose[0]), float(spec.pose[1])),
                                             min(_NEIGHBOUR_RADII * rad, reach), _MAX_NEIGHBOURS,
                                             horizon, horizon, float(rad), float(vmax),
                                             (0.0, 0.0)))
        k = np.arange(POLYGON_SIDES) * 2.0 * math.pi / POLYGON_SIDES
        for o in scenario.obstacles:
            big = o.inner_radius / math.cos(math.pi / POLYGON_SIDES)  # contains the disc
            sim.add_obstacle(_ccw(zip(o.center[0] + big * np.cos(k), o.center[1] + big * np.sin(k))))
        for w in scenario.walls:
            if w.closed:
                sim.add_obstacle(_ccw(w.points))
            else:
                for a, b in w.segments():
                    sim.add_obstacle([tuple(map(float, a)), tuple(map(float, b))])
        sim.process_obstacles()
        self.velocity = np.zeros((2, len(self.agents)))  # each point's current velocity

    def start(self, x, y, theta):
        """ORCA starts from any state."""

    def step(self, t, x, y, theta, ref):
        px, py, ox, oy = self.law.nominal(x, y, theta, ref, t)
        sim = self.sim
        for i, a in enumerate(self.agents):
            sim.set_agent_position(a, (float(px[i]), float(py[i])))
            sim.set_agent_velocity(a, (float(self.velocity[0, i]), float(self.velocity[1, i])))
            sim.set_agent_pref_velocity(a, (float(ox[i]), float(oy[i])))
        sim.do_step()
        nu = np.array([sim.get_agent_velocity(a).to_tuple() for a in self.agents]).T
        wr, wl, c = self.law.wheels(nu[0], nu[1], theta)
        self.velocity = c * nu  # what the held wheels give the points (the scaling, §13)
        return wr, wl

    def facts(self):
        return {"look_ahead": self.law.look_ahead.tolist(), "radius": self.radius.tolist(),
                "max_speed": self.max_speed.tolist(), "polygon_sides": POLYGON_SIDES}
