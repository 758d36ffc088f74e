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

Here a whole stack of poses is solved per call, one branch for all or one per pose, which is what
the placement optimiser evaluates (docs/architecture.md). The closed form runs as one compiled loop over the
poses (numba): the optimiser's calls are small batches, where a numpy formulation pays tens of
microseconds per array operation. The wrist angles are taken as ZYZ Euler angles of
``R_0c^T R`` rather than the paper's acos form so that theta5 stays accurate near the wrist
singularity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import numpy as np

from engine.compiled import kernel
from engine.kinematics.chain import SerialChain
from engine.robots.model import solve_paths_posewise
from engine.transforms import Array, Index, axis_angle_to_matrix, homogeneous, rot_y, rot_z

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
            ks = np.arange(
                np.floor((lower[j] - tol - v) / TWO_PI), np.ceil((upper[j] + tol - v) / TWO_PI) + 1
            )
            vals = v + TWO_PI * ks
            per_joint.append(vals[(vals >= lower[j] - tol) & (vals <= upper[j] + tol)])
        if any(len(p) == 0 for p in per_joint):
            continue
        out.extend(np.array(c) for c in product(*per_joint))
    if not out:
        return np.zeros((0, solutions.shape[1]))
    stacked = np.clip(np.array(out), lower, upper)
    return unique_rows(stacked)


#: Rows compared against all others at a time in ``unique_rows``: bounds its scratch memory to
#: ``UNIQUE_ROWS_BLOCK * n * cols`` floats.
UNIQUE_ROWS_BLOCK = 256


def unique_rows(q: Array, tol: float = 1e-9) -> Array:
    """Rows of ``q`` with near-duplicates (max-abs difference < ``tol``) removed, order kept.

    A row is dropped when an earlier row that is kept lies within ``tol`` of it (first come,
    first kept; a row with a NaN is near no row and always kept). The pairwise distances are one
    array operation per block of rows; only the rows that have an earlier neighbour at all (the
    duplicates, usually none or a few) are decided one by one, in order.
    """
    q = np.asarray(q, dtype=float)
    q = q.reshape(-1, q.shape[-1]) if q.ndim else q.reshape(-1, 1)
    n = q.shape[0]
    has_earlier = np.zeros(n, dtype=bool)
    near: dict[int, Index] = {}
    for start in range(0, n, UNIQUE_ROWS_BLOCK):
        block = q[start : start + UNIQUE_ROWS_BLOCK]
        close = np.max(np.abs(block[:, None, :] - q[None, :, :]), axis=-1, initial=0.0) < tol
        rows = np.arange(start, start + len(block))
        close &= np.arange(n)[None, :] < rows[:, None]  # earlier rows only
        for r in np.flatnonzero(close.any(axis=1)):
            has_earlier[start + r] = True
            near[start + int(r)] = np.flatnonzero(close[r])
    keep = ~has_earlier
    for i in np.flatnonzero(has_earlier):  # ascending: every earlier row is decided already
        keep[i] = not np.any(keep[near[int(i)]])
    return q[keep]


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
    """Base of the closed-form solvers (:class:`engine.robots.model.IKSolver`): a subclass
    gives ``branches``, ``solve`` and ``all_solutions``, and ``wrist_twin`` where it has one.

    Their ``solve`` also takes one branch per pose, ``branch (N,)``: the closed form picks its
    signs per row, so a batch mixing branches costs one call. They are exact to rounding
    (``tol`` 0.0), and every pose is solved on its own, so paths are solved as one stack of
    poses (:func:`engine.robots.model.solve_paths_posewise`).
    """

    branches: tuple[str, ...]
    tol = 0.0
    per_row_branches = True

    def solve(
        self, T: Array, branch: int | Array, seed: Array | None = None
    ) -> tuple[Array, Array]:
        raise NotImplementedError

    def all_solutions(self, T: Array) -> Array:
        raise NotImplementedError

    def solve_paths(self, T: Array, branch: int | Array) -> tuple[Array, Array]:
        """The paths ``T (B, S, 4, 4)`` on ``branch`` (one, or one per path): ``q (B, S, 6)``
        and the residual ``(B, S)``, in one call of :meth:`solve`."""
        return solve_paths_posewise(self, T, branch)

    def wrist_twin(self, branch: int) -> int | None:
        """None: no branch is known to share the arm of another (see IKSolver.wrist_twin)."""
        return None


