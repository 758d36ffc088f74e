"""The service at scale on procrastinate's queue, as real processes on this machine's
PostgreSQL: ``cellplace worker`` commands (each its own process group, as if on its own
machine), ``cellplace serve --api-only``, and faults done to them: ``kill -9`` of a worker and of
a whole worker machine, the database's connections cut, the API restarted, cancel, SIGTERM.

Every test checks the job semantics in the database itself: a job ends with exactly one result
row, and no procrastinate job is left waiting or running for a job that ended.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest
from sqlalchemy import create_engine, text

from service.queue.procrastinate_queue import ProcrastinateQueue, make_app, recover
from service.settings import Settings
from service.store.records import JobStatus
from service.store.store import Store
from tests.postgres import fresh_database
from tests.service.serving import (
    EXAMPLES,
    REPO,
    Server,
    clean_environment,
    command_line,
    descendants,
    slow_job,
    submit,
    wait_done,
)

pytestmark = pytest.mark.slow  # real worker and API processes

TENANT = "public"
FLAT_TABLE = json.loads((EXAMPLES / "paper_flat_table.json").read_text())
#: Short heartbeats and sweeps, so that a lost worker is found in seconds, not the default 40.
QUEUE_SETTINGS = {
    "CELLPLACE_QUEUE": "procrastinate",
    "CELLPLACE_QUEUE_HEARTBEAT_S": "0.5",
    "CELLPLACE_QUEUE_STALLED_AFTER_S": "3",
    "CELLPLACE_QUEUE_RECOVERY_INTERVAL_S": "1",
    "CELLPLACE_WORKER_NICE": "0",
}
WAIT_S = 90.0

T = TypeVar("T")


def wait_for(what: str, probe: Callable[[], T | None], timeout_s: float = WAIT_S) -> T:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = probe()
        if value is not None and value is not False:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


class Cell:
    """One test's service: a fresh database (migrated by ``cellplace migrate``), its store,
    and the ``cellplace worker`` commands started on it."""

    def __init__(self, url: str, tmp_path: Path) -> None:
        self.url = url
        self.tmp_path = tmp_path
        self.env = clean_environment(CELLPLACE_DATABASE_URL=url, **QUEUE_SETTINGS)
        migrated = subprocess.run(
            [sys.executable, "-m", "service.cli", "migrate"],
            cwd=REPO,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert migrated.returncode == 0, migrated.stderr
        assert "procrastinate queue" in migrated.stdout
        self.store = Store(url)
        self.settings = Settings(database_url=url, queue="procrastinate")
        self.queue = ProcrastinateQueue(self.settings)
        self.engine = create_engine(url)
        self.workers: list[subprocess.Popen[bytes]] = []

    # -- processes ------------------------------------------------------------------------
    def worker(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        """A ``cellplace worker --workers 1`` in a session of its own (a machine of its own)."""
        process = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "worker", "--workers", "1", *args],
            cwd=REPO,
            env=self.env,
            stdout=(self.tmp_path / f"{name}.log").open("ab"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.workers.append(process)
        return process

    def worker_child(self, command: subprocess.Popen[bytes]) -> int:
        """The pid of the worker process under a ``cellplace worker`` command."""

        def child() -> int | None:
            pids = [p for p in descendants(command.pid) if "service.worker" in command_line(p)]
            return pids[0] if pids else None

        return wait_for("the worker process", child)

    def kill_machine(self, command: subprocess.Popen[bytes]) -> None:
        """SIGKILL a ``cellplace worker`` command and every process under it at once (each
        worker runs in a session of its own, so a process group is not enough)."""
        for pid in [*descendants(command.pid), command.pid]:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        command.wait(timeout=10)

    def api(self, name: str) -> Server:
        return Server(
            self.tmp_path / name,
            0,
            self.tmp_path / f"{name}.log",
            "--api-only",
            env=self.env,
        )

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-6000:]}"
            for p in sorted(self.tmp_path.glob("*.log"))
        )

    # -- jobs -----------------------------------------------------------------------------
    def submit(self, spec: dict[str, Any]) -> str:
        """Store a job and queue it, as the API does."""
        record, created = self.store.create_job(
            TENANT, spec, name=spec.get("name"), robot_id=spec["robot"].get("id")
        )
        assert created
        self.queue.enqueue(record.id)
        return record.id

    def job(self, job_id: str) -> Any:
        record = self.store.get_job(TENANT, job_id, with_spec=False)
        assert record is not None, job_id
        return record

    def wait_running(self, job_id: str) -> Any:
        """The job once it runs and reported an iteration."""

        def running() -> Any:
            job = self.job(job_id)
            assert not job.status.terminal, (job, self.logs())
            return job if job.status is JobStatus.RUNNING and job.progress.iteration > 0 else None

        return wait_for(f"job {job_id} to run", running)

    def wait_ended(self, job_ids: list[str], timeout_s: float = WAIT_S) -> list[Any]:
        def ended() -> list[Any] | None:
            jobs = [self.job(i) for i in job_ids]
            return jobs if all(j.status.terminal for j in jobs) else None

        try:
            return wait_for(f"{len(job_ids)} jobs to end", ended, timeout_s)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n{self.logs()}") from None

    def sql(self, query: str, **params: Any) -> list[Any]:
        with self.engine.connect() as connection:
            return list(connection.execute(text(query), params))

    def sql_write(self, query: str, **params: Any) -> None:
        with self.engine.begin() as connection:
            connection.execute(text(query), params)

    def worker_of(self, job_id: str) -> str:
        """The worker that claimed the job last (``host:supervisor pid:slot``)."""
        return str(self.sql("SELECT worker_id FROM jobs WHERE id = :id", id=job_id)[0][0])

    def assert_one_result_each(self, job_ids: list[str]) -> None:
        rows = self.sql(
            "SELECT j.id, count(r.job_id) FROM jobs j LEFT JOIN results r ON r.job_id = j.id "
            "WHERE j.id = ANY(:ids) GROUP BY j.id",
            ids=job_ids,
        )
        assert sorted(n for _, n in rows) == [1] * len(job_ids), rows

    def unsettled(self) -> list[Any]:
        """The queue jobs waiting or running."""
        return self.sql(
            "SELECT id, status, args FROM procrastinate_jobs WHERE status IN ('todo', 'doing')"
        )

    def assert_queue_settled(self) -> None:
        """No queue job is waiting or running: every one ended (and was deleted)."""
        left = self.unsettled()
        assert left == [], left

    def close(self) -> None:
        for process in self.workers:
            self.kill_machine(process)
        self.queue.close()
        self.store.close()
        self.engine.dispose()


@pytest.fixture
def cell(tmp_path: Path) -> Iterator[Cell]:
    with fresh_database("cellplace_q_") as url:
        started = Cell(url, tmp_path)
        try:
            yield started
        finally:
            started.close()


def test_two_workers_share_20_jobs_each_with_exactly_one_result(cell: Cell) -> None:
    ids = [cell.submit(FLAT_TABLE) for _ in range(20)]
    a, b = cell.worker("a"), cell.worker("b")
    jobs = cell.wait_ended(ids)
    assert [j.status for j in jobs] == [JobStatus.SUCCEEDED] * 20, cell.logs()
    cell.assert_one_result_each(ids)
    assert all(j.attempts == 1 for j in jobs)  # no job ran twice
    supervisors = {cell.worker_of(i).rsplit(":", 1)[0] for i in ids}
    assert len(supervisors) == 2, supervisors  # both workers took jobs
    cell.assert_queue_settled()
    assert a.poll() is None and b.poll() is None


def test_kill_9_of_a_worker_process_its_job_is_handed_back_at_once(cell: Cell) -> None:
    job_id = cell.submit(slow_job())
    first = cell.worker("first")
    cell.wait_running(job_id)
    os.kill(cell.worker_child(first), signal.SIGKILL)
    killed_at = time.monotonic()
    second = cell.worker("second")
    (job,) = cell.wait_ended([job_id])
    assert job.status is JobStatus.SUCCEEDED, cell.logs()
    cell.assert_one_result_each([job_id])
    assert job.attempts == 2
    cell.assert_queue_settled()
    # The supervisor handed it back (no wait for the heartbeat): it ran again well inside the
    # stalled-worker timeout, on whichever worker fetched it first.
    assert time.monotonic() - killed_at < 60
    assert second.poll() is None and first.poll() is None


def test_a_worker_machine_lost_with_kill_9_its_job_finishes_on_the_other(cell: Cell) -> None:
    job_id = cell.submit(slow_job())
    lost = cell.worker("lost")
    cell.wait_running(job_id)
    cell.kill_machine(lost)  # supervisor and worker at once: nobody hands the job back

    first_worker = cell.worker_of(job_id)
    cell.worker("other")
    (job,) = cell.wait_ended([job_id])
    assert job.status is JobStatus.SUCCEEDED, cell.logs()
    cell.assert_one_result_each([job_id])
    assert job.attempts == 2 and cell.worker_of(job_id) != first_worker
    cell.assert_queue_settled()
    assert "stopped beating; queued again" in cell.logs()


def test_database_connections_cut_mid_run_nothing_is_lost_or_stuck(cell: Cell) -> None:
    api = cell.api("api")
    try:
        cell.worker("a")
        cell.worker("b")
        body = json.dumps(FLAT_TABLE).encode()
        with httpx.Client(base_url=api.url, timeout=10) as client:
            ids = [submit(client, body)["id"] for _ in range(4)]
            ids.append(cell.submit(slow_job()))
            cell.wait_running(ids[-1])
            cut = 0
            for _ in range(3):  # every connection of the service, three times over
                cut += len(
                    cell.sql(
                        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                        "WHERE datname = current_database() AND pid <> pg_backend_pid()"
                    )
                )
                ids += [submit_retrying(client, body)]
                time.sleep(0.7)
            assert cut >= 6  # API, workers' pools, listeners: they were connected
            finished = [wait_done(client, i) for i in ids]
        assert [j["status"] for j in finished] == ["succeeded"] * len(ids), cell.logs()
        cell.assert_one_result_each(ids)
        # A worker whose connection was cut between the store's write of a job's end and
        # procrastinate's own leaves that queue job running; a recovery sweep finishes it once
        # the job ended queue_stalled_after_s ago (here ORPHAN_AFTER_S, 5 s).
        wait_for("the queue to settle", lambda: not cell.unsettled(), 30.0)
        assert all(p.poll() is None for p in cell.workers)
    finally:
        api.kill()


def submit_retrying(client: httpx.Client, body: bytes) -> str:
    """POST a job, again after a 503 (the API's database connection was just cut)."""
    for _ in range(20):
        response = client.post(
            "/v1/jobs", content=body, headers={"Content-Type": "application/json"}
        )
        if response.status_code == 202:
            return str(response.json()["id"])
        assert response.status_code == 503, response.text
        time.sleep(0.25)
    raise AssertionError("the API did not recover from the cut connections")


def test_api_restarted_while_workers_run_and_cancel_stops_a_running_job(cell: Cell) -> None:
    cell.worker("a")
    body = json.dumps(FLAT_TABLE).encode()
    first = cell.api("api1")
    with httpx.Client(base_url=first.url, timeout=10) as client:
        ids = [submit(client, body)["id"] for _ in range(3)]
    assert first.terminate() == 0  # the API goes while its jobs are queued or running
    second = cell.api("api2")
    try:
        with httpx.Client(base_url=second.url, timeout=10) as client:
            assert [wait_done(client, i)["status"] for i in ids] == ["succeeded"] * 3
            slow = submit(client, json.dumps(slow_job()).encode())["id"]
            cell.wait_running(slow)
            time.sleep(0.5)
            before = cell.job(slow)
            asked = time.monotonic()
            assert client.post(f"/v1/jobs/{slow}/cancel").status_code == 202  # running: asked
            ended = cell.wait_ended([slow])[0]
            latency = time.monotonic() - asked
        assert ended.status is JobStatus.CANCELLED, cell.logs()
        assert cell.sql("SELECT count(*) FROM results WHERE job_id = :id", id=slow)[0][0] == 0
        # Stopped at the engine's next iteration: the abort came by NOTIFY, not a poll.
        assert latency < 1.0, latency
        assert ended.progress.iteration >= before.progress.iteration
        cell.assert_one_result_each(ids)
        cell.assert_queue_settled()
    finally:
        second.kill()


def test_sigterm_a_worker_finishes_its_job_or_hands_it_back(cell: Cell) -> None:
    # A short job and a long drain: the job finishes on the stopping worker.
    quick = cell.submit(FLAT_TABLE)
    patient = cell.worker("patient", "--drain-s", "30")
    cell.worker_child(patient)
    wait_for("the quick job to run", lambda: cell.job(quick).status is JobStatus.RUNNING)
    patient.send_signal(signal.SIGTERM)
    assert patient.wait(timeout=60) == 0
    (done,) = cell.wait_ended([quick], timeout_s=1)
    assert done.status is JobStatus.SUCCEEDED and done.attempts == 1

    # A slow job and a short drain: the stopping worker gives it back, another finishes it.
    slow = cell.submit(slow_job())
    hasty = cell.worker("hasty", "--drain-s", "0.2")
    cell.wait_running(slow)
    first_worker = cell.worker_of(slow)
    stopped_at = time.monotonic()
    hasty.send_signal(signal.SIGTERM)
    assert hasty.wait(timeout=30) == 0
    assert time.monotonic() - stopped_at < 10
    handed = cell.job(slow)
    assert handed.status is JobStatus.QUEUED and handed.attempts == 0  # given back, not counted
    cell.worker("taker")
    (job,) = cell.wait_ended([slow])
    assert job.status is JobStatus.SUCCEEDED, cell.logs()
    assert cell.worker_of(slow) != first_worker
    cell.assert_one_result_each([quick, slow])
    cell.assert_queue_settled()


def test_a_job_that_kills_its_worker_each_time_ends_failed_as_a_poison_job(cell: Cell) -> None:
    cell.env["CELLPLACE_MAX_ATTEMPTS"] = "2"
    job_id = cell.submit(slow_job())
    command = cell.worker("w")
    for attempt in (1, 2):

        def running(attempt: int = attempt) -> bool:
            job = cell.job(job_id)
            return (
                job.status is JobStatus.RUNNING
                and job.attempts == attempt
                and job.progress.iteration > 0
            )

        wait_for(f"attempt {attempt}", running)
        os.kill(cell.worker_child(command), signal.SIGKILL)  # as a crashing solve would
    (job,) = cell.wait_ended([job_id])
    assert job.status is JobStatus.FAILED and job.attempts == 2, cell.logs()
    assert job.error is not None and job.error["type"].endswith("/worker-lost"), job.error
    assert "claimed 2 times" in job.error["detail"]
    assert cell.sql("SELECT count(*) FROM results WHERE job_id = :id", id=job_id)[0][0] == 0
    cell.assert_queue_settled()
    assert command.poll() is None  # the supervisor lives on and restarted its worker


def test_a_queue_job_left_running_for_an_ended_job_is_finished_by_the_sweep(cell: Cell) -> None:
    # The state a cut connection leaves: the store has the job's end, procrastinate still has
    # its queue job running (its worker wrote the one and lost the other).
    ended, running = cell.submit(slow_job()), cell.submit(slow_job())
    cell.sql_write(
        "UPDATE procrastinate_jobs SET status = 'doing' WHERE queueing_lock = ANY(:ids)",
        ids=[ended, running],
    )
    cell.sql_write(
        "UPDATE jobs SET status = 'succeeded', updated_at = now() - interval '1 minute' "
        "WHERE id = :id",
        id=ended,
    )
    app = make_app(cell.settings)

    async def sweep() -> tuple[int, int, int]:
        async with app.open_async():
            return await recover(app, cell.settings)

    # In a thread of its own: the suite may leave an event loop running in this one.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        retried, queued, finished = pool.submit(asyncio.run, sweep()).result()
    assert finished == 1
    left = {args["job_id"]: status for _, status, args in cell.unsettled()}
    # The running job's queue job has no worker: the stalled-job sweep queues it again.
    assert left == {running: "todo"}, left
    assert retried == 1 and queued == 0
    assert cell.job(ended).status is JobStatus.SUCCEEDED
