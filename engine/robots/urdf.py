"""A custom robot from URDF text: the serial chain between two links, limits, capsules, IK.

Choices (written down, as docs/architecture.md says):

* The URDF is validated with pinocchio (``pin.buildModelFromXML``); the chain between
  ``base_link`` and ``tip_link`` is read with ``xml.etree`` so that fixed joints fold into the
  placements of the next revolute joint (or into the flange) exactly.
* ``revolute`` joints use their ``<limit>``; ``continuous`` joints are revolute with limits
  +-2 pi (a finite range keeps the limit penalty and the +-2 pi copies well defined); prismatic,
  planar and floating joints are refused (the engine's chain is revolute only).
* IK: where the chain has the kinematics of a UR arm or of an ortho-parallel arm with a spherical
  wrist (OPW), :func:`engine.kinematics.closed_form.fit_closed_form` identifies the parameters
  and the closed form of the catalog arms solves it, once the fitted model's forward kinematics
  matches the chain's to 1e-9 (the model's ``source`` says so); every other chain (and any
  chain with ``closed_form=False``) gets the numerical IK.
* The optimiser needs a 6 x n Jacobian of full row rank: 6 or 7 joints are required.
  :func:`read_urdf_chain` is the parse and chain walk alone, with the count left to its
  caller: :mod:`engine.positioners.urdf` reads a positioner's 1 or 2 joints through it.
* Collision ``cylinder`` -> capsule along its axis, ``sphere`` -> capsule of zero length,
  ``box`` -> capsule along its longest edge enclosing it; ``mesh`` elements are skipped and
  named in the model's ``source``.
* Untrusted text: before pinocchio sees it, :func:`engine.robots.urdf_bounds.check_urdf` caps
  its size, refuses DOCTYPE / ENTITY declarations (entity expansion), bounds the XML nesting, the
  link and joint counts and the tree depth (pinocchio's parser recurses per link), and checks
  that the joints form one tree in which ``tip_link`` hangs below ``base_link``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from engine.errors import InvalidJob
from engine.kinematics.chain import SerialChain
from engine.kinematics.closed_form import (
    FIT_TOL,
    ClosedFormSolver,
    fit_closed_form,
    fitted_solver,
)
from engine.kinematics.numerical import NumericalIKSolver
from engine.robots.catalog import self_collision_pairs, singular_and_reach
from engine.robots.model import Capsule, LinkShape, RobotModel
from engine.robots.pinocchio_model import build_pinocchio_model
from engine.robots.urdf_bounds import FIELD, check_urdf
from engine.transforms import Array, homogeneous, rpy_to_matrix


@dataclass(frozen=True)
class _Joint:
    """One ``<joint>`` as :func:`_parse_joints` read it: limits (rad) and speed (rad/s) as
    :func:`_position_limits` and :func:`_velocity_limit` give them."""

    name: str
    type: str
    parent: str
    child: str
    origin: Array
    axis: Array
    lower: float
    upper: float
    velocity: float


def _floats(text: str | None, n: int, default: tuple[float, ...], where: str) -> Array:
    if text is None:
        return np.array(default, dtype=float)
    try:
        vals = np.array([float(x) for x in text.split()], dtype=float)
    except ValueError:
        raise InvalidJob(FIELD, f"{where}: '{text}' is not {n} numbers") from None
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise InvalidJob(FIELD, f"{where}: '{text}' is not {n} finite numbers")
    return vals


def _origin(el: ET.Element | None, where: str) -> Array:
    if el is None:
        return np.eye(4)
    xyz = _floats(el.get("xyz"), 3, (0.0, 0.0, 0.0), f"{where} origin xyz")
    rpy = _floats(el.get("rpy"), 3, (0.0, 0.0, 0.0), f"{where} origin rpy")
    # URDF rpy is fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll), as in transforms.
    return homogeneous(rpy_to_matrix(rpy[0], rpy[1], rpy[2]), xyz)


def _parse_joints(root: ET.Element) -> dict[str, _Joint]:
    """Joints by child link name."""
    joints: dict[str, _Joint] = {}
    for el in root.findall("joint"):
        name = el.get("name", "?")
        jtype = el.get("type", "")
        parent = el.find("parent")
        child = el.find("child")
        if parent is None or child is None:
            raise InvalidJob(FIELD, f"joint '{name}' lacks <parent> or <child>")
        axis = _joint_axis(el, name, jtype)
        lim = el.find("limit")
        lower, upper = _position_limits(lim, name, jtype)
        velocity = _velocity_limit(lim, name)
        joints[child.get("link", "")] = _Joint(
            name,
            jtype,
            parent.get("link", ""),
            child.get("link", ""),
            _origin(el.find("origin"), f"joint '{name}'"),
            axis,
            lower,
            upper,
            velocity,
        )
    return joints


def _joint_axis(el: ET.Element, name: str, jtype: str) -> Array:
    """The unit ``<axis xyz>`` of joint element ``el`` (x when absent); :class:`InvalidJob`
    for a zero axis of a revolute or continuous joint."""
    axis = _floats(
        el.find("axis").get("xyz") if el.find("axis") is not None else None,
        3,
        (1.0, 0.0, 0.0),
        f"joint '{name}' axis",
    )
    norm = np.linalg.norm(axis)
    if jtype in ("revolute", "continuous") and norm < 1e-12:
        raise InvalidJob(FIELD, f"joint '{name}' has a zero axis")
    return axis / max(norm, 1e-300)


def _position_limits(lim: ET.Element | None, name: str, jtype: str) -> tuple[float, float]:
    """``(lower, upper)`` of a joint: a revolute joint's ``<limit>`` (required, lower below
    upper), +-2 pi for a continuous joint, 0 for the other types."""
    if jtype == "continuous":
        return -2 * np.pi, 2 * np.pi
    if jtype != "revolute":
        return 0.0, 0.0
    if lim is None or lim.get("lower") is None or lim.get("upper") is None:
        raise InvalidJob(FIELD, f"revolute joint '{name}' needs <limit lower=... upper=...>")
    lower = float(_floats(lim.get("lower"), 1, (0.0,), f"joint '{name}' limit lower")[0])
    upper = float(_floats(lim.get("upper"), 1, (0.0,), f"joint '{name}' limit upper")[0])
    if not lower < upper:
        raise InvalidJob(FIELD, f"joint '{name}': limit lower {lower} is not below upper {upper}")
    return lower, upper


def _velocity_limit(lim: ET.Element | None, name: str) -> float:
    """A joint's ``<limit velocity>`` (rad/s); pi where it is absent or not positive."""
    velocity = float(
        _floats(
            lim.get("velocity") if lim is not None else None,
            1,
            (np.pi,),
            f"joint '{name}' limit velocity",
        )[0]
    )
    return velocity if velocity > 0 else np.pi


