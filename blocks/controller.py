"""Formation controller, equation (13) as corrected in docs/departures.md §4-§6 and §10.

For robot i with neighbours j (weights a_ij) and pinning gain mu_i:

    m_i   = s_bar_i + q_i - E_i                      (what neighbours receive)
    z_i   = sum_j a_ij (m_i - m_j) + mu_i (m_i - s_r)
    W     = -k2 wrap(theta_bar_i - theta_r) + theta_r_dot
    Omega0 = -k1 P_i z_i - q_i_dot + ff_i
    ff_i  = s_r_dot                                   if mu_i > 0 (pinned)
          = rho_dot ⊙ a_hat + rho ⊙ a_hat_dot + d_hat_dot   otherwise (§5)
    s_bar_dot = (I - J_E)^{-1} Omega0                 (§10: d/dt (s_bar - E) = Omega0)
    [v, zeta_dot] = Q^{-1} (s_bar_dot - dR/dtheta_bar h12 W)   (Q exact, §3)
    u1 = v / r,   u2 = (b/r) (W + dh3 zeta_dot)       (so theta_bar_dot = W, (14))
    w_r = u1 + u2,  w_l = u1 - u2

``q_i_dot`` is 0 for a constant offset. An offset that changes
(:mod:`blocks.offsets`, docs/departures.md §21) and moving obstacles (§18)
move m_i by a rate nu_i does not cause, ``w = q_i_dot + sum_k J_k c_dot_k``
(:func:`known_rate`, the one place it is formed), and the law asks
``(I - J_E) s_bar_dot = Omega0 - w`` with Omega0 without ``- q_i_dot``.
With this law the error ``e_i = m_i - s_hat_r,i`` obeys (14):
``e_i_dot = -k1 P_i z_i`` and ``d/dt theta_bar_i = W`` exactly, obstacles
and changing offsets included.

The law is written once, in :func:`control_law`, for one robot (Python
floats) or for arrays over robots: this block calls it with floats, the
fused engine with arrays, so every engine runs the same equations.

Faults are outputs, not exceptions: python-control evaluates static blocks
with all-zero (and then half-propagated) inputs before their inputs settle,
so a block that raised on a singular matrix would raise on those passes
too. Instead the ``fault`` output carries a code (see :data:`FAULTS`), the
wheel commands fall back to 0, and ``formation.simulate`` stops at the first
step whose settled outputs carry a fault, naming the robot and the time.

Signals
-------
inputs  : ``sx, sy, theta_bar, theta, h1, h2, dh1, dh2, dh3`` (transformer, robot),
          ``Ex, Ey, Jxx, Jxy, Jyy, inside`` (field),
          ``sr_x, sr_y, vr_x, vr_y, theta_r, theta_r_dot,
          rho_x, rho_y, rho_dot_x, rho_dot_y`` (reference),
          ``a_hat_x, a_hat_y, d_hat_x, d_hat_y`` (estimator; only if not pinned),
          ``m_x_<j>, m_y_<j>`` for each neighbour j, in the order given;
          ``w_x, w_y`` (moving obstacles, the field) and ``q_x, q_y, q_dot_x,
          q_dot_y`` (an offset that changes, :func:`blocks.offsets.make_offset`) last.
outputs : ``w_r, w_l, zeta_dot, z_x, z_y, m_x, m_y, e_x, e_y,
          fault, det_IJ, det_Q``
"""

import enum
import math
from math import isfinite

import numpy as np

from .estimator import adaptive_law, estimated_reference
from .numerics import FLOATS, namespace
from .obstacle_field import exchanged_point
from .reference import heading
from .transformer import input_matrix_entries

__all__ = [
    "FaultCode",
    "FAULTS",
    "law_nominal",
    "law_actuation",
    "STAGE",
    "NOMINAL_OUTPUTS",
    "FOLD_TOL",
    "Q_TOL",
    "wrap_angle",
    "ControllerGains",
    "consensus_error",
    "delayed_consensus_error",
    "nominal_rate",
    "wheel_scaling",
    "known_rate",
    "actuation",
    "control_law",
    "reported_signals",
    "controller_inputs",
    "make_controller",
    "OWN_INPUTS",
    "FIELD_INPUTS",
    "REFERENCE_INPUTS",
    "ESTIMATE_INPUTS",
    "OFFSET_INPUTS",
    "OUTPUTS",
    "LAW_OUTPUTS",
]

OWN_INPUTS = ["sx", "sy", "theta_bar", "theta", "h1", "h2", "dh1", "dh2", "dh3"]
FIELD_INPUTS = ["Ex", "Ey", "Jxx", "Jxy", "Jyy", "inside"]
REFERENCE_INPUTS = [
    "sr_x", "sr_y", "vr_x", "vr_y", "theta_r", "theta_r_dot",
    "rho_x", "rho_y", "rho_dot_x", "rho_dot_y",
]
ESTIMATE_INPUTS = ["a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y"]
#: What a controller reads of an offset that changes (docs/departures.md §21).
OFFSET_INPUTS = ["q_x", "q_y", "q_dot_x", "q_dot_y"]
OUTPUTS = [
    "w_r", "w_l", "zeta_dot", "z_x", "z_y", "m_x", "m_y", "e_x", "e_y",
    "fault", "det_IJ", "det_Q", "scale", "cbf_active", "speed", "speed_nom",
]
#: What :func:`law_nominal` returns, in order: nu_nom and what :func:`law_actuation` needs.
STAGE = ["nu_nom_x", "nu_nom_y", "W", "dRh_x", "dRh_y", "q11", "q21", "q12", "q22", "det_Q_safe",
         "dh3", "a_hat_dot_x", "a_hat_dot_y", "d_hat_dot_x", "d_hat_dot_y", "e_x", "e_y",
         "fault", "det_IJ", "det_Q"]
