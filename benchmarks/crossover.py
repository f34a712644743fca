"""Where the fused engine's kernels stop paying (part of ``make bench``).

The fused engine evaluates one state with one of three kernels
(:data:`formation.engines.fused.KERNELS`), chosen by
``formation.engines.build_system("fused", graph, scenario, kernel=...)``:
``"scalar"`` (:class:`formation.engines.scalar.ScalarKernel`, Python floats robot
by robot), ``"numpy"`` (vectorised over robots) and ``"compiled"`` (the scalar
kernel's float code traced and compiled by numba); the built system says which
it uses in ``kernel`` (right-hand side) and ``jac_kernel`` (Jacobian). The scalar
one costs O(N) Python operations, the numpy one a roughly constant number of
numpy calls. This script times them, for the right-hand side and for the
Jacobian handed to the solver, at the benchmark grid scenarios (binary tree, 0
and 20 obstacles; with obstacles robot k stands 1 m from obstacle k, inside its
field, for k < min(N, 20), the others at their start pose), and prints
numpy/scalar ratios (> 1: the scalar kernel is faster).

Every call is at a *new* state: the kernels cycle through :data:`STATES`
states, perturbed copies of the one above (the same list for every kernel).
The scalar kernel keeps its last right-hand side, for the Jacobian the solver
asks for next at that state, and returns it when asked again at the same state;
timing one state over and over would time that look-up. Time is fixed (t = 1 s,
the reference kept, as it is for the solver's several calls at one t).

The compiled kernel is timed where ``kernel="auto"`` compiles it (at most
:data:`formation.engines.fused.SCALAR_MAX_ROBOTS` robots and
:data:`formation.engines.compiled.AUTO_MAX_LINES` traced lines; beyond, compiling
takes tens of seconds to minutes: docs/speed.md); the auto column says what
``kernel="auto"`` takes, right-hand side / Jacobian.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/crossover.py           # a few minutes
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/crossover.py --quick   # N = 2 and 12 only

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/crossover.py --compile # compile times only

It then times whole runs (:func:`runs`) on each side of the right-hand side's limit,
since a run also checks faults on that kernel (``make bench`` includes only the
single-call table).
"""

import itertools
import sys
import timeit
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = (2, 4, 6, 8, 12, 16, 24, 32, 48)
#: The sizes of ``make bench --quick``: one on each side of the Jacobian's crossover.
QUICK_SIZES = (2, 12)
#: Distinct states each kernel cycles through (more than any kernel keeps).
STATES = 64
_T = 1.0


def _best(fn, number):
    """Seconds per call of ``fn``: the fastest of 5 repeats of ``number`` calls."""
    return min(timeit.repeat(fn, number=number, repeat=5)) / number


def timed_state(fz):
    """The state the crossover times at: the start, robot k 1 m from obstacle k.

    Of 16 points 1 m from obstacle k, robot k stands at the one farthest from the
    other obstacles (inside the field, clear of the fold), so that the near-field
    branch is timed; without obstacles the start itself.
    """
    x = fz.x0.copy()
    centers = fz.obstacles.centers
    ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    for c, name in zip(centers, fz.formation.robots):
        pts = c + np.stack([np.cos(ang), np.sin(ang)], axis=1)
        others = centers[np.any(centers != c, axis=1)]
        far = np.hypot(*(pts[:, None, :] - others[None]).transpose(2, 0, 1)).min(axis=1)
        x[fz.find_state(f"robot_{name}_x")], x[fz.find_state(f"robot_{name}_y")] = \
            pts[int(np.argmax(far))]
    return x


def fresh_states(x, count=STATES, scale=1e-3, seed=0):
    """``count`` copies of ``x``, each entry moved by a normal step of ``scale`` (1 + |x_i|).

    >>> xs = fresh_states(np.array([1.0, -2.0]), count=3)
    >>> len(xs), len({s.tobytes() for s in xs}), bool(np.allclose(xs[0], [1.0, -2.0], atol=0.02))
    (3, 3, True)
    """
    rng = np.random.default_rng(seed)
    step = scale * (1.0 + np.abs(x))
    return [x + step * rng.standard_normal(x.shape) for _ in range(count)]


def _cycling(fn, states):
    """A call of ``fn(t, x)`` at the next state of ``states`` (cycled)."""
    it = itertools.cycle(states)
    return lambda: fn(_T, next(it))


