"""Sampled-data control with a zero-order hold: the fused engine at a control rate.

At each sample ``t_k = k T`` (docs/departures.md §14) the controller reads
the pose through its sensor (the true pose plus :func:`blocks.sensor.noise_table`
noise), its neighbours' m_j as sent ``delay_samples`` samples earlier
(the first message before that), and evaluates the law of
:mod:`blocks.controller` once. The wheel speeds are held over the period:

    pose+  = exact_arc(pose, w_r, w_l, T)         (blocks.robot, exact under the hold)
    zeta+  = zeta + T zeta_dot                     (exact under the hold)
    a_hat+ = a_hat + T a_hat_dot,  d_hat+ = d_hat + T d_hat_dot   (forward Euler)

The equations are the blocks' own functions; :class:`SampledFormation`
composes them once in :func:`controller_sample`, which runs on one robot's
floats (a few robots: a numpy call costs more than the arithmetic in it) or
on arrays over all robots. The block diagram of
:func:`graphs.builder.build_formation` for a sampled scenario is the same
loop as discrete-time python-control blocks; ``tests/test_formation/test_sampled.py``
checks that both give the same trajectory to 1e-9.

Examples
--------
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["control"] = {"rate": 50.0}
>>> sf = build_sampled(scenario=parse_scenario(doc, source="50 Hz"))
>>> sf.period, sf.engine, sf.sampled
(0.02, 'fused', True)
"""

import collections
import time

import numpy as np

from blocks.controller import consensus_error, control_law, reported_signals
from blocks.estimator import STATES as ESTIMATOR_STATES
from blocks.numerics import ARRAYS, FLOATS
from blocks.obstacle_field import exchanged_point, field_sums
from blocks.robot import exact_arc
from blocks.sensor import NoiseTable
from blocks.transformer import transformed_pose, transverse_function
from graphs.builder import ROBOT_OUTPUTS, controller_gains

from .barriers import array_filter
from .compiled import SampleKernel, compiled_or_none
from .fused import build_fused

__all__ = ["SampledFormation", "Link", "build_sampled", "controller_sample", "SAMPLE_SIGNALS"]

#: What :func:`controller_sample` returns per robot, in order.
SAMPLE_SIGNALS = ("m_x", "m_y", "w_r", "w_l", "zeta_dot", "a_hat_dot_x", "a_hat_dot_y",
                  "d_hat_dot_x", "d_hat_dot_y", "e_x", "e_y", "fault", "det_IJ", "det_Q",
                  "scale", "cbf_active", "speed", "speed_nom", "z_x", "z_y", "sx", "sy",
                  "theta_bar", "Ex", "Ey", "inside")
# where the state's rates and the fault code sit in SAMPLE_SIGNALS
_W_R, _W_L, _ZETA_DOT, _FAULT = (SAMPLE_SIGNALS.index(s) for s in ("w_r", "w_l", "zeta_dot",
                                                                     "fault"))
_ESTIMATE_RATES = tuple(SAMPLE_SIGNALS.index(s.replace("_hat_", "_hat_dot_"))
                        for s in ESTIMATOR_STATES)  # a_hat_dot_x, ..., d_hat_dot_y


def controller_front(x, y, theta, zeta, w1, w2, g, obstacles, xp):
    """The transformer (3), (5) and the field (7)-(8) at the measured pose: m and the pieces."""
    h1, h2, h3, dh1, dh2, dh3 = transverse_function(zeta, w1, w2, xp)
    sx, sy, tb = transformed_pose(x, y, theta, h1, h2, h3, xp)
    Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(sx, sy, obstacles)
    mx, my = exchanged_point(sx, sy, g.qx, g.qy, Ex, Ey)
    return mx, my, (theta, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside), (sx, sy, Ex, Ey)


def controller_sample(front, z_x, z_y, ref, est, g, estimated_heading, xp, safety=None):
    """The law (13), (15) at one sample from :func:`controller_front` and z; see SAMPLE_SIGNALS."""
    mx, my, (th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside), (sx, sy, Ex, Ey) = front
    law = control_law(th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my, z_x, z_y,
                      ref, est, g, estimated_heading, xp, safety=safety)
    return (mx, my) + tuple(law) + (z_x, z_y, sx, sy, tb, Ex, Ey, inside)


