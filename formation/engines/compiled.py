"""The fused engine's compiled kernel: the engines' own float code, traced once and compiled.

``kernel="compiled"`` evaluates the closed loop with the same composition of
:mod:`blocks` functions as ``kernel="scalar"`` (robot by robot), recorded
once with :data:`blocks.trace.TRACE` into a straight-line function and
compiled by numba (:func:`blocks.trace.compile_kernel`). No formula is
written here: a kernel is what :class:`formation.engines.scalar.ScalarKernel`
(continuous time) or :func:`formation.engines.sample_step.sample_floats` (one
sample, §14) records when it runs on a copy of the formation's
:class:`formation.engines.layout.FormationLayout` whose numbers are traced
values (:func:`traced_layout`).

Only the structure is traced: the number of robots, which are pinned, the
graph's edges, the number of obstacles, whether they move, and the options
(wheel limits, adaptation, heading). Gains, offsets, wheel geometry,
amplitudes, obstacle positions and radii, edge weights and the period are
inputs of the kernel. Scenarios that differ only in those numbers (a sweep
over gains, starts or obstacle positions) share one compiled kernel, and
numba's cache keeps it across processes (the user's kernel folder,
:func:`blocks.trace.kernel_cache`).

What varies in time enters each call with the reference: the kernels' *time
inputs* u(t) are the reference's 12 signals followed by the layout's time
signals (:mod:`formation.engines.layout`, "Time signals": the moving
obstacles' centres c_k(t) and velocities c_dot_k(t), and the offsets q_i(t)
and rates q_dot_i(t) where they change, evaluated outside the kernel by the
jets of the scenario's expressions and the reshapes' quintic). The traced
code reads them as inputs and the drift of §18 and §21 is
:func:`blocks.obstacle_field.field_drift` and :func:`blocks.controller.known_rate`
traced, so scenarios that differ only in the centre or offset expressions, or
in the reshapes' times and targets, share one kernel too. A new time signal
joins as a :class:`~formation.engines.layout.TimeSignal` of the layout; the
kernels here need no change (their time inputs grow by its size).

- :class:`ContinuousKernel`: dx/dt, the fault codes and det(I - J_E) in one
  call, and the forward-difference Jacobian of
  :meth:`ScalarKernel.jac <formation.engines.scalar.ScalarKernel.jac>` (the
  same columns, and the steps of :func:`formation.engines.jacobian.forward_step`,
  traced) in another.
- :class:`SampleKernel`: one sample of a sampled loop: from the true state,
  the sample's noise, the reference and the neighbours' messages to the held
  signals, the state one period later and the messages sent.

Examples
--------
>>> from formation.engines.fused import build_fused
>>> fs, fc = build_fused(kernel="scalar"), build_fused(kernel="compiled")
>>> bool(np.allclose(fc.rhs(1.0, fc.x0), fs.rhs(1.0, fs.x0), rtol=1e-12, atol=1e-14))
True
>>> from graphs.scenario import default_scenario, parse_scenario
>>> from formation.engines.sampled import build_sampled
>>> doc = default_scenario().to_document()
>>> doc["control"] = {"rate": 50.0}
>>> sc = parse_scenario(doc, source="50 Hz")
>>> (X, Y, _), (Xc, Yc, _) = (build_sampled(scenario=sc, kernel=k).run(500)
...                           for k in ("scalar", "compiled"))
>>> bool(np.allclose(Xc, X, rtol=1e-12, atol=1e-12) and np.allclose(Yc, Y, rtol=1e-9, atol=1e-9))
True
"""

import collections
import dataclasses
import threading
import types
import warnings
from collections.abc import Mapping

import numpy as np

from blocks.controller import ControllerGains, FaultCode
from blocks.network import held, radio_edges
from blocks.trace import KERNEL_SIGNATURE, TRACE, Tape, Var, compile_kernel, numba_available

