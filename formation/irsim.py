"""ir-sim as the plant: this library's sampled controller drives ir-sim's robots.

ir-sim (PyPI ``ir-sim``, the ``[irsim]`` extra, import
``irsim``) is an independent robot simulator: ``diff`` robots integrated by
Euler steps, shapely geometry for the collision checks, behaviours of its own
(``rvo``). This adapter converts, in both directions, and nothing else:

- **The world** (:func:`world_document`, :func:`write_world`): ``step_time``
  = 1/rate; one ``diff`` robot per scenario robot, in the engine's robot
  order (ir-sim ids 0..n-1), a circle of ``body_radius`` (or
  :data:`DEFAULT_BODY` where that is 0) at the initial pose, with
  ``vel_max`` = :data:`VEL_HEADROOM` times what the wheel limit allows
  (none, :data:`UNLIMITED`, without one), so that ir-sim never clips a command and
  the direction-preserving scaling of docs/departures.md §13 stays in
  charge; one static circle obstacle of radius r_o per scenario obstacle,
  named ``obstacle <k>`` as in :func:`formation.metrics.collisions`, at
  c_k(0) (a moving centre, docs/departures.md §18, is moved each step: see
  below); one
  obstacle per wall (docs/departures.md §20), named ``wall <w>``: a closed
  wall as ir-sim's ``polygon`` (a filled area), a polyline as its
  ``linestring``, at ``state [0, 0, 0]`` (ir-sim's default state would shift
  every vertex). ir-sim silently replaces a self-intersecting polygon by its
  bounding box, so :func:`refusal` refuses such a wall. ir-sim tests its
  shapes at the steps only: a robot moving more than its diameter in one
  step could cross a polyline unflagged (the metrics judge on the output grid).
- **Each sample k** (:func:`simulate_irsim`): the robots' poses are read
  from ir-sim (its heading, which ir-sim wraps into [-pi, pi], is unwrapped against the
  last one); :meth:`formation.engines.sampled.SampledFormation.controller_step`
  runs the controller on them, the same call the built-in sampled engine
  makes, with its sensor noise and its delay line; the wheel speeds become
  ``(v, omega)`` by :func:`blocks.robot.body_velocity`; every moving
  obstacle is placed at c_k((k + 1) T) by ``set_state`` (the time the step
  reaches: ir-sim moves the robots, then judges them against the obstacles
  where they now are); ``env.step`` moves the robots;
  :meth:`~formation.engines.sampled.SampledFormation.advance_controller`
  moves the controller's own states (zeta, a_hat, d_hat). The poses come
  from ir-sim, never from this library's model. A moving obstacle has no
  kinematics and no behaviour in ir-sim (it would move it again after
  ``set_state``): it is where c_k(t) says at every step, and only there.
- **Collisions:** the world runs in ir-sim's ``collision_mode:
  unobstructed``: ir-sim tests every robot against every other object and
  sets its flags, but stops no one, so the run goes on as with the built-in
  plant and both verdicts can be compared. ``irsim_collisions`` lists, at
  every step at which ir-sim's flag is set (t = 0 included), one
  ``{t, robot, with}`` per object the robot touches, as ir-sim reports it:
  a pair of robots appears twice per step, once from each side.
  :func:`collision_onsets` reduces that to contact episodes in the form of
  :func:`formation.metrics.collisions`. ir-sim draws a circle as a
  64-gon inscribed in it, so it sees a contact up to 0.12 % of a radius
  later than the exact discs of the metrics.
- **Logs:** ir-sim logs through loguru to stdout. Unless ``verbose``, its
  messages at ERROR and above go to stderr and the rest is dropped (its
  collision warnings are in ``irsim_collisions``); with ``verbose`` it logs
  at INFO to stdout, as ir-sim does by default.

Between samples a row of the trajectory follows ir-sim's own model, one
Euler step of the held wheel speeds (:func:`blocks.robot.euler_step`); at
the samples the rows are ir-sim's poses.

:class:`IrsimPlant` is this loop as a plant of :mod:`formation.plant`: what
:func:`formation.runner.run_scenario` (``formation-sim run --plant irsim``)
is given instead of the built-in model.

:func:`run_rvo` runs the same world with ir-sim's own ``rvo`` behaviour
instead of this library's controller: each robot drives straight to its
final slot s_r(t_final) - q_i, within its wheel limit.
"""

