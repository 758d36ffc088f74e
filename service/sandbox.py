"""The document sandbox: untrusted documents are parsed in child processes with limits.

A URDF goes to pinocchio's C++ parser, a mesh to our numpy parsers, an inline job to both. A
hostile document can make a parser crash (pinocchio recurses once per link and overflows its
stack on a long chain), loop, or take memory far beyond its size. None of that may reach the
API process, so the API hands these parses to a small pool of child processes
(``python -m service.sandbox``) and keeps only the answer:

- each child runs with an address-space limit (``RLIMIT_AS``: what it uses once its imports are
  done plus ``memory_mb``), a CPU-time limit per task (``RLIMIT_CPU``, raised before each task;
  SIGXCPU ends the child), no core dumps, and dies with its parent (end-of-file on its request
  pipe, and :func:`service.parent_watch.follow_parent`);
- the parent enforces the wall-clock limit (``wall_s``) and kills a child that passes it;
- a child that dies, runs out of time or answers garbage is replaced; the request gets a
  :class:`SandboxFailure` that says what happened (the API turns it into a 422 problem naming
  the field, since it was the document that did it);
- at most ``processes`` parses run at once; a request waits at most ``queue_wait_s`` for a free
  child and then gets :class:`SandboxBusy` (the API answers 503 with ``Retry-After``), so a burst
  of heavy uploads cannot pile up memory in the API either;
- a child is recycled after :data:`MAX_TASKS_PER_CHILD` tasks, or when its resident memory grew
  by more than half its budget (fragmentation of a long-lived parser is not carried on).

The wire between parent and child: each message is a 4-byte big-endian length and that many
bytes of JSON; a request may be followed by a binary blob (an 8-byte length, then the bytes), so
a mesh travels as it is, not as base64. Answers are JSON only (never pickle: the parent does not
unpickle what a child that parsed hostile input says). What the tasks do is
:mod:`service.documents`; a test may name another module of tasks.

Linux only (``/proc``, rlimits), as is the service.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import resource
import select
import signal
import struct
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import IO, Any

log = logging.getLogger("cellplace.sandbox")

#: The module whose ``TASKS`` a child runs unless told otherwise.
DEFAULT_TASKS = "service.documents"
#: Tasks a child runs before it is recycled.
MAX_TASKS_PER_CHILD = 200
#: Longest JSON message accepted from a child (answers are small; a larger one is garbage).
MAX_ANSWER_BYTES = 4 * 1024 * 1024
#: How long a new child may take to import what it needs and say it is ready.
START_TIMEOUT_S = 60.0
#: Environment of a child beyond the parent's: one BLAS thread (no thread stacks eating the
#: address-space budget, no oversubscription of the cores the workers use).
CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

_HEADER = struct.Struct(">I")
_BLOB_HEADER = struct.Struct(">Q")


@dataclass(frozen=True)
class SandboxLimits:
    """How much a parse may use, and how many run at once.

    Attributes:
        processes: child processes (parses at once).
        memory_mb: address space a child may take beyond what its imports use, MiB.
        cpu_s: CPU seconds one task may use.
        wall_s: wall-clock seconds one task may take (queueing for a child not counted).
        queue_wait_s: how long a request waits for a free child before :class:`SandboxBusy`.
    """

    processes: int = 2
    memory_mb: int = 1024
    cpu_s: float = 30.0
    wall_s: float = 30.0
    queue_wait_s: float = 5.0

    def __post_init__(self) -> None:
        if self.processes < 1:
            raise ValueError(f"processes must be >= 1; got {self.processes}")
        for name in ("memory_mb", "cpu_s", "wall_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)}")
        if self.queue_wait_s < 0:
            raise ValueError(f"queue_wait_s must be >= 0; got {self.queue_wait_s}")


class SandboxBusy(Exception):
    """Every child is busy and none came free within ``queue_wait_s``."""

    def __init__(self, processes: int, waited_s: float) -> None:
        super().__init__(
            f"all {processes} document parsers are busy (waited {waited_s:.1f} s); retry shortly"
        )
        self.processes = processes
        self.retry_after_s = max(1, round(waited_s))


class SandboxFailure(Exception):
    """A task did not come back with an answer: the child crashed, ran out of memory or time,
    or answered garbage. ``reason`` says which, in words for a problem's detail."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class TaskRefused(Exception):
    """The task ran and refused its input (an :class:`engine.errors.InvalidJob` in the child).

    Attributes:
        field: the offending field, in the task's own naming.
        message: what is wrong.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


# ------------------------------------------------------------------------------ the wire


def _write_message(stream: IO[bytes], document: Mapping[str, Any], blob: bytes | None) -> None:
    data = json.dumps(document, separators=(",", ":")).encode()
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    if blob is not None:
        stream.write(_BLOB_HEADER.pack(len(blob)))
        stream.write(blob)
    stream.flush()


def _read_exact(stream: IO[bytes], n: int) -> bytes:
    chunks: list[bytes] = []
    while n:
        chunk = stream.read(n)
        if not chunk:
            raise EOFError("the pipe closed")
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)


def death_reason(returncode: int, limits: SandboxLimits) -> str:
    """What a child's exit status says about the document it was parsing."""
    if returncode >= 0:
        return f"the parser exited with status {returncode}"
    sig = -returncode
    if sig == signal.SIGXCPU:
        return f"the parser used more than its {limits.cpu_s:g} s of CPU time"
    if sig == signal.SIGSEGV:
        return "the parser crashed (segmentation fault; a very deep or very large document)"
    if sig == signal.SIGABRT:
        return (
            "the parser aborted (typically out of memory within its limit of "
            f"{limits.memory_mb} MiB)"
        )
    try:
        name = signal.Signals(sig).name
    except ValueError:
        name = f"signal {sig}"
    return f"the parser was killed by {name}"


