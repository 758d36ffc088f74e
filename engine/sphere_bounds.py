"""The collision prefilter and the primitive distances, compiled (sec. 4, eq. 13-14, 18-19).

:func:`scene_bounds` is the one compiled entry point of :mod:`engine.collision`: for one batch of
samples it places the moving shapes, bounds every (sample, shape, box) and (sample, self pair)
distance from below with bounding and probe spheres, and computes the pairs that need no coal
query exactly: capsule-capsule (and sphere-sphere), capsule-box (and sphere-box). Every other
helper here is inlined into it (one cached function to load in a fresh process).

Geometry, per sample ``n`` and moving shape ``m`` (frame ``F_n,f(m) = [R | t]``):

* Axis ``w0 = R a0 + t``, ``d = R (a1 - a0)`` (``a0, a1`` the shape's axis in its frame); the
  bounding-sphere centre ``c = w0 + d / 2`` (radius ``r_bs``), the probe centres
  ``p_k = w0 + k_k d`` (radius ``r_p``), as :class:`engine.collision._ShapeSet` defines them.
* Point-box signed distance (eq. 14 without the radius) of ``x`` to a box ``[R_b | t_b]`` of half
  extents ``h``: with ``u = R_b^T (x - t_b)`` and ``q = |u| - h``,
  ``sd(x) = |max(q, 0)| + min(max_i q_i, 0)``. It is 1-Lipschitz, so
  ``sd(c) - r_bs`` and ``min_k sd(p_k) - r_p`` are lower bounds of the shape-box distance.
* Sphere pairs (eq. 13): ``|c_a - c_b| - r_a - r_b``, and the probes' ``min_kl |p_ak - p_bl| -
  r_pa - r_pb``.
* Capsule-capsule: the segment distance (:func:`engine.segments.segment_distance`, Ericson 5.1.9)
  minus both radii.
* Capsule-box (segment ``x(s) = p + s d``, ``s in [0, 1]``, in box coordinates, radius ``r``):
  outside, ``g(s)^2 = sum_i max(|x_i(s)| - h_i, 0)^2`` is convex and, between the breakpoints
  ``|x_i(s)| = h_i``, one quadratic ``A s^2 + 2 B s + C``; its minimum over each piece is in
  closed form and ``dist = sqrt(min_s g^2) - r``. Where the segment meets the box, the
  penetration depth of the segment is the separating-axis overlap minimised over the facet
  normals of the Minkowski difference (the box axes ``e_i`` and ``d x e_i``):
  ``depth = min_n (sum_i h_i |n . e_i| + |n . d| / 2 - |n . (p + d / 2)|)``, and the signed
  distance is ``-(depth + r)``. This is what coal returns (GJK on the segment core, then the
  radius; EPA on the core where it penetrates), to rounding.
"""

from __future__ import annotations

import math

import numpy as np

from engine.compiled import kernel
from engine.transforms import Array


@kernel(inline="always")
def _point_box(
    x0: float, x1: float, x2: float, P: Array, n: int, b: int, H: Array, hb: int
) -> float:
    """``sd(x)`` of the module docstring: signed distance of ``x`` to the box of pose
    ``P[n, b] = [R | t]`` and half extents ``H[hb]`` (indexed in place: no array views in the
    hot loop)."""
    y0, y1, y2 = x0 - P[n, b, 0, 3], x1 - P[n, b, 1, 3], x2 - P[n, b, 2, 3]
    q0 = abs(y0 * P[n, b, 0, 0] + y1 * P[n, b, 1, 0] + y2 * P[n, b, 2, 0]) - H[hb, 0]
    q1 = abs(y0 * P[n, b, 0, 1] + y1 * P[n, b, 1, 1] + y2 * P[n, b, 2, 1]) - H[hb, 1]
    q2 = abs(y0 * P[n, b, 0, 2] + y1 * P[n, b, 1, 2] + y2 * P[n, b, 2, 2]) - H[hb, 2]
    a0, a1, a2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2) + min(max(q0, max(q1, q2)), 0.0)


