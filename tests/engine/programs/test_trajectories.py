"""The ``csv`` and ``json`` joint trajectories: read back and checked against the stored result.

Each file is parsed on its own (the csv module, json), never through the writers; the checks:
the joints are the result's certified trajectory exactly, the time stamps increase, and the
pace is right: a step is never shorter than its TCP travel (from the arm's own forward
kinematics) at the weld speed nor than any joint's step at its velocity limit, and it is the
longer of the two (no slower than it must be).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Callable

import numpy as np
import pytest

from engine.boundary import resolve_robot
from engine.export.programs import (
    ProgramOptions,
    ProgramUnavailable,
    formats_for,
    motion_plan,
    trajectory_csv,
    trajectory_json,
    write_program,
    write_programs,
)
from engine.robots.model import RobotModel
from schemas.job import Job, parse_job
from schemas.result import Result
from tests.engine.programs.conftest import GOLDEN, JOB_ID, Solved
from tests.engine.test_urdf import ur5_urdf


def read_csv(data: bytes) -> tuple[list[str], list[str], np.ndarray, np.ndarray]:
    """(comment lines, joint names, times, q) of a written CSV."""
    text = data.decode("utf-8")
    lines = text.split("\n")
    assert lines[-1] == "", "ends with a line break"
    comments = []
    while lines[0].startswith("#"):
        assert lines[0] == "#" or lines[0].startswith("# ")
        comments.append(lines.pop(0)[2:])
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    head, body = rows[0], rows[1:]
    assert head[0] == "time_s"
    assert all(len(r) == len(head) for r in body)
    values = np.array([[float(v) for v in r] for r in body])
    return comments, head[1:], values[:, 0], values[:, 1:]


def read_json(data: bytes) -> tuple[dict, np.ndarray, np.ndarray]:
    doc = json.loads(data.decode("utf-8"))
    times = np.array([p["time_s"] for p in doc["points"]], dtype=float)
    q = np.array([p["q"] for p in doc["points"]], dtype=float)
    return doc, times, q


def check_pace(robot: RobotModel, job: Job, times: np.ndarray, q: np.ndarray) -> None:
    """Every step lasts max(TCP travel / weld speed, max_j |dq_j| / v_j), to rounding."""
    dt = np.diff(times)
    assert np.all(dt > 0), "time stamps increase"
    tcp = robot.chain.forward(q) @ job.tool.tcp.matrix()
    travel = np.linalg.norm(np.diff(tcp[:, :3, 3], axis=0), axis=1)
    by_speed = travel / job.options.weld_speed_m_s
    by_joint = np.max(np.abs(np.diff(q, axis=0)) / robot.velocity, axis=1)
    need = np.maximum(by_speed, by_joint)
    assert np.all(dt >= need * (1 - 1e-8) - 1e-12), "never faster than the speed or a joint"
    assert np.allclose(dt, need, rtol=1e-8, atol=1e-12), "and no slower than it must be"


def _trajectory(result: Result) -> np.ndarray:
    return np.array([s.q for s in result.trajectory])


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_the_trajectory_reads_back_as_the_result(
    solved: Callable[[str, str], Solved], fmt: str
) -> None:
    job, result, robot, plan = solved("paper_box_seam", "ur5")
    module = trajectory_csv if fmt == "csv" else trajectory_json
    (file,) = module.write(plan)
    assert file.name == f"{plan.program_name}.{fmt}"
    if fmt == "csv":
        header, names, times, q = read_csv(file.data)
        assert file.media_type.startswith("text/csv")
    else:
        doc, times, q = read_json(file.data)
        header, names = doc["header"], doc["joint_names"]
        assert file.media_type == "application/json"
        assert doc["program"] == plan.program_name and doc["robot"]["id"] == "ur5"
        assert doc["units"] == {"time_s": "s", "q": "rad"}
        assert doc["branch"] == {"index": plan.branch, "name": plan.branch_name}
        assert doc["paced"] == list(plan.paced)
    assert header[: len(plan.header())] == plan.header()
    assert any("radians" in line for line in header)
    assert names == list(robot.joint_labels)
    assert np.array_equal(q, _trajectory(result)), "the certified joints, exactly"
    assert np.array_equal(times, plan.times) and times[0] == 0.0
    check_pace(robot, job, times, q)


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_where_a_joint_sets_the_pace(solved: Callable[[str, str], Solved], fmt: str) -> None:
    """At 2 m/s (the most a job may ask) the joints cannot keep up everywhere: those steps are timed by the joint
    at its velocity limit, and the header and the JSON's ``paced`` say where."""
    job, result, robot, _ = solved("paper_box_seam", "ur10")
    fast = job.model_copy(
        update={"options": job.options.model_copy(update={"weld_speed_m_s": 2.0})}
    )
    plan = motion_plan(fast, result, robot, job_id=JOB_ID)
    assert plan.paced, "some stretch is paced by a joint"
    data = write_program(fast, result, robot, fmt, job_id=JOB_ID)[0].data
    if fmt == "csv":
        header, _, times, q = read_csv(data)
    else:
        doc, times, q = read_json(data)
        header = doc["header"]
        assert doc["paced"] == list(plan.paced)
    assert [h for h in header if h.startswith("pace: ")] == [f"pace: {p}" for p in plan.paced]
    check_pace(robot, fast, times, q)
    by_joint = np.max(np.abs(np.diff(q, axis=0)) / robot.velocity, axis=1)
    assert np.any(np.isclose(np.diff(times), by_joint, rtol=1e-9) & (by_joint > 0))


