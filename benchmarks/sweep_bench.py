"""Sweeps on Dask: runs per second with 1 and 2 local workers (part of ``make bench``).

Eight runs of the paper's scenario (the built-in default) over 1 s of simulated time,
each about 1 s of CPU (the start is stiff: robot 2's wheels reach about 1,100 rad/s at
t = 0.1 s), through :func:`formation.sweep.run_sweep` on a ``LocalCluster`` of 1 and then
2 worker processes (one thread each), twice, interleaved, the faster kept. The runs differ only in robot 1's initial heading
(1.000 to 1.007 rad), so they cost alike. Two times per cluster:

- **running**: from the submission of the eight tasks to the last result, with the workers
  up and their imports done (what the issue's goal compares: 2 workers <= 0.75 x 1);
- **total**: the whole ``run_sweep`` call, cluster start-up and shut-down included;

and the **worker time outside the tasks per run**: workers x running time less the
tasks' own time on their workers (``wall_seconds``: build, simulation, metrics), over the
runs. It is what Dask adds plus, with 2 workers, the tail where one worker has finished
and the other still runs.

Monte Carlo at the speed of the kernel (issue 26, :func:`measure_goals`), as ratios in one run:

- **sampled**: 200 runs of the paper's data at 50 Hz (100 s each, wheel limits of 20 rad/s,
  normalized adaptation; random starts: r1's x and r2's y uniform within 0.5 m of the
  paper's) as one ``formation-sim sweep --workers 2 --engine fused`` process, all in (the
  process: imports, cluster start, builds, metrics, the table, the figure), against 200 x
  the integration of one such run (the sweep's first run simulated again in one process,
  warm, the fastest of 4: ``SimulationResult.wall_seconds``; ``formation-sim run``'s own
  ``metrics.json`` figure, from a new process, is printed too); each worker's peak RSS (``sweep.json``: ``worker_peak_rss_kb``) against that
  ``formation-sim run`` process's (``/usr/bin/time -f %M``); and the kernel's own cost per run
  (:meth:`formation.engines.compiled.SampleKernel.run_many` alone, warm): the physical limit;
- **continuous**: the same 200 runs without ``[control]``: the overhead per run beyond its
  integration, as a share of the mean integration (``sweep.json``'s ``seconds_integrating``
  over the runs), two ways: **all in**, ``(2 x all in - the runs' integrations) / 200``
  (the workers' whole time, the process's fixed costs shared by the runs: the client's
  imports, the cluster's start and close, the table and the figure), the goal; and **in
  the tasks**, ``(the rows' wall_seconds - the runs' integrations) / 200`` (each run's build,
  metrics and row: each worker's first build loads numba and the compiled kernel, about
  0.3 s). With few runs the fixed costs dominate the first;
- **one run**: ``formation-sim run --engine fused --no-plots`` of the paper: the process's
  wall time against 2 x its integration plus the interpreter's start (``python -c pass``),
  and the imports alone (``python -c "import formation.cli"``).

``--quick``: 40 sampled runs of 20 s, 8 continuous runs of 20 s, the same one run.

Usage::

    .venv/bin/python benchmarks/sweep_bench.py            # about a minute on 2 idle cores
    .venv/bin/python benchmarks/sweep_bench.py --goals [--quick]   # the three goals
"""

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RUNS = 8
SWEEP = """base = "default"
[set]
"simulation.t_final" = 1.0
"simulation.output_step" = 0.1
[grid]
"robots.r1.pose[2]" = [{headings}]
"""
#: The goal of the issue: 2 workers take at most this share of 1 worker's time.
GOAL = 0.75


def measure(workers=(1, 2), runs=RUNS, repeat=2):
    """Rows ``(workers, runs, running s, total s, runs per second (running), worker time outside
    the tasks per run s)``: the fastest of ``repeat`` interleaved sweeps per worker count.

    Interleaved because the first cluster of a process starts cold: measured once in the
    order 1, 2 its tasks ran 1.5x slower than later ones, and the ratio read 0.34.
    """
    from formation.sweep import run_sweep

    text = SWEEP.format(headings=", ".join(f"{1.0 + 0.001 * k:.3f}" for k in range(runs)))
    best = {}
    for _ in range(repeat):
        for n in workers:
            t0 = time.perf_counter()
            table = run_sweep(text, workers=n, progress=False)
            total = time.perf_counter() - t0
            assert table["complete"].all() and len(table) == runs, table
            running = table.attrs["sweep"]["seconds_running"]
            overhead = (n * running - table["wall_seconds"].sum()) / runs
            row = (n, runs, running, total, runs / running, overhead)
            if n not in best or running < best[n][2]:
                best[n] = row
    return [best[n] for n in workers]


