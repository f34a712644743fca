"""Communication delay: a neighbour's data arrive a number of samples late.

With ``d`` samples of delay, robot i uses at sample k what robot j sent at
sample k - d, and before any such message the first one, sent at sample 0
(docs/departures.md §14). The block is a shift register of d samples.

Signals
-------
states  : ``<signal>_1 ... <signal>_d`` for each delayed signal (newest first)
inputs  : the signals as sent
outputs : the signals as received (d samples old)
"""

import numpy as np

from .transformer import _period

__all__ = ["make_delay"]


def make_delay(name, signals, samples, dt, initial):
    """Delay line of ``samples`` periods for the named ``signals``.

    Parameters
    ----------
    name : str
        System name, e.g. ``"delay_r1"``.
    signals : sequence of str
        Input and output names, e.g. ``["m_x", "m_y"]``.
    samples : int
        The delay d >= 1, in samples.
    dt : float
        The sampling period T (a discrete-time block).
    initial : sequence of float
        The values sent at sample 0, one per signal: the register starts
        full of them.

    Examples
    --------
    >>> dl = make_delay("delay_r1", ["m_x"], 2, 0.1, [5.0])
    >>> x = dl.dynamics(0.0, [5.0, 5.0], [6.0])          # sample 0 sends 6
    >>> x.tolist(), dl.output(0.1, x, [7.0]).tolist()     # still 5 at sample 1
    ([6.0, 5.0], [5.0])
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    T = _period(dt, name)
    if not (isinstance(samples, int) and samples >= 1):
        raise ValueError(f"{name}: samples must be an integer >= 1, got {samples!r}")
    n = len(signals)
    states = [f"{s}_{j}" for j in range(1, samples + 1) for s in signals]

    def update(t, x, u, params):
        x = np.asarray(x, dtype=float)
        return np.concatenate([np.asarray(u, dtype=float)[:n], x[:-n]])

    def output(t, x, u, params):
        return np.asarray(x, dtype=float)[-n:]

    sys = ct.nlsys(update, output, inputs=list(signals), outputs=list(signals), states=states,
                   name=name, dt=T)
    sys.feedthrough_inputs = []  # the output is a state (formation.engines.ordered)
    sys.initial_state = np.tile(np.asarray(initial, dtype=float), samples)
    return sys
