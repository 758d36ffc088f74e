"""Shared fixtures of the service tests: a real store on SQLite and on PostgreSQL.

* ``pg_url`` (session): URL of a fresh PostgreSQL database, ``cellplace_t_<random hex>``, created
  from a connection to ``test`` at 127.0.0.1:5432 (override with ``CELLPLACE_TEST_PG_URL``) and
  dropped at the end of the session. It holds the store's schema (migrated once). Without
  PostgreSQL the tests that use it skip, unless ``CI=true``: then they fail.
* ``store_url`` (per test, parametrised ``sqlite`` / ``postgresql``): URL of a migrated store
  with no rows. SQLite: a new file in ``tmp_path``; PostgreSQL: the session database, emptied.
* ``store``: a :class:`~service.store.Store` on ``store_url``, closed after the test.

Select one backend with ``-k sqlite`` or ``-k postgresql``.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine

from service.queue.procrastinate_queue import ProcrastinateQueue
from service.sandbox import DocumentSandbox, SandboxLimits
from service.settings import Settings
from service.store import Store
from tests.postgres import IN_CI, fresh_database
from tests.service.serving import Server

STORE_TABLES = ("results", "jobs", "meshes", "robots", "secrets")
"""The store's tables, children before parents (the order rows are deleted in)."""


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """A fresh, uniquely named PostgreSQL database with the store's schema and the queue's
    (procrastinate's tables), as ``cellplace migrate`` leaves it, for this session."""
    with fresh_database("cellplace_t_") as url:
        store = Store(url)
        store.migrate()
        store.close()
        queue = ProcrastinateQueue(Settings(database_url=url))
        queue.migrate()
        queue.close()
        yield url


@pytest.fixture(scope="session")
def _sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A migrated SQLite file, copied for each test (faster than migrating each time)."""
    path = tmp_path_factory.mktemp("store-template") / "cellplace.db"
    store = Store(f"sqlite:///{path}")
    store.migrate()
    store.close()  # the last connection to close checkpoints the WAL into the file
    return path


QUEUE_TABLES = ("procrastinate_jobs", "procrastinate_workers")
"""procrastinate's tables with rows of a test's jobs and workers (applied by `cellplace
migrate` and by ``pg_url``; a database migrated by the store alone lacks them)."""


def _empty_postgres(url: str) -> None:
    engine = create_engine(url)
    try:
        with engine.begin() as connection:
            for table in STORE_TABLES:
                connection.exec_driver_sql(f"DELETE FROM {table}")
            for table in QUEUE_TABLES:
                if connection.exec_driver_sql(f"SELECT to_regclass('{table}')").scalar():
                    connection.exec_driver_sql(f"TRUNCATE {table} CASCADE")
    finally:
        engine.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def store_url(request: pytest.FixtureRequest, tmp_path: Path, _sqlite_template: Path) -> str:
    """URL of a migrated, empty store on each backend."""
    if request.param == "sqlite":
        path = tmp_path / "cellplace.db"
        shutil.copyfile(_sqlite_template, path)
        return f"sqlite:///{path}"
    url: str = request.getfixturevalue("pg_url")
    _empty_postgres(url)
    return url


@pytest.fixture
def store(store_url: str) -> Iterator[Store]:
    """A store on ``store_url`` (migrated, empty), closed after the test."""
    opened = Store(store_url)
    try:
        yield opened
    finally:
        opened.close()


@pytest.fixture(scope="session")
def sandbox() -> Iterator[DocumentSandbox]:
    """One document sandbox for the tests' apps (its processes start once, ~1-5 s)."""
    shared = DocumentSandbox(SandboxLimits(processes=2))
    try:
        yield shared
    finally:
        shared.close()


@pytest.fixture
def servers() -> Iterator[list[Server]]:
    """The ``cellplace serve`` processes a test starts (:func:`tests.service.serving.start`),
    killed with all their children after it."""
    started: list[Server] = []
    yield started
    for server in started:
        server.kill()


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    """A headless Chromium (Debian's, driven by Playwright), shared by the session's page tests.

    Installed by :func:`tests.service.browser.chromium_executable` where it is missing. Each test
    opens its own context (``browser.new_context(offline=True)`` for the offline checks).
    """
    from tests.service.browser import chromium_executable, launch_args

    try:
        executable = chromium_executable()
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        if IN_CI:
            pytest.fail(f"no browser for the page tests: {exc} (CI=true: they must run)")
        pytest.skip(f"no browser for the page tests: {exc}")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(
            executable_path=executable, headless=True, args=launch_args()
        )
        try:
            yield chromium
        finally:
            chromium.close()
