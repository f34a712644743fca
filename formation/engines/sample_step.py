"""One sample of the sampled loop (docs/departures.md §14), as the blocks' functions compose it.

The sampled engine (:mod:`formation.engines.sampled`) runs these on arrays
over robots or robot by robot on floats; the compiled sample kernel
(:class:`formation.engines.compiled.SampleKernel`) records the float ones on
a :class:`formation.engines.layout.FormationLayout` whose numbers are traced.
No formula is written here:

    controller_front:  transverse_function -> transformed_pose -> field_sums -> exchanged_point
                       (and field_drift with moving obstacles, §18; known_rate of it and
                       the offsets' q_dot where they change, §21)
    z:                 delayed_consensus_error (the neighbours' m as heard), and with a
                       radio (§23) held_consensus_error (as received on each edge)
    controller_sample: control_law
    advance_floats:    exact_arc, zeta_after_hold, estimate_after_hold

Examples
--------
>>> from graphs.builder import prepare
>>> from formation.engines.layout import formation_layout
>>> from formation.engines.sampled import Link
>>> lay = formation_layout(*prepare())
>>> x = lay.x0.tolist()
>>> sig = sample_floats(lay, 0, x, [[0.0] * 3] * lay.n, (0.0,) * 12, Link(0))
>>> len(sig), len(sig[0]) == len(SAMPLE_SIGNALS)
(2, True)
>>> len(advance_floats(lay, x, sig, 0.02)) == lay.nstates
True
"""

import numpy as np

from blocks.controller import control_law, delayed_consensus_error, known_rate
from blocks.estimator import STATES as ESTIMATOR_STATES, estimate_after_hold
from blocks.network import held, held_consensus_error, radio_edges
from blocks.numerics import FLOATS
from blocks.obstacle_field import exchanged_point, field_drift, field_sums
from blocks.robot import exact_arc
from blocks.transformer import transformed_pose, transverse_function, zeta_after_hold

__all__ = ["SAMPLE_SIGNALS", "controller_front", "controller_sample", "sample_floats",
           "advance_floats", "RadioLink"]

#: What :func:`controller_sample` returns per robot, in order.
SAMPLE_SIGNALS = ("m_x", "m_y", "w_r", "w_l", "zeta_dot", "a_hat_dot_x", "a_hat_dot_y",
                  "d_hat_dot_x", "d_hat_dot_y", "e_x", "e_y", "fault", "det_IJ", "det_Q",
                  "scale", "cbf_active", "speed", "speed_nom", "z_x", "z_y", "sx", "sy",
                  "theta_bar", "Ex", "Ey", "inside")
# where the state's rates and the fault code sit in SAMPLE_SIGNALS
W_R, W_L, ZETA_DOT, FAULT = (SAMPLE_SIGNALS.index(s) for s in ("w_r", "w_l", "zeta_dot", "fault"))
#: Where a_hat_dot_x, ..., d_hat_dot_y sit in SAMPLE_SIGNALS (the estimates' order).
ESTIMATE_RATES = tuple(SAMPLE_SIGNALS.index(s.replace("_hat_", "_hat_dot_"))
                       for s in ESTIMATOR_STATES)


def controller_front(x, y, theta, zeta, w1, w2, g, obstacles, xp, q=None):
    """The transformer (3), (5) and the field (7)-(8) at the measured pose: m and the pieces.

    ``q``: the offsets ``(q_x, q_y)`` at the sample time where they change
    (docs/departures.md §21); None takes the gains' constant offset."""
    h1, h2, h3, dh1, dh2, dh3 = transverse_function(zeta, w1, w2, xp)
    sx, sy, tb = transformed_pose(x, y, theta, h1, h2, h3, xp)
    Ex, Ey, Jxx, Jxy, Jyy, inside = field_sums(sx, sy, obstacles)
    qx, qy = (g.qx, g.qy) if q is None else q
    mx, my = exchanged_point(sx, sy, qx, qy, Ex, Ey)
    return mx, my, (theta, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside), (sx, sy, Ex, Ey)


