"""Benchmarks of the ways to run the closed loop (``make bench``).

Engines
-------
plain   a plain per-robot Python loop: benchmarks/baseline_numpy.py under solve_ivp(LSODA) in
        continuous time, benchmarks/baseline_sampled.py (run_plain_sampled) for a sampled scenario
blocks  formation.engines.build_system("blocks", ...) + formation.simulate.simulate: the
        python-control block diagram (discrete-time for a sampled scenario)
fused   formation.engines.build_system("fused", ...) + simulate: FusedFormation in continuous
        time (one right-hand side over all robots, scalar or numpy kernel, sparse Jacobian),
        SampledFormation for a scenario with [control] rate

Cases (benchmarks/README.md says how to read the table)
-------------------------------------------------------
- continuous time: the paper's Section 4 scenario, 100 s, with its two obstacles and without
  (all three engines); N = 10, 100, 1000 robots on a chain, a binary tree and a random rooted
  digraph, 0 and 20 obstacles, circle reference, 20 s (benchmarks/cases.py); N = 10,000 on the
  binary tree, 0 and 20 obstacles, 20 s (fused);
- sampled (50 Hz): the paper, 100 s, wheel limit 20 rad/s, normalized adaptation (all three
  engines); N = 1,000 on the binary tree, 20 s, the paper's P, wheel limit 40 rad/s (fused,
  numpy kernel);
- CBF safety filter (50 Hz, [safety] avoidance = "cbf", sensing range 2 m): N = 100 and 1,000
  (fused), run only if the engine applies the filter (otherwise listed as skipped, with why);
  and N = 1,000 with 200 wall segments and 20 moving obstacles within the robots' sensing range
  (``walls=200 moving=20``; benchmarks/cases.py);
- the whole ``formation-sim run`` (CSV, metrics, figures) of N = 1,000 and 10,000 robots, one
  process each (benchmarks/run_scale.py);
- the crossover of the fused engine's kernels (benchmarks/crossover.py);
- the live loop over ROS 2: ``formation-sim live --lockstep`` against ``fake-robots
  --lockstep`` in another process at N = 5, 50 and 500 robots, its cost per sample against
  the 20 ms period (benchmarks/live_bench.py; skipped, with a note, without the [ros] extra);
- sweeps on Dask: runs per second with 1 and 2 local workers, and Monte Carlo sweeps of the
  paper (sampled and continuous, 2 workers) with one run from the command line against their
  integrations (benchmarks/sweep_bench.py).

The paper cases are repeated, interleaved, and the fastest run of each kept. Every case runs
in its own subprocess, under ``/usr/bin/time -f %M`` when it exists, so that its peak resident
memory is its own. The targets of the issues are printed as ratios at the end and written,
with the table, the command line and the date, to benchmarks/results.md.

Usage::

    .venv/bin/python benchmarks/run.py            # everything (make bench; about 20-25 minutes on 2 idle cores)
    .venv/bin/python benchmarks/run.py --quick    # a smoke run of every kind of case (about 2 minutes)
    .venv/bin/python benchmarks/run.py --only 'sampled.*paper' --repeat 1   # a few cases
"""

import argparse
import dataclasses
import datetime
import inspect
import json
import math
import os
import platform
import re
import resource
import shlex
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

#: ``/usr/bin/time -f %M`` measures each case's peak resident memory (kB) from outside.
TIME_BIN = "/usr/bin/time"

#: Environment variables that set the BLAS's threads (the report states them).
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: The sampled paper case: 50 Hz, wheel limit 20 rad/s, normalized adaptation (so it forms).
PAPER_SAMPLED = dict(rate=50.0, adaptation="normalized", max_wheel_speed=20.0)
#: The sampled grid cases: 50 Hz, the paper's P and a wheel limit of 40 rad/s (five times the
#: wheel speed of the 2 m/s cruise, 8 rad/s). With the continuous cases' P = "auto" the 50 Hz
#: loop diverges from N = 100 on: Lemma 1 fails on the binary tree, "auto" falls back to the
#: alternative P, which reaches N, so k1 P_i (L + U)_ii T reaches 40 at N = 1,000. The paper's
#: P (0.1 to 1) keeps it below 0.12, and the loop forms.
GRID_SAMPLED = dict(rate=50.0, max_wheel_speed=40.0, P="paper")
#: The CBF cases: the sampled grid, denser (1.8 m: each robot has its 4 grid neighbours within
#: the 2 m sensing range), bodies of 0.3 m radius (clearance 2 (0.3 + sqrt(2) omega1) = 0.88 m),
#: no potential field. alpha = 5/s: a neighbour's row enters robot i's QP when they are within
#: 4 |nu_nom,i| / alpha + clearance (formation/engines/barriers.py), 2.5 m at the 2 m/s cruise,
#: so the grid neighbours are in every QP; it binds only while the formation gathers. With the
#: reader's default of 10/s (1.7 m) they would be left out and only the search timed.
CBF_SAFETY = dict(avoidance="cbf", alpha=5.0, sensing_range=2.0)
CBF_SPACING, CBF_BODY = 1.8, 0.3
#: The walls-and-movers CBF case (issue 22): wall segments on the flanks of the swept band and
#: obstacles riding with the formation about grid cells' centres (benchmarks/cases.py).
CBF_WORLD = dict(walls=200, moving=20)
CBF_WORLD_QUICK = dict(walls=50, moving=5)
#: The anchor of the CBF cases: the Robotarium's centralized barrier certificate, s per step.
ROBOTARIUM = ((10, 0.002), (100, 0.285), (200, 3.7))

