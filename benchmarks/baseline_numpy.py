"""The benchmark baseline: the closed loop as a plain per-robot numpy loop.

This is what one would write without python-control and without
vectorising: a right-hand side that walks over the robots one at a time,
writes each equation as it reads in docs/departures.md (2-vectors and 2x2 matrices
as small numpy arrays, ``np.linalg.solve`` for Q^-1 and (I - J_E)^-1, a loop
over the obstacles), and hands it to ``scipy.integrate.solve_ivp`` with
LSODA and the scenario's tolerances. No Jacobian is supplied, so LSODA
builds its own by finite differences (one evaluation per state).

It is written from the equations, independently of ``blocks/`` (it shares
only the scenario, the graph and the Lemma 1 P), so that reproducing the
block diagram's trajectory (``tests/test_formation/test_fused.py``) is an independent check
as well as an honest comparison.

Per robot i (docs/departures.md §1-§7, §10):

    h = transverse function (3),  theta_bar = theta - h3,
    s_bar = s + R(theta_bar) h12                                   (5)
    E, J_E = sum over obstacles of E_n n, E_n' n n^T + E_n/L (I - n n^T)
    m_i = s_bar_i + q_i - E_i
    z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - m_j)
    ff  = s_r_dot (pinned) or rho_dot*a_hat + rho*a_hat_dot + d_hat_dot
    W   = -k2 wrap(theta_bar - theta_r) + theta_r_dot
    s_bar_dot = (I - J_E)^-1 (-k1 P_i z_i + ff)
    [v, zeta_dot] = Q^-1 (s_bar_dot - dR/dtheta_bar h12 W),  Q = [(cos th, sin th), R dh12]
    w_r, w_l = u1 + u2, u1 - u2  with u1 = v/r, u2 = (b/r)(W + dh3 zeta_dot)
"""

import math
import time

import numpy as np
import scipy.integrate

from graphs.lemma1 import lemma1_report
from graphs.scenario import default_scenario
from graphs.topology import topology

__all__ = ["PlainLoop", "run_plain", "sinc_cosc"]


def sinc_cosc(u):
    """sin(u)/u, (1-cos u)/u and their derivatives, with series near u = 0."""
    if abs(u) < 1e-3:
        u2 = u * u
        return (1 - u2 / 6 + u2 * u2 / 120, -u / 3 + u * u2 / 30,
                u / 2 - u * u2 / 24 + u * u2 * u2 / 720, 0.5 - u2 / 8 + u2 * u2 / 144)
    s, c = math.sin(u), math.cos(u)
    return s / u, (u * c - s) / u**2, (1 - c) / u, (u * s - (1 - c)) / u**2


def front(rb, x, y, theta, zeta, obstacles):
    """The transverse function (3), the transformed point (5) and the field (7)-(8) of one robot.

    ``rb`` holds the robot's ``w1``, ``w2`` (omega1, omega2) and offset ``q``;
    ``obstacles`` is a list of (centre, r_o, R_o, strength). Returns a dict with
    the transformed point's pieces, J_E, m = s_bar + q - E and ``inside``: True
    if s_bar lies within an inner radius (that obstacle then adds nothing).
    """
    h3 = rb["w2"] * math.cos(zeta)
    dh3 = -rb["w2"] * math.sin(zeta)
    S, dS, C, dC = sinc_cosc(h3)
    amp, damp = rb["w1"] * math.sin(zeta), rb["w1"] * math.cos(zeta)
    h12 = np.array([amp * S, amp * C])
    dh12 = np.array([damp * S + amp * dS * dh3, damp * C + amp * dC * dh3])
    theta_bar = theta - h3
    c, sn = math.cos(theta_bar), math.sin(theta_bar)
    R = np.array([[c, -sn], [sn, c]])
    s_bar = np.array([x, y]) + R @ h12
    E = np.zeros(2)
    J = np.zeros((2, 2))
    inside = False
    for centre, r_in, r_out, strength in obstacles:
        dvec = s_bar - centre
        L = math.hypot(dvec[0], dvec[1])
        if L <= r_in:
            inside = True
            continue
        if L < r_out:
            expo = strength * (L - r_in) / (L - r_out)
            B = math.exp(expo)
            one_minus_B = -math.expm1(expo)
            En = B / one_minus_B
            dEn = En / one_minus_B * strength * (r_in - r_out) / (L - r_out) ** 2
            n = dvec / L
            nn = np.outer(n, n)
            E += En * n
            J += dEn * nn + En / L * (np.eye(2) - nn)
    return dict(theta=theta, theta_bar=theta_bar, R=R, h12=h12, dh12=dh12, dh3=dh3,
                J=J, inside=inside, m=s_bar + rb["q"] - E)


