"""The ``cellplace`` command line: solve a job file, list the robot catalog, run the service and
submit jobs to it.

- ``cellplace solve JOB.json``: solve in this process, write DIR/result.json, the 3D replay
  page DIR/replay.html, the robot programs DIR/programs/ and the job as solved, DIR/job.json.
- ``cellplace program RESULT.json --format krl``: one robot program from a stored result.
- ``cellplace robots``: the robot catalog.
- ``cellplace serve``: the HTTP API processes and local worker processes, supervised
  (:mod:`service.supervisor`).
- ``cellplace submit JOB.json [--wait]``: send a job to a running service, follow it, write
  DIR/result.json and DIR/replay.html (the page the service stored).
- ``cellplace demo [JOB.json]``: start the service (as ``serve`` would, on a free local port),
  submit the job over HTTP, follow it to its end, write DIR/result.json, and stop the service
  (or keep it running with ``--keep-serving``): the whole product on the embedded default.

Exit codes of ``solve`` and ``submit --wait``: 0 feasible (or feasible when subdivided),
3 infeasible (the diagnosis is printed and written to result.json), 2 invalid input (the message
names the field), 1 any other failure (``submit``: the service cannot be reached, refused the
key, the job failed in the solver or was cancelled).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from schemas.job import Job
    from schemas.result import Result
    from service.queue import JobQueue
    from service.settings import Settings
    from service.store.store import Store

#: Longest drain period `cellplace worker --drain-s` takes (a stop that waits longer is a hang).
MAX_DRAIN_S = 3600.0
EXIT_FEASIBLE = 0
EXIT_FAILURE = 1
EXIT_INVALID = 2
EXIT_INFEASIBLE = 3

#: ``cellplace submit`` talks to this service unless --url or CELLPLACE_URL says otherwise.
DEFAULT_URL = "http://127.0.0.1:8000"


class _StderrProgress:
    """Progress lines on stderr, at most a few per second, so a long solve shows it is alive."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.last = 0.0
        self.t0 = time.monotonic()

    def __call__(self, stage: str, fraction: float, iteration: int, best: float | None) -> None:
        now = time.monotonic()
        if self.quiet or now - self.last < 0.25:
            return
        self.last = now
        best_s = "-" if best is None else f"{best:.6g}"
        print(
            f"[{now - self.t0:6.1f}s] {stage}: iteration {iteration}, objective {best_s}",
            file=sys.stderr,
            flush=True,
        )


def _read_job_file(path: Path) -> bytes | None:
    """The job file's bytes, or None after saying on stderr why it cannot be read."""
    try:
        return path.read_bytes()
    except OSError as exc:
        print(f"error: cannot read job file {path}: {exc.strerror}", file=sys.stderr)
        return None


def _solve(args: argparse.Namespace) -> int:
    from engine import solve_job
    from engine.errors import InvalidJob
    from schemas.job import parse_job

    path = Path(args.job)
    raw = _read_job_file(path)
    if raw is None:
        return EXIT_INVALID
    try:
        job = parse_job(raw)
        result = solve_job(job, progress=_StderrProgress(args.quiet))
    except InvalidJob as exc:
        print(f"error: invalid job: {exc}", file=sys.stderr)
        return EXIT_INVALID

    out = Path(args.out)
    code = _report_result(result, out, _replay_page(job, result))
    (out / "job.json").write_text(job.model_dump_json(indent=2))
    _write_programs(job, result, out / "programs")
    return code


def _write_programs(job: Job, result: Result, folder: Path) -> None:
    """Every program the result can be written as (default options), into ``folder``; a
    subdivided result's pieces each get theirs. Problems are warnings: the result stands."""
    from engine.boundary import resolve_robot
    from engine.export.programs import ProgramOptions, formats_for, write_programs

    try:
        robot = resolve_robot(job)
        names = formats_for(robot, result)
        pieces = range(len(result.subpaths)) if result.status == "subdivided" else [None]
        written = []
        for piece in pieces:  # one motion plan per piece, every format written from it
            for name, files in write_programs(
                job, result, robot, names, ProgramOptions(piece=piece)
            ).items():
                for f in files:
                    _save(folder, f.name, f.data)
                written.append(name)
    except Exception as exc:
        print(f"warning: the robot programs could not be written: {exc}", file=sys.stderr)
        return
    if written:
        print(f"wrote {folder}/ ({', '.join(dict.fromkeys(written))})")


