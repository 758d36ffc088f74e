"""Closed-form IK for a serial chain read from URDF: identify its UR or OPW parameters, check them.

A URDF arm is a chain of joint placements and axes (:class:`~engine.kinematics.chain.SerialChain`);
when its joint axes have the structure of a Universal Robots arm or of an ortho-parallel arm with
a spherical wrist (OPW: KUKA, ABB, FANUC, Staubli), the closed forms of
:mod:`engine.kinematics.ur` and :mod:`engine.kinematics.opw` solve it exactly and far faster than
the numerical IK. :func:`fit_closed_form` identifies the parameters and accepts them only when the
fitted model's forward kinematics reproduces the chain's.

The fitted model (:class:`ClosedFormFit`) is, for the URDF joint values ``q``,

    T(q) = B  T_s(theta)  E,        theta = s * q - o   (per joint, s = +-1)

with ``T_s`` the solver's own forward kinematics (:func:`~engine.kinematics.ur.ur_forward` of the
UR DH table, :func:`~engine.kinematics.opw.opw_forward` of the OPW lengths, evaluated as the
catalog's chains :func:`~engine.kinematics.ur.ur_chain` / :func:`~engine.kinematics.opw.opw_chain`),
``B`` the solver's base frame in the URDF base frame, ``E`` the URDF flange in the solver's
flange frame, ``s`` the sign and ``o`` the zero offset of each joint (the convention of ROS-I
``opw_parameters_*.yaml``, ``q = (theta + o) * s``). OPW parameters carry ``s`` and ``o``
themselves; for UR they are the adapter's. IK is then ``theta = IK_s(B^-1 T E^-1)``,
``q = (theta + o) * s`` (:class:`FittedSolver`).

Identification works on the joint axes as lines in the base frame at ``q = 0`` (point ``c_i``,
unit direction ``u_i``) and the flange pose ``M`` there. A product-of-exponentials argument fixes
what must match: ``T(q) = prod_i exp(xi_i q_i) M`` for both models, and
``T_s(theta0 + s q) = prod_i exp(s_i xi_i(theta0) q_i) T_s(theta0)`` with ``xi_i(theta0)`` the
solver's joint screws at ``theta0 = -o``, so the two agree for every ``q`` when ``B`` maps the
solver's joint lines at ``theta0`` onto the URDF's with directions ``s_i u_i``, and
``E = (B T_s(theta0))^-1 M``. The construction (:func:`_fit_ur`, :func:`_fit_opw`) reads the
lengths off the lines (intersections, common normals, distances along parallel axes) and
``theta0`` off the link directions. Where a sign is a free choice it is taken so that the
published conventions hold (UR: ``a2, a3 < 0``; ``d1, d4, d5, d6 >= 0``; OPW: ``c1, a1 >= 0``,
``c2, c3, c4 > 0``); the one choice those leave open, the direction of an OPW arm's axis 5, is
taken so that joint 4's zero offset lies within +-pi/2 (an arm whose joint 4 is offset further
fits as its other wrist: the same arm, with branches b and b ^ 4 swapped). ``B`` has its origin
at the foot of the URDF base origin on axis 1 and joint 1's offset 0; joint 6's offset takes up
a flange turn about axis 6; tool0 slid along axis 6 is in ``d6`` / ``c4``. A catalog arm
written as URDF so fits with ``B = E = I``, the catalog's signs and offsets.

Acceptance (:func:`check_fit`): on seeded random joint vectors within the limits plus vectors at
the limits, ``|p_fit - p_urdf| <= 1e-9`` m and ``|R_fit - R_urdf| <= 1e-9`` (each entry), and
the solver's IK of those poses, every branch, puts the chain's flange back on them (to 1e-8)
and recovers every random sample's joints on some branch. Whatever the construction gets wrong
(the lines do not meet, are not parallel, ...) shows as a mismatch; nothing else is trusted.
The module imports no pinocchio (a catalog solve must not load it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from engine.kinematics.chain import SerialChain
from engine.kinematics.opw import (
    AnalyticBranches,
    OPWParameters,
    OPWSolver,
    branch_of_solution,
    opw_chain,
    turn_copies_within_limits,
    wrap_to_pi,
)
from engine.kinematics.ur import URParameters, URSolver, ur_chain
from engine.transforms import Array, homogeneous

#: FK agreement (metres, and rotation-matrix entries) a fit must reach to be accepted.
FIT_TOL = 1e-9
#: How close the closed form's IK answers must put the chain's flange on its poses (metres,
#: rotation-matrix entries): a notch above FIT_TOL, for the rounding of acos near a singularity.
IK_TOL = 1e-8
#: Joint vectors of the check: random ones within the limits (seeded), and ones at the limits.
CHECK_RANDOM = 64
CHECK_AT_LIMITS = 16
#: A fitted transform or offset this close to the identity / zero is taken as exactly that.
SNAP_TOL = 1e-12
#: A length or dot product below this (metres, or unitless) counts as zero when picking a sign.
TIE_TOL = 1e-9

Line = tuple[Array, Array]


class NoFit(Exception):
    """The chain does not have the structure a family's construction needs (the reason)."""