def _urdf_ur5(solved: Callable[[str, str], Solved]) -> tuple[Job, Result, RobotModel]:
    """The catalog UR5's job and result with the arm given as a URDF (the same kinematics,
    joints renamed ``axis_1`` .. ``axis_6``), resolved by its numerical IK."""
    job, result, _, _ = solved("paper_box_seam", "ur5")
    raw = job.model_dump(mode="json")
    raw["robot"] = {"urdf": ur5_urdf().replace('name="joint_', 'name="axis_'), "name": "my_ur5"}
    urdf_job = parse_job(raw)
    return urdf_job, result, resolve_robot(urdf_job)


def test_a_urdf_arm_gets_its_trajectory_under_its_own_joint_names(
    solved: Callable[[str, str], Solved],
) -> None:
    # approach_m=0: see test_a_urdf_arm_with_an_approach below.
    urdf_job, result, robot = _urdf_ur5(solved)
    no_approach = ProgramOptions(approach_m=0.0)
    for fmt in ("csv", "json"):
        (file,) = write_program(urdf_job, result, robot, fmt, no_approach, job_id=JOB_ID)
        if fmt == "csv":
            _, names, times, q = read_csv(file.data)
        else:
            doc, times, q = read_json(file.data)
            names = doc["joint_names"]
            assert doc["robot"]["id"] == "my_ur5"
        assert names == list(robot.joint_labels)
        assert np.array_equal(q, _trajectory(result))
        check_pace(robot, urdf_job, times, q)
    with pytest.raises(ProgramUnavailable) as err:
        write_program(urdf_job, result, robot, "urscript")
    assert err.value.formats == ["csv", "json"]


def test_the_columns_carry_the_arms_own_joint_names(solved: Callable[[str, str], Solved]) -> None:
    """The catalog UR5's ROS-I names, the URDF's own names."""
    assert solved("paper_box_seam", "ur5").robot.joint_labels[0] == "shoulder_pan_joint"
    assert _urdf_ur5(solved)[2].joint_labels == tuple(f"axis_{i}" for i in range(1, 7))


def test_a_urdf_arm_with_an_approach(solved: Callable[[str, str], Solved]) -> None:
    urdf_job, result, robot = _urdf_ur5(solved)
    (file,) = write_program(urdf_job, result, robot, "csv", job_id=JOB_ID)
    assert np.array_equal(read_csv(file.data)[3], _trajectory(result))


def test_a_name_cannot_leave_the_csv_comment(solved: Callable[[str, str], Solved]) -> None:
    job, result, robot, _ = solved("paper_box_seam", "ur5")
    named = job.model_copy(update={"name": "seam\n0.0,1,2,3,4,5,6\r"})
    data = write_program(named, result, robot, "csv", job_id=JOB_ID)[0].data
    _, _, times, q = read_csv(data)
    assert np.array_equal(q, _trajectory(result)) and len(times) == len(result.trajectory)


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_the_golden_trajectory(solved: Callable[[str, str], Solved], fmt: str) -> None:
    """``golden/paper_box_seam__ur5.<fmt>``, byte for byte (CELLPLACE_REGENERATE_GOLDEN=1)."""
    plan = solved("paper_box_seam", "ur5").plan
    (file,) = (trajectory_csv if fmt == "csv" else trajectory_json).write(plan)
    golden = GOLDEN / f"paper_box_seam__ur5.{fmt}"
    if os.environ.get("CELLPLACE_REGENERATE_GOLDEN") or not golden.exists():
        golden.write_bytes(file.data)
    assert file.data == golden.read_bytes()


def test_several_formats_from_one_plan_are_each_formats_own_files(
    solved: Callable[[str, str], Solved],
) -> None:
    """write_programs (what ``cellplace solve`` writes) gives, per format, the files that
    write_program gives for that format alone; a format the arm cannot run is refused."""
    s = solved("paper_box_seam", "kuka_kr6_r900")
    names = formats_for(s.robot, s.result)
    assert names == ["krl", "csv", "json"]
    together = write_programs(s.job, s.result, s.robot, names, job_id=JOB_ID)
    assert list(together) == names
    for name in names:
        alone = write_program(s.job, s.result, s.robot, name, job_id=JOB_ID)
        assert [(f.name, f.data) for f in together[name]] == [(f.name, f.data) for f in alone]
    with pytest.raises(ProgramUnavailable, match="urscript"):
        write_programs(s.job, s.result, s.robot, ["csv", "urscript"], job_id=JOB_ID)