def _save(folder: Path, name: str, data: bytes) -> Path:
    """Write ``data`` as ``folder/name``; ``name`` may have folders (VAL3) but never leaves
    ``folder``."""
    target = (folder / name).resolve()
    if not target.is_relative_to(folder.resolve()):
        raise ValueError(f"program file '{name}' would be written outside {folder}")
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(data)
    return target


def _program(args: argparse.Namespace) -> int:
    """``cellplace program RESULT.json --format F``: one program from a stored result."""
    from engine.boundary import resolve_robot
    from engine.errors import InvalidJob
    from engine.export.programs import ProgramOptions, ProgramUnavailable, write_program
    from schemas.job import parse_job
    from schemas.result import Result

    result_path = Path(args.result)
    job_path = Path(args.job) if args.job else result_path.parent / "job.json"
    out = Path(args.out) if args.out else result_path.parent / "programs"
    raw = _read_job_file(job_path)
    if raw is None:
        return EXIT_INVALID
    try:
        result = Result.model_validate_json(result_path.read_bytes())
    except (OSError, ValueError) as exc:
        print(f"error: cannot read the result {result_path}: {exc}", file=sys.stderr)
        return EXIT_INVALID
    try:
        job = parse_job(raw)
        options = ProgramOptions(
            approach_m=args.approach_mm / 1000.0, blend_m=args.blend_mm / 1000.0, piece=args.piece
        )
        files = write_program(job, result, resolve_robot(job), args.format, options)
    except ProgramUnavailable as exc:
        print(f"error: {exc.field}: {exc.detail}", file=sys.stderr)
        return EXIT_INVALID
    except (InvalidJob, ValueError) as exc:
        print(f"error: invalid job or options: {exc}", file=sys.stderr)
        return EXIT_INVALID
    for f in files:
        print(f"wrote {_save(out, f.name, f.data)}")
    return EXIT_FEASIBLE


def _replay_page(job: Job, result: Result) -> str | None:
    """The replay page of a solve in this process (None, with a warning, if it cannot be
    drawn: the result is what matters)."""
    from engine.export.replay import render_replay

    try:
        return render_replay(job, result).html
    except Exception as exc:
        print(f"warning: the replay page could not be drawn: {exc}", file=sys.stderr)
        return None


