"""The replay page of a solved job: the cell in 3D, the robot following the certified path.

Rendered from the job and its stored result, never by solving again. The scene is the geometry
the engine checked, in the robot base frame (metres):

* the robot as its collision capsules (catalog arms and URDF arms alike: a URDF in a job carries
  no mesh files the page could show), each link moving with its frame;
* the tool's collision shapes on the flange, cut clear of the exempt tip as the engine cuts
  them, and the TCP as a small triad;
* the part (its box, or its mesh, decimated above ``max_part_triangles``) at the optimal
  placement, carrying the path: a polyline, the path frames as triads, and one dot per
  certified sample, coloured where the clearance is below ``clearance_factor`` times the safe
  distance or |det J| is within ``singular_band`` of its smallest value on the path;
* the start placement of sec. 7.2 (where the chosen branch's search began) as a faint ghost;
* the environment boxes;
* a positioner's bodies (issue 14: pedestal, tilt housing, faceplate), each under the node of
  the frame that carries it.

The animation follows the certified trajectory (every fine sample, thinned to at most
``max_keyframes``) at a nominal tool speed, with a short hold at each end; it is a meshcat
``Animation``, played by the viewer's own controls (play, pause, reset, time scrubber, speed).
A subdivided result plays its pieces one after the other, the part jumping to each piece's
own placement. With a positioner the placement is the pose of its base, and the positioner's
carrier frames (base, link 1..n) and the part node follow its certified angles with the robot,
on the same keys: the part (and the path, triads and dots it carries) at
``placement @ faceplate(theta) @ fixture`` (eq. 29). Samples whose approach axis is further from
gravity than the down-hand tolerance get a halo.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import umsgpack
from numpy.typing import NDArray

from engine.boundary.job import resolve_positioner, resolve_robot, tool_shapes
from engine.coordination import Coordination
from engine.export.meshcat_page import MeshcatPage
from engine.export.meshcat_scene import (
    Animation,
    AnimationClip,
    AnimationTrack,
    SetAnimation,
    SetObject,
    SetProperty,
    SetTransform,
)
from engine.export.meshcat_scene import ScenePath as Path
from engine.export.meshcat_scene import geometry as g
from engine.mesh import TriangleMesh, decode_base64, load_mesh
from engine.path import path_poses
from engine.positioners.model import PositionerModel
from engine.robots.model import LinkShape, RobotModel
from engine.transforms import Array, Index, matrix_to_quat_wxyz
from schemas.job import Job
from schemas.result import Certificate, PlacementOut, Result, TrajectorySample

#: Version of the page this module writes; a cache of rendered pages keys on it.
REPLAY_VERSION = "2"  # 2: the positioner

#: Colours (0xRRGGBB) of the scene and of the path's marks; the legend shows the marks.
ROBOT_COLOURS = (0xC9CED6, 0xAEB5BF)  # alternate links, so joints can be told apart
TOOL_COLOUR = 0x4A5361
PART_COLOUR = 0x4F86C6
ENVIRONMENT_COLOUR = 0x8C959F
PATH_COLOUR = 0x1D2430
MARK_OK = 0x2DA44E
MARK_CLOSE = 0xFB8500
MARK_SINGULAR = 0x8250DF
MARK_BOTH = 0xCF222E
MARK_DOWN_HAND = 0x00B8D9  # halo: approach axis beyond the down-hand tolerance
#: A positioner's bodies, one colour each in order (pedestal, tilt housing, faceplate, ...).
POSITIONER_COLOURS = (0x5B6472, 0xE0A526, 0xB45F06, 0x7A5195, 0x2A9D8F)

#: msgpack extension code of a Float32Array in meshcat's viewer (``meshcat.geometry.threejs_type``).
FLOAT32_EXT = 0x17

#: The three axes of a triad: x red, y green, z blue.
_AXIS_COLOURS = ((0.9, 0.1, 0.1), (0.1, 0.7, 0.1), (0.1, 0.3, 0.95))

MeshResolver = Callable[[str], TriangleMesh]


@dataclass(frozen=True)
class ReplayOptions:
    """How the page is drawn; every knob with its default.

    Attributes:
        max_part_triangles: a part mesh with more triangles is decimated to this many by vertex
            clustering, and the page says so (about 24 bytes of page per triangle: 100,000
            keep the page under 3.5 MB).
        max_ghost_triangles: the faint start-placement ghost is drawn with at most this many.
        max_keyframes: the trajectory is thinned evenly to at most this many animation keys.
        tool_speed_m_s: nominal TCP speed of the animation (a rotation of 1 rad counts as
            ``rotation_m_per_rad`` of travel).
        rotation_m_per_rad: travel equivalent of tool rotation, for the timing.
        min_duration_s, max_duration_s: the animation's length is clamped to this range.
        hold_s: pause at the start and the end of each piece.
        max_triads: at most this many path frames get a triad (evenly chosen, ends kept).
        clearance_factor: a sample is marked "close" below this times the safe distance.
        singular_band: a sample is marked "near singular" where |det J| <= (1 + band) min |det J|.
    """

    max_part_triangles: int = 100_000
    max_ghost_triangles: int = 5_000
    max_keyframes: int = 600
    tool_speed_m_s: float = 0.1
    rotation_m_per_rad: float = 0.05
    min_duration_s: float = 4.0
    max_duration_s: float = 40.0
    hold_s: float = 0.5
    max_triads: int = 200
    clearance_factor: float = 2.0
    singular_band: float = 0.10


@dataclass(frozen=True)
class Replay:
    """A rendered replay page and what went into it.

    Attributes:
        html: the page, self-contained.
        part_triangles: triangles of the part as given (12 for a box).
        shown_triangles: triangles drawn (fewer when decimated).
        keyframes: animation keys.
        duration_s: animation length, seconds.
        marked_close, marked_singular: samples marked on the path, by reason.
        marked_down_hand: samples whose approach axis is beyond the down-hand tolerance (0
            without a positioner or without down-hand welding).
    """

    html: str
    part_triangles: int
    shown_triangles: int
    keyframes: int
    duration_s: float
    marked_close: int
    marked_singular: int
    marked_down_hand: int = 0


class _MarkMaterial(g.PointsMaterial):
    """meshcat's points material, drawn over everything: a seam under the part stays visible."""

    def lower(self, object_data: object) -> dict[str, object]:
        data = dict(super().lower(object_data))
        data.update(depthTest=False, transparent=True)
        return data