from .jacobian import forward_step
from .layout import REFERENCE_SIZE, ObstaclesAt, TimeSignal
from .sample_step import SAMPLE_SIGNALS, advance_floats, sample_floats
from .scalar import ScalarKernel

__all__ = ["ContinuousKernel", "SampleKernel", "available", "KernelTooLarge", "AUTO_MAX_LINES",
           "CompileWarning", "compiled_or_none", "traced_layout", "layout_structure",
           "sample_kernel", "continuous_kernel", "forget_kernels", "KERNELS_KEPT"]

#: ``kernel="auto"`` compiles a traced kernel only up to this many lines. numba's
#: compile time grows faster than the code (docs/speed.md, ``benchmarks/crossover.py
#: --compile``: 2.5 s for the paper's 813 lines, 11.8 s for 2,181 with 4 robots among 4
#: obstacles, 9.6 s for 2,673 with 10 robots; 10 robots among 20 obstacles did not finish
#: in 10 minutes). Longer kernels are compiled only when asked for (``kernel="compiled"``).
AUTO_MAX_LINES = 1200


class KernelTooLarge(Exception):
    """A traced kernel is longer than the limit it was built with (``max_lines``)."""


#: The float fields of :class:`blocks.controller.ControllerGains` that are kernel
#: inputs; the others (pinned, limited, normalized, known_a) are structure.
_STRUCTURE = ("pinned", "limited", "normalized", "known_a")


def available():
    """Whether ``kernel="compiled"`` can be used (numba imports)."""
    return numba_available()


class _Params:
    """The numbers of a formation as kernel inputs, from entry ``start`` of the input array."""

    def __init__(self, tape, start):
        self.tape, self.start, self.values = tape, start, []

    def var(self, value):
        self.values.append(float(value))
        return self.tape.input(self.start + len(self.values) - 1)

    def gains(self, g):
        out = object.__new__(ControllerGains)
        for name in ControllerGains.__slots__:
            v = getattr(g, name)
            setattr(out, name, v if name in _STRUCTURE else self.var(v))
        return out

    def obstacles(self, obstacles):
        return ObstaclesAt(tuple(tuple(self.var(v) for v in row) for row in obstacles.rows))

    def rows(self, rows):
        return tuple(tuple((j, self.var(w)) for j, w in row) for row in rows)


def traced_layout(layout, par):
    """``layout`` with its float forms' numbers as kernel inputs (``par.var``, a
    :class:`_Params`): each robot's amplitudes and gains, the obstacles, the entries of
    L + U. The structure (indices, pinned, limits, the graph's pattern) stays."""
    robots = tuple(dataclasses.replace(r, omega1=par.var(r.omega1), omega2=par.var(r.omega2),
                                       gains=par.gains(r.gains)) for r in layout.robots)
    return dataclasses.replace(layout, robots=robots, obstacles=par.obstacles(layout.obstacles),
                               lu_rows=par.rows(layout.lu_rows))


#: The fields of a :class:`formation.engines.layout.FormationLayout` that hold the array
#: kernels' copies of its numbers (and the initial state): the float kernels, so the traced
#: ones, read ``robots``, ``lu_rows`` and ``obstacles`` instead, which are traced, and the
#: time signals' values (``moving``'s paths, ``offsets``' q_i(t)) as inputs per call.
_ARRAY_FORMS = ("x0", "initial", "gains", "omega1", "omega2", "LU", "edges", "moving", "offsets")


