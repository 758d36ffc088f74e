"""API keys over HTTP: the open mode, 401 problems, and tenants that cannot see each other."""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from engine.mesh import box_mesh
from schemas.job import EXAMPLE_JOB
from service.api.app import create_app
from service.api.auth import KeyRing, tenant_of_key
from service.settings import Settings
from service.store import Store

KEY_A = "key-a-0123456789"
KEY_B = "key-b-9876543210"


def keyed_client(store: Store) -> TestClient:
    settings = Settings(api_keys=[SecretStr(KEY_A), SecretStr(KEY_B)])
    return TestClient(create_app(settings, store), raise_server_exceptions=False)


@pytest.fixture
def client(store: Store) -> Iterator[TestClient]:
    with keyed_client(store) as test_client:
        yield test_client


def stl() -> bytes:
    """A 12-triangle box as ASCII STL."""
    lines = ["solid box"]
    for tri in box_mesh((0.1, 0.1, 0.1)).triangles():
        lines += ["facet normal 0 0 0", "outer loop"]
        lines += [f"vertex {x:g} {y:g} {z:g}" for x, y, z in tri]
        lines += ["endloop", "endfacet"]
    return ("\n".join([*lines, "endsolid box"]) + "\n").encode()


def as_key(key: str) -> dict[str, str]:
    return {"X-API-Key": key}


def test_tenant_of_a_key_is_t_and_16_hex_of_its_sha256() -> None:
    assert tenant_of_key(KEY_A) == "t_" + hashlib.sha256(KEY_A.encode()).hexdigest()[:16]
    ring = KeyRing([SecretStr(KEY_A), SecretStr(KEY_B)])
    assert ring.tenant(KEY_B) == tenant_of_key(KEY_B)
    assert ring.tenant(KEY_A[:-1]) is None and ring.tenant(KEY_A + "x") is None
    assert ring.tenant("") is None and not ring.open
    assert KeyRing([]).open and KeyRing([]).tenants() == ["public"]


def test_open_service_needs_no_key_and_is_one_tenant(store: Store) -> None:
    with TestClient(create_app(Settings(api_keys=[]), store)) as client:
        job = client.post("/v1/jobs", json=EXAMPLE_JOB).json()
        assert client.get("/v1/jobs").json()["items"][0]["id"] == job["id"]
        # A key is ignored when none is configured: still the same (only) tenant.
        assert client.get(f"/v1/jobs/{job['id']}", headers=as_key("whatever")).status_code == 200
    assert store.get_job("public", job["id"]) is not None


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/v1/jobs"),
        ("POST", "/v1/jobs"),
        ("GET", "/v1/jobs/job_x"),
        ("GET", "/v1/jobs/job_x/result"),
        ("POST", "/v1/jobs/job_x/cancel"),
        ("DELETE", "/v1/jobs/job_x"),
        ("POST", "/v1/meshes"),
        ("GET", "/v1/meshes/mesh_x"),
        ("GET", "/v1/robots"),
        ("GET", "/v1/robots/ur5e"),
        ("POST", "/v1/robots"),
    ],
)
@pytest.mark.parametrize("key", [None, "wrong-key", KEY_A[:-1], ""])
def test_missing_or_wrong_key_is_a_401_problem(
    client: TestClient, method: str, path: str, key: str | None
) -> None:
    headers = {} if key is None else as_key(key)
    body: Any = EXAMPLE_JOB if method == "POST" and path == "/v1/jobs" else None
    response = client.request(method, path, headers=headers, json=body)
    assert response.status_code == 401, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    assert response.headers["www-authenticate"] == 'ApiKey header="X-API-Key"'
    problem = response.json()
    assert problem["type"].endswith("/unauthorized") and "X-API-Key" in problem["detail"]


def test_operations_endpoints_need_no_key(client: TestClient) -> None:
    for path in ("/healthz", "/readyz", "/metrics", "/openapi.json"):
        assert client.get(path).status_code == 200, path


def test_each_key_sees_only_its_own_jobs(client: TestClient, store: Store) -> None:
    a = client.post("/v1/jobs", json=EXAMPLE_JOB, headers=as_key(KEY_A)).json()
    b = client.post("/v1/jobs", json=EXAMPLE_JOB, headers=as_key(KEY_B)).json()
    assert store.get_job(tenant_of_key(KEY_A), a["id"]) is not None
    assert [j["id"] for j in client.get("/v1/jobs", headers=as_key(KEY_A)).json()["items"]] == [
        a["id"]
    ]
    assert [j["id"] for j in client.get("/v1/jobs", headers=as_key(KEY_B)).json()["items"]] == [
        b["id"]
    ]
    for method, suffix in [("GET", ""), ("GET", "/result"), ("POST", "/cancel"), ("DELETE", "")]:
        response = client.request(method, f"/v1/jobs/{a['id']}{suffix}", headers=as_key(KEY_B))
        assert response.status_code == 404, (method, suffix)
    assert client.get(f"/v1/jobs/{a['id']}", headers=as_key(KEY_A)).json()["status"] == "queued"


def test_idempotency_keys_are_per_api_key(client: TestClient) -> None:
    headers_a = {**as_key(KEY_A), "Idempotency-Key": "same"}
    headers_b = {**as_key(KEY_B), "Idempotency-Key": "same"}
    a = client.post("/v1/jobs", json=EXAMPLE_JOB, headers=headers_a)
    b = client.post("/v1/jobs", json={**EXAMPLE_JOB, "name": "other"}, headers=headers_b)
    assert a.status_code == b.status_code == 202 and a.json()["id"] != b.json()["id"]


def test_meshes_and_robots_belong_to_their_key(client: TestClient) -> None:
    mesh = client.post(
        "/v1/meshes", files={"file": ("box.stl", stl())}, headers=as_key(KEY_A)
    ).json()
    assert client.get(f"/v1/meshes/{mesh['id']}", headers=as_key(KEY_A)).status_code == 200
    assert client.get(f"/v1/meshes/{mesh['id']}", headers=as_key(KEY_B)).status_code == 404
    doc = copy.deepcopy(EXAMPLE_JOB)
    doc["part"] = {"mesh_id": mesh["id"]}
    refused = client.post("/v1/jobs", json=doc, headers=as_key(KEY_B))
    assert refused.status_code == 422 and refused.json()["errors"][0]["field"] == "part.mesh_id"
    assert client.post("/v1/jobs", json=doc, headers=as_key(KEY_A)).status_code == 202
    # The same bytes uploaded by the other key are that key's own mesh (created anew).
    again = client.post("/v1/meshes", files={"file": ("box.stl", stl())}, headers=as_key(KEY_B))
    assert again.status_code == 201