@dataclass(frozen=True)
class _Piece:
    """One placement and the stretch of path it carries (the whole path, or one subpath)."""

    label: str
    placement: Array  # (4, 4)
    start: Array | None  # (4, 4) or None
    segment: Index  # (S,)
    r: Array  # (S,)
    q: Array  # (S, n)
    det_j: Array  # (S,)
    clearance: Array | None  # (S,) or None
    theta: Array | None = None  # (S, m) the positioner's angles, or None without one
    deviation: Array | None = None  # (S,) the approach axis' angle to gravity, or None
    frames: tuple[int, int] = (0, 0)  # first and last path frame of the piece


@dataclass(frozen=True)
class _Positioner:
    """The job's positioner as the page draws it: its model and how its angles were chosen
    (the engine's own :class:`~engine.coordination.Coordination`), and what the result says."""

    coordination: Coordination
    name: str
    branch: int | None

    @property
    def model(self) -> PositionerModel:
        return self.coordination.positioner

    @property
    def tolerance(self) -> float | None:
        """The down-hand tolerance (rad); None when the angles are the user's."""
        c = self.coordination
        return c.tolerance if c.down_hand else None

    def part(self, base: Array, theta: Array) -> Array:
        """``(..., 4, 4)`` the part on bases ``base`` at angles ``theta (..., m)`` (eq. 29)."""
        return base @ self.model.faceplate(theta) @ self.coordination.fixture

    def start_part(self, piece: _Piece, start: Array) -> Array:
        """Where the part stood when the piece's search began: the start base at the angles
        the initial location assumes mid-path (``Coordination.start_angles``)."""
        first, last = piece.frames
        theta = self.coordination.at_frames(np.arange(first, last + 1)).start_angles()
        return self.part(start, theta)


ROOT = Path(("meshcat", "cellplace"))


def _path(*names: str) -> Path:
    """``/meshcat/cellplace/<names...>``; names are made safe for meshcat's '/' paths."""
    p = ROOT
    for name in names:
        p = p.append(name.replace("/", "_").strip() or "_")
    return p


def render_replay(
    job: Job,
    result: Result,
    mesh_resolver: MeshResolver | None = None,
    options: ReplayOptions | None = None,
    title: str | None = None,
) -> Replay:
    """The replay page of ``job`` solved as ``result`` (see the module docstring).

    Args:
        job: the job as solved (validated).
        result: its result.
        mesh_resolver: turns ``part.mesh_id`` into the mesh (the service's store); None when
            the part is a box or an inline mesh.
        options: drawing options; defaults when None.
        title: the page's heading; the job's name or "cellplace replay" when None.

    Raises:
        engine.errors.InvalidJob: the job's robot or mesh cannot be loaded (as when solving).
    """
    options = options or ReplayOptions()
    robot = resolve_robot(job)
    positioner = _positioner(job, result)
    tcp = job.tool.tcp.matrix()
    frames = np.stack([f.matrix() for f in job.path.frames])
    pieces = _pieces(result, len(frames))
    page = MeshcatPage()
    notes: list[str] = []

    _add_environment(page, job)
    carriers = [] if positioner is None else _add_positioner(page, positioner)
    carried = _add_robot(page, job, robot, tcp)
    shown, part_triangles = _shown_part(job, mesh_resolver, options, notes)
    _add_part(page, _path("part"), job, shown, ghost=False)
    marks = _add_path(page, job, frames, pieces, options, positioner)
    if any(p.start is not None for p in pieces):
        ghost = None if shown is None else shown.decimated(options.max_ghost_triangles)
        _add_part(page, _path("start"), job, ghost, ghost=True)
        _add_path_line(page, _path("start", "path"), frames, ghost=True)

    duration, keys = 0.0, 0
    if pieces:
        duration, keys = _add_animation(
            page, robot, carried, frames, pieces, options, positioner, carriers
        )
    else:
        _show_without_placement(page, robot, carried, positioner is not None)
        notes.append("No placement to show: no branch could start (see the diagnosis).")
    _add_camera(
        page,
        _part_at(pieces[0], positioner, 0) if pieces else None,
        frames,
        None if positioner is None or not pieces else _cell_points(robot, pieces[0], positioner),
    )

    heading = title or result.job_name or "cellplace replay"
    panel = _panel(heading, job, result, robot, marks, notes, options, positioner, pieces)
    meta = {"generator": f"cellplace replay {REPLAY_VERSION}", "robot": robot.id}
    if positioner is not None:
        meta["positioner"] = positioner.model.id
    text = page.html(f"{heading} - cellplace replay", panel, meta=meta)
    return Replay(
        html=text,
        part_triangles=part_triangles,
        shown_triangles=shown.triangle_count if shown is not None else 12,
        keyframes=keys,
        duration_s=duration,
        marked_close=marks[0],
        marked_singular=marks[1],
        marked_down_hand=marks[2],
    )


