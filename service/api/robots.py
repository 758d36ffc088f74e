"""``/v1/robots``: the catalog arms and this tenant's own robots from URDF."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Path, Request, Response

from service.api.auth import Tenant
from service.api.bodies import strict_body
from service.api.context import Context, root_path
from service.api.media_types import require_json
from service.api.problems import ProblemError, problem_responses
from service.api.resources import (
    CustomRobotIn,
    RobotList,
    RobotResource,
    catalog_robot_resource,
    custom_robot_resource,
)
from service.api.sandboxed import run_sandboxed
from service.store.store import IdempotencyConflict

router = APIRouter(prefix="/v1/robots", tags=["robots"])

_ROBOT_LINKS = {
    "GetRobot": {"operationId": "getRobot", "parameters": {"robot_id": "$response.body#/id"}}
}

#: The robot as validated strictly (JSON types exactly); the Body parameter documents it.
_strict_robot = strict_body(CustomRobotIn, "robot")


@router.get(
    "",
    operation_id="listRobots",
    summary="List the robots this key can use",
    response_model=RobotList,
    responses=problem_responses(401, 503),
)
def list_robots(ctx: Context, tenant: Tenant) -> RobotList:
    """The catalog arms (analytic inverse kinematics, published parameters), then this API key's
    custom robots (URDF, numerical inverse kinematics)."""
    from engine.robots.catalog import describe, robot_ids

    items = [catalog_robot_resource(describe(rid)) for rid in robot_ids()]
    items += [custom_robot_resource(r) for r in ctx.store.list_robots(tenant)]
    return RobotList(items=items)


@router.get(
    "/{robot_id}",
    operation_id="getRobot",
    summary="Get a robot: joints, limits, reach",
    response_model=RobotResource,
    responses=problem_responses(
        401, 404, 503, s404="No such robot; the problem lists the known ids."
    ),
)
def get_robot(
    ctx: Context,
    tenant: Tenant,
    robot_id: Annotated[str, Path(description="A catalog id (e.g. `ur5e`) or a custom id.")],
) -> RobotResource:
    """A catalog arm or one of this key's robots, with its joints in chain order."""
    from engine.robots.catalog import describe, robot_ids

    catalog = robot_ids()
    if robot_id in catalog:
        return catalog_robot_resource(describe(robot_id))
    record = ctx.store.get_robot(tenant, robot_id)
    if record is not None:
        return custom_robot_resource(record)
    known = catalog + sorted(r.id for r in ctx.store.list_robots(tenant))
    raise ProblemError(
        404,
        f"robot '{robot_id}' not found; known: {', '.join(known)}",
        slug="not-found",
        title="Not found",
        known=known,
    )


@router.post(
    "",
    operation_id="createRobot",
    summary="Add a custom robot from a URDF",
    status_code=201,
    response_model=RobotResource,
    responses={
        201: {
            "description": "Loaded and stored; jobs can name it as `robot.id`.",
            "links": _ROBOT_LINKS,
            "headers": {
                "Location": {"description": "URL of the robot.", "schema": {"type": "string"}}
            },
        },
        200: {
            "description": "The same id with the same document existed; the stored robot.",
            "model": RobotResource,
            "links": _ROBOT_LINKS,
        },
        **problem_responses(
            400,
            401,
            409,
            413,
            415,
            422,
            503,
            s409="The id is a catalog id, or this key has a robot with this id and another "
            "document.",
            s422="Invalid body, or the URDF does not load (not XML, a link not found, not 6 or 7 "
            "revolute joints between the links, ...): the problem says why.",
        ),
    },
)
def create_robot(
    request: Request,
    response: Response,
    ctx: Context,
    tenant: Tenant,
    _media_type: Annotated[None, Depends(require_json)],
    body: Annotated[CustomRobotIn, Depends(_strict_robot)],
    _document: Annotated[CustomRobotIn, Body()],
) -> RobotResource:
    """Validate the URDF by loading it exactly as a job's robot would be loaded (chain from
    `base_link` to `tip_link`, 6 or 7 revolute joints, collision primitives as capsules), then
    store it for this API key. The URDF is parsed in a separate process with memory and time
    limits; a document that crashes or exhausts the parser is a 422 problem naming `urdf`."""
    from engine.robots.catalog import robot_ids

    if body.id in robot_ids():
        raise ProblemError(
            409,
            f"'{body.id}' is a catalog robot; choose another id (catalog: {', '.join(robot_ids())})",
            slug="conflict",
            title="Conflict",
            errors=[{"field": "id", "message": "is a catalog robot id"}],
        )
    summary = run_sandboxed(
        ctx.sandbox,
        "robot",
        {
            "id": body.id,
            "name": body.name,
            "urdf": body.urdf,
            "base_link": body.base_link,
            "tip_link": body.tip_link,
        },
        field="urdf",
        what="robot",
    )
    try:
        record, created = ctx.store.put_robot(
            tenant,
            body.id,
            name=summary["name"],
            urdf=body.urdf,
            base_link=body.base_link,
            tip_link=body.tip_link,
            summary=summary,
        )
    except IdempotencyConflict:
        raise ProblemError(
            409,
            f"robot '{body.id}' exists with another document; robots cannot be changed, so add "
            "the new one under a new id",
            slug="conflict",
            title="Conflict",
            errors=[{"field": "id", "message": "taken by a robot with another document"}],
        ) from None
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"{root_path(request)}/v1/robots/{record.id}"
    return custom_robot_resource(record)


__all__ = ["router"]
