"""Sweeps on Dask: many runs of one scenario, from one laptop to a cluster.

The adapter between this library's runs and Dask (``dask[distributed]``),
pandas and tqdm. The sweep file is read and expanded by
:mod:`graphs.sweep_file` (every run's scenario validated before anything
runs); here the runs go to Dask in tasks, each receiving its runs' scenarios
(as validated here), and each run computes what ``formation-sim run``
computes: :func:`formation.runner.run_scenarios` builds each run as
:func:`formation.runner.run_scenario` does and judges it by the same
:func:`formation.metrics.run_metrics`, so a row is the numbers of the
``metrics.json`` of ``formation-sim run`` on the same scenario.

Speed (docs/speed.md, "Monte Carlo"): the runs are grouped by structure
(:func:`graphs.sweep_file.run_group`: the robots, the graph, the obstacles'
count, the options; runs of a group differ only in numbers). A task holds up
to :data:`MAX_TASK_RUNS` sampled runs of one group (about
:data:`TASKS_PER_WORKER` tasks per worker), so that a worker traces each
structure's sample kernel once (the compiled code is shared,
:func:`formation.engines.compiled.sample_kernel`) and runs the task's runs in
one compiled loop over runs and samples, each stopped at its own first fault
(:func:`formation.engines.sampled.run_many`); a continuous run is a task of
its own. The rows come back in any order and are sorted by run number; the
progress bar counts runs. A task that Dask loses (a worker died) is run
again run by run, so that only the run that kills a worker is ``lost``.

::

    formation-sim sweep SWEEP.toml --out DIR [--workers N] [--scheduler ADDRESS]
                        [--engine blocks|fused] [--quiet]

- ``--workers N`` (default: the number of cores): a
  ``LocalCluster(n_workers=N, threads_per_worker=1, processes=True)``;
  ``--scheduler tcp://host:port``: a running Dask scheduler. Its workers must
  have the same versions of formation-tf and its dependencies; the sweep
  checks and refuses otherwise.
- A run that faults (what makes ``formation-sim run`` exit 3), that the
  engine refuses, or that raises is a row with ``complete`` False, ``fault``
  (the cause: a :class:`formation.faults.Cause` name, ``refused``,
  ``exception`` or ``lost``, a task Dask lost) and ``fault_message``; the
  others go on. A run that completed has ``fault`` and ``fault_message``
  ``"none"`` (:data:`formation.faults.NO_FAULT`, a word and not an empty cell, so that both
  columns load as strings with a plain ``pandas.read_csv``).
- Ctrl-C cancels the remaining runs, writes the rows finished so far and
  exits 130.
- Dask's own log (its teardown's ``CommClosedError`` and the like) is kept
  off stderr: its WARNING and ERROR lines are in ``sweep.json``
  (``dask_log``, :func:`captured_dask_log`).
- ``summary.png`` is drawn whatever the rows hold (constant columns, one
  row, NaN, inf); what a panel cannot show is named in it, and should the
  figure fail all the same, ``sweep.json`` (``summary``) and one line on
  stderr say why, and the rows are written.

Columns of ``results.csv`` (:data:`METRICS` per robot, from the run's
``metrics.json``):

- ``run``, then every swept key as spelled in the file (a list value, such
  as an edge list, as JSON text), then ``complete``, ``fault``,
  ``fault_message``, ``wall_seconds`` (the run on its worker: its build, its
  simulation, or its share of the compiled loop it ran in, and its metrics);
- per robot: ``<robot>.final_error``, ``.rms_error``,
  ``.max_error_second_half`` (m; of the actual position, as in
  metrics.json), ``.min_obstacle_clearance`` (m: the smallest, over the
  obstacles, of the minimum distance to the centre less the inner radius and
  the robot's body radius; below 0 is a contact; NaN without obstacles) and
  ``.max_abs_wheel`` (rad/s, the larger of max \\|w_r\\| and max \\|w_l\\|);
- with ``[network]`` in any run (docs/departures.md §23): ``network.packets_sent``,
  ``network.packets_lost``, ``network.packets_out_of_range`` and
  ``network.mean_burst`` (NaN without a loss), from metrics.json's ``network`` object;
- ``collisions``: the number of contact episodes (metrics.json's list).

``sweep.json`` records the sweep (its file resolved, every run's values, the
versions) and its times: ``seconds_total`` (to the table), ``seconds_starting``
(the cluster up and its workers' imports done), ``seconds_running`` (the
first task submitted to the last row), ``seconds_integrating`` (the runs'
simulations alone, summed), and ``worker_peak_rss_kb`` (each worker's peak
resident memory).
"""

import contextlib
import importlib.metadata
import json
import logging
import math
import os
import sys
import time
import warnings
from os import _exit as _exit_process  # documented: exit without cleanup handlers

import numpy as np

from .faults import NO_FAULT
from .refusal import (PROG, MissingExtra, cluster_problem, out_folder_problem, refuse, require,
                      warn_line)

__all__ = ["METRICS", "NETWORK_COLUMNS", "FAULTS", "NO_FAULT", "run_sweep", "result_row", "SweepInterrupted",
           "summary_figure", "captured_dask_log", "write_results", "dask_client"]

