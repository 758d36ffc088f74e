"""The objective of the placement search: manipulability (eq. 10) plus penalties (eq. 16, 20-23).

For placements Omega (a batch ``X (B, 6)``) and one IK branch:

    f_m    = sum_k  int_0^1 |1 / det J(k, r)| dr                      (eq. 10)
    f_j    = sum_k  int_0^1 sum_l (theta_l - theta_l^+-)^2 delta(l) dr  (eq. 16)
    f_ca   = sum_k  int_0^1 sum_pairs P_ca dr                          (eq. 20)
    f_u    = sum_i (violation of the user bound i)^2                    (eq. 22)
    f_reach= sum_k  int_0^1 residual^2 dr   over samples out of reach
    F      = f_m + beta * (f_j + f_ca + f_u + f_reach)                  (eq. 23-24)

The penalty terms are the constraints' (:mod:`engine.constraints`, one type each, which also
write down their own choices); this module computes the joints along the path, f_m, and sums.

Choices where the paper is loose (written down here, as docs/architecture.md says):

* Redundant arms use sqrt(det(J J^T)) in place of |det J| (Yoshikawa's measure).
* ``1 / |det J|`` is capped at ``1 / det_floor`` with ``det_floor = 1e-3 * det_ref`` (the robot's
  median |det J|), so a sample on a singularity is a very high but finite cost.
* A sample out of reach costs ``(1 + residual / 1 cm) / det_floor`` in f_m, continuing the
  singular barrier that surrounds the reachable region, plus ``residual^2`` in f_reach so the
  optimiser has a slope back into reach.
* The integrals use the quadrature of :func:`engine.path.quadrature_samples` (Gauss-Lobatto).
* The constants are :class:`engine.tuning.Tuning`'s.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from engine.compiled import kernel
from engine.constraints.base import Trajectories
from engine.joint_space import fit_trajectory
from engine.kinematics.chain import manipulability_measure
from engine.path import PathSamples
from engine.problem import Problem
from engine.transforms import Array


@dataclass(frozen=True)
class Evaluation:
    """Terms of the objective for a batch of B placements on S samples.

    Attributes:
        q: ``(B, S, n)`` joint values (unreachable samples filled from neighbours).
        reachable: ``(B, S)`` whether IK found the pose on this branch.
        residual: ``(B, S)`` reach residual (m), 0 where reachable.
        det_j: ``(B, S)`` signed det J (square arms) or sqrt det(J J^T).
        f_m: ``(B,)`` the manipulability term (eq. 10).
        penalties: ``(B,)`` each penalty term of the problem's constraints, by term name
            (``joint_limits``, ``collision``, ``user``, ``reach``, ...), in constraint order.
        feasible: ``(B,)`` every constraint holds at every sample against its true bounds: the
            stopping test of SUMT (the penalties use margins, so a placement can satisfy the
            true constraints while a penalty is still a hair above 0).
        per_sample: ``(B, S)`` figures the constraints keep, e.g. ``clearance``.
    """

    q: Array
    reachable: Array
    residual: Array
    det_j: Array
    f_m: Array
    penalties: Mapping[str, Array]
    feasible: Array
    per_sample: Mapping[str, Array]

    @cached_property
    def penalty(self) -> Array:
        """Sum of the penalty terms, ``(B,)``, in constraint order (computed once: SUMT and
        screening read it several times per batch)."""
        total: Array | None = None
        for value in self.penalties.values():
            total = value if total is None else total + value
        return np.zeros_like(self.f_m) if total is None else total

    @property
    def clearance(self) -> Array | None:
        """``(B, S)`` smallest signed distance (m) of the robot to anything, or None without
        collision checking."""
        return self.per_sample.get("clearance")

    def term(self, name: str) -> Array:
        """The penalty term ``name`` ``(B,)``; zeros if no constraint of the problem has it."""
        value = self.penalties.get(name)
        return np.zeros_like(self.f_m) if value is None else value

    def total(self, beta: float) -> Array:
        """F of eq. 24 at penalty weight ``beta``, ``(B,)``."""
        return self.f_m + beta * self.penalty

    def take(self, rows: np.ndarray | list[int] | slice) -> Evaluation:
        """The evaluation of placements ``rows`` of the batch (in that order); a slice gives
        views of this evaluation's arrays instead of copies."""
        idx = rows if isinstance(rows, slice) else np.asarray(rows, dtype=np.int64)
        return Evaluation(
            q=self.q[idx],
            reachable=self.reachable[idx],
            residual=self.residual[idx],
            det_j=self.det_j[idx],
            f_m=self.f_m[idx],
            penalties={k: v[idx] for k, v in self.penalties.items()},
            feasible=self.feasible[idx],
            per_sample={k: v[idx] for k, v in self.per_sample.items()},
        )


Branches = int | np.ndarray
"""One IK branch for every placement of a batch, or one per placement ``(B,)``."""


