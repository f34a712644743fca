"""Barrier-rows block: one robot's constraint rows of the safety filter, docs/departures.md §16.

Robot i's rows ``a . nu >= b`` come from :func:`blocks.safety.obstacle_barriers`
(every obstacle, its inner radius r_o), :func:`blocks.safety.robot_barriers`
(every other robot whose transformed point is within ``sensing_range``) and
:func:`blocks.safety.wall_barriers` (every wall segment within ``sensing_range``,
docs/departures.md §20);
:func:`blocks.safety.pack_constraints` orders them by h and pads the slots of
robots out of range with :data:`blocks.safety.PAD`. The block feeds
:func:`blocks.safety.make_safety_filter`; it reads transformed points only
(the transformers' or, in a sampled loop with delay, the delay lines'), so
the chain of static blocks stays as short as without the filter.

Signals
-------
inputs  : ``sx, sy`` (robot i's s_bar), then ``sx_<j>, sy_<j>`` per other robot
outputs : ``a_x_<k>, a_y_<k>, b_<k>`` for k < K + N - 1 + E (K obstacles, N robots,
          E wall segments)
"""

import numpy as np

from .obstacle_field import Obstacles
from .safety import (barrier_pad, obstacle_barriers, obstacle_clearance, pack_constraints,
                     robot_barriers, safety_inputs, segment_distance, wall_barriers)

__all__ = ["BREAK_TOL", "barrier_broken", "barrier_inputs", "make_barriers"]

#: A barrier row ``a . nu >= b`` is broken by an applied nu when ``a . nu < b - BREAK_TOL``
#: (m/s): far above the filter's own rounding, far below any physical speed.
BREAK_TOL = 1e-6


def barrier_broken(nu_x, nu_y, ax, ay, b, tol=BREAK_TOL):
    """Which robots' applied ``nu`` breaks one of their rows ``a . nu >= b`` (§19).

    ``nu_x, nu_y`` have shape (N,), the rows ``ax, ay, b`` (N, K) (padded slots
    :data:`blocks.safety.PAD` never break). The wheel scaling of §13 keeps a
    still barrier (b <= 0 while h >= 0) but not a moving one: an approaching
    obstacle makes b > 0, and a shortened nu can fall below it.

    Examples
    --------
    >>> ax, ay, b = np.array([[1.0], [1.0]]), np.zeros((2, 1)), np.array([[0.5], [-1.0]])
    >>> barrier_broken(np.array([0.25, 0.25]), np.zeros(2), ax, ay, b).tolist()
    [True, False]
    """
    nu_x, nu_y = np.asarray(nu_x, dtype=float), np.asarray(nu_y, dtype=float)
    if np.size(b) == 0:
        return np.zeros(nu_x.shape, dtype=bool)
    lhs = ax * nu_x[:, None] + ay * nu_y[:, None]
    return np.any(lhs < b - tol, axis=1)


def barrier_inputs(others):
    """Input names: ``sx, sy``, then ``sx_<j>, sy_<j>`` for each name in ``others``.

    Examples
    --------
    >>> barrier_inputs(["r2", "r3"])
    ['sx', 'sy', 'sx_r2', 'sy_r2', 'sx_r3', 'sy_r3']
    """
    names = ["sx", "sy"]
    for j in others:
        names += [f"sx_{j}", f"sy_{j}"]
    return names