#: Per-robot columns, ``<robot>.<metric>``.
METRICS = ("final_error", "rms_error", "max_error_second_half", "min_obstacle_clearance",
           "max_abs_wheel")
#: Run-level columns of a sweep with a radio, ``network.<key>`` of metrics.json.
NETWORK_COLUMNS = ("packets_sent", "packets_lost", "packets_out_of_range", "mean_burst")
#: The ``fault`` of a row that did not fault in the simulation.
FAULTS = {"refused": "the engine refused the scenario, or its initial state is unusable",
          "exception": "the task raised",
          "lost": "Dask lost the task (a worker died, or it was cancelled)"}
#: Packages whose versions the workers of ``--scheduler`` must share with the client.
SAME_VERSIONS = ("formation-tf", "control", "numpy", "scipy", "networkx")
#: Seconds to wait for a scheduler to answer, and for its first worker.
CONNECT_TIMEOUT = 20.0
#: The file the rows are appended to as they finish (removed once results.csv is written).
JOURNAL = "results.partial.jsonl"

class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: ``table`` holds the rows finished before it."""

    def __init__(self, table):
        super().__init__("sweep interrupted")
        self.table = table


def _imports():
    """Import the [sweep] extra, or raise :class:`formation.refusal.MissingExtra` naming it."""
    for module in ("dask.distributed", "pandas", "tqdm"):
        require(module, "sweep", f"{PROG} sweep")


# --------------------------------------------------------------------------- one task (worker)


def result_row(metrics, scenario):
    """The columns of one run computed from its ``metrics.json`` document.

    Examples
    --------
    >>> from formation.runner import run_scenario
    >>> from graphs.scenario import default_scenario
    >>> sc = default_scenario().with_simulation(t_final=0.5, output_step=0.25)
    >>> row = result_row(run_scenario(sc).metrics, sc)
    >>> row["complete"], row["fault"], row["collisions"], sorted(row)[:3]
    (True, None, 0, ['collisions', 'complete', 'fault'])
    >>> m = run_scenario(sc).metrics["robots"]["r1"]
    >>> row["r1.max_abs_wheel"] == max(m["max_abs_w_r"], m["max_abs_w_l"])
    True
    """
    fault = metrics.get("fault")
    row = {"complete": bool(metrics["complete"]),
           "fault": None if fault is None else fault["cause"],
           "fault_message": None if fault is None else fault["message"]}
    for r in scenario.robots:
        m = metrics["robots"][r.name]
        gap = m["min_gap_to_obstacles"]  # min |s_i - c_k| - r_o,k - rho_i, from metrics
        vals = {"final_error": m["final_error"], "rms_error": m["rms_error"],
                "max_error_second_half": m["max_error_second_half"],
                "min_obstacle_clearance": math.nan if gap is None else gap,
                "max_abs_wheel": max(m["max_abs_w_r"], m["max_abs_w_l"])}
        row.update((f"{r.name}.{k}", float(vals[k])) for k in METRICS)
    row["collisions"] = len(metrics["collisions"])
    net = metrics.get("network")
    if net:
        row.update((f"network.{k}", math.nan if net[k] is None else net[k])
                   for k in NETWORK_COLUMNS)
    return row


def _failed_row(cause, message):
    return {"complete": False, "fault": cause, "fault_message": " ".join(str(message).split())}


def _task(runs, engine):
    """Runs of a sweep on a worker: ``[(run, scenario), ...]`` to their rows, in order.

    :func:`formation.runner.run_scenarios` runs them (the sampled ones of one
    compiled kernel together); each row is :func:`result_row` of the run's
    ``metrics.json`` document, or the row of its refusal or exception.
    ``wall_seconds`` is the run's own share of the task.
    """
    from .metrics import RadioSilenceWarning
    from .runner import RunRefused, iter_scenarios

    rows = [None] * len(runs)
    with warnings.catch_warnings():  # the network columns say how the radio did
        warnings.simplefilter("ignore", RadioSilenceWarning)
        for k, res, seconds in iter_scenarios([sc for _, sc in runs], engine,
                                              on_warning=lambda w: None):
            rows[k] = _row(*runs[k], res, seconds)  # the run let go: one run held at a time
    return rows


def _row(run, scenario, res, seconds):
    """The row of one run: ``res`` is its :class:`formation.runner.Run` or exception, which
    took ``seconds``."""
    from .runner import RunRefused

    t1 = time.perf_counter()
    if isinstance(res, RunRefused):
        row = _failed_row("refused", res)
    elif isinstance(res, Exception):
        row = _failed_row("exception", f"{type(res).__name__}: {res}")
    else:
        try:
            row = result_row(res.metrics, scenario)
        except Exception as exc:  # noqa: BLE001  (any failure is a row, never a lost sweep)
            row = _failed_row("exception", f"{type(exc).__name__}: {exc}")
    row["wall_seconds"] = seconds + time.perf_counter() - t1
    row["run"] = run
    result = getattr(res, "result", None)
    row[_INTEGRATING] = math.nan if result is None else float(result.wall_seconds)
    return row


#: A row's integration seconds (the simulation alone), summed in ``sweep.json``, not a column.
_INTEGRATING = "_seconds_integrating"


def _peak_rss_kb():
    """This process's peak resident memory, kB (``ru_maxrss``; Linux counts kB, macOS bytes)."""
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak // 1024 if sys.platform == "darwin" else peak


