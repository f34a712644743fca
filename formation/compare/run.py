"""One compare task per run, on the sweep's Dask machinery; the table and the files.

Each ``(scenario, n, seed, controller)`` is one task (:func:`run_task`): it
receives the run's scenario as TOML text, runs the controller
(:func:`formation.baselines.run_controller`) and scores the trajectory
(:func:`formation.compare.scores.run_scores`). The tasks go to the cluster of
``formation-sim sweep`` (a ``LocalCluster`` of ``--workers`` processes, or
``--scheduler``), rows come back in any order and are sorted; a run that
fails is a row all the same (``complete`` False, ``fault``, ``fault_message``).
"""

import importlib.metadata
import json
import math
import os
import sys
import time
import tomllib

import numpy as np

from ..baselines import BaselineRefused, UnsafeStart, run_controller
from ..faults import NO_FAULT
from ..refusal import PROG, require
from .scores import ROW_METRICS, run_scores

__all__ = ["COLUMNS", "require_extras", "run_task", "tasks_of", "run_compare", "CompareInterrupted",
           "run_folder_name"]

#: The columns of ``results.csv``, in order.
COLUMNS = ("scenario", "n", "controller", "seed", "run", *ROW_METRICS, "complete", "fault",
           "fault_message", "wall_seconds")
#: The ``fault`` of a run whose controller cannot start from its poses (its own margins).
UNSAFE_START = "unsafe_start"
#: Rows are appended here as they finish (removed once results.csv is written).
JOURNAL = "results.partial.jsonl"
#: Paths of seed 0 are thinned to at most this many rows for the figure.
PATH_ROWS = 400


class CompareInterrupted(KeyboardInterrupt):
    """Ctrl-C during a comparison: ``table`` holds the rows finished before it."""

    def __init__(self, table):
        super().__init__("compare interrupted")
        self.table = table


def require_extras():
    """Import the [sweep] extra (Dask, pandas, tqdm), or raise
    :class:`formation.refusal.MissingExtra` naming it."""
    for module in ("dask.distributed", "pandas", "tqdm"):
        require(module, "sweep", f"{PROG} compare")


def run_folder_name(scenario, n, seed, controller):
    """``<scenario>-n<n>-s<seed>-<controller>``: a run's folder under ``DIR/runs/``."""
    return f"{scenario}-n{n}-s{seed}-{controller}"


def tasks_of(suite, runs, keep_runs=False):
    """The task documents of every run and controller, in table order."""
    from graphs.writer import scenario_toml

    out = []
    for r in runs:
        text = scenario_toml(r.scenario)
        for c in suite.controllers:
            out.append({"scenario": r.name, "kind": r.kind, "n": r.n, "seed": r.seed,
                        "controller": c, "text": text, "source": r.scenario.source,
                        "look_ahead": suite.look_ahead, "keep": bool(keep_runs),
                        "paths": r.seed == 0, "note": r.note,
                        "run": run_folder_name(r.name, r.n, r.seed, c) if keep_runs else ""})
    return out


def _failed(cause, message):
    return {**{k: math.nan for k in ROW_METRICS}, "success": False, "collisions": None,
            "deadlocks": None, "complete": False, "fault": cause,
            "fault_message": " ".join(str(message).split())}


def _folder(traj, run, scenario, row, details, task):
    """What the run folder holds: ``(scenario TOML text, columns, data, metrics document)``."""
    if run is not None:  # transverse: the run folder of formation-sim run
        from ..metrics import trajectory_columns

        names, data = trajectory_columns(run.result.arrays, scenario,
                                         run.system.formation.estimating)
        metrics = dict(run.metrics)
    else:
        names = ["t"]
        cols = [traj.time]
        for i, n in enumerate(traj.robots):
            for s, v in (("x", traj.x), ("y", traj.y), ("theta", traj.theta),
                         ("w_r", traj.w_r), ("w_l", traj.w_l)):
                names.append(f"{n}.{s}")
                cols.append(v[i])
        for s, v in (("x", traj.ref_x), ("y", traj.ref_y), ("theta", traj.ref_theta)):
            names.append(f"{scenario.leader}.{s}")
            cols.append(v)
        data = np.column_stack(cols)
        metrics = {"scenario": scenario.source, "t_final": float(scenario.simulation.t_final),
                   "t_reached": float(traj.time[-1]), "complete": bool(traj.complete),
                   "fault": None if traj.fault is None else traj.fault.to_dict(),
                   "control": scenario.describe_control(), "plant": "exact",
                   "collisions": details["collisions"], "robots": {}}
    metrics["compare"] = {"controller": task["controller"], "reference": task["note"],
                          "metrics": row, "facts": traj.facts, **details}
    return task["text"], names, data, metrics


