"""Workers: real worker processes on a real store (SQLite in tmp_path; PostgreSQL where the test is
about the store's lease semantics).

What is shown here: a worker process solves a job exactly as ``engine.solve_job`` does in
process; cancel stops a running job; a worker killed with SIGKILL mid-job leaves a job that the
next worker claims after its lease and finishes with one result; failing jobs are failed with a
problem naming the field while the worker lives on; the supervisor restarts dead workers and
kills one whose job runs past the hard limit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa

from engine import solve_job
from engine.errors import RobotNotFound
from schemas.job import parse_job
from schemas.result import Result
from service.custom_robots import resolve_custom_robot
from service.problem_details import PROBLEM_BASE
from service.settings import Settings
from service.store.records import JobRecord, JobStatus, LeaseAnswer, Progress
from service.store.store import Store
from service.supervisor import Supervisor, worker_environment
from service.worker import (
    ClaimLost,
    JobRun,
    Worker,
    cap_time_limit,
    solver_error_problem,
)
from tests.service.serving import slow_job

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
TENANT = "public"
#: Short enough that a killed worker's job comes back quickly, long enough that a busy
#: 2-core machine still renews it (every lease_s / 3).
LEASE_S = 1.5
WAIT_S = 60.0


# ----------------------------------------------------------------------------- helpers


def flat_table() -> dict[str, Any]:
    """The paper's flat-table job (about 1 s to solve), as the API would store it."""
    return parse_job((EXAMPLES / "paper_flat_table.json").read_bytes()).model_dump(mode="json")


def submit(store: Store, spec: dict[str, Any]) -> JobRecord:
    job, created = store.create_job(
        TENANT, spec, name=spec.get("name"), robot_id=str(spec["robot"].get("id"))
    )
    assert created
    return job


def wait_for(what: str, predicate: Callable[[], Any], timeout_s: float = WAIT_S) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def wait_status(store: Store, job_id: str, *statuses: JobStatus) -> JobRecord:
    def reached() -> JobRecord | None:
        job = store.get_job(TENANT, job_id)
        assert job is not None
        return job if job.status in statuses else None

    return wait_for(f"job {job_id} to be {'/'.join(statuses)}", reached)


def wait_running_with_progress(store: Store, job_id: str) -> JobRecord:
    def reached() -> JobRecord | None:
        job = store.get_job(TENANT, job_id)
        assert job is not None and not job.status.terminal, job
        return job if job.status is JobStatus.RUNNING and job.progress.iteration > 0 else None

    return wait_for(f"job {job_id} to report progress", reached)


def result_rows(url: str, job_id: str) -> int:
    """Result rows of a job, counted in the database itself (not through the store's API)."""
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return int(
                conn.execute(
                    sa.text("SELECT count(*) FROM results WHERE job_id = :id"), {"id": job_id}
                ).scalar_one()
            )
    finally:
        engine.dispose()


class WorkerProcess:
    """``python -m service.worker`` as a child process of the test."""

    def __init__(self, settings: Settings, name: str, log: Path) -> None:
        self.log = log
        self._log_file = log.open("ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.worker", "--worker-id", name],
            env=worker_environment(settings),
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
        )

    def kill(self) -> None:
        self.process.kill()
        self.process.wait(timeout=10)

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        finally:
            self._log_file.close()

    def output(self) -> str:
        return self.log.read_text(errors="replace")


# ---------------------------------------------------------------------------- fixtures
# ``store_url`` (SQLite and PostgreSQL) and ``store`` come from conftest.py.


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'cellplace.db'}"


def make_settings(url: str, tmp_path: Path, **extra: Any) -> Settings:
    """Settings of the workers under test: the store's claim loop on either database (these
    tests are about its leases; procrastinate's queue on PostgreSQL, whose stalled-worker
    recovery takes its heartbeat's 30 s, is shown in test_procrastinate.py)."""
    return Settings(
        data_dir=tmp_path,
        database_url=url,
        queue="store",
        lease_s=LEASE_S,
        poll_interval_s=0.05,
        max_attempts=3,
        workers=1,
        **extra,
    )


@pytest.fixture
def settings(store_url: str, tmp_path: Path) -> Settings:
    return make_settings(store_url, tmp_path)


@pytest.fixture
def sqlite_store(sqlite_url: str) -> Iterator[Store]:
    s = Store(sqlite_url)
    s.migrate()
    yield s
    s.close()


@pytest.fixture
def sqlite_settings(sqlite_url: str, tmp_path: Path) -> Settings:
    return make_settings(sqlite_url, tmp_path)