def _skeleton(v):
    """``v`` as a hashable value in which every traced number is the same mark: what a traced
    kernel's code is made of. Any number left (not an input) is kept: it is in the code."""
    if isinstance(v, Var):
        return "<input>"
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if isinstance(v, float):
        return ("float", v.hex())
    if isinstance(v, np.ndarray):
        return ("array", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, (tuple, list)):
        return tuple(_skeleton(x) for x in v)
    if isinstance(v, Mapping):
        return ("map", tuple((k, _skeleton(x)) for k, x in v.items()))
    if isinstance(v, TimeSignal):  # its values are computed outside the kernels, per call
        return ("TimeSignal", v.name, v.size, _skeleton(v.place))
    if isinstance(v, types.FunctionType):  # the code, and what it closes over
        return ("function", v.__module__, v.__qualname__,
                tuple(_skeleton(c.cell_contents) for c in v.__closure__ or ()))
    if dataclasses.is_dataclass(v):
        return (type(v).__qualname__,
                tuple((f.name, _skeleton(getattr(v, f.name))) for f in dataclasses.fields(v)))
    slots = getattr(type(v), "__slots__", None)
    if slots:
        return (type(v).__qualname__, tuple((a, _skeleton(getattr(v, a))) for a in slots))
    if hasattr(v, "__dict__"):
        return (type(v).__qualname__, _skeleton(vars(v)))
    return ("object", id(v))  # nothing known of it: a structure of its own


def layout_structure(layout):
    """What a kernel traced from ``layout`` is made of besides its inputs: a hashable key.

    Layouts with the same key trace to the same code (the same robots, states,
    graph pattern, obstacle count and options); they differ only in the numbers
    :func:`traced_layout` makes inputs. Everything else of the layout is in
    the key (a number that is not an input is code), except the array
    kernels' copies of the numbers, which the float kernels do not read.

    Examples
    --------
    >>> from graphs.builder import prepare
    >>> from graphs.scenario import default_scenario
    >>> from formation.engines.layout import formation_layout
    >>> sc = default_scenario()
    >>> a = formation_layout(*prepare(scenario=sc))
    >>> b = formation_layout(*prepare(scenario=sc.replace(k1=3.0)))
    >>> c = formation_layout(*prepare(scenario=sc.without_obstacles()))
    >>> layout_structure(a) == layout_structure(b), layout_structure(a) == layout_structure(c)
    (True, False)
    """
    return _structure(traced_layout(layout, _Params(Tape(), 0)))


def _structure(traced):
    return tuple((f.name, _skeleton(getattr(traced, f.name))) for f in dataclasses.fields(traced)
                 if f.name not in _ARRAY_FORMS)


# ---------------------------------------------------------------------- continuous time

_JAC = '''def {name}(i, o, f0, cols, ns, J):
    {rhs}(i, f0)
    s = np.empty(1)
    q = np.empty(2)
    for k in range(cols.shape[0]):
        c = cols[k]
        xc = i[c]
        s[0] = xc
        {step}(s, q)
        h = q[1]
        i[c] = q[0]
        {rhs}(i, o)
        i[c] = xc
        for r in range(ns):
            J[k, r] = (o[r] - f0[r]) / h
'''


def _step_source(name):
    """:func:`formation.engines.jacobian.forward_step` traced: ``o = (x + h, step)`` of
    ``i[0]``."""
    tape = Tape()
    tape.output(forward_step(tape.input(0), TRACE))
    return tape.source(name)
_JAC_SIGNATURE = "void(float64[::1], float64[::1], float64[::1], intp[::1], intp, float64[:, ::1])"


