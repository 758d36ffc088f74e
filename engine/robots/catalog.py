"""Catalog of real arms, built from published kinematic parameters.

Every entry says in ``source`` where its numbers come from. Kinematics and joint limits are
facts copied from the vendors' DH tables and the ROS-Industrial support packages; the collision
capsules are an engineering approximation sized to the link outlines of the datasheet drawings
(vendors publish no capsule sizes), placed on the kinematic skeleton.

Frames (REP-199, docs/architecture.md): the chain runs from the controller's base frame to tool0.

* UR arms: base = DH frame 0, tool0 = DH frame 6.
* OPW arms: base = the opw_kinematics base (ROS-I ``base_link``, foot of the robot) except where
  the ROS-I description puts the controller's ``base`` elsewhere (Staubli: World at the shoulder
  height, 0.478 m up, so c1 is taken relative to it); tool0 = the opw_kinematics flange frame
  (z out of the flange), which is the controller's flange frame for the parameter sets used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from engine.errors import RobotNotFound
from engine.kinematics.chain import SerialChain
from engine.kinematics.opw import OPWParameters, OPWSolver, opw_chain, wrap_to_pi
from engine.kinematics.ur import URParameters, URSolver, ur_chain
from engine.robots.model import Capsule, RobotModel
from engine.segments import segment_distance
from engine.transforms import Array

DEG = np.pi / 180.0


@dataclass(frozen=True)
class CatalogEntry:
    """Published numbers of one arm; :func:`load_robot` turns it into a :class:`RobotModel`.

    Attributes:
        id, name, vendor, source: identification and provenance.
        params: OPW or UR kinematic parameters.
        lower, upper: joint limits (rad); velocity: joint speed limits (rad/s).
        radii: capsule radii (m) by link: base, link1 (shoulder), upper_arm, elbow, forearm,
            wrist, flange.
        floor_z: z of the mounting face in the base frame (where the base capsule starts).
        joint_names: controller joint names (ROS-I names).
        ur_offsets: UR only: (shoulder offset, forearm plane offset) along the joint axes (m).
    """

    id: str
    name: str
    vendor: str
    source: str
    params: OPWParameters | URParameters
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    radii: dict[str, float]
    floor_z: float = 0.0
    joint_names: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 7))
    ur_offsets: tuple[float, float] = (0.0, 0.0)


_UR_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
_UR_DH_SOURCE = (
    "DH table: Universal Robots, 'DH parameters for calculations of kinematics and dynamics' "
    "(universal-robots.com support article); joint limits and speeds: "
    "UniversalRobots/Universal_Robots_ROS2_Description config/{m}/joint_limits.yaml (elbow "
    "limited to +-180 deg there, as on the real arm's self-collision); link offsets: "
    "config/{m}/physical_parameters.yaml; capsule radii approximated from the datasheet drawing"
)
_UR_LIMIT = (2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi)
_UR_SMALL_RADII = {
    "base": 0.076,
    "link1": 0.062,
    "upper_arm": 0.056,
    "elbow": 0.05,
    "forearm": 0.045,
    "wrist": 0.045,
    "flange": 0.04,
}
_UR_LARGE_RADII = {
    "base": 0.095,
    "link1": 0.078,
    "upper_arm": 0.075,
    "elbow": 0.062,
    "forearm": 0.058,
    "wrist": 0.05,
    "flange": 0.045,
}

_ENTRIES: dict[str, CatalogEntry] = {
    e.id: e
    for e in (
        CatalogEntry(
            id="ur5",
            name="Universal Robots UR5 (CB3)",
            vendor="Universal Robots",
            source=_UR_DH_SOURCE.format(m="ur5") + "; forearm offset 0.13585 - 0.1197 from "
            "ros-industrial/universal_robot ur5 joint origins",
            params=URParameters(
                d1=0.089159, a2=-0.425, a3=-0.39225, d4=0.10915, d5=0.09465, d6=0.0823
            ),
            lower=tuple(-v for v in _UR_LIMIT),
            upper=_UR_LIMIT,
            velocity=(180 * DEG,) * 6,
            radii=_UR_SMALL_RADII,
            joint_names=_UR_JOINTS,
            ur_offsets=(0.13585, 0.01615),
        ),
        CatalogEntry(
            id="ur10",
            name="Universal Robots UR10 (CB3)",
            vendor="Universal Robots",
            source=_UR_DH_SOURCE.format(m="ur10"),
            params=URParameters(
                d1=0.1273, a2=-0.612, a3=-0.5723, d4=0.163941, d5=0.1157, d6=0.0922
            ),
            lower=tuple(-v for v in _UR_LIMIT),
            upper=_UR_LIMIT,
            velocity=(120 * DEG, 120 * DEG, 180 * DEG, 180 * DEG, 180 * DEG, 180 * DEG),
            radii=_UR_LARGE_RADII,
            joint_names=_UR_JOINTS,
            ur_offsets=(0.176, 0.039),
        ),
        CatalogEntry(
            id="ur5e",
            name="Universal Robots UR5e",
            vendor="Universal Robots",
            source=_UR_DH_SOURCE.format(m="ur5e"),
            params=URParameters(d1=0.1625, a2=-0.425, a3=-0.3922, d4=0.1333, d5=0.0997, d6=0.0996),
            lower=tuple(-v for v in _UR_LIMIT),
            upper=_UR_LIMIT,
            velocity=(180 * DEG,) * 6,
            radii=_UR_SMALL_RADII,
            joint_names=_UR_JOINTS,
            ur_offsets=(0.138, 0.007),
        ),
        CatalogEntry(
            id="ur10e",
            name="Universal Robots UR10e",
            vendor="Universal Robots",
            source=_UR_DH_SOURCE.format(m="ur10e"),
            params=URParameters(
                d1=0.1807, a2=-0.6127, a3=-0.57155, d4=0.17415, d5=0.11985, d6=0.11655
            ),
            lower=tuple(-v for v in _UR_LIMIT),
            upper=_UR_LIMIT,
            velocity=(120 * DEG, 120 * DEG, 180 * DEG, 180 * DEG, 180 * DEG, 180 * DEG),
            radii=_UR_LARGE_RADII,
            joint_names=_UR_JOINTS,
            ur_offsets=(0.1762, 0.0393),
        ),
        CatalogEntry(
            id="kuka_kr6_r900",
            name="KUKA KR 6 R900 sixx (KR AGILUS)",
            vendor="KUKA",
            source="Lengths: ros-industrial/kuka_experimental kuka_kr6_support/urdf/"
            "kr6r900sixx_macro.xacro joint origins (a1 0.025, c1 0.400, c2 0.455, a2 -0.035, "
            "c3 0.420, c4 0.080); offsets and sign corrections of the same family's "
            "config/opw_kinematics_kr6r700sixx.yaml ([0,-90deg,0,0,0,0], [-1,1,1,-1,1,-1]); "
            "limits and speeds: kr6r900sixx_macro.xacro; capsule radii approximated from the "
            "KR AGILUS sixx datasheet drawing",
            params=OPWParameters(
                a1=0.025,
                a2=-0.035,
                b=0.0,
                c1=0.400,
                c2=0.455,
                c3=0.420,
                c4=0.080,
                offsets=(0.0, -np.pi / 2, 0.0, 0.0, 0.0, 0.0),
                sign_corrections=(-1, 1, 1, -1, 1, -1),
            ),
            lower=(-170 * DEG, -190 * DEG, -120 * DEG, -185 * DEG, -120 * DEG, -350 * DEG),
            upper=(170 * DEG, 45 * DEG, 156 * DEG, 185 * DEG, 120 * DEG, 350 * DEG),
            velocity=(360 * DEG, 300 * DEG, 360 * DEG, 381 * DEG, 388 * DEG, 615 * DEG),
            radii={
                "base": 0.10,
                "link1": 0.085,
                "upper_arm": 0.065,
                "elbow": 0.06,
                "forearm": 0.05,
                "wrist": 0.045,
                "flange": 0.035,
            },
            joint_names=tuple(f"joint_a{i}" for i in range(1, 7)),
        ),
        CatalogEntry(
            id="abb_irb2400",
            name="ABB IRB 2400/10",
            vendor="ABB",
            source="OPW parameters: Jmeyer1292/opw_kinematics include/opw_kinematics/"
            "opw_parameters_examples.h makeIrb2400_10 (tested there against IKFast); limits and "
            "speeds: ros-industrial/abb abb_irb2400_support/urdf/irb2400_macro.xacro; capsule "
            "radii approximated from the IRB 2400 product specification drawing",
            params=OPWParameters(
                a1=0.100,
                a2=-0.135,
                b=0.0,
                c1=0.615,
                c2=0.705,
                c3=0.755,
                c4=0.085,
                offsets=(0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0),
            ),
            lower=(-3.1416, -1.7453, -1.0472, -3.49, -2.0944, -6.9813),
            upper=(3.1416, 1.9199, 1.1345, 3.49, 2.0944, 6.9813),
            velocity=(2.618, 2.618, 2.618, 6.2832, 6.2832, 7.854),
            radii={
                "base": 0.22,
                "link1": 0.16,
                "upper_arm": 0.11,
                "elbow": 0.11,
                "forearm": 0.085,
                "wrist": 0.075,
                "flange": 0.05,
            },
        ),
        CatalogEntry(
            id="fanuc_m10ia",
            name="FANUC M-10iA",
            vendor="FANUC",
            source="OPW parameters: ros-industrial/fanuc fanuc_m10ia_support/config/"
            "opw_parameters_m10ia.yaml; limits and speeds: fanuc_m10ia_support/urdf/"
            "m10ia_macro.xacro (ROS-I joint convention: J3 not coupled to J2); base = ROS-I "
            "base_link; capsule radii approximated from the M-10iA datasheet drawing",
            params=OPWParameters(
                a1=0.15,
                a2=-0.20,
                b=0.0,
                c1=0.45,
                c2=0.60,
                c3=0.64,
                c4=0.10,
                offsets=(0.0, 0.0, -np.pi / 2, 0.0, 0.0, np.pi),
                sign_corrections=(1, 1, -1, -1, -1, -1),
            ),
            lower=(-3.14, -1.57, -3.14, -3.31, -3.31, -6.28),
            upper=(3.14, 2.79, 4.61, 3.31, 3.31, 6.28),
            velocity=(3.67, 3.32, 3.67, 6.98, 6.98, 10.47),
            radii={
                "base": 0.17,
                "link1": 0.13,
                "upper_arm": 0.09,
                "elbow": 0.09,
                "forearm": 0.075,
                "wrist": 0.065,
                "flange": 0.045,
            },
        ),
        CatalogEntry(
            id="staubli_tx2_90",
            name="Staubli TX2-90",
            vendor="Staubli",
            source="OPW parameters: ros-industrial/staubli_experimental staubli_tx2_90_support/"
            "config/opw_parameters_tx2_90.yaml (c1 0.478 above base_link); base = the ROS-I "
            "'base' frame (Staubli World), 0.478 above base_link per urdf/tx2_90_macro.xacro, "
            "so c1 = 0 here and the foot is at z = -0.478; limits and speeds: tx2_90_macro.xacro; "
            "capsule radii approximated from the TX2-90 datasheet drawing",
            params=OPWParameters(a1=0.05, a2=0.0, b=0.05, c1=0.0, c2=0.425, c3=0.425, c4=0.100),
            lower=(-180 * DEG, -130 * DEG, -145 * DEG, -270 * DEG, -115 * DEG, -270 * DEG),
            upper=(180 * DEG, 147.5 * DEG, 145 * DEG, 270 * DEG, 140 * DEG, 270 * DEG),
            velocity=(400 * DEG, 400 * DEG, 430 * DEG, 540 * DEG, 475 * DEG, 760 * DEG),
            radii={
                "base": 0.13,
                "link1": 0.11,
                "upper_arm": 0.085,
                "elbow": 0.08,
                "forearm": 0.065,
                "wrist": 0.055,
                "flange": 0.04,
            },
            floor_z=-0.478,
        ),
    )
}


def robot_ids() -> list[str]:
    """Ids of every arm in the catalog, sorted."""
    return sorted(_ENTRIES)


def catalog_entry(robot_id: str) -> CatalogEntry:
    """The published numbers of ``robot_id``; raises :class:`RobotNotFound` listing known ids."""
    try:
        return _ENTRIES[robot_id]
    except KeyError:
        raise RobotNotFound(robot_id, robot_ids()) from None


def _opw_capsules(p: OPWParameters, r: dict[str, float], floor_z: float) -> tuple[Capsule, ...]:
    """Capsules on the OPW link frames of :func:`opw_chain` (the paper's frames)."""
    column_top = 0.5 * (floor_z + p.c1)
    v = np.array
    return (
        Capsule(0, v([0.0, 0.0, floor_z]), v([0.0, 0.0, column_top]), r["base"], "base"),
        Capsule(1, v([0.0, 0.0, column_top]), v([p.a1, p.b, p.c1]), r["link1"], "link1"),
        Capsule(2, v([0.0, 0.0, 0.0]), v([0.0, 0.0, p.c2]), r["upper_arm"], "upper_arm"),
        Capsule(3, v([0.0, 0.0, 0.0]), v([p.a2, 0.0, 0.0]), r["elbow"], "elbow"),
        Capsule(
            4,
            v([0.0, 0.0, 0.0]),
            v([0.0, 0.0, max(p.c3 - r["wrist"], 0.0)]),
            r["forearm"],
            "forearm",
        ),
        Capsule(5, v([0.0, 0.0, 0.0]), v([0.0, 0.0, 0.0]), r["wrist"], "wrist"),
        Capsule(6, v([0.0, 0.0, -0.5 * p.c4]), v([0.0, 0.0, 0.0]), r["flange"], "flange"),
    )


def _ur_capsules(
    p: URParameters, r: dict[str, float], offsets: tuple[float, float]
) -> tuple[Capsule, ...]:
    """Capsules on the link frames of :func:`ur_chain` (link i = DH frame i-1 turned by q_i).

    The upper arm runs ``shoulder_offset`` along the shoulder axis from the DH line, the forearm
    ``forearm offset`` along the elbow axis; both axes are z of their frames.
    """
    sh, fo = offsets
    v = np.array
    return (
        Capsule(0, v([0.0, 0.0, 0.0]), v([0.0, 0.0, p.d1]), r["base"], "base"),
        # Shoulder housing along the shoulder axis, which is -y of link 1 (Rx(pi/2) of DH frame 1).
        Capsule(1, v([0.0, 0.0, p.d1]), v([0.0, -sh, p.d1]), r["link1"], "shoulder"),
        Capsule(2, v([0.0, 0.0, sh]), v([p.a2, 0.0, sh]), r["upper_arm"], "upper_arm"),
        Capsule(3, v([0.0, 0.0, fo]), v([p.a3, 0.0, fo]), r["forearm"], "forearm"),
        Capsule(4, v([0.0, 0.0, fo]), v([0.0, 0.0, p.d4]), r["wrist"], "wrist_1"),
        Capsule(5, v([0.0, 0.0, 0.0]), v([0.0, 0.0, p.d5]), r["wrist"], "wrist_2"),
        Capsule(6, v([0.0, 0.0, 0.0]), v([0.0, 0.0, p.d6]), r["flange"], "wrist_3"),
    )


NEAR_ALWAYS = 0.05


def self_collision_pairs(
    chain: SerialChain,
    capsules: tuple[Capsule, ...],
    lower: Array,
    upper: Array,
    samples: int = 4000,
) -> Array:
    """Capsule pairs to check for self collision, ``(P, 2)``.

    Pairs on the same or adjacent link frames are left out (their joint keeps them in contact by
    construction), and so are pairs that, over ``samples`` seeded configurations drawn uniformly
    within the limits, never get more than ``NEAR_ALWAYS`` apart (they always touch, the paper's
    "link sections always in contact") or keep a constant distance (a capsule centred on the
    joint axis that moves it, such as a UR upper arm against the base: no joint motion or
    placement changes that gap, so checking it against the safe distance would only make every
    placement infeasible).
    """
    rng = np.random.default_rng(20240601)
    q = rng.uniform(lower, upper, size=(samples, chain.n_joints))
    F = chain.frames(q)

    def world(c: Capsule) -> tuple[Array, Array]:
        Fc = F[:, c.frame]
        return (
            np.einsum("nij,j->ni", Fc[:, :3, :3], c.p0) + Fc[:, :3, 3],
            np.einsum("nij,j->ni", Fc[:, :3, :3], c.p1) + Fc[:, :3, 3],
        )

    ends = [world(c) for c in capsules]
    pairs = []
    for i in range(len(capsules)):
        for j in range(i + 1, len(capsules)):
            if abs(capsules[i].frame - capsules[j].frame) < 2:
                continue
            dist = segment_distance(*ends[i], *ends[j]) - capsules[i].radius - capsules[j].radius
            if np.max(dist) > NEAR_ALWAYS and np.ptp(dist) > 1e-3:
                pairs.append((i, j))
    return np.array(pairs, dtype=int).reshape(-1, 2)


def singular_and_reach(
    p: OPWParameters | URParameters, to_controller: Callable[[Array], Array] | None = None
) -> tuple[dict[int, float], float]:
    """Joint index (0-based) -> singular value, and the shoulder-centred reach radius, of an
    arm of the OPW or UR family: the wrist at theta5 = 0 (axes 4 and 6 aligned) and the elbow
    stretched (OPW: theta3 = -atan2(a2, c3); UR: theta3 = 0). ``to_controller`` maps the
    family's joint angles to the arm's joint values (default: the parameters' own, OPW's
    offsets and signs; the identity for UR); a URDF arm fitted to the family passes its fit's.
    Reach: OPW ``c2 + hypot(a2, c3) + c4``; UR ``hypot(|a2| + |a3| + hypot(d5, d6), d4)``."""
    if isinstance(p, OPWParameters):
        theta = np.array([0.0, 0.0, -np.arctan2(p.a2, p.c3), 0.0, 0.0, 0.0])
        reach = float(p.c2 + np.hypot(p.a2, p.c3) + p.c4)
        convert = p.to_controller if to_controller is None else to_controller
    else:
        theta = np.zeros(6)
        reach = float(np.hypot(abs(p.a2) + abs(p.a3) + np.hypot(p.d5, p.d6), p.d4))
        convert = to_controller or (lambda t: t)
    q = wrap_to_pi(convert(theta))
    return {4: float(q[4]), 2: float(q[2])}, reach


@cache
def load_robot(robot_id: str) -> RobotModel:
    """The :class:`RobotModel` of a catalog arm (cached); raises :class:`RobotNotFound`."""
    entry = catalog_entry(robot_id)
    lower, upper = np.array(entry.lower), np.array(entry.upper)
    if isinstance(entry.params, OPWParameters):
        chain = opw_chain(entry.params)
        ik = OPWSolver(entry.params, lower, upper)
        capsules = _opw_capsules(entry.params, entry.radii, entry.floor_z)
    else:
        chain = ur_chain(entry.params)
        ik = URSolver(entry.params, lower, upper)
        capsules = _ur_capsules(entry.params, entry.radii, entry.ur_offsets)
    singular, reach = singular_and_reach(entry.params)
    return RobotModel(
        id=entry.id,
        name=entry.name,
        chain=chain,
        lower=lower,
        upper=upper,
        velocity=np.array(entry.velocity),
        capsules=capsules,
        self_pairs=self_collision_pairs(chain, capsules, lower, upper),
        ik=ik,
        singular_joints=singular,
        reach=reach,
        vendor=entry.vendor,
        source=entry.source,
        joint_names=entry.joint_names,
        det_jacobian=ik.det_jacobian,
    )


def describe(robot_id: str) -> dict[str, object]:
    """Plain-data summary of a catalog arm for a ``cellplace robots`` listing."""
    entry = catalog_entry(robot_id)
    _, reach = singular_and_reach(entry.params)
    kind = "opw" if isinstance(entry.params, OPWParameters) else "ur"
    return {
        "id": entry.id,
        "name": entry.name,
        "vendor": entry.vendor,
        "kinematics": kind,
        "joints": [
            {"name": n, "lower": lo, "upper": hi, "velocity": v}
            for n, lo, hi, v in zip(entry.joint_names, entry.lower, entry.upper, entry.velocity)
        ],
        "reach": reach,
        "source": entry.source,
    }
