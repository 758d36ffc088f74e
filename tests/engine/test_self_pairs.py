"""Self-collision pairs of the catalog: every pair can change, and a safe distance can be met."""

from __future__ import annotations

import numpy as np
import pytest

from engine.collision import CollisionScene, MovingShape
from engine.robots.catalog import load_robot, robot_ids


@pytest.mark.parametrize("robot_id", robot_ids())
def test_self_pairs_vary_and_admit_a_10mm_safe_distance(robot_id: str) -> None:
    robot = load_robot(robot_id)
    scene = CollisionScene([MovingShape.from_capsule(c) for c in robot.capsules], robot.self_pairs)
    rng = np.random.default_rng(1)
    q = rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (400, 6))
    d = scene.distances(robot.chain.frames(q), None, None).self_distance
    assert d.shape[1] == len(robot.self_pairs) > 0
    # No pair sits at a fixed gap (it would fail any safe distance above it for every placement).
    assert np.all(np.ptp(d, axis=0) > 1e-3)
    # Most configurations are clear of the arm itself by 10 mm.
    assert np.mean(np.all(d >= 0.01, axis=1)) > 0.3