class ContinuousKernel:
    """:class:`formation.engines.scalar.ScalarKernel` compiled.

    Inputs: the state, the time inputs (the 12 reference signals, then the
    time signals' values), then the formation's numbers. Outputs: dx/dt, each robot's fault code, each robot's
    det(I - J_E) (0 after a non-finite value), as
    :meth:`ScalarKernel.rhs <formation.engines.scalar.ScalarKernel.rhs>` and
    :meth:`ScalarKernel.fault_codes <formation.engines.scalar.ScalarKernel.fault_codes>`
    give them.
    """

    def __init__(self, scalar, max_lines=None):
        ns, n = scalar.nstates, scalar.n
        nu = REFERENCE_SIZE + scalar.layout.time_size  # the time inputs
        tape = Tape()
        x = tape.inputs(0, ns)
        u = tuple(tape.inputs(ns, nu))
        par = _Params(tape, ns + nu)
        view = ScalarKernel(traced_layout(scalar.layout, par), xp=TRACE)
        tape.output(view.rhs(u, x))
        codes, dets = view.fault_codes(u, x)
        tape.output(codes)
        tape.output(dets)
        self.n, self.nstates = n, ns
        self.source = tape.source("rhs_kernel")
        _check_size(self.source, max_lines)
        fns = compile_kernel([
            (self.source, "rhs_kernel", KERNEL_SIGNATURE),
            (_step_source("step_kernel"), "step_kernel", KERNEL_SIGNATURE),
            (_JAC.format(name="jac_kernel", rhs="rhs_kernel", step="step_kernel"), "jac_kernel",
             _JAC_SIGNATURE)])  # the same list as self._sources below
        self._rhs, self._jac = fns["rhs_kernel"], fns["jac_kernel"]
        #: The compiled right-hand side (a numba dispatcher): one object per traced structure.
        self.fn = self._rhs
        self._nu = nu
        self._inp = np.empty(ns + nu + len(par.values))
        self._inp[ns + nu:] = par.values
        self._out = np.empty(ns + 2 * n)
        self._f0 = np.empty(ns + 2 * n)
        self._cols = scalar.jacobian_columns
        self._J = np.empty((len(self._cols), ns))
        self._scalar = scalar
        self._ref = None
        #: What the code is made of (:func:`layout_structure`).
        self.structure = _structure(view.layout)
        self._sources = [(self.source, "rhs_kernel", KERNEL_SIGNATURE),
                         (_step_source("step_kernel"), "step_kernel", KERNEL_SIGNATURE),
                         (_JAC.format(name="jac_kernel", rhs="rhs_kernel", step="step_kernel"),
                          "jac_kernel", _JAC_SIGNATURE)]
        self.lines = self.source.count("\n")

    def with_numbers(self, scalar, values, max_lines=None):
        """This kernel's code for ``scalar`` (a ScalarKernel of a layout of its structure,
        :func:`layout_structure`) with that layout's numbers ``values`` (in
        :func:`traced_layout`'s order), nothing traced; the compiled functions are
        :func:`blocks.trace.compile_kernel`'s (kept in memory: a lookup). None if there
        are not as many numbers as this kernel takes."""
        if len(values) != len(self._inp) - self.nstates - self._nu:
            return None
        if max_lines is not None and self.lines > max_lines:
            raise KernelTooLarge(f"the traced kernel has {self.lines} lines, more than "
                                 f"{max_lines}")
        other = object.__new__(ContinuousKernel)
        other.__dict__.update(self.__dict__)
        fns = compile_kernel(self._sources)
        other._rhs, other._jac = fns["rhs_kernel"], fns["jac_kernel"]
        other._inp = self._inp.copy()
        other._inp[self.nstates + self._nu:] = values
        other._out, other._f0 = np.empty_like(self._out), np.empty_like(self._f0)
        other._cols = scalar.jacobian_columns
        other._J = np.empty((len(other._cols), self.nstates))
        other._scalar, other._ref = scalar, None
        return other

    def _load(self, u, x):
        ns = self.nstates
        inp = self._inp
        inp[:ns] = x
        if u is not self._ref:  # the solver asks at one t several times
            inp[ns:ns + self._nu] = u
            self._ref = u
        return inp

    def rhs(self, u, x):
        """dx/dt at the finite state ``x`` (a new array); ``u`` the time inputs."""
        out = self._out
        self._rhs(self._load(u, x), out)
        return out[:self.nstates].copy()

    def fault_codes(self, u, x):
        """``(codes, det_IJ)`` at the finite state ``x``, as two lists over robots."""
        out = self._out
        self._rhs(self._load(u, x), out)
        ns, n = self.nstates, self.n
        return out[ns:ns + n].tolist(), out[ns + n:].tolist()

    def jac(self, u, x, dense=True):
        """The forward-difference Jacobian of :meth:`ScalarKernel.jac
        <formation.engines.scalar.ScalarKernel.jac>` (the same columns and steps), or
        None if x or an entry is not finite."""
        x = np.asarray(x, dtype=float)
        if not np.isfinite(x).all():
            return None
        J = self._J
        self._jac(self._load(u, x), self._out, self._f0, self._cols, self.nstates, J)
        return self._scalar.on_pattern(J, dense)