def table(rows):
    """A markdown table of :func:`measure`'s rows and the ratio 2 workers / 1 worker."""
    lines = ["| workers | runs | running (s) | total (s) | runs per second | outside tasks per run (ms) |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {n} | {k} | {r:.2f} | {t:.2f} | {rps:.2f} | {1e3 * o:.0f} |"
              for n, k, r, t, rps, o in rows]
    return "\n".join(lines)


def ratio(rows):
    """Running time with 2 workers over that with 1 (goal <= 0.75)."""
    by = {n: r for n, _, r, *_ in rows}
    return by[2] / by[1]


# --------------------------------------------------------------------------- issue 26

#: The goals of issue 26: all in <= 200 x one run's integration; a worker's peak RSS <= 2 x
#: one run's; continuous overhead per run <= 20 % of the integration; one run's process
#: <= 2 x its integration + the interpreter's start.
GOAL_SAMPLED, GOAL_MEMORY, GOAL_CONTINUOUS, GOAL_ONE_RUN = 1.0, 2.0, 0.20, 1.0
PAPER = ROOT / "graphs" / "scenarios" / "paper.toml"
#: What a fused continuous run of the paper cannot do without: the solver (LSODA), the
#: scenario's graph, the compiled kernel's compiler (the one-run goal's floor).
LIBRARIES = "import numpy, scipy.integrate, networkx, numba"
_EXIT = "; import os; os._exit(0)"  # how formation-sim ends (formation.cli.entry)
MONTE_CARLO = """base = "{base}"
title = "Monte Carlo of the paper ({kind})"
[set]
"simulation.t_final" = {t_final}
{control}
[random]
samples = {runs}
seed = 26
"robots.r1.pose[0]" = {{ uniform = [0.5, 1.5] }}
"robots.r2.pose[1]" = {{ uniform = [0.7, 1.7] }}
"""
SAMPLED_SET = """"control.rate" = 50.0
"control.adaptation" = "normalized"
"robots.r1.max_wheel_speed" = 20.0
"robots.r2.max_wheel_speed" = 20.0"""
WORKERS = 2


def _env():
    return dict(os.environ, MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                MKL_NUM_THREADS="1", PYTHONPATH=str(ROOT) + os.pathsep
                + os.environ.get("PYTHONPATH", ""))


def _timed(cmd, rss_file=None, timeout=7200):
    """Run ``cmd``; ``(wall seconds, exit code, stderr, peak RSS kB or None)``."""
    if rss_file is not None and os.access("/usr/bin/time", os.X_OK):
        cmd = ["/usr/bin/time", "-f", "%M", "-o", rss_file, *cmd]
    else:
        rss_file = None
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT,
                       timeout=timeout)
    wall = time.perf_counter() - t0
    rss = None
    if rss_file is not None and os.path.exists(rss_file):
        digits = [w for w in Path(rss_file).read_text().split() if w.isdigit()]
        rss = int(digits[-1]) if digits else None
    return wall, p.returncode, p.stderr, rss


def _write_sweep(folder, name, runs, t_final, sampled):
    path = Path(folder) / f"{name}.toml"
    path.write_text(MONTE_CARLO.format(base=PAPER, kind="50 Hz" if sampled else "continuous",
                                       t_final=t_final, runs=runs,
                                       control=SAMPLED_SET if sampled else ""))
    return path


def _sweep(path, out):
    """``formation-sim sweep`` in its own process: wall seconds, sweep.json, results.csv rows."""
    wall, code, err, _ = _timed([sys.executable, "-m", "formation.cli", "sweep", str(path),
                                 "--out", str(out), "--workers", str(WORKERS), "--engine",
                                 "fused", "--quiet"])
    if code != 0:
        raise RuntimeError(f"formation-sim sweep {path} exited {code}: {err.strip()[-500:]}")
    meta = json.loads((Path(out) / "sweep.json").read_text())
    with open(Path(out) / "results.csv") as fh:
        rows = sum(1 for _ in fh) - 1
    return wall, meta, rows, err


