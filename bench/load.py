"""Load benchmark of the service at scale: procrastinate workers on PostgreSQL, two API processes.

On a fresh PostgreSQL database (``--pg``, created and dropped here; migrated by ``cellplace
migrate``) it starts ``cellplace serve --api-only --api-processes 2`` and then, for each count
in ``--workers`` (default 1 2 4), one after the other, ``cellplace worker --workers N``:

1. **throughput**: a warm-up round of the bench suite (``bench/jobs/*.json``; every worker
   process pays its first solve's cache loading there), then ``--rounds`` rounds submitted at
   once; jobs per second from the first submit to the last job's end, beside the ideal on
   this machine: one worker's rate times min(N, cores).
2. **database load** over the timed rounds: transactions (``pg_stat_database``: commits and
   rollbacks; every statement of a worker, the API and the queue runs in one) per job, and
   with the workers idle, transactions per second per idle worker process; the connections
   one worker process holds (``pg_stat_activity`` by ``application_name``).

Then, with ``--poll-workers`` workers solving a queue kept fed, ``--pollers`` dashboards each
``GET /v1/jobs/{id}`` every ``--think`` s for ``--seconds`` across the two API processes
(bench/service_latency.py's pollers: keep-alive sockets, first request not counted): p50, p99,
max, errors.

Last, pgbench's select-only and TPC-B-like runs on the same server measure what one
PostgreSQL here serves, for the "largest worker count" estimate of the README.

Writes the "load" section of ``bench/RESULTS.md`` (``--no-write`` to skip).

Usage: ``python3 bench/load.py [--workers 1 2 4] [--rounds 5] [--pollers 100]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import ROOT, job_names, write_section
from bench.service_latency import Feeder, Latency, free_port, poll, submit_suite, wait_all

#: Seconds a statistics read waits for every backend's counters (PGSTAT_IDLE_INTERVAL + 1).
SETTLE_S = 11.0
#: Seconds of the idle-load window (no job; heartbeats, polls, recovery sweeps).
IDLE_S = 30.0
PG_ADMIN = os.environ.get("CELLPLACE_BENCH_PG_URL", "postgresql+psycopg://root@127.0.0.1:5432/test")


# ------------------------------------------------------------------------------ processes


def cli(*args: str, env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", *args],
        cwd=ROOT,
        env=env,
        stdout=log.open("ab"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def stop(process: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


def wait_until(what: str, probe: Callable[[], bool], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if probe():
            return
        time.sleep(0.2)
    raise RuntimeError(f"timed out waiting for {what}")


class Database:
    """A fresh database on the PostgreSQL server of ``admin_url`` and its statistics."""

    def __init__(self, admin_url: str) -> None:
        self.admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
        self.name = f"cellplace_load_{uuid.uuid4().hex[:12]}"
        with self.admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE DATABASE "{self.name}"')
        self.url = make_url(admin_url).set(database=self.name).render_as_string(hide_password=False)
        self.engine = create_engine(self.url, isolation_level="AUTOCOMMIT")

    def scalar(self, query: str) -> float:
        with self.engine.connect() as connection:
            return float(connection.execute(text(query)).scalar_one())

    def transactions(self) -> float:
        """Commits + rollbacks of this database so far. A backend that goes idle flushes its
        counters within PGSTAT_IDLE_INTERVAL (10 s), so the read waits :data:`SETTLE_S`: the
        count then holds every transaction up to the call (one more: the flush asked of this
        bench's own backend)."""
        with self.engine.connect() as connection:
            connection.exec_driver_sql("SELECT pg_stat_force_next_flush()")
        time.sleep(SETTLE_S)
        with self.admin.connect() as connection:
            connection.exec_driver_sql("SELECT pg_stat_clear_snapshot()")
            row = connection.execute(
                text("SELECT xact_commit + xact_rollback FROM pg_stat_database WHERE datname = :d"),
                {"d": self.name},
            ).scalar_one()
        return float(row)

    def connections(self, application: str) -> int:
        """Connections to this database of the processes started with PGAPPNAME=application."""
        with self.engine.connect() as connection:
            return int(
                connection.execute(
                    text(
                        "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                        "AND application_name = :a"
                    ),
                    {"a": application},
                ).scalar_one()
            )

    def wait_ended(self, ids: list[str], timeout_s: float = 1800.0) -> int:
        """Wait until every job of ``ids`` ended, reading the jobs table (not the API: a
        client's polls are not a job's cost); the number of reads, one transaction each."""
        reads = 0
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.engine.connect() as connection:
                left = connection.execute(
                    text(
                        "SELECT count(*) FROM jobs WHERE id = ANY(:ids) "
                        "AND status NOT IN ('succeeded', 'failed', 'cancelled')"
                    ),
                    {"ids": ids},
                ).scalar_one()
            reads += 1
            if left == 0:
                return reads
            time.sleep(0.1)
        raise RuntimeError(f"{len(ids)} jobs did not end in {timeout_s:g} s")

    def not_succeeded(self, ids: list[str]) -> list[str]:
        with self.engine.connect() as connection:
            rows = connection.execute(
                text("SELECT id FROM jobs WHERE id = ANY(:ids) AND status <> 'succeeded'"),
                {"ids": ids},
            )
            return [r[0] for r in rows]

    def workers_registered(self) -> int:
        return int(self.scalar("SELECT count(*) FROM procrastinate_workers"))

    def drop(self) -> None:
        self.engine.dispose()
        with self.admin.connect() as connection:
            connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{self.name}" WITH (FORCE)')
        self.admin.dispose()


# ----------------------------------------------------------------------------------- runs


@dataclass
class Throughput:
    workers: int
    jobs: int
    seconds: float
    transactions_per_job: float
    idle_tps_per_worker: float
    connections_per_worker: float

    @property
    def jobs_per_s(self) -> float:
        return self.jobs / self.seconds


def run_workers(
    db: Database, client: httpx.Client, env: dict[str, str], count: int, rounds: int, logs: Path
) -> Throughput:
    """One worker count: warm-up round, the timed rounds, the idle load."""
    worker = cli(
        "worker",
        "--workers",
        str(count),
        env={**env, "PGAPPNAME": "cellplace-worker"},  # libpq names every connection
        log=logs / f"workers{count}.log",
    )
    try:
        wait_until(f"{count} workers", lambda: db.workers_registered() >= count)
        warm = wait_all(client, submit_suite(client, max(1, (count + 5) // 6)))
        assert all(s == "succeeded" for s in warm.values()), warm
        before = db.transactions()
        t0 = time.perf_counter()
        ids = submit_suite(client, rounds)
        probes = db.wait_ended(ids)
        seconds = time.perf_counter() - t0
        failed = db.not_succeeded(ids)
        assert not failed, failed
        connections = db.connections("cellplace-worker") / count
        # Two windows of IDLE_S with no job: the first still holds the jobs' late counters
        # (a backend may flush after more than its idle interval, and autovacuum comes after
        # the writes); the second is the idle load alone (heartbeats, polls, recovery sweeps).
        time.sleep(IDLE_S - SETTLE_S)
        settled = db.transactions()
        time.sleep(IDLE_S - SETTLE_S)
        idle = (db.transactions() - settled - 1.0) / IDLE_S
        # The jobs' count: less this bench's reads and the idle load of the first window.
        busy = settled - before - probes - 3.0 - idle * IDLE_S
    finally:
        stop(worker)
    # The API's transactions for a POST (the job stored, then deferred) are in the count: they
    # are part of what one job costs the database; a client's status polls are not.
    return Throughput(count, len(ids), seconds, busy / len(ids), idle / count, connections)


def run_pollers(
    db: Database, url: str, port: int, env: dict[str, str], args: argparse.Namespace, logs: Path
) -> tuple[Latency, float]:
    """Pollers across the two API processes while ``--poll-workers`` workers solve."""
    worker = cli(
        "worker", "--workers", str(args.poll_workers), env=env, log=logs / "poll-workers.log"
    )
    try:
        wait_until("workers", lambda: db.workers_registered() >= args.poll_workers)
        with httpx.Client(base_url=url, timeout=30.0) as client:
            ids = submit_suite(client, 1)
            wait_all(client, ids)
            paths = [f"/v1/jobs/{i}" for i in ids]
            with Feeder(url, low=4 * args.poll_workers) as feeder:
                done_before = feeder.finished(client)
                busy = asyncio.run(poll(port, paths, args.pollers, args.think, args.seconds))
                done_after = feeder.finished(client)
        return busy, 60.0 * (done_after - done_before) / busy.seconds
    finally:
        stop(worker)


def pgbench(admin_url: str, seconds: int) -> dict[str, float]:
    """Transactions per second of pgbench on this server: select-only and TPC-B-like, 8
    clients, in a scratch database."""
    url = make_url(admin_url)
    name = f"cellplace_pgbench_{uuid.uuid4().hex[:8]}"
    base = [
        "-h",
        url.host or "127.0.0.1",
        "-p",
        str(url.port or 5432),
        "-U",
        url.username or "root",
    ]
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
    out: dict[str, float] = {}
    try:
        subprocess.run(
            ["pgbench", *base, "-i", "-q", "-s", "10", name], check=True, capture_output=True
        )
        for label, flags in (("select", ["-S"]), ("tpcb", [])):
            done = subprocess.run(
                ["pgbench", *base, *flags, "-c", "8", "-j", "2", "-T", str(seconds), name],
                check=True,
                capture_output=True,
                text=True,
            )
            match = re.search(r"tps = ([0-9.]+)", done.stdout)
            out[label] = float(match.group(1)) if match else float("nan")
    finally:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()
    return out


def median_run(runs: list[Throughput]) -> Throughput:
    """The median of each figure over the repeats of one worker count."""
    return Throughput(
        runs[0].workers,
        runs[0].jobs,
        statistics.median(r.seconds for r in runs),
        statistics.median(r.transactions_per_job for r in runs),
        statistics.median(r.idle_tps_per_worker for r in runs),
        statistics.median(r.connections_per_worker for r in runs),
    )


# ----------------------------------------------------------------------------------- main


def report(
    runs: list[Throughput],
    busy: Latency,
    busy_jpm: float,
    bench: dict[str, float],
    api_connections: int,
    args: argparse.Namespace,
) -> str:
    cores = os.cpu_count() or 1
    one = runs[0].jobs_per_s / runs[0].workers
    lines = [
        "## Service at scale: procrastinate workers on PostgreSQL (bench/load.py)",
        "",
        f"Measured {dt.date.today().isoformat()} on this machine ({cores} cores, PostgreSQL on "
        "the same machine), `python3 bench/load.py "
        f"--workers {' '.join(str(r.workers) for r in runs)} --rounds {args.rounds} "
        f"--repeats {args.repeats} --pollers {args.pollers}` (medians of the repeats, run in "
        "ABBA order). Two API processes (`cellplace serve --api-only "
        "--api-processes 2`) and `cellplace worker --workers N` on a fresh database; each round "
        f"is the {len(job_names())} bench jobs, after a warm-up round.",
        "",
        "| workers | jobs | jobs/s | ideal jobs/s (one worker x min(N, cores)) | of ideal | "
        "DB transactions / job | idle DB tx/s per worker | DB connections per worker process "
        "(its supervisor's share included) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        ideal = one * min(r.workers, cores)
        lines.append(
            f"| {r.workers} | {r.jobs} | {r.jobs_per_s:.2f} | {ideal:.2f} | "
            f"{r.jobs_per_s / ideal:.0%} | {r.transactions_per_job:.0f} | "
            f"{r.idle_tps_per_worker:.2f} | {r.connections_per_worker:.1f} |"
        )
    lines += [
        "",
        f"Status polls while {args.poll_workers} workers solve: {args.pollers} pollers, each "
        f"every {args.think:g} s for {args.seconds:g} s across the two API processes: "
        f"p50 {busy.pct(50) * 1e3:.1f} ms, p99 {busy.pct(99) * 1e3:.1f} ms, max "
        f"{busy.worst * 1e3:.1f} ms, {busy.rate:.0f} requests/s, {busy.errors} errors; "
        f"{busy_jpm:.1f} jobs/min solved meanwhile. The two API processes then held "
        f"{api_connections} database connections.",
        "",
        f"pgbench on the same server (8 clients, scale 10): select-only {bench['select']:.0f} tps, "
        f"TPC-B-like {bench['tpcb']:.0f} tps.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pg", default=PG_ADMIN, help="admin URL of the PostgreSQL server")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--rounds", type=int, default=5, help="timed rounds of the bench suite")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each worker count")
    ap.add_argument("--pollers", type=int, default=100)
    ap.add_argument("--think", type=float, default=0.5, help="seconds between one poller's GETs")
    ap.add_argument("--seconds", type=float, default=30.0, help="polling time")
    ap.add_argument("--poll-workers", type=int, default=2, help="workers solving while polled")
    ap.add_argument("--pgbench-seconds", type=int, default=10)
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)

    db = Database(args.pg)
    logs = Path(tempfile.mkdtemp(prefix="cellplace-load-"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("CELLPLACE_")}
    env.update(
        CELLPLACE_DATABASE_URL=db.url,
        CELLPLACE_QUEUE="procrastinate",
        CELLPLACE_LOG_LEVEL="warning",
        CELLPLACE_DATA_DIR=str(logs),
    )
    api: subprocess.Popen[bytes] | None = None
    try:
        migrated = subprocess.run(
            [sys.executable, "-m", "service.cli", "migrate"], cwd=ROOT, env=env, capture_output=True
        )
        assert migrated.returncode == 0, migrated.stderr
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        api = cli(
            "serve",
            "--api-only",
            "--api-processes",
            "2",
            "--port",
            str(port),
            env={**env, "PGAPPNAME": "cellplace-api"},
            log=logs / "api.log",
        )

        def ready() -> bool:
            with contextlib.suppress(httpx.HTTPError):
                return httpx.get(url + "/readyz", timeout=2.0).status_code == 200
            return False

        wait_until("the API", ready)
        runs: dict[int, list[Throughput]] = {count: [] for count in args.workers}
        # ABBA order (1 2 4 4 2 1 ...): a drift of the shared machine falls on every count alike.
        order = [
            *args.workers,
            *[
                c
                for k in range(1, args.repeats)
                for c in (args.workers[::-1] if k % 2 else args.workers)
            ],
        ]
        with httpx.Client(base_url=url, timeout=30.0) as client:
            for count in order:
                run = run_workers(db, client, env, count, args.rounds, logs)
                print(
                    f"{count} workers: {run.jobs} jobs in {run.seconds:.1f} s = {run.jobs_per_s:.2f} "
                    f"jobs/s; {run.transactions_per_job:.0f} DB tx/job; idle "
                    f"{run.idle_tps_per_worker:.2f} tx/s per worker; "
                    f"{run.connections_per_worker:.1f} connections per worker",
                    flush=True,
                )
                runs[count].append(run)
        busy, busy_jpm = run_pollers(db, url, port, env, args, logs)
        api_connections = db.connections("cellplace-api")
        print(
            f"polls: p50 {busy.pct(50) * 1e3:.1f} ms p99 {busy.pct(99) * 1e3:.1f} ms max "
            f"{busy.worst * 1e3:.1f} ms, {busy.errors} errors, {busy_jpm:.1f} jobs/min",
            flush=True,
        )
    finally:
        if api is not None:
            stop(api)
        db.drop()
    bench = pgbench(args.pg, args.pgbench_seconds)
    print(f"pgbench: {bench}", flush=True)
    text_ = report(
        [median_run(r) for r in runs.values()], busy, busy_jpm, bench, api_connections, args
    )
    print(text_)
    print(f"(logs in {logs}; median job time per run: see the worker logs)")
    if not args.no_write:
        write_section("load", text_, after="service")


if __name__ == "__main__":
    main()