def _cell_points(robot: RobotModel, piece: _Piece, positioner: _Positioner) -> Array:
    """``(N, 3)`` the arm's frame origins and the positioner's at the piece's first sample."""
    table = piece.placement @ positioner.model.frames(_angles(piece)[0])
    return np.vstack([robot.chain.frames(piece.q[0])[:, :3, 3], table[:, :3, 3]])


def _shown_part(
    job: Job, resolver: MeshResolver | None, options: ReplayOptions, notes: list[str]
) -> tuple[TriangleMesh | None, int]:
    """The part's mesh as drawn (decimated above the bound, with a note) and its triangles as
    given; None for a box part."""
    part_mesh, part_triangles = _part_mesh(job, resolver)
    if part_mesh is None or part_mesh.triangle_count <= options.max_part_triangles:
        return part_mesh, part_triangles
    shown = part_mesh.decimated(options.max_part_triangles)
    notes.append(
        f"The part mesh has {part_mesh.triangle_count:,} triangles; it is drawn decimated "
        f"to {shown.triangle_count:,} (vertex clustering, bound "
        f"{options.max_part_triangles:,}). The solve used the full mesh."
    )
    return shown, part_triangles


def _show_without_placement(
    page: MeshcatPage, robot: RobotModel, carried: set[int], positioner: bool
) -> None:
    """No placement: the robot at home (zero clipped to its limits), no part, no positioner."""
    home = np.clip(np.zeros(robot.n_joints), robot.lower, robot.upper)
    for i, T in enumerate(robot.chain.frames(home)):
        if i in carried:
            page.add(SetTransform(T, _path("robot", f"frame{i}")))
    page.add(SetProperty("visible", False, _path("part")))
    if positioner:  # its base pose is the placement there is none of
        page.add(SetProperty("visible", False, _path("positioner")))


# ------------------------------------------------------------------------------ the pieces


def _samples(trajectory: Sequence[TrajectorySample]) -> dict[str, Array | None]:
    clear = [s.min_distance for s in trajectory]
    theta = [s.positioner_q for s in trajectory]
    deviation = [s.down_hand_deviation for s in trajectory]
    return {
        "segment": np.array([s.segment for s in trajectory], dtype=np.int64),
        "r": np.array([s.r for s in trajectory], dtype=float),
        "q": np.array([s.q for s in trajectory], dtype=float),
        "det_j": np.abs(np.array([s.det_j for s in trajectory], dtype=float)),
        "clearance": None if any(c is None for c in clear) else np.array(clear, dtype=float),
        "theta": None if any(t is None for t in theta) else np.array(theta, dtype=float),
        "deviation": None
        if any(d is None for d in deviation)
        else np.array(deviation, dtype=float),
    }


def _branch_start(result: Result) -> Array | None:
    if result.branch is None:
        return None
    for b in result.branches:
        if b.index == result.branch.index and b.start is not None:
            return b.start.transform()
    return None


def _pieces(result: Result, n_frames: int) -> list[_Piece]:
    """The whole path at ``placement``, or the subpaths each at its own (status 'subdivided')."""
    out: list[_Piece] = []
    if result.status == "subdivided":
        for s in result.subpaths:
            if s.placement is None or not s.trajectory:
                continue
            start = None if s.start is None else s.start.transform()
            out.append(
                _Piece(
                    label=f"frames {s.first_frame}-{s.last_frame}",
                    placement=np.asarray(s.placement.matrix, dtype=float),
                    start=start,
                    frames=(s.first_frame, s.last_frame),
                    **_samples(s.trajectory),  # type: ignore[arg-type]
                )
            )
        return out
    if result.placement is None or not result.trajectory:
        return out
    out.append(
        _Piece(
            label="whole path",
            placement=np.asarray(result.placement.matrix, dtype=float),
            start=_branch_start(result),
            frames=(0, n_frames - 1),
            **_samples(result.trajectory),  # type: ignore[arg-type]
        )
    )
    return out


# ------------------------------------------------------------------------------ geometry


