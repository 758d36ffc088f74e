"""The document sandbox: a parser that crashes, spins or hogs memory costs a 422, not the API."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator

import pytest

from service.sandbox import (
    DocumentSandbox,
    SandboxBusy,
    SandboxFailure,
    SandboxLimits,
    TaskRefused,
)

TASKS = "tests.service.sandbox_tasks"


@pytest.fixture
def sandbox() -> Iterator[DocumentSandbox]:
    box = DocumentSandbox(
        SandboxLimits(processes=1, memory_mb=256, cpu_s=2.0, wall_s=5.0, queue_wait_s=0.2),
        tasks=TASKS,
    )
    try:
        yield box
    finally:
        box.close()


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split()[2] != "Z"
    except OSError:
        return False


def test_a_task_gets_its_arguments_and_blob_and_stdout_noise_does_not_corrupt_the_wire(
    sandbox: DocumentSandbox,
) -> None:
    answer = sandbox.call("echo", {"x": [1, "two"]}, b"\x00" * 1000)
    assert answer == {"args": {"x": [1, "two"]}, "blob_length": 1000}
    assert sandbox.call("echo", {})["blob_length"] is None


def test_a_refusal_names_its_field(sandbox: DocumentSandbox) -> None:
    with pytest.raises(TaskRefused) as refused:
        sandbox.call("refuse", {})
    assert (refused.value.field, refused.value.message) == ("urdf", "not a robot")


def test_a_crash_is_a_failure_and_the_next_task_gets_a_new_process(
    sandbox: DocumentSandbox,
) -> None:
    first = sandbox.call("pid", {})["pid"]
    with pytest.raises(SandboxFailure, match="segmentation fault"):
        sandbox.call("segfault", {})
    assert not alive(first)
    assert sandbox.call("pid", {})["pid"] != first


def test_a_parser_that_spins_is_stopped_by_its_cpu_limit(sandbox: DocumentSandbox) -> None:
    t0 = time.monotonic()
    with pytest.raises(SandboxFailure, match="CPU time"):
        sandbox.call("spin", {})
    assert time.monotonic() - t0 < 5.0
    assert sandbox.call("echo", {})["blob_length"] is None


def test_a_parser_that_waits_is_stopped_by_its_wall_clock_limit() -> None:
    box = DocumentSandbox(SandboxLimits(processes=1, wall_s=0.5), tasks=TASKS)
    try:
        box.call("pid", {})  # started and warm: the limit is the task's alone
        t0 = time.monotonic()
        with pytest.raises(SandboxFailure, match=r"longer than 0\.5 s"):
            box.call("sleep", {"seconds": 30})
        assert time.monotonic() - t0 < 3.0
    finally:
        box.close()


def test_a_parser_that_takes_too_much_memory_is_refused(sandbox: DocumentSandbox) -> None:
    with pytest.raises(SandboxFailure, match="256 MiB"):
        sandbox.call("hog", {"chunks": 8})  # 512 MiB against a 256 MiB budget
    assert sandbox.call("hog", {"chunks": 1}) == {"held": 1}


def test_beyond_its_processes_a_call_is_busy_after_the_queue_wait(
    sandbox: DocumentSandbox,
) -> None:
    sandbox.call("pid", {})
    sleeper = threading.Thread(target=sandbox.call, args=("sleep", {"seconds": 1.5}))
    sleeper.start()
    time.sleep(0.3)
    t0 = time.monotonic()
    with pytest.raises(SandboxBusy) as busy:
        sandbox.call("pid", {})
    assert 0.15 < time.monotonic() - t0 < 1.0
    assert busy.value.retry_after_s >= 1
    sleeper.join()
    assert sandbox.call("echo", {})["blob_length"] is None


def test_children_stop_with_close_and_with_their_parent(tmp_path: object) -> None:
    box = DocumentSandbox(SandboxLimits(processes=1), tasks=TASKS)
    pid = box.call("pid", {})["pid"]
    box.close()
    assert not alive(pid)
    with pytest.raises(SandboxFailure, match="closed"):
        box.call("pid", {})

    # A parent killed with SIGKILL cannot clean up: its children go by PR_SET_PDEATHSIG.
    script = textwrap.dedent(
        f"""
        import sys, time
        from service.sandbox import DocumentSandbox, SandboxLimits
        box = DocumentSandbox(SandboxLimits(processes=1), tasks={TASKS!r})
        print(box.call("pid", {{}})["pid"], flush=True)
        time.sleep(60)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    assert alive(child)
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 5.0
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(child)
    assert os.getpid() != child