class Link:
    """The communication of a sampled loop: what the neighbours hear at each sample.

    With ``delay`` samples of delay a robot hears at sample k what was sent at
    sample k - delay, and before that the first message, sent at sample 0
    (docs/departures.md §14; the block version is :func:`blocks.delay.make_delay`).
    Without delay nothing is stored and :meth:`heard` is None: this sample's.

    Examples
    --------
    >>> link = Link(2)
    >>> for k in range(4):
    ...     print(k, link.heard(k), end="; ")
    ...     link.send(k, f"m{k}")
    0 None; 1 m0; 2 m0; 3 m1;
    """

    def __init__(self, delay):
        self.delay = int(delay)
        self._sent = collections.deque(maxlen=max(1, self.delay))  # m of samples k-d .. k-1
        self._first = None  # m of sample 0: what is heard before sample d

    def heard(self, k):
        """What arrives at sample k, or None (no delay, or sample 0: this sample's own)."""
        if self.delay and k:
            return self._sent[0] if k >= self.delay else self._first
        return None

    def hear(self, k, own):
        """What arrives at sample k: :meth:`heard`, or ``own`` (this sample's message) for None."""
        heard = self.heard(k)
        return own if heard is None else heard

    def send(self, k, m):
        """Sample k's message."""
        if self.delay:
            self._first = m if k == 0 else self._first
            self._sent.append(m)


