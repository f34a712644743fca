"""What a run is judged by: formation errors, clearances, wheel speeds.

All errors here are of the *actual* robot position ``s_i`` (not the
transformed point), ``|s_i - s_r + q_i|`` (docs/departures.md §9 for the
paper's measured values). Theorem 1 drives the *transformed* point's error to
zero; the robot itself stays within ``offset_bound = sqrt(2) omega1`` of its
transformed point ((21): ``|s - s_bar| <= sqrt(2) omega1``), so its error
settles at an offset of that order, not below it.
"""

import math

import numpy as np

from blocks.safety import margin

from .engines.barriers import geometry

__all__ = ["formation_error", "formation_errors", "run_formation_errors", "run_lyapunov",
           "collisions", "deadlocks", "run_metrics", "trajectory_columns"]

#: A robot is deadlocked while the filter leaves it less than this share of its
#: nominal speed, that speed is above DEADLOCK_SPEED (m/s), for DEADLOCK_SECONDS.
DEADLOCK_SHARE, DEADLOCK_SPEED, DEADLOCK_SECONDS = 0.01, 0.05, 2.0


def _sig(resp, label):
    return np.asarray(resp.outputs)[resp.output_labels.index(label)]


def formation_errors(response, scenario):
    """``{robot: |s_i - s_r + q_i|}`` over the response's time grid.

    Examples
    --------
    >>> from graphs.builder import build_formation
    >>> from formation.simulate import simulate
    >>> sys = build_formation()
    >>> res = simulate(sys, 1.0, output_step=0.5)
    >>> err = formation_errors(res.response, sys.formation.scenario)
    >>> sorted(err), err["r1"].shape
    (['r1', 'r2'], (3,))
    """
    srx, sry = _sig(response, "ref_sr_x"), _sig(response, "ref_sr_y")
    return {r.name: formation_error(_sig(response, f"{r.name}_x"), _sig(response, f"{r.name}_y"),
                                    srx, sry, r.offset) for r in scenario.robots}


def formation_error(x, y, sr_x, sr_y, offset):
    """``|s_i - s_r + q_i|``: robot i's formation error from its position and the reference.

    Examples
    --------
    >>> float(formation_error(np.array([4.0]), np.array([1.0]), 0.0, 0.0, (-1.0, 3.0))[0])
    5.0
    """
    return np.hypot(np.asarray(x) - sr_x + offset[0], np.asarray(y) - sr_y + offset[1])


def run_formation_errors(run):
    """``{robot: |s_i - s_r + q_i|}`` of a run folder (:func:`formation.run_folder.read_run`)."""
    srx, sry = run.column(run.leader, "x"), run.column(run.leader, "y")
    return {r.name: formation_error(run.column(r.name, "x"), run.column(r.name, "y"), srx, sry,
                                    r.offset) for r in run.scenario.robots}


