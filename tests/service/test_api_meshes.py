"""/v1/meshes over HTTP against a real store: upload STL (binary, ASCII) and OBJ files, units,
content addressing, parse errors naming ``file``, 415, and jobs that name an uploaded mesh."""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from engine.mesh import box_mesh
from schemas.job import EXAMPLE_JOB
from service.api.app import create_app
from service.api.meshes import detect_format
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store import Store
from tests.service.serving import sheet_stl

PROBLEM = "application/problem+json"


@pytest.fixture
def client(store: Store, sandbox: DocumentSandbox) -> Iterator[TestClient]:
    app = create_app(Settings(api_keys=[]), store, sandbox=sandbox)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def binary_stl(size: tuple[float, float, float] = (400.0, 300.0, 20.0), copies: int = 1) -> bytes:
    """A closed box (12 triangles per copy) as binary STL, in whatever unit ``size`` is."""
    triangles = np.tile(box_mesh(size).triangles(), (copies, 1, 1)).astype("<f4")
    record = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    rows = np.zeros(len(triangles), dtype=record)
    rows["vertices"] = triangles
    return b"binary box".ljust(80, b" ") + np.uint32(len(rows)).tobytes() + rows.tobytes()


def ascii_stl() -> bytes:
    lines = ["solid box"]
    for tri in box_mesh((1.0, 2.0, 3.0)).triangles():
        lines += ["facet normal 0 0 0", "outer loop"]
        lines += [f"vertex {x:g} {y:g} {z:g}" for x, y, z in tri]
        lines += ["endloop", "endfacet"]
    return ("\n".join([*lines, "endsolid box"]) + "\n").encode()


def obj_text() -> bytes:
    mesh = box_mesh((2.0, 2.0, 2.0))
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    return ("\n".join(lines) + "\n").encode()


def upload(client: TestClient, data: bytes, filename: str = "part.stl", **form: str) -> Any:
    return client.post("/v1/meshes", files={"file": (filename, data)}, data=form)


def assert_problem(response: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    if field is not None:
        assert field in [e["field"] for e in body["errors"]], body
    return body


def test_upload_binary_stl_in_mm_reports_metres(client: TestClient) -> None:
    data = binary_stl()
    response = upload(client, data, units="mm")
    assert response.status_code == 201, response.text
    mesh = response.json()
    digest = hashlib.sha256(data).hexdigest()
    assert mesh["id"] == "mesh_" + digest[:32] and mesh["sha256"] == digest
    assert mesh["format"] == "stl" and mesh["units"] == "mm" and mesh["triangles"] == 12
    assert mesh["size_bytes"] == len(data) == 84 + 50 * 12
    assert np.allclose(mesh["bbox"]["min"], [-0.2, -0.15, -0.01])
    assert np.allclose(mesh["bbox"]["max"], [0.2, 0.15, 0.01])
    assert response.headers["location"] == f"/v1/meshes/{mesh['id']}"
    assert client.get(response.headers["location"]).json() == mesh


def test_same_bytes_give_the_same_mesh_with_200(client: TestClient) -> None:
    first = upload(client, binary_stl())
    again = upload(client, binary_stl(), filename="renamed.stl")
    assert first.status_code == 201 and again.status_code == 200
    assert again.json() == first.json()


def test_default_units_are_millimetres_and_ascii_stl_and_obj_parse(client: TestClient) -> None:
    # The same default as a mesh inlined in a job: CAD exports are in millimetres.
    stl = upload(client, ascii_stl(), filename="box.STL").json()
    assert stl["format"] == "stl" and stl["units"] == "mm" and stl["triangles"] == 12
    assert np.allclose(stl["bbox"]["max"], [0.0005, 0.001, 0.0015])
    obj = upload(client, obj_text(), filename="box.obj", units="cm").json()
    assert obj["format"] == "obj" and np.allclose(obj["bbox"]["max"], [0.01, 0.01, 0.01])


def test_format_comes_from_the_content_when_the_name_says_nothing(client: TestClient) -> None:
    assert upload(client, binary_stl(), filename="upload.bin").json()["format"] == "stl"
    assert upload(client, obj_text(), filename="blob").json()["format"] == "obj"
    body = assert_problem(upload(client, b"\x00\x01 not a mesh", filename="blob"), 422, "format")
    assert "format=stl" in body["detail"]
    assert detect_format(None, ascii_stl()) == "stl"


def test_unparsable_file_is_422_naming_file(client: TestClient) -> None:
    truncated = binary_stl()[:-7]
    body = assert_problem(upload(client, truncated, filename="cut.stl"), 422, "file")
    assert body["detail"].startswith("file: STL")
    assert_problem(upload(client, b"v 0 0 0\nf 1 2 3\n", filename="bad.obj"), 422, "file")


def test_more_than_200000_triangles_is_422_naming_file(client: TestClient) -> None:
    data = binary_stl(copies=200_000 // 12 + 1)
    body = assert_problem(upload(client, data), 422, "file")
    assert "200000" in body["detail"]


def test_bad_units_or_format_are_422_naming_the_form_field(client: TestClient) -> None:
    assert_problem(upload(client, binary_stl(), units="furlong"), 422, "units")
    assert_problem(upload(client, binary_stl(), format="step"), 422, "format")
    assert_problem(
        client.post("/v1/meshes", data={"units": "m"}, files={"x": ("a", b"1")}), 422, "file"
    )


def test_upload_that_is_not_multipart_is_415(client: TestClient) -> None:
    response = client.post(
        "/v1/meshes", content=binary_stl(), headers={"content-type": "model/stl"}
    )
    assert_problem(response, 415, "Content-Type")


def test_unknown_mesh_is_404(client: TestClient) -> None:
    body = assert_problem(client.get("/v1/meshes/mesh_nope"), 404)
    assert "mesh 'mesh_nope' not found" in body["detail"]


def test_a_job_can_name_an_uploaded_mesh(client: TestClient, store: Store) -> None:
    mesh = upload(client, binary_stl(), units="mm").json()
    doc = copy.deepcopy(EXAMPLE_JOB)
    doc["part"] = {"name": "plate", "mesh_id": mesh["id"]}
    response = client.post("/v1/jobs", json=doc)
    assert response.status_code == 202, response.text
    claim = store.claim_next("test-worker", lease_s=30.0, max_attempts=3)
    assert claim is not None and claim.job.spec["part"]["mesh_id"] == mesh["id"]
    assert store.mesh_bytes(claim.job.tenant, mesh["id"]) == binary_stl()


def test_a_flat_part_is_stored_with_a_warning_and_a_solid_one_without(client: TestClient) -> None:
    solid = upload(client, binary_stl())
    assert solid.status_code == 201 and solid.json()["warnings"] == []
    sheet = sheet_stl(100.0, 100.0)  # no thickness at all
    flat = upload(client, sheet, "sheet.stl")
    assert flat.status_code == 201, flat.text
    (warning,) = flat.json()["warnings"]
    assert "flat" in warning
    again = client.get(f"/v1/meshes/{flat.json()['id']}")
    assert again.json()["warnings"] == [warning]
