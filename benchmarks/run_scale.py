"""The whole ``formation-sim run`` at N = 1,000 and 10,000 robots: time, ratio, peak memory.

The integration scales (benchmarks/run.py times it); this measures the run
around it as a user meets it: one ``formation-sim run`` process per case,
which reads the scenario, integrates (fused engine), and writes
``trajectory.csv``, ``metrics.json`` and every figure. The scenarios are the
benchmark's binary-tree circle cases (:func:`benchmarks.cases.grid_scenario`,
no obstacles, 20 s), written as TOML files. Each process runs under
``/usr/bin/time -f %M`` when it exists, so its peak resident memory is its own.

Target (issue 21): the run of 10,000 robots takes at most 15 times that of
1,000, in at most 3 GB peak RSS.

Usage::

    .venv/bin/python benchmarks/run_scale.py                  # N = 1,000 and 10,000
    .venv/bin/python benchmarks/run_scale.py --n 100 1000     # other sizes (smoke run)
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

__all__ = ["SIZES", "RATIO_TARGET", "RSS_TARGET_KB", "write_case", "run_cli", "measure",
           "main"]

#: The robot counts compared, the target ratio of their wall times and the memory cap.
SIZES = (1000, 10000)
RATIO_TARGET = 15.0
RSS_TARGET_KB = 3 * 1024 * 1024


def write_case(n, folder, t_final=20.0, graph="binary_tree"):
    """Write the N-robot benchmark case as ``folder/scale_<n>.toml``; return its path."""
    from benchmarks.cases import grid_scenario
    from graphs.writer import write_scenario

    _, sc = grid_scenario(n, graph, 0, t_final)
    path = os.path.join(folder, f"scale_{n}.toml")
    write_scenario(sc, path)
    return path


def run_cli(scenario_path, out_dir, extra=(), timeout=3600):
    """Run ``formation-sim run`` in its own process; ``{seconds, rss_kb, code}``.

    ``rss_kb`` is the peak resident memory from ``/usr/bin/time -f %M``, or
    None where that program is missing.
    """
    cmd = [sys.executable, "-m", "formation.cli", "run", scenario_path, "--out", out_dir,
           "--engine", "fused", "--quiet", *extra]
    timer = os.path.exists("/usr/bin/time")
    if timer:
        cmd = ["/usr/bin/time", "-f", "%M", "-o", os.path.join(out_dir + ".rss")] + cmd
    env = dict(os.environ, MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1")
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout)
    seconds = time.perf_counter() - t0
    rss = None
    if timer and os.path.exists(out_dir + ".rss"):
        with open(out_dir + ".rss") as fh:
            lines = [ln for ln in fh.read().split() if ln.isdigit()]
        rss = int(lines[-1]) if lines else None
    return {"seconds": seconds, "rss_kb": rss, "code": p.returncode,
            "stderr": p.stderr.strip().splitlines()[-3:]}


def measure(sizes=SIZES, t_final=20.0, folder=None):
    """Run every size once; the figures and the verdict as a dict.

    Returns
    -------
    dict
        ``runs``: ``{n: {seconds, rss_kb, code, stderr}}``; ``ratio``: the
        largest size's seconds over the smallest's; ``ok``: whether the ratio
        is at most :data:`RATIO_TARGET`, every peak RSS at most
        :data:`RSS_TARGET_KB` and every run exited 0.
    """
    own = folder is None
    folder = tempfile.mkdtemp(prefix="run_scale_") if own else folder
    try:
        runs = {}
        for n in sizes:
            path = write_case(n, folder, t_final)
            runs[n] = run_cli(path, os.path.join(folder, f"out_{n}"))
        lo, hi = min(sizes), max(sizes)
        ratio = runs[hi]["seconds"] / runs[lo]["seconds"]
        ok = (ratio <= RATIO_TARGET and all(r["code"] == 0 for r in runs.values())
              and all(r["rss_kb"] is None or r["rss_kb"] <= RSS_TARGET_KB for r in runs.values()))
        return {"runs": runs, "ratio": ratio, "ok": ok}
    finally:
        if own:
            shutil.rmtree(folder, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=list(SIZES), help="robot counts")
    ap.add_argument("--t-final", type=float, default=20.0, help="simulated seconds (20)")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    res = measure(tuple(args.n), args.t_final)
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        for n, r in res["runs"].items():
            rss = "n/a" if r["rss_kb"] is None else f"{r['rss_kb'] / 1024:.0f} MB"
            print(f"N = {n:>6}: {r['seconds']:8.1f} s, peak RSS {rss}, exit {r['code']}"
                  + ("" if r["code"] == 0 else f" ({' / '.join(r['stderr'])})"))
        print(f"ratio {max(args.n)}/{min(args.n)}: {res['ratio']:.2f} (target <= {RATIO_TARGET:g}); "
              f"{'OK' if res['ok'] else 'NOT MET'}")
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