import contextlib
import io
import math
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass

import numpy as np

from blocks.numerics import ARRAYS, unwrap
from blocks.robot import body_velocity, euler_step

from .refusal import MissingExtra, require

__all__ = ["IRSIM_INSTALL", "IrsimUnavailable", "COLLISION_MODE", "DEFAULT_BODY", "VEL_HEADROOM",
           "UNLIMITED", "load_irsim", "refusal", "world_document", "write_world",
           "simulate_irsim", "IrsimPlant", "collision_onsets", "run_rvo", "RvoRun",
           "obstacle_path_points"]

#: What to run when ir-sim is missing.
IRSIM_INSTALL = "pip install 'formation-tf[irsim]'"
#: ir-sim's collision mode here: flags set, nobody stopped.
COLLISION_MODE = "unobstructed"
#: m: the circle of a robot whose body_radius is 0 (ir-sim needs a shape).
DEFAULT_BODY = 0.05
#: ``vel_max`` is this many times what the wheel limit allows: ir-sim never clips.
VEL_HEADROOM = 2.0
#: ``vel_max`` (m/s and rad/s) of a robot without a wheel limit: none (YAML ``.inf``).
UNLIMITED = math.inf


#: ir-sim is missing (:class:`formation.refusal.MissingExtra`); the message names the extra.
IrsimUnavailable = MissingExtra


def load_irsim(verbose=False):
    """The ``irsim`` module, or :class:`formation.refusal.MissingExtra` naming the extra to
    install (:func:`formation.refusal.require`).

    Importing ir-sim tries interactive matplotlib backends and prints each
    failure to stdout; that goes to stderr with ``verbose``, else nowhere,
    and matplotlib's backend is set back to what it was.
    """
    import matplotlib

    backend = matplotlib.get_backend()
    sink = sys.stderr if verbose else io.StringIO()
    with contextlib.redirect_stdout(sink):
        irsim = require("irsim", "irsim", "--plant irsim (ir-sim as the plant)")
    if matplotlib.get_backend() != backend:
        matplotlib.use(backend)
    return irsim


def refusal(scenario, source="<scenario>"):
    """Why ``scenario`` cannot run on the ir-sim plant (one line), or None.

    Examples
    --------
    >>> from graphs.scenario import default_scenario
    >>> refusal(default_scenario(), "paper.toml")
    'paper.toml: --plant irsim: needs a sampled scenario ([control] rate): ir-sim steps in fixed time'
    """
    if scenario.control.rate is None:
        return (f"{source}: --plant irsim: needs a sampled scenario ([control] rate): ir-sim steps "
                "in fixed time")
    try:
        load_irsim()
    except MissingExtra as exc:
        return str(exc)
    problem = _moving_refusal(scenario, source)
    if problem is not None:
        return problem
    from shapely.geometry import Polygon  # ir-sim's own dependency

    for w, wall in enumerate(getattr(scenario, "walls", ())):
        if wall.closed and not Polygon(wall.points).is_valid:
            return (f"{source}: --plant irsim: walls[{w}] is a self-intersecting polygon, which "
                    "ir-sim would replace by its bounding box")
    return None


