"""Prometheus metrics of one API instance, in a registry of its own (no process-global state).

* ``cellplace_jobs{status}``: jobs in the store per status, all tenants, read from
  :meth:`Store.count_by_status` when Prometheus scrapes (not counted in process, so it is right
  after a restart and with several API processes).
* ``cellplace_queue_depth``: queued jobs, from the same read.
* ``cellplace_store_up``: 1 when that read worked, 0 when the store did not answer.
* ``cellplace_job_solve_seconds{outcome}``: time from a worker's claim to the end of a job
  (``finished_at - started_at``), by final status. The workers are other processes, so the API
  observes a job when it sees it end: it watches every job it accepted (and every unfinished job
  it was asked about) and at each scrape asks the store about the watched ones; a job that is
  seen finished, by a scrape or by a client's poll, is observed once and forgotten. The watch
  list holds unfinished jobs only, at most :data:`MAX_WATCHED`.
* ``cellplace_http_request_duration_seconds{method, route, status}``: latency of every request
  by route template (``/v1/jobs/{job_id}``, never the concrete path, so the label set stays
  small; ``<unmatched>`` for requests no route took).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from datetime import UTC, datetime

from prometheus_client import CollectorRegistry, Histogram
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy.exc import SQLAlchemyError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.store.records import JobRecord, JobStatus
from service.store.store import Store

#: Most unfinished jobs watched for the solve-time histogram (the oldest are dropped beyond).
MAX_WATCHED = 10_000

#: Seconds; from a sub-second paper example to the one-hour cap of ``options.time_limit_s``.
SOLVE_BUCKETS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0)
#: Seconds; the polling target is p99 < 50 ms, so resolve well below it.
HTTP_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)

_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})


def _aware(dt: datetime) -> datetime:
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=UTC)


class _StoreCollector(Collector):
    """Job counts by status and the queue depth, read from the store at scrape time."""

    def __init__(self, count_by_status: Callable[[], dict[JobStatus, int]]) -> None:
        self._count = count_by_status

    def collect(self) -> Iterator[Metric]:
        up = GaugeMetricFamily("cellplace_store_up", "1 if the job store answered this scrape.")
        try:
            counts = self._count()
        except (SQLAlchemyError, OSError):  # a scrape must not fail because the database is down
            up.add_metric([], 0.0)
            yield up
            return
        up.add_metric([], 1.0)
        yield up
        jobs = GaugeMetricFamily(
            "cellplace_jobs", "Jobs in the store by status, all tenants.", labels=["status"]
        )
        for status in JobStatus:
            jobs.add_metric([status.value], float(counts.get(status, 0)))
        yield jobs
        depth = GaugeMetricFamily("cellplace_queue_depth", "Jobs waiting for a worker.")
        depth.add_metric([], float(counts.get(JobStatus.QUEUED, 0)))
        yield depth


class ServiceMetrics:
    """The metrics of one app (see the module docstring)."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self.registry = CollectorRegistry(auto_describe=True)
        self.registry.register(_StoreCollector(store.count_by_status))
        self.http_latency = Histogram(
            "cellplace_http_request_duration_seconds",
            "Latency of HTTP requests by method, route template and status code.",
            labelnames=("method", "route", "status"),
            buckets=HTTP_BUCKETS,
            registry=self.registry,
        )
        self.solve_time = Histogram(
            "cellplace_job_solve_seconds",
            "Time from a worker's claim of a job to its end (finished_at - started_at), by outcome.",
            labelnames=("outcome",),
            buckets=SOLVE_BUCKETS,
            registry=self.registry,
        )
        self._watched: OrderedDict[tuple[str, str], None] = OrderedDict()
        self._lock = threading.Lock()

    # -- solve time ---------------------------------------------------------------------------
    def watch(self, job: JobRecord) -> None:
        """Note a job the API has seen; observed once if it is (or later is seen) finished."""
        key = (job.tenant, job.id)
        if job.status.terminal:
            with self._lock:
                watched = key in self._watched
                self._watched.pop(key, None)
            if watched:
                self._observe(job)
            return
        with self._lock:
            self._watched[key] = None
            self._watched.move_to_end(key)
            while len(self._watched) > MAX_WATCHED:
                self._watched.popitem(last=False)

    def forget(self, tenant: str, job_id: str) -> None:
        """Stop watching a deleted job."""
        with self._lock:
            self._watched.pop((tenant, job_id), None)

    def _observe(self, job: JobRecord) -> None:
        if job.started_at is None or job.finished_at is None:
            return  # cancelled before any worker took it: it never ran
        seconds = (_aware(job.finished_at) - _aware(job.started_at)).total_seconds()
        self.solve_time.labels(job.status.value).observe(max(0.0, seconds))

    def refresh_solve_times(self) -> None:
        """Ask the store about every watched job; observe those that ended."""
        with self._lock:
            keys = list(self._watched)
        for tenant, job_id in keys:
            try:
                job = self.store.get_job(tenant, job_id, with_spec=False)
            except (SQLAlchemyError, OSError):
                return  # the store is down; cellplace_store_up says so, try at the next scrape
            if job is None:
                self.forget(tenant, job_id)
            elif job.status.terminal:
                self.watch(job)

    # -- exposition ---------------------------------------------------------------------------
    def exposition(self) -> bytes:
        """The Prometheus text format of every metric, after refreshing the solve times."""
        from prometheus_client import generate_latest

        self.refresh_solve_times()
        return generate_latest(self.registry)


class HTTPMetricsMiddleware:
    """Pure ASGI middleware observing each request's latency by route template."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def observed_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, observed_send)
        finally:
            route = getattr(scope.get("route"), "path", None) or "<unmatched>"
            method = scope.get("method", "GET")
            self.metrics.http_latency.labels(
                method if method in _METHODS else "other", route, str(status)
            ).observe(time.perf_counter() - start)


__all__ = ["MAX_WATCHED", "HTTPMetricsMiddleware", "ServiceMetrics"]