def solve_branches(problem: Problem, T: Array, branch: Branches) -> tuple[Array, Array]:
    """IK of flange poses ``T (B, S, 4, 4)`` on ``branch``: ``q (B, S, n)``, ``residual (B, S)``
    (the robot's :meth:`~engine.robots.model.IKSolver.solve_paths`)."""
    return problem.robot.ik.solve_paths(T, branch)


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
    the part's poses when the caller has them (see :meth:`Problem.flange_targets`).
    """
    robot = problem.robot
    T = problem.flange_targets(X, samples, part_poses)
    q, residual = solve_branches(problem, T, branch)
    # reachable: every joint finite; q = fit_turns(fill_gaps(q, reachable)), in one pass.
    q, reachable = fit_trajectory(q, robot.lower, robot.upper)
    if reachable.all():  # the usual case near an optimum: no residual
        return q, reachable, np.zeros(reachable.shape)
    return q, reachable, np.where(reachable, 0.0, np.maximum(residual, 0.0))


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


def _manipulability(t: Trajectories, det_j: Array) -> Array:
    """f_m of eq. 10 ``(B,)``: ``sum_s w_s / max(|det J|, det_floor)`` over reachable samples,
    ``(1 + residual / reach_scale) / det_floor`` over the others (the singular barrier continued
    out of reach), ``det_floor = tuning.det_floor_ratio * det_ref``."""
    tuning = t.problem.settings.tuning
    B, S = t.reachable.shape
    out = np.empty(B)
    _manipulability_kernel(
        np.ascontiguousarray(t.reachable),
        np.ascontiguousarray(t.residual),
        np.ascontiguousarray(det_j, dtype=float).reshape(B, S),
        np.asarray(t.weights, dtype=float),
        float(tuning.det_floor_ratio * t.problem.det_ref),
        float(tuning.reach_scale_m),
        out,
    )
    return out


@kernel
def _manipulability_kernel(
    reachable: Array,
    residual: Array,
    det_j: Array,
    weights: Array,
    floor: float,
    reach_scale: float,
    out: Array,
) -> None:  # pragma: no cover - compiled
    """``out[b] = f_m`` of placement b (see :func:`_manipulability`), summed in sample order."""
    B, S = reachable.shape
    for b in range(B):
        f_m = 0.0
        for s in range(S):
            if reachable[b, s]:
                f_m += weights[s] / max(abs(det_j[b, s]), floor)
            else:
                f_m += weights[s] * (1.0 + residual[b, s] / reach_scale) / floor
        out[b] = f_m


def trajectories(
    problem: Problem,
    X: Array,
    branch: Branches,
    samples: PathSamples | None = None,
    stencil: int = 1,
    exact: bool = False,
) -> Trajectories:
    """What the constraints of :func:`evaluate` see of placements ``X (B, 6)`` (same
    arguments): the part's pose at every sample (eq. 2, or eq. 29 with a positioner) and the
    joint trajectories on the branches (eq. 4-8)."""
    s = problem.samples if samples is None else samples
    X = np.atleast_2d(np.asarray(X, dtype=float))
    P = problem.part_poses(X)
    carried = problem.carry(X, P, s)
    part = P if carried is None else carried.part
    q, reachable, residual = joint_trajectory(problem, X, branch, s, part)
    if carried is None:
        part = np.broadcast_to(P[:, None], (len(X), len(s), 4, 4))
    return Trajectories(
        problem, X, s, part, q, reachable, residual, stencil=stencil, exact=exact, carried=carried
    )


def evaluate(
    problem: Problem,
    X: Array,
    branch: Branches,
    samples: PathSamples | None = None,
    stencil: int = 1,
    exact: bool = False,
) -> Evaluation:
    """All terms of the objective for placements ``X (B, 6)``, each held on one IK branch.

    F = f_m + beta * (sum of the constraints' penalty terms) (eq. 23-24); the constraints are
    ``problem.constraints`` (:mod:`engine.constraints`).

    Args:
        problem: the placement problem.
        X: full placement vectors (x, y, z, roll, pitch, yaw).
        branch: IK branch index held along the whole path: one for every row, or one per row
            ``(B,)`` (the branches' searches then share one batch).
        samples: where to evaluate (default: the problem's quadrature samples).
        stencil: ``X`` is made of finite-difference stencils of this many consecutive rows (a
            base row, then rows within ~1e-6 of it); 1 = no stencils. The terms are the same;
            a constraint may skip work in the rows that cannot differ from their base row
            (:class:`engine.constraints.Clearance` keeps their base row's clearance there).
        exact: compute every collision distance exactly; by default distances far beyond the
            safe distance may be lower bounds (the penalty is 0 there either way).
    """
    t = trajectories(problem, X, branch, samples, stencil, exact)
    # With a closed-form det J, frames are computed only where a constraint needs them.
    det_j = signed_manipulability(
        problem, t.q, None if problem.robot.det_jacobian is not None else t.frames()
    )
    penalties: dict[str, Array] = {}
    per_sample: dict[str, Array] = {}
    feasible = np.ones(t.batch, dtype=bool)
    for c in problem.constraints:
        term = c.penalty(t)
        if term is None:
            continue
        assert c.term is not None, f"{type(c).__name__} has a penalty but no term"
        known = penalties.get(c.term)
        penalties[c.term] = term.value if known is None else known + term.value
        feasible &= term.holds
        per_sample.update(term.per_sample)
    return Evaluation(
        q=t.q,
        reachable=t.reachable,
        residual=t.residual,
        det_j=det_j,
        f_m=_manipulability(t, det_j),
        penalties=penalties,
        feasible=feasible,
        per_sample=per_sample,
    )