# ---------------------------------------------------------------------- sampled


class SampleKernel:
    """One sample of :class:`formation.engines.sampled.SampledFormation`, compiled:
    :func:`formation.engines.sample_step.sample_floats` and
    :func:`~formation.engines.sample_step.advance_floats` of ``layout`` with period
    ``period``, traced.

    Inputs: the state, each robot's noise (x, y, theta), the time inputs (the
    12 reference signals, then the time signals' values), the messages heard (m_x, then m_y, per robot), a flag (1:
    hear this sample's own messages, as without delay and at sample 0), with
    ``radio`` each edge's last received m (x for every edge, then y) and its
    delivery flag (1: delivered; :class:`formation.engines.sample_step.RadioLink`),
    then the formation's numbers. Outputs: the signals (robot by robot,
    ``SAMPLE_SIGNALS`` each), the state one period later, the messages
    sent (m_x, then m_y) and with ``radio`` what each edge received (x, then
    y). The radio's losses are inputs: a sweep over ``network.loss`` runs
    the same kernel.
    """

    def __init__(self, layout, period, max_lines=None, radio=False):
        n, ns = layout.n, layout.nstates
        tape = Tape()
        x = tape.inputs(0, ns)
        nk = [tape.inputs(ns + 3 * i, 3) for i in range(n)]
        base = ns + 3 * n
        nu = REFERENCE_SIZE + layout.time_size  # the time inputs
        u = tuple(tape.inputs(base, nu))
        hx, hy = tape.inputs(base + nu, n), tape.inputs(base + nu + n, n)
        own = tape.input(base + nu + 2 * n) > 0.5
        E = len(radio_edges(layout.lu_rows)[0]) if radio else 0
        at = base + nu + 1 + 2 * n
        last = (tape.inputs(at, E), tape.inputs(at + E, E)) if radio else None
        ok = [f > 0.5 for f in tape.inputs(at + 2 * E, E)] if radio else None
        par = _Params(tape, at + 3 * E)
        traced = traced_layout(layout, par)
        #: What the code is made of (:func:`layout_structure`), with the radio's edges.
        self.structure = (_structure(traced), radio, E)
        link = _OwnOrHeard(hx, hy, own, last, ok)
        out = sample_floats(traced, 0, x, nk, u, link, xp=TRACE)
        x_next = advance_floats(traced, x, out, par.var(period), xp=TRACE)
        for o in out:
            tape.output(o)
        tape.output(x_next)
        tape.output(link.sent[0])
        tape.output(link.sent[1])
        if radio:
            tape.output(link.received[0])
            tape.output(link.received[1])
        self.n, self.nstates, self.nsig = n, ns, len(SAMPLE_SIGNALS)
        self.source = tape.source("sample_kernel")
        self.lines = _check_size(self.source, max_lines)
        self.fn = compile_kernel([(self.source, "sample_kernel", KERNEL_SIGNATURE)])[
            "sample_kernel"]
        self.inp = np.empty(at + 3 * E + len(par.values))
        self.inp[at + 3 * E:] = par.values
        self.out = np.empty(len(tape.outputs))
        self._ref_at, self._heard_at, self._flag = base, base + nu, base + nu + 2 * n
        self._radio_at, self.n_edges = at, E
        self._loop = None

    def for_layout(self, layout, period, max_lines=None):
        """This kernel's code with the numbers of another ``layout`` and ``period``: a new
        kernel sharing the compiled function, or None where the structures differ
        (:func:`layout_structure`); nothing is traced, and the compiled function is
        :func:`blocks.trace.compile_kernel`'s (kept in memory: a lookup).

        Raises :class:`KernelTooLarge` as building one would, for ``max_lines``.
        """
        par = _Params(Tape(), self._radio_at + 3 * self.n_edges)
        traced = traced_layout(layout, par)
        if (_structure(traced), *self.structure[1:]) != self.structure:
            return None
        return self.with_numbers(par.values, period, max_lines)

    def with_numbers(self, values, period, max_lines=None):
        """A kernel of this code with the numbers ``values`` of a layout of its structure (in
        :func:`traced_layout`'s order) and ``period``, nothing traced (:meth:`for_layout`
        checks the structure)."""
        if max_lines is not None and self.lines > max_lines:
            raise KernelTooLarge(f"the traced kernel has {self.lines} lines, more than "
                                 f"{max_lines}")
        start = self._radio_at + 3 * self.n_edges
        if len(values) + 1 != len(self.inp) - start:
            raise ValueError(f"{len(values)} numbers and a period for a kernel of "
                             f"{len(self.inp) - start}")
        other = object.__new__(SampleKernel)
        other.__dict__.update(self.__dict__)
        # the compiled function as compile_kernel has it (its cache: a lookup, no compiling)
        other.fn = compile_kernel([(self.source, "sample_kernel", KERNEL_SIGNATURE)])[
            "sample_kernel"]
        other.inp = self.inp.copy()
        other.inp[start:-1] = values
        other.inp[-1] = period  # the last input (advance_floats' T)
        other.out = np.empty_like(self.out)
        return other

    def loop(self):
        """The compiled loop over runs and samples (:meth:`run_many`), compiled on first use."""
        if self._loop is None:
            n, ns, nsig = self.n, self.nstates, self.nsig
            src = _LOOP.format(
                nout=self.out.size, ns=ns, nn=3 * n, ref=self._ref_at, flag=self._flag,
                nu=self._heard_at - self._ref_at,
                n2=2 * n, heard=self._heard_at, nsig=n * nsig, sent=n * nsig + ns, n=n,
                per=nsig, fault=_FAULT, ok=float(FaultCode.OK), x=n * nsig)
            self._loop = compile_kernel([(self.source, "sample_kernel", KERNEL_SIGNATURE),
                                         (src, "sample_loop", _LOOP_SIGNATURE)])["sample_loop"]
        return self._loop

    def run_many(self, inputs, x0, noise, refs, delay, stop_on_fault=True):
        """Runs of this kernel's code, sample by sample, in one compiled loop.

        What :meth:`formation.engines.sampled.SampledFormation.run` computes
        sample by sample in Python (without a radio), for R runs at once that
        differ in their numbers, start and noise.

        Parameters
        ----------
        inputs : array (R, len(inp))
            Each run's input array: :attr:`inp` of its own kernel (:meth:`for_layout`).
        x0 : array (R, nstates)
        noise : array (R, K, 3 n)
            Each run's pose noise at samples 0..K-1.
        refs : array (K, len(u))
            The time inputs u at samples 0..K-1 (the reference's 12 signals, then the
            time signals' values; the same for every run).
        delay : int
            Samples of delay of the neighbours' messages (:class:`formation.engines.sampled.Link`).
        stop_on_fault : bool

        Returns
        -------
        X : array (R, nstates, K + 1)
            States at samples 0..K (columns after a run's end are not set).
        S : array (R, n * len(SAMPLE_SIGNALS), K)
            The signals of each sample, robot by robot (row ``i * len(SAMPLE_SIGNALS) + s``
            is robot i's signal s).
        info : array of int (R, 2)
            Each run's first sample with a fault (-1: none) and its number of samples.
        """
        if self.n_edges:
            raise ValueError("run_many: a kernel with a radio runs sample by sample (its "
                             "losses are drawn in Python)")
        R, K = noise.shape[0], noise.shape[1]
        X = np.empty((R, self.nstates, K + 1))
        S = np.empty((R, self.n * self.nsig, K))
        info = np.zeros((R, 2), dtype=np.int64)
        self.loop()(np.ascontiguousarray(inputs, dtype=float), np.ascontiguousarray(x0, float),
                    np.ascontiguousarray(noise, float), np.array(refs, dtype=float, order="C"),
                    int(delay), bool(stop_on_fault), X, S, np.empty((max(K, 1), 2 * self.n)),
                    info)
        return X, S, info

    def __call__(self, x, noise_k, u, heard, radio=None):
        """The outputs at one sample (a work array, overwritten by the next call).

        ``u``: the time inputs at the sample (the reference's 12 signals, then the
        time signals' values).

        ``heard``: the messages as received (2 n floats), or None for this
        sample's own; ``radio`` (a kernel built with one): the edges' last
        values and flags (3 edges floats).
        """
        if radio is not None:
            self.inp[self._radio_at:self._radio_at + 3 * self.n_edges] = radio
        ns, n, inp = self.nstates, self.n, self.inp
        inp[:ns] = x
        inp[ns:ns + 3 * n] = noise_k
        inp[self._ref_at:self._heard_at] = u
        if heard is None:
            inp[self._flag] = 1.0
        else:
            inp[self._heard_at:self._flag] = heard
            inp[self._flag] = 0.0
        self.fn(inp, self.out)
        return self.out


