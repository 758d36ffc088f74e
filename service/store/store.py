"""The job store: jobs, results, progress, meshes and custom robots, on SQLAlchemy 2.

One class, :class:`Store`, over one engine URL: SQLite (the embedded default, a file under the
data directory) or PostgreSQL (same code). The schema is created and upgraded by the migrations
in service/store/migrations (``Store.migrate``). Every read and write is scoped to a tenant
except the worker-side calls (claim, heartbeat, progress, finish), which are fenced by the
claim's lease token instead: a worker whose lease ran out (it died, or stalled) can no longer
write, so a re-claimed job ends with exactly one result.

How the two backends are kept honest with one code path:

* PostgreSQL: ``claim_next`` picks its row with ``SELECT ... FOR UPDATE SKIP LOCKED`` inside the
  transaction that updates it, so concurrent workers pass over each other's rows.
* SQLite: every transaction that writes starts with ``BEGIN IMMEDIATE`` (it takes the database's
  write lock up front, waiting up to ``busy_timeout``), so a read-then-write such as a claim is
  serialised against every other writer; reads use plain ``BEGIN`` and, in WAL mode, never wait
  for writers. Foreign keys are switched on for every connection (the result cascade needs them).
* Both: each worker-side ``UPDATE`` carries its own guard (``lease_token = :token AND status =
  'running'``, or the claimable condition), so a write that lost a race changes no row.
"""

from __future__ import annotations

import base64
import binascii
import concurrent.futures
import hashlib
import json
import math
import os
import secrets
import threading
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import (
    ColumnElement,
    Select,
    and_,
    bindparam,
    case,
    delete,
    event,
    func,
    insert,
    or_,
    select,
    update,
)
from sqlalchemy.engine import Connection, Engine, create_engine, make_url
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.pool import StaticPool

from service.problem_details import problem_document, problem_type
from service.store.records import (
    Claim,
    JobRecord,
    JobStatus,
    LeaseAnswer,
    MeshRecord,
    Page,
    Progress,
    RobotRecord,
    StoredReplay,
)
from service.store.tables import (
    IDEMPOTENCY_KEY_MAX,
    ROBOT_ID_MAX,
    TENANT_MAX,
    jobs,
    meshes,
    results,
    robots,
)
from service.store.tables import secrets as secrets_table

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"
"""Alembic script directory (shipped as package data)."""

SQLITE_BUSY_TIMEOUT_MS = 15_000
"""How long a SQLite writer waits for the write lock before ``database is locked``."""

WORKER_LOST_PROBLEM = problem_type("worker-lost")
"""Problem type of a job failed because its workers kept dying (``max_attempts`` claims)."""

MIGRATION_LOCK = 0x63656C6C  # "cell": pg_advisory_xact_lock key that serialises migrate()
_CURSOR_MAX = 200
_CROCKFORD = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"


#: Pooled SQLite connections (a connection is a file handle and a page cache; cheap to keep).
SQLITE_POOL_SIZE = 40

DEFAULT_TIMEOUT_S = 5.0
"""Longest wait for the database (connect, pool checkout, one round trip of a statement)."""

#: TCP keepalive of PostgreSQL connections: a peer that vanished (network cut, host down) is
#: noticed in about idle + interval * count seconds even on an idle pooled connection.
PG_KEEPALIVE = {"keepalives": 1, "keepalives_idle": 10, "keepalives_interval": 5}


def _timed_psycopg_connection(timeout_s: float) -> Any:
    """A psycopg connection class whose every wait on the server is bounded by ``timeout_s``.

    psycopg (3.3) waits for a query's answer without a time limit, and a server-side
    ``statement_timeout`` cannot help when the server (or something between) stops answering
    with the connection still open: the request would hang for as long as TCP does. psycopg's
    ``Connection.wait`` takes a ``timeout``; the cursor leaves it out, so this subclass fills it
    in. When it runs out the connection is closed (its state is unknown) and an
    ``OperationalError`` raised, which SQLAlchemy sees as a disconnect and the pool discards.
    """
    import psycopg
    from psycopg import errors as pg_errors

    wait_timeout = getattr(pg_errors, "_WaitTimeout", None)

    class TimedConnection(psycopg.Connection):
        def wait(self, gen: Any, interval: float = 0.1, timeout: float | None = None) -> Any:
            try:
                return super().wait(gen, interval=interval, timeout=timeout or timeout_s)
            except Exception as exc:
                if wait_timeout is None or not isinstance(exc, wait_timeout):
                    raise
                self.pgconn.finish()
                raise psycopg.OperationalError(
                    f"the database did not answer within {timeout_s:g} s"
                ) from None

    return TimedConnection


class IdempotencyConflict(Exception):
    """The idempotency key was used before with another body."""

    def __init__(self, key: str, job_id: str) -> None:
        super().__init__(f"idempotency key {key!r} was used for job {job_id} with another body")
        self.key = key
        self.job_id = job_id


class RobotConflict(IdempotencyConflict):
    """A custom robot id is taken by another document (a kind of :class:`IdempotencyConflict`,
    so that callers catching that one catch this too)."""

    def __init__(self, robot_id: str) -> None:
        Exception.__init__(
            self,
            f"robot {robot_id!r} exists with another document (name, URDF or links differ); "
            "give the new robot another id",
        )
        self.key = robot_id
        self.job_id = ""
        self.robot_id = robot_id