def _moving_refusal(scenario, source):
    """A moving centre that ir-sim's last step cannot place (one line), or None.

    ir-sim's step after the last sample reaches t = n T, past ``t_final`` by
    up to one period, where the scenario's own probe (the output grid and the
    sample times) has not looked: a centre must be finite there too.

    Examples
    --------
    >>> from pathlib import Path
    >>> from graphs.scenario import load_scenario
    >>> example = Path(__file__).resolve().parents[1] / "examples" / "person_crossing.toml"
    >>> doc = load_scenario(example).to_document()
    >>> doc["simulation"]["t_final"] = 2.0
    >>> doc["obstacles"][1]["center"] = ["2.1", "-6 + sqrt(2.01 - t)"]
    >>> from graphs.scenario import parse_scenario
    >>> _moving_refusal(parse_scenario(doc, source="p.toml"), "p.toml")
    "p.toml: obstacles[1].center[1]: --plant irsim places the obstacle at t = 2.02 s (the last step's end): not finite at t=2.02 in '-6 + sqrt(2.01 - t)'"
    """
    if not getattr(scenario, "moving_obstacles", False):
        return None
    from blocks.expressions import ExpressionError

    T = float(scenario.control.period)
    n = int(math.floor(float(scenario.simulation.t_final) / T + 1e-9)) + 1  # the samples
    times = np.arange(n + 1) * T
    for k, o in enumerate(scenario.obstacles):
        for j, f in enumerate(getattr(o, "motion", None) or ()):
            if not callable(getattr(f, "d1", None)):
                continue
            try:
                f(times)
            except ExpressionError as exc:
                return (f"{source}: obstacles[{k}].center[{j}]: --plant irsim places the "
                        f"obstacle at t = {times[-1]:g} s (the last step's end): {exc}")
    return None


def _robot_limits(spec):
    """``(v_max, omega_max)`` the wheel limit allows (inf without one), by (2)."""
    w = spec.max_wheel_speed
    if not math.isfinite(w):
        return math.inf, math.inf
    return body_velocity(w, w, spec.wheel_radius, spec.half_axle)[0], \
        body_velocity(w, -w, spec.wheel_radius, spec.half_axle)[1]


def _slots(eng, t_final, count=200):
    """Every robot's slot s_r(t) - q_i at ``count`` times over the run: (x, y) pairs."""
    sc = eng.formation.scenario
    out = []
    times = np.linspace(0.0, t_final, count)
    qx, qy = sc.offset_set().paths(times)  # q_i(t), docs/departures.md §21
    for k, t in enumerate(times):
        sr = eng.reference(float(t))
        out += [(sr[0] - qx[i, k], sr[1] - qy[i, k]) for i in range(len(sc.robots))]
    return out


def obstacle_path_points(scenario, t_final, count=200):
    """Points on every obstacle's disc (c_k(t) +- R_o) over [0, t_final] when some centre
    moves: what the world's extent must cover besides :func:`world_document`'s own (its
    ``slots``); none when every obstacle is still.

    Examples
    --------
    >>> from pathlib import Path
    >>> from graphs.scenario import load_scenario
    >>> example = Path(__file__).resolve().parents[1] / "examples" / "person_crossing.toml"
    >>> pts = obstacle_path_points(load_scenario(example), 10.0, count=2)
    >>> [(round(x, 6), round(y, 6)) for x, y in pts]   # the box (4, 1.1) +- 1, the person
    ... # (2.1, -6 + 0.9 t) +- 0.6, at t = 0 and 10
    [(3.0, 0.1), (3.0, 0.1), (5.0, 2.1), (5.0, 2.1), (1.5, -6.6), (1.5, 2.4), (2.7, -5.4), (2.7, 3.6)]
    """
    if not getattr(scenario, "moving_obstacles", False):
        return []
    cx, cy = scenario.obstacle_set().paths(np.linspace(0.0, float(t_final), count))
    out = []
    for k, o in enumerate(scenario.obstacles):
        for s in (-1.0, 1.0):
            out += list(zip((cx[k] + s * o.outer_radius).tolist(),
                            (cy[k] + s * o.outer_radius).tolist()))
    return out


def _moving_obstacles(env, scenario):
    """``[(k, ir-sim object)]`` of the obstacles whose centre moves (§18), by their names."""
    motion = [getattr(o, "motion", None) for o in scenario.obstacles]
    moving = [k for k, m in enumerate(motion) if m is not None]
    return [(k, env.get_object_by_name(f"obstacle {k}")) for k in moving]


