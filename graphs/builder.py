"""The one builder: a digraph and a scenario become the closed loop.

::

    reference ---- s_r, v_r, theta_r, theta_r_dot, rho, rho_dot ----------> controller_i
                                                                        (every robot)
    robot_i --x,y,theta--> transformer_i --sx,sy--> field_i --E, J_E--> controller_i
       ^                      ^    |                   |                   |  |  |
       |                      |    +-- theta_bar, h, dh ------------------>+  |  |
       |                      |                        +-- m_i --> controller_k  |
       |                      |                            (out-neighbours k)    |
       |                      +------------------ zeta_dot ---------------------+
       +------------------------------------------ w_r, w_l --------------------+

    estimator_i <-- z_i, rho -- ;  estimator_i -- a_hat, d_hat --> controller_i
    (only for robots not pinned to the leader, mu_i = 0)

The longest chain of static blocks is transformer -> field -> controller,
whatever the number of robots: neighbours read ``m_j`` from ``field_j``.

With the safety filter (``[safety] avoidance = "cbf"`` or ``"field+cbf"``,
docs/departures.md §16) the controller stops at nu_nom and two blocks sit
between it and the wheels::

    transformer_j --s_bar_j--> barriers_i --rows--> cbf_i --nu--> actuation_i --w_r, w_l--> robot_i
                                                      ^              ^    |
    controller_i ----------------- nu_nom ------------+--- stage ----+    +--zeta_dot--> transformer_i

``barriers_i`` reads transformed points only, so the chain stays short
(transformer -> field -> controller -> cbf -> actuation). In a sampled loop
with delay, s_bar_j is heard through the delay line with m_j. With a lossy
radio (``[network]``, docs/departures.md §23) each edge i <- j has a block
``radio_<i>_<j>`` between ``field_<j>`` (or ``delay_<j>``) and
``controller_<i>``: m_j as received, the last value where the packet is lost;
with the safety filter it carries s_bar_j too, which ``barriers_<i>`` reads
from it (a robot that is not a neighbour is read as without a radio).
A robot whose offset changes (docs/departures.md §21) has a block
``offset_<n>`` (no inputs) whose q_i(t) goes into ``field_<n>`` (m_i carries
it) and whose q_i(t), q_dot_i(t) go into ``controller_<n>``.

Naming
------
Blocks are ``robot_<n>``, ``transformer_<n>``, ``field_<n>``,
``controller_<n>``, ``estimator_<n>`` (robots not pinned to the leader),
``barriers_<n>``, ``cbf_<n>`` and ``actuation_<n>`` (with the safety filter),
``sensor_<n>``, ``delay_<n>`` and ``radio_<i>_<j>`` (sampled), ``offset_<n>`` (an offset
that changes) and one ``reference``. python-control forbids ``.`` in signal names, so the
closed loop's outputs are ``<n>_<signal>`` (``r1_x``, ``r2_a_hat_y``) and the
reference's are ``ref_<signal>`` (``ref_sr_x``); states are
``<block>_<state>`` (``robot_r1_theta``, ``transformer_r2_zeta``).
:func:`robot_signals` reads one robot's signals out of a ``TimeResponseData``.

The per-robot constants live in each block's closure, so python-control's
merged ``params`` namespace cannot mix robots up.
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from blocks.actuation import make_actuation
from blocks.barriers import make_barriers
from blocks.controller import (
    ESTIMATE_INPUTS,
    FIELD_INPUTS,
    NOMINAL_OUTPUTS,
    OUTPUTS as CONTROLLER_OUTPUTS,
    OWN_INPUTS,
    REFERENCE_INPUTS,
    ControllerGains,
    make_controller,
)
from blocks.estimator import STATES as ESTIMATOR_STATES, make_estimator
from blocks.obstacle_field import MOVING_OUTPUTS, make_obstacle_field
from blocks.offsets import OUTPUTS as OFFSET_OUTPUTS, make_offset
from blocks.reference import OUTPUTS as REFERENCE_OUTPUTS, make_reference
from blocks.robot import make_robot
from blocks.delay import make_delay
from blocks.network import Radio, csr_rows, make_radio_link, radio_edges
from blocks.obstacle_field import fold_radius
from blocks.safety import (FOLD_MARGIN, barrier_pad, make_safety_filter, obstacle_barriers,
                           obstacle_clearance, robot_barriers, safety_inputs)
from blocks.safety import inside_polygon, wall_barriers
from blocks.sensor import NoiseTable, make_sensor
from blocks.transformer import make_transformer

from .lemma1 import lemma1_report
from .scenario import Scenario, default_scenario
from .topology import topology as make_topology

__all__ = [
    "FormationInfo",
    "build_formation",
    "initial_state",
    "robot_signals",
    "prepare",
    "controller_gains",
    "uses_field",
    "check_safe_start",
    "barrier_floors",
    "wall_segments",
    "wall_of_segment",
    "ROBOT_OUTPUTS",
]

#: Per-robot outputs of the closed loop, ``<robot>_<signal>``.
ROBOT_OUTPUTS = (
    ["x", "y", "theta", "zeta", "sx", "sy", "theta_bar"]
    + [s for s in CONTROLLER_OUTPUTS]
    + ["Ex", "Ey", "inside"]
)


@dataclass(frozen=True)
class FormationInfo:
    """What the builder knows about the system it built (``sys.formation``).

    Attributes
    ----------
    scenario : Scenario
    topology : graphs.topology.Topology
    lemma1 : graphs.lemma1.Lemma1Report
    P : dict
        The P_i each controller uses, by robot name.
    robots : tuple of str
        Robot names in graph order.
    estimating : tuple of str
        Robots that run an adaptive estimator (mu_i = 0).
    x0 : dict
        Initial state by state name.
    """

    scenario: Scenario
    topology: object
    lemma1: object
    P: dict
    robots: tuple
    estimating: tuple
    x0: dict
    #: Computes the states that follow from the others (a sampled loop's delay
    #: lines start with the first message, sent from the initial pose): called by
    #: :func:`initial_state` after the overrides. None when there are none.
    derived: object = None


def _p_vector(report):
    P = np.asarray(report.P_used, dtype=float)
    return np.diag(P) if P.ndim == 2 else P


def uses_field(scenario):
    """Whether the potential field (7)-(8) acts: ``[safety] avoidance`` "field" or "field+cbf"."""
    safety = getattr(scenario, "safety", None)
    return safety is None or getattr(safety, "field", True)


def controller_gains(scenario, spec, P_i, mu_i):
    """Robot ``spec``'s constants of (13), as every engine gives them to the law.

    The gains k1, k2 and P_i, the pinning mu_i, the offset (its value at t = 0:
    an offset that changes is a time signal of its own, docs/departures.md §21), the wheels, gamma,
    the wheel-speed limit and, in sampled time, the zeta step limit
    ``zeta_step * rate`` (docs/departures.md §13-§14), the adaptation (§15) and
    what is estimated (``reference.estimate``, §22: ``known_a`` for "d").

    Examples
    --------
    >>> sc = default_scenario()
    >>> g = controller_gains(sc, sc.robots[1], 0.5, 0.0)
    >>> g.k1P, g.pinned, g.w_max, g.normalized
    (1.0, False, inf, False)
    """
    ctl = getattr(scenario, "control", None)
    sampled = ctl is not None and ctl.rate is not None
    zd_max = math.inf
    if sampled and ctl.zeta_step is not None:
        zd_max = ctl.zeta_step * ctl.rate
    return ControllerGains(
        k1=scenario.k1, k2=scenario.k2, P=float(P_i), mu=float(mu_i), offset=spec.offset_at(0.0),
        wheel_radius=spec.wheel_radius, half_axle=spec.half_axle, gamma=spec.gamma,
        max_wheel_speed=getattr(spec, "max_wheel_speed", math.inf), zeta_dot_max=zd_max,
        normalized=ctl is not None and getattr(ctl, "adaptation", "paper") == "normalized",
        known_a=getattr(scenario.reference, "estimates", "a+d") == "d")  # §22: d only


def prepare(graph=None, scenario=None, *, obstacles=True, P=None):
    """What both engines start from: ``(scenario, topology, lemma1 report, P vector)``.

    Checks the graph (Assumption 2 and the rest), that its followers are the
    scenario's robots, and runs Lemma 1 with the chosen P (warning when the
    paper's fails and ``auto`` falls back).
    """
    sc = default_scenario() if scenario is None else scenario
    if not obstacles:
        sc = sc.without_obstacles()
    G = sc.graph() if graph is None else graph
    topo = make_topology(G, sc.leader)
    names = [r.name for r in sc.robots]
    if set(topo.followers) != set(names):
        missing = sorted(set(topo.followers) - set(names))
        extra = sorted(set(names) - set(topo.followers))
        raise ValueError(
            "graph followers and scenario robots differ: "
            f"in the graph only: {missing or '-'}; in the scenario only: {extra or '-'}"
        )
    check_safe_start(sc)
    report = lemma1_report(topo, which=P or sc.P)
    return sc, topo, report, _p_vector(report)


def barrier_floors(scenario):
    """Each obstacle's keep-out radius for s_bar beyond its barrier's clearance (§16).

    With ``avoidance = "field+cbf"`` the field acts too, and where its fold
    radius L* (E(L*) = L*, docs/departures.md §10) lies outside an obstacle's
    barrier the filter could hold s_bar on the fold: the barrier then keeps
    s_bar beyond :func:`blocks.obstacle_field.fold_radius` with
    :data:`blocks.safety.FOLD_MARGIN`. 0 for every obstacle otherwise.

    Examples
    --------
    >>> barrier_floors(default_scenario())       # the field alone: no barrier at all
    (0.0, 0.0)
    """
    safety = getattr(scenario, "safety", None)
    if safety is None or not (safety.cbf and safety.field):
        return tuple(0.0 for _ in scenario.obstacles)
    return tuple(fold_radius(o.inner_radius, o.outer_radius, o.strength, FOLD_MARGIN)
                 for o in scenario.obstacles)


def wall_segments(scenario):
    """The segments of the scenario's walls, ``(E, 4)`` rows ``(ax, ay, bx, by)`` (§20).

    Wall by wall, each in order (a closed wall's closing segment last); the
    segment index k of a row is its place here.

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> from graphs.specs import WallSpec
    >>> wall_segments(S(walls=(WallSpec(((0, 0), (1, 0), (1, 2)), closed=True),))).tolist()
    [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 1.0, 2.0], [1.0, 2.0, 0.0, 0.0]]
    """
    rows = [(*a, *b) for w in getattr(scenario, "walls", ()) for a, b in w.segments()]
    return np.array(rows, dtype=float).reshape(-1, 4)


def wall_of_segment(scenario):
    """For each row of :func:`wall_segments`, the index of its wall in ``scenario.walls``."""
    return np.repeat(np.arange(len(scenario.walls)),
                     [len(w.segments()) for w in scenario.walls]).astype(np.intp)


def _check_walls_start(scenario, pts, pad, alpha):
    """Refuse a start whose s_bar is inside a closed wall or within a wall's margin (§20).

    Once, at the start: every robot against every segment (numpy over robots).
    """
    walls = getattr(scenario, "walls", ())
    if not walls:
        return
    names = [r.name for r in scenario.robots]
    sx = np.array([pts[n][0] for n in names], dtype=float)
    sy = np.array([pts[n][1] for n in names], dtype=float)
    p = np.array([pad[n] for n in names], dtype=float)
    for w, wall in enumerate(walls):
        if wall.closed:
            px, py = np.array(wall.points, dtype=float).T
            inside = inside_polygon(sx, sy, px, py)
            if inside.any():
                i = int(np.flatnonzero(inside)[0])
                raise ValueError(f"unsafe start: robot {names[i]}'s transformed point "
                                 f"({sx[i]:.4g}, {sy[i]:.4g}) is inside closed wall {w}")
        for k, (a, b) in enumerate(wall.segments()):
            h = wall_barriers(sx, sy, a[0], a[1], b[0], b[1], p, alpha)[3]
            if (h < 0).any():
                i = int(np.flatnonzero(h < 0)[0])
                raise ValueError(f"unsafe start: robot {names[i]} is within the safety margin of "
                                 f"wall {w} (segment {k}: h = {h[i]:.4g} m < 0: the distance "
                                 f"from s_bar to the wall must be >= body_radius + sqrt(2) "
                                 f"omega1 = {p[i]:.4g} m)")


def check_safe_start(scenario):
    """Refuse a start that violates a barrier of the safety filter (docs/departures.md §16).

    With ``[safety] avoidance`` "cbf" or "field+cbf", every barrier h must be
    >= 0 at t = 0, at the transformed points s_bar of the initial state:
    h = |s_bar_i - c_k| - (r_o,k + rho_i + delta_i) for each obstacle, and for
    each pair of robots within sensing range h = |s_bar_i - s_bar_j| - (rho_i +
    rho_j + delta_i + delta_j). Raises ValueError naming the robot and the
    obstacle or robot; does nothing without the CBF.

    Examples
    --------
    >>> check_safe_start(default_scenario())      # the field only: nothing to check
    """
    safety = getattr(scenario, "safety", None)
    if safety is None or not safety.cbf:
        return
    pts = {r.name: r.s_bar0() for r in scenario.robots}
    pad = {r.name: barrier_pad(r.body_radius, r.omega1) for r in scenario.robots}
    floors = barrier_floors(scenario)
    for r in scenario.robots:
        sx, sy = pts[r.name]
        for k, o in enumerate(scenario.obstacles):
            clear = obstacle_clearance(o.inner_radius, pad[r.name], floors[k])
            h = obstacle_barriers(sx, sy, o.center[0], o.center[1], clear, safety.alpha)[3]
            if h < 0:
                on_floor = floors[k] is not None and floors[k] > 0 and clear == floors[k]
                why = ("the field's fold radius with its margin (field+cbf)" if on_floor
                       else "r_o + body_radius + sqrt(2) omega1")
                raise ValueError(f"unsafe start: robot {r.name} is within the safety margin of "
                                 f"obstacle {k} (h = {h:.4g} m < 0: |s_bar - c| must be >= "
                                 f"{why} = {clear:.4g} m)")
    _check_walls_start(scenario, pts, pad, safety.alpha)
    names = [r.name for r in scenario.robots]
    if len(names) < 2:
        return
    # h < 0 needs |s_bar_i - s_bar_j| < pad_i + pad_j <= 2 max pad: only the pairs that close
    # (a cKDTree, not all N^2 pairs), in scenario order so the first one is reported
    xy = np.array([pts[n] for n in names], dtype=float)
    reach = min(float(safety.sensing_range), 2.0 * max(pad.values()))
    close = cKDTree(xy).query_pairs(reach, output_type="ndarray")
    close = np.sort(close, axis=1)
    for a, b in close[np.lexsort((close[:, 1], close[:, 0]))]:
        ra, rb = names[a], names[b]
        if math.dist(pts[ra], pts[rb]) > safety.sensing_range:
            continue
        h = robot_barriers(*pts[ra], *pts[rb], pad[ra] + pad[rb], safety.alpha)[3]
        if h < 0:
            raise ValueError(f"unsafe start: robots {ra} and {rb} are within each other's "
                             f"safety margin (h = {h:.4g} m < 0: |s_bar_i - s_bar_j| must "
                             f"be >= {pad[ra] + pad[rb]:.4g} m)")


def build_formation(graph=None, scenario=None, *, obstacles=True, P=None, name="formation"):
    """Build the closed loop as one ``control.InterconnectedSystem``.

    Parameters
    ----------
    graph : networkx.DiGraph, optional
        Communication digraph (edge u -> v: v receives u's data; ``weight``
        attribute a_vu, default 1). Defaults to the scenario's ``[graph]``.
        Its followers must be exactly the scenario's robots.
    scenario : Scenario, optional
        Defaults to :func:`graphs.scenario.default_scenario`.
    obstacles : bool
        False switches the potential field off (the paper's Figure 11).
    P : {"auto", "paper", "alternative"}, optional
        Which Lemma 1 P the controllers use; defaults to the scenario's choice.
    name : str
        Name of the interconnected system.

    Returns
    -------
    control.InterconnectedSystem
        With the attribute ``formation`` (:class:`FormationInfo`).

    Examples
    --------
    >>> sys = build_formation()
    >>> sys.formation.robots, sys.formation.estimating
    (('r1', 'r2'), ('r2',))
    >>> sys.nstates      # 3 + 1 per robot, 4 per estimator
    12
    >>> sys.output_labels[:3]
    ['r1_x', 'r1_y', 'r1_theta']
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    sc, topo, report, pvec = prepare(graph, scenario, obstacles=obstacles, P=P)
    cbf = sc.safety.cbf  # §16: barriers_i -> cbf_i between controller_i and actuation_i
    barrier_obstacles = [(o.motion or o.center, o.inner_radius, f)  # every obstacle, field
                         for o, f in zip(sc.obstacles, barrier_floors(sc))]  # or not; §19
    walls = wall_segments(sc)
    obs = sc.obstacle_set() if uses_field(sc) else sc.without_obstacles().obstacle_set()
    ctl_spec = getattr(sc, "control", None)
    T = None if ctl_spec is None or ctl_spec.rate is None else float(ctl_spec.period)
    delay = 0 if T is None else int(ctl_spec.delay_samples)
    noise = None if T is None else NoiseTable(sc.noise.seed, sc.noise.pose_std, len(topo.followers))
    # §23: one radio block per robot-to-robot edge, between the sender (or its delay line)
    # and the receiver's controller; the radio's edge order is L + U's rows
    radio = (Radio(radio_edges(csr_rows(topo.M_sparse)), sc.network)
             if T is not None and sc.network.present else None)
    radio_of = {} if radio is None else {
        (topo.followers[i], topo.followers[j]): e
        for e, (i, j) in enumerate(zip(radio.recv.tolist(), radio.send.tolist()))}
    links = []  # the radio blocks, after the delay lines
    offsets = sc.offset_set(topo.followers)  # q_i(t), §21

    rho, a, d, theta = sc.reference.signal_args
    syslist = [make_reference("reference", rho, a, d, dt=T, theta=theta)]
    delays = []  # sampled: delay lines, after every robot's blocks (the fused state order)
    firsts = []  # their initial states, from the initial state of the rest
    connections = []  # (destination input, source output)
    outputs = []  # (closed-loop label, source output)
    x0 = {}
    estimating = []
    for rname in topo.followers:
        spec = sc.robot(rname)
        i = topo.index[rname]
        mu = float(topo.mu[i])
        nbrs = tuple(topo.neighbors[rname])
        gains = controller_gains(sc, spec, pvec[i], mu)
        rb, tf, fd, ctl, est, sn = (f"{k}_{rname}" for k in ("robot", "transformer", "field",
                                                              "controller", "estimator", "sensor"))
        changes = offsets.changes(i)  # §21: q_i(t) from its own block
        blocks = [
            make_robot(rb, spec.wheel_radius, spec.half_axle, dt=T),
            make_transformer(tf, spec.omega1, spec.omega2, dt=T),
            make_obstacle_field(fd, obs, spec.offset_at(0.0), dt=T, offset_inputs=changes),
            make_controller(ctl, gains, nbrs, heading=sc.reference.heading, dt=T, safety=cbf,
                            lu_row=topo.lu_row(rname), drift=obs.moving, offset=changes),
        ]
        if obs.moving:  # §18: the field's drift w = sum_k J_k c_dot_k
            connections += [(f"{ctl}.{s}", f"{fd}.{s}") for s in MOVING_OUTPUTS]
        if changes:
            ofs = f"offset_{rname}"
            blocks.append(make_offset(ofs, offsets.robot(i), dt=T))
            connections += [(f"{fd}.{s}", f"{ofs}.{s}") for s in ("q_x", "q_y")]
            connections += [(f"{ctl}.{s}", f"{ofs}.{s}") for s in OFFSET_OUTPUTS]
        syslist += blocks
        act = ctl  # the block whose outputs drive the robot and are reported
        if cbf:
            act, brr, flt = f"actuation_{rname}", f"barriers_{rname}", f"cbf_{rname}"
            others = [r for r in sc.robots if r.name != rname]
            nrows = len(barrier_obstacles) + len(others) + len(walls)  # walls: §20
            syslist += [make_barriers(brr, spec, others, barrier_obstacles, sc.safety.alpha,
                                      sc.safety.sensing_range, dt=T, walls=walls),
                        make_safety_filter(flt, nrows, dt=T),
                        make_actuation(act, gains, dt=T)]
            connections += [(f"{brr}.{s}", f"{tf}.{s}") for s in ("sx", "sy")]
            for o in others:  # s_bar_j as heard: like m_j, through the delay line
                src = f"delay_{o.name}" if delay else f"transformer_{o.name}"
                if (rname, o.name) in radio_of:  # §23: a neighbour's, as received on its edge
                    src = f"radio_{rname}_{o.name}"
                connections += [(f"{brr}.{s}_{o.name}", f"{src}.{s}") for s in ("sx", "sy")]
            connections += [(f"{flt}.{s}", f"{brr}.{s}") for s in safety_inputs(nrows)[2:]]
            connections += [(f"{flt}.{s}", f"{ctl}.{s}") for s in ("nu_nom_x", "nu_nom_y")]
            connections += [(f"{act}.{s}", f"{ctl}.{s}") for s in NOMINAL_OUTPUTS]
            connections += [(f"{act}.{s}", f"{flt}.{s}") for s in ("nu_x", "nu_y", "cbf_active")]
        x0.update({f"{rb}_x": spec.pose[0], f"{rb}_y": spec.pose[1],
                   f"{rb}_theta": spec.pose[2], f"{tf}_zeta": spec.zeta})
        # what the controller reads of the pose: the robot itself, or its sensor (sampled)
        pose_src = rb
        if T is not None:
            syslist.append(make_sensor(sn, noise, i, T))
            connections += [(f"{sn}.{s}", f"{rb}.{s}") for s in ("x", "y", "theta")]
            pose_src = sn
        if delay:
            sent = ["m_x", "m_y"] + (["sx", "sy"] if cbf else [])  # s_bar_j too, for the barriers

            # the first message, sent at sample 0 from the measured pose: the blocks' own outputs
            q0 = [float(v[0]) for v in offsets.robot(i).at(0.0)[:2]] if changes else []  # §21

            def first_message(vals, rb=rb, tf=tf, tfb=blocks[1], fdb=blocks[2], i=i, rname=rname,
                              sent=sent, q0=q0):
                pose0 = np.array([vals[f"{rb}_x"], vals[f"{rb}_y"], vals[f"{rb}_theta"]])
                y_tf = tfb.output(0.0, [vals[f"{tf}_zeta"]], [*(pose0 + noise[0][i]), 0.0])
                m0 = fdb.output(0.0, [], [*y_tf[:2], *q0])[6:8]  # m_x, m_y (then w_x, w_y)
                msg = [*m0, *y_tf[:2]]
                return {f"delay_{rname}_{s}_{k}": float(msg[c]) for k in range(1, delay + 1)
                        for c, s in enumerate(sent)}

            firsts.append(first_message)
            dl = make_delay(f"delay_{rname}", sent, delay, T, [0.0] * len(sent))
            delays.append(dl)
            connections += [(f"delay_{rname}.{s}", f"{fd}.{s}") for s in ("m_x", "m_y")]
            if cbf:
                connections += [(f"delay_{rname}.{s}", f"{tf}.{s}") for s in ("sx", "sy")]
        connections += [(f"{rb}.{s}", f"{act}.{s}") for s in ("w_r", "w_l")]
        connections += [(f"{tf}.{s}", f"{pose_src}.{s}") for s in ("x", "y", "theta")]
        connections += [(f"{tf}.zeta_dot", f"{act}.zeta_dot")]
        connections += [(f"{fd}.px", f"{tf}.sx"), (f"{fd}.py", f"{tf}.sy")]
        connections += [(f"{ctl}.theta", f"{pose_src}.theta")]
        connections += [(f"{ctl}.{s}", f"{tf}.{s}") for s in OWN_INPUTS if s != "theta"]
        connections += [(f"{ctl}.{s}", f"{fd}.{s}") for s in FIELD_INPUTS]
        connections += [(f"{ctl}.{s}", f"reference.{s}") for s in REFERENCE_INPUTS]
        sender = "delay" if delay else "field"
        for j, _w in nbrs:
            if radio is not None:  # controller <- radio_<i>_<j> <- sender_<j>
                rl = f"radio_{rname}_{j}"
                carried = ("m_x", "m_y") + (("sx", "sy") if cbf else ())  # s_bar_j: §23
                links.append(make_radio_link(rl, radio, radio_of[rname, j], T, carried))
                connections += [(f"{rl}.{s}", f"{sender}_{j}.{s}") for s in ("m_x", "m_y")]
                if cbf:  # s_bar_j as sent: the transformer's, or the delay line's
                    s_src = f"delay_{j}" if delay else f"transformer_{j}"
                    connections += [(f"{rl}.{s}", f"{s_src}.{s}") for s in ("sx", "sy")]
                if radio.range is not None:  # the true positions, what the radio sees
                    connections += [(f"{rl}.{s}_{w}", f"robot_{who}.{s}") for who, w in
                                    ((rname, "i"), (j, "j")) for s in ("x", "y")]
                connections += [(f"{ctl}.m_x_{j}", f"{rl}.m_x"), (f"{ctl}.m_y_{j}", f"{rl}.m_y")]
                x0.update({f"{rl}_{s}": 0.0 for s in carried})  # sample 0 always delivers
                continue
            connections += [(f"{ctl}.m_x_{j}", f"{sender}_{j}.m_x"),
                            (f"{ctl}.m_y_{j}", f"{sender}_{j}.m_y")]
        outputs += [(f"{rname}_{s}", f"{rb}.{s}") for s in ("x", "y", "theta")]
        outputs += [(f"{rname}_{s}", f"{tf}.{s}") for s in ("zeta", "sx", "sy", "theta_bar")]
        outputs += [(f"{rname}_{s}", f"{act}.{s}") for s in CONTROLLER_OUTPUTS]
        outputs += [(f"{rname}_{s}", f"{fd}.{s}") for s in ("Ex", "Ey", "inside")]
        if not gains.pinned:
            estimating.append(rname)
            syslist.append(make_estimator(est, spec.gamma, dt=T, normalized=gains.normalized,
                                          known_a=gains.known_a))
            connections += [(f"{ctl}.{s}", f"{est}.{s}") for s in ESTIMATE_INPUTS]
            connections += [(f"{est}.{s}", f"{act}.{s}") for s in ("z_x", "z_y")]
            connections += [(f"{est}.{s}", f"reference.{s}") for s in ("rho_x", "rho_y")]
            if sc.reference.heading == "estimated":
                connections += [(f"{ctl}.{s}", f"reference.{s}") for s in ("rho_ddot_x", "rho_ddot_y")]
            outputs += [(f"{rname}_{s}", f"{est}.{s}") for s in ESTIMATOR_STATES]
            x0.update({f"{est}_a_hat_x": spec.a_hat[0], f"{est}_a_hat_y": spec.a_hat[1],
                       f"{est}_d_hat_x": spec.d_hat[0], f"{est}_d_hat_y": spec.d_hat[1]})
    outputs += [(f"ref_{s}", f"reference.{s}") for s in REFERENCE_OUTPUTS]
    syslist += delays
    syslist += links

    sys = ct.interconnect(
        syslist,
        connections=[[dst, src] for dst, src in connections],
        inplist=[],
        inputs=[],
        outlist=[src for _, src in outputs],
        outputs=[lbl for lbl, _ in outputs],
        name=name,
        check_unused=False,
    )
    derived = None
    if firsts:
        def derived(vals, _firsts=tuple(firsts)):
            out = {}
            for f in _firsts:
                out.update(f(vals))
            return out

        x0.update(derived(x0))
    missing = set(sys.state_labels) - set(x0)
    if missing:  # every state must have been set by name above
        raise RuntimeError(f"initial state not assembled for: {sorted(missing)}")
    sys.formation = FormationInfo(
        scenario=sc, topology=topo, lemma1=report,
        P={r: float(pvec[topo.index[r]]) for r in topo.followers},
        robots=tuple(topo.followers), estimating=tuple(estimating), x0=x0, derived=derived,
    )
    return sys


def initial_state(sys, overrides=None):
    """The initial state vector of a built formation, assembled by state name.

    Parameters
    ----------
    sys : control.InterconnectedSystem
        From :func:`build_formation`.
    overrides : dict, optional
        ``{state_name: value}`` to change, e.g. ``{"robot_r1_theta": 0.3}``.

    Examples
    --------
    >>> sys = build_formation()
    >>> x0 = initial_state(sys, {"robot_r1_theta": 0.3})
    >>> float(x0[sys.find_state("robot_r1_theta")]), float(x0[sys.find_state("estimator_r2_a_hat_y")])
    (0.3, 1.2)
    """
    vals = dict(sys.formation.x0)
    for k, v in (overrides or {}).items():
        if k not in vals:
            raise KeyError(f"unknown state {k!r}; states are {sys.state_labels}")
        vals[k] = float(v)
    derive = getattr(sys.formation, "derived", None)
    if derive is not None:
        vals.update(derive(vals))
    return np.array([vals[s] for s in sys.state_labels], dtype=float)


def robot_signals(response, robot):
    """One robot's outputs from a ``TimeResponseData``, as ``{signal: array}``.

    Examples
    --------
    >>> import control as ct
    >>> sys = build_formation()
    >>> resp = ct.input_output_response(sys, [0.0, 0.01], X0=initial_state(sys),
    ...                                 solve_ivp_method="LSODA")
    >>> sorted(robot_signals(resp, "r2"))[:4]
    ['Ex', 'Ey', 'a_hat_x', 'a_hat_y']
    """
    prefix = f"{robot}_"
    out = {}
    for k, lbl in enumerate(response.output_labels):
        if lbl.startswith(prefix):
            out[lbl[len(prefix):]] = np.asarray(response.outputs)[k]
    if not out:
        raise KeyError(f"no signals for robot {robot!r}")
    return out
