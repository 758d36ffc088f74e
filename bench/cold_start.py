"""Cold start: ``cellplace solve`` of the paper's box seam in a fresh process, this tree against
another commit, side by side; and the setup time of a catalog arm in a warm worker.

    python3 bench/cold_start.py --base affb548            # 5 alternating rounds, writes RESULTS.md
    python3 bench/cold_start.py --base affb548 --rounds 9 --no-write

a. **Fresh process**: each round runs ``cellplace solve JOB --out DIR --quiet`` once per tree (the
   base first in odd rounds, this tree first in even ones), each as
   ``python3 -c "from service.cli import main; ..."`` in the tree with ``PYTHONPATH`` set to it
   (the process checks that ``engine`` is the tree's), after one untimed warm-up run per tree
   that fills numba's cache and the ``.pyc`` files (``PYTHONDONTWRITEBYTECODE`` is dropped
   from the children's environment): "with a warm cache". Reported: the median
   wall time over the rounds per tree, and their ratio. The run writes the result, the replay
   page and every robot program, as a user's ``cellplace solve`` does. After each round a
   fixed pure-Python loop in a fresh interpreter times the host itself (its speed varies by
   up to 1.8x within an hour on this shared machine).
b. **Imports of this tree**: which of scipy's packages a fresh catalog solve imports (none of
   ``scipy.optimize``, ``scipy.linalg``, ``scipy.spatial``, ``scipy.sparse`` is the design).
c. **Warm worker**: in one process, the box seam on every catalog arm solved once (the cold
   first solve of each robot), then ``--warm`` more times; ``setup_s`` of the result (building
   the problem: robot, tool, part, path, scene) per arm, the median of the warm solves. A
   worker process runs the same ``engine.solve_job``.

The machine is shared: compare the two trees' figures of one run, not runs of other days.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import ROOT, write_section
from bench.compare import base_tree

JOB = ROOT / "examples" / "paper_box_seam.json"

#: One ``cellplace solve`` in the tree at the working directory (argv: job, output folder).
_SOLVE = r"""
import os, sys
import engine
assert os.path.dirname(engine.__file__).startswith(os.getcwd()), engine.__file__
from service.cli import main
sys.exit(main(["solve", sys.argv[1], "--out", sys.argv[2], "--quiet"]))
"""

#: Which heavy scipy packages a fresh catalog solve imports (argv: job).
_IMPORTS = r"""
import json, sys
from engine import solve_job
from schemas.job import parse_job
solve_job(parse_job(json.load(open(sys.argv[1]))))
heavy = ["scipy.optimize", "scipy.linalg", "scipy.spatial", "scipy.sparse", "pinocchio"]
print(json.dumps([m for m in heavy if m in sys.modules]))
"""


def _environment(tree: Path) -> dict[str, str]:
    """The child's environment: the tree first on the path, and bytecode caching on (a
    sandbox may set PYTHONDONTWRITEBYTECODE; a user's machine writes the ``.pyc`` files, and
    without them every run compiles the sources again, about 0.3 s)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPATH": str(tree)}


def solve_once(tree: Path, out: Path) -> float:
    """Wall seconds of one ``cellplace solve`` of the box seam with the engine of ``tree``."""
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", _SOLVE, str(JOB), str(out)],
        cwd=tree,
        env=_environment(tree),
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 3):  # EXIT_FEASIBLE, EXIT_INFEASIBLE: both are answers
        raise SystemExit(f"cellplace solve in {tree} exited {done.returncode}:\n{done.stderr}")
    return wall


#: The host's speed at the moment: a fixed pure-Python loop in a fresh interpreter (about
#: 0.7 s on a quiet core of this machine; the shared host has been seen at 1.8x that).
_REFERENCE = "sum(range(3 * 10**7))"


