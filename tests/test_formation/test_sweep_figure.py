"""The sweep's summary figure never loses a sweep (formation/sweep.py, issue 26).

A healthy sweep of the paper at 50 Hz died after its last run: every row's
``r1.max_abs_wheel`` was the wheel limit 20.0, one 20.000000000000004, and
numpy refused 20 bins on that range. Here the figure is drawn on tables that
hypothesis makes: constant columns (exactly, or to the last bits), a single
row, NaN and inf (faulted runs), all-NaN columns, rows missing (an
interrupted sweep), for every layout of the figure (histograms of random
draws, pooled or per grid point; one grid key, numeric or lists; two grid
keys; three keys, by run). And Dask's own log stays off stderr.
"""

import json
import logging
import os
import subprocess
import sys

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from formation.sweep import METRICS, NO_FAULT, captured_dask_log, summary_figure
from graphs.sweep_file import parse_sweep

PAPER = os.path.join(os.path.dirname(__file__), "..", "..", "graphs", "scenarios", "paper.toml")

LAYOUTS = {  # the sweep's keys: what decides the figure's layout
    "random": '[random]\nsamples = {s}\nseed = 0\n"robots.r1.pose[0]" = {{ uniform = [0.0, 1.0] }}\n',
    "random, 3 points": '[grid]\n"gains.k1" = [1.0, 2.0, 3.0]\n'
                        '[random]\nsamples = {s}\nseed = 0\n'
                        '"robots.r1.pose[0]" = {{ uniform = [0.0, 1.0] }}\n',
    "random, 8 points (pooled)": '[grid]\n"gains.k1" = [1.0, 2.0, 3.0, 4.0]\n'
                                 '"gains.k2" = [1.0, 2.0]\n'
                                 '[random]\nsamples = {s}\nseed = 0\n'
                                 '"robots.r1.pose[0]" = {{ uniform = [0.0, 1.0] }}\n',
    "1d": '[grid]\n"gains.k1" = {values}\n',
    "1d lists": '[grid]\n"obstacles[0].center" = [[18.0, 6.2], [18.0, 5.0], [18.0, 3.333333]]\n',
    "2d": '[grid]\n"gains.k1" = {values}\n"gains.k2" = [1.0, 2.0]\n',
    "by run": '[grid]\n"gains.k1" = [1.0, 2.0]\n"gains.k2" = [1.0, 2.0]\n"robots.r2.gamma" = [1.0]\n',
}


def _sweep(layout, samples=3, values=(1.0, 2.0)):
    text = 'base = "default"\n' + LAYOUTS[layout].format(s=samples, values=list(values))
    return parse_sweep(text, source="figure.toml", validate=False)


