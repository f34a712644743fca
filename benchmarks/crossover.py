"""Where the fused engine's scalar kernel stops paying (part of ``make bench``).

The fused engine has two single-state kernels (:data:`formation.engines.fused.KERNELS`),
chosen by ``formation.engines.build_system("fused", graph, scenario, kernel=...)``:
``"scalar"`` (:class:`formation.engines.scalar.ScalarKernel`, Python floats robot
by robot) and ``"numpy"`` (vectorised over robots); the built system says which
it uses in ``kernel`` (right-hand side) and ``jac_kernel`` (Jacobian). The scalar one costs
O(N) Python operations, the numpy one a roughly constant number of numpy
calls, so the scalar one wins for few robots. This script times both, for
the right-hand side and for the Jacobian handed to the solver, at the
benchmark grid scenarios (binary tree, 0 and 20 obstacles; with obstacles
robot k stands 1 m from obstacle k, inside its field, for k < min(N, 20),
the others at their start pose), and prints numpy/scalar ratios (> 1: the scalar kernel is
faster). ``kernel="auto"`` switches at
:data:`formation.engines.fused.SCALAR_MAX_ROBOTS` (right-hand side) and
:data:`formation.engines.fused.SCALAR_JAC_MAX_ROBOTS` (Jacobian).

Usage::

    .venv/bin/python benchmarks/crossover.py           # about a minute
    .venv/bin/python benchmarks/crossover.py --quick   # N = 2 and 12 only
"""

import sys
import timeit

import numpy as np
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = (2, 4, 6, 8, 12, 16, 24)
#: The sizes of ``make bench --quick``: one on each side of the crossover.
QUICK_SIZES = (2, 12)


def _best(fn, number):
    return min(timeit.repeat(fn, number=number, repeat=5)) / number


def measure(sizes=SIZES, obstacles=(0, 20)):
    """Rows ``(obstacles, N, rhs scalar µs, rhs numpy µs, jac scalar µs, jac numpy µs)``."""
    from benchmarks.cases import grid_scenario
    from formation.engines import build_system

    rows = []
    for m in obstacles:
        for n in sizes:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Lemma 1 notes
                G, sc = grid_scenario(n, "binary_tree", n_obstacles=m)
                fs = build_system("fused", G, sc, kernel="scalar")
                fv = build_system("fused", G, sc, kernel="numpy")
            assert (fs.kernel, fs.jac_kernel, fv.kernel, fv.jac_kernel) == (
                "scalar", "scalar", "numpy", "batched"), "the kernels asked for"
            x = fs.x0.copy()
            # with obstacles, put robot k 1 m from obstacle k (inside its field,
            # clear of the fold) for k < min(N, M), so the near-field branch is timed
            centers = fs.obstacles.centers
            for c, name in zip(centers, fs.formation.robots):
                # of 16 points 1 m from c, the one farthest from the other obstacles
                ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
                pts = c + np.stack([np.cos(ang), np.sin(ang)], axis=1)
                others = centers[np.any(centers != c, axis=1)]
                far = np.hypot(*(pts[:, None, :] - others[None]).transpose(2, 0, 1)).min(axis=1)
                p = pts[int(np.argmax(far))]
                x[fs.find_state(f"robot_{name}_x")], x[fs.find_state(f"robot_{name}_y")] = p
            for f in (fs, fv):  # a fault would send both kernels down the exact path
                codes, _ = f.fault_codes([1.0], x[:, None])
                assert not np.any(codes), "a timed state must be fault-free"
            cost = []
            for fz in (fs, fv):
                cost.append(1e6 * _best(lambda: fz.rhs(1.0, x), 200))
            for fz in (fs, fv):
                jac = fz.jac_dense if fz.nstates <= 200 else fz.jac
                cost.append(1e6 * _best(lambda: jac(1.0, x), 20))
            rows.append((m, n, *cost))
    return rows


def table(rows):
    head = ("obst.", "N", "rhs scalar (µs)", "rhs numpy (µs)", "numpy/scalar",
            "Jacobian scalar (µs)", "Jacobian numpy (µs)", "numpy/scalar")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, n, rs, rv, js, jv in rows:
        out.append(f"| {m} | {n} | {rs:,.1f} | {rv:,.1f} | {rv / rs:.2f} | {js:,.1f} | {jv:,.1f} "
                   f"| {jv / js:.2f} |")
    return "\n".join(out)


def main(argv=None):
    from formation.engines.fused import SCALAR_JAC_MAX_ROBOTS, SCALAR_MAX_ROBOTS

    argv = sys.argv[1:] if argv is None else argv
    print(table(measure(QUICK_SIZES if "--quick" in argv else SIZES)))
    print(f"\nkernel='auto': scalar right-hand side for N <= {SCALAR_MAX_ROBOTS}, "
          f"scalar Jacobian for N <= {SCALAR_JAC_MAX_ROBOTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
