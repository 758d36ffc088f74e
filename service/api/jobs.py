"""``/v1/jobs``: submit a placement job, follow it, fetch its result, cancel or delete it."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Header, Path, Query, Request, Response
from fastapi.responses import JSONResponse

from schemas.job import EXAMPLE_JOB, Job
from schemas.result import Result
from service.api.admission import admit_job
from service.api.auth import Tenant
from service.api.bodies import strict_body
from service.api.context import Context, root_path
from service.api.media_types import require_json
from service.api.problems import ProblemError, problem_responses
from service.api.resources import JobPage, JobResource, job_resource
from service.store.records import JobRecord, JobStatus
from service.store.store import IdempotencyConflict

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

#: Longest accepted Idempotency-Key.
MAX_IDEMPOTENCY_KEY = 200

JobId = Annotated[str, Path(description="The job's id, as returned by createJob.")]

_LOCATION = {"Location": {"description": "URL of the job resource.", "schema": {"type": "string"}}}

#: OpenAPI links from a created job to what can be done with it (clients and stateful testers
#: follow them).
_JOB_LINKS = {
    name: {"operationId": operation_id, "parameters": {"job_id": "$response.body#/id"}}
    for name, operation_id in (
        ("GetJob", "getJob"),
        ("GetJobResult", "getJobResult"),
        ("GetJobReplay", "getJobReplay"),
        ("ListJobPrograms", "listJobPrograms"),
        ("CancelJob", "cancelJob"),
        ("DeleteJob", "deleteJob"),
    )
}


#: The job as validated strictly (JSON types exactly); the Body parameter documents it.
_strict_job = strict_body(Job, "job")


def job_not_found(job_id: str) -> ProblemError:
    return ProblemError(
        404,
        f"job '{job_id}' not found (jobs belong to the API key that created them)",
        slug="not-found",
        title="Not found",
    )


def _get(ctx: Context, tenant: str, job_id: str) -> JobRecord:
    record = ctx.store.get_job(tenant, job_id, with_spec=False)
    if record is None:
        raise job_not_found(job_id)
    return record


@router.post(
    "",
    operation_id="createJob",
    summary="Submit a placement job",
    status_code=202,
    response_model=JobResource,
    responses={
        202: {"description": "Accepted and queued.", "headers": _LOCATION, "links": _JOB_LINKS},
        200: {
            "description": "An earlier request with the same Idempotency-Key and the same body "
            "created this job; nothing new was queued.",
            "model": JobResource,
            "headers": _LOCATION,
            "links": _JOB_LINKS,
        },
        **problem_responses(
            400,
            401,
            409,
            413,
            415,
            422,
            503,
            s409="The Idempotency-Key was used before with another body.",
            s422="The job is invalid: `errors` names each field in dotted notation "
            "(`path.frames[3].quat_wxyz`). Besides the schema, the robot must exist (catalog or "
            "this key's robots), `part.mesh_id` must be uploaded by this key, a URDF must load "
            "and branch indices must exist for the robot.",
        ),
    },
)
def create_job(
    request: Request,
    response: Response,
    ctx: Context,
    tenant: Tenant,
    _media_type: Annotated[None, Depends(require_json)],
    job: Annotated[Job, Depends(_strict_job)],
    _document: Annotated[Job, Body(openapi_examples={"bracket seam": {"value": EXAMPLE_JOB}})],
    idempotency_key: Annotated[
        str | None,
        Header(
            alias="Idempotency-Key",
            min_length=1,
            max_length=MAX_IDEMPOTENCY_KEY,
            description="Makes retries safe: the same key and the same body return the same "
            "job (200); the same key with another body is a 409 problem. Keys are per API key "
            f"and at most {MAX_IDEMPOTENCY_KEY} characters.",
        ),
    ] = None,
) -> JobResource:
    """Validate the job, queue it and answer at once; a worker solves it.

    Poll `links.self` (getJob) until `status` is `succeeded`, `failed` or `cancelled`, then
    fetch `links.result`. The job document is the engine's (see the `Job` schema; SI units,
    quaternions `quat_wxyz`). `links.replay` is the 3D replay page of the solution (with a
    share token on a keyed service); `links.programs` lists its robot programs.
    """
    robot_id = admit_job(job, tenant, ctx.store, ctx.sandbox)
    spec: dict[str, Any] = job.model_dump(mode="json")
    try:
        record, created = ctx.store.create_job(
            tenant, spec, name=job.name, robot_id=robot_id, idempotency_key=idempotency_key
        )
    except IdempotencyConflict as exc:
        raise ProblemError(
            409,
            f"Idempotency-Key '{exc.key}' was used for job {exc.job_id} with another body; use a "
            "new key for a new job",
            slug="idempotency-conflict",
            title="Idempotency key reused",
            errors=[{"field": "Idempotency-Key", "message": "used before with another body"}],
            job_id=exc.job_id,
        ) from None
    if created:
        ctx.queue.enqueue(record.id)
    resource = job_resource(record, root_path(request), ctx.share_tokens())
    response.status_code = 202 if created else 200
    response.headers["Location"] = resource.links.self
    return resource


@router.get(
    "",
    operation_id="listJobs",
    summary="List jobs, newest first",
    response_model=JobPage,
    responses=problem_responses(400, 401, 422, 503, s400="`cursor` is not one this API gave out."),
)
def list_jobs(
    request: Request,
    ctx: Context,
    tenant: Tenant,
    status: Annotated[JobStatus | None, Query(description="Only jobs in this status.")] = None,
    limit: Annotated[int, Query(ge=1, le=200, description="Page size, 1 to 200.")] = 50,
    cursor: Annotated[
        str | None,
        Query(
            max_length=1000, description="`next_cursor` of the previous page; omit for the first."
        ),
    ] = None,
) -> JobPage:
    """This API key's jobs, newest first, a page at a time (follow `next_cursor`)."""
    try:
        page = ctx.store.list_jobs(tenant, status=status, limit=limit, cursor=cursor)
    except ValueError as exc:
        raise ProblemError(
            400,
            f"cursor is not valid ({exc}); pass the next_cursor of a previous page, or omit it",
            slug="bad-cursor",
            title="Bad cursor",
            errors=[{"field": "cursor", "message": "not a cursor this API gave out"}],
        ) from None
    base, share = root_path(request), ctx.share_tokens()
    return JobPage(
        items=[job_resource(r, base, share) for r in page.items], next_cursor=page.next_cursor
    )