def _table(sweep, columns, complete, collisions, keep):
    """A results table as run_sweep makes it (its columns and dtypes), of the runs ``keep``."""
    import itertools

    points = list(itertools.product(*sweep.grid.values()))
    m = max(sweep.samples, 1)
    draws = sweep.draws() if sweep.samples else {}
    data = {"run": keep}
    for k, key in enumerate(sweep.grid):
        vals = [points[r // m][k] for r in keep]
        data[key] = [v if isinstance(v, (int, float, str)) else json.dumps(v) for v in vals]
    for key in sweep.random:
        data[key] = [float(draws[key][r % m]) for r in keep]
    data["complete"] = complete
    data["fault"] = [NO_FAULT if c else "fold" for c in complete]
    data["fault_message"] = [NO_FAULT if c else "robot r2 at t = 5 s: the fold" for c in complete]
    data["wall_seconds"] = [0.1] * len(keep)
    data.update(columns)
    table = pd.DataFrame(data)
    table["collisions"] = pd.array(collisions, dtype="Int64")
    return table


def _check_png(path):
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert np.ptp(img[..., :3]) > 0  # something is drawn


NASTY = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300, -1e300, 5e-324, 20.0, 20.000000000000004]


@st.composite
def tables(draw):
    layout = draw(st.sampled_from(sorted(LAYOUTS)))
    samples = draw(st.integers(1, 7))
    values = draw(st.lists(st.floats(-5, 5, allow_nan=False), min_size=1, max_size=3,
                           unique=True))
    sweep = _sweep(layout, samples, values)
    n = sweep.n_runs
    keep = sorted(draw(st.sets(st.integers(0, n - 1), max_size=n)))
    if draw(st.booleans()):  # most sweeps finish
        keep = list(range(n))
    rows = len(keep)
    robots = draw(st.sampled_from([["r1"], ["r1", "r2"], ["r1", "r2", "r3"]]))
    columns = {}
    for r in robots:
        for metric in METRICS:
            how = draw(st.sampled_from(["constant", "last bits", "nan", "any", "nasty"]))
            if how == "constant":
                col = [draw(st.sampled_from(NASTY[3:]))] * rows
            elif how == "last bits":  # one value and its next floats (the crash)
                c = draw(st.floats(-1e6, 1e6, allow_nan=False))
                col = [float(np.nextafter(c, np.inf)) if draw(st.booleans()) else c
                       for _ in range(rows)]
            elif how == "nan":
                col = [np.nan] * rows
            elif how == "nasty":
                col = draw(st.lists(st.sampled_from(NASTY), min_size=rows, max_size=rows))
            else:
                col = draw(st.lists(st.floats(allow_nan=True, allow_infinity=True),
                                    min_size=rows, max_size=rows))
            columns[f"{r}.{metric}"] = col
    complete = draw(st.lists(st.booleans(), min_size=rows, max_size=rows))
    collisions = [draw(st.integers(0, 3)) if c else None for c in complete]
    return sweep, _table(sweep, columns, complete, collisions, keep)


@settings(max_examples=25, deadline=None)
@given(tables())
def test_the_figure_draws_whatever_the_table_holds(tmp_path_factory, case):
    sweep, table = case
    path = tmp_path_factory.mktemp("fig") / "summary.png"
    assert summary_figure(table, sweep, str(path)) == str(path)
    _check_png(path)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_a_single_row_draws(tmp_path, layout):
    sweep = _sweep(layout, samples=1, values=(1.0,))
    cols = {f"r1.{m}": [0.5] for m in METRICS}
    cols["r1.min_obstacle_clearance"] = [np.nan]
    table = _table(sweep, cols, [True], [0], [0])
    summary_figure(table, sweep, str(tmp_path / "s.png"))
    _check_png(tmp_path / "s.png")


def test_the_crash_of_the_issue_draws(tmp_path):
    """200 random starts: the worst wheel speed is the limit 20.0 in every row, to the last bits
    (numpy: "Too many bins for data range"); r1's final error one value in every row."""
    sweep = _sweep("random", samples=200)
    rng = np.random.default_rng(5)
    cols = {}
    for r in ("r1", "r2"):
        cols[f"{r}.final_error"] = [0.09983611891794877] * 200 if r == "r1" else rng.uniform(
            0.55, 0.62, 200)
        cols[f"{r}.rms_error"] = rng.uniform(0.3, 1.3, 200)
        cols[f"{r}.max_error_second_half"] = rng.uniform(0.1, 0.7, 200)
        cols[f"{r}.min_obstacle_clearance"] = [0.5926402128012189] * 200
        cols[f"{r}.max_abs_wheel"] = np.where(np.arange(200) % 17 == 3, 20.000000000000004, 20.0)
    if np.lib.NumpyVersion(np.__version__) >= "2.0.0":  # numpy 1.26 (the lower bound) bins it
        with np.errstate(all="raise"):  # numpy's own refusal stays an error here
            np.testing.assert_raises(ValueError, np.histogram, cols["r1.max_abs_wheel"], 20)
    table = _table(sweep, cols, [True] * 200, [0] * 200, list(range(200)))
    summary_figure(table, sweep, str(tmp_path / "s.png"))
    _check_png(tmp_path / "s.png")


@pytest.mark.parametrize("value", [5e-324, -5e-324, 0.0, -np.finfo(float).max,
                                   np.finfo(float).max, 1e301])
@pytest.mark.parametrize("alone", [True, False], ids=["one value", "among others"])
def test_a_column_with_an_extreme_value_draws(tmp_path, value, alone):
    """A column that is one value so small that a thousandth of it underflows to 0 (a
    denormal), or zero, or that reaches the largest float, alone or with its opposite among
    ordinary values:
    matplotlib 3.8 (the lower bound) failed in tight_layout on an axis reaching -1.8e308
    (hypothesis found it there)."""
    sweep = _sweep("random, 3 points", samples=4)
    cols = {f"r1.{m}": np.linspace(0.1, 0.9, 12) for m in METRICS}
    cols["r1.min_obstacle_clearance"] = [value] * 12 if alone else [value, -value] + [0.5] * 10
    table = _table(sweep, cols, [True] * 12, [0] * 12, list(range(12)))
    summary_figure(table, sweep, str(tmp_path / "s.png"))
    _check_png(tmp_path / "s.png")


# --------------------------------------------------------------------------- Dask's log


def test_dask_records_are_kept_off_stderr_and_listed(capfd, caplog):
    before = logging.getLogger("distributed.client").handlers[:]
    with captured_dask_log() as log:
        logging.getLogger("distributed.client").error("CommClosedError: in <TCP (closed)>")
        logging.getLogger("distributed.comm.tcp").warning("closing stream")
        logging.getLogger("asyncio").error("Task exception was never retrieved")
        logging.getLogger("distributed.worker").info("not kept: below WARNING")
    assert capfd.readouterr().err == ""
    assert caplog.records == []  # nothing reached the root logger either
    assert log == ["distributed.client ERROR: CommClosedError: in <TCP (closed)>",
                   "distributed.comm.tcp WARNING: closing stream",
                   "asyncio ERROR: Task exception was never retrieved"]
    assert logging.getLogger("distributed.client").handlers == before  # restored
    logging.getLogger("formation.test").warning("ours")  # other loggers are left alone
    assert [r.getMessage() for r in caplog.records] == ["ours"]


SWEEP_50HZ = f"""base = "{os.path.abspath(PAPER)}"
[set]
"simulation.t_final" = 20.0
"control.rate" = 50.0
"control.adaptation" = "normalized"
"robots.r1.max_wheel_speed" = 20.0
"robots.r2.max_wheel_speed" = 20.0
[random]
samples = 8
seed = 1
"robots.r1.pose[0]" = {{ uniform = [0.5, 1.5] }}
"robots.r2.pose[1]" = {{ uniform = [0.7, 1.7] }}
"""


def test_a_two_worker_sweep_writes_nothing_on_stderr(tmp_path):
    """The issue's recipe, small: the paper at 50 Hz, random starts on r1's x and r2's y."""
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP_50HZ)
    out = tmp_path / "out"
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "formation.cli", "sweep", str(path), "--out",
                           str(out), "--workers", "2", "--engine", "fused"], capture_output=True,
                          text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "CommClosedError" not in proc.stderr
    assert proc.stderr == "", proc.stderr
    assert proc.stdout.startswith("8 runs on 2 workers")
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 8 and table["complete"].all()
    _check_png(out / "summary.png")
    assert isinstance(json.loads((out / "sweep.json").read_text())["dask_log"], list)