def measure(sizes=SIZES, obstacles=(0, 20)):
    """Rows of µs per call at fresh states, one per (obstacles, N).

    Each row is ``(obstacles, N, rhs, jac, auto)``: ``rhs`` and ``jac`` map a
    kernel (``"scalar"``, ``"numpy"``, ``"compiled"`` where auto compiles it) to its
    µs per call, ``auto`` is ``kernel="auto"``'s ``(kernel, jac_kernel)``.
    """
    from benchmarks.cases import grid_scenario
    from formation.engines import build_system

    rows = []
    for m in obstacles:
        for n in sizes:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Lemma 1 notes
                G, sc = grid_scenario(n, "binary_tree", n_obstacles=m)
                built = {k: build_system("fused", G, sc, kernel=k)
                         for k in ("scalar", "numpy", "auto")}
            auto = built.pop("auto")
            assert ((built["scalar"].kernel, built["scalar"].jac_kernel,
                     built["numpy"].kernel, built["numpy"].jac_kernel)
                    == ("scalar", "scalar", "numpy", "batched")), "the kernels asked for"
            if auto.kernel == "compiled":
                built["compiled"] = auto
            states = fresh_states(timed_state(built["scalar"]))
            X = np.stack(states, axis=1)
            ref = built["numpy"].rhs_many(_T, X)
            for name, fz in built.items():
                # a fault would send every kernel down the exact path
                codes, _ = fz.fault_codes(np.full(len(states), _T), X)
                assert not np.any(codes), "a timed state must be fault-free"
                got = np.stack([fz.rhs(_T, x) for x in states], axis=1)
                assert np.allclose(got, ref, rtol=1e-9, atol=1e-9), f"{name} disagrees"
            rhs, jac = {}, {}
            for name, fz in built.items():
                rhs[name] = 1e6 * _best(_cycling(fz.rhs, states), 200)
            for name, fz in built.items():
                j = fz.jac_dense if fz.nstates <= 200 else fz.jac
                jac[name] = 1e6 * _best(_cycling(j, states), 20)
            rows.append((m, n, rhs, jac, (auto.kernel, auto.jac_kernel)))
    return rows


#: The sizes of the whole runs, around the right-hand side's limit of ``kernel="auto"``.
RUN_SIZES = (8, 12, 16, 24)


def runs(sizes=RUN_SIZES, obstacles=(0, 20), repeat=3):
    """Whole 20 s runs with the scalar and with the numpy right-hand side.

    A run calls more than the right-hand side: every accepted step's fault check
    is evaluated on the kernel that computes the right-hand side (column by
    column on floats for the scalar kernel, all columns at once for numpy), and
    the Jacobians. So this compares what ``kernel="auto"`` would build with its
    right-hand side limit (:data:`formation.engines.fused.SCALAR_MAX_ROBOTS`) at
    N and just below N: the scalar right-hand side with the batched Jacobian
    (auto's choice from 5 to 10 robots), against numpy. Rows ``(obstacles, N,
    numpy s, scalar s, rhs evaluations)``, the fastest of ``repeat`` runs'
    ``wall_seconds``.
    """
    from unittest import mock

    import formation.engines.fused as fused
    from benchmarks.cases import grid_scenario
    from formation.engines import build_system
    from formation.simulate import simulate

    rows = []
    for m in obstacles:
        for n in sizes:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Lemma 1 notes
                G, sc = grid_scenario(n, "binary_tree", n_obstacles=m)
            wall, nfev = {}, {}
            for limit in (n - 1, n):  # numpy at N, then the scalar right-hand side at N
                with mock.patch.object(fused, "SCALAR_MAX_ROBOTS", limit), \
                        warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    built = [build_system("fused", G, sc) for _ in range(repeat)]
                kind = (built[0].kernel, built[0].jac_kernel)
                assert kind in (("numpy", "batched"), ("scalar", "batched")), kind
                res = [simulate(fz) for fz in built]
                assert all(r.complete for r in res), "a timed run must complete"
                wall[kind[0]] = min(r.wall_seconds for r in res)
                nfev[kind[0]] = res[0].nfev
            rows.append((m, n, wall["numpy"], wall["scalar"], nfev["numpy"], nfev["scalar"]))
    return rows


def run_table(rows):
    """The rows of :func:`runs` as a Markdown table."""
    head = ("obst.", "N", "run, numpy rhs (s)", "run, scalar rhs (s)", "numpy/scalar",
            "rhs evals (numpy, scalar)")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, n, wv, ws, fv, fs in rows:
        out.append(f"| {m} | {n} | {wv:.3f} | {ws:.3f} | {wv / ws:.2f} | {fv:,}, {fs:,} |")
    return "\n".join(out)


