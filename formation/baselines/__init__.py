"""The controllers ``formation-sim compare`` runs, one adapter module each.

========================  ===========================================================
``transverse``            this library's law, its safety filter and walls (:mod:`.transverse`)
``nid``                   the look-ahead point, the same consensus law and exact CBF (:mod:`.nid`)
``barrier_certificate``   the Robotarium's centralized barrier certificates, as published
                          (:mod:`.barrier_certificate`; needs cvxopt, the ``[baselines]`` extra)
``orca``                  RVO2's ORCA through pyrvo on the look-ahead point (:mod:`.orca`;
                          needs pyrvo, the ``[baselines]`` extra)
========================  ===========================================================

Every one runs on the same plant (exact arcs of the held wheel speeds at the
control rate), and is judged from the same :class:`.loop.Trajectory` by the
same collision judge and metrics (:mod:`formation.compare`).
"""

from .loop import BaselineRefused, ControllerFault, Trajectory, UnsafeStart, run_baseline

__all__ = ["CONTROLLERS", "EXTRAS", "run_controller", "BaselineRefused", "UnsafeStart", "ControllerFault",
           "Trajectory", "run_baseline"]

#: The controllers, in the order the reports list them.
CONTROLLERS = ("transverse", "nid", "barrier_certificate", "orca")
#: The outside module each controller needs, and its extra.
EXTRAS = {"barrier_certificate": ("cvxopt", "baselines"), "orca": ("pyrvo", "baselines")}


def controller(name, scenario, look_ahead=None):
    """A point-based baseline's controller object for ``scenario`` (not ``transverse``)."""
    if name == "nid":
        from .nid import Nid

        return Nid(scenario, look_ahead)
    if name == "barrier_certificate":
        from .barrier_certificate import BarrierCertificate

        return BarrierCertificate(scenario, look_ahead)
    if name == "orca":
        from .orca import Orca

        return Orca(scenario, look_ahead)
    raise ValueError(f"unknown controller {name!r} (one of {', '.join(CONTROLLERS)})")


def run_controller(name, scenario, *, look_ahead=None, t_final=None, output_step=None):
    """Run controller ``name`` on ``scenario``: ``(Trajectory, library Run or None)``.

    The library's :class:`formation.runner.Run` comes back for ``transverse``
    (its full ``metrics.json`` and trajectory columns), None for the others.

    Raises
    ------
    BaselineRefused
        The controller cannot start (or cannot run this scenario); one line.
    formation.refusal.MissingExtra
        Its extra is not installed.
    """
    if name == "transverse":
        from .transverse import run_transverse

        return run_transverse(scenario, t_final, output_step)
    return run_baseline(controller(name, scenario, look_ahead), scenario, t_final,
                        output_step), None