class CompileWarning(UserWarning):
    """``kernel="auto"`` could not compile its kernel and runs the scalar one."""


def compiled_or_none(make, auto):
    """``make()``, a compiled kernel; or None where the scalar kernel is to run instead.

    None when the trace is longer than ``make``'s limit (:class:`KernelTooLarge`),
    and, for ``auto``, when compiling fails for any reason, with a
    :class:`CompileWarning` saying why; asked for by name, the failure is raised.
    """
    try:
        return make()
    except KernelTooLarge:  # auto: too long to compile in a few seconds
        return None
    except Exception as exc:  # noqa: BLE001 - auto never fails for want of a compiler
        if not auto:
            raise
        warnings.warn(f"the compiled kernel is not available ({type(exc).__name__}: "
                      f"{' '.join(str(exc).split())[:200]}); using the scalar kernel",
                      CompileWarning, stacklevel=4)
        return None


def _check_size(source, max_lines):
    lines = source.count("\n")
    if max_lines is not None and lines > max_lines:
        raise KernelTooLarge(f"the traced kernel has {lines} lines, more than {max_lines}")
    return lines


_FAULT = SAMPLE_SIGNALS.index("fault")

#: :meth:`SampleKernel.run_many`'s loop: what ``SampledFormation._run_compiled`` does in Python
#: for each sample (inputs in, the kernel, signals and state out, the messages on a delay
#: line, the fault codes read), over runs and samples. ``{...}``: the kernel's offsets.
_LOOP = '''def sample_loop(inputs, x0, noise, refs, delay, stop, X, S, sent, info):
    o = np.empty({nout})
    for r in range(inputs.shape[0]):
        inp = inputs[r].copy()
        for j in range({ns}):
            X[r, j, 0] = x0[r, j]
            inp[j] = x0[r, j]
        kf = -1
        done = 0
        for k in range(noise.shape[1]):
            for j in range({nn}):
                inp[{ns} + j] = noise[r, k, j]
            for j in range({nu}):
                inp[{ref} + j] = refs[k, j]
            if delay == 0 or k == 0:
                inp[{flag}] = 1.0
            else:
                src = k - delay if k >= delay else 0
                for j in range({n2}):
                    inp[{heard} + j] = sent[src, j]
                inp[{flag}] = 0.0
            sample_kernel(inp, o)
            for j in range({nsig}):
                S[r, j, k] = o[j]
            for j in range({n2}):
                sent[k, j] = o[{sent} + j]
            done = k + 1
            bad = False
            for f in range({n}):
                if o[{per} * f + {fault}] != {ok!r}:
                    bad = True
            if bad:
                if kf < 0:
                    kf = k
                if stop:
                    break
            for j in range({ns}):
                X[r, j, k + 1] = o[{x} + j]
                inp[j] = o[{x} + j]
        info[r, 0] = kf
        info[r, 1] = done
'''
_LOOP_SIGNATURE = ("void(float64[:, ::1], float64[:, ::1], float64[:, :, ::1], float64[:, ::1], "
                   "int64, boolean, float64[:, :, ::1], float64[:, :, ::1], float64[:, ::1], "
                   "int64[:, ::1])")

