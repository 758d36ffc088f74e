"""Where a solve spends its time: py-spy samples of repeated solves, attributed to stages.

    python3 bench/profile_share.py                       # paper box seam + abb_rectangle_cell
    python3 bench/profile_share.py --solves 30 --runs 3 --jobs abb_rectangle_cell
    python3 bench/profile_share.py --write               # also the "profile" section of RESULTS.md

Each run records (``py-spy record --format raw --rate R``) a child python that loads the job,
solves it once to warm up (imports, numba's cache, the robot's tables) and then solves it
``--solves`` times inside :func:`_solves`; only the samples whose stack passes through
:func:`_solves` are counted. Each sample goes to one stage, by its innermost frame that lies in
the engine or in ``scipy.optimize`` (the leaf below it is numpy, coal or compiled code working
for that frame):

* collision: ``engine/collision.py``, ``engine/segments.py`` and the collision kernels
  (``engine/sphere_bounds.py``, whose compiled code shows as its caller's line), split into
  ``collision: coal`` (inside ``_CoalQuery.distance``: coal's queries) and
  ``collision: prefilter/glue`` (the rest);
* IK: ``engine/kinematics`` and ``engine/robots``;
* L-BFGS-B: ``scipy/optimize`` and ``engine/lbfgsb.py``, our driver of its compiled routine
  (the optimiser's own work between objective calls);
* screening: ``engine/screening.py``;
* objective glue: the objective, the constraints and the placement/path arithmetic they use
  (``engine/objective.py``, ``engine/constraints``, ``joint_space``, ``problem``, ``path``,
  ``placement``, ``coordination``, ``positioners``, ``tool``);

``engine/transforms.py`` (``inverse``, ...) is a helper: its samples go to the stage of the
engine frame that called it.
* other: the rest (search, SUMT's loop, certification, python and numpy outside the engine).

The share of a stage is its samples over all counted samples; with ``--runs`` the table gives
each stage's median share over the runs (the machine is shared: several short runs are more
robust than one long one). Stages are exclusive, so shares sum to 100 %.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_JOBS = ("examples/paper_box_seam.json", "abb_rectangle_cell")
STAGES = (
    "collision: prefilter/glue",
    "collision: coal",
    "IK",
    "objective glue",
    "L-BFGS-B",
    "screening",
    "other",
)
_MARKER = "_solves"
#: ``function (path:line)`` or ``function (path)`` in py-spy's raw (collapsed) stacks.
_FRAME = re.compile(r"^(?P<fn>.*?) \((?P<file>[^()]*?)(?::(?P<line>\d+))?\)$")
_COLLISION = ("engine/collision.py", "engine/segments.py", "engine/sphere_bounds.py")
_HELPERS = ("engine/transforms.py",)
_GLUE = (
    "engine/objective.py",
    "engine/constraints/",
    "engine/joint_space.py",
    "engine/problem.py",
    "engine/path.py",
    "engine/placement.py",
    "engine/coordination.py",
    "engine/positioners/",
    "engine/tool.py",
)


def _load(job: str):  # type: ignore[no-untyped-def]
    """The problem of ``job``: a bench job name, or a path to a job document."""
    if job.endswith(".json"):
        from engine.boundary import build_problem
        from schemas.job import parse_job

        return build_problem(parse_job((ROOT / job).read_text()))
    from bench.common import load_problem

    return load_problem(job)


def _solves(problem, count: int) -> None:  # type: ignore[no-untyped-def]
    """The profiled part: ``count`` solves (samples outside this function are not counted)."""
    from engine import solve

    for _ in range(count):
        solve(problem)


def _child(job: str, count: int) -> None:
    """What py-spy records: load, one warm-up solve, then :func:`_solves`."""
    from engine import solve

    problem = _load(job)
    solve(problem)
    t0 = time.perf_counter()
    _solves(problem, count)
    print(f"{(time.perf_counter() - t0) / count:.4f} s per solve", file=sys.stderr)


def _engine_path(file: str) -> str | None:
    """``engine/...`` or ``scipy/optimize/...`` part of a frame's file, else None."""
    f = file.replace(os.sep, "/")
    for key in ("engine/", "scipy/optimize/"):
        i = f.rfind("/" + key)
        if i >= 0:
            return f[i + 1 :]
        if f.startswith(key):
            return f
    return None


def stage_of(stack: list[tuple[str, str]]) -> str:
    """The stage of one sample, ``stack`` its ``(function, file)`` frames from the root.

    Shared helpers (``engine/transforms.py``) count for their caller's stage."""
    for _fn, file in reversed(stack):
        path = _engine_path(file)
        if path is None or path in _HELPERS:
            continue
        if path.startswith("scipy/optimize/") or path == "engine/lbfgsb.py":
            return "L-BFGS-B"
        if path.startswith(_COLLISION):
            inside = any(
                f.rpartition(".")[2] == "distance"
                and (_engine_path(p) or "") == "engine/collision.py"
                for f, p in stack
            )
            return "collision: coal" if inside else "collision: prefilter/glue"
        if path.startswith(("engine/kinematics/", "engine/robots/")):
            return "IK"
        if path.startswith(_GLUE):
            return "objective glue"
        if path == "engine/screening.py":
            return "screening"
        return "other"
    return "other"