def run_lyapunov(run, parts=False):
    """V(t) of (16) along a run folder's trajectory (:func:`blocks.lyapunov.lyapunov`).

    Everything is recomputed from ``trajectory.csv`` and ``scenario.toml``
    with the library's equations: the transformed points (5) from x, y,
    theta, zeta; the field (7) at them where it acts; ``m = s_bar + q - E``;
    the estimated reference of the robots that estimate (their ``a_hat``,
    ``d_hat`` columns) and the reference columns of the leader; the P the
    controllers used (Lemma 1, as the builder chooses it). The heading term
    is ``wrap(theta_bar_i - theta_r)`` with the heading robot i tracks (its
    estimate for ``heading = "estimated"``, docs/departures.md §7).

    V is non-increasing along the paper's law (docs/departures.md §5); with wheel
    limits, sampling, noise, delays, the normalized adaptation or the safety
    filter it need not be, and this shows it as it is.

    Returns
    -------
    numpy.ndarray, or (V, tracking) with ``parts``
        V at the run's output times ``run.time``; with ``parts`` also its
        tracking part ``1/2 sum_i (|e_i|^2 + xi_itheta^2)`` (V less the
        estimation errors' term).
    """
    import warnings

    from blocks.controller import wrap_angle
    from blocks.estimator import estimated_reference
    from blocks.lyapunov import lyapunov
    from blocks.obstacle_field import exchanged_point, field_sums
    from blocks.reference import OUTPUTS, heading, reference_tuple
    from blocks.transformer import transformed_pose, transverse_function
    from graphs.builder import prepare, uses_field
    from graphs.lemma1 import Lemma1Warning

    sc = run.scenario
    with warnings.catch_warnings():  # the run already warned about Lemma 1
        warnings.simplefilter("ignore", Lemma1Warning)
        _, topo, _, pvec = prepare(scenario=sc)
    t = run.time
    a, d = sc.reference.a, sc.reference.d
    ref = np.array([reference_tuple(float(tk), sc.reference.rho, a, d) for tk in t]).T
    rho_x, rho_y, rho_dx, rho_dy = (ref[OUTPUTS.index(s)] for s in
                                    ("rho_x", "rho_y", "rho_dot_x", "rho_dot_y"))
    srx, sry = run.column(run.leader, "x"), run.column(run.leader, "y")
    th_r = run.column(run.leader, "theta")
    obstacles = sc.obstacle_set() if uses_field(sc) else None
    rows = {k: [] for k in ("ex", "ey", "xi", "ax", "ay", "dx", "dy")}
    zero = np.zeros_like(t)
    for name in topo.followers:
        r = sc.robot(name)
        h1, h2, h3, *_ = transverse_function(run.column(name, "zeta"), r.omega1, r.omega2)
        sx, sy, tb = transformed_pose(run.column(name, "x"), run.column(name, "y"),
                                      run.column(name, "theta"), h1, h2, h3)
        Ex, Ey = field_sums(sx, sy, obstacles)[:2] if obstacles is not None else (zero, zero)
        mx, my = exchanged_point(sx, sy, r.offset[0], r.offset[1], Ex, Ey)
        heading_r = th_r
        if topo.pinned[topo.index[name]]:
            shx, shy = srx, sry
            est = (zero, zero, zero, zero)
        else:
            ah = [run.column(name, s) for s in ("a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y")]
            shx, shy = estimated_reference(rho_x, rho_y, *ah)
            est = (a[0] - ah[0], a[1] - ah[1], d[0] - ah[2], d[1] - ah[3])
            if sc.reference.heading == "estimated":
                heading_r = heading(rho_dx * ah[0], rho_dy * ah[1], zero, zero)[0]
        for key, v in zip(rows, (mx - shx, my - shy, wrap_angle(tb - heading_r), *est)):
            rows[key].append(v)
    gamma = np.array([sc.robot(n).gamma for n in topo.followers])
    estimates = ~np.array(topo.pinned, dtype=bool)
    args = [np.array(rows[k]) for k in rows]
    V = lyapunov(*args, sc.k1, np.asarray(pvec), gamma, estimates)
    if not parts:
        return V
    return V, lyapunov(*args, sc.k1, np.asarray(pvec), gamma, np.zeros_like(estimates))


def _onsets(t, inside):
    """Times at which ``inside`` becomes True (a contact episode starts)."""
    inside = np.asarray(inside, dtype=bool)
    start = inside & ~np.concatenate([[False], inside[:-1]])
    return [float(v) for v in np.asarray(t)[start]]