@kernel(inline="always")
def _face_crossings(p: Array, d: Array, h: Array, s: Array) -> int:
    """The breakpoints of g^2 on the segment ``p + s d``: 0, the parameters in (0, 1) where a
    coordinate crosses a face plane of the box ``h``, and 1, sorted into ``s``; their count."""
    s[0] = 0.0
    ns = 1
    for i in range(3):
        if d[i] != 0.0:
            for side in (-1.0, 1.0):
                b = (side * h[i] - p[i]) / d[i]
                if 0.0 < b < 1.0:
                    s[ns] = b
                    ns += 1
    s[ns] = 1.0
    ns += 1
    for i in range(1, ns):  # insertion sort of at most 8 values
        v = s[i]
        j = i - 1
        while j >= 0 and s[j] > v:
            s[j + 1] = s[j]
            j -= 1
        s[j + 1] = v
    return ns


@kernel(inline="always")
def _least_square_gap(p: Array, d: Array, h: Array, s: Array, ns: int) -> float:
    """``min_s g(s)^2`` over the segment: on each piece between breakpoints g^2 is the
    quadratic ``A u^2 + 2 B u + C`` of the coordinates outside the box, minimised in closed
    form within the piece."""
    best = math.inf
    for k in range(ns - 1):
        lo, hi = s[k], s[k + 1]
        mid = 0.5 * (lo + hi)
        A = 0.0
        B = 0.0
        C = 0.0
        for i in range(3):
            x = p[i] + mid * d[i]
            if abs(x) > h[i]:
                sg = 1.0 if x > 0.0 else -1.0
                a = sg * d[i]
                c = sg * p[i] - h[i]
                A += a * a
                B += a * c
                C += c * c
        u = lo
        if A > 0.0:
            u = min(max(-B / A, lo), hi)
        g2 = (A * u + 2.0 * B) * u + C
        if g2 < best:
            best = g2
    return best


@kernel(inline="always")
def _overlap_depth(p: Array, d: Array, h: Array) -> float:
    """Where the segment meets the box: the minimum overlap over the separating axes (the box's
    face normals and ``d x e_i``), at least 0."""
    c0, c1, c2 = p[0] + 0.5 * d[0], p[1] + 0.5 * d[1], p[2] + 0.5 * d[2]
    depth = min(
        h[0] + 0.5 * abs(d[0]) - abs(c0),
        h[1] + 0.5 * abs(d[1]) - abs(c1),
        h[2] + 0.5 * abs(d[2]) - abs(c2),
    )
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    for i in range(3):
        # n = d x e_i (unnormalised), then the overlap divided by |n|.
        if i == 0:
            n0, n1, n2 = 0.0, d[2], -d[1]
        elif i == 1:
            n0, n1, n2 = -d[2], 0.0, d[0]
        else:
            n0, n1, n2 = d[1], -d[0], 0.0
        nn = n0 * n0 + n1 * n1 + n2 * n2
        if nn <= 1e-24 * dd or nn == 0.0:
            continue
        over = h[0] * abs(n0) + h[1] * abs(n1) + h[2] * abs(n2) - abs(n0 * c0 + n1 * c1 + n2 * c2)
        depth = min(depth, over / math.sqrt(nn))
    return max(depth, 0.0)


@kernel(inline="always")
def _segment_box(p: Array, d: Array, h: Array, s: Array) -> float:
    """:func:`segment_box` with the breakpoints' scratch ``s (8,)`` given."""
    best = _least_square_gap(p, d, h, s, _face_crossings(p, d, h, s))
    if best > 0.0:
        return math.sqrt(best)
    return -_overlap_depth(p, d, h)


@kernel(inline="always")
def segment_box(p: Array, d: Array, h: Array) -> float:
    """Signed distance of the segment ``p + s d`` (``s in [0, 1]``, box coordinates) to the
    centred box of half extents ``h``: ``sqrt(min_s g^2)`` outside, minus the separating-axis
    depth where they meet (module docstring)."""
    return _segment_box(p, d, h, np.empty(8))


@kernel(inline="always")
def _segments(
    d: Array, a: int, b: int, r0: float, r1: float, r2: float, la: float, lb: float
) -> float:
    """:func:`engine.segments.segment_distance_parts` for one pair of axes ``d[a], d[b]``:
    ``r = a0 - b0``, their squared lengths ``la, lb``; the same clamps in the same order."""
    dot = d[a, 0] * d[b, 0] + d[a, 1] * d[b, 1] + d[a, 2] * d[b, 2]
    c = d[a, 0] * r0 + d[a, 1] * r1 + d[a, 2] * r2
    f = d[b, 0] * r0 + d[b, 1] * r1 + d[b, 2] * r2
    eps = 1e-18
    a_safe = la if la > eps else 1.0
    e_safe = lb if lb > eps else 1.0
    denom = la * lb - dot * dot
    s = (dot * f - c * lb) / denom if denom > 1e-12 * la * lb else 0.0
    s = min(max(s, 0.0), 1.0)
    t = (dot * s + f) / e_safe
    tc = min(max(t, 0.0), 1.0)
    if t != tc:
        s = min(max((dot * tc - c) / a_safe, 0.0), 1.0)
    x0 = r0 + s * d[a, 0] - tc * d[b, 0]
    x1 = r1 + s * d[a, 1] - tc * d[b, 1]
    x2 = r2 + s * d[a, 2] - tc * d[b, 2]
    return math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