def new_ulid() -> str:
    """A ULID: 48 bits of Unix milliseconds then 80 random bits, 26 Crockford base32 digits.

    Ids sort by creation time (to the millisecond), so ``job_...`` ids read in order in logs.
    """
    value = (time.time_ns() // 1_000_000) << 80 | int.from_bytes(secrets.token_bytes(10), "big")
    digits = []
    for _ in range(26):
        digits.append(_CROCKFORD[value & 31])
        value >>= 5
    return "".join(reversed(digits))


def canonical_json(document: Any) -> str:
    """The JSON text hashed for idempotency: sorted keys, no spaces, no NaN/Infinity."""
    return json.dumps(
        document, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    )


def canonical_sha256(document: Any) -> str:
    """sha256 (hex) of :func:`canonical_json`."""
    return hashlib.sha256(canonical_json(document).encode("utf-8")).hexdigest()


def _check_length(field: str, value: str | None, most: int) -> None:
    if value is not None and len(value) > most:
        raise ValueError(f"{field}: at most {most} characters; got {len(value)}")


def _encode_cursor(created_at: datetime, job_id: str) -> str:
    raw = f"{created_at.isoformat()}|{job_id}".encode("ascii")
    return base64.urlsafe_b64encode(raw).decode("ascii").rstrip("=")


def _decode_cursor(cursor: str) -> tuple[datetime, str]:
    """(created_at, id) of the last job of the previous page; ValueError when malformed."""
    problem = ValueError("cursor: not a cursor of this listing (pass next_cursor as given)")
    if not cursor or len(cursor) > _CURSOR_MAX:
        raise problem
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        text = base64.b64decode(padded, altchars=b"-_", validate=True).decode("ascii")
        when, sep, job_id = text.partition("|")
        created_at = datetime.fromisoformat(when)
    except (binascii.Error, UnicodeDecodeError, ValueError) as exc:
        raise problem from exc
    if not sep or created_at.tzinfo is None or not job_id.startswith("job_"):
        raise problem
    return created_at, job_id


#: Every column of a job but its document: what status reads and listings select.
_STATUS_COLUMNS = [column for column in jobs.c if column.name != "spec"]


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def _job_record(row: Mapping[Any, Any]) -> JobRecord:
    spec = row.get("spec")
    return JobRecord(
        id=row["id"],
        tenant=row["tenant"],
        status=JobStatus(row["status"]),
        name=row["name"],
        robot_id=row["robot_id"],
        spec=json.loads(spec) if isinstance(spec, str) else spec,  # None: not selected
        spec_sha256=row["spec_sha256"],
        idempotency_key=row["idempotency_key"],
        created_at=row["created_at"],
        updated_at=row["updated_at"],
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        attempts=row["attempts"],
        cancel_requested=bool(row["cancel_requested"]),
        progress=Progress(
            stage=row["progress_stage"],
            fraction=row["progress_fraction"],
            iteration=row["progress_iteration"],
            best_objective=row["progress_best"],
        ),
        error=row["error"],
        feasible=None if row["feasible"] is None else bool(row["feasible"]),
    )


def _mesh_record(row: Mapping[Any, Any]) -> MeshRecord:
    bbox = row["bbox"]
    return MeshRecord(
        id=row["id"],
        tenant=row["tenant"],
        sha256=row["sha256"],
        format=row["format"],
        units=row["units"],
        triangles=row["triangles"],
        bbox_min=tuple(bbox["min"]),
        bbox_max=tuple(bbox["max"]),
        size_bytes=row["size_bytes"],
        created_at=row["created_at"],
        warnings=tuple(row.get("warnings") or ()),
    )


def _robot_record(row: Mapping[Any, Any]) -> RobotRecord:
    return RobotRecord(
        id=row["id"],
        tenant=row["tenant"],
        name=row["name"],
        urdf=row["urdf"],
        base_link=row["base_link"],
        tip_link=row["tip_link"],
        summary=row["summary"],
        created_at=row["created_at"],
    )


def _configure_sqlite(engine: Engine, *, in_memory: bool) -> None:
    """Pragmas on every new connection, and transactions begun by us, not by pysqlite."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # pysqlite's own implicit BEGIN would hide ours; SQLAlchemy's "begin" event emits it.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys = ON")
            if not in_memory:
                cursor.execute("PRAGMA journal_mode = WAL")
                # In WAL mode NORMAL loses no committed transaction when the process dies
                # (kill -9); only a power cut may drop the last ones.
                cursor.execute("PRAGMA synchronous = NORMAL")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        writes = connection.get_execution_options().get("cellplace_writes", False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if writes else "BEGIN")


def _lease_answer(row: Any) -> LeaseAnswer:
    """The answer of a fenced lease update's returned row (None: nothing matched the token)."""
    if row is None:
        return LeaseAnswer.LOST
    return LeaseAnswer.CANCEL if row.cancel_requested else LeaseAnswer.RENEWED


def _job_by_id(columns: Any) -> Select[Any]:
    return select(*columns).where(
        jobs.c.tenant == bindparam("tenant"), jobs.c.id == bindparam("job_id")
    )


#: A tenant's job by id, with and without its document (:meth:`Store.get_job`).
_GET_JOB = _job_by_id(jobs.c)
_GET_JOB_STATUS = _job_by_id(_STATUS_COLUMNS)


class Store:
    """Durable store of the service (see the module docstring)."""

    def __init__(self, url: str, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        """Connect (lazily) to ``url``; call :meth:`migrate` once before use.

        ``timeout_s`` bounds every wait for the database: connecting, taking a connection from
        the pool, and each round trip of a statement (PostgreSQL; SQLite waits at most its busy
        timeout for the write lock). A call that runs out raises ``OperationalError`` (the API
        answers 503).
        """
        self.timeout_s = timeout_s
        parsed = make_url(url)
        backend = parsed.get_backend_name()
        kwargs: dict[str, Any] = {}
        if backend == "sqlite":
            database = parsed.database or ""
            in_memory = database in ("", ":memory:") or "mode=memory" in database
            connect_args: dict[str, Any] = {
                "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000,
                "check_same_thread": False,
            }
            if in_memory:
                kwargs["poolclass"] = StaticPool  # one connection, or each sees its own database
            else:
                Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
                # The API serves requests from a thread pool (40 threads); connections past
                # the pool are opened, set up (WAL, timeouts) and closed per request, which
                # showed as 50-150 ms tails with 50 pollers. Keep enough of them open.
                kwargs.update(
                    pool_size=SQLITE_POOL_SIZE,
                    max_overflow=SQLITE_POOL_SIZE,
                    pool_timeout=timeout_s,
                )
            kwargs["connect_args"] = connect_args
        elif backend == "postgresql":
            kwargs.update(pool_pre_ping=True, pool_size=5, max_overflow=15, pool_timeout=timeout_s)
            connect_args = {k: v for k, v in PG_KEEPALIVE.items() if k not in parsed.query}
            connect_args.setdefault("keepalives_count", 3)
            if "connect_timeout" not in parsed.query:
                connect_args["connect_timeout"] = max(1, math.ceil(timeout_s))
            if "tcp_user_timeout" not in parsed.query:
                # Unacknowledged data (the peer is gone) fails the connection after this, ms.
                connect_args["tcp_user_timeout"] = int(timeout_s * 1000)
            kwargs["connect_args"] = connect_args
        else:
            raise ValueError(
                f"database URL {parsed.render_as_string(hide_password=True)!r}: the store runs "
                "on sqlite (sqlite:///path/cellplace.db) or postgresql "
                "(postgresql+psycopg://user@host/db)"
            )
        self.url = parsed
        self.backend = backend
        self._ping_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="store-ping")
        self._ping_lock = threading.Lock()
        self._ping: concurrent.futures.Future[bool] | None = None
        self._engine = create_engine(parsed, **kwargs)
        if backend == "sqlite":
            _configure_sqlite(self._engine, in_memory=in_memory)
        else:
            connection_class = _timed_psycopg_connection(timeout_s)

            @event.listens_for(self._engine, "do_connect")
            def _connect(dialect: Any, record: Any, cargs: Any, cparams: Any) -> Any:
                return connection_class.connect(*cargs, **cparams)

        self._writer = self._engine.execution_options(cellplace_writes=True)

        # A worker process forked from a process that used the store must not share its
        # connections: forget them in the child (without closing the parent's).
        ref = weakref.ref(self)

        def _forget_pool_in_child() -> None:
            store = ref()
            if store is not None:
                store._engine.dispose(close=False)

        os.register_at_fork(after_in_child=_forget_pool_in_child)

    @contextmanager
    def _transaction(self, *, writes: bool) -> Iterator[Connection]:
        """One transaction: committed when the block ends, rolled back when it raises."""
        with (self._writer if writes else self._engine).begin() as connection:
            yield connection

    # -- lifecycle -------------------------------------------------------------------------
    def migrate(self) -> None:
        """Create or upgrade the schema to the newest migration (idempotent)."""
        from alembic import command
        from alembic.config import Config

        config = Config()
        config.set_main_option("script_location", str(MIGRATIONS_DIR))
        with self._transaction(writes=True) as connection:
            if self.backend == "postgresql":
                # Processes starting together (serve + workers) migrate one after the other.
                connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({MIGRATION_LOCK})")
            config.attributes["connection"] = connection
            command.upgrade(config, "head")

    def ping(self, timeout_s: float | None = None) -> bool:
        """True when the database answers ``SELECT 1`` within ``timeout_s`` (default: the
        store's timeout), for /readyz. The query runs on a thread of its own, at most one at a
        time: while one hangs, later pings wait on the same one, so a database that stopped
        answering costs one thread, not one per probe."""
        wait_s = self.timeout_s if timeout_s is None else timeout_s
        try:
            return bool(self.ping_future().result(timeout=wait_s))
        except concurrent.futures.TimeoutError:
            return False

    def ping_future(self) -> concurrent.futures.Future[bool]:
        """The ping in flight, or a new one: a future of :meth:`ping`'s answer (for an async
        caller, which awaits it with its own time limit)."""
        with self._ping_lock:
            if self._ping is None or self._ping.done():
                self._ping = self._ping_pool.submit(self._ping_once)
            return self._ping

    def _ping_once(self) -> bool:
        try:
            with self._engine.connect() as connection:
                connection.exec_driver_sql("SELECT 1")
        except (SQLAlchemyError, OSError):
            return False
        return True

    def close(self) -> None:
        """Dispose of the connection pool."""
        self._ping_pool.shutdown(wait=False, cancel_futures=True)
        self._engine.dispose()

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

        Raises:
            ValueError: a tenant or idempotency key longer than the store keeps (255), or a
                spec with NaN or Infinity (not JSON).
        """
        _check_length("tenant", tenant, TENANT_MAX)
        _check_length("idempotency_key", idempotency_key, IDEMPOTENCY_KEY_MAX)
        spec_text = json.dumps(spec, allow_nan=False)
        spec_sha256 = canonical_sha256(spec)
        now = utcnow()
        row: dict[str, Any] = {
            "id": "job_" + new_ulid(),
            "tenant": tenant,
            "status": JobStatus.QUEUED.value,
            "name": name,
            "robot_id": robot_id,
            "spec": spec_text,
            "spec_sha256": spec_sha256,
            "idempotency_key": idempotency_key,
            "created_at": now,
            "updated_at": now,
            "started_at": None,
            "finished_at": None,
            "attempts": 0,
            "cancel_requested": False,
            "progress_stage": None,
            "progress_fraction": 0.0,
            "progress_iteration": 0,
            "progress_best": None,
            "error": None,
            "feasible": None,
        }
        if idempotency_key is None:
            with self._transaction(writes=True) as connection:
                connection.execute(insert(jobs).values(row))
            return _job_record({**row, "spec": json.loads(spec_text)}), True

        by_key = (jobs.c.tenant == tenant) & (jobs.c.idempotency_key == idempotency_key)
        existing = self._first_job(by_key)
        if existing is None:
            try:
                with self._transaction(writes=True) as connection:
                    found = connection.execute(select(jobs).where(by_key)).mappings().first()
                    if found is None:
                        connection.execute(insert(jobs).values(row))
                        return _job_record({**row, "spec": json.loads(spec_text)}), True
                    existing = _job_record(found)
            except IntegrityError:
                # Another request with the same key inserted first (PostgreSQL lets both
                # reach the unique index); theirs is the job.
                existing = self._first_job(by_key)
                if existing is None:
                    raise
        if existing.spec_sha256 != spec_sha256:
            raise IdempotencyConflict(idempotency_key, existing.id)
        return existing, False

    def _first_job(self, where: ColumnElement[bool], with_spec: bool = True) -> JobRecord | None:
        columns = jobs.c if with_spec else _STATUS_COLUMNS
        with self._transaction(writes=False) as connection:
            row = connection.execute(select(*columns).where(where)).mappings().first()
        return None if row is None else _job_record(row)

    def get_job(self, tenant: str, job_id: str, *, with_spec: bool = True) -> JobRecord | None:
        """The job, or None when this tenant has no job of that id; ``with_spec=False`` leaves
        the job document out (``spec`` None): what a status poll reads.

        The statements are built once (:data:`_GET_JOB`): building a 28-column select and its
        cache key cost about 0.9 ms of the 1.3 ms a poll's read took; a prebuilt statement
        memoizes its key, so a poll pays for the query alone."""
        query = _GET_JOB if with_spec else _GET_JOB_STATUS
        with self._transaction(writes=False) as connection:
            row = connection.execute(query, {"tenant": tenant, "job_id": job_id}).mappings().first()
        return None if row is None else _job_record(row)

    def list_jobs(
        self,
        tenant: str,
        *,
        status: JobStatus | None = None,
        limit: int = 50,
        cursor: str | None = None,
    ) -> Page:
        """Newest first (created_at, then id); ``cursor`` is an opaque string from a Page.
        The records leave the job documents out (``spec`` None; :meth:`get_job` has them).

        Raises:
            ValueError: a cursor that does not parse (the API answers 400 naming ``cursor``).
        """
        if limit < 1:
            raise ValueError(f"limit: at least 1; got {limit}")
        query = select(*_STATUS_COLUMNS).where(jobs.c.tenant == tenant)
        if status is not None:
            query = query.where(jobs.c.status == JobStatus(status).value)
        if cursor is not None:
            created_at, job_id = _decode_cursor(cursor)
            query = query.where(
                or_(
                    jobs.c.created_at < created_at,
                    and_(jobs.c.created_at == created_at, jobs.c.id < job_id),
                )
            )
        query = query.order_by(jobs.c.created_at.desc(), jobs.c.id.desc()).limit(limit + 1)
        with self._transaction(writes=False) as connection:
            rows = connection.execute(query).mappings().all()
        items = [_job_record(row) for row in rows[:limit]]
        more = len(rows) > limit
        last = items[-1] if items else None
        next_cursor = _encode_cursor(last.created_at, last.id) if more and last else None
        return Page(items=items, next_cursor=next_cursor)

    def request_cancel(self, tenant: str, job_id: str) -> JobRecord | None:
        """Cancel: a queued job becomes cancelled at once; a running one gets cancel_requested
        (its worker stops at the next iteration); a terminal one is returned unchanged."""
        now = utcnow()
        mine = (jobs.c.tenant == tenant) & (jobs.c.id == job_id)
        with self._transaction(writes=True) as connection:
            # Each UPDATE re-checks the status, so a claim that slips in between is seen.
            cancelled = connection.execute(
                update(jobs)
                .where(mine, jobs.c.status == JobStatus.QUEUED.value)
                .values(
                    status=JobStatus.CANCELLED.value,
                    cancel_requested=True,
                    finished_at=now,
                    updated_at=now,
                )
            )
            if cancelled.rowcount == 0:
                connection.execute(
                    update(jobs)
                    .where(
                        mine,
                        jobs.c.status == JobStatus.RUNNING.value,
                        jobs.c.cancel_requested.is_(False),
                    )
                    .values(cancel_requested=True, updated_at=now)
                )
            row = connection.execute(select(jobs).where(mine)).mappings().first()
        return None if row is None else _job_record(row)

    def delete_job(self, tenant: str, job_id: str) -> bool:
        """Delete a job and its result (a running job is cancelled first; its worker's later
        writes are fenced off). False when there was no such job."""
        with self._transaction(writes=True) as connection:
            # The result goes with the row (ON DELETE CASCADE); a worker still running it
            # finds no row for its token, so heartbeat says None and finish writes nothing.
            deleted = connection.execute(
                delete(jobs).where(jobs.c.tenant == tenant, jobs.c.id == job_id)
            )
        return deleted.rowcount > 0

    def get_result(self, tenant: str, job_id: str) -> dict[str, Any] | None:
        """The stored ``schemas.Result`` JSON of a succeeded job, else None."""
        query = (
            select(results.c.result)
            .join(jobs, jobs.c.id == results.c.job_id)
            .where(jobs.c.tenant == tenant, jobs.c.id == job_id)
        )
        with self._transaction(writes=False) as connection:
            result: dict[str, Any] | None = connection.execute(query).scalar_one_or_none()
        return result

    def job_tenant(self, job_id: str) -> str | None:
        """Whose job ``job_id`` is, or None when there is none (a share token names a job, not
        a tenant)."""
        with self._transaction(writes=False) as connection:
            tenant: str | None = connection.execute(
                select(jobs.c.tenant).where(jobs.c.id == job_id)
            ).scalar_one_or_none()
        return tenant

    def get_replay(self, tenant: str, job_id: str) -> StoredReplay | None:
        """The replay page stored with a succeeded job's result, else None."""
        query = (
            select(results.c.replay, results.c.replay_version)
            .join(jobs, jobs.c.id == results.c.job_id)
            .where(jobs.c.tenant == tenant, jobs.c.id == job_id, results.c.replay.is_not(None))
        )
        with self._transaction(writes=False) as connection:
            row = connection.execute(query).first()
        return None if row is None else StoredReplay(bytes(row.replay), row.replay_version)

    def server_secret(self, name: str, nbytes: int = 32) -> bytes:
        """The secret ``name``, made (random, ``nbytes``) on first use and kept in the store, so
        that every API process and replica, before and after a restart, has the same one."""
        query = select(secrets_table.c.value).where(secrets_table.c.name == name)
        with self._transaction(writes=False) as connection:
            value = connection.execute(query).scalar_one_or_none()
        if value is None:
            try:
                with self._transaction(writes=True) as connection:
                    connection.execute(
                        insert(secrets_table).values(
                            name=name, value=secrets.token_hex(nbytes), created_at=utcnow()
                        )
                    )
            except IntegrityError:
                pass  # another process made it first: use theirs
            with self._transaction(writes=False) as connection:
                value = connection.execute(query).scalar_one()
        return bytes.fromhex(value)

    def count_by_status(self) -> dict[JobStatus, int]:
        """All tenants (for /metrics): jobs per status."""
        query = select(jobs.c.status, func.count()).group_by(jobs.c.status)
        with self._transaction(writes=False) as connection:
            counts = {JobStatus(status): n for status, n in connection.execute(query)}
        return {status: counts.get(status, 0) for status in JobStatus}

    # -- jobs (worker side, fenced by the lease token) --------------------------------------
    def claim_next(self, worker_id: str, lease_s: float, max_attempts: int) -> Claim | None:
        """Atomically take the oldest queued job, or a running one whose lease expired
        (attempts += 1, new token). A job past ``max_attempts`` is failed instead of claimed.
        Two workers never hold the same job (SKIP LOCKED on PostgreSQL; on SQLite the pick and
        the update run under BEGIN IMMEDIATE, the database's single write lock, and the UPDATE
        re-checks that the row is still claimable).

        A running job whose lease expired after a cancel was requested is marked cancelled
        rather than run again (the user asked it to stop, and its worker is gone).
        """
        claimable = or_(
            jobs.c.status == JobStatus.QUEUED.value,
            and_(jobs.c.status == JobStatus.RUNNING.value, jobs.c.lease_expires_at < utcnow()),
        )
        pick = (
            select(jobs.c.id, jobs.c.status, jobs.c.attempts, jobs.c.cancel_requested)
            .where(claimable)
            .order_by(jobs.c.created_at, jobs.c.id)
            .limit(1)
        )
        if self.backend == "postgresql":
            pick = pick.with_for_update(skip_locked=True)
        with self._transaction(writes=True) as connection:
            while True:
                candidate = connection.execute(pick).first()
                if candidate is None:
                    return None
                claim = self._take(
                    connection, candidate, claimable, worker_id, lease_s, max_attempts
                )
                if claim is not None:
                    return claim

    def claim(self, job_id: str, worker_id: str, lease_s: float, max_attempts: int) -> Claim | None:
        """Take the job a queue handed this worker (the procrastinate queue: it, not a lease,
        decides who runs a job): queued, or running under an earlier claim whose worker the
        queue found gone (that claim's token stops working). None when there is nothing to run:
        the job ended (succeeded, failed, cancelled), was deleted, was cancelled on its way
        here, or was failed now for ``max_attempts`` (the poison rule of :meth:`claim_next`).
        """
        claimable = (jobs.c.id == job_id) & jobs.c.status.in_(
            [JobStatus.QUEUED.value, JobStatus.RUNNING.value]
        )
        pick = select(jobs.c.id, jobs.c.status, jobs.c.attempts, jobs.c.cancel_requested).where(
            claimable
        )
        if self.backend == "postgresql":
            pick = pick.with_for_update()
        with self._transaction(writes=True) as connection:
            candidate = connection.execute(pick).first()
            if candidate is None:
                return None
            return self._take(connection, candidate, claimable, worker_id, lease_s, max_attempts)

    def _take(
        self,
        connection: Connection,
        candidate: Any,
        claimable: ColumnElement[bool],
        worker_id: str,
        lease_s: float,
        max_attempts: int,
    ) -> Claim | None:
        """Claim ``candidate`` (a picked row still matching ``claimable``): a new token and
        lease, attempts += 1; or settle it instead (cancelled: a running job whose cancel was
        requested; failed: ``max_attempts`` claims) and return None, as when it was taken
        between the pick and the update."""
        now = utcnow()
        this = (jobs.c.id == candidate.id) & claimable
        settled = {
            "finished_at": now,
            "updated_at": now,
            "lease_token": None,
            "lease_expires_at": None,
        }
        if candidate.status == JobStatus.RUNNING.value and candidate.cancel_requested:
            connection.execute(
                update(jobs).where(this).values(status=JobStatus.CANCELLED.value, **settled)
            )
            return None
        if candidate.attempts >= max_attempts:
            problem = problem_document(
                None,
                f"job {candidate.id} was claimed {candidate.attempts} times; its "
                "worker died each time",
                type_=WORKER_LOST_PROBLEM,
                title="Worker lost",
                extensions={"attempts": candidate.attempts},
            )
            connection.execute(
                update(jobs)
                .where(this)
                .values(status=JobStatus.FAILED.value, error=problem, **settled)
            )
            return None
        token = secrets.token_urlsafe(24)
        lease_expires_at = now + timedelta(seconds=lease_s)
        row = (
            connection.execute(
                update(jobs)
                .where(this)
                .values(
                    status=JobStatus.RUNNING.value,
                    attempts=jobs.c.attempts + 1,
                    worker_id=worker_id,
                    lease_token=token,
                    lease_expires_at=lease_expires_at,
                    lease_seconds=lease_s,
                    started_at=now,  # this claim's start: solve time is the last run's
                    updated_at=now,
                )
                .returning(*jobs.c)
            )
            .mappings()
            .first()
        )
        if row is None:
            return None
        return Claim(job=_job_record(row), token=token, lease_expires_at=lease_expires_at)

    def _fenced(self, token: str) -> ColumnElement[bool]:
        return (jobs.c.lease_token == token) & (jobs.c.status == JobStatus.RUNNING.value)

    def heartbeat(self, token: str, lease_s: float) -> LeaseAnswer:
        """Renew the lease: RENEWED to go on, CANCEL when a cancel was requested, LOST when the
        claim is gone (lease expired and re-claimed, job deleted): stop, write nothing."""
        with self._transaction(writes=True) as connection:
            row = connection.execute(
                update(jobs)
                .where(self._fenced(token))
                .values(
                    lease_expires_at=utcnow() + timedelta(seconds=lease_s),
                    lease_seconds=lease_s,
                )
                .returning(jobs.c.cancel_requested)
            ).first()
        return _lease_answer(row)

    def write_progress(self, token: str, progress: Progress) -> LeaseAnswer:
        """Store progress and renew the lease; same return as :meth:`heartbeat`.

        The lease is renewed by the length last granted (by the claim or the last heartbeat).
        A fraction is clamped to [0, 1]; a non-finite best objective is stored as None (JSON
        has no Infinity).
        """
        fraction = progress.fraction if math.isfinite(progress.fraction) else 0.0
        with self._transaction(writes=True) as connection:
            lease_s = connection.execute(
                select(jobs.c.lease_seconds).where(self._fenced(token))
            ).scalar_one_or_none()
            if lease_s is None:
                return LeaseAnswer.LOST
            now = utcnow()
            row = connection.execute(
                update(jobs)
                .where(self._fenced(token))
                .values(
                    progress_stage=progress.stage,
                    progress_fraction=min(1.0, max(0.0, fraction)),
                    progress_iteration=int(progress.iteration),
                    progress_best=_finite_or_none(progress.best_objective),
                    updated_at=now,
                    lease_expires_at=now + timedelta(seconds=lease_s),
                )
                .returning(jobs.c.cancel_requested)
            ).first()
        return _lease_answer(row)

    def finish(
        self,
        token: str,
        result: dict[str, Any],
        feasible: bool,
        replay: StoredReplay | None = None,
    ) -> bool:
        """Store the result (and its replay page) and mark succeeded, in one transaction;
        False (nothing written) when the claim is lost. At most one result per job, ever."""
        now = utcnow()
        try:
            with self._transaction(writes=True) as connection:
                job_id = connection.execute(
                    update(jobs)
                    .where(self._fenced(token))
                    .values(
                        status=JobStatus.SUCCEEDED.value,
                        feasible=feasible,
                        progress_fraction=1.0,
                        finished_at=now,
                        updated_at=now,
                        lease_token=None,
                        lease_expires_at=None,
                    )
                    .returning(jobs.c.id)
                ).scalar_one_or_none()
                if job_id is None:
                    return False
                connection.execute(
                    insert(results).values(
                        job_id=job_id,
                        result=result,
                        created_at=now,
                        replay=None if replay is None else replay.gzip_html,
                        replay_version=None if replay is None else replay.version,
                    )
                )
        except IntegrityError:
            # A result exists already: the schema's one-result rule; the flip rolled back.
            return False
        return True

    def _terminal(self, token: str, values: dict[str, Any]) -> bool:
        now = utcnow()
        with self._transaction(writes=True) as connection:
            changed = connection.execute(
                update(jobs)
                .where(self._fenced(token))
                .values(
                    finished_at=now,
                    updated_at=now,
                    lease_token=None,
                    lease_expires_at=None,
                    **values,
                )
            )
        return changed.rowcount > 0

    def fail(self, token: str, error: dict[str, Any]) -> bool:
        """Mark failed with an RFC 9457 problem body; False when the claim is lost."""
        return self._terminal(token, {"status": JobStatus.FAILED.value, "error": error})

    def mark_cancelled(self, token: str) -> bool:
        """The worker stopped on a cancel request; False when the claim is lost."""
        return self._terminal(token, {"status": JobStatus.CANCELLED.value})

    def release(self, token: str) -> bool:
        """Give a running job back to the queue (its worker is shutting down): queued again at
        once, this claim's attempt not counted; progress is kept. False when the claim is lost."""
        now = utcnow()
        with self._transaction(writes=True) as connection:
            changed = connection.execute(
                update(jobs)
                .where(self._fenced(token))
                .values(
                    status=JobStatus.QUEUED.value,
                    attempts=jobs.c.attempts - 1,
                    worker_id=None,
                    lease_token=None,
                    lease_expires_at=None,
                    updated_at=now,
                )
            )
        return changed.rowcount > 0

    def abandon(self, token: str) -> bool:
        """Put back a job whose worker died (the supervisor saw it go): queued again at once
        rather than after its lease, the attempt counted (``max_attempts`` still ends a job
        that kills every worker), its progress cleared so no dashboard shows a frozen one; a job
        whose cancel was requested is cancelled instead. False when the claim is lost."""
        now = utcnow()
        with self._transaction(writes=True) as connection:
            cancel = connection.execute(
                select(jobs.c.cancel_requested).where(self._fenced(token))
            ).scalar_one_or_none()
            if cancel is None:
                return False
            values: dict[str, Any] = (
                {"status": JobStatus.CANCELLED.value, "finished_at": now}
                if cancel
                else {
                    "status": JobStatus.QUEUED.value,
                    "progress_stage": None,
                    "progress_fraction": 0.0,
                    "progress_iteration": 0,
                    "progress_best": None,
                }
            )
            changed = connection.execute(
                update(jobs)
                .where(self._fenced(token))
                .values(
                    worker_id=None,
                    lease_token=None,
                    lease_expires_at=None,
                    updated_at=now,
                    **values,
                )
            )
        return changed.rowcount > 0

    def solve_time_histogram(
        self, buckets: tuple[float, ...]
    ) -> dict[JobStatus, tuple[list[int], float, int]]:
        """All tenants (for /metrics): per final status, the cumulative count of jobs whose last
        run (``finished_at - started_at``) took at most each bucket's seconds, the sum of those
        seconds and the count. Counted by the database at each call, so every API process
        reports the same numbers and no job is counted twice. Jobs that never ran (cancelled
        while queued) have no start and are left out."""
        if self.backend == "sqlite":
            seconds = (func.julianday(jobs.c.finished_at) - func.julianday(jobs.c.started_at)) * (
                86400.0
            )
        else:
            seconds = func.extract("epoch", jobs.c.finished_at - jobs.c.started_at)
        columns = [func.count(), func.coalesce(func.sum(seconds), 0.0)]
        columns += [func.sum(case((seconds <= bound, 1), else_=0)) for bound in buckets]
        query = (
            select(jobs.c.status, *columns)
            .where(jobs.c.started_at.is_not(None), jobs.c.finished_at.is_not(None))
            .where(jobs.c.status.in_([s.value for s in JobStatus if s.terminal]))
            .group_by(jobs.c.status)
        )
        out: dict[JobStatus, tuple[list[int], float, int]] = {}
        with self._transaction(writes=False) as connection:
            for status, count, total, *cumulative in connection.execute(query):
                out[JobStatus(status)] = (
                    [int(c or 0) for c in cumulative],
                    max(0.0, float(total or 0.0)),
                    int(count),
                )
        return out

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
        warnings: Sequence[str] = (),
    ) -> tuple[MeshRecord, bool]:
        """Store mesh bytes (already parsed and checked by the caller, with the ``warnings``
        of that parse); same bytes, same id
        (``mesh_`` + the first 32 hex digits of their sha256). Returns (mesh, created).

        The bytes decide the id: a second upload of the same bytes returns the first record,
        with the first upload's ``format`` and ``units``.
        """
        _check_length("tenant", tenant, TENANT_MAX)
        sha256 = hashlib.sha256(data).hexdigest()
        mesh_id = "mesh_" + sha256[:32]
        existing = self.get_mesh(tenant, mesh_id)
        if existing is not None:
            return existing, False
        row: dict[str, Any] = {
            "tenant": tenant,
            "id": mesh_id,
            "sha256": sha256,
            "format": format,
            "units": units,
            "triangles": int(triangles),
            "bbox": {"min": [float(v) for v in bbox_min], "max": [float(v) for v in bbox_max]},
            "size_bytes": len(data),
            "data": bytes(data),
            "created_at": utcnow(),
            "warnings": [str(w) for w in warnings],
        }
        try:
            with self._transaction(writes=True) as connection:
                connection.execute(insert(meshes).values(row))
        except IntegrityError:
            existing = self.get_mesh(tenant, mesh_id)
            if existing is None:
                raise
            return existing, False
        return _mesh_record(row), True

    def get_mesh(self, tenant: str, mesh_id: str) -> MeshRecord | None:
        """The mesh's record (no bytes), or None when this tenant has no such mesh."""
        columns = [c for c in meshes.c if c.name != "data"]
        query = select(*columns).where(meshes.c.tenant == tenant, meshes.c.id == mesh_id)
        with self._transaction(writes=False) as connection:
            row = connection.execute(query).mappings().first()
        return None if row is None else _mesh_record(row)

    def mesh_bytes(self, tenant: str, mesh_id: str) -> bytes | None:
        """The mesh file as uploaded, or None when this tenant has no such mesh."""
        query = select(meshes.c.data).where(meshes.c.tenant == tenant, meshes.c.id == mesh_id)
        with self._transaction(writes=False) as connection:
            data = connection.execute(query).scalar_one_or_none()
        return None if data is None else bytes(data)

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
        (created=False); the same id with another document raises :class:`IdempotencyConflict`.

        The document is (name, urdf, base_link, tip_link); ``summary`` is derived from it and
        not compared. The conflict raised is :class:`RobotConflict`, an IdempotencyConflict.
        """
        _check_length("tenant", tenant, TENANT_MAX)
        _check_length("robot_id", robot_id, ROBOT_ID_MAX)
        document_sha256 = canonical_sha256(
            {"name": name, "urdf": urdf, "base_link": base_link, "tip_link": tip_link}
        )
        row: dict[str, Any] = {
            "tenant": tenant,
            "id": robot_id,
            "name": name,
            "urdf": urdf,
            "base_link": base_link,
            "tip_link": tip_link,
            "summary": summary,
            "document_sha256": document_sha256,
            "created_at": utcnow(),
        }
        mine = (robots.c.tenant == tenant) & (robots.c.id == robot_id)
        try:
            with self._transaction(writes=True) as connection:
                found = connection.execute(select(robots).where(mine)).mappings().first()
                if found is None:
                    connection.execute(insert(robots).values(row))
        except IntegrityError:
            with self._transaction(writes=False) as connection:
                found = connection.execute(select(robots).where(mine)).mappings().first()
            if found is None:
                raise
        if found is None:
            return _robot_record({**row, "summary": json.loads(json.dumps(summary))}), True
        if found["document_sha256"] != document_sha256:
            raise RobotConflict(robot_id)
        return _robot_record(found), False

    def get_robot(self, tenant: str, robot_id: str) -> RobotRecord | None:
        """The tenant's custom robot, or None."""
        query = select(robots).where(robots.c.tenant == tenant, robots.c.id == robot_id)
        with self._transaction(writes=False) as connection:
            row = connection.execute(query).mappings().first()
        return None if row is None else _robot_record(row)

    def list_robots(self, tenant: str) -> list[RobotRecord]:
        """The tenant's custom robots, by id."""
        query = select(robots).where(robots.c.tenant == tenant).order_by(robots.c.id)
        with self._transaction(writes=False) as connection:
            rows = connection.execute(query).mappings().all()
        return [_robot_record(row) for row in rows]


def utcnow() -> datetime:
    """Aware UTC now (the store keeps every timestamp in UTC)."""
    from datetime import UTC

    return datetime.now(UTC)


__all__ = ["IdempotencyConflict", "RobotConflict", "Store", "utcnow"]
