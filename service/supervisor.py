"""The supervisor: starts the local worker processes next to the API, watches and restarts them.

``cellplace serve`` runs the API (uvicorn) in its main process and N workers as child processes
(``python -m service.worker``), so a worker that crashes, leaks or hangs in a solve cannot take
the API with it. The supervisor, a thread of the main process:

- starts each worker in its own session (a Ctrl-C in the terminal reaches the supervisor only,
  which then stops the workers in order) with the service settings in its environment, and a
  pipe on which the worker says which job (and lease token) it runs;
- restarts a worker that died, after a backoff that doubles with each quick death (a worker
  that cannot even start does not spin); the job a dead worker held is claimed again once its
  lease runs out (``Store.claim_next``), which is what makes ``kill -9`` safe;
- enforces the hard time limit: a worker whose job runs past ``job_time_limit_s`` plus a grace
  period (the engine keeps to its own budget between iterations; this catches one that does
  not) is killed and the job is failed with a ``time-limit-exceeded`` problem;
- on :meth:`Supervisor.stop` sends SIGTERM (each worker finishes its job, or gives it up after
  ``drain_s``), then SIGKILL to whatever is still running.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import IO, Any, Self

from service.settings import Settings
from service.store.store import Store
from service.worker import DEFAULT_DRAIN_S, time_limit_problem

log = logging.getLogger("cellplace.supervisor")

#: How often the supervisor looks at its workers, seconds.
WATCH_INTERVAL_S = 0.1
#: First restart delay of a worker that died; doubled for each death that follows quickly.
RESTART_BACKOFF_S = 0.5
#: Longest restart delay.
MAX_RESTART_BACKOFF_S = 30.0
#: A worker that lived this long before it died is restarted without delay growth.
STABLE_AFTER_S = 30.0
#: Default grace beyond job_time_limit_s before a worker is killed for its job's sake.
TIME_LIMIT_GRACE_S = 30.0
#: After SIGKILL, how long to wait for the process to be reaped.
KILL_WAIT_S = 5.0


def worker_environment(settings: Settings, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a worker process: ``base`` (default: ours) with every setting spelled
    as its CELLPLACE_* variable, so flags given to ``cellplace serve`` reach the workers too.
    API keys are left out: workers never see a request."""
    env = dict(os.environ if base is None else base)
    for name, value in settings.model_dump(mode="json", exclude={"api_keys"}).items():
        var = f"CELLPLACE_{name.upper()}"
        if value is None:
            env.pop(var, None)
        else:
            env[var] = str(value)
    env.pop("CELLPLACE_API_KEYS", None)
    return env


@dataclass
class WorkerSlot:
    """One place for a worker process: the process now in it and what it is doing."""

    index: int
    process: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    quick_deaths: int = 0
    next_start_at: float = 0.0
    job_id: str | None = None
    token: str | None = None
    job_since: float | None = None
    reader: threading.Thread | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid


