"""Sampled-data control with a zero-order hold: the fused engine at a control rate.

At each sample ``t_k = k T`` (docs/departures.md §14) the controller reads
the pose through its sensor (the true pose plus :func:`blocks.sensor.noise_table`
noise), its neighbours' m_j as sent ``delay_samples`` samples earlier
(the first message before that), and evaluates the law of
:mod:`blocks.controller` once. The wheel speeds are held over the period:

    pose+  = exact_arc(pose, w_r, w_l, T)         (blocks.robot, exact under the hold)
    zeta+  = zeta + T zeta_dot                     (blocks.transformer.zeta_after_hold)
    a_hat+ = a_hat + T a_hat_dot,  d_hat+ = d_hat + T d_hat_dot
                                                   (blocks.estimator.estimate_after_hold)

The equations are the blocks' own functions, composed once in
:mod:`formation.engines.sample_step`: robot by robot on floats (a few
robots: a numpy call costs more than the arithmetic in it) or on arrays over
all robots. The block diagram of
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
import threading
import time
import weakref

import numpy as np

from blocks.controller import FaultCode, delayed_consensus_error, known_rate, reported_signals
from blocks.estimator import STATES as ESTIMATOR_STATES, estimate_after_hold
from blocks.network import Radio, held_consensus_error, radio_edges
from blocks.numerics import ARRAYS
from blocks.obstacle_field import field_drift
from blocks.robot import exact_arc
from blocks.sensor import NoiseTable
from blocks.transformer import zeta_after_hold
from graphs.builder import ROBOT_OUTPUTS

from .barriers import applied_broken, array_filter
from .compiled import compiled_or_none, sample_kernel
from .fused import _keeping, build_fused
from .layout import REFERENCE_SIZE
from .sample_step import (ESTIMATE_RATES, FAULT, SAMPLE_SIGNALS, W_L, W_R, ZETA_DOT, RadioLink,
                          advance_floats, controller_front, controller_sample, sample_floats)

__all__ = ["SampledFormation", "Link", "build_sampled", "controller_sample", "SAMPLE_SIGNALS",
           "run_many", "iter_many", "RUN_MANY_BYTES"]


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

    def receive(self, k, hx, hy, x, layout, *more):
        """Each edge's m (and ``more``: s_bar) as received: None, a perfect radio (what is
        heard is received; :class:`formation.engines.sample_step.RadioLink` is the lossy one)."""
        return None

    def kernel_inputs(self, k, x, layout):
        """The compiled kernel's radio inputs: None, no radio."""
        return None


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
        #: The state layout and per-robot constants (the fused engine's
        #: :class:`formation.engines.layout.FormationLayout`).
        self.layout = lay = fused.layout
        self.formation = fused.formation
        self.period = float(ctl.period)
        self.delay = int(ctl.delay_samples)
        self.state_labels, self.output_labels = fused.state_labels, fused.output_labels
        self.nstates, self.noutputs, self.name = fused.nstates, fused.noutputs, fused.name
        self.x0 = fused.x0
        self.gains = fused.gains
        self.obstacles = lay.obstacles
        self.LU = lay.LU
        self._diag = lay.LU.diagonal()
        self.n = lay.n
        #: Wall seconds spent in the safety filter since the last :meth:`run` began.
        self.cbf_seconds = 0.0
        #: Per robot, the samples since the last :meth:`run` began whose held nu broke a
        #: barrier row (moving obstacles, §19: :func:`blocks.barriers.barrier_broken`).
        self.barrier_violations = np.zeros(lay.n, dtype=int)
        self.floats = fused.kernel in ("scalar", "compiled") and lay.geometry is None
        self.kernel = fused.kernel
        self.noise_table = NoiseTable(scenario.noise.seed, scenario.noise.pose_std, lay.n)
        self.reference = fused.reference
        #: The lossy radio of ``[network]`` (:class:`blocks.network.Radio`, §23), or None.
        self.radio = (Radio(radio_edges(lay.lu_rows), scenario.network)
                      if scenario.network.present else None)
        self._radio_links = weakref.WeakKeyDictionary()  # a plain Link -> its RadioLink
        #: One sample compiled (:class:`formation.engines.compiled.SampleKernel`), or None.
        self.sample_kernel = None
        if self.floats and fused.kernel == "compiled":
            limit = fused.max_kernel_lines  # None: asked for by name, any length
            self.sample_kernel = compiled_or_none(  # one kept for the structure, if any
                lambda: sample_kernel(lay, self.period, max_lines=limit,
                                      radio=self.radio is not None),
                auto=fused.requested_kernel == "auto")
            if self.sample_kernel is None:
                self.kernel = "scalar"  # this loop's own choice; the fused engine keeps its own

    def new_link(self):
        """What the neighbours hear in a new run: a :class:`Link` of ``delay`` samples, behind
        the radio where the scenario has one (:class:`formation.engines.sample_step.RadioLink`)."""
        link = Link(self.delay)
        return link if self.radio is None else RadioLink(link, self.radio)

    def noise(self, n_samples):
        """The pose noise of samples 0..n_samples-1, (n_samples, robots, 3)."""
        return self.noise_table.rows(n_samples)

    # ------------------------------------------------------------------ one sample

    def sample(self, t, X, noise_k, heard, link=None, k=0):
        """The controller at sample time t, on arrays over robots: ``(signals, sent)``.

        ``X`` is the true state (nstates,), ``noise_k`` (robots, 3), ``heard``
        the neighbours' (m_x, m_y, s_bar_x, s_bar_y) as received, or None (no
        delay: this sample's); ``link`` (at sample ``k``) says what each edge
        received where a radio may lose packets. ``signals`` is a (len(SAMPLE_SIGNALS), robots)
        array, ``sent`` what this sample sends. (A few robots without the
        CBF run on floats instead, in :meth:`_run_floats`.)
        """
        ref = self.reference(t)
        lay = self.layout
        ix, est_rows, geo = lay.index, lay.estimating, lay.geometry
        pose = np.stack([X[ix["x"]], X[ix["y"]], X[ix["theta"]]], axis=1) + noise_k
        zeta = X[ix["zeta"]]
        est_full = None
        if est_rows.size:
            est_full = np.zeros((4, self.n))
            for r, s in enumerate(ESTIMATOR_STATES):
                est_full[r, est_rows] = X[ix[s]]
        obs, drift = lay.obstacles, None
        if lay.moving is not None:  # §18-§19: the obstacles where they are at the sample time
            obs = obs.at(t)
            geo = None if geo is None else geo.at(lay.moving.at(t))
        q = qd = None
        if lay.offsets is not None:  # §21: q_i and q_dot_i at the sample time
            qx, qy, qdx, qdy = lay.offsets.at(t)
            q, qd = (qx, qy), (qdx, qdy)
        with np.errstate(all="ignore"):
            front = controller_front(pose[:, 0], pose[:, 1], pose[:, 2], zeta, lay.omega1,
                                     lay.omega2, lay.gains, obs, ARRAYS, q)
            if obs.velocities is not None:
                drift = field_drift(front[3][0], front[3][1], obs)
            drift = known_rate(qd, drift)
            mx, my = front[0], front[1]
            sx, sy = front[3][0], front[3][1]
            hx, hy, hsx, hsy = (mx, my, sx, sy) if heard is None else heard
            zx, zy = delayed_consensus_error(mx, my, hx, hy, ref[0], ref[1], lay.LU, self._diag)
            # §23: the packet of edge i <- j carries m_j and, for the filter, s_bar_j
            more = () if geo is None else (hsx, hsy)
            rec = None if link is None else link.receive(k, hx, hy, X, lay, *more)
            received = None  # each edge's s_bar as received, for the filter's pair rows
            if rec is not None:
                rd = self.radio
                zx, zy = held_consensus_error(zx, zy, hx, hy, rec[0], rec[1],
                                              (rd.recv, rd.send, rd.lu))
                if more:
                    received = (rd.recv, rd.send, rec[2], rec[3])
            est = None if est_full is None else tuple(est_full)
            applied = {}  # §19: the filter's rows and the nu it returns, for the check
            safety = (None if geo is None else  # s_bar_j heard like m_j, received on its edge
                      self._timed(array_filter(geo, sx, sy, hsx, hsy, received, keep=applied)))
            if safety is not None and lay.moving is not None:  # §19: keep nu to check the rows
                safety = _keeping(safety, applied)
            out = controller_sample(front, zx, zy, ref, est, lay.gains, lay.estimated_heading,
                                    ARRAYS, safety, drift)
            if "nu" in applied:  # the held nu (scaled, §13) against every row it could break
                scale = out[SAMPLE_SIGNALS.index("scale")]
                nux, nuy = scale * applied["nu"][0], scale * applied["nu"][1]
                # the filter's own rows: no second query (barriers.applied_broken)
                broken = (np.asarray(out[FAULT]) == FaultCode.OK) & applied_broken(
                    geo, applied, sx, sy, hsx, hsy, nux, nuy)
                self.barrier_violations = self.barrier_violations + broken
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
        arrays over robots. With a radio, a plain :class:`Link` (another
        plant's, :mod:`formation.irsim`) is put behind it, once per link.
        """
        link = self._behind_radio(link)
        if self.floats:
            return np.array(sample_floats(self.layout, k, np.asarray(X, float).tolist(),
                                          self.noise_table[k].tolist(),
                                          self.fused.time_inputs(k * self.period), link),
                            dtype=float).T
        sig, m = self.sample(k * self.period, X, self.noise_table[k], link.heard(k), link, k)
        link.send(k, m)
        return sig

    def exchanged(self, k, X):
        """What every robot sends its neighbours at sample k: ``(m_x, m_y, s_bar_x, s_bar_y)``,
        arrays over robots, from the state ``X`` read through the sensor.

        One :meth:`sample` with this sample's own data (nothing is sent on
        any link). A controller that runs one robot
        (:mod:`formation.live`'s distributed node) sends its own entries
        before it hears its neighbours', then calls :meth:`controller_step`.
        """
        return self.sample(k * self.period, np.asarray(X, dtype=float), self.noise_table[k],
                           None)[1]

    def _behind_radio(self, link):
        """``link`` behind :attr:`radio`: a :class:`Link` gets one RadioLink for its life."""
        if self.radio is None or isinstance(link, RadioLink):
            return link
        wrapped = self._radio_links.get(link)
        if wrapped is None:
            wrapped = self._radio_links[link] = RadioLink(link, self.radio)
        return wrapped

    def advance_controller(self, X, sig, T):
        """X with the controller's states (zeta, a_hat, d_hat) moved T seconds past a
        sample whose held signals are ``sig``; the poses are left as they are."""
        ix, est_rows = self.layout.index, self.layout.estimating
        out = X.copy()
        out[ix["zeta"]] = zeta_after_hold(X[ix["zeta"]], sig[ZETA_DOT], T)
        if est_rows.size:
            for s, j in zip(ESTIMATOR_STATES, ESTIMATE_RATES):
                out[ix[s]] = estimate_after_hold(X[ix[s]], sig[j][est_rows], T)
        return out

    def advance(self, X, sig, T):
        """The true state T seconds after a sample whose held signals are ``sig``:
        the robots along the exact arcs of the held wheel speeds."""
        ix = self.layout.index
        wr, wl = sig[W_R], sig[W_L]
        out = self.advance_controller(X, sig, T)
        G = self.layout.gains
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
        ix = self.layout.index
        get.update(x=X[ix["x"]], y=X[ix["y"]], theta=X[ix["theta"]], zeta=X[ix["zeta"]])
        Y = np.empty((self.noutputs, len(ts)))
        rows = self.layout.output_rows
        for name in ROBOT_OUTPUTS:
            Y[rows[name]] = get[name]
        for s_ in ESTIMATOR_STATES:
            Y[rows[s_]] = X[ix[s_]]
        refs = [self.reference(t) for t in ts] if refs is None else refs
        Y[rows["ref"]] = np.array(refs).T.reshape(-1, len(ts))
        return Y

    def _run_floats(self, n_samples, X0, stop_on_fault):
        """:meth:`run` robot by robot on Python floats (a few robots, no CBF)."""
        noise = self.noise(n_samples).tolist()
        T = self.period
        x = list(X0)
        states, sigs, refs, fault = [list(x)], [], [], None
        link = self.new_link()
        lay = self.layout
        for k in range(n_samples):
            refs.append(self.reference(k * T))
            out = sample_floats(lay, k, x, noise[k], self.fused.time_inputs(k * T), link)
            sigs.append(out)
            if any(o[FAULT] for o in out):
                fault = k if fault is None else fault  # the first
                if stop_on_fault:
                    break
            x = advance_floats(lay, x, out, T)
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
        refs, fault, link = [], None, self.new_link()
        lay = self.layout
        faults = np.arange(n) * nsig + FAULT
        x, k = X[:, 0], 0
        for k in range(n_samples):
            refs.append(self.reference(k * T))
            out = kern(x, noise[k], self.fused.time_inputs(k * T), link.heard(k),
                       link.kernel_inputs(k, x, lay))
            S[k] = out[:n * nsig]
            link.send(k, out[n * nsig + ns:n * nsig + ns + 2 * n].copy())
            if self.radio is not None:
                link.kernel_received(out[n * nsig + ns + 2 * n:])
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

    def replay_violations(self, X, n_samples):
        """Per robot, how many of samples 0..n_samples-1 of the states ``X`` (nstates,
        >= n_samples columns, the true state at each sample) hold a nu that breaks a barrier
        row (§19), as :meth:`run` counts them in :attr:`barrier_violations`.

        Each sample is evaluated again on arrays (:meth:`sample`: the sensor's noise of
        that sample, the neighbours' data through a new link, the filter, the check), so
        another engine's sampled run (the blocks engine's) is judged by the same rows.
        Zeros without moving obstacles or without the CBF. :attr:`barrier_violations`
        and :attr:`cbf_seconds` are left as they were.
        """
        X = np.asarray(X, dtype=float)
        kept = self.barrier_violations, self.cbf_seconds
        self.barrier_violations = np.zeros(self.n, dtype=int)
        try:
            if self.layout.moving is not None and self.layout.geometry is not None:
                noise = self.noise(n_samples)
                link = self.new_link()
                for k in range(n_samples):
                    _sig, m = self.sample(k * self.period, X[:, k], noise[k], link.heard(k),
                                          link, k)
                    link.send(k, m)
            return self.barrier_violations
        finally:
            self.barrier_violations, self.cbf_seconds = kept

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
        self.barrier_violations = np.zeros(self.n, dtype=int)
        if self.sample_kernel is not None:
            return self._run_compiled(n_samples, X, stop_on_fault)
        if self.floats:
            return self._run_floats(n_samples, X.tolist(), stop_on_fault)
        self.noise(n_samples)  # the table drawn once for the run
        T = self.period
        states, sigs, fault = [X], [], None
        link = self.new_link()
        for k in range(n_samples):
            sig = self.controller_step(k, X, link)
            sigs.append(sig)
            if sig[FAULT].any():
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


#: :func:`run_many` runs at most this many bytes of states and signals in one compiled call.
RUN_MANY_BYTES = 32 << 20
_REFS = collections.OrderedDict()  # (reference, period, samples) -> the reference's table
_REFS_LOCK = threading.Lock()


def _time_key(loop):
    """What a loop's time inputs u(t) at its samples depend on: its reference, its period, and
    with time signals its obstacles as the scenario gives them (moving obstacles) and the
    robots' offsets and reshapes (offsets that change, §21), robot by robot in the layout's
    order."""
    sc = loop.formation.scenario
    ref = sc.reference
    lay = loop.layout
    moving = repr(sc.obstacles) if lay.time_size else None
    offsets = None
    if lay.offsets is not None:
        offsets = (tuple((r, repr(sc.robot(r).offset)) for r in lay.names), repr(sc.reshapes))
    return (ref.rho_text, tuple(ref.a), tuple(ref.d), ref.heading, loop.period, moving, offsets)


def _time_table(loop, n_samples):
    """``loop.fused.time_inputs(k T)`` for k < n_samples, as an array (n_samples, len(u)),
    kept for the next loop with the same :func:`_time_key` (the values of the
    sample-by-sample run: the reference's 12 signals first)."""
    key = (_time_key(loop), n_samples)
    with _REFS_LOCK:
        table = _REFS.get(key)
    if table is None:
        T = loop.period
        table = np.array([loop.fused.time_inputs(k * T) for k in range(n_samples)], dtype=float)
        table = table.reshape(n_samples, -1)
        table.setflags(write=False)
        with _REFS_LOCK:
            _REFS[key] = table
            while len(_REFS) > 4:
                _REFS.popitem(last=False)
    return table


def run_many(loops, n_samples, X0s=None, stop_on_fault=True):
    """:meth:`SampledFormation.run` of several loops: ``[(X, Y, fault_index), ...]``, the same
    numbers, with the loops of one compiled kernel run together in one compiled loop.

    The list of :func:`iter_many`'s results, in the order of ``loops``.
    """
    out = [None] * len(loops)
    for i, got, _ in iter_many(loops, n_samples, X0s, stop_on_fault):
        out[i] = got
    return out


def iter_many(loops, n_samples, X0s=None, stop_on_fault=True):
    """:meth:`SampledFormation.run` of several loops, as ``(index, (X, Y, fault_index),
    seconds)`` in the order they are done: the same numbers, the loops of one compiled kernel
    together. ``seconds`` is the run's share of the wall time of the loop it ran in (its
    own time when it ran alone), its outputs' included.

    Loops whose sample kernels share their code (:func:`formation.engines.compiled.sample_kernel`),
    with the same period, delay and time inputs (the reference; moving obstacles' paths;
    offsets that change),
    and no radio, run through
    :meth:`formation.engines.compiled.SampleKernel.run_many`: one compiled call
    for up to :data:`RUN_MANY_BYTES` of states and signals, sample by sample,
    each run stopped at its own first fault; the others run by
    :meth:`SampledFormation.run`. Each result is made as it is yielded, so that
    a caller who judges it and lets it go holds one run's outputs at a time.

    Parameters
    ----------
    loops : sequence of SampledFormation
    n_samples : int
    X0s : sequence of arrays, optional
        Each loop's initial state (default its ``x0``).
    stop_on_fault : bool
    """
    loops = list(loops)
    X0s = [lp.x0 if X0s is None or X0s[i] is None else X0s[i] for i, lp in enumerate(loops)]
    groups = {}
    for i, lp in enumerate(loops):
        kern = lp.sample_kernel
        if kern is None or lp.radio is not None or n_samples < 1:
            t0 = time.perf_counter()
            got = lp.run(n_samples, X0s[i], stop_on_fault)
            yield i, got, time.perf_counter() - t0
            continue
        key = (id(kern.fn), kern.structure, lp.delay, _time_key(lp))
        groups.setdefault(key, []).append(i)
    for members in groups.values():
        first = loops[members[0]]
        kern, n, ns, nsig = first.sample_kernel, first.n, first.nstates, first.sample_kernel.nsig
        refs = _time_table(first, n_samples)  # u(t): the reference's 12 signals first
        per_run = 8 * (n_samples + 1) * (ns + n * nsig + 3 * n)  # X, S and the noise
        chunk = max(1, RUN_MANY_BYTES // per_run)
        for at in range(0, len(members), chunk):
            part = members[at:at + chunk]
            for i in part:
                loops[i].cbf_seconds = 0.0
                loops[i].barrier_violations = np.zeros(n, dtype=int)
            t0 = time.perf_counter()
            X, S, info = kern.run_many(
                np.stack([loops[i].sample_kernel.inp for i in part]),
                np.stack([np.asarray(X0s[i], dtype=float) for i in part]),
                np.stack([loops[i].noise(n_samples).reshape(n_samples, -1) for i in part]),
                refs, first.delay, stop_on_fault)
            share = (time.perf_counter() - t0) / len(part)
            for r, i in enumerate(part):
                t1 = time.perf_counter()
                kf, K = int(info[r, 0]), int(info[r, 1])
                fault = None if kf < 0 else kf
                keep = K + 1 if fault is None or not stop_on_fault else K
                Xr = X[r, :, :keep].copy()  # its own: the chunk's arrays go with the chunk
                if not K:
                    yield i, (Xr, np.zeros((loops[i].noutputs, 0)), fault), share
                    continue
                # (signals, robots, samples); each row contiguous, as outputs_at_samples reads it
                Sig = S[r, :, :K].reshape(n, nsig, K).transpose(1, 0, 2)
                Y = loops[i].outputs_at_samples(np.arange(K) * loops[i].period, Xr[:, :K], Sig,
                                                refs[:K, :REFERENCE_SIZE])
                yield i, (Xr, Y, fault), share + time.perf_counter() - t1
            del X, S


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
