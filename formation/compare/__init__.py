"""``formation-sim compare``: the same scenarios under four controllers, scored alike.

::

    formation-sim compare SUITE.toml --out DIR [--workers N] [--scheduler ADDR]
                          [--keep-runs] [--quiet]

A suite file (:mod:`formation.compare.suite`) names the controllers
(:mod:`formation.baselines`: ``transverse``, ``nid``, ``barrier_certificate``,
``orca``), one robot model, the control rate and the scenarios (``circle_swap``,
``random_swap``, ``doorway``, ``formation_gap``, ``scenario``). Every ``(scenario, n, seed)``
becomes one library scenario that each controller runs on the same plant;
each run is one task on the Dask machinery of ``formation-sim sweep``
(:mod:`formation.compare.run`), scored from its own trajectory
(:mod:`formation.compare.scores`). ``DIR`` receives ``results.csv`` (and
``results.parquet``), ``compare.json``, ``summary.md`` and the figures
(:mod:`formation.compare.report`), and with ``--keep-runs`` every run's folder
under ``DIR/runs/``. See docs/compare.md.
"""

import sys

from ..refusal import PROG, MissingExtra, cluster_problem, out_folder_problem, refuse

__all__ = ["add_parser", "cli"]


def add_parser(sub):
    """The ``compare`` verb's arguments."""
    s = sub.add_parser("compare", help="run a suite of scenarios under several controllers "
                       "(transverse, nid, barrier_certificate, orca) and score them alike")
    s.add_argument("suite", help="suite TOML file ([suite], [robot], [control], [[scenarios]])")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes of a local Dask cluster (default: the number of cores)")
    s.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://host:port) instead")
    s.add_argument("--keep-runs", action="store_true",
                   help="also write every run's folder (scenario.toml, trajectory.csv, "
                   "metrics.json) under DIR/runs/")
    s.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return s


def cli(args):
    """``formation-sim compare``: 0 when every run has a row, 2 refused, 130 interrupted."""
    from graphs.scenario import ScenarioError

    from .run import CompareInterrupted, require_extras, run_compare
    from .suite import read_suite

    try:
        require_extras()
    except MissingExtra as exc:
        return refuse(exc)
    problem = cluster_problem(args.workers, args.scheduler) or out_folder_problem(args.out)
    if problem:
        return refuse(problem)
    out = args.out
    try:
        suite = read_suite(args.suite)
    except (ScenarioError, MissingExtra) as exc:
        return refuse(exc)
    from ..sweep import SweepSetupError

    progress = not args.quiet and sys.stderr.isatty()
    command = " ".join([PROG, "compare", args.suite, "--out", out]
                       + ([f"--workers {args.workers}"] if args.workers else [])
                       + ([f"--scheduler {args.scheduler}"] if args.scheduler else [])
                       + (["--keep-runs"] if args.keep_runs else []))
    try:
        table = run_compare(suite, out, workers=args.workers, scheduler=args.scheduler,
                            keep_runs=args.keep_runs, progress=progress, command=command)
    except (ScenarioError, SweepSetupError, MissingExtra) as exc:
        return refuse(exc)
    except CompareInterrupted as exc:
        sys.stderr.write(f"{PROG}: interrupted: {len(exc.table)} finished runs written to "
                         f"{out}/results.csv\n")
        return 130
    bad = table[~table["complete"]]
    if len(bad):  # never silent, even with --quiet
        causes = bad["fault"].value_counts()
        sys.stderr.write(f"{PROG}: {len(bad)} of {len(table)} runs incomplete ("
                         + ", ".join(f"{c}: {k}" for c, k in causes.items())
                         + f"); see {out}/results.csv\n")
    hits = table[table["collisions"].fillna(0) > 0]
    if len(hits):
        sys.stderr.write(f"{PROG}: collisions in {len(hits)} of {len(table)} runs ("
                         + ", ".join(f"{c}: {k}" for c, k in hits["controller"].value_counts()
                                     .items())
                         + f"); see {out}/results.csv\n")
    if not args.quiet:
        meta = table.attrs["compare"]
        sys.stdout.write(f"{len(table)} runs on {meta['workers']} workers in "
                         f"{meta['seconds_running']:.1f} s; wrote {out}/results.csv, "
                         "compare.json, summary.md, success.png, makespan.png, paths.png"
                         + (", runs/" if args.keep_runs else "") + "\n")
    return 0
