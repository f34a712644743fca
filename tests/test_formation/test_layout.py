"""The engines' seams: one FormationLayout that every kernel reads, no reach into privates.

- the layout agrees with the block diagram's labels and with the topology's L + U;
- the compiled kernels' modules import neither the fused nor the sampled engine
  (the old cycle compiled -> sampled -> fused -> compiled);
- one forward-difference step, bit for bit the same on floats, arrays and
  traced code, and the scalar Jacobian is that step's difference quotient;
- the float kernels run on a copy of the layout with other numbers (the way
  the compiled kernels trace it) exactly as on a formation built with them.
"""

import ast
import dataclasses
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocks.numerics import ARRAYS, FLOATS, TRACE
from blocks.trace import Tape
from formation.engines.fused import build_fused
from formation.engines.jacobian import STEP, forward_step
from formation.engines.layout import POSE_STATES, FormationLayout
from formation.engines.scalar import ScalarKernel
from graphs.builder import build_formation, initial_state
from graphs.scenario import default_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from benchmarks.cases import grid_scenario  # noqa: E402

ENGINES = Path(__file__).resolve().parents[2] / "formation" / "engines"


def _random_formation():
    """Eight robots on a random digraph (cycles, several pinned, estimators), two obstacles."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lemma 1's notes
        G, sc = grid_scenario(8, "random", n_obstacles=2, t_final=5.0, seed=2)
        return G, sc, build_fused(G, sc, kernel="scalar")


def test_layout_matches_the_block_diagram_and_the_topology():
    G, sc, fz = _random_formation()
    lay = fz.layout
    assert isinstance(lay, FormationLayout)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bl = build_formation(G, sc)
    assert list(lay.state_labels) == list(bl.state_labels)
    assert list(lay.output_labels) == list(bl.output_labels)
    np.testing.assert_array_equal(lay.x0, initial_state(bl))
    topo = fz.formation.topology
    np.testing.assert_array_equal(lay.LU.toarray(), topo.M_sparse.toarray())
    dense = np.zeros((lay.n, lay.n))
    for i, row in enumerate(lay.lu_rows):
        for j, w in row:
            dense[i, j] = w
    np.testing.assert_array_equal(dense, topo.M_sparse.toarray())
    assert 0 < lay.estimating.size < lay.n
    for r in lay.robots:
        assert [lay.state_labels[i] for i in r.pose] == [
            f"robot_{r.name}_{s}" if s != "zeta" else f"transformer_{r.name}_zeta"
            for s in POSE_STATES]
        for s in POSE_STATES:
            assert lay.index[s][r.k] == r.pose[POSE_STATES.index(s)]
        assert (r.estimate is None) == bool(r.gains.pinned) == (r.k not in lay.estimating)
        if r.estimate is not None:
            assert lay.state_labels[r.estimate] == f"estimator_{r.name}_a_hat_x"
        assert lay.gains.k1P[r.k] == r.gains.k1P and lay.omega1[r.k] == r.omega1
    with pytest.raises(dataclasses.FrozenInstanceError):
        lay.obstacles = None


def _engine_imports(name):
    """The formation.engines modules that module ``name`` imports, anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse((ENGINES / f"{name}.py").read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1 and node.module:
                out.add(node.module.split(".")[0])
            elif node.module and node.module.startswith("formation.engines."):
                out.add(node.module.split(".")[2])
    return out


def test_engine_modules_import_no_cycle():
    graph = {m.stem: _engine_imports(m.stem) for m in ENGINES.glob("*.py")
             if m.stem != "__init__"}
    state = {}

    def visit(m, path):
        if state.get(m) == "done":
            return
        assert state.get(m) != "open", f"import cycle: {' -> '.join(path + [m])}"
        state[m] = "open"
        for d in sorted(graph.get(m, ())):
            visit(d, path + [m])
        state[m] = "done"

    for m in sorted(graph):
        visit(m, [])
    assert not {"fused", "sampled"} & _closure(graph, "compiled")


def _closure(graph, m):
    seen, todo = set(), [m]
    while todo:
        for d in graph.get(todo.pop(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_compiled_imports_without_the_engines_above_it():
    # formation/__init__ and formation/engines/__init__ import every engine: stand in for
    # both packages, so that only what the compiled module itself imports is loaded
    code = f"""
import sys, types
for name, path in (("formation", {str(ENGINES.parent)!r}), ("formation.engines", {str(ENGINES)!r})):
    pkg = types.ModuleType(name)
    pkg.__path__ = [path]
    sys.modules[name] = pkg
import formation.engines.compiled
print(sorted(m for m in sys.modules if m.startswith("formation.")))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    loaded = out.stdout.strip()
    assert "formation.engines.compiled" in loaded, out.stdout + out.stderr
    assert "formation.engines.fused" not in loaded and "formation.engines.sampled" not in loaded


@pytest.mark.parametrize("x", [0.0, 1e-10, -2.3e-8, 3e-8, 0.7, -1.0, 3.0, -41.25, 7.5e5, 1e-300])
def test_one_forward_step_on_floats_arrays_and_traced_code(x):
    xq, h = forward_step(x)
    assert xq - x == h and xq != x
    assert abs(h - STEP * max(1.0, abs(x))) <= 1e-15 * max(1.0, abs(x))
    aq, ah = forward_step(np.array([x, 2.0]), ARRAYS)
    assert (aq[0], ah[0]) == (xq, h)
    tape = Tape()
    tape.output(forward_step(tape.input(0), TRACE))
    o = np.empty(2)
    tape.function("step")(np.array([x]), o)
    assert (o[0], o[1]) == (xq, h)


def test_scalar_jacobian_is_the_forward_step_quotient():
    _, _, fz = _random_formation()
    rng = np.random.default_rng(8)
    x = fz.x0 + rng.normal(0.0, 0.2, fz.nstates)
    t = 1.3
    J = fz.jac_dense(t, x)
    f0 = fz.rhs(t, x).copy()
    pattern = fz.jac_sparsity.toarray() != 0
    for c in rng.choice(np.flatnonzero(pattern.any(axis=0)), 6, replace=False):
        xc = x.copy()
        xc[c], h = forward_step(float(x[c]))
        col = (fz.rhs(t, xc) - f0) / h
        np.testing.assert_array_equal(J[pattern[:, c], c], col[pattern[:, c]])


def test_a_kernel_on_a_replaced_layout_is_the_formation_with_those_numbers():
    """What the compiled kernels do with traced values, with numbers: the float kernel reads
    only the layout, so new gains and amplitudes in it are a new formation."""
    sc = default_scenario()
    doc = sc.to_document()
    for r in doc["robots"]:
        r["omega1"] = 0.8 * r.get("omega1", sc.robot(r["name"]).omega1)
    from graphs.scenario import parse_scenario

    other = build_fused(scenario=parse_scenario(doc, source="omega1 x 0.8"), kernel="scalar")
    base = build_fused(kernel="scalar")
    lay = base.layout
    moved = dataclasses.replace(lay, robots=tuple(
        dataclasses.replace(r, omega1=o.omega1) for r, o in zip(lay.robots, other.layout.robots)))
    kern = ScalarKernel(moved)
    x = base.x0 + 0.1
    ref = base.reference(2.0)
    got = kern.rhs(ref, x.tolist())
    np.testing.assert_array_equal(got, other.rhs(2.0, x))
    assert not np.array_equal(got, base.rhs(2.0, x))
    assert kern.xp is FLOATS
