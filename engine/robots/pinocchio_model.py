"""A ``pinocchio.Model`` built from a :class:`SerialChain`: the reference the numpy chain is tested
against, and the model the numerical IK and URDF loading run on."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from engine.kinematics.chain import SerialChain
from engine.transforms import Array


def _se3(T: Array) -> pin.SE3:
    return pin.SE3(
        np.asarray(T[:3, :3], dtype=float).copy(), np.asarray(T[:3, 3], dtype=float).copy()
    )


def _revolute(axis: Array) -> pin.JointModel:
    """Pinocchio's aligned joint for +x/+y/+z axes (faster), the unaligned one otherwise."""
    for i, joint in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        unit = np.zeros(3)
        unit[i] = 1.0
        if np.allclose(axis, unit, atol=1e-15):
            return joint()
    return pin.JointModelRevoluteUnaligned(np.asarray(axis, dtype=float) / np.linalg.norm(axis))


def build_pinocchio_model(
    chain: SerialChain,
    lower: Array,
    upper: Array,
    velocity: Array,
    joint_names: Sequence[str] | None = None,
) -> pin.Model:
    """Pinocchio model of ``chain`` with frames ``"base"`` (the universe) and ``"tool0"`` (flange).

    Joint i is placed at ``chain.origins[i]`` in its parent joint's frame and turns about
    ``chain.axes[i]``, exactly the recursion of :meth:`SerialChain.frames`, so
    ``data.oMf[tool0]`` equals ``chain.forward(q)`` and the ``LOCAL_WORLD_ALIGNED`` frame Jacobian
    equals ``chain.jacobian(q)``.

    Args:
        chain: kinematic chain (metres).
        lower, upper, velocity: joint limits ``(n,)`` (rad, rad/s).
        joint_names: names of the joints; ``joint_1`` .. ``joint_n`` when omitted.
    """
    n = chain.n_joints
    names = list(joint_names) if joint_names is not None else [f"joint_{i + 1}" for i in range(n)]
    if len(names) != n:
        raise ValueError(f"{len(names)} joint names for a chain of {n} joints")
    model = pin.Model()
    model.name = "cellplace_chain"
    model.addFrame(pin.Frame("base", 0, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    parent = 0
    for i in range(n):
        parent = model.addJoint(
            parent,
            _revolute(chain.axes[i]),
            _se3(chain.origins[i]),
            names[i],
            np.array([1e3]),
            np.array([float(velocity[i])]),
            np.array([float(lower[i])]),
            np.array([float(upper[i])]),
        )
        model.appendBodyToJoint(parent, pin.Inertia.Zero(), pin.SE3.Identity())
    model.addFrame(pin.Frame("tool0", parent, 0, _se3(chain.flange), pin.FrameType.OP_FRAME))
    return model
