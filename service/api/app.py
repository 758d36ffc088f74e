"""The FastAPI application of the service: :func:`create_app` builds one from its collaborators.

Nothing happens at import time and nothing is shared between apps: the settings, the store, the
keys and a Prometheus registry of its own hang off ``app.state`` (:mod:`service.api.context`).
The ASGI stack, outermost first: Starlette's server-error guard (500 problem), HTTP metrics,
the streaming body limit (413), then FastAPI's routing, with every error an RFC 9457 problem.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator, Callable
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from service.api import dashboard, health, jobs, meshes, positioners, programs, replay, robots
from service.api.auth import KeyRing
from service.api.body_limit import BodyLimitMiddleware
from service.api.context import ServiceContext
from service.api.metrics import HTTPMetricsMiddleware, ServiceMetrics
from service.api.problems import PROBLEM_MEDIA_TYPE, install_problem_handlers, problem_responses
from service.api.resources import ProblemDetails
from service.api.status_path import StatusFastPath
from service.queue import JobQueue, StoreQueue
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store.store import Store

#: Version of the HTTP API contract (openapi/openapi.json); the path says the major, /v1.
API_VERSION = "1.4.0"

DESCRIPTION = """\
Optimal placement of a part in a robot cell, as a service: submit a job (robot, tool, part,
tool path, obstacles, bounds), poll it, fetch the placement that lets the robot follow the
whole path within its joint limits, clear of collisions and as far from singularities as
possible (Ahmad et al., SUMT on the manipulability objective).

Conventions: SI units (metres, radians, seconds; an uploaded mesh may say `mm`), poses as
`{"position": [x, y, z], "quat_wxyz": [w, x, y, z]}`, placement angles R = Rz(yaw) Ry(pitch)
Rx(roll). Every error is an RFC 9457 problem (`application/problem+json`) whose `errors` name
the offending fields in dotted notation, e.g. `path.frames[3].quat_wxyz`.

Authentication: an API key, sent as `X-API-Key: <key>` or as `Authorization: Bearer <key>`
(what generated clients send); each key is a tenant and sees only its own jobs, meshes and
robots. A service started without keys is open (one tenant) and binds to localhost; its own
`/openapi.json` says so below and marks the key optional. Request bodies are limited in size
(413 beyond).
"""

#: The last paragraph of the description of a keyed service's document (the committed one).
KEYED_NOTE = """\
This document describes a service with API keys (CELLPLACE_API_KEYS), as the committed
contract openapi/openapi.json does: every /v1 operation needs a key, in either header, and
answers 401 without a valid one.
"""

#: The last paragraph of the description of an open service's document.
OPEN_NOTE = """\
This service runs open (no API keys): no /v1 operation needs a key (each lists the empty
security requirement `{}` among its alternatives), a key that is sent is ignored, and every
request is the one tenant `public`.
"""

TAGS = [
    {"name": "jobs", "description": "Placement jobs: submit, follow, fetch the result, cancel."},
    {
        "name": "exports",
        "description": "What a finished job gives people: the 3D replay page, robot programs.",
    },
    {"name": "meshes", "description": "Part meshes uploaded once and named in jobs by id."},
    {"name": "robots", "description": "Catalog arms and custom robots from URDF."},
    {"name": "positioners", "description": "Catalog positioners that carry the part (sec. 8.1)."},
    {"name": "operations", "description": "Liveness, readiness and Prometheus metrics."},
]


def create_app(
    settings: Settings,
    store: Store,
    workers_alive: Callable[[], int] | None = None,
    sandbox: DocumentSandbox | None = None,
    queue: JobQueue | None = None,
) -> FastAPI:
    """Build the API.

    Args:
        settings: the service's settings (API keys, body limit, ...).
        store: the job store, migrated; the app only calls it while serving requests.
        workers_alive: how many local worker processes are alive, for /readyz; None when this
            process does not manage workers (readiness then checks the store only).
        sandbox: where URDFs and meshes are parsed; default: a sandbox of the app's own with
            the settings' limits, whose processes start on first use and stop with the app.
        queue: how jobs reach workers (:mod:`service.queue`); default: the store's own claim
            loop, which needs no telling (a service on procrastinate passes its queue).

    Returns:
        The ASGI application.
    """
    owned = sandbox is None
    documents = sandbox if sandbox is not None else DocumentSandbox(settings.sandbox_limits())

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        if owned:
            documents.close()

    app = FastAPI(
        lifespan=lifespan,
        title="cellplace",
        version=API_VERSION,
        description=DESCRIPTION,
        openapi_tags=TAGS,
        redirect_slashes=False,
        redoc_url=None,
        license_info={"name": "Apache-2.0", "identifier": "Apache-2.0"},
    )
    metrics = ServiceMetrics(store)
    app.state.cellplace = ServiceContext(
        settings=settings,
        store=store,
        keyring=KeyRing(settings.api_keys),
        metrics=metrics,
        workers_alive=workers_alive,
        sandbox=documents,
        queue=queue if queue is not None else StoreQueue(),
    )
    install_problem_handlers(app)
    for module in (jobs, replay, programs, meshes, robots, positioners, health):
        app.include_router(module.router)
    app.include_router(dashboard.router)
    # add_middleware puts the newest outermost: metrics see the 413s of the body limit and the
    # status GETs the short path answers too.
    app.add_middleware(StatusFastPath, context=app.state.cellplace)
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(HTTPMetricsMiddleware, metrics=metrics)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's OpenAPI document with every error response as a problem, and the security of
    this deployment.

    FastAPI documents request validation errors as its own ``HTTPValidationError`` JSON; this
    API answers them as problems, so those entries are rewritten and the unused schemas dropped.

    Security depends on the keys, and only on whether there are any: a keyed service requires
    one of the schemes (``X-API-Key`` or ``Authorization: Bearer``); an open service (no keys)
    adds the empty requirement ``{}`` to each operation's alternatives, which is how OpenAPI
    says "no credentials needed", and documents no 401. The description's last paragraph
    says which of the two the document is. The committed contract is the keyed one
    (:mod:`service.api.openapi_export`).
    """
    keyed = not app.state.cellplace.keyring.open
    schema = get_openapi(
        title=app.title,
        version=app.version,
        openapi_version=app.openapi_version,
        description=f"{app.description}\n{KEYED_NOTE if keyed else OPEN_NOTE}",
        routes=app.routes,
        tags=app.openapi_tags,
        license_info=app.license_info,
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    if "ProblemDetails" not in components:
        problem = ProblemDetails.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(problem.pop("$defs", {}))
        components["ProblemDetails"] = problem
    problem_422 = problem_responses(422)[422]
    for path_item in schema.get("paths", {}).values():
        for operation in path_item.values():
            responses = operation.get("responses", {})
            entry = responses.get("422")
            if entry is not None and PROBLEM_MEDIA_TYPE not in entry.get("content", {}):
                responses["422"] = problem_422
    for unused in ("HTTPValidationError", "ValidationError"):
        components.pop(unused, None)
    if not keyed:
        for path_item in schema.get("paths", {}).values():
            for operation in path_item.values():
                if operation.get("security"):
                    operation["security"].append({})
                    operation.get("responses", {}).pop("401", None)
    return schema


__all__ = ["API_VERSION", "build_openapi", "create_app"]
