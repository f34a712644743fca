"""Reading a run folder back: what ``formation-sim run`` wrote, for the tools that follow it.

A run folder holds ``trajectory.csv``, ``metrics.json`` and ``scenario.toml``
(the scenario as run, every default and command-line override resolved). The
animation, the ROS 2 bag export and the sweeps read runs through
:func:`read_run`, so a folder that is missing a piece is refused in one place,
with one line naming the folder, the file and the reason.

Examples
--------
>>> import tempfile
>>> from formation.cli import main
>>> d = tempfile.mkdtemp()
>>> main(["run", "--out", d, "--t-final", "1", "--quiet", "--no-plots"])
0
>>> run = read_run(d)
>>> run.robots, run.leader, float(run.time[-1])
(('r1', 'r2'), 'leader', 1.0)
>>> run.column("r2", "x").shape
(21,)
"""

import csv
import json
import os
from dataclasses import dataclass, field

import numpy as np

from graphs.scenario import ScenarioError, load_scenario

__all__ = ["RUN_FILES", "RunFolder", "read_run"]

#: The files every run folder has.
RUN_FILES = ("trajectory.csv", "metrics.json", "scenario.toml")


@dataclass(frozen=True)
class RunFolder:
    """A run read back: its scenario, its trajectory columns and its metrics."""

    path: str
    scenario: object
    columns: dict = field(repr=False)
    metrics: dict = field(repr=False)

    @property
    def time(self):
        """The output times (s)."""
        return self.columns["t"]

    @property
    def robots(self):
        """Robot names, in scenario order."""
        return tuple(r.name for r in self.scenario.robots)

    @property
    def leader(self):
        """The leader's name; its columns hold the reference s_r and theta_r."""
        return self.scenario.leader

    def column(self, robot, signal):
        """The column ``<robot>.<signal>`` (``robot`` may be the leader)."""
        return self.columns[f"{robot}.{signal}"]

    def has(self, robot, signal):
        """Whether ``<robot>.<signal>`` is a column."""
        return f"{robot}.{signal}" in self.columns


def read_run(path):
    """Read the run folder ``path``.

    Raises
    ------
    ScenarioError
        If the folder or one of :data:`RUN_FILES` is missing or unreadable, or
        the scenario is refused by the reader; the message is one line naming
        the file and the reason.
    """
    path = str(path)
    if not os.path.isdir(path):
        raise ScenarioError(path, "(run folder)", "no such folder" if not os.path.exists(path)
                            else "is not a folder")
    for name in RUN_FILES:
        if not os.path.isfile(os.path.join(path, name)):
            raise ScenarioError(path, name, "missing: not a complete run folder (written by "
                                "formation-sim run)")
    scenario = load_scenario(os.path.join(path, "scenario.toml"))
    traj = os.path.join(path, "trajectory.csv")
    try:
        with open(traj, newline="") as fh:
            header = next(csv.reader(fh))
        data = np.loadtxt(traj, delimiter=",", skiprows=1, ndmin=2)
    except (StopIteration, ValueError, OSError) as exc:
        raise ScenarioError(traj, "(file)", f"cannot be read as a trajectory: {exc}") from None
    if data.shape[0] == 0 or data.shape[1] != len(header) or header[0] != "t":
        raise ScenarioError(traj, "(file)", f"expected a header starting with t and "
                            f"{len(header)} columns per row, got {data.shape}")
    columns = {name: data[:, k] for k, name in enumerate(header)}
    for r in scenario.robots:
        for sig in ("x", "y", "theta"):
            if f"{r.name}.{sig}" not in columns:
                raise ScenarioError(traj, f"{r.name}.{sig}", "column missing for a robot of "
                                    "scenario.toml")
    metrics_path = os.path.join(path, "metrics.json")
    try:
        with open(metrics_path) as fh:
            metrics = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ScenarioError(metrics_path, "(file)", f"cannot be read as JSON: {exc}") from None
    return RunFolder(path, scenario, columns, metrics)
