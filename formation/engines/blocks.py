"""The blocks engine: the python-control block diagram of :func:`graphs.builder.build_formation`.

:class:`BlocksEngine` is the driver's view of a ``control.InterconnectedSystem``
(:mod:`formation.engines` lists what every engine offers). It evaluates the
diagram through :func:`formation.engines.ordered.ordered`, one topological
pass over the static blocks instead of python-control's fixed-point
iteration, with the same numbers. Its fault codes are the controllers'
``fault`` outputs, read from the diagram itself.

Examples
--------
>>> eng = build_blocks()
>>> eng.engine, eng.nstates, eng.formation.robots
('blocks', 12, ('r1', 'r2'))
>>> codes, det = eng.fault_codes([0.0], eng.x0[:, None])
>>> codes.tolist(), det.tolist()
([[0.0], [0.0]], [[1.0], [1.0]])
"""

import numpy as np

from graphs.builder import build_formation, initial_state

from .ordered import OrderedInterconnectedSystem, ordered

__all__ = ["BlocksEngine", "build_blocks"]


class BlocksEngine:
    """A ``control.InterconnectedSystem`` from the builder, as the driver uses it.

    Parameters
    ----------
    sys : control.InterconnectedSystem
        From :func:`graphs.builder.build_formation` (it carries ``formation``).
    """

    engine = "blocks"
    ninputs = 0

    def __init__(self, sys):
        fast = sys if isinstance(sys, OrderedInterconnectedSystem) else ordered(sys)
        fast.formation = sys.formation
        self.system = fast
        self.formation = sys.formation
        self.name = sys.name
        self.state_labels = list(sys.state_labels)
        self.output_labels = list(sys.output_labels)
        self.nstates, self.noutputs = sys.nstates, sys.noutputs
        self.x0 = initial_state(sys)
        self._u0 = np.zeros(sys.ninputs)
        robots = sys.formation.robots
        self._fault_rows = np.array([sys.find_output(f"{r}_fault") for r in robots], dtype=int)
        self._det_rows = np.array([sys.find_output(f"{r}_det_IJ") for r in robots], dtype=int)
        fast._update_params(None)  # once, as input_output_response does
        self.nfev = 0
        #: A sampled scenario's diagram is discrete-time throughout (dt = T).
        self.sampled = bool(sys.dt) and sys.dt is not True
        self.period = float(sys.dt) if self.sampled else None

    def rhs(self, t, x):
        """dx/dt of the diagram at (t, x)."""
        self.nfev += 1
        return self.system._rhs(t, x, self._u0)

    def output(self, t, x):
        """The closed loop's outputs at one (t, x)."""
        return self.system._out(t, np.asarray(x, dtype=float), self._u0)

    def outputs(self, t, X):
        """Outputs at times ``t`` (T,) and states ``X`` (nstates, T): shape (noutputs, T)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X = np.asarray(X, dtype=float).reshape(self.nstates, t.size)
        Y = np.empty((self.noutputs, t.size))
        for k in range(t.size):
            Y[:, k] = self.output(t[k], X[:, k])
        return Y

    def fault_codes(self, t, X):
        """``(codes, det_IJ)``, each (robots, len(t)): the controllers' fault outputs."""
        Y = self.outputs(t, X)
        return Y[self._fault_rows], Y[self._det_rows]

    def run(self, n_samples, X0=None, stop_on_fault=True):
        """Step a sampled diagram: ``(X, Y, fault_index)`` as
        :meth:`formation.engines.sampled.SampledFormation.run`.

        Each sample evaluates the diagram's outputs once and its discrete
        update once (what ``control.input_output_response`` does).
        """
        x = np.array(self.x0 if X0 is None else X0, dtype=float)
        T = self.period
        states, outs, fault = [x], [], None
        for k in range(n_samples):
            t = k * T
            y = self.output(t, x)
            outs.append(y)
            if y[self._fault_rows].any():
                fault = k
                if stop_on_fault:
                    break
            x = np.asarray(self.system._rhs(t, x, self._u0), dtype=float)
            states.append(x)
        Y = np.column_stack(outs) if outs else np.zeros((self.noutputs, 0))
        return np.column_stack(states), Y, fault

    def solver_options(self, method, jac_sparsity=None):
        """What the solver is given: the Jacobian's sparsity, if known, for BDF/Radau.

        With the safety filter the step is capped at 1/alpha, as in the fused
        engine (:meth:`formation.engines.fused.FusedFormation.solver_options`).
        """
        opts = {}
        if jac_sparsity is not None and method in ("BDF", "Radau"):
            opts["jac_sparsity"] = jac_sparsity
        safety = self.formation.scenario.safety
        if safety.cbf:
            opts["max_step"] = 1.0 / safety.alpha
        return opts

    def find_state(self, name):
        return self.system.find_state(name)

    def find_output(self, name):
        return self.system.find_output(name)

    def extra(self):
        return {}


def build_blocks(graph=None, scenario=None, *, obstacles=True, P=None, name="formation"):
    """:func:`graphs.builder.build_formation`, wrapped as a :class:`BlocksEngine`."""
    return BlocksEngine(build_formation(graph, scenario, obstacles=obstacles, P=P, name=name))