#: Why some (engine, case) pairs are not run at all.
NOT_RUN = [
    "blocks at N = 1,000 and 10,000: python-control's interconnect keeps dense connection maps "
    "of about 44,000 x 38,000 and 26,000 x 82,000 entries (about 30 GB) for 1,000 robots",
    "blocks at N = 100: only the binary tree: about 10 ms per evaluation and 0.5-1.5 min per "
    "case; the chain and the random graph are left out to keep make bench within 30 minutes",
    "plain at N >= 100 (continuous): the plain loop runs the paper scenario and N = 10 only: its "
    "LSODA builds dense finite-difference Jacobians, one evaluation per state",
    "plain and blocks, sampled at N = 1,000, and all CBF cases (with walls and moving obstacles "
    "too): the plain loop would take minutes (one robot at a time in Python); the blocks engine "
    "as above, and its barrier block evaluates every wall segment for its robot",
    "N = 10,000 on the chain and the random graph: the binary tree is the scaling case",
]


# --------------------------------------------------------------------------- one case (child)


def scenario_of(spec):
    """``(graph or None, Scenario)`` of a case."""
    from benchmarks.cases import grid_scenario, paper_scenario

    mode = spec["mode"]
    if spec["case"] == "paper":
        real = PAPER_SAMPLED if mode == "sampled" else {}
        return None, paper_scenario(obstacles=bool(spec["obstacles"]), **real)
    kw = {}
    if mode == "sampled":
        kw = dict(GRID_SAMPLED)
    elif mode == "cbf":
        kw = dict(GRID_SAMPLED, safety=CBF_SAFETY, spacing=CBF_SPACING, body_radius=CBF_BODY,
                  walls=spec.get("walls", 0), moving_obstacles=spec.get("moving", 0))
    return grid_scenario(spec["n"], spec["graph"], spec["obstacles"], spec["t_final"], **kw)


def _world_seen(sc, r):
    """What the robots saw of the walls and the moving obstacles, on the output grid: a dict.

    From the robots' positions s_i (within sqrt(2) omega1 of the s_bar the filter
    reads): how many walls were some robot's nearest wall within the sensing range
    (a lower bound on the walls in range: only the nearest is counted), how many
    moving obstacles came within it of some robot, how many robots had one
    within range, and the least gaps (a negative one would be a contact).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    from formation.metrics import obstacle_paths, wall_gaps

    names = [rb.name for rb in sc.robots]
    X = np.array([r.signal(f"{n}_x") for n in names])
    Y = np.array([r.signal(f"{n}_y") for n in names])
    rng_ = sc.safety.sensing_range
    body = np.array([rb.body_radius for rb in sc.robots])
    out = {}
    if sc.walls:
        gap, wall = wall_gaps(X, Y, sc)
        near = (gap + body[:, None]) <= rng_
        out.update(walls=len(sc.walls), walls_in_range=int(np.unique(wall[near]).size),
                   robots_near_walls=int(near.any(axis=1).sum()),
                   min_gap_to_walls=float(np.nanmin(gap)))
    moving = [k for k, o in enumerate(sc.obstacles) if getattr(o, "motion", None) is not None]
    if moving:
        cx, cy = obstacle_paths(sc, r.t)
        seen, robots, least = 0, set(), np.inf
        for k in moving:
            hit = False
            for j in range(0, len(r.t)):
                tree = cKDTree(np.stack([X[:, j], Y[:, j]], axis=1))
                d, i = tree.query([cx[k][j], cy[k][j]])
                least = min(least, d - sc.obstacles[k].inner_radius - body[i])
                near = tree.query_ball_point([cx[k][j], cy[k][j]],
                                             rng_ + sc.obstacles[k].inner_radius)
                hit |= bool(near)
                robots.update(near)
            seen += hit
        out.update(movers=len(moving), movers_in_range=seen, robots_near_movers=len(robots),
                   min_gap_to_movers=float(least))
    return out


def _samples(t_final, rate):
    """Samples of a sampled run, as formation.simulate counts them: 0 .. floor(t_final rate)."""
    return int(math.floor(t_final * rate + 1e-9)) + 1


def _plain_continuous(spec, graph, sc, out):
    import numpy as np
    import scipy.integrate

    from benchmarks.baseline_numpy import PlainLoop

    t_final = float(spec["t_final"])
    b0 = time.perf_counter()
    loop = PlainLoop(graph, sc)
    out["build_s"] = time.perf_counter() - b0
    c0, w0 = time.process_time(), time.perf_counter()
    sol = scipy.integrate.solve_ivp(
        loop.rhs, (0.0, t_final), loop.x0, method="LSODA", rtol=sc.simulation.rtol,
        atol=sc.simulation.atol,
        t_eval=np.linspace(0.0, t_final, int(round(t_final / sc.simulation.output_step)) + 1))
    out.update(wall_s=time.perf_counter() - w0, cpu_s=time.process_time() - c0,
               nfev=loop.nfev, complete=sol.status == 0, method="LSODA", njev=None,
               x_final=sol.y[:, -1].tolist())


def _plain_sampled(spec, graph, sc, out):
    """benchmarks/baseline_sampled.run_plain_sampled, or a stated reason why not."""
    try:
        import benchmarks.baseline_sampled as bs
    except ImportError as exc:
        out["skipped"] = (f"benchmarks/baseline_sampled.py (the plain sampled loop) is not there "
                          f"yet: {exc}")
        return
    fn = getattr(bs, "run_plain_sampled", None)
    if fn is None:
        out["skipped"] = "benchmarks/baseline_sampled.py has no run_plain_sampled(scenario, n_samples)"
        return
    n = _samples(float(spec["t_final"]), sc.control.rate)
    kw = {"graph": graph} if graph is not None and "graph" in inspect.signature(fn).parameters else {}
    build_cpu = 0.0
    if hasattr(bs, "PlainSampledLoop"):  # its setup (topology, Lemma 1) alone, for the CPU column
        c0, b0 = time.process_time(), time.perf_counter()
        bs.PlainSampledLoop(sc, **kw)
        out["build_s"], build_cpu = time.perf_counter() - b0, time.process_time() - c0
    c0 = time.process_time()
    X, wall = fn(sc, n, **kw)
    out.update(wall_s=float(wall), cpu_s=max(0.0, time.process_time() - c0 - build_cpu), nfev=n,
               complete=X.shape[1] == n + 1, method=f"sampled at {sc.control.rate:g} Hz",
               njev=None, samples=n)
    if X.shape[1] >= n:
        out["x_final"] = X[:, n - 1].tolist()  # the state at sample n - 1 = t_final


_CBF_WORDS = ("cbf", "barrier", "safety")


def _cbf_evidence(sys_, extra, states, ref_states):
    """How we know the engine applied the CBF filter, or None.

    ``extra`` and ``states`` are the run's ``result.extra`` and states,
    ``ref_states`` those of the same run with ``avoidance = "none"``.
    """
    import numpy as np

    keys = [k for k in extra if any(w in k.lower() for w in _CBF_WORDS)]
    if keys:
        return f"result.extra has {', '.join(keys)}"
    for obj in (sys_, getattr(sys_, "fused", None)):
        names = [a for a in dir(obj or object()) if any(w in a.lower() for w in _CBF_WORDS)]
        if names:
            return f"{type(obj).__name__} has {', '.join(names)}"
    a, b = states, ref_states
    if a.shape != b.shape or not np.array_equal(a, b):
        return 'the trajectory differs from avoidance = "none"'
    return None


def _cbf_costs(extra, samples, wall):
    """The filter's figures from result.extra: (seconds in the filter or None, {key: value})."""
    found = {}
    for k, v in extra.items():
        if any(w in k.lower() for w in _CBF_WORDS) and isinstance(v, (int, float)) \
                and not isinstance(v, bool):
            found[k] = float(v)
    secs = [v for k, v in found.items()
            if re.search(r"(second|seconds|_s$|time|wall)", k.lower())]
    return (secs[0] if secs else None), found