@kernel(inline="always")
def _near_shape_box(
    w0: Array,
    d: Array,
    m: int,
    ks: Array,
    probe_r: float,
    radius: float,
    exact: bool,
    P: Array,
    n: int,
    b: int,
    H: Array,
    hb: int,
    thr: float,
    scratch: Array,
) -> float:
    """One (sample, shape, box) value for shape ``m`` (axis ``w0[m]``, ``d[m]``) and the box
    ``P[n, b]``, ``H[hb]`` whose bounding-sphere bound (eq. 14) is below ``thr``: the probes'
    bound; below ``thr`` again and ``exact`` (a capsule), the capsule-box signed distance.
    ``scratch (4, 8)``: the segment ``p, u`` in box coordinates, the half extents, the
    breakpoints."""
    lb = math.inf
    for k in range(ks.size):
        x0 = w0[m, 0] + ks[k] * d[m, 0]
        x1 = w0[m, 1] + ks[k] * d[m, 1]
        x2 = w0[m, 2] + ks[k] * d[m, 2]
        lb = min(lb, _point_box(x0, x1, x2, P, n, b, H, hb))
    lb -= probe_r
    if lb >= thr or not exact:
        return lb
    # The segment in box coordinates: p = R^T (w0 - t), u = R^T d.
    p, u, h, s = scratch[0], scratch[1], scratch[2], scratch[3]
    y0, y1, y2 = w0[m, 0] - P[n, b, 0, 3], w0[m, 1] - P[n, b, 1, 3], w0[m, 2] - P[n, b, 2, 3]
    for j in range(3):
        p[j] = y0 * P[n, b, 0, j] + y1 * P[n, b, 1, j] + y2 * P[n, b, 2, j]
        u[j] = d[m, 0] * P[n, b, 0, j] + d[m, 1] * P[n, b, 1, j] + d[m, 2] * P[n, b, 2, j]
        h[j] = H[hb, j]
    return _segment_box(p, u, h, s) - radius


@kernel(inline="always")
def _place_axes(T: Array, frame: Array, axis: Array, w0: Array, d: Array) -> None:
    """Each shape's axis in the base frame at one sample: start ``w0 (M, 3)`` and direction
    ``d (M, 3)`` (end minus start), from its frame's pose ``T[frame[m]]``."""
    for m in range(frame.size):
        F = T[frame[m]]
        for i in range(3):
            x = F[i, 3]
            y = F[i, 3]
            for j in range(3):
                x += F[i, j] * axis[m, 0, j]
                y += F[i, j] * axis[m, 1, j]
            w0[m, i] = x
            d[m, i] = y - x


@kernel(inline="always")
def _self_bounds(
    w0: Array,
    d: Array,
    ks: Array,
    probe_r: Array,
    bs_r: Array,
    radius: Array,
    seg_len2: Array,
    pair_a: Array,
    pair_b: Array,
    pair_cc: Array,
    thr: float,
    out: Array,
    n: int,
) -> None:
    """The self pairs at sample ``n`` (row ``out[n]``): first the bounding spheres' bound (eq.
    13); where that is below ``thr``, capsule-capsule pairs get their exact distance and the
    others the probe spheres' bound. A bound at or above ``thr`` is final, as for every pair
    (most pairs of an arm lie well apart: the sphere test costs a fifth of a segment
    distance)."""
    K = ks.size
    for q in range(pair_a.size):
        a, b = pair_a[q], pair_b[q]
        g0 = w0[a, 0] + 0.5 * d[a, 0] - w0[b, 0] - 0.5 * d[b, 0]
        g1 = w0[a, 1] + 0.5 * d[a, 1] - w0[b, 1] - 0.5 * d[b, 1]
        g2 = w0[a, 2] + 0.5 * d[a, 2] - w0[b, 2] - 0.5 * d[b, 2]
        lb = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - bs_r[a] - bs_r[b]
        if lb < thr:
            if pair_cc[q]:
                r0, r1, r2 = w0[a, 0] - w0[b, 0], w0[a, 1] - w0[b, 1], w0[a, 2] - w0[b, 2]
                gap = _segments(d, a, b, r0, r1, r2, seg_len2[a], seg_len2[b])
                out[n, q] = gap - radius[a] - radius[b]
                continue
            lb = math.inf
            for k in range(K):
                for j in range(K):
                    g0 = w0[a, 0] + ks[k] * d[a, 0] - w0[b, 0] - ks[j] * d[b, 0]
                    g1 = w0[a, 1] + ks[k] * d[a, 1] - w0[b, 1] - ks[j] * d[b, 1]
                    g2 = w0[a, 2] + ks[k] * d[a, 2] - w0[b, 2] - ks[j] * d[b, 2]
                    lb = min(lb, math.sqrt(g0 * g0 + g1 * g1 + g2 * g2))
            lb -= probe_r[a] + probe_r[b]
        out[n, q] = lb


