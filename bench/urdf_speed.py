"""A UR5 from URDF against the catalog UR5 on the same seam job: setup and solve times.

The URDF is the catalog UR5 written by ``deploy/warm_numba.py``'s ``catalog_as_urdf`` (its chain,
limits, a small cylinder per link). Since issue 16 it loads with the UR closed form
(:mod:`engine.kinematics.closed_form`); the third row is the same URDF on the numerical IK, the
path it took before (the fit switched off for that row). The job: the first 25 frames of
``bench/jobs/ur5e_l_seam.json`` with the robot set to each arm. All rows run in one process,
interleaved, after one warm-up round (numba compiles); each figure is the median of 5.

* setup: :func:`engine.boundary.build_problem` (the job's robot resolved: the catalog arm's
  model is cached by ``load_robot``, a URDF is parsed, checked and fitted every time);
* solve: :func:`engine.solve` on that problem.

The URDF arm's capsules are the writer's cylinders, not the catalog's, so its placements and
f_m differ from the catalog arm's; the IK answers are the same (tests/engine/
test_urdf_recognition.py).

    python3 bench/urdf_speed.py            # prints, and writes the "urdf" section of RESULTS.md
    python3 bench/urdf_speed.py --no-write
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.common import JOBS_DIR, write_section  # noqa: E402
from deploy.warm_numba import catalog_as_urdf  # noqa: E402
from engine import solve  # noqa: E402
from engine.boundary import build_problem  # noqa: E402
from engine.kinematics.closed_form import FitResult  # noqa: E402
from engine.robots import urdf as urdf_module  # noqa: E402
from schemas.job import Job, parse_job  # noqa: E402

FRAMES = 25
REPEATS = 5
COMMAND = "python3 bench/urdf_speed.py"


def seam_job(robot: dict[str, str]) -> Job:
    """The first :data:`FRAMES` frames of the UR5e L seam, on ``robot``."""
    raw = json.loads((JOBS_DIR / "ur5e_l_seam.json").read_text())
    raw["path"]["frames"] = raw["path"]["frames"][:FRAMES]
    raw["robot"] = robot
    return parse_job(json.dumps(raw))


@contextlib.contextmanager
def numerical_ik() -> Iterator[None]:
    """URDF arms load with the numerical IK meanwhile (no closed form fits), as before."""
    fit = urdf_module.fit_closed_form
    urdf_module.fit_closed_form = lambda *args: FitResult(None, {"ur": "off", "opw": "off"})
    try:
        yield
    finally:
        urdf_module.fit_closed_form = fit


def run_once(job: Job, numerical: bool) -> tuple[float, float, dict[str, object]]:
    """Setup and solve seconds of one run, and what it found."""
    with numerical_ik() if numerical else contextlib.nullcontext():
        t0 = time.perf_counter()
        problem = build_problem(job)
    t1 = time.perf_counter()
    solution = solve(problem)
    t2 = time.perf_counter()
    best = solution.best
    info = {
        "ik": type(problem.robot.ik).__name__,
        "feasible": bool(solution.feasible),
        "f_m": float(best.evaluation.f_m[0]) if best is not None else float("nan"),
        "branch": problem.robot.ik.branches[best.branch] if best is not None else "-",
    }
    return t1 - t0, t2 - t1, info


def measure() -> list[dict[str, object]]:
    urdf = {"urdf": catalog_as_urdf("ur5"), "base_link": "base_link", "tip_link": "tool0"}
    rows = [
        ("catalog UR5", seam_job({"id": "ur5"}), False),
        ("URDF UR5, closed form (fitted)", seam_job(urdf), False),
        ("URDF UR5, numerical IK (before)", seam_job(urdf), True),
    ]
    for _, job, numerical in rows:  # warm-up: compiles
        run_once(job, numerical)
    times: dict[str, tuple[list[float], list[float]]] = {r[0]: ([], []) for r in rows}
    infos: dict[str, dict[str, object]] = {}
    for _ in range(REPEATS):
        for name, job, numerical in rows:
            setup, solve_s, infos[name] = run_once(job, numerical)
            times[name][0].append(setup)
            times[name][1].append(solve_s)
    out = []
    for name, _, _ in rows:
        setups, solves = times[name]
        out.append(
            {
                "name": name,
                "setup": statistics.median(setups),
                "solve": statistics.median(solves),
                **infos[name],
            }
        )
    return out


def section(rows: list[dict[str, object]]) -> str:
    base = rows[0]
    lines = [
        "## A UR5 from URDF against the catalog UR5 (issue 16)",
        "",
        f"`{COMMAND}` ({time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} "
        f"CPUs, one process): the first {FRAMES} frames of `bench/jobs/ur5e_l_seam.json` on "
        "the catalog UR5 and on the same arm written as URDF by `deploy/warm_numba.py`'s "
        "`catalog_as_urdf`, which now loads with the UR closed form fitted to its chain "
        "(`engine/kinematics/closed_form.py`; the last row switches the fit off: the "
        f"numerical IK, as before). Median of {REPEATS} runs each, interleaved, after a "
        "warm-up round. Setup is `build_problem` (the catalog's robot model is cached by "
        "`load_robot`; a URDF is parsed, checked and fitted each time), solve is "
        "`engine.solve`. The URDF arm has the writer's cylinders for capsules, so its f_m "
        "differs from the catalog arm's.",
        "",
        "| robot | IK | setup (s) | solve (s) | solve / catalog | feasible | f_m | branch |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = float(r["solve"]) / float(base["solve"])  # type: ignore[arg-type]
        lines.append(
            f"| {r['name']} | {r['ik']} | {float(r['setup']):.3f} | "  # type: ignore[arg-type]
            f"{float(r['solve']):.3f} | {ratio:.2f}x | {r['feasible']} | "  # type: ignore[arg-type]
            f"{float(r['f_m']):.4g} | {r['branch']} |"  # type: ignore[arg-type]
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="print only; keep RESULTS.md")
    args = parser.parse_args(argv)
    text = section(measure())
    print(text)
    if not args.no_write:
        write_section("urdf", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