def branch_indices(branch: int | Array, n: int) -> Array:
    """``branch`` (one for all ``n`` poses, or one per pose) as ``(n,)`` int64 indices.

    Raises:
        ValueError: a branch outside 0..7, or a per-pose array of the wrong length.
    """
    if isinstance(branch, (int, np.integer)) and 0 <= branch < 8:  # the common case, fast
        return np.full(n, int(branch), dtype=np.int64)
    b = np.asarray(branch)
    if b.ndim and b.shape != (n,):
        raise ValueError(f"branch must be one index or one per pose ({n}), got shape {b.shape}")
    if ((b < 0) | (b >= 8)).any():
        bad = int(np.ravel(b)[np.flatnonzero((np.ravel(b) < 0) | (np.ravel(b) >= 8))[0]])
        raise ValueError(f"branch {bad} out of range; branches are 0..7")
    if b.ndim:  # one per pose
        return np.array(b, dtype=np.int64)  # a copy: writeable, contiguous
    return np.full(n, int(b), dtype=np.int64)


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
        return np.asarray(q, dtype=float) * np.asarray(self.sign_corrections) - np.asarray(
            self.offsets
        )

    def to_controller(self, theta: Array) -> Array:
        """Controller joint values ``q = (theta + offset) * sign`` (sign is +-1, its own inverse)."""
        return (np.asarray(theta, dtype=float) + np.asarray(self.offsets)) * np.asarray(
            self.sign_corrections
        )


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
    positions = [
        (0, 0, 0),
        (p.a1, p.b, p.c1),
        (0, 0, p.c2),
        (p.a2, 0, 0),
        (0, 0, p.c3),
        (0, 0, p.c4),
    ]
    base_axes = [ez, ey, ey, ez, ey, ez]
    origins = np.empty((6, 4, 4))
    axes = np.empty((6, 3))
    for i in range(6):
        origins[i] = homogeneous(
            axis_angle_to_matrix(base_axes[i], -p.offsets[i]), np.array(positions[i], float)
        )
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
        # Floats whatever the parameter file wrote (one compiled signature for every arm).
        self._lengths = tuple(
            float(v)
            for v in (params.a1, params.a2, params.b, params.c1, params.c2, params.c3, params.c4)
        )
        # det J's constants (see det_jacobian): a1, c2, k, phi and the signs' product s.
        self._det_constants = (
            float(params.a1),
            float(params.c2),
            math.hypot(params.a2, params.c3),
            math.atan2(params.a2, params.c3),
            float(np.prod(params.sign_corrections)),
        )

    def solve(
        self, T: Array, branch: int | Array, seed: Array | None = None
    ) -> tuple[Array, Array]:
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
        T = np.ascontiguousarray(T, dtype=float).reshape(-1, 4, 4)
        N = T.shape[0]
        q = np.empty((N, 6))
        residual = np.empty(N)
        _opw_solve(
            T,
            branch_indices(branch, N),
            *self._lengths,
            self._offset,
            self._sign,
            REACH_TOL,
            q,
            residual,
        )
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
        q = np.asarray(q, dtype=float)
        flat = np.ascontiguousarray(q.reshape(-1, 6))
        out = np.empty(flat.shape[0])
        _opw_det(flat, self._offset, self._sign, *self._det_constants, out)
        return out.reshape(q.shape[:-1])

    def all_solutions(self, T: Array) -> Array:
        """Every branch's solution for one pose ``(4, 4)`` plus in-limit +-2 pi copies, ``(M, 6)``."""
        sols = [self.solve(np.asarray(T)[None], b)[0][0] for b in range(8)]
        finite = np.array([s for s in sols if np.all(np.isfinite(s))]).reshape(-1, 6)
        return turn_copies_within_limits(finite, self.lower, self.upper)


@kernel(inline="always")
def wrap_angle(w: float) -> float:
    """One angle wrapped to (-pi, pi], as :func:`wrap_to_pi` (compiled, for the IK kernels)."""
    w = w - TWO_PI * np.rint(w * (1.0 / TWO_PI))
    if w > math.pi:
        w -= TWO_PI
    if w <= -math.pi:
        w += TWO_PI
    return w


