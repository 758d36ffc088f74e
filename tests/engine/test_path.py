"""The path on the part: drive transforms (eq. 3-7), quadrature and certificate samples."""

from __future__ import annotations

import numpy as np
import pytest

from engine.path import (
    DriveTransform,
    fine_sample_count,
    fine_samples,
    lobatto_rule,
    quadrature_samples,
)
from engine.transforms import axis_angle_to_matrix, homogeneous, inverse, matrix_to_axis_angle


def _random_path(rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` frames: steps of a few cm and turns up to about 60 degrees (one exactly 0)."""
    frames = [np.eye(4)]
    for k in range(count - 1):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = 0.0 if k == 1 else rng.uniform(0.0, 1.0)
        step = homogeneous(axis_angle_to_matrix(axis, angle), rng.uniform(-0.05, 0.05, 3))
        frames.append(frames[-1] @ step)
    return np.array(frames)


def _reference_poses(frames: np.ndarray, segment: np.ndarray, r: np.ndarray) -> np.ndarray:
    """[point(k)][D(r)] one sample at a time from :class:`DriveTransform` (eq. 3, 6)."""
    return np.array(
        [
            frames[k] @ DriveTransform.between(frames[k], frames[k + 1]).at(np.array(rk))
            for k, rk in zip(segment, r)
        ]
    )


def test_drive_transform_is_a_line_and_a_turn_about_one_axis() -> None:
    rng = np.random.default_rng(1)
    a, b = _random_path(rng, 3)[[0, 2]]
    d = DriveTransform.between(a, b)
    np.testing.assert_allclose(a @ d.at(np.array(1.0)), b, atol=1e-12)
    np.testing.assert_allclose(d.at(np.array(0.0)), np.eye(4), atol=1e-15)
    r = np.linspace(0.0, 1.0, 7)
    D = d.at(r)
    # Eq. 6: the position moves on the straight line r * dp, the rotation about the fixed axis.
    np.testing.assert_allclose(D[:, :3, 3], r[:, None] * d.dp, atol=1e-15)
    axis, angle = matrix_to_axis_angle(D[1:, :3, :3])
    np.testing.assert_allclose(axis, np.broadcast_to(d.axis, axis.shape), atol=1e-9)
    np.testing.assert_allclose(angle, r[1:] * d.angle, atol=1e-12)


@pytest.mark.parametrize("per_segment", [1, 2, 3, 5])
def test_quadrature_samples_follow_the_drive_transforms(per_segment: int) -> None:
    frames = _random_path(np.random.default_rng(per_segment), 6)
    s = quadrature_samples(frames, per_segment)
    segments = len(frames) - 1
    shared = per_segment >= 2
    assert len(s) == (segments * (per_segment - 1) + 1 if shared else segments)
    np.testing.assert_allclose(s.poses, _reference_poses(frames, s.segment, s.r), atol=1e-12)
    # The weights integrate 1 over every segment: their sum is the number of segments.
    assert s.weights.sum() == pytest.approx(segments, abs=1e-12)
    nodes, weights = lobatto_rule(per_segment)
    np.testing.assert_allclose(s.r[s.segment == 2][-len(nodes) + shared :], nodes[shared:])
    if shared:
        # The path frames are samples, shared by neighbouring segments with both end weights.
        at_frame = np.isclose(s.r, 0.0) | np.isclose(s.r, 1.0)
        np.testing.assert_allclose(s.poses[at_frame], frames, atol=1e-12)
        np.testing.assert_allclose(s.weights[at_frame][1:-1], 2.0 * weights[0])


def test_fine_samples_are_no_farther_apart_than_the_steps() -> None:
    frames = _random_path(np.random.default_rng(7), 8)
    step_m, step_rad = 0.004, np.deg2rad(2.0)
    s = fine_samples(frames, step_m, step_rad)
    assert len(s) == fine_sample_count(frames, step_m, step_rad)
    np.testing.assert_allclose(s.poses, _reference_poses(frames, s.segment, s.r), atol=1e-12)
    rel = inverse(s.poses[:-1]) @ s.poses[1:]
    assert np.max(np.linalg.norm(rel[:, :3, 3], axis=-1)) <= step_m + 1e-12
    assert np.max(matrix_to_axis_angle(rel[:, :3, :3])[1]) <= step_rad + 1e-12
    # Every path frame is a sample, and the trapezoidal weights integrate 1 per segment.
    at_frame = np.isclose(s.r, 0.0) | np.isclose(s.r, 1.0)
    np.testing.assert_allclose(s.poses[at_frame], frames, atol=1e-12)
    assert s.weights.sum() == pytest.approx(len(frames) - 1, abs=1e-12)
    # A segment that turns without moving, or moves without turning, still gets its samples.
    assert np.all(np.bincount(s.segment) >= 1)


def test_fine_sample_count_is_infinite_for_a_zero_step() -> None:
    frames = _random_path(np.random.default_rng(3), 4)
    assert fine_sample_count(frames, 0.0, 0.01) == np.inf
    assert fine_sample_count(frames, 1e-3, np.inf) > fine_sample_count(frames, 1e-2, np.inf)


def test_flange_poses_are_kept_per_tool() -> None:
    s = quadrature_samples(_random_path(np.random.default_rng(4), 6), 3)
    torch = homogeneous(axis_angle_to_matrix(np.array([1.0, 0.0, 0.0]), 0.3), [0.0, 0.02, 0.25])
    first = s.flange_poses(inverse(torch))
    np.testing.assert_array_equal(first, s.poses @ inverse(torch))
    assert s.flange_poses(inverse(torch)) is first  # the same tool: computed once
    other = s.flange_poses(inverse(np.eye(4)))
    np.testing.assert_array_equal(other, s.poses)
    assert s.flange_poses(inverse(torch)) is first
