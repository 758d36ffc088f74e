"""End to end: ``cellplace serve`` as a real process on a free port, a real HTTP client.

- The paper's flat-table job submitted over HTTP gives the result ``cellplace solve`` gives for
  the same file (placement to 1e-12, the same objective); ``cellplace submit --wait`` against the
  running server writes result.json and exits 0, and exits 2 naming the field for a bad job.
- A restart loses nothing: jobs queued by an API-only server (``--workers 0``) that is stopped
  with SIGTERM all finish once the server is started again with workers (SQLite and
  PostgreSQL).
- With no API keys the service says loudly that it is open and refuses a public address.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.cli import EXIT_FEASIBLE, EXIT_INVALID
from tests.service.serving import (
    WAIT_S,
    Server,
    clean_environment,
    start,
    submit,
    wait_done,
)

pytestmark = pytest.mark.slow  # a real `cellplace serve` and CLI processes

REPO = Path(__file__).resolve().parents[2]
FLAT_TABLE = REPO / "examples" / "paper_flat_table.json"
API_KEY = "e2e-key-0123456789"


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env or clean_environment(),
        timeout=WAIT_S,
        check=False,
    )


# ------------------------------------------------------------------------------- tests


def test_http_job_gives_the_result_of_cellplace_solve(
    tmp_path: Path, servers: list[Server]
) -> None:
    data = tmp_path / "data"
    server = start(servers, data, 1, "serve", CELLPLACE_API_KEYS=API_KEY)
    with httpx.Client(base_url=server.url, headers={"X-API-Key": API_KEY}, timeout=10) as client:
        job = submit(client, FLAT_TABLE.read_bytes())
        assert job["status"] in ("queued", "running")
        # Solve the same file offline meanwhile: the reference result.
        offline = run_cli("solve", str(FLAT_TABLE), "--out", str(tmp_path / "offline"), "--quiet")
        assert offline.returncode == EXIT_FEASIBLE, offline.stderr
        expected = json.loads((tmp_path / "offline" / "result.json").read_text())

        done = wait_done(client, job["id"])
        assert done["status"] == "succeeded", (done, server.output())
        response = client.get(f"/v1/jobs/{job['id']}/result")
        assert response.status_code == 200
        result = response.json()
    assert result["feasible"] is True and result["status"] == expected["status"]
    np.testing.assert_allclose(
        result["placement"]["matrix"], expected["placement"]["matrix"], rtol=0, atol=1e-12
    )
    for var in ("x", "y", "z", "roll", "pitch", "yaw"):
        assert abs(result["placement"][var] - expected["placement"][var]) <= 1e-12, var
    assert result["objective"] == expected["objective"]
    assert result["branch"] == expected["branch"]

    # The same job through `cellplace submit --wait`: result.json, exit 0.
    out = tmp_path / "submitted"
    submitted = run_cli(
        "submit",
        str(FLAT_TABLE),
        "--url",
        server.url,
        "--api-key",
        API_KEY,
        "--wait",
        "--out",
        str(out),
    )
    assert submitted.returncode == EXIT_FEASIBLE, submitted.stderr
    assert "succeeded" in submitted.stderr  # progress on stderr
    assert "feasible" in submitted.stdout
    again = json.loads((out / "result.json").read_text())
    assert again["placement"] == result["placement"] and again["objective"] == result["objective"]

    # A bad job: exit 2 naming the field, as `cellplace solve` does.
    bad = json.loads(FLAT_TABLE.read_text())
    bad["path"]["frames"][2]["quat_wxyz"] = [1.0, 1.0, 0.0, 0.0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    refused = run_cli(
        "submit",
        str(tmp_path / "bad.json"),
        "--url",
        server.url,
        "--api-key",
        API_KEY,
        "--wait",
        "--out",
        str(tmp_path / "bad"),
    )
    assert refused.returncode == EXIT_INVALID, refused.stderr
    assert "path.frames[2].quat_wxyz" in refused.stderr
    assert not (tmp_path / "bad" / "result.json").exists()
    # A wrong key is not a bad job.
    wrong = run_cli("submit", str(FLAT_TABLE), "--url", server.url, "--api-key", "nope")
    assert wrong.returncode == 1 and "401" in wrong.stderr

    assert server.terminate() == 0
    assert "cellplace: stopped" in server.output()


def test_restart_with_queued_jobs_loses_none(
    tmp_path: Path, servers: list[Server], store_url: str
) -> None:
    """On both backends (``store_url`` from conftest.py: SQLite in tmp_path, PostgreSQL)."""
    data = tmp_path / "data"
    body = FLAT_TABLE.read_bytes()
    api_only = start(servers, data, 0, "api-only", CELLPLACE_DATABASE_URL=store_url)
    assert "OPEN" in api_only.output()  # no API keys: said loudly
    with httpx.Client(base_url=api_only.url, timeout=10) as client:
        ids = [submit(client, body)["id"] for _ in range(3)]
        assert [client.get(f"/v1/jobs/{i}").json()["status"] for i in ids] == ["queued"] * 3
    assert api_only.terminate() == 0

    restarted = start(servers, data, 1, "restarted", CELLPLACE_DATABASE_URL=store_url)
    with httpx.Client(base_url=restarted.url, timeout=10) as client:
        finished = [wait_done(client, i) for i in ids]
        assert [j["status"] for j in finished] == ["succeeded"] * 3, restarted.output()
        results = [client.get(f"/v1/jobs/{i}/result").json() for i in ids]
        listed = client.get("/v1/jobs").json()
    assert all(r["feasible"] for r in results)
    assert results[0]["placement"] == results[1]["placement"] == results[2]["placement"]
    assert set(ids) <= {j["id"] for j in listed["items"]}
    assert restarted.terminate() == 0


def test_an_open_service_refuses_a_public_address(tmp_path: Path) -> None:
    refused = run_cli(
        "serve",
        "--host",
        "0.0.0.0",
        "--port",
        "0",
        "--workers",
        "0",
        "--data-dir",
        str(tmp_path / "data"),
    )
    assert refused.returncode == EXIT_INVALID
    assert "OPEN" in refused.stderr and "--allow-open" in refused.stderr


def test_demo_starts_the_service_submits_over_http_and_stops_it(tmp_path: Path) -> None:
    """The README's first command: ``cellplace demo`` runs the whole product and cleans up."""
    out = tmp_path / "out"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "demo",
            str(FLAT_TABLE),
            "--out",
            str(out),
            "--data-dir",
            str(tmp_path / "data"),
            "--workers",
            "1",
        ],
        env=clean_environment(),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == EXIT_FEASIBLE, done.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["feasible"] is True and result["placement"]["pitch"] == 0.0
    m = re.search(r"service ready at (http://127\.0\.0\.1:\d+)", done.stderr)
    assert m, done.stderr[-2000:]
    assert "submitted job job_" in done.stderr and "succeeded" in done.stderr
    # The job went through the store (HTTP, a worker), and the service is gone afterwards.
    assert (tmp_path / "data" / "cellplace.db").is_file()
    with pytest.raises(httpx.TransportError):
        httpx.get(m.group(1) + "/healthz", timeout=2.0)


@pytest.mark.parametrize(
    ("url", "says"),
    [
        ("postgresql+psycopg://root@127.0.0.1:1/nowhere", "cannot open the store"),
        ("mysql://someone@somewhere/db", "runs on sqlite"),
        ("::not a url", "not a database URL"),
    ],
)
def test_a_store_that_cannot_open_is_one_line_not_a_traceback(
    tmp_path: Path, url: str, says: str
) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "service.cli", "serve", "--port", "0", "--workers", "0"],
        env=clean_environment(CELLPLACE_DATABASE_URL=url),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1
    assert says in done.stderr and "Traceback" not in done.stderr
