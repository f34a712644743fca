"""Repulsive obstacle field, equations (7)-(8) and MATH-NOTES §10.

For one obstacle with centre c, inner radius r_o, outer radius R_o and
strength zt (the paper's zeta tilde), at distance L = |p - c|:

    B(L) = exp(zt (L - r_o)/(L - R_o))   for r_o < L < R_o,   0 for L >= R_o   (7)
    E(L) = B/(1 - B)                                                        (8)

The field at a point is the vector sum over obstacles of ``E_n(L_n) n_n``
with ``n_n = (p - c_n)/L_n`` pointing away from the obstacle (the reading of
the paper's undefined E_ix, E_iy chosen in MATH-NOTES §10). Its Jacobian is

    J_E = sum_n [ E_n'(L) n n^T + (E_n/L)(I - n n^T) ].

``L <= r_o`` is a collision, not a number: the block then outputs a finite
placeholder (E = J = 0) and counts the obstacle in its ``inside`` output;
the controller turns that into a fault flag, and ``graphs.simulate`` stops
with the robot, the time and the cause.

Signals
-------
inputs  : ``px``, ``py`` (the point where the field is evaluated, s_bar)
outputs : ``Ex``, ``Ey``, ``Jxx``, ``Jxy``, ``Jyx``, ``Jyy``, ``inside``,
          ``m_x``, ``m_y``

``m = p + q - E`` is what the robot's neighbours receive (the terms
``s_bar_j + q_j - E_j`` of z_i). It comes out of this block, not out of the
controller, so that no controller reads another controller: the longest
chain of static blocks stays robot -> transformer -> field -> controller
whatever the number of robots (STYLE.md, "Wiring for speed").
"""

import control as ct
import numpy as np

__all__ = [
    "potential",
    "field_terms",
    "Obstacles",
    "field_output",
    "make_obstacle_field",
    "INPUTS",
    "OUTPUTS",
]

INPUTS = ["px", "py"]
OUTPUTS = ["Ex", "Ey", "Jxx", "Jxy", "Jyx", "Jyy", "inside", "m_x", "m_y"]

# exp(x) underflows to 0 below about -745; below this B is treated as exactly 0.
_EXP_FLOOR = -700.0


