"""The tool path on the part: drive transforms between path frames (eq. 3-7), sampling, quadrature.

Between path frames k and k+1 the tool moves by the drive transform of Paul and Zhang:

    D(r) = Trans(r * dp) Rot(u, r * phi),   r in [0, 1],   D(1) = point(k)^-1 point(k+1)   (eq. 6)

a straight line in position with the orientation turned about one fixed axis ``u`` (both in the
frame of point k). This is not the SE(3) screw ``exp6(r log6(D(1)))``, whose translation bends
when the rotation is not zero.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from engine.transforms import (
    Array,
    Index,
    axis_angle_to_matrix,
    homogeneous,
    inverse,
    matrix_to_axis_angle,
)

#: r (or the weight) of node i of segment k, for arrays of k and i.
NodeRule = Callable[[Index, Index], Array]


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


@functools.lru_cache(maxsize=32)
def lobatto_rule(n: int) -> tuple[Array, Array]:
    """Quadrature nodes and weights on [0, 1] for the integrals over r (eq. 10, 16, 20).

    ``n >= 2`` gives Gauss-Lobatto rules (nodes include r = 0 and r = 1, so the path frames are
    themselves samples and neighbouring segments share them; n = 2 is the trapezoidal rule, n = 3
    Simpson's). ``n = 1`` is the midpoint rule. Weights sum to 1.

    Computed once per ``n`` (numpy's Legendre polynomials take 65 us, paid by every coarse
    path of every solve otherwise); the arrays are read-only, being shared.
    """
    if n < 1:
        raise ValueError(f"need at least one quadrature node, got {n}")
    if n == 1:
        nodes, weights = np.array([0.5]), np.array([1.0])
    else:
        # Interior Lobatto nodes: the roots of P'_{n-1}; weights 2 / (n (n-1) P_{n-1}(x)^2).
        P = np.polynomial.legendre.Legendre.basis(n - 1)
        interior = np.sort(P.deriv().roots().real) if n > 2 else np.array([])
        x = np.concatenate([[-1.0], interior, [1.0]])
        nodes, weights = (x + 1.0) / 2.0, 2.0 / (n * (n - 1) * P(x) ** 2) / 2.0
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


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

    segment: Index
    r: Array
    poses: Array
    weights: Array

    def __len__(self) -> int:
        return int(self.r.shape[0])

    def flange_poses(self, tcp_inverse: Array) -> Array:
        """``(S, 4, 4)`` [point(k)][D(r)][tool]^-1, the flange's pose in part coordinates at
        every sample (eq. 4 without the part), for the tool ``tcp_inverse`` = [tool]^-1.
        Kept per tool: the optimiser asks for it at every evaluation of the same samples."""
        key = tcp_inverse.tobytes()
        cache: dict[bytes, Array] = self.__dict__.setdefault("_flange_poses", {})
        found = cache.get(key)
        if found is None:
            found = cache[key] = self.poses @ tcp_inverse
        return found


def _drives(frames: Array) -> tuple[Array, Array, Array]:
    """Every segment's drive transform (eq. 6) at once: ``dp (K-1, 3)``, ``axis (K-1, 3)`` and
    ``angle (K-1,)``, as in :meth:`DriveTransform.between`."""
    frames = np.asarray(frames, dtype=float)
    D1 = inverse(frames[:-1]) @ frames[1:]
    axis, angle = matrix_to_axis_angle(D1[:, :3, :3])
    return D1[:, :3, 3].copy(), axis, angle


def _poses(frames: Array, drives: tuple[Array, Array, Array], segment: Index, r: Array) -> Array:
    """[point(k)][D(r)] for arrays of segment indices and r values; ``(S, 4, 4)`` (eq. 3)."""
    dp, axis, angle = drives
    D = homogeneous(
        axis_angle_to_matrix(axis[segment], r * angle[segment]), r[:, None] * dp[segment]
    )
    return np.asarray(frames, dtype=float)[segment] @ D


def path_poses(frames: Array, segment: Index, r: Array) -> Array:
    """[point(k)][D(r)] (eq. 3) at samples given by segment ``k (S,)`` and ``r (S,)``: ``(S, 4, 4)``
    in part coordinates, the same poses :class:`PathSamples` carries for its own samples."""
    segment = np.asarray(segment, dtype=np.int64)
    return _poses(frames, _drives(frames), segment, np.asarray(r, dtype=float))


def _shared_end_samples(
    steps: Index, nodes: NodeRule, weights: NodeRule
) -> tuple[Index, Array, Array]:
    """Segment index, r and weight of every sample when segment k carries ``nodes[k]`` (its
    ``steps[k] + 1`` nodes on [0, 1], both ends included) with ``weights[k]``, and r = 0 of
    segment k > 0 is r = 1 of segment k - 1: one sample carrying both weights."""
    counts = steps.copy()
    counts[0] += 1
    segment = np.repeat(np.arange(len(steps)), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])  # where each segment's samples start
    # Node index within its segment: 0..steps for segment 0, 1..steps for the others.
    index = np.arange(len(segment)) - first[segment] + (segment > 0)
    r = nodes(segment, index)
    w = weights(segment, index)
    # The shared r = 0 of segment k adds its weight to the last sample of segment k - 1.
    if len(steps) > 1:
        w[first[1:] - 1] += weights(np.arange(1, len(steps)), np.zeros(len(steps) - 1, int))
    return segment, r, w


def quadrature_samples(frames: Array, per_segment: int) -> PathSamples:
    """Samples and weights of the quadrature rule with ``per_segment`` nodes on every segment."""
    drives = _drives(frames)
    nodes, weights = lobatto_rule(per_segment)
    K = len(drives[2])
    if per_segment >= 2:
        segment, r, w = _shared_end_samples(
            np.full(K, per_segment - 1), lambda k, i: nodes[i], lambda k, i: weights[i].copy()
        )
    else:
        segment = np.repeat(np.arange(K), per_segment)
        r = np.tile(nodes, K)
        w = np.tile(weights, K)
    return PathSamples(segment, r, _poses(frames, drives, segment, r), w)


def fine_sample_count(frames: Array, step_m: float, step_rad: float) -> float:
    """How many samples :func:`fine_samples` would make (cheap: no poses are computed).

    A float, ``inf`` when a step is so small (or zero) that the count does not fit a number.
    """
    dp, _, angle = _drives(frames)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        per = np.maximum(np.divide(np.linalg.norm(dp, axis=-1), step_m), np.divide(angle, step_rad))
        steps = np.where(np.isfinite(per), np.maximum(1.0, np.ceil(per - 1e-9)), np.inf)
    return float(1.0 + np.sum(steps))


def fine_samples(frames: Array, step_m: float, step_rad: float) -> PathSamples:
    """Samples every ``step_m`` of travel and every ``step_rad`` of tool rotation, ends included.

    Used to certify a placement on the whole path, not only at the quadrature nodes. The
    weights are those of the trapezoidal rule, so integrals over these samples are comparable.
    """
    drives = _drives(frames)
    dp, _, angle = drives
    per = np.maximum(np.linalg.norm(dp, axis=-1) / step_m, angle / step_rad)
    steps = np.maximum(1, np.ceil(per - 1e-9)).astype(int)

    def weight(k: Index, i: Index) -> Array:
        return np.where((i == 0) | (i == steps[k]), 0.5, 1.0) / steps[k]

    def node(k: Index, i: Index) -> Array:  # np.linspace(0, 1, steps + 1)[i], bit for bit
        return np.where(i == steps[k], 1.0, i * (1.0 / steps[k]))

    segment, r, w = _shared_end_samples(steps, node, weight)
    return PathSamples(segment, r, _poses(frames, drives, segment, r), w)