def collisions(response, scenario):
    """Contacts judged on the real positions s (docs/departures.md §17).

    Robot i hits obstacle k while ``|s_i - c_k| < r_o,k + body_radius_i``,
    and robot j while ``|s_i - s_j| < body_radius_i + body_radius_j``. One
    entry ``{t, robot, with}`` per contact episode, at its first row of the
    output grid; a pair of robots is listed once (``robot`` first in
    scenario order). ``with`` is ``"obstacle <k>"`` or the other robot's name.

    Examples
    --------
    >>> from formation.simulate import simulate
    >>> from graphs.builder import build_formation
    >>> res = simulate(build_formation(), 1.0, output_step=0.5)
    >>> collisions(res.response, build_formation().formation.scenario)
    []
    """
    t = np.asarray(response.time)
    pos = {r.name: (_sig(response, f"{r.name}_x"), _sig(response, f"{r.name}_y"))
           for r in scenario.robots}
    out = []
    robots = list(scenario.robots)
    for i, r in enumerate(robots):
        x, y = pos[r.name]
        for k, o in enumerate(scenario.obstacles):
            d = np.hypot(x - o.center[0], y - o.center[1])
            out += [{"t": tk, "robot": r.name, "with": f"obstacle {k}"}
                    for tk in _onsets(t, d < o.inner_radius + r.body_radius)]
        for q in robots[i + 1:]:
            d = np.hypot(x - pos[q.name][0], y - pos[q.name][1])
            out += [{"t": tk, "robot": r.name, "with": q.name}
                    for tk in _onsets(t, d < r.body_radius + q.body_radius)]
    return sorted(out, key=lambda c: (c["t"], c["robot"], c["with"]))


