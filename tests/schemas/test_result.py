"""Result schema: construction by the engine, consistency rules, JSON round trip."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from engine import transforms
from schemas import (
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
from schemas.result import MAX_DIAGNOSIS


def objective() -> ObjectiveBreakdown:
    return ObjectiveBreakdown(
        total=12.0,
        manipulability=11.5,
        joint_limits=0.0,
        collision=0.5,
        user=0.0,
        reach=0.0,
        beta=1.0,
    )


def certificate(passed: bool = True) -> Certificate:
    return Certificate(
        passed=passed,
        samples_checked=200,
        step_m=0.002,
        step_deg=1.0,
        min_clearance=0.012,
        min_clearance_where="forearm vs part",
        min_joint_margin=0.3,
        min_det_j=0.01,
        max_joint_step=0.02,
        branch_consistent=True,
    )


def result(**changes: object) -> Result:
    placement = PlacementOut.from_vector([0.5, 0.1, 0.0, 0.0, 0.0, 0.3])
    fields = {
        "job_name": "demo",
        "engine_version": "0.1.0",
        "robot_id": "ur5e",
        "joint_names": [f"j{i}" for i in range(6)],
        "feasible": True,
        "status": "feasible",
        "message": "ok",
        "placement": placement,
        "branch": BranchOut(index=2, name="left up noflip"),
        "objective": objective(),
        "trajectory": [
            TrajectorySample(segment=0, r=0.5, q=[0.0] * 6, det_j=0.03, min_distance=0.05)
        ],
        "certificate": certificate(),
        "branches": [
            BranchSummary(
                index=2,
                name="left up noflip",
                feasible=True,
                objective=objective(),
                placement=placement,
                iterations=40,
                message="converged",
            )
        ],
        "history": [
            IterationRecord(
                branch=2,
                stage=0,
                beta=1.0,
                iteration=0,
                x=[0.5, 0.1, 0, 0, 0, 0.3],
                objective=12.0,
                manipulability=11.5,
                penalty=0.5,
            )
        ],
        "timings": Timings(
            total_s=1.2, setup_s=0.1, optimise_s=1.0, certify_s=0.1, evaluations=300
        ),
    }
    fields.update(changes)
    return Result(**fields)


def test_round_trip() -> None:
    r = result()
    again = Result.model_validate_json(r.model_dump_json())
    assert again == r
    assert again.schema_version == "1"


def test_placement_out_is_consistent() -> None:
    x = [0.5, -0.2, 0.3, 0.1, -0.4, 2.0]
    p = PlacementOut.from_vector(x)
    T = np.array(p.matrix)
    assert np.allclose(T, transforms.placement_matrix(np.array(x)))
    assert np.allclose(transforms.quat_wxyz_to_matrix(p.quat_wxyz), T[:3, :3])
    assert p.position == x[:3]
    assert np.allclose(PlacementOut.from_matrix(T).vector(), x)


def test_status_must_agree_with_feasible() -> None:
    with pytest.raises(ValidationError):
        result(feasible=False)
    with pytest.raises(ValidationError):
        result(feasible=True, status="infeasible")
    infeasible = result(
        feasible=False,
        status="infeasible",
        certificate=certificate(passed=False),
        diagnosis=[
            Violation(
                constraint="collision",
                segment=3,
                r=0.25,
                amount=0.004,
                where="forearm vs part",
                message="too close",
            )
        ],
    )
    assert infeasible.diagnosis[0].constraint == "collision"


def test_subdivided_needs_feasible_pieces() -> None:
    piece = SubpathResult(
        first_frame=0, last_frame=3, feasible=True, placement=PlacementOut.from_vector([0] * 6)
    )
    ok = result(
        feasible=False,
        status="subdivided",
        subpaths=[piece, piece.model_copy(update={"first_frame": 3, "last_frame": 6})],
    )
    assert len(ok.subpaths) == 2
    with pytest.raises(ValidationError):
        result(feasible=False, status="subdivided", subpaths=[])
    with pytest.raises(ValidationError):
        SubpathResult(first_frame=3, last_frame=3, feasible=True)


def test_non_finite_and_unknown_fields_rejected() -> None:
    with pytest.raises(ValidationError):
        ObjectiveBreakdown(
            total=float("inf"),
            manipulability=0,
            joint_limits=0,
            collision=0,
            user=0,
            reach=0,
            beta=1,
        )
    with pytest.raises(ValidationError):
        Violation(constraint="gravity", amount=1.0, message="?")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        Timings(total_s=1, setup_s=0, optimise_s=1, certify_s=0, evaluations=1, x=2)  # type: ignore


def test_diagnosis_summary_worst_first_and_capped() -> None:
    many = [
        Violation(
            constraint="collision",
            segment=k % 60,
            r=0.5,
            amount=0.001 * k,
            where="forearm vs part",
            message="m",
        )
        for k in range(200)
    ] + [Violation(constraint="joint_limit", segment=1, r=0.0, amount=0.2, where="j4", message="m")]
    summary = Violation.worst_first(many)
    assert len(summary) == MAX_DIAGNOSIS
    # each kind's worst comes first, so the single joint-limit violation is not crowded out
    assert [(v.constraint, v.amount) for v in summary[:2]] == [
        ("joint_limit", 0.2),
        ("collision", pytest.approx(0.199)),
    ]
    collisions = [v.amount for v in summary if v.constraint == "collision"]
    assert collisions == sorted(collisions, reverse=True)
    assert len({v.segment for v in summary if v.constraint == "collision"}) == len(collisions)
    result(feasible=False, status="infeasible", diagnosis=summary)
    with pytest.raises(ValidationError):
        result(feasible=False, status="infeasible", diagnosis=many)


def test_json_schema_documents_every_field() -> None:
    schema = Result.model_json_schema()
    missing = [
        f"{name}.{prop}"
        for name, definition in schema["$defs"].items()
        for prop, spec in definition.get("properties", {}).items()
        if "description" not in spec and "$ref" not in spec
    ]
    assert missing == []
