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

Usage::

    .venv/bin/python benchmarks/sweep_bench.py            # about a minute on 2 idle cores
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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


def main():
    rows = measure()
    print(table(rows))
    q = ratio(rows)
    print(f"\n2 workers / 1 worker (running time): {q:.2f} (goal <= {GOAL}: "
          f"{'met' if q <= GOAL else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