def link_shapes(
    link: ET.Element, element: str, frame: int, placement: Array, notes: list[str] | None
) -> list[LinkShape]:
    """One link's ``<collision>`` or ``<visual>`` primitives, placed by ``placement`` in
    ``frame``; a ``mesh`` (or anything else) is named in ``notes`` and skipped."""
    out: list[LinkShape] = []
    lname = link.get("name", "?")
    for k, col in enumerate(link.findall(element)):
        geom = col.find("geometry")
        if geom is None:
            continue
        T = placement @ _origin(col.find("origin"), f"link '{lname}' {element}")
        shape = next(iter(geom), None)
        if shape is None:
            continue
        where = f"link '{lname}' {shape.tag}"
        if shape.tag == "cylinder":
            r = float(_floats(shape.get("radius"), 1, (0.0,), where + " radius")[0])
            length = float(_floats(shape.get("length"), 1, (0.0,), where + " length")[0])
            size = np.array([r, length, 0.0])
        elif shape.tag == "sphere":
            r = float(_floats(shape.get("radius"), 1, (0.0,), where + " radius")[0])
            size = np.array([r, 0.0, 0.0])
        elif shape.tag == "box":
            size = _floats(shape.get("size"), 3, (0.0, 0.0, 0.0), where + " size")
        else:
            if notes is not None:
                notes.append(f"{lname}/{shape.tag}")
            continue
        out.append(LinkShape(frame, T, shape.tag, size, f"{lname}_{k}"))
    return out


