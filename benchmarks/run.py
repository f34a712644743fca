"""Benchmarks of the three ways to integrate the closed loop (``make bench``).

Engines
-------
plain   benchmarks/baseline_numpy.py: a per-robot numpy loop under solve_ivp(LSODA)
blocks  graphs.builder.build_formation + formation.simulate.simulate (python-control blocks)
fused   formation.engines.fused.build_fused + formation.simulate.simulate (one right-hand side over all
        robots: the scalar kernel for few robots, vectorised numpy beyond; sparse Jacobian)

Cases
-----
- the paper's Section 4 scenario, 100 s, with its two obstacles and without
  (all three engines; repeated, the fastest run of each kept);
- N = 10, 100, 1000 robots on a chain, a binary tree and a random rooted
  digraph, with 0 and 20 obstacles, circle reference, 20 s
  (benchmarks/cases.py). The fused engine runs every case; the blocks engine
  N = 10 and the N = 100 binary tree, the plain loop N = 10 (see SKIPPED
  for why not more).

Every case runs in its own subprocess, so that its peak resident memory
(``ru_maxrss``) is its own. Figures: wall time of the integration (for
blocks and fused this includes the per-step fault checks and the output
evaluation, as ``SimulationResult.wall_seconds``), CPU time of the same,
right-hand-side evaluations, wall time per evaluation, build time and peak
memory. The targets of the speed issue are printed as ratios at the end
and written, with the table and the command line, to benchmarks/results.md
and to the results section of benchmarks/README.md.

Usage::

    .venv/bin/python benchmarks/run.py            # the full set (about 15 minutes on 2 cores)
    .venv/bin/python benchmarks/run.py --quick    # a smoke run (about a minute)
"""

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

#: Why some (engine, case) pairs are not run.
SKIPPED = {
    ("blocks", 1000): "python-control's interconnect keeps dense connection maps of about "
                      "44,000 x 38,000 and 26,000 x 82,000 entries (about 30 GB) for 1,000 robots",
    ("blocks", 100): "only the binary tree: about 10 ms per evaluation and 0.5-1.5 min per "
                     "case; the chain and the random graph are left out to keep make bench "
                     "near 20 minutes",
    ("plain", 100): "the plain loop runs the paper scenario and N = 10 only: its LSODA "
                    "builds dense finite-difference Jacobians, one evaluation per state",
}


# --------------------------------------------------------------------------- one case (child)