def run_task(task):
    """One run on a worker: the row of ``results.csv`` (and its folder, its seed-0 paths).

    Pure in its inputs: the same task gives the same row (but ``wall_seconds``
    and ``compute_ms_per_step``, which are measured).
    """
    from graphs.scenario import parse_scenario

    from ..refusal import MissingExtra
    from ..runner import RunRefused

    t0 = time.perf_counter()
    keys = {k: task[k] for k in ("scenario", "n", "controller", "seed", "run")}
    try:
        scenario = parse_scenario(tomllib.loads(task["text"]), source=task["source"])
        traj, run = run_controller(task["controller"], scenario, look_ahead=task["look_ahead"])
        row, details = run_scores(traj, scenario)
        fault = traj.fault
        row.update(complete=bool(traj.complete),
                   fault=NO_FAULT if fault is None else fault.cause.value,
                   fault_message=NO_FAULT if fault is None else fault.message)
        if task["keep"]:
            row["_folder"] = _folder(traj, run, scenario, dict(row), details, task)
        if task["paths"]:
            step = max(1, math.ceil(traj.time.size / PATH_ROWS))
            row["_paths"] = {"x": traj.x[:, ::step].tolist(), "y": traj.y[:, ::step].tolist(),
                             "rho": [r.body_radius for r in scenario.robots],
                             "walls": [list(map(list, w.points)) + ([list(w.points[0])]
                                       if w.closed else []) for w in scenario.walls],
                             "obstacles": [[*o.center, o.inner_radius]
                                           for o in scenario.obstacles]}
    except UnsafeStart as exc:  # this controller cannot start here; the others may
        row = _failed(UNSAFE_START, exc)
    except (BaselineRefused, RunRefused) as exc:
        row = _failed("refused", exc)
    except MissingExtra as exc:
        row = _failed("exception", exc)
    except Exception as exc:  # noqa: BLE001  (any failure is a row, never a lost comparison)
        row = _failed("exception", f"{type(exc).__name__}: {exc}")
    row.update(keys)
    row["wall_seconds"] = time.perf_counter() - t0
    return row


def _table(rows, tasks):
    import pandas as pd

    order = {(t["scenario"], t["n"], t["seed"], t["controller"]): k for k, t in enumerate(tasks)}
    rows = sorted(rows, key=lambda r: order[(r["scenario"], r["n"], r["seed"], r["controller"])])
    df = pd.DataFrame([[r.get(c) for c in COLUMNS] for r in rows], columns=list(COLUMNS))
    for c in ("makespan", "path_length_ratio", "min_separation", "ldj", "wheel_effort",
              "wheel_effort_last10", "compute_ms_per_step", "wall_seconds"):
        df[c] = df[c].astype(float)
    for c in ("collisions", "deadlocks"):
        df[c] = df[c].astype("Int64")
    for c in ("success", "complete"):
        df[c] = df[c].astype(bool)
    for c in ("n", "seed"):
        df[c] = df[c].astype(int)
    for c in ("fault", "fault_message", "run"):
        df[c] = df[c].fillna(NO_FAULT if c != "run" else "").astype(str)
    return df


def _versions():
    out = {"python": sys.version.split()[0]}
    for p in ("formation-tf", "numpy", "scipy", "control", "dask", "pandas", "cvxopt", "pyrvo"):
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = None
    return out


