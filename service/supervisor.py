"""The supervisor: ``cellplace serve``'s main process starts, watches and restarts the others.

``cellplace serve`` is a small process that runs no request and no solve itself. It binds the
listening socket and starts:

- ``api_processes`` API processes (``python -m service.api.server``), each serving the app on
  the inherited socket (the kernel spreads connections over them), each with its own document
  sandbox (:mod:`service.sandbox`);
- ``workers`` worker processes (``python -m service.worker``), each with a pipe on which it says
  which job (and lease token) it runs.

So a crash anywhere (a parser, a solve, a request) takes one process, never the service. The
supervisor's watch thread:

- restarts a process that died, after a backoff that doubles with each quick death (one that
  cannot even start does not spin); while an API process restarts, the others serve, and the
  socket's backlog holds new connections;
- puts the job a dead worker held back in the queue at once (``Store.abandon``; otherwise it
  would show "running" with frozen progress until its lease ran out);
- enforces the hard time limit: a worker whose job runs past ``job_time_limit_s`` plus a grace
  period (the engine keeps to its own budget between iterations; this catches one that does
  not) is killed and the job is failed with a ``time-limit-exceeded`` problem;
- publishes the count of live workers to the API processes (for ``/readyz``) in a shared page.

Every child starts in its own session (a Ctrl-C in the terminal reaches the supervisor only,
which then stops them in order) and follows its parent (:mod:`service.parent_watch`): if the
supervisor is killed outright, API processes stop serving and workers give their jobs back to
the queue and exit. :meth:`Supervisor.stop` sends SIGTERM (API processes finish their requests,
workers finish their job or give it up after ``drain_s``), then SIGKILL to whatever still runs.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import IO, Any, Self

from service.api.server import WorkerCount
from service.queue import JobQueue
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


def worker_environment(
    settings: Settings, base: Mapping[str, str] | None = None, *, with_keys: bool = False
) -> dict[str, str]:
    """The environment of a child process: ``base`` (default: ours) with every setting spelled
    as its CELLPLACE_* variable, so flags given to ``cellplace serve`` reach the children too.
    API keys only with ``with_keys`` (API processes): workers never see a request."""
    env = dict(os.environ if base is None else base)
    for name, value in settings.model_dump(mode="json", exclude={"api_keys"}).items():
        var = f"CELLPLACE_{name.upper()}"
        if value is None:
            env.pop(var, None)
        else:
            env[var] = str(value)
    env.pop("CELLPLACE_API_KEYS", None)
    if with_keys and settings.api_keys:
        env["CELLPLACE_API_KEYS"] = ",".join(k.get_secret_value() for k in settings.api_keys)
    return env


@dataclass
class ProcessSlot:
    """One place for a child process (an API process or a worker) and what it is doing."""

    kind: str  # "api" or "worker"
    index: int
    process: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    quick_deaths: int = 0
    next_start_at: float = 0.0
    job_id: str | None = None
    token: str | None = None
    queue_job: int | None = None
    job_since: float | None = None
    reader: threading.Thread | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    @property
    def name(self) -> str:
        return f"{'API process' if self.kind == 'api' else 'worker'} {self.index}"


class Supervisor:
    """Runs ``count`` workers and ``api_processes`` API processes (see the module docstring).

    Args:
        settings: the service settings (passed to the children through their environment).
        count: number of worker processes (0: none).
        api_socket: the bound, listening socket the API processes serve (required when
            ``api_processes`` > 0).
        api_processes: number of API processes (0: none; tests supervise workers alone).
        store: used to fail a job whose worker was killed for the time limit, and to queue
            again at once the job of a worker that died; without it such jobs wait for their
            lease.
        queue: told to run the job of a dead or killed worker again at once (procrastinate);
            without it the queue's own recovery does, later.
        hard_limit_s: wall time of one job after which its worker is killed (default
            ``job_time_limit_s + TIME_LIMIT_GRACE_S``).
        drain_s: on stop, how long a worker may go on with its job before giving it up.
        env: base environment of the children (default: this process's).
    """

    def __init__(
        self,
        settings: Settings,
        count: int,
        *,
        api_socket: socket.socket | None = None,
        api_processes: int = 0,
        store: Store | None = None,
        queue: JobQueue | None = None,
        hard_limit_s: float | None = None,
        drain_s: float = DEFAULT_DRAIN_S,
        env: Mapping[str, str] | None = None,
    ) -> None:
        if count < 0 or api_processes < 0:
            raise ValueError(f"process counts must be >= 0; got {count}, {api_processes}")
        if api_processes and api_socket is None:
            raise ValueError("API processes need the listening socket")
        self.settings = settings
        self.store = store
        self.queue = queue
        self.hard_limit_s = (
            settings.job_time_limit_s + TIME_LIMIT_GRACE_S if hard_limit_s is None else hard_limit_s
        )
        self.drain_s = drain_s
        self.env = worker_environment(settings, env)
        self.api_env = worker_environment(settings, env, with_keys=True)
        self.api_socket = api_socket
        self.slots = [ProcessSlot("worker", i) for i in range(count)]
        self.api_slots = [ProcessSlot("api", i) for i in range(api_processes)]
        self.worker_count = WorkerCount() if api_processes else None
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- public ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the children and the watch thread (returns at once)."""
        if self._thread is not None:
            raise RuntimeError("supervisor already started")
        for slot in self.api_slots + self.slots:
            self._spawn(slot)
        self._publish()
        self._thread = threading.Thread(target=self._watch, name="supervisor", daemon=True)
        self._thread.start()

    def alive_count(self) -> int:
        """Worker processes running now (for /readyz and /metrics)."""
        return sum(1 for slot in self.slots if slot.alive)

    def pids(self) -> list[int | None]:
        """Process id per worker slot (None while a slot waits for its restart)."""
        return [slot.pid if slot.alive else None for slot in self.slots]

    def api_pids(self) -> list[int | None]:
        """Process id per API slot (None while a slot waits for its restart)."""
        return [slot.pid if slot.alive else None for slot in self.api_slots]

    def wait(self) -> None:
        """Block until :meth:`stop` is called (from a signal handler, say)."""
        while not self._stopping.wait(1.0):
            pass

    def stop(self, timeout_s: float | None = None) -> None:
        """Stop all children: SIGTERM, wait up to ``timeout_s`` (default drain_s + 5 s) for them
        to finish (API processes their requests, workers their jobs or giving them up), then
        SIGKILL the rest. Idempotent."""
        self._stopping.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        wait_s = self.drain_s + 5.0 if timeout_s is None else timeout_s
        everyone = self.api_slots + self.slots
        for slot in everyone:
            if slot.alive:
                assert slot.process is not None
                slot.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + wait_s
        for slot in everyone:
            if slot.process is None:
                continue
            try:
                slot.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s (pid %d) did not stop in %.1f s; killing it",
                    slot.name,
                    slot.process.pid,
                    wait_s,
                )
                slot.process.kill()
                slot.process.wait(timeout=KILL_WAIT_S)
        for slot in self.slots:
            if slot.reader is not None:
                slot.reader.join(timeout=1.0)
        if self.worker_count is not None:
            self.worker_count.set(0)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- processes --------------------------------------------------------------------------
    def _command(
        self, slot: ProcessSlot
    ) -> tuple[list[str], tuple[int, ...], tuple[int, int] | None]:
        """The command line of ``slot``'s process, the fds it inherits, and (workers) the read
        and write ends of its status pipe; the write end is closed here once it started."""
        base = [sys.executable, "-m"]
        if slot.kind == "api":
            assert self.api_socket is not None
            fds = [self.api_socket.fileno()]
            cmd = base + [
                "service.api.server",
                "--socket-fd",
                str(self.api_socket.fileno()),
                "--parent-pid",
                str(os.getpid()),
                "--index",
                str(slot.index),
            ]
            if self.worker_count is not None and self.settings.workers:
                cmd += ["--workers-fd", str(self.worker_count.fd)]
                fds.append(self.worker_count.fd)
            return cmd, tuple(fds), None
        read_fd, write_fd = os.pipe()
        # host:supervisor pid:slot.restarts; unique across the `cellplace worker` commands of
        # one machine, readable in the jobs table and procrastinate's worker names.
        worker_id = f"{os.uname().nodename}:{os.getpid()}:w{slot.index}.{slot.restarts}"
        cmd = base + [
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
        return cmd, (write_fd,), (read_fd, write_fd)

    def _spawn(self, slot: ProcessSlot) -> None:
        cmd, fds, pipe = self._command(slot)
        read_fd, write_fd = pipe if pipe is not None else (None, None)
        try:
            process = subprocess.Popen(
                cmd,
                env=self.api_env if slot.kind == "api" else self.env,
                pass_fds=fds,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        except OSError:
            for fd in (read_fd, write_fd):
                if fd is not None:
                    os.close(fd)
            log.exception("%s could not be started", slot.name)
            self._schedule_restart(slot)
            return
        if write_fd is not None:
            os.close(write_fd)
        with slot.lock:
            slot.process = process
            slot.started_at = time.monotonic()
            slot.job_id = slot.token = None
            slot.queue_job = None
            slot.job_since = None
        if read_fd is not None:
            reader = os.fdopen(read_fd, "r")
            slot.reader = threading.Thread(
                target=self._read_status,
                args=(slot, process, reader),
                name=f"worker-{slot.index}-status",
                daemon=True,
            )
            slot.reader.start()
        log.info("%s started (pid %d)", slot.name, process.pid)

    def _read_status(
        self, slot: ProcessSlot, process: subprocess.Popen[bytes], stream: IO[str]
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
                        queue_job = event.get("queue_job")
                        slot.queue_job = queue_job if isinstance(queue_job, int) else None
                        slot.job_since = time.monotonic()
                    elif event.get("event") == "done":
                        slot.job_id = slot.token = None
                        slot.queue_job = None
                        slot.job_since = None

    def _schedule_restart(self, slot: ProcessSlot) -> None:
        now = time.monotonic()
        lived = now - slot.started_at
        slot.quick_deaths = 0 if lived >= STABLE_AFTER_S else slot.quick_deaths + 1
        delay = min(MAX_RESTART_BACKOFF_S, RESTART_BACKOFF_S * 2 ** max(0, slot.quick_deaths - 1))
        slot.next_start_at = now + delay
        slot.process = None
        slot.restarts += 1

    def _publish(self) -> None:
        if self.worker_count is not None:
            self.worker_count.set(self.alive_count())

    def _watch(self) -> None:
        while not self._stopping.wait(WATCH_INTERVAL_S):
            for slot in self.api_slots + self.slots:
                try:
                    self._look_after(slot)
                except Exception:  # the watch must go on whatever one slot does
                    log.exception("supervising %s failed", slot.name)
            self._publish()

    def _look_after(self, slot: ProcessSlot) -> None:
        now = time.monotonic()
        if slot.process is None:
            if now >= slot.next_start_at and not self._stopping.is_set():
                self._spawn(slot)
            return
        code = slot.process.poll()
        if code is not None:
            with slot.lock:
                job_id, token, queue_job = slot.job_id, slot.token, slot.queue_job
            log.warning(
                "%s (pid %d) exited with %s%s; restarting",
                slot.name,
                slot.process.pid,
                code,
                f" while running job {job_id}" if job_id else "",
            )
            if token is not None:
                self._abandon(job_id, token, queue_job)
            self._schedule_restart(slot)
            return
        with slot.lock:
            overdue = slot.job_since is not None and now - slot.job_since > self.hard_limit_s
            job_id, token = slot.job_id, slot.token
        if overdue:
            self._kill_for_time(slot, job_id, token)

    def _abandon(self, job_id: str | None, token: str, queue_job: int | None) -> None:
        """Queue the job of a worker that died again at once (its lease, or on procrastinate
        its worker's heartbeat, would hold it)."""
        if self.store is None:
            return
        try:
            if self.store.abandon(token):
                log.info("job %s is queued again (its worker died)", job_id)
        except Exception:
            log.warning("could not queue job %s again; it is claimed after its lease", job_id)
        if self.queue is not None:
            self.queue.hand_back(queue_job)

    def _kill_for_time(self, slot: ProcessSlot, job_id: str | None, token: str | None) -> None:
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
        if self.queue is not None:  # its next run finds it failed and ends the queue job
            with slot.lock:
                queue_job = slot.queue_job
            self.queue.hand_back(queue_job)
        # Not a crash of the worker: start the next one at once.
        slot.process = None
        slot.next_start_at = time.monotonic()
        slot.restarts += 1
        with slot.lock:
            slot.job_id = slot.token = None
            slot.queue_job = None
            slot.job_since = None
