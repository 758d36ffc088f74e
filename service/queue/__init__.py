"""How a stored job reaches a worker: the store's own claim loop, or procrastinate's queue.

The store (:mod:`service.store`) keeps everything a user sees of a job: its document, status,
progress, result. The queue only decides which worker runs which job, and when:

- ``store`` (the embedded default, SQLite or PostgreSQL): the queue *is* the store's ``jobs``
  table; workers claim rows with a lease (:meth:`Store.claim_next`) and a job whose lease ran
  out is claimed again. Nothing else to tell: :class:`StoreQueue` does nothing.
- ``procrastinate`` (PostgreSQL, at scale): a job is also deferred as a procrastinate task in
  the same database (:mod:`service.queue.procrastinate_queue`); procrastinate's workers claim
  with SKIP LOCKED, beat their heartbeats, and abort on request; the task takes the job in the
  store with :meth:`Store.claim` and runs it exactly as the claim loop would.

The API tells the queue of a new job (:meth:`JobQueue.enqueue`) and of a cancel
(:meth:`JobQueue.abort`); the supervisor hands back the job of a worker process that died
(:meth:`JobQueue.hand_back`); ``cellplace migrate`` applies the queue's schema
(:meth:`JobQueue.migrate`). Every method is best effort on the API's side: a job the queue did
not hear of is found by the procrastinate workers' recovery sweep and queued then.
"""

from __future__ import annotations

from typing import Protocol

from service.settings import Settings


class JobQueue(Protocol):
    """What the API, the supervisor and ``cellplace migrate`` tell the queue."""

    kind: str

    def enqueue(self, job_id: str) -> None:
        """A job was stored (status queued): make a worker run it."""

    def abort(self, job_id: str) -> None:
        """The job's cancel was requested (stored already): stop its run, drop it if queued."""

    def hand_back(self, queue_job: int | None) -> None:
        """The worker process running queue job ``queue_job`` died: let another run it now."""

    def migrate(self) -> None:
        """Create the queue's tables if they do not exist yet (``cellplace migrate``)."""

    def close(self) -> None:
        """Release the queue's connections."""


class StoreQueue:
    """The store's own claim loop: the ``jobs`` table is the queue, so there is nothing to tell
    (a cancel is seen by the worker's next heartbeat, a dead worker's job is claimed again when
    the supervisor abandons it or its lease runs out)."""

    kind = "store"

    def enqueue(self, job_id: str) -> None:
        """Nothing: a stored queued job is claimable at once."""

    def abort(self, job_id: str) -> None:
        """Nothing: the worker learns of the cancel from the store."""

    def hand_back(self, queue_job: int | None) -> None:
        """Nothing: :meth:`Store.abandon` queued the job again."""

    def migrate(self) -> None:
        """Nothing: the store's migrations made the table."""

    def close(self) -> None:
        """Nothing to release."""


def open_queue(settings: Settings) -> JobQueue:
    """The queue of ``settings`` (``queue``, with 'auto' resolved by the store's URL)."""
    if settings.queue_kind() == "procrastinate":
        from service.queue.procrastinate_queue import ProcrastinateQueue

        return ProcrastinateQueue(settings)
    return StoreQueue()


__all__ = ["JobQueue", "StoreQueue", "open_queue"]
