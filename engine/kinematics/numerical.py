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

The optimiser evaluates many placements at once; :meth:`NumericalIKSolver.solve_paths` runs LM
on all their paths together (numpy, pose k of every path in one batch), so a custom arm pays
numpy's per-call cost once per pose index instead of pinocchio's per pose and iteration.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from engine.kinematics.chain import SerialChain
from engine.kinematics.opw import unique_rows
from engine.transforms import Array, rotation_vector

#: Weight turning a rotation error (rad) into metres for the residual (0.1 m lever arm).
ROTATION_WEIGHT_M = 0.1
#: LM stops early when ``STALL_STEPS`` accepted steps in a row each lower the squared error by
#: less than ``STALL_GAIN`` of it (it has settled on the nearest reachable pose; not for
#: redundant arms, which take every step), or when the damping reaches ``LAMBDA_MAX`` without
#: a step that lowers it.
STALL_GAIN = 1e-6
STALL_STEPS = 3
LAMBDA_MAX = 1e6
#: :meth:`NumericalIKSolver.solve_paths` batches LM over paths from this many paths on.
BATCH_MIN_PATHS = 4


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
        chain: the same arm as a :class:`SerialChain` (numpy FK and Jacobian); with it,
            :meth:`solve_paths` runs LM on many paths at once.
    """

    def __init__(
        self,
        model: pin.Model,
        tip_frame: str = "tool0",
        max_iterations: int = 200,
        tol: float = 1e-10,
        chain: SerialChain | None = None,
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
        self.chain = chain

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
                # cost; once steps stop gaining, more of them only cost time. (A redundant
                # arm takes every step, its null-space pull included: no stall test there.)
                stalled = stalled + 1 if cost - cost_new < STALL_GAIN * cost else 0
                q, e, current, cost = q_new, e_new, current_new, cost_new
                lam = max(lam / 3.0, 1e-12)
                if stalled >= STALL_STEPS and self.n <= 6:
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

    def solve_paths(self, T: Array, branch: int | Array) -> tuple[Array, Array]:
        """:meth:`solve` on each of the paths ``T (B, S, 4, 4)``, all paths at once.

        Path b starts from the seed of its branch (``branch``: one for all, or ``(B,)``) and
        each pose warm-starts from that path's previous solution (from the seed again after a
        pose that did not converge), as :meth:`solve` does for one path. The S poses are taken
        in turn; each turn is one LM run on B poses, vectorised with the numpy chain: the
        error is ``(R^T (p* - p), log(R^T R*))`` in the tool frame against the tool-frame
        Jacobian, with the damping, acceptance, clamping and stopping rules of
        :meth:`solve_one`. Without a chain, or for fewer than ``BATCH_MIN_PATHS`` paths (where
        pinocchio pose by pose is faster than numpy's per-call cost), the paths are solved one
        by one.

        Returns ``q (B, S, n)`` (NaN where LM did not converge) and the residual ``(B, S)``.
        """
        T = np.asarray(T, dtype=float)
        B, S = T.shape[:2]
        which = np.broadcast_to(np.asarray(branch, dtype=np.int64), (B,))
        if np.any((which < 0) | (which >= len(self.seeds))):
            raise ValueError(f"branch out of range; branches are 0..{len(self.seeds) - 1}")
        if self.chain is None or B < BATCH_MIN_PATHS:
            out = [self.solve(T[b], int(which[b])) for b in range(B)]
            return np.stack([q for q, _ in out]), np.stack([r for _, r in out])
        q_out = np.full((B, S, self.n), np.nan)
        residual = np.zeros((B, S))
        seed = self.seeds[which]
        start = seed.copy()
        for k in range(S):
            q, res, ok = self._lm_batch(T[:, k], start)
            q_out[ok, k] = q[ok]
            residual[:, k] = res
            start = np.where(ok[:, None], q, seed)
        return q_out, residual

    def _errors(self, q: Array, goal: Array) -> tuple[Array, Array]:
        """Tool-frame pose errors ``(B, 6)`` of joints ``q (B, n)`` against ``goal (B, 4, 4)``
        and the tool-frame Jacobians ``(B, 6, n)``."""
        assert self.chain is not None
        F = self.chain.frames(q)
        tool = F[:, -1]
        R = tool[:, :3, :3]
        Rt = np.swapaxes(R, -1, -2)
        dp = np.einsum("bij,bj->bi", Rt, goal[:, :3, 3] - tool[:, :3, 3])
        J = self.chain.jacobian(q, F)
        J_local = np.concatenate([Rt @ J[:, :3], Rt @ J[:, 3:]], axis=1)
        return np.concatenate([dp, rotation_vector(Rt @ goal[:, :3, :3])], axis=1), J_local

    def _lm_batch(self, goal: Array, q0: Array) -> tuple[Array, Array, Array]:
        """LM from ``q0 (B, n)`` to tool0 poses ``goal (B, 4, 4)``: q, residual, converged."""
        B, n = q0.shape
        q = np.clip(q0, self.lower, self.upper)
        e, J = self._errors(q, goal)
        cost = np.einsum("bi,bi->b", e, e)
        lam = np.full(B, 1e-3)
        stalled = np.zeros(B, dtype=int)
        running = np.ones(B, dtype=bool)
        converged = np.zeros(B, dtype=bool)
        mid = 0.5 * (self.lower + self.upper)
        eye6 = np.eye(6)
        for _ in range(self.max_iterations):
            done = (np.linalg.norm(e[:, :3], axis=1) < self.tol) & (np.linalg.norm(e[:, 3:], axis=1) < self.tol)
            converged |= done & running
            running &= ~done
            idx = np.flatnonzero(running)
            if idx.size == 0:
                break
            Ji, ei = J[idx], e[idx]
            A = Ji @ np.swapaxes(Ji, -1, -2) + (lam[idx] * (1.0 + cost[idx]))[:, None, None] * eye6
            dq = np.einsum("bji,bj->bi", Ji, np.linalg.solve(A, ei[..., None])[..., 0])
            if n > 6:
                Jp = np.linalg.pinv(Ji)
                null = np.eye(n) - Jp @ Ji
                dq = dq + np.einsum("bij,bj->bi", null, 0.1 * (mid - q[idx]))
            q_new = np.clip(q[idx] + dq, self.lower, self.upper)
            e_new, J_new = self._errors(q_new, goal[idx])
            cost_new = np.einsum("bi,bi->b", e_new, e_new)
            accept = (cost_new < cost[idx]) | (n > 6)
            a = idx[accept]
            gain_small = cost[a] - cost_new[accept] < STALL_GAIN * cost[a]
            stalled[a] = np.where(gain_small, stalled[a] + 1, 0)
            q[a], e[a], J[a], cost[a] = q_new[accept], e_new[accept], J_new[accept], cost_new[accept]
            lam[a] = np.maximum(lam[a] / 3.0, 1e-12)
            r = idx[~accept]
            running[r[lam[r] >= LAMBDA_MAX]] = False
            lam[r] = np.minimum(lam[r] * 4.0, LAMBDA_MAX)
            if n <= 6:  # a redundant arm takes every step: no stall test (see solve_one)
                running[a[stalled[a] >= STALL_STEPS]] = False
        dp = np.linalg.norm(e[:, :3], axis=1)
        dr = np.linalg.norm(e[:, 3:], axis=1)
        converged |= (dp < self.tol) & (dr < self.tol)
        residual = np.where(converged, 0.0, dp + ROTATION_WEIGHT_M * dr)
        return q, residual, converged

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