def _report_result(result: Result, out: Path, replay_html: str | None = None) -> int:
    """Write out/result.json (and out/replay.html), print the summary; the exit code of the
    result's status."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(result.model_dump_json(indent=2))
    if replay_html is not None:
        (out / "replay.html").write_text(replay_html, encoding="utf-8")
    p = result.placement
    print(f"{result.status}: {result.message}")
    if p is not None:
        print(
            f"placement: x={p.x:.4f} y={p.y:.4f} z={p.z:.4f} m, roll={p.roll:.4f} "
            f"pitch={p.pitch:.4f} yaw={p.yaw:.4f} rad (R = Rz(yaw) Ry(pitch) Rx(roll))"
        )
    b, f, c = result.branch, result.objective, result.certificate
    if b is not None and f is not None and c is not None:
        print(
            f"branch {b.index} ({b.name}), objective f_m = {f.manipulability:.6g}, "
            f"certificate: {'passed' if c.passed else 'FAILED'} on {c.samples_checked} samples"
        )
    for v in result.diagnosis[:10]:
        print(f"  - {v.constraint}: {v.message}")
    for s in result.subpaths:
        print(
            f"  subpath frames {s.first_frame}-{s.last_frame}: "
            f"{'feasible' if s.feasible else 'infeasible'}"
        )
    print(f"wrote {out / 'result.json'} ({result.timings.total_s:.2f} s)")
    if replay_html is not None:
        print(f"wrote {out / 'replay.html'} (open it in a browser; it needs no network)")
    return EXIT_FEASIBLE if result.status in ("feasible", "subdivided") else EXIT_INFEASIBLE


def _robots(args: argparse.Namespace) -> int:
    from engine.robots.catalog import describe, robot_ids

    rows = [describe(r) for r in robot_ids()]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'id':<18} {'name':<36} {'joints':>6} {'reach m':>8}")
    for row in rows:
        joints = row["joints"]
        assert isinstance(joints, list)
        print(f"{row['id']:<18} {row['name']:<36} {len(joints):>6} {row['reach']:>8.3f}")
    return 0


# ------------------------------------------------------------------------------------ serve

#: Connections the listening socket holds while no API process accepts them (at start, or
#: while one restarts).
LISTEN_BACKLOG = 2048

#: Host names that reach only this machine (an open service may bind to these alone).
LOOPBACK_NAMES = ("localhost", "localhost.localdomain", "ip6-localhost")


def is_loopback(host: str) -> bool:
    """True when ``host`` (a name or an address) is reachable only from this machine."""
    import ipaddress

    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _bind(host: str, port: int) -> Any:
    """A bound TCP socket for the API (bound here, before uvicorn, so ``--port 0`` works and the
    printed URL names the port actually taken)."""
    import socket

    family, kind, proto, _, address = socket.getaddrinfo(
        host.strip("[]"), port, type=socket.SOCK_STREAM
    )[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


def _url_of(sock: Any) -> str:
    import socket

    host, port = sock.getsockname()[:2]
    return f"http://[{host}]:{port}" if sock.family == socket.AF_INET6 else f"http://{host}:{port}"


def _open_store(settings: Settings) -> Store | None:
    """The migrated store of ``settings``, or None after saying on stderr why it cannot open."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import SQLAlchemyError

    from service.store.store import Store

    url = settings.store_url()
    try:
        shown = make_url(url).render_as_string(hide_password=True)
    except SQLAlchemyError:
        print(f"error: CELLPLACE_DATABASE_URL is not a database URL: {url!r}", file=sys.stderr)
        return None
    try:
        if settings.database_url is None:
            settings.data_dir.mkdir(parents=True, exist_ok=True)
        store = Store(url, timeout_s=settings.database_timeout_s)
        store.migrate()
    except (ValueError, OSError, SQLAlchemyError) as exc:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        print(f"error: cannot open the store {shown}: {reason}", file=sys.stderr)
        return None
    return store


def _open_queue(settings: Settings) -> JobQueue | None:
    """The service's queue with its schema applied (procrastinate's tables on PostgreSQL), or
    None after saying on stderr why it cannot open."""
    from service.queue import open_queue

    try:
        queue = open_queue(settings)
        queue.migrate()
    except Exception as exc:  # ValueError (queue and store disagree) or the database's own
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"error: cannot open the job queue ({settings.queue}): {reason}", file=sys.stderr)
        return None
    return queue


def _settings(flags: dict[str, Any]) -> Settings | None:
    """The settings from CELLPLACE_* overridden by the flags given, or None after saying on
    stderr which setting is wrong."""
    from pydantic import ValidationError

    from service.settings import Settings

    try:
        return Settings(**{k: v for k, v in flags.items() if v is not None})
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        print(
            f"error: setting {field}: {first['msg']} (flag --{field.replace('_', '-')} or "
            f"CELLPLACE_{field.upper()})",
            file=sys.stderr,
        )
        return None


