"""Minimum distances between the moving robot and the part, the cell and itself (sec. 4, 6.3, 7.1.2).

The paper measures collision by minimum distances (eq. 12): between the links (tool included) and
the part (eq. 18), between links and other objects of the workspace, and between non-adjacent
links (eq. 19). Those distances feed the safe-distance penalty of eq. 20-21, which only cares about
pairs closer than the safe distance SD; everything farther contributes nothing. Sec. 4 therefore
checks cheap bounding spheres first (eq. 13, 14) and runs the exact query only where the spheres
say a pair might be close. This module does the same, batched over path samples:

* Moving shapes are capsules (segment + radius, the robot's links; a sphere is a capsule with
  ``p0 == p1``) or boxes (tool bodies), each attached to one frame of
  :meth:`engine.kinematics.chain.SerialChain.frames`.
* Obstacles are the part (a box, or a triangle mesh placed at a per-sample pose), fixed
  environment boxes in the robot base frame, and carried boxes: boxes fixed in a moving carrier
  frame (a positioner's base, tilting frame and faceplate, sec. 8.1) whose poses in the robot base
  frame are given per sample.
* Prefilter, in two stages, compiled (:func:`engine.sphere_bounds.scene_bounds`, one call per
  batch, looping over samples x shapes x obstacles). First the paper's test: the shape's
  bounding sphere against the obstacle's oriented box (eq. 14; the part's bounding box for a
  mesh part; sphere against sphere, eq. 13, for self pairs). Survivors are then covered by ``K``
  probe spheres (several small spheres per shape, so the bound is tight for long links) and
  tested the same way. Signed point-box distance is 1-Lipschitz, so either bound is a lower bound
  of the shape-obstacle distance. A pair whose bound is ``>= exact_below`` is not queried
  exactly; the bound is reported instead.
* Exact: in the same kernel, in closed form, capsule-capsule self pairs (past their bounding
  spheres, like every pair) and capsule (or sphere) against a box (the environment's, a box
  part, carried boxes); every other pair (a box shape, a mesh part) by coal's signed
  distance (GJK/EPA), with reused geometries, requests and transforms.

Sign convention everywhere: positive = clearance (metres), negative = penetration. For convex
pairs that go through coal the negative value is coal's translational penetration depth (EPA);
for capsule-capsule it is the distance of the two segments minus both radii (the overlap of the
swept spheres along their closest points), which is continuous through contact; for capsule-box
it is the exact penetration depth (the segment's separating-axis depth plus the radius, or the
radius minus the segment's distance), the value EPA converges to. Non-convex meshes: see
:class:`PartGeometry`.

Layout: :class:`CollisionScene` builds, once, the moving shapes' constants (``_ShapeSet``: coal
geometry, probe axes, bounding spheres; the tool's shapes are among them, marked ``is_tool``) and
one small type per kind of obstacle: ``_EnvironmentBoxes``, ``_PartObstacle`` (its exact step
chosen by the part's kind: box / convex / solid / surface), ``_SelfPairs`` (capsule pairs in
closed form, pairs with a box by coal) and ``_CarriedBoxes`` (one box ``_PartObstacle`` per
carried box, placed by its carrier's pose). Each call checks the frames (``_ShapeSet.place``),
gets every bound and closed-form distance from one kernel call, and each obstacle type queries
the rest exactly (``_CoalQuery``); ``CollisionScene._table`` caps and collects the
results. The coal side (the module itself, the geometries, the distance functors) is made
with a scene's first coal query: a scene the kernel finishes alone never loads coal.

Reported values obey one rule: a value below the threshold ``min(exact_below, cutoff)`` is the
exact distance; a value at or above it is a lower bound (``threshold <= reported <= true``).

Pitfall found here (coal 3.0): a ``DistanceResult`` must be ``clear()``-ed before each query;
BVH traversal prunes against the ``min_distance`` already in the result, so a reused result
silently returns the previous pair's distance.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any, Literal, NamedTuple, Protocol

import numpy as np

from engine.robots.model import Capsule
from engine.segments import segment_distance as segment_distance
from engine.sphere_bounds import scene_bounds
from engine.transforms import Array, compose_all, inverse

if TYPE_CHECKING:
    import coal


def _coal() -> ModuleType:
    """coal, imported where a scene first needs one of its objects: a job whose pairs the
    compiled kernel finishes alone (capsules against boxes and each other: the paper's box
    seam) never queries coal, and a cold process saves its 50-70 ms import."""
    import coal

    return coal


#: Probe spheres per moving shape in the second prefilter stage: a capsule of length L is
#: covered by spheres of radius r + L / (2 K) instead of one of radius r + L / 2.
PROBES_PER_SHAPE = 4

# Points x triangles per chunk of the winding-number inside test (memory, not speed).
_WINDING_CHUNK = 2_000_000

# The kernel's per-sample boxes of a scene with no part and no carried boxes: pose, half, exact.
_NO_BOXES = (np.zeros((0, 0, 4, 4)), np.zeros((0, 3)), np.zeros((0, 0), dtype=bool))


class TriangleMeshLike(Protocol):
    """What this module needs of :class:`engine.mesh.TriangleMesh`: ``vertices (V, 3)`` in metres
    and ``faces (F, 3)`` vertex indices, outward-oriented (counter-clockwise seen from outside)."""

    @property
    def vertices(self) -> Array: ...

    @property
    def faces(self) -> Any: ...

    def is_closed(self) -> bool:
        """Every undirected edge shared by exactly two triangles (watertight)."""
        ...


# --------------------------------------------------------------------------------------------
# Shapes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MovingShape:
    """A collision shape carried by one frame of the robot (a link, the flange or the tool).

    Build with :meth:`capsule`, :meth:`sphere`, :meth:`box` or :meth:`from_capsule`.

    Attributes:
        frame: index into the frames array of :meth:`SerialChain.frames` (0 base, 1..n links,
            n + 1 tool0).
        name: shown in diagnoses ("forearm", "tool:torch").
        kind: "capsule" or "box".
        p0, p1: capsule segment in the frame's coordinates (m); equal for a sphere.
        radius: capsule radius (m).
        size: box edge lengths (m), box only.
        pose: box centre pose in the frame's coordinates ``(4, 4)``, box only.
        is_tool: True for tool shapes. The paper (sec. 7.1.2) exempts "the end of the tool which is
            required to follow the path" from the safe distance: model tool shapes short of the
            tip that touches the seam, or treat ``is_tool`` columns with their own safe distance.
    """

    frame: int
    name: str
    kind: Literal["capsule", "box"]
    p0: Array = field(default_factory=lambda: np.zeros(3))
    p1: Array = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.0
    size: Array = field(default_factory=lambda: np.zeros(3))
    pose: Array = field(default_factory=lambda: np.eye(4))
    is_tool: bool = False

    @classmethod
    def capsule(
        cls, frame: int, p0: Array, p1: Array, radius: float, name: str, is_tool: bool = False
    ) -> MovingShape:
        """Segment ``p0 -> p1`` grown by ``radius``, in the coordinates of ``frame``."""
        if radius < 0:
            raise ValueError(f"capsule '{name}': radius must be >= 0, got {radius}")
        return cls(
            frame=frame,
            name=name,
            kind="capsule",
            p0=np.asarray(p0, dtype=float).reshape(3),
            p1=np.asarray(p1, dtype=float).reshape(3),
            radius=float(radius),
            is_tool=is_tool,
        )

    @classmethod
    def sphere(
        cls, frame: int, center: Array, radius: float, name: str, is_tool: bool = False
    ) -> MovingShape:
        """A sphere: a capsule whose segment is a point."""
        return cls.capsule(frame, center, center, radius, name, is_tool)

    @classmethod
    def box(
        cls, frame: int, size: Array, pose: Array | None, name: str, is_tool: bool = False
    ) -> MovingShape:
        """A box of edge lengths ``size`` centred at ``pose`` (``None`` = frame origin)."""
        size = np.asarray(size, dtype=float).reshape(3)
        if np.any(size <= 0):
            raise ValueError(f"box '{name}': size must be > 0, got {size.tolist()}")
        pose = np.eye(4) if pose is None else np.asarray(pose, dtype=float).reshape(4, 4)
        return cls(frame=frame, name=name, kind="box", size=size, pose=pose, is_tool=is_tool)

    @classmethod
    def from_capsule(cls, capsule: Capsule, is_tool: bool = False) -> MovingShape:
        """Wrap a robot model :class:`~engine.robots.model.Capsule`."""
        name = capsule.name or f"capsule@frame{capsule.frame}"
        return cls.capsule(capsule.frame, capsule.p0, capsule.p1, capsule.radius, name, is_tool)


@dataclass(frozen=True)
class FixedBox:
    """An environment box fixed in the robot base frame (table, fence, fixture).

    Attributes:
        size: edge lengths (m).
        pose: centre pose in the robot base frame ``(4, 4)``.
        name: shown in diagnoses ("env:table").
    """

    size: Array
    pose: Array
    name: str = "environment"


@dataclass(frozen=True)
class CarriedBox:
    """A box obstacle fixed in a moving "carrier" frame (a positioner's base, tilting frame or
    faceplate): at sample ``i`` it stands at ``carrier_poses[i, carrier] @ pose`` in the robot
    base frame (:meth:`CollisionScene.distances`).

    Attributes:
        carrier: index of the carrier frame in ``carrier_poses`` (axis 1), ``>= 0``.
        size: ``(3,)`` edge lengths (m), each ``> 0``.
        pose: ``(4, 4)`` centre pose in the carrier frame.
        name: shown in diagnoses ("positioner:faceplate").

    Raises:
        ValueError: a negative carrier, a size that is not three positive lengths, or a pose
            that is not 4 x 4.
    """

    carrier: int
    size: Array
    pose: Array
    name: str

    def __post_init__(self) -> None:
        size = np.asarray(self.size, dtype=float)
        pose = np.asarray(self.pose, dtype=float)
        if int(self.carrier) != self.carrier or self.carrier < 0:
            raise ValueError(f"carried box '{self.name}': carrier must be an index >= 0")
        if size.shape != (3,) or np.any(size <= 0):
            raise ValueError(f"carried box '{self.name}': size must be 3 lengths > 0, got {size}")
        if pose.shape != (4, 4):
            raise ValueError(f"carried box '{self.name}': pose must be (4, 4), got {pose.shape}")
        object.__setattr__(self, "carrier", int(self.carrier))
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "pose", pose)


def _hull_to_coal(points: Array, simplices: Array) -> coal.Convex:
    # coal 3.0 here is built without qhull, so scipy computes the hull and coal gets the facets.
    coal = _coal()
    used = np.unique(simplices)
    remap = np.full(points.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    verts = coal.StdVec_Vec3s()
    for p in points[used]:
        verts.append(np.asarray(p, dtype=float))
    tris = coal.StdVec_Triangle()
    for a, b, c in remap[simplices]:
        tris.append(coal.Triangle(int(a), int(b), int(c)))
    return coal.Convex(verts, tris)


def winding_number(points: Array, triangles: Array) -> Array:
    """Generalised winding number of ``points (Q, 3)`` w.r.t. ``triangles (F, 3, 3)``.

    Sum of the solid angles the triangles subtend, over 4 pi (van Oosterom & Strackee's formula
    for the solid angle; Jacobson et al. 2013). About +1 inside a closed outward-oriented mesh and
    0 outside; robust to small holes, unlike ray parity, which also needs no ray-edge special
    cases. Vectorised over points x triangles.

    Returns:
        ``(Q,)`` winding numbers.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    out = np.zeros(points.shape[0])
    chunk = max(1, _WINDING_CHUNK // max(1, triangles.shape[0]))
    for s in range(0, points.shape[0], chunk):
        p = points[s : s + chunk, None, None, :]
        d = triangles[None, :, :, :] - p  # (Q, F, 3, 3)
        a, b, c = d[:, :, 0], d[:, :, 1], d[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("qfi,qfi->qf", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("qfi,qfi->qf", a, b) * lc
            + np.einsum("qfi,qfi->qf", b, c) * la
            + np.einsum("qfi,qfi->qf", c, a) * lb
        )
        out[s : s + chunk] = np.sum(np.arctan2(num, den), axis=1) / (2.0 * np.pi)
    return out


@dataclass
class PartGeometry:
    """The part as a solid, in part coordinates (metres); placed per sample by the part pose.

    Build with :meth:`from_mesh` or :meth:`from_box`. ``kind`` says how distances are computed:

    * "box": coal box, exact signed distance (penetration = EPA depth).
    * "convex": closed mesh whose convex hull has its volume (relative 1e-6): the hull *is* the
      solid, exact signed distance against the hull.
    * "solid": closed non-convex mesh. The hull distance is a lower bound (the solid lies inside
      its hull) and ends the query when it is >= the threshold, or when it is > 0 the BVH surface
      distance is exact (outside the hull is outside the solid). Otherwise the BVH gives the
      surface distance ``d_s`` and, where the shape does not touch the surface (``d_s > 0``), a
      winding-number test of one point of the shape tells inside from outside. Inside, the reading
      is ``-(d_s + 2 * t)``, ``t`` the shape's half thickness (capsule radius, a box's smallest
      half edge): the gap to the surface plus the shape's own width, i.e. how far it must at least
      travel to get out; for a sphere that is exactly the penetration depth. A shape that crosses
      the surface (``d_s <= 0``) reads coal's per-triangle EPA depth, which is small (bounded by
      the shape's size): negative, but not a full penetration depth.
    * "surface": open mesh (not closed): there is no inside, the BVH surface distance is reported
      (>= 0 outside contact, coal's per-triangle depth when crossing a triangle).

    Attributes:
        name: shown in diagnoses.
        kind: see above.
        box_half: ``(3,)`` half extents of the part's box ("box") or of its bounding box (meshes),
            used by the prefilter.
        box_pose: ``(4, 4)`` pose of that box in part coordinates.
        sphere_center, sphere_radius: a bounding sphere in part coordinates (eq. 13).
        triangles: ``(F, 3, 3)`` triangle corners, meshes only (inside test).
        volume: solid volume (m^3), NaN for open meshes.
    """

    name: str
    kind: Literal["box", "convex", "solid", "surface"]
    box_half: Array
    box_pose: Array
    sphere_center: Array
    sphere_radius: float
    hull: Any = None  # coal.Convex: the exact shape for "convex", bound else (see exact_hull)
    bvh: Any = None  # coal.BVHModelOBBRSS for "solid"/"surface"
    triangles: Array | None = None
    volume: float = math.nan

    @classmethod
    def from_box(cls, size: Array, pose: Array | None = None, name: str = "part") -> PartGeometry:
        """A box part of edge lengths ``size`` centred at ``pose`` in part coordinates."""
        size = np.asarray(size, dtype=float).reshape(3)
        if np.any(size <= 0):
            raise ValueError(f"part box: size must be > 0, got {size.tolist()}")
        pose = np.eye(4) if pose is None else np.asarray(pose, dtype=float).reshape(4, 4)
        return cls(
            name=name,
            kind="box",
            box_half=size / 2.0,
            box_pose=pose,
            sphere_center=pose[:3, 3].copy(),
            sphere_radius=float(np.linalg.norm(size) / 2.0),
            volume=float(np.prod(size)),
        )

    @classmethod
    def from_mesh(cls, mesh: TriangleMeshLike, name: str = "part") -> PartGeometry:
        """Build BVH, convex hull, bounding box and sphere of a triangle mesh; classify it.

        Raises:
            ValueError: empty mesh or face indices out of range.
        """
        V = np.asarray(mesh.vertices, dtype=float).reshape(-1, 3)
        Fc = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        if Fc.shape[0] == 0 or V.shape[0] < 3:
            raise ValueError(f"part mesh '{name}': needs at least one triangle")
        if Fc.min() < 0 or Fc.max() >= V.shape[0]:
            raise ValueError(f"part mesh '{name}': face index out of range 0..{V.shape[0] - 1}")
        closed = mesh.is_closed()

        lo, hi = V.min(axis=0), V.max(axis=0)
        center = (lo + hi) / 2.0
        # A flat part still needs a box with some thickness for the prefilter's point-box test.
        half = np.maximum((hi - lo) / 2.0, 1e-9)
        box_pose = np.eye(4)
        box_pose[:3, 3] = center
        radius = float(np.max(np.linalg.norm(V - center, axis=1)))

        tri = V[Fc]
        # Imported here: scipy.spatial costs a process 0.3-0.5 s (scipy.sparse, scipy.linalg,
        # scipy.special), which a job with a box part never needs.
        from scipy.spatial import ConvexHull, QhullError

        try:
            ch = ConvexHull(V)
            hull = _hull_to_coal(V, ch.simplices.astype(np.int64))
            hull_volume = float(ch.volume)
        except (QhullError, ValueError):
            hull, hull_volume = None, math.nan  # planar or degenerate: no hull prefilter

        volume = math.nan
        if closed:
            volume = float(
                abs(np.einsum("fi,fi->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0
            )
        convex = closed and hull is not None and abs(hull_volume - volume) <= 1e-6 * hull_volume
        bvh = None
        if not convex:
            bvh = _coal().BVHModelOBBRSS()
            bvh.beginModel(int(Fc.shape[0]), int(V.shape[0]))
            bvh.addVertices(np.ascontiguousarray(V))
            bvh.addTriangles(np.ascontiguousarray(Fc))
            bvh.endModel()
        return cls(
            name=name,
            kind="convex" if convex else ("solid" if closed else "surface"),
            box_half=half,
            box_pose=box_pose,
            sphere_center=center,
            sphere_radius=radius,
            hull=hull,
            bvh=bvh,
            triangles=tri,
            volume=volume,
        )

    @functools.cached_property
    def exact_hull(self) -> Any:
        """The coal shape of the part's convex hull where it is exact or a bound: a box part's
        coal.Box (made when first asked for), a mesh's coal.Convex; None without a hull."""
        if self.kind == "box":
            return _coal().Box(*(2.0 * self.box_half))
        return self.hull

    def contains(self, points: Array) -> Array:
        """Boolean ``(Q,)``: points (part coordinates) inside the solid (closed meshes, boxes)."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.kind == "box":
            local = (points - self.box_pose[:3, 3]) @ self.box_pose[:3, :3]
            return np.all(np.abs(local) <= self.box_half, axis=1)
        if self.kind == "surface" or self.triangles is None:
            return np.zeros(points.shape[0], dtype=bool)
        # |w| so that an inward-oriented closed mesh still works.
        return np.abs(winding_number(points, self.triangles)) > 0.5


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClearanceTable:
    """Signed minimum distances per sample (metres; negative = penetration), eq. 18-19.

    A value below ``threshold`` is exact; a value at or above it is a lower bound of the true
    distance (``threshold <= value <= true``). ``threshold`` is ``min(exact_below, cutoff)``
    (``inf`` when everything was computed exactly). Missing obstacles read ``+inf``.

    Columns, in the order :meth:`closest_index` counts them: ``part | environment |
    self_distance | carried`` (``M + M + P + M``).

    Attributes:
        shape_names: ``(M,)`` names of the moving shapes (columns of ``part``, ``environment``,
            ``carried``).
        tool_mask: ``(M,)`` True for tool shapes.
        part_name: name of the part ("" if none).
        environment_names: names of the environment boxes.
        carried_names: names of the carried boxes.
        self_pairs: ``(P, 2)`` shape indices of the self pairs (columns of ``self_distance``).
        part: ``(N, M)`` shape vs part (eq. 18).
        environment: ``(N, M)`` shape vs the nearest environment box.
        environment_index: ``(N, M)`` which box that is (-1 without boxes).
        self_distance: ``(N, P)`` between the shapes of each self pair (eq. 19).
        carried: ``(N, M)`` shape vs the nearest carried box (at that sample's carrier poses).
        carried_index: ``(N, M)`` which carried box that is (-1 without carried boxes).
        minimum: ``(N,)`` the smallest of all the above per sample.
        threshold: see above.
    """

    shape_names: tuple[str, ...]
    tool_mask: Array
    part_name: str
    environment_names: tuple[str, ...]
    carried_names: tuple[str, ...]
    self_pairs: Array
    part: Array
    environment: Array
    environment_index: Array
    self_distance: Array
    carried: Array
    carried_index: Array
    minimum: Array
    threshold: float

    def closest_index(self) -> Array:
        """``(N,)`` column of the closest pair in ``[part | environment | self_distance |
        carried]`` (ties: the first column)."""
        return np.argmin(
            np.concatenate([self.part, self.environment, self.self_distance, self.carried], axis=1),
            axis=1,
        )

    def closest_pair(self, sample: int, column: int | None = None) -> tuple[str, str]:
        """Names of the two objects of the closest pair of one sample (``column``: its
        :meth:`closest_index`, when the caller has it)."""
        M, P = len(self.shape_names), len(self.self_pairs)
        j = int(self.closest_index()[sample]) if column is None else int(column)
        if j < M:
            return self.shape_names[j], self.part_name
        if j < 2 * M:
            e = int(self.environment_index[sample, j - M])
            return self.shape_names[j - M], self.environment_names[e] if e >= 0 else ""
        if j < 2 * M + P:
            a, b = self.self_pairs[j - 2 * M]
            return self.shape_names[int(a)], self.shape_names[int(b)]
        m = j - 2 * M - P
        c = int(self.carried_index[sample, m])
        return self.shape_names[m], self.carried_names[c] if c >= 0 else ""

    def closest_names(self) -> list[str]:
        """Per sample "shape | obstacle" of the closest pair (for diagnoses, not the hot loop)."""
        columns = self.closest_index()
        return [" | ".join(self.closest_pair(i, c)) for i, c in enumerate(columns.tolist())]


# --------------------------------------------------------------------------------------------
# Moving shapes
# --------------------------------------------------------------------------------------------


def _frame_of_axis(p0: Array, p1: Array) -> tuple[Array, float]:
    """Pose whose z axis runs along ``p0 -> p1``, origin at the midpoint (coal's capsule frame)."""
    T = np.eye(4)
    T[:3, 3] = (p0 + p1) / 2.0
    d = p1 - p0
    L = float(np.linalg.norm(d))
    if L > 1e-12:
        z = d / L
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return T, L


class _ShapeConstants(NamedTuple):
    """What the scene keeps of one moving shape (all in its robot frame's coordinates)."""

    geom: tuple[str, tuple[float, ...]]  # coal class name and arguments (made on first use)
    pose: Array  # (4, 4) coal frame of the geometry
    axis: Array  # (2, 3) segment the probe centres lie on
    probe_radius: float  # radius of each of the K probe spheres
    half_thickness: float  # capsule radius, a box's smallest half edge (inside reading)
    sphere_radius: float  # bounding sphere about the axis midpoint (eq. 13)


def _capsule_constants(s: MovingShape, K: int) -> _ShapeConstants:
    """A capsule (or sphere): its segment is the probes' axis, K spheres of radius r + L / 2K."""
    T, L = _frame_of_axis(s.p0, s.p1)
    # coal.Capsule(radius, lz) takes the full length and stores halfLength = lz / 2.
    geom = ("Capsule", (s.radius, L)) if L > 1e-12 else ("Sphere", (s.radius,))
    return _ShapeConstants(
        geom=geom,
        pose=T,
        axis=np.array([s.p0, s.p1]),
        probe_radius=s.radius + L / (2 * K),
        half_thickness=s.radius,
        sphere_radius=s.radius + L / 2.0,
    )


def _box_constants(s: MovingShape, K: int) -> _ShapeConstants:
    """A box, cut into K slabs along its longest edge; each slab's bounding sphere is one probe."""
    T = s.pose
    ax = int(np.argmax(s.size))
    sub = s.size.copy()
    sub[ax] /= K
    half_axis = T[:3, ax] * s.size[ax] / 2.0
    return _ShapeConstants(
        geom=("Box", tuple(float(x) for x in s.size)),
        pose=T,
        axis=np.array([T[:3, 3] - half_axis, T[:3, 3] + half_axis]),
        probe_radius=np.linalg.norm(sub) / 2.0,
        half_thickness=float(s.size.min() / 2.0),
        sphere_radius=float(np.linalg.norm(s.size) / 2.0),
    )


class _ShapeSet:
    """The moving shapes' constants, built once: coal geometry, probe axes, sphere radii.

    Every shape's probe centres lie on one segment (its "axis", frame coordinates): the capsule's
    own segment, the long centre line of a box. Tool shapes are moving shapes like the links;
    ``tool`` marks them for the caller (the tool tip's exemption, sec. 7.1.2).

    Attributes:
        count: M, the number of shapes.
        names: ``(M,)`` shape names.
        frame: ``(M,)`` robot frame index of each shape.
        tool: ``(M,)`` True for tool shapes.
        geoms: coal geometries (the scene's distance functors point at them: keep them alive).
        geom_pose: ``(M, 4, 4)`` coal frame of each shape in its robot frame.
        axis: ``(M, 2, 3)`` probe axis end points in the robot frame.
        probe_r: ``(M,)`` probe sphere radius.
        thick: ``(M,)`` half thickness.
        bs_r: ``(M,)`` bounding-sphere radius (eq. 13).
        ks: ``(K,)`` probe positions along the axis, in (0, 1).
        is_capsule: ``(M,)`` True for capsules and spheres.
        radius: ``(M,)`` capsule radius (0 for boxes).
        seg_len2: ``(M,)`` squared axis length ``|a1 - a0|^2`` (rigid: a constant).
    """

    def __init__(self, moving: tuple[MovingShape, ...]) -> None:
        M = len(moving)
        K = PROBES_PER_SHAPE
        self.count = M
        self.names = tuple(s.name for s in moving)
        self.frame = np.array([s.frame for s in moving], dtype=np.int64)
        self.tool = np.array([s.is_tool for s in moving], dtype=bool)
        self.is_capsule = np.array([s.kind == "capsule" for s in moving], dtype=bool)
        self.radius = np.array([s.radius for s in moving], dtype=float)
        self.geom_pose = np.empty((M, 4, 4))
        self.axis = np.empty((M, 2, 3))
        self.probe_r = np.empty(M)
        self.thick = np.empty(M)
        self.bs_r = np.empty(M)
        self._geom_args: list[tuple[str, tuple[float, ...]]] = []
        for i, s in enumerate(moving):
            c = _capsule_constants(s, K) if s.kind == "capsule" else _box_constants(s, K)
            self._geom_args.append(c.geom)
            self.geom_pose[i] = c.pose
            self.axis[i] = c.axis
            self.probe_r[i] = c.probe_radius
            self.thick[i] = c.half_thickness
            self.bs_r[i] = c.sphere_radius
        self.seg_len2 = np.sum((self.axis[:, 1] - self.axis[:, 0]) ** 2, axis=1)
        self.ks = (np.arange(K) + 0.5) / K

    @functools.cached_property
    def geoms(self) -> list[Any]:
        """The shapes' coal geometries, made when a scene first needs a coal query."""
        coal = _coal()
        return [getattr(coal, kind)(*args) for kind, args in self._geom_args]

    def place(self, F: Array, threshold: float) -> _Batch:
        """The batch of frames ``F (N, F, 4, 4)`` at the exact-distance ``threshold``.

        Raises:
            ValueError: a shape's frame index out of range of ``F``.
        """
        if self.count and self.frame.max() >= F.shape[1]:
            raise ValueError(
                f"shape '{self.names[int(np.argmax(self.frame))]}' uses frame "
                f"{int(self.frame.max())}; frames has {F.shape[1]} (0..{F.shape[1] - 1})"
            )
        return _Batch(frames=F, frame=self.frame, geom_pose=self.geom_pose, threshold=threshold)


# --------------------------------------------------------------------------------------------
# Prefilter (sec. 4, eq. 13-14): engine.sphere_bounds.scene_bounds; the rest goes to coal
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Batch:
    """The robot frames of one :meth:`CollisionScene.distances` call.

    Attributes:
        frames: ``(N, F, 4, 4)`` robot frames per sample (C-contiguous float).
        frame: ``(M,)`` robot frame of each shape.
        geom_pose: ``(M, 4, 4)`` coal frame of each shape in its robot frame.
        threshold: ``min(exact_below, cutoff)``: bounds at or above it are reported as they are.
    """

    frames: Array
    frame: Array
    geom_pose: Array
    threshold: float

    @property
    def samples(self) -> int:
        """N, the number of samples."""
        return int(self.frames.shape[0])

    def coal_poses(self, n: Array, m: Array) -> Array:
        """``(S, 4, 4)`` base-frame poses of the coal geometries of the (sample, shape) pairs."""
        return self.frames[n, self.frame[m]] @ self.geom_pose[m]


class _CoalQuery:
    """One coal signed-distance query with a reused request, result and transforms."""

    def __init__(self) -> None:
        self._req: Any = None  # made with the first query (coal is imported then)

    def _start(self) -> None:
        coal = _coal()
        self._req = coal.DistanceRequest()
        self._req.enable_signed_distance = True
        self._res = coal.DistanceResult()
        self._T = coal.Transform3s()
        self._I = coal.Transform3s()

    def distance(self, fn: Any, rel: Array) -> float:
        """Signed distance by the functor ``fn`` of its first geometry placed at ``rel`` (in the
        frame of the second, which stays at the identity)."""
        if self._req is None:
            self._start()
        self._T.setRotation(rel[:3, :3])
        self._T.setTranslation(rel[:3, 3])
        self._res.clear()  # stale min_distance would prune the next BVH traversal
        return float(fn(self._T, self._I, self._req, self._res))


# --------------------------------------------------------------------------------------------
# Obstacles: the environment, the part, the robot itself
# --------------------------------------------------------------------------------------------


class _EnvironmentBoxes:
    """Shapes vs the fixed boxes of the cell (eq. 12's other objects of the workspace).

    :func:`~engine.sphere_bounds.scene_bounds` bounds every pair (bounding spheres, probes,
    eq. 14) and finishes the capsules' exactly; the box shapes' pairs below the threshold go to
    coal here.
    """

    def __init__(self, boxes: tuple[FixedBox, ...], shapes: _ShapeSet) -> None:
        self.count = E = len(boxes)
        self._shapes = shapes
        self.pose = np.ascontiguousarray(
            np.stack([np.asarray(b.pose, float) for b in boxes]) if E else np.zeros((0, 4, 4))
        )
        self.half = np.ascontiguousarray(
            np.stack([np.asarray(b.size, float) / 2.0 for b in boxes]) if E else np.zeros((0, 3))
        )
        self._inv = inverse(self.pose) if E else self.pose
        #: ``(M, E)`` pairs the kernel finishes exactly (capsule vs box).
        self.exact = np.ascontiguousarray(np.repeat(shapes.is_capsule[:, None], E, axis=1))
        self._coal = bool(E) and not bool(np.all(shapes.is_capsule))
        self._sizes = [tuple(float(x) for x in b.size) for b in boxes]
        self._static: Array | None = None

    @functools.cached_property
    def _fn(self) -> list[list[Any]]:
        """ComputeDistance functors, one per (shape, box), made with the first coal query
        (they cache the pair's dispatch)."""
        coal = _coal()
        # ComputeDistance keeps raw pointers to its geometries: the scene must own them.
        self._geoms = [coal.Box(*size) for size in self._sizes]
        return [[coal.ComputeDistance(g, eg) for eg in self._geoms] for g in self._shapes.geoms]

    def distances(self, batch: _Batch, lb: Array, query: _CoalQuery) -> tuple[Array, Array]:
        """``(N, M)`` distance of each shape to its nearest box, and ``(N, M)`` which box.

        ``lb (N, M, E)``: the kernel's values; the box shapes' pairs below the threshold are
        replaced by the cached base-frame table or by coal.
        """
        N, M, E = batch.samples, self._shapes.count, self.count
        if not (E and M):
            return np.full((N, M), math.inf), np.full((N, M), -1, dtype=np.int64)
        if self._coal:
            n, m, e = np.nonzero((lb < batch.threshold) & ~self.exact[None])
            n, m, e = self._fill_static(lb, n, m, e, query)
            if n.size:
                rel = self._inv[e] @ batch.coal_poses(n, m)
                fns, distance = self._fn, query.distance
                for i, (ni, mi, ei) in enumerate(zip(n.tolist(), m.tolist(), e.tolist())):
                    lb[ni, mi, ei] = distance(fns[mi][ei], rel[i])
        if E == 1:
            return lb[:, :, 0], np.zeros((N, M), dtype=np.int64)
        return _nearest([lb[:, :, e] for e in range(E)])

    def _fill_static(
        self, lb: Array, n: Array, m: Array, e: Array, query: _CoalQuery
    ) -> tuple[Array, Array, Array]:
        """Write the cached exact distances of base-frame shapes; return the other pairs.

        Shapes on the base frame never move against the environment: their exact distances are
        computed once and reused (a base standing on a floor box would otherwise cost one coal
        query per sample).
        """
        static = self._shapes.frame[m] == 0
        if np.any(static):
            cached = self._static_table(query)
            lb[n[static], m[static], e[static]] = cached[m[static], e[static]]
            n, m, e = n[~static], m[~static], e[~static]
        return n, m, e

    def _static_table(self, query: _CoalQuery) -> Array:
        """Exact ``(M, E)`` distances of the base-frame shapes to the boxes (computed once)."""
        if self._static is None:
            shapes = self._shapes
            table = np.full((shapes.count, self.count), math.inf)
            for mi in np.flatnonzero(shapes.frame == 0).tolist():
                for ei in range(self.count):
                    rel = self._inv[ei] @ shapes.geom_pose[mi]
                    table[mi, ei] = query.distance(self._fn[mi][ei], rel)
            self._static = table
        return self._static


class _PartObstacle:
    """Shapes vs the part (eq. 18), placed per sample; the exact step depends on the part's kind.

    The kernel bounds every pair by the part's box (bounding spheres, probes, eq. 14); for a box
    part it also finishes the capsules exactly. The pairs left below the threshold go to the
    exact step of the part's kind:

    * "box" and "convex": coal's signed distance to the box / the hull (:meth:`_exact_convex`).
    * "surface": the hull distance as a bound, then the BVH surface distance (:meth:`_exact_surface`).
    * "solid": as "surface", then the inside test (:meth:`_exact_solid`, :meth:`_inside`).

    See :class:`PartGeometry` for what each reading means.
    """

    def __init__(self, part: PartGeometry, shapes: _ShapeSet) -> None:
        self.part = part
        self._shapes = shapes
        self.half = np.asarray(part.box_half, dtype=float)
        #: ``(M,)`` shapes the kernel finishes exactly (capsules vs a box part).
        self.exact = (
            shapes.is_capsule.copy() if part.kind == "box" else np.zeros_like(shapes.is_capsule)
        )
        self._all_exact = bool(np.all(self.exact))
        exact = {
            "box": self._exact_convex,
            "convex": self._exact_convex,
            "solid": self._exact_solid,
            "surface": self._exact_surface,
        }
        self._exact = exact.get(part.kind, self._exact_surface)

    @functools.cached_property
    def _fn_hull(self) -> list[Any]:
        """ComputeDistance functors shape vs the part's hull (none without a hull), made
        with the first coal query."""
        hull = self.part.exact_hull
        if hull is None:
            return []
        return [_coal().ComputeDistance(g, hull) for g in self._shapes.geoms]

    @functools.cached_property
    def _fn_bvh(self) -> list[Any]:
        """ComputeDistance functors shape vs the part's triangles (a mesh that is not
        convex), made with the first coal query."""
        if self.part.bvh is None:
            return []
        return [_coal().ComputeDistance(g, self.part.bvh) for g in self._shapes.geoms]

    def box_poses(self, P: Array) -> Array:
        """``(N, 4, 4)`` base-frame poses of the part's box at part poses ``P (N, 4, 4)``
        (compiled: numpy's matmul on stacks of 4 x 4 costs about 90 ns a product)."""
        return compose_all(P, self.part.box_pose)[:, 0]

    def distances(
        self, batch: _Batch, out: Array, P: Array, box_w: Array, query: _CoalQuery
    ) -> Array:
        """``(N, M)`` signed distance of each shape to the part at poses ``P (N, 4, 4)``.

        ``out (N, M)``: the kernel's values (bounds; exact for the pairs it finishes), completed
        here in place by the exact step of the part's kind; ``box_w``: :meth:`box_poses`.
        """
        if self._all_exact:
            return out
        n, m = np.nonzero((out < batch.threshold) & ~self.exact)
        if n.size == 0:
            return out
        # Shapes in the coal frame of the part's geometry: the box's own frame, else part coords.
        obstacle = box_w if self.part.kind == "box" else P
        rel = inverse(obstacle[n]) @ batch.coal_poses(n, m)
        self._exact(out, n, m, rel, batch.threshold, query)
        return out

    def _exact_convex(
        self, out: Array, n: Array, m: Array, rel: Array, thr: float, query: _CoalQuery
    ) -> None:
        """A box or convex part: coal's exact signed distance to it (penetration = EPA depth)."""
        fns, distance = self._fn_hull, query.distance
        for i, (ni, mi) in enumerate(zip(n.tolist(), m.tolist())):
            out[ni, mi] = distance(fns[mi], rel[i])

    def _exact_surface(
        self, out: Array, n: Array, m: Array, rel: Array, thr: float, query: _CoalQuery
    ) -> None:
        """An open mesh: the hull bound, then the BVH's surface distance."""
        self._hull_then_surface(out, n, m, rel, thr, query)

    def _exact_solid(
        self, out: Array, n: Array, m: Array, rel: Array, thr: float, query: _CoalQuery
    ) -> None:
        """A closed non-convex mesh: as an open one, then the shapes inside read negative."""
        rows, surface = self._hull_then_surface(out, n, m, rel, thr, query)
        if rows:
            self._inside(out, n, m, rel, np.asarray(rows), surface)

    def _hull_then_surface(
        self, out: Array, n: Array, m: Array, rel: Array, thr: float, query: _CoalQuery
    ) -> tuple[list[int], Array]:
        """Hull distance first (a lower bound: the solid lies in its hull), the BVH surface
        distance where the hull does not settle it.

        Returns:
            The pairs (rows of ``n, m``) outside contact with the surface but not outside the
            hull (``d_hull <= 0 < d_surface``: inside or outside the solid, the inside test
            decides), and every pair's surface distance (NaN where the hull settled it).
        """
        inside_rows: list[int] = []
        surface = np.empty(n.size)
        distance = query.distance
        for i in range(n.size):
            if self._fn_hull:
                dh = distance(self._fn_hull[m[i]], rel[i])
                if dh >= thr:
                    out[n[i], m[i]] = dh
                    surface[i] = math.nan
                    continue
            else:
                dh = -math.inf
            ds = distance(self._fn_bvh[m[i]], rel[i])
            out[n[i], m[i]] = ds
            surface[i] = ds
            if dh <= 0.0 and ds > 0.0:
                inside_rows.append(i)
        return inside_rows, surface

    def _inside(
        self, out: Array, n: Array, m: Array, rel: Array, rows: Array, surface: Array
    ) -> None:
        """Shapes inside the solid read ``-(d_s + 2 t)`` (winding-number test, one batch).

        ``rel`` maps the shape's coal frame into part coordinates; its origin is the segment
        midpoint / box centre, a point of the shape, so one test decides the whole shape (it
        touches no triangle: ``d_s > 0``).
        """
        inside = self.part.contains(rel[rows, :3, 3])
        for r, mm, ins in zip(rows, m[rows], inside):
            if ins:
                out[n[r], mm] = -(surface[r] + 2.0 * self._shapes.thick[mm])


class _CarriedBoxes:
    """Shapes vs boxes carried by moving frames (a positioner's bodies).

    Each box is a box part (:meth:`PartGeometry.from_box` at its pose in the carrier frame)
    placed per sample by its carrier's pose, so :class:`_PartObstacle` measures it: the same
    prefilter (eq. 14, then probes, in the kernel) and the same exact step (capsules in the
    kernel, coal's signed box distance for box shapes) as the part. Unlike the environment's
    boxes there is no cached table for base-frame shapes: the carriers move.
    """

    def __init__(self, boxes: tuple[CarriedBox, ...], shapes: _ShapeSet) -> None:
        self.count = len(boxes)
        self._shapes = shapes
        self.carriers = [b.carrier for b in boxes]
        #: Carrier frames ``carrier_poses`` must hold (1 + the largest carrier index; 0 if none).
        self.needed = 1 + max(self.carriers, default=-1)
        self._boxes = [
            _PartObstacle(PartGeometry.from_box(b.size, b.pose, b.name), shapes) for b in boxes
        ]

    def box_poses(self, C: Array) -> list[Array]:
        """Each box's ``(N, 4, 4)`` base-frame poses at carrier poses ``C (N, C, 4, 4)``."""
        return [box.box_poses(C[:, c]) for box, c in zip(self._boxes, self.carriers)]

    @property
    def halves(self) -> list[Array]:
        """Each box's ``(3,)`` half extents."""
        return [box.half for box in self._boxes]

    @property
    def exact(self) -> list[Array]:
        """Each box's ``(M,)`` shapes the kernel finishes exactly."""
        return [box.exact for box in self._boxes]

    def distances(
        self, batch: _Batch, out: Array, C: Array, box_w: list[Array], query: _CoalQuery
    ) -> tuple[Array, Array]:
        """``(N, M)`` distance of each shape to its nearest carried box, and which box.

        Args:
            batch: the placed shapes.
            out: ``(B, N, M)`` the kernel's values per box (completed in place).
            C: ``(N, C, 4, 4)`` carrier poses in the base frame per sample.
            box_w: :meth:`box_poses`.
            query: the scene's coal query.
        """
        N, M = batch.samples, self._shapes.count
        if not (self.count and M):
            return np.full((N, M), math.inf), np.full((N, M), -1, dtype=np.int64)
        for i, (box, c) in enumerate(zip(self._boxes, self.carriers)):
            box.distances(batch, out[i], C[:, c], box_w[i], query)
        return _nearest(list(out))


class _SelfPairs:
    """The robot against itself (eq. 19): every pair bounded by the kernel's bounding spheres;
    below the threshold capsule-capsule pairs in closed form (in the kernel), the rest by its
    probe spheres and finished by coal."""

    def __init__(self, pairs: Array, shapes: _ShapeSet) -> None:
        self.count = pairs.shape[0]
        both = (
            shapes.is_capsule[pairs[:, 0]] & shapes.is_capsule[pairs[:, 1]]
            if pairs.size
            else np.zeros(0, bool)
        )
        #: ``(P,)`` shape indices of each pair and whether both are capsules (kernel inputs).
        self.a = np.ascontiguousarray(pairs[:, 0], dtype=np.int64)
        self.b = np.ascontiguousarray(pairs[:, 1], dtype=np.int64)
        self.cc = np.ascontiguousarray(both)
        self._co = np.nonzero(~both)[0]
        self._shapes = shapes

    @functools.cached_property
    def _fn_of(self) -> list[Any]:
        """ComputeDistance functor of each pair (None for capsule-capsule pairs), made with the
        first coal query."""
        coal, geoms = _coal(), self._shapes.geoms
        fn_of: list[Any] = [None] * self.count
        for j in self._co.tolist():
            fn_of[j] = coal.ComputeDistance(geoms[int(self.a[j])], geoms[int(self.b[j])])
        return fn_of

    def distances(self, batch: _Batch, out: Array, query: _CoalQuery) -> Array:
        """``(N, P)`` signed distance between the two shapes of each pair; ``out`` holds the
        kernel's values (the pairs with a box below the threshold are finished here by coal)."""
        if self._co.size == 0:
            return out
        n, j = np.nonzero((out < batch.threshold) & ~self.cc)
        if n.size:
            a, b = self.a[j], self.b[j]
            rel = inverse(batch.coal_poses(n, b)) @ batch.coal_poses(n, a)
            fns, distance = self._fn_of, query.distance
            for i, (ni, ji) in enumerate(zip(n.tolist(), j.tolist())):
                out[ni, ji] = distance(fns[ji], rel[i])
        return out


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------


def _nearest(values: list[Array]) -> tuple[Array, Array]:
    """The smallest of a few ``(N, M)`` arrays, element by element, and the index of the first
    that holds it: ``np.min`` and ``np.argmin`` over the stack's first axis, as one
    comparison pass per array (numpy's reductions over a short axis cost about 20 ns an
    element, ten times these passes). A NaN sample (NaN frames) is NaN in every array."""
    best = values[0].copy()
    which = np.zeros(best.shape, dtype=np.int64)
    for k, v in enumerate(values[1:], start=1):
        closer = v < best
        np.copyto(best, v, where=closer)
        np.copyto(which, k, where=closer)
    return best, which


def _checked_pairs(self_pairs: Array | Sequence[Sequence[int]], M: int) -> Array:
    """``(P, 2)`` int64 self pairs; each must index two different shapes among ``0..M-1``."""
    pairs = np.asarray(self_pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= M or np.any(pairs[:, 0] == pairs[:, 1])):
        raise ValueError(f"self_pairs must index two different shapes among 0..{M - 1}")
    return pairs


def _checked_frames(frames: Array) -> Array:
    """``(N, F, 4, 4)`` float frames, C-contiguous and writeable; one sample ``(F, 4, 4)`` gets
    its batch axis."""
    F = np.asarray(frames, dtype=float)
    if F.ndim == 3:
        F = F[None]
    if F.ndim != 4 or F.shape[-2:] != (4, 4):
        raise ValueError(f"frames must be (N, F, 4, 4), got {F.shape}")
    # One layout for the kernel (a read-only or strided array would be another specialisation).
    return F if F.flags.c_contiguous and F.flags.writeable else np.array(F, order="C")


def _checked_part_poses(part_poses: Array | None, N: int, name: str) -> Array:
    """``(N, 4, 4)`` part poses; one pose ``(4, 4)`` is broadcast to every sample."""
    if part_poses is None:
        raise ValueError(f"scene has part '{name}': part_poses is required")
    P = np.asarray(part_poses, dtype=float)
    P = np.broadcast_to(P, (N, 4, 4)) if P.shape == (4, 4) else P
    if P.shape != (N, 4, 4):
        raise ValueError(f"part_poses must be (N, 4, 4) with N = {N}, got {P.shape}")
    return P


def _checked_carrier_poses(carrier_poses: Array | None, N: int, needed: int) -> Array:
    """``(N, C, 4, 4)`` carrier poses, ``C >= needed``; ``(C, 4, 4)`` is broadcast to every
    sample."""
    if carrier_poses is None:
        raise ValueError("scene has carried boxes: carrier_poses is required")
    C = np.asarray(carrier_poses, dtype=float)
    C = np.broadcast_to(C, (N,) + C.shape) if C.ndim == 3 else C
    if C.ndim != 4 or C.shape[0] != N or C.shape[2:] != (4, 4) or C.shape[1] < needed:
        raise ValueError(
            f"carrier_poses must be (N, C, 4, 4) with N = {N}, C >= {needed}, got {C.shape}"
        )
    return C


def _sample_rows(poses: Array | None, rows: Array, one_sample_ndim: int) -> Array | None:
    """The ``rows`` of per-sample poses; a pose shared by every sample (``one_sample_ndim``
    axes) or None as it is."""
    if poses is None:
        return None
    poses = np.asarray(poses, dtype=float)
    return poses if poses.ndim == one_sample_ndim else poses[rows]


class CollisionScene:
    """Robot shapes, part and environment, ready for batched distance queries (eq. 18-19).

    Geometry (coal objects, probe spheres, per-pair distance functors) is built once here; each
    :meth:`distances` call only moves it. One small type per kind of obstacle does the work: the
    environment boxes, the part (by its kind), the robot's own pairs, the carried boxes; each
    screens its pairs with the bounding and probe spheres first (eq. 13-14) and queries the rest
    exactly.

    Args:
        moving: the robot's shapes, tool shapes included.
        self_pairs: ``(P, 2)`` indices into ``moving`` checked against each other (non-adjacent
            links, links vs tool).
        part: the part, or None.
        environment: fixed boxes in the robot base frame.
        carried: boxes fixed in moving carrier frames (a positioner's bodies), placed per
            sample by the ``carrier_poses`` of :meth:`distances`.
        cutoff: distances are reported as ``min(d, cutoff)``: a value equal to ``cutoff`` means
            "at least cutoff". Pairs whose lower bound reaches it skip the exact query even when
            ``exact_below`` is None. ``inf`` (default) keeps every distance.

    Raises:
        ValueError: a self pair indexes no shape or pairs a shape with itself.
    """

    def __init__(
        self,
        moving: Sequence[MovingShape],
        self_pairs: Array | Sequence[Sequence[int]] = (),
        part: PartGeometry | None = None,
        environment: Sequence[FixedBox] = (),
        cutoff: float = math.inf,
        carried: Sequence[CarriedBox] = (),
    ) -> None:
        self.moving = tuple(moving)
        self.part = part
        self.environment = tuple(environment)
        self.carried = tuple(carried)
        self.cutoff = float(cutoff)
        self.self_pairs = _checked_pairs(self_pairs, len(self.moving))
        self._shapes = _ShapeSet(self.moving)
        self._query = _CoalQuery()
        self._env = _EnvironmentBoxes(self.environment, self._shapes)
        self._self = _SelfPairs(self.self_pairs, self._shapes)
        self._part = None if part is None else _PartObstacle(part, self._shapes)
        self._carried = _CarriedBoxes(self.carried, self._shapes)
        self._environment_names = tuple(b.name for b in self.environment)
        self._carried_names = tuple(b.name for b in self.carried)
        M = self._shapes.count
        # Columns of the per-sample minimum: part, environment, self pairs, carried (if any).
        self._columns = 2 * M + self._self.count + (M if self.carried else 0)

    def distances(
        self,
        frames: Array,
        part_poses: Array | None = None,
        exact_below: float | None = None,
        carrier_poses: Array | None = None,
    ) -> ClearanceTable:
        """Signed minimum distances for every sample (eq. 12, 18, 19).

        Args:
            frames: ``(N, F, 4, 4)`` robot frames from :meth:`SerialChain.frames` (tool0 last),
                in the robot base frame; ``(F, 4, 4)`` is one sample.
            part_poses: ``(N, 4, 4)`` or ``(4, 4)`` part pose in the base frame per sample (the
                placement, eq. 2); required when the scene has a part.
            exact_below: the caller's safe distance plus a margin: pairs whose cheap lower bound
                (probe spheres, eq. 13-14; hull distance for non-convex meshes) is at or above it
                report that bound instead of the exact distance. The safe-distance penalty
                (eq. 21) is zero for them either way. None: every pair exact (up to ``cutoff``).
            carrier_poses: ``(N, C, 4, 4)`` or ``(C, 4, 4)`` pose of each carrier frame in the
                base frame per sample (a positioner's base, link 1, link 2); required when the
                scene has carried boxes, whose pose at sample ``i`` is
                ``carrier_poses[i, box.carrier] @ box.pose``.

        Returns:
            The :class:`ClearanceTable`.

        Raises:
            ValueError: frames of the wrong shape, a shape's frame index out of range, a part
                without poses, or carried boxes without (enough) carrier poses.
        """
        return self._table(*self._distance_columns(frames, part_poses, exact_below, carrier_poses))

    def distance_columns(
        self,
        frames: Array,
        part_poses: Array | None = None,
        exact_below: float | None = None,
        carrier_poses: Array | None = None,
    ) -> tuple[list[Array], float]:
        """The table's distances as they come, before :meth:`distances` caps them at
        ``cutoff``: its four groups of columns ``(N, k)`` in its order (part, environment, self
        pairs, carried; the last without columns where the scene carries no box), and the cap
        (inf: none). For a caller that only sums or takes the minimum of them (the clearance
        penalty), without the table's names, indices and per-sample minimum. Arguments and
        errors as :meth:`distances`."""
        part, env, _, selfd, (car, _), _ = self._distance_columns(
            frames, part_poses, exact_below, carrier_poses
        )
        if not self._carried.count:
            car = np.empty((car.shape[0], 0))
        return [part, env, selfd, car], self.cutoff

    def _distance_columns(
        self,
        frames: Array,
        part_poses: Array | None,
        exact_below: float | None,
        carrier_poses: Array | None,
    ) -> tuple[Array, Array, Array, Array, tuple[Array, Array], float]:
        """:meth:`_table`'s arguments: the part, environment (with the nearest box's index),
        self and carried distances, uncapped, and the threshold."""
        F = _checked_frames(frames)
        N, M = F.shape[0], self._shapes.count
        thr = min(math.inf if exact_below is None else float(exact_below), self.cutoff)
        batch = self._shapes.place(F, thr)
        P, C, placed, boxes = self._placed_boxes(N, M, part_poses, carrier_poses)
        env_out, box_out, self_out = self._bounds(batch, boxes, thr)
        env, env_idx = self._env.distances(batch, env_out, self._query)
        part = np.full((N, M), math.inf)
        if P is not None and self._part is not None:
            part = self._part.distances(batch, box_out[0], P, placed[0], self._query)
        selfd = self._self.distances(batch, self_out, self._query)
        if C is not None:
            first = 0 if P is None else 1
            carried = self._carried.distances(
                batch, box_out[first:], C, placed[first:], self._query
            )
        else:
            carried = self._no_carried(N, M)
        return part, env, env_idx, selfd, carried, thr

    def _placed_boxes(
        self, N: int, M: int, part_poses: Array | None, carrier_poses: Array | None
    ) -> tuple[Array | None, Array | None, list[Array], tuple[Array, Array, Array]]:
        """The boxes placed per sample: the part's box (any part kind: the prefilter's box),
        then the carried boxes. Returns the part poses ``P`` and carrier poses ``C`` (None
        where the scene has no part / no carried box), each box's poses ``(N, 4, 4)``, and
        the kernel's stacks: poses ``(N, B, 4, 4)``, half sizes ``(B, 3)``, exact flags."""
        P = C = None
        placed: list[Array] = []
        halves: list[Array] = []
        exact: list[Array] = []
        if self._part is not None and M:
            P = _checked_part_poses(part_poses, N, self._part.part.name)
            placed.append(self._part.box_poses(P))
            halves.append(self._part.half)
            exact.append(self._part.exact)
        if self._carried.count:
            C = _checked_carrier_poses(carrier_poses, N, self._carried.needed)
            placed += self._carried.box_poses(C)
            halves += self._carried.halves
            exact += self._carried.exact
        if not placed:
            return P, C, placed, _NO_BOXES
        if len(placed) == 1:
            stacks = (placed[0][:, None], halves[0][None], np.ascontiguousarray(exact[0][:, None]))
        else:
            stacks = (
                np.stack(placed, axis=1),
                np.stack(halves),
                np.ascontiguousarray(np.stack(exact, axis=1)),
            )
        return P, C, placed, stacks

    def _bounds(
        self, batch: _Batch, boxes: tuple[Array, Array, Array], thr: float
    ) -> tuple[Array, Array, Array]:
        """:func:`engine.sphere_bounds.scene_bounds` on the placed shapes: per sample the
        bound or exact distance of every (shape, environment box), (box, shape) and self pair:
        ``(N, M, E)``, ``(B, N, M)``, ``(N, pairs)``."""
        box_pose, box_half, box_exact = boxes
        N, M = batch.samples, self._shapes.count
        env_out = np.empty((N, M, self._env.count))
        box_out = np.empty((box_half.shape[0], N, M))
        self_out = np.empty((N, self._self.count))
        shapes = self._shapes
        scene_bounds(
            batch.frames,
            shapes.frame,
            shapes.axis,
            shapes.ks,
            shapes.probe_r,
            shapes.bs_r,
            shapes.radius,
            shapes.seg_len2,
            self._env.pose,
            self._env.half,
            self._env.exact,
            box_pose,
            box_half,
            box_exact,
            self._self.a,
            self._self.b,
            self._self.cc,
            thr,
            env_out,
            box_out,
            self_out,
        )
        return env_out, box_out, self_out

    def _no_carried(self, N: int, M: int) -> tuple[Array, Array]:
        """The carried columns of a scene without carried boxes: ``cutoff`` (as :meth:`_table`
        would cap inf) and -1."""
        # empty + fill: half the fixed cost of np.full, on every call of every scene.
        car, idx = np.empty((N, M)), np.empty((N, M), dtype=np.int64)
        car.fill(self.cutoff)
        idx.fill(-1)
        return car, idx

    def _table(
        self,
        part: Array,
        env: Array,
        env_idx: Array,
        selfd: Array,
        carried: tuple[Array, Array],
        thr: float,
    ) -> ClearanceTable:
        """The distances capped at ``cutoff``, their per-sample minimum, the names."""
        car, car_idx = carried
        # Without carried boxes their column holds inf (or cutoff): no minimum needs it.
        columns = [part, env, selfd] + ([car] if self._carried.count else [])
        if math.isfinite(self.cutoff):
            for d in columns:
                np.minimum(d, self.cutoff, out=d)
        minimum = (
            np.min(np.concatenate(columns, axis=1), axis=1)
            if self._columns
            else np.full(part.shape[0], math.inf)
        )
        return ClearanceTable(
            shape_names=self._shapes.names,
            tool_mask=self._shapes.tool.copy(),
            part_name=self.part.name if self.part is not None else "",
            environment_names=self._environment_names,
            carried_names=self._carried_names,
            self_pairs=self.self_pairs,
            part=part,
            environment=env,
            environment_index=env_idx,
            self_distance=selfd,
            carried=car,
            carried_index=car_idx,
            minimum=minimum,
            threshold=thr,
        )

    def nearest(
        self,
        frames: Array,
        part_poses: Array | None = None,
        exact_below: float = 0.05,
        carrier_poses: Array | None = None,
    ) -> ClearanceTable:
        """Distances whose per-sample minimum, and the pair that attains it, are exact everywhere.

        A first pass prunes with the bounds of :meth:`distances` at ``exact_below``: where a
        sample's minimum lies below it, that minimum is exact (every pair left as a bound is
        farther). The samples where every pair is at least ``exact_below`` away are computed
        again with every pair exact. Same table as :meth:`distances` with ``exact_below``
        (pruned pairs read as bounds), at a fraction of the cost of ``exact_below=None`` when
        the robot works close to the part, as a welding torch does.
        """
        F = np.asarray(frames, dtype=float)
        F = F[None] if F.ndim == 3 else F
        table = self.distances(F, part_poses, exact_below, carrier_poses)
        rows = np.flatnonzero(table.minimum >= table.threshold)
        if rows.size == 0:
            return table
        P = _sample_rows(part_poses, rows, 2)
        C = _sample_rows(carrier_poses, rows, 3)
        again = self.distances(F[rows], P, None, C)
        for name in (
            "part",
            "environment",
            "environment_index",
            "self_distance",
            "carried",
            "carried_index",
            "minimum",
        ):
            getattr(table, name)[rows] = getattr(again, name)
        return table
