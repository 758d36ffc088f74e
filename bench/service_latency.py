"""Service benchmark: what a status GET costs the API, and dashboards at scale while jobs solve.

For each count in ``--api-processes`` (default 1 and 2), one after the other, starts ``cellplace
serve`` as a real process (fresh SQLite data directory, that many API processes, ``--workers``
local workers; by default what ``serve`` itself would start on this machine, cores - 1), then:

1. **cost**: ``--cost-requests`` status GETs one after another on one keep-alive connection,
   no job running; the API processes' CPU time (user + system, from /proc) per GET is the
   server-side cost of a status poll, and the client's latency its floor.
2. **throughput**: the bench suite (``bench/jobs/*.json``) submitted ``--rounds`` times, alone;
   jobs per minute.
3. **idle**: ``--pollers`` dashboards each ``GET /v1/jobs/{id}`` every ``--think`` seconds for
   ``--idle-seconds``, no job running.
4. **busy**: the same pollers for ``--seconds`` while the workers solve the bench suite,
   resubmitted so that the queue never runs dry (jobs per minute while polled).

The pollers are one asyncio process on the same machine, written against the socket (HTTP/1.1
keep-alive, a request line and a Content-Length read): a general HTTP client costs about 1 ms
of CPU a request, which at 400 requests a second would take a core from the service it
measures. Each poller keeps one connection and a fixed schedule (poller k starts k / pollers of
a period late, as independent dashboards would, and asks again ``--think`` s after its last
request was sent, at once if that is past); its first request (connect) is not counted. Latency
is client-side, send to last byte; an error is a connection failure or any status but 200.
Target (issue 10): p99 under 100 ms and zero errors for 200 pollers every 0.5 s while the
workers solve.

Writes the "service" section of ``bench/RESULTS.md`` (``--no-write`` to skip).

Usage: ``python3 bench/service_latency.py [--pollers 200] [--api-processes 1 2] [--seconds 30]``
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import gc
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import JOBS_DIR, ROOT, job_names, write_section

TERMINAL = {"succeeded", "failed", "cancelled"}
_CONTENT_LENGTH = re.compile(rb"content-length:\s*(\d+)", re.IGNORECASE)
_CLOCK_TICK = os.sysconf("SC_CLK_TCK")


@dataclass
class Latency:
    """Latencies (seconds) of one polling phase."""

    samples: list[float] = field(default_factory=list)
    errors: int = 0
    seconds: float = 0.0

    def pct(self, p: float) -> float:
        s = sorted(self.samples)
        if not s:
            return float("nan")
        return s[min(len(s) - 1, round(p / 100.0 * (len(s) - 1)))]

    @property
    def rate(self) -> float:
        return len(self.samples) / self.seconds if self.seconds > 0 else 0.0

    @property
    def worst(self) -> float:
        return max(self.samples) if self.samples else float("nan")


# --------------------------------------------------------------------------------- server


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(
    data_dir: Path, port: int, workers: int, api_processes: int
) -> subprocess.Popen[bytes]:
    env = dict(os.environ, CELLPLACE_DATA_DIR=str(data_dir), CELLPLACE_LOG_LEVEL="warning")
    env.pop("CELLPLACE_API_KEYS", None)
    command = [sys.executable, "-m", "service.cli", "serve", "--port", str(port)]
    command += ["--workers", str(workers), "--api-processes", str(api_processes)]
    proc = subprocess.Popen(
        command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"cellplace serve exited with {proc.returncode}")
        try:
            if httpx.get(url + "/readyz", timeout=2.0).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.terminate()
    raise RuntimeError("cellplace serve did not become ready in 120 s")


def api_pids(serve_pid: int) -> list[int]:
    """The API processes of a ``cellplace serve`` (its children running service.api.server)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                parent = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                command = f.read()
        except (OSError, IndexError, ValueError):
            continue
        if parent == serve_pid and b"service.api.server" in command:
            pids.append(int(entry))
    return pids


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICK


# --------------------------------------------------------------------------------- client