def _write_folder(out, name, payload):
    from ..run_folder import RUN_FILES

    text, names, data, metrics = payload
    d = os.path.join(out, "runs", name)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, RUN_FILES[2]), "w", encoding="utf-8") as fh:
        fh.write(text)
    np.savetxt(os.path.join(d, RUN_FILES[0]), data, delimiter=",", header=",".join(names),
               comments="", fmt="%.10g")
    with open(os.path.join(d, RUN_FILES[1]), "w") as fh:
        json.dump(_jsonable(metrics), fh, indent=2, allow_nan=False)
        fh.write("\n")


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if hasattr(o, "item") and not isinstance(o, (str, bytes)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _now():
    import datetime

    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def run_compare(suite, out=None, *, workers=None, scheduler=None, keep_runs=False,
                progress=True, command=None):
    """Run every task of ``suite`` (a :class:`formation.compare.suite.Suite` or a file) on Dask.

    Returns the table (a pandas DataFrame, one row per run, in suite order);
    with ``out``, writes ``results.csv``, ``results.parquet`` (with pyarrow),
    ``compare.json``, ``summary.md``, the figures and, with ``keep_runs``,
    ``runs/<run>/``. The paths of seed 0 are in ``table.attrs["paths"]``.
    ``command`` (the command line that ran it) is written with the numbers.

    Raises
    ------
    graphs.scenario.ScenarioError
        The suite is refused (before anything runs or is written).
    formation.sweep.SweepSetupError
        The cluster cannot be had.
    CompareInterrupted
        Ctrl-C: the finished rows are written and in ``exc.table``.
    """
    require_extras()
    from dask.distributed import as_completed
    from tqdm import tqdm

    # the cluster of formation-sim sweep (formation/sweep.py: same workers, same checks)
    from ..sweep import SweepSetupError, captured_dask_log, dask_client, default_workers
    from .report import write_report
    from .suite import Suite, expand_suite, read_suite

    if not isinstance(suite, Suite):
        suite = read_suite(suite)
    runs = expand_suite(suite)  # every run checked before a cluster starts
    tasks = tasks_of(suite, runs, keep_runs)
    if scheduler is not None and workers is not None:
        raise SweepSetupError("--workers", "give --workers or --scheduler, not both")
    workers = default_workers() if workers is None and scheduler is None else workers
    meta = {"suite": suite.to_dict(), "started": _now(), "controllers": list(suite.controllers),
            "reference": sorted({r.note for r in runs}), "versions": _versions(),
            "command": command}
    rows, interrupted, journal, dask_log = [], False, None, []
    t0 = time.perf_counter()
    try:
        with captured_dask_log(dask_log), dask_client(workers, scheduler) as client:
            meta.update(dask_address=client.scheduler.address, workers=len(client.nthreads()))
            if out is not None:  # only now: a refused suite writes nothing
                os.makedirs(out, exist_ok=True)
                journal = open(os.path.join(out, JOURNAL), "w")
            t_ready = time.perf_counter()
            futures = client.map(run_task, tasks, pure=False)
            which = {f.key: t for f, t in zip(futures, tasks)}
            bar = tqdm(total=len(tasks), unit="run", disable=not progress, file=sys.stderr,
                       dynamic_ncols=True)
            try:
                for fut in as_completed(futures, loop=client.loop):
                    try:
                        row = fut.result()
                    except Exception as exc:  # noqa: BLE001  (a lost task: a row all the same)
                        t = which[fut.key]
                        row = {**_failed("lost", f"{type(exc).__name__}: {exc}"),
                               **{k: t[k] for k in ("scenario", "n", "controller", "seed", "run")},
                               "wall_seconds": math.nan}
                    fut.release()
                    folder = row.pop("_folder", None)
                    if folder is not None and out is not None:
                        _write_folder(out, row["run"], folder)
                    rows.append(row)
                    if journal is not None:
                        journal.write(json.dumps(_jsonable({k: v for k, v in row.items()
                                                            if k != "_paths"})) + "\n")
                        journal.flush()
                    bar.update(1)
            except KeyboardInterrupt:
                interrupted = True
                client.cancel(futures)
            finally:
                bar.close()
            t_done = time.perf_counter()
    finally:
        if journal is not None:
            journal.close()
    paths = {(r["scenario"], r["n"], r["controller"]): r.pop("_paths")
             for r in rows if "_paths" in r}
    table = _table(rows, tasks)
    meta.update(finished=_now(), interrupted=interrupted, dask_log=list(dask_log), runs=len(tasks),
                runs_finished=len(rows), runs_incomplete=int((~table["complete"]).sum()),
                seconds_total=time.perf_counter() - t0, seconds_running=t_done - t_ready)
    table.attrs["compare"] = meta
    table.attrs["paths"] = paths
    if out is not None:
        table.to_csv(os.path.join(out, "results.csv"), index=False)
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            meta["parquet"] = "not written: pyarrow is not installed"
        else:
            flat = table.copy()
            flat.attrs = {}  # the attrs (paths by tuple keys) are not the table's
            flat.to_parquet(os.path.join(out, "results.parquet"), index=False)
        with open(os.path.join(out, "compare.json"), "w") as fh:
            json.dump(_jsonable(meta), fh, indent=2, allow_nan=False)
            fh.write("\n")
        write_report(out, table, suite, paths, meta)
        if os.path.exists(os.path.join(out, JOURNAL)):
            os.remove(os.path.join(out, JOURNAL))
    if interrupted:
        raise CompareInterrupted(table)
    return table

