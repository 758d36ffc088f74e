"""Prometheus metrics of one API instance, in a registry of its own (no process-global state).

* ``cellplace_jobs{status}``: jobs in the store per status, all tenants, read from
  :meth:`Store.count_by_status` when Prometheus scrapes (not counted in process, so it is right
  after a restart and with several API processes).
* ``cellplace_queue_depth``: queued jobs, from the same read.
* ``cellplace_store_up``: 1 when that read worked, 0 when the store did not answer.
* ``cellplace_job_solve_seconds{outcome}``: time of a job's last run, from a worker's claim to
  its end (``finished_at - started_at``), by final status. Counted by the store at scrape time
  (:meth:`Store.solve_time_histogram`), so it is right after a restart, the same from every API
  process, and never counts a job twice.
* ``cellplace_http_request_duration_seconds{method, route, status}``: latency of every request
  by route template (``/v1/jobs/{job_id}``, never the concrete path, so the label set stays
  small; ``<unmatched>`` for requests no route took).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Histogram
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy.exc import SQLAlchemyError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.store.records import JobStatus
from service.store.store import Store

QUEUED = JobStatus.QUEUED

#: Seconds; from a sub-second paper example to the one-hour cap of ``options.time_limit_s``.
SOLVE_BUCKETS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0)
#: Seconds; the polling target is p99 < 50 ms, so resolve well below it.
HTTP_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)

_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})


class _StoreCollector(Collector):
    """Job counts by status, the queue depth and the solve-time histogram, read from the store
    at scrape time."""

    def __init__(self, store: Store) -> None:
        self._store = store

    def collect(self) -> Iterator[Metric]:
        up = GaugeMetricFamily("cellplace_store_up", "1 if the job store answered this scrape.")
        try:
            counts = self._store.count_by_status()
            solve = self._store.solve_time_histogram(SOLVE_BUCKETS)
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
        depth.add_metric([], float(counts.get(QUEUED, 0)))
        yield depth
        histogram = HistogramMetricFamily(
            "cellplace_job_solve_seconds",
            "Time of a job's last run, from a worker's claim to its end, by outcome.",
            labels=["outcome"],
        )
        for status in JobStatus:
            if not status.terminal:
                continue
            cumulative, total, count = solve.get(status, ([0] * len(SOLVE_BUCKETS), 0.0, 0))
            histogram.add_metric(
                [status.value],
                [(f"{b:g}", float(c)) for b, c in zip(SOLVE_BUCKETS, cumulative)]
                + [("+Inf", float(count))],
                total,
            )
        yield histogram


class ServiceMetrics:
    """The metrics of one app (see the module docstring)."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self.registry = CollectorRegistry(auto_describe=True)
        self.registry.register(_StoreCollector(store))
        self.http_latency = Histogram(
            "cellplace_http_request_duration_seconds",
            "Latency of HTTP requests by method, route template and status code.",
            labelnames=("method", "route", "status"),
            buckets=HTTP_BUCKETS,
            registry=self.registry,
        )

    def exposition(self) -> bytes:
        """The Prometheus text format of every metric."""
        from prometheus_client import generate_latest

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


__all__ = ["HTTPMetricsMiddleware", "ServiceMetrics"]
