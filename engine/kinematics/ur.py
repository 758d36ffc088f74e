"""Analytic inverse kinematics of Universal Robots arms from their DH table.

The DH table is Universal Robots' published one ("DH parameters for calculations of kinematics
and dynamics", universal-robots.com support article): standard DH, ``a = (0, a2, a3, 0, 0, 0)``,
``d = (d1, 0, 0, d4, d5, d6)``, ``alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)``, and
``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. DH frame 0 is the controller's base frame and
DH frame 6 is tool0 (DESIGN.md, REP-199).

The closed form is the one of K. P. Hawkins, "Analytic inverse kinematics for the Universal Robots
UR-5/UR-10 arms" (Georgia Tech, 2013) and R. S. Andersen, "Kinematics of a UR5" (Aalborg, 2018):
theta1 from the wrist-1 centre, theta5 from the flange axis, theta6 from the orientation, then a
planar 2R problem for theta2, theta3 and the remainder theta4. Here it is vectorised over poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.kinematics.chain import SerialChain
from engine.kinematics.opw import (
    AnalyticBranches,
    branch_bits,
    branch_of_solution,
    turn_copies_within_limits,
    wrap_to_pi,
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

    def solve(self, T: Array, branch: int | Array, seed: Array | None = None) -> tuple[Array, Array]:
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
        p = self.params
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        bit0, bit1, bit2 = branch_bits(branch, T.shape[0])
        R = T[:, :3, :3]
        pos = T[:, :3, 3]
        elbow_sign = np.where(bit0, -1.0, 1.0)
        shoulder_sign = np.where(bit1, -1.0, 1.0)
        wrist_sign = np.where(bit2, -1.0, 1.0)

        p5 = pos - p.d6 * R[:, :, 2]
        r5 = np.hypot(p5[:, 0], p5[:, 1])
        residual = np.maximum(p.d4 - r5, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos_phi = np.clip(p.d4 / r5, -1.0, 1.0)
        cos_phi = np.where(np.isfinite(cos_phi), cos_phi, 1.0)
        t1 = np.arctan2(p5[:, 1], p5[:, 0]) + shoulder_sign * np.arccos(cos_phi) + np.pi / 2
        s1, c1 = np.sin(t1), np.cos(t1)

        c5_raw = (pos[:, 0] * s1 - pos[:, 1] * c1 - p.d4) / p.d6
        residual = residual + p.d6 * np.maximum(np.abs(c5_raw) - 1.0, 0.0)
        c5_clipped = np.clip(c5_raw, -1.0, 1.0)
        z6 = R[:, :, 2]
        # |sin t5| from the flange axis' component normal to y1: accurate near s5 = 0 unlike sqrt(1 - c5^2).
        s5_abs = np.hypot(z6[:, 0] * c1 + z6[:, 1] * s1, z6[:, 2])
        t5 = np.arctan2(wrist_sign * s5_abs, c5_clipped)
        s5, c5 = np.sin(t5), np.cos(t5)

        num = -R[:, 0, 1] * s1 + R[:, 1, 1] * c1
        den = R[:, 0, 0] * s1 - R[:, 1, 0] * c1
        sgn5 = np.where(s5 >= 0.0, 1.0, -1.0)
        singular = np.abs(s5) < 1e-12
        t6 = np.arctan2(sgn5 * num, sgn5 * den)
        if np.any(singular):
            # z6 is parallel to axes 2-4, so t6 only swings the wrist-2 offset d5 (along z4) about
            # it, and with it the 2R distance L(phi)^2 = |w|^2 + d5^2 - 2 d5 |w| cos(phi) (w: the
            # in-plane shoulder -> wrist-2 vector, phi: angle from w to z4). Take the phi that puts L
            # nearest the middle of the 2R range: reachable whenever any phi is. z4 in flange
            # coordinates is (-sin t6, -cos t6, 0) (R45 = Rz(t5) Rx(-pi/2), R56 = Rz(t6)).
            y1 = np.stack([s1, -c1, np.zeros_like(s1)], axis=-1)
            w = p5 - np.array([0.0, 0.0, p.d1])
            w = w - np.einsum("ni,ni->n", w, y1)[:, None] * y1
            wn = np.linalg.norm(w, axis=-1)
            l_mid = 0.5 * ((abs(p.a2) + abs(p.a3)) + abs(abs(p.a2) - abs(p.a3)))
            with np.errstate(invalid="ignore", divide="ignore"):
                cos_phi5 = np.clip((wn * wn + p.d5 * p.d5 - l_mid * l_mid) / (2.0 * p.d5 * wn), -1.0, 1.0)
                w_hat = w / wn[:, None]
            ok = wn > 1e-9
            cos_phi5 = np.where(ok, cos_phi5, 1.0)
            w_hat = np.where(ok[:, None], w_hat, np.array([0.0, 0.0, 1.0]))
            perp = np.cross(y1, w_hat)
            sin_phi5 = np.sqrt(np.maximum(1.0 - cos_phi5 * cos_phi5, 0.0))
            z4 = cos_phi5[:, None] * w_hat + (wrist_sign * sin_phi5)[:, None] * perp
            v = np.einsum("nji,nj->ni", R, z4)
            t6 = np.where(singular, np.arctan2(-v[:, 0], -v[:, 1]), t6)

        # T14 = T01^-1 T T56^-1 T45^-1 without 4x4 products: from R45 = Rz(t5) Rx(-pi/2) and
        # R56 = Rz(t6), frame 4's axes in the base are z4 = -s6 x6 - c6 y6 and
        # x4 = c5 c6 x6 - c5 s6 y6 - s5 z6; its origin is o4 = p5 - d5 z4. Frame 1 is
        # Rz(t1) Tz(d1) Rx(pi/2), so a base vector v reads (w0, w2, -w1) in it, w = Rz(-t1) v.
        s6, c6 = np.sin(t6), np.cos(t6)
        x6, y6 = R[:, :, 0], R[:, :, 1]
        z4 = -s6[:, None] * x6 - c6[:, None] * y6
        x4 = (c5 * c6)[:, None] * x6 - (c5 * s6)[:, None] * y6 - s5[:, None] * z6
        o4 = p5 - p.d5 * z4
        o4[:, 2] -= p.d1
        px = c1 * o4[:, 0] + s1 * o4[:, 1]
        py = o4[:, 2]
        L2 = px * px + py * py
        L = np.sqrt(L2)
        la2, la3 = abs(p.a2), abs(p.a3)
        residual = residual + np.maximum(L - (la2 + la3), 0.0) + np.maximum(abs(la2 - la3) - L, 0.0)
        c3 = np.clip((L2 - p.a2 * p.a2 - p.a3 * p.a3) / (2.0 * p.a2 * p.a3), -1.0, 1.0)
        t3 = elbow_sign * np.arccos(c3)
        s3 = np.sin(t3)
        t2 = np.arctan2(py, px) - np.arctan2(p.a3 * s3, p.a2 + p.a3 * np.cos(t3))
        # R14 = Rz(t2 + t3 + t4) Rx(pi/2): its first column is (cos t234, sin t234, 0).
        t234 = np.arctan2(x4[:, 2], c1 * x4[:, 0] + s1 * x4[:, 1])
        t4 = t234 - t2 - t3

        q = wrap_to_pi(np.stack([t1, t2, t3, t4, t5, t6], axis=-1))
        # Rounding at exactly reachable poses (|cos| = 1 + 1e-16) is not a lack of reach.
        residual = np.maximum(residual - REACH_TOL, 0.0)
        q[residual > 0.0] = np.nan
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
        t2, t3, t4, t5 = q[..., 1], q[..., 2], q[..., 3], q[..., 4]
        t23 = t2 + t3
        shoulder = p.a2 * np.cos(t2) + p.a3 * np.cos(t23) + p.d5 * np.sin(t23 + t4)
        return (p.a2 * p.a3) * np.sin(t3) * np.sin(t5) * shoulder

    def all_solutions(self, T: Array) -> Array:
        """Every branch's solution for one pose ``(4, 4)`` plus in-limit +-2 pi copies, ``(M, 6)``."""
        sols = [self.solve(np.asarray(T)[None], b)[0][0] for b in range(8)]
        finite = np.array([s for s in sols if np.all(np.isfinite(s))]).reshape(-1, 6)
        return turn_copies_within_limits(finite, self.lower, self.upper)