def parse_raw(text: str) -> tuple[Counter[str], Counter[str]]:
    """Samples per stage and per innermost engine function, of the stacks through
    :func:`_solves`, from py-spy's raw output (``frame;frame;... count`` per line)."""
    stages: Counter[str] = Counter()
    functions: Counter[str] = Counter()
    for line in text.splitlines():
        stack_text, _, count_text = line.rpartition(" ")
        if not stack_text or not count_text.isdigit():
            continue
        stack: list[tuple[str, str]] = []
        for frame in stack_text.split(";"):
            m = _FRAME.match(frame)
            if m:
                stack.append((m["fn"], m["file"]))
        through = [i for i, (fn, _) in enumerate(stack) if fn == _MARKER]
        if not through:
            continue
        stack = stack[through[0] :]
        n = int(count_text)
        stages[stage_of(stack)] += n
        inner = next(
            (f"{fn} ({_engine_path(p)})" for fn, p in reversed(stack) if _engine_path(p)), "-"
        )
        functions[inner] += n
    return stages, functions


def record(job: str, solves: int, rate: int) -> tuple[Counter[str], Counter[str], str]:
    """One py-spy run of the child on ``job``: samples per stage, per function, its timing."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "raw.txt"
        cmd = ["py-spy", "record", "--format", "raw", "--rate", str(rate), "--output", str(out)]
        cmd += ["--", sys.executable, str(Path(__file__).resolve()), "--child", job, str(solves)]
        done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if done.returncode != 0 or not out.exists():
            raise SystemExit(f"py-spy failed ({done.returncode}):\n{done.stderr}")
        timing = next((ln for ln in done.stderr.splitlines() if "per solve" in ln), "")
        stages, functions = parse_raw(out.read_text())
    return stages, functions, timing


def table(job: str, runs: list[Counter[str]], timings: list[str]) -> str:
    """Markdown table of the median share per stage over ``runs``."""
    shares = {s: [100.0 * r[s] / max(1, sum(r.values())) for r in runs] for s in STAGES}
    total = [sum(r.values()) for r in runs]
    lines = [
        f"**{job}** ({len(runs)} run(s), {statistics.median(total):.0f} samples per run; "
        f"{'; '.join(t for t in timings if t)})",
        "",
        "| stage | share (median) | per run |",
        "|---|---:|---|",
    ]
    for s in STAGES:
        per = ", ".join(f"{v:.1f}" for v in shares[s])
        lines.append(f"| {s} | {statistics.median(shares[s]):.1f} % | {per} |")
    coll = [a + b for a, b in zip(shares[STAGES[0]], shares[STAGES[1]])]
    lines.append(
        f"| **collision (both)** | **{statistics.median(coll):.1f} %** | "
        f"{', '.join(f'{v:.1f}' for v in coll)} |"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", nargs="+", default=list(DEFAULT_JOBS), help="names or .json paths")
    ap.add_argument("--solves", type=int, default=20, help="profiled solves per run")
    ap.add_argument("--runs", type=int, default=1, help="py-spy runs per job (median share)")
    ap.add_argument("--rate", type=int, default=500, help="py-spy samples per second")
    ap.add_argument("--top", type=int, default=0, help="also list the top innermost functions")
    ap.add_argument("--write", action="store_true", help="write RESULTS.md section 'profile'")
    ap.add_argument("--child", nargs=2, metavar=("JOB", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(args.child[0], int(args.child[1]))
        return 0
    blocks = []
    for job in args.jobs:
        runs, timings, functions = [], [], Counter[str]()
        for _ in range(args.runs):
            stages, fns, timing = record(job, args.solves, args.rate)
            runs.append(stages)
            timings.append(timing)
            functions.update(fns)
        block = table(job, runs, timings)
        print(block + "\n")
        if args.top:
            total = sum(functions.values())
            for name, n in functions.most_common(args.top):
                print(f"  {100.0 * n / total:5.1f} %  {name}")
            print()
        blocks.append(block)
    if args.write:
        from bench.common import write_section

        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        text = "\n\n".join(
            [
                "## Profile: where a solve spends its time",
                f"`python3 bench/profile_share.py {argv_text}` on "
                f"{datetime.date.today().isoformat()} (py-spy at {args.rate} Hz, "
                f"{args.solves} solves per run after a warm-up solve; stages by the innermost "
                "engine frame, see the script's docstring).",
                *blocks,
            ]
        )
        write_section("profile", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
