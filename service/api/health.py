"""Operations endpoints: liveness, readiness, Prometheus metrics. No API key needed: probes and
scrapers run inside the deployment (an open service binds to localhost)."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Response

from service.api.context import Context
from service.api.problems import ProblemError, problem_responses
from service.api.resources import Health, Readiness

router = APIRouter(tags=["operations"])

#: How long /readyz waits for the store's answer to a ping, seconds.
READY_TIMEOUT_S = 1.5

#: Prometheus text exposition format (version 0.0.4, what every scraper reads).
PROMETHEUS_MEDIA_TYPE = "text/plain; version=0.0.4; charset=utf-8"


@router.get(
    "/healthz",
    operation_id="healthz",
    summary="Liveness: the process is up",
    response_model=Health,
)
async def healthz() -> Health:
    """Always 200 while the process serves requests; checks nothing else, and answers even
    while every request thread is busy."""
    return Health()


@router.get(
    "/readyz",
    operation_id="readyz",
    summary="Readiness: the store answers and workers run",
    response_model=Readiness,
    responses=problem_responses(
        503, s503="Not ready: the store does not answer, or no local worker is alive."
    ),
)
async def readyz(ctx: Context) -> Readiness:
    """200 when the store answers and, if this service runs local workers, at least one is
    alive; else a 503 problem saying which. Answers within 2 s whatever the database does: the
    store's ping is given 1.5 s."""
    try:
        database = await asyncio.wait_for(
            asyncio.shield(asyncio.wrap_future(ctx.store.ping_future())), READY_TIMEOUT_S
        )
    except TimeoutError:
        database = False
    if database:
        ctx.store_outage.succeeded()
    workers = ctx.workers_alive() if ctx.workers_alive is not None else None
    failing = []
    if not database:
        failing.append("the store does not answer")
    if workers is not None and workers < 1:
        failing.append("no worker process is alive")
    if failing:
        raise ProblemError(
            503,
            "not ready: " + "; ".join(failing),
            slug="not-ready",
            title="Not ready",
            headers={"Retry-After": "1"},
            database="ok" if database else "unreachable",
            workers=workers,
        )
    return Readiness(workers=workers)


@router.get(
    "/metrics",
    operation_id="metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={
        200: {
            "description": "Jobs by status, queue depth, solve-time and HTTP latency histograms, "
            "in the Prometheus text format.",
            "content": {"text/plain": {"schema": {"type": "string"}}},
        }
    },
)
def metrics(ctx: Context) -> Response:
    """`cellplace_jobs{status}`, `cellplace_queue_depth`, `cellplace_store_up`,
    `cellplace_job_solve_seconds{outcome}` (claim to end, by final status) and
    `cellplace_http_request_duration_seconds{method,route,status}` (by route template)."""
    return Response(ctx.metrics.exposition(), media_type=PROMETHEUS_MEDIA_TYPE)


__all__ = ["router"]
