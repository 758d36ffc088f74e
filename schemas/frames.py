"""The frame conventions of the wire, as numpy: quaternions (w, x, y, z) and placement angles.

* A pose is a position and a unit quaternion in (w, x, y, z) order (``quat_wxyz``).
* Placement angles use today's names (ROS REP-103): ``R = Rz(yaw) Ry(pitch) Rx(roll)``. The
  paper (eq. 2) writes the same product as ``Rot(z, phi) Rot(y, theta) Rot(x, psi)`` and calls
  phi "roll" and psi "yaw" (Paul's naming); only the names differ.

The one copy of these conversions: the schemas use them to turn poses and placements into
matrices, and :mod:`engine.transforms` re-exports them for the numerics. numpy only, so that a
client that builds or validates a job loads neither the engine nor its JIT compiler.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def rpy_to_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> Array:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (eq. 2 in today's names); shape ``(..., 3, 3)``.

    Written out element by element (the product of the three rotations, multiplied through):
    the optimiser builds this for every candidate placement, and two stacked 3x3 products
    cost several times more in numpy's per-call overhead.
    """
    r, p, y = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty(r.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def matrix_to_rpy(R: ArrayLike) -> Array:
    """Inverse of :func:`rpy_to_matrix`: returns ``(..., 3)`` as (roll, pitch, yaw).

    pitch is in [-pi/2, pi/2]; at gimbal lock (|pitch| = pi/2) roll is set to 0.
    """
    R = np.asarray(R, dtype=float)
    sp = np.clip(-R[..., 2, 0], -1.0, 1.0)
    pitch = np.arcsin(sp)
    cp = np.sqrt(R[..., 2, 1] ** 2 + R[..., 2, 2] ** 2)
    lock = cp < 1e-12
    roll = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(
        lock,
        np.arctan2(-R[..., 0, 1], R[..., 1, 1]),
        np.arctan2(R[..., 1, 0], R[..., 0, 0]),
    )
    return np.stack([roll, pitch, yaw], axis=-1)


def homogeneous(R: ArrayLike, p: ArrayLike) -> Array:
    """Assemble ``(..., 4, 4)`` from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def placement_matrix(x: ArrayLike) -> Array:
    """[part(Omega)] of eq. 2 from ``(..., 6)`` = (x, y, z, roll, pitch, yaw)."""
    x = np.asarray(x, dtype=float)
    return homogeneous(rpy_to_matrix(x[..., 3], x[..., 4], x[..., 5]), x[..., :3])


def matrix_to_placement(T: ArrayLike) -> Array:
    """Inverse of :func:`placement_matrix`: ``(..., 6)`` = (x, y, z, roll, pitch, yaw)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], matrix_to_rpy(T[..., :3, :3])], axis=-1)


def quat_wxyz_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` in (w, x, y, z) order."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_wxyz(R: ArrayLike) -> Array:
    """Unit quaternion (w, x, y, z) with w >= 0 of rotations ``(..., 3, 3)`` (Shepperd's method).

    Each matrix takes the case of its largest of ``trace, m00, m11, m22`` (the first that
    holds of: trace > 0, m00 the largest diagonal entry, m11 > m22, else m22), which keeps the
    divisor ``s`` away from 0; the cases run as whole-array operations on their matrices.
    """
    R = np.asarray(R, dtype=float)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    first = d0 + d1 + d2 > 0
    second = ~first & (d0 > d1) & (d0 > d2)
    third = ~first & ~second & (d1 > d2)
    fourth = ~(first | second | third)
    for case, mask in enumerate((first, second, third, fourth)):
        out[mask] = _shepperd_case(m[mask], case)
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    return out.reshape(R.shape[:-2] + (4,))


def _shepperd_case(c: Array, case: int) -> Array:
    """Shepperd's (w, x, y, z) ``(K, 4)`` of the matrices ``c (K, 3, 3)`` of one case: 0 the
    trace, 1-3 the diagonal entry m00, m11, m22 the largest (not yet sign-fixed)."""
    if case == 0:
        s = 2.0 * np.sqrt(c[:, 0, 0] + c[:, 1, 1] + c[:, 2, 2] + 1.0)
        q = [
            0.25 * s,
            (c[:, 2, 1] - c[:, 1, 2]) / s,
            (c[:, 0, 2] - c[:, 2, 0]) / s,
            (c[:, 1, 0] - c[:, 0, 1]) / s,
        ]
    elif case == 1:
        s = 2.0 * np.sqrt(1.0 + c[:, 0, 0] - c[:, 1, 1] - c[:, 2, 2])
        q = [
            (c[:, 2, 1] - c[:, 1, 2]) / s,
            0.25 * s,
            (c[:, 0, 1] + c[:, 1, 0]) / s,
            (c[:, 0, 2] + c[:, 2, 0]) / s,
        ]
    elif case == 2:
        s = 2.0 * np.sqrt(1.0 + c[:, 1, 1] - c[:, 0, 0] - c[:, 2, 2])
        q = [
            (c[:, 0, 2] - c[:, 2, 0]) / s,
            (c[:, 0, 1] + c[:, 1, 0]) / s,
            0.25 * s,
            (c[:, 1, 2] + c[:, 2, 1]) / s,
        ]
    else:
        s = 2.0 * np.sqrt(1.0 + c[:, 2, 2] - c[:, 0, 0] - c[:, 1, 1])
        q = [
            (c[:, 1, 0] - c[:, 0, 1]) / s,
            (c[:, 0, 2] + c[:, 2, 0]) / s,
            (c[:, 1, 2] + c[:, 2, 1]) / s,
            0.25 * s,
        ]
    return np.stack(q, axis=-1)


__all__ = [
    "homogeneous",
    "matrix_to_placement",
    "matrix_to_quat_wxyz",
    "matrix_to_rpy",
    "placement_matrix",
    "quat_wxyz_to_matrix",
    "rpy_to_matrix",
]