@router.get(
    "/{job_id}",
    operation_id="getJob",
    summary="Get a job's status and progress",
    response_model=JobResource,
    responses=problem_responses(401, 404, 503),
)
def get_job(request: Request, ctx: Context, tenant: Tenant, job_id: JobId) -> JobResource:
    """Status (`queued`, `running`, `succeeded`, `failed`, `cancelled`), progress (stage,
    fraction, iteration, best objective), timestamps, `error` when failed and `feasible` when
    succeeded."""
    return job_resource(_get(ctx, tenant, job_id), root_path(request), ctx.share_tokens())


@router.get(
    "/{job_id}/result",
    operation_id="getJobResult",
    summary="Get a succeeded job's result",
    response_model=Result,
    responses=problem_responses(
        401,
        404,
        409,
        503,
        s409="The job has no result (yet): `job_status` says where it is; a failed job's "
        "`error` is on the job resource.",
    ),
)
def get_job_result(ctx: Context, tenant: Tenant, job_id: JobId) -> Response:
    """The engine's result (`Result` schema): placement, certificate, trajectory, diagnosis of
    an infeasible placement. A succeeded job can be infeasible: check `feasible`."""
    record = _get(ctx, tenant, job_id)
    result = ctx.store.get_result(tenant, job_id) if record.status == JobStatus.SUCCEEDED else None
    if result is None:
        still = "has not finished" if not record.status.terminal else f"is {record.status.value}"
        raise ProblemError(
            409,
            f"job '{job_id}' {still} and has no result; status: {record.status.value}",
            slug="job-not-finished",
            title="No result",
            job_status=record.status.value,
        )
    # The stored result was produced by schemas.Result; sent as stored, not validated again.
    return JSONResponse(result)


@router.post(
    "/{job_id}/cancel",
    operation_id="cancelJob",
    summary="Cancel a job",
    status_code=202,
    response_model=JobResource,
    responses=problem_responses(401, 404, 503),
)
def cancel_job(request: Request, ctx: Context, tenant: Tenant, job_id: JobId) -> JobResource:
    """A queued job is cancelled at once; a running one gets `cancel_requested` and its worker
    stops at the next iteration (poll until `cancelled`); a finished job is returned as it is."""
    record = ctx.store.request_cancel(tenant, job_id)
    if record is None:
        raise job_not_found(job_id)
    if record.cancel_requested or record.status is JobStatus.CANCELLED:
        ctx.queue.abort(job_id)
    return job_resource(record, root_path(request), ctx.share_tokens())


@router.delete(
    "/{job_id}",
    operation_id="deleteJob",
    summary="Delete a job and its result",
    status_code=204,
    response_class=Response,
    responses=problem_responses(401, 404, 503),
)
def delete_job(ctx: Context, tenant: Tenant, job_id: JobId) -> Response:
    """Delete the job and its result; a running job is cancelled first."""
    if not ctx.store.delete_job(tenant, job_id):
        raise job_not_found(job_id)
    ctx.queue.abort(job_id)  # a running job stops at its next iteration (its rows are gone)
    return Response(status_code=204)


__all__ = ["router"]
