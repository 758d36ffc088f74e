"""Serial kinematic chain: forward kinematics and the geometric Jacobian, batched over samples.

A chain of ``n`` revolute joints is stored the way URDF and pinocchio store it: joint ``i`` sits at
a fixed placement ``origins[i]`` in the frame of link ``i-1`` and turns about the unit ``axes[i]``
of its own frame; the flange (``tool0``, REP-199) is a fixed placement in the last link's frame:

    F_0 = I (robot base),  F_i = F_{i-1} @ origins[i-1] @ Rot(axes[i-1], q_i),  F_{n+1} = F_n @ flange

pinocchio is the reference implementation (``engine.robots.model`` builds a ``pin.Model`` from the
same numbers and the tests compare both); this version evaluates a whole batch of samples per
call, which is what the optimiser's objective needs (docs/architecture.md: batch the work), the frames as a
compiled loop (:mod:`engine.compiled`) and the Jacobian in numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.compiled import kernel
from engine.transforms import Array, skew


@dataclass(frozen=True)
class SerialChain:
    """Fixed geometry of a serial revolute chain (metres, radians).

    Attributes:
        origins: ``(n, 4, 4)`` placement of joint i in the frame of link i-1.
        axes: ``(n, 3)`` unit rotation axis of joint i in its own frame.
        flange: ``(4, 4)`` placement of ``tool0`` in the frame of link n.
    """

    origins: Array
    axes: Array
    flange: Array

    @property
    def n_joints(self) -> int:
        return int(self.origins.shape[0])

    def frames(self, q: Array) -> Array:
        """Frames of every link, ``(..., n + 2, 4, 4)``: base, link 1..n, tool0 (all in base).

        With Rodrigues' formula Rot(a, q) = I + sin q [a]x + (1 - cos q) [a]x^2, the joint's
        placement times its rotation is ``origin @ Rot = A + sin q B + (1 - cos q) C`` with
        constant 4x4 matrices A, B, C per joint (:meth:`_rodrigues_terms`), so each joint
        costs one product with the frame before it. One compiled loop over the samples.
        """
        flat, lead = self._flat(q)
        n = self.n_joints
        out = np.empty((flat.shape[0], n + 2, 4, 4))
        _frames(flat, *self._rodrigues_terms(), np.array(self.flange, dtype=float), out)
        return out.reshape(lead + (n + 2, 4, 4))

    def _flat(self, q: Array) -> tuple[Array, tuple[int, ...]]:
        """Joint values ``q (..., n)`` as one contiguous ``(M, n)`` stack, and the lead shape."""
        q = np.asarray(q, dtype=float)
        return np.ascontiguousarray(q.reshape(-1, self.n_joints)), q.shape[:-1]

    def _rodrigues_terms(self) -> tuple[Array, Array, Array]:
        """``(n, 4, 4)`` each: origin, origin @ [a]x and origin @ [a]x^2 (rotation block only)."""
        cached = self.__dict__.get("_terms")
        if cached is None:
            n = self.n_joints
            K = np.zeros((n, 4, 4))
            K[:, :3, :3] = skew(self.axes)
            A = np.asarray(self.origins, dtype=float).copy()
            B = A @ K
            C = A @ K @ K
            cached = (A, B, C)
            object.__setattr__(self, "_terms", cached)
        return cached

    def forward(self, q: Array) -> Array:
        """Pose of ``tool0`` in the base frame, ``(..., 4, 4)``: the last of :meth:`frames`,
        by the same products, without storing the links' frames (a start's thousands of
        candidate poses need only the flange's)."""
        flat, lead = self._flat(q)
        out = np.empty((flat.shape[0], 4, 4))
        _flange(flat, *self._rodrigues_terms(), np.array(self.flange, dtype=float), out)
        return out.reshape(lead + (4, 4))

    def jacobian(self, q: Array, frames: Array | None = None) -> Array:
        """Geometric Jacobian of ``tool0`` in the base frame, ``(..., 6, n)`` (eq. 9).

        Rows are (linear; angular) velocity of the tool0 origin: column i is
        ``[z_i x (p_e - o_i); z_i]`` with ``z_i`` joint i's axis and ``o_i`` its origin in base.
        ``frames`` may pass the result of :meth:`frames` to avoid recomputing it.
        """
        F = self.frames(q) if frames is None else frames
        n = self.n_joints
        z = np.matmul(F[..., 1 : n + 1, :3, :3], self.axes[:, :, None])[..., 0]  # (..., n, 3)
        d = F[..., n + 1, None, :3, 3] - F[..., 1 : n + 1, :3, 3]  # p_e - o_i
        J = np.empty(F.shape[:-3] + (6, n))
        # z x d written out: np.cross on stacks of 3-vectors costs several times more.
        J[..., 0, :] = z[..., 1] * d[..., 2] - z[..., 2] * d[..., 1]
        J[..., 1, :] = z[..., 2] * d[..., 0] - z[..., 0] * d[..., 2]
        J[..., 2, :] = z[..., 0] * d[..., 1] - z[..., 1] * d[..., 0]
        J[..., 3:, :] = np.swapaxes(z, -1, -2)
        return J


