"""Catalog: the numpy chain against pinocchio, the API, and published reference geometry."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import RobotNotFound
from engine.robots.catalog import describe, load_robot, robot_ids
from engine.robots.pinocchio_model import build_pinocchio_model

REQUIRED = {
    "ur5",
    "ur10",
    "ur5e",
    "ur10e",
    "kuka_kr6_r900",
    "abb_irb2400",
    "fanuc_m10ia",
    "staubli_tx2_90",
}


def test_catalog_has_the_required_arms() -> None:
    assert set(robot_ids()) >= REQUIRED


@pytest.mark.parametrize("robot_id", robot_ids())
def test_chain_matches_pinocchio_forward_and_jacobian(robot_id: str) -> None:
    m = load_robot(robot_id)
    model = build_pinocchio_model(m.chain, m.lower, m.upper, m.velocity)
    data = model.createData()
    tool0 = model.getFrameId("tool0")
    assert model.existFrame("base")
    q = np.random.default_rng(2).uniform(m.lower, m.upper, size=(50, m.n_joints))
    F = m.chain.forward(q)
    J = m.chain.jacobian(q)
    for k in range(q.shape[0]):
        pin.framesForwardKinematics(model, data, q[k])
        assert np.max(np.abs(data.oMf[tool0].homogeneous - F[k])) < 1e-12
        Jp = pin.computeFrameJacobian(model, data, q[k], tool0, pin.LOCAL_WORLD_ALIGNED)
        assert np.max(np.abs(Jp - J[k])) < 1e-12
    assert np.allclose(model.lowerPositionLimit, m.lower) and np.allclose(
        model.upperPositionLimit, m.upper
    )
    assert np.allclose(model.velocityLimit, m.velocity)


@pytest.mark.parametrize("robot_id", robot_ids())
def test_entry_is_complete(robot_id: str) -> None:
    m = load_robot(robot_id)
    assert m.id == robot_id and m.name and m.vendor and "/" in m.source
    assert m.n_joints == 6 and np.all(m.lower < m.upper) and np.all(m.velocity > 0)
    assert len(m.capsules) >= 4
    assert {c.frame for c in m.capsules} >= {0, 2, 3}
    assert all(0 <= c.frame <= m.n_joints + 1 and c.radius > 0 for c in m.capsules)
    pairs = m.self_pairs
    assert pairs.shape[1] == 2 and len(pairs) > 0
    for i, j in pairs:
        assert abs(m.capsules[i].frame - m.capsules[j].frame) >= 2
    assert 4 in m.singular_joints and 2 in m.singular_joints
    assert 0.5 < m.reach < 3.0
    assert load_robot(robot_id) is m  # cached


def test_singular_joint_values_are_singular() -> None:
    for robot_id in robot_ids():
        m = load_robot(robot_id)
        for j, value in m.singular_joints.items():
            q = np.clip(0.5 * (m.lower + m.upper) + 0.3, m.lower, m.upper)
            q[j] = value
            sv = np.linalg.svd(m.chain.jacobian(q), compute_uv=False)
            assert sv[-1] < 1e-9, (robot_id, j)


def test_unknown_robot_lists_known_ids() -> None:
    with pytest.raises(RobotNotFound) as err:
        load_robot("kuka_kr1000_titan")
    for rid in robot_ids():
        assert rid in str(err.value)
    assert err.value.field == "robot.id"
    with pytest.raises(RobotNotFound):
        describe("nope")


def test_describe_lists_joints_and_reach() -> None:
    d = describe("ur5e")
    assert d["id"] == "ur5e" and d["kinematics"] == "ur" and len(d["joints"]) == 6
    assert d["joints"][2]["name"] == "elbow_joint" and d["joints"][2]["upper"] == pytest.approx(
        np.pi
    )
    assert d["reach"] == pytest.approx(load_robot("ur5e").reach)
    assert describe("kuka_kr6_r900")["joints"][0]["lower"] == pytest.approx(np.radians(-170))


def test_ur5_matches_published_zero_pose() -> None:
    """UR5 DH at q = 0: tool0 at (a2 + a3, -(d4 + d6), d1 - d5) in DH frame 0."""
    T = load_robot("ur5").chain.forward(np.zeros(6))
    assert np.allclose(
        T[:3, 3], [-0.425 - 0.39225, -(0.10915 + 0.0823), 0.089159 - 0.09465], atol=1e-12
    )
