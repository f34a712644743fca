"""The sampled-data baseline: the closed loop at a control rate, as a plain per-robot loop.

This is ``benchmarks/baseline_numpy.py`` for a scenario with ``[control]
rate``: what one would write without python-control, one robot at a time,
each equation as it reads in docs/departures.md (2-vectors and 2x2 matrices
as small numpy arrays, ``np.linalg.solve`` for Q^-1 and (I - J_E)^-1, a loop
over the obstacles), stepped sample by sample instead of handed to a solver.

It is written from docs/departures.md §13-§15, independently of ``blocks/``
and ``formation/`` (it shares only the scenario reader, the topology and the
Lemma 1 P of ``graphs/``), so that ``tests/test_formation/test_sampled.py`` reproducing the
fused sampled loop and the discrete-time block diagram with it is an
independent check as well as an honest benchmark.

At sample k, t_k = k T with T = 1 / rate (docs/departures.md §14):

- every robot reads its pose plus the noise of sample k
  (``default_rng(seed).standard_normal((samples, robots, 3)) * pose_std``)
  and its own zeta (exactly: it is the controller's state);
- it sends m_i = s_bar_i + q_i - E_i (from the measured pose) and hears its
  neighbours' m_j as sent at sample k - delay_samples (before that, the
  message of sample 0);
- z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - m_j,heard);
- the law (13) with the adaptive law (15) (or its normalized form §15:
  gamma / (1 + |rho|^2)) gives w_r, w_l, zeta_dot;
- c = min(1, w_max / max(|w_r|, |w_l|), zeta_step rate / |zeta_dot|)
  scales w_r, w_l and zeta_dot together (§13);
- over [t_k, t_k + T) the wheel speeds are held: the pose moves along the
  exact arc, zeta+ = zeta + T zeta_dot, a_hat+ = a_hat + T a_hat_dot,
  d_hat+ = d_hat + T d_hat_dot.

A robot whose law cannot be evaluated (s_bar inside an inner radius, the
field's fold det(I - J_E) <= 1e-6, |det Q| <= 1e-12, a non-finite value)
stops the run at that sample; the fault names the sample, the robot and
the cause.
"""

import math
import time
from dataclasses import dataclass

import numpy as np

from graphs.lemma1 import lemma1_report
from graphs.topology import topology

from benchmarks.baseline_numpy import front  # the baselines' own (3), (5), (7)-(8), not blocks/

__all__ = ["PlainSampledLoop", "SampledRun", "run_plain_sampled", "CAUSES"]

#: Fault causes, in the order they are checked (docs/departures.md §10, §3).
CAUSES = ("non-finite", "collision", "fold", "singular Q")
FOLD_TOL = 1e-6
Q_TOL = 1e-12


def _sinc(u):
    """sin(u)/u, with its series for tiny |u|."""
    if abs(u) < 1e-4:
        return 1.0 - u * u / 6.0
    return math.sin(u) / u


def arc(pose, w_r, w_l, r, b, T):
    """The pose after T seconds at constant wheel speeds (docs/departures.md §14).

    theta+ = theta + omega T and
    s+ = s + v T sinc(omega T / 2) (cos, sin)(theta + omega T / 2).

    >>> [round(v, 12) for v in arc((0.0, 0.0, 0.0), 4.0, 4.0, 0.25, 0.75, 2.0)]
    [2.0, 0.0, 0.0]
    """
    x, y, theta = pose
    v = r * (w_r + w_l) / 2
    omega = r * (w_r - w_l) / (2 * b)
    half = omega * T / 2
    step = v * T * _sinc(half)
    return (x + step * math.cos(theta + half), y + step * math.sin(theta + half),
            theta + omega * T)


@dataclass
class SampledRun:
    """What :meth:`PlainSampledLoop.run` returns.

    ``X`` (nstates, k + 1): the true state at samples 0..k; ``t`` their times;
    the per-robot arrays (robots, k) hold what each sample 0..k-1 commanded
    (``w_r``, ``w_l``, ``zeta_dot`` after scaling, ``scale`` the factor c,
    ``m`` of shape (robots, k, 2) what it sent). ``fault`` is None or
    ``(sample, robot, cause)``; the run then ends at that sample (its state
    is X's last column).
    """

    X: np.ndarray
    t: np.ndarray
    w_r: np.ndarray
    w_l: np.ndarray
    zeta_dot: np.ndarray
    scale: np.ndarray
    m: np.ndarray
    fault: tuple | None
    state_labels: list


