"""``barrier_certificate``: the Robotarium's centralized unicycle barrier certificates.

The method of the Robotarium's Python simulator (``rps/utilities``:
``create_si_position_controller``, ``create_si_to_uni_mapping``,
``create_unicycle_barrier_certificate``, the simulator's wheel thresholding),
reproduced as published, its flaws included, on this library's robots:

1. **Goal velocities** of each look-ahead point p_i (the "single integrator",
   projection distance l): ``u_i = k1 (g_i - p_i)``, limited in magnitude to
   ``0.75 v_max`` (the Robotarium's 0.15 m/s of its 0.2 m/s robot), g_i the
   robot's slot s_r - q_i.
2. **Thresholding before the QP**: every ``|u_i|`` above ``v_max`` is scaled to it.
3. **One QP over all robots** (cvxopt, as the Robotarium calls it, with its
   tolerances ``reltol = feastol = 1e-2`` and at most 50 iterations): minimise
   ``sum_i |u_i - u_nom,i|^2`` subject to, for each pair of agents,
   ``-2 e . u_i + 2 e . u_j <= gamma h^3`` with ``e = p_i - p_j`` and
   ``h = |e|^2 - D^2``, gamma = 100 (its ``barrier_gain``; h in m^2).
   Obstacles enter **as QP variables**: each is one more agent whose nominal
   velocity is 0, so the QP may move it and a robot takes only part (half,
   for equal weights) of the avoidance an obstacle needs; the obstacles'
   velocities are thrown away.
4. **With one robot** the certificate returns the nominal velocity at once,
   obstacles unchecked (the published early return for N = 1).
5. **Unicycle commands**: ``v = cos theta u_x + sin theta u_y``,
   ``omega = (-sin theta u_x + cos theta u_y)/l``, each clipped on its own to
   ``v_max`` and ``omega_max`` (``set_velocities``), then **each wheel clipped
   on its own** to ``max_wheel_speed`` (the simulator's ``_threshold``),
   which changes the direction of motion and breaks the certificate's
   guarantee.

Where it must differ from the Robotarium's code, because this library's
scenes are not its arena:

- Distances: ``D = R_i + R_j`` with ``R = body_radius + l`` for a robot (the
  published ``safety_radius + projection_distance`` with safety_radius =
  2 body_radius + l, so that the points' distance keeps the bodies apart),
  ``R = r_o`` for a circle obstacle (its centre is the agent) and ``R = 0``
  for a wall point.
- Walls (the Robotarium has only its rectangular boundary): for each robot and
  each wall segment within ``[safety] sensing_range``, the segment's point
  closest to p_i is one more obstacle agent, paired with that robot only.
  Rows between two obstacle agents (which could move only obstacles) are left
  out.
- ``v_max = wheel_radius * max_wheel_speed``, ``omega_max = v_max / half_axle``.
- A QP that cvxopt cannot solve (no ``x``) stops the run (``solver_failure``);
  the Robotarium would raise. A QP that ends without ``optimal`` (50
  iterations) is used as it is, as the Robotarium does, and counted
  (``qp_not_optimal`` in the run's facts).

Examples
--------
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["graph"]["edges"] = [["leader", "r1"], ["leader", "r2"]]
>>> doc["control"] = {"rate": 20.0}
>>> doc["obstacles"] = []
>>> doc["robots"][1]["pose"] = [1.0, 3.0, 1.0]
>>> for r in doc["robots"]:
...     r.update(max_wheel_speed=8.0, body_radius=0.3)
>>> bc = BarrierCertificate(parse_scenario(doc, source="s"))
>>> bc.max_speed.tolist(), round(float(bc.radius[0]), 4)
([2.0, 2.0], 0.4414)
"""

import numpy as np

from blocks.robot import lookahead_inputs, lookahead_point, wheels_for
from blocks.safety import segment_closest
from graphs.builder import wall_segments

from ..engines.barriers import WallIndex
from ..faults import Cause
from ..refusal import require
from .consensus import default_look_ahead
from .loop import ControllerFault, slots

__all__ = ["BarrierCertificate", "BARRIER_GAIN", "CVXOPT_OPTIONS", "GOAL_SPEED_SHARE"]