def _engine_run(spec, graph, sc, out):
    import numpy as np

    from formation.engines import build_system
    from formation.simulate import simulate

    engine, t_final, mode = spec["engine"], float(spec["t_final"]), spec["mode"]
    opts = {"kernel": spec["kernel"]} if spec.get("kernel") and engine == "fused" else {}
    b0 = time.perf_counter()
    try:
        sys_ = build_system(engine, graph, sc, **opts)
    except Exception as exc:  # noqa: BLE001 - a refusal is a result here
        if mode == "cbf":
            out["skipped"] = (f'build_system("{engine}") refuses [safety] avoidance = "cbf": '
                              f"{type(exc).__name__}: {exc}")
            return
        raise
    out["build_s"] = time.perf_counter() - b0
    kwargs = {}
    if engine == "blocks" and not getattr(sys_, "sampled", False) and sys_.nstates > 200:
        # LSODA's dense finite-difference Jacobian would cost one evaluation per state; BDF
        # with the pattern groups columns (the fused engine's pattern: the states are the same)
        kwargs = dict(method="BDF", jac_sparsity=build_system("fused", graph, sc).jac_sparsity)
    c0 = time.process_time()
    r = simulate(sys_, t_final, raise_on_fault=False, **kwargs)
    out.update(wall_s=r.wall_seconds, cpu_s=time.process_time() - c0, nfev=r.nfev,
               complete=r.complete, method=r.method, njev=r.extra.get("njev"),
               nsteps=r.nsteps, fault=str(r.fault) if r.fault else None)
    if engine == "fused":
        kern = r.extra.get("kernel", getattr(sys_, "kernel", None))
        jk = getattr(sys_, "jac_kernel", None)
        out["kernel"] = f"{kern} / {jk}" if jk else str(kern)
    Y = None
    if "samples" in r.extra:
        out["samples"] = int(r.extra["samples"])
        Y = r.extra.get("sample_outputs")
        labels = sys_.output_labels
        if Y is not None and Y.size:
            rows = [labels.index(f"{n}_scale") for n in sys_.formation.robots
                    if f"{n}_scale" in labels]
            if rows:
                out["saturated"] = float(np.mean(Y[rows] < 1.0))
            zr = [labels.index(f"{n}_{s}") for n in sys_.formation.robots for s in ("z_x", "z_y")
                  if f"{n}_{s}" in labels]
            if zr:
                out["z_final"] = float(np.max(np.abs(Y[zr, -1])))
            ar = [labels.index(f"{n}_cbf_active") for n in sys_.formation.robots
                  if f"{n}_cbf_active" in labels]
            if ar and mode == "cbf":
                out["cbf_active"] = float(np.mean(Y[ar] > 0))
    if mode == "cbf" and (sc.walls or sc.moving_obstacles):
        out["world"] = _world_seen(sc, r)
        bv = r.extra.get("barrier_violations")
        if bv is not None:
            out["barrier_violations"] = int(sum(bv.values()))
    if mode == "cbf":
        secs, found = _cbf_costs(r.extra, out.get("samples") or r.nfev, r.wall_seconds)
        out["cbf_extra"] = found
        out["cbf_s"] = secs
        # the same loop without any avoidance: is the filter there at all, and what does it cost?
        extra, states = {k: None for k in r.extra}, r.response.states
        del r, Y  # the sample outputs: the second run's peak memory should be its own
        # walls act only through the filter (and need it): the loop without avoidance has none
        sc_none = sc.replace(safety=dataclasses.replace(sc.safety, avoidance="none"), walls=())
        sys_none = build_system(engine, graph, sc_none, **opts)
        c1 = time.process_time()
        ref = simulate(sys_none, t_final, raise_on_fault=False)
        out["none_cpu_s"] = time.process_time() - c1
        why = _cbf_evidence(sys_, extra, states, ref.response.states)
        if why is None:
            for k in ("wall_s", "cpu_s", "nfev", "complete", "samples"):
                out.pop(k, None)
            out["skipped"] = (f'the {engine} engine accepts [safety] avoidance = "cbf" but applies '
                              f"no filter: no cbf key in result.extra, no cbf attribute, and the "
                              f'same trajectory as avoidance = "none"')
            return
        out["cbf_evidence"] = why
        out["none_wall_s"] = ref.wall_seconds
    if sys_.nstates <= 100 and mode != "cbf":
        out["x_final"] = r.response.states[:, -1].tolist()