def _run_case(spec):
    """Build and integrate one case; return a dict of figures (runs in the child)."""
    import numpy as np
    import scipy.integrate  # noqa: F401
    import formation.simulate  # noqa: F401  (numpy, scipy, python-control, networkx)

    warnings.simplefilter("ignore")  # Lemma 1 notes on the large graphs
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    engine, t_final = spec["engine"], float(spec["t_final"])
    if spec["case"] == "paper":
        from graphs.scenario import default_scenario

        graph, sc = None, default_scenario()
        if not spec["obstacles"]:
            sc = sc.without_obstacles()
    else:
        from benchmarks.cases import grid_scenario

        graph, sc = grid_scenario(spec["n"], spec["graph"], spec["obstacles"], t_final)
    out = dict(spec)
    if engine == "plain":
        from benchmarks.baseline_numpy import PlainLoop
        import scipy.integrate

        b0 = time.perf_counter()
        loop = PlainLoop(graph, sc)
        out["build_s"] = time.perf_counter() - b0
        c0, w0 = time.process_time(), time.perf_counter()
        sol = scipy.integrate.solve_ivp(loop.rhs, (0.0, t_final), loop.x0, method="LSODA",
                                        rtol=sc.simulation.rtol, atol=sc.simulation.atol,
                                        t_eval=np.linspace(0.0, t_final,
                                                           int(round(t_final / sc.simulation.output_step)) + 1))
        out.update(wall_s=time.perf_counter() - w0, cpu_s=time.process_time() - c0,
                   nfev=loop.nfev, complete=sol.status == 0, method="LSODA", njev=None,
                   nsteps=None)
    else:
        from formation.engines.fused import build_system
        from formation.simulate import simulate

        b0 = time.perf_counter()
        sys_ = build_system(engine, graph, sc)
        out["build_s"] = time.perf_counter() - b0
        kwargs = {}
        if engine == "blocks" and sys_.nstates > 200:
            # LSODA's dense finite-difference Jacobian would cost one evaluation per
            # state; BDF with the pattern groups columns (the fused engine's pattern:
            # the states are the same).
            from formation.engines.fused import build_fused

            kwargs = dict(method="BDF", jac_sparsity=build_fused(graph, sc).jac_sparsity)
        c0 = time.process_time()
        r = simulate(sys_, t_final, raise_on_fault=False, **kwargs)
        out.update(wall_s=r.wall_seconds, cpu_s=time.process_time() - c0, nfev=r.nfev,
                   complete=r.complete, method=r.method, njev=r.extra.get("njev"),
                   nsteps=r.nsteps, fault=str(r.fault) if r.fault else None)
        if engine == "fused":
            out["engine"] = f"fused ({sys_.kernel})"
    out["rss_imports_mb"] = rss0 / 1024
    out["rss_peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["us_per_eval"] = 1e6 * out["wall_s"] / max(1, out["nfev"])
    return out


def _child(spec, timeout):
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", json.dumps(spec)]
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return dict(spec, error=f"timed out after {timeout:g} s")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode or not lines:
        return dict(spec, error=(p.stderr.strip().splitlines() or ["failed"])[-1])
    return json.loads(lines[-1])


# --------------------------------------------------------------------------- the plan


def plan(quick):
    """(repeated paper cases, once-only N cases)."""
    T_paper = 20.0 if quick else 100.0
    paper = [dict(case="paper", n=2, graph="paper", obstacles=obs, engine=e, t_final=T_paper)
             for obs in (2, 0) for e in ("plain", "blocks", "fused")]
    sizes = (10, 100) if quick else (10, 100, 1000)
    graphs = ("binary_tree",) if quick else ("chain", "binary_tree", "random")
    T = 5.0 if quick else 20.0
    cases = []
    for n in sizes:
        for g in graphs:
            for m in (0, 20):
                cases.append(dict(case="grid", n=n, graph=g, obstacles=m, engine="fused", t_final=T))
                if n == 10 or (n == 100 and g == "binary_tree" and not quick):
                    cases.append(dict(case="grid", n=n, graph=g, obstacles=m, engine="blocks",
                                      t_final=T))
                if n == 10:
                    cases.append(dict(case="grid", n=n, graph=g, obstacles=m, engine="plain",
                                      t_final=T))
    return paper, cases


def _fmt(v, nd=2):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:,.{nd}f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def table(rows):
    head = ["case", "N", "graph", "obst.", "engine", "method", "T (s)", "wall (s)", "CPU (s)",
            "RHS evals", "Jacobians", "µs/eval", "build (s)", "peak RSS (MB)", "ok"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "error" in r:
            cells = [r["case"], r["n"], r["graph"], r["obstacles"], r["engine"], "-",
                     r["t_final"], "error: " + r["error"]] + ["-"] * 6 + ["no"]
        else:
            cells = [r["case"], r["n"], r["graph"], r["obstacles"], r["engine"], r["method"],
                     r["t_final"], r["wall_s"], r["cpu_s"], r["nfev"], r.get("njev"),
                     r["us_per_eval"], r["build_s"], r["rss_peak_mb"],
                     "yes" if r["complete"] else "no"]
        lines.append("| " + " | ".join(_fmt(c, 1 if k == 13 else 2) for k, c in enumerate(cells))
                     + " |")
    return "\n".join(lines)


def _find(rows, **kw):
    for r in rows:
        # "fused (scalar)" and "fused (numpy)" are the fused engine
        if all((r.get(k) or "").split(" ")[0] == v if k == "engine" else r.get(k) == v
               for k, v in kw.items()) and "error" not in r:
            return r
    return None


def ratios(rows):
    """The targets of the speed issue, as (name, value, limit, met, note)."""
    out = []
    for key in ("wall_s", "cpu_s"):
        p = _find(rows, case="paper", obstacles=2, engine="plain")
        b = _find(rows, case="paper", obstacles=2, engine="blocks")
        f = _find(rows, case="paper", obstacles=2, engine="fused")
        what = "wall" if key == "wall_s" else "CPU"
        if p and f:
            v = p[key] / f[key]
            out.append((f"plain / fused, paper with obstacles ({what})", v, ">= 5", v >= 5, ""))
        if p and b:
            v = b[key] / p[key]
            out.append((f"blocks / plain, paper with obstacles ({what})", v, "<= 3", v <= 3, ""))
        for m in (0, 20):
            big = _find(rows, case="grid", n=1000, graph="binary_tree", obstacles=m, engine="fused")
            small = _find(rows, case="grid", n=100, graph="binary_tree", obstacles=m, engine="fused")
            if big and small:
                v = big[key] / small[key]
                out.append((f"fused N=1000 / N=100, binary tree, {m} obstacles ({what})", v,
                            "<= 15", v <= 15, ""))
    return out


def _machine():
    import control
    import numpy
    import scipy

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, numpy {numpy.__version__}, "
            f"scipy {scipy.__version__}, python-control {control.__version__}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smoke run: shorter and fewer cases")
    ap.add_argument("--repeat", type=int, default=None,
                    help="runs of each paper case, fastest kept (default 3, 1 with --quick)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per case")
    ap.add_argument("--out", default=str(HERE / "results.md"))
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(_run_case(json.loads(args.case))))
        return 0

    repeat = args.repeat or (1 if args.quick else 3)
    paper, cases = plan(args.quick)
    started = datetime.datetime.now().isoformat(timespec="seconds")
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows = []
    best = {}
    for rep in range(repeat):  # interleaved, so that a busy moment hits every engine
        for spec in paper:
            r = _child(spec, args.timeout)
            key = (spec["obstacles"], spec["engine"])
            print(f"[paper rep {rep + 1}/{repeat}] obstacles={spec['obstacles']} "
                  f"{spec['engine']:6s} wall {r.get('wall_s', float('nan')):8.2f} s "
                  f"nfev {r.get('nfev', '-')}", flush=True)
            if key not in best or ("error" not in r and r["wall_s"] < best[key].get("wall_s", 1e99)):
                best[key] = r
    rows += [best[(s["obstacles"], s["engine"])] for s in paper]
    for spec in cases:
        r = _child(spec, args.timeout)
        rows.append(r)
        print(f"[N={spec['n']:5d} {spec['graph']:11s} obstacles={spec['obstacles']:2d} "
              f"{spec['engine']:6s}] " + (f"wall {r['wall_s']:8.2f} s nfev {r['nfev']}"
                                          if "error" not in r else r["error"]), flush=True)
    from benchmarks.crossover import measure, table as crossover_table

    print("[crossover of the fused engine's kernels]", flush=True)
    cross = crossover_table(measure())
    total = time.perf_counter() - t0
    load1 = os.getloadavg()

    from formation.engines.scalar import SCALAR_JAC_MAX_ROBOTS, SCALAR_MAX_ROBOTS

    cmd = "make bench" if not args.quick else ".venv/bin/python benchmarks/run.py --quick"
    tab = table(rows)
    rat = ratios(rows)
    rtab = ["| target | measured | limit | met |", "|---|---|---|---|"]
    rtab += [f"| {n} | {v:.2f} | {lim} | {'yes' if ok else 'no'} |" for n, v, lim, ok, _ in rat]
    skipped = "\n".join(f"- {e} at N = {n}: {why}" for (e, n), why in SKIPPED.items())
    md = f"""## Results

Command: `{cmd}` (`.venv/bin/python benchmarks/run.py{' --quick' if args.quick else ''}`),
started {started}, {total / 60:.1f} min in all.
Machine: {_machine()}; load average {load0[0]:.2f} at the start, {load1[0]:.2f} at the end
(other processes share these cores, so compare the CPU column too).

Wall and CPU time are of the integration: for blocks and fused they include the per-step
fault checks and the evaluation of all outputs on the output grid; build time is separate.
µs/eval is wall time over right-hand-side evaluations (the fused engine's Jacobians are
extra batched evaluations, counted in the Jacobians column). Peak RSS is the case's own
subprocess, interpreter and libraries included (about {rows[0].get('rss_imports_mb', 0):.0f} MB after importing them).
Paper cases: fastest of {repeat} interleaved runs.

{tab}

### Targets

{chr(10).join(rtab)}

### Not run

{skipped}

### The fused engine's two kernels

`benchmarks/crossover.py`, in the same run: µs per single-state right-hand side and per
Jacobian at the grid scenarios (binary tree; with obstacles, robot k 1 m from obstacle k), for the scalar kernel (Python
floats, robot by robot) and the numpy one; numpy/scalar > 1 means the scalar one is faster.
`kernel="auto"` (the default, shown as "fused (scalar)" or "fused (numpy)" above) takes the
scalar right-hand side up to {SCALAR_MAX_ROBOTS} robots and its Jacobian up to {SCALAR_JAC_MAX_ROBOTS}.

{cross}
"""
    Path(args.out).write_text(md)
    readme = HERE / "README.md"
    if readme.exists() and not args.quick:
        text = readme.read_text()
        a, b = "<!-- results -->", "<!-- /results -->"
        if a in text and b in text:
            text = text[:text.index(a) + len(a)] + "\n" + md + "\n" + text[text.index(b):]
            readme.write_text(text)
    print()
    print(tab)
    print()
    for n, v, lim, ok, _ in rat:
        print(f"{n:60s} {v:8.2f}  (target {lim}: {'met' if ok else 'NOT met'})")
    print()
    for (e, n), why in SKIPPED.items():
        print(f"skipped {e} at N = {n}: {why}")
    print(f"\nwrote {args.out} ({total / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