def reference_once() -> float:
    """Wall seconds of the reference loop in a fresh ``python3``: how fast the host was."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _REFERENCE], check=True)
    return time.perf_counter() - t0


def heavy_imports() -> list[str]:
    """The heavy packages a fresh catalog solve of this tree imports."""
    done = subprocess.run(
        [sys.executable, "-c", _IMPORTS, str(JOB)],
        cwd=ROOT,
        env=_environment(ROOT),
        capture_output=True,
        text=True,
        check=True,
    )
    return list(json.loads(done.stdout.strip().splitlines()[-1]))


def warm_setup(warm: int) -> dict[str, tuple[float, float]]:
    """Per catalog arm: ``setup_s`` of its first solve in this process and the median of
    ``warm`` more."""
    from engine import solve_job
    from engine.robots.catalog import robot_ids
    from schemas.job import parse_job

    raw = json.loads(JOB.read_text())
    out: dict[str, tuple[float, float]] = {}
    for robot in robot_ids():
        job = parse_job({**raw, "robot": {"id": robot}})
        first = solve_job(job).timings.setup_s
        again = [solve_job(job).timings.setup_s for _ in range(warm)]
        out[robot] = (first, statistics.median(again))
    return out


def section(
    base: str, rounds: int, times: dict[str, list[float]], heavy: list[str], setup: dict
) -> str:
    """The RESULTS.md section."""
    b, t = statistics.median(times["base"]), statistics.median(times["this"])
    lines = [
        "## Cold start: `cellplace solve` of the box seam in a fresh process (bench/cold_start.py)",
        "",
        f"- Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; command "
        f"`python3 bench/cold_start.py --base {base} --rounds {rounds}`",
        "- This 2-core machine, shared with other work; numba's cache and the `.pyc` files warm "
        "(one untimed run per tree first); the trees alternate, one fresh process each per round.",
        "",
        "| tree | median wall s | runs s |",
        "|---|---|---|",
        f"| base {base} | {b:.2f} | {', '.join(f'{x:.2f}' for x in times['base'])} |",
        f"| this tree | {t:.2f} | {', '.join(f'{x:.2f}' for x in times['this'])} |",
        f"| host reference | {statistics.median(times['reference']):.2f} | "
        f"{', '.join(f'{x:.2f}' for x in times['reference'])} |",
        "",
        f"This tree / base: {t / b:.2f}. Target (issue 16): under 1.5 s. **host reference**: "
        f"`python3 -c '{_REFERENCE}'` after each round, the host's speed then (about 0.7 s "
        "on a quiet core; the shared host has been seen at 1.8x that).",
        "",
        "Heavy packages a fresh catalog solve of this tree imports: "
        + (", ".join(f"`{m}`" for m in heavy) if heavy else "none")
        + " (of `scipy.optimize`, `scipy.linalg`, `scipy.spatial`, `scipy.sparse`, `pinocchio`).",
        "",
        "**Warm worker**: `setup_s` of the box seam on each catalog arm, in one process: its "
        "first solve (the robot model built) and the median of the next ones (target: under "
        "0.1 s for a catalog arm in a warm worker).",
        "",
        "| robot | first solve setup_s | warm setup_s (median) |",
        "|---|---|---|",
    ]
    lines += [f"| {r} | {a:.3f} | {w:.3f} |" for r, (a, w) in setup.items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the commit to compare with (any git ref)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (median)")
    ap.add_argument("--warm", type=int, default=5, help="warm solves per arm (setup_s)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)
    trees = {"base": base_tree(args.base), "this": ROOT}
    times: dict[str, list[float]] = {k: [] for k in [*trees, "reference"]}
    with tempfile.TemporaryDirectory() as tmp:
        for key, tree in trees.items():  # warm-up: numba's cache, .pyc files
            solve_once(tree, Path(tmp) / key)
        for r in range(args.rounds):
            for key in ["base", "this"] if r % 2 == 0 else ["this", "base"]:
                times[key].append(solve_once(trees[key], Path(tmp) / key))
            times["reference"].append(reference_once())
            print(
                f"round {r + 1}/{args.rounds}: base {times['base'][-1]:.2f} s, "
                f"this {times['this'][-1]:.2f} s",
                file=sys.stderr,
            )
    heavy = heavy_imports()
    setup = warm_setup(args.warm)
    text = section(args.base, args.rounds, times, heavy, setup)
    print(text)
    if not args.no_write:
        write_section("cold_start", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