#: Sample kernels kept for reuse by :func:`sample_kernel` (one per structure, the latest).
KERNELS_KEPT = 16
_KEPT = collections.OrderedDict()
_KEPT_LOCK = threading.Lock()  # a Dask worker of several threads builds in several at once


def _kept(key):
    with _KEPT_LOCK:
        kept = _KEPT.get(key)
        if kept is not None:
            _KEPT.move_to_end(key)
        return kept


def _keep(key, kern):
    with _KEPT_LOCK:
        _KEPT[key] = kern
        while len(_KEPT) > KERNELS_KEPT:
            _KEPT.popitem(last=False)


def forget_kernels():
    """Keep no kernel for reuse (:func:`sample_kernel`, :func:`continuous_kernel`): the next
    build of every structure traces it again (the compiled code stays cached)."""
    with _KEPT_LOCK:
        _KEPT.clear()


def continuous_kernel(scalar, max_lines=None):
    """A :class:`ContinuousKernel` of ``scalar`` (a :class:`formation.engines.scalar.ScalarKernel`):
    one kept for the same structure (:func:`layout_structure`) with this layout's numbers,
    nothing traced, or a new one, kept (as :func:`sample_kernel`)."""
    par = _Params(Tape(), 0)
    key = ("continuous", _structure(traced_layout(scalar.layout, par)))
    kept = _kept(key)
    other = None if kept is None else kept.with_numbers(scalar, par.values, max_lines)
    if other is not None:
        return other
    kern = ContinuousKernel(scalar, max_lines=max_lines)
    _keep(key, kern)
    return kern


