"""A client generated from the served contract works, with and without keys.

openapi-python-client (the generator most Python users reach for) writes a client from an open
service's ``/openapi.json``; the client is imported and used against real servers (uvicorn on a
free port, in a thread):

* the open service, with the generator's plain ``Client`` and no key at all: list robots,
  create a job, get it;
* a keyed service, with ``AuthenticatedClient(token=key)``, which sends
  ``Authorization: Bearer <key>``; the same key in ``X-API-Key`` (the client's
  ``auth_header_name``) reaches the same tenant, and no key is a 401 problem.

The generator's post hooks (ruff, to tidy the code it writes) are switched off: the code is
imported, not read. openapi-python-client types every operation that lists security as taking an
``AuthenticatedClient`` even where ``{}`` makes the key optional (its issue #1372); at run time
a plain ``Client`` is what an open service needs, and that is what is tested.
"""

from __future__ import annotations

import importlib
import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from pydantic import SecretStr

from schemas.job import EXAMPLE_JOB
from service.api.app import create_app
from service.api.auth import tenant_of_key
from service.settings import Settings
from service.store import Store

KEY = "generated-client-key-1"
#: The generated package's name (unique, so it cannot shadow anything installed).
PACKAGE = "cellplace_generated_client"

pytestmark = pytest.mark.slow  # one generation, two servers and their sandboxes: about 6 s here


class ServerThread:
    """``app`` served by uvicorn on a free port of 127.0.0.1, in a thread of this process."""

    def __init__(self, app: FastAPI) -> None:
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._socket.bind(("127.0.0.1", 0))
        host, port = self._socket.getsockname()
        self.url = f"http://{host}:{port}"
        config = uvicorn.Config(app, log_level="warning", lifespan="on")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [self._socket]}, daemon=True
        )

    def __enter__(self) -> ServerThread:
        self._thread.start()
        deadline = time.monotonic() + 30.0
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"uvicorn did not start on {self.url}")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=30.0)
        self._socket.close()


@pytest.fixture(scope="module")
def open_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerThread, Store]]:
    """An open service (no keys), for the module: the contract's source and the first server."""
    yield from _serve(tmp_path_factory.mktemp("open") / "open.db", Settings(api_keys=[]))


@pytest.fixture
def keyed_server(tmp_path: Path) -> Iterator[tuple[ServerThread, Store]]:
    yield from _serve(tmp_path / "keyed.db", Settings(api_keys=[SecretStr(KEY)]))


def _serve(path: Path, settings: Settings) -> Iterator[tuple[ServerThread, Store]]:
    store = Store(f"sqlite:///{path}")
    store.migrate()
    try:
        with ServerThread(create_app(settings, store)) as server:
            yield server, store
    finally:
        store.close()


def generate_client(document: dict[str, Any], where: Path) -> ModuleType:
    """Run openapi-python-client on ``document`` into ``where`` and import the package."""
    (where / "openapi.json").write_text(json.dumps(document), encoding="utf-8")
    (where / "config.json").write_text(
        json.dumps({"package_name_override": PACKAGE, "post_hooks": []}), encoding="utf-8"
    )
    generated = subprocess.run(
        [
            sys.executable,
            "-m",
            "openapi_python_client",
            "generate",
            "--path",
            str(where / "openapi.json"),
            "--meta",
            "none",
            "--output-path",
            str(where / PACKAGE),
            "--config",
            str(where / "config.json"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    output = generated.stdout + generated.stderr
    assert generated.returncode == 0, output
    # The generator warns about what it could not express and generates the rest anyway.
    assert "warning" not in output.lower(), output
    sys.path.insert(0, str(where))
    return importlib.import_module(PACKAGE)


@pytest.fixture(scope="module")
def client_package(
    open_server: tuple[ServerThread, Store], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ModuleType]:
    """The client generated from the open service's own /openapi.json; unloaded after."""
    server, _ = open_server
    document = httpx.get(f"{server.url}/openapi.json", timeout=10.0).json()
    assert {} in document["paths"]["/v1/jobs"]["post"]["security"]  # the key is optional
    where = tmp_path_factory.mktemp("generated")
    try:
        yield generate_client(document, where)
    finally:
        sys.path.remove(str(where))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


def api(package: ModuleType, name: str) -> Any:
    """A module of the generated package (``api.jobs.create_job``, ``models``)."""
    return importlib.import_module(f"{package.__name__}.{name}")


def test_a_generated_client_calls_an_open_service_without_a_key(
    client_package: ModuleType, open_server: tuple[ServerThread, Store]
) -> None:
    server, store = open_server
    models = api(client_package, "models")
    client = client_package.Client(base_url=server.url, raise_on_unexpected_status=True)

    robots = api(client_package, "api.robots.list_robots").sync(client=client)
    assert isinstance(robots, models.RobotList)
    assert "ur5e" in [robot.id for robot in robots.items]

    created = api(client_package, "api.jobs.create_job").sync_detailed(
        client=client, body=models.Job.from_dict(EXAMPLE_JOB)
    )
    assert created.status_code == 202, created.content
    job = created.parsed
    assert isinstance(job, models.JobResource) and job.status.value == "queued"
    got = api(client_package, "api.jobs.get_job").sync(job.id, client=client)
    assert isinstance(got, models.JobResource) and got.id == job.id
    assert store.get_job("public", job.id) is not None


def test_a_generated_authenticated_client_calls_a_keyed_service(
    client_package: ModuleType, keyed_server: tuple[ServerThread, Store]
) -> None:
    server, store = keyed_server
    models = api(client_package, "models")
    create_job = api(client_package, "api.jobs.create_job")
    get_job = api(client_package, "api.jobs.get_job")
    bearer = client_package.AuthenticatedClient(
        base_url=server.url, token=KEY, raise_on_unexpected_status=True
    )

    robots = api(client_package, "api.robots.list_robots").sync(client=bearer)
    assert isinstance(robots, models.RobotList) and robots.items
    created = create_job.sync_detailed(client=bearer, body=models.Job.from_dict(EXAMPLE_JOB))
    assert created.status_code == 202, created.content
    job = created.parsed
    assert store.get_job(tenant_of_key(KEY), job.id) is not None
    assert get_job.sync(job.id, client=bearer).id == job.id

    # The same key in X-API-Key (the client's header made the service's other one): same tenant.
    header = client_package.AuthenticatedClient(
        base_url=server.url, token=KEY, prefix="", auth_header_name="X-API-Key"
    )
    assert get_job.sync(job.id, client=header).id == job.id

    # Without a key the keyed service refuses (the open document the client was generated from
    # lists no 401, hence the status and not a parsed problem).
    anonymous = get_job.sync_detailed(job.id, client=client_package.Client(base_url=server.url))
    assert anonymous.status_code == 401
    problem = json.loads(anonymous.content)
    assert problem["type"].endswith("/unauthorized") and problem["errors"][0]["field"]
