"""The durable store on real SQLite and real PostgreSQL (every test runs on both backends).

Races are real: threads, each with its own pooled connection, hit the database at once. Leases
are made to run out by granting ``lease_s=0`` (expired the moment they are granted), so no test
waits for a clock.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
from collections import Counter
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import Any, TypeVar

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, text

from service.store import IdempotencyConflict, JobStatus, LeaseAnswer, Progress, Store
from service.store.store import WORKER_LOST_PROBLEM, RobotConflict, canonical_sha256, new_ulid
from service.store.tables import is_store_object, metadata

T = TypeVar("T")


def job_spec(n: int = 0, **extra: Any) -> dict[str, Any]:
    """A small job document (the store does not validate specs; the API does)."""
    return {
        "name": f"seam {n}",
        "robot": {"id": "ur5e"},
        "part": {"box": {"size": [0.4, 0.3, 0.02]}},
        "path": {"frames": [{"position": [0.0, 0.0, float(n)], "quat_wxyz": [1, 0, 0, 0]}]},
        **extra,
    }


def create(store: Store, tenant: str = "acme", n: int = 0, key: str | None = None) -> str:
    job, created = store.create_job(
        tenant, job_spec(n), name=f"seam {n}", robot_id="ur5e", idempotency_key=key
    )
    assert created
    return job.id


def race(workers: int, action: Callable[[int], T]) -> list[T]:
    """Run ``action(i)`` on ``workers`` threads released together; their results, in order."""
    barrier = threading.Barrier(workers)
    out: list[Any] = [None] * workers
    errors: list[BaseException] = []

    def run(i: int) -> None:
        try:
            barrier.wait()
            out[i] = action(i)
        except Exception as exc:
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(workers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if errors:
        raise errors[0]
    return out


def count_rows(url: str, sql: str, **params: Any) -> int:
    engine = create_engine(url)
    try:
        with engine.connect() as connection:
            return int(connection.execute(text(sql), params).scalar_one())
    finally:
        engine.dispose()


def expire_lease() -> None:
    """Let the wall clock move past a lease granted with ``lease_s=0``."""
    time.sleep(0.002)


# -- schema ------------------------------------------------------------------------------------
def test_migrate_is_idempotent_and_the_schema_matches_the_tables(
    store: Store, store_url: str
) -> None:
    store.migrate()
    store.migrate()
    engine = create_engine(store_url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(
                connection, opts={"compare_type": True, "include_name": is_store_object}
            )
            assert compare_metadata(context, metadata) == []
            assert connection.execute(text("SELECT version_num FROM alembic_version")).all() == [
                ("0003",)
            ]
    finally:
        engine.dispose()


def test_a_fresh_database_is_migrated_from_nothing(tmp_path: Any) -> None:
    path = tmp_path / "sub" / "dir" / "cellplace.db"  # the data directory does not exist yet
    store = Store(f"sqlite:///{path}")
    store.migrate()
    assert store.ping()
    assert store.count_by_status() == dict.fromkeys(JobStatus, 0)
    store.close()
    assert path.exists()


def test_sqlite_connections_use_wal_foreign_keys_and_a_busy_timeout(tmp_path: Any) -> None:
    store = Store(f"sqlite:///{tmp_path / 'c.db'}")
    store.migrate()
    with store._engine.connect() as connection:  # the pragmas are per connection
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert int(connection.exec_driver_sql("PRAGMA busy_timeout").scalar_one()) >= 1000
    store.close()


def test_unsupported_url_says_what_is_supported() -> None:
    with pytest.raises(ValueError, match=r"sqlite.*postgresql"):
        Store("mysql://root@localhost/x")


def test_ping_is_false_when_the_database_does_not_answer() -> None:
    store = Store("postgresql+psycopg://root@127.0.0.1:1/nothing?connect_timeout=2")
    assert store.ping() is False
    store.close()


# -- jobs: API side ----------------------------------------------------------------------------
def test_job_lifecycle_queued_running_succeeded(store: Store, store_url: str) -> None:
    spec = job_spec(1)
    job, created = store.create_job("acme", spec, name="seam 1", robot_id="ur5e")
    assert created
    assert job.id.startswith("job_") and len(job.id) == 30
    assert job.status is JobStatus.QUEUED and job.attempts == 0 and not job.cancel_requested
    assert job.spec == spec and job.spec_sha256 == canonical_sha256(spec)
    assert job.created_at.tzinfo is not None and job.created_at.utcoffset() == timedelta(0)
    assert store.get_job("acme", job.id) == job
    assert store.get_result("acme", job.id) is None

    claim = store.claim_next("worker-1", lease_s=30, max_attempts=3)
    assert claim is not None and claim.job.id == job.id
    assert claim.job.status is JobStatus.RUNNING and claim.job.attempts == 1
    assert claim.job.started_at is not None and claim.lease_expires_at > claim.job.started_at
    assert store.claim_next("worker-2", lease_s=30, max_attempts=3) is None  # nothing else

    assert store.heartbeat(claim.token, lease_s=30) is LeaseAnswer.RENEWED
    assert store.write_progress(claim.token, Progress("sumt", 0.25, 7, 3.5)) is LeaseAnswer.RENEWED
    running = store.get_job("acme", job.id)
    assert running is not None
    assert running.progress == Progress(
        stage="sumt", fraction=0.25, iteration=7, best_objective=3.5
    )

    result = {"feasible": True, "objective": 1.25, "placement": {"x": 0.5}}
    assert store.finish(claim.token, result, feasible=True) is True
    done = store.get_job("acme", job.id)
    assert done is not None
    assert done.status is JobStatus.SUCCEEDED and done.feasible is True
    assert done.finished_at is not None and done.finished_at >= done.started_at  # type: ignore[operator]
    assert done.finished_at.tzinfo is not None
    assert store.get_result("acme", job.id) == result

    # The claim is spent: nothing more is written under its token.
    assert store.finish(claim.token, {"feasible": False}, feasible=False) is False
    assert store.heartbeat(claim.token, lease_s=30) is LeaseAnswer.LOST
    assert store.fail(claim.token, {"type": "about:blank"}) is False
    assert store.get_result("acme", job.id) == result
    assert count_rows(store_url, "SELECT count(*) FROM results") == 1


def test_progress_is_kept_json_safe(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    assert (
        store.write_progress(claim.token, Progress("screen", 1.5, 2, float("inf")))
        is LeaseAnswer.RENEWED
    )
    job = store.get_job("acme", job_id)
    assert job is not None and job.progress.fraction == 1.0 and job.progress.best_objective is None


def test_worker_failure_stores_the_problem(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    problem = {"type": "https://cellplace.dev/problems/solve-error", "title": "x", "detail": "y"}
    assert store.fail(claim.token, problem) is True
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.FAILED and job.error == problem
    assert store.get_result("acme", job_id) is None


def test_timestamps_round_trip_in_utc(store: Store) -> None:
    before = datetime.now(UTC)
    job_id = create(store)
    job = store.get_job("acme", job_id)
    assert job is not None
    assert before <= job.created_at <= datetime.now(UTC)
    assert job.created_at.tzinfo == UTC and job.updated_at == job.created_at


def test_same_idempotency_key_and_body_returns_the_same_job(store: Store) -> None:
    first, created = store.create_job(
        "acme", job_spec(1), name="seam 1", robot_id="ur5e", idempotency_key="k-1"
    )
    assert created
    reordered = dict(reversed(list(job_spec(1).items())))  # same document, other key order
    again, created_again = store.create_job(
        "acme", reordered, name="seam 1", robot_id="ur5e", idempotency_key="k-1"
    )
    assert not created_again and again == first
    assert len(store.list_jobs("acme").items) == 1


def test_same_idempotency_key_with_another_body_conflicts(store: Store) -> None:
    first, _ = store.create_job(
        "acme", job_spec(1), name=None, robot_id="ur5e", idempotency_key="k"
    )
    with pytest.raises(IdempotencyConflict) as info:
        store.create_job("acme", job_spec(2), name=None, robot_id="ur5e", idempotency_key="k")
    assert info.value.job_id == first.id and info.value.key == "k"
    assert first.id in str(info.value)
    # Keys are per tenant: another tenant's "k" is a different job.
    other, created = store.create_job(
        "globex", job_spec(2), name=None, robot_id="ur5e", idempotency_key="k"
    )
    assert created and other.id != first.id


def test_concurrent_identical_requests_make_one_job(store: Store) -> None:
    outcomes = race(
        8,
        lambda _i: store.create_job(
            "acme", job_spec(3), name="seam 3", robot_id="ur5e", idempotency_key="retry-me"
        ),
    )
    assert {job.id for job, _created in outcomes} == {outcomes[0][0].id}
    assert sum(created for _job, created in outcomes) == 1
    assert len(store.list_jobs("acme").items) == 1


def test_overlong_idempotency_key_and_non_json_spec_are_refused(store: Store) -> None:
    with pytest.raises(ValueError, match="idempotency_key"):
        store.create_job("acme", job_spec(), name=None, robot_id="ur5e", idempotency_key="k" * 256)
    with pytest.raises(ValueError):
        store.create_job("acme", job_spec(x=float("nan")), name=None, robot_id="ur5e")
    assert store.list_jobs("acme").items == []


def test_tenants_see_only_their_own_jobs(store: Store) -> None:
    job_id = create(store, "acme")
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    assert store.finish(claim.token, {"feasible": True}, feasible=True)

    assert store.get_job("globex", job_id) is None
    assert store.get_result("globex", job_id) is None
    assert store.list_jobs("globex").items == []
    assert store.request_cancel("globex", job_id) is None
    assert store.delete_job("globex", job_id) is False
    # ... and A's job is untouched by B's attempts.
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.SUCCEEDED
    assert store.get_result("acme", job_id) == {"feasible": True}


def test_tenant_b_cannot_cancel_a_queued_job_of_a(store: Store) -> None:
    job_id = create(store, "acme")
    assert store.request_cancel("globex", job_id) is None
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.QUEUED and not job.cancel_requested


def test_pagination_newest_first_across_pages_with_a_status_filter(store: Store) -> None:
    ids = [create(store, "acme", n) for n in range(7)]
    create(store, "globex", 99)  # another tenant's job never shows
    for job_id in ids[1::2]:  # 3 of the 7 become cancelled
        store.request_cancel("acme", job_id)
    records = {job_id: store.get_job("acme", job_id) for job_id in ids}
    newest_first = sorted(ids, key=lambda i: (records[i].created_at, i), reverse=True)  # type: ignore[union-attr]

    def collect(status: JobStatus | None, limit: int) -> tuple[list[str], int]:
        seen: list[str] = []
        cursor: str | None = None
        pages = 0
        while True:
            page = store.list_jobs("acme", status=status, limit=limit, cursor=cursor)
            pages += 1
            assert len(page.items) <= limit
            seen.extend(job.id for job in page.items)
            if page.next_cursor is None:
                return seen, pages
            cursor = page.next_cursor

    assert collect(None, 3) == (newest_first, 3)
    assert collect(None, 7) == (newest_first, 1)  # exactly one full page: no empty page after
    queued = [i for i in newest_first if i not in ids[1::2]]
    assert collect(JobStatus.QUEUED, 2) == (queued, 2)
    cancelled = [i for i in newest_first if i in ids[1::2]]
    assert collect(JobStatus.CANCELLED, 1) == (cancelled, 3)
    assert store.list_jobs("acme", status=JobStatus.SUCCEEDED).items == []


@pytest.mark.parametrize(
    "cursor",
    ["not-a-cursor!", "", "Zm9v", "x" * 500, "MjAyNC0wMS0wMXxqb2Jf"],  # last: "2024-01-01|job_"
)
def test_a_bad_cursor_is_a_value_error_naming_the_cursor(store: Store, cursor: str) -> None:
    create(store)
    with pytest.raises(ValueError, match="cursor"):
        store.list_jobs("acme", cursor=cursor)


def test_cancel_of_a_queued_job_is_immediate(store: Store) -> None:
    job_id = create(store)
    job = store.request_cancel("acme", job_id)
    assert job is not None and job.status is JobStatus.CANCELLED and job.finished_at is not None
    assert store.claim_next("w", lease_s=30, max_attempts=3) is None
    assert store.request_cancel("acme", job_id) == job  # terminal: unchanged
    assert store.request_cancel("acme", "job_nothing") is None


def test_cancel_of_a_running_job_asks_its_worker(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    job = store.request_cancel("acme", job_id)
    assert job is not None and job.status is JobStatus.RUNNING and job.cancel_requested
    assert store.heartbeat(claim.token, lease_s=30) is LeaseAnswer.CANCEL
    assert store.write_progress(claim.token, Progress("sumt", 0.5, 3, 2.0)) is LeaseAnswer.CANCEL
    assert store.mark_cancelled(claim.token) is True
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.CANCELLED and job.finished_at is not None
    assert store.finish(claim.token, {"feasible": True}, feasible=True) is False
    assert store.get_result("acme", job_id) is None


def test_cancel_of_a_finished_job_changes_nothing(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None and store.finish(claim.token, {"feasible": False}, feasible=False)
    before = store.get_job("acme", job_id)
    assert store.request_cancel("acme", job_id) == before
    assert before is not None and before.feasible is False


def test_a_cancelled_job_whose_worker_died_is_not_run_again(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=0, max_attempts=3)
    assert claim is not None
    store.request_cancel("acme", job_id)
    expire_lease()
    assert store.claim_next("w2", lease_s=30, max_attempts=3) is None
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.CANCELLED


def test_delete_removes_the_job_and_its_result(store: Store, store_url: str) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None and store.finish(claim.token, {"feasible": True}, feasible=True)
    assert store.delete_job("acme", job_id) is True
    assert store.get_job("acme", job_id) is None and store.get_result("acme", job_id) is None
    assert count_rows(store_url, "SELECT count(*) FROM results") == 0  # ON DELETE CASCADE
    assert store.delete_job("acme", job_id) is False


def test_deleting_a_running_job_fences_off_its_worker(store: Store, store_url: str) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    assert store.delete_job("acme", job_id) is True
    assert store.heartbeat(claim.token, lease_s=30) is LeaseAnswer.LOST
    assert store.write_progress(claim.token, Progress("sumt", 0.9, 9, 1.0)) is LeaseAnswer.LOST
    assert store.finish(claim.token, {"feasible": True}, feasible=True) is False
    assert store.mark_cancelled(claim.token) is False
    assert count_rows(store_url, "SELECT count(*) FROM results") == 0


def test_count_by_status_covers_every_status_and_tenant(store: Store) -> None:
    create(store, "acme", 1)
    create(store, "globex", 2)
    cancelled = create(store, "acme", 3)
    store.request_cancel("acme", cancelled)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    counts = store.count_by_status()
    assert counts == {
        JobStatus.QUEUED: 1,
        JobStatus.RUNNING: 1,
        JobStatus.SUCCEEDED: 0,
        JobStatus.FAILED: 0,
        JobStatus.CANCELLED: 1,
    }


# -- jobs: worker side -------------------------------------------------------------------------
def test_claims_take_the_oldest_job_first(store: Store) -> None:
    ids = [create(store, "acme", n) for n in range(3)]
    claimed = []
    for _ in ids:
        claim = store.claim_next("w", lease_s=30, max_attempts=3)
        assert claim is not None
        claimed.append(claim.job.id)
    assert claimed == ids


def test_racing_workers_claim_every_job_exactly_once(store_url: str) -> None:
    # Two stores (two pools, as two worker processes would have) and 8 threads over 40 jobs.
    stores = [Store(store_url), Store(store_url)]
    try:
        ids = {create(stores[0], "acme", n) for n in range(40)}

        def drain(i: int) -> list[tuple[str, str]]:
            store = stores[i % 2]
            taken = []
            while (claim := store.claim_next(f"w{i}", lease_s=60, max_attempts=3)) is not None:
                taken.append((claim.job.id, claim.token))
            return taken

        taken = [pair for per_worker in race(8, drain) for pair in per_worker]
        per_job = Counter(job_id for job_id, _token in taken)
        assert set(per_job) == ids and set(per_job.values()) == {1}
        assert len({token for _job_id, token in taken}) == len(ids)
        counts = stores[0].count_by_status()
        assert counts[JobStatus.RUNNING] == 40 and counts[JobStatus.QUEUED] == 0
    finally:
        for store in stores:
            store.close()


def _drain_in_child(store: Store, worker: str, out: Any) -> None:
    taken = []
    while (claim := store.claim_next(worker, lease_s=60, max_attempts=3)) is not None:
        taken.append(claim.job.id)
    out.put(taken)


@pytest.mark.slow
def test_worker_processes_forked_from_a_used_store_claim_every_job_exactly_once(
    store: Store,
) -> None:
    # The parent's pool holds a connection when it forks; each child must open its own.
    ids = {create(store, "acme", n) for n in range(24)}
    context = multiprocessing.get_context("fork")
    out = context.Queue()
    children = [
        context.Process(target=_drain_in_child, args=(store, f"p{i}", out)) for i in range(3)
    ]
    for child in children:
        child.start()
    taken = [job_id for _ in children for job_id in out.get(timeout=60)]
    for child in children:
        child.join(timeout=60)
        assert child.exitcode == 0
    assert sorted(taken) == sorted(ids)
    assert store.count_by_status()[JobStatus.RUNNING] == 24  # the parent's pool still works


def test_racing_finishers_of_one_job_leave_exactly_one_result(store: Store, store_url: str) -> None:
    job_id = create(store)
    claim = store.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None
    outcomes = race(6, lambda i: store.finish(claim.token, {"by": i}, feasible=True))
    assert sorted(outcomes) == [False] * 5 + [True]
    assert count_rows(store_url, "SELECT count(*) FROM results WHERE job_id = :j", j=job_id) == 1


def test_an_expired_lease_is_claimed_again_and_the_old_token_is_fenced(
    store: Store, store_url: str
) -> None:
    job_id = create(store)
    first = store.claim_next("dead-worker", lease_s=0, max_attempts=3)
    assert first is not None
    expire_lease()
    second = store.claim_next("live-worker", lease_s=30, max_attempts=3)
    assert second is not None and second.job.id == job_id
    assert second.token != first.token
    assert second.job.attempts == 2 and second.job.status is JobStatus.RUNNING
    # started_at is this run's start, so the solve time is the last run's.
    assert first.job.started_at is not None and second.job.started_at is not None
    assert second.job.started_at >= first.job.started_at

    # The first worker comes back from the dead: every write bounces off the fence.
    assert store.heartbeat(first.token, lease_s=30) is LeaseAnswer.LOST
    assert store.write_progress(first.token, Progress("sumt", 0.5, 1, 9.0)) is LeaseAnswer.LOST
    assert store.finish(first.token, {"by": "dead"}, feasible=True) is False
    assert store.fail(first.token, {"type": "about:blank"}) is False
    assert store.mark_cancelled(first.token) is False

    assert store.finish(second.token, {"by": "live"}, feasible=True) is True
    assert store.get_result("acme", job_id) == {"by": "live"}
    assert count_rows(store_url, "SELECT count(*) FROM results") == 1


def test_a_live_lease_is_not_claimed_and_heartbeats_keep_it(store: Store) -> None:
    create(store)
    claim = store.claim_next("w", lease_s=0, max_attempts=3)
    assert claim is not None
    assert (
        store.heartbeat(claim.token, lease_s=30) is LeaseAnswer.RENEWED
    )  # renewed before anyone re-claimed
    expire_lease()
    assert store.claim_next("w2", lease_s=30, max_attempts=3) is None
    # Progress renews by the last length granted (30 s), not by the claim's 0 s.
    assert store.write_progress(claim.token, Progress("sumt", 0.1, 1, None)) is LeaseAnswer.RENEWED
    expire_lease()
    assert store.claim_next("w2", lease_s=30, max_attempts=3) is None


def test_a_job_whose_workers_keep_dying_fails_as_worker_lost(store: Store) -> None:
    job_id = create(store)
    tokens = []
    for attempt in (1, 2):
        claim = store.claim_next(f"w{attempt}", lease_s=0, max_attempts=2)
        assert claim is not None and claim.job.attempts == attempt
        tokens.append(claim.token)
        expire_lease()
    other = create(store, n=1)  # a healthy job behind the poison one

    claim = store.claim_next("w3", lease_s=30, max_attempts=2)
    assert claim is not None and claim.job.id == other  # the poison job is failed, not claimed
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.FAILED and job.attempts == 2
    assert job.error is not None and job.error["type"] == WORKER_LOST_PROBLEM
    assert "claimed 2 times; its worker died each time" in job.error["detail"]
    assert all(store.finish(token, {}, feasible=True) is False for token in tokens)
    assert store.claim_next("w4", lease_s=30, max_attempts=2) is None


# -- meshes and robots ---------------------------------------------------------------------------
def test_meshes_are_content_addressed_per_tenant(store: Store) -> None:
    data = b"solid cube\nendsolid cube\n" * 10
    args: dict[str, Any] = {
        "format": "stl",
        "units": "mm",
        "triangles": 12,
        "bbox_min": (0.0, 0.0, 0.0),
        "bbox_max": (10.0, 20.0, 30.0),
    }
    mesh, created = store.put_mesh("acme", data, **args)
    assert created and mesh.id.startswith("mesh_") and len(mesh.id) == 5 + 32
    assert mesh.sha256.startswith(mesh.id.removeprefix("mesh_"))
    assert mesh.size_bytes == len(data) and mesh.bbox_max == (10.0, 20.0, 30.0)
    again, created_again = store.put_mesh("acme", data, **args)
    assert not created_again and again == mesh
    assert store.get_mesh("acme", mesh.id) == mesh
    assert store.mesh_bytes("acme", mesh.id) == data

    other, _ = store.put_mesh("acme", data + b" ", **args)
    assert other.id != mesh.id
    # Tenant B sees none of A's meshes, and its own upload of the same bytes is its own record.
    assert store.get_mesh("globex", mesh.id) is None and store.mesh_bytes("globex", mesh.id) is None
    theirs, created_b = store.put_mesh("globex", data, **args)
    assert created_b and theirs.id == mesh.id and theirs.tenant == "globex"


def test_concurrent_uploads_of_one_mesh_store_it_once(store: Store) -> None:
    data = bytes(range(256)) * 40
    outcomes = race(
        6,
        lambda _i: store.put_mesh(
            "acme",
            data,
            format="stl",
            units="m",
            triangles=1,
            bbox_min=(0.0, 0.0, 0.0),
            bbox_max=(1.0, 1.0, 1.0),
        ),
    )
    assert len({mesh.id for mesh, _ in outcomes}) == 1
    assert sum(created for _, created in outcomes) == 1


def test_custom_robots_same_document_is_idempotent_another_conflicts(store: Store) -> None:
    urdf = "<robot name='arm'><link name='base'/></robot>"
    args: dict[str, Any] = {
        "name": "arm",
        "urdf": urdf,
        "base_link": "base",
        "tip_link": "tool0",
        "summary": {"joints": 6, "reach_m": 0.85},
    }
    robot, created = store.put_robot("acme", "arm-1", **args)
    assert created and robot.summary == {"joints": 6, "reach_m": 0.85}
    again, created_again = store.put_robot("acme", "arm-1", **args)
    assert not created_again and again == robot
    with pytest.raises(IdempotencyConflict) as info:
        store.put_robot("acme", "arm-1", **{**args, "tip_link": "flange"})
    assert isinstance(info.value, RobotConflict) and "arm-1" in str(info.value)
    store.put_robot("acme", "arm-0", **args)
    assert [r.id for r in store.list_robots("acme")] == ["arm-0", "arm-1"]
    assert store.get_robot("acme", "arm-1") == robot

    # Tenant B: sees nothing of A's, and may use the same id for another document.
    assert store.get_robot("globex", "arm-1") is None and store.list_robots("globex") == []
    theirs, created_b = store.put_robot("globex", "arm-1", **{**args, "tip_link": "flange"})
    assert created_b and theirs.tip_link == "flange"
    assert store.get_robot("acme", "arm-1") == robot


# -- durability ----------------------------------------------------------------------------------
def test_a_reopened_store_has_every_job_and_result(store_url: str) -> None:
    first = Store(store_url)
    queued = create(first, "acme", 1)
    done = create(first, "acme", 2)
    claim = first.claim_next("w", lease_s=30, max_attempts=3)
    assert claim is not None and claim.job.id == queued
    assert first.finish(claim.token, {"feasible": True}, feasible=True)
    running_spec = first.get_job("acme", done)
    first.close()

    reopened = Store(store_url)
    reopened.migrate()  # a restart migrates again: a no-op
    try:
        assert reopened.get_result("acme", queued) == {"feasible": True}
        assert reopened.get_job("acme", done) == running_spec
        claim = reopened.claim_next("w2", lease_s=30, max_attempts=3)
        assert claim is not None and claim.job.id == done
    finally:
        reopened.close()


def test_ulids_are_time_ordered_crockford_base32() -> None:
    earlier = new_ulid()
    time.sleep(0.002)
    later = new_ulid()
    assert len(earlier) == 26 and set(earlier) <= set("0123456789ABCDEFGHJKMNPQRSTVWXYZ")
    assert earlier[:10] < later[:10]  # the first 10 digits are the millisecond clock


def test_release_gives_a_running_job_back_without_counting_the_attempt(store: Store) -> None:
    job, _ = store.create_job("t1", {"a": 1}, name=None, robot_id="ur5e")
    claim = store.claim_next("w1", 30.0, 3)
    assert claim is not None and claim.job.id == job.id and claim.job.attempts == 1
    assert store.release(claim.token) is True
    back = store.get_job("t1", job.id)
    assert back is not None and back.status is JobStatus.QUEUED and back.attempts == 0
    assert store.release(claim.token) is False  # the old token is spent
    assert store.finish(claim.token, {"x": 1}, True) is False
    again = store.claim_next("w2", 30.0, 3)
    assert again is not None and again.job.id == job.id and again.job.attempts == 1
    assert again.token != claim.token


def test_status_reads_and_listings_leave_the_job_document_out(store: Store) -> None:
    spec = {"part": {"mesh": {"data_base64": "QUJD" * 1000}}}
    job, _ = store.create_job("t1", spec, name="big", robot_id="ur5e")
    assert store.get_job("t1", job.id).spec == spec  # type: ignore[union-attr]
    light = store.get_job("t1", job.id, with_spec=False)
    assert light is not None and light.spec is None
    assert light.status is JobStatus.QUEUED and light.spec_sha256 == job.spec_sha256
    (listed,) = store.list_jobs("t1").items
    assert listed.id == job.id and listed.spec is None
    claim = store.claim_next("w", 30.0, 3)
    assert claim is not None and claim.job.spec == spec  # the worker gets the document


# -- a worker seen dying, and the solve-time histogram ----------------------------------------
def test_an_abandoned_job_is_queued_at_once_with_its_attempt_counted(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("dying-worker", lease_s=600, max_attempts=2)
    assert claim is not None
    assert store.write_progress(claim.token, Progress("sumt", 0.5, 7, 3.0)) is LeaseAnswer.RENEWED
    assert store.abandon(claim.token)
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.QUEUED and job.attempts == 1
    assert job.progress.stage is None and job.progress.iteration == 0  # nothing frozen shown
    assert store.abandon(claim.token) is False  # the old token is fenced off
    again = store.claim_next("next-worker", lease_s=600, max_attempts=2)
    assert again is not None and again.job.attempts == 2
    assert store.abandon(again.token)
    # Two claims were used up: the next claim fails the job rather than run it a third time.
    assert store.claim_next("third-worker", lease_s=600, max_attempts=2) is None
    failed = store.get_job("acme", job_id)
    assert failed is not None and failed.status is JobStatus.FAILED


def test_an_abandoned_job_whose_cancel_was_requested_is_cancelled(store: Store) -> None:
    job_id = create(store)
    claim = store.claim_next("dying-worker", lease_s=600, max_attempts=3)
    assert claim is not None
    assert store.request_cancel("acme", job_id) is not None
    assert store.abandon(claim.token)
    job = store.get_job("acme", job_id)
    assert job is not None and job.status is JobStatus.CANCELLED


def test_solve_time_histogram_counts_last_runs_by_outcome(store: Store) -> None:
    buckets = (0.5, 60.0)
    assert store.solve_time_histogram(buckets) == {}
    for n, outcome in enumerate(("succeeded", "failed", "succeeded")):
        create(store, n=n)
        claim = store.claim_next("w", lease_s=600, max_attempts=3)
        assert claim is not None
        if outcome == "succeeded":
            assert store.finish(claim.token, {"n": n}, feasible=True)
        else:
            assert store.fail(claim.token, {"type": "about:blank", "title": "x", "status": 500})
    create(store, n=9)  # queued, never run: not counted
    histogram = store.solve_time_histogram(buckets)
    assert set(histogram) == {JobStatus.SUCCEEDED, JobStatus.FAILED}
    cumulative, total, count = histogram[JobStatus.SUCCEEDED]
    assert count == 2 and cumulative == [2, 2] and 0.0 <= total < 1.0
    assert histogram[JobStatus.FAILED][2] == 1
