"""Formation controller, equation (13) as corrected in MATH-NOTES §4-§6 and §10.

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

Offsets are constant here, so ``q_i_dot = 0``. With this law the error
``e_i = m_i - s_hat_r,i`` obeys (14): ``e_i_dot = -k1 P_i z_i`` and
``d/dt theta_bar_i = W`` exactly, obstacles included.

Faults are outputs, not exceptions: python-control evaluates static blocks
with all-zero (and then half-propagated) inputs before their inputs settle,
so a block that raised on a singular matrix would raise on those passes
too. Instead the ``fault`` output carries a code (see :data:`FAULTS`), the
wheel commands fall back to 0, and ``graphs.simulate`` stops at the first
step whose settled outputs carry a fault, naming the robot and the time.

Signals
-------
inputs  : ``sx, sy, theta_bar, theta, h1, h2, dh1, dh2, dh3`` (transformer, robot),
          ``Ex, Ey, Jxx, Jxy, Jyx, Jyy, inside`` (field),
          ``sr_x, sr_y, vr_x, vr_y, theta_r, theta_r_dot,
          rho_x, rho_y, rho_dot_x, rho_dot_y`` (reference),
          ``a_hat_x, a_hat_y, d_hat_x, d_hat_y`` (estimator; only if not pinned),
          ``m_x_<j>, m_y_<j>`` for each neighbour j, in the order given.
outputs : ``w_r, w_l, zeta_dot, z_x, z_y, m_x, m_y, e_x, e_y,
          fault, det_IJ, det_Q``
"""

import math

import control as ct
import numpy as np

from .estimator import adaptive_law
from .reference import heading as _heading

__all__ = [
    "FAULTS",
    "actuation",
    "FOLD_TOL",
    "Q_TOL",
    "wrap_angle",
    "ControllerGains",
    "control_law",
    "controller_inputs",
    "make_controller",
    "OWN_INPUTS",
    "FIELD_INPUTS",
    "REFERENCE_INPUTS",
    "ESTIMATE_INPUTS",
    "OUTPUTS",
]

OWN_INPUTS = ["sx", "sy", "theta_bar", "theta", "h1", "h2", "dh1", "dh2", "dh3"]
FIELD_INPUTS = ["Ex", "Ey", "Jxx", "Jxy", "Jyx", "Jyy", "inside"]
REFERENCE_INPUTS = [
    "sr_x", "sr_y", "vr_x", "vr_y", "theta_r", "theta_r_dot",
    "rho_x", "rho_y", "rho_dot_x", "rho_dot_y",
]
ESTIMATE_INPUTS = ["a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y"]
OUTPUTS = [
    "w_r", "w_l", "zeta_dot", "z_x", "z_y", "m_x", "m_y", "e_x", "e_y",
    "fault", "det_IJ", "det_Q",
]

#: Fault codes of the ``fault`` output.
FAULTS = {
    0: "ok",
    1: "collision: the transformed point s_bar reached an obstacle's inner radius",
    2: "potential-field fold: I - J_E is singular (E(L) = L; the target passed "
       "through an obstacle's centre, MATH-NOTES §10)",
    3: "transverse-function matrix Q is singular",
    4: "non-finite value (an input, or an intermediate of the control law overflowed)",
}
#: det(I - J_E) at or below this is a fold (it is 1 far from obstacles).
FOLD_TOL = 1e-6
#: |det Q| at or below this is singular (det Q is about -omega1*omega2/2).
Q_TOL = 1e-12

_TWO_PI = 2.0 * math.pi


def wrap_angle(a):
    """Wrap an angle to [-pi, pi].

    Examples
    --------
    >>> round(wrap_angle(3 * math.pi / 2), 12)
    -1.570796326795
    """
    return math.remainder(a, _TWO_PI)


class ControllerGains:
    """Per-robot constants of (13); kept in the block's closure, never in ``params``.

    Examples
    --------
    >>> g = ControllerGains(k1=2.0, k2=2.0, P=0.5, mu=0.0, offset=(3.0, -5.0),
    ...                     wheel_radius=0.25, half_axle=0.75, gamma=4.0)
    >>> g.pinned
    False
    """

    __slots__ = ("k1", "k2", "P", "mu", "qx", "qy", "r", "b", "gamma", "pinned")

    def __init__(self, k1, k2, P, mu, offset, wheel_radius, half_axle, gamma=1.0):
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