@pytest.fixture(scope="module")
def in_process_flat_table() -> Result:
    """What ``engine.solve_job`` gives for the flat-table job in this process."""
    return solve_job(parse_job(flat_table()))


@pytest.fixture
def workers(tmp_path: Path) -> Iterator[Callable[[Settings, str], WorkerProcess]]:
    started: list[WorkerProcess] = []

    def start(settings: Settings, name: str) -> WorkerProcess:
        w = WorkerProcess(settings, name, tmp_path / f"{name}.log")
        started.append(w)
        return w

    yield start
    for w in started:
        if w.process.poll() is None:
            w.kill()


# ------------------------------------------------------------------------------- tests


@pytest.mark.slow
def test_worker_process_solves_like_the_engine_in_process(
    store: Store,
    settings: Settings,
    workers: Callable[[Settings, str], WorkerProcess],
    in_process_flat_table: Result,
) -> None:
    job = submit(store, flat_table())
    w = workers(settings, "w1")
    done = wait_status(store, job.id, JobStatus.SUCCEEDED, JobStatus.FAILED)
    assert done.status is JobStatus.SUCCEEDED, (done.error, w.output())
    assert done.attempts == 1 and done.feasible is True and done.finished_at is not None
    stored = Result.model_validate(store.get_result(TENANT, job.id))
    expected = in_process_flat_table
    assert stored.feasible == expected.feasible and stored.status == expected.status
    assert stored.placement is not None and expected.placement is not None
    np.testing.assert_allclose(
        stored.placement.matrix, expected.placement.matrix, rtol=0, atol=1e-12
    )
    assert stored.objective == expected.objective
    assert stored.branch == expected.branch
    assert w.stop() == 0  # SIGTERM while idle: a clean exit
    assert "stopped after 1 jobs" in w.output()


@pytest.mark.slow
def test_cancel_stops_a_running_job_and_the_worker_takes_the_next(
    store: Store,
    settings: Settings,
    workers: Callable[[Settings, str], WorkerProcess],
) -> None:
    slow = submit(store, slow_job())
    after = submit(store, flat_table())
    w = workers(settings, "w1")
    running = wait_running_with_progress(store, slow.id)
    assert running.progress.stage and running.started_at is not None
    store.request_cancel(TENANT, slow.id)
    cancelled = wait_status(store, slow.id, JobStatus.CANCELLED, JobStatus.SUCCEEDED)
    assert cancelled.status is JobStatus.CANCELLED, w.output()
    assert store.get_result(TENANT, slow.id) is None
    done = wait_status(store, after.id, JobStatus.SUCCEEDED, JobStatus.FAILED)
    assert done.status is JobStatus.SUCCEEDED and w.process.poll() is None


@pytest.mark.slow
def test_kill_9_mid_job_the_job_is_claimed_again_and_finishes_once(
    store: Store,
    settings: Settings,
    store_url: str,
    workers: Callable[[Settings, str], WorkerProcess],
) -> None:
    job = submit(store, slow_job())
    first = workers(settings, "first")
    wait_running_with_progress(store, job.id)
    first.kill()
    assert first.process.returncode == -signal.SIGKILL
    # Until the lease runs out nobody may take the job: it still shows as running.
    assert store.get_job(TENANT, job.id).status is JobStatus.RUNNING  # type: ignore[union-attr]
    second = workers(settings, "second")
    done = wait_status(store, job.id, JobStatus.SUCCEEDED, JobStatus.FAILED)
    assert done.status is JobStatus.SUCCEEDED, (done.error, second.output())
    assert done.attempts == 2
    assert result_rows(store_url, job.id) == 1
    assert Result.model_validate(store.get_result(TENANT, job.id)).feasible


