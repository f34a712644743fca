"""The robot-pair metrics with a few robots: every pair at once, the tree's numbers (issue 26).

A sweep's run of the paper spent 53 of its 54 ms of metrics building a
``cKDTree`` per output row for two robots. Up to
``formation.metrics.DENSE_MAX_ROBOTS`` robots the pairs are taken all at once;
here that path is checked against the tree's (the limit set to 0), bit for
bit, on crowds of 2 to 16 robots with bodies of three sizes, positions that
are NaN or inf, and blocks of rows smaller than the run (the episodes that
straddle two blocks).
"""

import types

import numpy as np
import pytest

import formation.metrics as M


class _Response:
    def __init__(self, t, signals):
        self.time = np.asarray(t)
        self.output_labels = list(signals)
        self.outputs = np.array([signals[k] for k in signals])


def _crowd(n, T, seed):
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(0, 0.15, (n, T)), axis=1) + rng.uniform(0, 2, (n, 1))
    Y = np.cumsum(rng.normal(0, 0.15, (n, T)), axis=1) + rng.uniform(0, 2, (n, 1))
    X[0, 3] = np.nan
    Y[n - 1, 9] = np.inf
    return X, Y, rng.choice([0.0, 0.12, 0.3], n)


def _both(monkeypatch, f):
    monkeypatch.setattr(M, "DENSE_MAX_ROBOTS", 16)
    dense = f()
    monkeypatch.setattr(M, "DENSE_MAX_ROBOTS", 0)
    return dense, f()


@pytest.mark.parametrize("n", [2, 3, 7, 16])
@pytest.mark.parametrize("block", [37, 1 << 18])
def test_dense_pairs_give_the_trees_numbers(monkeypatch, n, block):
    monkeypatch.setattr(M, "_DENSE_BLOCK", block)
    X, Y, rho = _crowd(n, 240, seed=n)
    (d1, j1), (d2, j2) = _both(monkeypatch, lambda: M.nearest_robots(X, Y))
    np.testing.assert_array_equal(d1, d2)
    np.testing.assert_array_equal(j1, j2)
    assert np.isinf(d1[0, 3]) and j1[0, 3] == -1  # no position: nobody's nearest
    g1, g2 = _both(monkeypatch, lambda: M.nearest_gaps(X, Y, rho))
    np.testing.assert_array_equal(g1, g2)
    names = [f"r{i}" for i in range(n)]
    sig = {}
    for i, nm in enumerate(names):
        sig[f"{nm}_x"], sig[f"{nm}_y"] = X[i], Y[i]
    sc = types.SimpleNamespace(obstacles=(), robots=[
        types.SimpleNamespace(name=nm, body_radius=float(r)) for nm, r in zip(names, rho)])
    t = np.arange(X.shape[1]) * 0.1
    c1, c2 = _both(monkeypatch, lambda: M.collisions(_Response(t, sig), sc))
    assert c1 == c2
    if n >= 7:
        assert len(c1) > 5  # the crowd collides: the check compares something


def test_the_dense_nearest_robot_is_the_brute_force_minimum():
    """Independently of the tree: min over j != i of |s_i - s_j| at each row."""
    X, Y, _ = _crowd(5, 50, seed=11)
    d, j = M.nearest_robots(X, Y)
    with np.errstate(invalid="ignore"):  # inf - inf
        D = np.hypot(X[:, None] - X[None], Y[:, None] - Y[None])
    D[np.arange(5), np.arange(5)] = np.inf
    D[~np.isfinite(D)] = np.inf
    np.testing.assert_allclose(d, D.min(axis=1), rtol=1e-15)
    ok = np.isfinite(d)
    np.testing.assert_array_equal(j[ok], D.argmin(axis=1)[ok])
