"""The tool path on the part: drive transforms between path frames (eq. 3-7), sampling, quadrature.

Between path frames k and k+1 the tool moves by the drive transform of Paul and Zhang:

    D(r) = Trans(r * dp) Rot(u, r * phi),   r in [0, 1],   D(1) = point(k)^-1 point(k+1)   (eq. 6)

a straight line in position with the orientation turned about one fixed axis ``u`` (both in the
frame of point k). This is not the SE(3) screw ``exp6(r log6(D(1)))``, whose translation bends
when the rotation is not zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.transforms import Array, axis_angle_to_matrix, homogeneous, inverse, matrix_to_axis_angle


@dataclass(frozen=True)
class DriveTransform:
    """Drive transform of one path segment (eq. 6): ``D(r) = Trans(r dp) Rot(u, r angle)``.

    Attributes:
        dp: ``(3,)`` translation from point k to point k+1, in the frame of point k (m).
        axis: ``(3,)`` unit rotation axis in the frame of point k.
        angle: rotation angle in [0, pi] (rad).
    """

    dp: Array
    axis: Array
    angle: float

    @classmethod
    def between(cls, start: Array, end: Array) -> DriveTransform:
        """Drive transform taking frame ``start`` to frame ``end`` (both ``(4, 4)``), eq. 6."""
        D1 = inverse(start) @ end
        axis, angle = matrix_to_axis_angle(D1[:3, :3])
        return cls(dp=D1[:3, 3].copy(), axis=axis, angle=float(angle))

    def at(self, r: Array) -> Array:
        """``D(r)`` for ``r (...)`` in [0, 1]; ``(..., 4, 4)``."""
        r = np.asarray(r, dtype=float)
        return homogeneous(axis_angle_to_matrix(self.axis, r * self.angle), r[..., None] * self.dp)

    @property
    def length(self) -> float:
        """Length of the straight line travelled by the tool point (m)."""
        return float(np.linalg.norm(self.dp))


def lobatto_rule(n: int) -> tuple[Array, Array]:
    """Quadrature nodes and weights on [0, 1] for the integrals over r (eq. 10, 16, 20).

    ``n >= 2`` gives Gauss-Lobatto rules (nodes include r = 0 and r = 1, so the path frames are
    themselves samples and neighbouring segments share them; n = 2 is the trapezoidal rule, n = 3
    Simpson's). ``n = 1`` is the midpoint rule. Weights sum to 1.
    """
    if n < 1:
        raise ValueError(f"need at least one quadrature node, got {n}")
    if n == 1:
        return np.array([0.5]), np.array([1.0])
    # Interior Lobatto nodes are the roots of P'_{n-1}; weights 2 / (n (n-1) P_{n-1}(x)^2) on [-1, 1].
    P = np.polynomial.legendre.Legendre.basis(n - 1)
    interior = np.sort(P.deriv().roots().real) if n > 2 else np.array([])
    x = np.concatenate([[-1.0], interior, [1.0]])
    w = 2.0 / (n * (n - 1) * P(x) ** 2)
    return (x + 1.0) / 2.0, w / 2.0


@dataclass(frozen=True)
class PathSamples:
    """Samples of the whole path at which the integrands are evaluated.

    Attributes:
        segment: ``(S,)`` index k of the segment (0-based) each sample lies on.
        r: ``(S,)`` drive parameter in [0, 1] on that segment.
        poses: ``(S, 4, 4)`` [point(k)][D(r)] in part coordinates: where the TCP must be.
        weights: ``(S,)`` quadrature weights; sum over samples of ``w * f`` approximates
            sum over segments of the integral of f over r (eq. 10). A frame shared by two
            segments carries both segments' end weights.
    """

    segment: Array
    r: Array
    poses: Array
    weights: Array

    def __len__(self) -> int:
        return int(self.r.shape[0])


def drive_transforms(frames: Array) -> list[DriveTransform]:
    """Drive transform of every segment of the path given by frames ``(K, 4, 4)``."""
    return [DriveTransform.between(frames[k], frames[k + 1]) for k in range(len(frames) - 1)]


def path_poses(frames: Array, drives: list[DriveTransform], segment: Array, r: Array) -> Array:
    """[point(k)][D(r)] for arrays of segment indices and r values; ``(S, 4, 4)`` (eq. 3)."""
    segment = np.asarray(segment, dtype=int)
    r = np.asarray(r, dtype=float)
    out = np.empty((len(r), 4, 4))
    for k in np.unique(segment):
        sel = segment == k
        out[sel] = frames[k] @ drives[k].at(r[sel])
    return out


def quadrature_samples(frames: Array, per_segment: int) -> PathSamples:
    """Samples and weights of the quadrature rule with ``per_segment`` nodes on every segment."""
    drives = drive_transforms(frames)
    nodes, weights = lobatto_rule(per_segment)
    shared = per_segment >= 2
    seg_list, r_list, w_list = [], [], []
    for k in range(len(drives)):
        for i, (rn, wn) in enumerate(zip(nodes, weights)):
            if shared and k > 0 and i == 0:
                w_list[-1] += wn  # r = 0 of segment k is r = 1 of segment k-1
                continue
            seg_list.append(k)
            r_list.append(rn)
            w_list.append(wn)
    segment = np.array(seg_list, dtype=int)
    r = np.array(r_list, dtype=float)
    return PathSamples(segment, r, path_poses(frames, drives, segment, r), np.array(w_list))


def fine_sample_count(frames: Array, step_m: float, step_rad: float) -> float:
    """How many samples :func:`fine_samples` would make (cheap: no poses are computed).

    A float, ``inf`` when a step is so small (or zero) that the count does not fit a number.
    """
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        total = 1.0
        for d in drive_transforms(frames):
            per = max(np.divide(d.length, step_m), np.divide(d.angle, step_rad))
            total += max(1.0, float(np.ceil(per - 1e-9))) if np.isfinite(per) else np.inf
    return total


def fine_samples(frames: Array, step_m: float, step_rad: float) -> PathSamples:
    """Samples every ``step_m`` of travel and every ``step_rad`` of tool rotation, ends included.

    Used to certify a placement on the whole path, not only at the quadrature nodes. The
    weights are those of the trapezoidal rule, so integrals over these samples are comparable.
    """
    drives = drive_transforms(frames)
    seg_list, r_list, w_list = [], [], []
    for k, d in enumerate(drives):
        steps = max(1, int(np.ceil(max(d.length / step_m, d.angle / step_rad) - 1e-9)))
        rs = np.linspace(0.0, 1.0, steps + 1)
        start = 0 if k == 0 else 1
        if k > 0:
            w_list[-1] += 0.5 / steps
        for i in range(start, steps + 1):
            seg_list.append(k)
            r_list.append(rs[i])
            w_list.append((0.5 if i in (0, steps) else 1.0) / steps)
    segment = np.array(seg_list, dtype=int)
    r = np.array(r_list, dtype=float)
    return PathSamples(segment, r, path_poses(frames, drives, segment, r), np.array(w_list))
