"""An InterconnectedSystem that evaluates its static outputs once, in order.

python-control resolves the outputs of feed-through blocks by fixed-point
iteration: each evaluation makes (longest chain of static blocks + 1)
passes over *every* block and compares the input vectors until nothing
changes. For the formation loop (chain transformer -> field -> controller)
that is five passes per right-hand side, and any intermediate pass sees
half-propagated inputs.

:class:`OrderedInterconnectedSystem` is the same system with one override:
``_compute_static_io`` evaluates every block exactly once, in a
topological order of the block graph, gathering each block's inputs from
the outputs already computed. Blocks whose outputs do not depend on their
inputs (``feedthrough_inputs = []``: the robot, the estimator) are
evaluated first, and a block that declares which inputs reach its outputs
(the transformer: ``x, y, theta`` but not ``zeta_dot``) only waits for those. If the block graph has a cycle through feed-through
blocks, the system falls back to python-control's iteration. The result
is identical (``tests/test_formation/test_ordered.py`` compares both on random states), and
the object is still a ``control.InterconnectedSystem``: it can be inspected,
simulated with ``control.input_output_response`` and interconnected further.

Two more overrides keep the per-evaluation bookkeeping small, with the
same numbers as python-control's:

- ``_rhs`` calls only the blocks that have states, on slices prepared once;
- ``_out`` picks the closed loop's outputs from the signal vector by index
  instead of multiplying by the dense ``output_map`` (for N robots that
  matrix has O(N^2) entries, almost all zero); and when the loop has no
  external inputs and every connection has gain 1, inputs are gathered by
  index alone.
"""

import graphlib
import inspect

import control as ct
import numpy as np

__all__ = ["OrderedInterconnectedSystem", "ordered", "check_python_control"]

#: The private parts of ``control.InterconnectedSystem`` this module relies on:
#: the methods it overrides (with their arguments) and the attributes it reads.
PRIVATE_METHODS = {"_compute_static_io": ["t", "x", "u"], "_rhs": ["t", "x", "u"],
                   "_out": ["t", "x", "u"], "_update_params": ["params"]}
PRIVATE_ATTRIBUTES = ("connect_map", "input_map", "output_map", "syslist", "state_offset",
                      "input_offset", "output_offset")


def check_python_control(sys=None):
    """Fail loudly if python-control's private interface is not the one overridden here.

    pyproject caps ``control`` below its next minor version for this reason;
    this check names what changed if a release moves it anyway.

    Examples
    --------
    >>> check_python_control()
    """
    for name, args in PRIVATE_METHODS.items():
        meth = getattr(ct.InterconnectedSystem, name, None)
        if meth is None:
            raise RuntimeError(f"control {ct.__version__}: InterconnectedSystem.{name} is gone; "
                               f"formation.engines.ordered overrides it (tested with control 0.10)")
        got = [p for p in inspect.signature(meth).parameters if p != "self"]
        if got[:len(args)] != args:
            raise RuntimeError(f"control {ct.__version__}: InterconnectedSystem.{name}"
                               f"({', '.join(got)}) no longer takes ({', '.join(args)}); "
                               f"formation.engines.ordered overrides it (tested with control 0.10)")
    if sys is not None:
        missing = [a for a in PRIVATE_ATTRIBUTES if not hasattr(sys, a)]
        if missing:
            raise RuntimeError(f"control {ct.__version__}: InterconnectedSystem has no "
                               f"{', '.join(missing)}; formation.engines.ordered reads them")


def _feedthrough_mask(sys):
    """Which inputs the outputs depend on: the block's ``feedthrough_inputs``
    (a list of input names) if it declares one, else all of them."""
    names = getattr(sys, "feedthrough_inputs", None)
    if names is None:
        return np.ones(sys.ninputs, dtype=bool)
    return np.array([lbl in set(names) for lbl in sys.input_labels], dtype=bool)


def _feedthrough(sys):
    return bool(np.any(_feedthrough_mask(sys)))