#: The Robotarium's ``barrier_gain`` (h in m^2, h^3 in the row).
BARRIER_GAIN = 100.0
#: The Robotarium's cvxopt settings (it sets them globally; here per call).
CVXOPT_OPTIONS = {"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50}
#: Its goal controller's speed limit over the robot's top speed: 0.15 / 0.2 m/s.
GOAL_SPEED_SHARE = 0.75


class BarrierCertificate:
    """The ``barrier_certificate`` controller (see the module docstring).

    Raises
    ------
    formation.refusal.MissingExtra
        Without ``cvxopt`` (the ``[baselines]`` extra).
    """

    name = "barrier_certificate"

    def __init__(self, scenario, look_ahead=None):
        self.cvxopt = require("cvxopt", "baselines", "the barrier_certificate controller")
        require("cvxopt.solvers", "baselines", "the barrier_certificate controller")
        self.scenario = scenario
        self.offsets = scenario.offset_set() if scenario.changing_offsets else None
        robots = scenario.robots
        self.names = tuple(r.name for r in robots)
        self.l = np.array([default_look_ahead(r.omega1) if look_ahead is None
                           else float(look_ahead) for r in robots])
        self.r = np.array([r.wheel_radius for r in robots], dtype=float)
        self.b = np.array([r.half_axle for r in robots], dtype=float)
        self.w_max = np.array([r.max_wheel_speed for r in robots], dtype=float)
        self.max_speed = self.r * self.w_max
        self.max_turn = self.max_speed / self.b
        self.radius = np.array([r.body_radius for r in robots], dtype=float) + self.l
        self.k1 = float(scenario.k1)
        self.centers = np.array([o.center for o in scenario.obstacles], dtype=float).reshape(-1, 2)
        self.r_o = np.array([o.inner_radius for o in scenario.obstacles], dtype=float)
        self.walls = WallIndex(wall_segments(scenario))
        self.reach = float(scenario.safety.sensing_range)
        self.steps = self.not_optimal = 0
        self.iterations = 0

    def start(self, x, y, theta):
        """The Robotarium checks nothing at the start."""

    def goal_velocity(self, px, py, gx, gy):
        """Step 1: ``k1 (g - p)``, its magnitude limited to ``0.75 v_max``."""
        ux, uy = self.k1 * (gx - px), self.k1 * (gy - py)
        return _limit(ux, uy, GOAL_SPEED_SHARE * self.max_speed)

    def certificate(self, ux, uy, px, py):
        """Steps 2-4: the published QP; returns the robots' filtered velocities."""
        N = ux.size
        if N == 1:  # the published early return: obstacles unchecked
            return ux, uy
        ux, uy = _limit(ux, uy, self.max_speed)  # thresholding before the QP
        ax, ay, R = [px], [py], [self.radius]
        owner = [np.full(N, -1)]  # -1: paired with every robot; i: with robot i only
        if len(self.centers):
            ax.append(self.centers[:, 0])
            ay.append(self.centers[:, 1])
            R.append(self.r_o)
            owner.append(np.full(len(self.centers), -1))
        if len(self.walls):
            i, k, _ = self.walls.near(px, py, np.full(N, self.reach))
            seg = self.walls.segments[k]
            qx, qy = segment_closest(px[i], py[i], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3])
            ax.append(qx)
            ay.append(qy)
            R.append(np.zeros(i.size))
            owner.append(i)
        ax, ay, R, owner = (np.concatenate(v) for v in (ax, ay, R, owner))
        M = ax.size
        ii, jj = np.triu_indices(M, 1)
        robot_i, robot_j = ii < N, jj < N
        keep = (robot_i & robot_j) | (robot_i & ~robot_j & ((owner[jj] < 0) | (owner[jj] == ii)))
        ii, jj = ii[keep], jj[keep]
        ex, ey = ax[ii] - ax[jj], ay[ii] - ay[jj]
        h = ex * ex + ey * ey - (R[ii] + R[jj]) ** 2
        rows = np.arange(ii.size)
        A = np.zeros((ii.size, 2 * M))
        A[rows, 2 * ii], A[rows, 2 * ii + 1] = -2.0 * ex, -2.0 * ey
        A[rows, 2 * jj], A[rows, 2 * jj + 1] = 2.0 * ex, 2.0 * ey
        b = BARRIER_GAIN * h ** 3
        u_nom = np.zeros(2 * M)
        u_nom[0:2 * N:2], u_nom[1:2 * N:2] = ux, uy
        cv = self.cvxopt
        sol = cv.solvers.qp(cv.matrix(2.0 * np.eye(2 * M)), cv.matrix(-2.0 * u_nom), cv.matrix(A),
                            cv.matrix(b), options=dict(CVXOPT_OPTIONS))
        self.steps += 1
        self.iterations += int(sol.get("iterations") or 0)
        if sol["x"] is None:
            raise ControllerFault(None, Cause.SOLVER_FAILURE,
                                  f"barrier_certificate: cvxopt returned no solution "
                                  f"({sol['status']}) for {N} robots and {M - N} obstacle points")
        self.not_optimal += sol["status"] != "optimal"
        u = np.array(sol["x"]).reshape(-1)
        return u[0:2 * N:2], u[1:2 * N:2]

    def unicycle_commands(self, ux, uy, theta):
        """Step 5: ``(w_r, w_l)`` for the points' velocities: v and omega clipped each on its
        own (``set_velocities``), then each wheel on its own (``_threshold``)."""
        v, omega = lookahead_inputs(ux, uy, theta, self.l)
        v = np.clip(v, -self.max_speed, self.max_speed)
        omega = np.clip(omega, -self.max_turn, self.max_turn)
        wr, wl = wheels_for(v, omega, self.r, self.b)
        return np.clip(wr, -self.w_max, self.w_max), np.clip(wl, -self.w_max, self.w_max)

    def step(self, t, x, y, theta, ref):
        px, py = lookahead_point(x, y, theta, self.l)
        gx, gy = slots(self.scenario, ref[0], ref[1], t, self.offsets)  # q_i(t) if it changes
        ux, uy = self.certificate(*self.goal_velocity(px, py, gx, gy), px, py)
        return self.unicycle_commands(ux, uy, theta)

    def facts(self):
        return {"look_ahead": self.l.tolist(), "barrier_gain": BARRIER_GAIN,
                "cvxopt_options": {k: v for k, v in CVXOPT_OPTIONS.items()
                                   if k != "show_progress"},
                "qp_solves": self.steps, "qp_not_optimal": self.not_optimal,
                "qp_iterations_mean": self.iterations / self.steps if self.steps else 0.0}


def _limit(ux, uy, top):
    """Scale each (ux, uy) whose norm is above ``top`` down to it."""
    norm = np.hypot(ux, uy)
    c = np.where(norm > top, top / np.where(norm > 0, norm, 1.0), 1.0)
    return c * ux, c * uy
