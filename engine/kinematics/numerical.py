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
on all their paths in one compiled loop (numba, :mod:`engine.compiled`), path by path and pose
by pose, with the frames and the Jacobian computed inside the loop from the chain's Rodrigues
terms: a custom arm pays neither pinocchio's per-call cost per pose and iteration nor numpy's
per array operation.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from engine.compiled import kernel
from engine.kinematics.chain import SerialChain, link_frames
from engine.kinematics.opw import unique_rows
from engine.transforms import Array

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
        chain: the same arm as a :class:`SerialChain`; with it, :meth:`solve_paths` runs LM
            on many paths in one compiled loop.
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
        pose that did not converge), as :meth:`solve` does for one path. With a chain and at
        least ``BATCH_MIN_PATHS`` paths, one compiled loop (:func:`_lm_paths`) runs LM on each
        pose in turn, with the chain's frames and Jacobian: the error is ``(R^T (p* - p),
        log(R^T R*))`` in the tool frame (:func:`engine.transforms.rotation_vector`) against
        the tool-frame Jacobian, with the damping, acceptance, clamping and stopping rules of
        :meth:`solve_one` (no ``Jlog6`` factor, and so partly other steps than pinocchio's).
        Without a chain, or for fewer paths, each path is solved with :meth:`solve`
        (pinocchio, pose by pose).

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
        A, Bt, C = self.chain._rodrigues_terms()
        q_out = np.empty((B, S, self.n))
        residual = np.empty((B, S))
        _lm_paths(
            _arg(T),
            _arg(self.seeds[which]),
            _arg(self.lower),
            _arg(self.upper),
            _arg(A),
            _arg(Bt),
            _arg(C),
            _arg(self.chain.axes),
            _arg(self.chain.flange),
            int(self.max_iterations),
            float(self.tol),
            float(STALL_GAIN),
            float(STALL_STEPS),
            float(LAMBDA_MAX),
            float(ROTATION_WEIGHT_M),
            q_out,
            residual,
        )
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


def _arg(x: Array) -> Array:
    """``x`` as a C-contiguous, aligned, writeable float64 array: the one layout the kernels are
    compiled for (a read-only or strided argument would compile another signature)."""
    return np.require(x, dtype=np.float64, requirements=("C", "A", "W"))


@kernel
def _lm_paths(
    T: Array,
    seed: Array,
    lower: Array,
    upper: Array,
    A: Array,
    B: Array,
    C: Array,
    axes: Array,
    flange: Array,
    max_iterations: int,
    tol: float,
    stall_gain: float,
    stall_steps: float,
    lambda_max: float,
    rotation_weight: float,
    q_out: Array,
    residual: Array,
) -> None:  # pragma: no cover - compiled; tested through solve_paths
    """:meth:`NumericalIKSolver.solve_paths` (batched branch) of ``T (P, S, 4, 4)`` from the
    paths' seeds ``seed (P, n)`` into ``q_out (P, S, n)`` (NaN where not converged) and
    ``residual (P, S)``: per path, pose by pose, LM as :meth:`NumericalIKSolver.solve_one` with
    the tool-frame error and Jacobian of :func:`_tool_error` (frames from the chain's Rodrigues
    terms ``A, B, C``, ``axes`` and ``flange``), warm-started from the last converged solution,
    from the seed after a pose that did not converge."""
    P, S = T.shape[0], T.shape[1]
    n = seed.shape[1]
    mid = np.empty(n)
    for j in range(n):
        mid[j] = 0.5 * (lower[j] + upper[j])
    start = np.empty(n)
    q = np.empty(n)
    q_new = np.empty(n)
    dq = np.empty(n)
    v = np.empty(n)
    e = np.empty(6)
    e_new = np.empty(6)
    x = np.empty(6)
    y = np.empty(6)
    J = np.empty((6, n))
    J_new = np.empty((6, n))
    G = np.empty((6, 6))
    M = np.empty((6, 6))
    L = np.empty((6, 6))
    F = np.empty((n + 2, 3, 4))
    joint = np.empty((3, 4))
    rel = np.empty((3, 3))
    for b in range(P):
        for j in range(n):
            start[j] = seed[b, j]
        for k in range(S):
            goal = T[b, k]
            for j in range(n):
                q[j] = _clip(start[j], lower[j], upper[j])
            _tool_error(q, A, B, C, axes, flange, goal, F, joint, rel, e, J)
            cost = 0.0
            for r in range(6):
                cost += e[r] * e[r]
            lam = 1e-3
            stalled = 0
            for _ in range(max_iterations):
                if (
                    math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) < tol
                    and math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]) < tol
                ):
                    break
                # dq = J^T (J J^T + lambda (1 + cost) I)^-1 e
                for r in range(6):
                    for c in range(r + 1):
                        g = 0.0
                        for j in range(n):
                            g += J[r, j] * J[c, j]
                        G[r, c] = G[c, r] = g
                damping = lam * (1.0 + cost)
                for r in range(6):
                    for c in range(6):
                        M[r, c] = G[r, c]
                    M[r, r] += damping
                if _cholesky(M, L, 0.0):
                    _cho_solve(L, e, x)
                else:  # SPD lost to rounding at little damping, or a non-finite error or J
                    _lu_solve(M, e, x)
                finite = math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5])
                for j in range(n):
                    s = 0.0
                    for r in range(6):
                        s += J[r, j] * x[r]
                    dq[j] = s
                if n > 6 and finite:  # (np.linalg.pinv in numba raises on NaN)
                    # dq += (I - J^+ J) 0.1 (mid - q), J^+ J v = J^T (J J^T)^-1 J v for a
                    # well-conditioned J J^T, else with np.linalg.pinv (SVD)
                    for j in range(n):
                        v[j] = 0.1 * (mid[j] - q[j])
                    for r in range(6):
                        s = 0.0
                        for j in range(n):
                            s += J[r, j] * v[j]
                        y[r] = s
                    if _cholesky(G, L, 1e-6):
                        _cho_solve(L, y, x)
                        for j in range(n):
                            s = 0.0
                            for r in range(6):
                                s += J[r, j] * x[r]
                            dq[j] += v[j] - s
                    else:
                        Jp = np.linalg.pinv(J)
                        for j in range(n):
                            s = 0.0
                            for r in range(6):
                                s += Jp[j, r] * y[r]
                            dq[j] += v[j] - s
                for j in range(n):
                    q_new[j] = _clip(q[j] + dq[j], lower[j], upper[j])
                _tool_error(q_new, A, B, C, axes, flange, goal, F, joint, rel, e_new, J_new)
                cost_new = 0.0
                for r in range(6):
                    cost_new += e_new[r] * e_new[r]
                if cost_new < cost or n > 6:
                    # stall test and damping as in solve_one (no stall stop for a redundant arm)
                    stalled = stalled + 1 if cost - cost_new < stall_gain * cost else 0
                    q, q_new = q_new, q
                    e, e_new = e_new, e
                    J, J_new = J_new, J
                    cost = cost_new
                    lam = max(lam / 3.0, 1e-12)
                    if n <= 6 and stalled >= stall_steps:
                        break
                else:
                    if lam >= lambda_max:  # no step size lowers the error: a local minimum
                        break
                    lam = min(lam * 4.0, lambda_max)
            dp = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            dr = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
            if dp < tol and dr < tol:
                residual[b, k] = 0.0
                for j in range(n):
                    q_out[b, k, j] = q[j]
                    start[j] = q[j]
            else:
                residual[b, k] = dp + rotation_weight * dr
                for j in range(n):
                    q_out[b, k, j] = np.nan
                    start[j] = seed[b, j]


