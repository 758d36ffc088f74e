"""Building blocks shared by the job and the result: vectors, poses, placements.

Wire conventions (docs/architecture.md, "Conventions on the wire"):

* SI units: metres, radians, seconds.
* A pose is ``{"position": [x, y, z], "quat_wxyz": [w, x, y, z]}``; the quaternion order is
  spelled in the field name because pinocchio and ROS use (x, y, z, w).
* Placement angles use today's names (ROS REP-103): ``R = Rz(yaw) Ry(pitch) Rx(roll)``. The
  paper (eq. 2) writes the same product as ``Rot(z, phi) Rot(y, theta) Rot(x, psi)`` and, in
  Paul's naming, calls phi "roll" and psi "yaw": only the names differ.
* NaN and infinity are rejected everywhere.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from schemas import frames

#: Largest allowed deviation of a quaternion's norm from 1.
QUATERNION_NORM_TOLERANCE = 1e-6

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]

Vec3 = Annotated[
    list[FiniteFloat],
    Field(min_length=3, max_length=3, description="Vector [x, y, z]; metres unless stated."),
]
PositiveVec3 = Annotated[
    list[PositiveFloat],
    Field(min_length=3, max_length=3, description="Extents [sx, sy, sz], metres, each > 0."),
]
QuatWXYZ = Annotated[
    list[FiniteFloat],
    Field(
        min_length=4,
        max_length=4,
        description="Unit quaternion in (w, x, y, z) order, scalar first.",
    ),
]
Matrix4 = Annotated[
    list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4, description="4x4 homogeneous transform, row-major."),
]

ANGLE_CONVENTION = (
    "R = Rz(yaw) Ry(pitch) Rx(roll) (ROS REP-103 names; the paper's eq. 2 writes the same "
    "product Rot(z, phi) Rot(y, theta) Rot(x, psi) and calls phi 'roll' and psi 'yaw')"
)


class StrictModel(BaseModel):
    """Base of every wire model: unknown fields are errors and floats must be finite.

    ``defer_build``: a model's validator and serializer are built when it is first used, not
    when its module is imported: a process that parses a job and writes a result builds what
    those need, not the other wire models (measured: importing the schemas and parsing a job
    cost a fresh process 0.1 s less CPU)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, defer_build=True)


def error_at(
    loc: tuple[str | int, ...], message: str, value: Any, kind: str = "value_error"
) -> ValidationError:
    """A validation error placed at ``loc`` below the model that raises it.

    Pydantic prefixes the location of an error raised inside a validator with the location of
    the model being validated, so a validator of ``Path`` raising ``error_at((3,), ...)`` from
    its ``frames`` validator yields ``path.frames[3]``. Plain ``ValueError`` can only name the
    field or model the validator is attached to.

    Args:
        loc: location relative to the validated model (or field), e.g. ``("fixed",)``.
        message: the human-readable message, used verbatim.
        value: the offending input, reported back to the client.
        kind: a short machine-readable error type.

    Returns:
        The error, to be raised by the caller.
    """
    detail = InitErrorDetails(
        type=PydanticCustomError(kind, "{message}", {"message": message}),
        loc=loc,
        input=value,
    )
    return ValidationError.from_exception_data("cellplace", [detail])


