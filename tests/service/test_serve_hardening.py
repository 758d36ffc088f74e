"""Hostile and careless clients against a real ``cellplace serve``, through HTTP.

Each request below once took the service down, hung it or blew up its memory. Now each is
answered with a problem, the service stays up (``/readyz`` 200 right after, the same API
process), and the API process's peak memory (VmHWM) grows by at most 3x the body plus 100 MB.
The documents are parsed in the document sandbox (``service.sandbox``); the supervisor restarts
what dies and takes its children with it.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas.job import EXAMPLE_JOB
from tests.engine.test_untrusted_documents import MESH_FILES, urdf_documents
from tests.service.serving import (
    START_S,
    FreezableProxy,
    Server,
    alive,
    clean_environment,
    descendants,
    sheet_stl,
    slow_job,
    vm_hwm_bytes,
    wait_done,
)

pytestmark = pytest.mark.slow  # real `cellplace serve` processes

MB = 1024 * 1024


# ------------------------------------------------------------------------------ documents


def chain_urdf(links: int) -> str:
    """A robot whose links are one long chain of fixed joints (pinocchio recurses per link)."""
    parts = ['<robot name="chain">']
    parts += [f'<link name="l{i}"/>' for i in range(links + 1)]
    parts += [
        f'<joint name="j{i}" type="fixed"><parent link="l{i}"/><child link="l{i + 1}"/></joint>'
        for i in range(links)
    ]
    return "".join(parts) + "</robot>"


def cycle_urdf() -> str:
    """``tip`` lies in a two-link cycle that hangs off nothing (a -> b -> a)."""
    return (
        '<robot name="cycle"><link name="root"/><link name="a"/><link name="b"/>'
        '<joint name="ab" type="revolute"><parent link="a"/><child link="b"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        '<joint name="ba" type="revolute"><parent link="b"/><child link="a"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        "</robot>"
    )


def ascii_stl(facets: int) -> bytes:
    facet = (
        b"facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
        b"endloop\nendfacet\n"
    )
    return b"solid big\n" + facet * facets + b"endsolid big\n"


def job_with_frames(frames: int) -> bytes:
    job = json.loads(json.dumps(EXAMPLE_JOB))
    frame = job["path"]["frames"][0]
    job["path"]["frames"] = [frame] * frames
    return json.dumps(job).encode()


# ---------------------------------------------------------------------------------- server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("hardening")
    started = Server(root / "data", 1, root / "serve.log")
    try:
        yield started
    finally:
        started.kill()


class Probe:
    """One request against the server, with what the test must see around it."""

    def __init__(self, server: Server) -> None:
        self.server = server
        self.client = httpx.Client(base_url=server.url, timeout=120.0)

    def request(self, method: str, path: str, body_bytes: int, **kwargs: Any) -> httpx.Response:
        """Send it; assert the API stayed up and within its memory bound; the response."""
        api = self.server.api_pid()
        before = vm_hwm_bytes(api)
        response = self.client.request(method, path, **kwargs)
        grown = vm_hwm_bytes(api) - before
        bound = 3 * body_bytes + 100 * MB
        assert grown <= bound, f"API peak memory grew {grown / MB:.0f} MB (> {bound / MB:.0f})"
        ready = self.client.get("/readyz")
        assert ready.status_code == 200, ready.text
        assert self.server.api_pid() == api, "the API process was restarted"
        return response

    def post_json(self, path: str, document: Any) -> httpx.Response:
        """POST ``document`` as JSON through :meth:`request`."""
        raw = json.dumps(document).encode()
        headers = {"Content-Type": "application/json"}
        return self.request("POST", path, len(raw), content=raw, headers=headers)


@pytest.fixture
def probe(server: Server) -> Iterator[Probe]:
    p = Probe(server)
    try:
        yield p
    finally:
        p.client.close()


def problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = response.json()
    return body


def fields(body: dict[str, Any]) -> list[str]:
    return [e["field"] for e in body.get("errors") or []]


# ------------------------------------------------------------ 1. a URDF that kills a parser


@pytest.mark.parametrize("route", ["robots", "jobs"])
def test_a_urdf_that_crashes_pinocchio_is_a_problem_not_a_dead_service(
    probe: Probe, route: str
) -> None:
    urdf = chain_urdf(5000)
    if route == "robots":
        body = {"id": "chain", "urdf": urdf, "base_link": "l0", "tip_link": "l5000"}
        expected = "urdf"
    else:
        body = {**EXAMPLE_JOB, "robot": {"urdf": urdf, "base_link": "l0", "tip_link": "l5000"}}
        expected = "robot.urdf"
    refused = problem(probe.post_json(f"/v1/{route}", body), 422)
    assert expected in fields(refused), refused


# ------------------------------------------------------------------ 2. a URDF that loops


def test_a_tip_link_in_a_cycle_is_refused_at_once(probe: Probe) -> None:
    body = {"id": "cycle", "urdf": cycle_urdf(), "base_link": "root", "tip_link": "a"}
    t0 = time.monotonic()
    response = probe.request("POST", "/v1/robots", 1000, json=body)
    assert time.monotonic() - t0 < 10.0
    refused = problem(response, 422)
    assert set(fields(refused)) & {"urdf", "tip_link"}, refused


# ----------------------------------------------------- 3. memory far beyond the body size


def test_a_31_mb_mesh_over_the_triangle_limit_is_refused_within_the_memory_bound(
    probe: Probe,
) -> None:
    data = ascii_stl(370_000)
    assert 30 * MB < len(data) < 32 * MB
    t0 = time.monotonic()
    response = probe.request(
        "POST",
        "/v1/meshes",
        len(data),
        files={"file": ("part.stl", data, "model/stl")},
        data={"units": "mm"},
    )
    refused = problem(response, 422)
    assert fields(refused) == ["file"] and "200000" in refused["detail"].replace(",", "")
    assert time.monotonic() - t0 < 20.0


def test_four_heavy_uploads_at_once_are_parsed_or_turned_away_and_polls_go_on(
    server: Server,
) -> None:
    data = ascii_stl(370_000)
    api = server.api_pid()
    before = vm_hwm_bytes(api)
    answers: list[int] = []

    def upload() -> None:
        with httpx.Client(base_url=server.url, timeout=120.0) as client:
            r = client.post("/v1/meshes", files={"file": ("p.stl", data, "model/stl")})
            answers.append(r.status_code)

    threads = [threading.Thread(target=upload) for _ in range(4)]
    with httpx.Client(base_url=server.url, timeout=30.0) as client:
        for thread in threads:
            thread.start()
        slowest = 0.0
        while any(t.is_alive() for t in threads):
            t0 = time.monotonic()
            assert client.get("/healthz").status_code == 200
            slowest = max(slowest, time.monotonic() - t0)
            time.sleep(0.1)
        for thread in threads:
            thread.join()
        assert client.get("/readyz").status_code == 200
    assert sorted(set(answers)) <= [422, 503], answers
    assert slowest < 2.0, f"a liveness probe took {slowest:.2f} s during the uploads"
    grown = vm_hwm_bytes(api) - before
    assert grown <= 4 * (3 * len(data)) + 100 * MB, f"grew {grown / MB:.0f} MB"
    assert server.api_pid() == api


def test_a_job_of_200000_frames_is_refused_before_it_is_parsed(probe: Probe) -> None:
    raw = job_with_frames(200_000)
    assert len(raw) > 13 * MB
    t0 = time.monotonic()
    response = probe.request(
        "POST", "/v1/jobs", len(raw), content=raw, headers={"Content-Type": "application/json"}
    )
    assert response.status_code in (413, 422), response.text
    assert "too-many-values" in response.text and "2000 path frames" in response.text
    assert time.monotonic() - t0 < 10.0


# -------------------------------------------- 6. processes that die, and what they held


def wait_for(what: str, condition: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_an_api_process_that_dies_is_restarted(tmp_path: Path) -> None:
    server = Server(tmp_path / "data", 0, tmp_path / "serve.log")
    try:
        first = server.api_pid()
        os.kill(first, signal.SIGKILL)
        wait_for("a new API process", lambda: server.api_pid() != first, START_S)
        with httpx.Client(base_url=server.url, timeout=START_S) as client:
            assert client.get("/healthz").status_code == 200
            assert client.get("/readyz").status_code == 200
        assert "restarting" in server.output()
    finally:
        server.kill()


def test_kill_9_of_serve_takes_its_processes_with_it_and_gives_the_job_back(
    tmp_path: Path,
) -> None:
    server = Server(tmp_path / "data", 1, tmp_path / "serve.log", CELLPLACE_LEASE_S="60")
    with httpx.Client(base_url=server.url, timeout=30.0) as client:
        job = client.post("/v1/jobs", json=slow_job()).json()
        wait_for(
            "the job to run",
            lambda: client.get(f"/v1/jobs/{job['id']}").json()["status"] == "running",
        )
    children = descendants(server.process.pid)
    assert len(children) >= 3  # API process, its parser, the worker
    server.process.kill()
    server.process.wait()
    wait_for("every child to exit", lambda: not any(alive(pid) for pid in children), 20.0)
    # The worker gave its job back: a new server takes it at once, not after the 60 s lease.
    again = Server(tmp_path / "data", 1, tmp_path / "serve2.log")
    try:
        with httpx.Client(base_url=again.url, timeout=30.0) as client:
            t0 = time.monotonic()
            done = wait_done(client, job["id"])
            assert done["status"] == "succeeded" and time.monotonic() - t0 < 45.0
    finally:
        again.kill()


def test_the_job_of_a_worker_that_died_is_queued_again_at_once(tmp_path: Path) -> None:
    # A long lease: without the supervisor's help the job would show "running" for 60 s.
    server = Server(tmp_path / "data", 1, tmp_path / "serve.log", CELLPLACE_LEASE_S="60")
    with server, httpx.Client(base_url=server.url, timeout=30.0) as client:
        job = client.post("/v1/jobs", json=slow_job()).json()
        wait_for(
            "the job to run",
            lambda: client.get(f"/v1/jobs/{job['id']}").json()["status"] == "running",
        )
        first = client.get(f"/v1/jobs/{job['id']}").json()
        (worker,) = server.children("service.worker")
        os.kill(worker, signal.SIGKILL)
        seen: set[str] = set()

        def requeued_or_rerun() -> bool:
            now = client.get(f"/v1/jobs/{job['id']}").json()
            seen.add(now["status"])
            return now["status"] == "queued" or now["started_at"] != first["started_at"]

        wait_for("the job back in the queue", requeued_or_rerun, 5.0)
        done = wait_done(client, job["id"])
        assert done["status"] == "succeeded" and done["attempts"] == 2
        assert done["started_at"] > first["started_at"]  # the last run's start


# --------------------------------------------------- 4. a database that stops answering


@pytest.mark.parametrize("queue", ["store", "procrastinate"])
def test_a_database_that_stops_answering_costs_503s_not_hangs(
    tmp_path: Path, pg_url: str, queue: str
) -> None:
    """The API answers 503 in bounded time while the database hangs, and all is well after.
    On the store queue the worker logs the outage once; on procrastinate's its queries wait
    for the database (procrastinate sets no client-side timeout), and a job submitted after
    the thaw is solved."""
    from sqlalchemy.engine import make_url

    url = make_url(pg_url)
    proxy = FreezableProxy((url.host or "127.0.0.1", url.port or 5432))
    proxied = url.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
    env = clean_environment(
        CELLPLACE_DATABASE_URL=proxied,
        CELLPLACE_DATABASE_TIMEOUT_S="2",
        CELLPLACE_POLL_INTERVAL_S="0.2",
        CELLPLACE_QUEUE=queue,
    )
    server = Server(tmp_path / "data", 1, tmp_path / "serve.log", env=env)
    try:
        with httpx.Client(base_url=server.url, timeout=30.0) as client:
            job = client.post("/v1/jobs", json=EXAMPLE_JOB).json()
            wait_done(client, job["id"])
            api = server.api_pid()
            peak = vm_hwm_bytes(api)
            proxy.freeze()
            t0 = time.monotonic()
            ready = client.get("/readyz")
            assert ready.status_code == 503 and time.monotonic() - t0 < 2.0
            for _ in range(3):
                t0 = time.monotonic()
                status = client.get(f"/v1/jobs/{job['id']}")
                assert status.status_code == 503, status.text
                assert time.monotonic() - t0 < 8.0
            time.sleep(5.0)  # the worker's idle polls fail all along
            proxy.thaw()
            wait_for("readiness again", lambda: client.get("/readyz").status_code == 200, 30.0)
            assert client.get(f"/v1/jobs/{job['id']}").status_code == 200
            assert server.api_pid() == api
            assert vm_hwm_bytes(api) - peak <= 100 * MB
            after = client.post("/v1/jobs", json=EXAMPLE_JOB).json()
            assert wait_done(client, after["id"])["status"] == "succeeded"
    finally:
        server.kill()
        proxy.close()
    log = server.output()
    if queue == "procrastinate":
        assert "Traceback" not in log, log
        return
    outage = [line for line in log.splitlines() if "does not answer" in line]
    worker_lines = [line for line in outage if "cellplace.worker" in line]
    assert len(worker_lines) == 1, "\n".join(outage)
    assert "Traceback" not in log.split("does not answer", 1)[1]


# ------------------------------------------- random documents never take the API down


@st.composite
def robot_bodies(draw: st.DrawFn) -> dict[str, Any]:
    """A robot body: one of the engine's random URDF documents (trees with cycles, second
    parents, junk, truncation, deep nesting), or a long chain around the parser's limits."""
    if draw(st.integers(0, 3)) == 0:
        n = draw(st.integers(500, 6000))
        return {"id": "chain", "urdf": chain_urdf(n), "base_link": "l0", "tip_link": f"l{n}"}
    urdf, base, tip = draw(urdf_documents())
    return {"id": "random", "urdf": urdf, "base_link": base, "tip_link": tip}


