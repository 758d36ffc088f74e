"""The ``cellplace`` command line: solve a job file, list the robot catalog.

Exit codes of ``cellplace solve``: 0 feasible (or feasible when subdivided), 3 infeasible (the
diagnosis is printed and written to result.json), 2 invalid input (the message names the field).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

EXIT_FEASIBLE = 0
EXIT_INVALID = 2
EXIT_INFEASIBLE = 3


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
        print(f"[{now - self.t0:6.1f}s] {stage}: iteration {iteration}, objective {best_s}",
              file=sys.stderr, flush=True)


def _solve(args: argparse.Namespace) -> int:
    from engine import solve_job
    from engine.errors import InvalidJob
    from schemas.job import parse_job

    path = Path(args.job)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        print(f"error: cannot read job file {path}: {exc.strerror}", file=sys.stderr)
        return EXIT_INVALID
    try:
        job = parse_job(raw)
        result = solve_job(job, progress=_StderrProgress(args.quiet))
    except InvalidJob as exc:
        print(f"error: invalid job: {exc}", file=sys.stderr)
        return EXIT_INVALID

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(result.model_dump_json(indent=2))
    p = result.placement
    print(f"{result.status}: {result.message}")
    if p is not None:
        print(f"placement: x={p.x:.4f} y={p.y:.4f} z={p.z:.4f} m, roll={p.roll:.4f} "
              f"pitch={p.pitch:.4f} yaw={p.yaw:.4f} rad (R = Rz(yaw) Ry(pitch) Rx(roll))")
    print(f"branch {result.branch.index} ({result.branch.name}), objective f_m = "
          f"{result.objective.manipulability:.6g}, certificate: "
          f"{'passed' if result.certificate.passed else 'FAILED'} on "
          f"{result.certificate.samples_checked} samples")
    for v in result.diagnosis[:10]:
        print(f"  - {v.constraint}: {v.message}")
    for s in result.subpaths:
        print(f"  subpath frames {s.first_frame}-{s.last_frame}: "
              f"{'feasible' if s.feasible else 'infeasible'}")
    print(f"wrote {out / 'result.json'} ({result.timings.total_s:.2f} s)")
    return EXIT_FEASIBLE if result.status in ("feasible", "subdivided") else EXIT_INFEASIBLE


def _robots(args: argparse.Namespace) -> int:
    from engine.robots.catalog import describe, robot_ids

    rows = [describe(r) for r in robot_ids()]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'id':<18} {'name':<36} {'joints':>6} {'reach m':>8}")
    for row in rows:
        print(f"{row['id']:<18} {row['name']:<36} {len(row['joints']):>6} {row['reach']:>8.3f}")
    return 0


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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