def _place_obstacles(movers, centres, j):
    """Put each moving obstacle at its centre of column ``j`` of ``centres`` ((cx, cy), (K, T))."""
    cx, cy = centres
    for k, ob in movers:
        ob.set_state([float(cx[k, j]), float(cy[k, j]), 0.0])  # exactly 3 floats


def world_document(scenario, order=None, *, goals=None, slots=None):
    """The ir-sim world of a sampled scenario, as the dict its YAML file holds.

    Parameters
    ----------
    scenario : graphs.scenario.Scenario
        With ``[control] rate``.
    order : sequence of str, optional
        Robot names in ir-sim's id order (the engine's); default the scenario's.
    goals : dict, optional
        ``{robot: (x, y)}``: give each robot ir-sim's ``rvo`` behaviour towards
        that goal, with ``vel_max`` the wheel limit itself (ir-sim then keeps
        its behaviour within it) instead of a headroom above it.
    slots : sequence of (x, y), optional
        Points the world's extent must cover besides the starts and the
        obstacles (e.g. the slots over the run). The extent only frames
        ir-sim's figure: ir-sim keeps no robot inside it.

    Examples
    --------
    >>> from graphs.scenario import default_scenario, parse_scenario
    >>> doc = default_scenario().to_document()
    >>> doc["control"] = {"rate": 50.0}
    >>> w = world_document(parse_scenario(doc, source="p"))
    >>> w["world"]["step_time"], w["world"]["collision_mode"], len(w["robot"]), len(w["obstacle"])
    (0.02, 'unobstructed', 2, 2)
    >>> w["robot"][0]["kinematics"], w["robot"][0]["shape"], w["robot"][0]["state"]
    ({'name': 'diff'}, {'name': 'circle', 'radius': 0.05}, [1.0, 1.0, 1.0])
    >>> w["obstacle"][1]["name"], w["obstacle"][1]["shape"], w["obstacle"][1]["state"]
    ('obstacle 1', {'name': 'circle', 'radius': 0.5}, [37.0, -2.4, 0.0])
    """
    if scenario.control.rate is None:
        raise ValueError(f"{scenario.source}: the ir-sim plant needs [control] rate")
    T = float(scenario.control.period)
    names = [r.name for r in scenario.robots] if order is None else list(order)
    pts = [(r.pose[0], r.pose[1]) for r in scenario.robots]
    pts += [(o.center[0] + s * o.outer_radius, o.center[1] + s * o.outer_radius)
            for o in scenario.obstacles for s in (-1.0, 1.0)]
    pts += [tuple(q) for w in getattr(scenario, "walls", ()) for q in w.points]
    pts += list(slots or []) + list((goals or {}).values())
    P = np.array(pts, dtype=float).reshape(-1, 2)
    lo, hi = P.min(axis=0) - 1.0, P.max(axis=0) + 1.0
    robots = []
    for name in names:
        spec = scenario.robot(name)
        v_lim, w_lim = _robot_limits(spec)
        item = {
            "name": name,
            "kinematics": {"name": "diff"},
            "shape": {"name": "circle",
                      "radius": float(spec.body_radius if spec.body_radius > 0 else DEFAULT_BODY)},
            "state": [float(v) for v in spec.pose],
        }
        if goals is None:
            vel = [UNLIMITED if not math.isfinite(v) else VEL_HEADROOM * v for v in (v_lim, w_lim)]
        else:
            vel = [1.0, 1.0] if not math.isfinite(v_lim) else [v_lim, w_lim]  # ir-sim's default
            gx, gy = goals[name]
            item["goal"] = [float(gx), float(gy), float(spec.pose[2])]
            item["behavior"] = {"name": "rvo", "vxmax": vel[0], "vymax": vel[0]}
        item["vel_max"] = [float(v) for v in vel]
        item["vel_min"] = [-float(v) for v in vel]
        robots.append(item)
    return {
        "world": {
            "height": float(hi[1] - lo[1]),
            "width": float(hi[0] - lo[0]),
            "offset": [float(lo[0]), float(lo[1])],
            "step_time": T,
            "sample_time": T,
            "collision_mode": COLLISION_MODE,
            "control_mode": "auto",
        },
        "robot": robots,
        "obstacle": [{"name": f"obstacle {k}", "shape": {"name": "circle",
                                                         "radius": float(o.inner_radius)},
                      "state": [float(o.center[0]), float(o.center[1]), 0.0]}
                     for k, o in enumerate(scenario.obstacles)] + _wall_obstacles(scenario),
    }


