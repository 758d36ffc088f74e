"""Analytic inverse kinematics of ortho-parallel 6R arms with a spherical wrist (OPW).

Brandstötter, Angerer, Hofbaur (2014), "An analytical solution of the inverse kinematics problem
of industrial serial manipulators with an ortho-parallel basis and a spherical wrist" (Austrian
Robotics Workshop). Parameter conventions are those of the ROS-Industrial reference implementation
``opw_kinematics`` (Jmeyer1292/opw_kinematics, ``include/opw_kinematics/opw_kinematics_impl.h``),
whose parameter files ship in the ROS-I support packages (``opw_parameters_*.yaml``):

* seven lengths ``a1, a2, b, c1, c2, c3, c4`` (metres): at internal zero the arm points straight
  up; joint 2 sits at ``(a1, b, c1)``, the upper arm is ``c2`` long, the forearm reaches the wrist
  centre ``(a2, 0, c3)`` from the elbow, the flange is ``c4`` beyond the wrist centre;
* controller joint values ``q`` and the paper's angles ``theta`` are related per joint by
  ``theta = q * sign - offset``, i.e. ``q = (theta + offset) * sign``.

Here the eight solutions are computed for a whole stack of poses at once (numpy, no loop over
samples), one branch per call, which is what the placement optimiser evaluates (DESIGN.md). The
wrist angles are taken as ZYZ Euler angles of ``R_0c^T R`` rather than the paper's acos form so
that theta5 stays accurate near the wrist singularity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import numpy as np

from engine.kinematics.chain import SerialChain
from engine.transforms import Array, axis_angle_to_matrix, homogeneous, rot_y, rot_z

TWO_PI = 2.0 * np.pi

#: Slack (metres) below which a reach excess counts as rounding, not as out of reach.
REACH_TOL = 1e-12

#: Branch names; bit 0 = elbow, bit 1 = shoulder, bit 2 = wrist (matches opw_kinematics' order).
OPW_BRANCHES: tuple[str, ...] = tuple(
    f"shoulder={s},elbow={e},wrist={w}"
    for w in ("noflip", "flip")
    for s in ("front", "back")
    for e in ("up", "down")
)


def wrap_to_pi(q: Array) -> Array:
    """Angles wrapped to (-pi, pi] (NaN stays NaN).

    Subtracting the nearest whole turn costs a fraction of np.mod on float arrays; the two
    ``where`` keep the half-open interval at rounding ties.
    """
    w = q - TWO_PI * np.rint(q * (1.0 / TWO_PI))
    w = np.where(w > np.pi, w - TWO_PI, w)
    return np.where(w <= -np.pi, w + TWO_PI, w)


def turn_copies_within_limits(
    solutions: Array, lower: Array, upper: Array, tol: float = 1e-9
) -> Array:
    """Every ``q + 2 pi k`` copy (per joint) of the given solutions that lies within the limits.

    A revolute joint with more than 2 pi of travel reaches the same pose at several joint values;
    a path that stays on one branch may need any of them, so all count as solutions.

    Args:
        solutions: ``(M, n)`` finite joint vectors (any representative modulo 2 pi).
        lower, upper: ``(n,)`` joint limits.
        tol: slack on the limits.

    Returns:
        ``(K, n)`` distinct joint vectors within the limits.
    """
    out: list[Array] = []
    for q in solutions:
        per_joint = []
        for j, v in enumerate(q):
            ks = np.arange(np.floor((lower[j] - tol - v) / TWO_PI), np.ceil((upper[j] + tol - v) / TWO_PI) + 1)
            vals = v + TWO_PI * ks
            per_joint.append(vals[(vals >= lower[j] - tol) & (vals <= upper[j] + tol)])
        if any(len(p) == 0 for p in per_joint):
            continue
        out.extend(np.array(c) for c in product(*per_joint))
    if not out:
        return np.zeros((0, solutions.shape[1]))
    stacked = np.clip(np.array(out), lower, upper)
    return unique_rows(stacked)


def unique_rows(q: Array, tol: float = 1e-9) -> Array:
    """Rows of ``q`` with near-duplicates (max-abs difference < ``tol``) removed, order kept."""
    keep: list[Array] = []
    for row in q:
        if not any(np.max(np.abs(row - k)) < tol for k in keep):
            keep.append(row)
    return np.array(keep).reshape(-1, q.shape[1])


def branch_of_solution(solver: AnalyticBranches, T: Array, q: Array, tol: float = 1e-6) -> Array:
    """Index of the branch of ``solver`` whose solution at ``T (N,4,4)`` equals ``q (N,6)`` mod 2 pi.

    -1 where no branch matches (unreachable, or within ``tol`` of a branch boundary ambiguity).
    """
    q = np.asarray(q, dtype=float)
    best = np.full(q.shape[0], -1)
    best_err = np.full(q.shape[0], np.inf)
    for b in range(len(solver.branches)):
        qb, _ = solver.solve(T, b)
        err = np.max(np.abs(wrap_to_pi(qb - q)), axis=-1)
        better = np.nan_to_num(err, nan=np.inf) < np.minimum(best_err, tol)
        best = np.where(better, b, best)
        best_err = np.where(better, err, best_err)
    return best


class AnalyticBranches:
    """Protocol-ish base of the closed-form solvers: ``branches`` and ``solve`` (see IKSolver).

    Their ``solve`` also takes one branch per pose, ``branch (N,)``: the closed form picks its
    signs per row, so a batch mixing branches costs one call.
    """

    branches: tuple[str, ...]
    per_row_branches = True

    def solve(self, T: Array, branch: int | Array, seed: Array | None = None) -> tuple[Array, Array]:
        raise NotImplementedError


def branch_bits(branch: int | Array, n: int) -> tuple[Array, Array, Array]:
    """Bits 0, 1 and 2 of ``branch`` (one for all ``n`` poses, or one per pose) as booleans.

    Raises:
        ValueError: a branch outside 0..7, or a per-pose array of the wrong length.
    """
    b = np.asarray(branch)
    if b.ndim and b.shape != (n,):
        raise ValueError(f"branch must be one index or one per pose ({n}), got shape {b.shape}")
    if np.any((b < 0) | (b >= 8)):
        bad = int(np.ravel(b)[np.flatnonzero((np.ravel(b) < 0) | (np.ravel(b) >= 8))[0]])
        raise ValueError(f"branch {bad} out of range; branches are 0..7")
    b = b.astype(np.int64)
    return (b & 1) != 0, (b & 2) != 0, (b & 4) != 0


@dataclass(frozen=True)
class OPWParameters:
    """OPW geometry of one arm (metres, radians), as in ROS-I ``opw_parameters_*.yaml``.

    Attributes:
        a1: shoulder offset along x (joint 2 from joint 1 axis).
        a2: elbow offset (wrist centre from the forearm axis through joint 3), signed.
        b: lateral offset along y of the wrist plane.
        c1: height of joint 2 above the base frame.
        c2: upper arm length (joint 2 to joint 3).
        c3: forearm length (joint 3 to the wrist centre along the forearm).
        c4: wrist centre to flange.
        offsets: ``theta = q * sign - offset`` per joint.
        sign_corrections: +1 / -1 per joint.
    """

    a1: float
    a2: float
    b: float
    c1: float
    c2: float
    c3: float
    c4: float
    offsets: tuple[float, ...] = (0.0,) * 6
    sign_corrections: tuple[int, ...] = (1,) * 6

    def to_internal(self, q: Array) -> Array:
        """Paper angles ``theta = q * sign - offset`` of controller joint values ``(..., 6)``."""
        return np.asarray(q, dtype=float) * np.asarray(self.sign_corrections) - np.asarray(self.offsets)

    def to_controller(self, theta: Array) -> Array:
        """Controller joint values ``q = (theta + offset) * sign`` (sign is +-1, its own inverse)."""
        return (np.asarray(theta, dtype=float) + np.asarray(self.offsets)) * np.asarray(self.sign_corrections)


def opw_forward(p: OPWParameters, q: Array) -> Array:
    """Closed-form forward kinematics of the OPW arm, ``(..., 4, 4)`` for ``q (..., 6)``.

    Transcribes ``opw_kinematics::forward`` (opw_kinematics_impl.h): wrist centre
    ``c = Rz(t1) (c2 sin t2 + k sin(t2 + t3 + psi3) + a1, b, c2 cos t2 + k cos(t2 + t3 + psi3))
    + (0, 0, c1)`` with ``k = hypot(a2, c3)``, ``psi3 = atan2(a2, c3)``; orientation
    ``R = Rz(t1) Ry(t2 + t3) Rz(t4) Ry(t5) Rz(t6)``; flange ``u = c + c4 R e_z``. Used as the
    independent reference for :func:`opw_chain` in the tests.
    """
    t = p.to_internal(q)
    t1, t2, t3, t4, t5, t6 = (t[..., i] for i in range(6))
    psi3 = np.arctan2(p.a2, p.c3)
    k = np.hypot(p.a2, p.c3)
    cx1 = p.c2 * np.sin(t2) + k * np.sin(t2 + t3 + psi3) + p.a1
    cz1 = p.c2 * np.cos(t2) + k * np.cos(t2 + t3 + psi3)
    s1, c1 = np.sin(t1), np.cos(t1)
    c = np.stack([cx1 * c1 - p.b * s1, cx1 * s1 + p.b * c1, cz1 + p.c1], axis=-1)
    R = rot_z(t1) @ rot_y(t2 + t3) @ rot_z(t4) @ rot_y(t5) @ rot_z(t6)
    return homogeneous(R, c + p.c4 * R[..., :, 2])


def opw_chain(p: OPWParameters) -> SerialChain:
    """The :class:`SerialChain` whose ``forward(q)`` equals :func:`opw_forward` for controller ``q``.

    Link frames are the paper's frames at the internal angles: joint 1 about z at the base origin,
    joint 2 about y at ``(a1, b, c1)``, joint 3 about y at ``c2`` up the upper arm, joint 4 about z
    at the elbow offset ``(a2, 0, 0)``, joint 5 about y at the wrist centre ``c3`` further, joint 6
    about z at the flange ``c4`` beyond. The sign correction flips the axis and the offset becomes
    a fixed turn in the joint placement: ``Rot(a, s q - o) = Rot(a, -o) Rot(s a, q)``.
    """
    ez, ey = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    positions = [(0, 0, 0), (p.a1, p.b, p.c1), (0, 0, p.c2), (p.a2, 0, 0), (0, 0, p.c3), (0, 0, p.c4)]
    base_axes = [ez, ey, ey, ez, ey, ez]
    origins = np.empty((6, 4, 4))
    axes = np.empty((6, 3))
    for i in range(6):
        origins[i] = homogeneous(axis_angle_to_matrix(base_axes[i], -p.offsets[i]), np.array(positions[i], float))
        axes[i] = p.sign_corrections[i] * base_axes[i]
    return SerialChain(origins=origins, axes=axes, flange=np.eye(4))


class OPWSolver(AnalyticBranches):
    """Closed-form IK of an OPW arm, vectorised over poses (implements ``IKSolver``).

    Branch ``b``: bit 0 elbow (up = the ``+acos`` elbow of opw_kinematics' theta3_i / theta3_iii),
    bit 1 shoulder (front = theta1_i, facing the wrist centre; back = theta1_ii, reaching over),
    bit 2 wrist (flip: theta4 + pi, -theta5, theta6 - pi). The same index always means the same
    sign choice of the closed form, so joint values are continuous along a path within a branch
    away from the singular sets.
    """

    branches = OPW_BRANCHES

    def __init__(self, params: OPWParameters, lower: Array, upper: Array) -> None:
        self.params = params
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self._sign = np.asarray(params.sign_corrections, dtype=float)
        self._offset = np.asarray(params.offsets, dtype=float)

    def solve(self, T: Array, branch: int | Array, seed: Array | None = None) -> tuple[Array, Array]:
        """One branch of the IK for poses ``T (N, 4, 4)`` of tool0 in the base frame.

        ``branch``: one for every pose, or one per pose ``(N,)``.

        Follows opw_kinematics' ``inverse`` for theta1..theta3 (paper sec. 3, position part):
        wrist centre ``C = p - c4 R e_z``; ``n_x1 = sqrt(Cx^2 + Cy^2 - b^2) - a1``; shoulder
        front ``theta1 = atan2(Cy, Cx) - atan2(b, n_x1 + a1)``, back ``+ atan2(...) - pi``;
        elbow triangle with sides ``c2``, ``k = hypot(a2, c3)`` and ``s`` (shoulder to wrist
        centre in the arm plane, ``s1`` front / ``s2`` back with ``n_x1 + 2 a1``).

        Returns:
            ``q (N, 6)`` in (-pi, pi] (NaN rows where out of reach) and the reach residual
            ``(N,)`` in metres: how far ``s`` lies outside ``[|c2 - k|, c2 + k]`` plus how far the
            wrist centre lies inside the ``|b|`` cylinder about axis 1; 0 where reachable.
        """
        p = self.params
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        elbow_down, back, flip = branch_bits(branch, T.shape[0])
        R = T[:, :3, :3]
        C = T[:, :3, 3] - p.c4 * R[:, :, 2]

        r2 = C[:, 0] ** 2 + C[:, 1] ** 2 - p.b * p.b
        # Wrist centre inside the b-cylinder about axis 1: no shoulder angle reaches it.
        cyl_excess = np.sqrt(np.maximum(-r2, 0.0))
        nx1 = np.sqrt(np.maximum(r2, 0.0)) - p.a1
        tmp1 = np.arctan2(C[:, 1], C[:, 0])
        tmp2 = np.arctan2(p.b, nx1 + p.a1)
        dz = C[:, 2] - p.c1
        kappa2 = p.a2 * p.a2 + p.c3 * p.c3
        k = np.sqrt(kappa2)
        t1 = np.where(back, tmp1 + tmp2 - np.pi, tmp1 - tmp2)
        reach_x = np.where(back, nx1 + 2.0 * p.a1, nx1)
        sgn_x = np.where(back, -1.0, 1.0)
        s_sq = reach_x * reach_x + dz * dz
        s = np.sqrt(s_sq)
        residual = cyl_excess + np.maximum(s - (p.c2 + k), 0.0) + np.maximum(abs(p.c2 - k) - s, 0.0)

        with np.errstate(invalid="ignore", divide="ignore"):
            cos2 = np.clip((s_sq + p.c2 * p.c2 - kappa2) / (2.0 * s * p.c2), -1.0, 1.0)
            cos3 = np.clip((s_sq - p.c2 * p.c2 - kappa2) / (2.0 * p.c2 * k), -1.0, 1.0)
        cos2 = np.where(np.isfinite(cos2), cos2, 1.0)
        a2_ = np.arccos(cos2)
        a3_ = np.arccos(cos3)
        phi = np.arctan2(p.a2, p.c3)
        base2 = sgn_x * np.arctan2(reach_x, dz)
        # opw_kinematics pairs -acos(theta2) with +acos(theta3) in its solutions i / iii.
        t2 = np.where(elbow_down, base2 + a2_, base2 - a2_)
        t3 = np.where(elbow_down, -a3_, a3_) - phi

        # Wrist: R_ce = (Rz(t1) Ry(t2 + t3))^T R = Rz(t4) Ry(t5) Rz(t6) (ZYZ Euler angles).
        s1, c1 = np.sin(t1), np.cos(t1)
        t23 = t2 + t3
        s23, c23 = np.sin(t23), np.cos(t23)
        # Rows of R_0c^T: x_c = (c1 c23, s1 c23, -s23), y_c = (-s1, c1, 0), z_c = (c1 s23, s1 s23, c23);
        # the dot products with the columns of R are written out (no stacks of 3-vectors).
        c1c23, s1c23, c1s23, s1s23 = c1 * c23, s1 * c23, c1 * s23, s1 * s23

        def dot_x(col: Array) -> Array:
            return c1c23 * col[:, 0] + s1c23 * col[:, 1] - s23 * col[:, 2]

        def dot_y(col: Array) -> Array:
            return c1 * col[:, 1] - s1 * col[:, 0]

        def dot_z(col: Array) -> Array:
            return c1s23 * col[:, 0] + s1s23 * col[:, 1] + c23 * col[:, 2]

        Rx_, Ry_, Rz_ = R[:, :, 0], R[:, :, 1], R[:, :, 2]
        m02, m12, m22 = dot_x(Rz_), dot_y(Rz_), dot_z(Rz_)
        m20, m21 = dot_z(Rx_), dot_z(Ry_)
        t5 = np.arctan2(np.hypot(m02, m12), m22)
        t4 = np.arctan2(m12, m02)
        t6 = np.arctan2(m21, -m20)
        # At the wrist singularity only t4 + t6 (t5 = 0) or t6 - t4 (t5 = pi) is defined: t4 = 0.
        singular = np.hypot(m02, m12) < 1e-12
        if np.any(singular):
            m00, m10, m11 = dot_x(Rx_), dot_y(Rx_), dot_y(Ry_)
            t6_sing = np.where(m22 > 0, np.arctan2(m10, m00), np.arctan2(m10, m11))
            t4 = np.where(singular, 0.0, t4)
            t6 = np.where(singular, t6_sing, t6)
        t4 = np.where(flip, t4 + np.pi, t4)
        t5 = np.where(flip, -t5, t5)
        t6 = np.where(flip, t6 - np.pi, t6)

        theta = np.stack([t1, t2, t3, t4, t5, t6], axis=-1)
        q = wrap_to_pi((theta + self._offset) * self._sign)
        # Rounding at exactly reachable poses (|cos| = 1 + 1e-16) is not a lack of reach.
        residual = np.maximum(residual - REACH_TOL, 0.0)
        q[residual > 0.0] = np.nan
        return q, residual

    def branch_of(self, q: Array) -> Array:
        """Branch index ``(N,)`` of controller joint vectors ``q (N, 6)`` (-1 if ambiguous)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return branch_of_solution(self, opw_forward(self.params, q), q)

    @staticmethod
    def wrist_twin(branch: int) -> int:
        """The branch with the other wrist (bit 2): at every placement it reaches the same poses
        with the same arm (joints 1-3) and theta4 + pi, -theta5, theta6 - pi, so the same
        |det J| and f_m (eq. 10); only the wrist's joint limits and collisions can differ."""
        return branch ^ 4

    def det_jacobian(self, q: Array) -> Array:
        """det J of tool0 (eq. 9, base frame) for controller joints ``q (..., 6)``, in closed form.

        A spherical wrist splits the Jacobian at the wrist centre into blocks, det J =
        det(A) det(C): A the wrist centre's linear velocity from joints 1-3, C the wrist's
        angular part (det C = sin theta5); moving the reference point to tool0 leaves det J as
        it is. For the OPW geometry this is

            det J = -s c2 k sin(theta3 + phi) (a1 + c2 sin theta2 + k sin(theta2 + theta3 + phi)) sin theta5

        with ``k = hypot(a2, c3)``, ``phi = atan2(a2, c3)`` and ``s`` the product of the sign
        corrections: the elbow factor, the wrist centre's distance from axis 1 within the arm
        plane (the shoulder singularity) and the wrist. The lateral offset b does not enter:
        joints 2 and 3 move the wrist centre within the arm plane, so only joint 1's velocity
        normal to that plane counts. It matches the geometric Jacobian's determinant to
        rounding (tests/engine/test_kinematics.py).
        """
        p = self.params
        th = p.to_internal(q)
        t2, t3, t5 = th[..., 1], th[..., 2], th[..., 4]
        k = math.hypot(p.a2, p.c3)
        phi = math.atan2(p.a2, p.c3)
        shoulder = p.a1 + p.c2 * np.sin(t2) + k * np.sin(t2 + t3 + phi)
        s = float(np.prod(p.sign_corrections))
        return (-s * p.c2 * k) * np.sin(t3 + phi) * shoulder * np.sin(t5)

    def all_solutions(self, T: Array) -> Array:
        """Every branch's solution for one pose ``(4, 4)`` plus in-limit +-2 pi copies, ``(M, 6)``."""
        sols = [self.solve(np.asarray(T)[None], b)[0][0] for b in range(8)]
        finite = np.array([s for s in sols if np.all(np.isfinite(s))]).reshape(-1, 6)
        return turn_copies_within_limits(finite, self.lower, self.upper)