class PlainLoop:
    """The closed loop of a scenario as ``rhs(t, x)``, one robot at a time.

    The state vector has the block diagram's layout (per robot: x, y, theta,
    zeta, then a_hat, d_hat if it estimates), so results compare directly.
    """

    def __init__(self, graph=None, scenario=None, obstacles=True, P=None):
        sc = default_scenario() if scenario is None else scenario
        if not obstacles:
            sc = sc.without_obstacles()
        G = sc.graph() if graph is None else graph
        topo = topology(G, sc.leader)
        P_used = np.asarray(lemma1_report(topo, which=P or sc.P).P_used, dtype=float)
        self.k1, self.k2 = sc.k1, sc.k2
        self.rho, self.a, self.d = sc.reference.rho, np.array(sc.reference.a), np.array(sc.reference.d)
        self.obstacles = [(np.array(o.center), o.inner_radius, o.outer_radius, o.strength)
                          for o in sc.obstacles]
        self.robots = []
        x0 = []
        for name in topo.followers:
            spec = sc.robot(name)
            i = topo.index[name]
            rb = dict(
                name=name, offset=len(x0), w1=spec.omega1, w2=spec.omega2,
                r=spec.wheel_radius, b=spec.half_axle, q=np.array(spec.offset),
                gamma=spec.gamma, mu=float(topo.mu[i]), P=float(P_used[i]),
                neighbours=[(topo.index[j], w) for j, w in topo.neighbors[name]],
            )
            rb["pinned"] = rb["mu"] > 0
            x0 += [*spec.pose, spec.zeta]
            if not rb["pinned"]:
                x0 += [*spec.a_hat, *spec.d_hat]
            self.robots.append(rb)
        self.x0 = np.array(x0)
        self.nfev = 0

    def rhs(self, t, x):
        self.nfev += 1
        # reference (9) and heading (docs/departures.md §7)
        rho = np.array([self.rho[0](t), self.rho[1](t)])
        rho_d = np.array([self.rho[0].d1(t), self.rho[1].d1(t)])
        rho_dd = np.array([self.rho[0].d2(t), self.rho[1].d2(t)])
        s_r = self.a * rho + self.d
        v_r = self.a * rho_d
        acc_r = self.a * rho_dd
        theta_r = math.atan2(v_r[1], v_r[0])
        theta_r_dot = (v_r[0] * acc_r[1] - v_r[1] * acc_r[0]) / (v_r @ v_r)

        # first pass: transformed points, fields and the m_i the neighbours hear
        pts = []
        for rb in self.robots:
            o = rb["offset"]
            pt = front(rb, x[o], x[o + 1], x[o + 2], x[o + 3], self.obstacles)
            if pt["inside"]:
                raise RuntimeError(f"robot {rb['name']} collided at t = {t}")
            pts.append(pt)

        # second pass: the control law (13) and the state equations
        xdot = np.zeros_like(x)
        for rb, pt in zip(self.robots, pts):
            o = rb["offset"]
            m = pt["m"]
            z = rb["mu"] * (m - s_r)
            for j, w in rb["neighbours"]:
                z = z + w * (m - pts[j]["m"])
            if rb["pinned"]:
                ff = v_r
            else:
                a_hat, d_hat = x[o + 4:o + 6], x[o + 6:o + 8]
                a_hat_dot = -rb["gamma"] * rho * z
                d_hat_dot = -rb["gamma"] * z
                ff = rho_d * a_hat + rho * a_hat_dot + d_hat_dot
                xdot[o + 4:o + 6] = a_hat_dot
                xdot[o + 6:o + 8] = d_hat_dot
            err = pt["theta_bar"] - theta_r
            W = -self.k2 * math.remainder(err, 2 * math.pi) + theta_r_dot
            omega0 = -self.k1 * rb["P"] * z + ff
            s_bar_dot = np.linalg.solve(np.eye(2) - pt["J"], omega0)
            R = pt["R"]
            Q = np.column_stack([[math.cos(pt["theta"]), math.sin(pt["theta"])], R @ pt["dh12"]])
            dR = np.array([[-R[1, 0], -R[0, 0]], [R[0, 0], -R[1, 0]]])
            v, zeta_dot = np.linalg.solve(Q, s_bar_dot - dR @ pt["h12"] * W)
            u1 = v / rb["r"]
            u2 = rb["b"] / rb["r"] * (W + pt["dh3"] * zeta_dot)
            w_r, w_l = u1 + u2, u1 - u2
            speed = rb["r"] / 2 * (w_r + w_l)
            xdot[o] = speed * math.cos(pt["theta"])
            xdot[o + 1] = speed * math.sin(pt["theta"])
            xdot[o + 2] = rb["r"] / (2 * rb["b"]) * (w_r - w_l)
            xdot[o + 3] = zeta_dot
        return xdot


def run_plain(t_final=100.0, graph=None, scenario=None, obstacles=True, P=None, t_eval=None,
              method="LSODA", rtol=None, atol=None):
    """Integrate the plain loop with ``solve_ivp``; return ``(sol, nfev, wall_seconds)``.

    Examples
    --------
    >>> sol, nfev, wall = run_plain(1.0)
    >>> sol.status, sol.y.shape[0], nfev > 0
    (0, 12, True)
    """
    loop = PlainLoop(graph, scenario, obstacles=obstacles, P=P)
    sc = default_scenario() if scenario is None else scenario
    rtol = sc.simulation.rtol if rtol is None else rtol
    atol = sc.simulation.atol if atol is None else atol
    t0 = time.perf_counter()
    sol = scipy.integrate.solve_ivp(loop.rhs, (0.0, t_final), loop.x0, method=method,
                                    rtol=rtol, atol=atol, t_eval=t_eval)
    wall = time.perf_counter() - t0
    return sol, loop.nfev, wall
