"""The program's own start and end (issue 26): ``formation-sim`` as a process.

``formation.cli.entry`` is the console script: ``main``, then the process
ends without tearing its modules down. What must survive that: every file
written in full, the exit codes (0, 2 refused, 3 incomplete), the one-line
refusals, and a reader that goes away (``| head``) without a traceback.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from graphs.writer import dumps

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_faults import trap_doc  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args, stdout=subprocess.PIPE):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "formation.cli", *args], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT, timeout=300)


def test_a_run_writes_every_file_in_full_and_exits_0(tmp_path):
    out = tmp_path / "paper"
    p = _cli("run", "--engine", "fused", "--t-final", "2", "--no-plots", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert p.stderr == "" and p.stdout.rstrip().endswith("metrics.json")
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["t_reached"] == 2.0
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == 41 and data[-1, 0] == 2.0  # every row, the last one too
    from graphs.scenario import default_scenario, load_scenario

    assert load_scenario(str(out / "scenario.toml")).robots == default_scenario().robots


def test_a_refusal_exits_2_in_one_line_and_a_fault_exits_3(tmp_path):
    p = _cli("run", "--t-final", "-1", "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "x").exists()
    p = _cli("run", "--no-such-flag")
    assert p.returncode == 2 and "unrecognized arguments" in p.stderr
    f = tmp_path / "trap.toml"
    f.write_text(dumps(trap_doc(9.0)))
    p = _cli("run", str(f), "--engine", "fused", "--no-plots", "--quiet", "--out",
             str(tmp_path / "trap"))
    assert p.returncode == 3, p.stderr
    assert "run incomplete" in p.stderr and "Traceback" not in p.stderr
    m = json.loads((tmp_path / "trap" / "metrics.json").read_text())
    assert m["complete"] is False and m["fault"]["cause"] == "fold"


def test_a_reader_that_goes_away_is_no_traceback():
    head = subprocess.Popen(["head", "-c", "10"], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL)
    p = _cli("graph", str(ROOT / "graphs" / "scenarios" / "paper.toml"), stdout=head.stdin)
    head.stdin.close()
    head.wait()
    assert "Traceback" not in p.stderr, p.stderr
