"""The notebooks in notebooks/ run top to bottom on a fresh kernel, and are stored stripped.

Each notebook is executed headless with nbclient (the ``python3`` kernel, which
jupyter_client starts with this interpreter, ``sys.executable``; checked), with its own
directory as the working directory, so relative paths in a notebook resolve
against ``notebooks/``. A cell that raises fails the test.

Every number a notebook states (in its markdown or its prints: a residual, a
distance, a count, a Lemma 1 verdict) is asserted in the code cell that computes
it, so a notebook that runs but tells a different story fails here too;
``test_notebook_asserts_its_numbers`` keeps that convention from eroding.
"""

import pathlib
import re
import sys
import time

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK_DIR = pathlib.Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT = 600  # s, per cell

#: Runs after every notebook: the kernel must be this interpreter's environment.
KERNEL_CHECK = "import sys as _sys; print(_sys.prefix)"


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 3, f"expected at least three notebooks in {NOTEBOOK_DIR}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_stripped(path):
    nb = nbformat.read(str(path), as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"
    for k, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        assert cell.get("outputs") == [], f"{path.name}: cell {k} has stored outputs"
        assert cell.get("execution_count") is None, f"{path.name}: cell {k} has an execution count"
        assert "execution" not in cell.get("metadata", {}), f"{path.name}: cell {k} has timing metadata"


#: At least this many ``assert`` statements per notebook (each states more numbers than this).
MIN_ASSERTS = 8


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_asserts_its_numbers(path):
    import ast

    nb = nbformat.read(str(path), as_version=4)
    n = 0
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        code = "\n".join(line for line in cell.source.splitlines() if not line.startswith("%"))
        n += sum(isinstance(node, ast.Assert) for node in ast.walk(ast.parse(code)))
    assert n >= MIN_ASSERTS, f"{path.name}: only {n} assert statements"


#: Elementary functions that, in a notebook's code, mean an equation written out again: the
#: notebooks take s_r from blocks.reference, sqrt(2) omega1 from blocks.safety.margin, the
#: field and its fold from blocks.obstacle_field (each equation is written once, in blocks/).
WRITTEN_OUT = re.compile(r"\b(np|numpy|math)\.(sin|cos|tan|sqrt|exp|log)\(")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_calls_the_library_for_its_equations(path):
    nb = nbformat.read(str(path), as_version=4)
    found = [(k, line.strip()) for k, cell in enumerate(nb.cells) if cell.cell_type == "code"
             for line in cell.source.splitlines() if WRITTEN_OUT.search(line)]
    assert not found, f"{path.name}: cell {found[0][0]} writes a formula out: {found[0][1]}"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(str(path), as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell(KERNEL_CHECK))
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=CELL_TIMEOUT,
        resources={"metadata": {"path": str(path.parent)}},
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - t0
    print(f"{path.name}: {elapsed:.1f} s")

    check = nb.cells[-1].outputs
    text = "".join(o.get("text", "") for o in check if o.get("output_type") == "stream").strip()
    assert text == sys.prefix, f"kernel ran in {text!r}, not in this environment {sys.prefix!r}"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: {errors[0].get('ename')}: {errors[0].get('evalue')}"