HYPOTHESIS = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@HYPOTHESIS
@given(robot_bodies())
def test_random_urdfs_never_take_the_api_down(server: Server, body: dict[str, Any]) -> None:
    probe = Probe(server)
    try:
        response = probe.post_json("/v1/robots", body)
        assert response.status_code in (200, 201, 409, 422, 503), response.text
    finally:
        probe.client.close()


@HYPOTHESIS
@given(MESH_FILES)
def test_random_meshes_never_take_the_api_down(server: Server, mesh: tuple[bytes, str]) -> None:
    data, fmt = mesh
    probe = Probe(server)
    try:
        response = probe.request(
            "POST",
            "/v1/meshes",
            len(data),
            files={"file": (f"part.{fmt}", data, "application/octet-stream")},
            data={"units": "mm"},
        )
        assert response.status_code in (200, 201, 422, 503), response.text
    finally:
        probe.client.close()


# ----------------------------------------------------------- 6. the smaller defects


def test_bodies_that_are_not_utf8_get_the_same_problem_on_every_json_route(probe: Probe) -> None:
    body = '{"name": "Schwei\u00dfnaht"}'.encode("latin-1")
    answers = []
    for route in ("/v1/jobs", "/v1/robots"):
        response = probe.request(
            "POST", route, len(body), content=body, headers={"Content-Type": "application/json"}
        )
        refused = problem(response, 422)
        assert "UTF-8" in refused["detail"]
        answers.append(refused["type"])
    assert answers[0] == answers[1]


