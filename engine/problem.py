"""The numeric placement problem: robot, tool, path samples, bounds, constraints.

:func:`engine.boundary.build_problem` makes one from a validated job (``schemas.Job``);
everything downstream (objective, SUMT, certificate) sees only :class:`Problem`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import TypeVar

import numpy as np

from engine.collision import CollisionScene
from engine.constraints import Clearance, Constraint
from engine.coordination import Carried, Coordination
from engine.path import PathSamples, quadrature_samples
from engine.placement import PlacementVariables, part_matrices
from engine.robots.model import RobotModel
from engine.transforms import Array, compose_all, compose_along, inverse
from engine.tuning import Tuning

C = TypeVar("C", bound=Constraint)


@dataclass(frozen=True)
class SolverSettings:
    """Knobs of one solve; defaults are what a job gets when it names none.

    Attributes:
        seed: seed of every random choice (the solve is deterministic for a given seed).
        time_limit_s: wall-clock budget of the whole solve, subdivision included.
        branches: IK branches to search (None = all).
        certify_step_m, certify_step_rad: resolution of the certificate along the path.
        subdivide: split the path when no single placement is feasible (end of sec. 7.2).
        max_subpaths: most pieces a subdivided path may be cut into.
        joint_margin: rad kept from the joint limits while optimising, so that the exterior
            penalty's O(1/beta) residual violation still certifies inside the true limits.
        clearance_margin: m added to the safe distance while optimising, for the same reason.
        tuning: the engine's own constants (:class:`engine.tuning.Tuning`); a job sets none.
    """

    seed: int = 0
    time_limit_s: float = 60.0
    branches: tuple[int, ...] | None = None
    certify_step_m: float = 0.002
    certify_step_rad: float = float(np.deg2rad(1.0))
    subdivide: bool = True
    max_subpaths: int = 8
    joint_margin: float = 1e-3
    clearance_margin: float = 5e-4
    tuning: Tuning = field(default_factory=Tuning)


@dataclass(frozen=True)
class Problem:
    """Everything one placement search needs, in SI units.

    Attributes:
        robot: the arm.
        tcp: ``(4, 4)`` [tool]: the TCP in the flange frame (tool0).
        frames: ``(K, 4, 4)`` [point(k)]: the path frames in part coordinates.
        samples: quadrature samples of the path (eq. 10, 16, 20 integrals).
        variables: free / fixed placement variables and their bounds.
        constraints: what the placement must satisfy (:mod:`engine.constraints`): each one's
            penalty adds to F, each one is checked by the certificate, in this order.
        det_ref: typical |det J| of the robot (m^3), the scale for singularity floors.
        settings: solver settings.
        first_frame: index of ``frames[0]`` in the job's path (non-zero for subpaths).
        initial: the user's starting placement ``(6,)``, or None for the paper's start.
        coordination: the positioner that carries the part and how it moves (sec. 8.1), or
            None: the part stands still. With one, a placement is the positioner's base pose.
    """

    robot: RobotModel
    tcp: Array
    frames: Array
    samples: PathSamples
    variables: PlacementVariables
    constraints: tuple[Constraint, ...]
    det_ref: float
    settings: SolverSettings
    first_frame: int = 0
    initial: Array | None = None
    coordination: Coordination | None = None

    def constraint(self, kind: type[C]) -> C | None:
        """The problem's first constraint of type ``kind``, or None."""
        return next((c for c in self.constraints if isinstance(c, kind)), None)

    def without(self, kind: type[Constraint]) -> Problem:
        """The same problem without its constraints of type ``kind`` (e.g. collision-free
        ranking)."""
        return replace(
            self, constraints=tuple(c for c in self.constraints if not isinstance(c, kind))
        )

    @property
    def scene(self) -> CollisionScene | None:
        """The collision scene of the :class:`~engine.constraints.Clearance` constraint, or None
        without collision checking."""
        clearance = self.constraint(Clearance)
        return None if clearance is None else clearance.scene

    @cached_property
    def tcp_inverse(self) -> Array:
        """[tool]^-1, computed once per problem."""
        return inverse(self.tcp)

    def part_poses(self, X: Array) -> Array:
        """The placed frame of placements ``X (B, 6)``, ``(B, 4, 4)``: [part(Omega)] of eq. 2,
        or with a positioner [table_base]; :func:`engine.placement.part_matrices`, compiled
        for the optimiser's small batches."""
        return part_matrices(X).reshape(np.shape(X)[:-1] + (4, 4))

    def carry(self, X: Array, placed: Array, samples: PathSamples | None = None) -> Carried | None:
        """Where the positioner on bases ``placed (B, 4, 4)`` (of placements ``X``) puts the
        part along the path (eq. 29); None without a positioner."""
        if self.coordination is None:
            return None
        s = self.samples if samples is None else samples
        return self.coordination.carry(placed, s, np.asarray(X)[:, 6:])

    def full_placements(self, X6: Array) -> Array:
        """``(N, V)`` placements from Omega's six ``X6 (N, 6)``: with a positioner's free
        angles, where their search starts appended."""
        c = self.coordination
        if c is None or c.extra_variables == 0:
            return X6
        return np.concatenate([X6, c.start_extra(len(X6))], axis=1)

    def flange_targets(
        self, X: Array, samples: PathSamples | None = None, part_poses: Array | None = None
    ) -> Array:
        """[robot(k, r)] = [part][point(k)][D(r)][tool]^-1 (eq. 4, 7) for ``X (B, 6)``: ``(B, S, 4, 4)``.

        ``part_poses`` may pass the part's pose: ``(B, 4, 4)`` when it stands still
        (:meth:`part_poses`), ``(B, S, 4, 4)`` per sample when a positioner carries it
        (:meth:`carry`); by default it is computed.
        """
        s = self.samples if samples is None else samples
        if part_poses is None:
            placed = self.part_poses(X)
            carried = self.carry(X, placed, s)
            part_poses = placed if carried is None else carried.part
        flange = s.flange_poses(self.tcp_inverse)
        if part_poses.ndim == 4:
            return compose_along(part_poses, flange)
        return compose_all(part_poses, flange)

    def coarse(self, max_segments: int) -> Problem:
        """The same problem sampled on at most ``max_segments`` chords of the path.

        Every k-th frame is kept (the first and last always), with the same quadrature per
        chord. The objective on the chords approximates the full one closely enough to rank
        branches and starting points at a fraction of the cost; certification and the final
        SUMT always use the full path.
        """
        K = len(self.frames)
        if max_segments >= K - 1:
            return self
        keep = np.unique(np.round(np.linspace(0, K - 1, max_segments + 1)).astype(int))
        return replace(
            self,
            samples=quadrature_samples(self.frames[keep], _per_segment(self.samples)),
            coordination=None if self.coordination is None else self.coordination.on_chords(keep),
        )

    def subpath(self, first: int, last: int) -> Problem:
        """The same problem on frames ``first..last`` (inclusive, indices into ``self.frames``)."""
        frames = self.frames[first : last + 1]
        per_segment = _per_segment(self.samples)
        variables, initial = self.variables, self.initial
        c = self.coordination
        if c is not None and c.extra_variables:  # keep the angles of the subpath's frames
            n = c.positioner.n_joints
            columns = np.concatenate([np.arange(6), 6 + np.arange(first * n, (last + 1) * n)])
            variables = variables.take(columns)
            initial = None if initial is None else initial[columns]
        return replace(
            self,
            frames=frames,
            variables=variables,
            initial=initial,
            samples=quadrature_samples(frames, per_segment),
            first_frame=self.first_frame + first,
            coordination=None
            if self.coordination is None
            else self.coordination.at_frames(np.arange(first, last + 1)),
        )


def _per_segment(samples: PathSamples) -> int:
    """Quadrature nodes per segment of a sample set built by :func:`quadrature_samples`."""
    counts = np.bincount(samples.segment)
    n = int(counts[-1])
    # With shared ends, segment 0 holds all n nodes and later segments n - 1.
    return int(counts[0]) if len(counts) > 1 and counts[0] != counts[-1] else n


def reference_manipulability(robot: RobotModel, count: int = 512, seed: int = 0) -> float:
    """Median |det J| (or sqrt det J J^T) over random joint values within limits (m^3).

    Gives the robot's own scale, so thresholds on det J mean the same for a UR3 and a KR 1000.
    """
    from engine.kinematics.chain import manipulability_measure

    rng = np.random.default_rng(seed)
    lo = np.maximum(robot.lower, -np.pi)
    hi = np.minimum(robot.upper, np.pi)
    q = rng.uniform(lo, hi, size=(count, robot.n_joints))
    return float(np.median(manipulability_measure(robot.chain.jacobian(q))))