def _run_case(spec):
    """Build and integrate one case; return a dict of figures (runs in the child)."""
    import formation.simulate  # noqa: F401  (numpy, scipy, python-control, networkx)

    warnings.simplefilter("ignore")  # Lemma 1 notes on the large graphs
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    s0 = time.perf_counter()
    graph, sc = scenario_of(spec)
    out = dict(spec, scenario_s=time.perf_counter() - s0)
    if spec["engine"] == "plain":
        (_plain_sampled if spec["mode"] == "sampled" else _plain_continuous)(spec, graph, sc, out)
    else:
        _engine_run(spec, graph, sc, out)
    out["rss_imports_mb"] = rss0 / 1024
    out["rss_self_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if "wall_s" in out:
        out["us_per_eval"] = 1e6 * out["wall_s"] / max(1, out["nfev"])
    return out


def _child(spec, timeout):
    """Run one case in a subprocess (under /usr/bin/time if it exists); its figures as a dict."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", json.dumps(spec)]
    timed = os.access(TIME_BIN, os.X_OK)
    with tempfile.NamedTemporaryFile("r", suffix=".maxrss", delete=False) as fh:
        rss_file = fh.name
    if timed:
        cmd = [TIME_BIN, "-f", "%M", "-o", rss_file] + cmd
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    w0 = time.perf_counter()
    # a session of its own, so that a timeout ends the case and not only /usr/bin/time
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        os.unlink(rss_file)
        return dict(spec, error=f"timed out after {timeout:g} s",
                    elapsed_s=time.perf_counter() - w0)
    elapsed = time.perf_counter() - w0
    peak_kb = None
    if timed:
        try:
            txt = Path(rss_file).read_text().split()
            peak_kb = int(txt[-1]) if txt and txt[-1].isdigit() else None
        except OSError:
            pass
    os.unlink(rss_file)
    lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
    if p.returncode or not lines:
        tail = [ln for ln in stderr.strip().splitlines() if not ln.startswith("Command ")]
        return dict(spec, error=(tail or ["failed"])[-1], elapsed_s=elapsed)
    out = json.loads(lines[-1])
    out["elapsed_s"] = elapsed
    if peak_kb is not None:
        out["rss_peak_mb"], out["rss_source"] = peak_kb / 1024, "time"
    else:
        out["rss_peak_mb"], out["rss_source"] = out.get("rss_self_mb"), "ru_maxrss"
    return out


# --------------------------------------------------------------------------- the plan


def _spec(case, mode, n, graph, obstacles, engine, t_final, kernel=None, walls=0, moving=0):
    world = (f" walls={walls}" if walls else "") + (f" moving={moving}" if moving else "")
    name = f"{mode} {case} N={n} {graph} obst={obstacles}{world} {engine}"
    return dict(name=name, case=case, mode=mode, n=n, graph=graph, obstacles=obstacles,
                engine=engine, t_final=t_final, kernel=kernel, walls=walls, moving=moving)


def plan(quick):
    """``(repeated paper cases, once-only cases, scaling sizes)``."""
    T_paper = 20.0 if quick else 100.0
    engines = ("plain", "blocks", "fused")
    paper = [_spec("paper", "continuous", 2, "paper", obs, e, T_paper)
             for obs in (2, 0) for e in engines]
    paper += [_spec("paper", "sampled", 2, "paper", 2, e, T_paper) for e in engines]
    sizes = (10, 100) if quick else (10, 100, 1000)
    graphs = ("binary_tree",) if quick else ("chain", "binary_tree", "random")
    T = 5.0 if quick else 20.0
    cases = []
    for n in sizes:
        for g in graphs:
            for m in (0, 20):
                cases.append(_spec("grid", "continuous", n, g, m, "fused", T))
                if n == 10 or (n == 100 and g == "binary_tree" and not quick):
                    cases.append(_spec("grid", "continuous", n, g, m, "blocks", T))
                if n == 10:
                    cases.append(_spec("grid", "continuous", n, g, m, "plain", T))
    # scaling: N = 10,000 against N = 1,000 (quick: 1,000 against 100), binary tree
    small, big = (100, 1000) if quick else (1000, 10000)
    for m in ((0,) if quick else (0, 20)):
        cases.append(_spec("grid", "continuous", big, "binary_tree", m, "fused", T))
    # sampled at 50 Hz: N = 1,000 (quick: 100), numpy kernel
    cases.append(_spec("grid", "sampled", 100 if quick else 1000, "binary_tree", 0, "fused",
                       5.0 if quick else 20.0, kernel="numpy"))
    # the CBF filter at 50 Hz (guarded)
    for n in ((10, 100) if quick else (100, 1000)):
        cases.append(_spec("grid", "cbf", n, "binary_tree", 0, "fused", 2.0 if quick else 20.0,
                           kernel="numpy"))
    # ... with wall segments and moving obstacles within the robots' sensing range (issue 22)
    cases.append(_spec("grid", "cbf", 100 if quick else 1000, "binary_tree", 0, "fused",
                       2.0 if quick else 20.0, kernel="numpy",
                       **(CBF_WORLD_QUICK if quick else CBF_WORLD)))
    return paper, cases, (small, big)


# --------------------------------------------------------------------------- the report


def _fmt(v, nd=2):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:,.{nd}f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def _notes(r):
    notes = []
    if r.get("fault"):
        notes.append(f"fault: {r['fault']}")
    if "saturated" in r:
        notes.append(f"wheel limit binds in {100 * r['saturated']:.1f}% of robot-samples")
    if "z_final" in r:
        notes.append(f"max abs z at the end {r['z_final']:.3g} m")
    if r.get("mode") == "cbf" and "wall_s" in r:
        steps = r.get("samples") or r.get("nfev")
        if r.get("cbf_s") is not None:
            notes.append(f"filter {1e3 * r['cbf_s'] / steps:.3f} ms/step "
                         f"({100 * r['cbf_s'] / r['wall_s']:.0f}% of the loop)")
        elif r.get("cbf_extra"):
            notes.append("result.extra: " + ", ".join(f"{k} = {v:g}" for k, v in r["cbf_extra"].items()))
        else:
            notes.append("no filter timing in result.extra: the whole step is the figure")
        if r.get("none_wall_s") is not None:
            d, dc = r["wall_s"] - r["none_wall_s"], r["cpu_s"] - r["none_cpu_s"]
            what = ("the filter and the check of every row against the applied nu (§19, "
                    "barrier_violations) take" if "barrier_violations" in r else "the filter takes")
            notes.append(f'without avoidance (avoidance = "none") {r["none_wall_s"]:.2f} s wall, '
                         f'{r["none_cpu_s"]:.2f} s CPU, so {what} about '
                         f"{1e3 * d / steps:.2f} ms/step wall ({100 * d / r['wall_s']:.0f}% of the "
                         f"loop), {1e3 * dc / steps:.2f} ms/step CPU "
                         f"({100 * dc / r['cpu_s']:.0f}%)")
        if "cbf_active" in r:
            notes.append(f"filter active in {100 * r['cbf_active']:.1f}% of robot-samples")
        notes.append(f"filter found by: {r.get('cbf_evidence')}")
        w = r.get("world") or {}
        if "walls" in w:
            notes.append(f"{w['walls_in_range']} of {w['walls']} walls were some robot's nearest "
                         f"wall within sensing range ({w['robots_near_walls']} robots had one); "
                         f"least gap to a wall {w['min_gap_to_walls']:.3f} m")
        if "movers" in w:
            notes.append(f"{w['movers_in_range']} of {w['movers']} moving obstacles within sensing "
                         f"range of {w['robots_near_movers']} robots; least gap to one "
                         f"{w['min_gap_to_movers']:.3f} m")
        if "barrier_violations" in r:
            notes.append(f"barrier rows broken by the wheel scaling at {r['barrier_violations']} "
                         f"robot-samples")
    if (r.get("scenario_s") or 0) > 5:
        notes.append(f"making the scenario took {r['scenario_s']:.0f} s")
    if r.get("rss_source") == "ru_maxrss":
        notes.append("peak RSS from the child's ru_maxrss (no /usr/bin/time)")
    return "; ".join(notes)


def table(rows):
    head = ["mode", "case", "N", "graph", "obst.", "engine", "kernel (rhs / Jacobian)", "method",
            "T (s)", "wall (s)", "CPU (s)", "RHS evals or samples", "Jacobians",
            "µs per eval or sample", "build (s)", "peak RSS (MB)", "case total (s)", "ok", "notes"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        first = [r["mode"], r["case"], r["n"], r["graph"], r["obstacles"], r["engine"]]
        if "error" in r or "skipped" in r:
            what = "error: " + r["error"] if "error" in r else "skipped (see Not run)"
            cells = first + ["-", "-", r["t_final"], what] + ["-"] * 6 \
                + [r.get("elapsed_s"), "no", ""]
        else:
            cells = first + [r.get("kernel"), r["method"], r["t_final"], r["wall_s"], r["cpu_s"],
                             r["nfev"], r.get("njev"), r["us_per_eval"], r.get("build_s"),
                             r.get("rss_peak_mb"), r.get("elapsed_s"), bool(r["complete"]),
                             _notes(r)]
        lines.append("| " + " | ".join(_fmt(c, 1 if k in (15, 16) else 2)
                                        for k, c in enumerate(cells)) + " |")
    return "\n".join(lines)


def _ok(r):
    return r is not None and "error" not in r and "skipped" not in r


def _find(rows, **kw):
    for r in rows:
        if all(r.get(k) == v for k, v in kw.items()) and _ok(r):
            return r
    return None


def ratios(rows, scale):
    """The targets of the issues, as (name, value, limit, met)."""
    out = []
    small, big = scale
    for key in ("wall_s", "cpu_s"):
        what = "wall" if key == "wall_s" else "CPU"
        for mode, label in (("continuous", "paper with obstacles, continuous"),
                            ("sampled", "paper at 50 Hz, wheel limit 20 rad/s")):
            p = _find(rows, case="paper", mode=mode, obstacles=2, engine="plain")
            b = _find(rows, case="paper", mode=mode, obstacles=2, engine="blocks")
            f = _find(rows, case="paper", mode=mode, obstacles=2, engine="fused")
            if p and f:
                v = p[key] / f[key]
                out.append((f"plain / fused, {label} ({what})", v, ">= 5", v >= 5))
            if p and b:
                v = b[key] / p[key]
                out.append((f"blocks / plain, {label} ({what})", v, "<= 3", v <= 3))
        pairs = [(100, 1000, 15)] + ([(small, big, 12)] if (small, big) != (100, 1000) else [])
        for lo, hi, lim in pairs:
            for m in (0, 20):
                a = _find(rows, mode="continuous", case="grid", n=hi, graph="binary_tree",
                          obstacles=m, engine="fused")
                c = _find(rows, mode="continuous", case="grid", n=lo, graph="binary_tree",
                          obstacles=m, engine="fused")
                if a and c:
                    v = a[key] / c[key]
                    out.append((f"fused N={hi:,} / N={lo:,}, binary tree, {m} obstacles ({what})",
                                v, f"<= {lim}", v <= lim))
    for m in (0, 20):
        a = _find(rows, mode="continuous", case="grid", n=big, graph="binary_tree", obstacles=m,
                  engine="fused")
        if a and a.get("rss_peak_mb") is not None:
            v = a["rss_peak_mb"] / 1024
            src = "/usr/bin/time -f %M" if a.get("rss_source") == "time" else "ru_maxrss"
            out.append((f"peak memory (GB), fused N={big:,}, {m} obstacles ({src})", v, "<= 3",
                        v <= 3))
    for r in rows:
        if r.get("mode") == "cbf" and _ok(r):
            steps = r.get("samples") or r["nfev"]
            if r.get("cbf_s") is not None:
                v, what = 1e3 * r["cbf_s"] / steps, "the filter"
            else:
                v, what = 1e3 * r["wall_s"] / steps, "the whole step (no filter timing exposed)"
            lim = "<= 5" if r["n"] >= 1000 else "-"
            world = (f", {r['walls']} wall segments and {r['moving']} moving obstacles"
                     if r.get("walls") or r.get("moving") else "")
            out.append((f"CBF ms per control step, N={r['n']:,}{world}, {what}", v, lim,
                        v <= 5 if r["n"] >= 1000 else None))
            if r.get("none_cpu_s") is not None and "barrier_violations" in r:
                # with a moving obstacle every sample also checks every row against the applied
                # nu (§19): outside the filter's own time, but part of the step
                v = 1e3 * (r["cpu_s"] - r["none_cpu_s"]) / steps
                out.append((f"CBF ms per control step, N={r['n']:,}{world}, the filter and the "
                            f"§19 row check, as the CPU time over the same loop with "
                            f'avoidance = "none" and no walls', v, "-", None))
            if r.get("none_cpu_s") is not None and r.get("cbf_s") is None:
                v = 1e3 * (r["cpu_s"] - r["none_cpu_s"]) / steps
                out.append((f"CBF ms per control step, N={r['n']:,}{world}, the filter, estimated as the "
                            f'CPU time over the same loop with avoidance = "none"', v, lim,
                            v <= 5 if r["n"] >= 1000 else None))
    return out


def agreement(rows):
    """Lines: how far each engine's final state of a paper case is from the fused one's."""
    import numpy as np

    lines = []
    for mode in ("continuous", "sampled"):
        for m in (2, 0):
            f = _find(rows, case="paper", mode=mode, obstacles=m, engine="fused")
            if not f or "x_final" not in f:
                continue
            for e in ("plain", "blocks"):
                o = _find(rows, case="paper", mode=mode, obstacles=m, engine=e)
                if o and "x_final" in o and len(o["x_final"]) == len(f["x_final"]):
                    d = float(np.max(np.abs(np.subtract(o["x_final"], f["x_final"]))))
                    lines.append(f"- paper, {mode}, {m} obstacles: {e} vs fused, max |x(T)| "
                                 f"difference {d:.2g}")
    return lines


def _machine():
    import control
    import numpy
    import scipy

    threads = [f"{k}={os.environ[k]}" for k in BLAS_THREADS if k in os.environ]
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, numpy {numpy.__version__}, "
            f"scipy {scipy.__version__}, python-control {control.__version__}, "
            f"BLAS threads: {', '.join(threads) or 'the library default'}")


def _command(argv):
    args = " ".join(shlex.quote(a) for a in argv)
    direct = f".venv/bin/python benchmarks/run.py{' ' + args if args else ''}"
    if os.environ.get("MAKELEVEL"):  # run by make
        make = "make bench" + (f" BENCH_ARGS={shlex.quote(args)}" if args else "")
        return f"`{make}` (`{direct}`)"
    return f"`{direct}`"


def _progress(r):
    if "error" in r:
        return "error: " + r["error"]
    if "skipped" in r:
        return "skipped: " + r["skipped"]
    return (f"wall {r['wall_s']:8.2f} s  evals/samples {r['nfev']:>7}  "
            f"peak {r.get('rss_peak_mb') or 0:7.1f} MB  case {r['elapsed_s']:6.1f} s")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run: every kind of case, shorter and smaller")
    ap.add_argument("--repeat", type=int, default=None,
                    help="runs of each paper case, fastest kept (default 3, 1 with --quick)")
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per case")
    ap.add_argument("--only", help="run only the cases whose name matches this regular "
                                   "expression (e.g. 'sampled', 'N=10000'); no crossover unless "
                                   "it matches 'crossover'")
    ap.add_argument("--out", default=None,
                    help="the report (default benchmarks/results.md; with --quick or --only "
                         "benchmarks/results-quick.md)")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(_run_case(json.loads(args.case))))
        return 0
    out_path = Path(args.out or HERE / ("results-quick.md" if args.quick or args.only
                                        else "results.md"))

    repeat = args.repeat or (1 if args.quick else 3)
    paper, cases, scale = plan(args.quick)
    if args.only:
        rx = re.compile(args.only)
        paper = [s for s in paper if rx.search(s["name"])]
        cases = [s for s in cases if rx.search(s["name"])]
    run_crossover = not args.only or re.search(args.only, "crossover")
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    load0 = os.getloadavg()
    machine = _machine()  # now: the sweeps' Dask nannies set the BLAS variables later
    t0 = time.perf_counter()
    rows, best, elapsed = [], {}, {}
    for rep in range(repeat):  # interleaved, so that a busy moment hits every engine
        for spec in paper:
            r = _child(spec, args.timeout)
            key = spec["name"]
            elapsed[key] = elapsed.get(key, 0.0) + r.get("elapsed_s", 0.0)
            print(f"[rep {rep + 1}/{repeat}] {key:50s} {_progress(r)}", flush=True)
            if key not in best or (_ok(r) and r["wall_s"] < best[key].get("wall_s", 1e99)):
                best[key] = r
    for spec in paper:
        r = best[spec["name"]]
        r["elapsed_s"] = elapsed[spec["name"]]  # all repetitions
        rows.append(r)
    for spec in cases:
        r = _child(spec, args.timeout)
        rows.append(r)
        print(f"{spec['name']:58s} {_progress(r)}", flush=True)
    sweep_rows, sweep_s = None, 0.0
    if not args.only or re.search(args.only, "sweep"):
        from benchmarks.sweep_bench import measure as sweep_measure

        print("[sweeps on Dask: 1 and 2 local workers]", flush=True)
        s0 = time.perf_counter()
        sweep_rows = sweep_measure()
        sweep_s = time.perf_counter() - s0
    goals, goals_s = None, 0.0
    if not args.only or re.search(args.only, "sweep"):
        from benchmarks.sweep_bench import measure_goals

        print("[Monte Carlo: sampled and continuous sweeps, one run from the command line]",
              flush=True)
        s0 = time.perf_counter()
        goals = measure_goals(args.quick)
        goals_s = time.perf_counter() - s0
    scale_run, scale_s = None, 0.0
    if not args.only or re.search(args.only, "whole run"):
        from benchmarks.run_scale import SIZES as SCALE_SIZES, measure as scale_measure

        sizes = (100, 1000) if args.quick else SCALE_SIZES
        print(f"[whole formation-sim run, N = {sizes[0]:,} and {sizes[1]:,}]", flush=True)
        s0 = time.perf_counter()
        scale_run = scale_measure(sizes, t_final=5.0 if args.quick else 20.0)
        scale_s = time.perf_counter() - s0
    live_rows, live_skip, live_s = None, None, 0.0
    if not args.only or re.search(args.only, "live"):
        from benchmarks.live_bench import CASES as LIVE_CASES, QUICK_CASES as LIVE_QUICK
        from benchmarks.live_bench import available as live_available, measure as live_measure

        live_skip = live_available()
        if live_skip:
            print(f"[live loop over ROS 2: skipped: {live_skip}]", flush=True)
        else:
            print("[live loop over ROS 2: lockstep against fake-robots]", flush=True)
            s0 = time.perf_counter()
            live_rows = live_measure(LIVE_QUICK if args.quick else LIVE_CASES)
            live_s = time.perf_counter() - s0
    cross, cross_s = None, 0.0
    if run_crossover:
        from benchmarks.crossover import QUICK_SIZES, SIZES, measure, table as crossover_table

        print("[crossover of the fused engine's kernels]", flush=True)
        c0 = time.perf_counter()
        cross = crossover_table(measure(QUICK_SIZES if args.quick else SIZES))
        cross_s = time.perf_counter() - c0
    total = time.perf_counter() - t0
    load1 = os.getloadavg()

    from formation.engines.fused import SCALAR_JAC_MAX_ROBOTS, SCALAR_MAX_ROBOTS

    tab = table(rows)
    rat = ratios(rows, scale)
    rtab = ["| target | measured | limit | met |", "|---|---|---|---|"]
    if sweep_rows is not None:
        from benchmarks.sweep_bench import GOAL, ratio as sweep_ratio

        q = sweep_ratio(sweep_rows)
        rat.append(("sweep of 8 one-second runs: running time, 2 workers / 1 worker", q,
                    f"<= {GOAL}", q <= GOAL))
    if goals is not None:
        from benchmarks.sweep_bench import goal_ratios

        rat += goal_ratios(goals)
    if scale_run is not None:
        from benchmarks.run_scale import RATIO_TARGET, RSS_TARGET_KB

        lo, hi = min(scale_run["runs"]), max(scale_run["runs"])
        runs_ok = all(r["code"] == 0 for r in scale_run["runs"].values())
        rat.append((f"whole formation-sim run (CSV, metrics, figures), N={hi:,} / N={lo:,}",
                    scale_run["ratio"], f"<= {RATIO_TARGET:g}",
                    runs_ok and scale_run["ratio"] <= RATIO_TARGET))
        kb = scale_run["runs"][hi]["rss_kb"]
        if kb is not None:
            rat.append((f"peak memory (GB), whole formation-sim run, N={hi:,}", kb / 2**20,
                        f"<= {RSS_TARGET_KB / 2**20:g}", kb <= RSS_TARGET_KB))
    rtab += [f"| {n} | {v:.2f} | {lim} | {'-' if ok is None else ('yes' if ok else 'no')} |"
             for n, v, lim, ok in rat]
    skipped = [f"- {r['name']}: {r['skipped']}" for r in rows if "skipped" in r]
    failed = [f"- {r['name']}: {r['error']}" for r in rows if "error" in r]
    rss_src = ("`/usr/bin/time -f %M` around the case's subprocess"
               if all(r.get("rss_source") == "time" for r in rows if _ok(r))
               else "the case's own `ru_maxrss` (no `/usr/bin/time` here) or, where it was "
                    "there, `/usr/bin/time -f %M`")
    anchor = ", ".join(f"{s * 1e3:g} ms at N = {n}" for n, s in ROBOTARIUM)
    per_kind = {}
    for r in rows:
        per_kind[r["mode"]] = per_kind.get(r["mode"], 0.0) + (r.get("elapsed_s") or 0.0)
    durations = ", ".join(f"{k} {v / 60:.1f} min" for k, v in per_kind.items())
    imports = next((r["rss_imports_mb"] for r in rows if _ok(r) and "rss_imports_mb" in r), 0)
    md = f"""## Results

Command: {_command(argv)}, started {started}, {total / 60:.1f} min in all
({durations}, crossover {cross_s / 60:.1f} min, whole runs {scale_s / 60:.1f} min, live loop
{live_s / 60:.1f} min).
Machine: {machine}; load average {load0[0]:.2f} at the start, {load1[0]:.2f} at the end
(other processes share these cores, so compare the CPU column too).

How to read this: `benchmarks/README.md`. In short: wall and CPU time are of the run alone
(integration or sample loop, fault checks and outputs included; building is separate); the
evals column counts right-hand sides in continuous time and control samples in sampled
runs, and µs per eval or sample divides the wall time by it. Peak RSS: {rss_src}, whole
process (interpreter and libraries are about {imports:.0f} MB). "case total" is the
subprocess's elapsed time (scenario, build, run; all repetitions for the paper cases).
Paper cases: {f"fastest of {repeat} interleaved runs" if repeat > 1 else "one run each"}.

{tab}

### Targets

{chr(10).join(rtab)}

The CBF anchor is the Robotarium's centralized barrier certificate: {anchor} (figures recorded
once from its own code, one cvxopt QP over all pairs, on a machine like this one; not rerun by
`make bench`).

