"""One worker process on procrastinate's queue: ``python -m service.worker`` when the service's
queue is procrastinate (see :mod:`service.queue.procrastinate_queue`).

The process runs one asyncio loop with:

- a procrastinate worker of concurrency 1 (one CPU-bound job per process) on the queue
  :data:`QUEUE_NAME`; its task :data:`TASK_NAME` runs in a thread and hands the job to
  :meth:`service.worker.Worker.run_queued`: the store's claim, lease heartbeat, throttled
  progress, the engine, the replay page, the fenced result write. procrastinate's
  ``should_abort()`` is asked at every engine iteration, so a cancel stops the solve at the
  next iteration;
- the recovery sweep (:func:`recover`) every ``queue_recovery_interval_s``;
- a watch that stops the procrastinate worker when :meth:`Worker.stop` was called (SIGTERM,
  or the supervisor gone): no new job is fetched; the running one finishes within the drain
  period or is given back (the task raises :class:`HandedBack`, which procrastinate retries at
  once, on another worker).

A procrastinate worker that stops on its own (its heartbeat or listener lost the database) is
started again after a back-off; a job it was running goes on, and is persisted when the
database is back or retried by a sweep.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

import procrastinate
from procrastinate.job_context import JobContext
from procrastinate.worker import Worker as QueueWorker

from service.queue.procrastinate_queue import (
    QUEUE_NAME,
    TASK_NAME,
    HandedBack,
    SolveRetry,
    make_app,
    recover,
)
from service.settings import Settings
from service.worker import Worker

log = logging.getLogger("cellplace.worker")

#: Seconds between fetches when no NOTIFY came (a new job is announced by NOTIFY at once; the
#: poll covers a listener that is reconnecting).
FETCH_POLL_S = 5.0
#: Seconds between looks for abort requests while a job runs (NOTIFY carries them at once).
ABORT_POLL_S = 1.0
#: How often the stop watch looks at the worker, seconds.
STOP_WATCH_S = 0.1


def backoff_s(failures: int, settings: Settings) -> float:
    """Wait before restarting a procrastinate worker loop that failed ``failures`` times in a
    row (the database is away): doubling from 0.5 s up to the recovery interval."""
    return float(min(settings.queue_recovery_interval_s, 0.5 * 2 ** max(0, failures - 1)))


def register_solve(app: procrastinate.App, worker: Worker, settings: Settings) -> None:
    """Register the task :data:`TASK_NAME` on ``app``: run stored job ``job_id`` on ``worker``."""

    @app.task(
        name=TASK_NAME,
        queue=QUEUE_NAME,
        pass_context=True,
        retry=SolveRetry(settings.max_attempts),
    )
    def solve(context: JobContext, job_id: str) -> str | None:
        outcome = worker.run_queued(job_id, context.job.id, context.should_abort)
        if outcome == "released":
            raise HandedBack(job_id)
        return outcome


def queue_worker(app: procrastinate.App, worker: Worker, settings: Settings) -> QueueWorker:
    """procrastinate's worker for this process: one job at a time, our own signal handling,
    heartbeats every ``queue_heartbeat_s``, finished queue jobs deleted (the store keeps the
    job), and a shutdown that waits for the running job (it ends within the drain period)."""
    return QueueWorker(
        app=app,
        queues=[QUEUE_NAME],
        name=worker.worker_id,
        concurrency=1,
        install_signal_handlers=False,
        update_heartbeat_interval=settings.queue_heartbeat_s,
        stalled_worker_timeout=settings.queue_stalled_after_s,
        fetch_job_polling_interval=FETCH_POLL_S,
        abort_job_polling_interval=ABORT_POLL_S,
        shutdown_graceful_timeout=None,
        delete_jobs="always",
        listen_notify=True,
    )


async def _sweep(app: procrastinate.App, settings: Settings) -> None:
    """The recovery sweep, forever (each failure logged, never fatal)."""
    while True:
        try:
            retried, queued, finished = await recover(app, settings)
            if retried or queued or finished:
                log.info(
                    "recovery sweep: %d stalled jobs retried, %d queued again, %d queue jobs of "
                    "ended jobs finished",
                    retried,
                    queued,
                    finished,
                )
        except Exception as exc:
            log.warning(
                "recovery sweep failed (%s); next in %g s", exc, settings.queue_recovery_interval_s
            )
        await asyncio.sleep(settings.queue_recovery_interval_s)


async def _watch_stop(worker: Worker, queue: QueueWorker, alive: Callable[[], bool]) -> None:
    """Stop the procrastinate worker once ours is stopping (or the supervisor is gone)."""
    while not worker.stopping:
        if not alive():
            log.warning("worker %s: the supervisor is gone; stopping", worker.worker_id)
            worker.stop(drain_s=0.0)
            break
        await asyncio.sleep(STOP_WATCH_S)
    queue.stop()


async def serve(worker: Worker, settings: Settings, alive: Callable[[], bool]) -> None:
    """Run jobs from the queue until ``worker`` stops (see the module docstring)."""
    app = make_app(settings)
    register_solve(app, worker, settings)
    failures = 0
    async with app.open_async():
        sweeper = asyncio.create_task(_sweep(app, settings), name="recovery sweep")
        try:
            while not worker.stopping:
                queue = queue_worker(app, worker, settings)
                watch = asyncio.create_task(_watch_stop(worker, queue, alive), name="stop watch")
                try:
                    await queue.run()
                    failures = 0
                except Exception as exc:  # the database went away under the worker loop
                    failures += 1
                    pause = backoff_s(failures, settings)
                    log.warning(
                        "worker %s: queue loop stopped (%s); again in %.1f s",
                        worker.worker_id,
                        exc,
                        pause,
                    )
                    await asyncio.sleep(pause)
                finally:
                    watch.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await watch
        finally:
            sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sweeper


def run_procrastinate_worker(
    worker: Worker, settings: Settings, *, alive: Callable[[], bool]
) -> None:
    """The worker process's main loop on the procrastinate queue (blocks until stopped)."""
    log.info(
        "worker %s started on the procrastinate queue '%s' (heartbeat %.3g s, stalled after "
        "%.3g s, recovery sweep every %.3g s)",
        worker.worker_id,
        QUEUE_NAME,
        settings.queue_heartbeat_s,
        settings.queue_stalled_after_s,
        settings.queue_recovery_interval_s,
    )
    asyncio.run(serve(worker, settings, alive))
    log.info("worker %s stopped after %d jobs", worker.worker_id, worker.jobs_done)


__all__ = ["queue_worker", "register_solve", "run_procrastinate_worker", "serve"]