def _rotation_y_to(d: Array) -> Array:
    """A rotation taking the y axis (meshcat's cylinder axis) to the unit vector ``d``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = a - (a @ d) * d
    x /= np.linalg.norm(x)
    R = np.eye(4)
    R[:3, 0], R[:3, 1], R[:3, 2] = x, d, np.cross(x, d)
    return R


def _translation(p: Array) -> Array:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _add_capsule(
    page: MeshcatPage,
    path: Path,
    p0: Array,
    p1: Array,
    radius: float,
    colour: int,
    opacity: float = 1.0,
) -> None:
    """A capsule (segment ``p0 -> p1`` grown by ``radius``): a cylinder and two spheres."""
    if opacity < 1.0:
        material = g.MeshLambertMaterial(
            color=colour, opacity=opacity, transparent=True, depthWrite=False
        )
    else:
        material = g.MeshLambertMaterial(color=colour)
    axis = np.asarray(p1, float) - np.asarray(p0, float)
    length = float(np.linalg.norm(axis))
    ends = [p0] if length < 1e-9 else [p0, p1]
    for k, p in enumerate(ends):
        page.add(SetObject(g.Sphere(radius), material, path.append(f"end{k}")))
        page.add(SetTransform(_translation(np.asarray(p, float)), path.append(f"end{k}")))
    if length >= 1e-9:
        T = _rotation_y_to(axis / length)
        T[:3, 3] = (np.asarray(p0, float) + np.asarray(p1, float)) / 2.0
        page.add(SetObject(g.Cylinder(length, radius), material, path.append("body")))
        page.add(SetTransform(T, path.append("body")))


def _triads(poses: Array, scale: float, on_top: bool = False) -> g.LineSegments:
    """One line-segment object drawing a triad (x red, y green, z blue) at each pose."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    origins = poses[:, :3, 3]
    points, colours = [], []
    for axis in range(3):
        tips = origins + scale * poses[:, :3, axis]
        points.append(np.stack([origins, tips], axis=1))
        colours.append(np.broadcast_to(_AXIS_COLOURS[axis], (len(poses), 2, 3)))
    position = np.concatenate(points, axis=0).reshape(-1, 3).T.astype(np.float32)
    colour = np.concatenate(colours, axis=0).reshape(-1, 3).T.astype(np.float32)
    material = g.LineBasicMaterial(vertexColors=True, depthTest=not on_top, transparent=on_top)
    return g.LineSegments(g.PointsGeometry(position, colour), material)


def _add_environment(page: MeshcatPage, job: Job) -> None:
    for i, box in enumerate(job.environment.boxes):
        path = _path("environment", box.name or f"box{i}")
        material = g.MeshLambertMaterial(color=ENVIRONMENT_COLOUR, opacity=0.45, transparent=True)
        page.add(SetObject(g.Box(list(box.size)), material, path))
        page.add(SetTransform(box.pose.matrix(), path))


def _positioner(job: Job, result: Result) -> _Positioner | None:
    """The job's positioner, its angles' rule as the engine builds it, and the result's name and
    branch for it; None without one."""
    model = resolve_positioner(job)
    spec = job.positioner
    if model is None or spec is None:
        return None
    per_frame = None
    if not spec.down_hand.enabled and spec.angles is not None:  # the user's angles
        a = spec.angles
        rows = [a.values_deg or []] * len(job.path.frames) if a.mode == "fixed" else a.per_frame_deg
        per_frame = np.deg2rad(np.asarray(rows, dtype=float))
    gravity = np.asarray(spec.gravity, dtype=float)
    coordination = Coordination(
        positioner=model,
        fixture=spec.fixture.matrix(),
        gravity=gravity / np.linalg.norm(gravity),
        down_hand=spec.down_hand.enabled,
        tolerance=math.radians(spec.down_hand.tolerance_deg),
        per_frame=per_frame,
    )
    out = result.positioner
    return _Positioner(
        coordination=coordination,
        name=out.name if out is not None else model.name,
        branch=out.branch if out is not None else None,
    )


def _box_label(name: str, i: int) -> str:
    """A positioner body's name in the scene tree and the legend ("positioner:base" -> "base")."""
    return name.removeprefix("positioner:") or f"box{i}"


def _add_positioner(page: MeshcatPage, positioner: _Positioner) -> list[int]:
    """The positioner's bodies, each under the node of its carrier frame (``positioner/frame<c>``,
    which the animation moves). Returns the carrier frames that carry a body."""
    carriers: set[int] = set()
    for i, box in enumerate(positioner.model.boxes):
        path = _path("positioner", f"frame{box.carrier}", _box_label(box.name, i))
        colour = POSITIONER_COLOURS[i % len(POSITIONER_COLOURS)]
        page.add(
            SetObject(
                g.Box([float(v) for v in box.size]), g.MeshLambertMaterial(color=colour), path
            )
        )
        page.add(SetTransform(np.asarray(box.pose, dtype=float), path))
        carriers.add(box.carrier)
    return sorted(carriers)


def _add_robot(page: MeshcatPage, job: Job, robot: RobotModel, tcp: Array) -> set[int]:
    """The robot's capsules and the tool's shapes, each under the node of its frame.

    Returns the frame indices that carry geometry (the nodes the animation moves).
    """
    carried: set[int] = set()
    # A URDF arm: its own primitives, solid, and the capsules the checks use around them, faint.
    capsule_opacity = 0.22 if robot.shapes else 1.0
    for j, shape in enumerate(robot.shapes):
        _add_link_shape(
            page, _path("robot", f"frame{shape.frame}", f"shape{j}:{shape.name}"), shape
        )
        carried.add(shape.frame)
    for j, c in enumerate(robot.capsules):
        name = c.name or f"capsule{j}"
        colour = ROBOT_COLOURS[c.frame % 2]
        path = _path("robot", f"frame{c.frame}", f"capsule{j}:{name}")
        _add_capsule(page, path, c.p0, c.p1, c.radius, colour, capsule_opacity)
        carried.add(c.frame)
    flange = robot.n_joints + 1
    carried.add(flange)
    for j, s in enumerate(tool_shapes(job, robot.n_joints, tcp)):
        path = _path("robot", f"frame{flange}", "tool", f"{j}:{s.name}")
        if s.kind == "box":
            page.add(SetObject(g.Box(list(s.size)), g.MeshLambertMaterial(color=TOOL_COLOUR), path))
            page.add(SetTransform(s.pose, path))
        else:
            _add_capsule(page, path, s.p0, s.p1, s.radius, TOOL_COLOUR)
    page.add(SetObject(_triads(tcp[None], 0.05), path=_path("robot", f"frame{flange}", "tcp")))
    return carried


