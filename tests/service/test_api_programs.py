"""/v1/jobs/{id}/programs over HTTP against a real store (SQLite and PostgreSQL).

Jobs are solved by the real engine and finished through the store's worker side; the
programs are then written by the API from the stored job and result (a catalog arm in
process, a URDF arm in the document sandbox). What each format holds is tested in
tests/engine/programs/; here: which formats a job lists, the downloads (file names, media
types, zips), and the 4xx problems that name the field and the formats that can.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from engine import solve_job
from schemas.job import parse_job
from schemas.result import Result
from service.api.app import create_app
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store import Store
from tests.engine.test_urdf import ur5_urdf

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
PROBLEM = "application/problem+json"


def _spec(robot: dict[str, Any], example: str = "paper_box_seam", **options: Any) -> dict[str, Any]:
    raw = json.loads((EXAMPLES / f"{example}.json").read_text())
    raw["robot"] = robot
    raw["options"].update(options)
    return parse_job(raw).model_dump(mode="json")


@pytest.fixture(scope="module")
def solved() -> dict[str, tuple[dict[str, Any], Result]]:
    """Specs and real results: a KUKA and a UR job, a URDF UR5 job (solved as the catalog UR5,
    whose kinematics it has), an infeasible and a subdivided one, a KUKA and a UR job with a
    positioner."""
    out: dict[str, tuple[dict[str, Any], Result]] = {}
    for key, robot, example, options in (
        ("kuka", {"id": "kuka_kr6_r900"}, "paper_box_seam", {}),
        ("ur", {"id": "ur5e"}, "paper_box_seam", {}),
        ("ur5", {"id": "ur5"}, "paper_flat_table", {}),
        ("infeasible", {"id": "kuka_kr6_r900"}, "paper_unreachable", {}),
        ("split", {"id": "kuka_kr6_r900"}, "paper_unreachable", {"subdivide": True}),
        ("positioner_kuka", {"id": "kuka_kr6_r900"}, "positioner_spiral_seam", {}),
        ("positioner_ur", {"id": "ur10"}, "positioner_spiral_seam", {}),
    ):
        spec = _spec(robot, example, **options)
        out[key] = (spec, solve_job(parse_job(spec)))
    spec, result = out.pop("ur5")
    out["urdf"] = ({**spec, "robot": {"urdf": ur5_urdf()}}, result)
    assert out["infeasible"][1].status == "infeasible"
    assert out["split"][1].status == "subdivided"
    assert out["positioner_kuka"][1].status == out["positioner_ur"][1].status == "feasible"
    return out


@pytest.fixture
def client(store: Store, sandbox: DocumentSandbox) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(api_keys=[]), store, sandbox=sandbox)) as c:
        yield c


def _finished(store: Store, solved: dict[str, tuple[dict[str, Any], Result]], key: str) -> str:
    spec, result = solved[key]
    record, _ = store.create_job("public", spec, name=key, robot_id=key)
    claim = store.claim_next("w1", lease_s=30.0, max_attempts=3)
    assert claim is not None and claim.job.id == record.id
    assert store.finish(claim.token, result.model_dump(mode="json"), result.feasible)
    return record.id


def _problem(response: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    if field is not None:
        assert [e["field"] for e in body["errors"]] == [field], body
    return body


def test_a_kuka_job_lists_krl_and_the_trajectories(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "kuka")
    link = client.get(f"/v1/jobs/{job_id}").json()["links"]["programs"]
    listing = client.get(link)
    assert listing.status_code == 200, listing.text
    body = listing.json()
    assert [f["format"] for f in body["formats"]] == ["krl", "csv", "json"]
    assert body["pieces"] == 1 and body["note"] is None
    for f in body["formats"]:
        assert f["href"] == f"/v1/jobs/{job_id}/programs/{f['format']}"


def test_krl_downloads_as_one_zip_of_its_src_and_dat(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "kuka")
    response = client.get(f"/v1/jobs/{job_id}/programs/krl")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/zip"
    disposition = response.headers["content-disposition"]
    assert disposition.startswith('attachment; filename="') and disposition.endswith('.zip"')
    names = zipfile.ZipFile(io.BytesIO(response.content)).namelist()
    assert sorted(n.rsplit(".", 1)[1].lower() for n in names) == ["dat", "src"]
    again = client.get(f"/v1/jobs/{job_id}/programs/krl")
    assert again.content == response.content, "the same program is the same bytes"


def test_a_trajectory_downloads_as_one_named_file(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "ur")
    response = client.get(f"/v1/jobs/{job_id}/programs/json")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/json")
    assert response.headers["content-disposition"].endswith('.json"')
    points = response.json()["points"]
    assert len(points) == len(solved["ur"][1].trajectory)
    script = client.get(f"/v1/jobs/{job_id}/programs/urscript")
    assert script.status_code == 200 and script.headers["content-disposition"].endswith('.script"')


def test_another_vendors_language_is_422_naming_those_that_can(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "kuka")
    body = _problem(client.get(f"/v1/jobs/{job_id}/programs/rapid"), 422, "format")
    assert body["formats"] == ["krl", "csv", "json"]
    assert "ABB" in body["detail"] and "KUKA" in body["detail"]
    body = _problem(client.get(f"/v1/jobs/{job_id}/programs/gcode"), 422, "format")
    assert "known: urscript, krl, rapid, fanuc, val3, csv, json" in body["detail"]
    _problem(client.get(f"/v1/jobs/{job_id}/programs/krl", params={"approach_mm": -1}), 422)
    _problem(client.get(f"/v1/jobs/{job_id}/programs/krl", params={"piece": 1}), 422, "piece")


def test_a_positioner_job_is_not_offered_urscript_or_val3(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    """URScript and VAL3 cannot drive a coordinated positioner: not listed, and asked for a
    422 problem naming the formats that can; KRL and the trajectories are written."""
    job_id = _finished(store, solved, "positioner_kuka")
    body = client.get(f"/v1/jobs/{job_id}/programs").json()
    assert [f["format"] for f in body["formats"]] == ["krl", "csv", "json"]
    for fmt in ("urscript", "val3"):
        body = _problem(client.get(f"/v1/jobs/{job_id}/programs/{fmt}"), 422, "format")
        assert body["formats"] == ["krl", "csv", "json"]
        assert "positioner" in body["detail"] and "krl, csv, json" in body["detail"]
    krl = client.get(f"/v1/jobs/{job_id}/programs/krl")
    assert krl.status_code == 200 and krl.headers["content-type"] == "application/zip"
    csv = client.get(f"/v1/jobs/{job_id}/programs/csv")
    assert csv.status_code == 200, csv.text
    header = next(line for line in csv.text.splitlines() if not line.startswith("#"))
    assert header.endswith(",tilt,rotation")

    job_id = _finished(store, solved, "positioner_ur")
    body = client.get(f"/v1/jobs/{job_id}/programs").json()
    assert [f["format"] for f in body["formats"]] == ["csv", "json"]
    body = _problem(client.get(f"/v1/jobs/{job_id}/programs/urscript"), 422, "format")
    assert body["formats"] == ["csv", "json"] and "positioner" in body["detail"]
    body = _problem(client.get(f"/v1/jobs/{job_id}/programs/val3"), 422, "format")
    assert body["formats"] == ["csv", "json"]


def test_an_infeasible_result_has_no_programs_and_says_why(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "infeasible")
    body = client.get(f"/v1/jobs/{job_id}/programs").json()
    assert body["formats"] == [] and "no feasible placement" in body["note"]
    body = _problem(client.get(f"/v1/jobs/{job_id}/programs/csv"), 422, "format")
    assert body["formats"] == []


def test_a_subdivided_result_is_programmed_piece_by_piece(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "split")
    pieces = len(solved["split"][1].subpaths)
    body = client.get(f"/v1/jobs/{job_id}/programs").json()
    assert body["pieces"] == pieces and all(f["href"].endswith("?piece=0") for f in body["formats"])
    _problem(client.get(f"/v1/jobs/{job_id}/programs/csv"), 422, "piece")
    _problem(client.get(f"/v1/jobs/{job_id}/programs/csv", params={"piece": pieces}), 422, "piece")
    texts = set()
    for piece in range(pieces):
        response = client.get(f"/v1/jobs/{job_id}/programs/csv", params={"piece": piece})
        assert response.status_code == 200, response.text
        texts.add(response.text)
    assert len(texts) == pieces, "each piece its own program"


def test_a_urdf_arm_gets_the_trajectories_written_in_the_sandbox(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    job_id = _finished(store, solved, "urdf")
    body = client.get(f"/v1/jobs/{job_id}/programs").json()
    assert [f["format"] for f in body["formats"]] == ["csv", "json"]
    response = client.get(f"/v1/jobs/{job_id}/programs/csv")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/csv")
    _problem(client.get(f"/v1/jobs/{job_id}/programs/urscript"), 422, "format")


def test_no_programs_before_success_and_for_unknown_jobs(
    client: TestClient, store: Store, solved: dict[str, tuple[dict[str, Any], Result]]
) -> None:
    record, _ = store.create_job("public", solved["kuka"][0], name="queued", robot_id="k")
    body = _problem(client.get(f"/v1/jobs/{record.id}/programs"), 409)
    assert body["job_status"] == "queued"
    _problem(client.get(f"/v1/jobs/{record.id}/programs/krl"), 409)
    _problem(client.get("/v1/jobs/job_nope/programs"), 404)
    _problem(client.get("/v1/jobs/job_nope/programs/krl"), 404)


def test_a_program_for_a_urdf_positioner_is_written_in_the_sandbox(
    client: TestClient,
    store: Store,
    sandbox: DocumentSandbox,
    solved: dict[str, tuple[dict[str, Any], Result]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The catalog table written as URDF gives the catalog's answer; its program must be
    # written where the URDF can be parsed safely: the sandbox, not the API process.
    from engine.positioners.catalog import load_positioner
    from tests.engine.test_positioner_urdf import model_urdf

    spec, result = solved["positioner_kuka"]
    positioner = {k: v for k, v in spec["positioner"].items() if k != "id"}
    urdf = model_urdf(load_positioner("abb_irbp_a500_h700"))
    positioner.update(urdf=urdf, base_link="base_link", tip_link="faceplate")
    solved["positioner_urdf"] = ({**spec, "positioner": positioner}, result)
    job_id = _finished(store, solved, "positioner_urdf")

    def not_here(*args: object, **kwargs: object) -> None:
        raise AssertionError("a positioner's URDF was parsed in the API process")

    monkeypatch.setattr("engine.positioners.urdf.load_urdf_positioner", not_here)
    tasks: list[str] = []
    call = sandbox.call

    def spy(task: str, args: dict[str, Any], blob: bytes | None = None) -> dict[str, Any]:
        tasks.append(task)
        return call(task, args, blob)

    monkeypatch.setattr(sandbox, "call", spy)
    response = client.get(f"/v1/jobs/{job_id}/programs/krl")
    assert response.status_code == 200, response.text
    assert tasks == ["program"]