def _wall_obstacles(scenario):
    """ir-sim obstacles of the walls (§20): ``polygon`` when closed, else ``linestring``.

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> from graphs.specs import WallSpec
    >>> _wall_obstacles(S(walls=(WallSpec(((4, 5), (4, 7), (6, 7))),)))
    [{'name': 'wall 0', 'shape': {'name': 'linestring', 'vertices': [[4.0, 5.0], [4.0, 7.0], [6.0, 7.0]]}, 'state': [0.0, 0.0, 0.0]}]
    """
    return [{"name": f"wall {w}",
             "shape": {"name": "polygon" if wall.closed else "linestring",
                       "vertices": [[float(x), float(y)] for x, y in wall.points]},
             "state": [0.0, 0.0, 0.0]}  # not ir-sim's default [1, 1, 0]: it shifts the vertices
            for w, wall in enumerate(getattr(scenario, "walls", ()))]


def write_world(document, folder):
    """Write a :func:`world_document` as ``<folder>/formation.yaml``; its path."""
    import yaml  # ir-sim's own dependency (PyYAML)

    path = os.path.join(folder, "formation.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(document, fh, sort_keys=False)
    return path


def _make_env(irsim, document, verbose):
    """A headless ir-sim environment of ``document``, logging as the module docstring says."""
    with tempfile.TemporaryDirectory(prefix="formation-irsim-") as tmp:
        path = write_world(document, tmp)
        with contextlib.redirect_stdout(sys.stdout if verbose else sys.stderr):
            # loguru keeps the stream it is given: the console sink is stderr unless verbose
            env = irsim.make(path, headless=True, log_level="INFO" if verbose else "ERROR")
    return env


def _flags(env, t):
    """ir-sim's collision flags after a step: one entry per (robot, object touched)."""
    return [{"t": t, "robot": r.name, "with": o.name}
            for r in env.robot_list if r.collision_flag for o in r.collision_obj]


def collision_onsets(irsim_collisions, scenario, period):
    """ir-sim's flags as contact episodes, in the form of :func:`formation.metrics.collisions`.

    A pair of robots is listed once (``robot`` first in scenario order); an
    episode starts at a step whose flag was not set one ``period`` earlier.

    Examples
    --------
    >>> from graphs.scenario import default_scenario
    >>> flags = [{"t": 0.1, "robot": "r2", "with": "r1"}, {"t": 0.1, "robot": "r1", "with": "r2"},
    ...          {"t": 0.2, "robot": "r1", "with": "r2"}, {"t": 0.5, "robot": "r1", "with": "r2"},
    ...          {"t": 0.5, "robot": "r2", "with": "obstacle 0"}]
    >>> collision_onsets(flags, default_scenario(), 0.1)
    [{'t': 0.1, 'robot': 'r1', 'with': 'r2'}, {'t': 0.5, 'robot': 'r1', 'with': 'r2'}, {'t': 0.5, 'robot': 'r2', 'with': 'obstacle 0'}]
    """
    rank = {r.name: k for k, r in enumerate(scenario.robots)}
    steps = {}
    for c in irsim_collisions:
        a, b = c["robot"], c["with"]
        if b in rank and rank[b] < rank[a]:
            a, b = b, a
        steps.setdefault((a, b), set()).add(int(round(c["t"] / period)))
    out = []
    for (a, b), ks in steps.items():
        out += [{"t": k * period, "robot": a, "with": b} for k in sorted(ks) if k - 1 not in ks]
    return sorted(out, key=lambda c: (c["t"], rank.get(c["robot"], 0), c["with"]))


def _unwrap(theta_irsim, theta_prev):
    """ir-sim's heading (wrapped) as the continuous heading closest to the last one."""
    return unwrap(np.asarray(theta_irsim, dtype=float), theta_prev, ARRAYS)


def simulate_irsim(eng, t_final=None, *, output_step=None, x0=None, verbose=False):
    """Run a sampled loop's controller on ir-sim's robots: a :class:`formation.simulate.SimulationResult`.

    Parameters
    ----------
    eng : formation.engines.sampled.SampledFormation
        The sampled loop (``build_system("fused", ..., scenario)`` for a
        scenario with ``[control] rate``): its controller runs, its robot
        model does not.
    t_final, output_step : float, optional
        Default the scenario's.
    x0 : array_like, optional
        Initial state (default the engine's; ir-sim starts from the
        scenario's poses, so a different pose here is refused).
    verbose : bool
        ir-sim's own log at INFO on stdout.

    Returns
    -------
    SimulationResult
        The same outputs as the built-in plant's (:func:`formation.simulate.simulate`),
        ``extra["plant"] = "irsim"`` and ``extra["plant_metrics"]`` with
        ``irsim_collisions``, ``irsim_collision_onsets``, ``irsim_version`` and
        ``irsim_collision_mode`` (what ``metrics.json`` adds). A controller
        fault stops the run there, as in the built-in plant (``complete`` is
        False).
    """
    from .engines.sampled import SAMPLE_SIGNALS, Link
    from .simulate import BarrierViolationWarning, sample_count, sampled_result, violation_message

    if not (getattr(eng, "sampled", False) and hasattr(eng, "controller_step")):
        raise ValueError("the ir-sim plant needs the fused engine's sampled loop (a scenario with "
                         "[control] rate)")
    sc = eng.formation.scenario
    t_final = float(sc.simulation.t_final if t_final is None else t_final)
    step = float(sc.simulation.output_step if output_step is None else output_step)
    irsim = load_irsim(verbose)
    T, n = eng.period, sample_count(t_final, eng.period)
    names = list(eng.formation.robots)
    specs = [sc.robot(r) for r in names]
    st = eng.state_labels.index
    ix = {s: np.array([st(f"robot_{r}_{s}") for r in names]) for s in ("x", "y", "theta")}
    r_, b_ = np.array([s.wheel_radius for s in specs]), np.array([s.half_axle for s in specs])
    X = np.array(eng.x0 if x0 is None else x0, dtype=float)
    start = np.array([s.pose for s in specs], dtype=float)
    if not np.array_equal(np.stack([X[ix[s]] for s in ("x", "y", "theta")], axis=1), start):
        raise ValueError("the ir-sim plant starts from the scenario's poses; x0 moves a robot")
    env = _make_env(irsim, world_document(
        sc, names, slots=_slots(eng, t_final) + obstacle_path_points(sc, t_final)), verbose)
    t0 = time.perf_counter()
    eng.barrier_violations = np.zeros(eng.n, dtype=int)  # counted by controller_step (§19)
    try:
        robots = env.robot_list
        if [r.name for r in robots] != names:  # ids 0..n-1 are the robots, in the world's order
            raise RuntimeError(f"ir-sim's robots {[r.name for r in robots]} are not {names}")
        ids = [r.id for r in robots]
        movers = _moving_obstacles(env, sc)  # §18: placed at c_k(t) before every step
        centres = sc.obstacle_set().paths(np.arange(n + 1) * T) if movers else None
        link = Link(eng.delay)
        S_ = {s: k for k, s in enumerate(SAMPLE_SIGNALS)}
        env.refresh()  # the status (collision flags) at t = 0
        flags = _flags(env, 0.0)
        states, sigs, kf = [], [], None
        for k in range(n + 1):
            if k:
                pose = np.array([r.state[:3, 0] for r in robots], dtype=float)
                X[ix["x"]], X[ix["y"]] = pose[:, 0], pose[:, 1]
                X[ix["theta"]] = _unwrap(pose[:, 2], X[ix["theta"]])
            states.append(X.copy())
            if k == n:
                break
            sig = eng.controller_step(k, X, link)
            sigs.append(sig)
            if sig[S_["fault"]].any():
                kf = k
                break
            v, om = body_velocity(sig[S_["w_r"]], sig[S_["w_l"]], r_, b_)
            cmd = np.stack([v, om], axis=1)
            if movers:  # where the obstacles are at the time this step reaches, t = (k + 1) T
                _place_obstacles(movers, centres, k + 1)
            env.step([c.reshape(2, 1) for c in cmd], action_id=ids)
            done = np.array([r.velocity[:2, 0] for r in robots], dtype=float)
            if not np.allclose(done, cmd, rtol=1e-12, atol=0.0):
                bad = names[int(np.argmax(np.abs(done - cmd).max(axis=1)))]
                raise RuntimeError(f"ir-sim did not apply robot {bad}'s command (v, omega) at "
                                   f"t = {k * T:g} s: clipped by its vel_max?")
            flags += _flags(env, (k + 1) * T)
            X = eng.advance_controller(X, sig, T)
        version = irsim.__version__
    finally:
        env.end(0)
    Xs = np.column_stack(states)
    if sigs:
        S = np.stack(sigs, axis=2)
        Y = eng.outputs_at_samples(np.arange(S.shape[2]) * T, Xs[:, :S.shape[2]], S)
    else:
        Y = np.zeros((eng.noutputs, 0))
    report = {"irsim_version": version, "irsim_collision_mode": COLLISION_MODE,
              "irsim_collisions": flags, "irsim_collision_onsets": collision_onsets(flags, sc, T)}
    extra = {"plant": "irsim", "plant_metrics": report}
    if getattr(sc, "moving_obstacles", False) and sc.safety.cbf:  # §19, per sample, as built in
        extra["barrier_violations"] = dict(zip(names, eng.barrier_violations.tolist()))
        if any(extra["barrier_violations"].values()):
            warnings.warn(violation_message(extra["barrier_violations"], "samples"),
                          BarrierViolationWarning, stacklevel=2)
    res = sampled_result(eng, t_final, step, Xs, Y, kf, t0, motion=euler_step, extra=extra)
    res.method = f"sampled at {1 / T:g} Hz, ir-sim {version} plant"
    return res


class IrsimPlant:
    """ir-sim's robots as the plant of a run (:class:`formation.plant.Plant`).

    ``simulate`` is :func:`simulate_irsim`, with the scenario's ``t_final``
    and output step; ``verbose`` shows ir-sim's own log. ir-sim draws no
    progress bar, so ``progress`` is ignored.

    Examples
    --------
    >>> from formation.engines import build_system
    >>> from formation.plant import Plant
    >>> from graphs.scenario import default_scenario
    >>> plant = IrsimPlant()
    >>> isinstance(plant, Plant), plant.name
    (True, 'irsim')
    >>> plant.refusal(build_system("fused", None, default_scenario()))
    '<default:paper.toml>: --plant irsim: needs a sampled scenario ([control] rate): ir-sim steps in fixed time'
    """

    name = "irsim"

    def __init__(self, verbose=False):
        self.verbose = bool(verbose)

    def refusal(self, system):
        """Why ir-sim cannot be this loop's plant (one line), or None: the loop must be the
        sampled controller (the fused engine on a scenario with ``[control] rate``) and
        ir-sim installed."""
        sc = system.formation.scenario
        problem = refusal(sc, sc.source)
        if problem is None and not hasattr(system, "controller_step"):
            problem = (f"{sc.source}: --plant irsim: runs the fused engine's sampled controller, "
                       f"not the {system.engine} engine")
        return problem

    def simulate(self, system, *, progress=False):
        """:func:`simulate_irsim` of ``system``: a :class:`formation.simulate.SimulationResult`."""
        return simulate_irsim(system, verbose=self.verbose)

    def __repr__(self):
        return f"IrsimPlant(verbose={self.verbose})"


@dataclass
class RvoRun:
    """A run of ir-sim's own ``rvo`` behaviour (:func:`run_rvo`).

    ``response`` holds, at the steps ``t``, the outputs ``<robot>_x``,
    ``_y``, ``_theta`` and the reference's ``ref_<signal>``, under the labels
    of a formation run, so :func:`formation.metrics.formation_errors` and
    :func:`formation.metrics.collisions` read it as they read one. ``goals``
    is ``{robot: (x, y)}``, ``irsim_collisions`` as in :func:`simulate_irsim`,
    ``wall_seconds`` the stepping time.
    """

    response: object
    goals: dict
    irsim_collisions: list
    wall_seconds: float
    irsim_version: str = ""

    @property
    def t(self):
        return self.response.time

    def signal(self, label):
        """One output by its label, e.g. ``"r1_x"``."""
        return np.asarray(self.response.outputs)[self.response.output_labels.index(label)]


def run_rvo(scenario, t_final=None, *, verbose=False):
    """ir-sim's ``rvo`` behaviour driving each robot straight to its final slot.

    ``scenario`` needs ``[control] rate`` (ir-sim's step). The world of
    :func:`world_document` with each robot's goal at
    s_r(t_final) - q_i and ``vel_max`` its wheel limit (ir-sim's default
    1 m/s, 1 rad/s without one); ir-sim then moves every robot itself. A
    moving obstacle is placed at c_k(t) before each step as in
    :func:`simulate_irsim` (ir-sim's ``rvo`` sees it as a still object that
    is somewhere else at every step).
    What an ir-sim user would do instead of a formation controller.
    """
    from .engines import build_system

    irsim = load_irsim(verbose)
    t_final = float(scenario.simulation.t_final if t_final is None else t_final)
    T = float(scenario.control.period)
    eng = build_system("fused", None, scenario)  # for its reference s_r(t) only
    sr = eng.reference(t_final)
    qx, qy = scenario.offset_set().paths([t_final])[:2]  # the final slots, q_i(t_final) (§21)
    goals = {r.name: (sr[0] - float(qx[i, 0]), sr[1] - float(qy[i, 0]))
             for i, r in enumerate(scenario.robots)}
    names = [r.name for r in scenario.robots]
    env = _make_env(irsim, world_document(
        scenario, names, goals=goals,
        slots=_slots(eng, t_final) + obstacle_path_points(scenario, t_final)), verbose)
    n = int(math.floor(t_final / T + 1e-9))
    t0 = time.perf_counter()
    try:
        robots = env.robot_list
        movers = _moving_obstacles(env, scenario)  # placed at c_k(t), as in simulate_irsim
        centres = scenario.obstacle_set().paths(np.arange(n + 1) * T) if movers else None
        env.refresh()
        flags = _flags(env, 0.0)
        poses = [np.array([r.state[:3, 0] for r in robots], dtype=float)]
        for k in range(n):
            if movers:
                _place_obstacles(movers, centres, k + 1)
            env.step()
            poses.append(np.array([r.state[:3, 0] for r in robots], dtype=float))
            flags += _flags(env, (k + 1) * T)
        version = irsim.__version__
    finally:
        env.end(0)
    wall = time.perf_counter() - t0
    from blocks.reference import OUTPUTS
    from control import TimeResponseData

    P = np.array(poses)  # (K, robots, 3)
    for k in range(1, P.shape[0]):  # ir-sim wraps its heading: the continuous one, as above
        P[k, :, 2] = _unwrap(P[k, :, 2], P[k - 1, :, 2])
    t = np.arange(n + 1) * T
    labels = [f"{m}_{s}" for m in names for s in ("x", "y", "theta")]
    labels += [f"ref_{s}" for s in OUTPUTS]
    Y = np.vstack([P.reshape(n + 1, -1).T, np.array([eng.reference(tk) for tk in t]).T])
    resp = TimeResponseData(t, Y, None, None, output_labels=labels, title="ir-sim rvo",
                            sysname="irsim_rvo", issiso=False)
    return RvoRun(response=resp, goals=goals, irsim_collisions=flags, wall_seconds=wall,
                  irsim_version=version)