@kernel(inline="always")
def sin_cos_atan2(y: float, x: float) -> tuple[float, float, float]:  # pragma: no cover
    """``(t, sin t, cos t)`` for ``t = atan2(y, x)``: ``sin t = y / r``, ``cos t = x / r``,
    ``r = sqrt(x^2 + y^2)``; at ``r = 0`` (where atan2 still gives an angle by the zeros'
    signs) sin and cos of that angle. For the IK kernels (here and :mod:`engine.kinematics.ur`):
    a sine and a cosine cost about as much as an atan2. The arguments are lengths of a robot
    (metres) or unit-vector components, so the plain square root cannot overflow; libm's
    ``hypot``, which guards against that, costs as much as a sine."""
    t = math.atan2(y, x)
    r = math.sqrt(x * x + y * y)
    if r > 0.0:
        return t, y / r, x / r
    return t, math.sin(t), math.cos(t)


@kernel
def _opw_solve(
    T: Array,
    branch: Array,
    a1: float,
    a2: float,
    b: float,
    c1: float,
    c2: float,
    c3: float,
    c4: float,
    offset: Array,
    sign: Array,
    reach_tol: float,
    q: Array,
    residual: Array,
) -> None:  # pragma: no cover - compiled; tested through solve
    """:meth:`OPWSolver.solve` for poses ``T (N, 4, 4)`` and ``branch (N,)``, into ``q (N, 6)``
    and ``residual (N,)``: the equations of its docstring, pose by pose.

    The sums of angles there are taken as one atan2 of the rotated vector, and the sines and
    cosines the wrist needs come from the atan2 / acos arguments (:func:`sin_cos_atan2`,
    ``sin(+-acos c) = +-sqrt((1 - c)(1 + c))``), not as sin and cos of the angles: per pose,
    one atan2, one acos and four sines and cosines fewer (a fifth of the kernel's time),
    equal to rounding."""
    kappa2 = a2 * a2 + c3 * c3
    k = math.sqrt(kappa2)
    phi = math.atan2(a2, c3)
    s_phi, c_phi = math.sin(phi), math.cos(phi)
    theta = np.empty(6)
    for i in range(T.shape[0]):
        elbow_down, back, flip = (branch[i] & 1) != 0, (branch[i] & 2) != 0, (branch[i] & 4) != 0
        # Wrist centre C = p - c4 R e_z.
        cx, cy, cz = (
            T[i, 0, 3] - c4 * T[i, 0, 2],
            T[i, 1, 3] - c4 * T[i, 1, 2],
            T[i, 2, 3] - c4 * T[i, 2, 2],
        )
        r2 = cx * cx + cy * cy - b * b
        # Wrist centre inside the b-cylinder about axis 1: no shoulder angle reaches it.
        cyl_excess = math.sqrt(max(-r2, 0.0))
        u = math.sqrt(max(r2, 0.0))  # n_x1 + a1
        dz = cz - c1
        # theta1 = atan2(Cy, Cx) -+ atan2(b, u) (- pi at the back): the angle of the vector
        # (Cx + i Cy)(u -+ i b) (negated at the back).
        if back:
            t1, s1, co1 = sin_cos_atan2(-(cy * u + cx * b), -(cx * u - cy * b))
            reach_x, sgn_x = u + a1, -1.0
        else:
            t1, s1, co1 = sin_cos_atan2(cy * u - cx * b, cx * u + cy * b)
            reach_x, sgn_x = u - a1, 1.0
        s_sq = reach_x * reach_x + dz * dz
        s = math.sqrt(s_sq)
        res = cyl_excess + max(s - (c2 + k), 0.0) + max(abs(c2 - k) - s, 0.0)
        den = 2.0 * s * c2
        cos2 = min(max((s_sq + c2 * c2 - kappa2) / den, -1.0), 1.0) if den != 0.0 else 1.0
        cos3 = min(max((s_sq - c2 * c2 - kappa2) / (2.0 * c2 * k), -1.0), 1.0)
        # opw_kinematics pairs -acos(theta2) with +acos(theta3) in its solutions i / iii:
        # theta2 = sgn_x atan2(reach_x, dz) + e acos(cos2), theta3 = -e acos(cos3) - phi,
        # e = +1 elbow down, -1 up.
        e = 1.0 if elbow_down else -1.0
        _, s_base, c_base = sin_cos_atan2(reach_x, dz)
        s_base *= sgn_x
        e_sin2 = e * math.sqrt((1.0 - cos2) * (1.0 + cos2))
        s_t2, c_t2 = s_base * cos2 + c_base * e_sin2, c_base * cos2 - s_base * e_sin2
        t2 = math.atan2(s_t2, c_t2)
        t3 = -e * math.acos(cos3) - phi
        # theta2 + theta3 = theta2 + g - phi with g = theta3 + phi: sin g = -e sqrt(1 - cos3^2).
        s_g = -e * math.sqrt((1.0 - cos3) * (1.0 + cos3))
        s2g, c2g = s_t2 * cos3 + c_t2 * s_g, c_t2 * cos3 - s_t2 * s_g
        s23, c23 = s2g * c_phi - c2g * s_phi, c2g * c_phi + s2g * s_phi
        t4, t5, t6 = _opw_wrist(T, i, s1, co1, s23, c23)
        if flip:
            t4, t5, t6 = t4 + math.pi, -t5, t6 - math.pi
        # Rounding at exactly reachable poses (|cos| = 1 + 1e-16) is not a lack of reach.
        res = max(res - reach_tol, 0.0)
        residual[i] = res
        theta[0], theta[1], theta[2], theta[3], theta[4], theta[5] = t1, t2, t3, t4, t5, t6
        for j in range(6):
            q[i, j] = np.nan if res > 0.0 else wrap_angle((theta[j] + offset[j]) * sign[j])


