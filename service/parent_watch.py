"""A child process of the service follows its parent: when the parent is gone, so is the child.

``cellplace serve`` supervises its API processes and workers, and each API process its document
parsers. A parent that is killed outright (``kill -9``, the OOM killer) cannot stop its children,
so each child watches for itself: :func:`follow_parent` starts a daemon thread that polls
``os.getppid()`` (the kernel re-parents an orphan, so the value changes the moment the parent
dies) and calls ``on_gone``; a child that has not exited ``grace_s`` later is ended with
``os._exit``. (``PR_SET_PDEATHSIG`` would be immediate, but it fires when the *thread* that
started the child ends, and the API starts parsers from its request threads, which come and go.)
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable

log = logging.getLogger("cellplace.parent")

#: How often a child looks at its parent, seconds.
POLL_S = 0.25


def follow_parent(
    parent_pid: int,
    on_gone: Callable[[], None] = lambda: None,
    *,
    grace_s: float = 5.0,
    exit_code: int = 0,
) -> threading.Thread:
    """Watch ``parent_pid`` from a daemon thread; see the module docstring.

    Args:
        parent_pid: the pid this process's parent had when it started this process.
        on_gone: called once (on the watch thread) when the parent is gone, e.g. to stop
            gracefully: give a job back to the queue, stop serving.
        grace_s: how long after ``on_gone`` the process may still run before ``os._exit``.
        exit_code: the status of that exit.

    Returns:
        The watch thread (started). If the parent is already gone, ``on_gone`` runs on it at
        once.
    """

    def watch() -> None:
        stop = threading.Event()
        while os.getppid() == parent_pid:
            stop.wait(POLL_S)
        log.warning("parent process %d is gone; stopping (pid %d)", parent_pid, os.getpid())
        try:
            on_gone()
        finally:
            stop.wait(grace_s)
            os._exit(exit_code)

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread


__all__ = ["follow_parent"]