@kernel(inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one value (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@kernel
def _tool_error(
    q: Array,
    A: Array,
    B: Array,
    C: Array,
    axes: Array,
    flange: Array,
    goal: Array,
    F: Array,
    joint: Array,
    rel: Array,
    e: Array,
    J: Array,
) -> None:  # pragma: no cover - compiled; tested through solve_paths
    """Tool-frame pose error ``e (6,) = (R^T (p* - p), log(R^T R*))`` of joints ``q (n,)``
    against ``goal (4, 4)`` and the tool-frame Jacobian ``J (6, n)`` (the base-frame geometric
    Jacobian of :meth:`SerialChain.jacobian`, both halves rotated by ``R^T``). The frames
    ``F (n + 2, 3, 4)`` (top rows) come from :func:`engine.kinematics.chain.link_frames`;
    ``joint (3, 4)`` and ``rel (3, 3)`` are scratch."""
    n = q.shape[0]
    link_frames(q, A, B, C, flange, F, joint)
    t = n + 1
    d0, d1, d2 = goal[0, 3] - F[t, 0, 3], goal[1, 3] - F[t, 1, 3], goal[2, 3] - F[t, 2, 3]
    for r in range(3):
        e[r] = F[t, 0, r] * d0 + F[t, 1, r] * d1 + F[t, 2, r] * d2
        for c in range(3):
            rel[r, c] = F[t, 0, r] * goal[0, c] + F[t, 1, r] * goal[1, c] + F[t, 2, r] * goal[2, c]
    _rotation_log(rel, e)
    for i in range(n):
        f = i + 1
        z0 = F[f, 0, 0] * axes[i, 0] + F[f, 0, 1] * axes[i, 1] + F[f, 0, 2] * axes[i, 2]
        z1 = F[f, 1, 0] * axes[i, 0] + F[f, 1, 1] * axes[i, 1] + F[f, 1, 2] * axes[i, 2]
        z2 = F[f, 2, 0] * axes[i, 0] + F[f, 2, 1] * axes[i, 1] + F[f, 2, 2] * axes[i, 2]
        a0, a1, a2 = F[t, 0, 3] - F[f, 0, 3], F[t, 1, 3] - F[f, 1, 3], F[t, 2, 3] - F[f, 2, 3]
        l0 = z1 * a2 - z2 * a1
        l1 = z2 * a0 - z0 * a2
        l2 = z0 * a1 - z1 * a0
        for r in range(3):
            J[r, i] = F[t, 0, r] * l0 + F[t, 1, r] * l1 + F[t, 2, r] * l2
            J[3 + r, i] = F[t, 0, r] * z0 + F[t, 1, r] * z1 + F[t, 2, r] * z2


@kernel
def _rotation_log(
    R: Array, e: Array
) -> None:  # pragma: no cover - compiled; tested through solve_paths
    """:func:`engine.transforms.rotation_vector` of one rotation ``R (3, 3)`` into ``e[3:6]``:
    ``w angle / sin`` from the antisymmetric part ``w = sin angle * axis`` (``w`` itself below
    a sine of 1e-12), and near pi (cos < -0.99) axis * angle as
    :func:`engine.transforms.matrix_to_axis_angle` gives them (the axis from the dominant column
    of (R + I) / 2 where the antisymmetric part has vanished)."""
    u0, u1, u2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    w0, w1, w2 = 0.5 * u0, 0.5 * u1, 0.5 * u2
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    sin = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    cos = 0.5 * (trace - 1.0)
    if not cos < -0.99:
        scale = math.atan2(sin, cos) / max(sin, 1e-300) if sin > 1e-12 else 1.0
        e[3], e[4], e[5] = w0 * scale, w1 * scale, w2 * scale
        return
    cos = min(max((trace - 1.0) / 2.0, -1.0), 1.0)
    sin = 0.5 * math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    angle = math.atan2(sin, cos)
    if sin > 1e-7:
        h = max(2.0 * sin, 1e-300)
        e[3], e[4], e[5] = u0 / h * angle, u1 / h * angle, u2 / h * angle
        return
    col = 0  # the first largest diagonal entry of (R + I) / 2, as np.argmax picks it
    for c in (1, 2):
        if (R[c, c] + 1.0) / 2.0 > (R[col, col] + 1.0) / 2.0:
            col = c
    b0 = (R[0, col] + (1.0 if col == 0 else 0.0)) / 2.0
    b1 = (R[1, col] + (1.0 if col == 1 else 0.0)) / 2.0
    b2 = (R[2, col] + (1.0 if col == 2 else 0.0)) / 2.0
    norm = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    e[3], e[4], e[5] = b0 / norm * angle, b1 / norm * angle, b2 / norm * angle


@kernel
def _cholesky(
    A: Array, L: Array, ratio: float
) -> bool:  # pragma: no cover - compiled; tested through solve_paths
    """Lower Cholesky factor ``L`` of the symmetric ``A (m, m)`` (its lower triangle is
    written); False, with ``L`` incomplete, where a pivot ``L[j, j]^2`` is not above ``ratio``
    times ``A[j, j]``: with ``ratio = 0`` where A is not positive definite, with a positive
    ``ratio`` also where a row of A is nearly a combination of the ones before it."""
    m = A.shape[0]
    for j in range(m):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > ratio * A[j, j]:
            return False
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return True


@kernel
def _cho_solve(
    L: Array, b: Array, x: Array
) -> None:  # pragma: no cover - compiled; tested through solve_paths
    """``x = (L L^T)^-1 b`` for the lower Cholesky factor ``L (m, m)``."""
    m = L.shape[0]
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, m):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@kernel
def _lu_solve(
    A: Array, b: Array, x: Array
) -> None:  # pragma: no cover - compiled; tested through solve_paths
    """``x = A^-1 b`` for ``A (m, m)`` by Gaussian elimination with partial pivoting (the LU of
    ``np.linalg.solve``); ``A`` is overwritten. NaN in, NaN out."""
    m = A.shape[0]
    for i in range(m):
        x[i] = b[i]
    for j in range(m):
        p = j
        for i in range(j + 1, m):
            if abs(A[i, j]) > abs(A[p, j]):
                p = i
        if p != j:
            for c in range(m):
                A[j, c], A[p, c] = A[p, c], A[j, c]
            x[j], x[p] = x[p], x[j]
        for i in range(j + 1, m):
            f = A[i, j] / A[j, j]
            for c in range(j + 1, m):
                A[i, c] -= f * A[j, c]
            x[i] -= f * x[j]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for c in range(i + 1, m):
            s -= A[i, c] * x[c]
        x[i] = s / A[i, i]