def _enclosing_capsule(shape: LinkShape) -> Capsule:
    """The capsule the engine checks for a primitive: a cylinder's own axis and radius, a
    sphere as a capsule of zero length, a box along its longest edge, enclosing it."""
    if shape.kind == "cylinder":
        half = 0.5 * float(shape.size[1])
        a, b, radius = np.array([0, 0, -half]), np.array([0, 0, half]), float(shape.size[0])
    elif shape.kind == "sphere":
        a = b = np.zeros(3)
        radius = float(shape.size[0])
    else:
        axis = int(np.argmax(shape.size))
        others = np.delete(shape.size, axis)
        # Radius = half the diagonal of the cross-section; segment = the full long edge.
        radius = 0.5 * float(np.hypot(*others))
        a, b = np.zeros(3), np.zeros(3)
        a[axis], b[axis] = -0.5 * shape.size[axis], 0.5 * shape.size[axis]
    T = shape.pose
    return Capsule(
        shape.frame, T[:3, :3] @ a + T[:3, 3], T[:3, :3] @ b + T[:3, 3], radius, shape.name
    )


def _collision_capsules(
    link: ET.Element, frame: int, placement: Array, notes: list[str], shapes: list[LinkShape]
) -> list[Capsule]:
    """Capsules of one link's ``<collision>`` primitives, placed by ``placement`` in ``frame``.

    ``shapes`` gets the primitives to draw: the collision ones, or the visual ones of a link
    that has no collision primitive.
    """
    collision = link_shapes(link, "collision", frame, placement, notes)
    shapes += collision or link_shapes(link, "visual", frame, placement, None)
    return [_enclosing_capsule(s) for s in collision]


def _chain(joints: dict[str, _Joint], base_link: str, tip_link: str) -> list[_Joint]:
    """The joints from ``base_link`` to ``tip_link``, base first.

    Walks from the tip to its parents with a visited set, so it ends whatever the document
    (:func:`~engine.robots.urdf_bounds.check_urdf` refuses cycles before, but this walk does
    not rely on it).
    """
    path: list[_Joint] = []
    seen = {tip_link}
    link = tip_link
    while link != base_link:
        if link not in joints:
            raise InvalidJob(
                FIELD, f"no chain from '{base_link}' to '{tip_link}': '{link}' has no parent joint"
            )
        j = joints[link]
        path.append(j)
        link = j.parent
        if link in seen:
            raise InvalidJob(
                FIELD,
                f"no chain from '{base_link}' to '{tip_link}': the parent joints from "
                f"'{tip_link}' come back to '{link}', a cycle; a URDF must be a tree",
            )
        seen.add(link)
    path.reverse()
    return path


#: A joint as the chain walk gives it (the public name of :class:`_Joint`).
UrdfJoint = _Joint

#: Checks the chain's joints and returns the moving ones, base first (arguments: the path,
#: base link, tip link).
MovingJoints = Callable[[list[_Joint], str, str], list[_Joint]]


@dataclass(frozen=True)
class UrdfChain:
    """The chain between two links of a URDF that passed the bounds and pinocchio.

    Attributes:
        root: the ``<robot>`` element.
        links: ``<link>`` elements by name.
        joints: every joint of the document, by child link name.
        moving: the moving joints from base to tip, base first.
        chain: base link -> tip link, fixed joints folded (:func:`_fold_fixed_joints`).
        placements: where each link of the chain hangs: ``(link, frame, placement)``, base
            first, ``frame`` the number of moving joints before the link (0: the base link).
        lower, upper, velocity: the moving joints' limits (rad) and speeds (rad/s).
    """

    root: ET.Element
    links: dict[str, ET.Element]
    joints: dict[str, _Joint]
    moving: list[_Joint]
    chain: SerialChain
    placements: list[tuple[str, int, Array]]
    lower: Array
    upper: Array
    velocity: Array


