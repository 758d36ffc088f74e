"""Every error is an RFC 9457 problem: unknown routes, wrong methods, wrong media types, bodies
that are not UTF-8 or not JSON, bugs."""

from __future__ import annotations

import codecs
import json
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.bodies import json_text_error
from service.api.openapi_export import openapi_document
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


def json_body_operations() -> list[tuple[str, str, str]]:
    """(method, path, what) of every operation of the contract whose body is JSON; ``what`` is
    how its problems name the body (their title is "Invalid <what>")."""
    found = []
    for path, item in openapi_document()["paths"].items():
        for method, operation in item.items():
            content = operation.get("requestBody", {}).get("content", {})
            if "application/json" in content:
                what = {"createJob": "job", "createRobot": "robot"}[operation["operationId"]]
                found.append((method.upper(), path, what))
    return found


JSON_OPERATIONS = json_body_operations()


def test_the_json_body_operations_are_the_two_posts() -> None:
    """The parametrisation below is read from the contract: it must find what is there."""
    assert JSON_OPERATIONS == [("POST", "/v1/jobs", "job"), ("POST", "/v1/robots", "robot")]


def _document(what: str) -> dict[str, Any]:
    """A body of the operation whose only flaw is its text: a non-ASCII string in it."""
    if what == "job":
        return {"name": "Schwei\u00dfnaht 7", "robot": {"id": "ur5e"}}
    return {"id": "r1", "name": "Schwei\u00dfnaht 7", "urdf": "<robot/>"}


NOT_UTF8: list[tuple[str, Any, str]] = [
    # (case, how to make the bytes from the JSON text, what the message must say)
    ("latin-1", lambda text: text.encode("latin-1"), "not UTF-8: byte 0xdf at offset "),
    ("cp1252", lambda text: text.encode("cp1252"), "not UTF-8: byte 0xdf at offset "),
    ("utf-16 with BOM", lambda text: text.encode("utf-16"), "UTF-16 byte order mark"),
    ("utf-16-le, no BOM", lambda text: text.encode("utf-16-le"), "NUL byte at offset 1"),
    ("utf-32 with BOM", lambda text: text.encode("utf-32"), "UTF-32 byte order mark"),
    (
        "utf-8 with BOM",
        lambda text: codecs.BOM_UTF8 + text.encode(),
        "starts with a byte order mark (EF BB BF)",
    ),
    (
        "an encoded surrogate",  # Python's json.loads takes it ('surrogatepass'); UTF-8 does not
        lambda text: text.replace("\u00df", "\ud800").encode("utf-8", "surrogatepass"),
        "not UTF-8: byte 0xed at offset ",
    ),
]


def assert_body_problem(response: Any, what: str, says: str) -> str:
    """The one problem of an unreadable JSON body: 422 validation-error, field "" (the body),
    the detail saying why; returns the message."""
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == PROBLEM
    body = response.json()
    assert body["type"] == "https://cellplace.dev/problems/validation-error"
    assert body["title"] == f"Invalid {what}" and body["status"] == 422
    assert [e["field"] for e in body["errors"]] == [""], body
    message: str = body["errors"][0]["message"]
    assert says in message and body["detail"] == message, body
    return message


@pytest.mark.parametrize(("method", "path", "what"), JSON_OPERATIONS)
@pytest.mark.parametrize(("case", "encode", "says"), NOT_UTF8, ids=[c[0] for c in NOT_UTF8])
@pytest.mark.parametrize("content_type", ["application/json", "application/json; charset=utf-8"])
def test_a_json_body_that_is_not_utf8_is_the_same_422_on_every_route(
    client: TestClient,
    method: str,
    path: str,
    what: str,
    case: str,
    encode: Any,
    says: str,
    content_type: str,
) -> None:
    raw = encode(json.dumps(_document(what), ensure_ascii=False))
    response = client.request(method, path, content=raw, headers={"content-type": content_type})
    message = assert_body_problem(response, what, says)
    assert "a JSON body must be UTF-8 (RFC 8259 sec. 8.1)" in message


@pytest.mark.parametrize(("method", "path", "what"), JSON_OPERATIONS)
@pytest.mark.parametrize(
    ("raw", "says"),
    [
        (b"{oops", "not valid JSON at character 1"),
        (b'{"id": ', "not valid JSON at character 7"),
        (b"name: x", "not valid JSON at character 0"),
        (b"", "the request body is missing"),
    ],
)
def test_a_json_body_that_is_not_json_is_the_same_422_on_every_route(
    client: TestClient, method: str, path: str, what: str, raw: bytes, says: str
) -> None:
    response = client.request(
        method, path, content=raw, headers={"content-type": "application/json"}
    )
    assert_body_problem(response, what, says)


def test_json_text_error_says_what_is_not_utf8() -> None:
    assert json_text_error(b'{"a": "\xc3\x9f"}') is None  # UTF-8 text (JSON or not: the parser's)
    assert json_text_error(b"") is None
    message = json_text_error(b'{"a": "\xff"}')
    assert message is not None and message.startswith("not UTF-8: byte 0xff at offset 7 (")
    truncated = json_text_error(b'"\xe2\x82')  # the first two bytes of a three-byte character
    assert truncated is not None
    assert truncated.startswith("not UTF-8: byte 0xe2 at offset 1 (unexpected end of data)")
    assert "NUL byte at offset 0" in (json_text_error('{"a":1}'.encode("utf-16-be")) or "")
    assert "UTF-32 byte order mark" in (json_text_error(codecs.BOM_UTF32_LE + b"{") or "")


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