@kernel
def scene_bounds(
    F: Array,
    frame: Array,
    axis: Array,
    ks: Array,
    probe_r: Array,
    bs_r: Array,
    radius: Array,
    seg_len2: Array,
    env_pose: Array,
    env_half: Array,
    env_exact: Array,
    box_pose: Array,
    box_half: Array,
    box_exact: Array,
    pair_a: Array,
    pair_b: Array,
    pair_cc: Array,
    thr: float,
    env_out: Array,
    box_out: Array,
    self_out: Array,
) -> None:  # pragma: no cover - compiled
    """Every bound and primitive distance of one :meth:`CollisionScene.distances` batch.

    Args: ``F (N, F, 4, 4)`` robot frames; ``frame, axis, ks, probe_r, bs_r, radius`` the
    shapes (:class:`engine.collision._ShapeSet`), ``seg_len2 (M,)`` their squared axis
    lengths; ``env_pose (E, 4, 4), env_half (E, 3)`` fixed boxes, ``env_exact (M, E)`` the
    pairs to finish exactly here (capsule vs box); ``box_pose (N, B, 4, 4), box_half (B, 3),
    box_exact (M, B)`` boxes placed per sample (the part's box, carried boxes), likewise;
    ``pair_a, pair_b, pair_cc (P,)`` the self pairs, True for capsule-capsule; ``thr``:
    bounds at or above it are final. Results: ``env_out (N, M, E)`` and ``box_out (B, N, M)``
    the bound, or the exact distance where flagged; ``self_out (N, P)`` as
    :func:`_self_bounds`.
    """
    N = F.shape[0]
    M = frame.size
    E = env_pose.shape[0]
    fixed = env_pose.reshape((1, E, 4, 4))  # indexed as the placed boxes are, sample 0
    w0 = np.empty((M, 3))
    d = np.empty((M, 3))
    scratch = np.empty((4, 8))
    for n in range(N):
        _place_axes(F[n], frame, axis, w0, d)
        for m in range(M):
            # The bounding sphere's bound first, here in the loop: most pairs end with it, and
            # a call that takes arrays costs as much as the test (numba counts references).
            c0 = w0[m, 0] + 0.5 * d[m, 0]
            c1 = w0[m, 1] + 0.5 * d[m, 1]
            c2 = w0[m, 2] + 0.5 * d[m, 2]
            for e in range(E):
                lb = _point_box(c0, c1, c2, fixed, 0, e, env_half, e) - bs_r[m]
                if lb < thr:
                    lb = _near_shape_box(
                        w0, d, m, ks, probe_r[m], radius[m], env_exact[m, e],
                        fixed, 0, e, env_half, e, thr, scratch,
                    )  # fmt: skip
                env_out[n, m, e] = lb
            for b in range(box_half.shape[0]):
                lb = _point_box(c0, c1, c2, box_pose, n, b, box_half, b) - bs_r[m]
                if lb < thr:
                    lb = _near_shape_box(
                        w0, d, m, ks, probe_r[m], radius[m], box_exact[m, b],
                        box_pose, n, b, box_half, b, thr, scratch,
                    )  # fmt: skip
                box_out[b, n, m] = lb
        _self_bounds(
            w0, d, ks, probe_r, bs_r, radius, seg_len2, pair_a, pair_b, pair_cc, thr, self_out, n
        )
