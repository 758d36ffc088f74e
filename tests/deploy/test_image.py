"""deploy/Dockerfile built for real (buildah on a Debian-made base, tests/deploy/image.py) and
the image run: its configuration, its user, numba's cache in it, a solve, and `cellplace serve`
answering, passing its own HEALTHCHECK, solving a job over HTTP and stopping on SIGTERM to its
PID 1 (tini) within the Kubernetes grace period with the job finished or handed back.

Measured on this project's 2-core machine: about 4.5 min on a new machine (the base image
55 s, the build 2.5-3.5 min, the checks 15 s). With the store at CELLPLACE_TEST_BUILDAH_ROOT
holding the base and the dependency layer (pyproject.toml and the lock unchanged) from an
earlier run: 40-60 s if nothing the image copies changed, about 2 min after a change to the
code or the README (the project's layers and numba's warm-up again).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import yaml

from deploy.warm_numba import catalog_as_urdf
from tests.deploy import image
from tests.deploy.image import Buildah
from tests.deploy.tools import debian_tool, need

#: A real image build (minutes): marked slow, and run only where CELLPLACE_IMAGE_TEST=1. On a
#: new machine it adds about 3.5 min, which would bring CI to about 13.5 of its 15 minutes.
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        os.environ.get("CELLPLACE_IMAGE_TEST") != "1",
        reason="the image build runs with CELLPLACE_IMAGE_TEST=1 (minutes; not in CI's budget)",
    ),
]

REPO = image.REPO
EXAMPLES = REPO / "examples"
API_KEY = "image-smoke-key-0123456789"
UID = 10001


@pytest.fixture(scope="module")
def built() -> Iterator[tuple[Buildah, str]]:
    """(buildah, build output) of deploy/Dockerfile, built once for this module."""
    b = need(image.open_buildah, need(debian_tool, "buildah"))
    debootstrap = need(debian_tool, "debootstrap")
    with image.store_lock():
        base = need(image.ensure_base_image, b, debootstrap)
        log = image.STORE / "last-build.log"
        output = image.build(b, base, log)
        yield b, output
        b.run("rm", "--all", check=False)


@pytest.fixture
def container(built: tuple[Buildah, str]) -> Iterator[str]:
    b, _ = built
    name = b.run("from", "--quiet", image.IMAGE).stdout.strip()
    yield name
    b.run("rm", name, check=False)


def run_in(
    b: Buildah, container: str, *command: str, volumes: tuple[str, ...] = (), timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    mounts = [arg for v in volumes for arg in ("--volume", v)]
    return b.run(
        "run", "--isolation", "chroot", *mounts, container, "--", *command, timeout=timeout
    )


def test_the_build_installs_from_the_lock_and_warms_numba(built: tuple[Buildah, str]) -> None:
    """The steps ran (or were taken from the layer cache, inputs unchanged) as written."""
    _, output = built
    steps = [line for line in output.splitlines() if " STEP " in line or line.startswith("STEP ")]
    assert any("pip install --no-cache-dir -c requirements.lock -r runtime.txt" in s for s in steps)
    assert any("warm_numba.py examples" in s for s in steps)
    ran = [line for line in output.splitlines() if line.startswith("warm_numba: ")]
    assert all(": exit 0 in " in line for line in ran), ran  # when not from the cache


def test_the_image_configuration(built: tuple[Buildah, str]) -> None:
    b, _ = built
    config = b.inspect_image(image.IMAGE)["Docker"]["config"]
    assert config["User"] == f"{UID}:{UID}"
    assert config["Entrypoint"] == ["tini", "--", "cellplace"]
    assert config["Cmd"] == ["serve"]
    assert "8000/tcp" in config["ExposedPorts"]
    health = config["Healthcheck"]["Test"]
    assert health[0] == "CMD" and "/healthz" in " ".join(health)
    env = dict(item.split("=", 1) for item in config["Env"])
    assert env["NUMBA_CPU_NAME"] == "generic" and env["CELLPLACE_HOST"] == "0.0.0.0"


def test_the_user_owns_numbas_cache_and_not_the_code(
    built: tuple[Buildah, str], container: str
) -> None:
    b, _ = built
    script = (
        'id -u; test -w "$NUMBA_CACHE_DIR" && echo cache-writable; '
        "test -w /opt/cellplace/lib && echo code-writable; "
        'find "$NUMBA_CACHE_DIR" -name "*.nbi" | wc -l'
    )
    out = run_in(b, container, "sh", "-c", script).stdout.split()
    assert out[0] == str(UID)
    assert "cache-writable" in out and "code-writable" not in out
    assert int(out[-1]) >= 20  # the kernels' cache indexes


def test_a_solve_in_the_image_loads_every_kernel_from_the_image(
    built: tuple[Buildah, str], container: str
) -> None:
    """`cellplace solve` of the box seam (the solve, the replay, the programs) writes nothing to
    numba's cache: every kernel it runs was compiled at build time."""
    b, _ = built
    script = (
        "touch /tmp/before && sleep 1 && "
        "cellplace solve /examples/paper_box_seam.json --out /tmp/out --quiet && "
        'echo new-cache-files $(find "$NUMBA_CACHE_DIR" -type f -newer /tmp/before | wc -l) && '
        "ls /tmp/out"
    )
    t0 = time.monotonic()
    done = run_in(b, container, "sh", "-c", script, volumes=(f"{EXAMPLES}:/examples:ro",))
    took = time.monotonic() - t0
    assert done.stdout.startswith("feasible:"), done.stdout + done.stderr
    assert "new-cache-files 0" in done.stdout, done.stdout
    assert "result.json" in done.stdout and "replay.html" in done.stdout
    assert took < 30, took


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tini_of(process: subprocess.Popen[str]) -> int:
    """The pid of the container's PID 1 (tini) below the `buildah run` process."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        for pid in image.descendants(process.pid):
            if image.command_line(pid)[:1] == ["/usr/bin/tini"]:
                return pid
        time.sleep(0.2)
    raise AssertionError("no tini below buildah run")


def test_serve_in_the_image_passes_its_healthcheck_solves_and_stops_on_sigterm(
    built: tuple[Buildah, str], container: str, tmp_path: Path
) -> None:
    b, _ = built
    data = tmp_path / "data"
    data.mkdir()
    shutil.chown(data, UID, UID)
    port = _free_port()
    env = {
        "CELLPLACE_HOST": "127.0.0.1",  # chroot isolation shares this machine's network
        "CELLPLACE_PORT": str(port),
        "CELLPLACE_API_KEYS": API_KEY,
        "CELLPLACE_WORKERS": "1",
    }
    env_args = [arg for k, v in env.items() for arg in ("--env", f"{k}={v}")]
    # The image's own entry point and command: tini -- cellplace serve.
    config = b.inspect_image(image.IMAGE)["Docker"]["config"]
    command = config["Entrypoint"] + config["Cmd"]
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        server = subprocess.Popen(
            b.command(
                "run",
                "--isolation",
                "chroot",
                *env_args,
                "--volume",
                f"{data}:/var/lib/cellplace",
                container,
                "--",
                *command,
            ),
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            assert server.poll() is None, log.read_text()
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.3)

        # The HEALTHCHECK exactly as the image declares it, inside the container.
        health = config["Healthcheck"]["Test"][1:]
        checked = b.run(
            "run", "--isolation", "chroot", "--env", f"CELLPLACE_PORT={port}", container, "--",
            *health, check=False, timeout=60,
        )  # fmt: skip
        assert checked.returncode == 0, checked.stderr

        # A job over HTTP, then SIGTERM to PID 1 while it runs (a robot from URDF whose wrist
        # is off the UR structure: the numerical IK, about 1.5 s of solving).
        job = json.loads((EXAMPLES / "paper_box_seam.json").read_text())
        job["robot"] = {
            "urdf": catalog_as_urdf("ur5", wrist_offset_m=0.02),
            "base_link": "base_link",
            "tip_link": "tool0",
        }
        headers = {"X-API-Key": API_KEY}
        created = httpx.post(f"{url}/v1/jobs", json=job, headers=headers, timeout=30)
        assert created.status_code == 202, created.text
        job_id = created.json()["id"]
        status = ""
        deadline = time.monotonic() + 60
        while status not in ("running", "succeeded") and time.monotonic() < deadline:
            status = httpx.get(f"{url}/v1/jobs/{job_id}", headers=headers, timeout=5).json()[
                "status"
            ]
            time.sleep(0.05)
        assert status in ("running", "succeeded"), status

        grace = yaml.safe_load(
            (REPO / "deploy" / "kubernetes" / "worker.yaml").read_text().split("---")[0]
        )["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
        t0 = time.monotonic()
        os.kill(_tini_of(server), signal.SIGTERM)
        server.wait(timeout=grace)
        stopped_after = time.monotonic() - t0
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    output = log.read_text()
    assert "cellplace: stopped" in output, output[-3000:]
    assert stopped_after < grace
    with sqlite3.connect(data / "cellplace.db") as db:
        (final,) = db.execute("SELECT status FROM jobs WHERE id = ?", (job_id,)).fetchone()
    # Finished within the drain period, or given back to the queue: never left running.
    assert final in ("succeeded", "queued"), final