class Obstacles:
    """Immutable, vectorised set of circular obstacles.

    Parameters
    ----------
    centers : array_like, shape (n, 2)
    inner_radius, outer_radius, strength : array_like, shape (n,) or scalar

    Examples
    --------
    >>> obs = Obstacles([[18.0, 6.2], [37.0, -2.4]], 0.5, 2.0, 1.0)
    >>> len(obs), obs.inner_radius.tolist()
    (2, [0.5, 0.5])
    >>> len(Obstacles.none())
    0
    """

    __slots__ = ("centers", "inner_radius", "outer_radius", "strength")

    def __init__(self, centers, inner_radius, outer_radius, strength=1.0):
        c = np.asarray(centers, dtype=float).reshape(-1, 2)
        n = c.shape[0]
        r = np.broadcast_to(np.asarray(inner_radius, dtype=float), (n,)).copy()
        R = np.broadcast_to(np.asarray(outer_radius, dtype=float), (n,)).copy()
        z = np.broadcast_to(np.asarray(strength, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(c)):
            raise ValueError("obstacle centers must be finite")
        if np.any(~np.isfinite(r) | (r <= 0)):
            raise ValueError("obstacle inner_radius must be finite and > 0")
        if np.any(~np.isfinite(R) | (R <= r)):
            raise ValueError("obstacle outer_radius must be finite and > inner_radius")
        if np.any(~np.isfinite(z) | (z <= 0)):
            raise ValueError("obstacle strength must be finite and > 0")
        for a in (c, r, R, z):
            a.setflags(write=False)
        self.centers, self.inner_radius, self.outer_radius, self.strength = c, r, R, z

    @classmethod
    def none(cls):
        """The empty obstacle set."""
        return cls(np.zeros((0, 2)), np.zeros(0), np.ones(0), np.ones(0))

    def __len__(self):
        return self.centers.shape[0]

    def __repr__(self):
        return f"Obstacles(n={len(self)})"


def potential(L, inner_radius, outer_radius, strength=1.0):
    """E(L) of (8) and dE/dL, elementwise; ``nan``-free.

    Returns ``(E, dE, inside)`` where ``inside`` is True where ``L <= r_o``
    (there E and dE are set to 0: a collision is a flag, not a number).

    Examples
    --------
    >>> E, dE, inside = potential(np.array([0.4, 1.0, 2.0, 3.0]), 0.5, 2.0, 1.0)
    >>> inside.tolist()
    [True, False, False, False]
    >>> E[2:].tolist(), dE[2:].tolist()        # exactly 0 at and beyond R_o
    ([0.0, 0.0], [0.0, 0.0])
    >>> B = np.exp((1.0 - 0.5) / (1.0 - 2.0))
    >>> bool(np.isclose(E[1], B / (1 - B)))
    True
    """
    L = np.asarray(L, dtype=float)
    r = np.asarray(inner_radius, dtype=float)
    R = np.asarray(outer_radius, dtype=float)
    z = np.asarray(strength, dtype=float)
    L, r, R, z = np.broadcast_arrays(L, r, R, z)
    inside = L <= r
    ring = (L > r) & (L < R)
    E = np.zeros(L.shape)
    dE = np.zeros(L.shape)
    if np.any(ring):
        with np.errstate(over="ignore", divide="ignore"):
            # E overflows to inf only for an absurdly small strength (B = 1 - 1e-308):
            # inf is the answer (the controller reports a non-finite field, fault 4).
            E[ring], dE[ring] = _ring(L[ring], r[ring], R[ring], z[ring])
    return E, dE, inside


def _ring(Lr, rr, RR, zz):
    """E and dE/dL of (8) where r_o < L < R_o."""
    den = Lr - RR  # < 0
    xarg = zz * (Lr - rr) / den  # in (-inf, 0)
    live = xarg > _EXP_FLOOR
    B = np.exp(np.where(live, xarg, _EXP_FLOOR))
    omb = -np.expm1(np.where(live, xarg, _EXP_FLOOR))  # 1 - B, no cancellation
    e = np.where(live, B / omb, 0.0)
    # dB/dL = B zt (r - R)/(L - R)^2 ;  dE/dL = dB/dL / (1 - B)^2
    de = np.where(live, (B / omb) / omb * zz * (rr - RR) / (den * den), 0.0)
    return e, de


def field_terms(px, py, obstacles):
    """Field vector, Jacobian and collision count at one point.

    Returns ``(E, J, inside)`` with ``E`` of shape (2,), ``J`` of shape (2, 2)
    and ``inside`` the number of obstacles whose inner radius contains the point.

    Examples
    --------
    >>> obs = Obstacles([[0.0, 0.0]], 0.5, 2.0, 1.0)
    >>> E, J, inside = field_terms(1.0, 0.0, obs)
    >>> bool(E[0] > 0 and E[1] == 0.0), inside   # pushes away from the centre
    (True, 0)
    >>> E, J, inside = field_terms(5.0, 0.0, obs)
    >>> E.tolist(), J.tolist(), inside
    ([0.0, 0.0], [[0.0, 0.0], [0.0, 0.0]], 0)
    """
    E = np.zeros(2)
    J = np.zeros((2, 2))
    if len(obstacles) == 0:
        return E, J, 0
    d = np.array([px, py]) - obstacles.centers  # (n, 2)
    L = np.hypot(d[:, 0], d[:, 1])
    e, de, ins = potential(L, obstacles.inner_radius, obstacles.outer_radius, obstacles.strength)
    act = (e > 0) & ~ins
    n_inside = int(np.count_nonzero(ins))
    if np.any(act):
        E, J = _field_sum(d[act], L[act], e[act], de[act])
    return E, J, n_inside


def _field_sum(d, La, ea, dea):
    """Sum E_n n and J_E over the active obstacles; inf/nan pass through silently
    (an infinite field is a fault the controller reports, not a warning)."""
    with np.errstate(over="ignore", invalid="ignore"):
        nh = d / La[:, None]
        E = (ea[:, None] * nh).sum(axis=0)
        nn = nh[:, :, None] * nh[:, None, :]  # (k, 2, 2)
        J = (dea[:, None, None] * nn + (ea / La)[:, None, None] * (np.eye(2) - nn)).sum(axis=0)
    return E, J


def field_output(t, x, u, params):
    """Outputs ``Ex, Ey, Jxx, Jxy, Jyx, Jyy, inside, m_x, m_y`` at the input point."""
    E, J, inside = field_terms(u[0], u[1], params["obstacles"])
    qx, qy = params["offset"]
    return np.array([E[0], E[1], J[0, 0], J[0, 1], J[1, 0], J[1, 1], float(inside),
                     u[0] + qx - E[0], u[1] + qy - E[1]])


def make_obstacle_field(name, obstacles=None, offset=(0.0, 0.0)):
    """Static obstacle-field block, (7)-(8).

    Parameters
    ----------
    name : str
        System name, e.g. ``"field_r1"``.
    obstacles : Obstacles, optional
        The obstacles; none by default (then E = J = 0).
    offset : pair of float
        The robot's formation offset q_i, used only for the ``m`` outputs.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``px, py``; outputs ``Ex, Ey, Jxx, Jxy, Jyx, Jyy, inside, m_x, m_y``.

    Examples
    --------
    >>> field = make_obstacle_field("field_r1", Obstacles([[0.0, 0.0]], 0.5, 2.0, 1.0))
    >>> y = field.output(0.0, [], [0.0, 1.0])
    >>> bool(y[1] > 0), float(y[6])
    (True, 0.0)
    >>> float(field.output(0.0, [], [0.1, 0.0])[6])    # inside r_o: flagged, no NaN
    1.0
    """
    obs = Obstacles.none() if obstacles is None else obstacles
    qx, qy = (float(v) for v in offset)
    local = {"obstacles": obs, "offset": (qx, qy)}

    def output(t, x, u, params):
        return field_output(t, x, u, local)

    return ct.nlsys(None, output, inputs=INPUTS, outputs=OUTPUTS, name=name)