@kernel(inline="always")
def _opw_wrist(
    T: Array, i: int, s1: float, co1: float, s23: float, c23: float
) -> tuple[float, float, float]:  # pragma: no cover - compiled; tested through solve
    """theta4..6 of pose ``T[i]`` (no flip) from the sines and cosines of theta1 and
    theta2 + theta3."""
    r00, r01, r02 = T[i, 0, 0], T[i, 0, 1], T[i, 0, 2]
    r10, r11, r12 = T[i, 1, 0], T[i, 1, 1], T[i, 1, 2]
    r20, r21, r22 = T[i, 2, 0], T[i, 2, 1], T[i, 2, 2]
    # Wrist: R_ce = (Rz(t1) Ry(t2 + t3))^T R = Rz(t4) Ry(t5) Rz(t6) (ZYZ Euler angles), with
    # the rows of R_0c^T x_c = (c1 c23, s1 c23, -s23), y_c = (-s1, c1, 0),
    # z_c = (c1 s23, s1 s23, c23).
    m02 = co1 * c23 * r02 + s1 * c23 * r12 - s23 * r22
    m12 = co1 * r12 - s1 * r02
    m22 = co1 * s23 * r02 + s1 * s23 * r12 + c23 * r22
    m20 = co1 * s23 * r00 + s1 * s23 * r10 + c23 * r20
    m21 = co1 * s23 * r01 + s1 * s23 * r11 + c23 * r21
    s5_abs = math.sqrt(m02 * m02 + m12 * m12)
    t5 = math.atan2(s5_abs, m22)
    if s5_abs < 1e-12:
        # At the wrist singularity only t4 + t6 (t5 = 0) or t6 - t4 (t5 = pi) is defined.
        m00 = co1 * c23 * r00 + s1 * c23 * r10 - s23 * r20
        m10, m11 = co1 * r10 - s1 * r00, co1 * r11 - s1 * r01
        t4 = 0.0
        t6 = math.atan2(m10, m00) if m22 > 0 else math.atan2(m10, m11)
    else:
        t4, t6 = math.atan2(m12, m02), math.atan2(m21, -m20)
    return t4, t5, t6


@kernel
def _opw_det(
    q: Array,
    offset: Array,
    sign: Array,
    a1: float,
    c2: float,
    k: float,
    phi: float,
    s: float,
    out: Array,
) -> None:  # pragma: no cover - compiled; tested through det_jacobian
    """:meth:`OPWSolver.det_jacobian` of ``q (M, 6)`` into ``out (M,)``."""
    for i in range(q.shape[0]):
        t2 = q[i, 1] * sign[1] - offset[1]
        t3 = q[i, 2] * sign[2] - offset[2]
        t5 = q[i, 4] * sign[4] - offset[4]
        shoulder = a1 + c2 * math.sin(t2) + k * math.sin(t2 + t3 + phi)
        out[i] = (-s * c2 * k) * math.sin(t3 + phi) * shoulder * math.sin(t5)
