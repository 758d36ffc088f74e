"""The worker: claims queued jobs from the store, solves them with the engine, stores the outcome.

One worker is one OS process (``python -m service.worker``), started and watched by
:mod:`service.supervisor` next to the API, so a crash or a runaway solve never takes the API
down. Its loop::

    claim = store.claim_next(worker_id, lease_s, max_attempts)   # atomic; None: sleep, retry
    job   = parse_job(claim.job.spec)                             # + mesh_id / custom robot
    result = engine.solve_job(job, progress=..., mesh_resolver=...)
    replay = draw_replay(job, result)                              # the 3D page, kept with it
    store.finish(claim.token, result, result.feasible, replay)    # fenced by the lease token

While a job runs, a heartbeat thread renews the lease every ``lease_s / 3`` (one SUMT stage can
take longer than a lease), and the engine's progress callback writes progress at most
:data:`PROGRESS_INTERVAL_S` apart. Both learn from the store whether the job was cancelled
(``False``: the callback raises :class:`Cancelled`, which aborts the solve, and the job is marked
cancelled) or the claim was lost (``None``: the lease ran out and another worker has the job, or
the job was deleted; the worker drops it and writes nothing more). A worker killed mid-job
(``kill -9``) simply stops renewing: its lease runs out and the next claim takes the job again.

On the procrastinate queue (:mod:`service.queue.procrastinate_worker`) the loop is
procrastinate's: its task hands one job id to :meth:`Worker.run_queued`, which claims that job
with :meth:`Store.claim` and runs it through the same :meth:`Worker.run_job`; the queue's abort
signal is one more stop test per iteration.

Failures are stored as RFC 9457 problem bodies: :class:`engine.errors.InvalidJob` (what the schema
cannot see: a deleted mesh, an unknown robot) names the field; anything else is a
``solver-error`` with the exception's message and no traceback. Either way the process lives on
and takes the next job.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import logging
import os
import random
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import TYPE_CHECKING, Any, Self

from sqlalchemy.exc import OperationalError

from engine.errors import InvalidJob
from service.custom_robots import resolve_custom_robot
from service.outage import OutageLog
from service.parent_watch import follow_parent
from service.problem_details import problem_document
from service.replays import draw_replay
from service.settings import Settings
from service.store.records import Claim, LeaseAnswer, Progress, StoredReplay
from service.store.store import Store

if TYPE_CHECKING:  # the job models: for type checks only, the supervisor imports this module
    from schemas.job import Job

log = logging.getLogger("cellplace.worker")

#: Progress is written to the store at most this often (the engine reports every iteration,
#: a few milliseconds apart); the last report of a solve is always written.
PROGRESS_INTERVAL_S = 0.25
#: Idle polls sleep poll_interval_s times a random factor in [1 - j, 1 + j], so that workers
#: started together do not hit the database in lockstep.
POLL_JITTER = 0.25
#: How long a stopping worker (SIGTERM) may go on with its current job before it drops it
#: (default; the supervisor passes its own). A job it drops goes back to the queue at once
#: (``Store.release``), its attempt not counted.
DEFAULT_DRAIN_S = 10.0
#: After the supervisor died, how long a worker may take to give its job back before it exits.
PARENT_GONE_GRACE_S = 10.0
#: Longest exception message kept in a solver-error problem.
MAX_DETAIL_CHARS = 2000
#: Attempts at storing a solved job's result while the database does not answer (a dropped
#: connection rolls the write back whole), 0.2 s apart and doubling: about 6 s in all.
FINISH_ATTEMPTS = 6

#: What a worker imports before its first claim (see :func:`warm_up`).
WARM_UP_MODULES = (
    "engine.export.replay",
    "engine.mesh",
    "engine.problem",
    "engine.boundary",
    "engine.robots.catalog",
    "engine.robots.urdf",  # pinocchio: the engine imports it at the first URDF arm only
    "engine.search",
    "schemas.job",
)

# ------------------------------------------------------------------------------- problems


def invalid_job_problem(exc: InvalidJob) -> dict[str, Any]:
    """The RFC 9457 body of a job the engine cannot use, naming the field (``part.mesh_id``)."""
    return problem_document(
        422,
        str(exc),
        slug="invalid-job",
        title="Invalid job",
        errors=[{"field": exc.field, "message": exc.message}],
        extensions={"field": exc.field},
    )


def solver_error_problem(exc: BaseException) -> dict[str, Any]:
    """The RFC 9457 body of an unexpected exception in the solve: its type and message only (a
    traceback would leak paths and code to the client; it goes to the worker's log instead)."""
    message = str(exc) or "(no message)"
    if len(message) > MAX_DETAIL_CHARS:
        message = message[:MAX_DETAIL_CHARS] + "..."
    return problem_document(
        500,
        f"the solver stopped with {type(exc).__name__}: {message}",
        slug="solver-error",
        title="Solver error",
    )


def time_limit_problem(limit_s: float) -> dict[str, Any]:
    """The RFC 9457 body of a job whose worker was stopped for running past the hard limit."""
    return problem_document(
        500,
        f"the job ran for more than {limit_s:g} s (the service's job_time_limit_s plus a grace "
        "period) and its worker process was stopped; lower options.time_limit_s or simplify "
        "the job",
        slug="time-limit-exceeded",
        title="Time limit exceeded",
    )


# ------------------------------------------------------------------------- job preparation


class _Stop(Exception):
    """Raised inside the engine's progress callback to abort a solve (never leaves a worker)."""


class Cancelled(_Stop):
    """The job's cancel was requested: stop and mark it cancelled."""


class ClaimLost(_Stop):
    """The lease ran out (another worker has the job) or the job was deleted: write nothing."""


class Released(_Stop):
    """The worker is stopping and gives the job back to the queue (``Store.release``)."""


def cap_time_limit(job: Job, limit_s: float) -> Job:
    """The job with ``options.time_limit_s`` at most the service's ``job_time_limit_s``."""
    if job.options.time_limit_s <= limit_s:
        return job
    options = job.options.model_copy(update={"time_limit_s": limit_s})
    return job.model_copy(update={"options": options})


def mesh_resolver(store: Store, tenant: str) -> Callable[[str], Any]:
    """The engine's ``mesh_resolver`` for a tenant: a stored mesh id -> the parsed mesh.

    Each mesh is read and parsed once per resolver: the solve and the replay page share it.
    """
    from engine.mesh import load_mesh

    @functools.cache
    def resolve(mesh_id: str) -> Any:
        record = store.get_mesh(tenant, mesh_id)
        data = store.mesh_bytes(tenant, mesh_id) if record is not None else None
        if record is None or data is None:
            raise InvalidJob(
                "part.mesh_id",
                f"mesh '{mesh_id}' not found (deleted, or uploaded by another API key); "
                "upload it with POST /v1/meshes and use the id it returns",
            )
        return load_mesh(data, record.format, record.units, field="part.mesh_id")

    return resolve


def prepare_job(store: Store, settings: Settings, claim: Claim) -> Job:
    """Parse the stored spec and apply what the service adds: custom robots, the time cap."""
    from schemas.job import parse_job

    spec = claim.job.spec
    assert spec is not None, "a claim carries its job document"
    job = parse_job(spec)
    job = resolve_custom_robot(store, claim.job.tenant, job)
    return cap_time_limit(job, settings.job_time_limit_s)


# ------------------------------------------------------------------------------ one job run


class JobRun:
    """The life of one claimed job: lease heartbeat, throttled progress, cancel and loss.

    The heartbeat thread and the engine's progress callback (on the solving thread) share one
    view of the claim: the first ``False`` from the store means cancel, the first ``None`` means
    lost; the callback turns either into an exception that aborts the solve. ``aborted`` is a
    queue's own cancel signal (procrastinate's ``should_abort``, carried by NOTIFY), asked at
    every iteration, so a cancel does not wait for the next store write.
    """

    def __init__(
        self,
        store: Store,
        claim: Claim,
        lease_s: float,
        should_release: Callable[[], bool] = lambda: False,
        outage: OutageLog | None = None,
        aborted: Callable[[], bool] = lambda: False,
    ) -> None:
        self.store = store
        self.aborted = aborted
        self.outage = outage or OutageLog(log, "the store")
        self.claim = claim
        self.lease_s = lease_s
        self.should_release = should_release
        self.cancelled = claim.job.cancel_requested
        self.lost = False
        self._lock = threading.Lock()
        self._pending: Progress | None = None
        self._last_write = -float("inf")
        self._done = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, name=f"heartbeat-{claim.job.id}", daemon=True
        )

    # -- lease ----------------------------------------------------------------------------
    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join()

    def _note(self, answer: LeaseAnswer) -> None:
        """Record the store's answer to a heartbeat or progress write."""
        if answer is LeaseAnswer.LOST:
            self.lost = True
        elif answer is LeaseAnswer.CANCEL:
            self.cancelled = True

    def _beat(self) -> None:
        interval = self.lease_s / 3.0
        while not self._done.wait(interval):
            try:
                with self._lock:
                    pending, self._pending = self._pending, None
                    if pending is not None:
                        answer = self.store.write_progress(self.claim.token, pending)
                        self._last_write = time.monotonic()
                    else:
                        answer = self.store.heartbeat(self.claim.token, self.lease_s)
                self._note(answer)
                self.outage.succeeded()
            except Exception as exc:  # a database hiccup; the next beat tries again
                self.outage.failed(exc, f"heartbeat of job {self.claim.job.id}")
            if self.lost:
                return

    # -- progress ---------------------------------------------------------------------------
    def progress(self, stage: str, fraction: float, iteration: int, best: float | None) -> None:
        """The engine's progress callback; raises to abort the solve (cancel, lost, release)."""
        self._raise_if_stopped()
        report = Progress(
            stage=stage,
            fraction=float(min(max(fraction, 0.0), 1.0)),
            iteration=int(iteration),
            best_objective=None if best is None else float(best),
        )
        now = time.monotonic()
        with self._lock:
            if now - self._last_write < PROGRESS_INTERVAL_S:
                self._pending = report
                return
            self._pending = None
            self._last_write = now
            try:
                answer = self.store.write_progress(self.claim.token, report)
            except Exception as exc:  # a database hiccup must not fail the solve; retried later
                self.outage.failed(exc, f"progress of job {self.claim.job.id}")
                self._pending = report
                return
            self.outage.succeeded()
        self._note(answer)
        self._raise_if_stopped()

    def flush(self) -> None:
        """Write the last progress report if the throttle held it back."""
        with self._lock:
            pending, self._pending = self._pending, None
            if pending is None or self.lost:
                return
            self._last_write = time.monotonic()
            answer = self.store.write_progress(self.claim.token, pending)
        self._note(answer)

    def _raise_if_stopped(self) -> None:
        if self.lost:
            raise ClaimLost(self.claim.job.id)
        if self.cancelled or self.aborted():
            raise Cancelled(self.claim.job.id)
        if self.should_release():
            raise Released(self.claim.job.id)


