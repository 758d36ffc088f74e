"""Distances of engine.collision against hand values and brute-force references (eq. 12-14, 18-19)."""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pytest

from engine.collision import (
    CollisionScene,
    FixedBox,
    MovingShape,
    PartGeometry,
    segment_distance,
)
from engine.robots.model import Capsule
from engine.transforms import homogeneous, rpy_to_matrix

try:
    from engine.mesh import TriangleMesh
except ImportError:  # the colleague's module may not exist yet; same two fields

    @dataclass
    class TriangleMesh:  # type: ignore[no-redef]
        vertices: np.ndarray
        faces: np.ndarray


def box_mesh(size, center=(0.0, 0.0, 0.0)) -> TriangleMesh:
    h = np.asarray(size, float) / 2.0
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * h
    v += np.asarray(center, float)
    # Outward-oriented faces of the cube with vertex index = 4*ix + 2*iy + iz.
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],  # -x, +x
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],  # -y, +y
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],  # -z, +z
        ]
    )
    return TriangleMesh(vertices=v, faces=f)


# L-shaped prism: the polygon (0,0) (2,0) (2,1) (1,1) (1,2) (0,2) times S, extruded to height H.
S, H = 0.1, 0.1
L_POLY = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float) * S


def l_mesh() -> TriangleMesh:
    n = len(L_POLY)
    v = np.concatenate([np.c_[L_POLY, np.zeros(n)], np.c_[L_POLY, np.full(n, H)]])
    faces = []
    # Fan from the reflex corner (1,1) (index 3): it sees the whole polygon.
    for a, b in [(4, 5), (5, 0), (0, 1), (1, 2)]:
        faces.append([n + 3, n + a, n + b])  # top, counter-clockwise seen from +z
        faces.append([3, b, a])  # bottom, reversed
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i]]
    return TriangleMesh(vertices=v, faces=np.array(faces))


def l_solid_distance(points: np.ndarray) -> np.ndarray:
    """Exact distance from points outside the L to it: min over its two boxes."""
    boxes = [([0, 0, 0], [2 * S, S, H]), ([0, 0, 0], [S, 2 * S, H])]
    out = []
    for lo, hi in boxes:
        q = np.maximum(np.maximum(np.asarray(lo) - points, points - np.asarray(hi)), 0.0)
        out.append(np.linalg.norm(q, axis=-1))
    return np.minimum(*out)


def torus_mesh(R=0.15, r=0.05, nu=25, nv=20) -> TriangleMesh:
    u, w = np.meshgrid(
        np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv, indexing="ij"
    )
    v = np.stack(
        [(R + r * np.cos(w)) * np.cos(u), (R + r * np.cos(w)) * np.sin(u), r * np.sin(w)], -1
    )
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx, np.roll(idx, -1, 0)
    c, d = np.roll(idx, -1, 1), np.roll(b, -1, 1)
    f = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return TriangleMesh(vertices=v.reshape(-1, 3), faces=f)


def frames_with(T: np.ndarray) -> np.ndarray:
    """Frames (N, 2, 4, 4): base = identity, frame 1 = T."""
    T = np.asarray(T, float).reshape(-1, 4, 4)
    F = np.tile(np.eye(4), (T.shape[0], 2, 1, 1))
    F[:, 1] = T
    return F


def translation(p) -> np.ndarray:
    return homogeneous(np.eye(3), np.asarray(p, float))


def random_poses(rng, n, spread=0.4) -> np.ndarray:
    return homogeneous(
        rpy_to_matrix(*rng.uniform(-np.pi, np.pi, (3, n))), rng.uniform(-spread, spread, (n, 3))
    )


# --------------------------------------------------------------------------------------------