@pytest.mark.slow
def test_failing_jobs_are_failed_with_a_problem_and_the_worker_goes_on(
    sqlite_store: Store,
    sqlite_settings: Settings,
    workers: Callable[[Settings, str], WorkerProcess],
) -> None:
    store = sqlite_store
    gone = flat_table()
    gone["part"] = {"name": "bracket", "mesh_id": "mesh_00000000000000000000000000000000"}
    no_mesh = submit(store, gone)
    bad = flat_table()
    bad["path"]["frames"][1]["quat_wxyz"] = [1.0, 1.0, 0.0, 0.0]  # not a unit quaternion
    bad_spec, _ = store.create_job(TENANT, bad, name="bad", robot_id="kuka_kr6_r900")
    good = submit(store, flat_table())
    w = workers(sqlite_settings, "w1")

    failed = wait_status(store, no_mesh.id, JobStatus.FAILED, JobStatus.SUCCEEDED)
    assert failed.status is JobStatus.FAILED and failed.error is not None
    assert failed.error["type"] == PROBLEM_BASE + "invalid-job"
    assert failed.error["field"] == "part.mesh_id"
    assert "mesh_00000000000000000000000000000000" in failed.error["detail"]
    assert "not found" in failed.error["detail"]

    failed = wait_status(store, bad_spec.id, JobStatus.FAILED, JobStatus.SUCCEEDED)
    assert failed.status is JobStatus.FAILED and failed.error is not None
    assert failed.error["field"] == "path.frames[1].quat_wxyz", failed.error

    done = wait_status(store, good.id, JobStatus.SUCCEEDED, JobStatus.FAILED)
    assert done.status is JobStatus.SUCCEEDED
    assert w.process.poll() is None  # the same process, alive after two failures
    assert "stopped" not in w.output()


def test_a_lost_claim_writes_nothing(sqlite_store: Store, sqlite_settings: Settings) -> None:
    """A worker that stalled past its lease finds the job taken by another and drops it."""
    store = sqlite_store
    job = submit(store, flat_table())
    stale = store.claim_next("stale", 0.2, 3)
    assert stale is not None
    time.sleep(0.3)
    fresh = store.claim_next("fresh", LEASE_S, 3)
    assert fresh is not None and fresh.job.id == job.id and fresh.job.attempts == 2
    with JobRun(store, stale, 0.2) as run, pytest.raises(ClaimLost):
        run.progress("branch 0", 0.5, 1, 10.0)
    outcome = Worker(store, sqlite_settings, "stale").run_job(stale)
    assert outcome == "lost"
    assert store.get_job(TENANT, job.id).status is JobStatus.RUNNING  # type: ignore[union-attr]
    assert store.heartbeat(fresh.token, LEASE_S) is LeaseAnswer.RENEWED


def test_a_result_write_cut_off_by_the_database_is_written_again(
    sqlite_store: Store, sqlite_settings: Settings, sqlite_url: str, monkeypatch: Any
) -> None:
    """A connection that drops at the job's last write fails that transaction whole; the
    worker writes the result again instead of failing a solved job."""
    store = sqlite_store
    job = submit(store, flat_table())
    claim = store.claim_next("w", LEASE_S, 3)
    assert claim is not None
    real_finish, cuts = store.finish, []

    def finish(*args: Any, **kwargs: Any) -> bool:
        if len(cuts) < 2:  # the database drops the first two attempts' connections
            cuts.append(1)
            raise sa.exc.OperationalError(
                "INSERT INTO results ...", {}, Exception("terminating connection")
            )
        return real_finish(*args, **kwargs)

    monkeypatch.setattr(store, "finish", finish)
    outcome = Worker(store, sqlite_settings, "w").run_job(claim)
    assert outcome == "succeeded" and len(cuts) == 2
    assert store.get_job(TENANT, job.id).status is JobStatus.SUCCEEDED  # type: ignore[union-attr]
    assert result_rows(sqlite_url, job.id) == 1


def test_progress_is_stored_and_the_last_report_is_flushed(
    sqlite_store: Store, sqlite_settings: Settings
) -> None:
    store = sqlite_store
    job = submit(store, flat_table())
    claim = store.claim_next("w", LEASE_S, 3)
    assert claim is not None
    with JobRun(store, claim, LEASE_S) as run:
        for i in range(1, 51):  # much faster than the throttle lets through
            run.progress("branch 2 (front, up, flip)", i / 50, i, 100.0 - i)
        run.flush()
    seen = store.get_job(TENANT, job.id)
    assert seen is not None
    assert seen.progress == Progress("branch 2 (front, up, flip)", 1.0, 50, 50.0)