# ----------------------------------------------------------------------------------- worker


class Worker:
    """Takes jobs from ``store`` one at a time until :meth:`stop` (see the module docstring).

    Args:
        store: the service's store (already migrated).
        settings: lease, attempts, poll interval and the per-job time cap.
        worker_id: recorded with each claim (host:pid by default).
        on_claim: called with (job id, lease token, queue job id or None) when a job is
            taken, and ``on_done(job id)`` when it is over; the supervisor's watch on long jobs
            and dead workers.
        drain_s: after :meth:`stop`, how long the current job may still run before it is
            released (dropped, to be claimed again after its lease).
    """

    def __init__(
        self,
        store: Store,
        settings: Settings,
        worker_id: str | None = None,
        *,
        on_claim: Callable[[str, str, int | None], None] | None = None,
        on_done: Callable[[str], None] | None = None,
        drain_s: float = DEFAULT_DRAIN_S,
    ) -> None:
        self.store = store
        self.settings = settings
        self.worker_id = worker_id or f"{socket.gethostname()}:{os.getpid()}"
        self.on_claim = on_claim
        self.on_done = on_done
        self.drain_s = drain_s
        self._stop = threading.Event()
        self._stop_at: float | None = None
        self.jobs_done = 0
        self.outage = OutageLog(log, "the store")

    def stop(self, drain_s: float | None = None) -> None:
        """Ask the loop to end: no new claims; the current job may finish within ``drain_s``
        (default: the worker's own; 0 gives the job back at the engine's next iteration)."""
        if drain_s is not None:
            self.drain_s = min(self.drain_s, drain_s)
        if self._stop_at is None:
            self._stop_at = time.monotonic()
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _release_due(self) -> bool:
        return self._stop_at is not None and time.monotonic() - self._stop_at > self.drain_s

    def run_forever(self, alive: Callable[[], bool] = lambda: True) -> None:
        """Claim and run jobs until stopped (or ``alive()`` turns False, e.g. the parent died)."""
        log.info(
            "worker %s started (lease %.3g s, poll %.3g s)",
            self.worker_id,
            self.settings.lease_s,
            self.settings.poll_interval_s,
        )
        while not self._stop.is_set():
            if not alive():
                log.warning("worker %s: the supervisor is gone; stopping", self.worker_id)
                self.stop()
                break
            try:
                took = self.run_once()
                self.outage.succeeded()
            except Exception as exc:  # the store is down: wait and try again, never die of it
                self.outage.failed(exc, f"worker {self.worker_id} claiming a job")
                took = False
            if not took:
                pause = self.settings.poll_interval_s * random.uniform(
                    1.0 - POLL_JITTER, 1.0 + POLL_JITTER
                )
                self._stop.wait(pause)
        log.info("worker %s stopped after %d jobs", self.worker_id, self.jobs_done)

    def run_once(self) -> bool:
        """Claim one job and run it to its end; False when none was queued."""
        claim = self.store.claim_next(
            self.worker_id, self.settings.lease_s, self.settings.max_attempts
        )
        if claim is None:
            return False
        self._run_claimed(claim, None, lambda: False)
        return True

    def run_queued(
        self, job_id: str, queue_job: int | None, aborted: Callable[[], bool]
    ) -> str | None:
        """Run the job a queue handed this worker (procrastinate's task): claim it in the store
        (:meth:`Store.claim`) and run it as :meth:`run_once` would; ``aborted`` is the queue's
        cancel signal. None when there was nothing to run (ended, deleted, cancelled or failed
        as a poison job on the way)."""
        claim = self.store.claim(
            job_id, self.worker_id, self.settings.lease_s, self.settings.max_attempts
        )
        if claim is None:
            log.info("job %s: nothing to run (ended or deleted before this run)", job_id)
            return None
        return self._run_claimed(claim, queue_job, aborted)

    def _run_claimed(self, claim: Claim, queue_job: int | None, aborted: Callable[[], bool]) -> str:
        if self.on_claim is not None:
            self.on_claim(claim.job.id, claim.token, queue_job)
        try:
            return self.run_job(claim, aborted)
        finally:
            self.jobs_done += 1
            if self.on_done is not None:
                self.on_done(claim.job.id)

    def run_job(self, claim: Claim, aborted: Callable[[], bool] = lambda: False) -> str:
        """Solve one claimed job and store its outcome; returns what happened (for the log):
        succeeded, failed, cancelled, lost or released. Never raises for the job's sake."""
        from engine import solve_job

        job_id = claim.job.id
        t0 = time.monotonic()
        log.info("job %s: claimed (attempt %d)", job_id, claim.job.attempts)
        with JobRun(
            self.store, claim, self.settings.lease_s, self._release_due, self.outage, aborted
        ) as run:
            try:
                if run.cancelled:
                    raise Cancelled(job_id)
                job = prepare_job(self.store, self.settings, claim)
                resolver = mesh_resolver(self.store, claim.job.tenant)
                result = solve_job(job, progress=run.progress, mesh_resolver=resolver)
                if run.lost:
                    raise ClaimLost(job_id)
                replay = draw_replay(job, result, resolver, job_id)
                run.flush()
                stored = self._finish(
                    claim, result.model_dump(mode="json"), bool(result.feasible), replay
                )
                outcome = "succeeded" if stored else "lost"
            except Cancelled:
                outcome = "cancelled" if self.store.mark_cancelled(claim.token) else "lost"
            except ClaimLost:
                outcome = "lost"
            except Released:
                outcome = "released" if self.store.release(claim.token) else "lost"
            except InvalidJob as exc:
                stored = self.store.fail(claim.token, invalid_job_problem(exc))
                outcome = "failed" if stored else "lost"
            except Exception as exc:
                log.exception("job %s: solver error", job_id)
                stored = self.store.fail(claim.token, solver_error_problem(exc))
                outcome = "failed" if stored else "lost"
        log.info("job %s: %s after %.2f s", job_id, outcome, time.monotonic() - t0)
        return outcome

    def _finish(
        self, claim: Claim, result: dict[str, Any], feasible: bool, replay: StoredReplay | None
    ) -> bool:
        """:meth:`Store.finish`, again while the database does not answer: a solved job is not
        failed for a connection cut at its last write (the write is one transaction, rolled
        back whole). After :data:`FINISH_ATTEMPTS` the error goes to the caller."""
        for attempt in range(FINISH_ATTEMPTS - 1):
            try:
                stored = self.store.finish(claim.token, result, feasible, replay)
            except OperationalError as exc:
                self.outage.failed(exc, f"result of job {claim.job.id}")
                time.sleep(0.2 * 2**attempt)
                continue
            self.outage.succeeded()
            return stored
        return self.store.finish(claim.token, result, feasible, replay)  # its error is raised


