"""``formation-sim``: the command line.

::

    formation-sim graph SCENARIO.toml [--json]
    formation-sim run [SCENARIO.toml] [--out DIR] [--no-obstacles]
                      [--engine blocks|fused] [--t-final T] [--method M] [--quiet]
                      [--no-plots] [--bag] [--animate] [--plant exact|irsim] [--verbose]
                      [--pairwise-distances] [--foxglove [PORT]]
    formation-sim export RUN_DIR --bag [--storage mcap|sqlite3] [--start-time S] [--out DIR]
    formation-sim animate RUN_DIR [--out FILE.gif|FILE.mp4] [--fps 20] [--speed 1]
                      [--max-frames 400]
    formation-sim sweep SWEEP.toml --out DIR [--workers N] [--scheduler ADDRESS]
                        [--engine blocks|fused] [--quiet]        (formation/sweep.py)
    formation-sim compare SUITE.toml --out DIR [--workers N] [--scheduler ADDRESS]
                          [--keep-runs] [--quiet]                (formation/compare/)
    formation-sim live SCENARIO.toml [--robot NAME] [--lockstep] [--out DIR] [--quiet]
                       [--no-plots] [--t-final T] [--cmd-vel twist|twist_stamped]
                       [--namespace NS] [--odom-timeout S] [--wait S] [--start EPOCH]
                       [--foxglove [PORT]]                       (formation/live*.py)
    formation-sim fake-robots SCENARIO.toml [--lockstep] [--noise] [--cmd-vel ...]
                       [--namespace NS] [--quiet]

Exit codes: 0 success; 2 refused input (one line on stderr naming the file,
the key and the reason; nothing written); 3 the run stopped early (fault or
solver failure): the partial trajectory and ``metrics.json`` with
``"complete": false`` are written. ``live`` exits 3 too when a robot's
odometry went stale, the controller faulted or could not keep up (zero
twists were sent to every robot first), and 0 when it was stopped by
SIGINT or SIGTERM (zero twists first).
"""

import argparse
import json
import math
import os
import sys
import warnings
from os import _exit as _exit_process  # documented: exit without cleanup handlers

import numpy as np

from formation.engines import ENGINES
from formation.metrics import PAIRWISE_MAX_ROBOTS, RadioSilenceWarning, silence_message
from formation.refusal import PROG, MissingExtra, out_folder_problem, refuse, warn_line
from formation.simulate import BarrierViolationWarning, violation_message
from graphs.scenario import (MAX_OUTPUT_SAMPLES, METHODS, ScenarioError, default_scenario,
                             load_scenario)

