"""Which program formats exist, which arms each serves, and writing one.

A format is a module with ``write(plan: MotionPlan) -> list[ProgramFile]``; the registry imports
it when it is first asked for. A vendor's language is offered for that vendor's catalog arms;
``csv`` and ``json`` (timed joint trajectories) for every arm, a URDF one included. A job with a
positioner needs a language that drives the positioner's axes as external axes coordinated with
the robot (KRL, RAPID, FANUC TP; the trajectories carry its angles); URScript's and VAL3's
targets carry the arm's six axes only and their moves interpolate no other axis (a positioner
is a separate device there), so they are not offered for it and asking for one is refused.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

from engine.export.programs.motion import (
    MotionPlan,
    ProgramFile,
    ProgramOptions,
    ProgramUnavailable,
    check_piece,
    motion_plan,
)
from engine.robots.model import RobotModel

if TYPE_CHECKING:
    from engine.kinematics.opw import OPWParameters
from schemas.job import Job
from schemas.result import Result


@dataclass(frozen=True)
class ProgramFormat:
    """One program format.

    Attributes:
        name: the format's id in URLs and on the command line.
        vendor: the catalog vendor whose controllers run it; None: every arm.
        language: what it is, for people.
        module: the writer's module (``write(plan) -> list[ProgramFile]``).
        coordinated: whether it drives a positioner's axes together with the robot's (a job
            with a positioner needs it).
    """

    name: str
    vendor: str | None
    language: str
    module: str
    coordinated: bool = True

    def write(self, plan: MotionPlan) -> list[ProgramFile]:
        """The program's files."""
        writer = importlib.import_module(self.module)
        files: list[ProgramFile] = writer.write(plan)
        return files


_PACKAGE = "engine.export.programs"

#: Every format, by name, in the order they are listed.
FORMATS: dict[str, ProgramFormat] = {
    f.name: f
    for f in (
        ProgramFormat(
            "urscript",
            "Universal Robots",
            "URScript (.script)",
            f"{_PACKAGE}.urscript",
            coordinated=False,
        ),
        ProgramFormat("krl", "KUKA", "KUKA KRL (.src + .dat, zip)", f"{_PACKAGE}.krl"),
        ProgramFormat("rapid", "ABB", "ABB RAPID module (.mod)", f"{_PACKAGE}.rapid"),
        ProgramFormat("fanuc", "FANUC", "FANUC TP, ASCII (.ls)", f"{_PACKAGE}.fanuc"),
        ProgramFormat(
            "val3",
            "Staubli",
            "Staubli VAL3 (.pjx + .dtx + .pgx, zip)",
            f"{_PACKAGE}.val3",
            coordinated=False,
        ),
        ProgramFormat("csv", None, "joint trajectory, CSV", f"{_PACKAGE}.trajectory_csv"),
        ProgramFormat("json", None, "joint trajectory, JSON", f"{_PACKAGE}.trajectory_json"),
    )
}


def formats_for_vendor(vendor: str, status: str, positioner: bool = False) -> list[str]:
    """The formats for an arm of ``vendor`` ("" for a URDF arm) and a result of ``status``:
    the vendor's language and the joint trajectories; with a ``positioner``, only those that
    drive it coordinated with the robot; none without a feasible placement."""
    if status == "infeasible":
        return []
    # A URDF arm has no vendor: its controller's conventions are not known.
    return [
        f.name
        for f in FORMATS.values()
        if (f.vendor is None or (vendor and f.vendor == vendor))
        and (f.coordinated or not positioner)
    ]


def _refusal(fmt: ProgramFormat, vendor: str, positioner: bool, can: list[str]) -> str:
    """Why ``fmt`` cannot express a feasible job on an arm of ``vendor``."""
    also = f"; it can be written as: {', '.join(can)}" if can else ""
    if positioner and not fmt.coordinated:
        return (
            f"format '{fmt.name}' cannot drive the job's positioner: {fmt.language} has no "
            "external axes to move it coordinated with the robot, and the part moves while "
            f"the robot welds{also or '; no format can'}"
        )
    return (
        f"format '{fmt.name}' cannot express this job: {fmt.language} runs on "
        f"{fmt.vendor} controllers and the job's arm is "
        + (f"a {vendor} arm" if vendor else "a URDF arm")
        + also
    )