class Connection:
    """One keep-alive HTTP/1.1 connection that sends GETs and reads whole responses."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer

    @classmethod
    async def open(cls, port: int) -> Connection:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        return cls(reader, writer)

    async def get(self, path: str) -> int:
        """GET ``path``; the status code (the body is read and dropped)."""
        self.writer.write(f"GET {path} HTTP/1.1\r\nHost: bench\r\n\r\n".encode())
        head = await self.reader.readuntil(b"\r\n\r\n")
        match = _CONTENT_LENGTH.search(head)
        if match is None:
            raise ConnectionError("response without Content-Length")
        await self.reader.readexactly(int(match.group(1)))
        return int(head.split(b" ", 2)[1])

    def close(self) -> None:
        self.writer.close()


async def sequential_cost(port: int, path: str, requests: int, pids: list[int]) -> Latency:
    """``requests`` GETs one after another; latencies, and the API CPU they cost (seconds in
    ``Latency.seconds``)."""
    connection = await Connection.open(port)
    try:
        for _ in range(200):  # warm: the route, the store's pool, the caches
            await connection.get(path)
        before = sum(cpu_seconds(pid) for pid in pids)
        out = Latency()
        for _ in range(requests):
            t = time.perf_counter()
            status = await connection.get(path)
            if status == 200:
                out.samples.append(time.perf_counter() - t)
            else:
                out.errors += 1
        out.seconds = sum(cpu_seconds(pid) for pid in pids) - before
        return out
    finally:
        connection.close()


async def poll(port: int, paths: list[str], pollers: int, think: float, seconds: float) -> Latency:
    """``pollers`` dashboards, each polling every ``think`` s, for ``seconds``."""
    out = Latency()
    stop_at = time.perf_counter() + seconds

    async def dashboard(k: int) -> None:
        await asyncio.sleep(think * k / pollers)
        try:
            connection = await Connection.open(port)
        except OSError:
            out.errors += 1
            return
        first = True
        i = k
        try:
            while time.perf_counter() < stop_at:
                sent = time.perf_counter()
                try:
                    status = await connection.get(paths[i % len(paths)])
                except (OSError, asyncio.IncompleteReadError, ConnectionError):
                    out.errors += 1
                    connection.close()
                    connection = await Connection.open(port)
                    status = 0
                if status == 200 and not first:
                    out.samples.append(time.perf_counter() - sent)
                elif status != 200:
                    out.errors += 1
                first = False
                i += pollers
                await asyncio.sleep(max(0.0, sent + think - time.perf_counter()))
        finally:
            connection.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(dashboard(k) for k in range(pollers)))
    out.seconds = time.perf_counter() - t0
    return out


# ----------------------------------------------------------------------------------- jobs


def submit_suite(client: httpx.Client, rounds: int) -> list[str]:
    ids = []
    for r in range(rounds):
        for name in job_names():
            body = (JOBS_DIR / f"{name}.json").read_bytes()
            resp = client.post(
                "/v1/jobs",
                content=body,
                headers={
                    "Content-Type": "application/json",
                    "Idempotency-Key": f"bench-{name}-{r}-{time.time_ns()}",
                },
            )
            resp.raise_for_status()
            ids.append(resp.json()["id"])
    return ids


def wait_all(client: httpx.Client, ids: list[str], timeout: float = 1800.0) -> dict[str, str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = {i: client.get(f"/v1/jobs/{i}").json()["status"] for i in ids}
        if all(s in TERMINAL for s in st.values()):
            return st
        time.sleep(0.5)
    raise RuntimeError("jobs did not finish in time")


class Feeder:
    """Keeps the queue fed with the bench suite while the pollers run: submits a round
    whenever fewer than ``low`` jobs are queued; counts the jobs that finished meanwhile."""

    def __init__(self, url: str, low: int) -> None:
        self.url = url
        self.low = low
        self.ids: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _queued(self, client: httpx.Client) -> int:
        page = client.get("/v1/jobs", params={"status": "queued", "limit": 200}).json()
        return len(page["items"])

    def _run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=30.0) as client:
            while not self._stop.is_set():
                if self._queued(client) < self.low:
                    self.ids += submit_suite(client, 1)
                self._stop.wait(0.5)

    def __enter__(self) -> Feeder:
        with httpx.Client(base_url=self.url, timeout=30.0) as client:
            self.ids += submit_suite(client, 2)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def finished(self, client: httpx.Client) -> int:
        return sum(client.get(f"/v1/jobs/{i}").json()["status"] in TERMINAL for i in self.ids)


# ----------------------------------------------------------------------------------- main


@dataclass
class Run:
    """What one configuration (a number of API processes) measured."""

    api_processes: int
    jobs: int
    jobs_per_minute: float
    cost: Latency
    cpu_ms: float
    idle: Latency
    busy: Latency
    busy_jobs_per_minute: float


def measure(args: argparse.Namespace, api_processes: int) -> Run:
    """Start a server with ``api_processes`` API processes and run the four phases on it."""
    with tempfile.TemporaryDirectory(prefix="cellplace-bench-") as tmp:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        server = start_server(Path(tmp), port, args.workers, api_processes)
        try:
            pids = api_pids(server.pid)
            with httpx.Client(base_url=url, timeout=30.0) as client:
                print(f"server up: {len(pids)} API processes, {args.workers} workers", flush=True)
                t0 = time.perf_counter()
                ids = submit_suite(client, args.rounds)
                st = wait_all(client, ids)
                wall = time.perf_counter() - t0
                ok = sum(s == "succeeded" for s in st.values())
                print(f"throughput: {len(ids)} jobs ({ok} succeeded) in {wall:.1f} s", flush=True)
                paths = [f"/v1/jobs/{i}" for i in ids]
                cost = asyncio.run(sequential_cost(port, paths[0], args.cost_requests, pids))
                cpu_ms = 1e3 * cost.seconds / max(1, len(cost.samples))
                print(f"cost: {cpu_ms:.2f} ms API CPU per GET", flush=True)
                idle = asyncio.run(poll(port, paths, args.pollers, args.think, args.idle_seconds))
                print(f"idle: p99 {idle.pct(99) * 1e3:.1f} ms", flush=True)
                with Feeder(url, low=4 * args.workers) as feeder:
                    done_before = feeder.finished(client)
                    busy = asyncio.run(poll(port, paths, args.pollers, args.think, args.seconds))
                    done_after = feeder.finished(client)
                busy_jpm = 60.0 * (done_after - done_before) / busy.seconds
                print(
                    f"busy: p50 {busy.pct(50) * 1e3:.1f} ms, p99 {busy.pct(99) * 1e3:.1f} ms, "
                    f"max {busy.worst * 1e3:.1f} ms, {busy.rate:.0f} req/s, {busy.errors} "
                    f"errors; {busy_jpm:.1f} jobs/min while polled",
                    flush=True,
                )
        finally:
            server.terminate()
            try:
                server.wait(timeout=60)
            except subprocess.TimeoutExpired:
                server.kill()
    return Run(api_processes, len(ids), 60.0 * len(ids) / wall, cost, cpu_ms, idle, busy, busy_jpm)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pollers", type=int, default=200)
    ap.add_argument("--think", type=float, default=0.5, help="seconds between a dashboard's polls")
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the busy phase")
    ap.add_argument("--idle-seconds", type=float, default=10.0)
    ap.add_argument(
        "--api-processes",
        type=int,
        nargs="+",
        default=[1, 2],
        help="API process counts to measure, one server each (default: 1 2)",
    )
    ap.add_argument(
        "--workers", type=int, default=max(1, (os.cpu_count() or 2) - 1), help="default: cores - 1"
    )
    ap.add_argument("--rounds", type=int, default=2, help="suite submissions, throughput phase")
    ap.add_argument("--cost-requests", type=int, default=3000)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    # The client is the instrument: bench.common imports the engine (~100 000 objects), and a
    # full collection of that heap in the client (about 50 ms) would read as server latency.
    gc.collect()
    gc.freeze()
    runs = [measure(args, n) for n in args.api_processes]

    if args.no_write:
        return
    now = dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    cmd = "python3 bench/service_latency.py " + " ".join(sys.argv[1:] if argv is None else argv)

    def ms(x: float) -> str:
        return f"{x * 1e3:.1f}"

    offered = args.pollers / args.think
    cost_rows = "\n".join(
        f"| {r.api_processes} | {len(r.cost.samples)} | {r.cpu_ms:.2f} | {ms(r.cost.pct(50))} | "
        f"{ms(r.cost.pct(99))} |"
        for r in runs
    )
    poll_rows = []
    for r in runs:
        for name, lat, jpm in (
            (f"idle, {args.idle_seconds:g} s", r.idle, "-"),
            (f"busy, {args.seconds:g} s, suite solving", r.busy, f"{r.busy_jobs_per_minute:.1f}"),
        ):
            poll_rows.append(
                f"| {r.api_processes} | {name} | {offered:.0f} | {lat.rate:.0f} | "
                f"{ms(lat.pct(50))} | {ms(lat.pct(99))} | {ms(lat.worst)} | {lat.errors} | {jpm} |"
            )
    suite = ", ".join(f"{r.jobs_per_minute:.1f} ({r.api_processes} API)" for r in runs)
    poll_table = "\n".join(poll_rows)
    text = f"""## Service: status polls at scale, and throughput

