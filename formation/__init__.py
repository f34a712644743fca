"""formation: running the closed loop built by :mod:`graphs` from the equations in :mod:`blocks`.

Modules
-------
engines    the engines: ``blocks`` (the python-control block diagram), ``fused`` and ``sampled``
simulate   simulate: stiff solver, fault reports, partial results
faults     fault causes (an enum with stable short names) and fault records
metrics    formation errors, clearances, wheel speeds, V(t) of (16); metrics.json
runner     one run: build, simulate, judge (formation-sim run and every sweep task)
plant      what moves the robots: the Plant protocol and the built-in ExactPlant
refusal    one-line refusals and the optional extras' import guard
plots      paths and error plots (Figures 7-11); the figures of a run folder
animate    the animation of a run folder (GIF; MP4 with the [video] extra or an ffmpeg)
run_folder reading a run folder back
cli        the formation-sim command
sweep      the Dask adapter: sweeps of gains, topologies and random starts
"""

from .simulate import Fault, SimulationFault, SimulationResult, simulate

__all__ = ["Fault", "SimulationFault", "SimulationResult", "simulate"]
