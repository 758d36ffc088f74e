"""Coordinated motion: the positioner carries the part while the robot welds (sec. 8.1, eq. 29).

With a positioner the placement vector Omega is the pose of the positioner's base in the robot
base frame, [table_base]. At every sample of the path the positioner's angles theta put the part
at

    [part(k, r)] = [table_base][py_table(theta(k, r))][fixture]                    (eq. 29)

and the robot follows ``[part][point(k)][D(r)][tool]^-1`` as without one (eq. 4, 7). The angles
are either the down-hand closed form (:func:`engine.positioners.down_hand.down_hand_angles`,
eq. 25-28: the path frame's z, the torch's approach axis, along gravity; one of its solutions,
the positioner branch, held along the path), or the user's: fixed, or given per path frame and
linear in r between frames.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from engine.path import PathSamples
from engine.positioners.down_hand import (
    branch_count,
    down_hand_angles,
    gravity_deviation,
    gravity_in,
)
from engine.positioners.model import PositionerModel
from engine.transforms import (
    Array,
    Index,
    axis_angle_to_matrix,
    compose_all,
    compose_rows,
    inverse,
)


@dataclass(frozen=True)
class Carried:
    """Where the positioner puts the part along the path, for a batch of B placements.

    Attributes:
        part: ``(B, S, 4, 4)`` [part(k, r)] in the robot base frame (eq. 29).
        theta: ``(B, S, n)`` the positioner's angles.
        deviation: ``(B, S)`` angle (rad) between the approach axis and gravity.
        carriers: ``(B, S, n + 1, 4, 4)`` the positioner's base and links in the robot base
            frame (they carry its collision boxes).
    """

    part: Array
    theta: Array
    deviation: Array
    carriers: Array

    def row(self, b: int) -> Carried:
        """Placement ``b``'s: the same arrays without the batch axis (``(S, ...)``)."""
        return Carried(self.part[b], self.theta[b], self.deviation[b], self.carriers[b])

    def later(self) -> Carried:
        """Samples 1.. of a single placement's (for checks between neighbouring samples)."""
        return Carried(self.part[1:], self.theta[1:], self.deviation[1:], self.carriers[1:])