def test_segment_distance_matches_brute_force_sampling():
    rng = np.random.default_rng(1)
    a0, a1, b0, b1 = (rng.uniform(-1, 1, (40, 3)) for _ in range(4))
    a1[:5] = a0[:5]  # point vs segment
    b1[5:10] = b0[5:10] + (a1[5:10] - a0[5:10]) * 0.7  # parallel
    a1[10] = a0[10]
    b1[10] = b0[10]  # point vs point
    exact = segment_distance(a0, a1, b0, b1)
    s = np.linspace(0, 1, 1001)
    for i in range(40):
        pa = a0[i] + s[:, None] * (a1[i] - a0[i])
        pb = b0[i] + s[:, None] * (b1[i] - b0[i])
        brute = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1))
        spacing = (np.linalg.norm(a1[i] - a0[i]) + np.linalg.norm(b1[i] - b0[i])) / 1000
        assert exact[i] <= brute + 1e-12
        assert exact[i] >= brute - spacing - 1e-12


def test_capsule_capsule_self_pair_against_sampling_and_sign():
    shapes = [
        MovingShape.capsule(1, [0, 0, 0], [0.4, 0, 0], 0.03, "upper_arm"),
        MovingShape.capsule(0, [0, 0, 0], [0, 0, 0.3], 0.02, "base"),
    ]
    scene = CollisionScene(shapes, [[0, 1]])
    rng = np.random.default_rng(2)
    T = random_poses(rng, 50, 0.3)
    table = scene.distances(frames_with(T))
    s = np.linspace(0, 1, 801)
    pb = s[:, None] * np.array([0, 0, 0.3])
    for i in range(50):
        pa = (T[i, :3, :3] @ (s[:, None] * np.array([0.4, 0, 0])).T).T + T[i, :3, 3]
        brute = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1)) - 0.05
        assert table.self_distance[i, 0] == pytest.approx(brute, abs=0.7 / 800)
    # Crossing segments: overlap reads minus both radii.
    crossing = translation([-0.2, 0, 0.1])
    assert scene.distances(frames_with(crossing)).self_distance[0, 0] == pytest.approx(-0.05)


def test_capsule_vs_tool_box_self_pair_hand_values():
    # A 10 cm tool box on the flange (frame 1) and a vertical capsule on the base (frame 0).
    shapes = [
        MovingShape.capsule(0, [0, 0, 0], [0, 0, 0.5], 0.02, "column"),
        MovingShape.box(1, [0.1, 0.1, 0.1], None, "tool:gun", is_tool=True),
    ]
    scene = CollisionScene(shapes, [[0, 1]])
    T = np.stack([translation([x, 0, 0.25]) for x in (0.3, 0.08, 0.06)])
    for eb in (None, 0.03):
        d = scene.distances(frames_with(T), exact_below=eb).self_distance[:, 0]
        assert d[1] == pytest.approx(0.01, abs=1e-6)
        assert d[2] == pytest.approx(-0.01, abs=1e-6)
        assert d[0] == pytest.approx(0.23, abs=1e-6) if eb is None else d[0] >= 0.03


def test_capsule_box_environment_hand_values():
    # Table top at z = 0, a vertical capsule above it: clearance = bottom end height - radius.
    table = FixedBox(
        size=np.array([1.0, 1.0, 0.1]), pose=translation([0, 0, -0.05]), name="env:table"
    )
    shapes = [MovingShape.capsule(1, [0, 0, 0], [0, 0, 0.4], 0.05, "forearm")]
    scene = CollisionScene(shapes, environment=[table])
    heights = np.array([0.30, 0.05, 0.03, -0.10])
    t = scene.distances(frames_with(np.stack([translation([0.1, 0.2, h]) for h in heights])))
    # outside, touching, penetrating 2 cm, core crossing the top face (EPA: push the capsule up).
    np.testing.assert_allclose(t.environment[:, 0], [0.25, 0.0, -0.02, -0.15], atol=1e-6)
    # Beside the table edge, horizontal clearance: edge at x = 0.5, capsule axis at x = 0.6.
    side = scene.distances(frames_with(translation([0.6, 0, -0.2]))).environment[0, 0]
    assert side == pytest.approx(0.05, abs=1e-6)
    # Diagonal to the edge (x = 0.5, z = 0): segment bottom at (0.6, 0, 0.1).
    diag = scene.distances(frames_with(translation([0.6, 0, 0.1]))).environment[0, 0]
    assert diag == pytest.approx(np.hypot(0.1, 0.1) - 0.05, abs=1e-6)


