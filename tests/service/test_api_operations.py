"""/healthz, /readyz and /metrics against a real store."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from schemas.job import EXAMPLE_JOB
from service.api.app import create_app
from service.settings import Settings
from service.store import Store


@pytest.fixture
def client(store: Store) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(api_keys=[]), store), raise_server_exceptions=False) as c:
        yield c


def samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """Every sample of a Prometheus exposition, by (name, sorted labels)."""
    out = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_healthz_is_200(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}


def test_readyz_checks_the_store_and_the_workers(store: Store) -> None:
    alive = [2]
    app = create_app(Settings(api_keys=[]), store, workers_alive=lambda: alive[0])
    with TestClient(app) as client:
        assert client.get("/readyz").json() == {"status": "ready", "database": "ok", "workers": 2}
        alive[0] = 0
        response = client.get("/readyz")
        assert response.status_code == 503
        assert response.headers["content-type"].startswith("application/problem+json")
        problem = response.json()
        assert problem["workers"] == 0 and problem["database"] == "ok"
        assert "no worker process is alive" in problem["detail"]
    with TestClient(create_app(Settings(api_keys=[]), store)) as client:
        assert client.get("/readyz").json()["workers"] is None


def test_unreachable_store_is_503_not_500() -> None:
    broken = Store("postgresql+psycopg://root@127.0.0.1:1/nothing_listens_here")
    try:
        with TestClient(
            create_app(Settings(api_keys=[]), broken), raise_server_exceptions=False
        ) as client:
            assert client.get("/healthz").status_code == 200
            ready = client.get("/readyz")
            assert ready.status_code == 503 and ready.json()["database"] == "unreachable"
            listing = client.get("/v1/jobs")
            assert listing.status_code == 503 and listing.headers["retry-after"] == "1"
            assert listing.json()["type"].endswith("/store-unavailable")
            metrics = samples(client.get("/metrics").text)
            assert metrics[("cellplace_store_up", ())] == 0.0
    finally:
        broken.close()


def test_metrics_count_jobs_by_status_and_time_requests_by_route(client: TestClient) -> None:
    ids = [client.post("/v1/jobs", json=EXAMPLE_JOB).json()["id"] for _ in range(3)]
    client.post(f"/v1/jobs/{ids[0]}/cancel")
    for job_id in ids:
        client.get(f"/v1/jobs/{job_id}")
    client.get("/no/such/route")
    response = client.get("/metrics")
    assert response.headers["content-type"].startswith("text/plain")
    m = samples(response.text)
    assert m[("cellplace_jobs", (("status", "queued"),))] == 2
    assert m[("cellplace_jobs", (("status", "cancelled"),))] == 1
    assert m[("cellplace_jobs", (("status", "running"),))] == 0
    assert m[("cellplace_queue_depth", ())] == 2
    by_route = (("method", "GET"), ("route", "/v1/jobs/{job_id}"), ("status", "200"))
    assert m[("cellplace_http_request_duration_seconds_count", by_route)] == 3
    created = (("method", "POST"), ("route", "/v1/jobs"), ("status", "202"))
    assert m[("cellplace_http_request_duration_seconds_count", created)] == 3
    unmatched = (("method", "GET"), ("route", "<unmatched>"), ("status", "404"))
    assert m[("cellplace_http_request_duration_seconds_count", unmatched)] == 1
    assert not any(ids[0] in str(labels) for _, labels in m)  # templates, never concrete ids


def test_solve_time_counts_each_finished_job_once_in_every_api_process(
    client: TestClient, store: Store
) -> None:
    job = client.post("/v1/jobs", json=EXAMPLE_JOB).json()
    claim = store.claim_next("test-worker", lease_s=30.0, max_attempts=3)
    assert claim is not None
    outcome = (("outcome", "succeeded"),)
    assert samples(client.get("/metrics").text)[("cellplace_job_solve_seconds_count", outcome)] == 0
    result = {"feasible": False}  # the store keeps any JSON; the API never parses it
    assert store.finish(claim.token, result, feasible=False)
    # A second API process over the same store (several pollers, several processes).
    other_process = TestClient(create_app(Settings(api_keys=[]), store))
    for scraped in (client, other_process, client):
        client.get(f"/v1/jobs/{job['id']}")
        m = samples(scraped.get("/metrics").text)
        assert m[("cellplace_job_solve_seconds_count", outcome)] == 1
        assert m[("cellplace_job_solve_seconds_sum", outcome)] >= 0
        le_inf = (("le", "+Inf"), ("outcome", "succeeded"))
        assert m[("cellplace_job_solve_seconds_bucket", le_inf)] == 1
    # A job cancelled before any worker took it never ran: not a solve time.
    queued = client.post("/v1/jobs", json=EXAMPLE_JOB).json()
    client.post(f"/v1/jobs/{queued['id']}/cancel")
    m = samples(client.get("/metrics").text)
    assert m[("cellplace_job_solve_seconds_count", (("outcome", "cancelled"),))] == 0


def test_each_app_has_its_own_registry(store: Store) -> None:
    first = TestClient(create_app(Settings(api_keys=[]), store))
    second = TestClient(create_app(Settings(api_keys=[]), store))
    for _ in range(3):
        first.get("/healthz")
    route = (("method", "GET"), ("route", "/healthz"), ("status", "200"))
    assert (
        samples(first.get("/metrics").text)[
            ("cellplace_http_request_duration_seconds_count", route)
        ]
        == 3
    )
    assert ("cellplace_http_request_duration_seconds_count", route) not in samples(
        second.get("/metrics").text
    )