def sample_kernel(layout, period, max_lines=None, radio=False):
    """A :class:`SampleKernel` of ``layout``: one kept for the same structure
    (:func:`layout_structure`) with this layout's numbers (:meth:`SampleKernel.for_layout`,
    nothing traced), or a new one, kept. The last :data:`KERNELS_KEPT` structures are kept.

    Runs that differ only in numbers (a sweep's gains, starts, obstacle
    positions, period) trace once per process; the compiled function is the
    same either way (:func:`blocks.trace.compile_kernel` caches it).
    """
    par = _Params(Tape(), 0)
    key = (_structure(traced_layout(layout, par)), bool(radio))
    kept = _kept(key)
    if kept is not None:
        return kept.with_numbers(par.values, period, max_lines)
    kern = SampleKernel(layout, period, max_lines=max_lines, radio=radio)
    _keep(key, kern)
    return kern


class _OwnOrHeard:
    """The traced link: this sample's own messages where the flag says so, else the inputs."""

    def __init__(self, hx, hy, own, last=None, ok=None):
        self.hx, self.hy, self.own, self.sent = hx, hy, own, None
        self.last, self.ok, self.received = last, ok, None

    def hear(self, k, own):
        mx, my = own
        w = TRACE.where
        return ([w(self.own, a, b) for a, b in zip(mx, self.hx)],
                [w(self.own, a, b) for a, b in zip(my, self.hy)])

    def send(self, k, m):
        self.sent = m

    def receive(self, k, hx, hy, x, layout):
        if self.last is None:
            return None
        send = radio_edges(layout.lu_rows)[1]
        self.received = (held(self.ok, [hx[j] for j in send], self.last[0], TRACE),
                         held(self.ok, [hy[j] for j in send], self.last[1], TRACE))
        return self.received
