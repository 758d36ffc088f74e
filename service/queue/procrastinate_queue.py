"""The queue at scale: procrastinate's PostgreSQL task queue, in the store's own database.

Each stored job is one procrastinate job of the task :data:`TASK_NAME` on the queue
:data:`QUEUE_NAME`, with the store's job id as its argument, its ``lock`` (two runs of one job
never overlap) and its ``queueing_lock`` (it is queued at most once). procrastinate decides who
runs what: its workers claim with ``FOR UPDATE SKIP LOCKED``, beat a heartbeat in
``procrastinate_workers``, and carry abort requests by LISTEN/NOTIFY. Everything a user sees
(status, progress, result) stays in the store, written by the task exactly as the store's own
claim loop writes it (:mod:`service.worker`).

What procrastinate does not do, this module adds:

- **Recovery sweep** (:func:`recover`, every ``queue_recovery_interval_s`` in each worker
  process): a job whose worker's heartbeat is older than ``queue_stalled_after_s`` (its
  machine died, or it was ``kill -9``'d with its supervisor) is retried
  (``get_stalled_jobs`` + ``retry_job``); and a stored job that is queued, or running with a
  lease that ran out, but has no procrastinate job to run it (the API died between the store's
  commit and the defer, or the defer failed on a database hiccup) is deferred again; and a
  procrastinate job still running for a stored job that ended ``queue_stalled_after_s`` ago
  (its worker lost the connection after the store's write) is finished. Several
  workers may sweep at once: a retry of a job another sweep retried first fails and is
  ignored, and a second defer of one job is refused by its queueing lock.
- **Hand-back**: a worker process that dies under its supervisor has its job retried at once
  (:meth:`ProcrastinateQueue.hand_back`) instead of after the heartbeat times out.
- **Schema**: ``cellplace migrate`` applies procrastinate's schema once
  (:meth:`ProcrastinateQueue.migrate`), after the store's own migrations.
"""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import procrastinate
from procrastinate import exceptions as queue_errors
from procrastinate.jobs import Status
from procrastinate.retry import BaseRetryStrategy, RetryDecision, RetryStrategy
from sqlalchemy.engine import make_url

from service.settings import Settings

if TYPE_CHECKING:
    from procrastinate.connector import BaseConnector
    from procrastinate.jobs import Job as QueueJob
    from procrastinate.jobs import JobDeferrer

log = logging.getLogger("cellplace.queue")

#: The procrastinate queue the service's jobs go to (a KEDA trigger counts its jobs).
QUEUE_NAME = "cellplace"
#: The task that runs one stored job (its only argument: ``job_id``).
TASK_NAME = "cellplace.solve"
#: Connections of one process's pool (procrastinate's listener has one more of its own): an
#: API process defers and aborts, a millisecond each; a worker process fetches, beats its
#: heartbeat, sweeps and persists a job's end, rarely two at once. A PostgreSQL server's
#: connections are what bounds the worker count (README, "Running at scale").
POOL_MAX_SIZE = 2
#: A stored job must have waited this long without a queue job before a sweep defers it again
#: (the API defers right after its commit; the sweep must not race it).
ORPHAN_AFTER_S = 5.0

#: Stored jobs that a worker should run but the queue has no job for: queued, or running with
#: a lease that ran out (its worker gone and its queue job finished or lost).
ORPHANS_SQL = """
SELECT j.id FROM jobs j
 WHERE (j.status = 'queued' OR (j.status = 'running' AND j.lease_expires_at < now()))
   AND j.updated_at < now() - make_interval(secs => %(orphan_after_s)s)
   AND NOT EXISTS (
       SELECT 1 FROM procrastinate_jobs q
        WHERE q.queueing_lock = j.id AND q.status IN ('todo', 'doing'))
 ORDER BY j.created_at
 LIMIT 1000
"""

#: Queue jobs still running for a stored job that ended a while ago: the worker wrote the job's
#: end to the store, then lost its connection before procrastinate recorded its own end.
ENDED_SQL = """
SELECT q.id, j.status FROM procrastinate_jobs q JOIN jobs j ON q.queueing_lock = j.id
 WHERE q.status = 'doing' AND q.queue_name = %(queue)s
   AND j.status IN ('succeeded', 'failed', 'cancelled')
   AND j.updated_at < now() - make_interval(secs => %(ended_after_s)s)
 ORDER BY q.id
 LIMIT 1000
"""

#: The queue job of a stored job that is waiting or running.
QUEUE_JOB_SQL = """
SELECT id FROM procrastinate_jobs
 WHERE queueing_lock = %(job_id)s AND status IN ('todo', 'doing')
 ORDER BY id DESC
 LIMIT 1
"""