def _add_link_shape(page: MeshcatPage, path: Path, shape: LinkShape) -> None:
    """A link primitive as its model gives it (URDF box, cylinder along z, sphere)."""
    material = g.MeshLambertMaterial(color=ROBOT_COLOURS[shape.frame % 2])
    T = np.asarray(shape.pose, dtype=float)
    if shape.kind == "box":
        geometry: g.Geometry = g.Box([float(v) for v in shape.size])
    elif shape.kind == "cylinder":
        geometry = g.Cylinder(float(shape.size[1]), float(shape.size[0]))
        T = T @ _rotation_y_to(np.array([0.0, 0.0, 1.0]))  # meshcat's cylinder axis is y
    else:
        geometry = g.Sphere(float(shape.size[0]))
    page.add(SetObject(geometry, material, path))
    page.add(SetTransform(T, path))


def _part_mesh(job: Job, resolver: MeshResolver | None) -> tuple[TriangleMesh | None, int]:
    """The part's mesh (None for a box part) and its triangle count (12 for a box)."""
    part = job.part
    if part.box is not None:
        return None, 12
    if part.mesh is not None:
        data = decode_base64(part.mesh.data_base64, "part.mesh.data_base64")
        mesh = load_mesh(data, part.mesh.format, part.mesh.units, field="part.mesh")
    else:
        from engine.errors import InvalidJob

        if resolver is None:
            raise InvalidJob("part.mesh_id", "a mesh_id needs the service's store to be drawn")
        mesh = resolver(part.mesh_id or "")
    return mesh, mesh.triangle_count


def _add_part(
    page: MeshcatPage, root: Path, job: Job, mesh: TriangleMesh | None, ghost: bool
) -> None:
    """The part's solid under ``root`` (whose transform is the placement)."""
    if ghost:
        material = g.MeshLambertMaterial(
            color=PART_COLOUR, opacity=0.18, transparent=True, depthWrite=False
        )
    else:
        material = g.MeshLambertMaterial(color=PART_COLOUR)
    body = root.append("body")
    box = job.part.box
    if box is not None:
        page.add(SetObject(g.Box(list(box.size)), material, body))
        page.add(SetTransform(box.pose.matrix(), body))
    elif mesh is not None:
        page.add(SetObject(g.TriangularMeshGeometry(mesh.vertices, mesh.faces), material, body))


def _add_path_line(page: MeshcatPage, path: Path, frames: Array, ghost: bool) -> None:
    """The path as a polyline through the drive transforms' straight lines (eq. 3-7)."""
    points = frames[:, :3, 3].T.astype(np.float32)
    colour = 0x9AA3AE if ghost else PATH_COLOUR
    material = g.LineBasicMaterial(color=colour, depthTest=ghost, transparent=not ghost)
    page.add(SetObject(g.Line(g.PointsGeometry(points), material), path=path))