def make_barriers(name, robot, others, obstacles, alpha, sensing_range=np.inf, dt=None,
                  walls=None):
    """Static block: robot ``robot``'s barrier rows against ``obstacles`` and ``others``.

    Parameters
    ----------
    name : str
        System name, e.g. ``"barriers_r1"``.
    robot : RobotSpec-like
        The robot (``body_radius`` rho_i and ``omega1``: delta_i = sqrt(2) omega1).
    others : sequence of RobotSpec-like
        Every other robot (``name``, ``body_radius``, ``omega1``).
    obstacles : sequence of (center, inner_radius) or (center, inner_radius, floor)
        Each obstacle's centre (two numbers, or numbers and expressions in t
        for a moving one: the block then evaluates c_k(t), c_dot_k(t) at its
        time t, docs/departures.md §19), inner radius r_o and keep-out floor for s_bar
        (:func:`blocks.safety.obstacle_clearance`; 0 when omitted).
    alpha : float
        The class-K gain (1/s).
    sensing_range : float
        Robots farther apart (between transformed points) ignore each other.
    dt : None, 0, True or float
        The block's time base.
    walls : array of shape (E, 4), optional
        Wall segments ``(ax, ay, bx, by)`` (§20); a segment farther than
        ``sensing_range`` from s_bar gives a padded slot. The block evaluates
        every segment: it is one robot of a small diagram (the fused engines
        search a spatial index instead).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs :func:`barrier_inputs`, outputs the constraint inputs of
        :func:`blocks.safety.safety_inputs` (without ``nu_nom``).

    Examples
    --------
    >>> from types import SimpleNamespace as R
    >>> me, you = R(name="r1", body_radius=0.1, omega1=0.0), R(name="r2", body_radius=0.1, omega1=0.0)
    >>> blk = make_barriers("barriers_r1", me, [you], [((3.0, 4.0), 1.0)], alpha=2.0)
    >>> blk.output(0.0, [], [0.0, 0.0, 0.0, 1.0]).round(6).tolist()    # the robot first (h = 0.8)
    [0.0, -1.0, -0.8, -0.6, -0.8, -7.8]

    A wall from (-1, -0.5) to (1, -0.5), h = 0.5 - 0.1 = 0.4:

    >>> blk = make_barriers("barriers_r1", me, [], [], 2.0, walls=[[-1.0, -0.5, 1.0, -0.5]])
    >>> blk.output(0.0, [], [0.0, 0.0]).round(6).tolist()
    [0.0, 1.0, -0.8]
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    others = list(others)
    pad_i = barrier_pad(robot.body_radius, robot.omega1)
    pads = np.array([barrier_pad(o.body_radius, o.omega1) for o in others], dtype=float)
    obstacles = [(o[0], o[1], o[2] if len(o) > 2 else 0.0) for o in obstacles]
    moving = Obstacles(np.zeros((len(obstacles), 2)), 1.0, 2.0,
                       motion=[o[0] for o in obstacles]) if obstacles else Obstacles.none()
    if moving.moving:  # §19: centres c_k(t), evaluated at the block's time
        centre0 = moving.at(0.0).centers
        obstacles = [((float(c[0]), float(c[1])),) + o[1:] for c, o in zip(centre0, obstacles)]
    cx = np.array([o[0][0] for o in obstacles], dtype=float)
    cy = np.array([o[0][1] for o in obstacles], dtype=float)
    clear = obstacle_clearance(np.array([o[1] for o in obstacles], dtype=float), pad_i,
                               np.array([o[2] for o in obstacles], dtype=float))
    seg = np.zeros((0, 4)) if walls is None else np.asarray(walls, dtype=float).reshape(-1, 4)
    n = len(obstacles) + len(others) + len(seg)
    outputs = safety_inputs(n)[2:]
    rng = float(sensing_range)

    def output(t, x, u, params):
        u = np.asarray(u, dtype=float)
        sx, sy, ox, oy = u[0], u[1], u[2::2], u[3::2]
        if moving.moving:
            now = moving.at(t)
            c, v = now.centers, now.velocities
            ax_o, ay_o, b_o, h_o = obstacle_barriers(sx, sy, c[:, 0], c[:, 1], clear, alpha,
                                                     cdot_x=v[:, 0], cdot_y=v[:, 1])
        else:
            ax_o, ay_o, b_o, h_o = obstacle_barriers(sx, sy, cx, cy, clear, alpha)
        ax_r, ay_r, b_r, h_r = robot_barriers(sx, sy, ox, oy, pad_i + pads, alpha)
        ax_w, ay_w, b_w, h_w = wall_barriers(sx, sy, seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3],
                                             pad_i, alpha)
        near = np.hypot(sx - ox, sy - oy) <= rng
        seen = segment_distance(sx, sy, seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3]) <= rng
        keep = np.concatenate([np.ones(cx.size, dtype=bool), near, seen])[None, :]
        rows = [np.concatenate([np.broadcast_to(a, cx.shape), np.broadcast_to(b, ox.shape),
                                np.broadcast_to(c, seg[:, 0].shape)])[None, :]
                for a, b, c in ((ax_o, ax_r, ax_w), (ay_o, ay_r, ay_w), (b_o, b_r, b_w),
                                (h_o, h_r, h_w))]
        ax, ay, b, _ = pack_constraints(*rows, keep, n)
        return np.column_stack([ax[0], ay[0], b[0]]).reshape(-1)

    return ct.nlsys(None, output, inputs=barrier_inputs([o.name for o in others]),
                    outputs=outputs, name=name, dt=0 if dt is None else dt)