#: At most this many runs in one task (sampled runs of one structure run together in it).
MAX_TASK_RUNS = 64
#: About this many tasks per worker (the tail where one worker has finished and another
#: still runs is at most one task).
TASKS_PER_WORKER = 4


def _tasks(runs, workers):
    """The runs in tasks: ``[[run, ...], ...]``, by group (:func:`graphs.sweep_file.run_group`).

    Sampled runs (a few ms to a few hundred ms each) go in tasks of up to
    :data:`MAX_TASK_RUNS` of one group, about :data:`TASKS_PER_WORKER` per
    worker; a continuous run (LSODA, a fraction of a second to minutes) is a
    task of its own.
    """
    from graphs.sweep_file import run_group

    groups = {}
    for r in runs:
        groups.setdefault(run_group(r.document), []).append(r)
    tasks = []
    for members in groups.values():
        sampled = members[0].scenario.control.rate is not None
        size = (min(MAX_TASK_RUNS, max(1, math.ceil(len(members) / (TASKS_PER_WORKER * workers))))
                if sampled else 1)
        tasks += [members[k:k + size] for k in range(0, len(members), size)]
    return tasks


def _exit_now():
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    _exit_process(0)


def _versions(own_worker=False):
    """The versions of :data:`SAME_VERSIONS` here (run on every worker, which also warms it).

    ``own_worker``: a worker of the sweep's own local cluster, which ends with it. Its
    interpreter then exits without tearing its modules down (``os._exit`` from its last
    ``atexit`` handler, after Dask has closed it and flushed its streams): closing two
    workers that imported scipy, numba and python-control took 1.5-1.8 s, and 0.1 s so.
    """
    from . import runner  # noqa: F401  (the imports a task needs, once per worker)

    if own_worker:
        import atexit

        atexit.register(_exit_now)  # registered last: runs first, after Dask's close

    out = {}
    for p in SAME_VERSIONS:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = None
    return out


# --------------------------------------------------------------------------- the client


#: The loggers whose records a sweep keeps off stderr (:func:`captured_dask_log`).
DASK_LOGGERS = ("distributed", "dask", "tornado", "bokeh", "asyncio")
#: At most this many of Dask's log lines are kept in ``sweep.json`` (``dask_log``).
DASK_LOG_LINES = 50


class _Capture(logging.Handler):
    def __init__(self, lines):
        super().__init__(logging.WARNING)
        self.lines = lines

    def emit(self, record):
        if len(self.lines) < DASK_LOG_LINES:
            try:
                text = record.getMessage()
            except Exception:  # noqa: BLE001  (a record that cannot format itself)
                text = str(record.msg)
            self.lines.append(f"{record.name} {record.levelname}: {' '.join(text.split())[:300]}")


@contextlib.contextmanager
def captured_dask_log(lines=None):
    """Dask's own log and warnings off stderr while a sweep runs: kept in a list instead.

    Every logger of :data:`DASK_LOGGERS` and below (distributed sets its own
    handlers on some, ``distributed.client`` among them) writes its records
    of WARNING and above to the list yielded (at most :data:`DASK_LOG_LINES`),
    and so do the warnings that distributed raises; everything is restored
    after. What such records say about a run is in its row already (a task
    Dask lost is a row with ``fault`` ``lost``); the teardown after the last
    result (``CommClosedError`` and the like) says nothing about the runs.
    ``run_sweep`` writes the list to ``sweep.json`` (``dask_log``).

    Examples
    --------
    >>> import logging
    >>> with captured_dask_log() as log:
    ...     logging.getLogger("distributed.client").error("CommClosedError: in <TCP (closed)>")
    >>> log
    ['distributed.client ERROR: CommClosedError: in <TCP (closed)>']
    """
    lines = [] if lines is None else lines
    handler = _Capture(lines)
    names = {n for n in logging.root.manager.loggerDict
             if any(n == r or n.startswith(r + ".") for r in DASK_LOGGERS)}
    saved = []
    for name in sorted(names | set(DASK_LOGGERS)):
        lg = logging.getLogger(name)
        if name in DASK_LOGGERS or lg.handlers or not lg.propagate:
            saved.append((lg, lg.level, lg.handlers[:], lg.propagate))
            lg.handlers = [handler]
            lg.propagate = False
            if name in DASK_LOGGERS or lg.level:
                lg.setLevel(logging.WARNING)
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if f"{os.sep}distributed{os.sep}" in str(filename) or f"{os.sep}dask{os.sep}" in str(
                    filename):
                if len(lines) < DASK_LOG_LINES:
                    lines.append(f"warning {category.__name__}: {' '.join(str(message).split())}")
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        try:
            yield lines
        finally:
            for lg, level, handlers, propagate in saved:
                lg.handlers, lg.propagate = handlers, propagate
                lg.setLevel(level)


def default_workers():
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (not Linux)
        return os.cpu_count() or 1


