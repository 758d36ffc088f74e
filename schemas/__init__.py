"""Wire models of cellplace: the job a client sends and the result the engine returns.

The HTTP service exposes exactly these models; their field descriptions are the public API
documentation. Conventions: SI units, poses as ``{"position", "quat_wxyz"}``, placement angles
``R = Rz(yaw) Ry(pitch) Rx(roll)`` (see :mod:`schemas.common`).
"""

from schemas.common import Placement6, Pose, StrictModel
from schemas.job import (
    BoxPart,
    BoxShape,
    CapsuleShape,
    CollisionOptions,
    EnvBox,
    Environment,
    Job,
    MeshData,
    Part,
    Path,
    PlacementConstraints,
    RobotRef,
    SolveOptions,
    SphereShape,
    Tool,
    ToolShape,
    VariableConstraint,
    parse_job,
    validation_errors,
)
from schemas.result import (
    BranchOut,
    BranchSummary,
    Certificate,
    IterationRecord,
    ObjectiveBreakdown,
    PlacementOut,
    Result,
    SubpathResult,
    Timings,
    TrajectorySample,
    Violation,
)

__all__ = [
    "BoxPart",
    "BoxShape",
    "BranchOut",
    "BranchSummary",
    "CapsuleShape",
    "Certificate",
    "CollisionOptions",
    "EnvBox",
    "Environment",
    "IterationRecord",
    "Job",
    "MeshData",
    "ObjectiveBreakdown",
    "Part",
    "Path",
    "Placement6",
    "PlacementConstraints",
    "PlacementOut",
    "Pose",
    "Result",
    "RobotRef",
    "SolveOptions",
    "SphereShape",
    "StrictModel",
    "SubpathResult",
    "Timings",
    "Tool",
    "ToolShape",
    "TrajectorySample",
    "VariableConstraint",
    "Violation",
    "parse_job",
    "validation_errors",
]