def _first_run(path, folder):
    """The sweep's first run as a scenario file (the one run the sweep is compared with)."""
    code = ("import sys; from graphs.sweep_file import read_sweep, expand_sweep; "
            "from graphs.writer import write_scenario; "
            "write_scenario(expand_sweep(read_sweep(sys.argv[1]))[0].scenario, sys.argv[2])")
    one = Path(folder) / f"{Path(path).stem}-run0.toml"
    subprocess.run([sys.executable, "-c", code, str(path), str(one)], check=True, env=_env(),
                   cwd=ROOT, capture_output=True)
    return one


def _one_run(scenario, folder, repeat):
    """``formation-sim run --engine fused --no-plots``: the fastest of ``repeat`` processes,
    ``{wall, integration, rss_kb}`` (its metrics.json's wall_seconds)."""
    best = None
    for k in range(repeat):
        out = Path(folder) / f"{Path(scenario).stem}-out{k}"
        wall, code, err, rss = _timed([sys.executable, "-m", "formation.cli", "run",
                                       str(scenario), "--out", str(out), "--engine", "fused",
                                       "--no-plots", "--quiet"], str(out) + ".rss")
        if code != 0:
            raise RuntimeError(f"formation-sim run {scenario} exited {code}: {err.strip()[-300:]}")
        integ = json.loads((out / "metrics.json").read_text())["wall_seconds"]
        got = {"wall": wall, "integration": integ, "rss_kb": rss}
        if best is None or got["wall"] < best["wall"]:
            best = got
    return best


_KERNEL_COST = """
import json, sys, time
import numpy as np
from graphs.sweep_file import read_sweep, expand_sweep
from formation.engines import build_system
from formation.simulate import sample_count
runs = expand_sweep(read_sweep(sys.argv[1]))
loops = [build_system("fused", None, r.scenario) for r in runs]
n = sample_count(float(runs[0].scenario.simulation.t_final), loops[0].period)
kern = loops[0].sample_kernel
refs = np.array([loops[0].fused.time_inputs(k * loops[0].period) for k in range(n)])
args = (np.stack([lp.sample_kernel.inp for lp in loops]), np.stack([lp.x0 for lp in loops]),
        np.stack([lp.noise(n).reshape(n, -1) for lp in loops]), refs, loops[0].delay)
kern.run_many(*[a[:1] if k < 3 else a for k, a in enumerate(args)])  # compiled or loaded
best = 1e99
for _ in range(3):
    t0 = time.perf_counter()
    kern.run_many(*args)
    best = min(best, time.perf_counter() - t0)
from formation.simulate import simulate
warm = min(simulate(loops[0], raise_on_fault=False).wall_seconds for _ in range(4))
print(json.dumps({"per_run": best / len(loops), "samples": n, "integration_warm": warm}))
"""