- Date: {now}; commit {head}; command `{cmd.strip()}`
- `cellplace serve` on SQLite with {args.workers} worker process(es) on this
  {os.cpu_count()}-core machine (shared with other work), one server per API-process count,
  one after the other in this run; the client is one asyncio process on the same machine (raw
  HTTP/1.1 keep-alive). Latency is client-side, send to last byte.
- **Cost of a status GET** (`GET /v1/jobs/{{id}}` on one connection, one request after the
  other, no job running): API CPU per request (user + system of all API processes, /proc).

| API processes | requests | API CPU ms / GET | p50 ms | p99 ms |
|---|---|---|---|---|
{cost_rows}

- **Dashboards**: {args.pollers} pollers, each `GET /v1/jobs/{{id}}` every {args.think:g} s; busy:
  the bench suite resubmitted so the workers never idle. The suite alone ran at {suite} jobs/min.

| API processes | phase | offered req/s | served req/s | p50 ms | p99 ms | max ms | errors | jobs/min |
|---|---|---|---|---|---|---|---|---|
{poll_table}

Target (issue 10): p99 under 100 ms and zero errors for {args.pollers} pollers every
{args.think:g} s while the workers solve.
"""
    write_section("service", text)
    print("wrote the service section of bench/RESULTS.md")


if __name__ == "__main__":
    main()
