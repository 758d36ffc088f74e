"""Every error is an RFC 9457 problem: unknown routes, wrong methods, wrong media types, bugs."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.problems import dotted_field, request_field_errors
from service.settings import Settings
from service.store import Store

PROBLEM = "application/problem+json"


@pytest.fixture
def client(store: Store) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(api_keys=[]), store), raise_server_exceptions=False) as c:
        yield c


def test_unknown_route_is_a_404_problem(client: TestClient) -> None:
    for path in ("/nope", "/v1/jobs/", "/v2/jobs"):
        response = client.get(path)
        assert response.status_code == 404 and response.headers["content-type"] == PROBLEM
        body = response.json()
        assert body == {
            "type": "about:blank",
            "title": "Not Found",
            "status": 404,
            "detail": f"no resource at {path}; the API's routes are listed in /openapi.json",
            "instance": path,
        }


def test_wrong_method_is_a_405_problem_with_allow(client: TestClient) -> None:
    response = client.put("/v1/jobs/job_x")
    assert response.status_code == 405 and response.headers["content-type"] == PROBLEM
    assert set(response.headers["allow"].split(", ")) == {"GET", "HEAD", "DELETE"}
    assert "PUT is not allowed on /v1/jobs/job_x" in response.json()["detail"]
    assert client.patch("/healthz").status_code == 405


@pytest.mark.parametrize(
    ("path", "content_type"),
    [
        ("/v1/jobs", "text/plain"),
        ("/v1/jobs", None),
        ("/v1/robots", "application/xml"),
        ("/v1/meshes", "application/json"),
    ],
)
def test_wrong_media_type_is_a_415_problem(
    client: TestClient, path: str, content_type: str | None
) -> None:
    headers = {"content-type": content_type} if content_type else {}
    response = client.post(path, content=b"{}", headers=headers)
    assert response.status_code == 415 and response.headers["content-type"] == PROBLEM
    assert response.json()["errors"][0]["field"] == "Content-Type"


def test_json_with_a_json_suffix_media_type_is_accepted(client: TestClient) -> None:
    response = client.post(
        "/v1/robots", content=b'{"id": "x"}', headers={"content-type": "application/vnd.api+json"}
    )
    assert response.status_code == 422  # read as JSON: `urdf` is missing
    assert response.json()["errors"][0]["field"] == "urdf"


def test_broken_multipart_is_a_400_problem(client: TestClient) -> None:
    response = client.post(
        "/v1/meshes",
        content=b"--b\r\ngarbage",
        headers={"content-type": "multipart/form-data; boundary=b"},
    )
    assert response.status_code in (400, 422) and response.headers["content-type"] == PROBLEM


def test_a_bug_is_a_500_problem_that_leaks_nothing(store: Store) -> None:
    app = create_app(Settings(api_keys=[]), store)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internals /etc/passwd")

    with TestClient(app, raise_server_exceptions=False) as client:
        response = client.get("/boom")
    assert response.status_code == 500 and response.headers["content-type"] == PROBLEM
    body = response.json()
    assert body["type"].endswith("/internal-error") and "secret" not in response.text


def test_field_names_are_dotted_paths() -> None:
    assert dotted_field(("path", "frames", 3, "quat_wxyz")) == "path.frames[3].quat_wxyz"
    assert dotted_field(()) == ""
    errors = [
        {"type": "less_than_equal", "loc": ("query", "limit"), "msg": "Input should be <= 200"},
        {"type": "missing", "loc": ("header", "X-Thing"), "msg": "Field required"},
        {"type": "missing", "loc": ("body",), "msg": "Field required"},
    ]
    assert request_field_errors(errors, None) == [
        {"field": "limit", "message": "Input should be <= 200"},
        {"field": "X-Thing", "message": "required, but missing"},
        {"field": "", "message": "the request body is missing"},
    ]