def _marks(
    piece: _Piece, safe_distance: float, options: ReplayOptions
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per sample: clearance below ``clearance_factor`` SD; |det J| within the band of its min."""
    close = np.zeros(len(piece.r), dtype=bool)
    if piece.clearance is not None:
        close = piece.clearance < options.clearance_factor * safe_distance
    singular = piece.det_j <= (1.0 + options.singular_band) * float(np.min(piece.det_j))
    return close, singular


def _dots(points: Array, colours: Index, size: float) -> g.Points:
    """Sample dots at ``points (N, 3)``, coloured ``colours (N,)`` (0xRRGGBB), drawn on top."""
    rgb = np.stack([(colours >> 16) & 255, (colours >> 8) & 255, colours & 255], axis=-1) / 255.0
    return g.Points(
        g.PointsGeometry(points.T.astype(np.float32), rgb.T.astype(np.float32)),
        _MarkMaterial(size=size),
    )


def _beyond_down_hand(piece: _Piece, positioner: _Positioner | None) -> NDArray[np.bool_]:
    """Per sample: the approach axis further from gravity than the down-hand tolerance."""
    tolerance = None if positioner is None else positioner.tolerance
    if tolerance is None or piece.deviation is None:
        return np.zeros(len(piece.r), dtype=bool)
    return piece.deviation > tolerance


def _add_path(
    page: MeshcatPage,
    job: Job,
    frames: Array,
    pieces: list[_Piece],
    options: ReplayOptions,
    positioner: _Positioner | None = None,
) -> tuple[int, int, int]:
    """Polyline, frame triads and marked sample dots, all in part coordinates under the part;
    with a positioner, a halo around the samples beyond the down-hand tolerance.

    Returns the number of samples marked close, near singular and off down-hand.
    """
    _add_path_line(page, _path("part", "path"), frames, ghost=False)
    K = len(frames)
    keep = np.unique(np.round(np.linspace(0, K - 1, min(K, options.max_triads))).astype(int))
    extent = float(np.ptp(frames[:, :3, 3], axis=0).max()) if K > 1 else 0.1
    page.add(
        SetObject(
            _triads(frames[keep], max(0.01, 0.04 * extent), on_top=True),
            path=_path("part", "frames"),
        )
    )
    points, colours, halo = [], [], []
    n_close = n_singular = 0
    for piece in pieces:
        close, singular = _marks(piece, job.collision.safe_distance, options)
        n_close += int(close.sum())
        n_singular += int(singular.sum())
        colour = np.where(
            close & singular,
            MARK_BOTH,
            np.where(close, MARK_CLOSE, np.where(singular, MARK_SINGULAR, MARK_OK)),
        )
        points.append(path_poses(frames, piece.segment, piece.r)[:, :3, 3])
        colours.append(colour)
        halo.append(points[-1][_beyond_down_hand(piece, positioner)])
    size = max(0.003, 0.006 * extent)
    off = np.concatenate(halo) if halo else np.zeros((0, 3))
    if len(off):  # before the dots: drawn first (same depth, lower id), the dot shows inside
        ring = np.full(len(off), MARK_DOWN_HAND)
        page.add(SetObject(_dots(off, ring, 2.4 * size), path=_path("part", "down_hand")))
    if points:
        page.add(
            SetObject(
                _dots(np.concatenate(points), np.concatenate(colours), size),
                path=_path("part", "marks"),
            )
        )
    return n_close, n_singular, len(off)


# ------------------------------------------------------------------------------ animation


def _timeline(
    pieces: list[_Piece], frames: Array, options: ReplayOptions
) -> list[tuple[int, int, float]]:
    """Animation keys ``(piece, sample, seconds)``: the samples thinned, timed by tool travel."""
    travel: list[Array] = []
    chosen: list[Array] = []
    total = sum(len(p.r) for p in pieces)
    for p in pieces:
        poses = path_poses(frames, p.segment, p.r)
        step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        R = np.einsum("sji,sjk->sik", poses[:-1, :3, :3], poses[1:, :3, :3])
        angle = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
        s = np.concatenate([[0.0], np.cumsum(step + options.rotation_m_per_rad * angle)])
        count = max(2, round(options.max_keyframes * len(p.r) / max(total, 1)))
        keep = np.unique(np.round(np.linspace(0, len(p.r) - 1, min(len(p.r), count))).astype(int))
        travel.append(s)
        chosen.append(keep)
    moving = sum(float(s[-1]) for s in travel) / options.tool_speed_m_s
    holds = 2 * options.hold_s * len(pieces)
    target = min(max(moving + holds, options.min_duration_s), options.max_duration_s)
    scale = max(target - holds, 0.5) / max(moving, 1e-9)
    keys: list[tuple[int, int, float]] = []
    t = 0.0
    for i, (s, keep) in enumerate(zip(travel, chosen)):
        keys.append((i, int(keep[0]), t))
        t += options.hold_s
        for k in keep:
            keys.append((i, int(k), t + float(s[k]) / options.tool_speed_m_s * scale))
        t = keys[-1][2] + options.hold_s
        keys.append((i, int(keep[-1]), t))
        t += 0.002  # the next piece starts at once: the part jumps to its own placement
    return keys


class _PackedTrack(AnimationTrack):
    """meshcat's animation track, lowered as two Float32Arrays (three.js' own ``times`` and
    ``values`` layout) instead of one msgpack map per key: a quarter of the bytes, and packed
    in microseconds rather than a fifth of a second for a few thousand keys."""

    def lower(self) -> dict[str, object]:
        times = np.asarray(self.frames, dtype=np.float32)
        values = np.asarray(self.values, dtype=np.float32).reshape(-1)
        return {
            "name": "." + self.name,
            "type": self.jstype,
            "times": umsgpack.Ext(FLOAT32_EXT, times.tobytes()),
            "values": umsgpack.Ext(FLOAT32_EXT, values.tobytes()),
        }


def _clip(times_ms: list[int], transforms: Array) -> AnimationClip:
    """A clip moving one node through ``transforms (K, 4, 4)`` at ``times_ms`` (1000 fps)."""
    quat_wxyz = matrix_to_quat_wxyz(transforms[:, :3, :3])
    tracks = {
        "position": _PackedTrack("position", "vector3", times_ms, transforms[:, :3, 3]),
        # three.js orders quaternions (x, y, z, w).
        "quaternion": _PackedTrack(
            "quaternion", "quaternion", times_ms, quat_wxyz[:, [1, 2, 3, 0]]
        ),
    }
    return AnimationClip(tracks=tracks, fps=1000)


def _angles(piece: _Piece) -> Array:
    """``(S, m)`` the piece's positioner angles (the result of a positioner job has them)."""
    if piece.theta is None:
        raise ValueError("the job has a positioner but the result gives no positioner_q")
    return piece.theta


def _part_at(piece: _Piece, positioner: _Positioner | None, k: int) -> Array:
    """``(4, 4)`` the part at sample ``k`` of ``piece``: the placement, or on the positioner."""
    if positioner is None:
        return piece.placement
    return positioner.part(piece.placement, _angles(piece)[k])


def _ghost_pose(piece: _Piece, positioner: _Positioner | None) -> Array:
    """Where the part stood when the piece's search began (its first sample's without a start)."""
    if piece.start is None:
        return _part_at(piece, positioner, 0)
    return piece.start if positioner is None else positioner.start_part(piece, piece.start)


def _animate_positioner(
    page: MeshcatPage,
    animation: Animation,
    times_ms: list[int],
    positioner: _Positioner,
    carriers: Sequence[int],
    bases: Array,
    theta: Array,
) -> Array:
    """The carrier frames at ``bases (K, 4, 4) @ carrier_poses(theta (K, m))``, one clip each;
    returns the part's poses on the faceplate at the same keys ``(K, 4, 4)`` (eq. 29)."""
    frames = bases[:, None] @ positioner.model.carrier_poses(theta)  # (K, m + 1, 4, 4)
    for c in carriers:
        path = _path("positioner", f"frame{c}")
        page.add(SetTransform(frames[0, c], path))
        animation.clips[path] = _clip(times_ms, frames[:, c])
    return positioner.part(bases, theta)


