"""Service settings: one pydantic-settings class, read from ``CELLPLACE_*`` environment variables.

Every knob of the service lives here, with its default and unit, so the README's settings table
and the code cannot drift: the README lists exactly these fields.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

if TYPE_CHECKING:
    from service.sandbox import SandboxLimits


def _default_workers() -> int:
    return max(1, (os.cpu_count() or 2) - 1)


class Settings(BaseSettings):
    """Service configuration (environment variables ``CELLPLACE_<FIELD>``, case-insensitive)."""

    model_config = SettingsConfigDict(env_prefix="CELLPLACE_", extra="ignore")

    @field_validator("log_level", mode="before")
    @classmethod
    def _lower(cls, value: object) -> object:
        return value.lower() if isinstance(value, str) else value

    data_dir: Path = Field(
        default=Path("cellplace-data"),
        description="Directory of the embedded SQLite database (cellplace.db) and logs.",
    )
    database_url: str | None = Field(
        default=None,
        description=(
            "SQLAlchemy URL of the store, e.g. postgresql+psycopg://user@host/db; "
            "default: sqlite:///<data_dir>/cellplace.db."
        ),
    )
    database_timeout_s: float = Field(
        default=5.0,
        gt=0,
        description="Longest wait for the database: connecting, a pooled connection, one "
        "statement's round trip (beyond it a request answers 503; /readyz answers in 2 s).",
    )
    host: str = Field(default="127.0.0.1", description="Address the API binds to.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port of the API.")
    workers: int = Field(
        default_factory=_default_workers,
        ge=0,
        le=256,
        description="Local worker processes started by `cellplace serve` (default: cores - 1, >= 1).",
    )
    api_processes: int = Field(
        default=1,
        ge=1,
        le=64,
        description="API processes started by `cellplace serve`, all serving the one port (more "
        "use more cores for status polls; each has its own document sandbox).",
    )
    api_keys: Annotated[list[SecretStr], NoDecode] = Field(
        default_factory=list,
        description=(
            "API keys, comma-separated (CELLPLACE_API_KEYS=key1,key2); each key is a tenant. "
            "Empty: the service is open (one tenant, 'public') and binds to localhost only."
        ),
    )
    share_secret: SecretStr | None = Field(
        default=None,
        min_length=16,
        description="Key of the HMAC that signs share links (`links.replay` of a keyed "
        "service), at least 16 characters. Unset: a random one is made once and kept in the "
        "store, shared by every API process and replica. Changing it revokes every link.",
    )
    share_token_ttl_s: float = Field(
        default=7 * 24 * 3600.0,
        ge=60,
        le=366 * 24 * 3600.0,
        description="How long a share link stays valid, seconds (default 7 days; at most a "
        "year). Links are issued valid to the end of the next whole minute past this.",
    )
    job_time_limit_s: float = Field(
        default=600.0,
        gt=0,
        description="Hard cap on one job's solve time, seconds (a job's own time_limit_s is capped to it).",
    )
    lease_s: float = Field(
        default=15.0,
        gt=0,
        description="A running job's lease; a worker renews it every lease_s / 3 and a job whose "
        "lease ran out (its worker died) is claimed again.",
    )
    max_attempts: int = Field(
        default=3, ge=1, description="Claims of one job before it is failed as a poison job."
    )
    poll_interval_s: float = Field(
        default=0.2, gt=0, description="How often an idle worker looks for a queued job, seconds."
    )
    queue: Literal["auto", "store", "procrastinate"] = Field(
        default="auto",
        description="How jobs reach workers: 'store' (workers claim rows of the store's jobs "
        "table; the embedded default), 'procrastinate' (procrastinate's queue in the same "
        "PostgreSQL database: heartbeats, stalled-job recovery, abort; needs a PostgreSQL "
        "database_url), 'auto' (procrastinate on PostgreSQL, store on SQLite). Every process "
        "of one service must agree: API, workers and migrate read the same setting.",
    )
    queue_heartbeat_s: float = Field(
        default=10.0,
        gt=0,
        description="procrastinate queue: how often a worker process writes its heartbeat, s.",
    )
    queue_stalled_after_s: float = Field(
        default=30.0,
        gt=0,
        description="procrastinate queue: a worker whose heartbeat is this old is gone (its "
        "machine died); its job is queued again by the next recovery sweep, s.",
    )
    queue_recovery_interval_s: float = Field(
        default=10.0,
        gt=0,
        description="procrastinate queue: how often each worker process sweeps for the jobs of "
        "stalled workers and for stored jobs the queue lost (re-queued), s.",
    )
    worker_nice: int = Field(
        default=10,
        ge=0,
        le=19,
        description="Niceness added to local worker processes (0-19), so the API on the same "
        "machine answers status polls promptly while every core solves.",
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        default="info",
        description="Log level of the API (uvicorn) and the workers.",
    )
    max_body_bytes: int = Field(
        default=32 * 1024 * 1024,
        gt=0,
        description="Largest request body, bytes (enforced while streaming; 413 beyond).",
    )

    parse_processes: int = Field(
        default=2,
        ge=1,
        le=64,
        description="Processes of the document sandbox of each API process: URDFs and meshes "
        "parsed at once (a request waits up to parse_queue_s for one, then 503).",
    )
    parse_memory_mb: int = Field(
        default=1024,
        ge=64,
        description="Memory one document parse may take beyond the parser's own imports, MiB "
        "(an address-space limit; beyond it the document is refused).",
    )
    parse_cpu_s: float = Field(
        default=30.0, gt=0, description="CPU time one document parse may use, seconds."
    )
    parse_timeout_s: float = Field(
        default=30.0, gt=0, description="Wall-clock time one document parse may take, seconds."
    )
    parse_queue_s: float = Field(
        default=5.0,
        ge=0,
        description="How long a request waits for a free document parser before a 503 "
        "problem with Retry-After, seconds.",
    )

    @field_validator("api_keys", mode="before")
    @classmethod
    def _comma_separated(cls, value: object) -> object:
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value

    def configure_logging(self) -> None:
        """Log at ``log_level`` to stderr, each line with the process's name and pid (the
        service's processes share one terminal or journal)."""
        import logging
        import sys

        logging.basicConfig(
            level=self.log_level.upper(),
            format="%(asctime)s %(levelname)s %(name)s[%(process)d] %(message)s",
            stream=sys.stderr,
        )

    def sandbox_limits(self) -> SandboxLimits:
        """The limits of the document sandbox (:mod:`service.sandbox`)."""
        from service.sandbox import SandboxLimits

        return SandboxLimits(
            processes=self.parse_processes,
            memory_mb=self.parse_memory_mb,
            cpu_s=self.parse_cpu_s,
            wall_s=self.parse_timeout_s,
            queue_wait_s=self.parse_queue_s,
        )

    def queue_kind(self) -> Literal["store", "procrastinate"]:
        """The queue this service runs on (``queue`` with 'auto' resolved by the store's URL).

        Raises:
            ValueError: 'procrastinate' asked for with a store that is not PostgreSQL.
        """
        postgres = self.store_url().startswith("postgresql")
        if self.queue == "auto":
            return "procrastinate" if postgres else "store"
        if self.queue == "procrastinate" and not postgres:
            raise ValueError(
                "CELLPLACE_QUEUE=procrastinate needs a PostgreSQL CELLPLACE_DATABASE_URL "
                f"(procrastinate has no SQLite connector); the store is {self.store_url()}"
            )
        return self.queue

    def store_url(self) -> str:
        """The SQLAlchemy URL of the store (SQLite under data_dir unless database_url is set)."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'cellplace.db').resolve()}"