# ------------------------------------------------------------------------------ the process


class StatusChannel:
    """Lines of JSON to the supervisor on an inherited pipe: which job this worker runs."""

    def __init__(self, fd: int | None) -> None:
        self._file = os.fdopen(fd, "w", buffering=1) if fd is not None else None
        self._lock = threading.Lock()

    def send(self, **event: Any) -> None:
        if self._file is None:
            return
        with self._lock:
            try:
                self._file.write(json.dumps(event) + "\n")
            except (OSError, ValueError):  # the supervisor is gone; the loop notices
                self._file = None


def warm_up() -> None:
    """Import the engine before the first claim (about 0.9 s: pinocchio, coal, scipy), so that
    a job's time is spent solving and the first job is no slower than the next."""
    for module in WARM_UP_MODULES:
        importlib.import_module(module)


def main(argv: list[str] | None = None) -> int:
    """``python -m service.worker``: one worker process on the store of the CELLPLACE_* settings."""
    parser = argparse.ArgumentParser(prog="python -m service.worker", description=__doc__)
    parser.add_argument("--worker-id", default=None, help="name in claims (default host:pid)")
    parser.add_argument(
        "--status-fd",
        type=int,
        default=None,
        help="pipe to the supervisor (JSON lines: claimed, done)",
    )
    parser.add_argument(
        "--parent-pid",
        type=int,
        default=None,
        help="stop when this process (the supervisor) is gone",
    )
    parser.add_argument(
        "--drain-s",
        type=float,
        default=DEFAULT_DRAIN_S,
        help="on SIGTERM, seconds the current job may still run",
    )
    args = parser.parse_args(argv)

    settings = Settings()
    settings.configure_logging()
    if settings.worker_nice and hasattr(os, "nice"):
        # Solving is batch work; the API process beside it serves people and dashboards.
        os.nice(settings.worker_nice)
    warm_up()
    store = Store(settings.store_url(), timeout_s=settings.database_timeout_s)
    channel = StatusChannel(args.status_fd)
    worker = Worker(
        store,
        settings,
        args.worker_id,
        on_claim=lambda job_id, token, queue_job: channel.send(
            event="claimed", job=job_id, token=token, queue_job=queue_job
        ),
        on_done=lambda job_id: channel.send(event="done", job=job_id),
        drain_s=args.drain_s,
    )

    def on_signal(signum: int, frame: FrameType | None) -> None:
        worker.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    parent = args.parent_pid
    if parent is not None:
        # The supervisor was killed outright: give the job back at the next iteration and go.
        follow_parent(parent, lambda: worker.stop(drain_s=0.0), grace_s=PARENT_GONE_GRACE_S)

    def alive() -> bool:
        return parent is None or os.getppid() == parent

    try:
        if settings.queue_kind() == "procrastinate":
            from service.queue.procrastinate_worker import run_procrastinate_worker

            run_procrastinate_worker(worker, settings, alive=alive)
        else:
            worker.run_forever(alive=alive)
    finally:
        store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