class OrderedInterconnectedSystem(ct.InterconnectedSystem):
    """``control.InterconnectedSystem`` with a single ordered pass over static outputs.

    Build one with :func:`ordered`; ``order`` is the evaluation order (block
    names), or None when the block graph has a feed-through cycle and
    python-control's fixed-point iteration is used instead.
    """

    def _prepare_order(self):
        cm = np.asarray(self.connect_map)
        nin, nout = cm.shape
        rows, cols = np.nonzero(cm)
        self.order, self._plan = None, None
        if np.unique(rows).size != rows.size:
            return  # an input summed from several outputs: keep the general iteration
        self._gather = (rows, cols, cm[rows, cols])
        out_block = np.empty(nout, dtype=int)
        in_block = np.empty(nin, dtype=int)
        for b, s in enumerate(self.syslist):
            out_block[self.output_offset[b]:self.output_offset[b] + s.noutputs] = b
            in_block[self.input_offset[b]:self.input_offset[b] + s.ninputs] = b
        deps = {b: set() for b in range(len(self.syslist))}
        mine = {b: [] for b in range(len(self.syslist))}
        masks = [_feedthrough_mask(s) for s in self.syslist]
        for k, (r, c) in enumerate(zip(rows, cols)):
            b = int(in_block[r])
            if masks[b][r - self.input_offset[b]]:
                mine[b].append(k)
                deps[b].add(int(out_block[c]))
        try:
            order = list(graphlib.TopologicalSorter(deps).static_order())
        except graphlib.CycleError:
            return
        # Blocks without feed-through first (their outputs need no inputs).
        order = [b for b in order if not _feedthrough(self.syslist[b])] + \
                [b for b in order if _feedthrough(self.syslist[b])]
        plan = []
        for b in order:
            s = self.syslist[b]
            k = np.asarray(mine[b], dtype=int)
            gather = (rows[k], cols[k], cm[rows[k], cols[k]]) if _feedthrough(s) and k.size else None
            plan.append((s, self.state_offset[b], s.nstates, self.input_offset[b], s.ninputs,
                         self.output_offset[b], s.noutputs, gather))
        self._plan = plan
        self.order = [self.syslist[b].name for b in order]
        # Plain gathers (u_i = y_j) when nothing is scaled or added from outside.
        self._unit = self.ninputs == 0 and bool(np.all(cm[rows, cols] == 1))
        # Blocks with states, for _rhs.
        self._dyn = [(s, self.state_offset[b], s.nstates, self.input_offset[b], s.ninputs)
                     for b, s in enumerate(self.syslist) if s.nstates]
        # The output map as an index, when each closed-loop output is one signal.
        om = np.asarray(self.output_map)
        orows, ocols = np.nonzero(om)
        self._out_index = None
        if (orows.size == om.shape[0] and np.array_equal(orows, np.arange(om.shape[0]))
                and np.all(om[orows, ocols] == 1)):
            self._out_index = ocols

    def _compute_static_io(self, t, x, u):
        if self._plan is None:
            return super()._compute_static_io(t, x, u)
        nin, nout = self.connect_map.shape
        ylist = np.zeros(nout + nin)
        rows, cols, gains = self._gather
        if self._unit:
            ulist = np.zeros(nin)
            for s, xo, nx, io, ni, oo, no, gather in self._plan:
                if gather is not None:
                    ulist[gather[0]] = ylist[gather[1]]
                ylist[oo:oo + no] = s._out(t, x[xo:xo + nx], ulist[io:io + ni])
            ulist[rows] = ylist[cols]
        else:
            ext = self.input_map @ u if self.ninputs else np.zeros(nin)
            ulist = ext.copy()
            for s, xo, nx, io, ni, oo, no, gather in self._plan:
                if gather is not None:
                    r, c, g = gather
                    ulist[r] = ext[r] + ylist[c] * g
                ylist[oo:oo + no] = s._out(t, x[xo:xo + nx], ulist[io:io + ni])
            ulist[rows] = ext[rows] + ylist[cols] * gains
        ylist[nout:] = ulist
        return ulist, ylist

    def _rhs(self, t, x, u):
        if self._plan is None:
            return super()._rhs(t, x, u)
        x = np.asarray(x, dtype=float).reshape(-1)
        ulist, _ = self._compute_static_io(t, x, np.asarray(u, dtype=float).reshape(-1))
        xdot = np.zeros(self.nstates)
        for s, xo, nx, io, ni in self._dyn:
            xdot[xo:xo + nx] = s._rhs(t, x[xo:xo + nx], ulist[io:io + ni])
        return xdot

    def _out(self, t, x, u):
        if self._plan is None or self._out_index is None:
            return super()._out(t, x, u)
        x = np.asarray(x, dtype=float).reshape(-1)
        _, ylist = self._compute_static_io(t, x, np.asarray(u, dtype=float).reshape(-1))
        return ylist[self._out_index]


def ordered(sys):
    """Return ``sys`` (an InterconnectedSystem) as an :class:`OrderedInterconnectedSystem`.

    Examples
    --------
    >>> import control as ct
    >>> from graphs.builder import build_formation
    >>> sys = ordered(build_formation())
    >>> isinstance(sys, ct.InterconnectedSystem), sys.order[:2]
    (True, ['reference', 'robot_r1'])
    """
    if not isinstance(sys, ct.InterconnectedSystem):
        raise TypeError(f"expected a control.InterconnectedSystem, got {type(sys).__name__}")
    check_python_control(sys)
    new = OrderedInterconnectedSystem.__new__(OrderedInterconnectedSystem)
    new.__dict__.update(sys.__dict__)
    new._prepare_order()
    return new
