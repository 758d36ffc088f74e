"""/v1/robots over HTTP against a real store: the catalog, custom robots from URDF (validated by
loading them), conflicts, and a job that names a custom robot."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from engine.robots.catalog import load_robot, robot_ids
from engine.transforms import matrix_to_rpy
from schemas.job import EXAMPLE_JOB, parse_job
from service.api.app import create_app
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store import Store

PROBLEM = "application/problem+json"


@pytest.fixture
def client(store: Store, sandbox: DocumentSandbox) -> Iterator[TestClient]:
    app = create_app(Settings(api_keys=[]), store, sandbox=sandbox)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(f"{v:.17g}" for v in T[:3, 3])
    rpy = " ".join(f"{v:.17g}" for v in matrix_to_rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def ur5_urdf(name: str = "cell3_arm", joints: int = 6) -> str:
    """The catalog UR5's kinematics written as URDF (``joints`` revolute joints)."""
    m = load_robot("ur5")
    parts = [f'<robot name="{name}">', '<link name="base_link"/>']
    parent = "base_link"
    for i in range(joints):
        child = f"link_{i + 1}"
        parts.append(
            f'<link name="{child}"><collision><geometry><cylinder radius="0.04" length="0.1"/>'
            "</geometry></collision></link>"
        )
        parts.append(
            f'<joint name="joint_{i + 1}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/>{_origin(m.chain.origins[i])}<axis xyz="0 0 1"/>'
            f'<limit lower="{float(m.lower[i])!r}" upper="{float(m.upper[i])!r}" effort="1" '
            f'velocity="{float(m.velocity[i])!r}"/></joint>'
        )
        parent = child
    parts.append('<link name="tool0"/>')
    parts.append(
        f'<joint name="flange" type="fixed"><parent link="{parent}"/><child link="tool0"/>'
        f"{_origin(m.chain.flange)}</joint>"
    )
    return "\n".join([*parts, "</robot>"])


def robot_doc(**changes: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"id": "cell3_arm", "urdf": ur5_urdf(), "name": "Cell 3 arm"}
    doc.update(changes)
    return doc


def assert_problem(response: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    if field is not None:
        assert field in [e["field"] for e in body["errors"]], body
    return body


def test_catalog_lists_every_arm_with_joints_limits_and_reach(client: TestClient) -> None:
    items = client.get("/v1/robots").json()["items"]
    assert [r["id"] for r in items] == robot_ids()
    ur5e = client.get("/v1/robots/ur5e").json()
    assert ur5e == next(r for r in items if r["id"] == "ur5e")
    assert ur5e["kinematics"] == "ur" and ur5e["custom"] is False and ur5e["vendor"]
    assert ur5e["joints"][0]["name"] == "shoulder_pan_joint"
    assert len(ur5e["joints"]) == 6 and all(j["lower"] < j["upper"] for j in ur5e["joints"])
    assert 0.8 < ur5e["reach"] < 1.0


def test_unknown_robot_is_404_listing_the_known_ids(client: TestClient) -> None:
    body = assert_problem(client.get("/v1/robots/ur11"), 404)
    assert "robot 'ur11' not found; known: abb_irb2400" in body["detail"]
    assert body["known"] == robot_ids()


def test_create_a_custom_robot_from_urdf(client: TestClient) -> None:
    response = client.post("/v1/robots", json=robot_doc())
    assert response.status_code == 201, response.text
    robot = response.json()
    assert robot["id"] == "cell3_arm" and robot["name"] == "Cell 3 arm" and robot["custom"]
    assert robot["kinematics"] == "urdf" and robot["vendor"] == ""
    assert robot["base_link"] == "base_link" and robot["tip_link"] == "tool0"
    ur5 = load_robot("ur5")
    assert np.allclose([j["lower"] for j in robot["joints"]], ur5.lower)
    assert np.allclose([j["velocity"] for j in robot["joints"]], ur5.velocity)
    assert robot["reach"] > 0 and robot["created_at"].endswith("Z")
    assert response.headers["location"] == "/v1/robots/cell3_arm"
    assert client.get("/v1/robots/cell3_arm").json() == robot
    assert client.get("/v1/robots").json()["items"][-1] == robot
    assert "cell3_arm" in assert_problem(client.get("/v1/robots/nope"), 404)["known"]


def test_same_robot_again_is_200_another_document_is_409(client: TestClient) -> None:
    assert client.post("/v1/robots", json=robot_doc()).status_code == 201
    again = client.post("/v1/robots", json=robot_doc())
    assert again.status_code == 200 and again.json()["id"] == "cell3_arm"
    other = client.post("/v1/robots", json=robot_doc(urdf=ur5_urdf(name="other")))
    assert_problem(other, 409, "id")


def test_a_catalog_id_cannot_be_taken(client: TestClient) -> None:
    body = assert_problem(client.post("/v1/robots", json=robot_doc(id="ur5e")), 409, "id")
    assert "catalog" in body["detail"]


@pytest.mark.parametrize(
    ("changes", "field", "words"),
    [
        ({"urdf": "<robot name='x'"}, "urdf", "not XML"),
        ({"urdf": ur5_urdf(joints=5)}, "urdf", "5 revolute joints"),
        ({"base_link": "world"}, "base_link", "base_link 'world' not found; links are"),
        ({"tip_link": "flange"}, "tip_link", "tip_link 'flange' not found"),
        ({"id": "has space"}, "id", "pattern"),
        ({"colour": "red"}, "colour", "unknown field"),
    ],
)
def test_a_urdf_that_does_not_load_is_422_naming_the_field(
    client: TestClient, changes: dict[str, Any], field: str, words: str
) -> None:
    body = assert_problem(client.post("/v1/robots", json=robot_doc(**changes)), 422, field)
    assert words in body["detail"], body["detail"]


def test_a_job_can_name_a_custom_robot(client: TestClient, store: Store) -> None:
    client.post("/v1/robots", json=robot_doc())
    doc = copy.deepcopy(EXAMPLE_JOB)
    doc["robot"] = {"id": "cell3_arm"}
    doc["options"] = {"branches": [0]}  # numerical IK has its own branches; 0 always exists
    response = client.post("/v1/jobs", json=doc)
    assert response.status_code == 202, response.text
    assert response.json()["robot_id"] == "cell3_arm"
    claim = store.claim_next("test-worker", lease_s=30.0, max_attempts=3)
    assert claim is not None and parse_job(claim.job.spec).robot.id == "cell3_arm"