def manipulability_measure(J: Array) -> Array:
    """|det J| for square Jacobians, sqrt(det(J J^T)) for redundant ones (eq. 10's integrand).

    Both are the volume of the manipulability ellipsoid up to a constant [Yoshikawa85]; neither
    depends on the frame the Jacobian is written in, but both scale with length^3 (use metres).
    """
    J = np.asarray(J, dtype=float)
    if J.shape[-1] == J.shape[-2]:
        return np.abs(np.linalg.det(J))
    return np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, -1, -2)), 0.0))


@kernel
def _frames(
    q: Array, A: Array, B: Array, C: Array, flange: Array, out: Array
) -> None:  # pragma: no cover - compiled; tested through frames
    """:meth:`SerialChain.frames` of ``q (M, n)`` into ``out (M, n + 2, 4, 4)``."""
    M, n = q.shape
    joint = np.empty((3, 4))
    for m in range(M):
        link_frames(q[m], A, B, C, flange, out[m], joint)
        for i in range(n + 2):
            out[m, i, 3, 0] = out[m, i, 3, 1] = out[m, i, 3, 2] = 0.0
            out[m, i, 3, 3] = 1.0


@kernel
def _flange(
    q: Array, A: Array, B: Array, C: Array, flange: Array, out: Array
) -> None:  # pragma: no cover - compiled; tested through forward
    """:meth:`SerialChain.forward` of ``q (M, n)`` into ``out (M, 4, 4)``: :func:`link_frames`
    per sample into one scratch chain, its tool0 copied out."""
    M, n = q.shape
    joint = np.empty((3, 4))
    F = np.empty((n + 2, 3, 4))
    for m in range(M):
        link_frames(q[m], A, B, C, flange, F, joint)
        for r in range(3):
            for c in range(4):
                out[m, r, c] = F[n + 1, r, c]
        out[m, 3, 0] = out[m, 3, 1] = out[m, 3, 2] = 0.0
        out[m, 3, 3] = 1.0


@kernel
def link_frames(
    q: Array, A: Array, B: Array, C: Array, flange: Array, F: Array, joint: Array
) -> None:  # pragma: no cover - compiled; tested through frames
    """The top three rows of every frame of one sample ``q (n,)`` into ``F (n + 2, >= 3, 4)``:
    F_0 = I, F_i = F_{i-1} (A_i + sin q_i B_i + (1 - cos q_i) C_i), tool0 = F_n flange.
    Every factor is a rigid transform (B and C are zero outside the rotation block), so only
    those rows are multiplied out; ``joint (3, 4)`` is scratch. For the compiled loops here
    and in :mod:`engine.kinematics.numerical`."""
    n = q.shape[0]
    for r in range(3):
        for c in range(4):
            F[0, r, c] = 1.0 if r == c else 0.0
    for i in range(n + 1):
        if i < n:
            s, v = math.sin(q[i]), 1.0 - math.cos(q[i])
            for r in range(3):
                for c in range(4):
                    joint[r, c] = A[i, r, c] + s * B[i, r, c] + v * C[i, r, c]
        else:
            for r in range(3):
                for c in range(4):
                    joint[r, c] = flange[r, c]
        for r in range(3):
            for c in range(4):
                F[i + 1, r, c] = (
                    F[i, r, 0] * joint[0, c] + F[i, r, 1] * joint[1, c] + F[i, r, 2] * joint[2, c]
                )
            F[i + 1, r, 3] += F[i, r, 3]
