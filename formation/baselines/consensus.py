"""The library's consensus law (13) on the look-ahead point, for the nid and orca baselines.

A unicycle's look-ahead point ``p = s + l (cos theta, sin theta)``
(:func:`blocks.robot.lookahead_point`) is fully actuated: (v, omega) set its
velocity directly (:func:`blocks.robot.lookahead_inputs`). So the law of
(13) applies to it as it does to the transformed point s_bar, without the
transverse function: robot i exchanges ``m_i = p_i + q_i``
(:func:`blocks.obstacle_field.exchanged_point` with no field), its consensus
error is ``z = (L + U)(m - 1 s_r)`` (:func:`blocks.controller.consensus_error`)
and the rate asked of p_i is ``Omega0 = -k1 P_i z_i + s_r_dot``
(:func:`blocks.controller.nominal_rate`). Every robot must be pinned (it
knows s_r): the baselines have no estimator (15).

``l`` defaults to ``sqrt(2) omega1``: the bound on |s - s_bar| of the
transverse law (§16), so the barriers of ``nid`` keep the same margins as
those of ``transverse``.

Examples
--------
>>> import math
>>> from formation.baselines.loop import reference_at
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["graph"]["edges"] = [["leader", "r1"], ["leader", "r2"]]
>>> sc = parse_scenario(doc, source="both pinned")
>>> law = LookAheadLaw(sc)
>>> law.look_ahead.round(6).tolist()
[0.141421, 0.141421]
>>> x, y, th = (np.array([r.pose[k] for r in sc.robots]) for k in range(3))
>>> px, py, ox, oy = law.nominal(x, y, th, reference_at(sc)(0.0))
>>> bool(np.isclose(px[0], 1.0 + 0.1 * math.sqrt(2) * math.cos(1.0)))
True
"""

import math
import warnings

import numpy as np

from blocks.controller import (ControllerGains, consensus_error, known_rate, nominal_rate,
                               wheel_scaling)
from blocks.obstacle_field import exchanged_point
from blocks.robot import lookahead_inputs, lookahead_point, wheels_for
from graphs.builder import controller_gains
from graphs.lemma1 import Lemma1Warning, lemma1_report
from graphs.topology import topology

from .loop import BaselineRefused

__all__ = ["LookAheadLaw", "default_look_ahead"]


def default_look_ahead(omega1):
    """``l = sqrt(2) omega1``: the transverse law's margin |s - s_bar| <= sqrt(2) omega1 (§16)."""
    return math.sqrt(2.0) * omega1


class LookAheadLaw:
    """(13)'s consensus on each robot's look-ahead point, and the way back to the wheels.

    Parameters
    ----------
    scenario : graphs.scenario.Scenario
        Its graph (every robot pinned), gains k1, Lemma 1's P, offsets and wheels.
    look_ahead : float, optional
        l (m) for every robot; default :func:`default_look_ahead` of each robot's omega1.

    Raises
    ------
    BaselineRefused
        A robot that is not pinned (it would need the estimator (15)).
    """

    def __init__(self, scenario, look_ahead=None):
        names = [r.name for r in scenario.robots]
        topo = topology(scenario.graph(), scenario.leader)
        loose = [n for n in names if not topo.pinned[topo.index[n]]]
        if loose:
            raise BaselineRefused(f"robot {loose[0]} is not pinned (it does not hear the "
                                  "leader): only the transverse law estimates the reference (15)")
        with warnings.catch_warnings():  # the report's own warning: P falls back, as it should
            warnings.simplefilter("ignore", Lemma1Warning)
            report = lemma1_report(topo, which=scenario.P)
        P = np.asarray(report.P_used, dtype=float)
        P = np.diag(P) if P.ndim == 2 else P
        order = [topo.index[n] for n in names]  # the topology's rows, in scenario order
        self.LU = topo.M_sparse[order][:, order]
        self.gains = ControllerGains.stack([
            controller_gains(scenario, spec, P[topo.index[spec.name]], topo.mu[topo.index[spec.name]])
            for spec in scenario.robots])
        self.look_ahead = np.array([default_look_ahead(r.omega1) if look_ahead is None
                                    else float(look_ahead) for r in scenario.robots])
        self.robots = tuple(names)
        #: q_i(t), q_dot_i(t) where some offset changes (docs/departures.md §21), else None.
        self.offsets = scenario.offset_set() if scenario.changing_offsets else None

    def points(self, x, y, theta):
        """The look-ahead points ``(px, py)`` of the poses (arrays over robots)."""
        return lookahead_point(x, y, theta, self.look_ahead)

    def nominal(self, x, y, theta, ref, t=0.0):
        """``(px, py, nu_x, nu_y)``: the points and the rate (13) asks of them at time t.

        With constant offsets nu = Omega0 of (13). Where an offset changes (§21)
        m_i = p_i + q_i(t) and dm_i/dt = nu_i + q_dot_i, so asking dm_i/dt =
        Omega0 gives nu_i = Omega0 - w with w = q_dot_i
        (:func:`blocks.controller.known_rate`), as the transverse law does.
        """
        px, py = self.points(x, y, theta)
        g = self.gains
        qx, qy, w = g.qx, g.qy, None
        if self.offsets is not None:
            qx, qy, qdx, qdy = self.offsets.at(t)
            w = known_rate((qdx, qdy))
        mx, my = exchanged_point(px, py, qx, qy, 0.0, 0.0)
        zx, zy = consensus_error(mx, my, ref[0], ref[1], self.LU)
        ox, oy = nominal_rate(zx, zy, ref[2], ref[3], g.k1P)  # pinned: ff = s_r_dot
        if w is not None:
            ox, oy = ox - w[0], oy - w[1]
        return px, py, ox, oy

    def wheels(self, nu_x, nu_y, theta):
        """``(w_r, w_l, c)``: wheel speeds that move the points at ``c nu``, where c <= 1
        scales them to the wheel limits (§13): nu is shortened along its own
        direction, no wheel is clipped."""
        g = self.gains
        v, omega = lookahead_inputs(nu_x, nu_y, theta, self.look_ahead)
        wr, wl = wheels_for(v, omega, g.r, g.b)
        c = wheel_scaling(wr, wl, np.zeros_like(wr), g.w_max, math.inf)
        return c * wr, c * wl, c