def _kernel_cost(path):
    p = subprocess.run([sys.executable, "-c", _KERNEL_COST, str(path)], capture_output=True,
                       text=True, env=_env(), cwd=ROOT, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def measure_goals(quick=False, folder=None):
    """The three goals of issue 26, measured in one run (module docstring): a dict.

    ``sampled``: ``runs``, ``all_in`` (s), ``integration`` (one run's, warm, s), ``ratio``
    (all in / runs x integration), ``integration_cli`` and ``ratio_cli`` (with
    ``formation-sim run``'s own figure), ``kernel_per_run`` (s), ``kernel_ratio`` (all in / runs x kernel
    per run), ``worker_rss_kb`` (per worker), ``run_rss_kb``, ``memory_ratio`` (the largest
    worker / one run), ``runs_per_second_per_worker``, ``meta`` (sweep.json's timings);
    ``continuous``: ``runs``, ``all_in``, ``integrating`` (the runs' sum, s), ``overhead``
    (per run beyond its integration, all in, share of the mean integration),
    ``overhead_in_tasks`` (the same within the runs' tasks), ``all_in_per_run`` and
    ``in_task_per_run`` (worker seconds per run, s), ``mean_integration``,
    ``runs_per_second_per_worker``; ``one_run``: ``wall``, ``integration``, ``python_start``,
    ``imports``, ``libraries`` (a process importing only :data:`LIBRARIES`, s), ``ratio``
    (wall / (2 x integration + python start)), ``floor_ratio`` ((libraries + integration) /
    the same: no process that imports those libraries and integrates can be below it).
    """
    own = folder is None
    folder = Path(tempfile.mkdtemp(prefix="sweep_goals_") if own else folder)
    try:
        n_s, t_s = (40, 20.0) if quick else (200, 100.0)
        n_c, t_c = (8, 20.0) if quick else (200, 100.0)
        res = {"quick": quick, "workers": WORKERS}
        # (a) sampled
        path = _write_sweep(folder, "sampled", n_s, t_s, sampled=True)
        one = _one_run(_first_run(path, folder), folder, 1 if quick else 3)
        wall, meta, rows, err = _sweep(path, folder / "sampled-out")
        assert rows == n_s, (rows, n_s)
        cost = _kernel_cost(path)
        peaks = [v for v in meta.get("worker_peak_rss_kb", {}).values() if v]
        warm = cost["integration_warm"]
        res["sampled"] = {
            "runs": n_s, "t_final": t_s, "all_in": wall, "integration": warm,
            "integration_cli": one["integration"], "ratio": wall / (n_s * warm),
            "ratio_cli": wall / (n_s * one["integration"]), "kernel_per_run": cost["per_run"],
            "kernel_ratio": wall / (n_s * cost["per_run"]), "worker_rss_kb": peaks,
            "run_rss_kb": one["rss_kb"],
            "memory_ratio": (max(peaks) / one["rss_kb"]) if peaks and one["rss_kb"] else None,
            "runs_per_second_per_worker": n_s / wall / WORKERS,
            "kernel_runs_per_second": 1.0 / cost["per_run"], "stderr": err.strip(),
            "meta": {k: meta[k] for k in meta if k.startswith("seconds_")}}
        # (b) continuous
        path = _write_sweep(folder, "continuous", n_c, t_c, sampled=False)
        wall, meta, rows, err = _sweep(path, folder / "continuous-out")
        assert rows == n_c, (rows, n_c)
        integ = meta["seconds_integrating"]
        import csv

        with open(folder / "continuous-out" / "results.csv") as fh:
            tasks = math.fsum(float(r["wall_seconds"]) for r in csv.DictReader(fh))
        res["continuous"] = {
            "runs": n_c, "t_final": t_c, "all_in": wall, "integrating": integ,
            "mean_integration": integ / n_c,
            "overhead": (WORKERS * wall - integ) / integ,
            "overhead_in_tasks": (tasks - integ) / integ,
            "all_in_per_run": WORKERS * wall / n_c, "in_task_per_run": tasks / n_c,
            "runs_per_second_per_worker": n_c / wall / WORKERS, "stderr": err.strip(),
            "meta": {k: meta[k] for k in meta if k.startswith("seconds_")}}
        # (c) one run of the paper from the command line
        paper = _one_run(PAPER, folder, 1 if quick else 3)
        start = min(_timed([sys.executable, "-c", "pass"])[0] for _ in range(3))
        # both end as formation-sim does (os._exit: no teardown of numba's and scipy's modules,
        # 0.3-0.7 s of a plain exit, docs/speed.md), so that they are parts of its process
        imports = min(_timed([sys.executable, "-c", "import formation.cli" + _EXIT])[0]
                      for _ in range(3))
        # the floor: a process that only imports the libraries such a run needs (the solver,
        # the graph, the compiled kernel's compiler) and then integrates for as long as the run
        libraries = min(_timed([sys.executable, "-c", LIBRARIES + _EXIT])[0] for _ in range(3))
        two = 2 * paper["integration"] + start
        res["one_run"] = dict(paper, python_start=start, imports=imports, libraries=libraries,
                              ratio=paper["wall"] / two,
                              floor_ratio=(libraries + paper["integration"]) / two)
        return res
    finally:
        if own:
            shutil.rmtree(folder, ignore_errors=True)


def goal_ratios(res):
    """``[(target, measured, limit, met)]`` of :func:`measure_goals` (benchmarks/run.py's table)."""
    s, c, o = res["sampled"], res["continuous"], res["one_run"]
    out = [(f"sweep of {s['runs']} sampled runs on {res['workers']} workers, all in / "
            f"({s['runs']} x one run's integration)", s["ratio"], f"<= {GOAL_SAMPLED:g}",
            s["ratio"] <= GOAL_SAMPLED)]
    if s["memory_ratio"] is not None:
        out.append(("a sweep worker's peak RSS / one formation-sim run's", s["memory_ratio"],
                    f"<= {GOAL_MEMORY:g}", s["memory_ratio"] <= GOAL_MEMORY))
    out.append((f"sweep of {c['runs']} continuous runs: overhead per run beyond its "
                "integration, all in / the integration", c["overhead"], f"<= {GOAL_CONTINUOUS:g}",
                c["overhead"] <= GOAL_CONTINUOUS))
    out.append((f"sweep of {c['runs']} continuous runs: overhead per run within its task "
                "(build, metrics, row) / the integration", c["overhead_in_tasks"],
                f"<= {GOAL_CONTINUOUS:g}", c["overhead_in_tasks"] <= GOAL_CONTINUOUS))
    out.append(("formation-sim run --engine fused --no-plots (paper): process / (2 x "
                "integration + python start)", o["ratio"], f"<= {GOAL_ONE_RUN:g}",
                o["ratio"] <= GOAL_ONE_RUN))
    out.append(("the same, floor: (a process importing numpy, scipy.integrate, networkx and numba "
                "+ the integration) / (2 x integration + python start)", o["floor_ratio"],
                f"<= {GOAL_ONE_RUN:g}", o["floor_ratio"] <= GOAL_ONE_RUN))
    return out


def _mb(kb):
    return "n/a" if kb is None else f"{kb / 1024:.0f} MB"


def goals_table(res):
    """Markdown: the three goals' figures (benchmarks/results.md)."""
    s, c, o = res["sampled"], res["continuous"], res["one_run"]
    mb = [f"{v / 1024:.0f}" for v in s["worker_rss_kb"]]
    lines = [
        "| sweep | runs | all in (s) | runs / s / worker | integration per run (s) | "
        "kernel per run (s) | all in / (runs x integration) | all in / (runs x kernel) |",
        "|---|---|---|---|---|---|---|---|",
        f"| sampled, 50 Hz, {s['t_final']:g} s | {s['runs']} | {s['all_in']:.1f} | "
        f"{s['runs_per_second_per_worker']:.1f} | {s['integration']:.3f} (one run, warm) | "
        f"{s['kernel_per_run']:.4f} | {s['ratio']:.2f} | {s['kernel_ratio']:.1f} |",
        f"| continuous, {c['t_final']:g} s | {c['runs']} | {c['all_in']:.1f} | "
        f"{c['runs_per_second_per_worker']:.2f} | {c['mean_integration']:.3f} (mean) | - | "
        f"{c['all_in'] / c['integrating']:.2f} | - |",
        "",
        f"Sampled: one run's integration is {s['integration']:.3f} s warm (the run again in "
        f"the same process, the fastest of 4) and {s['integration_cli']:.3f} s in "
        f"`formation-sim run`'s metrics.json (a new process: its first samples pay the first "
        f"calls), so all in / (runs x that) = {s['ratio_cli']:.2f}. Peak RSS per worker "
        f"{', '.join(mb) or 'n/a'} MB, one `formation-sim run` {_mb(s['run_rss_kb'])}; "
        f"the sweep's phases (sweep.json): "
        + ", ".join(f"{k[8:]} {v:.1f} s" for k, v in s["meta"].items()) + ".",
        f"Continuous: overhead per run beyond its integration {100 * c['overhead']:.1f} % of "
        f"the integration, all in ({res['workers']} x the process's wall time less the runs' "
        f"integrations, {c['integrating']:.1f} s in all; {c['all_in_per_run']:.3f} s of "
        f"worker time per run), {100 * c['overhead_in_tasks']:.1f} % within the runs' tasks "
        f"(build, metrics, row; {c['in_task_per_run']:.3f} s per run); phases: "
        + ", ".join(f"{k[8:]} {v:.1f} s" for k, v in c["meta"].items()) + ".",
        f"One run (paper, continuous): process {o['wall']:.2f} s, integration "
        f"{o['integration']:.2f} s, python start {o['python_start']:.2f} s, "
        f"`import formation.cli` {o['imports']:.2f} s, peak RSS {_mb(o['rss_kb'])}; a process "
        f"that only imports what the run needs (`python -c \"{LIBRARIES}\"`) takes "
        f"{o['libraries']:.2f} s, so (that + the integration) / (2 x integration + python "
        f"start) = {o['floor_ratio']:.2f}: the floor of any such process.",
    ]
    return "\n".join(lines)


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", action="store_true", help="issue 26's three goals")
    ap.add_argument("--quick", action="store_true", help="with --goals: a smaller smoke run")
    args = ap.parse_args(argv)
    if args.goals:
        res = measure_goals(args.quick)
        print(goals_table(res))
        print()
        for name, v, lim, ok in goal_ratios(res):
            print(f"{name}: {v:.2f} (target {lim}: {'met' if ok else 'NOT met'})")
        return 0
    rows = measure()
    print(table(rows))
    q = ratio(rows)
    print(f"\n2 workers / 1 worker (running time): {q:.2f} (goal <= {GOAL}: "
          f"{'met' if q <= GOAL else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
