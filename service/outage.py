"""One log line when a dependency stops answering, one when it is back: not one per attempt.

A worker polls the store every 0.2 s; while the database is down every poll fails, and a
traceback each time buried the log (3,397 lines in 20 s). :class:`OutageLog` turns a run of
failures into two lines: a warning at the first ("the store does not answer: <first line of the
error>; retrying"), an info when a call works again ("the store answers again after 12.3 s, 61
failed attempts"). Thread-safe: a worker's poll loop, heartbeat and progress writes share one.
"""

from __future__ import annotations

import logging
import threading
import time


def first_line(exc: BaseException) -> str:
    """The exception's type and the first line of its message (a driver's error is often many
    lines, with the SQL and a link to the library's docs)."""
    cause = getattr(exc, "orig", None) or exc
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0]}" if text else type(cause).__name__


class OutageLog:
    """Logs the start and the end of each outage of ``what`` on ``logger``."""

    def __init__(self, logger: logging.Logger, what: str) -> None:
        self.logger = logger
        self.what = what
        self._lock = threading.Lock()
        self._since: float | None = None
        self._failures = 0

    @property
    def down(self) -> bool:
        """True between a failure and the next success."""
        return self._since is not None

    def failed(self, exc: BaseException, doing: str = "") -> None:
        """A call failed: the first failure of an outage is logged, the rest only counted."""
        with self._lock:
            self._failures += 1
            if self._since is not None:
                return
            self._since = time.monotonic()
        during = f" ({doing})" if doing else ""
        self.logger.warning(
            "%s does not answer%s: %s; retrying, and saying so once it answers again",
            self.what,
            during,
            first_line(exc),
        )

    def succeeded(self) -> None:
        """A call worked: if an outage was on, log its end with its length."""
        with self._lock:
            if self._since is None:
                return
            lasted = time.monotonic() - self._since
            failures, self._since, self._failures = self._failures, None, 0
        self.logger.warning(
            "%s answers again after %.1f s (%d failed attempts)", self.what, lasted, failures
        )


__all__ = ["OutageLog", "first_line"]