@dataclass(frozen=True)
class ClosedFormFit:
    """A closed-form model of a chain: ``T(q) = base @ T_s(sign * q - offset) @ flange``.

    Attributes:
        family: "ur" or "opw".
        params: the solver's parameters; OPW ones carry ``sign`` and ``offset`` themselves.
        base: ``B (4, 4)``, the solver's base frame in the chain's base frame.
        flange: ``E (4, 4)``, the chain's flange in the solver's flange frame.
        sign, offset: ``(6,)`` per joint, ``theta = sign * q - offset`` (for OPW the same as
            ``params.sign_corrections`` / ``params.offsets``).
    """

    family: str
    params: URParameters | OPWParameters
    base: Array
    flange: Array
    sign: Array
    offset: Array

    def to_internal(self, q: Array) -> Array:
        """Solver angles ``theta = sign * q - offset`` of chain joint values ``q (..., 6)``."""
        return np.asarray(q, dtype=float) * self.sign - self.offset

    def to_controller(self, theta: Array) -> Array:
        """Chain joint values ``q = (theta + offset) * sign`` (sign is its own inverse)."""
        return (np.asarray(theta, dtype=float) + self.offset) * self.sign

    def forward(self, q: Array) -> Array:
        """``T(q) (..., 4, 4)`` of chain joint values ``q (..., 6)``: the solver's chain
        (:func:`ur_chain` / :func:`opw_chain`, the catalog's, whose forward kinematics equal
        :func:`ur_forward` / :func:`opw_forward`, tests/engine/test_kinematics.py) between
        ``base`` and ``flange``."""
        q = np.asarray(q, dtype=float)
        if isinstance(self.params, OPWParameters):
            T = opw_chain(self.params).forward(q)  # applies sign and offset itself
        else:
            T = ur_chain(self.params).forward(self.to_internal(q))
        return self.base @ T @ self.flange

    def describe(self) -> str:
        """The family and its numbers, for a model's ``source`` text."""
        p = self.params
        if isinstance(p, OPWParameters):
            lengths = (
                f"a1={p.a1:.6g} a2={p.a2:.6g} b={p.b:.6g} c1={p.c1:.6g} c2={p.c2:.6g} "
                f"c3={p.c3:.6g} c4={p.c4:.6g}"
            )
        else:
            lengths = (
                f"d1={p.d1:.6g} a2={p.a2:.6g} a3={p.a3:.6g} d4={p.d4:.6g} d5={p.d5:.6g} "
                f"d6={p.d6:.6g}"
            )
        extras = []
        if not np.array_equal(self.sign, np.ones(6)):
            extras.append("signs " + " ".join(f"{int(v):+d}" for v in self.sign))
        if np.any(self.offset != 0.0):
            extras.append("offsets " + " ".join(f"{v:.6g}" for v in self.offset))
        if not _is_identity(self.base):
            extras.append("base transform")
        if not _is_identity(self.flange):
            extras.append("flange transform")
        return f"{self.family.upper()} {lengths}" + (f"; {', '.join(extras)}" if extras else "")


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_closed_form` found: the accepted fit (None: none) and, per family tried,
    why it was refused (empty where one was accepted first)."""

    fit: ClosedFormFit | None
    refused: dict[str, str]


def fit_closed_form(chain: SerialChain, lower: Array, upper: Array) -> FitResult:
    """The UR or the OPW model of ``chain`` (UR tried first), accepted by :func:`check_fit`.

    Only 6-joint chains are tried; a 7-joint arm has no closed form here.
    """
    if chain.n_joints != 6:
        return FitResult(
            None, {"ur": f"{chain.n_joints} joints", "opw": f"{chain.n_joints} joints"}
        )
    lines, M = zero_pose_lines(chain)
    refused: dict[str, str] = {}
    for family, fit_family in (("ur", _fit_ur), ("opw", _fit_opw)):
        try:
            fit = fit_family(lines, M)
        except NoFit as exc:
            refused[family] = str(exc)
            continue
        problem = check_fit(fit, chain, lower, upper)
        if problem is None:
            return FitResult(fit, refused)
        refused[family] = problem
    return FitResult(None, refused)


def zero_pose_lines(chain: SerialChain) -> tuple[list[Line], Array]:
    """The joint axes at ``q = 0`` as lines ``(point, unit direction)`` in the base frame, and
    the flange pose there: joint i turns about ``F_i[:3, :3] @ axes[i]`` through ``F_i[:3, 3]``
    (:meth:`SerialChain.frames`, link i's frame at zero)."""
    F = chain.frames(np.zeros(chain.n_joints))
    lines = []
    for i in range(chain.n_joints):
        u = F[i + 1, :3, :3] @ chain.axes[i]
        lines.append((F[i + 1, :3, 3].copy(), u / np.linalg.norm(u)))
    return lines, F[-1].copy()


def check_fit(
    fit: ClosedFormFit, chain: SerialChain, lower: Array, upper: Array, tol: float = FIT_TOL
) -> str | None:
    """None if ``fit`` reproduces ``chain``, else what differs.

    Joint vectors: :data:`CHECK_RANDOM` drawn uniformly within the limits (seeded) and
    :data:`CHECK_AT_LIMITS` with every joint at its lower or upper limit (all lower, all upper,
    then seeded choices). Forward kinematics must agree to ``tol`` (position, metres; rotation
    matrix entries); the solver's IK of the chain's poses must give, on every branch where it
    reaches, poses within :data:`IK_TOL` and, on some branch, each random sample's joints
    (mod 2 pi, to 1e-6; the vectors at the limits may be singular, where the joints are not
    unique).
    """
    q = check_configurations(lower, upper)
    T = chain.forward(q)
    T_fit = fit.forward(q)
    dp = float(np.max(np.abs(T_fit[:, :3, 3] - T[:, :3, 3])))
    dr = float(np.max(np.abs(T_fit[:, :3, :3] - T[:, :3, :3])))
    if not (dp <= tol and dr <= tol):
        return f"forward kinematics differ by {dp:.2g} m, {dr:.2g} in rotation (tolerance {tol:g})"
    solver = fitted_solver(fit, chain, lower, upper)
    recovered = np.zeros(len(q), dtype=bool)
    for b in range(len(solver.branches)):
        qb, _ = solver.solve(T, b)
        ok = np.all(np.isfinite(qb), axis=-1)
        Tb = chain.forward(np.where(ok[:, None], qb, 0.0))
        err = np.maximum(
            np.max(np.abs(Tb[:, :3, 3] - T[:, :3, 3]), axis=-1),
            np.max(np.abs(Tb[:, :3, :3] - T[:, :3, :3]), axis=(-1, -2)),
        )
        if np.any(err[ok] > IK_TOL):
            return f"the closed form's branch {b} misses its poses by {np.max(err[ok]):.2g}"
        recovered |= ok & (np.max(np.abs(wrap_to_pi(qb - q)), axis=-1) < 1e-6)
    # Vectors at the limits may be singular (a UR's 2 pi wrist is theta5 = 0): their joints
    # are not unique, so only the random ones must come back.
    missed = np.count_nonzero(~recovered[:CHECK_RANDOM])
    if missed:
        return f"no branch of the closed form returns the joints of {missed} random samples"
    return None


def check_configurations(lower: Array, upper: Array) -> Array:
    """The joint vectors of :func:`check_fit`, ``(CHECK_RANDOM + CHECK_AT_LIMITS, n)``."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    rng = np.random.default_rng(20240917)
    inside = rng.uniform(lower, upper, size=(CHECK_RANDOM, lower.size))
    at_upper = rng.random((CHECK_AT_LIMITS, lower.size)) < 0.5
    at_upper[0], at_upper[1] = False, True
    return np.concatenate([inside, np.where(at_upper, upper, lower)])


def fitted_solver(
    fit: ClosedFormFit, chain: SerialChain, lower: Array, upper: Array
) -> ClosedFormSolver:
    """The solver of ``fit``: the bare :class:`URSolver` / :class:`OPWSolver`, as the catalog
    builds them, where base and flange are the identity (and, for UR, signs +1, offsets 0);
    else the :class:`FittedSolver` around it."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    inner: URSolver | OPWSolver
    if isinstance(fit.params, OPWParameters):
        inner = OPWSolver(fit.params, lower, upper)
        joints_plain = True
    else:
        inner = URSolver(fit.params, lower, upper)
        joints_plain = np.array_equal(fit.sign, np.ones(6)) and not np.any(fit.offset)
    if joints_plain and _is_identity(fit.base) and _is_identity(fit.flange):
        return inner
    return FittedSolver(fit, inner, chain, lower, upper)


class FittedSolver(AnalyticBranches):
    """A closed-form solver for a chain that is ``B T_s(s q - o) E`` (:class:`ClosedFormFit`).

    ``solve``: ``theta = IK_s(B^-1 T E^-1)``, ``q = wrap((theta + o) s)`` (OPW parameters apply
    their own ``s, o``); the branches, their meaning and the residual are the inner solver's.
    ``det_jacobian(q) = prod(s) det J_s(theta)``: the base rotation and the move of the
    reference point to the chain's flange leave the determinant as it is (block matrices of
    determinant 1), the joint signs scale its columns.
    """

    def __init__(
        self,
        fit: ClosedFormFit,
        inner: URSolver | OPWSolver,
        chain: SerialChain,
        lower: Array,
        upper: Array,
    ) -> None:
        self.fit = fit
        self.inner = inner
        self.branches = inner.branches
        self.chain = chain
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self._base_inv = None if _is_identity(fit.base) else np.linalg.inv(fit.base)
        self._flange_inv = None if _is_identity(fit.flange) else np.linalg.inv(fit.flange)
        # OPW parameters carry sign and offset; the UR solver works in DH angles.
        self._maps_joints = isinstance(fit.params, URParameters) and not (
            np.array_equal(fit.sign, np.ones(6)) and not np.any(fit.offset)
        )
        self._det_sign = 1.0 if isinstance(fit.params, OPWParameters) else float(np.prod(fit.sign))

    def solve(
        self, T: Array, branch: int | Array, seed: Array | None = None
    ) -> tuple[Array, Array]:
        """One branch of the IK for poses ``T (N, 4, 4)`` of the chain's flange in its base
        (one branch for all, or one per pose ``(N,)``): ``q (N, 6)`` in (-pi, pi] (NaN where
        out of reach) and the inner solver's residual ``(N,)``."""
        T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
        if self._base_inv is not None:
            T = self._base_inv @ T
        if self._flange_inv is not None:
            T = T @ self._flange_inv
        theta, residual = self.inner.solve(T, branch)
        if not self._maps_joints:
            return theta, residual
        return wrap_to_pi(self.fit.to_controller(theta)), residual

    def wrist_twin(self, branch: int) -> int | None:
        """The inner solver's (OPW: the other wrist; UR: none)."""
        return self.inner.wrist_twin(branch)

    def branch_of(self, q: Array) -> Array:
        """Branch index ``(N,)`` of joint vectors ``q (N, 6)`` (-1 if ambiguous)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return branch_of_solution(self, self.chain.forward(q), q)

    def det_jacobian(self, q: Array) -> Array:
        """det J of the chain's flange (base frame) for joints ``q (..., 6)``, in closed form."""
        q = np.asarray(q, dtype=float)
        theta = self.fit.to_internal(q) if self._maps_joints else q
        return self._det_sign * self.inner.det_jacobian(theta)

    def all_solutions(self, T: Array) -> Array:
        """Every branch's solution for one pose ``(4, 4)`` plus the in-limit +-2 pi copies,
        ``(M, 6)``, as the catalog solvers give them."""
        sols = [self.solve(np.asarray(T)[None], b)[0][0] for b in range(8)]
        finite = np.array([s for s in sols if np.all(np.isfinite(s))]).reshape(-1, 6)
        return turn_copies_within_limits(finite, self.lower, self.upper)


#: What :func:`fitted_solver` gives.
ClosedFormSolver = URSolver | OPWSolver | FittedSolver


# ------------------------------------------------------------------------------ construction


def _fit_ur(lines: list[Line], M: Array) -> ClosedFormFit:
    """The UR DH table of the joint lines at zero (see :mod:`engine.kinematics.ur`).

    DH frame 1 sits where axes 1 and 2 meet (``P1``, ``d1`` above the foot ``foot`` of the base
    origin on axis 1); axes 2-4 are parallel, with frames 2 and 3 on axes 3 and 4 in the plane
    through ``P1`` normal to them (``a2``, ``a3`` the signed steps, ``x_i = step / a_i``); frame
    4 is where axes 4 and 5 meet, ``d4`` along them from that plane; frame 5 where axes 5 and 6
    meet, ``d5`` along axis 5; the flange ``d6`` along axis 6. The angles at zero follow from
    ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``: ``x_i = Rz(theta_i) x_{i-1}`` for joints
    2-3, ``z_4 = sin theta4 x_3 - cos theta4 y_3`` (``alpha_4 = pi/2``),
    ``z_5 = -sin theta5 x_4 + cos theta5 y_4`` (``alpha_5 = -pi/2``).
    """
    (c1, u1), u2, c3, c4 = lines[0], lines[1][1], lines[2][0], lines[3][0]
    u5, u6 = lines[4][1], lines[5][1]
    P1 = _meet(lines[0], lines[1], "axes 1 and 2")
    P4 = _meet(lines[3], lines[4], "axes 4 and 5")
    P5 = _meet(lines[4], lines[5], "axes 5 and 6")
    foot = c1 + float(-c1 @ u1) * u1  # foot of the base origin on axis 1
    z0 = _signed(u1, float((P1 - foot) @ u1))  # d1 >= 0
    z1 = _orthonormal(u2, z0, "axis 2 is parallel to axis 1")
    z1 = _signed(z1, float((P4 - P1) @ z1))  # d4 >= 0
    x1 = np.cross(z0, z1)
    y1 = np.cross(z1, x1)
    base = homogeneous(np.column_stack([x1, np.cross(z0, x1), z0]), foot)
    d1 = float((P1 - foot) @ z0)

    A3 = c3 + float((P1 - c3) @ z1) * z1  # axis 3 in the plane of P1 normal to axis 2
    a2, x2 = _negative_step(A3 - P1, "axes 2 and 3 coincide")
    theta2 = math.atan2(float(x2 @ y1), float(x2 @ x1))
    y2 = np.cross(z1, x2)
    A4 = c4 + float((P1 - c4) @ z1) * z1
    a3, x3 = _negative_step(A4 - A3, "axes 3 and 4 coincide")
    theta3 = math.atan2(float(x3 @ y2), float(x3 @ x2))
    y3 = np.cross(z1, x3)
    d4 = float((P4 - A4) @ z1)

    O4 = A4 + d4 * z1
    z4 = _orthonormal(u5, z1, "axis 5 is parallel to axis 2")
    z4 = _signed(z4, float((P5 - O4) @ z4))  # d5 >= 0
    theta4 = math.atan2(float(z4 @ x3), -float(z4 @ y3))
    x4 = math.cos(theta4) * x3 + math.sin(theta4) * y3
    y4 = np.cross(z4, x4)
    d5 = float((P5 - O4) @ z4)

    O5 = O4 + d5 * z4
    z5 = _orthonormal(u6, z4, "axis 6 is parallel to axis 5")
    z5 = _signed(z5, float((M[:3, 3] - O5) @ z5))  # d6 >= 0
    theta5 = math.atan2(-float(z5 @ x4), float(z5 @ y4))
    d6 = float((M[:3, 3] - O5) @ z5)

    params = URParameters(d1=d1, a2=a2, a3=a3, d4=d4, d5=d5, d6=d6)
    directions = (z0, z1, z1, z1, z4, z5)
    sign = np.array([1.0 if u @ d >= 0 else -1.0 for (_, u), d in zip(lines, directions)])
    theta0 = np.array([0.0, theta2, theta3, theta4, theta5, 0.0])
    fit = ClosedFormFit("ur", params, base, np.eye(4), sign, -theta0)
    return _finish(fit, M)


def _fit_opw(lines: list[Line], M: Array) -> ClosedFormFit:
    """The OPW lengths of the joint lines at zero (see :mod:`engine.kinematics.opw`).

    ``P1`` / ``Q2``: the feet of the common normal of axes 1 and 2 (``c1`` above ``foot``, ``a1``
    along ``x = y x z``); the wrist centre ``W`` where axes 4 and 5 meet, ``b`` its distance
    along axis 2 from ``Q2`` (the arm plane); joint 2 at ``J2 = Q2 + b y``, joint 3 where axis 3
    crosses the arm plane (``E3``), ``c2 = |E3 - J2|``; ``W - E3 = a2 x'' + c3 z''`` with
    ``z''`` along axis 4; the flange ``c4`` along axis 6 from ``W``. The angles at zero:
    ``E3 - J2 = c2 (sin theta2, 0, cos theta2)`` and ``z'' = (sin theta23, 0, cos theta23)`` in
    the base frame (joints 2, 3 turn about y), ``y''' = -sin theta4 x'' + cos theta4 y``,
    ``z5 = sin theta5 x''' + cos theta5 z''``.
    """
    (c1, u1), u2, (c3, u3) = lines[0], lines[1][1], lines[2]
    u4, u5, u6 = lines[3][1], lines[4][1], lines[5][1]
    P1, Q2 = _common_normal(lines[0], lines[1], "axes 1 and 2")
    W = _meet(lines[3], lines[4], "axes 4 and 5")
    foot = c1 + float(-c1 @ u1) * u1
    z = _signed(u1, float((P1 - foot) @ u1))  # c1 >= 0
    y = _orthonormal(u2, z, "axis 2 is parallel to axis 1")
    y = _signed(y, float((Q2 - P1) @ np.cross(y, z)))  # a1 >= 0
    x = np.cross(y, z)
    base = homogeneous(np.column_stack([x, y, z]), foot)
    c1_len, a1 = float((P1 - foot) @ z), float((Q2 - P1) @ x)
    b = float((W - Q2) @ y)

    J2 = Q2 + b * y
    E3 = c3 + float((J2 - c3) @ u3) * u3  # axis 3 in the arm plane
    upper_arm = E3 - J2
    c2_len = float(np.linalg.norm(upper_arm))
    if c2_len < TIE_TOL:
        raise NoFit("axes 2 and 3 coincide")
    theta2 = math.atan2(float(upper_arm @ x), float(upper_arm @ z))
    forearm = W - E3
    z3 = _orthonormal(u4, y, "axis 4 is parallel to axis 3")
    z3 = _signed(z3, float(forearm @ z3))  # c3 > 0
    x3 = np.cross(y, z3)
    theta23 = math.atan2(float(z3 @ x), float(z3 @ z))
    a2, c3_len = float(forearm @ x3), float(forearm @ z3)
    y4 = _orthonormal(u5, z3, "axis 5 is parallel to axis 4")
    y4 = _signed(y4, float(y4 @ y))  # theta4 at zero within +-pi/2
    theta4 = math.atan2(-float(y4 @ x3), float(y4 @ y))
    x4 = math.cos(theta4) * x3 + math.sin(theta4) * y
    flange = M[:3, 3] - W
    z5 = _orthonormal(u6, y4, "axis 6 is parallel to axis 5")
    z5 = _signed(z5, float(flange @ z5))  # c4 > 0
    theta5 = math.atan2(float(z5 @ x4), float(z5 @ z3))
    c4_len = float(flange @ z5)

    directions = (z, y, y, z3, y4, z5)
    sign = np.array([1.0 if u @ d >= 0 else -1.0 for (_, u), d in zip(lines, directions)])
    theta0 = np.array([0.0, theta2, theta23 - theta2, theta4, theta5, 0.0])
    params = OPWParameters(a1=a1, a2=a2, b=b, c1=c1_len, c2=c2_len, c3=c3_len, c4=c4_len)
    fit = ClosedFormFit("opw", params, base, np.eye(4), sign, -theta0)
    return _finish(fit, M)


def _finish(fit: ClosedFormFit, M: Array) -> ClosedFormFit:
    """``fit`` with its flange transform ``E = (B T_s(theta0))^-1 M``; a turn of ``E`` about
    the flange's z goes into joint 6's offset instead (joint 6 turns about that z, so
    ``Rz(theta6) Rz(phi) = Rz(theta6 + phi)`` and its translation along z commutes). Offsets
    are wrapped to (-pi, pi]; near-identity transforms and near-zero offsets are snapped
    (:data:`SNAP_TOL`)."""
    offset = wrap_to_pi(fit.offset)
    offset = np.where(np.abs(offset) < SNAP_TOL, 0.0, offset)
    fit = _with_joints(fit, fit.sign, offset)
    E = np.linalg.inv(fit.forward(np.zeros(6))) @ M
    if np.allclose(E[:3, 2], [0.0, 0.0, 1.0], rtol=0.0, atol=SNAP_TOL) and np.allclose(
        E[:2, 3], 0.0, rtol=0.0, atol=SNAP_TOL
    ):
        phi = math.atan2(E[1, 0], E[0, 0])
        offset = offset.copy()
        offset[5] = float(wrap_to_pi(np.array(offset[5] - phi)))
        if abs(offset[5]) < SNAP_TOL:
            offset[5] = 0.0
        fit = _with_joints(fit, fit.sign, offset)
        E = np.linalg.inv(fit.forward(np.zeros(6))) @ M
    base = np.eye(4) if _is_identity(fit.base) else fit.base
    flange = np.eye(4) if _is_identity(E) else E
    return replace(fit, base=base, flange=flange)


def _with_joints(fit: ClosedFormFit, sign: Array, offset: Array) -> ClosedFormFit:
    """``fit`` with joint signs and offsets (carried into OPW parameters, which apply them)."""
    params = fit.params
    if isinstance(params, OPWParameters):
        params = replace(
            params,
            offsets=tuple(float(v) for v in offset),
            sign_corrections=tuple(int(v) for v in sign),
        )
    return replace(fit, params=params, sign=np.asarray(sign, float), offset=np.asarray(offset))


def _is_identity(T: Array) -> bool:
    return bool(np.allclose(T, np.eye(4), rtol=0.0, atol=SNAP_TOL))


def _signed(v: Array, along: float) -> Array:
    """``v`` or ``-v``: the one that makes ``along`` (a length measured along ``v``) >= 0;
    ``v`` where it is zero within :data:`TIE_TOL`."""
    return -v if along < -TIE_TOL else v


def _orthonormal(u: Array, to: Array, parallel: str) -> Array:
    """``u`` made normal to the unit ``to`` and unit; :class:`NoFit` (``parallel``) where
    they are parallel. A ``u`` not normal to ``to`` gives a fit the check refuses."""
    v = u - float(u @ to) * to
    n = float(np.linalg.norm(v))
    if n < 1e-6:
        raise NoFit(parallel)
    return v / n


def _negative_step(step: Array, coincide: str) -> tuple[float, Array]:
    """A UR link length ``a < 0`` and its DH ``x`` axis, ``step = a x``."""
    n = float(np.linalg.norm(step))
    if n < TIE_TOL:
        raise NoFit(coincide)
    return -n, step / -n


def _common_normal(l1: Line, l2: Line, what: str) -> tuple[Array, Array]:
    """The feet on ``l1`` and ``l2`` of their common normal; :class:`NoFit` where parallel."""
    (p1, u1), (p2, u2) = l1, l2
    w = p1 - p2
    b = float(u1 @ u2)
    den = 1.0 - b * b
    if den < 1e-12:
        raise NoFit(f"{what} are parallel")
    d, e = float(u1 @ w), float(u2 @ w)
    t1 = (b * e - d) / den
    t2 = (e - b * d) / den
    return p1 + t1 * u1, p2 + t2 * u2


def _meet(l1: Line, l2: Line, what: str) -> Array:
    """Where two lines meet: the midpoint of their common normal (a gap shows in the check)."""
    f1, f2 = _common_normal(l1, l2, what)
    return 0.5 * (f1 + f2)


__all__ = [
    "ClosedFormFit",
    "FitResult",
    "FittedSolver",
    "NoFit",
    "check_fit",
    "fit_closed_form",
    "fitted_solver",
]
