"""One API process: uvicorn serving the app on a socket its supervisor bound.

``cellplace serve`` binds the listening socket once and starts ``api_processes`` of these
(``python -m service.api.server``), each inheriting the socket; the kernel hands each new
connection to one of them, so the API uses as many cores as it has processes, and one that dies
is restarted by the supervisor (:mod:`service.supervisor`) while the others go on serving.

The settings come from the CELLPLACE_* environment the supervisor sets. The count of live local
workers, for ``/readyz``, comes from the supervisor through a shared memory page
(:class:`WorkerCount`): the workers are the supervisor's children, not this process's.
"""

from __future__ import annotations

import argparse
import gc
import mmap
import os
import socket
import struct
import sys
from types import FrameType

#: Layout of the shared page: one signed 64-bit count of live workers.
_COUNT = struct.Struct("=q")


class WorkerCount:
    """A count of live workers in a shared memory page (a memfd the supervisor created).

    The supervisor writes it (:meth:`set`) every time it looks at its workers; API processes
    read it (:meth:`get`) for ``/readyz``. One aligned 8-byte word: a read never sees half a
    write.
    """

    def __init__(self, fd: int | None = None) -> None:
        self.fd = os.memfd_create("cellplace-workers", 0) if fd is None else fd
        if fd is None:
            os.ftruncate(self.fd, mmap.PAGESIZE)
        self._map = mmap.mmap(self.fd, mmap.PAGESIZE)

    def set(self, count: int) -> None:
        _COUNT.pack_into(self._map, 0, count)

    def get(self) -> int:
        value: int = _COUNT.unpack_from(self._map, 0)[0]
        return value

    def close(self) -> None:
        self._map.close()
        os.close(self.fd)


def settle_heap() -> None:
    """Load what the API's first job admission needs, then freeze the heap for the GC.

    The engine's imports (numpy, scipy, pinocchio, coal, the catalog) leave ~100 000 objects
    that every full collection would scan again: measured 48 ms per gen-2 collection, which
    showed as the p99 of status polls. Frozen objects are never scanned; new garbage still is.
    Admitting one example job here also keeps the first client's POST from paying the imports.
    """
    from engine.boundary import build_problem
    from schemas.job import EXAMPLE_JOB, parse_job

    build_problem(parse_job(EXAMPLE_JOB))
    gc.collect()
    gc.freeze()


def main(argv: list[str] | None = None) -> int:
    """``python -m service.api.server``: serve the API on an inherited socket until SIGTERM."""
    parser = argparse.ArgumentParser(prog="python -m service.api.server", description=__doc__)
    parser.add_argument("--socket-fd", type=int, required=True, help="the listening socket")
    parser.add_argument(
        "--workers-fd", type=int, default=None, help="shared page with the live worker count"
    )
    parser.add_argument("--parent-pid", type=int, required=True, help="the supervisor's pid")
    parser.add_argument("--index", type=int, default=0, help="which API process this is")
    args = parser.parse_args(argv)

    import uvicorn

    from service.api.app import create_app
    from service.parent_watch import follow_parent
    from service.queue import open_queue
    from service.sandbox import DocumentSandbox
    from service.settings import Settings
    from service.store.store import Store

    settings = Settings()
    settings.configure_logging()
    sock = socket.socket(fileno=args.socket_fd)
    count = WorkerCount(args.workers_fd) if args.workers_fd is not None else None
    store = Store(settings.store_url(), timeout_s=settings.database_timeout_s)
    sandbox = DocumentSandbox(settings.sandbox_limits())
    sandbox.start()
    queue = open_queue(settings)
    app = create_app(
        settings,
        store,
        workers_alive=count.get if count is not None else None,
        sandbox=sandbox,
        queue=queue,
    )
    config = uvicorn.Config(app, log_level=settings.log_level, timeout_graceful_shutdown=10)
    server = uvicorn.Server(config)

    def stop(signum: int | None = None, frame: FrameType | None = None) -> None:
        server.should_exit = True

    follow_parent(args.parent_pid, stop, grace_s=15.0)
    settle_heap()
    try:
        server.run(sockets=[sock])
    finally:
        sandbox.close()
        queue.close()
        store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