def test_job_preparation_resolves_custom_robots_and_caps_the_time(
    sqlite_store: Store,
) -> None:
    store = sqlite_store
    urdf = "<robot name='cell_arm'><link name='base_link'/></robot>"
    store.put_robot(
        TENANT,
        "cell_arm",
        name="cell arm",
        urdf=urdf,
        base_link="base_link",
        tip_link="flange",
        summary={},
    )
    spec = flat_table()
    spec["robot"] = {"id": "cell_arm"}
    job = resolve_custom_robot(store, TENANT, parse_job(spec))
    assert job.robot.id is None and job.robot.urdf == urdf and job.robot.name == "cell_arm"
    assert (job.robot.base_link, job.robot.tip_link) == ("base_link", "flange")

    catalog = parse_job(flat_table())
    assert resolve_custom_robot(store, TENANT, catalog) is catalog

    spec["robot"] = {"id": "ur11"}
    with pytest.raises(RobotNotFound) as err:
        resolve_custom_robot(store, TENANT, parse_job(spec))
    assert "robot 'ur11' not found" in str(err.value)
    assert "cell_arm" in str(err.value) and "kuka_kr6_r900" in str(err.value)
    with pytest.raises(RobotNotFound):  # another tenant's robot is not there
        spec["robot"] = {"id": "cell_arm"}
        resolve_custom_robot(store, "someone-else", parse_job(spec))

    assert cap_time_limit(catalog, 5.0).options.time_limit_s == 5.0
    assert cap_time_limit(catalog, 600.0).options.time_limit_s == catalog.options.time_limit_s


def test_solver_errors_say_what_without_a_traceback() -> None:
    try:
        raise FloatingPointError("overflow in det J at sample 7")
    except FloatingPointError as exc:
        problem = solver_error_problem(exc)
    assert problem["type"] == PROBLEM_BASE + "solver-error"
    assert "FloatingPointError: overflow in det J at sample 7" in problem["detail"]
    assert "Traceback" not in json.dumps(problem) and ".py" not in json.dumps(problem)


@pytest.mark.slow
def test_supervisor_restarts_dead_workers_and_kills_an_overdue_one(
    sqlite_store: Store,
    sqlite_settings: Settings,
) -> None:
    store = sqlite_store
    supervisor = Supervisor(sqlite_settings, 1, store=store, hard_limit_s=1.0, drain_s=2.0)
    supervisor.start()
    try:
        wait_for("the worker to start", lambda: supervisor.alive_count() == 1)
        pid = supervisor.pids()[0]
        assert pid is not None
        # Workers solve at a lower CPU priority than the API beside them.
        nice = min(19, os.getpriority(os.PRIO_PROCESS, 0) + sqlite_settings.worker_nice)
        wait_for("the worker's niceness", lambda: os.getpriority(os.PRIO_PROCESS, pid) == nice)
        overdue = submit(store, slow_job())
        failed = wait_status(store, overdue.id, JobStatus.FAILED, JobStatus.SUCCEEDED)
        assert failed.status is JobStatus.FAILED and failed.error is not None
        assert failed.error["type"] == PROBLEM_BASE + "time-limit-exceeded"
        assert failed.attempts == 1  # failed at once, not retried to the attempts limit
        wait_for("a fresh worker", lambda: supervisor.pids()[0] not in (None, pid))
        supervisor.hard_limit_s = 600.0  # from here on, jobs may take their time

        pid = supervisor.pids()[0]
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        wait_for("the dead worker's restart", lambda: supervisor.pids()[0] not in (None, pid))
        assert supervisor.alive_count() == 1
        job = submit(store, flat_table())
        done = wait_status(store, job.id, JobStatus.SUCCEEDED, JobStatus.FAILED)
        assert done.status is JobStatus.SUCCEEDED
    finally:
        supervisor.stop()
    assert supervisor.alive_count() == 0


@pytest.mark.slow
def test_stop_lets_a_running_job_finish_or_gives_it_back(
    sqlite_store: Store,
    sqlite_settings: Settings,
) -> None:
    store = sqlite_store
    job = submit(store, flat_table())
    with Supervisor(sqlite_settings, 1, store=store, drain_s=30.0) as supervisor:
        wait_status(store, job.id, JobStatus.RUNNING, JobStatus.SUCCEEDED)
    # stop() returned: the worker finished the job it held before it exited.
    assert supervisor.alive_count() == 0
    assert store.get_job(TENANT, job.id).status is JobStatus.SUCCEEDED  # type: ignore[union-attr]

    slow = submit(store, slow_job())
    with Supervisor(sqlite_settings, 1, store=store, drain_s=0.0) as supervisor:
        wait_running_with_progress(store, slow.id)
    # No time to drain: the worker gave the job back to the queue, wrote no result, and the
    # next worker takes it at once; the given-back claim does not count as an attempt.
    left = store.get_job(TENANT, slow.id)
    assert left is not None and left.status is JobStatus.QUEUED and left.attempts == 0
    assert store.get_result(TENANT, slow.id) is None
    claim = store.claim_next("next", LEASE_S, 3)
    assert claim is not None and claim.job.id == slow.id and claim.job.attempts == 1