__all__ = ["main", "entry"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        sys.stderr.write(f"{PROG}: error: {message} (see {PROG} --help)\n")
        raise SystemExit(2)


def _warn_line(w):
    warn_line(w.message)


def _parser():
    p = _Parser(prog=PROG, description="Leader-follower formation tracking with obstacle "
                "avoidance (transverse functions + potential fields), as python-control blocks.")
    sub = p.add_subparsers(dest="command",
                           metavar="{graph,run,export,animate,sweep,compare,live,fake-robots}",
                           parser_class=_Parser)
    g = sub.add_parser("graph", help="Lemma 1 report for a scenario's graph")
    g.add_argument("scenario", help="scenario TOML file (checked as run checks it; the report "
                   "is of its [graph])")
    g.add_argument("--json", action="store_true", help="print the report as JSON")
    r = sub.add_parser("run", help="simulate a scenario (default: the paper's Section 4)")
    r.add_argument("scenario", nargs="?", help="scenario TOML file (default: built-in paper scenario)")
    r.add_argument("--out", default=None, help="output folder (default: out/<scenario name>)")
    r.add_argument("--no-obstacles", action="store_true", help="switch the potential field off")
    r.add_argument("--engine", choices=ENGINES, default=None,
                   help="blocks: the python-control block diagram (default); fused: one RHS over all robots")
    r.add_argument("--t-final", type=float, default=None, help="override [simulation].t_final (s)")
    r.add_argument("--method", choices=METHODS, default=None, help="override [simulation].method")
    r.add_argument("--quiet", action="store_true",
                   help="no progress bar and no summary on stdout (warnings, collisions and "
                   "refusals are still written to stderr)")
    r.add_argument("--no-plots", action="store_true", help="write no figures (CSV, JSON and TOML only)")
    r.add_argument("--pairwise-distances", action="store_true",
                   help="metrics.json: also each robot's minimum distance to every other robot "
                   f"(N^2 numbers; at most {PAIRWISE_MAX_ROBOTS} robots)")
    r.add_argument("--bag", action="store_true", help="also write the run as a ROS 2 bag, DIR/rosbag2/")
    r.add_argument("--plant", choices=("exact", "irsim"), default="exact",
                   help="exact: the built-in robot model (default); irsim: ir-sim's robots, driven "
                   "by the fused engine's sampled controller (needs [control] rate and the [irsim] extra)")
    r.add_argument("--verbose", action="store_true", help="--plant irsim: ir-sim's own log on stdout")
    r.add_argument("--animate", action="store_true", help="also write RUN_DIR/animation.gif")
    r.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="stream a sampled run to Foxglove on ws://127.0.0.1:PORT as it is computed "
                   "(default 8765; the [live] extra; docs/live.md)")
    e = sub.add_parser("export", help="convert a run folder (written by run) for other tools")
    e.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by formation-sim run")
    e.add_argument("--bag", action="store_true", help="a ROS 2 bag (rosbag2 format 8): DIR/rosbag2/")
    e.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (mcap)")
    e.add_argument("--start-time", type=float, default=1.7e9, help="epoch seconds of t = 0 (default 1.7e9)")
    e.add_argument("--out", default=None, help="output folder (default: RUN_DIR)")
    a = sub.add_parser("animate", help="animate a run folder (GIF, or MP4 with ffmpeg)")
    a.add_argument("run_dir", help="a folder written by formation-sim run")
    a.add_argument("--out", default=None, help="FILE.gif or FILE.mp4 (default: RUN_DIR/animation.gif)")
    a.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    a.add_argument("--speed", type=float, default=1.0, help="simulated seconds per second (default 1)")
    a.add_argument("--max-frames", type=int, default=400, help="at most this many frames (default 400)")
    from .sweep import add_parser as _sweep_parser  # the sweep verb's own module

    _sweep_parser(sub)
    from .compare import add_parser as _compare_parser  # the compare verb's own package

    _compare_parser(sub)
    _live_parsers(sub)
    return p


# ---------------------------------------------------------------------------- graph


