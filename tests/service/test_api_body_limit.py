"""The request body limit: a pure ASGI middleware that answers 413 while the body streams in,
without reading the rest of it."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Iterator
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from starlette.types import Message, Receive, Scope, Send

from schemas.job import EXAMPLE_JOB
from service.api.app import create_app
from service.api.body_limit import (
    MAX_JSON_VALUES,
    BodyLimitMiddleware,
    advice,
    json_values,
    route_path,
)
from service.settings import Settings
from service.store import Store

LIMIT = 100


async def read_everything(scope: Scope, receive: Receive, send: Send) -> None:
    """An ASGI app that reads the whole body, then answers 200 with its length."""
    size = 0
    while True:
        message = await receive()
        size += len(message.get("body", b""))
        if not message.get("more_body", False):
            break
    body = str(size).encode()
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": body})


def run(
    chunks: list[bytes],
    headers: list[tuple[bytes, bytes]] | None = None,
    *,
    method: str = "POST",
    path: str = "/v1/jobs",
    root_path: str = "",
) -> tuple[list[Message], int]:
    """Send ``chunks`` through the middleware as ``method path``; (messages sent back, chunks
    it asked for)."""
    asked = 0
    sent: list[Message] = []

    async def receive() -> Message:
        nonlocal asked
        asked += 1
        i = asked - 1
        return {"type": "http.request", "body": chunks[i], "more_body": i < len(chunks) - 1}

    async def send(message: Message) -> None:
        sent.append(message)

    scope: Scope = {
        "type": "http",
        "method": method,
        "path": path,
        "root_path": root_path,
        "headers": headers or [],
    }
    asyncio.run(BodyLimitMiddleware(read_everything, LIMIT)(scope, receive, send))
    return sent, asked


def problem_of(sent: list[Message]) -> dict[str, Any]:
    start, body = sent
    assert start["status"] == 413
    headers = dict(start["headers"])
    assert headers[b"content-type"] == b"application/problem+json"
    assert headers[b"connection"] == b"close"
    problem: dict[str, Any] = json.loads(body["body"])
    return problem


def test_streamed_body_over_the_limit_stops_at_the_chunk_that_crosses_it() -> None:
    sent, asked = run([b"x" * 40] * 10)  # 400 bytes in 40-byte chunks, no Content-Length
    problem = problem_of(sent)
    assert asked == 3  # 40, 80, 120 > 100: the remaining 7 chunks are never read
    assert problem["status"] == 413 and problem["type"].endswith("/body-too-large")
    assert problem["max_body_bytes"] == LIMIT and problem["instance"] == "/v1/jobs"


def test_declared_content_length_over_the_limit_is_refused_before_reading() -> None:
    sent, asked = run([b"x" * 40], headers=[(b"content-length", b"101")])
    assert asked == 0
    assert "Content-Length is 101 bytes" in problem_of(sent)["detail"]


def test_a_content_length_that_lies_is_caught_while_streaming() -> None:
    sent, asked = run([b"x" * 60] * 3, headers=[(b"content-length", b"50")])
    assert asked == 2 and problem_of(sent)["status"] == 413


MESH_ADVICE = (
    "upload large meshes once with POST /v1/meshes and name them in the job by part.mesh_id"
)


def test_a_job_too_large_is_told_to_upload_its_meshes_and_name_them() -> None:
    detail = problem_of(run([b"x" * 200])[0])["detail"]
    assert detail == (
        f"request body too large: more than {LIMIT} bytes arrived; at most {LIMIT} bytes are "
        f"accepted (CELLPLACE_MAX_BODY_BYTES); {MESH_ADVICE}"
    )


@pytest.mark.parametrize(
    ("path", "root_path"),
    [("/v1/meshes", ""), ("/api/v1/meshes", "/api"), ("/v1/meshes", "/api")],
)
def test_a_mesh_upload_too_large_is_told_the_limit_and_the_setting_not_to_upload_it(
    path: str, root_path: str
) -> None:
    """The advice for a job ("upload it with POST /v1/meshes") is no advice for that upload;
    with or without the mount prefix in ``path`` (servers differ)."""
    sent, _ = run([b"x" * 200], [(b"content-length", b"200")], path=path, root_path=root_path)
    detail = problem_of(sent)["detail"]
    assert detail.startswith(
        f"request body too large: Content-Length is 200 bytes; a mesh upload is at most {LIMIT} "
        "bytes (the service's CELLPLACE_MAX_BODY_BYTES setting raises it)"
    )
    assert "POST /v1/meshes" not in detail and "mesh_id" not in detail


def test_other_routes_are_told_the_limit_and_the_setting() -> None:
    for method, path in [("POST", "/v1/robots"), ("GET", "/v1/meshes"), ("PUT", "/v1/jobs")]:
        detail = problem_of(run([b"x" * 200], method=method, path=path)[0])["detail"]
        assert detail.endswith(
            f"at most {LIMIT} bytes are accepted (the service's CELLPLACE_MAX_BODY_BYTES setting "
            "raises it)"
        ), (method, path)
    assert advice("POST", "/v1/jobs/job_1/cancel", 5).startswith("at most 5 bytes")


def test_route_path_drops_the_mount_prefix_only_at_a_segment_boundary() -> None:
    assert route_path({"path": "/api/v1/jobs", "root_path": "/api"}) == "/v1/jobs"
    assert route_path({"path": "/v1/jobs", "root_path": "/api"}) == "/v1/jobs"
    assert route_path({"path": "/apiv1/jobs", "root_path": "/api"}) == "/apiv1/jobs"
    assert route_path({"path": "/v1/jobs"}) == "/v1/jobs"


def test_bodies_up_to_the_limit_pass_untouched() -> None:
    sent, asked = run([b"x" * 50, b"y" * 50])
    assert asked == 2 and sent[0]["status"] == 200 and sent[1]["body"] == b"100"


def test_non_http_scopes_pass_through() -> None:
    seen: list[str] = []

    async def app(scope: Scope, receive: Receive, send: Send) -> None:
        seen.append(scope["type"])

    async def nothing() -> Message:
        return {}

    async def drop(message: Message) -> None:
        return None

    asyncio.run(BodyLimitMiddleware(app, 1)({"type": "lifespan"}, nothing, drop))
    assert seen == ["lifespan"]


# ------------------------------------------------------------------------ in the real app


@pytest.fixture
def client(store: Store) -> Iterator[TestClient]:
    app = create_app(Settings(api_keys=[], max_body_bytes=4096), store)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def test_chunked_job_over_the_limit_is_413_and_not_read_to_the_end(store: Store) -> None:
    # httpx's ASGI transport hands the app one chunk per receive(), as a server would; the
    # TestClient would read the whole body first and hide whether the app stopped early.
    app = create_app(Settings(api_keys=[], max_body_bytes=4096), store)
    produced = 0

    async def body() -> AsyncIterator[bytes]:
        nonlocal produced
        yield b'{"name": "'
        for _ in range(1000):  # 1 MB in 1 kB chunks
            produced += 1
            yield b"x" * 1024
        yield b'"}'

    async def post() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://api") as client:
            return await client.post(
                "/v1/jobs", content=body(), headers={"content-type": "application/json"}
            )

    response = asyncio.run(post())
    assert response.status_code == 413
    assert response.headers["content-type"].startswith("application/problem+json")
    assert response.json()["max_body_bytes"] == 4096
    assert MESH_ADVICE in response.json()["detail"]
    assert produced < 10  # the client's stream was not drained
    assert store.list_jobs("public").items == []


def test_mesh_upload_over_the_limit_is_413(client: TestClient) -> None:
    response = client.post("/v1/meshes", files={"file": ("big.stl", b"\0" * 10_000)})
    assert response.status_code == 413
    detail = response.json()["detail"]
    assert "a mesh upload is at most 4096 bytes" in detail and "CELLPLACE_MAX_BODY_BYTES" in detail
    assert "POST /v1/meshes" not in detail


def test_requests_under_the_limit_work(client: TestClient) -> None:
    assert client.post("/v1/robots", json={"id": "x"}).status_code == 422
    assert client.get("/healthz").status_code == 200


JSON = {"Content-Type": "application/json"}


def test_a_json_body_of_too_many_values_is_refused_before_it_is_parsed(store: Store) -> None:
    app = create_app(Settings(api_keys=[]), store)
    with TestClient(app, raise_server_exceptions=False) as client:
        frames = [{"position": [0.0, 0.0, 0.0], "quat_wxyz": [1.0, 0.0, 0.0, 0.0]}] * 20_000
        body = json.dumps({**EXAMPLE_JOB, "path": {"frames": frames}}).encode()
        response = client.post("/v1/jobs", content=body, headers=JSON)
        assert response.status_code == 413, response.text
        problem = response.json()
        assert problem["type"].endswith("/too-many-values")
        assert problem["max_json_values"] == MAX_JSON_VALUES
        assert "2000 path frames" in problem["detail"]
        # The largest job the schema takes is far below the bound, and a mesh is one value.
        largest = {**EXAMPLE_JOB, "path": {"frames": frames[:2000]}}
        largest["environment"] = {
            "boxes": [{"size": [0.1, 0.1, 0.1], "pose": frames[0]} for _ in range(256)]
        }
        raw = json.dumps(largest).encode()
        assert json_values(raw) < MAX_JSON_VALUES / 3
        assert client.post("/v1/jobs", content=raw, headers=JSON).status_code != 413