def _shown(url: str) -> str:
    """A store URL as it may be printed: the password hidden."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def _until_signalled(supervisor: Any, banner: str) -> None:
    """Start ``supervisor``, print ``banner``, run until SIGTERM or SIGINT, then stop it in
    order (API processes finish their requests, workers their jobs or give them back)."""
    import signal
    import threading

    # The signals only mark the wish to stop; the main thread then stops the children.
    stop_requested = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop_requested.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        supervisor.start()
        print(banner, flush=True)
        while not stop_requested.wait(0.5):
            pass
    finally:
        supervisor.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _serve(args: argparse.Namespace) -> int:
    from service.supervisor import Supervisor

    if args.api_only and args.workers:
        print("error: --api-only runs no workers; drop --workers", file=sys.stderr)
        return EXIT_INVALID
    flags = {
        "host": args.host,
        "port": args.port,
        "workers": 0 if args.api_only else args.workers,
        "api_processes": args.api_processes,
        "data_dir": args.data_dir,
    }
    settings = _settings(flags)
    if settings is None:
        return EXIT_INVALID
    if not settings.api_keys:
        print(
            "WARNING: no API keys configured (CELLPLACE_API_KEYS): the service is OPEN, anyone "
            "who can reach it can submit and read jobs (tenant 'public').",
            file=sys.stderr,
        )
        if not is_loopback(settings.host) and not args.allow_open:
            print(
                f"error: refusing to bind an open service to {settings.host}, which other "
                "machines can reach; set CELLPLACE_API_KEYS, bind to 127.0.0.1, or pass "
                "--allow-open",
                file=sys.stderr,
            )
            return EXIT_INVALID
    if args.api_only and settings.database_url is None:
        print(
            "note: --api-only on the embedded SQLite store: run `cellplace worker` on this "
            "machine with the same --data-dir (other machines need CELLPLACE_DATABASE_URL, "
            "PostgreSQL)",
            file=sys.stderr,
        )

    store = _open_store(settings)
    if store is None:
        return EXIT_FAILURE
    queue = _open_queue(settings)
    if queue is None:
        store.close()
        return EXIT_FAILURE
    try:
        sock = _bind(settings.host, settings.port)
        # Listening from here on: while an API process starts or restarts, connections wait
        # in the backlog instead of being refused.
        sock.listen(LISTEN_BACKLOG)
    except OSError as exc:
        store.close()
        queue.close()
        print(
            f"error: cannot listen on {settings.host}:{settings.port}: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return EXIT_FAILURE

    supervisor = Supervisor(
        settings,
        settings.workers,
        api_socket=sock,
        api_processes=settings.api_processes,
        store=store,
        queue=queue,
    )
    try:
        _until_signalled(
            supervisor,
            f"cellplace: serving on {_url_of(sock)} with {settings.api_processes} API "
            f"process(es) and {settings.workers} worker process(es); store "
            f"{_shown(settings.store_url())}, {queue.kind} queue",
        )
    finally:
        sock.close()
        store.close()
        queue.close()
    print("cellplace: stopped", file=sys.stderr, flush=True)
    return EXIT_FEASIBLE


def _worker(args: argparse.Namespace) -> int:
    """Worker processes only, claiming jobs from the store (PostgreSQL: from any machine that
    reaches it; SQLite: on the machine of its data directory)."""
    from service.supervisor import Supervisor
    from service.worker import DEFAULT_DRAIN_S

    workers = 1 if args.workers is None else args.workers
    settings = _settings({"workers": workers, "data_dir": args.data_dir})
    if settings is None:
        return EXIT_INVALID
    if settings.workers < 1:
        print("error: cellplace worker needs at least one worker (--workers N)", file=sys.stderr)
        return EXIT_INVALID
    drain_s = DEFAULT_DRAIN_S if args.drain_s is None else args.drain_s
    if not 0 <= drain_s <= MAX_DRAIN_S:
        print(f"error: --drain-s must be within 0 to {MAX_DRAIN_S:g} s", file=sys.stderr)
        return EXIT_INVALID
    store = _open_store(settings)
    if store is None:
        return EXIT_FAILURE
    queue = _open_queue(settings)
    if queue is None:
        store.close()
        return EXIT_FAILURE
    try:
        _until_signalled(
            Supervisor(settings, settings.workers, store=store, queue=queue, drain_s=drain_s),
            f"cellplace: {settings.workers} worker process(es) on store "
            f"{_shown(settings.store_url())}, {queue.kind} queue",
        )
    finally:
        store.close()
        queue.close()
    print("cellplace: workers stopped", file=sys.stderr, flush=True)
    return EXIT_FEASIBLE


def _migrate(args: argparse.Namespace) -> int:
    """Bring the store's schema to this version and exit (a deployment's migration step)."""
    settings = _settings({"data_dir": args.data_dir})
    if settings is None:
        return EXIT_INVALID
    store = _open_store(settings)  # opening migrates
    if store is None:
        return EXIT_FAILURE
    store.close()
    queue = _open_queue(settings)
    if queue is None:
        return EXIT_FAILURE
    queue.close()
    print(
        f"cellplace: store {_shown(settings.store_url())} is migrated ({queue.kind} queue)",
        flush=True,
    )
    return EXIT_FEASIBLE


# ----------------------------------------------------------------------------------- submit

#: The job states that end a job (as the API spells them).
TERMINAL_STATES = ("succeeded", "failed", "cancelled")


def _print_problem(problem: Any, what: str) -> None:
    """Print an RFC 9457 problem body (or whatever the service sent) naming its fields."""
    if not isinstance(problem, dict):
        print(f"error: {what}: {problem}", file=sys.stderr)
        return
    detail = problem.get("detail") or problem.get("title") or "no detail"
    print(f"error: {what}: {detail}", file=sys.stderr)
    for item in problem.get("errors") or []:
        if isinstance(item, dict):
            print(f"  - {item.get('field', '')}: {item.get('message', '')}", file=sys.stderr)


def _is_invalid_input(problem: Any) -> bool:
    """A problem about the job itself (a field to fix), not about the service."""
    if not isinstance(problem, dict):
        return False
    kind = str(problem.get("type", ""))
    return bool(problem.get("errors") or problem.get("field")) or kind.endswith(
        ("/invalid-job", "/validation-error", "/invalid-json")
    )


def _submit(args: argparse.Namespace) -> int:
    import httpx

    path = Path(args.job)
    raw = _read_job_file(path)
    if raw is None:
        return EXIT_INVALID
    try:
        json.loads(raw)
    except ValueError as exc:
        print(f"error: invalid job: {path} is not JSON: {exc}", file=sys.stderr)
        return EXIT_INVALID

    base = args.url.rstrip("/")
    headers = {"Content-Type": "application/json", "Accept": "application/json"}
    if args.api_key:
        headers["X-API-Key"] = args.api_key
    if args.idempotency_key:
        headers["Idempotency-Key"] = args.idempotency_key
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=30.0) as client:
            response = client.post("/v1/jobs", content=raw)
            if response.status_code >= 400:
                return _refused(response)
            job = response.json()
            job_id = job["id"]
            print(f"submitted job {job_id}: {base}/v1/jobs/{job_id}", file=sys.stderr)
            if not args.wait:
                print(job_id)
                return EXIT_FEASIBLE
            code = _follow(client, job_id, Path(args.out), args.quiet, args.timeout)
            if (Path(args.out) / "result.json").exists():
                (Path(args.out) / "job.json").write_bytes(raw)  # for `cellplace program`
            return code
    except httpx.HTTPError as exc:
        print(f"error: cannot talk to the service at {base}: {exc}", file=sys.stderr)
        return EXIT_FAILURE


def _refused(response: Any) -> int:
    """Report a 4xx/5xx answer to the POST; the exit code it means."""
    try:
        body: Any = response.json()
    except ValueError:
        body = response.text[:500]
    if response.status_code in (400, 413, 415, 422):
        _print_problem(body, "invalid job")
        return EXIT_INVALID
    _print_problem(body, f"the service answered {response.status_code}")
    return EXIT_FAILURE


#: While following a job, this many failed polls in a row (the service restarting, a 503 while
#: its database is away) are waited out before ``submit`` gives up.
POLL_RETRIES = 20


def _get_patiently(client: Any, url: str) -> Any:
    """GET, waiting out a service that is briefly away (connection refused, 502/503/504)."""
    import httpx

    for attempt in range(POLL_RETRIES):
        try:
            response = client.get(url)
        except httpx.TransportError:
            if attempt == POLL_RETRIES - 1:
                raise
        else:
            if response.status_code not in (502, 503, 504) or attempt == POLL_RETRIES - 1:
                return response
        time.sleep(min(2.0, 0.1 * 2**attempt))
    raise AssertionError("unreachable")


def _follow(client: Any, job_id: str, out: Path, quiet: bool, timeout_s: float | None) -> int:
    """Poll the job to its end, showing progress; write the result like ``cellplace solve``."""
    from schemas.result import Result

    t0 = time.monotonic()
    interval = 0.1
    last_shown: tuple[Any, ...] | None = None
    while True:
        response = _get_patiently(client, f"/v1/jobs/{job_id}")
        if response.status_code >= 400:
            return _refused(response)
        job = response.json()
        status = job.get("status")
        progress = job.get("progress") or {}
        shown = (status, progress.get("stage"), progress.get("iteration"))
        if not quiet and shown != last_shown:
            last_shown = shown
            best = progress.get("best_objective")
            best_s = "-" if best is None else f"{best:.6g}"
            stage = progress.get("stage") or ""
            print(
                f"[{time.monotonic() - t0:6.1f}s] {status}"
                + (
                    f" {stage}: iteration {progress.get('iteration', 0)}, objective {best_s}"
                    if stage
                    else ""
                ),
                file=sys.stderr,
                flush=True,
            )
        if status in TERMINAL_STATES:
            break
        if timeout_s is not None and time.monotonic() - t0 > timeout_s:
            print(
                f"error: job {job_id} still {status} after {timeout_s:g} s (it goes on; "
                f"cancel it with POST /v1/jobs/{job_id}/cancel)",
                file=sys.stderr,
            )
            return EXIT_FAILURE
        time.sleep(interval)
        interval = min(1.0, interval * 1.5)

    if status == "cancelled":
        print(f"error: job {job_id} was cancelled", file=sys.stderr)
        return EXIT_FAILURE
    if status == "failed":
        problem = job.get("error")
        _print_problem(problem, f"job {job_id} failed")
        return EXIT_INVALID if _is_invalid_input(problem) else EXIT_FAILURE
    response = _get_patiently(client, f"/v1/jobs/{job_id}/result")
    if response.status_code >= 400:
        return _refused(response)
    result = Result.model_validate(response.json())
    page = _get_patiently(client, f"/v1/jobs/{job_id}/replay")
    replay_html = page.text if page.status_code == 200 else None
    if replay_html is None:
        detail = page.json().get("detail", page.text) if page.content else page.status_code
        print(f"warning: no replay page: {detail}", file=sys.stderr)
    code = _report_result(result, out, replay_html)
    _fetch_programs(client, job_id, out / "programs")
    return code


def _fetch_programs(client: Any, job_id: str, folder: Path) -> None:
    """Every program the service lists for the job, into ``folder`` (zips unpacked), as
    ``cellplace solve`` writes them."""
    import io
    import zipfile

    listing = _get_patiently(client, f"/v1/jobs/{job_id}/programs")
    if listing.status_code != 200:
        print(f"warning: no robot programs: {listing.text[:300]}", file=sys.stderr)
        return
    body = listing.json()
    written = []
    pieces = int(body.get("pieces", 1))
    for link in body.get("formats", []):
        for piece in range(pieces):
            url = link["href"].split("?")[0] + (f"?piece={piece}" if pieces > 1 else "")
            response = _get_patiently(client, url)
            if response.status_code != 200:
                print(f"warning: program {link['format']}: {response.text[:300]}", file=sys.stderr)
                continue
            if response.headers.get("content-type", "").startswith("application/zip"):
                with zipfile.ZipFile(io.BytesIO(response.content)) as archive:
                    for entry in archive.namelist():
                        _save(folder, entry, archive.read(entry))
            else:
                disposition = response.headers.get("content-disposition", "")
                name = disposition.partition('filename="')[2].rstrip('"') or link["format"]
                _save(folder, name, response.content)
        written.append(link["format"])
    if written:
        print(f"wrote {folder}/ ({', '.join(written)})")


# ------------------------------------------------------------------------------------- demo

#: The job ``cellplace demo`` runs when none is named: the paper's box seam (examples/).
DEMO_JOB = Path(__file__).resolve().parents[1] / "examples" / "paper_box_seam.json"


def _demo(args: argparse.Namespace) -> int:
    import signal
    import subprocess

    import httpx

    job = Path(args.job) if args.job else DEMO_JOB
    if not job.is_file():
        print(
            f"error: cannot read job file {job}; name one: cellplace demo JOB.json", file=sys.stderr
        )
        return EXIT_INVALID
    # The port is chosen here so the URL is known before the service prints it.
    sock = _bind("127.0.0.1", 0)
    port = sock.getsockname()[1]
    sock.close()
    env = dict(os.environ)
    env.setdefault("CELLPLACE_LOG_LEVEL", "warning")
    cmd = [sys.executable, "-m", "service.cli", "serve", "--port", str(port)]
    if args.data_dir:
        cmd += ["--data-dir", args.data_dir]
    if args.workers is not None:
        cmd += ["--workers", str(args.workers)]
    server = subprocess.Popen(cmd, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120.0
        while True:
            if server.poll() is not None:
                print(
                    f"error: the service exited with {server.returncode} before it was ready",
                    file=sys.stderr,
                )
                return EXIT_FAILURE
            try:
                if httpx.get(url + "/readyz", timeout=2.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                print("error: the service was not ready within 120 s", file=sys.stderr)
                return EXIT_FAILURE
            time.sleep(0.2)
        print(
            f"cellplace demo: service ready at {url} (API docs: {url}/docs); submitting {job}",
            file=sys.stderr,
            flush=True,
        )
        submit = argparse.Namespace(
            job=str(job),
            url=url,
            api_key=None,
            wait=True,
            out=args.out,
            quiet=args.quiet,
            timeout=None,
            idempotency_key=None,
        )
        code = _submit(submit)
        if args.keep_serving and code in (EXIT_FEASIBLE, EXIT_INFEASIBLE):
            print(
                f"cellplace demo: the service keeps running at {url}; Ctrl-C stops it",
                file=sys.stderr,
                flush=True,
            )
            with contextlib.suppress(KeyboardInterrupt):
                server.wait()
        return code
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=60)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cellplace", description="Optimal part placement for path-specific robot operations."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("solve", help="solve a job file and write DIR/result.json")
    p.add_argument("job", help="job JSON file (see schemas/job.py or examples/)")
    p.add_argument("--out", default="out", help="output directory (default: out)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_solve)
    r = sub.add_parser("robots", help="list the robot catalog")
    r.add_argument("--json", action="store_true", help="machine-readable output")
    r.set_defaults(func=_robots)

    sv = sub.add_parser(
        "serve",
        help="run the HTTP API and local worker processes",
        description="Run the HTTP API with local worker processes; settings from CELLPLACE_* "
        "environment variables, overridden by these flags.",
    )
    sv.add_argument("--host", default=None, help="address to bind (default 127.0.0.1)")
    sv.add_argument("--port", type=int, default=None, help="TCP port (default 8000; 0: any free)")
    sv.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes (default: cores - 1, at least 1; 0: API only)",
    )
    sv.add_argument(
        "--api-processes",
        type=int,
        default=None,
        help="API processes serving the port (default 1; more use more cores for polls)",
    )
    sv.add_argument("--data-dir", default=None, help="directory of the SQLite store and logs")
    sv.add_argument(
        "--allow-open",
        action="store_true",
        help="allow binding to a non-loopback address with no API keys configured",
    )
    sv.add_argument(
        "--api-only",
        action="store_true",
        help="the API processes only, no local workers: workers run as `cellplace worker`, "
        "here or (PostgreSQL) on other machines",
    )
    sv.set_defaults(func=_serve)

    wk = sub.add_parser(
        "worker",
        help="run worker processes only (jobs from the store; at scale, PostgreSQL)",
        description="Run worker processes, one job per process: on PostgreSQL "
        "(CELLPLACE_DATABASE_URL) from procrastinate's queue, from any machine that reaches the "
        "database; on the SQLite store of --data-dir from its jobs table, on that machine. "
        "SIGTERM: each finishes its job within the drain period or gives it back.",
    )
    wk.add_argument("--workers", type=int, default=None, help="worker processes (default 1)")
    wk.add_argument("--data-dir", default=None, help="directory of the SQLite store and logs")
    wk.add_argument(
        "--drain-s",
        type=float,
        default=None,
        help="on SIGTERM, seconds a running job may still take before it is given back "
        "(default 10; keep it under the platform's stop grace period minus 5 s)",
    )
    wk.set_defaults(func=_worker)

    mg = sub.add_parser(
        "migrate",
        help="bring the store's schema up to date and exit",
        description="Apply the store's migrations (CELLPLACE_DATABASE_URL, or the SQLite store "
        "of --data-dir) and exit: a deployment's migration step.",
    )
    mg.add_argument("--data-dir", default=None, help="directory of the SQLite store")
    mg.set_defaults(func=_migrate)

    pg = sub.add_parser(
        "program",
        help="write a robot program from a stored result",
        description="Write one robot program of a solved job from its stored result (no "
        "re-solve): the arm's controller language or a timed joint trajectory.",
    )
    pg.add_argument("result", help="result JSON (DIR/result.json of solve or submit --wait)")
    pg.add_argument(
        "--format",
        required=True,
        help="urscript, krl, rapid, fanuc, val3 (the arm's vendor's language), csv or json",
    )
    pg.add_argument("--job", default=None, help="the job JSON (default: job.json beside RESULT)")
    pg.add_argument(
        "--out", default=None, help="output directory (default: programs/ beside RESULT)"
    )
    pg.add_argument(
        "--approach-mm", type=float, default=50.0, help="approach/retreat along -z (mm)"
    )
    pg.add_argument("--blend-mm", type=float, default=1.0, help="blend radius between points (mm)")
    pg.add_argument("--piece", type=int, default=None, help="a subdivided result's piece (0-based)")
    pg.set_defaults(func=_program)

    sb = sub.add_parser("submit", help="send a job to a running service (and wait for it)")
    sb.add_argument("job", help="job JSON file")
    sb.add_argument(
        "--url",
        default=os.environ.get("CELLPLACE_URL", DEFAULT_URL),
        help=f"service URL (default: CELLPLACE_URL or {DEFAULT_URL})",
    )
    sb.add_argument(
        "--api-key",
        default=os.environ.get("CELLPLACE_API_KEY"),
        help="API key (default: CELLPLACE_API_KEY)",
    )
    sb.add_argument(
        "--wait", action="store_true", help="follow the job to its end and write DIR/result.json"
    )
    sb.add_argument("--out", default="out", help="output directory with --wait (default: out)")
    sb.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sb.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="with --wait: give up waiting after this many seconds (exit 1)",
    )
    sb.add_argument(
        "--idempotency-key",
        default=None,
        help="Idempotency-Key header: a retried submit returns the same job",
    )
    sb.set_defaults(func=_submit)

    dm = sub.add_parser(
        "demo",
        help="start the service, submit a job over HTTP, wait for the result",
        description="Start `cellplace serve` on a free local port, submit JOB (default: the "
        "paper's box seam) over HTTP, follow its progress, write DIR/result.json and stop the "
        "service. Same exit codes as `cellplace submit --wait`.",
    )
    dm.add_argument(
        "job",
        nargs="?",
        default=None,
        help=f"job JSON file (default: {DEMO_JOB.relative_to(DEMO_JOB.parents[1])})",
    )
    dm.add_argument("--out", default="out", help="output directory (default: out)")
    dm.add_argument(
        "--data-dir",
        default=None,
        help="the service's data directory (default: CELLPLACE_DATA_DIR or ./cellplace-data)",
    )
    dm.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes (default: cores - 1, at least 1)",
    )
    dm.add_argument(
        "--keep-serving",
        action="store_true",
        help="leave the service running after the job (Ctrl-C stops it)",
    )
    dm.add_argument("--quiet", action="store_true", help="no progress on stderr")
    dm.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
