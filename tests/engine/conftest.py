"""Shared helpers of the engine tests.

``recheck`` re-checks a feasible result without trusting the engine: it rebuilds the path with
its own drive transform (scipy's rotation vectors), runs pinocchio's forward kinematics of a
catalog arm on the returned joint values and compares with [part][point(k)][D(r)][tool]^-1
(eq. 4, 7).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from engine.robots.catalog import load_robot
from engine.robots.pinocchio_model import build_pinocchio_model
from schemas.job import Job
from schemas.result import Result

Recheck = Callable[..., None]


def _pose(p: dict) -> np.ndarray:
    w, x, y, z = p["quat_wxyz"]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = p["position"]
    return T


def _drive(start: np.ndarray, end: np.ndarray, r: float) -> np.ndarray:
    """[point(k)][D(r)]: straight line in the frame of point k, rotation about one fixed axis."""
    D1 = np.linalg.inv(start) @ end
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(r * Rotation.from_matrix(D1[:3, :3]).as_rotvec()).as_matrix()
    D[:3, 3] = r * D1[:3, 3]
    return start @ D


def _recheck(job: Job, result: Result, robot_id: str | None = None) -> None:
    """FK of every returned q reproduces the target to 0.1 mm / 1 mrad; joints within limits.

    ``robot_id``: the catalog arm whose kinematics to check against (default: the job's).
    """
    robot = load_robot(robot_id or job.robot.id or "")
    model = build_pinocchio_model(robot.chain, robot.lower, robot.upper, robot.velocity)
    data = model.createData()
    tool0 = model.getFrameId("tool0")
    raw = job.model_dump()
    frames = [_pose(f) for f in raw["path"]["frames"]]
    tcp_inv = np.linalg.inv(_pose(raw["tool"]["tcp"]))
    part = np.array(result.placement.matrix)
    assert result.trajectory, "a feasible result carries its trajectory"
    worst_p = worst_r = 0.0
    for s in result.trajectory:
        q = np.array(s.q)
        assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9), (
            s.segment,
            s.r,
            q,
        )
        pin.framesForwardKinematics(model, data, q)
        T = data.oMf[tool0].homogeneous
        target = part @ _drive(frames[s.segment], frames[s.segment + 1], s.r) @ tcp_inv
        worst_p = max(worst_p, float(np.linalg.norm(T[:3, 3] - target[:3, 3])))
        worst_r = max(
            worst_r, float(Rotation.from_matrix(T[:3, :3].T @ target[:3, :3]).magnitude())
        )
    assert worst_p < 1e-4 and worst_r < 1e-3, (worst_p, worst_r)
    # The trajectory covers the whole path, end to end.
    assert result.trajectory[0].segment == 0 and result.trajectory[0].r == 0.0
    assert result.trajectory[-1].segment == len(frames) - 2 and result.trajectory[-1].r == 1.0


@pytest.fixture
def recheck() -> Recheck:
    """:func:`_recheck`: ``recheck(job, result, robot_id=None)``."""
    return _recheck
