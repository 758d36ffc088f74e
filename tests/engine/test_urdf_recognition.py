"""URDF arms of UR or OPW kinematics get the catalog's closed form; others the numerical IK.

A catalog arm written as URDF must come back with the catalog's solver and parameters, and the
same IK answers on every branch; the same arm re-expressed (another base frame, link frames
turned and slid along their axes, axes flipped, zero offsets, another tool0) still fits; a
near miss of 1e-6 or a seventh joint does not.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine import solve_job
from engine.kinematics.chain import SerialChain
from engine.kinematics.closed_form import (
    ClosedFormFit,
    FittedSolver,
    check_fit,
    fit_closed_form,
)
from engine.kinematics.numerical import NumericalIKSolver
from engine.kinematics.opw import OPWParameters, wrap_to_pi
from engine.robots.catalog import load_robot, robot_ids
from engine.robots.model import RobotModel
from engine.robots.urdf import load_urdf_robot
from engine.transforms import axis_angle_to_matrix, homogeneous, matrix_to_rpy
from schemas.job import parse_job

ROOT = Path(__file__).resolve().parents[2]
UR_IDS = [r for r in robot_ids() if r.startswith("ur")]


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(f"{v:.17g}" for v in T[:3, 3])
    rpy = " ".join(f"{v:.17g}" for v in matrix_to_rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def chain_urdf(chain: SerialChain, lower: np.ndarray, upper: np.ndarray, name: str = "arm") -> str:
    """A chain written as URDF: base_link, link_1 .. link_n (a small cylinder each), tool0."""
    parts = ['<?xml version="1.0"?>', f'<robot name="{name}">', '<link name="base_link"/>']
    parent = "base_link"
    for i in range(chain.n_joints):
        child = f"link_{i + 1}"
        axis = " ".join(f"{v:.17g}" for v in chain.axes[i])
        parts.append(
            f'<link name="{child}"><collision><geometry><cylinder radius="0.04" length="0.1"/>'
            "</geometry></collision></link>"
        )
        parts.append(
            f'<joint name="joint_{i + 1}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/>{_origin(chain.origins[i])}<axis xyz="{axis}"/>'
            f'<limit lower="{float(lower[i])!r}" upper="{float(upper[i])!r}" effort="1" '
            'velocity="3.0"/></joint>'
        )
        parent = child
    parts.append('<link name="tool0"/>')
    parts.append(
        f'<joint name="flange" type="fixed"><parent link="{parent}"/><child link="tool0"/>'
        f"{_origin(chain.flange)}</joint>"
    )
    return "\n".join([*parts, "</robot>"])


def catalog_urdf(robot_id: str) -> tuple[str, RobotModel]:
    """A catalog arm as URDF (as deploy/warm_numba.py's catalog_as_urdf writes it) and the arm."""
    m = load_robot(robot_id)
    return chain_urdf(m.chain, m.lower, m.upper, f"{robot_id}_urdf"), m


def _rigid(rng: np.random.Generator, scale: float = 0.3) -> np.ndarray:
    axis = rng.normal(size=3)
    return homogeneous(
        axis_angle_to_matrix(axis / np.linalg.norm(axis), rng.uniform(-np.pi, np.pi)),
        rng.uniform(-scale, scale, 3),
    )


def re_expressed(
    chain: SerialChain, sign: np.ndarray, offset: np.ndarray, seed: int
) -> tuple[SerialChain, np.ndarray, np.ndarray]:
    """The same arm another URDF would write: ``T'(q) = B T(sign q - offset) E`` with random
    ``B`` (its origin on axis 1) and ``E``, and every link frame turned at random and slid
    along its joint axis (``G = Tr(lambda a) R``: ``G^-1 Rot(a, q) G = Rot(R^T a, q)``).
    Returns the chain, B and E."""
    rng = np.random.default_rng(seed)
    n = chain.n_joints
    origins = np.array(
        [
            chain.origins[i]
            @ homogeneous(axis_angle_to_matrix(chain.axes[i], -offset[i]), np.zeros(3))
            for i in range(n)
        ]
    )
    axes = chain.axes * sign[:, None]
    B = _rigid(rng)
    a1 = B[:3, :3] @ axes[0]
    B[:3, 3] -= (B[:3, 3] @ a1) * a1  # the base origin's foot on axis 1 is B's origin
    E = _rigid(rng, 0.05)
    origins[0] = B @ origins[0]
    flange = chain.flange @ E
    G = [np.eye(4)]
    for i in range(n):
        axis = rng.normal(size=3)
        R = axis_angle_to_matrix(axis / np.linalg.norm(axis), rng.uniform(-np.pi, np.pi))
        G.append(homogeneous(R, rng.uniform(-0.2, 0.2) * axes[i]))
    new_origins = np.array([np.linalg.inv(G[i]) @ origins[i] @ G[i + 1] for i in range(n)])
    new_axes = np.array([G[i + 1][:3, :3].T @ axes[i] for i in range(n)])
    return SerialChain(new_origins, new_axes, np.linalg.inv(G[n]) @ flange), B, E


def _poses(m: RobotModel, n: int = 60, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Flange poses of random joints within the limits, and the last few moved out of reach."""
    q = np.random.default_rng(seed).uniform(m.lower, m.upper, size=(n, m.n_joints))
    T = m.chain.forward(q)
    T[-5:, :3, 3] *= 10.0
    return q, T


def _same_joints(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> None:
    """Equal mod 2 pi to ``tol``, NaN where the other is NaN."""
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(a)
    assert np.max(np.abs(wrap_to_pi(a[ok] - b[ok])), initial=0.0) < tol


@pytest.mark.parametrize("robot_id", robot_ids())
def test_a_catalog_arm_written_as_urdf_gets_the_catalog_closed_form(robot_id: str) -> None:
    urdf, cat = catalog_urdf(robot_id)
    robot = load_urdf_robot(urdf)
    family = "OPW" if isinstance(cat.ik.params, OPWParameters) else "UR"
    assert type(robot.ik) is type(cat.ik)
    assert f"closed-form {family} IK (fitted, FK checked to 1e-09" in robot.source
    for k, v in vars(cat.ik.params).items():
        np.testing.assert_allclose(getattr(robot.ik.params, k), v, rtol=0.0, atol=1e-12)
    assert robot.ik.branches == cat.ik.branches and robot.ik.tol == 0.0
    assert robot.ik.per_row_branches
    assert [robot.ik.wrist_twin(b) for b in range(8)] == [cat.ik.wrist_twin(b) for b in range(8)]
    assert robot.singular_joints.keys() == cat.singular_joints.keys()
    for j, v in cat.singular_joints.items():
        assert float(wrap_to_pi(np.array(robot.singular_joints[j] - v))) == pytest.approx(
            0, abs=1e-12
        )
    assert robot.reach == pytest.approx(cat.reach, abs=1e-12)

    q, T = _poses(cat)
    branches = np.arange(len(T)) % 8
    for b in range(8):
        q_urdf, res_urdf = robot.ik.solve(T, b)
        q_cat, res_cat = cat.ik.solve(T, b)
        _same_joints(q_urdf, q_cat)
        np.testing.assert_allclose(res_urdf, res_cat, rtol=0.0, atol=1e-9)
    paths = T[:56].reshape(7, 8, 4, 4)
    _same_joints(
        robot.ik.solve_paths(paths, branches[:7])[0], cat.ik.solve_paths(paths, branches[:7])[0]
    )
    _same_joints(robot.ik.solve(T, branches)[0], cat.ik.solve(T, branches)[0])
    assert robot.det_jacobian is not None and cat.det_jacobian is not None
    np.testing.assert_allclose(robot.det_jacobian(q), cat.det_jacobian(q), rtol=1e-9, atol=1e-12)
    for k in (0, 1, 2):
        a, b = robot.ik.all_solutions(T[k]), cat.ik.all_solutions(T[k])
        assert a.shape == b.shape
        _same_joints(a, b)


@pytest.mark.parametrize(
    ("robot_id", "seed"),
    [("ur5", 1), ("ur10e", 2), ("kuka_kr6_r900", 3), ("fanuc_m10ia", 4), ("abb_irb2400", 5)],
)
def test_the_same_arm_written_in_other_frames_still_gets_its_closed_form(
    robot_id: str, seed: int
) -> None:
    """Joints flipped and offset (by under 1 rad: a larger wrist offset would fit as the
    other wrist, the same arm, with branches b and b ^ 4 swapped), the base and tool0 moved,
    every link frame turned and slid along its axis: the fit finds the catalog's parameters
    and every branch answers as the catalog's, mapped to these joints."""
    cat = load_robot(robot_id)
    rng = np.random.default_rng(seed)
    sign = rng.choice([-1.0, 1.0], size=6)
    offset = rng.uniform(-1.0, 1.0, size=6)
    chain, B, E = re_expressed(cat.chain, sign, offset, seed)
    # Joint limits follow the joints: q = (theta + offset) * sign.
    ends = (np.stack([cat.lower, cat.upper]) + offset) * sign
    lower, upper = ends.min(axis=0), ends.max(axis=0)
    robot = load_urdf_robot(chain_urdf(chain, lower, upper))
    assert isinstance(robot.ik, FittedSolver), robot.source
    fit = robot.ik.fit
    for k, v in vars(cat.ik.params).items():
        # tool0's slide along axis 6 is in E here and in the flange length c4 / d6 there.
        if k not in ("offsets", "sign_corrections", "c4", "d6"):
            assert getattr(fit.params, k) == pytest.approx(v, abs=1e-9), k

    q_cat, T_cat = _poses(cat, seed=seed)
    T = B @ T_cat @ E
    for b in range(8):
        expected, _ = cat.ik.solve(T_cat, b)
        got, _ = robot.ik.solve(T, b)
        _same_joints(got, (expected + offset) * sign)
    q = (q_cat + offset) * sign
    det_cat = cat.det_jacobian(q_cat) * np.prod(sign)
    np.testing.assert_allclose(robot.det_jacobian(q), det_cat, rtol=1e-9, atol=1e-12)
    J = robot.chain.jacobian(q)
    np.testing.assert_allclose(robot.det_jacobian(q), np.linalg.det(J), rtol=1e-7, atol=1e-10)


def _ur5_with_wrist_offset(dx: float) -> tuple[SerialChain, RobotModel]:
    """The UR5 with joint 5 moved ``dx`` along link 4's x: axes 4 and 5 no longer meet."""
    ur5 = load_robot("ur5")
    origins = ur5.chain.origins.copy()
    origins[4, 0, 3] += dx
    return SerialChain(origins, ur5.chain.axes, ur5.chain.flange), ur5


def test_a_near_miss_of_a_micrometre_is_refused_by_the_fk_check() -> None:
    ur5 = load_robot("ur5")
    fit = fit_closed_form(ur5.chain, ur5.lower, ur5.upper).fit
    assert fit is not None and check_fit(fit, ur5.chain, ur5.lower, ur5.upper) is None
    from dataclasses import replace

    near = ClosedFormFit(
        fit.family,
        replace(fit.params, d4=fit.params.d4 + 1e-6),
        fit.base,
        fit.flange,
        fit.sign,
        fit.offset,
    )
    assert "forward kinematics differ by 1e-06 m" in str(
        check_fit(near, ur5.chain, ur5.lower, ur5.upper)
    )

    chain, _ = _ur5_with_wrist_offset(1e-6)
    found = fit_closed_form(chain, ur5.lower, ur5.upper)
    assert found.fit is None and "forward kinematics differ" in found.refused["ur"]

    kuka = load_robot("kuka_kr6_r900")  # axis 6 a micrometre off the wrist centre
    origins = kuka.chain.origins.copy()
    origins[5, 1, 3] += 1e-6
    chain = SerialChain(origins, kuka.chain.axes, kuka.chain.flange)
    assert fit_closed_form(chain, kuka.lower, kuka.upper).fit is None


def test_a_seven_joint_arm_is_not_recognised() -> None:
    ur5 = load_robot("ur5")
    chain = SerialChain(
        np.concatenate([ur5.chain.origins, [homogeneous(np.eye(3), np.array([0, 0, 0.05]))]]),
        np.concatenate([ur5.chain.axes, [[1.0, 0.0, 0.0]]]),
        ur5.chain.flange,
    )
    robot = load_urdf_robot(chain_urdf(chain, np.full(7, -3.0), np.full(7, 3.0)))
    assert isinstance(robot.ik, NumericalIKSolver) and robot.det_jacobian is None
    assert "numerical IK (not UR: 7 joints; not OPW: 7 joints)" in robot.source


def test_a_ur_with_an_offset_wrist_is_not_recognised_and_solves_with_the_numerical_ik() -> None:
    chain, ur5 = _ur5_with_wrist_offset(0.02)
    urdf = chain_urdf(chain, ur5.lower, ur5.upper, "ur5_bent")
    robot = load_urdf_robot(urdf)
    assert isinstance(robot.ik, NumericalIKSolver) and robot.singular_joints == {}
    assert "numerical IK (not UR: forward kinematics differ by" in robot.source
    raw = json.loads((ROOT / "examples" / "paper_box_seam.json").read_text())
    raw["robot"] = {"urdf": urdf}
    raw["path"]["frames"] = raw["path"]["frames"][:4]
    result = solve_job(parse_job(json.dumps(raw)))
    assert result.branch is not None and result.branch.name.startswith("seed=")


def test_the_closed_form_fit_loads_no_pinocchio() -> None:
    code = "import sys; import engine.kinematics.closed_form; sys.exit('pinocchio' in sys.modules)"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