#: The controller block's outputs with the safety filter: z, m, then :data:`STAGE`.
NOMINAL_OUTPUTS = ["z_x", "z_y", "m_x", "m_y"] + STAGE
#: What :func:`control_law` returns, in order.
LAW_OUTPUTS = ["w_r", "w_l", "zeta_dot", "a_hat_dot_x", "a_hat_dot_y", "d_hat_dot_x",
               "d_hat_dot_y", "e_x", "e_y", "fault", "det_IJ", "det_Q", "scale",
               "cbf_active", "speed", "speed_nom"]


class FaultCode(enum.IntEnum):
    """Why the law cannot command a robot: the ``fault`` output of the controller.

    The numbers are the block's output values; ``short`` is the stable name
    written to metrics.json and used by every report.

    Examples
    --------
    >>> FaultCode(2).short, FaultCode.SINGULAR_Q.value
    ('fold', 3)
    """

    OK = 0
    COLLISION = 1
    FOLD = 2
    SINGULAR_Q = 3
    NON_FINITE = 4

    @property
    def short(self):
        return self.name.lower()

    @property
    def description(self):
        return FAULTS[int(self)]


#: What each fault code means.
FAULTS = {
    0: "ok",
    1: "the transformed point s_bar reached an obstacle's inner radius",
    2: "I - J_E is singular (E(L) = L: the target passed through an obstacle's centre, "
       "the potential field's fold, docs/departures.md §10)",
    3: "the transverse-function matrix Q is singular",
    4: "a non-finite value (an input, or an intermediate of the control law overflowed)",
}
# the codes as the floats the law computes with (a float compares faster with a float)
_OK, _COLLISION, _FOLD, _SINGULAR_Q, _NON_FINITE = (float(c) for c in (
    FaultCode.OK, FaultCode.COLLISION, FaultCode.FOLD, FaultCode.SINGULAR_Q, FaultCode.NON_FINITE))

#: det(I - J_E) at or below this is a fold (it is 1 far from obstacles).
FOLD_TOL = 1e-6
#: |det Q| at or below this is singular (det Q is about -omega1*omega2/2).
Q_TOL = 1e-12

_TWO_PI = 2.0 * math.pi


def wrap_angle(a):
    """Wrap an angle to [-pi, pi]; floats or arrays (:func:`blocks.numerics.wrap`).

    The remainder by 2 pi; at an exact odd multiple of pi it keeps the sign of
    ``a``, the same in every namespace.

    Examples
    --------
    >>> round(wrap_angle(3 * math.pi / 2), 12)
    -1.570796326795
    """
    return namespace(a).wrap(a)


class ControllerGains:
    """Per-robot constants of (13); kept in the block's closure, never in ``params``.

    Examples
    --------
    >>> g = ControllerGains(k1=2.0, k2=2.0, P=0.5, mu=0.0, offset=(3.0, -5.0),
    ...                     wheel_radius=0.25, half_axle=0.75, gamma=4.0)
    >>> g.pinned, g.k1P
    (False, 1.0)
    >>> G = ControllerGains.stack([g, g])
    >>> G.k1P.tolist(), G.pinned.tolist()
    ([1.0, 1.0], [False, False])
    """

    __slots__ = ("k1", "k2", "P", "mu", "qx", "qy", "r", "b", "gamma", "pinned", "k1P",
                 "b_over_r", "w_max", "zeta_dot_max", "limited", "normalized", "known_a")

    def __init__(self, k1, k2, P, mu, offset, wheel_radius, half_axle, gamma=1.0,
                 max_wheel_speed=math.inf, zeta_dot_max=math.inf, normalized=False,
                 known_a=False):
        vals = dict(k1=k1, k2=k2, P=P, wheel_radius=wheel_radius, half_axle=half_axle, gamma=gamma)
        for key, val in vals.items():
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{key} must be a finite number > 0, got {val!r}")
        if not (np.isfinite(mu) and mu >= 0):
            raise ValueError(f"mu must be a finite number >= 0, got {mu!r}")
        if len(offset) != 2 or not np.all(np.isfinite(offset)):
            raise ValueError(f"offset must be two finite numbers, got {offset!r}")
        self.k1, self.k2, self.P, self.mu = float(k1), float(k2), float(P), float(mu)
        self.qx, self.qy = float(offset[0]), float(offset[1])
        self.r, self.b, self.gamma = float(wheel_radius), float(half_axle), float(gamma)
        self.pinned = self.mu > 0
        self.k1P = self.k1 * self.P
        self.b_over_r = self.b / self.r
        for key, val in (("max_wheel_speed", max_wheel_speed), ("zeta_dot_max", zeta_dot_max)):
            if not val > 0:  # inf: no limit
                raise ValueError(f"{key} must be > 0 (inf for no limit), got {val!r}")
        self.w_max, self.zeta_dot_max = float(max_wheel_speed), float(zeta_dot_max)
        self.limited = math.isfinite(self.w_max) or math.isfinite(self.zeta_dot_max)
        self.normalized = bool(normalized)
        self.known_a = bool(known_a)  # estimate d only (docs/departures.md §22)

    @classmethod
    def stack(cls, gains):
        """The gains of several robots as one object whose attributes are (N,) arrays."""
        out = object.__new__(cls)
        for name in cls.__slots__:
            setattr(out, name, np.array([getattr(g, name) for g in gains]))
        return out