def controller_sample(front, z_x, z_y, ref, est, g, estimated_heading, xp, safety=None,
                      drift=None):
    """The law (13), (15) at one sample from :func:`controller_front` and z; see SAMPLE_SIGNALS.

    ``drift``: :func:`blocks.controller.known_rate` of the offsets' q_dot (§21) and the moving
    obstacles' :func:`blocks.obstacle_field.field_drift` (§18), or None."""
    mx, my, (th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside), (sx, sy, Ex, Ey) = front
    law = control_law(th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my, z_x, z_y,
                      ref, est, g, estimated_heading, xp, safety=safety, drift=drift)
    return (mx, my) + tuple(law) + (z_x, z_y, sx, sy, tb, Ex, Ey, inside)


def sample_floats(layout, k, x, noise_k, ref, link, xp=FLOATS):
    """Sample k of the controller, robot by robot: one :data:`SAMPLE_SIGNALS` tuple per robot.

    Parameters
    ----------
    layout : formation.engines.layout.FormationLayout
        Its float forms (``robots``, ``lu_rows``, ``obstacles``) are read.
    k : int
        The sample, for ``link``.
    x : list
        The true state (floats, or traced values).
    noise_k : sequence
        Sample k's pose noise, (x, y, theta) per robot.
    ref : sequence
        The time inputs at sample k: the reference's 12 signals, then the
        layout's time signals (:mod:`formation.engines.layout`, "Time
        signals": moving obstacles' c_k(t), c_dot_k(t), the offsets' q_i(t),
        q_dot_i(t)), placed here.
    link
        What the neighbours hear: ``link.hear(k, (m_x, m_y))`` gives the
        m heard, ``link.send(k, (m_x, m_y))`` sends this sample's
        (:class:`formation.engines.sampled.Link`).
    xp : namespace
        ``FLOATS``, or ``TRACE`` (:mod:`formation.engines.compiled`).
    """
    ref, layout = layout.split_inputs(ref)  # the time signals in place
    obstacles = layout.obstacles
    moving = obstacles.velocities is not None
    fronts, drifts = [], []
    for r, nk in zip(layout.robots, noise_k):
        i = r.x
        f = controller_front(x[i] + nk[0], x[i + 1] + nk[1], x[i + 2] + nk[2], x[i + 3],
                             r.omega1, r.omega2, r.gains, obstacles, xp)
        fronts.append(f)
        drift = field_drift(f[3][0], f[3][1], obstacles, xp) if moving else None
        if r.offset_rate is not None:  # §21: q_dot_i (placed with q_i in the gains)
            drift = known_rate(r.offset_rate, drift)
        drifts.append(drift)
    mx = [f[0] for f in fronts]
    my = [f[1] for f in fronts]
    hx, hy = link.hear(k, (mx, my))
    zx, zy = delayed_consensus_error(mx, my, hx, hy, ref[0], ref[1], layout.lu_rows)
    rec = link.receive(k, hx, hy, x, layout)  # None: a perfect radio
    if rec is not None:
        zx, zy = held_consensus_error(zx, zy, hx, hy, rec[0], rec[1], radio_edges(layout.lu_rows))
    link.send(k, (mx, my))
    heading = layout.estimated_heading
    out = []
    for i, r in enumerate(layout.robots):
        est = r.estimates
        out.append(controller_sample(fronts[i], zx[i], zy[i], ref,
                                     None if est is None else [x[j] for j in est], r.gains,
                                     heading, xp, drift=drifts[i]))
    return out