Final states of the paper cases against the fused engine's:
{chr(10).join(agreement(rows)) or '- (none to compare)'}

### Not run

{chr(10).join(skipped + failed + ['- ' + w for w in NOT_RUN])}
"""
    if sweep_rows is not None:
        from benchmarks.sweep_bench import table as sweep_table

        md += f"""
### Sweeps on Dask

`benchmarks/sweep_bench.py`, in the same run ({sweep_s:.0f} s): 8 runs of the paper's scenario
over 1 s of simulated time through `formation.sweep.run_sweep` on a `LocalCluster` of 1 and
of 2 worker processes. "running" is from submission to the last result (workers up and
warm); "total" includes starting and stopping the cluster.

{sweep_table(sweep_rows)}
"""
    if goals is not None:
        from benchmarks.sweep_bench import goals_table

        md += f"""
### Monte Carlo

`benchmarks/sweep_bench.py` (`measure_goals`), in the same run ({goals_s:.0f} s): the paper's
data with random starts (r1's x, r2's y), as `formation-sim sweep --workers 2 --engine fused`
processes: sampled at 50 Hz (wheel limits 20 rad/s, normalized adaptation) and in
continuous time; runs per second per worker against the kernel's own cost per run (its
compiled loop alone, warm: the physical limit here); and one `formation-sim run --engine
fused --no-plots` of the paper against its integration. Command: {_command(argv)}
(alone: `.venv/bin/python benchmarks/sweep_bench.py --goals`).