def check_request(format: str, vendor: str, result: Result, piece: int | None) -> list[str]:
    """The formats that can express ``result`` on an arm of ``vendor`` ("" for a URDF arm),
    once ``format`` is one of them and ``piece`` one the result has.

    Raises:
        ProgramUnavailable: an unknown format, another vendor's language, a language that
            cannot drive the result's positioner, a result with no feasible placement, a
            subdivided result without a valid piece; it lists the formats that can.
    """
    positioner = result.positioner is not None
    can = formats_for_vendor(vendor, result.status, positioner)
    fmt = FORMATS.get(format)
    if fmt is None:
        raise ProgramUnavailable(
            f"format '{format}' does not exist; known: {', '.join(FORMATS)}", "format", can
        )
    if format not in can:
        if result.status == "infeasible":
            detail = (
                "the result has no feasible placement (status infeasible): nothing can be written"
            )
        else:
            detail = _refusal(fmt, vendor, positioner, can)
        raise ProgramUnavailable(detail, "format", can)
    check_piece(result, piece, can)
    return can


def formats_for(robot: RobotModel, result: Result) -> list[str]:
    """The formats that can express ``result`` on ``robot`` (:func:`formats_for_vendor`)."""
    return formats_for_vendor(robot.vendor, result.status, result.positioner is not None)


def refuse_positioner(plan: MotionPlan, format: str) -> None:
    """Raise :class:`ProgramUnavailable` if ``plan`` has a positioner and ``format`` cannot
    drive one (the writers of such formats call it: a plan may reach them directly)."""
    fmt = FORMATS[format]
    if plan.positioner is not None and not fmt.coordinated:
        can = formats_for_vendor(plan.robot.vendor, "feasible", positioner=True)
        raise ProgramUnavailable(_refusal(fmt, plan.robot.vendor, True, can), "format", can)


def write_program(
    job: Job,
    result: Result,
    robot: RobotModel,
    format: str,
    options: ProgramOptions | None = None,
    job_id: str | None = None,
) -> list[ProgramFile]:
    """The files of ``format`` for ``job`` solved as ``result`` on ``robot``.

    Raises:
        ProgramUnavailable: an unknown format, another vendor's language, a result with no
            feasible placement, or a subdivided result without a valid piece; it names the
            formats that can.
    """
    return write_programs(job, result, robot, [format], options, job_id)[format]


def write_programs(
    job: Job,
    result: Result,
    robot: RobotModel,
    formats: list[str],
    options: ProgramOptions | None = None,
    job_id: str | None = None,
) -> dict[str, list[ProgramFile]]:
    """:func:`write_program` for each of ``formats``, from one motion plan: the plan does not
    depend on the format (what can be written, its one format-wide input, is the same list
    for every format :func:`check_request` accepts). Raises as :func:`write_program`, for the
    first format refused."""
    options = options or ProgramOptions()
    cans = [check_request(f, robot.vendor, result, options.piece) for f in formats]
    if not formats:
        return {}
    plan = motion_plan(job, result, robot, options, job_id, cans[0])
    return {f: FORMATS[f].write(plan) for f in formats}


def vendor_opw_parameters(plan: MotionPlan, vendor: str, language: str) -> OPWParameters:
    """The OPW parameters of the plan's arm, for a writer whose configuration data needs them;
    refuses another vendor's arm (and an arm without OPW kinematics) as ProgramUnavailable."""
    from engine.kinematics.opw import OPWParameters
    from engine.robots.catalog import catalog_entry

    robot = plan.robot
    if robot.vendor != vendor:
        raise ProgramUnavailable(
            f"{language} runs on {vendor} controllers; robot '{robot.id}' is "
            + (f"a {robot.vendor} arm" if robot.vendor else "not a catalog arm"),
            "format",
        )
    params = catalog_entry(robot.id).params
    if not isinstance(params, OPWParameters):  # pragma: no cover - every such arm is OPW
        raise ProgramUnavailable(
            f"robot '{robot.id}' is not an ortho-parallel arm: its configuration is not known",
            "format",
        )
    return params


__all__ = [
    "FORMATS",
    "ProgramFormat",
    "check_request",
    "formats_for",
    "formats_for_vendor",
    "refuse_positioner",
    "vendor_opw_parameters",
    "write_program",
]