class HandedBack(Exception):
    """Raised by the task when its worker process stops before the job ended: the job was
    given back in the store (:meth:`Store.release`) and procrastinate must run it again."""


class SolveRetry(BaseRetryStrategy):
    """When procrastinate runs a job again after its task raised.

    A hand-back (:class:`HandedBack`) is always run again at once: the worker stopped, not the
    job. Anything else the task raises is the store or the database failing before the job's
    outcome was written (the solve's own errors are stored as the job's outcome, never raised):
    retried with exponential back-off, ``max_attempts`` times in all. A job whose retries ran
    out is still queued in the store and is deferred again by a later recovery sweep.
    """

    def __init__(self, max_attempts: int) -> None:
        self.backoff = RetryStrategy(max_attempts=max_attempts, exponential_wait=2)

    def get_retry_decision(
        self, *, exception: BaseException, job: QueueJob
    ) -> RetryDecision | None:
        if isinstance(exception, HandedBack):
            return RetryDecision(retry_in={"seconds": 0})
        return self.backoff.get_retry_decision(exception=exception, job=job)


def conninfo(store_url: str) -> str:
    """The libpq connection string of a SQLAlchemy PostgreSQL URL
    (``postgresql+psycopg://u@h/db`` -> ``postgresql://u@h/db``)."""
    url = make_url(store_url)
    if not url.drivername.startswith("postgresql"):
        raise ValueError(f"procrastinate needs PostgreSQL; the store is {url.drivername}")
    return url.set(drivername="postgresql").render_as_string(hide_password=False)


def make_app(settings: Settings, *, sync: bool = False) -> procrastinate.App:
    """A procrastinate app on the store's database, its pool opened on first use: asyncio's
    (a worker process) or, with ``sync``, a thread-safe blocking one (the API, the supervisor).

    procrastinate's pools check each connection as it leaves the pool (one the server dropped,
    say by ``pg_terminate_backend``, is replaced rather than failing a query); each connection
    has the service's ``database_timeout_s`` to connect and to wait for a pooled connection.
    """
    pool: dict[str, Any] = {
        "conninfo": conninfo(settings.store_url()),
        "min_size": 1,
        "max_size": POOL_MAX_SIZE,
        "timeout": settings.database_timeout_s,
        "kwargs": {"connect_timeout": max(1, round(settings.database_timeout_s))},
    }
    connector: procrastinate.PsycopgConnector | procrastinate.SyncPsycopgConnector
    if sync:
        connector = procrastinate.SyncPsycopgConnector(**pool)
    else:
        connector = procrastinate.PsycopgConnector(**pool)
    return procrastinate.App(connector=connector)


class ProcrastinateQueue:
    """The API's, the supervisor's and ``cellplace migrate``'s side of the procrastinate queue
    (synchronous: procrastinate's sync connector, its own small pool in this process)."""

    kind = "procrastinate"

    def __init__(self, settings: Settings) -> None:
        self.app = make_app(settings, sync=True)
        self.conninfo = conninfo(settings.store_url())
        self.connect_timeout_s = max(1, round(settings.database_timeout_s))
        self._opened = False
        self._open_lock = threading.Lock()

    def _open(self) -> BaseConnector:
        """The app's connector, its pool opened on first use (not at import or app build: an
        API process that never defers holds no queue connection)."""
        with self._open_lock:
            if not self._opened:
                self.app.open()
                self._opened = True
        return self.app.connector

    def enqueue(self, job_id: str) -> None:
        """Defer the job's task; a job queued already is left as it is."""
        try:
            self._open()
            defer_job(self.app, job_id)
        except Exception as exc:  # the job is stored: the next recovery sweep queues it
            log.warning("job %s: could not be queued now (%s); a recovery sweep will", job_id, exc)

    def queue_job(self, job_id: str) -> int | None:
        """The id of the procrastinate job waiting for or running stored job ``job_id``."""
        rows = self._open().execute_query_all(query=QUEUE_JOB_SQL, job_id=job_id)
        return int(rows[0]["id"]) if rows else None

    def abort(self, job_id: str) -> None:
        """Cancel the job's queue job: a waiting one never runs, a running one is asked to
        abort (its worker sees ``should_abort()`` at the engine's next iteration)."""
        try:
            queue_job = self.queue_job(job_id)  # opens the pool
            if queue_job is not None:
                self.app.job_manager.cancel_job_by_id(queue_job, abort=True)
        except Exception as exc:  # the store has the cancel: the worker sees it there too
            log.warning("job %s: abort not sent to the queue (%s)", job_id, exc)

    def hand_back(self, queue_job: int | None) -> None:
        """Run queue job ``queue_job`` again now (its worker process died under its supervisor)."""
        if queue_job is None:
            return
        try:
            self._open()
            self.app.job_manager.retry_job_by_id(queue_job, retry_at=datetime.now(UTC))
        except Exception as exc:  # not doing any more, or no database: the sweep sees to it
            log.warning("queue job %d: not handed back (%s); a recovery sweep will", queue_job, exc)

    def migrate(self) -> None:
        """Apply procrastinate's schema unless its tables exist, in one transaction under the
        store's migration lock (processes starting together apply it once). An upgrade of
        procrastinate that changes its schema ships migration files: apply those with
        procrastinate's own ``procrastinate schema`` tools before moving the lock."""
        import psycopg
        from procrastinate.schema import SchemaManager

        from service.store.store import MIGRATION_LOCK

        with psycopg.connect(self.conninfo, connect_timeout=self.connect_timeout_s) as connection:
            connection.execute("SELECT pg_advisory_xact_lock(%s)", [MIGRATION_LOCK])
            row = connection.execute(
                "SELECT to_regclass('procrastinate_jobs') IS NOT NULL"
            ).fetchone()
            if row is None or not row[0]:
                connection.execute(SchemaManager.get_schema())
                log.info("procrastinate's schema applied")

    def close(self) -> None:
        with self._open_lock:
            if self._opened:
                self.app.close()
                self._opened = False