def _add_animation(
    page: MeshcatPage,
    robot: RobotModel,
    carried: set[int],
    frames: Array,
    pieces: list[_Piece],
    options: ReplayOptions,
    positioner: _Positioner | None = None,
    carriers: Sequence[int] = (),
) -> tuple[float, int]:
    """Robot frames along the trajectory; the part (and ghost) at each piece's placement, or
    the positioner's frames and the part on it along its angles."""
    keys = _timeline(pieces, frames, options)
    times_ms: list[int] = []
    for _, _, t in keys:  # milliseconds at 1000 "frames" a second, strictly increasing
        ms = round(t * 1000.0)
        times_ms.append(max(ms, times_ms[-1] + 1) if times_ms else ms)
    q = np.stack([pieces[i].q[k] for i, k, _ in keys])
    link_frames = robot.chain.frames(q)  # (K, n + 2, 4, 4)
    animation = Animation(default_framerate=1000)
    for f in sorted(carried):
        path = _path("robot", f"frame{f}")
        page.add(SetTransform(link_frames[0, f], path))
        animation.clips[path] = _clip(times_ms, link_frames[:, f])
    parts = placements = np.stack([pieces[i].placement for i, _, _ in keys])
    if positioner is not None:
        theta = np.stack([_angles(pieces[i])[k] for i, k, _ in keys])
        parts = _animate_positioner(
            page, animation, times_ms, positioner, carriers, placements, theta
        )
    page.add(SetTransform(parts[0], _path("part")))
    starts = [_ghost_pose(p, positioner) for p in pieces]
    has_start = any(p.start is not None for p in pieces)
    if has_start:
        page.add(SetTransform(starts[0], _path("start")))
    if len(pieces) > 1 or positioner is not None:
        animation.clips[_path("part")] = _clip(times_ms, parts)
    if len(pieces) > 1 and has_start:
        animation.clips[_path("start")] = _clip(times_ms, np.stack([starts[i] for i, _, _ in keys]))
    page.add(SetAnimation(animation, play=True, repetitions=1_000_000))
    return times_ms[-1] / 1000.0, len(keys)


def _add_camera(
    page: MeshcatPage, part: Array | None, frames: Array, also: Array | None = None
) -> None:
    """Look at the robot and the part (at ``part``, its first pose; None: no placement) from
    the side, so that neither hides the other; far enough to take in the points ``also``
    (``(N, 3)``: a positioner's frames and the arm's) with the seam."""
    base = np.array([0.0, 0.0, 0.3])
    if part is not None:
        p = part
        seam = (p[:3, :3] @ frames[:, :3, 3].T).T + p[:3, 3]
        centre = seam.mean(axis=0)
        span = float(np.ptp(seam if also is None else np.vstack([seam, also]), axis=0).max())
    else:
        centre, span = base + np.array([0.6, 0.0, 0.0]), 0.0
    target = (base + centre) / 2.0
    towards = np.array([centre[0], centre[1], 0.0])
    towards = (
        towards / np.linalg.norm(towards)
        if np.linalg.norm(towards) > 1e-6
        else np.array([1.0, 0, 0])
    )
    side = np.array([-towards[1], towards[0], 0.0])
    distance = 1.3 * max(float(np.linalg.norm(centre - base)), span, 0.6) + 0.4
    direction = side + 0.35 * towards + np.array([0.0, 0.0, 0.55])
    eye = target + distance * direction / np.linalg.norm(direction)
    page.look_at(eye, target)


# ------------------------------------------------------------------------------ the panel


def _swatch(colour: int) -> str:
    return f'<span class="swatch" style="background:#{colour:06x}"></span>'


def _certificate_text(c: Certificate) -> str:
    """The certificate's figures in one line."""
    clearance = (
        "off"
        if c.min_clearance is None
        else f"{c.min_clearance * 1000:.1f} mm ({c.min_clearance_where or ''})"
    )
    text = (
        f"min clearance {clearance}; min joint margin {math.degrees(c.min_joint_margin):.1f} deg; "
        f"min |det J| {c.min_det_j:.4g}; {c.samples_checked} samples checked"
    )
    if c.min_positioner_margin is not None:
        text += f"; min positioner margin {math.degrees(c.min_positioner_margin):.1f} deg"
    return text


def _pose_text(p: PlacementOut) -> str:
    return (
        f"x={p.x:.4f} y={p.y:.4f} z={p.z:.4f} m, roll={math.degrees(p.roll):.2f} "
        f"pitch={math.degrees(p.pitch):.2f} yaw={math.degrees(p.yaw):.2f} deg"
    )


def _answer(result: Result, positioner: _Positioner | None) -> list[str]:
    """The placement (the positioner's base with one) and the certificate, or the pieces."""
    e = html.escape
    if result.status != "subdivided":
        lines = []
        if result.placement is not None:
            what = "placement" if positioner is None else "positioner base"
            lines.append(f"<p>{what}: {e(_pose_text(result.placement))}</p>")
        if result.certificate is not None:
            lines.append(f"<p>{e(_certificate_text(result.certificate))}</p>")
        return lines
    items = []
    for sp in result.subpaths:
        text = f"frames {sp.first_frame}-{sp.last_frame}"
        if sp.placement is not None:
            q = sp.placement
            text += f": x={q.x:.3f} y={q.y:.3f} z={q.z:.3f} m"
        if sp.positioner_branch is not None:
            text += f", positioner branch {sp.positioner_branch}"
        if sp.certificate is not None:
            text += "; " + _certificate_text(sp.certificate)
        items.append(f"<li>{e(text)}</li>")
    where = "placement" if positioner is None else "positioner base"
    return [
        f"<p>{len(result.subpaths)} pieces, each at its own {where} (the part jumps "
        f"between them):</p><ul>{''.join(items)}</ul>"
    ]