def test_environment_min_over_boxes_and_names():
    boxes = [
        FixedBox(np.array([0.2, 0.2, 0.2]), translation([1.0, 0, 0]), "env:fence"),
        FixedBox(np.array([0.2, 0.2, 0.2]), translation([0, 1.0, 0]), "env:fixture"),
    ]
    shapes = [
        MovingShape.sphere(1, [0, 0, 0], 0.05, "wrist"),
        MovingShape.box(1, [0.1, 0.1, 0.1], translation([0, 0, 0.5]), "tool:torch", is_tool=True),
    ]
    scene = CollisionScene(shapes, environment=boxes)
    T = np.stack([translation([0.6, 0, 0]), translation([0, 0.7, 0])])
    t = scene.distances(frames_with(T))
    np.testing.assert_allclose(t.environment[:, 0], [0.25, 0.15], atol=1e-9)
    np.testing.assert_array_equal(t.environment_index[:, 0], [0, 1])
    assert t.closest_names() == ["wrist | env:fence", "wrist | env:fixture"]
    assert t.tool_mask.tolist() == [False, True]
    # The tool box (centre 0.5 above the wrist) vs the fence: x gap 0.9-0.65, z gap 0.45-0.1.
    assert t.environment[0, 1] == pytest.approx(np.hypot(0.25, 0.35), abs=1e-6)


def test_capsule_inside_non_convex_mesh_reads_negative():
    part = PartGeometry.from_mesh(l_mesh())
    assert part.kind == "solid"
    # A short capsule buried in the long arm of the L, 1 cm from the bottom and top faces.
    shapes = [MovingShape.capsule(1, [0.12, 0.05, 0.05], [0.18, 0.05, 0.05], 0.01, "wrist")]
    scene = CollisionScene(shapes, part=part)
    d = scene.distances(frames_with(np.eye(4)), np.eye(4)).part[0, 0]
    # Nearest face: the end face x = 0.2, gap 0.02 - r = 0.01; reading = -(gap + 2 r).
    assert d == pytest.approx(-(0.01 + 0.02), abs=1e-6)
    # The BVH alone (what coal reports for the surface) says the capsule is clear.
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.enable_signed_distance = True
    cap = coal.Capsule(0.01, 0.06)
    pose = coal.Transform3s(rpy_to_matrix(0, np.pi / 2, 0), np.array([0.15, 0.05, 0.05]))
    assert coal.distance(cap, pose, part.bvh, coal.Transform3s(), req, res) > 0.0


def test_capsule_in_notch_reads_positive_and_matches_brute_force():
    part = PartGeometry.from_mesh(l_mesh())
    # In the notch (x, y in (0.1, 0.2)): outside the solid, inside its convex hull.
    shapes = [MovingShape.capsule(1, [0.0, 0.0, 0.02], [0.0, 0.0, 0.08], 0.01, "tool:nozzle", True)]
    scene = CollisionScene(shapes, part=part)
    points = np.array([[0.13, 0.14, 0.0], [0.16, 0.16, 0.0], [0.125, 0.18, 0.0], [0.19, 0.12, 0.0]])
    T = np.stack([translation(p) for p in points])
    t = scene.distances(frames_with(T), np.eye(4))
    z = np.linspace(0.02, 0.08, 61)
    for i, p in enumerate(points):
        seg = np.c_[np.full_like(z, p[0]), np.full_like(z, p[1]), z]
        brute = np.min(l_solid_distance(seg)) - 0.01
        assert t.part[i, 0] > 0
        assert t.part[i, 0] == pytest.approx(brute, abs=1e-6)
    # And the hull alone would have said penetration.
    hull_scene_part = PartGeometry.from_mesh(
        TriangleMesh(vertices=l_mesh().vertices, faces=l_mesh().faces)
    )
    assert hull_scene_part.contains(np.array([[0.15, 0.15, 0.05]])).tolist() == [False]
    assert hull_scene_part.contains(np.array([[0.05, 0.15, 0.05]])).tolist() == [True]


