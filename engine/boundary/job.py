"""Job -> problem: the validated wire job (``schemas.Job``) in the engine's numbers.

The one place that reads a job for the solver: the arm (catalog or URDF), the tool's shapes, the
part's geometry, the path's samples, the placement's variables and bounds, the solver's settings
and the problem's constraints (:mod:`engine.constraints`). What the schema cannot validate (an
unknown robot, a mesh that does not parse, a branch the robot lacks, a certificate too fine to
run) is an :class:`~engine.errors.InvalidJob` naming the field.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from engine.collision import CollisionScene, FixedBox, MovingShape, PartGeometry
from engine.constraints import (
    Clearance,
    Constraint,
    Continuity,
    DownHand,
    JointLimits,
    JointMargin,
    PositionerLimits,
    Reach,
    UserBounds,
)
from engine.coordination import Coordination
from engine.errors import InvalidJob
from engine.mesh import TriangleMesh, decode_base64, load_mesh
from engine.path import fine_sample_count, quadrature_samples
from engine.placement import VARIABLES, PlacementVariables
from engine.positioners.catalog import load_positioner
from engine.positioners.model import PositionerModel
from engine.positioners.parametric import TiltRotateGeometry, TurntableGeometry, parametric
from engine.problem import Problem, SolverSettings, reference_manipulability
from engine.robots.catalog import load_robot
from engine.robots.model import RobotModel
from engine.tool import clip_segment_outside_sphere
from engine.transforms import Array
from schemas.job import Job
from schemas.positioner import Positioner

MeshResolver = Callable[[str], TriangleMesh]
"""Turns a ``part.mesh_id`` into a mesh (the service's store)."""

#: Most samples of the certificate's fine re-check: a 20 m seam at the default 2 mm takes 10 000;
#: a step of a micrometre would take millions and exhaust a worker's memory.
MAX_CERTIFY_SAMPLES = 100_000


def resolve_robot(job: Job) -> RobotModel:
    """The job's arm: a catalog entry, or the URDF chain between its base and tip links."""
    ref = job.robot
    if ref.id is not None:
        return load_robot(ref.id)
    # Imported here: URDF arms load pinocchio and the numerical IK (0.15 s of a cold start),
    # which a catalog arm never uses.
    from engine.robots.urdf import load_urdf_robot

    return load_urdf_robot(
        ref.urdf or "",
        base_link=ref.base_link,
        tip_link=ref.tip_link,
        robot_id=ref.name or "custom",
    )


def tool_shapes(job: Job, n_joints: int, tcp: Array) -> list[MovingShape]:
    """Tool solids attached to the flange frame, cut clear of the exempt sphere about the TCP."""
    flange = n_joints + 1
    tool = job.tool
    centre = tcp[:3, 3]
    shapes: list[MovingShape] = []
    for i, s in enumerate(tool.shapes):
        name = f"tool:{s.name or f'{s.type}{i}'}"
        if s.type == "box":
            shapes.append(
                MovingShape.box(
                    flange, np.asarray(s.size, float), s.pose.matrix(), name, is_tool=True
                )
            )
            continue
        p0, p1 = (s.center, s.center) if s.type == "sphere" else (s.p0, s.p1)
        pieces = clip_segment_outside_sphere(
            np.asarray(p0, float), np.asarray(p1, float), s.radius, centre, tool.tip_exempt_radius
        )
        for j, (a, b) in enumerate(pieces):
            suffix = f"#{j + 1}" if len(pieces) > 1 else ""
            shapes.append(MovingShape.capsule(flange, a, b, s.radius, name + suffix, is_tool=True))
    return shapes


def _self_pairs(robot: RobotModel, n_tool: int) -> Array:
    """Robot self pairs from the catalog plus every tool shape against links 1..n-3.

    The tool is mounted on the wrist; it can only hit the links before the wrist (a 6R arm's
    base, shoulder, upper arm and forearm), not the wrist links that carry it.
    """
    pairs = [tuple(p) for p in np.asarray(robot.self_pairs, dtype=int).reshape(-1, 2)]
    n_links = len(robot.capsules)
    reachable_frames = robot.n_joints - 3
    for t in range(n_tool):
        for i, c in enumerate(robot.capsules):
            if c.frame <= reachable_frames:
                pairs.append((i, n_links + t))
    return np.array(pairs, dtype=int).reshape(-1, 2)


def _part_geometry(job: Job, mesh_resolver: MeshResolver | None) -> PartGeometry:
    """The part as the collision scene sees it: its box, its inline mesh or its stored mesh."""
    part = job.part
    name = f"part:{part.name}" if part.name else "part"
    if part.box is not None:
        return PartGeometry.from_box(np.asarray(part.box.size, float), part.box.pose.matrix(), name)
    if part.mesh is not None:
        data = decode_base64(part.mesh.data_base64, "part.mesh.data_base64")
        mesh = load_mesh(data, part.mesh.format, part.mesh.units, field="part.mesh")
        return PartGeometry.from_mesh(mesh, name)
    if mesh_resolver is None:
        raise InvalidJob(
            "part.mesh_id",
            "a mesh_id is resolved by the service; to solve offline inline the mesh as "
            "part.mesh.data_base64",
        )
    return PartGeometry.from_mesh(mesh_resolver(part.mesh_id or ""), name)


def _scene(
    job: Job,
    robot: RobotModel,
    tcp: Array,
    part: PartGeometry,
    coordination: Coordination | None,
) -> CollisionScene:
    """Robot links and tool shapes against the part, the environment boxes, the positioner's
    bodies and (if asked) the robot itself."""
    links = [MovingShape.from_capsule(c) for c in robot.capsules]
    tool = tool_shapes(job, robot.n_joints, tcp)
    pairs = _self_pairs(robot, len(tool)) if job.collision.self_collision else np.zeros((0, 2), int)
    env = [
        FixedBox(np.asarray(b.size, float), b.pose.matrix(), f"env:{b.name or i}")
        for i, b in enumerate(job.environment.boxes)
    ]
    carried = () if coordination is None else coordination.positioner.boxes
    return CollisionScene(links + tool, pairs, part, env, carried=carried)


def resolve_positioner(job: Job) -> PositionerModel | None:
    """The job's positioner model (catalog, axis offsets or URDF), or None without one."""
    return None if job.positioner is None else _positioner_model(job.positioner)


def _positioner_model(spec: Positioner) -> PositionerModel:
    """The catalog's positioner, one from the job's URDF, or one from its axis offsets."""
    if spec.id is not None:
        return load_positioner(spec.id)
    if spec.urdf is not None:
        from engine.positioners.urdf import load_urdf_positioner  # pinocchio: see resolve_robot

        return load_urdf_positioner(spec.urdf, spec.base_link or "", spec.tip_link or "")
    p = spec.parametric
    assert p is not None  # the schema asks for exactly one
    lower = tuple(float(np.deg2rad(a.min_deg)) for a in p.axes)
    upper = tuple(float(np.deg2rad(a.max_deg)) for a in p.axes)
    speed = tuple(float(np.deg2rad(a.speed_deg_s)) for a in p.axes)
    geometry: TiltRotateGeometry | TurntableGeometry
    if p.type == "tilt_rotate":
        geometry = TiltRotateGeometry(
            tilt_axis_height=p.tilt_axis_height,
            faceplate_offset=p.faceplate_offset,
            horizontal_offset=p.horizontal_offset,
            faceplate_diameter=p.faceplate_diameter,
            lower=(lower[0], lower[1]),
            upper=(upper[0], upper[1]),
            velocity=(speed[0], speed[1]),
        )
    else:
        geometry = TurntableGeometry(
            faceplate_height=p.faceplate_height,
            faceplate_diameter=p.faceplate_diameter,
            lower=lower[0],
            upper=upper[0],
            velocity=speed[0],
        )
    return parametric(geometry)


def _user_angles(spec: Positioner, model: PositionerModel, n_frames: int) -> Array | None:
    """``(K, n)`` the user's positioner angles at the path frames (rad; free mode: where the
    search starts, by default the middle of each axis' range within one turn), or None
    (down-hand)."""
    if spec.down_hand.enabled:
        return None
    angles = spec.angles
    assert angles is not None  # the schema asks for them without down-hand
    n = model.n_joints
    if angles.mode == "free" and angles.per_frame_deg is None:
        mid = (np.maximum(model.lower, -np.pi) + np.minimum(model.upper, np.pi)) / 2.0
        return np.tile(mid, (n_frames, 1))
    if angles.mode == "fixed":
        values = angles.values_deg or []
        if len(values) != n:
            raise InvalidJob(
                "positioner.angles.values_deg",
                f"positioner '{model.id}' has {n} axes; got {len(values)} angles",
            )
        return np.tile(np.deg2rad(np.asarray(values, float)), (n_frames, 1))
    rows = angles.per_frame_deg or []
    if len(rows) != n_frames:
        raise InvalidJob(
            "positioner.angles.per_frame_deg",
            f"one row per path frame: the path has {n_frames} frames; got {len(rows)} rows",
        )
    for k, row in enumerate(rows):
        if len(row) != n:
            raise InvalidJob(
                f"positioner.angles.per_frame_deg[{k}]",
                f"positioner '{model.id}' has {n} axes; got {len(row)} angles",
            )
    return np.deg2rad(np.asarray(rows, float))


def _coordination(job: Job, part: PartGeometry | None) -> Coordination | None:
    """The job's positioner and how it moves (sec. 8.1), after checking that the fixture
    holds the part on the faceplate, not in it (where the part's geometry is known: a stored
    mesh is checked by the worker, which resolves it)."""
    spec = job.positioner
    if spec is None:
        return None
    model = _positioner_model(spec)
    fixture = spec.fixture.matrix()
    if part is not None:
        _check_fixture(part, fixture)
    g = np.asarray(spec.gravity, float)
    return Coordination(
        positioner=model,
        fixture=fixture,
        gravity=g / np.linalg.norm(g),
        down_hand=spec.down_hand.enabled,
        tolerance=float(np.deg2rad(spec.down_hand.tolerance_deg)),
        per_frame=_user_angles(spec, model, len(job.path.frames)),
        free=spec.angles is not None and spec.angles.mode == "free" and not spec.down_hand.enabled,
    )


#: How deep (m) the part may reach into the faceplate: a fixture's contact is not a collision.
FIXTURE_TOLERANCE_M = 1e-3


def _check_fixture(part: PartGeometry, fixture: Array) -> None:
    """The part lies on the faceplate's side away from the table (z >= 0 in the faceplate
    frame): its mesh's vertices, or its box's corners."""
    if part.triangles is not None:
        points = part.triangles.reshape(-1, 3)
    else:
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        corners = signs * part.box_half
        points = corners @ part.box_pose[:3, :3].T + part.box_pose[:3, 3]
    lowest = float(np.min(points @ fixture[:3, :3].T[:, 2] + fixture[2, 3]))
    if lowest < -FIXTURE_TOLERANCE_M:
        raise InvalidJob(
            "positioner.fixture",
            f"the fixture puts the part {-lowest * 1e3:.1f} mm into the faceplate (its lowest "
            "point below the faceplate surface, z < 0 in the faceplate frame); raise it",
        )


def _variables(job: Job) -> PlacementVariables:
    """The placement's six variables: which are fixed (and to what), the others' bounds."""
    lower, upper = job.placement.bounds()
    fixed = np.zeros(6, bool)
    values = np.zeros(6)
    for i, name in enumerate(VARIABLES):
        c = getattr(job.placement, name)
        if c.fixed is not None:
            fixed[i], values[i] = True, c.fixed
    return PlacementVariables(fixed, values, np.asarray(lower, float), np.asarray(upper, float))


def _check_branches(job: Job, robot: RobotModel) -> None:
    """``options.branches`` names branches the robot has."""
    branches = job.options.branches
    n_branches = len(robot.ik.branches)
    bad = [b for b in branches or () if not 0 <= b < n_branches]
    if bad:
        raise InvalidJob(
            "options.branches",
            f"branch {bad[0]} does not exist; robot '{robot.id}' has branches "
            f"0..{n_branches - 1}: "
            + ", ".join(f"{i} = {n}" for i, n in enumerate(robot.ik.branches)),
        )


def _settings(job: Job, frames: Array) -> SolverSettings:
    """The solver's settings from ``options``, once the certificate's sample count is bounded
    (:data:`MAX_CERTIFY_SAMPLES`)."""
    opts = job.options
    certify_step_rad = float(np.deg2rad(opts.certify_step_deg))
    n_fine = fine_sample_count(frames, opts.certify_step_m, certify_step_rad)
    if n_fine > MAX_CERTIFY_SAMPLES:
        by_length = fine_sample_count(frames, opts.certify_step_m, np.inf)
        field = "options.certify_step_m" if by_length >= n_fine / 2 else "options.certify_step_deg"
        raise InvalidJob(
            field,
            f"certifying this path every {opts.certify_step_m:g} m and "
            f"{opts.certify_step_deg:g} deg takes {n_fine:.3g} samples; at most "
            f"{MAX_CERTIFY_SAMPLES} are allowed: use a larger step",
        )
    return SolverSettings(
        seed=opts.seed,
        time_limit_s=opts.time_limit_s,
        branches=tuple(opts.branches) if opts.branches is not None else None,
        certify_step_m=opts.certify_step_m,
        certify_step_rad=certify_step_rad,
        subdivide=opts.subdivide,
        max_subpaths=opts.max_subpaths,
    )


def constraints_of(job: Job, scene: CollisionScene | None) -> tuple[Constraint, ...]:
    """The job's constraints, in the order their penalties add and their checks run.

    Every job has joint limits, reach, continuity and its placement bounds; a required joint
    margin (``options.joint_margin_deg > 0``), clearance (``collision.enabled``), the
    positioner's limits and down-hand welding where asked.
    """
    margin = float(np.deg2rad(job.options.joint_margin_deg))  # a subnormal degree is 0 rad
    spec = job.positioner
    positioner: list[Constraint] = []
    if spec is not None:
        positioner.append(PositionerLimits())
        if spec.down_hand.enabled:
            positioner.append(DownHand(float(np.deg2rad(spec.down_hand.tolerance_deg))))
    return (
        JointLimits(),
        *([JointMargin(margin)] if margin > 0 else []),
        *([Clearance(scene, job.collision.safe_distance)] if scene is not None else []),
        UserBounds(),
        Reach(),
        Continuity(),
        *positioner,
    )


def build_problem(job: Job, mesh_resolver: MeshResolver | None = None) -> Problem:
    """Turn a validated job into the numeric :class:`~engine.problem.Problem`.

    Args:
        job: the job, validated by ``schemas.job.parse_job``.
        mesh_resolver: turns a ``part.mesh_id`` into a mesh (the service's store); None offline.

    Raises:
        InvalidJob: what validation of the schema cannot see (unknown robot, mesh that does not
            parse, a branch index the robot does not have, a certificate too fine).
    """
    robot = resolve_robot(job)
    tcp = job.tool.tcp.matrix()
    frames = np.stack([f.matrix() for f in job.path.frames])
    variables = _variables(job)
    _check_branches(job, robot)
    settings = _settings(job, frames)
    part = None  # the part's geometry: for collision, and for the fixture's check
    if job.collision.enabled or (
        job.positioner is not None and (job.part.mesh_id is None or mesh_resolver is not None)
    ):
        part = _part_geometry(job, mesh_resolver)
    coordination = _coordination(job, part)
    scene = None
    if part is not None and job.collision.enabled:
        scene = _scene(job, robot, tcp, part, coordination)
    if coordination is not None and coordination.extra_variables:
        model = coordination.positioner
        frames_count = len(job.path.frames)
        variables = variables.with_extra(
            np.tile(model.lower, frames_count),
            np.tile(model.upper, frames_count),
            coordination.extra_names(),
        )
    initial = None
    if job.placement.initial is not None:
        p = job.placement.initial
        X6 = np.array([[p.x, p.y, p.z, p.roll, p.pitch, p.yaw]], float)
        extra = np.zeros((1, 0)) if coordination is None else coordination.start_extra(1)
        initial = variables.clip(np.concatenate([X6, extra], axis=1)[0])
    return Problem(
        robot=robot,
        tcp=tcp,
        frames=frames,
        samples=quadrature_samples(frames, job.path.samples_per_segment),
        variables=variables,
        constraints=constraints_of(job, scene),
        det_ref=reference_manipulability(robot),
        settings=settings,
        initial=initial,
        coordination=coordination,
    )