class SampledFormation:
    """The closed loop of a sampled scenario, stepped sample by sample.

    Build one with :func:`build_sampled`. ``run(n)`` returns the true state
    at samples 0..n and every robot's :data:`SAMPLE_SIGNALS` at samples
    0..n-1 (what was held over each period).

    One sample of the controller is :meth:`controller_step` (the pose read
    through the sensor, the neighbours' data through a :class:`Link`, the
    law); :meth:`advance_controller` moves the controller's own states
    (zeta, a_hat, d_hat) over the period and :meth:`advance` the robots
    too, by the exact arc. ``run`` is those three in a loop; another plant
    (:mod:`formation.irsim`) calls the same two controller methods and moves
    the robots itself.
    """

    engine = "fused"
    sampled = True

    def __init__(self, fused, scenario):
        ctl = scenario.control
        self.fused = fused
        self.formation = fused.formation
        self.period = float(ctl.period)
        self.delay = int(ctl.delay_samples)
        self.state_labels, self.output_labels = fused.state_labels, fused.output_labels
        self.nstates, self.noutputs, self.name = fused.nstates, fused.noutputs, fused.name
        self.x0 = fused.x0
        topo = fused.formation.topology
        robots = [scenario.robot(r) for r in topo.followers]
        self.gains = [controller_gains(scenario, spec, fused.formation.P[spec.name],
                                       topo.mu[k]) for k, spec in enumerate(robots)]
        from blocks.controller import ControllerGains

        self._G = ControllerGains.stack(self.gains)
        self._w1, self._w2 = fused._w1, fused._w2
        self._est_heading = fused._est_heading
        self.obstacles = fused.obstacles
        self.LU = fused.LU
        self._diag = fused.LU.diagonal()
        self._diag_list = self._diag.tolist()
        LU = fused.LU.tocsr()
        self._rows = [tuple(zip(LU.indices[LU.indptr[i]:LU.indptr[i + 1]].tolist(),
                                LU.data[LU.indptr[i]:LU.indptr[i + 1]].tolist()))
                      for i in range(fused.n)]
        self.n = fused.n
        self._geo = fused._geo  # the CBF (docs/departures.md §16), or None
        #: Wall seconds spent in the safety filter since the last :meth:`run` began.
        self.cbf_seconds = 0.0
        self.floats = fused.kernel in ("scalar", "compiled") and self._geo is None
        self.kernel = fused.kernel
        self.noise_table = NoiseTable(scenario.noise.seed, scenario.noise.pose_std, fused.n)
        self._idx = fused._idx
        self._est = fused._est
        self.reference = fused.reference
        ix = {k: v.tolist() for k, v in self._idx.items()}
        est_of = [None] * self.n
        for p, k in enumerate(self._est.tolist()):
            est_of[k] = [ix[s_][p] for s_ in ESTIMATOR_STATES]
        self._float_robots = list(zip(range(self.n), self.gains, self._w1.tolist(),
                                      self._w2.tolist(), ix["x"], ix["y"], ix["theta"], ix["zeta"],
                                      est_of))
        #: One sample compiled (:class:`formation.engines.compiled.SampleKernel`), or None.
        self.sample_kernel = None
        if self.floats and fused.kernel == "compiled":
            limit = fused._sample_kernel_limit  # None: asked for by name
            self.sample_kernel = compiled_or_none(lambda: SampleKernel(self, max_lines=limit),
                                                  auto=limit is not None)
            if self.sample_kernel is None:
                self.kernel = fused.kernel = "scalar"

    def noise(self, n_samples):
        """The pose noise of samples 0..n_samples-1, (n_samples, robots, 3)."""
        return self.noise_table.rows(n_samples)

    # ------------------------------------------------------------------ one sample

    def _consensus(self, mx, my, hx, hy, sr_x, sr_y, xp):
        """z with the neighbours' m as heard (hx, hy) and the robot's own m now (§14).

        ``(L + U)(heard - s_r) + diag(L + U)(m - heard)``: row i is
        ``mu_i (m_i - s_r) + sum_j a_ij (m_i - heard_j)``.
        """
        if xp is not ARRAYS:  # lists over robots: floats, or traced (blocks.trace)
            zx, zy = consensus_error(hx, hy, sr_x, sr_y, self._rows)
            for i, dii in enumerate(self._diag_list):
                zx[i] += dii * (mx[i] - hx[i])
                zy[i] += dii * (my[i] - hy[i])
            return zx, zy
        zx, zy = consensus_error(hx, hy, sr_x, sr_y, self.LU)
        return zx + self._diag * (mx - hx), zy + self._diag * (my - hy)

    def sample(self, t, X, noise_k, heard):
        """The controller at sample time t, on arrays over robots: ``(signals, sent)``.

        ``X`` is the true state (nstates,), ``noise_k`` (robots, 3), ``heard``
        the neighbours' (m_x, m_y, s_bar_x, s_bar_y) as received, or None (no
        delay: this sample's). ``signals`` is a (len(SAMPLE_SIGNALS), robots)
        array, ``sent`` what this sample sends. (A few robots without the
        CBF run on floats instead, in :meth:`_run_floats`.)
        """
        ref = self.reference(t)
        ix = self._idx
        pose = np.stack([X[ix["x"]], X[ix["y"]], X[ix["theta"]]], axis=1) + noise_k
        zeta = X[ix["zeta"]]
        est_full = None
        if self._est.size:
            est_full = np.zeros((4, self.n))
            for r, s in enumerate(ESTIMATOR_STATES):
                est_full[r, self._est] = X[ix[s]]
        with np.errstate(all="ignore"):
            front = controller_front(pose[:, 0], pose[:, 1], pose[:, 2], zeta, self._w1,
                                     self._w2, self._G, self.obstacles, ARRAYS)
            mx, my = front[0], front[1]
            sx, sy = front[3][0], front[3][1]
            hx, hy, hsx, hsy = (mx, my, sx, sy) if heard is None else heard
            zx, zy = self._consensus(mx, my, hx, hy, ref[0], ref[1], ARRAYS)
            est = None if est_full is None else tuple(est_full)
            safety = (None if self._geo is None else
                      self._timed(array_filter(self._geo, sx, sy, hsx, hsy)))  # s_bar_j heard like m_j
            out = controller_sample(front, zx, zy, ref, est, self._G, self._est_heading, ARRAYS,
                                    safety)
        sig = np.array([np.broadcast_to(np.asarray(v, dtype=float), (self.n,)) for v in out])
        return sig, (mx, my, sx, sy)

    def _timed(self, safe):
        """The filter hook, its wall time added to :attr:`cbf_seconds`."""
        def timed(nu_x, nu_y):
            t0 = time.perf_counter()
            out = safe(nu_x, nu_y)
            self.cbf_seconds += time.perf_counter() - t0
            return out
        return timed

    def controller_step(self, k, X, link):
        """The controller at sample k: its signals, (len(SAMPLE_SIGNALS), robots).

        ``X`` is the loop's state (nstates,): the robots' true poses (from
        whatever plant moves them) and the controller's own states. The pose
        is read with sample k's noise, the neighbours' data through ``link``
        (a :class:`Link`; this sample's message is sent on it). The same
        kernel as :meth:`run` evaluates it: robot by robot on floats or on
        arrays over robots.
        """
        if self.floats:
            return np.array(self._sample_floats(k, np.asarray(X, float).tolist(),
                                                self.noise_table[k].tolist(),
                                                link)[1], dtype=float).T
        sig, m = self.sample(k * self.period, X, self.noise_table[k], link.heard(k))
        link.send(k, m)
        return sig

    def advance_controller(self, X, sig, T):
        """X with the controller's states (zeta, a_hat, d_hat) moved T seconds past a
        sample whose held signals are ``sig``; the poses are left as they are."""
        ix = self._idx
        out = X.copy()
        out[ix["zeta"]] = X[ix["zeta"]] + T * sig[_ZETA_DOT]
        if self._est.size:
            for s, j in zip(ESTIMATOR_STATES, _ESTIMATE_RATES):
                out[ix[s]] = X[ix[s]] + T * sig[j][self._est]
        return out

    def advance(self, X, sig, T):
        """The true state T seconds after a sample whose held signals are ``sig``:
        the robots along the exact arcs of the held wheel speeds."""
        ix = self._idx
        wr, wl = sig[_W_R], sig[_W_L]
        out = self.advance_controller(X, sig, T)
        G = self._G
        x, y, th = exact_arc(X[ix["x"]], X[ix["y"]], X[ix["theta"]], wr, wl, G.r, G.b, T, ARRAYS)
        out[ix["x"]], out[ix["y"]], out[ix["theta"]] = x, y, th
        return out

    def outputs_at_samples(self, ts, X, sig, refs=None):
        """The closed loop's outputs at samples ``ts`` (K,), from the true states ``X``
        (nstates, K) and the signals ``sig`` (len(SAMPLE_SIGNALS), robots, K); ``refs``
        the reference's signals at ``ts`` if already computed."""
        get = {name: sig[k] for k, name in enumerate(SAMPLE_SIGNALS)}
        rep = reported_signals(*(get[k] for k in ("fault", "z_x", "z_y", "m_x", "m_y", "e_x",
                                                   "e_y", "det_IJ", "det_Q")))
        get.update(zip(("z_x", "z_y", "m_x", "m_y", "e_x", "e_y", "fault", "det_IJ", "det_Q"), rep))
        ix = self._idx
        get.update(x=X[ix["x"]], y=X[ix["y"]], theta=X[ix["theta"]], zeta=X[ix["zeta"]])
        Y = np.empty((self.noutputs, len(ts)))
        rows = self.fused._out_rows
        for name in ROBOT_OUTPUTS:
            Y[rows[name]] = get[name]
        for s_ in ESTIMATOR_STATES:
            Y[rows[s_]] = X[ix[s_]]
        refs = [self.reference(t) for t in ts] if refs is None else refs
        Y[rows["ref"]] = np.array(refs).T.reshape(-1, len(ts))
        return Y

    def _sample_floats(self, k, x, nk, link, xp=FLOATS, ref=None):
        """:meth:`controller_step` on Python floats: ``(ref, signals)``, one tuple per robot.

        ``x`` is the state as a list, ``nk`` sample k's noise as lists. With
        ``xp=TRACE`` the same on traced values (:mod:`formation.engines.compiled`);
        ``ref`` is then the traced reference.
        """
        ref = self.reference(k * self.period) if ref is None else ref
        robots = self._float_robots
        fronts = [controller_front(x[ox] + nk[i][0], x[oy] + nk[i][1], x[ot] + nk[i][2],
                                   x[oz], a, b, g, self.obstacles, xp)
                  for i, g, a, b, ox, oy, ot, oz, _ in robots]
        mx = [f[0] for f in fronts]
        my = [f[1] for f in fronts]
        hx, hy = link.hear(k, (mx, my))
        zx, zy = self._consensus(mx, my, hx, hy, ref[0], ref[1], xp)
        link.send(k, (mx, my))
        return ref, [controller_sample(fronts[i], zx[i], zy[i], ref,
                                       None if (e is None or g.pinned) else [x[j] for j in e], g,
                                       self._est_heading, xp)
                     for i, g, a, b, ox, oy, ot, oz, e in robots]

    def _advance_floats(self, x, out, T, xp=FLOATS):
        """The state list ``x`` one period T after a sample whose signals are ``out``
        (:meth:`_sample_floats`): the exact arcs, zeta and the estimates (§14)."""
        x = list(x)
        for (i, g, a, b, ox, oy, ot, oz, e), o in zip(self._float_robots, out):
            x[ox], x[oy], x[ot] = exact_arc(x[ox], x[oy], x[ot], o[_W_R], o[_W_L], g.r, g.b, T,
                                            xp)
            x[oz] = x[oz] + T * o[_ZETA_DOT]
            if e is not None:
                for j, js in zip(e, _ESTIMATE_RATES):
                    x[j] = x[j] + T * o[js]
        return x

    def _run_floats(self, n_samples, X0, stop_on_fault):
        """:meth:`run` robot by robot on Python floats (a few robots, no CBF)."""
        noise = self.noise(n_samples).tolist()
        T = self.period
        x = list(X0)
        states, sigs, refs, fault = [list(x)], [], [], None
        link = Link(self.delay)
        advance = self._advance_floats
        for k in range(n_samples):
            ref, out = self._sample_floats(k, x, noise[k], link)
            refs.append(ref)
            sigs.append(out)
            if any(o[_FAULT] for o in out):
                fault = k if fault is None else fault  # the first
                if stop_on_fault:
                    break
            x = advance(x, out, T)
            states.append(x)
        X = np.array(states, dtype=float).T
        if not sigs:
            return X, np.zeros((self.noutputs, 0)), fault
        S = np.array(sigs, dtype=float).transpose(2, 1, 0)  # (signals, robots, samples)
        K = S.shape[2]
        return X, self.outputs_at_samples(np.arange(K) * T, X[:, :K], S, refs), fault

    def _run_compiled(self, n_samples, X0, stop_on_fault):
        """:meth:`_run_floats` through :attr:`sample_kernel`: the same samples, compiled."""
        kern = self.sample_kernel
        noise = self.noise(n_samples).reshape(n_samples, -1)
        T, n, ns, nsig = self.period, self.n, self.nstates, kern.nsig
        X = np.empty((ns, n_samples + 1))
        X[:, 0] = X0
        S = np.empty((n_samples, n * nsig))
        refs, fault, link = [], None, Link(self.delay)
        faults = np.arange(n) * nsig + _FAULT
        x, k = X[:, 0], 0
        for k in range(n_samples):
            ref = self.reference(k * T)
            refs.append(ref)
            out = kern(x, noise[k], ref, link.heard(k))
            S[k] = out[:n * nsig]
            link.send(k, out[n * nsig + ns:].copy())
            if out[faults].any():
                fault = k if fault is None else fault  # the first
                if stop_on_fault:
                    break
            x = X[:, k + 1] = out[n * nsig:n * nsig + ns]
        K = len(refs)
        X = X[:, :K + 1 if fault is None or not stop_on_fault else K]
        if not K:
            return X, np.zeros((self.noutputs, 0)), fault
        Sig = S[:K].reshape(K, n, nsig).transpose(2, 1, 0)  # (signals, robots, samples)
        return X, self.outputs_at_samples(np.arange(K) * T, X[:, :K], Sig, refs), fault

    def run(self, n_samples, X0=None, stop_on_fault=True):
        """Samples 0..n_samples-1: ``(X, Y, fault_index)``.

        ``X`` has shape (nstates, k + 1): the true state at samples 0..k;
        ``Y`` (noutputs, k) the outputs at samples 0..k-1 (the wheel speeds
        are what each sample held); ``fault_index`` the first sample with a
        fault code, or None (with ``stop_on_fault`` the run ends there: its
        outputs are kept and the state after it is not computed).
        """
        X = np.array(self.x0 if X0 is None else X0, dtype=float)
        self.cbf_seconds = 0.0
        if self.sample_kernel is not None:
            return self._run_compiled(n_samples, X, stop_on_fault)
        if self.floats:
            return self._run_floats(n_samples, X.tolist(), stop_on_fault)
        self.noise(n_samples)  # the table drawn once for the run
        T = self.period
        states, sigs, fault = [X], [], None
        link = Link(self.delay)
        for k in range(n_samples):
            sig = self.controller_step(k, X, link)
            sigs.append(sig)
            if sig[_FAULT].any():
                fault = k if fault is None else fault  # the first
                if stop_on_fault:
                    break
            X = self.advance(X, sig, T)
            states.append(X)
        X = np.column_stack(states)
        if not sigs:
            return X, np.zeros((self.noutputs, 0)), fault
        S = np.stack(sigs, axis=2)
        K = S.shape[2]
        return X, self.outputs_at_samples(np.arange(K) * T, X[:, :K], S), fault


def build_sampled(graph=None, scenario=None, *, obstacles=True, P=None, kernel="auto"):
    """The sampled loop of a scenario with ``[control] rate`` (engine ``"fused"``).

    ``kernel`` as for :func:`formation.engines.fused.build_fused`: ``"scalar"``
    evaluates each sample on floats robot by robot, ``"numpy"`` on arrays.
    """
    fz = build_fused(graph, scenario, obstacles=obstacles, P=P, kernel=kernel)
    sc = fz.formation.scenario
    if sc.control.rate is None:
        raise ValueError("build_sampled needs a scenario with [control] rate")
    return SampledFormation(fz, sc)