class Supervisor:
    """Runs ``count`` worker processes on the store of ``settings`` (see the module docstring).

    Args:
        settings: the service settings (passed to the workers through their environment).
        count: number of worker processes (0: none, an API-only process).
        store: used to fail a job whose worker was killed for the time limit; without it
            the job is claimed again after its lease and failed by the attempts rule.
        hard_limit_s: wall time of one job after which its worker is killed (default
            ``job_time_limit_s + TIME_LIMIT_GRACE_S``).
        drain_s: on stop, how long a worker may go on with its job before giving it up.
        env: base environment of the workers (default: this process's).
    """

    def __init__(
        self,
        settings: Settings,
        count: int,
        *,
        store: Store | None = None,
        hard_limit_s: float | None = None,
        drain_s: float = DEFAULT_DRAIN_S,
        env: Mapping[str, str] | None = None,
    ) -> None:
        if count < 0:
            raise ValueError(f"count must be >= 0; got {count}")
        self.settings = settings
        self.store = store
        self.hard_limit_s = (
            settings.job_time_limit_s + TIME_LIMIT_GRACE_S if hard_limit_s is None else hard_limit_s
        )
        self.drain_s = drain_s
        self.env = worker_environment(settings, env)
        self.slots = [WorkerSlot(i) for i in range(count)]
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- public ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the workers and the watch thread (returns at once)."""
        if self._thread is not None:
            raise RuntimeError("supervisor already started")
        for slot in self.slots:
            self._spawn(slot)
        self._thread = threading.Thread(target=self._watch, name="supervisor", daemon=True)
        self._thread.start()

    def alive_count(self) -> int:
        """Worker processes running now (for /readyz and /metrics)."""
        return sum(1 for slot in self.slots if slot.alive)

    def pids(self) -> list[int | None]:
        """Process id per slot (None while a slot waits for its restart)."""
        return [slot.pid if slot.alive else None for slot in self.slots]

    def stop(self, timeout_s: float | None = None) -> None:
        """Stop all workers: SIGTERM, wait up to ``timeout_s`` (default drain_s + 5 s) for them to
        finish or give up their jobs, then SIGKILL the rest. Idempotent."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join()
        wait_s = self.drain_s + 5.0 if timeout_s is None else timeout_s
        for slot in self.slots:
            if slot.alive:
                assert slot.process is not None
                slot.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + wait_s
        for slot in self.slots:
            if slot.process is None:
                continue
            try:
                slot.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "worker %d (pid %d) did not stop in %.1f s; killing it",
                    slot.index,
                    slot.process.pid,
                    wait_s,
                )
                slot.process.kill()
                slot.process.wait(timeout=KILL_WAIT_S)
        for slot in self.slots:
            if slot.reader is not None:
                slot.reader.join(timeout=1.0)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- processes --------------------------------------------------------------------------
    def _spawn(self, slot: WorkerSlot) -> None:
        read_fd, write_fd = os.pipe()
        worker_id = f"{os.uname().nodename}:w{slot.index}.{slot.restarts}"
        cmd = [
            sys.executable,
            "-m",
            "service.worker",
            "--worker-id",
            worker_id,
            "--status-fd",
            str(write_fd),
            "--parent-pid",
            str(os.getpid()),
            "--drain-s",
            str(self.drain_s),
        ]
        try:
            process = subprocess.Popen(
                cmd,
                env=self.env,
                pass_fds=(write_fd,),
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        except OSError:
            os.close(read_fd)
            os.close(write_fd)
            log.exception("worker %d could not be started", slot.index)
            self._schedule_restart(slot)
            return
        os.close(write_fd)
        with slot.lock:
            slot.process = process
            slot.started_at = time.monotonic()
            slot.job_id = slot.token = None
            slot.job_since = None
        reader = os.fdopen(read_fd, "r")
        slot.reader = threading.Thread(
            target=self._read_status,
            args=(slot, process, reader),
            name=f"worker-{slot.index}-status",
            daemon=True,
        )
        slot.reader.start()
        log.info("worker %d started (pid %d, id %s)", slot.index, process.pid, worker_id)

    def _read_status(
        self, slot: WorkerSlot, process: subprocess.Popen[bytes], stream: IO[str]
    ) -> None:
        with stream:
            for line in stream:
                try:
                    event: dict[str, Any] = json.loads(line)
                except ValueError:
                    continue
                with slot.lock:
                    if slot.process is not process:
                        return
                    if event.get("event") == "claimed":
                        slot.job_id = str(event.get("job"))
                        slot.token = str(event.get("token"))
                        slot.job_since = time.monotonic()
                    elif event.get("event") == "done":
                        slot.job_id = slot.token = None
                        slot.job_since = None

    def _schedule_restart(self, slot: WorkerSlot) -> None:
        now = time.monotonic()
        lived = now - slot.started_at
        slot.quick_deaths = 0 if lived >= STABLE_AFTER_S else slot.quick_deaths + 1
        delay = min(MAX_RESTART_BACKOFF_S, RESTART_BACKOFF_S * 2 ** max(0, slot.quick_deaths - 1))
        slot.next_start_at = now + delay
        slot.process = None
        slot.restarts += 1

    def _watch(self) -> None:
        while not self._stopping.wait(WATCH_INTERVAL_S):
            for slot in self.slots:
                try:
                    self._look_after(slot)
                except Exception:  # the watch must go on whatever one slot does
                    log.exception("supervising worker %d failed", slot.index)

    def _look_after(self, slot: WorkerSlot) -> None:
        now = time.monotonic()
        if slot.process is None:
            if now >= slot.next_start_at and not self._stopping.is_set():
                self._spawn(slot)
            return
        code = slot.process.poll()
        if code is not None:
            with slot.lock:
                job_id = slot.job_id
            log.warning(
                "worker %d (pid %d) exited with %s%s; restarting",
                slot.index,
                slot.process.pid,
                code,
                f" while running job {job_id} (claimed again after its lease)" if job_id else "",
            )
            self._schedule_restart(slot)
            return
        with slot.lock:
            overdue = slot.job_since is not None and now - slot.job_since > self.hard_limit_s
            job_id, token = slot.job_id, slot.token
        if overdue:
            self._kill_for_time(slot, job_id, token)

    def _kill_for_time(self, slot: WorkerSlot, job_id: str | None, token: str | None) -> None:
        assert slot.process is not None
        log.warning(
            "job %s ran past the hard limit of %.1f s; killing worker %d (pid %d)",
            job_id,
            self.hard_limit_s,
            slot.index,
            slot.process.pid,
        )
        slot.process.kill()
        try:
            slot.process.wait(timeout=KILL_WAIT_S)
        except subprocess.TimeoutExpired:
            log.error("worker %d (pid %d) survived SIGKILL", slot.index, slot.process.pid)
        if self.store is not None and token is not None:
            try:
                self.store.fail(token, time_limit_problem(self.hard_limit_s))
            except Exception:
                log.exception("could not fail job %s after its time limit", job_id)
        # Not a crash of the worker: start the next one at once.
        slot.process = None
        slot.next_start_at = time.monotonic()
        slot.restarts += 1
        with slot.lock:
            slot.job_id = slot.token = None
            slot.job_since = None