def _positioner_text(positioner: _Positioner, pieces: Sequence[_Piece], marked: int) -> str:
    """The positioner in one paragraph: name, axes, branch, and how down-hand the weld is."""
    model = positioner.model
    deviation = [p.deviation for p in pieces if p.deviation is not None and len(p.deviation)]
    worst = math.degrees(max(float(d.max()) for d in deviation)) if deviation else None
    text = (
        f"positioner: {positioner.name} ({model.id}), axes {', '.join(model.joint_names)}"
        + ("" if positioner.branch is None else f", branch {positioner.branch}")
        + "; it carries the part and turns with the robot. "
    )
    tolerance = positioner.tolerance
    if tolerance is None:
        text += "Angles given by the job (down-hand off)"
        text += (
            "." if worst is None else f"; the approach axis is up to {worst:.2f} deg off gravity."
        )
    else:
        text += f"Down-hand within {math.degrees(tolerance):g} deg: max deviation " + (
            "n/a" if worst is None else f"{worst:.2f} deg"
        )
        text += f", {marked} samples beyond the tolerance."
    return f"<p>{html.escape(text)}</p>"


def _legend(
    job: Job,
    marks: tuple[int, int, int],
    options: ReplayOptions,
    positioner: _Positioner | None,
) -> str:
    """The legend: the marks on the path with their counts, then the scene's solids."""
    sd = job.collision.safe_distance
    items = [
        f"<li>{_swatch(MARK_OK)} path sample, clear and well-conditioned</li>",
        f"<li>{_swatch(MARK_CLOSE)} clearance below "
        f"{options.clearance_factor * sd * 1000:.0f} mm ({options.clearance_factor:g} x the "
        f"safe distance): {marks[0]} samples</li>",
        f"<li>{_swatch(MARK_SINGULAR)} |det J| within {options.singular_band * 100:.0f} % of "
        f"its minimum: {marks[1]} samples</li>",
        f"<li>{_swatch(MARK_BOTH)} both</li>",
    ]
    part = "part at the placement"
    if positioner is not None:
        part = "part on the faceplate, turned by the positioner"
        if positioner.tolerance is not None:
            items.append(
                f"<li>{_swatch(MARK_DOWN_HAND)} halo: approach axis more than "
                f"{math.degrees(positioner.tolerance):g} deg from gravity (not down-hand): "
                f"{marks[2]} samples</li>"
            )
    items.append(
        f"<li>{_swatch(PART_COLOUR)} {part}; faint: where the search began (sec. 7.2)</li>"
    )
    items.append(
        f"<li>{_swatch(ROBOT_COLOURS[0])} robot links, as the collision checks see them</li>"
    )
    items.append(f"<li>{_swatch(TOOL_COLOUR)} tool shapes; the triad is the TCP</li>")
    if positioner is not None:
        for i, box in enumerate(positioner.model.boxes):
            colour = POSITIONER_COLOURS[i % len(POSITIONER_COLOURS)]
            name = html.escape(_box_label(box.name, i))
            items.append(f"<li>{_swatch(colour)} positioner: {name}</li>")
    return '<ul class="legend">' + "".join(items) + "</ul>"


def _robot_notes(robot: RobotModel) -> list[str]:
    """What the page cannot show of a URDF arm."""
    lines = []
    # A catalog arm's source may cite a URDF for its numbers; a URDF arm's reads "URDF robot".
    if robot.shapes or robot.source.startswith("URDF robot"):
        lines.append(
            '<p class="note">The arm is drawn from its URDF primitives; the faint capsules '
            "around them are what the collision checks use. URDF meshes are not drawn: a job's "
            "URDF carries no mesh files.</p>"
        )
    ignored = robot.source.partition("collision meshes ignored (no capsule): ")[2]
    if ignored:
        lines.append(
            f'<p class="note">warning: these collision meshes of the URDF were not checked: '
            f"{html.escape(ignored)}</p>"
        )
    return lines


def _panel(
    heading: str,
    job: Job,
    result: Result,
    robot: RobotModel,
    marks: tuple[int, int, int],
    notes: list[str],
    options: ReplayOptions,
    positioner: _Positioner | None = None,
    pieces: Sequence[_Piece] = (),
) -> str:
    """The overlay: what was solved, the answer in one paragraph, the legend, the notes."""
    e = html.escape
    lines = [f"<h1>{e(heading)}</h1>"]
    lines.append(
        f'<p><span class="status-{e(result.status)}">{e(result.status)}</span> '
        f"&middot; {e(robot.name or robot.id)}</p>"
    )
    lines.append(f"<p>{e(result.message)}</p>")
    lines += _answer(result, positioner)
    if positioner is not None:
        lines.append(_positioner_text(positioner, pieces, marks[2]))
    lines.append(_legend(job, marks, options, positioner))
    lines += _robot_notes(robot)
    for w in result.warnings:
        lines.append(f'<p class="note">warning: {e(w)}</p>')
    for n in notes:
        lines.append(f'<p class="note">{e(n)}</p>')
    lines.append(
        '<p class="note">Play, pause, reset and scrub under Animations (top right); drag to '
        "orbit, right-drag to pan, scroll to zoom.</p>"
    )
    return "\n".join(lines)
