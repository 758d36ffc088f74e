"""Certificate: re-check a placement on the whole path at a fine resolution, not only at the nodes.

The optimiser sees the path at a few quadrature nodes per segment; between them a joint may cross
a limit or a link graze the part. The certificate samples every segment every ``step_m`` of tool
travel and every ``step_rad`` of tool rotation (defaults 2 mm and 1 degree), solves IK on the
chosen branch and checks, at every sample:

* reach: IK has a solution on the branch;
* joint limits (eq. 11) against the true limits (no optimisation margin);
* clearance >= SD (eq. 21): the exact smallest distance per sample (pairs whose lower bound is
  far beyond it are not queried exactly; they cannot be the smallest);
* continuity: no change of branch and no joint jump. A branch change shows as det J changing sign
  between neighbours (the path crossed a singular surface); a jump as a joint moving more than
  ``max(10 * step_rad, 10 degrees)`` between neighbours, which no controller follows smoothly;
* the user's bounds on the placement (eq. 22) hold.

It reports the worst clearance, the smallest joint margin and the smallest |det J| found.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from engine.joint_space import limit_margin
from engine.objective import joint_trajectory, signed_manipulability
from engine.path import PathSamples, fine_samples
from engine.placement import VARIABLES
from engine.problem import Problem
from engine.transforms import Array

MAX_VIOLATIONS = 50
#: Pairs whose cheap lower bound clears the safe distance by this much skip the exact query
#: (:meth:`engine.collision.CollisionScene.nearest`); the clearance per sample stays exact.
CERTIFY_PRUNE_M = 0.05


@dataclass(frozen=True)
class Violation:
    """One broken constraint at one place (the worst sample of a run of bad samples)."""

    constraint: str  # reach | joint_limit | collision | singularity | branch_change | user_bound
    segment: int | None
    r: float | None
    amount: float
    message: str
    where: str | None = None


@dataclass
class Certificate:
    """Figures of the fine re-check of one placement on one branch."""

    passed: bool
    samples: PathSamples
    q: Array
    det_j: Array
    clearance: Array | None
    step_m: float
    step_rad: float
    min_clearance: float | None
    min_clearance_where: str | None
    min_joint_margin: float
    min_det_j: float
    max_joint_step: float
    branch_consistent: bool
    violations: list[Violation] = field(default_factory=list)

    @property
    def samples_checked(self) -> int:
        return len(self.samples)


def _runs(bad: Array) -> list[tuple[int, int]]:
    """Index ranges [start, end) of consecutive True values."""
    edges = np.diff(np.concatenate([[0], bad.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _worst_per_run(
    bad: Array, amount: Array, samples: PathSamples, constraint: str, describe: object
) -> list[Violation]:
    out = []
    for a, b in _runs(bad):
        i = a + int(np.argmax(amount[a:b]))
        out.append(
            Violation(
                constraint,
                int(samples.segment[i]),
                float(samples.r[i]),
                float(amount[i]),
                describe(i, b - a),
            )
        )
    return out


def certify(problem: Problem, X: Array, branch: int) -> Certificate:
    """Check placement ``X (6,)`` on ``branch`` along the whole path at the certificate's resolution."""
    settings = problem.settings
    robot = problem.robot
    samples = fine_samples(problem.frames, settings.certify_step_m, settings.certify_step_rad)
    X = np.asarray(X, dtype=float)
    q, reachable, residual = joint_trajectory(problem, X[None], branch, samples)
    q, reachable, residual = q[0], reachable[0], residual[0]
    frames = robot.chain.frames(q)
    det_j = signed_manipulability(problem, q, frames)
    first = problem.first_frame
    where = lambda i: f"segment {int(samples.segment[i]) + first} at r = {samples.r[i]:.3f}"  # noqa: E731
    violations: list[Violation] = []

    violations += _worst_per_run(
        ~reachable,
        residual,
        samples,
        "reach",
        lambda i, n: (
            f"pose out of reach on this branch by {residual[i] * 1e3:.1f} mm at {where(i)} "
            f"({n} samples)"
        ),
    )

    margins = limit_margin(q, robot.lower, robot.upper)
    margins = np.where(reachable[:, None], margins, np.inf)
    worst_joint = np.argmin(margins, axis=-1)
    worst_margin = np.min(margins, axis=-1)
    violations += _worst_per_run(
        worst_margin < 0,
        -worst_margin,
        samples,
        "joint_limit",
        lambda i, n: (
            f"joint {int(worst_joint[i]) + 1} beyond its limit by "
            f"{np.rad2deg(-worst_margin[i]):.2f} deg at {where(i)} ({n} samples)"
        ),
    )

    clearance = None
    min_clearance = None
    min_where = None
    if problem.scene is not None:
        part_poses = np.broadcast_to(problem.part_poses(X[None])[0], (len(samples), 4, 4))
        table = problem.scene.nearest(frames, part_poses, problem.safe_distance + CERTIFY_PRUNE_M)
        clearance = np.where(reachable, table.minimum, np.inf)
        names = table.closest_names()
        sd = problem.safe_distance
        i_min = int(np.argmin(clearance))
        min_clearance = float(clearance[i_min])
        min_where = f"{names[i_min]} at {where(i_min)}"
        violations += _worst_per_run(
            clearance < sd,
            sd - clearance,
            samples,
            "collision",
            lambda i, n: (
                f"{names[i]}: clearance {clearance[i] * 1e3:.1f} mm < safe distance "
                f"{sd * 1e3:.1f} mm at {where(i)} ({n} samples)"
            ),
        )

    valid_pair = reachable[1:] & reachable[:-1]
    steps = np.abs(np.diff(q, axis=0))
    max_step = np.where(valid_pair, np.max(steps, axis=-1), 0.0) if len(q) > 1 else np.zeros(0)
    jump_limit = max(10.0 * settings.certify_step_rad, np.deg2rad(10.0))
    sign_flip = valid_pair & (np.sign(det_j[1:]) != np.sign(det_j[:-1]))
    jumps = valid_pair & (max_step > jump_limit)
    pair_samples = PathSamples(
        samples.segment[1:], samples.r[1:], samples.poses[1:], samples.weights[1:]
    )
    violations += _worst_per_run(
        sign_flip,
        np.abs(det_j[1:] - det_j[:-1]),
        pair_samples,
        "singularity",
        lambda i, n: (
            f"det J changes sign (the path crosses a singularity) at "
            f"segment {int(pair_samples.segment[i]) + first} r = {pair_samples.r[i]:.3f}"
        ),
    )
    violations += _worst_per_run(
        jumps & ~sign_flip,
        max_step,
        pair_samples,
        "branch_change",
        lambda i, n: (
            f"joint jump of {np.rad2deg(max_step[i]):.1f} deg between neighbouring samples "
            f"at segment {int(pair_samples.segment[i]) + first} r = {pair_samples.r[i]:.3f}"
        ),
    )

    bound_viol = problem.variables.violation(X)
    for j in np.flatnonzero(bound_viol > 1e-9):
        violations.append(
            Violation(
                "user_bound",
                None,
                None,
                float(bound_viol[j]),
                f"placement.{VARIABLES[j]} outside its bounds by {bound_viol[j]:.3g}",
            )
        )

    violations.sort(key=lambda v: -v.amount)
    finite_margin = worst_margin[np.isfinite(worst_margin)]
    return Certificate(
        passed=not violations,
        samples=samples,
        q=q,
        det_j=det_j,
        clearance=clearance,
        step_m=settings.certify_step_m,
        step_rad=settings.certify_step_rad,
        min_clearance=min_clearance,
        min_clearance_where=min_where,
        min_joint_margin=float(np.min(finite_margin)) if finite_margin.size else float("-inf"),
        min_det_j=float(np.min(np.abs(det_j[reachable]))) if reachable.any() else 0.0,
        max_joint_step=float(np.max(max_step)) if max_step.size else 0.0,
        branch_consistent=not bool(np.any(sign_flip | jumps)),
        violations=violations[:MAX_VIOLATIONS],
    )
