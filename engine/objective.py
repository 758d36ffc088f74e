"""The objective of the placement search: manipulability (eq. 10) plus penalties (eq. 16, 20-23).

For placements Omega (a batch ``X (B, 6)``) and one IK branch:

    f_m    = sum_k  int_0^1 |1 / det J(k, r)| dr                      (eq. 10)
    f_j    = sum_k  int_0^1 sum_l (theta_l - theta_l^+-)^2 delta(l) dr  (eq. 16)
    f_ca   = sum_k  int_0^1 sum_pairs P_ca dr                          (eq. 20)
    f_u    = sum_i (violation of the user bound i)^2                    (eq. 22)
    f_reach= sum_k  int_0^1 residual^2 dr   over samples out of reach
    F      = f_m + beta * (f_j + f_ca + f_u + f_reach)                  (eq. 23-24)

Choices where the paper is loose (written down here, as docs/architecture.md says):

* Redundant arms use sqrt(det(J J^T)) in place of |det J| (Yoshikawa's measure).
* ``1 / |det J|`` is capped at ``1 / det_floor`` with ``det_floor = 1e-3 * det_ref`` (the robot's
  median |det J|), so a sample on a singularity is a very high but finite cost.
* A sample out of reach costs ``(1 + residual / 1 cm) / det_floor`` in f_m, continuing the
  singular barrier that surrounds the reachable region, plus ``residual^2`` in f_reach so the
  optimiser has a slope back into reach.
* Collision (eq. 21): with d the signed distance (negative = penetration depth),
  ``P_ca = (SD - d)^2`` for ``d < SD`` and 0 beyond. For 0 < d < SD this is the paper's
  ``(d - SD)^2``; inside an obstacle it keeps growing with the depth, as the paper's
  ``depth^2 + SD^2`` does, but without the kink at d = 0.
* Penalties use limits shrunk by ``joint_margin`` and ``SD + clearance_margin`` (see
  :class:`engine.problem.SolverSettings`): the exterior penalty leaves an O(1/beta) violation,
  which the margins absorb so that the certificate holds on the true limits.
* The integrals use the quadrature of :func:`engine.path.quadrature_samples` (Gauss-Lobatto).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from engine.compiled import kernel
from engine.joint_space import fill_gaps, fit_turns
from engine.kinematics.chain import manipulability_measure
from engine.path import PathSamples
from engine.problem import Problem
from engine.transforms import Array

REACH_SCALE_M = 0.01
#: A stencil row's collision is computed only at samples whose base-row clearance is within this
#: of the penalised safe distance. A stencil step of 1e-6 (m or rad) moves any point of a cell a
#: few micrometres, so a sample clear by more than this has a zero collision penalty in every
#: row of the stencil, exactly as in the base row.
STENCIL_GUARD_M = 1e-3


@dataclass(frozen=True)
class Evaluation:
    """Terms of the objective for a batch of B placements on S samples.

    Attributes:
        q: ``(B, S, n)`` joint values (unreachable samples filled from neighbours).
        reachable: ``(B, S)`` whether IK found the pose on this branch.
        residual: ``(B, S)`` reach residual (m), 0 where reachable.
        det_j: ``(B, S)`` signed det J (square arms) or sqrt det(J J^T).
        joint_violation: ``(B, S)`` worst joint-limit violation (rad) against the true limits.
        clearance: ``(B, S)`` smallest signed distance (m) of the robot to anything, or None.
        f_m, f_j, f_ca, f_u, f_reach: ``(B,)`` the objective's terms (see module docstring).
    """

    q: Array
    reachable: Array
    residual: Array
    det_j: Array
    joint_violation: Array
    clearance: Array | None
    f_m: Array
    f_j: Array
    f_ca: Array
    f_u: Array
    f_reach: Array

    @property
    def penalty(self) -> Array:
        """Sum of the penalty terms, ``(B,)``."""
        return self.f_j + self.f_ca + self.f_u + self.f_reach

    def satisfied(self, safe_distance: float) -> Array:
        """``(B,)``: every sample reachable, within the true joint limits and clear by SD.

        This is the stopping test of SUMT: the penalties use margins (see the module docstring),
        so a placement can satisfy the true constraints while a penalty is still a hair above 0.
        """
        ok = np.all(self.reachable, axis=-1) & np.all(self.joint_violation <= 0.0, axis=-1)
        ok &= self.f_u <= 0.0
        if self.clearance is not None:
            ok &= np.all(self.clearance >= safe_distance, axis=-1)
        return ok

    def total(self, beta: float) -> Array:
        """F of eq. 24 at penalty weight ``beta``, ``(B,)``."""
        return self.f_m + beta * self.penalty

    def take(self, rows: np.ndarray | list[int]) -> Evaluation:
        """The evaluation of placements ``rows`` of the batch (in that order)."""
        idx = np.asarray(rows, dtype=np.int64)
        return Evaluation(
            *(
                None if v is None else v[idx]
                for v in (getattr(self, name) for name in _EVALUATION_FIELDS)
            )
        )


_EVALUATION_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Evaluation))

Branches = int | np.ndarray
"""One IK branch for every placement of a batch, or one per placement ``(B,)``."""


def solve_branches(problem: Problem, T: Array, branch: Branches) -> tuple[Array, Array]:
    """IK of flange poses ``T (B, S, 4, 4)`` on ``branch``: ``q (B, S, n)``, ``residual (B, S)``.

    A solver with ``solve_paths`` (numerical IK) solves every placement's path at once, each
    warm-started along its own samples. With one branch per placement, a closed-form solver
    takes them all in one call; for others the rows of each branch go to the solver together,
    in their order.
    """
    robot = problem.robot
    B, S = T.shape[:2]
    solve_paths = getattr(robot.ik, "solve_paths", None)
    if solve_paths is not None:  # numerical IK: every placement's path in one LM batch
        return solve_paths(T, branch)
    flat = T.reshape(B * S, 4, 4)
    if np.ndim(branch) == 0:
        q, residual = robot.ik.solve(flat, int(branch))
        return q.reshape(B, S, robot.n_joints), np.asarray(residual, dtype=float).reshape(B, S)
    per_row = np.repeat(np.asarray(branch, dtype=np.int64).reshape(B), S)
    if getattr(robot.ik, "per_row_branches", False):  # closed forms: one call for the batch
        q, residual = robot.ik.solve(flat, per_row)
        return q.reshape(B, S, robot.n_joints), np.asarray(residual, dtype=float).reshape(B, S)
    q = np.empty((B * S, robot.n_joints))
    residual = np.empty(B * S)
    for b in np.unique(per_row).tolist():
        rows = np.flatnonzero(per_row == b)
        q[rows], residual[rows] = robot.ik.solve(flat[rows], b)
    return q.reshape(B, S, robot.n_joints), residual.reshape(B, S)


def joint_trajectory(
    problem: Problem,
    X: Array,
    branch: Branches,
    samples: PathSamples | None = None,
    part_poses: Array | None = None,
) -> tuple[Array, Array, Array]:
    """Joint values on ``branch`` along the path for placements ``X (B, 6)`` (eq. 8).

    ``branch`` is one IK branch for all placements or one per placement ``(B,)``.
    Returns ``q (B, S, n)`` unwrapped and fitted to the limits (see :mod:`engine.joint_space`),
    ``reachable (B, S)`` and the reach ``residual (B, S)`` in metres. ``part_poses`` may pass
    ``problem.part_poses(X)`` when the caller has it.
    """
    robot = problem.robot
    T = problem.flange_targets(X, samples, part_poses)
    q, residual = solve_branches(problem, T, branch)
    reachable = np.all(np.isfinite(q), axis=-1)
    residual = np.where(reachable, 0.0, np.maximum(residual, 0.0))
    q = fit_turns(fill_gaps(q, reachable), robot.lower, robot.upper)
    return q, reachable, residual


def signed_manipulability(problem: Problem, q: Array, frames: Array | None = None) -> Array:
    """det J (signed, square arms) or sqrt det(J J^T) (redundant arms) for ``q (..., n)``.

    Arms whose family has a closed form (:attr:`RobotModel.det_jacobian`) use it: no frames and
    no 6 x 6 determinant per sample. ``frames`` may pass ``chain.frames(q)`` when the caller
    has them.
    """
    robot = problem.robot
    if robot.det_jacobian is not None:
        return robot.det_jacobian(q)
    J = robot.chain.jacobian(q, frames)
    # The sign of det J tells the certificate when the path crosses a singularity.
    return np.linalg.det(J) if J.shape[-1] == 6 else manipulability_measure(J)


def _distances(problem: Problem, frames: Array, part_poses: Array, cutoff: float | None) -> Array:
    """Signed distances ``(B, S, K)`` of every checked pair for frames ``(B, S, F, 4, 4)``."""
    assert problem.scene is not None
    B, S = frames.shape[:2]
    table = problem.scene.distances(
        frames.reshape((B * S,) + frames.shape[2:]), part_poses.reshape(B * S, 4, 4), cutoff
    )
    d = np.concatenate([table.part, table.environment, table.self_distance], axis=1)
    return d.reshape(B, S, -1)


def _path_terms(
    q: Array,
    reachable: Array,
    residual: Array,
    det_j: Array,
    weights: Array,
    lower: Array,
    upper: Array,
    margin: float,
    floor: float,
) -> tuple[Array, Array, Array, Array]:
    """f_m (eq. 10), f_reach and f_j (eq. 16) of ``(B, S)`` samples, and the worst joint-limit
    violation per sample against the true limits (see :func:`evaluate`)."""
    B, S = q.shape[:2]
    out = np.empty((3, B))
    true_viol = np.empty((B, S))
    _path_terms_kernel(
        np.ascontiguousarray(q),
        np.ascontiguousarray(reachable),
        np.ascontiguousarray(residual),
        det_j.reshape(B, S),
        np.array(weights, dtype=float),
        np.array(lower, dtype=float),
        np.array(upper, dtype=float),
        float(margin),
        float(floor),
        REACH_SCALE_M,
        out,
        true_viol,
    )
    return out[0], out[1], out[2], true_viol


@kernel
def _path_terms_kernel(
    q: Array,
    reachable: Array,
    residual: Array,
    det_j: Array,
    weights: Array,
    lower: Array,
    upper: Array,
    margin: float,
    floor: float,
    reach_scale: float,
    out: Array,
    true_viol: Array,
) -> None:  # pragma: no cover - compiled
    """Per placement b: f_m = sum_s w_s / max(|det J|, floor) (out of reach: (1 + residual /
    reach_scale) / floor), f_reach = sum_s w_s residual^2, f_j = sum_s w_s sum_l (violation of
    the limits shrunk by margin)^2 where reachable; true_viol = the worst violation of the
    true limits where reachable, else 0."""
    B, S, n = q.shape
    for b in range(B):
        f_m = f_reach = f_j = 0.0
        for s in range(S):
            w = weights[s]
            r = residual[b, s]
            f_reach += w * r * r
            if reachable[b, s]:
                f_m += w / max(abs(det_j[b, s]), floor)
                v2 = 0.0
                worst = 0.0
                for j in range(n):
                    v = q[b, s, j]
                    d = max(lower[j] + margin - v, 0.0) + max(v - (upper[j] - margin), 0.0)
                    v2 += d * d
                    worst = max(worst, max(lower[j] - v, 0.0) + max(v - upper[j], 0.0))
                f_j += w * v2
                true_viol[b, s] = worst
            else:
                f_m += w * (1.0 + r / reach_scale) / floor
                true_viol[b, s] = 0.0
        out[0, b], out[1, b], out[2, b] = f_m, f_reach, f_j


def evaluate(
    problem: Problem,
    X: Array,
    branch: Branches,
    samples: PathSamples | None = None,
    exact_below: float | None = -1.0,
    stencil: int | bool = False,
) -> Evaluation:
    """All terms of the objective for placements ``X (B, 6)``, each held on one IK branch.

    Args:
        problem: the placement problem.
        X: full placement vectors (x, y, z, roll, pitch, yaw).
        branch: IK branch index held along the whole path: one for every row, or one per row
            ``(B,)`` (the branches' searches then share one batch).
        samples: where to evaluate (default: the problem's quadrature samples).
        exact_below: distances the collision scene computes exactly (below it, lower bounds
            above); -1 means "SD plus a margin", enough for the penalty; None = all exact.
        stencil: ``X`` is made of finite-difference stencils of ``stencil`` consecutive rows
            (True: one stencil of all B rows): in each, the first row is a base point and the
            others lie within ~1e-6 of it. Their collision terms are then computed only at the
            samples where their base row is within ``STENCIL_GUARD_M`` of the safe distance
            (elsewhere the penalty is zero in every row of the stencil); the objective terms
            are unchanged, but those rows' ``clearance`` is the base row's at the samples
            skipped.
    """
    s = problem.samples if samples is None else samples
    robot = problem.robot
    settings = problem.settings
    X = np.atleast_2d(np.asarray(X, dtype=float))
    P = problem.part_poses(X)
    q, reachable, residual = joint_trajectory(problem, X, branch, s, P)
    B, S = reachable.shape
    w = s.weights[None, :]

    # Frames are for the collision scene and the geometric Jacobian. With a closed-form det J
    # only the rows whose collision is computed need them (a stencil's base rows and the
    # samples near contact of its other rows).
    size = B if stencil is True else int(stencil)
    stencils = problem.scene is not None and size > 1 and B > 1
    needs_frames = robot.det_jacobian is None or (problem.scene is not None and not stencils)
    frames = robot.chain.frames(q) if needs_frames else None
    det_j = signed_manipulability(problem, q, frames)
    f_m, f_reach, f_j, true_viol = _path_terms(
        q,
        reachable,
        residual,
        np.ascontiguousarray(det_j, dtype=float),
        s.weights,
        robot.lower,
        robot.upper,
        settings.joint_margin,
        1e-3 * problem.det_ref,
    )

    clearance = None
    f_ca = np.zeros(B)
    if problem.scene is not None:
        sd = problem.safe_distance + settings.clearance_margin
        cutoff = None if exact_below is None else (sd + 0.02 if exact_below < 0 else exact_below)
        part_poses = np.broadcast_to(P[:, None], (B, S, 4, 4))
        if stencils:
            if B % size:
                raise ValueError(f"stencil: {B} rows are not a whole number of {size}-row stencils")
            base = np.arange(0, B, size)
            frames_base = robot.chain.frames(q[base]) if frames is None else frames[base]
            d_base = _distances(problem, frames_base, part_poses[base], cutoff)
            d = np.repeat(d_base, size, axis=0)
            near = np.repeat(np.min(d_base, axis=-1) < sd + STENCIL_GUARD_M, size, axis=0)
            near[base] = False
            rows, cols = np.nonzero(near)
            if rows.size:
                frames_near = (
                    robot.chain.frames(q[rows, cols]) if frames is None else frames[rows, cols]
                )
                d[rows, cols] = _distances(
                    problem, frames_near[:, None], part_poses[rows, cols][:, None], cutoff
                )[:, 0]
        else:
            assert frames is not None
            d = _distances(problem, frames, part_poses, cutoff)
        deficit = np.maximum(sd - d, 0.0)
        per_sample = np.where(reachable, np.sum(deficit**2, axis=-1), 0.0)
        f_ca = np.sum(w * per_sample, axis=-1)
        clearance = np.min(d, axis=-1)

    f_u = problem.variables.penalty(X)
    return Evaluation(
        q=q,
        reachable=reachable,
        residual=residual,
        det_j=det_j,
        joint_violation=true_viol,
        clearance=clearance,
        f_m=f_m,
        f_j=f_j,
        f_ca=f_ca,
        f_u=f_u,
        f_reach=f_reach,
    )
