"""The job store: jobs, results, progress, meshes and custom robots, on SQLAlchemy 2.

One class, :class:`Store`, over one engine URL: SQLite (the embedded default, a file under the
data directory) or PostgreSQL (same code). The schema is created and upgraded by the migrations
in service/store/migrations (``Store.migrate``). Every read and write is scoped to a tenant
except the worker-side calls (claim, heartbeat, progress, finish), which are fenced by the
claim's lease token instead: a worker whose lease ran out (it died, or stalled) can no longer
write, so a re-claimed job ends with exactly one result.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from service.store.records import (
    Claim,
    JobRecord,
    JobStatus,
    MeshRecord,
    Page,
    Progress,
    RobotRecord,
)


class IdempotencyConflict(Exception):
    """The idempotency key was used before with another body."""

    def __init__(self, key: str, job_id: str) -> None:
        super().__init__(f"idempotency key {key!r} was used for job {job_id} with another body")
        self.key = key
        self.job_id = job_id


class Store:
    """Durable store of the service (see the module docstring)."""

    def __init__(self, url: str) -> None:
        """Connect (lazily) to ``url``; call :meth:`migrate` once before use."""
        raise NotImplementedError

    # -- lifecycle -------------------------------------------------------------------------
    def migrate(self) -> None:
        """Create or upgrade the schema to the newest migration (idempotent)."""
        raise NotImplementedError

    def ping(self) -> bool:
        """True when the database answers (for /readyz)."""
        raise NotImplementedError

    def close(self) -> None:
        """Dispose of the connection pool."""
        raise NotImplementedError

    # -- jobs (API side, tenant-scoped) ------------------------------------------------------
    def create_job(
        self,
        tenant: str,
        spec: dict[str, Any],
        *,
        name: str | None,
        robot_id: str,
        idempotency_key: str | None = None,
    ) -> tuple[JobRecord, bool]:
        """Insert a queued job; returns (job, created).

        With an idempotency key already used by this tenant: the same spec (by sha256 of its
        canonical JSON) returns the existing job and created=False; another spec raises
        :class:`IdempotencyConflict`. Safe under concurrent identical requests.
        """
        raise NotImplementedError

    def get_job(self, tenant: str, job_id: str) -> JobRecord | None:
        raise NotImplementedError

    def list_jobs(
        self,
        tenant: str,
        *,
        status: JobStatus | None = None,
        limit: int = 50,
        cursor: str | None = None,
    ) -> Page:
        """Newest first (created_at, then id); ``cursor`` is an opaque string from a Page.

        Raises:
            ValueError: a cursor that does not parse (the API answers 400 naming ``cursor``).
        """
        raise NotImplementedError

    def request_cancel(self, tenant: str, job_id: str) -> JobRecord | None:
        """Cancel: a queued job becomes cancelled at once; a running one gets cancel_requested
        (its worker stops at the next iteration); a terminal one is returned unchanged."""
        raise NotImplementedError

    def delete_job(self, tenant: str, job_id: str) -> bool:
        """Delete a job and its result (a running job is cancelled first; its worker's later
        writes are fenced off). False when there was no such job."""
        raise NotImplementedError

    def get_result(self, tenant: str, job_id: str) -> dict[str, Any] | None:
        """The stored ``schemas.Result`` JSON of a succeeded job, else None."""
        raise NotImplementedError

    def count_by_status(self) -> dict[JobStatus, int]:
        """All tenants (for /metrics): jobs per status."""
        raise NotImplementedError

    # -- jobs (worker side, fenced by the lease token) --------------------------------------
    def claim_next(self, worker_id: str, lease_s: float, max_attempts: int) -> Claim | None:
        """Atomically take the oldest queued job, or a running one whose lease expired
        (attempts += 1, new token). A job past ``max_attempts`` is failed instead of claimed.
        Two workers never hold the same job (SKIP LOCKED on PostgreSQL, a single UPDATE on
        SQLite)."""
        raise NotImplementedError

    def heartbeat(self, token: str, lease_s: float) -> bool | None:
        """Renew the lease. Returns True to go on, False when cancel was requested, None when
        the claim is lost (lease expired and re-claimed, job deleted): stop, write nothing."""
        raise NotImplementedError

    def write_progress(self, token: str, progress: Progress) -> bool | None:
        """Store progress and renew the lease; same return as :meth:`heartbeat`."""
        raise NotImplementedError

    def finish(self, token: str, result: dict[str, Any], feasible: bool) -> bool:
        """Store the result and mark succeeded, in one transaction; False (nothing written)
        when the claim is lost. At most one result per job, ever."""
        raise NotImplementedError

    def fail(self, token: str, error: dict[str, Any]) -> bool:
        """Mark failed with an RFC 9457 problem body; False when the claim is lost."""
        raise NotImplementedError

    def mark_cancelled(self, token: str) -> bool:
        """The worker stopped on a cancel request; False when the claim is lost."""
        raise NotImplementedError

    # -- meshes -------------------------------------------------------------------------------
    def put_mesh(
        self,
        tenant: str,
        data: bytes,
        *,
        format: str,
        units: str,
        triangles: int,
        bbox_min: tuple[float, float, float],
        bbox_max: tuple[float, float, float],
    ) -> tuple[MeshRecord, bool]:
        """Store mesh bytes (already parsed and checked by the caller); same bytes, same id
        (``mesh_`` + the first 32 hex digits of their sha256). Returns (mesh, created)."""
        raise NotImplementedError

    def get_mesh(self, tenant: str, mesh_id: str) -> MeshRecord | None:
        raise NotImplementedError

    def mesh_bytes(self, tenant: str, mesh_id: str) -> bytes | None:
        raise NotImplementedError

    # -- custom robots --------------------------------------------------------------------------
    def put_robot(
        self,
        tenant: str,
        robot_id: str,
        *,
        name: str,
        urdf: str,
        base_link: str,
        tip_link: str,
        summary: dict[str, Any],
    ) -> tuple[RobotRecord, bool]:
        """Store a custom robot; the same id with the same document returns the stored one
        (created=False); the same id with another document raises :class:`IdempotencyConflict`."""
        raise NotImplementedError

    def get_robot(self, tenant: str, robot_id: str) -> RobotRecord | None:
        raise NotImplementedError

    def list_robots(self, tenant: str) -> list[RobotRecord]:
        raise NotImplementedError


def utcnow() -> datetime:
    """Aware UTC now (the store keeps every timestamp in UTC)."""
    from datetime import UTC

    return datetime.now(UTC)


__all__ = ["IdempotencyConflict", "Store", "utcnow"]