def read_urdf_chain(
    urdf_xml: str,
    base_link: str,
    tip_link: str,
    max_bytes: int = 2_000_000,
    moving: MovingJoints | None = None,
) -> UrdfChain:
    """The chain ``base_link`` -> ``tip_link`` of untrusted URDF text: bounds first
    (:func:`engine.robots.urdf_bounds.check_urdf`), then pinocchio, then the walk from
    ``tip_link`` up to ``base_link``, whose joints ``moving`` checks (an arm's 6 or 7 revolute
    joints, :func:`_revolute_joints`, by default; a positioner passes its own count).

    Raises:
        InvalidJob: field ``robot.urdf`` (what :func:`load_urdf_robot` lists), or what
            ``moving`` raises.
    """
    checked = check_urdf(urdf_xml, base_link, tip_link, max_bytes)
    try:
        pin.buildModelFromXML(urdf_xml)
    except (RuntimeError, ValueError) as exc:  # pinocchio states its reason in the message
        raise InvalidJob(FIELD, f"pinocchio cannot read this URDF: {exc}") from None

    joints = _parse_joints(checked.root)
    path = _chain(joints, base_link, tip_link)
    movers = (moving or _revolute_joints)(path, base_link, tip_link)
    chain, placements = _fold_fixed_joints(path, base_link)
    lo, hi, vel = _joint_limits(movers)
    return UrdfChain(checked.root, checked.links, joints, movers, chain, placements, lo, hi, vel)


def load_urdf_robot(
    urdf_xml: str,
    base_link: str = "base_link",
    tip_link: str = "tool0",
    robot_id: str = "custom",
    max_bytes: int = 2_000_000,
    closed_form: bool = True,
) -> RobotModel:
    """Build a :class:`RobotModel` from URDF text for the chain ``base_link`` -> ``tip_link``.

    The text is checked by :func:`engine.robots.urdf_bounds.check_urdf` first (size, entity
    declarations, XML nesting, link / joint counts, tree shape and depth, ``tip_link`` below
    ``base_link``), then read by pinocchio, then walked from ``tip_link`` up to ``base_link``.

    IK: the closed form of the UR or OPW family where
    :func:`~engine.kinematics.closed_form.fit_closed_form` identifies the chain as one (with
    the family's singular joints, reach and closed-form det J, as the catalog gives them), else
    the numerical IK; ``closed_form=False`` always takes the numerical IK. ``source`` names
    which, and why no closed form fitted.

    Raises:
        InvalidJob: field ``robot.urdf``, when the text is too large, not XML, beyond the bounds
            of :mod:`engine.robots.urdf_bounds`, not a URDF pinocchio accepts, names a link that
            does not exist (the message lists the links), has no path between the links, has a
            prismatic / planar / floating joint on it, or does not have 6 or 7 revolute joints
            on it.
    """
    read = read_urdf_chain(urdf_xml, base_link, tip_link, max_bytes)
    root, chain, lo, hi, vel = read.root, read.chain, read.lower, read.upper, read.velocity
    names = [j.name for j in read.moving]
    capsules, shapes, notes = _collision_shapes(read.links, read.placements)
    source = f"URDF robot '{root.get('name', '')}', chain {base_link} -> {tip_link}"
    if notes:
        source += f"; collision meshes ignored (no capsule): {', '.join(notes)}"
    fitted = fit_closed_form(chain, lo, hi) if closed_form else None
    ik: ClosedFormSolver | NumericalIKSolver
    if fitted is not None and fitted.fit is not None:
        fit = fitted.fit
        solver = fitted_solver(fit, chain, lo, hi)
        ik, det_jacobian = solver, solver.det_jacobian
        singular, reach = singular_and_reach(fit.params, fit.to_controller)
        source += (
            f"; closed-form {fit.family.upper()} IK (fitted, FK checked to {FIT_TOL:g}: "
            f"{fit.describe()})"
        )
    else:
        pin_model = build_pinocchio_model(chain, lo, hi, vel, names)
        ik, det_jacobian = NumericalIKSolver(pin_model, chain=chain), None
        singular, reach = {}, _reach(chain)
        why = (
            "; ".join(f"not {k.upper()}: {v}" for k, v in fitted.refused.items())
            if fitted is not None
            else "closed form not asked for"
        )
        source += f"; numerical IK ({why})"
    pairs = (
        self_collision_pairs(chain, capsules, lo, hi) if capsules else np.zeros((0, 2), dtype=int)
    )
    return RobotModel(
        id=robot_id,
        name=root.get("name", robot_id),
        chain=chain,
        lower=lo,
        upper=hi,
        velocity=vel,
        capsules=capsules,
        self_pairs=pairs,
        ik=ik,
        singular_joints=singular,
        reach=reach,
        vendor="",
        source=source,
        joint_names=tuple(names),
        shapes=shapes,
        det_jacobian=det_jacobian,
    )


