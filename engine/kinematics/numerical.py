"""Damped-least-squares numerical IK for arms without a closed form (URDF robots, 7-joint arms).

Levenberg-Marquardt on the SE(3) pose error (Sugihara 2011, "Solvability-unconcerned inverse
kinematics by the Levenberg-Marquardt method"; Buss 2004, "Introduction to inverse kinematics
with Jacobian transpose, pseudoinverse and damped least squares methods"): with the error twist
``e = log6(T(q)^-1 T*)`` in the tool frame and ``J`` the tool-frame Jacobian (the right Jacobian
of log6 is folded in via ``pin.Jlog6``), a step is ``dq = J^T (J J^T + lambda I)^-1 e``; lambda
shrinks after a step that lowers |e| and grows after one that does not (which is rejected).
Joints are clamped to their limits after each step. For 7 joints the null space of ``J`` pulls
towards mid-range: ``dq += (I - J^+ J) k (q_mid - q)``.

Poses are solved in the given order, each warm-started from the previous solution (a path is
smooth), the first from ``seed`` or from the branch's seed configuration.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from engine.kinematics.opw import unique_rows
from engine.transforms import Array

#: Weight turning a rotation error (rad) into metres for the residual (0.1 m lever arm).
ROTATION_WEIGHT_M = 0.1
#: LM stops early when ``STALL_STEPS`` accepted steps in a row each lower the squared error by
#: less than ``STALL_GAIN`` of it (it has settled on the nearest reachable pose), or when the
#: damping reaches ``LAMBDA_MAX`` without a step that lowers it.
STALL_GAIN = 1e-6
STALL_STEPS = 3
LAMBDA_MAX = 1e6


class NumericalIKSolver:
    """Numerical IK of tool0 on a pinocchio model (implements ``IKSolver``).

    Branches are deterministic seed configurations: mid-range, then joints 1, 3 and 5 (the arm's
    shoulder, elbow and wrist) pushed a quarter of their range either way, 8 in all. The branch
    only chooses where the first pose starts; after that each pose starts from the last solution.

    Args:
        model: pinocchio model with a frame named ``tip_frame``.
        tip_frame: the flange frame (``"tool0"``).
        max_iterations: LM iterations per pose.
        tol: convergence on position (m) and rotation (rad).
    """

    def __init__(
        self,
        model: pin.Model,
        tip_frame: str = "tool0",
        max_iterations: int = 200,
        tol: float = 1e-10,
    ) -> None:
        if not model.existFrame(tip_frame):
            names = [f.name for f in model.frames]
            raise ValueError(f"frame '{tip_frame}' not found; frames are {', '.join(names)}")
        self.model = model
        self.data = model.createData()
        self.frame_id = model.getFrameId(tip_frame)
        self.lower = np.asarray(model.lowerPositionLimit, dtype=float).copy()
        self.upper = np.asarray(model.upperPositionLimit, dtype=float).copy()
        self.n = model.nq
        self.max_iterations = max_iterations
        self.tol = tol
        self.seeds = self._branch_seeds()
        self.branches = tuple(f"seed={i}" for i in range(len(self.seeds)))

    def _branch_seeds(self) -> Array:
        mid = 0.5 * (self.lower + self.upper)
        quarter = 0.25 * (self.upper - self.lower)
        movers = [j for j in (0, 2, 4) if j < self.n]
        seeds = []
        for b in range(8):
            s = mid.copy()
            for bit, j in enumerate(movers):
                s[j] += quarter[j] * (1.0 if (b >> bit) & 1 else -1.0) * 0.5
            seeds.append(s)
        return np.array(seeds)

    def _pose_error(self, q: Array, target: pin.SE3) -> tuple[Array, pin.SE3]:
        pin.framesForwardKinematics(self.model, self.data, q)
        current = self.data.oMf[self.frame_id]
        return pin.log6(current.actInv(target)).vector, current

    def solve_one(self, target: Array, q0: Array) -> tuple[Array, float, bool]:
        """LM iterations from ``q0`` to tool0 pose ``target (4, 4)``: (q, residual, converged)."""
        goal = pin.SE3(target[:3, :3].copy(), target[:3, 3].copy())
        q = np.clip(np.asarray(q0, dtype=float).copy(), self.lower, self.upper)
        e, current = self._pose_error(q, goal)
        cost = float(e @ e)
        lam = 1e-3
        stalled = 0
        mid = 0.5 * (self.lower + self.upper)
        eye6 = np.eye(6)
        for _ in range(self.max_iterations):
            dp = np.linalg.norm(current.rotation.T @ (goal.translation - current.translation))
            if dp < self.tol and np.linalg.norm(e[3:]) < self.tol:
                return q, 0.0, True
            J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL)
            # d log6(T^-1 T*) / dq = -Jlog6(T^-1 T*)^-1 ... to first order Jlog6 ~ I near the goal;
            # using it keeps the last digits converging quadratically.
            Jl = pin.Jlog6(current.actInv(goal))
            Je = Jl @ J
            A = Je @ Je.T + (lam * (1.0 + cost)) * eye6
            dq = Je.T @ np.linalg.solve(A, e)
            if self.n > 6:
                Jp = np.linalg.pinv(Je)
                dq = dq + (np.eye(self.n) - Jp @ Je) @ (0.1 * (mid - q))
            q_new = np.clip(q + dq, self.lower, self.upper)
            e_new, current_new = self._pose_error(q_new, goal)
            cost_new = float(e_new @ e_new)
            if cost_new < cost or self.n > 6:
                # An out-of-reach pose converges to the nearest reachable one at a positive
                # cost; once steps stop gaining, more of them only cost time.
                stalled = stalled + 1 if cost - cost_new < STALL_GAIN * cost else 0
                q, e, current, cost = q_new, e_new, current_new, cost_new
                lam = max(lam / 3.0, 1e-12)
                if stalled >= STALL_STEPS:
                    break
            else:
                # Restore data for the kept q (the rejected trial overwrote it).
                self._pose_error(q, goal)
                if lam >= LAMBDA_MAX:  # no step size lowers the error: a local minimum
                    break
                lam = min(lam * 4.0, LAMBDA_MAX)
        dp = float(np.linalg.norm(goal.translation - current.translation))
        dr = float(np.linalg.norm(e[3:]))
        if dp < self.tol and dr < self.tol:
            return q, 0.0, True
        return q, dp + ROTATION_WEIGHT_M * dr, False

    def solve(self, T: Array, branch: int, seed: Array | None = None) -> tuple[Array, Array]:
        """Solve poses ``T (N, 4, 4)`` in order, warm-starting each from the last solution.

        Returns:
            ``q (N, n)`` (NaN rows where LM did not converge; values within the joint limits, not
            wrapped: the limits already fix the representative) and the residual ``(N,)``:
            remaining position error (m) + 0.1 m x rotation error (rad), 0 where converged.
        """
        if not 0 <= branch < len(self.seeds):
            raise ValueError(f"branch {branch} out of range; branches are 0..{len(self.seeds) - 1}")
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        q_out = np.full((T.shape[0], self.n), np.nan)
        residual = np.zeros(T.shape[0])
        start = self.seeds[branch] if seed is None else np.asarray(seed, dtype=float)
        for k in range(T.shape[0]):
            q, res, ok = self.solve_one(T[k], start)
            residual[k] = res
            if ok:
                q_out[k] = q
                start = q
            else:
                start = self.seeds[branch] if seed is None else np.asarray(seed, dtype=float)
        return q_out, residual

    def all_solutions(self, T: Array) -> Array:
        """The distinct converged solutions from every seed for one pose ``(4, 4)``, ``(M, n)``."""
        found = []
        for s in self.seeds:
            q, _, ok = self.solve_one(np.asarray(T, dtype=float), s)
            if ok:
                found.append(q)
        if not found:
            return np.zeros((0, self.n))
        return unique_rows(np.array(found), tol=1e-6)
