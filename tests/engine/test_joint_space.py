"""Joint trajectories: the fused gap filling and turn fitting against the two steps."""

from __future__ import annotations

import numpy as np

from engine.joint_space import fill_gaps, fit_trajectory, fit_turns

LOWER = np.array([-6.2, -3.0, -3.0, -6.2, -2.0, -6.2])
UPPER = -LOWER


def test_fit_trajectory_equals_fill_gaps_then_fit_turns() -> None:
    rng = np.random.default_rng(0)
    for trial in range(200):
        q = rng.uniform(-np.pi, np.pi, size=(5, int(rng.integers(1, 30)), 6))
        q[rng.random(q.shape[:2]) < [0.0, 0.1, 0.5, 1.0][trial % 4]] = np.nan
        q[1] = np.nan if trial % 7 == 0 else q[1]  # a path with no reachable sample
        q[2, 0, 3] = np.inf if trial % 5 == 0 else q[2, 0, 3]  # one joint not finite
        reachable = np.all(np.isfinite(q), axis=-1)
        fitted, mask = fit_trajectory(q, LOWER, UPPER)
        assert np.array_equal(mask, reachable)
        assert np.array_equal(fitted, fit_turns(fill_gaps(q, reachable), LOWER, UPPER))


def test_fit_turns_unwraps_and_centres() -> None:
    q = np.array([[[3.0], [-3.0], [3.1]]])  # crosses +-pi twice
    out = fit_turns(q, np.array([-10.0]), np.array([10.0]))
    assert np.allclose(out[0, :, 0], [3.0, 2 * np.pi - 3.0, 3.1])
