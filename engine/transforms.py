"""Rigid transforms: rotations, homogeneous matrices, quaternions, batched over leading axes.

Conventions (see docs/architecture.md):

* Homogeneous transforms are 4x4 arrays; every function accepts a stack ``(..., 4, 4)``.
* Quaternions are (w, x, y, z), the order spelled on the wire as ``quat_wxyz``.
* Placement angles use today's names (ROS REP-103): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
  The paper (eq. 2) writes the same product as ``Rot(z, phi) Rot(y, theta) Rot(x, psi)`` and
  calls phi "roll" and psi "yaw" (Paul's naming); only the names differ.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.compiled import kernel

# The wire's frame conventions, defined once in the schemas (numpy only), re-exported here.
from schemas.frames import homogeneous as homogeneous
from schemas.frames import matrix_to_placement as matrix_to_placement
from schemas.frames import matrix_to_quat_wxyz as matrix_to_quat_wxyz
from schemas.frames import matrix_to_rpy as matrix_to_rpy
from schemas.frames import placement_matrix as placement_matrix
from schemas.frames import quat_wxyz_to_matrix as quat_wxyz_to_matrix
from schemas.frames import rpy_to_matrix as rpy_to_matrix

Array = NDArray[np.float64]
#: Integer indices (segments, branches, rows): what ``np.arange``, ``np.flatnonzero`` give.
Index = NDArray[np.intp]
#: Per-element flags (reachable, fixed, inside).
Mask = NDArray[np.bool_]


def rot_x(angle: ArrayLike) -> Array:
    """Rotation about x by ``angle`` (radians); shape ``(..., 3, 3)``."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(a.shape + (3, 3))


def rot_y(angle: ArrayLike) -> Array:
    """Rotation about y by ``angle`` (radians); shape ``(..., 3, 3)``."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(a.shape + (3, 3))


def rot_z(angle: ArrayLike) -> Array:
    """Rotation about z by ``angle`` (radians); shape ``(..., 3, 3)``."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(a.shape + (3, 3))


def matrix_to_xyz_intrinsic(R: ArrayLike) -> Array:
    """Angles ``(..., 3)`` (rx, ry, rz) with ``R = Rx(rx) Ry(ry) Rz(rz)``: intrinsic X-Y-Z, as
    Staubli's pointRx and ABB's ``OrientZYX`` read the other way. ry is in [-pi/2, pi/2]; at
    gimbal lock (|ry| = pi/2) rz is set to 0.

    The z-y-x intrinsic angles (KUKA's A, B, C; FANUC's fixed X-Y-Z W, P, R in the other
    order) are :func:`matrix_to_rpy`: ``Rz(A) Ry(B) Rx(C)`` with A = yaw, B = pitch, C = roll.
    """
    R = np.asarray(R, dtype=float)
    sy = np.clip(R[..., 0, 2], -1.0, 1.0)
    ry = np.arcsin(sy)
    cy = np.sqrt(R[..., 0, 0] ** 2 + R[..., 0, 1] ** 2)
    lock = cy < 1e-12
    rx = np.where(
        lock, np.arctan2(R[..., 2, 1], R[..., 1, 1]), np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    )
    rz = np.where(lock, 0.0, np.arctan2(-R[..., 0, 1], R[..., 0, 0]))
    return np.stack([rx, ry, rz], axis=-1)


def inverse(T: ArrayLike) -> Array:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses R^T, not a general inverse)."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return homogeneous(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def axis_angle_to_matrix(axis: ArrayLike, angle: ArrayLike) -> Array:
    """Rodrigues' formula: rotation by ``angle`` about unit ``axis``; ``(..., 3, 3)``."""
    u = np.asarray(axis, dtype=float)
    a = np.asarray(angle, dtype=float)[..., None, None]
    K = skew(u)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)


def matrix_to_axis_angle(R: ArrayLike) -> tuple[Array, Array]:
    """Axis ``(..., 3)`` and angle ``(...)`` in [0, pi] of rotations; the axis is z at angle 0.

    Numerically robust near 0 and near pi (uses the symmetric part there).
    """
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    w = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin = 0.5 * np.linalg.norm(w, axis=-1)
    angle = np.arctan2(sin, cos)
    axis = np.zeros(R.shape[:-2] + (3,))
    axis[..., 2] = 1.0
    regular = sin > 1e-7
    axis = np.where(regular[..., None], w / np.maximum(2.0 * sin, 1e-300)[..., None], axis)
    # Near pi the antisymmetric part vanishes; the axis is the dominant column of (R + I) / 2.
    near_pi = (~regular) & (cos < 0.0)
    if np.any(near_pi):
        B = (R[near_pi] + np.eye(3)) / 2.0
        col = np.argmax(np.einsum("nii->ni", B), axis=-1)
        v = B[np.arange(B.shape[0]), :, col]
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        axis[near_pi] = v
    return axis, angle