class Pose(StrictModel):
    """A rigid frame: position in metres and orientation as a (w, x, y, z) unit quaternion."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"position": [0.5, 0.0, 0.2], "quat_wxyz": [0.0, 1.0, 0.0, 0.0]}]
        }
    )

    position: Vec3 = Field(
        description="Origin of the frame [x, y, z] in the parent frame, metres.",
        examples=[[0.5, 0.0, 0.2]],
    )
    quat_wxyz: QuatWXYZ = Field(
        description=(
            "Orientation of the frame in the parent frame as a unit quaternion in (w, x, y, z) "
            "order - scalar first, unlike ROS and pinocchio's (x, y, z, w). The norm must be "
            "within 1e-6 of 1; it is not renormalised for you."
        ),
        examples=[[1.0, 0.0, 0.0, 0.0]],
    )

    @field_validator("quat_wxyz")
    @classmethod
    def _unit_quaternion(cls, q: list[float]) -> list[float]:
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise PydanticCustomError(
                "quaternion_not_unit",
                "{message}",
                {
                    "message": (
                        f"quaternion (w, x, y, z) = {q} has norm {norm:.9g}; it must be a unit "
                        f"quaternion (|norm - 1| <= {QUATERNION_NORM_TOLERANCE:g}). Note the "
                        "order is w, x, y, z (scalar first)"
                    )
                },
            )
        return q

    @classmethod
    def identity(cls) -> Pose:
        """The identity pose (origin, no rotation)."""
        return cls(position=[0.0, 0.0, 0.0], quat_wxyz=[1.0, 0.0, 0.0, 0.0])

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform of this pose (parent <- frame)."""
        return frames.homogeneous(
            frames.quat_wxyz_to_matrix(self.quat_wxyz), np.asarray(self.position, dtype=float)
        )

    @classmethod
    def from_matrix(cls, T: ArrayLike) -> Pose:
        """The pose of a 4x4 rigid transform.

        Args:
            T: a 4x4 homogeneous transform with an orthonormal, right-handed rotation block.

        Returns:
            The pose, with the quaternion normalised and ``w >= 0``.

        Raises:
            ValueError: if ``T`` is not a finite 4x4 rigid transform (tolerance 1e-6).
        """
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"expected a 4x4 matrix, got shape {T.shape}")
        if not np.all(np.isfinite(T)):
            raise ValueError("matrix has non-finite entries")
        R = T[:3, :3]
        if (
            np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6
            or np.linalg.det(R) < 0
            or np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-12
        ):
            raise ValueError(
                "matrix is not a rigid transform (rotation not orthonormal or bottom row not [0, "
                "0, 0, 1])"
            )
        q = frames.matrix_to_quat_wxyz(R)
        return cls(position=[float(v) for v in T[:3, 3]], quat_wxyz=[float(v) for v in q])


class PlacementVariables(StrictModel):
    """The six placement variables of eq. 2: the part frame in the robot base frame.

    The base of :class:`Placement6` (input) and :class:`schemas.result.PlacementOut`.
    """

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"x": 0.6, "y": 0.0, "z": 0.1, "roll": 0.0, "pitch": 0.0, "yaw": 1.5708}]
        }
    )

    x: FiniteFloat = Field(
        description="Part origin x in the robot base frame, metres.", examples=[0.6]
    )
    y: FiniteFloat = Field(
        description="Part origin y in the robot base frame, metres.", examples=[0.0]
    )
    z: FiniteFloat = Field(
        description="Part origin z in the robot base frame, metres.", examples=[0.1]
    )
    roll: FiniteFloat = Field(
        description=f"Rotation about x, radians; {ANGLE_CONVENTION}.", examples=[0.0]
    )
    pitch: FiniteFloat = Field(
        description=f"Rotation about y, radians; {ANGLE_CONVENTION}.", examples=[0.0]
    )
    yaw: FiniteFloat = Field(
        description=f"Rotation about z, radians; {ANGLE_CONVENTION}.", examples=[1.5708]
    )

    def vector(self) -> np.ndarray:
        """``(6,)`` array (x, y, z, roll, pitch, yaw), the order of the engine's variables."""
        return np.array([self.x, self.y, self.z, self.roll, self.pitch, self.yaw], dtype=float)

    def transform(self) -> np.ndarray:
        """[part] of eq. 2 as a 4x4 transform (robot base <- part)."""
        return frames.placement_matrix(self.vector())


class Placement6(PlacementVariables):
    """A placement (x, y, z, roll, pitch, yaw) of the part frame in the robot base frame."""

    def matrix(self) -> np.ndarray:
        """[part] of eq. 2 as a 4x4 transform (robot base <- part)."""
        return self.transform()


#: Names of the placement variables, in the order of :meth:`Placement6.vector`.
PLACEMENT_VARIABLES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