{goals_table(goals)}
"""
    if scale_run is not None:
        lines = []
        for n, r in sorted(scale_run["runs"].items()):
            rss = "-" if r["rss_kb"] is None else f"{r['rss_kb'] / 1024:.0f}"
            lines.append(f"| {n:,} | {r['seconds']:.1f} | {rss} | {r['code']} |")
        md += f"""
### The whole run at scale

`benchmarks/run_scale.py`, in the same run: one `formation-sim run` process per size (the
binary-tree circle case, no obstacles, fused engine), from reading the scenario to the last
figure: CSV, metrics.json and every figure included, under `/usr/bin/time -f %M`.

| N | seconds | peak RSS (MB) | exit |
|---|---|---|---|
{chr(10).join(lines)}
"""
    if live_rows is not None or live_skip:
        from benchmarks.live_bench import notes as live_notes, table as live_table

        body = (f"Skipped: {live_skip}." if live_skip else
                live_table(live_rows) + "\n\n" + "\n".join(live_notes(live_rows)))
        md += f"""
### The live loop

`benchmarks/live_bench.py`, in the same run ({live_s:.0f} s): `formation-sim live --lockstep`
(centralized) against `formation-sim fake-robots --lockstep` in another process over loopback
DDS, on the binary-tree grid at 50 Hz with the CBF (the full run: also without it, at N = 5
and 50); ms per sample, p50 / p99.
Compute and cycle are the node's own `compute_ms` and `interval_ms` (its `metrics.json`):
from sample k's odometry in hand to its commands published, and from one sample to the next
(the fake robots' round trip included). The controller step is the law alone, replayed
without ROS on the poses the node read. The period is 20 ms.

{body}
"""
    if cross is not None:
        md += f"""
### The fused engine's kernels

`benchmarks/crossover.py`, in the same run: µs per single-state right-hand side and per
Jacobian at the grid scenarios (binary tree; with obstacles, robot k 1 m from obstacle k),
every call at a new state (64 perturbed states cycled), for the scalar kernel (Python floats,
robot by robot), the numpy one and the compiled one where `kernel="auto"` compiles it;
numpy/scalar > 1 means the scalar one is faster; the last column is what `auto` takes
(right-hand side / Jacobian). `kernel="auto"` (the default; the kernel column above says which
ran) takes the scalar right-hand side up to {SCALAR_MAX_ROBOTS} robots and its Jacobian up to
{SCALAR_JAC_MAX_ROBOTS}. A whole run also checks faults on the right-hand side's kernel:
`python benchmarks/crossover.py` alone times whole runs too (docs/speed.md).

{cross}
"""
    out_path.write_text(md)
    print()
    print(tab)
    print()
    for n, v, lim, ok in rat:
        met = "-" if ok is None else ("met" if ok else "NOT met")
        print(f"{n:75s} {v:8.2f}  (target {lim}: {met})")
    print()
    for line in agreement(rows) + skipped + failed:
        print(line)
    print(f"\nwrote {out_path} ({total / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