def advance_floats(layout, x, out, T, xp=FLOATS):
    """The state list ``x`` one period T after a sample whose signals are ``out``
    (:func:`sample_floats`): the exact arcs, zeta and the estimates (§14). A new list."""
    x = list(x)
    for r, o in zip(layout.robots, out):
        g, i = r.gains, r.x
        x[i], x[i + 1], x[i + 2] = exact_arc(x[i], x[i + 1], x[i + 2], o[W_R], o[W_L], g.r, g.b,
                                             T, xp)
        x[i + 3] = zeta_after_hold(x[i + 3], o[ZETA_DOT], T)
        est = r.estimates
        if est is not None:
            for j, js in zip(est, ESTIMATE_RATES):
                x[j] = estimate_after_hold(x[j], o[js], T)
    return x


class RadioLink:
    """A :class:`formation.engines.sampled.Link` (the delay line) behind a lossy radio (§23).

    What arrives from sender j (``link.hear``: sent ``delay`` samples ago) is
    received on edge (i <- j) where :meth:`blocks.network.Radio.delivered`
    says so, at the robots' true positions of this sample; elsewhere the edge
    keeps its last value (:func:`blocks.network.held`).

    Examples
    --------
    >>> from types import SimpleNamespace as NS
    >>> from blocks.network import Radio
    >>> from formation.engines.sampled import Link
    >>> lay = NS(index={"x": [0, 1], "y": [2, 3]})
    >>> rl = RadioLink(Link(0), Radio(radio_edges([((0, 1.0),), ((0, -1.0), (1, 1.0))]),
    ...                NS(loss=0.0, burst=None, range=1.0, seed=0)))
    >>> rl.receive(0, [1.0, 2.0], [0.0, 0.0], [0.0, 0.5, 0.0, 0.0], lay)   # sample 0: heard
    ([1.0], [0.0])
    >>> rl.receive(1, [3.0, 2.0], [0.0, 0.0], [0.0, 5.0, 0.0, 0.0], lay)   # out of range: kept
    ([1.0], [0.0])
    """

    def __init__(self, link, radio):
        self.link, self.radio = link, radio
        self.last = None  # (x, y) per edge: what each edge received last

    def heard(self, k):
        return self.link.heard(k)

    def hear(self, k, own):
        return self.link.hear(k, own)

    def send(self, k, m):
        self.link.send(k, m)

    def flags(self, k, x, layout):
        """Which edges deliver at sample k, from the true state ``x`` (list or array)."""
        xs = np.asarray(x, dtype=float)
        return self.radio.delivered(k, xs[layout.index["x"]], xs[layout.index["y"]])

    def receive(self, k, hx, hy, x, layout, *more):
        """Each edge's m as received at sample k: ``(rec_x, rec_y)``, lists or arrays as ``hx``.

        ``more`` (the safety filter's s_bar_x, s_bar_y as arrived, one per
        sender): they travel in the same packet as m, so each edge receives
        them or keeps its last ones with it; then ``(rec_x, rec_y, rec_sx,
        rec_sy)``.
        """
        ok = self.flags(k, x, layout)
        send = self.radio.send
        vals = (hx, hy) + tuple(more)
        if isinstance(hx, np.ndarray):
            arrived = tuple(np.asarray(v)[send] for v in vals)
        else:
            ok, send = ok.tolist(), send.tolist()
            arrived = tuple([v[j] for j in send] for v in vals)
        last = arrived if self.last is None else self.last  # sample 0 delivers everything
        self.last = tuple(held(ok, a, b) for a, b in zip(arrived, last))
        return self.last

    def kernel_inputs(self, k, x, layout):
        """The compiled kernel's radio inputs at sample k: last x, last y, the flags (3 edges)."""
        ok = self.flags(k, x, layout).astype(float)
        if self.last is None:
            return np.concatenate([np.zeros(2 * ok.size), ok])
        return np.concatenate([self.last[0], self.last[1], ok])

    def kernel_received(self, rec):
        """What the compiled kernel says each edge received (2 edges: x, then y)."""
        E = self.radio.n_edges
        self.last = (np.array(rec[:E]), np.array(rec[E:2 * E]))
