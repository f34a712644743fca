"""blocks.numerics.unwrap: a wrapped heading made continuous against the last one, the one
rule ir-sim's adapter and the live loop use (issue 21: one angle rule, in blocks/)."""

import math

import numpy as np

from blocks.numerics import ARRAYS, FLOATS, unwrap


def _walk(seed=3, n=400):
    """A continuous heading (several turns, steps below pi) and what a sensor reports of it:
    the angle in (-pi, pi] of its unit vector, computed independently of blocks."""
    rng = np.random.default_rng(seed)
    theta = np.cumsum(rng.uniform(-3.0, 3.0, n)) + 0.7
    return theta, np.arctan2(np.sin(theta), np.cos(theta))


def test_unwrap_step_by_step_recovers_the_continuous_heading():
    theta, reported = _walk()
    got = [float(theta[0])]
    for r in reported[1:]:
        got.append(unwrap(float(r), got[-1], FLOATS))
    assert np.abs(np.array(got) - theta).max() < 1e-9
    assert abs(theta[-1] - theta[0]) > 4 * math.pi  # the walk does turn


def test_unwrap_on_arrays_is_numpys_unwrap_of_each_robot():
    walks = [_walk(seed) for seed in range(5)]
    theta = np.array([w[0] for w in walks])  # (robots, times)
    reported = np.array([w[1] for w in walks])
    X = theta[:, 0].copy()
    out = [X]
    for k in range(1, theta.shape[1]):
        X = unwrap(reported[:, k], X, ARRAYS)
        out.append(X)
    want = np.unwrap(reported, axis=1) + (theta[:, :1] - reported[:, :1])
    assert np.abs(np.array(out).T - want).max() < 1e-9


def test_unwrap_keeps_the_nearest_turn():
    assert unwrap(-3.1, 3.1) == 3.1 + (2 * math.pi - 6.2)
    assert unwrap(0.2, 0.1) == 0.2
    assert abs(unwrap(0.0, 20 * math.pi + 0.1) - 20 * math.pi) < 1e-12
