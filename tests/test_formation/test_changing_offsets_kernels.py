"""Offsets that change (docs/departures.md §21) in the float kernels: ``kernel="scalar"`` and
``"compiled"`` take q_i(t) and q_dot_i(t) as a time signal (formation.engines.layout, "Time
signals") and give what the numpy kernel gives.

The scenario has all three at once: r2's offset turns (expressions in t), r3's is
reshaped over [2, 6] s, and two obstacles move (test_moving_kernels' world).

- dx/dt and the fault codes at a state with several robots, headings, zetas and estimates
  away from their starts, gains != 1; against the same scenario with every offset frozen
  at q_i(t) (numbers): only the rows of the robots whose offset moves change, by q_dot;
- the Jacobian of each kernel against central finite differences of the numpy rhs;
- whole runs: sampled at 50 Hz, with and without a delay (CBF off, so the float kernels
  run), to 1e-12; continuous to 1e-10;
- one compiled kernel for scenarios that differ only in the offset expressions and the
  reshapes (times, durations, targets), continuous and sampled;
- constant offsets: no time signal, the kernels of before.
"""

import copy

import numpy as np
import pytest

from formation.engines.compiled import available as compiled_available
from formation.engines.sampled import build_sampled
from formation.simulate import simulate

from test_closed_loop_math import TIGHT
from test_moving_kernels import (_fused, _rows, _scenario, _state,
                                 jacobian_and_central_differences, moving_doc)

FLOAT_KERNELS = ["scalar", pytest.param("compiled", marks=pytest.mark.skipif(
    not compiled_available(), reason="numba is not installed"))]

#: r2 goes round a circle of 0.6 m about its old slot (3, -5) at 0.24 m/s.
TURN = ["3 + 0.6*cos(0.4*t)", "-5 + 0.6*sin(0.4*t)"]
#: r3's offset goes from (2, -1) to (1.5, -1.4) over [2, 6] s.
RESHAPE = [{"t": 2.0, "duration": 4.0, "offsets": {"r3": [1.5, -1.4]}}]
T_STATE = 3.0  # inside the reshape (s = 1/4): q_dot_3 != 0; c_0 = (4.47, 6.7), c_1 = (1.75, 2.5)


def changing_doc(turn=TURN, reshape=RESHAPE, control=None):
    """test_moving_kernels' three robots among two moving obstacles, r2 turning, r3 reshaped."""
    doc = moving_doc(control=control)
    doc["robots"][1]["offset"] = list(turn)
    doc["reshape"] = copy.deepcopy(reshape)
    return doc


@pytest.fixture(scope="module")
def scenario():
    return _scenario(changing_doc())


@pytest.fixture(scope="module")
def engines(scenario):
    return {k: _fused(scenario, k) for k in ("numpy", "scalar")
            + (("compiled",) if compiled_available() else ())}


def q_here(t):
    """q_i(t), q_dot_i(t) of r1, r2, r3 at a float t, written here from the numbers above."""
    s = min(max((t - 2.0) / 4.0, 0.0), 1.0)
    sig, dsig = 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 * (1 - s)**2 / 4.0
    return {"r1": ((2.0, 3.0), (0.0, 0.0)),
            "r2": ((3 + 0.6 * np.cos(0.4 * t), -5 + 0.6 * np.sin(0.4 * t)),
                   (-0.24 * np.sin(0.4 * t), 0.24 * np.cos(0.4 * t))),
            "r3": ((2.0 - 0.5 * sig, -1.0 - 0.4 * sig), (-0.5 * dsig, -0.4 * dsig))}


# ---------------------------------------------------------------- one state

def test_the_kernels_take_the_offsets_as_a_time_signal(engines):
    """The float kernels run (no refusal, "auto" by the usual rules), and the offsets' signal
    hands them q_i(t), q_dot_i(t) of every robot, as written here."""
    for kernel, fz in engines.items():
        assert fz.kernel == kernel
    sc = engines["numpy"].formation.scenario
    assert _fused(sc, "auto").kernel in ("compiled", "scalar")  # compiled if short enough
    lay = engines["numpy"].layout
    assert [s.name for s in lay.time_signals] == ["obstacles", "offsets"]
    (off,) = [s for s in lay.time_signals if s.name == "offsets"]
    assert off.size == 4 * lay.n
    mine = q_here(T_STATE)
    want = [v for r in lay.names for pair in mine[r] for v in pair]
    np.testing.assert_allclose(off.values(T_STATE), want, rtol=1e-14, atol=1e-15)
    assert abs(mine["r3"][1][0]) > 0.05 and abs(mine["r2"][1][0]) > 0.05  # both move at T_STATE


