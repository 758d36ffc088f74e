"""Down-hand welding: the positioner's angles that turn the weld's approach axis along gravity
(sec. 8.1, eq. 25-28).

Eq. 25 asks [table_base][py_table(theta)][part][weld_path(h)] to have the rotation of eq. 26,
a turn psi about the world's z: only the approach axis (the path frame's z) is fixed, along
gravity, and psi, the turn about it, stays free. Eq. 27-28 solve that for one angle by a
triangular equation; written as the two-rotation problem it is, with

    v = R_base^T g          gravity in the positioner's base frame,
    p = R_0 u               the approach axis u (faceplate coordinates) at theta = 0,
    A_1, A_2                the axes in the base frame at theta = 0,

the condition ``R_base @ R_faceplate(theta) @ u = g`` is ``Rot(A_1, t_1) Rot(A_2, t_2) p = v``
(the chain's fixed rotations move to the right: ``R_O Rot(a, t) = Rot(R_O a, t) R_O``). That is
Paden-Kahan subproblem 2 on directions: ``c = Rot(A_2, t_2) p = Rot(A_1, -t_1) v`` lies on the
circle of p about A_2 and on the circle of v about A_1,

    c = alpha A_1 + beta A_2 + gamma (A_1 x A_2),
    alpha + k beta = v . A_1,  k alpha + beta = p . A_2,  |c| = 1,   k = A_1 . A_2,

two solutions, gamma = +-sqrt(...): the branch (0: gamma >= 0, 1: gamma <= 0). Then t_2 turns
p onto c about A_2 and t_1 turns c onto v about A_1 (subproblem 1, twice).

Where the circles miss (no exact solution) the nearest reachable direction is returned: for any
t_2 the best t_1 leaves the difference of the polar angles about A_1, and c's polar angle
ranges over [|phi - rho_2|, pi - |pi - phi - rho_2|] (phi the angle between the axes, rho_2
that of p from A_2; the ends are the circle's points on the great circle through both axes).
So the deviation is the distance of v's polar angle rho_1 from that interval, and c is the
circle's point at the clamped polar angle (gamma = 0; :func:`_two_axis_terms` says why the
unclamped alpha and beta give its turns). A 1-axis turntable is subproblem 1
with the same deviation ``|rho_p - rho_v|``.

Where an angle is free (p along A_2: t_2 turns nothing; v along A_1: t_1 turns nothing) it
takes the value of the nearest determined sample before it (after it, for leading samples),
or the middle of its range where the whole path leaves it free. The angles are then unwrapped
along the path and shifted by whole turns into the limits where a copy fits
(:func:`engine.joint_space.fit_turns`); the limits themselves are the optimiser's penalty, as in
the paper (the table joint limit penalty), not a constraint of the closed form.

The two branches meet where the approach axis passes through A_2 (a tilt-rotate table's
faceplate normal): a path through it exactly sees t_2 step by pi on its branch (and t_1
reflect), since the continuous motion goes on on the other branch, like a wrist flip; near it
t_2 turns fast. A branch is held along the path, as the robot's is.

Cost, one call (2-core machine, tilt-rotate): 35 us for 10 placements x 20 samples, 80 us
for 50 x 50, 0.36 ms for 200 x 100; the same closed form in numpy took 180 us, 280 us and
1.1 ms.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np

from engine.compiled import kernel
from engine.joint_space import fill_gaps, fit_turns
from engine.positioners.model import PositionerModel
from engine.transforms import Array, Mask

#: |sin| of the angle between a direction and an axis below which the axis turns nothing.
FREE_SIN = 1e-9


def down_hand_angles(
    positioner: PositionerModel, R_base: Array, u: Array, g: Array, branch: int | Array = 0
) -> tuple[Array, Array]:
    """The positioner's angles that put the approach axis along gravity (eq. 25-28).

    Args:
        positioner: a 1-axis or 2-axis positioner.
        R_base: ``(B, 3, 3)`` rotation of the positioner's base in the robot base frame (or
            ``(B, 4, 4)`` poses; only their rotation matters).
        u: ``(S, 3)`` approach axes along the path in faceplate coordinates
            (``(fixture @ path_frame)[:3, 2]``).
        g: ``(3,)`` gravity direction in the robot base frame.
        branch: 0 or 1 (2-axis: the sign of c's component along A_1 x A_2), one for all
            placements or one per placement ``(B,)``; a turntable has branch 0 only.

    Returns:
        ``theta (B, S, n)`` and the angle ``(B, S)`` (rad) between the approach axis the
        angles reach, ``R_base @ R_faceplate(theta) @ u``, and ``g``: 0 where down-hand is
        exact, else the smallest the positioner can do.

    Raises:
        ValueError: a positioner with other than 1 or 2 axes, parallel axes, a branch other
            than 0 or 1 (0 for a turntable), or arrays of the wrong shape.
    """
    A, R0 = _geometry(positioner)
    v, p = _directions(R_base, u, g, R0)
    B, S, n = v.shape[0], p.shape[0], A.shape[0]
    # The kernels give atan2's arguments: numpy's vectorised atan2 costs 2 ns a value against
    # 17 ns for the libm call in a compiled loop (the two atans were half of the kernel's time).
    terms, deviation = np.empty((2 * n, B, S)), np.empty((B, S))
    free = np.zeros((B, S, n), dtype=np.bool_)
    if n == 1:
        if np.any(np.asarray(branch) != 0):
            raise ValueError(f"positioner '{positioner.id}' (1 axis) has branch 0 only")
        _one_axis_terms(v, p, A[0], terms, deviation, free)
    else:
        _two_axis_terms(v, p, A[0], A[1], _signs(branch, B), terms, deviation, free)
    theta = np.empty((B, S, n))
    for j in range(n):
        np.arctan2(terms[2 * j], terms[2 * j + 1], out=theta[..., j])
    theta = _settle_free(theta, free, positioner.lower, positioner.upper)
    return fit_turns(theta, positioner.lower, positioner.upper), deviation


def branch_count(positioner: PositionerModel) -> int:
    """Solutions of the down-hand problem in general: 2 for a 2-axis table, 1 for a turntable."""
    return 2 if positioner.n_joints == 2 else 1


def gravity_in(R_base: Array, g: Array) -> Array:
    """``(B, 3)`` unit gravity ``g (3,)`` in each base frame ``R_base (B, 3, 3)`` (or
    ``(B, 4, 4)``): ``R^T g / |g|``, all that a base's down-hand angles depend on (eq. 25-28)."""
    g = np.asarray(g, dtype=float)
    return np.ascontiguousarray(np.einsum("bji,j->bi", R_base[:, :3, :3], g / np.linalg.norm(g)))


def _directions(R_base: Array, u: Array, g: Array, R0: Array) -> tuple[Array, Array]:
    """``v (B, 3)``: unit gravity in each positioner base frame; ``p (S, 3)``: the unit
    approach axes in the base frame at theta = 0 (the chain's fixed rotations applied)."""
    R_base = np.asarray(R_base, dtype=float)
    u = np.asarray(u, dtype=float)
    g = np.asarray(g, dtype=float)
    if R_base.ndim != 3 or R_base.shape[1:] not in ((3, 3), (4, 4)):
        raise ValueError(f"R_base must be (B, 3, 3) or (B, 4, 4), got {R_base.shape}")
    if u.ndim != 2 or u.shape[1] != 3 or g.shape != (3,):
        raise ValueError(f"u must be (S, 3) and g (3,), got {u.shape} and {g.shape}")
    v = gravity_in(R_base, g)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    p = np.ascontiguousarray(u @ R0.T)
    return v, p


def _geometry(positioner: PositionerModel) -> tuple[Array, Array]:
    """The axes at theta = 0 (:func:`_axes_at_zero`) and the faceplate's rotation there,
    ``R_0 = R_O1 .. R_On R_faceplate``; kept on the model (its chain is fixed)."""
    cached = positioner.__dict__.get("_down_hand")
    if cached is None:
        R0 = np.asarray(positioner.chain.forward(np.zeros(positioner.n_joints))[:3, :3])
        cached = (_axes_at_zero(positioner), np.ascontiguousarray(R0))
        object.__setattr__(positioner, "_down_hand", cached)
    return cached


def _axes_at_zero(positioner: PositionerModel) -> Array:
    """``(n, 3)``: each joint's axis in the base frame at theta = 0, ``R_O1 .. R_Oi a_i``."""
    n = positioner.n_joints
    if n not in (1, 2):
        raise ValueError(
            f"down-hand angles are defined for 1- and 2-axis positioners; "
            f"'{positioner.id}' has {n} axes"
        )
    F = positioner.chain.frames(np.zeros(n))
    A = np.einsum("nij,nj->ni", F[1 : n + 1, :3, :3], positioner.chain.axes)
    A = A / np.linalg.norm(A, axis=1, keepdims=True)
    if n == 2 and np.linalg.norm(np.cross(A[0], A[1])) < 1e-6:
        raise ValueError(f"positioner '{positioner.id}': its two axes are parallel")
    return np.ascontiguousarray(A)


def _signs(branch: int | Array, B: int) -> Array:
    """``(B,)`` sign of gamma per placement: +1 for branch 0, -1 for branch 1."""
    b = np.broadcast_to(np.asarray(branch), (B,))
    if np.any((b != 0) & (b != 1)):
        raise ValueError(f"branch must be 0 or 1, got {sorted(set(b.tolist()))}")
    return np.where(b == 0, 1.0, -1.0)


def _settle_free(theta: Array, free: Mask, lower: Array, upper: Array) -> Array:
    """Free angles take the nearest determined sample's value along the path (earlier first);
    a joint free on a whole path takes the middle of its range."""
    if not free.any():
        return theta
    theta = theta.copy()
    for j in range(theta.shape[-1]):
        if free[..., j].any():
            # fill_gaps declares its mask as Array; it reads it as the boolean it is.
            determined = cast(Array, ~free[..., j])
            filled = fill_gaps(theta[..., j : j + 1], determined)[..., 0]
            none = free[..., j].all(axis=-1)
            filled[none] = 0.5 * (lower[j] + upper[j])
            theta[..., j] = filled
    return theta


@kernel
def gravity_deviation(plate: Array, u: Array, g: Array) -> Array:  # pragma: no cover - compiled
    """``(B, S)`` the angle between gravity ``g (3,)`` and the approach axis ``u[s]``
    (faceplate coordinates) turned by the faceplate's rotation ``plate[b, s, :3, :3]``:
    ``arccos(g . R u)``, clipped, the deviation from down-hand of angles the user gave
    (:meth:`engine.coordination.Coordination.carry`). One pass, for the small batches of
    the optimiser, where numpy's einsum on ``(B, S, 3, 3)`` costs 0.16 ms for 7 x 73."""
    B, S = plate.shape[0], plate.shape[1]
    out = np.empty((B, S))
    for b in range(B):
        for s in range(S):
            c = 0.0
            for i in range(3):
                Ru = plate[b, s, i, 0] * u[s, 0] + plate[b, s, i, 1] * u[s, 1]
                c += g[i] * (Ru + plate[b, s, i, 2] * u[s, 2])
            out[b, s] = math.acos(min(max(c, -1.0), 1.0))
    return out


@kernel(inline="always")
def _dot(a: Array, b: Array) -> float:  # pragma: no cover - compiled
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel(inline="always")
def _cross(a: Array, b: Array) -> Array:  # pragma: no cover - compiled
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@kernel(inline="always")
def _polar(d: Array, axis: Array) -> float:  # pragma: no cover - compiled
    """Angle (rad) between unit ``d`` and unit ``axis``, accurate near 0 and pi."""
    c = _cross(d, axis)
    return math.atan2(math.sqrt(_dot(c, c)), _dot(d, axis))


@kernel
def _one_axis_terms(
    v: Array, p: Array, A: Array, terms: Array, deviation: Array, free: Mask
) -> None:  # pragma: no cover - compiled; tested through down_hand_angles
    """Turntable: ``theta = atan2(terms[0], terms[1])`` turns p's azimuth about A onto v's
    (subproblem 1: ``atan2(A . (p x v), p . v - (p . A)(v . A))``); the polar angles differ
    by the deviation."""
    B, S = v.shape[0], p.shape[0]
    per_s = np.empty((S, 2))  # p's polar angle about A, p . A
    for s in range(S):
        per_s[s, 0], per_s[s, 1] = _polar(p[s], A), _dot(p[s], A)
        free[:, s, 0] = math.sin(per_s[s, 0]) < FREE_SIN
    for b in range(B):
        rho_v, vA = _polar(v[b], A), _dot(v[b], A)
        A_x_v = _cross(A, v[b])
        if math.sin(rho_v) < FREE_SIN:
            free[b, :, 0] = True
        for s in range(S):
            terms[0, b, s] = -_dot(p[s], A_x_v)  # A . (p x v) = -p . (A x v)
            terms[1, b, s] = _dot(p[s], v[b]) - per_s[s, 1] * vA
            deviation[b, s] = abs(per_s[s, 0] - rho_v)


@kernel
def _two_axis_terms(
    v: Array,
    p: Array,
    A1: Array,
    A2: Array,
    sign: Array,
    terms: Array,
    deviation: Array,
    free: Mask,
) -> None:  # pragma: no cover - compiled; tested through down_hand_angles
    """2-axis table: subproblem 2 (module docstring) for every placement b and sample s;
    ``t_1 = atan2(terms[0], terms[1])``, ``t_2 = atan2(terms[2], terms[3])``.

    c is never formed: with c = alpha A_1 + beta A_2 + gamma n (n = A_1 x A_2) both turns are
    atan2 of its projections, ``t_2 = atan2(A_2 . (p x c), p . c - (p . A_2)(c . A_2))`` and
    ``t_1 = atan2(A_1 . (c x v), c . v - (c . A_1)(v . A_1))``, linear in (alpha, beta, gamma)
    with coefficients per sample (p's) and per placement (v's); atan2 needs no unit c.

    Where the circles miss, gamma^2 < 0 is taken as 0 and alpha, beta stay those of v's own
    polar angle: with gamma = 0 the turns are ``atan2(alpha (p . n), alpha (p . A_1 - k p .
    A_2))`` and ``atan2(beta (v . n), beta (v . A_2 - k v . A_1))``, so only the signs of alpha
    and beta count, and they are those of the nearest reachable c (the circle's point nearest
    to A_1 when rho_1 < lo, farthest when rho_1 > hi: moving v's polar angle beyond that point
    moves alpha and beta away from zero, never across it).
    """
    B, S = v.shape[0], p.shape[0]
    k = _dot(A1, A2)
    n = _cross(A1, A2)
    inv_nn = 1.0 / (1.0 - k * k)  # 1 / |A_1 x A_2|^2
    phi = math.atan2(math.sqrt(1.0 - k * k), k)
    # Per sample: p . A_2, the reachable polar angles about A_1, p . n, p . (n x A_2), p . A_1.
    per_s = np.empty((S, 6))
    n_x_A2, A1_x_n = _cross(n, A2), _cross(A1, n)
    for s in range(S):
        rho2 = _polar(p[s], A2)
        per_s[s, 0] = _dot(p[s], A2)
        per_s[s, 1] = abs(phi - rho2)
        per_s[s, 2] = math.pi - abs(math.pi - phi - rho2)
        per_s[s, 3] = _dot(p[s], n)
        per_s[s, 4] = _dot(p[s], n_x_A2)
        per_s[s, 5] = _dot(p[s], A1)
        free[:, s, 1] = math.sin(rho2) < FREE_SIN
    for b in range(B):
        a, rho1 = _dot(v[b], A1), _polar(v[b], A1)
        vn, vl, vA2 = _dot(v[b], n), _dot(v[b], A1_x_n), _dot(v[b], A2)
        free[b, :, 0] = math.sin(rho1) < FREE_SIN
        for s in range(S):
            pA2, lo, hi = per_s[s, 0], per_s[s, 1], per_s[s, 2]
            pn, pm, pA1 = per_s[s, 3], per_s[s, 4], per_s[s, 5]
            deviation[b, s] = abs(rho1 - min(max(rho1, lo), hi))
            alpha = (a - k * pA2) * inv_nn
            beta = (pA2 - k * a) * inv_nn
            g2 = (1.0 - alpha * alpha - beta * beta - 2.0 * alpha * beta * k) * inv_nn
            gamma = sign[b] * math.sqrt(max(g2, 0.0))
            terms[0, b, s] = beta * vn + gamma * vl
            terms[1, b, s] = alpha * a + beta * vA2 + gamma * vn - (alpha + beta * k) * a
            terms[2, b, s] = alpha * pn + gamma * pm
            terms[3, b, s] = alpha * pA1 + beta * pA2 + gamma * pn - pA2 * (alpha * k + beta)