def test_the_openapi_robot_example_is_accepted_and_open_security_is_optional(
    probe: Probe,
) -> None:
    document = probe.client.get("/openapi.json").json()
    for path, item in document["paths"].items():
        for operation in item.values():
            if path.startswith("/v1/"):
                assert {} in operation["security"], (path, operation["operationId"])
    examples = document["components"]["schemas"]["CustomRobotIn"]["examples"]
    assert examples
    for example in examples:
        response = probe.post_json("/v1/robots", example)
        assert response.status_code in (200, 201), response.text


def test_the_413_advice_fits_the_route(probe: Probe) -> None:
    big = b"x" * (33 * MB)
    mesh = problem(
        probe.request("POST", "/v1/meshes", len(big), files={"file": ("p.stl", big)}), 413
    )
    assert "CELLPLACE_MAX_BODY_BYTES" in mesh["detail"]
    assert "with POST /v1/meshes" not in mesh["detail"]
    job = problem(
        probe.request(
            "POST", "/v1/jobs", len(big), content=big, headers={"Content-Type": "application/json"}
        ),
        413,
    )
    assert "POST /v1/meshes" in job["detail"] and "part.mesh_id" in job["detail"]


def test_a_flat_part_is_accepted_with_a_warning_on_the_mesh_and_the_result(
    server: Server, probe: Probe
) -> None:
    sheet = sheet_stl(400.0, 300.0)
    uploaded = probe.request("POST", "/v1/meshes", len(sheet), files={"file": ("sheet.stl", sheet)})
    assert uploaded.status_code in (200, 201), uploaded.text
    assert any("flat" in w for w in uploaded.json()["warnings"])
    job = {**EXAMPLE_JOB, "part": {"name": "sheet", "mesh_id": uploaded.json()["id"]}}
    created = probe.client.post("/v1/jobs", json=job).json()
    done = wait_done(probe.client, created["id"])
    assert done["status"] == "succeeded"
    result = probe.client.get(f"/v1/jobs/{created['id']}/result").json()
    assert any("flat" in w for w in result["warnings"])


def test_solve_times_are_counted_once_whichever_api_process_answers(tmp_path: Path) -> None:
    server = Server(tmp_path / "data", 1, tmp_path / "serve.log", "--api-processes", "2")
    with server, httpx.Client(base_url=server.url, timeout=30.0) as client:
        assert len(server.children("service.api.server")) == 2
        ids = [client.post("/v1/jobs", json=EXAMPLE_JOB).json()["id"] for _ in range(3)]
        for job_id in ids:
            assert wait_done(client, job_id)["status"] == "succeeded"
        counts = set()
        for _ in range(20):  # new connections: the kernel spreads them over both processes
            with httpx.Client(base_url=server.url, timeout=30.0) as scraper:
                text = scraper.get("/metrics").text
            line = next(
                line
                for line in text.splitlines()
                if line.startswith('cellplace_job_solve_seconds_count{outcome="succeeded"}')
            )
            counts.add(float(line.split()[-1]))
        assert counts == {3.0}
