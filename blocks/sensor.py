"""Pose sensor with additive noise: what a sampled controller reads (docs/departures.md §14).

The true pose is integrated untouched; the controller reads

    measured_k = (x_k, y_k, theta_k) + n_k,    n_k ~ N(0, diag(pose_std)^2)

at each sample k. The noise of every robot at every sample comes from one
table, drawn once from ``numpy.random.default_rng(seed)`` (:func:`noise_table`),
so the same seed gives the same run in every engine, whatever order they
evaluate in.

Signals
-------
inputs  : ``x``, ``y``, ``theta`` (the true pose)
outputs : ``x``, ``y``, ``theta`` (the measured pose)
"""

import numpy as np

from .transformer import _period

__all__ = ["noise_table", "NoiseTable", "make_sensor", "INPUTS", "OUTPUTS"]

INPUTS = ["x", "y", "theta"]
OUTPUTS = ["x", "y", "theta"]


def noise_table(seed, pose_std, n_samples, n_robots):
    """Pose noise of shape (n_samples, n_robots, 3): sample k, robot i, (x, y, theta).

    Drawn in that order from ``numpy.random.default_rng(seed)`` as standard
    normals and scaled by ``pose_std``; all zeros (nothing drawn) when every
    standard deviation is 0.

    Examples
    --------
    >>> n = noise_table(7, (0.01, 0.02, 0.0), 4, 2)
    >>> n.shape, bool(np.all(n[:, :, 2] == 0.0)), bool(np.array_equal(n, noise_table(7, (0.01, 0.02, 0.0), 4, 2)))
    ((4, 2, 3), True, True)
    """
    std = np.asarray(pose_std, dtype=float).reshape(3)
    if np.any(std < 0) or not np.all(np.isfinite(std)):
        raise ValueError(f"pose_std must be three finite numbers >= 0, got {pose_std!r}")
    if not np.any(std > 0):
        return np.zeros((n_samples, n_robots, 3))
    return np.random.default_rng(seed).standard_normal((n_samples, n_robots, 3)) * std


class NoiseTable:
    """A :func:`noise_table` that grows on demand, shared by every sensor of a loop.

    Row k is the same whatever the table's length (numpy fills the draws in
    order), so a run of any length reads the same noise at sample k.

    Examples
    --------
    >>> tab = NoiseTable(3, (0.1, 0.1, 0.01), 2)
    >>> bool(np.array_equal(tab[40], noise_table(3, (0.1, 0.1, 0.01), 41, 2)[40]))
    True
    """

    def __init__(self, seed, pose_std, n_robots):
        self.seed, self.pose_std, self.n_robots = seed, tuple(pose_std), n_robots
        self._table = noise_table(seed, pose_std, 64, n_robots)

    def rows(self, n):
        """Samples 0..n-1, shape (n, robots, 3)."""
        if n > self._table.shape[0]:
            self._table = noise_table(self.seed, self.pose_std, max(n, 2 * self._table.shape[0]),
                                      self.n_robots)
        return self._table[:n]

    def __getitem__(self, k):
        return self.rows(k + 1)[k]


def make_sensor(name, table, index, dt):
    """Pose-sensor block of robot ``index``: the pose plus its noise at each sample.

    Parameters
    ----------
    name : str
        System name, e.g. ``"sensor_r1"``.
    table : NoiseTable
        The loop's noise; this block reads column ``index``.
    index : int
        The robot's position in the table.
    dt : float
        The sampling period T: a static discrete-time block; at ``t = k T`` it
        adds row k.

    Examples
    --------
    >>> tab = NoiseTable(0, (0.0, 0.0, 0.0), 1)
    >>> make_sensor("sensor_r1", tab, 0, 0.5).output(0.5, [], [1.0, 2.0, 3.0]).tolist()
    [1.0, 2.0, 3.0]
    """
    import control as ct  # python-control only where a block is made (blocks/__init__)

    T = _period(dt, name)

    def output(t, x, u, params):
        k = max(0, int(round(float(t) / T)))
        return np.asarray(u, dtype=float)[:3] + table[k][index]

    return ct.nlsys(None, output, inputs=INPUTS, outputs=OUTPUTS, name=name, dt=T)