class PlainSampledLoop:
    """The sampled closed loop of a scenario with ``[control] rate``, one robot at a time.

    The state vector has the fused engine's layout (per robot: x, y, theta,
    zeta, then a_hat, d_hat if it estimates), named in ``state_labels``.
    """

    def __init__(self, scenario, graph=None, P=None):
        sc = scenario
        ctl = sc.control
        if ctl.rate is None:
            raise ValueError("the sampled baseline needs a scenario with [control] rate")
        self.T = 1.0 / ctl.rate
        self.delay = int(ctl.delay_samples)
        self.zeta_dot_max = math.inf if ctl.zeta_step is None else ctl.zeta_step / self.T
        self.normalized = ctl.adaptation == "normalized"
        self.seed, self.pose_std = sc.noise.seed, np.array(sc.noise.pose_std, dtype=float)
        G = sc.graph() if graph is None else graph
        topo = topology(G, sc.leader)
        P_used = np.asarray(lemma1_report(topo, which=P or sc.P).P_used, dtype=float)
        if P_used.ndim == 2:
            P_used = np.diag(P_used)
        self.k1, self.k2 = sc.k1, sc.k2
        self.rho, self.a, self.d = sc.reference.rho, np.array(sc.reference.a), np.array(sc.reference.d)
        field_on = getattr(sc.safety, "avoidance", "field") in ("field", "field+cbf")
        self.obstacles = [(np.array(o.center), o.inner_radius, o.outer_radius, o.strength)
                          for o in (sc.obstacles if field_on else ())]
        self.robots, self.state_labels = [], []
        x0 = []
        for name in topo.followers:
            spec = sc.robot(name)
            i = topo.index[name]
            rb = dict(
                name=name, offset=len(x0), w1=spec.omega1, w2=spec.omega2,
                r=spec.wheel_radius, b=spec.half_axle, q=np.array(spec.offset),
                gamma=spec.gamma, mu=float(topo.mu[i]), P=float(P_used[i]),
                w_max=float(spec.max_wheel_speed),
                neighbours=[(topo.index[j], float(w)) for j, w in topo.neighbors[name]],
            )
            rb["pinned"] = rb["mu"] > 0
            x0 += [*spec.pose, spec.zeta]
            self.state_labels += [f"robot_{name}_x", f"robot_{name}_y", f"robot_{name}_theta",
                                  f"transformer_{name}_zeta"]
            if not rb["pinned"]:
                x0 += [*spec.a_hat, *spec.d_hat]
                self.state_labels += [f"estimator_{name}_{s}" for s in
                                      ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")]
            self.robots.append(rb)
        self.names = [rb["name"] for rb in self.robots]
        self.x0 = np.array(x0, dtype=float)

    def noise(self, n_samples):
        """Pose noise (n_samples, robots, 3): standard normals of default_rng(seed) times pose_std."""
        rng = np.random.default_rng(self.seed)
        return rng.standard_normal((n_samples, len(self.robots), 3)) * self.pose_std

    # ------------------------------------------------------------------ one sample

    def _reference(self, t):
        rho = np.array([self.rho[0](t), self.rho[1](t)], dtype=float)
        rho_d = np.array([self.rho[0].d1(t), self.rho[1].d1(t)], dtype=float)
        rho_dd = np.array([self.rho[0].d2(t), self.rho[1].d2(t)], dtype=float)
        v_r = self.a * rho_d
        acc_r = self.a * rho_dd
        speed2 = v_r @ v_r
        theta_r = math.atan2(v_r[1], v_r[0])
        theta_r_dot = (v_r[0] * acc_r[1] - v_r[1] * acc_r[0]) / speed2 if speed2 > 0 else 0.0
        return self.a * rho + self.d, v_r, theta_r, theta_r_dot, rho, rho_d

    def _law(self, rb, pt, z, ref, est):
        """(13) and (15) for one robot: (w_r, w_l, zeta_dot, a_hat_dot, d_hat_dot, c, cause)."""
        s_r, v_r, theta_r, theta_r_dot, rho, rho_d = ref
        zero = np.zeros(2)
        if rb["pinned"]:
            ff, a_hat_dot, d_hat_dot = v_r, zero, zero
            e = pt["m"] - s_r
        else:
            a_hat, d_hat = est
            gain = rb["gamma"] / (1.0 + rho @ rho) if self.normalized else rb["gamma"]
            a_hat_dot = -gain * rho * z
            d_hat_dot = -gain * z
            ff = rho_d * a_hat + rho * a_hat_dot + d_hat_dot
            e = pt["m"] - (rho * a_hat + d_hat)
        W = -self.k2 * math.remainder(pt["theta_bar"] - theta_r, 2 * math.pi) + theta_r_dot
        omega0 = -self.k1 * rb["P"] * z + ff
        IJ = np.eye(2) - pt["J"]
        R = pt["R"]
        Q = np.column_stack([[math.cos(pt["theta"]), math.sin(pt["theta"])], R @ pt["dh12"]])
        det_ij, det_q = np.linalg.det(IJ), np.linalg.det(Q)
        stop = (0.0, 0.0, 0.0, zero, zero, 1.0)
        if not np.all(np.isfinite(np.concatenate([omega0, e, [W, det_ij, det_q]]))):
            return (*stop, "non-finite")
        if pt["inside"]:
            return (*stop, "collision")
        if det_ij <= FOLD_TOL:
            return (*stop, "fold")
        if abs(det_q) <= Q_TOL:
            return (*stop, "singular Q")
        s_bar_dot = np.linalg.solve(IJ, omega0)  # (I - J_E) s_bar_dot = Omega0, §10
        dR = np.array([[-R[1, 0], -R[0, 0]], [R[0, 0], -R[1, 0]]])
        v, zeta_dot = np.linalg.solve(Q, s_bar_dot - dR @ pt["h12"] * W)
        u1 = v / rb["r"]
        u2 = rb["b"] / rb["r"] * (W + pt["dh3"] * zeta_dot)
        w_r, w_l = u1 + u2, u1 - u2
        if not all(math.isfinite(val) for val in (w_r, w_l, zeta_dot)):
            return (*stop, "non-finite")
        # §13-§14: one factor for both wheels and zeta_dot
        c = 1.0
        peak = max(abs(w_r), abs(w_l))
        if peak > rb["w_max"]:
            c = rb["w_max"] / peak
        if abs(zeta_dot) > self.zeta_dot_max:
            c = min(c, self.zeta_dot_max / abs(zeta_dot))
        return c * w_r, c * w_l, c * zeta_dot, a_hat_dot, d_hat_dot, c, None

    # ------------------------------------------------------------------ the run

    def run(self, n_samples, X0=None):
        """Samples 0..n_samples-1 (stopping at the first fault): a :class:`SampledRun`.

        ``X0`` (``state_labels`` order) replaces the scenario's initial state;
        the first message, heard before sample ``delay_samples``, is then the
        one sent from it at sample 0.
        """
        T, d = self.T, self.delay
        N = len(self.robots)
        noise = self.noise(n_samples)
        x = (self.x0 if X0 is None else np.asarray(X0, dtype=float)).copy()
        states = [x.copy()]
        cmd = np.zeros((4, N, n_samples))  # w_r, w_l, zeta_dot, scale
        sent = np.zeros((N, n_samples, 2))
        fault = None
        k_done = 0
        for k in range(n_samples):
            t = k * T
            ref = self._reference(t)
            pts = []
            for i, rb in enumerate(self.robots):
                o = rb["offset"]
                pose = x[o:o + 3] + noise[k, i]
                pts.append(front(rb, *pose, x[o + 3], self.obstacles))
            for i, pt in enumerate(pts):
                sent[i, k] = pt["m"]
            k_heard = k if d == 0 else max(k - d, 0)
            new = x.copy()
            for i, (rb, pt) in enumerate(zip(self.robots, pts)):
                o = rb["offset"]
                m = pt["m"]
                z = rb["mu"] * (m - ref[0])
                for j, w in rb["neighbours"]:
                    z = z + w * (m - sent[j, k_heard])
                est = None if rb["pinned"] else (x[o + 4:o + 6], x[o + 6:o + 8])
                w_r, w_l, zeta_dot, a_hat_dot, d_hat_dot, c, cause = self._law(rb, pt, z, ref, est)
                if cause is not None and fault is None:
                    fault = (k, rb["name"], cause)
                cmd[:4, i, k] = w_r, w_l, zeta_dot, c
                new[o:o + 3] = arc(x[o:o + 3], w_r, w_l, rb["r"], rb["b"], T)
                new[o + 3] = x[o + 3] + T * zeta_dot
                if not rb["pinned"]:
                    new[o + 4:o + 6] = x[o + 4:o + 6] + T * a_hat_dot
                    new[o + 6:o + 8] = x[o + 6:o + 8] + T * d_hat_dot
            k_done = k + 1
            if fault is not None:
                break
            x = new
            states.append(x.copy())
        X = np.column_stack(states)
        return SampledRun(X=X, t=np.arange(X.shape[1]) * T, w_r=cmd[0, :, :k_done],
                          w_l=cmd[1, :, :k_done], zeta_dot=cmd[2, :, :k_done],
                          scale=cmd[3, :, :k_done], m=sent[:, :k_done], fault=fault,
                          state_labels=list(self.state_labels))


def run_plain_sampled(scenario, n_samples, graph=None, P=None):
    """The true states at samples 0..n_samples (fewer after a fault): ``(X, wall_seconds)``.

    ``X`` has shape (nstates, n_samples + 1) in :attr:`PlainSampledLoop.state_labels`
    order; ``wall_seconds`` is the time of the loop alone.

    Examples
    --------
    >>> from graphs.scenario import default_scenario, parse_scenario
    >>> doc = default_scenario().to_document()
    >>> doc["control"] = {"rate": 50.0}
    >>> X, wall = run_plain_sampled(parse_scenario(doc, source="50 Hz"), 10)
    >>> X.shape, wall > 0
    ((12, 11), True)
    """
    loop = PlainSampledLoop(scenario, graph=graph, P=P)
    t0 = time.perf_counter()
    out = loop.run(n_samples)
    wall = time.perf_counter() - t0
    return out.X, wall
