"""Actuation block: the second half of the law (13) behind the safety filter, docs/departures.md §16.

With the safety filter on, the block diagram splits the controller where the
filter acts::

    controller_i --nu_nom, stage--> cbf_i --nu, cbf_active--> actuation_i --w_r, w_l--> robot_i
         |                                                        ^   |
         +------------------------- stage, z, m ------------------+   +--zeta_dot--> transformer_i

:func:`blocks.controller.law_nominal` computes ``nu_nom`` and the stage;
:func:`blocks.controller.law_actuation` finishes the law from the filtered
``nu``: the actuation of (13), the wheel scaling of §13 and the fault stop.
``control_law(..., safety=f)`` is the same two halves with ``f`` between
them, so this block and the fused engines compute the same numbers.

Signals
-------
inputs  : :data:`blocks.controller.NOMINAL_OUTPUTS` (``z_x, z_y, m_x, m_y``
          and the stage), then ``nu_x, nu_y, cbf_active`` from the filter
outputs : the controller's :data:`blocks.controller.OUTPUTS`
"""

import numpy as np

from .controller import NOMINAL_OUTPUTS, OUTPUTS, STAGE, law_actuation, reported_signals
from .numerics import FLOATS

__all__ = ["INPUTS", "OUTPUTS", "make_actuation"]

INPUTS = NOMINAL_OUTPUTS + ["nu_x", "nu_y", "cbf_active"]
_N = len(NOMINAL_OUTPUTS)


def make_actuation(name, gains, dt=None):
    """Static block finishing the law (13) from the filtered velocity ``nu``.

    Parameters
    ----------
    name : str
        System name, e.g. ``"actuation_r1"``.
    gains : ControllerGains
        The robot's constants (wheels, limits), as given to its controller.
    dt : None, 0, True or float
        The block's time base (a static block of a sampled loop takes its T).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs :data:`INPUTS`, outputs the controller's :data:`OUTPUTS`.

    Examples
    --------
    >>> from blocks.controller import ControllerGains
    >>> g = ControllerGains(2.0, 2.0, 1.0, 1.0, (2.0, 3.0), 0.25, 0.75)
    >>> act = make_actuation("actuation_r1", g)
    >>> act.ninputs, act.noutputs
    (27, 16)
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    i_stage = NOMINAL_OUTPUTS.index(STAGE[0])

    def output(t, x, u, params):
        u = u.tolist() if isinstance(u, np.ndarray) else [float(v) for v in u]
        zx, zy, mx, my = u[:4]
        stage = tuple(u[i_stage:_N])
        nu_x, nu_y, active = u[_N:_N + 3]
        law = law_actuation(stage, nu_x, nu_y, active, gains, FLOATS)
        wr, wl, zd, _, _, _, _, ex, ey, code, det_ij, det_q, scale, active, speed, nom = law
        return np.array([wr, wl, zd, *reported_signals(code, zx, zy, mx, my, ex, ey, det_ij,
                                                        det_q), scale, active, speed, nom])

    return ct.nlsys(None, output, inputs=INPUTS, outputs=OUTPUTS, name=name,
                    dt=0 if dt is None else dt)
