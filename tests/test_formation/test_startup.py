"""What a run imports (issue 26, docs/speed.md "Start-up"): only what it uses.

python-control (with the scipy.signal and matplotlib it imports) was most of a
``formation-sim run``'s process; the fused engine never uses it. These tests
run the command in a new interpreter and read ``sys.modules`` afterwards, so
an ``import control`` put back at the top of a module on the fused path fails
here, naming the module. ``SimulationResult.response`` is made from the run's
arrays when first read: the same ``TimeResponseData`` as before.
"""

import ast
import dataclasses
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
#: Modules a run must not import unless it uses them.
WATCHED = ("control", "matplotlib", "pandas", "dask", "distributed", "scipy.signal",
           "scipy.integrate", "numba")

_PROBE = """
import json, sys
import formation.cli
code = formation.cli.main(sys.argv[1:])
print(json.dumps({"code": code, "modules": sorted(m for m in %r if m in sys.modules)}))
""" % (WATCHED,)


def _imported(tmp_path, *args):
    """``formation-sim run ARGS --quiet --out DIR`` in a new interpreter: what it imported."""
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", _PROBE, "run", *args, "--quiet", "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["code"] == 0 and (tmp_path / "out" / "metrics.json").is_file()
    return set(got["modules"])


def test_a_fused_run_of_the_paper_imports_neither_python_control_nor_matplotlib_nor_pandas(
        tmp_path):
    mods = _imported(tmp_path, "--engine", "fused", "--no-plots")
    assert not mods & {"control", "matplotlib", "pandas", "dask", "distributed",
                       "scipy.signal"}, mods
    assert "scipy.integrate" in mods  # the paper is a continuous run: LSODA integrates it


def test_its_figures_import_matplotlib_and_still_not_python_control(tmp_path):
    mods = _imported(tmp_path, "--engine", "fused", "--t-final", "2")
    assert "matplotlib" in mods and "control" not in mods and "pandas" not in mods, mods
    assert {p.name for p in (tmp_path / "out").glob("*.png")} >= {"trajectories.png",
                                                                  "errors.png"}


def test_a_sampled_run_does_not_import_the_ode_solvers_either(tmp_path):
    from graphs.scenario import default_scenario
    from graphs.writer import dumps

    doc = default_scenario().to_document()
    doc["control"] = {"rate": 50.0}
    doc["simulation"] = {"t_final": 3.0}
    path = tmp_path / "sampled.toml"
    path.write_text(dumps(doc))
    mods = _imported(tmp_path, str(path), "--engine", "fused", "--no-plots")
    assert not mods & {"control", "matplotlib", "pandas", "scipy.integrate"}, mods


def test_the_probe_sees_an_import_the_blocks_engine_does_make(tmp_path):
    # the blocks engine is python-control's block diagram: the same probe must report it
    mods = _imported(tmp_path, "--engine", "blocks", "--t-final", "0.2", "--no-plots")
    assert "control" in mods and "numba" not in mods, mods


def _top_level_imports(path):
    """Modules imported at the top of a file (not inside a function or class)."""
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", sorted([*(ROOT / "blocks").glob("*.py"),
                                         *(ROOT / "graphs").glob("*.py")]),
                         ids=lambda p: f"{p.parent.name}/{p.name}")
def test_no_module_of_blocks_or_graphs_imports_python_control_at_its_top(path):
    # blocks/__init__: python-control is imported inside make_<block> (and build_formation)
    top = {m for m in _top_level_imports(path) if m.split(".")[0] in ("control", "matplotlib")}
    assert not top, f"{path.relative_to(ROOT)} imports {sorted(top)} at its top"


def test_the_top_level_import_check_can_fail(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import control as ct\nfrom matplotlib import pyplot\n"
                     "def make_x():\n    import control\n")
    assert _top_level_imports(probe) == {"control", "matplotlib"}


# ------------------------------------------------------------ the response, made on first read

@pytest.fixture(scope="module")
def paper_run():
    from formation.engines import build_system
    from formation.simulate import simulate

    return simulate(build_system("fused"), 3.0, output_step=0.25)


def test_the_response_is_the_time_response_data_of_the_run_s_arrays(paper_run):
    from control import TimeResponseData

    from formation.simulate import ResponseArrays

    res = dataclasses.replace(paper_run, response=paper_run.arrays)  # nothing made yet
    arrays = res.arrays
    assert isinstance(arrays, ResponseArrays)
    resp = res.response
    assert isinstance(resp, TimeResponseData) and res.response is resp  # made once
    assert res.arrays is arrays  # still readable without making anything
    assert np.array_equal(resp.time, arrays.time) and resp.time.size == 13
    assert np.array_equal(resp.outputs, arrays.outputs)
    assert np.array_equal(resp.states, arrays.states)
    assert list(resp.output_labels) == arrays.output_labels
    assert list(resp.state_labels) == arrays.state_labels and resp.ninputs == 0
    assert resp.title == "Formation response (LSODA)" and not resp.issiso
    assert res.signal("r2_y").tolist() == list(resp.outputs[resp.output_labels.index("r2_y")])
    assert res.t is arrays.time


def test_a_result_given_a_time_response_data_reads_it_as_its_arrays(paper_run):
    resp = paper_run.response
    res = dataclasses.replace(paper_run, response=resp, complete=False)
    assert res.response is resp and res.arrays is resp and not res.complete


def test_a_result_survives_pickling_before_and_after_its_response_is_made(paper_run):
    from formation.simulate import ResponseArrays

    fresh = dataclasses.replace(paper_run, response=paper_run.arrays)  # nothing made yet
    assert isinstance(fresh.__dict__["_response"], ResponseArrays)
    for res in (fresh, paper_run):
        back = pickle.loads(pickle.dumps(res))
        assert np.array_equal(back.response.outputs, res.response.outputs)
        assert back.response.output_labels == res.response.output_labels
        assert back.nfev == res.nfev and back.fault == res.fault