def rotation_vector(R: Array) -> Array:
    """log of rotations ``R (B, 3, 3)`` as axis * angle ``(B, 3)``, accurate down to tiny angles
    (where an axis read from the antisymmetric part alone would lose its direction)."""
    w = 0.5 * np.stack(
        [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=-1
    )  # sin(angle) * axis
    sin = np.linalg.norm(w, axis=-1)
    cos = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    angle = np.arctan2(sin, cos)
    scale = np.where(sin > 1e-12, angle / np.maximum(sin, 1e-300), 1.0)
    out = w * scale[:, None]
    near_pi = cos < -0.99  # the antisymmetric part vanishes at pi: take the axis from R + I
    if np.any(near_pi):
        axis, ang = matrix_to_axis_angle(R[near_pi])
        out[near_pi] = axis * ang[:, None]
    return out


def skew(v: ArrayLike) -> Array:
    """Cross-product matrix ``[v]x`` of ``(..., 3)`` vectors; ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [z, -v[..., 2], v[..., 1], v[..., 2], z, -v[..., 0], -v[..., 1], v[..., 0], z], axis=-1
    ).reshape(v.shape[:-1] + (3, 3))


def pose_error(A: ArrayLike, B: ArrayLike) -> tuple[Array, Array]:
    """Position error (m) and rotation error (rad) between poses ``A`` and ``B``, ``(...)`` each."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    dp = np.linalg.norm(A[..., :3, 3] - B[..., :3, 3], axis=-1)
    _, angle = matrix_to_axis_angle(np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3])
    return dp, angle


def compose_all(A: Array, C: Array) -> Array:
    """``A[b] @ C[s]`` for every pair of rigid transforms ``A (B, 4, 4)`` and ``C (S, 4, 4)``:
    ``(B, S, 4, 4)``. One compiled loop (only the top three rows are multiplied out)."""
    A = np.ascontiguousarray(A, dtype=float).reshape(-1, 4, 4)
    C = np.ascontiguousarray(C, dtype=float).reshape(-1, 4, 4)
    out = np.empty((A.shape[0], C.shape[0], 4, 4))
    _compose_all(A, C, out)
    return out


def compose_rows(A: Array, C: Array) -> Array:
    """``A[b] @ C[b, m]`` for rigid transforms ``A (B, 4, 4)`` and ``C (B, ..., 4, 4)``: the shape
    of ``C``. Each row's transform times its own stack, as numpy's broadcast ``A[:, None] @ C``,
    in one compiled loop (only the top three rows are multiplied out)."""
    A = np.ascontiguousarray(A, dtype=float).reshape(-1, 4, 4)
    shape = np.shape(C)
    C = np.ascontiguousarray(C, dtype=float).reshape(A.shape[0], -1, 4, 4)
    out = np.empty(C.shape)
    _compose_rows(A, C, out)
    return out.reshape(shape)


def compose_along(A: Array, C: Array) -> Array:
    """``A[b, s] @ C[s]`` for rigid transforms ``A (B, S, 4, 4)`` and ``C (S, 4, 4)``:
    ``(B, S, 4, 4)``, as numpy's broadcast ``A @ C``, in one compiled loop."""
    A = np.ascontiguousarray(A, dtype=float)
    C = np.ascontiguousarray(C, dtype=float).reshape(-1, 4, 4)
    if A.ndim != 4 or A.shape[1] != C.shape[0]:
        raise ValueError(f"compose_along: A {A.shape} and C {C.shape} do not pair along S")
    out = np.empty(A.shape)
    _compose_along(A, C, out)
    return out


@kernel(inline="always")
def _rigid_product(a: Array, c: Array, out: Array) -> None:  # pragma: no cover - compiled
    """``out = a @ c`` for rigid transforms ``a``, ``c`` (4, 4): the top three rows multiplied
    out, the bottom row set to (0, 0, 0, 1)."""
    for r in range(3):
        for k in range(4):
            out[r, k] = a[r, 0] * c[0, k] + a[r, 1] * c[1, k] + a[r, 2] * c[2, k]
        out[r, 3] += a[r, 3]
    out[3, 0] = out[3, 1] = out[3, 2] = 0.0
    out[3, 3] = 1.0


@kernel
def _compose_along(A: Array, C: Array, out: Array) -> None:  # pragma: no cover - compiled
    for b in range(A.shape[0]):
        for s in range(A.shape[1]):
            _rigid_product(A[b, s], C[s], out[b, s])


@kernel
def _compose_rows(A: Array, C: Array, out: Array) -> None:  # pragma: no cover - compiled
    for b in range(C.shape[0]):
        for m in range(C.shape[1]):
            _rigid_product(A[b], C[b, m], out[b, m])


@kernel
def _compose_all(A: Array, C: Array, out: Array) -> None:  # pragma: no cover - compiled
    for b in range(A.shape[0]):
        for s in range(C.shape[0]):
            _rigid_product(A[b], C[s], out[b, s])