def test_convex_mesh_uses_hull_and_matches_box_part():
    mesh_part = PartGeometry.from_mesh(box_mesh([0.3, 0.2, 0.1]))
    assert mesh_part.kind == "convex"
    box_part = PartGeometry.from_box([0.3, 0.2, 0.1])
    shapes = [
        MovingShape.capsule(1, [0, 0, 0], [0, 0, 0.3], 0.04, "forearm"),
        MovingShape.box(1, [0.05, 0.05, 0.1], None, "tool:gun", True),
    ]
    rng = np.random.default_rng(3)
    T = random_poses(rng, 60, 0.3)
    a = CollisionScene(shapes, part=mesh_part).distances(frames_with(T), np.eye(4)).part
    b = CollisionScene(shapes, part=box_part).distances(frames_with(T), np.eye(4)).part
    assert np.any(a < 0)  # some penetrate
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_part_poses_per_sample():
    part = PartGeometry.from_box([0.2, 0.2, 0.2])
    scene = CollisionScene([MovingShape.sphere(1, [0, 0, 0], 0.05, "tcp_ball")], part=part)
    xs = np.array([0.5, 0.3, 0.16, 0.1])
    poses = np.stack([homogeneous(rpy_to_matrix(0, 0, 0.0), [x, 0, 0]) for x in xs])
    t = scene.distances(frames_with(np.tile(np.eye(4), (4, 1, 1))), poses)
    np.testing.assert_allclose(t.part[:, 0], xs - 0.1 - 0.05, atol=1e-6)
    # A turned part: yaw 45 deg puts a vertical edge 0.1 * sqrt(2) from the centre.
    turned = homogeneous(rpy_to_matrix(0, 0, np.pi / 4), [0.5, 0, 0])
    t = scene.distances(frames_with(np.eye(4)), turned)
    assert t.part[0, 0] == pytest.approx(0.5 - 0.1 * np.sqrt(2) - 0.05, abs=1e-6)
    with pytest.raises(ValueError, match="part_poses"):
        scene.distances(frames_with(np.eye(4)))


def _random_scene(part: PartGeometry) -> CollisionScene:
    shapes = [
        MovingShape.from_capsule(
            Capsule(1, np.array([0, 0, 0.0]), np.array([0.3, 0, 0.0]), 0.04, "upper_arm")
        ),
        MovingShape.capsule(2, [0, 0, 0], [0, 0, 0.25], 0.03, "forearm"),
        MovingShape.sphere(2, [0, 0, 0.3], 0.04, "wrist"),
        MovingShape.box(2, [0.04, 0.04, 0.12], translation([0, 0, 0.4]), "tool:torch", True),
    ]
    env = [
        FixedBox(np.array([2.0, 2.0, 0.1]), translation([0, 0, -0.4]), "env:floor"),
        FixedBox(np.array([0.1, 0.6, 0.6]), translation([0.35, 0, 0]), "env:fence"),
    ]
    return CollisionScene(shapes, [[0, 2], [0, 3], [1, 3]], part, env)