def consensus_error(m_x, m_y, sr_x, sr_y, LU):
    """The local consensus errors of (13): ``z = (L + U)(m - 1 s_r)``.

    ``z_i = mu_i (m_i - s_r) + sum_j a_ij (m_i - m_j)``, written with the
    rows of L + U (as L 1 = 0). Two forms of the same product:

    - arrays: ``m_x, m_y`` of shape (N,) or (N, K) and ``LU`` anything with
      ``@`` (a scipy.sparse or dense matrix, or one robot's row as a 1-D
      array over ``(m_i, m_j1, m_j2, ...)``);
    - floats: ``m_x, m_y`` lists over robots and ``LU`` its rows as
      sequences of ``(j, (L + U)_ij)``; returns lists.

    Examples
    --------
    >>> row = np.array([1.0 + 2.0, -2.0])      # mu = 1, one neighbour with weight 2
    >>> zx, zy = consensus_error(np.array([1.0, 0.5]), np.array([0.0, 0.0]), 0.25, 0.0, row)
    >>> float(zx) == 1.0 * (1.0 - 0.25) + 2.0 * (1.0 - 0.5), float(zy)
    (True, 0.0)
    >>> consensus_error([1.0, 0.5], [0.0, 0.0], 0.25, 0.0, [((0, 3.0), (1, -2.0))])
    ([1.75], [0.0])
    """
    if type(m_x) is not np.ndarray:  # namespace(m_x) is FLOATS, without the call
        zx, zy = [], []
        for row in LU:
            ax = ay = 0.0
            for j, w in row:
                ax += w * (m_x[j] - sr_x)
                ay += w * (m_y[j] - sr_y)
            zx.append(ax)
            zy.append(ay)
        return zx, zy
    return LU @ (m_x - sr_x), LU @ (m_y - sr_y)


def delayed_consensus_error(m_x, m_y, heard_x, heard_y, sr_x, sr_y, LU, diag=None):
    """The consensus errors of (13) with the neighbours' m as heard (docs/departures.md §14).

    A robot knows its own m now and its neighbours' as they arrived
    (``heard``, sent some samples earlier): ``z_i = mu_i (m_i - s_r) +
    sum_j a_ij (m_i - heard_j)``, computed as :func:`consensus_error` of the
    heard values plus the diagonal's correction,
    ``(L + U)(heard - 1 s_r) + diag(L + U)(m - heard)``. With ``heard = m``
    it is :func:`consensus_error`.

    ``LU`` and the lists or arrays as for :func:`consensus_error`; ``diag``
    the diagonal of L + U (an (N,) array for arrays; for floats it is read
    from the rows, and must be left None).

    Examples
    --------
    >>> rows = [((0, 3.0), (1, -2.0)), ((1, 1.0),)]   # mu_1 = 1, a_12 = 2; robot 2 pinned
    >>> zx, zy = delayed_consensus_error([1.0, 0.5], [0.0, 0.0], [0.9, 0.4], [0.0, 0.0],
    ...                                  0.25, 0.0, rows)
    >>> [round(v, 12) for v in zx], zy     # z_1 = 1 (1 - 0.25) + 2 (1 - 0.4)
    ([1.95, 0.25], [0.0, 0.0])
    """
    zx, zy = consensus_error(heard_x, heard_y, sr_x, sr_y, LU)
    if type(m_x) is not np.ndarray:  # lists over robots: floats, or traced (blocks.trace)
        for i, row in enumerate(LU):
            dii = _diagonal(i, row)
            zx[i] += dii * (m_x[i] - heard_x[i])
            zy[i] += dii * (m_y[i] - heard_y[i])
        return zx, zy
    diag = LU.diagonal() if diag is None else diag
    return zx + diag * (m_x - heard_x), zy + diag * (m_y - heard_y)


def nominal_rate(z_x, z_y, ff_x, ff_y, k1P):
    """``Omega0 = -k1 P_i z_i + ff_i``: the rate (13) asks of robot i's exchanged point m_i.

    ``z`` is the consensus error (:func:`consensus_error`), ``ff`` the
    feed-forward (``s_r_dot`` for a pinned robot, the estimated reference's
    rate otherwise, §5) and ``k1P`` the product k1 P_i. :func:`law_nominal`
    takes it for the transformed point; the ``nid`` and ``orca`` baselines of
    ``formation-sim compare`` for their look-ahead point. Floats or arrays.

    Examples
    --------
    >>> nominal_rate(0.5, -1.0, 0.25, 0.0, 2.0)
    (-0.75, 2.0)
    """
    return -k1P * z_x + ff_x, -k1P * z_y + ff_y


