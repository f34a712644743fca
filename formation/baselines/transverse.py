"""``transverse``: this library's own law, run as ``formation-sim run`` runs it.

The scenario goes to :func:`formation.runner.run_scenario` on the fused
engine (a sampled scenario: :class:`formation.engines.sampled.SampledFormation`)
and the library's plant, :class:`formation.plant.ExactPlant`: the corrected
law (13) on the transformed point s_bar, the safety filter of
docs/departures.md §16 with its walls (§20), the wheel scaling (§13). This
module only reads the run's response into the :class:`Trajectory` every
controller of ``formation-sim compare`` is judged from.

Examples
--------
>>> from graphs.scenario import default_scenario, parse_scenario
>>> doc = default_scenario().to_document()
>>> doc["control"] = {"rate": 20.0}
>>> traj, run = run_transverse(parse_scenario(doc, source="s"), t_final=1.0, output_step=0.5)
>>> traj.time.tolist(), traj.complete, traj.samples, sorted(run.metrics["robots"])
([0.0, 0.5, 1.0], True, 21, ['r1', 'r2'])
"""

import numpy as np

from graphs.builder import check_safe_start

from ..runner import RunRefused, run_scenario
from .loop import BaselineRefused, Trajectory, UnsafeStart

__all__ = ["run_transverse"]

#: What the results table calls it.
NAME = "transverse"


def run_transverse(scenario, t_final=None, output_step=None):
    """Run the library's law on ``scenario``: ``(Trajectory, formation.runner.Run)``.

    Raises
    ------
    UnsafeStart
        The start check of the safety filter (:func:`graphs.builder.check_safe_start`).
    BaselineRefused
        What else :func:`formation.runner.run_scenario` refuses.
    """
    sim = scenario.simulation
    sc = scenario.with_simulation(t_final=float(sim.t_final if t_final is None else t_final),
                                  output_step=float(sim.output_step if output_step is None
                                                    else output_step))
    try:
        check_safe_start(sc)
    except ValueError as exc:
        raise UnsafeStart(str(exc)) from None
    try:
        run = run_scenario(sc, "fused", on_warning=lambda w: None)
    except RunRefused as exc:
        raise BaselineRefused(str(exc)) from None
    res = run.result
    Y = np.asarray(res.response.outputs)
    row = {label: k for k, label in enumerate(res.response.output_labels)}
    names = tuple(r.name for r in sc.robots)

    def stack(signal):
        return Y[[row[f"{n}_{signal}"] for n in names]].reshape(len(names), -1)

    traj = Trajectory(np.asarray(res.response.time), names, stack("x"), stack("y"),
                      stack("theta"), stack("w_r"), stack("w_l"), Y[row["ref_sr_x"]],
                      Y[row["ref_sr_y"]], Y[row["ref_theta_r"]], res.fault, int(res.nsteps),
                      float(res.wall_seconds),
                      {"engine": res.engine, "method": res.method,
                       "cbf_seconds": res.extra.get("cbf_seconds")})
    return traj, run