class SweepSetupError(RuntimeError):
    """The cluster cannot be had: ``option`` (``--workers``, ``--scheduler``) and the reason."""

    def __init__(self, option, reason):
        super().__init__(f"{option}: {reason}")
        self.option, self.reason = option, reason


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while the local workers are started, so that they inherit that.

    A Ctrl-C in a terminal goes to the whole foreground process group: without this
    every worker would print its own KeyboardInterrupt traceback while the client is
    already cancelling the sweep. (Only the main thread may set handlers; elsewhere
    this does nothing.)
    """
    import signal

    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextlib.contextmanager
def dask_client(workers=None, scheduler=None):
    """A Dask client as ``formation-sim sweep`` has one (closed on exit).

    ``workers``: the worker processes of a local cluster, one thread each
    (its workers end without tearing their modules down); ``scheduler``: the
    address of a running scheduler instead, whose workers must have the same
    versions (:data:`SAME_VERSIONS`). Every worker has imported what a run
    needs. Raises :class:`SweepSetupError` when the cluster cannot be had.
    """
    with _session(workers, scheduler) as session:
        yield session.client


_client = dask_client  # the name formation.compare imports
_quiet_dask = captured_dask_log  # the same


@contextlib.contextmanager
def _session(workers, scheduler):
    from dask.distributed import Client, LocalCluster

    if scheduler is None and workers is None:
        workers = default_workers()

    cluster = session = None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepSetupError("--scheduler", f"cannot connect to {scheduler}: "
                                  f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
        except (TimeoutError, OSError):
            client.close()
            raise SweepSetupError("--scheduler", f"{scheduler} has no worker after "
                                  f"{CONNECT_TIMEOUT:g} s") from None
    else:
        with _sigint_ignored():  # the worker processes inherit it: Ctrl-C is the client's
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   silence_logs=logging.CRITICAL, dashboard_address=None)
        client = Client(cluster, set_as_default=False)
    try:
        here = _versions()
        try:
            there = client.run(_versions, cluster is not None)
        except Exception as exc:  # noqa: BLE001  (a worker that cannot import formation)
            raise SweepSetupError("--scheduler" if scheduler else "--workers",
                                  f"the workers cannot run formation-tf ({type(exc).__name__}: "
                                  f"{exc}); install formation-tf {here['formation-tf']} on "
                                  "every worker") from None
        for addr, v in there.items():
            diff = [f"{p} {v.get(p)} (here {here[p]})" for p in SAME_VERSIONS if v.get(p) != here[p]]
            if diff:
                raise SweepSetupError("--scheduler" if scheduler else "--workers",
                                      f"worker {addr} has other versions: {', '.join(diff)}; "
                                      "the workers need the same package versions")
        session = _Session(client, cluster)
        yield session
    finally:
        if session is None:
            _close(client, cluster)
        else:
            session.join()


class _Session:
    """The client of a sweep, and the closing of it and its cluster, which may run while the
    rows are written (:meth:`close_in_background`)."""

    def __init__(self, client, cluster):
        self.client, self.cluster, self._closing = client, cluster, None

    def close_in_background(self):
        import threading

        if self._closing is None:
            self._closing = threading.Thread(target=_close, args=(self.client, self.cluster),
                                             name="formation-sweep-close", daemon=True)
            self._closing.start()

    def join(self):
        if self._closing is None:
            _close(self.client, self.cluster)
        else:
            self._closing.join()


def _close(client, cluster):
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- the sweep


def _read(path_or_text, base_dir):
    from graphs.sweep_file import Sweep, parse_sweep, read_sweep

    if isinstance(path_or_text, Sweep):
        return path_or_text
    if isinstance(path_or_text, os.PathLike) or ("\n" not in path_or_text
                                                 and "=" not in path_or_text):
        return read_sweep(path_or_text, validate=False)  # run_sweep validates every run
    return parse_sweep(path_or_text, source="<sweep>", base_dir=base_dir, validate=False)


def _cell(v):
    """A swept value as a table cell: numbers and strings as they are, the rest as JSON."""
    if isinstance(v, (bool, int, float, str)):
        return v
    return json.dumps(v)


def _table(rows, runs, sweep):
    import pandas as pd

    robots = []
    for r in runs:
        robots += [x.name for x in r.scenario.robots if x.name not in robots]
    radio = [f"network.{k}" for k in NETWORK_COLUMNS] if any(
        r.scenario.network.present for r in runs) else []
    cols = (["run", *sweep.swept_keys, "complete", "fault", "fault_message", "wall_seconds"]
            + [f"{n}.{m}" for n in robots for m in METRICS] + radio + ["collisions"])
    by_run = {r.run: r for r in runs}
    data = []
    for row in sorted(rows, key=lambda x: x["run"]):
        full = {c: None for c in cols}
        full.update({k: _cell(v) for k, v in by_run[row["run"]].values.items()})
        full.update(row)
        data.append([full[c] for c in cols])
    df = pd.DataFrame(data, columns=cols)
    for c in ["wall_seconds", *cols[len(sweep.swept_keys) + 5:-1]]:
        df[c] = df[c].astype(float)
    df["collisions"] = df["collisions"].astype("Int64")  # None for a failed run
    for c in radio[:3]:  # counts
        df[c] = df[c].astype("Int64")
    df["complete"] = df["complete"].astype(bool)
    for c in ("fault", "fault_message"):
        df[c] = df[c].fillna(NO_FAULT).astype(str)
    return df


def run_sweep(path_or_text, out=None, *, workers=None, scheduler=None, engine="blocks",
              progress=True, base_dir=None):
    """Run a sweep and return its table (a pandas DataFrame, one row per run, by run number).

    Parameters
    ----------
    path_or_text : str, os.PathLike or graphs.sweep_file.Sweep
        A sweep file, or its TOML text (a string with a newline or ``=``),
        whose relative ``base`` is looked for in ``base_dir`` (default: the
        working directory).
    out : str, optional
        A folder for ``results.csv``, ``results.parquet`` (when pyarrow is
        installed), ``sweep.json`` and ``summary.png``. None writes nothing.
    workers : int, optional
        Worker processes of a local cluster (default: the number of cores).
    scheduler : str, optional
        The address of a running Dask scheduler (``tcp://host:port``) to use
        instead of a local cluster.
    engine : {"blocks", "fused"}
    progress : bool
        A tqdm bar over finished runs on stderr.

    Notes
    -----
    The local workers are started with ``spawn``, which imports the main
    module again: in a script, call this under ``if __name__ == "__main__":``.

    Raises
    ------
    graphs.ScenarioError
        The sweep file, its base or one run's scenario is refused (before
        anything runs).
    SweepSetupError
        The cluster cannot be had (no scheduler, no worker, other versions).
    SweepInterrupted
        Ctrl-C: the remaining runs are cancelled; ``exc.table`` holds the
        finished rows, which are also written to ``out``.
    """
    _imports()  # the [sweep] extra, or MissingExtra
    from dask.distributed import as_completed
    from tqdm import tqdm

    from graphs.sweep_file import expand_sweep

    from .engines import ENGINES

    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")
    if scheduler is not None and workers is not None:
        raise SweepSetupError("--workers", "give --workers or --scheduler, not both")
    workers = default_workers() if workers is None and scheduler is None else workers
    if scheduler is None and (isinstance(workers, bool) or not isinstance(workers, int)
                              or workers < 1):
        raise SweepSetupError("--workers", f"must be an integer >= 1, got {workers!r}")
    sweep = _read(path_or_text, base_dir)
    runs = expand_sweep(sweep)  # every scenario validated, before anything runs
    meta = {"sweep": sweep.to_dict(), "engine": engine, "started": _now()}
    journal = None
    rows, interrupted, dask_log = [], False, []
    t0 = time.perf_counter()
    try:
        with captured_dask_log(dask_log), _session(workers, scheduler) as session:
            client = session.client
            meta.update(dask_address=client.scheduler.address, workers=len(client.nthreads()),
                        versions=_all_versions())
            if out is not None:  # only now: a sweep refused above writes nothing
                os.makedirs(out, exist_ok=True)
                journal = open(os.path.join(out, JOURNAL), "w")
            t_ready = time.perf_counter()
            tasks = _tasks(runs, len(client.nthreads()) or 1)

            def submit(task):
                return client.submit(_task, [(r.run, r.scenario) for r in task], engine,
                                     pure=False)

            pending = as_completed(loop=client.loop)
            futures = {}
            for task in tasks:
                fut = submit(task)
                futures[fut.key] = (fut, task)
                pending.add(fut)
            bar = tqdm(total=len(runs), unit="run", disable=not progress, file=sys.stderr,
                       dynamic_ncols=True)
            failed = 0
            try:
                for fut in pending:
                    _, task = futures.pop(fut.key)
                    try:
                        got = fut.result()
                    except Exception as exc:  # noqa: BLE001  (a lost task: rows all the same)
                        if len(task) > 1:  # its runs again one by one: one lost run, not all
                            for r in task:
                                again = submit([r])
                                futures[again.key] = (again, [r])
                                pending.add(again)
                            fut.release()
                            continue
                        got = [_failed_row("lost", f"{type(exc).__name__}: {exc}")]
                        got[0].update(run=task[0].run, wall_seconds=math.nan)
                    fut.release()
                    for row in got:
                        rows.append(row)
                        failed += not row["complete"]
                        if journal is not None:
                            journal.write(json.dumps({k: v for k, v in row.items()
                                                      if k != _INTEGRATING}, allow_nan=True)
                                          + "\n")
                    if journal is not None:
                        journal.flush()
                    bar.update(len(got))
                    bar.set_postfix(incomplete=failed, refresh=False)
            except KeyboardInterrupt:
                interrupted = True
                client.cancel([f for f, _ in futures.values()])
            finally:
                bar.close()
            t_done = time.perf_counter()
            try:
                peaks = client.run(_peak_rss_kb)
            except Exception:  # noqa: BLE001  (a worker gone: no figure, the rows are there)
                peaks = {}
            if journal is not None:
                journal.close()
                journal = None
            session.close_in_background()  # the workers stop while the rows are written
            table = _table(rows, runs, sweep)
            meta.update(finished=_now(), interrupted=interrupted, runs_finished=len(rows),
                        runs_incomplete=int((~table["complete"]).sum()),
                        seconds_total=time.perf_counter() - t0, seconds_running=t_done - t_ready,
                        seconds_starting=t_ready - t0,
                        seconds_integrating=math.fsum(
                            v for r in rows if math.isfinite(v := r.pop(_INTEGRATING, math.nan))),
                        worker_peak_rss_kb=peaks, dask_log=dask_log,
                        runs=[{"run": r.run, "values": r.values} for r in runs])
            table.attrs["sweep"] = meta
            if out is not None:
                write_results(out, table, sweep, meta)
    finally:
        if journal is not None:
            journal.close()
    if interrupted:
        raise SweepInterrupted(table)
    return table


def _now():
    import datetime

    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _all_versions():
    out = {"python": sys.version.split()[0]}
    for p in (*SAME_VERSIONS, "dask", "distributed", "pandas", "tqdm", "pyarrow"):
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = None
    return out


def write_results(out, table, sweep, meta):
    """Write ``results.csv``, ``results.parquet`` (with pyarrow), ``sweep.json``, ``summary.png``."""
    table.to_csv(os.path.join(out, "results.csv"), index=False)
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        meta["parquet"] = "not written: pyarrow is not installed"
    else:
        table.to_parquet(os.path.join(out, "results.parquet"), index=False)
    figure = os.path.join(out, "summary.png")
    try:
        summary_figure(table, sweep, figure)
    except Exception as exc:  # noqa: BLE001  (a figure never loses a sweep: the rows are written)
        reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        meta["summary"] = f"summary.png: the figure failed ({reason})"
        warn_line(f"{meta['summary']}; the rows are in {out}/results.csv")
        _failed_figure(figure, reason)
    with open(os.path.join(out, "sweep.json"), "w") as fh:
        json.dump(_jsonable(meta), fh, indent=2, allow_nan=False)
        fh.write("\n")
    journal = os.path.join(out, JOURNAL)
    if os.path.exists(journal):
        os.remove(journal)


def _failed_figure(path, reason):
    """``summary.png`` saying why the summary could not be drawn (if even that fails, none)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(6, 1.5))
        fig.text(0.02, 0.5, f"the summary figure failed:\n{reason}\nthe rows are in results.csv",
                 va="center", fontsize=8, wrap=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
    except Exception:  # noqa: BLE001, S110  (already said on stderr and in sweep.json)
        pass


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if hasattr(o, "item"):
        return _jsonable(o.item())
    return o


# --------------------------------------------------------------------------- the figure

#: A panel's finite values within this share of their magnitude of each other are one value:
#: drawn as one bar and named in a note (numpy refuses 20 bins on 20.0 and 20.000000000000004).
SAME_VALUE = 1e-12
#: Histograms have at most this many bins (and at least 5).
MAX_BINS = 20
#: A value beyond ±this in a panel is named, not drawn (a blow-up; and an axis reaching the
#: largest float is one matplotlib 3.8, the lower bound, cannot tick).
DRAW_MAX = 1e300


def _worst(table, robots, metric):
    """Per run, the worst robot: the largest error or wheel speed, the smallest clearance."""
    cols = table[[f"{n}.{metric}" for n in robots]]
    return cols.min(axis=1) if metric == "min_obstacle_clearance" else cols.max(axis=1)


def _drawable(y):
    """``(y with inf and what lies beyond ±DRAW_MAX as NaN, how many)``: matplotlib scales
    nothing to an inf, and matplotlib 3.8 cannot tick an axis that reaches the largest float."""
    y = np.asarray(y, dtype=float)
    out = np.abs(y) > DRAW_MAX  # inf too; NaN compares False
    return np.where(out, np.nan, y), int(out.sum())


def _one_value(vals):
    """The value the finite ``vals`` all are (to :data:`SAME_VALUE`), or None.

    Examples
    --------
    >>> _one_value(np.array([20.0, 20.000000000000004])), _one_value(np.array([1.0, 1.1]))
    (20.0, None)
    """
    lo, hi = float(vals.min()), float(vals.max())
    half = hi / 2 - lo / 2  # half the spread, finite even between -1e308 and 1e308
    return lo if half <= 0.5 * SAME_VALUE * max(abs(lo), abs(hi)) else None


def _bin_edges(vals):
    """Bin edges of finite ``vals``: up to :data:`MAX_BINS` between their extremes, or one bin
    about the value they all are (:func:`_one_value`). Always finite and increasing.

    Examples
    --------
    >>> _bin_edges(np.array([20.0] * 59 + [20.000000000000004])).tolist()
    [19.98, 20.02]
    >>> len(_bin_edges(np.arange(100.0))) - 1
    20
    >>> _bin_edges(np.array([5e-324, 5e-324])).tolist()  # 1e-3 of it is 0: a bin of width 1
    [-0.5, 0.5]
    """
    big = np.finfo(float).max
    c = _one_value(vals)
    if c is None:
        lo, hi = float(vals.min()), float(vals.max())
        n = min(MAX_BINS, max(5, vals.size // 3))
        edges = 2.0 * np.linspace(lo / 2, hi / 2, n + 1)  # halves: no overflow of hi - lo
        edges[0], edges[-1] = lo, hi
        if np.all(edges[1:] > edges[:-1]):
            return edges
        c = lo
    w = 1e-3 * abs(c)
    if not (abs(c) > 1e-300 and c - w < c + w):  # zero, or so small that 1e-3 of it underflows
        w = 0.5
    return np.clip(np.array([c - w, c + w]), -big, big)


def _notes(ax, notes):
    """What a panel could not draw, in a few words at its top left."""
    if notes:
        ax.text(0.02, 0.97, "\n".join(notes), transform=ax.transAxes, va="top", ha="left",
                fontsize=7, color="0.2", bbox=dict(facecolor="white", alpha=0.8, lw=0))


def summary_figure(table, sweep, path):
    """``summary.png``: each metric against the parameter (one grid key), a heatmap per metric
    (two grid keys, the worst robot), histograms (random draws), else each metric by run.

    Incomplete runs are drawn as crosses (1-D, by run) or marked ``F`` (heatmaps) and left out
    of the histograms. Whatever the table holds, the figure is drawn: what a panel cannot show
    is named in it (values that are inf, a panel with no finite value, a column that is one
    value, shown as one bar; on a heatmap, ``-`` marks a run without a row).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = [c[:-len(".final_error")] for c in table.columns if c.endswith(".final_error")]
    metrics = [m for m in METRICS if not table[[f"{n}.{m}" for n in robots]].isna().all().all()]
    metrics.append("collisions")
    ok = table["complete"].to_numpy(dtype=bool)
    n = len(metrics)
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
    grid = list(sweep.grid)
    kind = ("random" if sweep.samples else "1d" if len(grid) == 1 else "2d" if len(grid) == 2
            else "runs")
    runs = table["run"].to_numpy(dtype=int)

    def values(metric):
        if metric == "collisions":
            return {"all robots": table["collisions"].astype(float).to_numpy()}
        return {nm: table[f"{nm}.{metric}"].to_numpy(dtype=float) for nm in robots}

    def worst(metric):
        return (table["collisions"].astype(float) if metric == "collisions"
                else _worst(table, robots, metric)).to_numpy(dtype=float)

    legend_values = None
    with np.errstate(all="ignore"):
        for ax, metric in zip(axes.flat, metrics):
            ax.set_title(metric.replace("_", " "), fontsize=10)
            notes = []
            if kind in ("1d", "runs"):
                xs = table[grid[0]] if kind == "1d" else table["run"]
                numeric = kind == "runs" or all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)
                x = xs.to_numpy(dtype=float) if numeric else np.arange(len(xs), dtype=float)
                inf = 0
                drawn = False
                for name, y in values(metric).items():
                    y, k = _drawable(y)
                    inf += k
                    drawn |= bool(np.isfinite(y).any())
                    line, = ax.plot(x, np.where(ok, y, np.nan), "o-", ms=3, label=name)
                    if (~ok).any():
                        ax.plot(x[~ok], y[~ok], "x", color=line.get_color())
                if not numeric:  # lists (edge lists, centres): numbered, listed under the figure
                    short = all(len(str(v)) <= 12 for v in xs)
                    ax.set_xticks(x, [str(v) if short else f"({k})" for k, v in enumerate(xs)],
                                  fontsize=7)
                    legend_values = None if short else list(xs)
                ax.set_xlabel(grid[0] if kind == "1d" else "run")
                if len(robots) > 1 and metric != "collisions":
                    ax.legend(fontsize=7)
                if inf:
                    notes.append(f"{inf} values inf or beyond ±{DRAW_MAX:g}: not drawn")
                if not drawn:
                    notes.append("no finite value")
            elif kind == "2d":
                a, b = grid
                va, vb = sweep.grid[a], sweep.grid[b]
                shape = (len(va), len(vb))
                z = np.full(shape, np.nan)
                bad = np.zeros(shape, dtype=bool)
                have = np.zeros(shape, dtype=bool)
                inside = (runs >= 0) & (runs < z.size)
                w, inf = _drawable(worst(metric))
                z.flat[runs[inside]] = w[inside]  # by run number: an interrupted sweep has holes
                bad.flat[runs[inside]] = ~ok[inside]
                have.flat[runs[inside]] = True
                im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
                ax.grid(False)
                fig.colorbar(im, ax=ax, shrink=0.85)
                for i, j in np.ndindex(shape):
                    if not have[i, j]:
                        ax.text(j, i, "-", ha="center", va="center", color="0.4", fontsize=9)
                    elif bad[i, j]:
                        ax.text(j, i, "F", ha="center", va="center", color="red", fontsize=9)
                    elif z.size <= 64 and np.isfinite(z[i, j]):
                        light = sum(im.cmap(im.norm(z[i, j]))[:3]) > 1.5  # dark text on light
                        ax.text(j, i, f"{z[i, j]:.3g}", ha="center", va="center", fontsize=7,
                                color="k" if light else "w")
                ax.set_yticks(range(len(va)), [str(v)[:14] for v in va], fontsize=7)
                ax.set_xticks(range(len(vb)), [str(v)[:14] for v in vb], fontsize=7, rotation=30)
                ax.set_ylabel(a, fontsize=8)
                ax.set_xlabel(b, fontsize=8)
                if metric != "collisions":
                    ax.set_title(f"{metric.replace('_', ' ')} (worst robot)", fontsize=10)
                if inf:
                    notes.append(f"{inf} values inf or beyond ±{DRAW_MAX:g}: not drawn")
                if not np.isfinite(z).any():
                    notes.append("no finite value")
                if not have.all():
                    notes.append(f"{int((~have).sum())} runs without a row (-)")
            else:  # random draws: a histogram per grid point (pooled beyond 6 points)
                m = max(sweep.samples, 1)
                y = _drawable(worst(metric))[0]
                groups = (range(sweep.n_grid) if 1 < sweep.n_grid <= 6 else [None])
                labelled = False
                for g in groups:
                    sel = ok.copy()
                    if g is not None:
                        sel &= (runs // m) == g
                    label = None if g is None else ", ".join(
                        f"{k}={_cell(v)}" for k, v in zip(grid, _point(sweep, g)))
                    vals = y[sel & np.isfinite(y)]
                    odd = int((sel & ~np.isfinite(y)).sum())
                    if odd:
                        notes.append(f"{label + ': ' if label else ''}{odd} complete runs not "
                                     f"finite or beyond ±{DRAW_MAX:g}: not drawn")
                    if not vals.size:
                        continue
                    c = _one_value(vals)
                    if c is not None:
                        notes.append(f"{label + ': ' if label else ''}all {vals.size} runs: "
                                     f"{c:.6g}")
                    ax.hist(vals, bins=_bin_edges(vals), alpha=0.6, label=label)
                    labelled |= label is not None
                if labelled:
                    ax.legend(fontsize=6)
                if not (ok & np.isfinite(y)).any():
                    notes.append("no finite value among the complete runs")
                ax.set_ylabel("runs")
                if metric != "collisions":
                    ax.set_title(f"{metric.replace('_', ' ')} (worst robot)", fontsize=10)
            _notes(ax, notes)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        bad = int((~ok).sum())
        fig.suptitle(f"{os.path.basename(sweep.source)}: {len(table)} runs"
                     + (f", {bad} incomplete" if bad else ""), fontsize=11)
        if legend_values is not None:
            notes = [f"({k}) {str(v)[:110]}" for k, v in enumerate(legend_values[:8])]
            fig.text(0.01, 0.005, f"{grid[0]}:\n" + "\n".join(notes), fontsize=7, va="bottom",
                     family="monospace")
            fig.tight_layout(rect=(0, 0.04 + 0.025 * len(notes), 1, 1))
        else:
            fig.tight_layout()
        try:
            fig.savefig(path, dpi=110)
        finally:
            plt.close(fig)
    return path


def _point(sweep, g):
    import itertools

    return next(itertools.islice(itertools.product(*sweep.grid.values()), g, None))


# --------------------------------------------------------------------------- the CLI verb


def add_parser(sub):
    """The ``sweep`` verb's arguments (``formation-sim sweep``)."""
    from .engines import ENGINES

    s = sub.add_parser("sweep", help="run a sweep of gains, topologies or random starts on Dask")
    s.add_argument("sweep", help="sweep TOML file (base scenario, [set], [grid], [random])")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes of a local Dask cluster (default: the number of cores)")
    s.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://host:port) instead")
    s.add_argument("--engine", choices=ENGINES, default="blocks", help="as for run")
    s.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return s


def cli(args):
    """``formation-sim sweep``: exit 0 when every run has a row, 2 refused, 130 interrupted."""
    from graphs.scenario import ScenarioError

    try:
        _imports()
    except MissingExtra as exc:
        return refuse(exc)
    problem = cluster_problem(args.workers, args.scheduler) or out_folder_problem(args.out)
    if problem:
        return refuse(problem)
    out = args.out
    progress = not args.quiet and sys.stderr.isatty()
    try:  # every run is validated before a cluster starts or anything is written
        table = run_sweep(args.sweep, out, workers=args.workers, scheduler=args.scheduler,
                          engine=args.engine, progress=progress)
    except (ScenarioError, SweepSetupError) as exc:
        return refuse(exc)
    except SweepInterrupted as exc:
        sys.stderr.write(f"{PROG}: interrupted: {len(exc.table)} finished runs written to "
                         f"{out}/results.csv\n")
        return 130
    bad = table[~table["complete"]]
    if len(bad):  # never silent, even with --quiet
        causes = bad["fault"].value_counts()
        sys.stderr.write(f"{PROG}: {len(bad)} of {len(table)} runs incomplete ("
                         + ", ".join(f"{c}: {k}" for c, k in causes.items())
                         + f"); see {out}/results.csv\n")
    if not args.quiet:
        meta = table.attrs["sweep"]
        files = "results.csv, " + ("results.parquet, " if "parquet" not in meta else "")
        sys.stdout.write(f"{len(table)} runs on {meta['workers']} workers ({meta['dask_address']}) "
                         f"in {meta['seconds_running']:.1f} s; wrote {out}/{files}sweep.json, "
                         "summary.png\n")
    return 0
