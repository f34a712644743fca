"""Adaptive estimator of the reference parameters, equation (15).

For a robot that does not hear the leader (mu_i = 0) the estimated reference
is ``rho ⊙ a_hat + d_hat`` (MATH-NOTES §5, plus sign) and the estimates follow

    a_hat_dot = -gamma rho ⊙ z,      d_hat_dot = -gamma z                  (15)

with z the robot's local consensus error from the controller.

Signals
-------
states, outputs : ``a_hat_x, a_hat_y, d_hat_x, d_hat_y``
inputs          : ``z_x, z_y, rho_x, rho_y``
"""

import control as ct
import numpy as np

__all__ = ["adaptive_law", "estimator_update", "make_estimator", "STATES", "INPUTS"]

STATES = ["a_hat_x", "a_hat_y", "d_hat_x", "d_hat_y"]
INPUTS = ["z_x", "z_y", "rho_x", "rho_y"]


def adaptive_law(rho_x, rho_y, z_x, z_y, gamma):
    """Right-hand side of (15): ``(a_hat_dot_x, a_hat_dot_y, d_hat_dot_x, d_hat_dot_y)``.

    The controller calls this same function for its feed-forward term, so the
    law is written once.

    Examples
    --------
    >>> adaptive_law(2.0, 0.5, 0.1, -0.2, 4.0)
    (-0.8, 0.4, -0.4, 0.8)
    """
    return (-gamma * rho_x * z_x, -gamma * rho_y * z_y, -gamma * z_x, -gamma * z_y)


def estimator_update(t, x, u, params):
    """State equation (15) with ``params = {"gamma": ...}``."""
    return np.array(adaptive_law(u[2], u[3], u[0], u[1], params["gamma"]))


def _output(t, x, u, params):
    return np.array(x[:4], dtype=float)


def make_estimator(name, gamma):
    """Adaptive estimator block, (15).

    Parameters
    ----------
    name : str
        System name, e.g. ``"estimator_r2"``.
    gamma : float
        Adaptation gain gamma_i > 0.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``a_hat_x, a_hat_y, d_hat_x, d_hat_y``; inputs
        ``z_x, z_y, rho_x, rho_y``.

    Examples
    --------
    >>> est = make_estimator("estimator_r2", 4.0)
    >>> est.dynamics(0.0, [0.8, 1.2, 0.5, 0.5], [0.1, -0.2, 2.0, 0.5])
    array([-0.8,  0.4, -0.4,  0.8])
    """
    if not (np.isfinite(gamma) and gamma > 0):
        raise ValueError(f"{name}: gamma must be a finite number > 0, got {gamma!r}")
    local = {"gamma": float(gamma)}

    def update(t, x, u, params):
        return estimator_update(t, x, u, local)

    sys = ct.nlsys(update, _output, inputs=INPUTS, outputs=STATES, states=STATES, name=name)
    sys.feedthrough_inputs = []  # outputs are the states (formation.engines.ordered)
    return sys