def solve_deferrer(app: procrastinate.App, job_id: str) -> JobDeferrer:
    """The deferrer of stored job ``job_id``'s task: on our queue, its id as the ``lock`` (no
    two runs at once) and the ``queueing_lock`` (waiting at most once)."""
    return app.configure_task(TASK_NAME, queue=QUEUE_NAME, lock=job_id, queueing_lock=job_id)


def defer_job(app: procrastinate.App, job_id: str) -> int | None:
    """Defer the task of stored job ``job_id``; None when it is queued already."""
    try:
        return int(solve_deferrer(app, job_id).defer(job_id=job_id))
    except queue_errors.AlreadyEnqueued:
        return None


async def recover(app: procrastinate.App, settings: Settings) -> tuple[int, int, int]:
    """One recovery sweep (see the module docstring): (stalled jobs retried, orphans queued,
    queue jobs of ended jobs finished)."""
    manager = app.job_manager
    finished = await _finish_ended(app, settings)
    retried = 0
    stalled = await manager.get_stalled_jobs(
        queue=QUEUE_NAME,
        task_name=TASK_NAME,
        seconds_since_heartbeat=settings.queue_stalled_after_s,
    )
    for job in stalled:
        try:
            await manager.retry_job(job)
            retried += 1
            log.warning(
                "job %s: its worker %s stopped beating; queued again",
                job.task_kwargs.get("job_id"),
                job.worker_id,
            )
        except queue_errors.ProcrastinateException:  # another sweep retried it first
            continue
    await manager.prune_stalled_workers(settings.queue_stalled_after_s)
    rows = await app.connector.execute_query_all_async(
        query=ORPHANS_SQL, orphan_after_s=max(ORPHAN_AFTER_S, settings.queue_recovery_interval_s)
    )
    queued = 0
    for row in rows:
        try:
            await solve_deferrer(app, row["id"]).defer_async(job_id=row["id"])
            queued += 1
            log.warning("job %s: stored but not in the queue; queued again", row["id"])
        except queue_errors.AlreadyEnqueued:
            continue
    return retried, queued, finished


async def _finish_ended(app: procrastinate.App, settings: Settings) -> int:
    """Delete the queue jobs left running for stored jobs that ended (:data:`ENDED_SQL`) more
    than ``queue_stalled_after_s`` ago (at least :data:`ORPHAN_AFTER_S`): their worker lost
    the connection between the store's write and procrastinate's own; alive and beating, it is
    never stalled, and its queue job would stay ``doing`` for good. The count deleted."""
    rows = await app.connector.execute_query_all_async(
        query=ENDED_SQL,
        queue=QUEUE_NAME,
        ended_after_s=max(ORPHAN_AFTER_S, settings.queue_stalled_after_s),
    )
    finished = 0
    for row in rows:
        status = Status.SUCCEEDED if row["status"] == "succeeded" else Status.FAILED
        try:
            await app.job_manager.finish_job_by_id_async(row["id"], status, delete_job=True)
            finished += 1
            log.warning(
                "queue job %d: its job %s ended; the queue job is finished",
                row["id"],
                row["status"],
            )
        except queue_errors.ProcrastinateException:  # its worker or another sweep finished it
            continue
    return finished


__all__ = [
    "QUEUE_NAME",
    "TASK_NAME",
    "HandedBack",
    "ProcrastinateQueue",
    "SolveRetry",
    "conninfo",
    "defer_job",
    "make_app",
    "recover",
]
