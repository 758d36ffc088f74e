"""Test support: ``cellplace serve`` as a real process, and what a test needs to look at it.

:class:`Server` starts ``cellplace serve`` on a free port with its own data directory and log,
waits until it answers, and finds its API and worker processes in /proc (``cellplace serve``
supervises them), e.g. to read an API process's peak memory (VmHWM) around a request.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import queue
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
START_S = 60.0
WAIT_S = 60.0


def clean_environment(**settings: str) -> dict[str, str]:
    """This process's environment without CELLPLACE_* (so the test sees only its own settings),
    with short leases and polls."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CELLPLACE_")}
    env.update({"CELLPLACE_LEASE_S": "1.5", "CELLPLACE_POLL_INTERVAL_S": "0.05", **settings})
    return env


class Server:
    """A ``cellplace serve`` subprocess on a port it chose (``--port 0``)."""

    def __init__(
        self,
        data_dir: Path,
        workers: int,
        log: Path,
        *args: str,
        env: dict[str, str] | None = None,
        **settings: str,
    ) -> None:
        self.log = log
        self._log_file = log.open("ab")
        command = [sys.executable, "-m", "service.cli", "serve", "--port", "0"]
        command += ["--workers", str(workers), "--data-dir", str(data_dir), *args]
        self.process = subprocess.Popen(
            command,
            env=env if env is not None else clean_environment(**settings),
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=self._log_file,
        )
        assert self.process.stdout is not None
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, args=(self.process.stdout,), daemon=True).start()
        self.url = self._wait_for_url()
        self._wait_healthy()

    def _read(self, stream: IO[bytes]) -> None:
        for line in stream:
            self._lines.put(line.decode(errors="replace"))

    def _wait_for_url(self) -> str:
        deadline = time.monotonic() + START_S
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.1)
            except queue.Empty:
                if self.process.poll() is not None:
                    raise AssertionError(
                        f"serve exited with {self.process.returncode}:\n{self.output()}"
                    ) from None
                continue
            match = re.search(r"serving on (http://\S+)", line)
            if match:
                return match.group(1)
        raise AssertionError(f"serve printed no URL in {START_S:g} s:\n{self.output()}")

    def _wait_healthy(self) -> None:
        deadline = time.monotonic() + START_S
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise AssertionError(f"{self.url}/healthz never answered:\n{self.output()}")

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def terminate(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, as a service manager stops it; the exit code."""
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout=timeout_s)
        finally:
            self._log_file.close()

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        for pid in descendants(self.process.pid):  # a test that killed the supervisor
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)

    def children(self, module: str) -> list[int]:
        """Pids of this server's processes running ``python -m <module>``."""
        return [pid for pid in descendants(self.process.pid) if module in command_line(pid)]

    def api_pid(self) -> int:
        """The pid of the (one) API process, once it runs."""
        deadline = time.monotonic() + START_S
        while time.monotonic() < deadline:
            pids = self.children("service.api.server")
            if pids:
                return pids[0]
            time.sleep(0.05)
        raise AssertionError(f"no API process:\n{self.output()}")


def command_line(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _parent(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(fields[1]) if fields[0] != "Z" else None


def descendants(root: int) -> list[int]:
    """Pids of every live process below ``root`` (from /proc)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            parent = _parent(int(entry))
            if parent is not None:
                parents[int(entry)] = parent
    found: list[int] = []
    frontier = [root]
    while frontier:
        here = frontier.pop()
        kids = [pid for pid, parent in parents.items() if parent == here]
        found += kids
        frontier += kids
    return found


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    return _parent(pid) is not None


def vm_hwm_bytes(pid: int) -> int:
    """Peak resident memory of a process (VmHWM), bytes."""
    with open(f"/proc/{pid}/status", "rb") as status:
        for line in status:
            if line.startswith(b"VmHWM:"):
                return int(line.split()[1]) * 1024
    raise AssertionError(f"no VmHWM for pid {pid}")


def start(
    servers: list[Server], data_dir: Path, workers: int, name: str, **settings: str
) -> Server:
    server = Server(data_dir, workers, data_dir.parent / f"{name}.log", **settings)
    servers.append(server)
    return server


def wait_done(client: httpx.Client, job_id: str) -> dict[str, Any]:
    """Poll a job like a client does, to a terminal state."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        response = client.get(f"/v1/jobs/{job_id}")
        assert response.status_code == 200, response.text
        job: dict[str, Any] = response.json()
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not end in {WAIT_S:g} s")


def submit(client: httpx.Client, body: bytes) -> dict[str, Any]:
    response = client.post("/v1/jobs", content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == 202, response.text
    job: dict[str, Any] = response.json()
    assert response.headers["Location"].endswith(f"/v1/jobs/{job['id']}")
    return job


class FreezableProxy:
    """A TCP proxy to ``upstream`` that can stop answering with its connections held open.

    This is a database that hangs without going away (a stalled server, a half-dead network
    path): the kernel still acknowledges the client's bytes, so neither TCP keepalives nor the
    server's ``statement_timeout`` can notice; only the client's own time-outs can.
    """

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.frozen = threading.Event()
        self._closed = threading.Event()
        self._sockets: list[socket.socket] = []
        threading.Thread(target=self._accept, name="proxy-accept", daemon=True).start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            try:
                server = socket.create_connection(self.upstream, timeout=5.0)
            except OSError:
                client.close()
                continue
            server.settimeout(None)
            self._sockets += [client, server]
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, source: socket.socket, target: socket.socket) -> None:
        while not self._closed.is_set():
            ready, _, _ = select.select([source], [], [], 0.05)
            if not ready or self.frozen.is_set():
                continue  # frozen: nothing is read, nothing forwarded, nothing closed
            try:
                data = source.recv(65536)
                if not data:
                    break
                target.sendall(data)
            except OSError:
                break
        with contextlib.suppress(OSError):
            target.shutdown(socket.SHUT_WR)

    def freeze(self) -> None:
        self.frozen.set()

    def thaw(self) -> None:
        self.frozen.clear()

    def close(self) -> None:
        self._closed.set()
        for sock in [self.listener, *self._sockets]:
            with contextlib.suppress(OSError):
                sock.close()


def slow_job() -> dict[str, Any]:
    """The flat-table job on a 32x denser path (641 frames) with 16 quadrature points a
    segment: the same seam, about 3 s of solving on a 2-core CI machine (1 s of it when the
    path was 8x denser with 8 points, too short for a test to catch it running), reporting
    progress all along (for cancel, kill -9 and the dashboard's progress bar)."""
    from schemas.job import parse_job

    doc = json.loads((EXAMPLES / "paper_flat_table.json").read_text())
    frames = doc["path"]["frames"]
    dense: list[dict[str, Any]] = []
    for a, b in itertools.pairwise(frames):
        for t in np.linspace(0.0, 1.0, 32, endpoint=False):
            p = (1 - t) * np.asarray(a["position"]) + t * np.asarray(b["position"])
            dense.append({"position": p.tolist(), "quat_wxyz": a["quat_wxyz"]})
    dense.append(frames[-1])
    doc["path"] = {"frames": dense, "samples_per_segment": 16}
    doc["name"] = "flat table, dense path"
    return parse_job(doc).model_dump(mode="json")


def sheet_stl(size_x: float, size_y: float) -> bytes:
    """A flat rectangular sheet centred on the origin (two triangles, no thickness) as ASCII
    STL: a part with no inside."""
    x, y = size_x / 2, size_y / 2
    triangles = (((-x, -y), (x, -y), (x, y)), ((-x, -y), (x, y), (-x, y)))
    facets = b"".join(
        b"facet normal 0 0 1\nouter loop\n"
        + b"".join(b"vertex %g %g 0\n" % v for v in tri)
        + b"endloop\nendfacet\n"
        for tri in triangles
    )
    return b"solid sheet\n" + facets + b"endsolid sheet\n"