def deadlocks(response, scenario):
    """Where the safety filter holds a robot still against its will (docs/departures.md §16).

    A deadlock is a stretch of at least DEADLOCK_SECONDS during which
    ``|nu| < DEADLOCK_SHARE |nu_nom|`` while ``|nu_nom| > DEADLOCK_SPEED``:
    the controller asks to move, the filter allows almost nothing (the known
    limit of reciprocal barriers in symmetric exchanges). One entry
    ``{robot, t_start, t_end}`` per stretch.
    """
    t = np.asarray(response.time)
    out = []
    for r in scenario.robots:
        v, v0 = _sig(response, f"{r.name}_speed"), _sig(response, f"{r.name}_speed_nom")
        stuck = (v0 > DEADLOCK_SPEED) & (v < DEADLOCK_SHARE * v0)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], stuck.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            t0, t1 = float(t[a]), float(t[min(b, t.size - 1)] if b < t.size else t[-1])
            if t1 - t0 >= DEADLOCK_SECONDS:
                out.append({"robot": r.name, "t_start": t0, "t_end": t1})
    return out


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def run_metrics(result, scenario, lemma1=None):
    """The ``metrics.json`` document of a run (see README, "Outputs").

    Parameters
    ----------
    result : formation.simulate.SimulationResult
    scenario : graphs.scenario.Scenario
    lemma1 : graphs.lemma1.Lemma1Report, optional
    """
    resp = result.response
    t = np.asarray(resp.time)
    errs = formation_errors(resp, scenario)
    half = t >= 0.5 * scenario.simulation.t_final
    pos = {r.name: (_sig(resp, f"{r.name}_x"), _sig(resp, f"{r.name}_y")) for r in scenario.robots}
    robots = {}
    for r in scenario.robots:
        e = errs[r.name]
        x, y = pos[r.name]
        clear = []
        for k, o in enumerate(scenario.obstacles):
            d = np.hypot(x - o.center[0], y - o.center[1])
            clear.append({
                "obstacle": k,
                "min_distance_to_center": float(d.min()),
                "inner_radius": o.inner_radius,
                "outer_radius": o.outer_radius,
                "t_at_min": float(t[int(np.argmin(d))]),
            })
        others = [np.hypot(x - pos[o][0], y - pos[o][1]) for o in pos if o != r.name]
        to_each = {o: float(np.hypot(x - pos[o][0], y - pos[o][1]).min())
                   for o in pos if o != r.name}
        wr, wl = _sig(resp, f"{r.name}_w_r"), _sig(resp, f"{r.name}_w_l")
        scale = _sig(resp, f"{r.name}_scale")
        zd_max = _zeta_dot_max(scenario)
        at_limit = (np.abs(_sig(resp, f"{r.name}_zeta_dot")) >= zd_max * (1.0 - 1e-9)
                    if math.isfinite(zd_max) else np.zeros(t.size, dtype=bool))
        dt = np.diff(t)  # each row holds until the next one
        robots[r.name] = {
            "final_error": float(e[-1]),
            "rms_error": _rms(e),
            "rms_error_second_half": _rms(e[half]),
            "max_error_second_half": float(e[half].max()) if np.any(half) else float("nan"),
            "offset_bound": margin(r.omega1),  # |s - s_bar| <= sqrt(2) omega1, (21)
            "min_clearance_to_obstacles": clear,
            "min_distance_to_other_robots": float(min(o.min() for o in others)) if others else None,
            "max_abs_w_r": float(np.abs(wr).max()),
            "max_abs_w_l": float(np.abs(wl).max()),
            "max_wheel_speed": r.max_wheel_speed if math.isfinite(r.max_wheel_speed) else None,
            "body_radius": r.body_radius,
            "saturated_fraction": float(np.mean(scale < 1.0)) if t.size else 0.0,
            "cbf_active_fraction": float(np.mean(_sig(resp, f"{r.name}_cbf_active") > 0))
            if t.size else 0.0,
            "min_distance_to_each_robot": to_each,
            "zeta_dot_at_limit_seconds": float(dt[at_limit[:-1]].sum()) if t.size > 1 else 0.0,
        }
    geo = geometry(scenario, scenario.robots)
    if geo is not None and t.size:  # the smallest barrier value h of each robot over the run
        names = [r.name for r in scenario.robots]
        SX = np.array([_sig(resp, f"{n}_sx") for n in names])
        SY = np.array([_sig(resp, f"{n}_sy") for n in names])
        worst = np.full(len(names), np.inf)
        for k in range(t.size):
            worst = np.minimum(worst, geo.margins(SX[:, k], SY[:, k], SX[:, k], SY[:, k]))
        for n, h in zip(names, worst):
            robots[n]["min_margin"] = float(h)
    fault = result.fault
    doc = {
        "scenario": scenario.source,
        "engine": result.engine,
        "method": result.method,
        "rtol": result.rtol,
        "atol": result.atol,
        "t_final": result.t_final,
        "t_reached": float(t[-1]) if t.size else 0.0,
        "complete": bool(result.complete),
        "fault": None if fault is None else fault.to_dict(),
        "control": scenario.describe_control(),
        "plant": result.extra.get("plant", "exact"),
        "collisions": collisions(resp, scenario),
        "deadlocks": deadlocks(resp, scenario),
        "wall_seconds": result.wall_seconds,
        "nfev": int(result.nfev),
        "steps": int(result.nsteps),
        "obstacles": len(scenario.obstacles),
        "robots": robots,
    }
    doc.update(result.extra.get("plant_metrics", {}))  # what another plant reports of itself
    if lemma1 is not None:
        doc["lemma1"] = lemma1.to_dict()
    return doc


def _zeta_dot_max(scenario):
    ctl = scenario.control
    if ctl.rate is None or ctl.zeta_step is None:
        return math.inf
    return ctl.zeta_step * ctl.rate


def trajectory_columns(response, scenario, estimating):
    """Column names and data of ``trajectory.csv`` (README, "Outputs")."""
    names = ["t"]
    cols = [np.asarray(response.time)]
    for r in scenario.robots:
        sigs = ["x", "y", "theta", "zeta", "w_r", "w_l", "scale", "cbf_active"]
        if r.name in estimating:
            sigs += ["a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y"]
        for s in sigs:
            names.append(f"{r.name}.{s}")
            cols.append(_sig(response, f"{r.name}_{s}"))
    for col, label in REFERENCE_COLUMNS.items():  # the reference s_r, theta_r, as the leader
        names.append(f"{scenario.leader}.{col}")
        cols.append(_sig(response, label))
    return names, np.vstack(cols).T


#: trajectory.csv's ``<leader>.<column>`` columns and the reference outputs they hold.
REFERENCE_COLUMNS = {"x": "ref_sr_x", "y": "ref_sr_y", "theta": "ref_theta_r"}