def _graph_report(args):
    from graphs.lemma1 import Lemma1Warning, lemma1_report
    from graphs.topology import TopologyError, topology

    try:  # the whole file, as run reads it: a misspelt key or a bad value is refused here too
        sc = load_scenario(args.scenario)
    except ScenarioError as exc:
        return refuse(exc)
    leader, edges, choice = sc.leader, sc.edges, sc.P
    G = sc.graph()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", Lemma1Warning)
            rep = lemma1_report(topology(G, leader), which=choice)
    except TopologyError as exc:
        return refuse(f"{args.scenario}: graph: {exc}")
    for w in caught:
        _warn_line(w)
    d = rep.to_dict()
    if args.json:
        json.dump(d, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    out = sys.stdout
    verdict = "holds" if d["holds"] else "does NOT hold"
    if d.get("method") == "sparse":  # large graphs: no matrix is printed (and none was built)
        qb, pu = np.asarray(rep.qbar), np.asarray(rep.P_used)
        pu = np.diag(pu) if pu.ndim == 2 else pu
        out.write(f"graph of {args.scenario}: leader {leader!r}, {len(d['followers'])} followers, "
                  f"{len(edges)} edges\n")
        out.write(f"qbar = (L+U)^-1 1 in [{qb.min():.4g}, {qb.max():.4g}]\n")
        out.write(f"Q = P(L+U) + (L+U)^T P: lambda_min {rep.lambda_min:.6g}, lambda_max "
                  f"{rep.lambda_max:.6g} (sparse: extremes only)\n")
        out.write(f"Lemma 1 {verdict} (lambda_min(Q) > {d['threshold']:.3g})\n")
        out.write(f"P used by the controllers ({d['P_choice']}): diagonal in "
                  f"[{pu.min():.6g}, {pu.max():.6g}]\n")
        return 0
    with np.printoptions(precision=4, suppress=True, linewidth=100):  # not global: callers keep theirs
        out.write(f"graph of {args.scenario}: leader {leader!r}, followers {', '.join(d['followers'])}\n")
        out.write(f"L =\n{np.array(d['laplacian'])}\nU = diag({np.diag(d['pinning']).tolist()})\n")
        out.write(f"qbar = (L+U)^-1 1 = {np.array(d['qbar'])}\n")
        out.write(f"paper's P = diag(1/qbar) = diag({np.diag(d['P']).round(6).tolist()})\n")
        out.write(f"Q = P(L+U) + (L+U)^T P, eigenvalues {np.array(d['Q_eigenvalues'])}\n")
        out.write(f"Lemma 1 {verdict} (lambda_min(Q) > {d.get('threshold', d.get('tolerance')):.3g})\n")
        out.write(f"P used by the controllers ({d['P_choice']}): diag({np.diag(d['P_used']).round(6).tolist()})\n")
    return 0


# ---------------------------------------------------------------------------- run


def _write_outputs(out_dir, run, scenario, plots=True):
    from graphs.writer import write_scenario

    from .metrics import trajectory_columns

    result, metrics = run.result, run.metrics
    os.makedirs(out_dir, exist_ok=True)
    write_scenario(scenario, os.path.join(out_dir, "scenario.toml"))
    names, data = trajectory_columns(result.arrays, scenario, run.system.formation.estimating)
    np.savetxt(os.path.join(out_dir, "trajectory.csv"), data, delimiter=",",
               header=",".join(names), comments="", fmt="%.10g")
    with open(os.path.join(out_dir, "metrics.json"), "w") as fh:
        json.dump(_finite_or_null(metrics), fh, indent=2, allow_nan=False, default=_json_default)
        fh.write("\n")
    if plots:
        from .run_folder import RunFolder

        # the folder as read_run would give it, without reading the CSV back
        folder = RunFolder(out_dir, scenario, {n: data[:, k] for k, n in enumerate(names)},
                           metrics)
        _write_plots(out_dir, result, scenario, folder)
    return metrics


def _write_plots(out_dir, result, scenario, folder):
    from .plots import plot_errors, plot_trajectories

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    title = f"{scenario.extra.get('title', scenario.source)} ({result.engine})"
    ax = plot_trajectories(result.arrays, scenario, title=title)
    ax.figure.savefig(os.path.join(out_dir, "trajectories.png"), dpi=120, bbox_inches="tight")
    plt.close(ax.figure)
    axes = plot_errors(result.arrays, scenario, title="formation error $s_i - s_r + q_i$")
    axes[0].figure.savefig(os.path.join(out_dir, "errors.png"), dpi=120, bbox_inches="tight")
    plt.close(axes[0].figure)
    from .plots import write_run_figures

    write_run_figures(folder)  # wheels, safety, estimates, lyapunov: from the folder's columns


def _finite_or_null(o):
    """nan/inf become null: a fault before t_final/2 leaves the second-half metrics undefined."""
    if isinstance(o, dict):
        return {k: _finite_or_null(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite_or_null(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(o):
        return None
    return o


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _summary(metrics, out_dir, plots=True):
    lines = [f"{metrics['engine']} engine, {metrics['method']}: {metrics['nfev']} RHS evaluations, "
             f"{metrics['wall_seconds']:.2f} s; t reached {metrics['t_reached']:g} s"]
    for name, m in metrics["robots"].items():
        clear = ", ".join(f"{c['min_distance_to_center']:.3f}" for c in m["min_clearance_to_obstacles"])
        lines.append(f"  {name}: |s - s_r + q| final {m['final_error']:.4f} m, max over the 2nd half "
                     f"{m['max_error_second_half']:.4f} m (the robot stays within "
                     f"{m['offset_bound']:.4f} m of its transformed point)"
                     + (f"; min distance to obstacle centres {clear} m" if clear else ""))
    lines.insert(1, f"  control: {metrics['control']}")
    lines.append(f"wrote {out_dir}/scenario.toml, trajectory.csv, metrics.json"
                 + (", trajectories.png, errors.png, wheels.png, safety.png, estimates.png, "
                    "lyapunov.png" if plots else ""))
    return "\n".join(lines) + "\n"


def _run(args):
    from .runner import RunRefused, run_scenario

    try:
        scenario = default_scenario() if args.scenario is None else load_scenario(args.scenario)
    except ScenarioError as exc:
        return refuse(exc)
    src = args.scenario or "<default>"
    if args.t_final is not None:
        if not (math.isfinite(args.t_final) and args.t_final > 0):
            return refuse(f"--t-final: must be a finite number > 0, got {args.t_final}")
        step = min(scenario.simulation.output_step, args.t_final)
        if args.t_final / step > MAX_OUTPUT_SAMPLES:
            return refuse(f"--t-final: {args.t_final:g} s at {src}'s output_step {step:g} s gives "
                           f"more than {MAX_OUTPUT_SAMPLES:.0e} output samples; raise "
                           "[simulation].output_step")
        scenario = scenario.with_simulation(t_final=args.t_final, output_step=step)
    if args.method is not None:
        scenario = scenario.with_simulation(method=args.method)
    if args.no_obstacles:
        scenario = scenario.without_obstacles()
    stem = "paper" if args.scenario is None else os.path.splitext(os.path.basename(args.scenario))[0]
    out_dir = args.out or os.path.join("out", stem)
    problem = out_folder_problem(out_dir)
    if problem:
        return refuse(problem)

    if args.pairwise_distances and len(scenario.robots) > PAIRWISE_MAX_ROBOTS:
        return refuse(f"--pairwise-distances: {src} has {len(scenario.robots)} robots, more "
                      f"than {PAIRWISE_MAX_ROBOTS} (N^2 numbers); metrics.json gives each "
                      "robot's nearest robot without it")
    engine = args.engine or "blocks"
    if args.verbose and args.plant != "irsim":
        return refuse("--verbose: shows ir-sim's own log, so it needs --plant irsim")
    if args.plant == "irsim":
        from . import irsim

        if engine == "blocks" and args.engine:
            return refuse("--engine blocks: --plant irsim runs the fused engine's sampled controller")
        engine, problem = "fused", irsim.refusal(scenario, src)
        if problem:
            return refuse(problem)
    plant = irsim.IrsimPlant(args.verbose) if args.plant == "irsim" else None
    if args.foxglove is not None:  # docs/live.md: the sampled loop, streamed sample by sample
        from .live_foxglove import FoxglovePlant

        if args.plant == "irsim" or engine == "blocks" and args.engine:
            return refuse("--foxglove: streams the fused engine's sampled loop on the built-in "
                          "plant (no --plant irsim, no --engine blocks)")
        if scenario.control.rate is None:
            return refuse(f"{src}: --foxglove: needs a sampled scenario ([control] rate)")
        engine, plant = "fused", FoxglovePlant(args.foxglove)
    if args.bag:  # refused before the run: nothing is written
        from .rosbag import BagError, check_output
        try:
            check_output(out_dir)
        except BagError as exc:
            return refuse(f"--bag: {exc}")
    progress = not args.quiet and sys.stderr.isatty()
    try:
        with warnings.catch_warnings():  # written below from metrics.json, as one line
            warnings.simplefilter("ignore", RadioSilenceWarning)
            warnings.simplefilter("ignore", BarrierViolationWarning)  # one line below
            run = run_scenario(scenario, engine, progress=progress, on_warning=_warn_line,
                               plant=plant)
    except RunRefused as exc:  # nothing was computed, nothing is written
        return refuse(f"{src}: {exc}")
    result = run.result
    if args.pairwise_distances:
        from .metrics import pairwise_distances

        for name, table in pairwise_distances(result.arrays, scenario).items():
            run.metrics["robots"][name]["min_distance_to_each_robot"] = table
    metrics = _write_outputs(out_dir, run, scenario, plots=not args.no_plots)
    if args.bag:
        from .rosbag import write_bag
        from .run_folder import read_run
        try:
            bag = write_bag(read_run(out_dir), out_dir)
        except (ScenarioError, BagError) as exc:
            return refuse(f"--bag: {exc}")
    if not args.quiet:
        sys.stdout.write(_summary(metrics, out_dir, plots=not args.no_plots)
                         + (f"wrote {bag}/\n" if args.bag else ""))
    for d in metrics["deadlocks"]:
        sys.stderr.write(f"{PROG}: warning: deadlock: the safety filter held robot {d['robot']} "
                         f"from t = {d['t_start']:.6g} s to {d['t_end']:.6g} s "
                         f"(docs/departures.md §16)\n")
    if (metrics.get("network") or {}).get("silent"):
        warn_line(silence_message(metrics["network"]))
    broken = {n: r["barrier_violations"] for n, r in metrics["robots"].items()
              if r.get("barrier_violations")}
    if broken:  # §19: moving obstacles, never silent
        warn_line(violation_message(broken, "samples" if scenario.control.rate else "accepted steps"))
    for c in metrics["collisions"]:  # never silent, even with --quiet
        sys.stderr.write(f"{PROG}: collision: robot {c['robot']} with {c['with']} at "
                         f"t = {c['t']:.6g} s (docs/departures.md §17)\n")
    if args.animate and _animate(out_dir, quiet=args.quiet):  # the defaults of animate
        return 2
    if not result.complete:
        sys.stderr.write(f"{PROG}: run incomplete: {result.fault.message}; partial results in {out_dir}\n")
        return 3
    return 0


def _export(args):
    from .rosbag import BagError, write_bag
    from .run_folder import read_run

    if not args.bag:
        return refuse("export: nothing to export: give --bag")
    try:
        bag = write_bag(read_run(args.run_dir), args.out or args.run_dir, storage=args.storage,
                        start_time=args.start_time)
    except (ScenarioError, BagError) as exc:
        return refuse(exc)
    sys.stdout.write(f"wrote {bag}/\n")
    return 0


def _animate(run_dir, out=None, fps=20.0, speed=1.0, max_frames=400, quiet=False):
    from .animate import AnimationError, save_animation

    try:
        path, frames = save_animation(run_dir, out, fps=fps, speed=speed, max_frames=max_frames)
    except (AnimationError, ScenarioError) as exc:
        return refuse(exc)
    if not quiet:
        sys.stdout.write(f"wrote {path} ({frames} frames at {fps:g} fps)\n")
    return 0


# ---------------------------------------------------------------------------- live


def _live_parsers(sub):
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("scenario", help="scenario TOML file with [control] rate (and "
                        "optionally [live])")
    common.add_argument("--cmd-vel", choices=("twist", "twist_stamped"), default=None,
                        help="override [live] cmd_vel: geometry_msgs/Twist (default) or "
                        "TwistStamped")
    common.add_argument("--namespace", default=None, help="override [live] namespace: a "
                        "prefix of every topic (/NS/<robot>/odom)")
    common.add_argument("--lockstep", action="store_true",
                        help="one period per full set of odometry (live) or of commands "
                        "(fake-robots): deterministic, equal to formation-sim run")
    common.add_argument("--quiet", action="store_true", help="nothing on stdout")
    lv = sub.add_parser("live", parents=[common], help="run the sampled controller on robots "
                        "over ROS 2 (/<robot>/odom in, /<robot>/cmd_vel out)")
    lv.add_argument("--robot", default=None, help="run this robot's controller only "
                    "(distributed: one node per robot, exchanging m and s_bar)")
    lv.add_argument("--out", default=None, help="write a run folder (scenario.toml, "
                    "trajectory.csv, metrics.json, live_samples.csv, figures)")
    lv.add_argument("--no-plots", action="store_true", help="--out: no figures")
    lv.add_argument("--t-final", type=float, default=None, help="override [simulation].t_final")
    lv.add_argument("--odom-timeout", type=float, default=None,
                    help="override [live] odom_timeout (s; default 5 periods)")
    lv.add_argument("--wait", type=float, default=30.0,
                    help="s to wait for the robots' first odometry (default 30)")
    lv.add_argument("--start", type=float, default=None,
                    help="--robot in real time: ROS time (epoch seconds) of sample 0, the same "
                    "for every node")
    lv.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                    help="stream the run to Foxglove on ws://127.0.0.1:PORT (default 8765; "
                    "the [live] extra)")
    fk = sub.add_parser("fake-robots", parents=[common], help="stand-in robots for live: "
                        "exact arcs of the commanded twists, odometry at the rate")
    fk.add_argument("--noise", action="store_true",
                    help="add the scenario's [noise] to the published odometry")


def _live_setup(args):
    """The scenario and settings of live / fake-robots, checked: ``(scenario, settings)``,
    or an exit code."""
    import dataclasses

    from .live import live_refusal, load_live
    from .live_ros import load_rclpy, topic_refusal

    try:
        scenario, settings = load_live(args.scenario)
    except ScenarioError as exc:
        return refuse(exc), None
    src = args.scenario
    over = {k: v for k, v in (("cmd_vel", args.cmd_vel), ("namespace", args.namespace),
                              ("odom_timeout", getattr(args, "odom_timeout", None)))
            if v is not None}
    if "odom_timeout" in over and not (math.isfinite(over["odom_timeout"])
                                       and over["odom_timeout"] > 0):
        return refuse(f"--odom-timeout: must be a number of seconds > 0, got "
                      f"{over['odom_timeout']}"), None
    settings = dataclasses.replace(settings, **over)
    problem = live_refusal(scenario, src, getattr(args, "robot", None), args.command)
    if problem:
        return refuse(problem), None
    load_rclpy(f"formation-sim {args.command}")
    problem = topic_refusal(settings, [r.name for r in scenario.robots], src)
    if problem:
        return refuse(problem), None
    return scenario, settings


def _build_live(scenario, src):
    """The live engine (warnings as lines), or a refusal's exit code."""
    from graphs.lemma1 import Lemma1Warning
    from graphs.topology import TopologyError

    from .live import build_live_engine

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", Lemma1Warning)
            eng = build_live_engine(scenario)
    except (TopologyError, ValueError) as exc:
        return refuse(f"{src}: {exc}")
    for w in caught:
        _warn_line(w)
    return eng


def _live(args):
    from .live import RobotLoop, CentralLoop, live_result, samples_table
    from .simulate import sample_count

    scenario, settings = _live_setup(args)
    if settings is None:
        return scenario
    src = args.scenario
    if args.t_final is not None:
        if not (math.isfinite(args.t_final) and args.t_final > 0):
            return refuse(f"--t-final: must be a finite number > 0, got {args.t_final}")
        scenario = scenario.with_simulation(t_final=args.t_final,
                                            output_step=min(scenario.simulation.output_step,
                                                            args.t_final))
    if args.start is not None and (args.robot is None or args.lockstep):
        return refuse("--start: the common start of the nodes of a distributed run in real "
                      "time; it needs --robot and no --lockstep")
    if args.robot is not None and not args.lockstep and args.start is None:
        return refuse("--robot in real time needs --start EPOCH (ROS time of sample 0, the "
                      "same for every node: their reference clocks must agree; docs/live.md)")
    if not (math.isfinite(args.wait) and args.wait > 0):
        return refuse(f"--wait: must be a number of seconds > 0, got {args.wait}")
    if args.out is not None and out_folder_problem(args.out):
        return refuse(out_folder_problem(args.out))
    if args.robot is not None:
        scenario = _distributed_scenario(scenario)
    eng = _build_live(scenario, src)
    if isinstance(eng, int):
        return eng
    fox = None
    if args.foxglove is not None:
        from .live_foxglove import FoxgloveView, foxglove_refusal

        problem = foxglove_refusal(args.foxglove)
        if problem:
            return refuse(problem)
        fox = FoxgloveView(eng, args.foxglove, robot=args.robot)
    n = sample_count(scenario.simulation.t_final, eng.period)
    mode = "lockstep" if args.lockstep else "real time"
    if not args.quiet:
        who = f"robot {args.robot}" if args.robot else f"{len(scenario.robots)} robots"
        sys.stdout.write(f"live: {who} at {1 / eng.period:g} Hz ({mode}), {n} samples; "
                         f"commands on {settings.topic('<robot>', 'cmd_vel')}"
                         + (f", Foxglove on ws://127.0.0.1:{args.foxglove}" if fox else "")
                         + "\n")
        sys.stdout.flush()
    from . import live_ros

    import time as _time

    t0 = _time.perf_counter()
    try:
        if args.robot is None:
            loop = CentralLoop(eng)
            if fox is not None:
                fox.attach(loop)
            outcome = live_ros.run_central(loop, settings, n_samples=n, lockstep=args.lockstep,
                                           wait=args.wait, observer=fox)
        else:
            loop = RobotLoop(eng, args.robot)
            if fox is not None:
                fox.attach(loop)
            outcome = live_ros.run_robot(loop, settings, n_samples=n, lockstep=args.lockstep,
                                         start=args.start, wait=args.wait, observer=fox)
    finally:
        if fox is not None:
            fox.close()
    wall = _time.perf_counter() - t0
    stop = outcome.stop
    live_doc = {"mode": mode, "robot": args.robot, "stop": stop.to_dict(),
                "cmd_vel": settings.cmd_vel, "namespace": settings.namespace,
                "odom_timeout": settings.timeout(eng.period), **outcome.stats.summary(lockstep=args.lockstep)}
    if args.robot is not None:
        live_doc.update(_lags(outcome.extra))
    if fox is not None:
        live_doc["parameter_changes"] = fox.changes
    if args.out is not None and loop.signals:
        os.makedirs(args.out, exist_ok=True)
        names, data = samples_table(loop)
        np.savetxt(os.path.join(args.out, "live_samples.csv"), data, delimiter=",",
                   header=",".join(names), comments="", fmt="%.17g")
        if args.robot is None:
            from .metrics import run_metrics
            from .runner import Run

            res = live_result(loop, wall, scenario.simulation.t_final,
                              complete=stop.reason == "complete", mode=mode)
            sc = eng.formation.scenario
            metrics = run_metrics(res, sc, eng.formation.lemma1)
            metrics["live"] = live_doc
            _write_outputs(args.out, Run(eng, res, metrics), sc, plots=not args.no_plots)
        else:
            with open(os.path.join(args.out, "live.json"), "w") as fh:
                json.dump(_finite_or_null(live_doc), fh, indent=2, allow_nan=False,
                          default=_json_default)
                fh.write("\n")
    if not args.quiet:
        sys.stdout.write(_live_summary(live_doc, args.out if loop.signals else None) + "\n")
    if stop.reason != "complete":
        sys.stderr.write(f"{PROG}: live: {stop.message}\n")
    return stop.code


def _lags(extra):
    """A distributed node's statistics of what it heard: samples of lag per robot."""
    from .live import percentiles

    return {"needs": extra.get("needs", []), "waiting_samples": extra.get("waiting_samples", 0),
            "heard_lag_samples": {r: percentiles(v) for r, v in extra.get("heard_lag",
                                                                           {}).items()}}


def _distributed_scenario(scenario):
    """A distributed node hears what the network delivers: the scenario's simulated delay
    and radio are not applied (a warning says so)."""
    import dataclasses

    from graphs.specs import NetworkSpec

    if scenario.control.delay_samples or scenario.network.present:
        warn_line("--robot: [control] delay_samples and [network] model a radio; a distributed "
                  "node hears what the real network delivers, so they are not applied")
        scenario = scenario.replace(control=dataclasses.replace(scenario.control,
                                                                delay_samples=0),
                                    network=NetworkSpec())
    return scenario


def _live_summary(doc, out):
    def ms(d):
        return "n/a" if not d else f"p50 {d['p50']:.3g} ms, p99 {d['p99']:.3g} ms, max {d['max']:.3g} ms"

    lines = [f"live ({doc['mode']}): {doc['samples']} samples; {doc['stop']['message']}"]
    if doc["mode"] == "real time":
        lines.append(f"  period jitter {ms(doc['jitter_ms'])}; lateness {ms(doc['lateness_ms'])}; "
                     f"{doc['late_commands']} commands late beyond one period")
        for r, a in doc["odom_age_ms"].items():
            lines.append(f"  {r}: odometry age at use {ms(a)}")
    lines.append(f"  compute per sample {ms(doc['compute_ms'])}"
                 + (f"; interval between samples {ms(doc['interval_ms'])}"
                    if doc["mode"] == "lockstep" else ""))
    if out:
        lines.append(f"wrote {out}/")
    return "\n".join(lines)


def _fake_robots(args):
    from .live_fake import run_fake

    scenario, settings = _live_setup(args)
    if settings is None:
        return scenario
    if args.noise and not scenario.noise.active:
        return refuse(f"{args.scenario}: --noise: the scenario has no [noise] pose_std > 0")
    from .engines import build_system

    try:
        eng = build_system("fused", None, scenario)
    except ValueError as exc:
        return refuse(f"{args.scenario}: {exc}")

    def ready(names):
        if not args.quiet:
            sys.stdout.write(f"fake-robots: {', '.join(names)} on "
                             f"{settings.topic('<robot>', 'odom')} at {1 / eng.period:g} Hz"
                             f"{' (lockstep)' if args.lockstep else ''}"
                             f"{', with the scenario noise' if args.noise else ''}\n")
            sys.stdout.flush()

    run_fake(eng, settings, lockstep=args.lockstep, noise=args.noise, on_ready=ready)
    return 0


def main(argv=None):
    """Entry point of the ``formation-sim`` console script."""
    args = _parser().parse_args(argv)
    if args.command is None:
        _parser().print_help(sys.stderr)
        return 2
    try:
        if args.command == "graph":
            return _graph_report(args)
        if args.command == "export":
            return _export(args)
        if args.command == "animate":
            return _animate(args.run_dir, args.out, args.fps, args.speed, args.max_frames)
        if args.command == "sweep":
            from .sweep import cli as _sweep

            return _sweep(args)
        if args.command == "compare":
            from .compare import cli as _compare

            return _compare(args)
        if args.command == "live":
            return _live(args)
        if args.command == "fake-robots":
            return _fake_robots(args)
        return _run(args)
    except MissingExtra as exc:  # an optional extra the verb needs is not installed
        return refuse(exc)
    except KeyboardInterrupt:
        sys.stderr.write(f"{PROG}: interrupted\n")
        return 130


def entry():
    """The ``formation-sim`` program: :func:`main`, then the process ends at once.

    Every file is written and closed (and a sweep's cluster closed) before
    :func:`main` returns; the streams are flushed here and the interpreter
    exits without tearing its modules down (``os._exit``): for the paper's run
    that teardown (numba, scipy, python-control) took 0.3-0.7 s of a 2.5 s
    process (docs/speed.md). Call :func:`main` instead from Python.

    The objects made by the imports are frozen first (``gc.freeze``): they live
    as long as the process, and the collector's full passes during a run no
    longer walk them (for the paper's run 0.03 s of collection instead of
    0.06 s, 0.17 s when python-control was imported; docs/speed.md
    "Start-up"); what the run makes is collected as before.
    """
    import gc

    gc.freeze()
    try:
        code = main()
    except SystemExit as exc:  # argparse's exit, --help
        code = exc.code
    except BrokenPipeError:  # formation-sim graph ... | head: the reader has gone
        _exit_process(1)
    if code is None:
        code = 0
    elif not isinstance(code, int):
        sys.stderr.write(f"{code}\n")
        code = 1
    import logging

    logging.shutdown()  # flushes the handlers
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (formation-sim ... | head)
            pass
    _exit_process(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
