"""Analytic inverse kinematics of Universal Robots arms from their DH table.

The DH table is Universal Robots' published one ("DH parameters for calculations of kinematics
and dynamics", universal-robots.com support article): standard DH, ``a = (0, a2, a3, 0, 0, 0)``,
``d = (d1, 0, 0, d4, d5, d6)``, ``alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)``, and
``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. DH frame 0 is the controller's base frame and
DH frame 6 is tool0 (REP-199, docs/architecture.md).

The closed form is the one of K. P. Hawkins, "Analytic inverse kinematics for the Universal Robots
UR-5/UR-10 arms" (Georgia Tech, 2013) and R. S. Andersen, "Kinematics of a UR5" (Aalborg, 2018):
theta1 from the wrist-1 centre, theta5 from the flange axis, theta6 from the orientation, then a
planar 2R problem for theta2, theta3 and the remainder theta4. Here a whole stack of poses is
solved per call, as one compiled loop over the poses (numba), like the OPW solver: the optimiser's
calls are small batches, where a numpy formulation pays tens of microseconds per array operation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.compiled import kernel
from engine.kinematics.chain import SerialChain
from engine.kinematics.opw import (
    AnalyticBranches,
    branch_indices,
    branch_of_solution,
    sin_cos_atan2,
    turn_copies_within_limits,
    wrap_angle,
)
from engine.transforms import Array, homogeneous, rot_x, rot_z

#: Bit 0 elbow, bit 1 shoulder, bit 2 wrist; "left" / "up" / "noflip" is the + sign of the acos.
UR_BRANCHES: tuple[str, ...] = tuple(
    f"shoulder={s},elbow={e},wrist={w}"
    for w in ("noflip", "flip")
    for s in ("left", "right")
    for e in ("up", "down")
)

#: Slack (metres) below which a reach excess counts as rounding, not as out of reach.
REACH_TOL = 1e-12

UR_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)


@dataclass(frozen=True)
class URParameters:
    """UR DH lengths (metres): ``d1, a2, a3, d4, d5, d6`` (a2, a3 negative, as UR publishes them)."""

    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float

    @property
    def a(self) -> tuple[float, ...]:
        return (0.0, self.a2, self.a3, 0.0, 0.0, 0.0)

    @property
    def d(self) -> tuple[float, ...]:
        return (self.d1, 0.0, 0.0, self.d4, self.d5, self.d6)


def _dh_fixed(d: float, a: float, alpha: float) -> Array:
    """The joint-independent part ``Tz(d) Tx(a) Rx(alpha)`` of one DH transform."""
    T = np.eye(4)
    T[:3, :3] = rot_x(alpha)
    # Tz(d) Tx(a) Rx(alpha): rotation Rx(alpha), translation (a, 0, d).
    T[:3, 3] = (a, 0.0, d)
    return T


def ur_forward(p: URParameters, q: Array) -> Array:
    """DH forward kinematics ``prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, ``(..., 4, 4)``."""
    q = np.asarray(q, dtype=float)
    T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    for i in range(6):
        T = T @ homogeneous(rot_z(q[..., i]), np.zeros(3)) @ _dh_fixed(p.d[i], p.a[i], UR_ALPHA[i])
    return T


def ur_chain(p: URParameters) -> SerialChain:
    """The :class:`SerialChain` of the DH table: link i's frame is DH frame i-1 turned by q_i.

    ``F_i = D_{i-1} Rz(q_i)`` and ``D_i = F_i Tz(d_i) Tx(a_i) Rx(alpha_i)``, so joint i+1 sits at
    ``Tz(d_i) Tx(a_i) Rx(alpha_i)`` in link i and every axis is z; the flange is ``Tz(d6)``.
    """
    origins = np.empty((6, 4, 4))
    origins[0] = np.eye(4)
    for i in range(1, 6):
        origins[i] = _dh_fixed(p.d[i - 1], p.a[i - 1], UR_ALPHA[i - 1])
    axes = np.tile([0.0, 0.0, 1.0], (6, 1))
    return SerialChain(origins=origins, axes=axes, flange=_dh_fixed(p.d[5], p.a[5], UR_ALPHA[5]))


class URSolver(AnalyticBranches):
    """Closed-form IK of a UR arm, vectorised over poses (implements ``IKSolver``).

    Branch ``b``: bit 0 elbow (sign of theta3's acos), bit 1 shoulder (sign of the acos in
    theta1), bit 2 wrist (sign of sin theta5). Singular poses (wrist: s5 = 0, shoulder: wrist-1
    centre at distance d4 from axis 1) give finite values: where theta6 is undetermined the
    wrist-2 offset is put vertical (see :meth:`solve`).
    """

    branches = UR_BRANCHES

    def __init__(self, params: URParameters, lower: Array, upper: Array) -> None:
        self.params = params
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        # Floats whatever the parameter file wrote (one compiled signature for every arm).
        self._lengths = tuple(
            float(v) for v in (params.d1, params.a2, params.a3, params.d4, params.d5, params.d6)
        )

    def solve(
        self, T: Array, branch: int | Array, seed: Array | None = None
    ) -> tuple[Array, Array]:
        """One branch of the IK for tool0 poses ``T (N, 4, 4)`` in DH frame 0.

        ``branch``: one for every pose, or one per pose ``(N,)``.

        Steps (Andersen 2018, sec. 2-4, written in this DH table's own frame):

        1. wrist-1 centre ``p5 = p - d6 z6``; ``theta1 = atan2(p5y, p5x) +- acos(d4 / r5) + pi/2``,
           ``r5 = |p5_xy|`` (needs ``r5 >= d4``);
        2. the axis of joints 2-4 is ``y1 = (s1, -c1, 0)``; ``cos theta5 = (p . y1 - d4) / d6`` and
           ``|sin theta5| = |z6 x y1|``;
        3. ``theta6 = atan2((-R01 s1 + R11 c1) / s5, (R00 s1 - R10 c1) / s5)``;
        4. ``T14 = T01^-1 T T56^-1 T45^-1`` is a planar 2R arm: ``L^2 = |p14_xy|^2``,
           ``cos theta3 = (L^2 - a2^2 - a3^2) / (2 a2 a3)``,
           ``theta2 = atan2(p14y, p14x) - atan2(a3 s3, a2 + a3 c3)``, ``theta4 = theta234 - theta2 - theta3``.

        Returns:
            ``q (N, 6)`` in (-pi, pi] (NaN rows where out of reach) and the residual ``(N,)``
            (metres): ``max(d4 - r5, 0)`` + ``d6 * max(|cos theta5| - 1, 0)`` + how far ``L``
            lies outside ``[| |a2| - |a3| |, |a2| + |a3|]``; 0 where reachable.
        """
        T = np.ascontiguousarray(T, dtype=float).reshape(-1, 4, 4)
        if not T.flags.writeable:  # a read-only array would be a second compiled signature
            T = T.copy()
        N = T.shape[0]
        q = np.empty((N, 6))
        residual = np.empty(N)
        _ur_solve(T, branch_indices(branch, N), *self._lengths, REACH_TOL, q, residual)
        return q, residual

    def branch_of(self, q: Array) -> Array:
        """Branch index ``(N,)`` of joint vectors ``q (N, 6)`` (-1 if ambiguous)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return branch_of_solution(self, ur_forward(self.params, q), q)

    def det_jacobian(self, q: Array) -> Array:
        """det J of tool0 (eq. 9, base frame) for joints ``q (..., 6)``, in closed form.

            det J = a2 a3 sin theta3 sin theta5 (a2 cos theta2 + a3 cos(theta2 + theta3) + d5 sin(theta2 + theta3 + theta4))

        the elbow, wrist and shoulder singularities of the UR arms (Hawkins 2013, sec. 4). It
        matches the geometric Jacobian's determinant to rounding
        (tests/engine/test_kinematics.py).
        """
        p = self.params
        q = np.asarray(q, dtype=float)
        flat = np.ascontiguousarray(q.reshape(-1, 6))
        out = np.empty(flat.shape[0])
        _ur_det(flat, float(p.a2), float(p.a3), float(p.d5), out)
        return out.reshape(q.shape[:-1])

    def all_solutions(self, T: Array) -> Array:
        """Every branch's solution for one pose ``(4, 4)`` plus in-limit +-2 pi copies, ``(M, 6)``."""
        sols = [self.solve(np.asarray(T)[None], b)[0][0] for b in range(8)]
        finite = np.array([s for s in sols if np.all(np.isfinite(s))]).reshape(-1, 6)
        return turn_copies_within_limits(finite, self.lower, self.upper)


@kernel
def _ur_solve(
    T: Array,
    branch: Array,
    d1: float,
    a2: float,
    a3: float,
    d4: float,
    d5: float,
    d6: float,
    reach_tol: float,
    q: Array,
    residual: Array,
) -> None:  # pragma: no cover - compiled; tested through solve
    """:meth:`URSolver.solve` for poses ``T (N, 4, 4)`` and ``branch (N,)``, into ``q (N, 6)``
    and ``residual (N,)``: the equations of its docstring, pose by pose, one step each
    (:func:`_ur_shoulder`, :func:`_ur_wrist`, :func:`_ur_theta6`, :func:`_ur_arm`). The steps
    pass on the sines and cosines of their angles from the atan2 / acos arguments they have
    (:func:`sin_cos_atan2`), not as sin and cos of the angle: per pose, ten calls of sin, cos,
    acos and atan2 fewer for a few square roots more (a quarter of the kernel's time), equal
    to rounding. Norms are plain square roots, not libm's ``hypot`` (its overflow guard
    costs as much as a sine; lengths of a robot cannot overflow)."""
    la2, la3 = abs(a2), abs(a3)
    l_mid = 0.5 * ((la2 + la3) + abs(la2 - la3))
    theta = np.empty(6)
    for i in range(T.shape[0]):
        elbow_sign = -1.0 if (branch[i] & 1) != 0 else 1.0
        shoulder_sign = -1.0 if (branch[i] & 2) != 0 else 1.0
        wrist_sign = -1.0 if (branch[i] & 4) != 0 else 1.0
        P = T[i]
        t1, s1, c1, p5x, p5y, p5z, res = _ur_shoulder(P, d4, d6, shoulder_sign)
        t5, s5, c5, res = _ur_wrist(P, s1, c1, d4, d6, wrist_sign, res)
        t6, s6, c6 = _ur_theta6(P, s1, c1, s5, p5x, p5y, p5z, d1, d5, l_mid, wrist_sign)
        t2, t3, t4, res = _ur_arm(
            P, s1, c1, s5, c5, s6, c6, p5x, p5y, p5z, d1, a2, a3, d5, elbow_sign, res
        )
        # Rounding at exactly reachable poses (|cos| = 1 + 1e-16) is not a lack of reach.
        res = max(res - reach_tol, 0.0)
        residual[i] = res
        theta[0], theta[1], theta[2], theta[3], theta[4], theta[5] = t1, t2, t3, t4, t5, t6
        for j in range(6):
            q[i, j] = np.nan if res > 0.0 else wrap_angle(theta[j])


@kernel(inline="always")
def _ur_shoulder(
    P: Array, d4: float, d6: float, shoulder_sign: float
) -> tuple[float, float, float, float, float, float, float]:  # pragma: no cover - compiled
    """Step 1 of :meth:`URSolver.solve` for the pose ``P (4, 4)``: theta1 on the shoulder
    branch ``shoulder_sign`` with its sine and cosine, the wrist-1 centre ``p5`` and the
    residual ``max(d4 - r5, 0)``.

    With ``theta1 = a + b + pi/2``, ``a = atan2(p5y, p5x)``, ``b = +-acos(cos_phi)``:
    ``sin theta1 = cos a cos b - sin a sin b`` and ``cos theta1 = -(sin a cos b + cos a sin b)``,
    ``cos a = p5x / r5``, ``sin a = p5y / r5``, ``sin b = +-sqrt((1 - cos_phi)(1 + cos_phi))``.
    """
    # Wrist-1 centre p5 = p - d6 z6.
    p5x, p5y, p5z = P[0, 3] - d6 * P[0, 2], P[1, 3] - d6 * P[1, 2], P[2, 3] - d6 * P[2, 2]
    r5 = math.sqrt(p5x * p5x + p5y * p5y)
    res = max(d4 - r5, 0.0)
    cos_phi = min(max(d4 / r5, -1.0), 1.0) if r5 > 0.0 else 1.0
    if r5 > 0.0:
        ca, sa = p5x / r5, p5y / r5
    else:  # atan2(0, 0) = 0
        ca, sa = 1.0, 0.0
    sb = shoulder_sign * math.sqrt((1.0 - cos_phi) * (1.0 + cos_phi))
    s1 = ca * cos_phi - sa * sb
    c1 = -(sa * cos_phi + ca * sb)
    return math.atan2(s1, c1), s1, c1, p5x, p5y, p5z, res


@kernel(inline="always")
def _ur_wrist(
    P: Array, s1: float, c1: float, d4: float, d6: float, wrist_sign: float, res: float
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """Step 2: theta5 on the wrist branch ``wrist_sign`` with its sine and cosine
    (:func:`sin_cos_atan2`), and ``res`` plus ``d6 * max(|cos theta5| - 1, 0)``."""
    c5_raw = (P[0, 3] * s1 - P[1, 3] * c1 - d4) / d6
    res = res + d6 * max(abs(c5_raw) - 1.0, 0.0)
    c5_clipped = min(max(c5_raw, -1.0), 1.0)
    # |sin t5| from the flange axis' component normal to y1: accurate near s5 = 0 unlike sqrt(1 - c5^2).
    w0 = P[0, 2] * c1 + P[1, 2] * s1
    s5_abs = math.sqrt(w0 * w0 + P[2, 2] * P[2, 2])
    t5, s5, c5 = sin_cos_atan2(wrist_sign * s5_abs, c5_clipped)
    return t5, s5, c5, res


@kernel(inline="always")
def _ur_theta6(
    P: Array,
    s1: float,
    c1: float,
    s5: float,
    p5x: float,
    p5y: float,
    p5z: float,
    d1: float,
    d5: float,
    l_mid: float,
    wrist_sign: float,
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Step 3: theta6 from the orientation, or where sin theta5 vanishes the one of
    :func:`_ur_theta6_singular`, with its sine and cosine (:func:`sin_cos_atan2`)."""
    if abs(s5) < 1e-12:
        return _ur_theta6_singular(P, s1, c1, p5x, p5y, p5z, d1, d5, l_mid, wrist_sign)
    sgn5 = 1.0 if s5 >= 0.0 else -1.0
    return sin_cos_atan2(
        sgn5 * (-P[0, 1] * s1 + P[1, 1] * c1), sgn5 * (P[0, 0] * s1 - P[1, 0] * c1)
    )


@kernel(inline="always")
def _ur_theta6_singular(
    P: Array,
    s1: float,
    c1: float,
    p5x: float,
    p5y: float,
    p5z: float,
    d1: float,
    d5: float,
    l_mid: float,
    wrist_sign: float,
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """theta6 at the wrist singularity (sin theta5 = 0), with its sine and cosine.

    z6 is parallel to axes 2-4, so t6 only swings the wrist-2 offset d5 (along z4) about it,
    and with it the 2R distance L(phi)^2 = |w|^2 + d5^2 - 2 d5 |w| cos(phi) (w: the in-plane
    shoulder -> wrist-2 vector, phi: angle from w to z4). Take the phi that puts L nearest the
    middle ``l_mid`` of the 2R range: reachable whenever any phi is. z4 in flange coordinates
    is (-sin t6, -cos t6, 0) (R45 = Rz(t5) Rx(-pi/2), R56 = Rz(t6)).
    """
    y0, y1, y2 = s1, -c1, 0.0
    w0, w1, w2 = p5x, p5y, p5z - d1
    wy = w0 * y0 + w1 * y1 + w2 * y2
    w0, w1, w2 = w0 - wy * y0, w1 - wy * y1, w2 - wy * y2
    wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if wn > 1e-9:
        cos_phi5 = min(max((wn * wn + d5 * d5 - l_mid * l_mid) / (2.0 * d5 * wn), -1.0), 1.0)
        h0, h1, h2 = w0 / wn, w1 / wn, w2 / wn
    else:
        cos_phi5, h0, h1, h2 = 1.0, 0.0, 0.0, 1.0
    # perp = y1 x w_hat.
    n0, n1, n2 = y1 * h2 - y2 * h1, y2 * h0 - y0 * h2, y0 * h1 - y1 * h0
    sin_phi5 = math.sqrt(max(1.0 - cos_phi5 * cos_phi5, 0.0))
    ws = wrist_sign * sin_phi5
    z0, z1, z2 = cos_phi5 * h0 + ws * n0, cos_phi5 * h1 + ws * n1, cos_phi5 * h2 + ws * n2
    # v = R^T z4.
    v0 = P[0, 0] * z0 + P[1, 0] * z1 + P[2, 0] * z2
    v1 = P[0, 1] * z0 + P[1, 1] * z1 + P[2, 1] * z2
    return sin_cos_atan2(-v0, -v1)


@kernel(inline="always")
def _ur_arm(
    P: Array,
    s1: float,
    c1: float,
    s5: float,
    c5: float,
    s6: float,
    c6: float,
    p5x: float,
    p5y: float,
    p5z: float,
    d1: float,
    a2: float,
    a3: float,
    d5: float,
    elbow_sign: float,
    res: float,
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """Step 4: the planar 2R arm of joints 2-3 and the remainder theta4 on the elbow branch
    ``elbow_sign``: ``(theta2, theta3, theta4, res)``, ``res`` plus how far ``L`` lies outside
    ``[| |a2| - |a3| |, |a2| + |a3|]``.

    T14 = T01^-1 T T56^-1 T45^-1 without 4x4 products: from R45 = Rz(t5) Rx(-pi/2) and
    R56 = Rz(t6), frame 4's axes in the base are z4 = -s6 x6 - c6 y6 and
    x4 = c5 c6 x6 - c5 s6 y6 - s5 z6; its origin is o4 = p5 - d5 z4. Frame 1 is
    Rz(t1) Tz(d1) Rx(pi/2), so a base vector v reads (w0, w2, -w1) in it, w = Rz(-t1) v.
    """
    la2, la3 = abs(a2), abs(a3)
    z40 = -s6 * P[0, 0] - c6 * P[0, 1]
    z41 = -s6 * P[1, 0] - c6 * P[1, 1]
    z42 = -s6 * P[2, 0] - c6 * P[2, 1]
    c5c6, c5s6 = c5 * c6, c5 * s6
    x40 = c5c6 * P[0, 0] - c5s6 * P[0, 1] - s5 * P[0, 2]
    x41 = c5c6 * P[1, 0] - c5s6 * P[1, 1] - s5 * P[1, 2]
    x42 = c5c6 * P[2, 0] - c5s6 * P[2, 1] - s5 * P[2, 2]
    o40, o41, o42 = p5x - d5 * z40, p5y - d5 * z41, (p5z - d5 * z42) - d1
    lx = c1 * o40 + s1 * o41
    ly = o42
    L2 = lx * lx + ly * ly
    L = math.sqrt(L2)
    res = res + max(L - (la2 + la3), 0.0) + max(abs(la2 - la3) - L, 0.0)
    c3 = min(max((L2 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3), -1.0), 1.0)
    t3 = elbow_sign * math.acos(c3)
    # sin(+-acos c3) = +-sqrt((1 - c3)(1 + c3)), cos(+-acos c3) = c3.
    s3 = elbow_sign * math.sqrt((1.0 - c3) * (1.0 + c3))
    # theta2 = atan2(ly, lx) - atan2(a3 s3, a2 + a3 c3), as one atan2 of the difference.
    u, v = a2 + a3 * c3, a3 * s3
    t2 = math.atan2(ly * u - lx * v, lx * u + ly * v)
    # R14 = Rz(t2 + t3 + t4) Rx(pi/2): its first column is (cos t234, sin t234, 0).
    t234 = math.atan2(x42, c1 * x40 + s1 * x41)
    return t2, t3, t234 - t2 - t3, res


@kernel
def _ur_det(
    q: Array, a2: float, a3: float, d5: float, out: Array
) -> None:  # pragma: no cover - compiled; tested through det_jacobian
    """:meth:`URSolver.det_jacobian` of ``q (M, 6)`` into ``out (M,)``."""
    for i in range(q.shape[0]):
        t2, t3, t4, t5 = q[i, 1], q[i, 2], q[i, 3], q[i, 4]
        shoulder = a2 * math.cos(t2) + a3 * math.cos(t2 + t3) + d5 * math.sin(t2 + t3 + t4)
        out[i] = (a2 * a3) * math.sin(t3) * math.sin(t5) * shoulder
