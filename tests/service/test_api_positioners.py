"""/v1/positioners and positioner jobs over HTTP against a real store: the catalog, a job that
names a catalog table is admitted, bad positioner input is a 422 naming the field; a positioner
given as URDF is parsed in the document sandbox, never in the API process."""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from engine.positioners.catalog import load_positioner, positioner_ids
from schemas.job import parse_job
from service.api.app import create_app
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store import Store

PROBLEM = "application/problem+json"
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "positioner_spiral_seam_floor.json"


@pytest.fixture
def client(store: Store, sandbox: DocumentSandbox) -> Iterator[TestClient]:
    app = create_app(Settings(api_keys=[]), store, sandbox=sandbox)
    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def _problem(response: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    if field is not None:
        assert field in [e["field"] for e in body["errors"]], body
    return body


def test_the_catalog_lists_every_positioner_with_its_axes(client: TestClient) -> None:
    items = client.get("/v1/positioners").json()["items"]
    assert [p["id"] for p in items] == positioner_ids()
    tilt = next(p for p in items if p["id"] == "abb_irbp_a500_h700")
    assert tilt["type"] == "tilt_rotate" and [a["name"] for a in tilt["axes"]] == [
        "tilt",
        "rotation",
    ]
    assert tilt["axes"][0]["min_deg"] < 0 < tilt["axes"][0]["max_deg"]
    assert tilt["faceplate_height"] == pytest.approx(0.7) and tilt["source"]
    one = client.get("/v1/positioners/yaskawa_msr355").json()
    assert one["type"] == "turntable" and len(one["axes"]) == 1
    missing = _problem(client.get("/v1/positioners/irbp_z9"), 404)
    assert "abb_irbp_a250" in missing["detail"] and missing["known"] == positioner_ids()


def test_a_positioner_job_is_admitted_and_queued_as_sent(client: TestClient, store: Store) -> None:
    doc = json.loads(EXAMPLE.read_text())
    response = client.post("/v1/jobs", json=doc)
    assert response.status_code == 202, response.text
    claim = store.claim_next("test-worker", lease_s=30.0, max_attempts=3)
    assert claim is not None
    job = parse_job(claim.job.spec)
    assert job.positioner is not None and job.positioner.id == "abb_irbp_a500_h700"


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"id": "irbp_z9"}, "positioner.id", "known: abb_irbp_a250"),
        (
            {"fixture": {"position": [0.0, 0.0, 0.05], "quat_wxyz": [1, 0, 0, 0]}},
            "positioner.fixture",
            "into the faceplate",
        ),
        (
            {"down_hand": {"enabled": False}, "angles": {"mode": "fixed", "values_deg": [1.0]}},
            "positioner.angles.values_deg",
            "has 2 axes",
        ),
        ({"down_hand": {"enabled": False}}, "positioner.angles", "must be given"),
        (
            {"parametric": {"type": "turntable", "axes": [{"min_deg": -10, "max_deg": 10}]}},
            "positioner",
            "got id, parametric",
        ),
        ({"down_hand": {"tolerance_deg": 0.0}}, "positioner.down_hand.tolerance_deg", ""),
    ],
)
def test_bad_positioner_input_is_a_problem_naming_the_field(
    client: TestClient, change: dict[str, Any], field: str, words: str
) -> None:
    doc = json.loads(EXAMPLE.read_text())
    doc["positioner"] = {**copy.deepcopy(doc["positioner"]), **change}
    body = _problem(client.post("/v1/jobs", json=doc), 422, field)
    message = next(e["message"] for e in body["errors"] if e["field"] == field)
    assert words in message, message


# ------------------------------------------------------------------ a positioner of the job's URDF


def _urdf_job(urdf: str, tip_link: str = "faceplate") -> dict[str, Any]:
    doc = json.loads(EXAMPLE.read_text())
    positioner = {k: v for k, v in doc["positioner"].items() if k != "id"}
    doc["positioner"] = {**positioner, "urdf": urdf, "base_link": "base_link", "tip_link": tip_link}
    return doc


def test_a_urdf_positioner_is_parsed_in_the_sandbox_and_the_job_admitted(
    client: TestClient, store: Store, sandbox: DocumentSandbox, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.engine.test_positioner_urdf import model_urdf

    def not_here(*args: object, **kwargs: object) -> None:
        raise AssertionError("a positioner's URDF was parsed in the API process")

    # The API process's loader fails if called; the sandbox's children have their own.
    monkeypatch.setattr("engine.positioners.urdf.load_urdf_positioner", not_here)
    tasks: list[tuple[str, dict[str, Any]]] = []
    call = sandbox.call

    def spy(task: str, args: dict[str, Any], blob: bytes | None = None) -> dict[str, Any]:
        tasks.append((task, args))
        return call(task, args, blob)

    monkeypatch.setattr(sandbox, "call", spy)
    urdf = model_urdf(load_positioner("abb_irbp_a500_h700"), "irbp_a500")
    response = client.post("/v1/jobs", json=_urdf_job(urdf))
    assert response.status_code == 202, response.text
    assert [t for t, _ in tasks] == ["job"]
    assert tasks[0][1]["spec"]["positioner"]["urdf"] == urdf
    claim = store.claim_next("test-worker", lease_s=30.0, max_attempts=3)
    assert claim is not None
    job = parse_job(claim.job.spec)
    assert job.positioner is not None and job.positioner.urdf == urdf


def test_a_bad_positioner_urdf_is_a_problem_naming_its_field(client: TestClient) -> None:
    from tests.engine.test_positioner_urdf import model_urdf

    good = model_urdf(load_positioner("abb_irbp_a500_h700"))
    three = good.replace(
        "</robot>",
        '<link name="extra"/><joint name="third" type="revolute"><parent link="faceplate"/>'
        '<child link="extra"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>',
    )
    cases = [
        (_urdf_job(three, "extra"), "positioner.urdf", "1 or 2 moving joints; this chain"),
        (_urdf_job("<robot name='x'><link name='a'></robot>"), "positioner.urdf", "not XML"),
        (_urdf_job(good, "plate"), "positioner.tip_link", "tip_link 'plate' not found"),
        (_urdf_job("<link/>"), "positioner.urdf", "no <robot> element"),
    ]
    for doc, field, words in cases:
        body = _problem(client.post("/v1/jobs", json=doc), 422, field)
        message = next(e["message"] for e in body["errors"] if e["field"] == field)
        assert words in message, message
    missing = _urdf_job(good)
    del missing["positioner"]["tip_link"]
    _problem(client.post("/v1/jobs", json=missing), 422, "positioner.tip_link")
