"""Service benchmark: status-polling latency under load, and jobs per minute.

Starts ``cellplace serve`` as a real process (fresh SQLite data directory, ``--workers`` local
worker processes, by default 2 = both cores of this machine), then:

1. **throughput**: submits the bench suite (``bench/jobs/*.json``) ``--rounds`` times over HTTP
   and waits until every job has ended; jobs per minute = jobs / wall time.
2. **idle latency**: after ``--warmup-seconds`` of uncounted polling (the server's thread pool
   and store connections fill up, as in a service that has been running), ``--pollers``
   concurrent clients poll ``GET /v1/jobs/{id}`` with no job running (the service's own floor
   on this machine).
3. **busy latency**: the suite is submitted again and the same pollers poll while the workers
   solve (both cores busy); sampling stops when the last job ends. Jobs per minute are also
   reported for this run (the pollers share the machine with the solvers).

Each poller is an asyncio task on one ``httpx.AsyncClient`` connection pool: request, wait
``--think`` seconds, repeat, over the submitted job ids in turn; poller k starts k/pollers of a
period late, as independent dashboards would; its first request (opening the connection) is
not counted. Latency is client-side (send to
last byte), so it includes the client's own scheduling on the same 2 cores. Target (issue 3):
p99 under 50 ms for ``GET /v1/jobs/{id}`` with 50 pollers while both cores solve.

Writes the "service" section of ``bench/RESULTS.md`` (``--no-write`` to skip).

Usage: ``python3 bench/service_latency.py [--pollers 50] [--workers 2] [--rounds 2]``
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import gc
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import JOBS_DIR, ROOT, job_names, write_section

TERMINAL = {"succeeded", "failed", "cancelled"}


@dataclass
class Latency:
    """Latencies (seconds) of one polling phase."""

    samples: list[float]
    errors: int
    seconds: float

    def pct(self, p: float) -> float:
        s = sorted(self.samples)
        if not s:
            return float("nan")
        return s[min(len(s) - 1, round(p / 100.0 * (len(s) - 1)))]

    @property
    def rate(self) -> float:
        return len(self.samples) / self.seconds if self.seconds > 0 else 0.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(data_dir: Path, port: int, workers: int) -> subprocess.Popen[bytes]:
    env = dict(os.environ, CELLPLACE_DATA_DIR=str(data_dir))
    env.pop("CELLPLACE_API_KEYS", None)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--port",
            str(port),
            "--workers",
            str(workers),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"cellplace serve exited with {proc.returncode}")
        try:
            if httpx.get(url + "/readyz", timeout=1.0).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.terminate()
    raise RuntimeError("cellplace serve did not become ready in 60 s")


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


def statuses(client: httpx.Client, ids: list[str]) -> dict[str, str]:
    return {i: client.get(f"/v1/jobs/{i}").json()["status"] for i in ids}


def wait_all(client: httpx.Client, ids: list[str], timeout: float = 1800.0) -> dict[str, str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = statuses(client, ids)
        if all(s in TERMINAL for s in st.values()):
            return st
        time.sleep(0.5)
    raise RuntimeError("jobs did not finish in time")


async def poll(
    url: str, ids: list[str], pollers: int, think: float, until: asyncio.Future[float] | float
) -> Latency:
    """``pollers`` tasks polling until ``until`` (a future that completes, or seconds)."""
    samples: list[float] = []
    errors = 0
    stop = asyncio.Event()
    limits = httpx.Limits(max_connections=pollers, max_keepalive_connections=pollers)
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=30.0) as client:

        async def one(k: int) -> None:
            nonlocal errors
            i = k
            # Dashboards are not synchronised: poller k starts k / pollers of a period late.
            await asyncio.sleep(think * k / pollers)
            first = True
            while not stop.is_set():
                job = ids[i % len(ids)]
                i += pollers
                t = time.perf_counter()
                try:
                    resp = await client.get(f"/v1/jobs/{job}")
                    ok = resp.status_code == 200
                except httpx.HTTPError:
                    ok = False
                if not ok:
                    errors += 1
                elif not first:
                    samples.append(time.perf_counter() - t)
                # A dashboard keeps its connection: the first request (TCP connect, a new
                # server thread) is not a poll's latency.
                first = False
                await asyncio.sleep(think)

        t0 = time.perf_counter()
        tasks = [asyncio.create_task(one(k)) for k in range(pollers)]
        if isinstance(until, float):
            await asyncio.sleep(until)
        else:
            await until
        stop.set()
        await asyncio.gather(*tasks)
        return Latency(samples, errors, time.perf_counter() - t0)


async def busy_phase(
    url: str, client: httpx.Client, rounds: int, pollers: int, think: float
) -> tuple[Latency, float, int]:
    loop = asyncio.get_running_loop()
    t0 = time.perf_counter()
    ids = submit_suite(client, rounds)

    def wait() -> float:
        wait_all(client, ids)
        return time.perf_counter() - t0

    done = loop.run_in_executor(None, wait)
    # Poll only while every worker has a job: the target is latency while the cores solve.
    lat = await poll(url, ids, pollers, think, done)
    return lat, await done, len(ids)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pollers", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="bench-suite submissions per phase")
    ap.add_argument(
        "--think",
        type=float,
        default=0.5,
        help="seconds a poller waits between requests (a dashboard polling twice a second)",
    )
    ap.add_argument("--idle-seconds", type=float, default=10.0)
    ap.add_argument(
        "--warmup-seconds",
        type=float,
        default=3.0,
        help="polling before the idle phase, not counted (pools fill up)",
    )
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    # The client is the instrument: bench.common imports the engine (~100 000 objects), and a
    # full collection of that heap in the client (about 50 ms) would read as server latency.
    gc.collect()
    gc.freeze()

    with tempfile.TemporaryDirectory(prefix="cellplace-bench-") as tmp:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        server = start_server(Path(tmp), port, args.workers)
        try:
            with httpx.Client(base_url=url, timeout=30.0) as client:
                print(f"server up at {url} with {args.workers} workers", flush=True)
                t0 = time.perf_counter()
                ids = submit_suite(client, args.rounds)
                st = wait_all(client, ids)
                wall = time.perf_counter() - t0
                ok = sum(s == "succeeded" for s in st.values())
                jpm = 60.0 * len(ids) / wall
                print(
                    f"throughput: {len(ids)} jobs ({ok} succeeded) in {wall:.1f} s = "
                    f"{jpm:.1f} jobs/min",
                    flush=True,
                )
                # A running service has its thread pool and store connections open already.
                asyncio.run(poll(url, ids, args.pollers, args.think, args.warmup_seconds))
                idle = asyncio.run(poll(url, ids, args.pollers, args.think, args.idle_seconds))
                print(
                    f"idle: p50 {idle.pct(50) * 1e3:.1f} ms, p99 {idle.pct(99) * 1e3:.1f} ms, "
                    f"{idle.rate:.0f} req/s",
                    flush=True,
                )
                busy, busy_wall, n_busy = asyncio.run(
                    busy_phase(url, client, args.rounds, args.pollers, args.think)
                )
                busy_jpm = 60.0 * n_busy / busy_wall
                print(
                    f"busy: p50 {busy.pct(50) * 1e3:.1f} ms, p99 {busy.pct(99) * 1e3:.1f} ms, "
                    f"max {max(busy.samples) * 1e3:.1f} ms, {busy.rate:.0f} req/s, "
                    f"{busy.errors} errors; {busy_jpm:.1f} jobs/min while polled",
                    flush=True,
                )
        finally:
            server.terminate()
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()

    if args.no_write:
        return
    now = dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    cmd = "python3 bench/service_latency.py " + " ".join(sys.argv[1:] if argv is None else argv)

    def ms(x: float) -> str:
        return f"{x * 1e3:.1f}"

    text = f"""## Service: polling latency and throughput

- Date: {now}; commit {head}; command `{cmd.strip()}`
- `cellplace serve` on SQLite with {args.workers} worker processes on this 2-core machine; {args.pollers}
  pollers (asyncio, one process on the same machine) each `GET /v1/jobs/{{id}}`, then wait
  {args.think:g} s. Latency is measured by the client (send to last byte).

| phase | requests | req/s | p50 ms | p99 ms | max ms | errors | jobs/min |
|---|---|---|---|---|---|---|---|
| suite alone ({len(ids)} jobs) | - | - | - | - | - | - | {jpm:.1f} |
| idle (no job running) | {len(idle.samples)} | {idle.rate:.0f} | {ms(idle.pct(50))} | {ms(idle.pct(99))} | {ms(max(idle.samples))} | {idle.errors} | - |
| busy ({n_busy} jobs solving) | {len(busy.samples)} | {busy.rate:.0f} | {ms(busy.pct(50))} | {ms(busy.pct(99))} | {ms(max(busy.samples))} | {busy.errors} | {busy_jpm:.1f} |

Target: p99 under 50 ms for `GET /v1/jobs/{{id}}` while both cores solve.
"""
    write_section("service", text)
    print("wrote the service section of bench/RESULTS.md")


if __name__ == "__main__":
    main()