def moving_joints(path: list[_Joint]) -> list[_Joint]:
    """The moving joints of the chain ``path``, base first: :class:`InvalidJob` unless every
    joint on it is revolute, continuous or fixed."""
    bad = [
        f"{j.name} ({j.type})" for j in path if j.type not in ("revolute", "continuous", "fixed")
    ]
    if bad:
        raise InvalidJob(
            FIELD,
            f"only revolute, continuous and fixed joints are supported; found {', '.join(bad)}",
        )
    return [j for j in path if j.type != "fixed"]


def _revolute_joints(path: list[_Joint], base_link: str, tip_link: str) -> list[_Joint]:
    """The moving joints of the chain ``path``, base first: :class:`InvalidJob` unless every
    joint on it is revolute, continuous or fixed and 6 or 7 of them move (the optimiser's
    6 x n Jacobian must have full row rank)."""
    moving = moving_joints(path)
    if len(moving) not in (6, 7):
        raise InvalidJob(
            FIELD,
            f"the chain '{base_link}' -> '{tip_link}' has {len(moving)} revolute joints "
            f"({', '.join(j.name for j in moving) or 'none'}); the optimiser needs a 6 x n Jacobian "
            "of full rank, so 6 or 7 are required",
        )
    return moving


def _joint_limits(moving: list[_Joint]) -> tuple[Array, Array, Array]:
    """Lower and upper position limits (rad) and velocity limits (rad/s) of the moving joints,
    base first, as :func:`_parse_joints` read them."""
    lower = np.array([j.lower for j in moving])
    upper = np.array([j.upper for j in moving])
    return lower, upper, np.array([j.velocity for j in moving])


def _fold_fixed_joints(
    path: list[_Joint], base_link: str
) -> tuple[SerialChain, list[tuple[str, int, Array]]]:
    """The serial chain of ``path``, fixed joints folded into the placement of the next moving
    joint (or into the flange), and where each link of the path hangs: ``(link, frame,
    placement)``, base first, ``frame`` the index of the last moving joint before the link (0
    for the base) and ``placement`` the link's fixed offset in that joint's frame."""
    origins, axes = [], []
    pending = np.eye(4)
    placements = [(base_link, 0, np.eye(4))]
    for j in path:
        if j.type == "fixed":
            pending = pending @ j.origin
        else:
            origins.append(pending @ j.origin)
            axes.append(j.axis)
            pending = np.eye(4)
        placements.append((j.child, len(origins), pending))
    chain = SerialChain(origins=np.array(origins), axes=np.array(axes), flange=pending)
    return chain, placements


def _collision_shapes(
    links: dict[str, ET.Element], placements: list[tuple[str, int, Array]]
) -> tuple[tuple[Capsule, ...], tuple[LinkShape, ...], list[str]]:
    """The capsules of the links' collision primitives (:func:`_collision_capsules`), the
    shapes to draw, and the link / element names of the collision meshes skipped, for the
    links placed as :func:`_fold_fixed_joints` places them."""
    capsules: list[Capsule] = []
    shapes: list[LinkShape] = []
    notes: list[str] = []
    for link, frame, placement in placements:
        capsules += _collision_capsules(links[link], frame, placement, notes, shapes)
    return tuple(capsules), tuple(shapes), notes


def _reach(chain: SerialChain) -> float:
    """The arm's reach bound: the lengths of the joint offsets after the first and the
    flange's, added."""
    return float(
        sum(np.linalg.norm(o[:3, 3]) for o in chain.origins[1:])
        + np.linalg.norm(chain.flange[:3, 3])
    )