def _diagonal(i, row):
    for j, w in row:
        if j == i:
            return w
    return 0.0


def wheel_scaling(w_r, w_l, zeta_dot, w_max, zeta_dot_max, xp=None):
    """The factor c of docs/departures.md §13: scale, never clip.

    ``c = min(1, w_max / max(|w_r|, |w_l|), zeta_dot_max / |zeta_dot|)``.
    Multiplying ``(u1, u2, zeta_dot)`` (so ``w_r``, ``w_l``, ``v``, ``omega``)
    by c moves the transformed point along the same direction ``(Omega, W)``,
    slower: (s_bar_dot, theta_bar_dot) is linear in them. Clipping each wheel
    on its own would turn the robot. ``inf`` means no limit. Floats or arrays.

    Examples
    --------
    >>> wheel_scaling(30.0, -10.0, 2.0, 20.0, float("inf"))    # the faster wheel at its limit
    0.6666666666666666
    >>> wheel_scaling(3.0, 1.0, 40.0, 20.0, 15.0)              # zeta_dot at its limit
    0.375
    """
    xp = xp or namespace(w_r, zeta_dot)
    peak = xp.maximum(xp.abs(w_r), xp.abs(w_l))
    spin = xp.abs(zeta_dot)
    c_w = xp.where(peak > w_max, w_max / xp.where(peak > 0.0, peak, 1.0), 1.0)
    c_z = xp.where(spin > zeta_dot_max, zeta_dot_max / xp.where(spin > 0.0, spin, 1.0), 1.0)
    return xp.minimum(c_w, c_z)


def known_rate(offset_rate=None, field_rate=None):
    """``w``: the rate of m_i = s_bar_i + q_i - E_i that nu_i does not cause (§18, §21).

    ``dm_i/dt = (I - J_E) nu_i + w`` with ``w = q_dot_i + sum_k J_k c_dot_k``:
    ``offset_rate`` is q_dot_i (:meth:`blocks.offsets.Offsets.at`),
    ``field_rate`` the moving obstacles' :func:`blocks.obstacle_field.field_drift`;
    either may be None (a constant offset, still obstacles). The law's ``drift``
    (:func:`law_nominal`); None when both are None. Floats or arrays.

    Examples
    --------
    >>> known_rate((0.5, -1.0), (0.25, 2.0)), known_rate(None, (0.25, 2.0)), known_rate()
    ((0.75, 1.0), (0.25, 2.0), None)
    """
    if offset_rate is None:
        return field_rate
    if field_rate is None:
        return offset_rate
    return offset_rate[0] + field_rate[0], offset_rate[1] + field_rate[1]


def actuation(sdx, sdy, W, dRh_x, dRh_y, q11, q21, q12, q22, det_q, dh3, r, b_over_r):
    """The last step of (13): from s_bar_dot and W to the inputs of (1).

    ``[v, zeta_dot] = Q^-1 (s_bar_dot - (dR/dtheta_bar) h12 W)`` with
    ``Q = [[q11, q12], [q21, q22]]`` (docs/departures.md §3), then ``u1 = v / r``
    and ``u2 = (b / r)(W + dh3 zeta_dot)``, so that ``theta_bar_dot = W``.
    Floats or arrays.

    Returns
    -------
    (u1, u2, zeta_dot)
        The wheel speeds are ``w_r = u1 + u2`` and ``w_l = u1 - u2``.

    Examples
    --------
    >>> u1, u2, zd = actuation(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -0.05, -0.05,
    ...                        0.0, 0.25, 3.0)
    >>> u1, u2, zd      # straight ahead at 1 m/s: v = 1, no turn
    (4.0, 0.0, -0.0)
    """
    bx = sdx - dRh_x * W
    by = sdy - dRh_y * W
    v = (q22 * bx - q12 * by) / det_q
    zeta_dot = (q11 * by - q21 * bx) / det_q
    return v / r, b_over_r * (W + dh3 * zeta_dot), zeta_dot


def reported_signals(code, z_x, z_y, m_x, m_y, e_x, e_y, det_ij, det_q):
    """The controller's reported ``z, m, e, fault, det_IJ, det_Q``: all 0 but the code
    where a non-finite value stopped the law (fault 4), so no NaN is ever reported
    (and the estimator, which reads z, stops too). Floats or arrays."""
    xp = namespace(code, z_x, m_x)
    blank = code == _NON_FINITE
    if xp is FLOATS and not blank:
        return z_x, z_y, m_x, m_y, e_x, e_y, code, det_ij, det_q
    z_x, z_y, m_x, m_y, e_x, e_y, det_ij, det_q = (
        xp.where(blank, 0.0, v) for v in (z_x, z_y, m_x, m_y, e_x, e_y, det_ij, det_q))
    return z_x, z_y, m_x, m_y, e_x, e_y, code, det_ij, det_q


