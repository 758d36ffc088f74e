"""The store's tables (SQLAlchemy 2 Core): the schema that the migrations create.

Nothing outside ``service/store`` imports this module; the API and workers see the records of
:mod:`service.store.records`. The migrations in ``service/store/migrations`` are written out by
hand and must agree with these definitions (``tests/service/test_store.py`` compares them).

Portability choices, so that one code path serves SQLite and PostgreSQL:

* Timestamps are :class:`UTCDateTime`: aware UTC datetimes in Python; ``timestamptz`` on
  PostgreSQL and naive UTC ISO text on SQLite (fixed-width, so ``<`` on the text is ``<`` in time).
* JSON documents (spec, result, error, summary) are :class:`JSONText`: text written by
  :func:`json.dumps`. The store never queries inside them, and text keeps the bytes that were
  hashed (``spec_sha256``) next to the document.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    Boolean,
    Column,
    DateTime,
    Dialect,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    PrimaryKeyConstraint,
    String,
    Table,
    Text,
    UniqueConstraint,
)
from sqlalchemy.types import TypeDecorator

TENANT_MAX = 255
"""Longest tenant name (the API derives tenants from API keys)."""
IDEMPOTENCY_KEY_MAX = 255
"""Longest ``Idempotency-Key`` header value the store keeps."""
ROBOT_ID_MAX = 255
"""Longest custom robot id."""

#: Tables in the store's database that are not the store's: procrastinate's queue
#: (``service/queue/``), whose own schema creates them (``cellplace migrate``).
FOREIGN_TABLE_PREFIX = "procrastinate_"


def is_store_object(name: str | None, type_: str, parent_names: Any) -> bool:
    """Alembic's ``include_name`` filter: compare and migrate the store's tables only."""
    return not (type_ == "table" and (name or "").startswith(FOREIGN_TABLE_PREFIX))


# Constraint names follow one convention so that migrations can refer to them on both backends.
metadata = MetaData(
    naming_convention={
        "ix": "ix_%(column_0_label)s",
        "uq": "uq_%(table_name)s_%(column_0_name)s",
        "ck": "ck_%(table_name)s_%(constraint_name)s",
        "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
        "pk": "pk_%(table_name)s",
    }
)


class UTCDateTime(TypeDecorator[datetime]):
    """An aware UTC datetime; naive values are refused (they are a bug, not a time zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: the store keeps aware UTC times")
        value = value.astimezone(UTC)
        # SQLite has no time zones: keep naive UTC text of one fixed width.
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class JSONText(TypeDecorator[Any]):
    """A JSON document stored as text (``json.dumps`` / ``json.loads``)."""

    impl = Text
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> str | None:
        if value is None:
            return None
        if isinstance(value, str):
            return value  # already serialised by the store (the spec, next to its hash)
        return json.dumps(value)

    def process_result_value(self, value: str | None, dialect: Dialect) -> Any:
        return None if value is None else json.loads(value)


jobs = Table(
    "jobs",
    metadata,
    Column("id", String(30), primary_key=True, comment="job_ + 26-character ULID"),
    Column("tenant", String(TENANT_MAX), nullable=False),
    Column("status", String(16), nullable=False),
    Column("name", Text, nullable=True),
    Column("robot_id", Text, nullable=False),
    Column("spec", JSONText, nullable=False),
    Column("spec_sha256", String(64), nullable=False),
    Column("idempotency_key", String(IDEMPOTENCY_KEY_MAX), nullable=True),
    Column("created_at", UTCDateTime, nullable=False),
    Column("updated_at", UTCDateTime, nullable=False),
    Column("started_at", UTCDateTime, nullable=True),
    Column("finished_at", UTCDateTime, nullable=True),
    Column("attempts", Integer, nullable=False, default=0),
    Column("worker_id", Text, nullable=True),
    Column("lease_token", String(64), nullable=True),
    Column("lease_expires_at", UTCDateTime, nullable=True),
    Column("lease_seconds", Float, nullable=True, comment="length of the last lease granted"),
    Column("cancel_requested", Boolean, nullable=False, default=False),
    Column("progress_stage", Text, nullable=True),
    Column("progress_fraction", Float, nullable=False, default=0.0),
    Column("progress_iteration", Integer, nullable=False, default=0),
    Column("progress_best", Float, nullable=True),
    Column("error", JSONText, nullable=True),
    Column("feasible", Boolean, nullable=True),
    UniqueConstraint("tenant", "idempotency_key", name="uq_jobs_tenant_idempotency_key"),
    UniqueConstraint("lease_token", name="uq_jobs_lease_token"),
    # Listing: WHERE tenant = ? [AND status = ?] ORDER BY created_at DESC, id DESC.
    Index("ix_jobs_tenant_created", "tenant", "created_at", "id"),
    Index("ix_jobs_tenant_status_created", "tenant", "status", "created_at", "id"),
    # Claim: the oldest queued job, or a running one whose lease ran out.
    Index("ix_jobs_status_created", "status", "created_at", "id"),
    Index("ix_jobs_status_lease", "status", "lease_expires_at"),
)

results = Table(
    "results",
    metadata,
    # The primary key is the job: at most one result per job, whatever the workers do.
    Column(
        "job_id",
        String(30),
        ForeignKey("jobs.id", ondelete="CASCADE"),
        primary_key=True,
    ),
    Column("result", JSONText, nullable=False),
    Column("created_at", UTCDateTime, nullable=False),
    # The replay page (engine.export.replay), rendered by the worker with the result, gzip.
    Column("replay", LargeBinary, nullable=True, comment="gzip-compressed HTML"),
    Column("replay_version", String(16), nullable=True, comment="REPLAY_VERSION it was drawn with"),
)

secrets = Table(
    "secrets",
    metadata,
    # Server secrets made on first use and shared by every API process and replica (the share
    # tokens' HMAC key, unless the settings give one).
    Column("name", String(64), primary_key=True),
    Column("value", String(128), nullable=False, comment="hex"),
    Column("created_at", UTCDateTime, nullable=False),
)

meshes = Table(
    "meshes",
    metadata,
    Column("tenant", String(TENANT_MAX), nullable=False),
    Column("id", String(37), nullable=False, comment="mesh_ + sha256[:32]"),
    Column("sha256", String(64), nullable=False),
    Column("format", String(16), nullable=False),
    Column("units", String(16), nullable=False),
    Column("triangles", Integer, nullable=False),
    Column("bbox", JSONText, nullable=False, comment='{"min": [x, y, z], "max": [x, y, z]}'),
    Column("size_bytes", Integer, nullable=False),
    Column("data", LargeBinary, nullable=False),
    Column("created_at", UTCDateTime, nullable=False),
    Column("warnings", JSONText, nullable=True, comment="JSON list of strings"),
    PrimaryKeyConstraint("tenant", "id", name="pk_meshes"),
)

robots = Table(
    "robots",
    metadata,
    Column("tenant", String(TENANT_MAX), nullable=False),
    Column("id", String(ROBOT_ID_MAX), nullable=False),
    Column("name", Text, nullable=False),
    Column("urdf", Text, nullable=False),
    Column("base_link", Text, nullable=False),
    Column("tip_link", Text, nullable=False),
    Column("summary", JSONText, nullable=False),
    Column(
        "document_sha256",
        String(64),
        nullable=False,
        comment="sha256 of the canonical JSON of name, urdf, base_link, tip_link",
    ),
    Column("created_at", UTCDateTime, nullable=False),
    PrimaryKeyConstraint("tenant", "id", name="pk_robots"),
)