@dataclass(frozen=True)
class Coordination:
    """The positioner of a problem and how its angles follow the path.

    Attributes:
        positioner: the positioner model.
        fixture: ``(4, 4)`` the part frame in the faceplate frame.
        gravity: ``(3,)`` unit direction of gravity in the robot base frame.
        down_hand: whether the angles are the down-hand closed form (else ``per_frame``).
        tolerance: rad, the largest approach-axis deviation from gravity the certificate
            accepts (down-hand only).
        per_frame: ``(K, n)`` the user's angles at the problem's path frames (fixed: the same
            row K times; free: where the search starts); None for down-hand.
        free: the angles at the path frames are decision variables: placements carry them
            after Omega's six, ``X[:, 6:]`` = the ``(K, n)`` table row by row.
        branch: the down-hand solution held along the path (0 or 1; 0 for a turntable).
        chords: the rows of ``per_frame`` at the ends of the samples' segments when the
            samples run on chords of the path (:meth:`engine.problem.Problem.coarse`); None:
            the samples' segments are the path's.
    """

    positioner: PositionerModel
    fixture: Array
    gravity: Array
    down_hand: bool
    tolerance: float
    per_frame: Array | None = None
    branch: int = 0
    chords: Index | None = None
    free: bool = False

    @property
    def extra_variables(self) -> int:
        """How many decision variables the positioner adds to a placement (free mode)."""
        return 0 if not self.free or self.per_frame is None else int(self.per_frame.size)

    def extra_names(self) -> tuple[str, ...]:
        """The added variables' names: ``positioner.angles[k].<axis>``."""
        if self.per_frame is None:
            return ()
        axes = self.positioner.joint_names
        return tuple(
            f"positioner.angles[{k}].{a}" for k in range(len(self.per_frame)) for a in axes
        )

    def start_extra(self, count: int) -> Array:
        """``(count, m)`` the added variables where the search starts: the user's table, or
        the middle of each axis' range within one turn."""
        if self.extra_variables == 0:
            return np.zeros((count, 0))
        assert self.per_frame is not None
        return np.tile(self.per_frame.reshape(-1), (count, 1))

    @property
    def branches(self) -> int:
        """How many positioner branches the search tries: 2 for down-hand on a 2-axis table."""
        return branch_count(self.positioner) if self.down_hand else 1

    def with_branch(self, branch: int) -> Coordination:
        """The same coordination holding down-hand solution ``branch``."""
        if not 0 <= branch < self.branches:
            raise ValueError(f"positioner branch {branch}; there are {self.branches}")
        return replace(self, branch=branch)

    def at_frames(self, keep: Index) -> Coordination:
        """The coordination of the path made of frames ``keep`` only (a subpath)."""
        if self.per_frame is None:
            return self
        return replace(self, per_frame=self.per_frame[keep], chords=None)

    def on_chords(self, keep: Index) -> Coordination:
        """The coordination of samples on the chords between frames ``keep`` of the same path."""
        return replace(self, chords=keep)

    def approach(self, samples: PathSamples) -> Array:
        """``(S, 3)`` the path frames' z axes (the torch's approach) in faceplate coordinates."""
        return samples.poses[:, :3, 2] @ self.fixture[:3, :3].T

    def _angles(
        self, base: Array, samples: PathSamples, u: Array, extra: Array | None
    ) -> tuple[Array, Array | None]:
        """``theta (B, S, n)`` for positioner bases ``base (B, 4, 4)`` (``u``: the approach
        axes, ``extra (B, m)``: the placements' added variables in free mode), and the down-hand
        closed form's deviation from gravity ``(B, S)``; None for the user's angles, whose
        deviation follows from the faceplate's pose (:meth:`carry`)."""
        if self.down_hand:
            return down_hand_angles(self.positioner, base, u, self.gravity, self.branch)
        assert self.per_frame is not None
        B, (K, n) = len(base), self.per_frame.shape
        if self.free:
            assert extra is not None and extra.shape[-1] == K * n, "free angles missing"
            table = np.asarray(extra, float).reshape(B, K, n)
        else:
            table = np.broadcast_to(self.per_frame, (B, K, n))
        if self.chords is not None:
            table = table[:, self.chords]
        seg, r = samples.segment, samples.r[None, :, None]
        last = table.shape[1] - 1
        theta = (1.0 - r) * table[:, seg] + r * table[:, np.minimum(seg + 1, last)]
        return theta, None

    def _shared_angles(self, base: Array) -> bool:
        """Whether one row's angles are every row's: down-hand angles depend on a base only
        through gravity in its frame (eq. 25-28), so bases whose ``R^T g`` agree to the bit
        get the same angles to the bit (the user's fixed angles are shared as they are; free
        ones are each row's own)."""
        if len(base) < 2:
            return False
        if not self.down_hand:
            return not self.free
        bits = gravity_in(base, self.gravity).view(np.int64)
        return bool(np.all(bits == bits[0]))

    def carry(self, base: Array, samples: PathSamples, extra: Array | None = None) -> Carried:
        """Where the positioner on bases ``base (B, 4, 4)`` puts the part along ``samples``
        (``extra``: the placements' added variables, free mode). The positioner's frames are
        computed once: its carriers and its faceplate (the last of them) come from them."""
        u = self.approach(samples)
        if self._shared_angles(base):
            # Every base sees gravity alike (a base that only turns about it): one row's
            # angles hold for all, and its positioner frames are placed on every base.
            theta, deviation = self._angles(base[:1], samples, u, extra)
            own = self.positioner.frames(theta[0])  # (S, n + 2, 4, 4)
            placed = compose_all(base, own.reshape(-1, 4, 4)).reshape((len(base),) + own.shape)
            theta = theta.repeat(len(base), axis=0)
            deviation = None if deviation is None else deviation.repeat(len(base), axis=0)
        else:
            theta, deviation = self._angles(base, samples, u, extra)
            placed = compose_rows(base, self.positioner.frames(theta))  # base, links, faceplate
        plate = placed[..., -1, :, :]  # [table_base][faceplate(theta)], (B, S, 4, 4)
        if deviation is None:  # angle between R_base R_faceplate(theta) u and gravity
            deviation = gravity_deviation(plate, u, self.gravity)
        part = compose_all(plate, self.fixture[None]).reshape(plate.shape)
        return Carried(part, theta, deviation, placed[..., :-1, :, :])

    def base_for(self, part: Array, theta: Array) -> Array:
        """``(N, 4, 4)`` the positioner bases that put the part at ``part (N, 4, 4)`` with the
        angles ``theta (n,)``: eq. 29 solved for [table_base]."""
        carried = self.positioner.faceplate(theta) @ self.fixture
        return compose_all(part, inverse(carried)[None]).reshape(np.shape(part))

    def start_angles(self) -> Array:
        """``(n,)`` the angles the initial location assumes at the middle of the path: the user's
        there (or where free angles start), or (down-hand) the middle of each axis' range
        within one turn."""
        if self.per_frame is not None:
            return self.per_frame[len(self.per_frame) // 2]
        lo = np.maximum(self.positioner.lower, -np.pi)
        hi = np.minimum(self.positioner.upper, np.pi)
        return (lo + hi) / 2.0

    def align_torch(self, torch: Array) -> Array:
        """``(N, 4, 4)`` torch poses turned about their TCP so that the approach axis (z) lies
        along gravity, by the smallest rotation: the paper's initial feasible point for
        down-hand welding (sec. 8.1). Unchanged without down-hand."""
        if not self.down_hand:
            return torch
        z = torch[:, :3, 2]
        axis = np.cross(z, self.gravity)
        s = np.linalg.norm(axis, axis=-1)
        # z against gravity: any axis across it does; the torch's own x.
        axis = np.where(s[:, None] > 1e-12, axis / np.maximum(s, 1e-300)[:, None], torch[:, :3, 0])
        R = axis_angle_to_matrix(axis, np.arctan2(s, np.clip(z @ self.gravity, -1.0, 1.0)))
        out = torch.copy()
        out[:, :3, :3] = R @ torch[:, :3, :3]
        return out
