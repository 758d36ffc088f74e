"""engine.sphere_bounds: the compiled prefilter against the numpy formulas it replaced, and its
closed-form capsule-box distance against coal, on random geometry."""

from __future__ import annotations

import coal
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.collision import MovingShape, _frame_of_axis, _ShapeSet
from engine.segments import segment_distance_parts
from engine.sphere_bounds import scene_bounds, segment_box

RNG = np.random.default_rng(20240611)


def _numpy_point_box(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The former ``engine.collision._point_box_signed`` (eq. 14 without the radius)."""
    q = np.abs(local) - half
    outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
    return outside + np.minimum(np.max(q, axis=-1), 0.0)


def _random_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(RNG.integers(1 << 31))).as_matrix()
    T[:3, 3] = RNG.normal(size=3) * 0.3
    return T


def _scene(N: int = 7, F: int = 5, E: int = 3, B: int = 2):
    """Random shapes (capsules, a sphere, boxes) on random frames, random boxes and pairs."""
    shapes = []
    for i in range(8):
        f = int(RNG.integers(F))
        if i % 4 == 3:
            shapes.append(MovingShape.box(f, RNG.uniform(0.02, 0.3, 3), _random_pose(), f"b{i}"))
        elif i == 2:
            shapes.append(MovingShape.sphere(f, RNG.normal(size=3) * 0.1, 0.05, f"s{i}"))
        else:
            p0, p1 = RNG.normal(size=3) * 0.2, RNG.normal(size=3) * 0.2
            shapes.append(MovingShape.capsule(f, p0, p1, RNG.uniform(0.01, 0.08), f"c{i}"))
    S = _ShapeSet(tuple(shapes))
    frames = np.stack([np.stack([_random_pose() for _ in range(F)]) for _ in range(N)])
    env_pose = np.stack([_random_pose() for _ in range(E)])
    env_half = RNG.uniform(0.05, 0.4, (E, 3))
    box_pose = np.stack([np.stack([_random_pose() for _ in range(B)]) for _ in range(N)])
    box_half = RNG.uniform(0.05, 0.4, (B, 3))
    pairs = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)], dtype=np.int64)
    return S, frames, env_pose, env_half, box_pose, box_half, pairs


def _run(S, frames, env_pose, env_half, box_pose, box_half, pairs, thr, exact):
    N, M, E, B, P = frames.shape[0], S.count, len(env_pose), len(box_half), len(pairs)
    cc = np.ascontiguousarray(S.is_capsule[pairs[:, 0]] & S.is_capsule[pairs[:, 1]])
    env_out, box_out, self_out = np.empty((N, M, E)), np.empty((B, N, M)), np.empty((N, P))
    scene_bounds(
        frames,
        S.frame,
        S.axis,
        S.ks,
        S.probe_r,
        S.bs_r,
        S.radius,
        S.seg_len2,
        env_pose,
        env_half,
        np.full((M, E), exact),
        box_pose,
        box_half,
        np.full((M, B), exact),
        np.ascontiguousarray(pairs[:, 0]),
        np.ascontiguousarray(pairs[:, 1]),
        cc,
        thr,
        env_out,
        box_out,
        self_out,
    )
    return env_out, box_out, self_out, cc


def _numpy_axes(S: _ShapeSet, frames: np.ndarray):
    Fm = frames[:, S.frame]
    R, t = Fm[..., :3, :3], Fm[..., :3, 3]
    w0 = np.einsum("nmij,mj->nmi", R, S.axis[:, 0]) + t
    w1 = np.einsum("nmij,mj->nmi", R, S.axis[:, 1]) + t
    d = w1 - w0
    probes = w0[:, :, None] + S.ks[None, None, :, None] * d[:, :, None]  # (N, M, K, 3)
    return w0, d, w0 + 0.5 * d, probes


@pytest.mark.parametrize("stage", ["sphere", "probes"])
def test_bounds_equal_the_former_numpy_formulas(stage: str) -> None:
    S, frames, env_pose, env_half, box_pose, box_half, pairs = _scene()
    # thr = -inf: every pair stops at its bounding sphere; +inf: every pair gets its probes.
    thr = -np.inf if stage == "sphere" else np.inf
    env_out, box_out, self_out, cc = _run(
        S, frames, env_pose, env_half, box_pose, box_half, pairs, thr, exact=False
    )
    w0, d, center, probes = _numpy_axes(S, frames)
    for e in range(len(env_pose)):
        R, t = env_pose[e, :3, :3], env_pose[e, :3, 3]
        if stage == "sphere":
            want = _numpy_point_box((center - t) @ R, env_half[e]) - S.bs_r
        else:
            want = _numpy_point_box((probes - t) @ R, env_half[e]).min(axis=2) - S.probe_r
        np.testing.assert_allclose(env_out[:, :, e], want, rtol=0, atol=1e-12)
    for b in range(len(box_half)):
        R, t = box_pose[:, b, :3, :3], box_pose[:, b, :3, 3]
        if stage == "sphere":
            local = np.einsum("nmi,nij->nmj", center - t[:, None], R)
            want = _numpy_point_box(local, box_half[b]) - S.bs_r
        else:
            local = np.einsum("nmki,nij->nmkj", probes - t[:, None, None], R)
            want = _numpy_point_box(local, box_half[b]).min(axis=2) - S.probe_r
        np.testing.assert_allclose(box_out[b], want, rtol=0, atol=1e-12)
    a, b = pairs[:, 0], pairs[:, 1]
    seg = segment_distance_parts(
        w0[:, a] - w0[:, b], d[:, a], d[:, b], S.seg_len2[a], S.seg_len2[b]
    ) - (S.radius[a] + S.radius[b])
    sphere = np.linalg.norm(center[:, a] - center[:, b], axis=-1) - S.bs_r[a] - S.bs_r[b]
    if stage == "sphere":  # every pair stops at its bounding spheres, capsule pairs too
        np.testing.assert_allclose(self_out, sphere, rtol=0, atol=1e-12)
        return
    # Past the spheres: capsule pairs exact, the others their probes' bound.
    np.testing.assert_allclose(self_out[:, cc], seg[:, cc], rtol=0, atol=1e-12)
    gap = np.linalg.norm(probes[:, a, :, None] - probes[:, b, None], axis=-1)
    want = gap.reshape(len(frames), len(pairs), -1).min(axis=2) - (S.probe_r[a] + S.probe_r[b])
    np.testing.assert_allclose(self_out[:, ~cc], want[:, ~cc], rtol=0, atol=1e-12)


def _coal_capsule_box(p0, p1, r, h, tight: bool) -> float:
    T, L = _frame_of_axis(p0, p1)
    g = coal.Capsule(r, L) if L > 1e-12 else coal.Sphere(r)
    box = coal.Box(*(2 * h))
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    if tight:
        req.gjk_tolerance = 1e-13
        req.epa_tolerance = 1e-13
    A = coal.Transform3s()
    A.setRotation(T[:3, :3])
    A.setTranslation(T[:3, 3])
    return float(coal.ComputeDistance(g, box)(A, coal.Transform3s(), req, coal.DistanceResult()))


def _random_capsules(count: int):
    for i in range(count):
        h = RNG.uniform(0.05, 0.5, 3)
        p0 = RNG.uniform(-0.8, 0.8, 3)
        if i % 10 == 0:
            p1 = p0.copy()  # a sphere
        elif i % 7 == 0:
            p1 = p0.copy()
            p1[i % 3] += 0.4  # parallel to a box axis
        else:
            p1 = p0 + RNG.normal(size=3) * RNG.uniform(0.0, 0.6)
        yield p0, p1, RNG.uniform(0.005, 0.1), h


def test_capsule_box_equals_coal_to_1e9() -> None:
    """Separated, overlapping with the segment outside, and the segment inside the box; coal
    with tight GJK / EPA tolerances."""
    kinds = {"separated": 0, "radius overlap": 0, "segment inside": 0}
    for p0, p1, r, h in _random_capsules(1500):
        core = segment_box(p0, p1 - p0, h)
        want = _coal_capsule_box(p0, p1, r, h, tight=True)
        assert abs((core - r) - want) <= 1e-9, (p0, p1, r, h, core - r, want)
        kinds[
            "separated" if core > r else ("radius overlap" if core > 0 else "segment inside")
        ] += 1
    assert min(kinds.values()) > 50, kinds


def test_capsule_box_is_within_coals_default_tolerance() -> None:
    """What the scene used before: coal at its default tolerances (GJK stops within 1e-6 of the
    distance, from above): the closed form is never farther, and at most that much nearer."""
    for p0, p1, r, h in _random_capsules(600):
        mine = segment_box(p0, p1 - p0, h) - r
        coal_d = _coal_capsule_box(p0, p1, r, h, tight=False)
        assert abs(mine - coal_d) <= 1e-6
        if coal_d > 0:
            assert mine <= coal_d + 1e-9


def test_exact_capsules_in_the_kernel_equal_coal() -> None:
    """The kernel's exact stage (thr = inf): capsule rows against coal, box rows left as bounds."""
    S, frames, env_pose, env_half, box_pose, box_half, pairs = _scene(N=3)
    env_out, _, _, _ = _run(
        S, frames, env_pose, env_half, box_pose, box_half, pairs, np.inf, exact=True
    )
    for n in range(len(frames)):
        for m in np.flatnonzero(S.is_capsule):
            T = frames[n, S.frame[m]]
            for e in range(len(env_pose)):
                rel = np.linalg.inv(env_pose[e]) @ T
                p0 = rel[:3, :3] @ S.axis[m, 0] + rel[:3, 3]
                p1 = rel[:3, :3] @ S.axis[m, 1] + rel[:3, 3]
                want = _coal_capsule_box(p0, p1, S.radius[m], env_half[e], tight=True)
                assert abs(env_out[n, m, e] - want) <= 1e-9


def test_capsule_pairs_are_exact_below_the_threshold_and_bounded_above() -> None:
    """At a finite threshold a capsule pair is its exact distance wherever that lies below the
    threshold; elsewhere it may stop at its bounding spheres, a lower bound at or above it."""
    S, frames, env_pose, env_half, box_pose, box_half, pairs = _scene()
    *_, exact, cc = _run(S, frames, env_pose, env_half, box_pose, box_half, pairs, np.inf, False)
    thr = float(np.median(exact[:, cc]))
    *_, out, _ = _run(S, frames, env_pose, env_half, box_pose, box_half, pairs, thr, False)
    below = exact[:, cc] < thr
    assert below.any() and (~below).any()
    np.testing.assert_array_equal(out[:, cc][below], exact[:, cc][below])
    assert np.all(out[:, cc][~below] >= thr)
    assert np.all(out[:, cc] <= exact[:, cc] + 1e-12)
    # Some far pairs did stop at their spheres (otherwise the threshold saves nothing).
    assert np.any(out[:, cc][~below] < exact[:, cc][~below] - 1e-9)