def _rss_kib(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status", "rb") as status:
            for line in status:
                if line.startswith(b"VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


# ---------------------------------------------------------------------------- the parent


class _Child:
    """One child process and its pipes (used by one task at a time)."""

    def __init__(self, tasks: str, limits: SandboxLimits, env: Mapping[str, str]) -> None:
        cmd = [
            sys.executable,
            "-m",
            "service.sandbox",
            "--tasks",
            tasks,
            "--parent-pid",
            str(os.getpid()),
            "--memory-mb",
            str(limits.memory_mb),
        ]
        self.process = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=dict(env),
            start_new_session=True,
        )
        assert self.process.stdin is not None and self.process.stdout is not None
        self.stdin = self.process.stdin
        self.stdout = self.process.stdout
        self.tasks_done = 0
        self.base_rss_kib: int | None = None
        self.ready = False

    @property
    def pid(self) -> int:
        return self.process.pid

    def wait_ready(self, timeout_s: float) -> None:
        """Wait for the child's hello (its imports done); raise SandboxFailure if it does not come."""
        hello = self.read_answer(timeout_s)
        if hello.get("ready") is not True:
            raise SandboxFailure(f"the parser process did not start: {hello}")
        self.base_rss_kib = _rss_kib(self.pid)
        self.ready = True

    def read_answer(self, timeout_s: float) -> dict[str, Any]:
        """One JSON message from the child within ``timeout_s`` (SandboxFailure otherwise)."""
        deadline = time.monotonic() + timeout_s
        fd = self.stdout.fileno()
        buffer = bytearray()
        need = _HEADER.size
        length: int | None = None
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise _TimedOut()
            readable, _, _ = select.select([fd], [], [], remaining)
            if not readable:
                continue
            chunk = os.read(fd, max(1, need - len(buffer)))
            if not chunk:
                raise _Died()
            buffer += chunk
            if len(buffer) < need:
                continue
            if length is None:
                length = _HEADER.unpack(bytes(buffer[: _HEADER.size]))[0]
                if length > MAX_ANSWER_BYTES:
                    raise SandboxFailure(f"the parser answered {length} bytes; garbage")
                need = _HEADER.size + length
                if len(buffer) < need:
                    continue
            try:
                answer = json.loads(bytes(buffer[_HEADER.size : need]))
            except ValueError:
                raise SandboxFailure("the parser answered something that is not JSON") from None
            if not isinstance(answer, dict):
                raise SandboxFailure("the parser answered something that is not an object")
            return answer

    def kill(self) -> int | None:
        """Kill the child and reap it; its return code (None if it could not be reaped)."""
        with contextlib.suppress(OSError):
            self.process.kill()
        for stream in (self.stdin, self.stdout):
            with contextlib.suppress(OSError):
                stream.close()
        try:
            return self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            return None

    def exit_code(self, wait_s: float = 1.0) -> int | None:
        """The child's return code once it is gone (it closed its pipe: it is dying)."""
        try:
            return self.process.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            return None


class _TimedOut(Exception):
    pass


class _Died(Exception):
    pass


def _kill_all(children: list[_Child | None]) -> None:
    for child in children:
        if child is not None:
            child.kill()


class DocumentSandbox:
    """A pool of parser processes (see the module docstring).

    Args:
        limits: memory, CPU and wall-clock limits, and the pool size.
        tasks: the module whose ``TASKS`` mapping the children run (default
            :mod:`service.documents`).
        env: extra environment of the children (beyond this process's and :data:`CHILD_ENV`).

    Children start on first use (or with :meth:`start`, in the background) and stop with
    :meth:`close`, with this object's garbage collection, or with this process.
    """

    def __init__(
        self,
        limits: SandboxLimits | None = None,
        *,
        tasks: str = DEFAULT_TASKS,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.limits = limits or SandboxLimits()
        self.tasks = tasks
        self._env = {**os.environ, **CHILD_ENV, **(env or {})}
        self._children: list[_Child | None] = [None] * self.limits.processes
        self._free = list(range(self.limits.processes))
        self._cond = threading.Condition()
        self._closed = False
        self._finalizer = weakref.finalize(self, _kill_all, self._children)

    # -- public ---------------------------------------------------------------------------
    def start(self, count: int = 1) -> None:
        """Start ``count`` children in a background thread (the first requests then find one
        ready; a child is ~250 MB, so the rest start when a burst needs them)."""

        def warm() -> None:
            for index in range(min(count, self.limits.processes)):
                try:
                    slot = self._take(timeout_s=START_TIMEOUT_S, index=index)
                except SandboxFailure:  # closed meanwhile
                    return
                if slot is None:
                    continue
                try:
                    self._child(slot)
                except SandboxFailure as exc:
                    log.warning("document parser %d did not start: %s", slot, exc)
                finally:
                    self._give_back(slot)

        threading.Thread(target=warm, name="sandbox-warm", daemon=True).start()

    def call(self, task: str, args: Mapping[str, Any], blob: bytes | None = None) -> dict[str, Any]:
        """Run ``task`` on ``args`` (and ``blob``) in a child; its answer.

        Raises:
            TaskRefused: the task refused its input (what an InvalidJob says).
            SandboxFailure: the child crashed, ran out of memory or time (it is replaced).
            SandboxBusy: no child came free within ``queue_wait_s``.
        """
        t0 = time.monotonic()
        slot = self._take(timeout_s=self.limits.queue_wait_s)
        if slot is None:
            raise SandboxBusy(self.limits.processes, time.monotonic() - t0)
        try:
            return self._run(slot, task, args, blob)
        finally:
            self._give_back(slot)

    def pids(self) -> list[int]:
        """Process ids of the children running now."""
        return [c.pid for c in self._children if c is not None and c.process.poll() is None]

    def close(self) -> None:
        """Stop every child (idempotent); later calls raise SandboxFailure."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._finalizer()

    # -- slots ----------------------------------------------------------------------------
    def _take(self, timeout_s: float, index: int | None = None) -> int | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self._closed:
                    raise SandboxFailure("the document sandbox is closed")
                if index is None and self._free:
                    return self._free.pop()
                if index is not None and index in self._free:
                    self._free.remove(index)
                    return index
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def _give_back(self, slot: int) -> None:
        with self._cond:
            self._free.append(slot)
            self._cond.notify()

    def _child(self, slot: int) -> _Child:
        """The slot's child, started (and waited for) if there is none."""
        child = self._children[slot]
        if child is not None and child.process.poll() is None:
            return child
        child = _Child(self.tasks, self.limits, self._env)
        self._children[slot] = child
        try:
            child.wait_ready(START_TIMEOUT_S)
        except (SandboxFailure, _TimedOut, _Died) as exc:
            code = child.kill()
            self._children[slot] = None
            reason = exc.reason if isinstance(exc, SandboxFailure) else "no answer"
            raise SandboxFailure(
                f"the document parser could not start ({reason}; exit status {code})"
            ) from None
        return child

    def _retire(self, slot: int) -> int | None:
        child = self._children[slot]
        self._children[slot] = None
        return None if child is None else child.kill()

    def _run(
        self, slot: int, task: str, args: Mapping[str, Any], blob: bytes | None
    ) -> dict[str, Any]:
        child = self._child(slot)
        limits = self.limits
        try:
            _write_message(
                child.stdin,
                {"task": task, "args": dict(args), "cpu_s": limits.cpu_s, "blob": blob is not None},
                blob,
            )
            answer = child.read_answer(limits.wall_s)
        except _TimedOut:
            self._retire(slot)
            raise SandboxFailure(
                f"the parser took longer than {limits.wall_s:g} s and was stopped"
            ) from None
        except (_Died, BrokenPipeError, OSError):
            code = child.exit_code()
            self._retire(slot)
            reason = death_reason(code, limits) if code is not None else "the parser vanished"
            raise SandboxFailure(reason) from None
        except SandboxFailure:
            self._retire(slot)
            raise
        child.tasks_done += 1
        if child.tasks_done >= MAX_TASKS_PER_CHILD or self._grew(child):
            self._retire(slot)
        if "ok" not in answer and "refused" not in answer:
            self._retire(slot)  # after a MemoryError or a parser's own error: start afresh
        if "ok" in answer:
            result = answer["ok"]
            if not isinstance(result, dict):
                raise SandboxFailure("the parser's answer is not an object")
            return result
        if "refused" in answer:
            refused = answer["refused"]
            raise TaskRefused(str(refused.get("field", "")), str(refused.get("message", "")))
        if answer.get("error") == "memory":
            raise SandboxFailure(
                f"the document needs more than the parser's {limits.memory_mb} MiB of memory"
            )
        raise SandboxFailure(f"the parser failed: {answer.get('error', 'no answer')}")

    def _grew(self, child: _Child) -> bool:
        rss = _rss_kib(child.pid)
        if rss is None or child.base_rss_kib is None:
            return False
        return rss - child.base_rss_kib > self.limits.memory_mb * 1024 // 2


# ----------------------------------------------------------------------------- the child


def _vm_size_bytes() -> int:
    with open("/proc/self/status", "rb") as status:
        for line in status:
            if line.startswith(b"VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


def _limit_cpu(seconds: float) -> None:
    """Let this process use ``seconds`` more CPU time from now (soft RLIMIT_CPU)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    used = usage.ru_utime + usage.ru_stime
    _, hard = resource.getrlimit(resource.RLIMIT_CPU)
    soft = int(used + seconds) + 1
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))


def child_main(argv: list[str] | None = None) -> int:
    """``python -m service.sandbox``: answer tasks on stdin/stdout until end-of-file."""
    parser = argparse.ArgumentParser(prog="python -m service.sandbox")
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    parser.add_argument("--parent-pid", type=int, required=True)
    parser.add_argument("--memory-mb", type=int, required=True)
    args = parser.parse_args(argv)

    from service.parent_watch import follow_parent

    follow_parent(args.parent_pid, grace_s=0.0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the supervisor's to handle
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    stdin = sys.stdin.buffer
    stdout = sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing a task prints may corrupt the wire

    import importlib

    module = importlib.import_module(args.tasks)
    tasks: Mapping[str, Callable[[dict[str, Any], bytes | None], dict[str, Any]]] = module.TASKS
    warm = getattr(module, "warm_up", None)
    if warm is not None:
        warm()
    limit = _vm_size_bytes() + args.memory_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    _write_message(stdout, {"ready": True}, None)

    from engine.errors import InvalidJob

    while True:
        try:
            (length,) = _HEADER.unpack(_read_exact(stdin, _HEADER.size))
            request = json.loads(_read_exact(stdin, length))
            blob = None
            if request.get("blob"):
                (size,) = _BLOB_HEADER.unpack(_read_exact(stdin, _BLOB_HEADER.size))
                blob = _read_exact(stdin, size)
        except EOFError:
            return 0
        _limit_cpu(float(request.get("cpu_s", 30.0)))
        answer: dict[str, Any]
        try:
            task = tasks[request["task"]]
            answer = {"ok": task(request.get("args") or {}, blob)}
        except InvalidJob as exc:
            answer = {"refused": {"field": exc.field, "message": exc.message}}
        except MemoryError:
            answer = {"error": "memory"}
        except RecursionError:
            answer = {"error": "the document nests too deeply"}
        except Exception as exc:  # a bug or a parser's own error: say what, keep serving
            answer = {"error": f"{type(exc).__name__}: {str(exc)[:500]}"}
        del blob
        _write_message(stdout, answer, None)


if __name__ == "__main__":
    sys.exit(child_main())