_FAULT_FLOATS = (0.0,) * 9 + (_NON_FINITE, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
#: :func:`law_nominal`'s answer to a non-finite pose (floats): fault 4, nothing to actuate.
_FAULT_STAGE = (0.0,) * 9 + (1.0,) + (0.0,) * 7 + (_NON_FINITE, 0.0, 0.0)


def control_law(theta, theta_bar, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside,
                m_x, m_y, z_x, z_y, ref, est, g, estimated_heading=False, xp=None, safety=None,
                drift=None):
    """The corrected control law (13) with the adaptive law (15), for one robot or many.

    Parameters
    ----------
    theta, theta_bar, h1, h2, dh1, dh2, dh3
        The robot's heading and the transformer's outputs, (3) and (5).
    Jxx, Jxy, Jyy, inside
        The field's Jacobian J_E (symmetric) and collision count, (7)-(8).
    m_x, m_y, z_x, z_y
        The robot's own m and its consensus error z (:func:`consensus_error`).
    ref : sequence
        The reference's 12 signals ``sr_x, sr_y, vr_x, vr_y, theta_r,
        theta_r_dot, rho_x, rho_y, rho_dot_x, rho_dot_y, rho_ddot_x, rho_ddot_y``
        (:func:`blocks.reference.reference_tuple`); the last two are read only
        with ``estimated_heading``.
    est : sequence or None
        ``a_hat_x, a_hat_y, d_hat_x, d_hat_y``; None when every robot
        evaluated is pinned. For arrays, pinned robots' entries are ignored.
    g : ControllerGains
        One robot's, or :meth:`ControllerGains.stack` of several.
    estimated_heading : bool
        A robot that is not pinned tracks the heading of its estimated
        reference ``rho_dot ⊙ a_hat`` (docs/departures.md §7) instead of theta_r.
    safety : callable, optional
        The safety filter of docs/departures.md §16: ``safety(nu_x, nu_y)``
        returns ``(nu_x, nu_y, active)``, the closest velocity of the
        transformed point to the nominal ``nu = (I - J_E)^-1 Omega0`` that
        keeps every barrier (:func:`blocks.safety.filter_velocity` on the
        caller's rows). The wheel scaling of :func:`wheel_scaling` keeps it
        safe (§13).
    drift : pair, optional
        ``(w_x, w_y)``: the known rate of m_i that nu_i does not cause,
        :func:`known_rate` of the offset's q_dot_i (docs/departures.md §21) and the moving
        obstacles' :func:`blocks.obstacle_field.field_drift` (§18). The law asks
        ``(I - J_E) nu = Omega0 - w``, so that dm_i/dt = Omega0 exactly. None: no
        such term (a constant offset among still obstacles).

    Returns
    -------
    tuple
        :data:`LAW_OUTPUTS`: ``w_r, w_l, zeta_dot`` (0 during a fault), the
        estimator's rates (15) ``a_hat_dot_x, a_hat_dot_y, d_hat_dot_x,
        d_hat_dot_y`` (0 for a pinned robot, and after a non-finite value), the error ``e = m - s_hat_r``,
        the fault code (:class:`FaultCode`), ``det(I - J_E)``, ``det Q``, and
        the factor ``scale`` of :func:`wheel_scaling` already applied to the
        wheel speeds and zeta_dot (1 without limits), ``cbf_active`` (1 where
        a barrier is active), and the speeds ``|nu|`` and ``|nu_nom|`` of the
        transformed point before the scaling (equal without a filter).

    Notes
    -----
    ::

        ff     = s_r_dot                                   pinned (mu_i > 0)
               = rho_dot ⊙ a_hat + rho ⊙ a_hat_dot + d_hat_dot   otherwise (§5)
        W      = -k2 wrap(theta_bar - theta_r) + theta_r_dot
        Omega0 = -k1 P_i z_i + ff
        s_bar_dot = (I - J_E)^-1 (Omega0 - w)              (§10, §18, §21)
        then :func:`actuation`.

    Faults are checked in this order: a non-finite value (4), s_bar inside
    an inner radius (1), det(I - J_E) <= FOLD_TOL (2), |det Q| <= Q_TOL (3).
    """
    xp = xp or namespace(theta, z_x, m_x, Jxx)
    stage = law_nominal(theta, theta_bar, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside,
                        m_x, m_y, z_x, z_y, ref, est, g, estimated_heading, xp, drift)
    if stage is _FAULT_STAGE:
        return _FAULT_FLOATS
    nu_x, nu_y = stage[0], stage[1]
    if safety is None:
        return law_actuation(stage, nu_x, nu_y, 0.0 * nu_x, g, xp, filtered=False)
    # §16: the closest safe s_bar_dot, between nu_nom and the actuation
    nu_x, nu_y, active = safety(nu_x, nu_y)
    return law_actuation(stage, nu_x, nu_y, active, g, xp)


def law_nominal(theta, theta_bar, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside,
                m_x, m_y, z_x, z_y, ref, est, g, estimated_heading=False, xp=None, drift=None):
    """The first half of :func:`control_law`: everything up to the nominal ``nu_nom``.

    Same parameters as :func:`control_law` (without ``safety``). Returns the
    tuple :data:`STAGE`: ``nu_nom = (I - J_E)^-1 (Omega0 - w)`` (w = ``drift``, 0
    when None) and what
    :func:`law_actuation` needs to finish the law. The safety filter of
    docs/departures.md §16 acts between the two halves; the block diagram
    wires it there (:func:`make_controller` with ``safety=True``,
    :func:`blocks.safety.make_safety_filter`, :func:`make_actuation`).
    """
    xp = xp or namespace(theta, z_x, m_x, Jxx)
    where = xp.where
    sr_x, sr_y, vr_x, vr_y, th_r, thd_r, rx, ry, rdx, rdy = ref[:10]
    floats = xp is FLOATS
    if floats and (theta - theta) + (theta_bar - theta_bar) + (th_r - th_r) != 0.0:
        # not all finite (x - x is 0 only for a finite x; cheaper than a call):
        return _FAULT_STAGE  # math.cos(inf) raises; any other non-finite input reaches a check
    pinned = g.pinned
    if est is None:
        ffx, ffy = vr_x, vr_y
        ex, ey = m_x - sr_x, m_y - sr_y
        adx = ady = ddx = ddy = 0.0 * z_x
    else:
        ahx, ahy, dhx, dhy = est
        adx, ady, ddx, ddy = adaptive_law(rx, ry, z_x, z_y, g.gamma, g.normalized, g.known_a)
        # the estimated reference rho ⊙ a_hat + d_hat and its rate (§5)
        ffx = rdx * ahx + rx * adx + ddx
        ffy = rdy * ahy + ry * ady + ddy
        shx, shy = estimated_reference(rx, ry, ahx, ahy, dhx, dhy)
        if estimated_heading:
            th_e, thd_e = heading(rdx * ahx, rdy * ahy, ref[10] * ahx + rdx * adx,
                                  ref[11] * ahy + rdy * ady, xp)
        if not floats or pinned:  # pinned robots take the broadcast reference (a float
            # robot that is not pinned skips these where(False, a, b) = b)
            ffx, ffy = where(pinned, vr_x, ffx), where(pinned, vr_y, ffy)
            shx, shy = where(pinned, sr_x, shx), where(pinned, sr_y, shy)
            if estimated_heading:
                th_e, thd_e = where(pinned, th_r, th_e), where(pinned, thd_r, thd_e)
            adx, ady = where(pinned, 0.0, adx), where(pinned, 0.0, ady)
            ddx, ddy = where(pinned, 0.0, ddx), where(pinned, 0.0, ddy)
        ex, ey = m_x - shx, m_y - shy
        if estimated_heading:
            th_r, thd_r = th_e, thd_e

    W = -g.k2 * xp.wrap(theta_bar - th_r) + thd_r
    o0x, o0y = nominal_rate(z_x, z_y, ffx, ffy, g.k1P)
    if drift is not None:  # §18, §21: dm/dt = (I - J_E) nu + w, asked to be Omega0
        o0x, o0y = o0x - drift[0], o0y - drift[1]
    # (I - J_E) s_bar_dot = Omega0 - w   (§10, §18)
    a11, a12, a22 = 1.0 - Jxx, -Jxy, 1.0 - Jyy
    det_ij = a11 * a22 - a12 * a12
    q11, q21, q12, q22, det_q, dRh_x, dRh_y = input_matrix_entries(theta, theta_bar, h1, h2,
                                                                   dh1, dh2, xp)
    # every input reaches one of these (or w_r, w_l, zeta_dot below); for floats a finite
    # sum proves them all finite without a call (an inf or a nan makes the sum non-finite)
    checked = (o0x, o0y, W, ex, ey, det_ij, det_q)
    finite = (floats and isfinite(sum(checked))) or xp.finite(*checked)
    hit, fold, singular = inside > 0, det_ij <= FOLD_TOL, xp.abs(det_q) <= Q_TOL
    code = _OK  # what the where() below gives a float that is finite and meets no condition
    if not floats or not finite or hit or fold or singular:
        code = where(finite, where(hit, _COLLISION, where(fold, _FOLD, where(singular, _SINGULAR_Q,
                                                                          _OK))), _NON_FINITE)
    ok = code == _OK
    dij, dq = det_ij, det_q
    if not floats or not ok:  # a zero det would divide: 1 in its place, the result is discarded
        dij, dq = where(ok, det_ij, 1.0), where(ok, det_q, 1.0)
    sdx = (a22 * o0x - a12 * o0y) / dij
    sdy = (a11 * o0y - a12 * o0x) / dij
    return (sdx, sdy, W, dRh_x, dRh_y, q11, q21, q12, q22, dq, dh3, adx, ady, ddx, ddy,
            ex, ey, code, det_ij, det_q)


def law_actuation(stage, nu_x, nu_y, active, g, xp=None, filtered=True):
    """The second half of :func:`control_law`: from ``nu`` to :data:`LAW_OUTPUTS`.

    ``stage`` is :func:`law_nominal`'s tuple, ``nu_x, nu_y`` the velocity of
    the transformed point to realise (``nu_nom`` itself, or the safety
    filter's output) and ``active`` the filter's flag. Then :func:`actuation`,
    the late finiteness check, the wheel scaling of §13 and the fault stop.
    ``filtered=False`` reports ``speed_nom = speed`` without computing it again.
    """
    (nom_x, nom_y, W, dRh_x, dRh_y, q11, q21, q12, q22, dq, dh3, adx, ady, ddx, ddy,
     ex, ey, code, det_ij, det_q) = stage
    xp = xp or namespace(nu_x, nom_x, W)
    where = xp.where
    floats = xp is FLOATS
    ok = code == _OK
    sdx, sdy = nu_x, nu_y
    u1, u2, zd = actuation(sdx, sdy, W, dRh_x, dRh_y, q11, q21, q12, q22, dq, dh3, g.r,
                           g.b_over_r)
    wr, wl = u1 + u2, u1 - u2
    checked = (wr, wl, zd)
    late = (floats and isfinite(sum(checked))) or xp.finite(*checked)
    if not floats or not late:  # overflowed late (for floats where(True, False, ok) is False)
        code = where(where(late, False, ok), _NON_FINITE, code)
    scale = 1.0
    if not floats or g.limited:  # §13: the same direction, slower
        scale = wheel_scaling(wr, wl, zd, g.w_max, g.zeta_dot_max, xp)
        scale = where(code == _OK, scale, 1.0)
        wr, wl, zd = scale * wr, scale * wl, scale * zd
    if not floats or code:  # a faulty robot stops; after a non-finite value, its estimator too
        ok = code == _OK
        wr, wl, zd = where(ok, wr, 0.0), where(ok, wl, 0.0), where(ok, zd, 0.0)
        live = code != _NON_FINITE
        adx, ady = where(live, adx, 0.0), where(live, ady, 0.0)
        ddx, ddy = where(live, ddx, 0.0), where(live, ddy, 0.0)
    speed = xp.hypot(sdx, sdy)
    speed_nom = xp.hypot(nom_x, nom_y) if filtered else speed  # the same without a filter
    if not floats or code == _NON_FINITE:  # after a non-finite value nothing is reported: 0
        live = code != _NON_FINITE
        speed, speed_nom = where(live, speed, 0.0), where(live, speed_nom, 0.0)
        active = where(live, active, 0.0)
    return (wr, wl, zd, adx, ady, ddx, ddy, ex, ey, code, det_ij, det_q, scale,
            active, speed, speed_nom)


def controller_inputs(neighbors, pinned, heading="broadcast"):
    """Input names of a controller with the given neighbour names.

    With ``heading="estimated"`` a robot that is not pinned also reads
    ``rho_ddot_x, rho_ddot_y``.

    Examples
    --------
    >>> controller_inputs(["r1"], pinned=False)[-6:]
    ['a_hat_x', 'a_hat_y', 'd_hat_x', 'd_hat_y', 'm_x_r1', 'm_y_r1']
    """
    names = OWN_INPUTS + FIELD_INPUTS + REFERENCE_INPUTS
    if not pinned:
        names = names + ESTIMATE_INPUTS
        if heading == "estimated":
            names = names + ["rho_ddot_x", "rho_ddot_y"]
    for j in neighbors:
        names = names + [f"m_x_{j}", f"m_y_{j}"]
    return names


def make_controller(name, gains, neighbors=(), heading="broadcast", dt=None, safety=False,
                    lu_row=None, drift=False, offset=False):
    """Formation-controller block, corrected (13).

    Parameters
    ----------
    name : str
        System name, e.g. ``"controller_r2"``.
    gains : ControllerGains
        k1, k2, P_i (from Lemma 1), mu_i, the offset q_i, the wheel radius and
        half axle the controller assumes, and gamma_i (used when not pinned).
    neighbors : sequence of (name, weight)
        The robots this one receives from (graph row i), with a_ij > 0.
    heading : {"broadcast", "estimated"}
        ``broadcast`` (the paper's Assumption 3): theta_r, theta_r_dot come
        from the reference. ``estimated``: a robot that is not pinned uses
        the heading of its own estimated reference (docs/departures.md §7); pinned
        robots always use the broadcast one.

    dt : None, 0, True or float
        The block's time base (a static block of a sampled loop takes its T).
    safety : bool
        With the safety filter of docs/departures.md §16 the block stops at
        ``nu_nom`` (:func:`law_nominal`) and outputs :data:`NOMINAL_OUTPUTS`:
        the filter (:func:`blocks.safety.make_safety_filter`) and
        :func:`blocks.actuation.make_actuation` finish the law.
    lu_row : sequence of float
        Required. Row i of L + U on ``(i, j_1, j_2, ...)``, the robot and its
        neighbours in the order given: ``(L + U)_ii, (L + U)_ij1, ...``, as the
        topology holds it (:meth:`graphs.topology.Topology.lu_row`; the
        builder passes it). L + U is assembled once, by the topology.
    drift : bool
        Moving obstacles (docs/departures.md §18): the block also reads
        ``w_x, w_y`` (the field block's :func:`blocks.obstacle_field.field_drift`),
        and passes them to the law in ``drift`` (:func:`known_rate`).
    offset : bool
        An offset that changes (docs/departures.md §21): the block reads
        :data:`OFFSET_INPUTS` (``q_x, q_y, q_dot_x, q_dot_y``, from
        :func:`blocks.offsets.make_offset`), its last four inputs, in place of the
        constant offset of ``gains``: m_i carries q_i(t), and q_dot_i goes into
        ``drift`` (:func:`known_rate`).

    Returns
    -------
    control.NonlinearIOSystem
        Static block; inputs from :func:`controller_inputs`, outputs
        :data:`OUTPUTS` (``w_r, w_l, zeta_dot, z_x, z_y, m_x, m_y, e_x, e_y,
        fault, det_IJ, det_Q, scale, cbf_active, speed, speed_nom``), or
        :data:`NOMINAL_OUTPUTS` with ``safety``.

    Examples
    --------
    >>> g = ControllerGains(2.0, 2.0, 1.0, 1.0, (2.0, 3.0), 0.25, 0.75)
    >>> ctrl = make_controller("controller_r1", g, lu_row=[1.0])   # pinned, mu = 1, alone
    >>> ctrl.ninputs, ctrl.noutputs
    (25, 16)
    >>> u = np.zeros(25)
    >>> float(ctrl.output(0.0, [], u)[9])    # zero inputs (python-control's first pass): a flag, no NaN
    3.0
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    neighbors = tuple((str(j), float(w)) for j, w in neighbors)
    for j, w in neighbors:
        if not (np.isfinite(w) and w > 0):
            raise ValueError(f"{name}: weight of neighbour {j!r} must be > 0, got {w!r}")
    if heading not in ("broadcast", "estimated"):
        raise ValueError(f"{name}: heading must be 'broadcast' or 'estimated', got {heading!r}")
    estimated = heading == "estimated" and not gains.pinned
    names = controller_inputs([j for j, _ in neighbors], gains.pinned, heading)
    if drift:
        names = names + ["w_x", "w_y"]
    if offset:
        names = names + OFFSET_INPUTS
    n_fixed = len(OWN_INPUTS) + len(FIELD_INPUTS) + len(REFERENCE_INPUTS)
    i_ref = len(OWN_INPUTS) + len(FIELD_INPUTS)
    i_est = n_fixed
    i_nb = n_fixed + (0 if gains.pinned else len(ESTIMATE_INPUTS)) + (2 if estimated else 0)

    if lu_row is None:
        raise ValueError(f"{name}: lu_row is required: row i of L + U on the robot and its "
                         f"neighbours (graphs.topology.Topology.lu_row)")
    row = np.array(lu_row, dtype=float)
    if row.shape != (len(neighbors) + 1,):
        raise ValueError(f"{name}: lu_row must have {len(neighbors) + 1} entries (the robot, "
                         f"then each neighbour), got {row.shape[0] if row.ndim else 0}")
    i_m = i_nb  # neighbours' m_x_j, m_y_j from here, in pairs

    def output(t, x, u, params):
        u = u.tolist() if isinstance(u, np.ndarray) else [float(v) for v in u]
        sx, sy, tb, th, h1, h2, dh1, dh2, dh3 = u[: len(OWN_INPUTS)]
        Ex, Ey, Jxx, Jxy, Jyy, inside = u[len(OWN_INPUTS):i_ref]
        ref = u[i_ref:n_fixed] + (u[i_est + 4:i_est + 6] if estimated else [0.0, 0.0])
        est = None if gains.pinned else u[i_est:i_est + 4]
        w, q, qd = None, (gains.qx, gains.qy), None
        if offset:  # §21: q_i(t) and q_dot_i(t), the last four inputs
            q, qd, u = u[-4:-2], u[-2:], u[:-4]
        if drift:
            w, u = u[-2:], u[:-2]
        w = known_rate(qd, w)
        mx, my = exchanged_point(sx, sy, q[0], q[1], Ex, Ey)
        zx, zy = consensus_error(np.array([mx] + u[i_m::2]), np.array([my] + u[i_m + 1::2]),
                                 ref[0], ref[1], row)
        zx, zy = float(zx), float(zy)
        if safety:
            return np.array([zx, zy, mx, my, *law_nominal(th, tb, h1, h2, dh1, dh2, dh3, Jxx,
                                                           Jxy, Jyy, inside, mx, my, zx, zy,
                                                           ref, est, gains, estimated, FLOATS,
                                                           w)])
        law = control_law(th, tb, h1, h2, dh1, dh2, dh3, Jxx, Jxy, Jyy, inside, mx, my, zx, zy,
                          ref, est, gains, estimated, drift=w)
        wr, wl, zd, _, _, _, _, ex, ey, code, det_ij, det_q, scale, active, speed, nom = law
        return np.array([wr, wl, zd, *reported_signals(code, zx, zy, mx, my, ex, ey, det_ij,
                                                        det_q), scale, active, speed, nom])

    return ct.nlsys(None, output, inputs=names, outputs=NOMINAL_OUTPUTS if safety else OUTPUTS,
                    name=name, dt=0 if dt is None else dt)  # dt: a static block of a sampled loop