@pytest.mark.parametrize("kernel", FLOAT_KERNELS)
def test_rhs_and_fault_codes_equal_numpy(engines, kernel):
    fz, fv = engines[kernel], engines["numpy"]
    for t in (T_STATE, T_STATE + 0.37, 7.5):  # during the reshape, and after it
        x = _state(fv, t)
        f = fv.rhs(t, x)
        np.testing.assert_allclose(fz.rhs(t, x), f, rtol=1e-12, atol=1e-12 * np.abs(f).max())
        (cz, dz), (cv, dv) = fz.fault_codes([t], x[:, None]), fv.fault_codes([t], x[:, None])
        np.testing.assert_array_equal(cz, cv)
        np.testing.assert_allclose(dz, dv, rtol=1e-12)
        assert not np.any(cv)


@pytest.mark.parametrize("kernel", ["numpy"] + FLOAT_KERNELS)
def test_only_q_dot_separates_changing_offsets_from_the_same_offsets_frozen(engines, kernel):
    """The scenario with every offset frozen at q_i(t) (numbers, from q_here) gives the same
    dx/dt except in the rows of r2 and r3, whose q_dot is not 0: the kernel reads q at t
    (else r1's rows, through its neighbours' m, would differ too), and q_dot changes exactly
    the rows of the robots it belongs to."""
    fz = engines[kernel]
    doc = changing_doc(reshape=[])
    mine = q_here(T_STATE)
    for spec in doc["robots"]:
        spec["offset"] = [float(v) for v in mine[spec["name"]][0]]
    frozen = _fused(_scenario(doc, source="frozen"), kernel)
    assert frozen.layout.offsets is None and frozen.kernel == kernel
    x = _state(fz)
    f, g = fz.rhs(T_STATE, x), frozen.rhs(T_STATE, x)
    lay = fz.layout
    for k, moved in ((0, False), (1, True), (2, True)):
        rows = _rows(lay, k)
        if moved:
            assert np.abs(f[rows] - g[rows]).max() > 1e-2
        else:
            np.testing.assert_allclose(f[rows], g[rows], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kernel", ["numpy"] + FLOAT_KERNELS)
def test_jacobian_equals_central_differences_of_the_numpy_rhs(engines, kernel):
    fz, fv = engines[kernel], engines["numpy"]
    t = T_STATE
    x = _state(fv)
    J, fd = jacobian_and_central_differences(fz, fv, t, x)
    assert np.abs(fd).max() > 1.0 and np.count_nonzero(J) > 3 * x.size
    assert not (J[~fz.jac_sparsity.toarray().astype(bool)]).any()


# ---------------------------------------------------------------- whole runs

@pytest.mark.parametrize("control", [
    # plain (15) at 50 Hz lets r3's estimates run off with these offsets (about 5 s, both
    # kernels alike): normalized adaptation keeps the run whole
    {"rate": 50.0, "adaptation": "normalized"},
    {"rate": 50.0, "delay_samples": 1, "adaptation": "normalized"}])
@pytest.mark.parametrize("kernel", FLOAT_KERNELS)
def test_sampled_runs_equal_numpy(kernel, control):
    sc = _scenario(changing_doc(control=control))
    runs = {k: build_sampled(scenario=sc, kernel=k) for k in ("numpy", kernel)}
    assert runs[kernel].kernel == kernel and runs[kernel].floats
    (Xv, Yv, fv), (Xk, Yk, fk) = (runs[k].run(450) for k in ("numpy", kernel))
    assert fv is None and fk is None and Xk.shape == Xv.shape
    np.testing.assert_allclose(Xk, Xv, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Yk, Yv, rtol=1e-12, atol=1e-12 * np.abs(Yv).max())
    # the formation did turn and reshape: m_i carries q_i(t) (m = s_bar + q - E)
    out = runs["numpy"].output_labels
    k = 150  # t = 3 s
    for r in ("r2", "r3"):
        q = q_here(k * 0.02)[r][0]
        m = [Yv[out.index(f"{r}_m_{a}"), k] for a in "xy"]
        s = [Yv[out.index(f"{r}_s{a}"), k] - Yv[out.index(f"{r}_E{a}"), k] for a in "xy"]
        np.testing.assert_allclose(m, np.add(s, q), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kernel", FLOAT_KERNELS)
def test_continuous_runs_equal_numpy(scenario, kernel):
    """0-9 s at rtol 1e-10: the float kernels' trajectory is the numpy kernel's to the
    solver's own accuracy (their right-hand sides differ in the last bits, so the solver's
    steps may too)."""
    runs = {k: simulate(_fused(scenario, k), 9.0, raise_on_fault=False, **TIGHT)
            for k in ("numpy", kernel)}
    assert all(r.complete for r in runs.values())
    Xv, Xk = (np.asarray(runs[k].response.states) for k in ("numpy", kernel))
    np.testing.assert_allclose(Xk, Xv, rtol=1e-10, atol=1e-10)
    # the run goes through a moving field: r3's E is well away from 0
    res = runs["numpy"]
    assert np.hypot(res.signal("r3_Ex"), res.signal("r3_Ey")).max() > 0.1


# ---------------------------------------------------------------- one compiled kernel

@pytest.mark.skipif(not compiled_available(), reason="numba is not installed")
def test_scenarios_that_differ_only_in_the_offsets_share_one_kernel():
    """Other offset expressions and another reshape (time, duration, target) are other time
    inputs, not another trace: the same compiled function, continuous and sampled; each
    scenario its own numbers."""
    other = dict(turn=["3 - 0.9*sin(0.7*t)", "-5.2 + 0.1*t"],
                 reshape=[{"t": 0.5, "duration": 2.5, "offsets": {"r3": [2.6, -0.2]}}])
    a, b = _scenario(changing_doc()), _scenario(changing_doc(**other), source="other")
    fa, fb = _fused(a, "compiled"), _fused(b, "compiled")
    assert fa.compiled_kernel.source == fb.compiled_kernel.source
    assert fa.compiled_kernel.fn is fb.compiled_kernel.fn
    x = _state(fa)
    ra, rb = fa.rhs(T_STATE, x), fb.rhs(T_STATE, x)
    assert np.abs(ra - rb).max() > 1e-2
    for sc, fz in ((a, fa), (b, fb)):
        f = _fused(sc, "numpy").rhs(T_STATE, x)
        np.testing.assert_allclose(fz.rhs(T_STATE, x), f, rtol=1e-12,
                                   atol=1e-12 * np.abs(f).max())
    rate = {"rate": 50.0, "adaptation": "normalized"}
    sa, sb = (build_sampled(scenario=_scenario(changing_doc(control=rate, **kw)),
                            kernel="compiled") for kw in ({}, other))
    assert sa.sample_kernel.source == sb.sample_kernel.source
    assert sa.sample_kernel.fn is sb.sample_kernel.fn
    Xa, Xb = sa.run(100)[0], sb.run(100)[0]
    assert not np.allclose(Xa, Xb)
    np.testing.assert_allclose(
        Xb, build_sampled(scenario=sb.formation.scenario, kernel="numpy").run(100)[0],
        rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- constant offsets

def test_constant_offsets_have_no_time_signal_and_the_kernels_of_before():
    """Without a changing offset nothing of this runs: no "offsets" time signal (still
    obstacles: no time signal at all), the robots' offset_rate None, the float kernel's
    time inputs the reference itself."""
    doc = changing_doc(turn=[3.0, -5.0], reshape=[])
    still = copy.deepcopy(doc)
    for o, c in zip(still["obstacles"], ([4.3, 6.2], [1.0, 2.5])):
        o["center"] = c
    for d, names in ((doc, ["obstacles"]), (still, [])):
        fz = _fused(_scenario(d, source="constant"), "auto")
        assert fz.kernel in ("compiled", "scalar") and fz.layout.offsets is None
        assert [s.name for s in fz.layout.time_signals] == names
        assert all(r.offset_rate is None for r in fz.layout.robots)
    assert fz.time_inputs(1.5) is fz.reference(1.5)


# ---------------------------------------------------------------- Offsets per call

class _Counted:
    """An expression in t (the interface Offsets reads) that counts its evaluations."""

    def __init__(self, text, calls):
        from blocks.expressions import parse_expression

        self.text, self._f, self.calls = text, parse_expression(text), calls

    def d1(self, t):
        return self._f.d1(t)

    def jet(self, t):
        self.calls.append(self.text)
        return self._f.jet(t)


def test_offsets_evaluate_each_expression_once_per_time():
    """A text shared by several coordinates is one jet per call; a float t asked again is
    kept (read-only), at many times each expression is evaluated once on the array; the
    numbers are those of each expression evaluated alone."""
    from blocks.offsets import Offsets

    calls = []
    a, a2, b = (_Counted(s, calls) for s in ("0.5*cos(0.3*t)", "0.5*cos(0.3*t)", "2 - 0.1*t"))
    offs = Offsets([(a, 1.0), (a2, b), (3.0, -2.0)], reshapes=[(2, 1.0, 2.0, (2.0, -1.0))])
    t = 1.7
    got = offs.at(t)
    assert sorted(calls) == ["0.5*cos(0.3*t)", "2 - 0.1*t"]
    va, da, _ = a.jet(t)
    vb, db, _ = b.jet(t)
    s = (t - 1.0) / 2.0
    sig, dsig = 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 * (1 - s)**2 / 2.0
    want = ([va, va, 3.0 - sig], [1.0, vb, -2.0 + sig], [da, da, -dsig], [0.0, db, dsig])
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-15, atol=1e-15)
    calls.clear()
    again = offs.at(t)
    assert calls == [] and all(x is y for x, y in zip(again, got))
    assert not any(x.flags.writeable for x in got)
    times = np.array([0.2, 1.7, 2.9])
    many = offs.at(times)
    assert sorted(calls) == ["0.5*cos(0.3*t)", "2 - 0.1*t"]
    for k, tk in enumerate(times.tolist()):
        for col, one in zip(many, Offsets([(a, 1.0), (a2, b), (3.0, -2.0)],
                                          reshapes=[(2, 1.0, 2.0, (2.0, -1.0))]).at(tk)):
            np.testing.assert_allclose(col[:, k], one, rtol=1e-14, atol=1e-15)


@pytest.mark.skipif(not compiled_available(), reason="numba is not installed")
def test_runs_of_one_kernel_run_together_each_with_its_own_offsets():
    """formation.engines.sampled.run_many runs loops of one compiled kernel in one compiled
    loop, with one table of time inputs per group: loops whose offsets differ (expressions,
    reshape times) have other time inputs, so each gets its own numbers, those of its own
    sample-by-sample run."""
    from formation.engines.sampled import run_many

    rate = {"rate": 50.0, "adaptation": "normalized"}
    docs = [changing_doc(control=rate),
            changing_doc(control=rate, reshape=[{"t": 0.5, "duration": 2.5,
                                                 "offsets": {"r3": [1.5, -1.4]}}]),
            changing_doc(control=rate, turn=["3 - 0.9*sin(0.7*t)", "-5.2 + 0.1*t"])]
    loops = [build_sampled(scenario=_scenario(d, source=f"run {k}"), kernel="compiled")
             for k, d in enumerate(docs)]
    assert len({lp.sample_kernel.fn for lp in loops}) == 1  # one compiled kernel
    together = run_many(loops, 150)
    alone = [build_sampled(scenario=lp.formation.scenario, kernel="numpy").run(150)
             for lp in loops]
    for (X, Y, f), (Xa, Ya, fa) in zip(together, alone):
        assert f is None and fa is None
        np.testing.assert_allclose(X, Xa, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Y, Ya, rtol=1e-12, atol=1e-12 * np.abs(Ya).max())
    assert not np.allclose(together[0][0], together[1][0])
    assert not np.allclose(together[0][0], together[2][0])


@pytest.mark.skipif(not compiled_available(), reason="numba is not installed")
def test_offsets_are_not_structure():
    """formation.engines.compiled.layout_structure (the key of the kernels kept for a sweep)
    is the same for layouts that differ only in their offsets, before and after they are
    evaluated, and differs from constant offsets (no time signal)."""
    from formation.engines.compiled import layout_structure

    a = _fused(_scenario(changing_doc()), "numpy").layout
    b = _fused(_scenario(changing_doc(turn=["3 - 0.9*sin(0.7*t)", "-5.2 + 0.1*t"],
                                      reshape=[]), source="b"), "numpy").layout
    c = _fused(_scenario(changing_doc(turn=[3.0, -5.0], reshape=[]), source="c"), "numpy").layout
    key = layout_structure(a)
    a.time_values(1.25)  # evaluated: Offsets keeps q(1.25)
    assert layout_structure(a) == key == layout_structure(b) != layout_structure(c)
