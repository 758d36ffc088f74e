"""The wire's rotation conversions: quaternions (w, x, y, z) to matrices and back."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from schemas.frames import matrix_to_quat_wxyz, quat_wxyz_to_matrix


def test_matrix_to_quat_takes_every_shepperd_case_and_round_trips() -> None:
    """Random rotations, and one matrix per case of Shepperd's method (trace > 0; m00, m11,
    m22 the largest: half-turns about x, y, z, and rotations near them): the quaternion has
    w >= 0, unit length, agrees with scipy's up to sign and gives the matrix back."""
    axes = np.eye(3)
    near = Rotation.from_rotvec(np.vstack([a * (np.pi - 1e-3) for a in axes])).as_matrix()
    half_turns = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1, 1])]
    R = np.concatenate(
        [Rotation.random(500, random_state=7).as_matrix(), [np.eye(3)], half_turns, near]
    )
    q = matrix_to_quat_wxyz(R)
    assert q.shape == (len(R), 4)
    assert np.all(q[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    xyzw = Rotation.from_matrix(R).as_quat()
    theirs = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    np.testing.assert_allclose(np.abs(np.sum(q * theirs, axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), R, atol=1e-12)
    # Any leading shape; one matrix gives one quaternion.
    assert matrix_to_quat_wxyz(R[:6].reshape(2, 3, 3, 3)).shape == (2, 3, 4)
    np.testing.assert_array_equal(matrix_to_quat_wxyz(np.eye(3)), [1.0, 0.0, 0.0, 0.0])