def _random_arm_frames(
    rng: np.random.Generator, n: int, spread: float
) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``(n, 3, 4, 4)`` of :func:`_random_scene`'s two links (link 1 at a random pose
    within ``spread``, link 2 turned anyhow at its end) and random part poses ``(n, 4, 4)``."""
    F = np.tile(np.eye(4), (n, 3, 1, 1))
    F[:, 1] = random_poses(rng, n, spread)
    F[:, 2] = F[:, 1] @ homogeneous(
        rpy_to_matrix(*rng.uniform(-np.pi, np.pi, (3, n))), np.tile([0.3, 0, 0], (n, 1))
    )
    return F, random_poses(rng, n, 0.3)


@pytest.mark.parametrize("part_kind", ["box", "torus", "l"])
def test_prefilter_never_changes_distances_below_exact_below(part_kind):
    part = {
        "box": lambda: PartGeometry.from_box([0.3, 0.2, 0.1]),
        "torus": lambda: PartGeometry.from_mesh(torus_mesh()),
        "l": lambda: PartGeometry.from_mesh(l_mesh()),
    }[part_kind]()
    scene = _random_scene(part)
    F, poses = _random_arm_frames(np.random.default_rng(4), 150, 0.35)
    exact = scene.distances(F, poses, exact_below=None)
    fast = scene.distances(F, poses, exact_below=0.05)
    assert fast.threshold == 0.05
    hits = 0
    for a, b in [
        (exact.part, fast.part),
        (exact.environment, fast.environment),
        (exact.self_distance, fast.self_distance),
    ]:
        below = a < 0.05
        hits += int(below.sum())
        np.testing.assert_allclose(b[below], a[below], atol=1e-9)
        assert np.all(b[~below] >= 0.05 - 1e-12)
        assert np.all(b <= a + 1e-9)  # everything reported is a lower bound at worst
    np.testing.assert_allclose(
        fast.minimum[exact.minimum < 0.05], exact.minimum[exact.minimum < 0.05], atol=1e-9
    )
    assert hits > 20  # the comparison saw close pairs and penetrations


@pytest.mark.parametrize("part_kind", ["box", "l"])
def test_nearest_gives_the_exact_minimum_and_closest_pair_everywhere(part_kind):
    part = (
        PartGeometry.from_box([0.3, 0.2, 0.1])
        if part_kind == "box"
        else PartGeometry.from_mesh(l_mesh())
    )
    scene = _random_scene(part)
    F, poses = _random_arm_frames(np.random.default_rng(9), 200, 0.6)
    exact = scene.distances(F, poses, exact_below=None)
    near = scene.nearest(F, poses, exact_below=0.05)
    far = exact.minimum >= 0.05
    assert far.sum() > 10 and (~far).sum() > 10  # both passes are exercised
    np.testing.assert_allclose(near.minimum, exact.minimum, atol=1e-9)
    assert near.closest_names() == exact.closest_names()


def test_torus_hole_is_clear_and_tube_is_solid():
    part = PartGeometry.from_mesh(torus_mesh())
    assert part.kind == "solid"
    scene = CollisionScene([MovingShape.sphere(1, [0, 0, 0], 0.01, "probe")], part=part)
    # Sphere at the centre of the hole: clear by R - r_tube - radius (less the facet sag).
    centre = scene.distances(frames_with(np.eye(4)), np.eye(4)).part[0, 0]
    assert 0.09 - 0.003 < centre <= 0.09 + 1e-9
    # In the tube's core: buried, negative.
    core = scene.distances(frames_with(translation([0.15, 0, 0])), np.eye(4)).part[0, 0]
    assert core < -0.02


def test_open_mesh_reports_surface_distance():
    m = box_mesh([0.2, 0.2, 0.2])
    open_mesh = TriangleMesh(vertices=m.vertices, faces=m.faces[:10])  # lid removed
    part = PartGeometry.from_mesh(open_mesh)
    assert part.kind == "surface"
    scene = CollisionScene([MovingShape.sphere(1, [0, 0, 0], 0.02, "probe")], part=part)
    t = scene.distances(frames_with(np.eye(4)), np.eye(4))
    assert t.part[0, 0] == pytest.approx(0.08, abs=1e-6)  # no inside for an open surface


def test_cutoff_clips_and_frame_errors():
    scene = CollisionScene(
        [MovingShape.sphere(3, [0, 0, 0], 0.05, "wrist")],
        part=PartGeometry.from_box([0.1, 0.1, 0.1]),
        cutoff=0.2,
    )
    F = np.tile(np.eye(4), (2, 4, 1, 1))
    F[1, 3] = translation([0.25, 0, 0])
    t = scene.distances(F, translation([1.0, 0, 0]))
    np.testing.assert_allclose(t.part[:, 0], [0.2, 0.2])
    t = scene.distances(F, translation([0.4, 0, 0]))
    np.testing.assert_allclose(t.part[:, 0], [0.2, 0.05], atol=1e-9)
    with pytest.raises(ValueError, match="frame 3"):
        scene.distances(F[:, :2], np.eye(4))