#: The builds whose compile time ``--compile`` measures: (label, the scenario's code).
COMPILE_CASES = (
    ("the paper, continuous", "paper_scenario()"),
    ("the paper, 50 Hz", "paper_scenario(rate=50.0, adaptation='normalized', "
                          "max_wheel_speed=20.0)"),
    ("4 robots among 4 obstacles", "grid_scenario(4, n_obstacles=4)[1]"),
    ("10 robots, no obstacles", "grid_scenario(10)[1]"),
)

_BUILD = """
import json, sys, time, warnings
sys.path.insert(0, {root!r})
from benchmarks.cases import grid_scenario, paper_scenario
from formation.engines import build_system
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    sc = {code}
    t0 = time.perf_counter()
    fz = build_system("fused", None, sc, kernel="compiled")
    print(json.dumps([time.perf_counter() - t0, fz.kernel]))
"""


def compile_times(cases=COMPILE_CASES):
    """Rows ``(label, first build s, later build s, kernel, traced lines)`` of
    ``kernel="compiled"`` builds.

    Each build runs in a new process with its own empty kernel cache
    (``$FORMATION_TF_CACHE``, a new folder of mode 0700): the first build traces and
    compiles, the second, in another process, traces, hashes and loads what the first
    wrote.
    """
    import json
    import os
    import subprocess
    import tempfile

    root = str(Path(__file__).resolve().parents[1])
    rows = []
    for label, code in cases:
        with tempfile.TemporaryDirectory() as cache:  # created with mode 0700
            env = {**os.environ, "FORMATION_TF_CACHE": cache}
            got = [json.loads(subprocess.run(
                [sys.executable, "-c", _BUILD.format(root=root, code=code)], env=env,
                check=True, capture_output=True, text=True).stdout) for _ in range(2)]
            lines = max((_traced_lines(f.read_text()) for f in Path(cache).rglob("*.py")),
                        default=0)
        rows.append((label, got[0][0], got[1][0], got[0][1], lines))
    return rows


def _traced_lines(module):
    """Lines of a cached kernel module's first function (the traced one), as
    :data:`formation.engines.compiled.AUTO_MAX_LINES` counts them (about)."""
    body = module[module.index("\ndef "):].split("\n@", 1)[0]
    return body.count("\n")


def compile_table(rows):
    """The rows of :func:`compile_times` as a Markdown table."""
    out = ["| build | traced lines | first, empty cache (s) | later, from the cache (s) | kernel |",
           "|---|---|---|---|---|"]
    out += [f"| {label} | {lines:,} | {first:.1f} | {later:.2f} | {kernel} |"
            for label, first, later, kernel, lines in rows]
    return "\n".join(out)


def _us(d, k):
    return f"{d[k]:,.1f}" if k in d else "–"


def table(rows):
    """The rows of :func:`measure` as a Markdown table."""
    head = ("obst.", "N", "rhs scalar (µs)", "rhs numpy (µs)", "rhs compiled (µs)",
            "numpy/scalar", "Jacobian scalar (µs)", "Jacobian numpy (µs)",
            "Jacobian compiled (µs)", "numpy/scalar", "auto takes")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, n, rhs, jac, auto in rows:
        out.append(f"| {m} | {n} | {_us(rhs, 'scalar')} | {_us(rhs, 'numpy')} "
                   f"| {_us(rhs, 'compiled')} | {rhs['numpy'] / rhs['scalar']:.2f} "
                   f"| {_us(jac, 'scalar')} | {_us(jac, 'numpy')} | {_us(jac, 'compiled')} "
                   f"| {jac['numpy'] / jac['scalar']:.2f} | {auto[0]} / {auto[1]} |")
    return "\n".join(out)


def main(argv=None):
    from formation.engines.compiled import AUTO_MAX_LINES
    from formation.engines.fused import SCALAR_JAC_MAX_ROBOTS, SCALAR_MAX_ROBOTS

    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    if "--compile" in argv:
        print(compile_table(compile_times(COMPILE_CASES[:1] if quick else COMPILE_CASES)))
        return 0
    print(table(measure(QUICK_SIZES if quick else SIZES)))
    print("\nWhole runs (binary tree, 20 s, the Jacobian batched; fastest of 3):\n")
    print(run_table(runs((12,) if quick else RUN_SIZES)))
    print(f"\nkernel='auto': compiled (at most {AUTO_MAX_LINES} traced lines) or scalar "
          f"right-hand side for N <= {SCALAR_MAX_ROBOTS}, the scalar Jacobian for "
          f"N <= {SCALAR_JAC_MAX_ROBOTS}, numpy beyond; every call at a fresh state "
          f"({STATES} states cycled)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