def actuation(sdx, sdy, W, dRh_x, dRh_y, q11, q21, q12, q22, det_q, dh3, r, b_over_r):
    """The last step of (13): from s_bar_dot and W to the inputs of (1).

    ``[v, zeta_dot] = Q^-1 (s_bar_dot - (dR/dtheta_bar) h12 W)`` with
    ``Q = [[q11, q12], [q21, q22]]`` (MATH-NOTES §3), then ``u1 = v / r`` and
    ``u2 = (b / r)(W + dh3 zeta_dot)``, so that ``theta_bar_dot = W``. Works
    elementwise on Python floats or numpy arrays (the fused engine's kernels
    call it too).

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


def control_law(own, field, ref, est, neigh, g, rho_ddot=None):
    """Evaluate the corrected (13) once.

    Parameters
    ----------
    own : sequence
        ``sx, sy, theta_bar, theta, h1, h2, dh1, dh2, dh3``.
    field : sequence
        ``Ex, Ey, Jxx, Jxy, Jyx, Jyy, inside``.
    ref : sequence
        ``sr_x, sr_y, vr_x, vr_y, theta_r, theta_r_dot, rho_x, rho_y, rho_dot_x, rho_dot_y``.
    est : sequence or None
        ``a_hat_x, a_hat_y, d_hat_x, d_hat_y``; ignored when pinned.
    neigh : sequence of (weight, m_x_j, m_y_j)
    g : ControllerGains
    rho_ddot : pair of float, optional
        Given only with the *estimated* heading option for a robot that is
        not pinned: theta_r and theta_r_dot are then computed from
        ``rho_dot ⊙ a_hat`` and its derivative ``rho_ddot ⊙ a_hat +
        rho_dot ⊙ a_hat_dot`` (MATH-NOTES §7) instead of the broadcast ones.

    Returns
    -------
    numpy.ndarray
        The outputs ``w_r, w_l, zeta_dot, z_x, z_y, m_x, m_y, e_x, e_y,
        fault, det_IJ, det_Q``.
    """
    sx, sy, tb, th, h1, h2, dh1, dh2, dh3 = own
    Ex, Ey, Jxx, Jxy, Jyx, Jyy, inside = field
    sr_x, sr_y, vr_x, vr_y, th_r, thd_r, rx, ry, rdx, rdy = ref
    if not (all(map(math.isfinite, own)) and all(map(math.isfinite, field))
            and all(map(math.isfinite, ref)) and (est is None or all(map(math.isfinite, est)))
            and all(math.isfinite(m) for _, mx_, my_ in neigh for m in (mx_, my_))
            and (rho_ddot is None or all(map(math.isfinite, rho_ddot)))):
        return np.array([0.0] * 9 + [4.0, 0.0, 0.0])

    mx = sx + g.qx - Ex
    my = sy + g.qy - Ey
    zx = g.mu * (mx - sr_x)
    zy = g.mu * (my - sr_y)
    for a, mjx, mjy in neigh:
        zx += a * (mx - mjx)
        zy += a * (my - mjy)

    if g.pinned:
        ffx, ffy = vr_x, vr_y
        ex, ey = mx - sr_x, my - sr_y
    else:
        ahx, ahy, dhx, dhy = est
        adx, ady, ddx, ddy = adaptive_law(rx, ry, zx, zy, g.gamma)
        ffx = rdx * ahx + rx * adx + ddx
        ffy = rdy * ahy + ry * ady + ddy
        ex, ey = mx - (rx * ahx + dhx), my - (ry * ahy + dhy)
        if rho_ddot is not None:
            th_r, thd_r = _heading(rdx * ahx, rdy * ahy,
                                   rho_ddot[0] * ahx + rdx * adx, rho_ddot[1] * ahy + rdy * ady)

    W = -g.k2 * wrap_angle(tb - th_r) + thd_r
    o0x = -g.k1 * g.P * zx + ffx
    o0y = -g.k1 * g.P * zy + ffy

    # (I - J_E) s_bar_dot = Omega0   (MATH-NOTES §10)
    a11, a12, a21, a22 = 1.0 - Jxx, -Jxy, -Jyx, 1.0 - Jyy
    det_ij = a11 * a22 - a12 * a21

    c, s = math.cos(tb), math.sin(tb)
    q12 = c * dh1 - s * dh2
    q22 = s * dh1 + c * dh2
    q11, q21 = math.cos(th), math.sin(th)
    det_q = q11 * q22 - q12 * q21

    fault = 0
    if not all(map(math.isfinite, (o0x, o0y, W, zx, zy, mx, my, ex, ey, det_ij, det_q))):
        fault = 4  # finite inputs, but an intermediate overflowed
    elif inside > 0:
        fault = 1
    elif det_ij <= FOLD_TOL:
        fault = 2
    elif abs(det_q) <= Q_TOL:
        fault = 3
    if fault:
        return np.array([0.0, 0.0, 0.0, zx, zy, mx, my, ex, ey, float(fault), det_ij, det_q])

    sdx = (a22 * o0x - a12 * o0y) / det_ij
    sdy = (a11 * o0y - a21 * o0x) / det_ij
    # dR/dtheta_bar h12, with dR/dtb = [[-s, -c], [c, -s]]
    u1, u2, zeta_dot = actuation(sdx, sdy, W, -s * h1 - c * h2, c * h1 - s * h2,
                                 q11, q21, q12, q22, det_q, dh3, g.r, g.b / g.r)
    out = [u1 + u2, u1 - u2, zeta_dot]
    if not all(map(math.isfinite, out)):
        return np.array([0.0, 0.0, 0.0, zx, zy, mx, my, ex, ey, 4.0, det_ij, det_q])
    return np.array(out + [zx, zy, mx, my, ex, ey, 0.0, det_ij, det_q])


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


def make_controller(name, gains, neighbors=(), heading="broadcast"):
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
        the heading of its own estimated reference (MATH-NOTES §7); pinned
        robots always use the broadcast one.

    Returns
    -------
    control.NonlinearIOSystem
        Static block; inputs from :func:`controller_inputs`, outputs
        ``w_r, w_l, zeta_dot, z_x, z_y, m_x, m_y, e_x, e_y, fault, det_IJ, det_Q``.

    Examples
    --------
    >>> g = ControllerGains(2.0, 2.0, 1.0, 1.0, (2.0, 3.0), 0.25, 0.75)
    >>> ctrl = make_controller("controller_r1", g)
    >>> ctrl.ninputs, ctrl.noutputs
    (26, 12)
    >>> u = np.zeros(26)
    >>> float(ctrl.output(0.0, [], u)[9])    # zero inputs (python-control's first pass): a flag, no NaN
    3.0
    """
    neighbors = tuple((str(j), float(w)) for j, w in neighbors)
    for j, w in neighbors:
        if not (np.isfinite(w) and w > 0):
            raise ValueError(f"{name}: weight of neighbour {j!r} must be > 0, got {w!r}")
    if heading not in ("broadcast", "estimated"):
        raise ValueError(f"{name}: heading must be 'broadcast' or 'estimated', got {heading!r}")
    estimated = heading == "estimated" and not gains.pinned
    names = controller_inputs([j for j, _ in neighbors], gains.pinned, heading)
    n_fixed = len(OWN_INPUTS) + len(FIELD_INPUTS) + len(REFERENCE_INPUTS)
    i_ref = len(OWN_INPUTS) + len(FIELD_INPUTS)
    i_est = n_fixed
    i_nb = n_fixed + (0 if gains.pinned else len(ESTIMATE_INPUTS)) + (2 if estimated else 0)
    weights = [w for _, w in neighbors]

    def output(t, x, u, params):
        # Python floats: faster scalar arithmetic, and an overflow gives inf, not a warning
        u = u.tolist() if isinstance(u, np.ndarray) else [float(v) for v in u]
        own = u[: len(OWN_INPUTS)]
        field = u[len(OWN_INPUTS) : i_ref]
        ref = u[i_ref:n_fixed]
        est = None if gains.pinned else u[i_est : i_est + 4]
        rdd = u[i_est + 4 : i_est + 6] if estimated else None
        neigh = [(w, u[i_nb + 2 * k], u[i_nb + 2 * k + 1]) for k, w in enumerate(weights)]
        return control_law(own, field, ref, est, neigh, gains, rdd)

    return ct.nlsys(None, output, inputs=names, outputs=OUTPUTS, name=name)
