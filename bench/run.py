"""Placement benchmark: the engine against differential evolution and random search.

For every job in ``bench/jobs`` (or those named with ``--jobs``):

a. engine: median wall time of ``engine.solve(problem)`` over ``--repeats`` runs, its f_m
   (eq. 10) and whether the certificate passed;
b. scipy's ``differential_evolution`` on the SAME problem and objective: every IK branch the
   engine searches (an integer variable, ``integrality``; on a positioner job welded down-hand
   on a 2-axis table, the IK branches times the two positioner branches, each row evaluated on
   ``replace(problem, coordination=problem.coordination.with_branch(k))``), ``F(z, b) =
   evaluate(problem, expand(z), b).total(beta)`` with the engine's final beta, over the box of
   :func:`bench.common.search_bounds`, vectorised (one batch per generation, each row on its
   own branch), BLAS single-threaded as in ``engine.solve``,
   seeded, no polish. Reported: the time it first reaches the engine's F (to 0.1 %: "the same
   objective"; and, looser, to 1 %), the ratio of that time to the engine's median time, and its
   best F when its budget ends (``--de-factor`` times the engine's time, capped at ``--de-cap``
   seconds);
c. random search: uniform samples in the same box and over the branches, batches of 256, best
   F after the engine's time and after the DE budget;
d. cost of one objective evaluation per path sample: ``evaluate`` on 64 placements near the
   engine's optimum, divided by 64 x samples, with the job's collision scene and without;
e. the gap of the engine's f_m to the best-known f_m of ``bench/best_known.json``;
f. the off-the-shelf baselines of :mod:`bench.baselines` chosen with ``--baselines`` (CMA-ES
   per branch in lockstep, CMA-ES with an integer branch variable, multi-start L-BFGS-B,
   dual annealing per branch, DE to its own stopping rule), each on the same objective for
   seeds 0 .. ``--baseline-seeds`` - 1, run to its own stopping rule (capped at
   ``--complete-factor`` times the engine's time, at most ``--complete-cap`` seconds, and at
   least the DE budget): its wall time, the f_m of its best constraint-satisfying point and
   that f_m's gap to the best-known, and (read off the same run) the time it first matched
   the engine's f_m to 0.1 %, as for DE.

Prints one row per job and writes ``bench/RESULTS.md``: the jobs without a positioner to its
section ``engine``, the positioner jobs (sec. 8.1) to its section ``positioner``; a section is
rewritten only by a run that has all of its jobs (the other is kept; the rows of the run's
jobs of a kept section then stand in the written one as references). The machine is shared:
all figures are medians or single runs on a noisy 2-core box; compare runs made together.
The baselines go to section ``baselines``, written by a run that has every job.

Usage: ``python3 bench/run.py [--repeats 5] [--jobs name ...] [--quick] [--no-write]
[--baselines cma cma-int lbfgsb da de] [--baseline-seeds 3]``
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import contextlib

from bench.baselines import BASELINES, LBFGSB_STARTS, BaselineRun, measure, median_or_inf
from bench.common import (
    ROOT,
    BudgetExhausted,
    TimedObjective,
    job_names,
    load_best_known,
    load_job,
    positioner_branches,
    search_bounds,
    search_branches,
    write_section,
)
from engine import solve
from engine.boundary import build_problem
from engine.constraints import Clearance
from engine.objective import evaluate
from engine.problem import Problem
from engine.search import Solution

#: "The same objective": DE's F within 0.1 % of the engine's F (three significant figures).
MATCH_TOLERANCE = 0.001
#: Also reported, looser: within 1 %.
LOOSE_TOLERANCE = 0.01
RANDOM_BATCH = 256
COST_BATCH = 64


@dataclass
class JobFigures:
    """Every figure of one job's row."""

    name: str
    robot: str
    robot_branches: int
    positioner: str | None
    frames: int
    samples: int
    collision: bool
    constraints: str
    engine_s: float
    engine_times: list[float]
    engine_f_m: float
    engine_F: float
    branch: int
    positioner_branch: int
    positioner_branches: int
    beta: float
    feasible: bool
    best_known: float | None
    seed_f_m: list[float]
    seed_times: list[float]
    de_budget_s: float
    de_time_to_match_s: float | None
    de_time_to_loose_s: float | None
    de_seed_times: list[float]
    de_branch: int
    de_positioner_branch: int
    de_F: float
    de_f_m: float
    de_penalty: float
    de_evaluations: int
    engine_evaluations: int
    rs_F_engine_budget: float
    rs_F_de_budget: float
    rs_evaluations: int
    us_per_sample: float
    us_per_sample_nocoll: float
    #: Runs of each baseline (by name), one per seed; their cap (s).
    baselines: dict[str, list[BaselineRun]] = field(default_factory=dict)
    baseline_cap_s: float = math.inf

    @property
    def worst_seed_gap_pct(self) -> float | None:
        """Largest gap to the best-known f_m over the seeds run (inf: a seed was infeasible)."""
        if self.best_known is None or not self.seed_f_m:
            return None
        return 100.0 * (max(self.seed_f_m) - self.best_known) / self.best_known

    @property
    def gap_pct(self) -> float | None:
        if self.best_known is None:
            return None
        return 100.0 * (self.engine_f_m - self.best_known) / self.best_known

    @property
    def ratio(self) -> float | None:
        if self.de_time_to_match_s is None:
            return None
        return self.de_time_to_match_s / self.engine_s

    @property
    def loose_ratio(self) -> float | None:
        if self.de_time_to_loose_s is None:
            return None
        return self.de_time_to_loose_s / self.engine_s


def describe_constraints(problem: Problem) -> str:
    """Short text of the user constraints: fixed variables and finite bounds."""
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    v = problem.variables
    parts = [
        f"{names[i]}=0" if v.values[i] == 0 else f"{names[i]}={v.values[i]:g}"
        for i in range(6)
        if v.fixed[i]
    ]
    default = {0: (-3.0, 3.0), 1: (-3.0, 3.0), 2: (-2.0, 3.0)}
    for i in range(6):
        if v.fixed[i]:
            continue
        lo, hi = v.lower[i], v.upper[i]
        if i in default and (lo, hi) == default[i]:
            continue
        if np.isfinite(lo) or np.isfinite(hi):
            parts.append(f"{names[i]} in [{lo:g}, {hi:g}]")
    return ", ".join(parts) or "none"


def time_engine(problem: Problem, repeats: int) -> tuple[list[float], Solution]:
    """Wall times of ``repeats`` (at least 1) solves and the last solution."""
    times: list[float] = []
    solution: Solution | None = None
    for _ in range(max(repeats, 1)):
        t = time.perf_counter()
        solution = solve(problem)
        times.append(time.perf_counter() - t)
    assert solution is not None
    return times, solution


def branch_bounds(
    problem: Problem,
) -> tuple[tuple[int, ...], tuple[int, ...], np.ndarray]:
    """The (robot, positioner) branches the engine searches (:func:`bench.common.
    search_branches`) and the box of (free variables, branch position)."""
    branches, positioner = search_branches(problem)
    box = np.vstack([search_bounds(problem), [[0.0, len(branches) - 1.0]]])
    return branches, positioner, box


def run_de(
    problem: Problem, beta: float, targets: tuple[float, ...], budget_s: float, seed: int
) -> TimedObjective:
    """Differential evolution on F(z, b) until ``budget_s`` is spent."""
    branches, positioner, bounds = branch_bounds(problem)
    obj = TimedObjective(problem, branches, beta, positioner, budget_s=budget_s, targets=targets)

    def F(x: np.ndarray) -> np.ndarray:
        # scipy hands a vectorised objective x of shape (n_free + 1, population).
        return obj(np.asarray(x).T)

    integrality = np.zeros(len(bounds), dtype=bool)
    integrality[-1] = True
    obj.start()
    with contextlib.suppress(BudgetExhausted):
        differential_evolution(
            F,
            bounds,
            vectorized=True,
            updating="deferred",
            seed=seed,
            maxiter=100000,
            tol=0.0,
            atol=0.0,
            polish=False,
            integrality=integrality,
        )
    obj.finish()
    return obj


def run_random(
    problem: Problem, beta: float, engine_s: float, budget_s: float, seed: int
) -> TimedObjective:
    """Uniform random search in the box and over the branches; best F at the engine's time
    and at ``budget_s``."""
    branches, positioner, bounds = branch_bounds(problem)
    rng = np.random.default_rng(seed)
    obj = TimedObjective(
        problem, branches, beta, positioner, budget_s=budget_s, checkpoints=(engine_s,)
    )
    obj.start()
    try:
        while True:
            Z = rng.uniform(bounds[:, 0], bounds[:, 1], size=(RANDOM_BATCH, len(bounds)))
            Z[:, -1] = rng.integers(0, len(branches), size=RANDOM_BATCH)
            obj(Z)
    except BudgetExhausted:
        pass
    obj.finish()
    return obj


def evaluation_cost(problem: Problem, X: np.ndarray, branch: int, repeats: int = 7) -> float:
    """Median microseconds per path sample of one batched ``evaluate`` of 64 placements near X."""
    rng = np.random.default_rng(1)
    noise = np.concatenate([np.full(3, 0.002), np.full(3, 0.01)])
    Xs = problem.variables.clip(X + rng.normal(size=(COST_BATCH, 6)) * noise)
    evaluate(problem, Xs, branch)  # warm caches
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        evaluate(problem, Xs, branch)
        times.append(time.perf_counter() - t)
    return statistics.median(times) / (COST_BATCH * len(problem.samples)) * 1e6


def seed_objectives(problem: Problem, seeds: int) -> tuple[list[float], list[float]]:
    """f_m of the engine's answer (inf where it is not feasible) and its wall time, for seeds
    0 .. seeds-1."""
    f_m, times = [], []
    for seed in range(seeds):
        t = time.perf_counter()
        sol = solve(replace(problem, settings=replace(problem.settings, seed=seed)))
        times.append(time.perf_counter() - t)
        f_m.append(sol.best.objective if sol.feasible else float("inf"))
    return f_m, times


def median_time(times: list[float | None]) -> float | None:
    """Median of times-to-match, a run that never matched counting as infinitely long (None
    when the median itself did not match)."""
    m = statistics.median([math.inf if t is None else t for t in times])
    return None if math.isinf(m) else m


def bench_job(
    name: str,
    repeats: int,
    de_factor: float,
    de_cap: float,
    best: dict,
    seeds: int = 5,
    de_seeds: int = 3,
    baselines: tuple[str, ...] = (),
    baseline_seeds: int = 3,
    complete_factor: float = 100.0,
    complete_cap: float = 10.0,
) -> JobFigures:
    """All figures of one job."""
    job = load_job(name)
    problem = build_problem(job)
    times, sol = time_engine(problem, repeats)
    # The budgets come from these first repeats; the ratios use the engine's median over them
    # and one solve before each DE and baseline run and after the last (the host's speed
    # drifts by up to 1.7x within a minute here: side by side, both see the same drift).
    engine_s = statistics.median(times)
    probes: list[float] = []

    def probe() -> None:
        probes.extend(time_engine(problem, 1)[0])

    o = sol.best
    # The problem of the answer: on a positioner job, the one holding its positioner branch.
    solved = sol.problem
    kept = 0 if solved.coordination is None else solved.coordination.branch
    F_engine = float(o.evaluation.total(o.beta)[0])
    budget = min(de_factor * engine_s, de_cap)
    print(
        f"  engine {engine_s:.2f} s (runs {', '.join(f'{t:.2f}' for t in times)}), "
        f"f_m {o.objective:.5g}, branch {o.branch}"
        + (f", positioner branch {kept}" if solved.coordination is not None else "")
        + f", feasible {sol.feasible}; baselines {budget:.1f} s each",
        flush=True,
    )
    tight, loose = o.objective * (1 + MATCH_TOLERANCE), o.objective * (1 + LOOSE_TOLERANCE)
    # DE is seeded: its time to the target varies by a factor 2 between seeds, so the median
    # over de_seeds runs is reported (figures of its best point: the seed-0 run).
    runs = []
    for k in range(de_seeds):
        probe()
        runs.append(run_de(problem, o.beta, (tight, loose), budget, seed=k))
    de = runs[0]
    rs = run_random(problem, o.beta, engine_s, budget, seed=0)
    rs_at_engine = rs.at_checkpoint[engine_s]  # at the first repeats' median
    us = evaluation_cost(solved, o.X, o.branch)
    us_nc = evaluation_cost(solved.without(Clearance), o.X, o.branch)
    bk = best.get(name, {}).get("objective")
    seed_f_m, seed_times = seed_objectives(problem, seeds)
    # The baselines' complete runs: the cap covers the DE budget too, as their time to the
    # target (the oracle figure) is read off the same run.
    cap = max(min(complete_factor * engine_s, complete_cap), budget)
    runs_by_name: dict[str, list[BaselineRun]] = {}
    for b in baselines:
        runs_by_name[b] = []
        for seed in range(baseline_seeds):
            probe()
            runs_by_name[b].append(measure(problem, b, o.beta, (tight,), cap, seed))
        print("  " + baseline_line(runs_by_name[b], engine_s, bk, tight, budget), flush=True)
    probe()
    engine_s = statistics.median(times + probes)
    print(
        f"  engine {engine_s:.3f} s over the repeats and {len(probes)} solves beside the runs "
        f"({min(probes):.3f} to {max(probes):.3f} s)",
        flush=True,
    )
    return JobFigures(
        name=name,
        robot=job.robot.id or "urdf",
        robot_branches=len(search_branches(problem)[0]) // positioner_branches(problem),
        positioner=None
        if job.positioner is None
        else (job.positioner.id or "parametric")
        + (", down-hand" if job.positioner.down_hand.enabled else ", angles given"),
        frames=len(problem.frames),
        samples=len(problem.samples),
        collision=problem.scene is not None,
        constraints=describe_constraints(problem),
        engine_s=engine_s,
        engine_times=times + probes,
        engine_f_m=o.objective,
        engine_F=F_engine,
        branch=o.branch,
        positioner_branch=kept,
        positioner_branches=positioner_branches(problem),
        beta=o.beta,
        feasible=sol.feasible,
        best_known=bk,
        seed_f_m=seed_f_m,
        seed_times=seed_times,
        de_budget_s=budget,
        de_time_to_match_s=median_time([r.time_to.get(tight) for r in runs]),
        de_time_to_loose_s=median_time([r.time_to.get(loose) for r in runs]),
        de_seed_times=[r.time_to.get(tight, math.inf) for r in runs],
        de_branch=de.best_branch,
        de_positioner_branch=de.best_positioner_branch,
        de_F=de.best_F,
        de_f_m=de.best_f_m,
        de_penalty=de.best_penalty,
        de_evaluations=de.evaluations,
        engine_evaluations=int(sol.timings["evaluations"]),
        rs_F_engine_budget=rs_at_engine,
        rs_F_de_budget=rs.best_F,
        rs_evaluations=rs.evaluations,
        us_per_sample=us,
        us_per_sample_nocoll=us_nc,
        baselines=runs_by_name,
        baseline_cap_s=cap,
    )


def baseline_line(
    runs: list[BaselineRun], engine_s: float, best_known: float | None, target: float, budget: float
) -> str:
    """One progress line of a baseline's runs."""
    parts = []
    for r in runs:
        t = r.time_to.get(target)
        parts.append(
            f"{'>' if r.capped else ''}{r.seconds:.1f} s f_m {fmt(r.f_m, '.5g', 'none')}"
            + (f" ({fmt(gap(r.f_m, best_known), '+.2f')} %)" if best_known else "")
            + f" match {'-' if t is None or t > budget else f'{t:.2f} s'}"
        )
    return f"{runs[0].name}: " + "; ".join(parts)


def gap(f_m: float, best_known: float | None) -> float | None:
    """Gap % of ``f_m`` to the best-known (None without one, inf for no feasible point)."""
    if best_known is None:
        return None
    return 100.0 * (f_m - best_known) / best_known


def fmt(x: float | None, spec: str = ".4g", missing: str = "-") -> str:
    """Format a number, ``missing`` for None/inf/nan."""
    if x is None or not np.isfinite(x):
        return missing
    return format(x, spec)


HEADER = (
    "job",
    "robot",
    "frames",
    "coll",
    "constraints",
    "engine s",
    "engine s (seeds)",
    "engine f_m",
    "best-known f_m",
    "gap %",
    "worst gap % (seeds)",
    "DE t-match s",
    "DE/engine",
    "DE/engine at 1 %",
    "DE final F",
    "RS F @engine t",
    "RS F @DE t",
    "us/sample",
    "us/sample no coll",
    "feasible",
)


def row(f: JobFigures) -> list[str]:
    """Table cells of one job."""
    if f.de_time_to_match_s is None:
        de_t, ratio = f"> {f.de_budget_s:.1f}", f"> {f.de_budget_s / f.engine_s:.1f}"
    else:
        de_t, ratio = f"{f.de_time_to_match_s:.2f}", f"{f.ratio:.1f}"
    if f.de_time_to_loose_s is None:
        loose = f"> {f.de_budget_s / f.engine_s:.1f}"
    else:
        loose = f"{f.loose_ratio:.1f}"
    de_final = fmt(f.de_F) + ("" if f.de_penalty == 0 else " (pen)")
    seeds_s = statistics.median(f.seed_times) if f.seed_times else math.nan
    return [
        f.name,
        f.robot,
        str(f.frames),
        "on" if f.collision else "off",
        f.constraints,
        f"{f.engine_s:.3f}",
        fmt(seeds_s, ".3f"),
        fmt(f.engine_f_m),
        fmt(f.best_known),
        fmt(f.gap_pct, "+.2f"),
        "a seed infeasible"
        if f.worst_seed_gap_pct == float("inf")
        else fmt(f.worst_seed_gap_pct, "+.2f"),
        de_t,
        ratio,
        loose,
        de_final,
        fmt(f.rs_F_engine_budget),
        fmt(f.rs_F_de_budget),
        f"{f.us_per_sample:.1f}",
        f"{f.us_per_sample_nocoll:.1f}",
        "yes" if f.feasible else "NO",
    ]


def markdown_table(rows: list[list[str]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def machine() -> str:
    """CPU model and core count."""
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def commit() -> str:
    """HEAD's short hash, with a note when the engine has uncommitted changes."""

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout

    head = git("rev-parse", "--short", "HEAD").strip() or "?"
    dirty = git("status", "--porcelain", "--", "engine", "schemas").strip()
    return head + (" + uncommitted engine changes (working tree)" if dirty else "")


def run_line(args: argparse.Namespace, total_s: float) -> tuple[str, str]:
    """(date, command line with its repeats and duration) of this run."""
    now = dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = ("python3 bench/run.py " + " ".join(sys.argv[1:])).strip()
    return now, (f"`{cmd}` ({args.repeats} engine repeats; full bench took {total_s / 60:.1f} min)")


def engine_section(figs: list[JobFigures], args: argparse.Namespace, total_s: float) -> str:
    """Section ``engine`` of ``bench/RESULTS.md``: the jobs without a positioner."""
    now = dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = "python3 bench/run.py " + " ".join(sys.argv[1:])
    text = (
        f"""# Placement benchmark: latest figures

- Date: {now}
- Commit: {commit()}
- Machine: {machine()} (shared with other work: timings are noisy; compare rows of one run)
- Command: `{cmd.strip()}` ({args.repeats} engine repeats; full bench took {total_s / 60:.1f} min)

{markdown_table([row(f) for f in figs])}

Columns:

- **engine s**: median wall time of `engine.solve(problem)` at seed 0 over {args.repeats}
  runs and one run before each DE and baseline run and after the last (all branches,
  certificate included; problem building excluded): the engine timed beside the runs it is
  compared with, as the host's speed drifts (the budgets use the first {args.repeats}
  runs' median); **engine s (seeds)**: the
  median of the solves at seeds 0 to {args.seeds - 1} (the same job drawn with other
  seeds); **engine f_m**: f_m of eq. 10 at the chosen placement (seed 0).
- **best-known f_m**: from `bench/best_known.json` (long multi-start run, `bench/best_known.py`);
  **gap %** = (engine - best-known) / best-known. Target: within 1 %. **worst gap % (seeds)**:
  the largest gap over the engine's answers for seeds 0 to {args.seeds - 1} (the same job
  with another seed must not land in a worse optimum).
- **DE t-match s**: the median over seeds 0 to {args.de_seeds - 1} of the seconds scipy
  `differential_evolution` (vectorised: one evaluation of the whole generation, each row on
  its own branch; `updating='deferred'`, default popsize 15 x variables, no polish; BLAS
  single-threaded like the engine) needs to first find a placement that meets
  every constraint on the samples with f_m <= 1.001 x the engine's f_m ("the same objective", to
  0.1 %), minimising the same `F = f_m + beta P` (engine's final beta) over the free variables
  AND the IK branch (an integer variable: the engine searches every branch, so does DE);
  `> b`: not within its budget b = min({args.de_factor:g} x engine s, {args.de_cap:g} s).
  **DE/engine**: that time / engine s (target >= 10); **at 1 %**: the same ratio for
  f_m <= 1.01 x the engine's. **DE final F**: the seed-0 run's best F at the end of the
  budget; `(pen)`
  means that point still carries a penalty (at a finite beta the exterior penalty lets a
  slightly infeasible point score below the constrained optimum; it does not count as a match).
- **RS F**: uniform random search in the same box (batches of {RANDOM_BATCH}), best F after the
  engine's time and after the DE budget.
- **us/sample**: median wall time of one batched `evaluate` of {COST_BATCH} placements near the
  optimum divided by {COST_BATCH} x the number of quadrature samples (IK + Jacobian + penalties,
  with the job's collision scene); **no coll**: the same problem with the scene removed.
  Target: <= 30 us with collision.
- **feasible**: the engine's certificate passed (fine re-check of the path).

Targets: engine under 1 s for jobs up to 40 frames with collision; gap within 1 %; DE needs at
least 10x the engine's time; at most 30 us per sample.

Reading the DE columns: both methods evaluate the same batched objective (DE profits from
every speed-up of it as much as the engine does). The engine needs far fewer evaluations (see
"engine evals" below, SUMT runs only; its starts rank about 3000 candidates on a coarse path
besides), but its refining SUMT runs make them in small batches (one point and its
finite-difference stencil per call), where numpy's per-call overhead dominates, while DE
evaluates a whole generation per call. On a job with 3 free variables in a small box
(abb_rectangle_cell) DE's generations are small and it closes in within a few dozen of them,
while the engine still screens all eight branches.

Engine details per job (branch, final beta, DE and random-search evaluation counts, DE's f_m and
penalty at its best point):

| job | samples | branch | beta | engine runs s | engine s per seed | engine evals | DE t-match per seed s | DE evals | DE branch | DE f_m | DE penalty | RS evals |
|---|---|---|---|---|---|---|---|---|---|---|---|---|
"""
        + "\n".join(
            f"| {f.name} | {f.samples} | {f.branch} | {f.beta:.3g} | "
            f"{', '.join(f'{t:.3f}' for t in f.engine_times)} | "
            f"{', '.join(f'{t:.3f}' for t in f.seed_times)} | {f.engine_evaluations} | "
            f"{', '.join(fmt(t, '.2f', '>budget') for t in f.de_seed_times)} | "
            f"{f.de_evaluations} | {f.de_branch} | "
            f"{fmt(f.de_f_m)} | {fmt(f.de_penalty, '.3g')} | {f.rs_evaluations} |"
            for f in figs
        )
        + "\n"
    )
    return text


POSITIONER_HEADER = HEADER[:2] + ("positioner", "branches") + HEADER[2:]


def positioner_row(f: JobFigures) -> list[str]:
    """Table cells of a job in the positioner section (a reference job: positioner '-')."""
    cells = row(f)
    return cells[:2] + [f.positioner or "- (reference)", branch_space(f)] + cells[2:]


def branch_space(f: JobFigures) -> str:
    """'robot x positioner' branches searched, e.g. '8 x 2'."""
    return f"{f.robot_branches} x {f.positioner_branches}"


def pair(branch: int, positioner_branch: int, f: JobFigures) -> str:
    """A branch as 'robot/positioner' on a job with positioner branches, else the robot's."""
    return f"{branch}/{positioner_branch}" if f.positioner is not None else str(branch)


def positioner_section(
    figs: list[JobFigures],
    refs: list[JobFigures],
    args: argparse.Namespace,
    total_s: float,
    engine_written: bool,
) -> str:
    """Section ``positioner`` of ``bench/RESULTS.md``: the positioner jobs (sec. 8.1), and the
    run's jobs without one as references when section ``engine`` was not rewritten."""
    now, cmd = run_line(args, total_s)
    rows = [positioner_row(f) for f in figs + refs]
    table = "\n".join(
        ["| " + " | ".join(POSITIONER_HEADER) + " |", "|" + "---|" * len(POSITIONER_HEADER)]
        + ["| " + " | ".join(r) + " |" for r in rows]
    )
    if engine_written:
        reference = (
            "The jobs without a positioner ran in the same run: their rows in the section\n"
            "above are the reference for these."
        )
    elif refs:
        reference = (
            "Rows marked `- (reference)` are jobs without a positioner run in the same run,\n"
            "as a reference on this shared machine (the section above is from an earlier run)."
        )
    else:
        reference = "No job without a positioner ran in this run."
    details = "\n".join(
        f"| {f.name} | {f.samples} | {pair(f.branch, f.positioner_branch, f)} | {f.beta:.3g} | "
        f"{', '.join(f'{t:.3f}' for t in f.engine_times)} | "
        f"{', '.join(f'{t:.3f}' for t in f.seed_times)} | {f.engine_evaluations} | "
        f"{', '.join(fmt(t, '.2f', '>budget') for t in f.de_seed_times)} | "
        f"{f.de_evaluations} | {pair(f.de_branch, f.de_positioner_branch, f)} | "
        f"{fmt(f.de_f_m)} | {fmt(f.de_penalty, '.3g')} | {f.rs_evaluations} |"
        for f in figs + refs
    )
    return f"""## Positioner jobs (sec. 8.1)

- Date: {now}
- Commit: {commit()}
- Machine: {machine()} (shared with other work: timings are noisy; compare rows of one run)
- Command: {cmd}

{table}

{reference} Columns as in the section above, and:

- **positioner**: the catalog table and how its angles follow the path: `down-hand` (eq.
  25-28: the angles turn the torch's approach axis along gravity at every sample, two
  solutions on a 2-axis table, the positioner branch held along the path) or `angles given`
  (per path frame, linear in between). The placement is the table's base pose.
- **branches**: robot IK branches x positioner branches. The engine solves each positioner
  branch and keeps the certified one with the lowest f_m; DE and random search take the
  branch variable over all of these pairs (each row evaluated on
  `replace(problem, coordination=problem.coordination.with_branch(k))`).
- **engine s**: target (issue 14) under 3 s for each positioner job.

Reading the rows: on a down-hand job the engine's time is two solves, one per positioner
branch, each screening and refining every IK branch; DE and random search spread the same
budget over the 16 pairs. The spiral on the floor (positioner_spiral_floor) has 3 free
variables (x, y, yaw), and its objective is flat near the optimum (the table turns the seam
to the torch wherever its base stands: of 2000 uniform placements in its box a fifth are
feasible, and a tenth of those lie within 2 % of the best-known f_m), so random search
lands within 0.1 % of the engine's f_m in the engine's time and DE matches it in a few
generations; the circumferential seam leaves all six of the base's variables free, where
DE's population is 105 and its generations slow.

Details (branch as robot/positioner; **engine evals** on a positioner job are those of the
positioner branch the engine kept: the other branch's solve is not counted by the engine's
timings):

| job | samples | branch | beta | engine runs s | engine s per seed | engine evals | DE t-match per seed s | DE evals | DE branch | DE f_m | DE penalty | RS evals |
|---|---|---|---|---|---|---|---|---|---|---|---|---|
{details}
"""


#: How the baselines' rows name them.
BASELINE_TITLES = {
    "cma": "CMA-ES per branch",
    "cma-int": "CMA-ES, integer branch",
    "lbfgsb": f"L-BFGS-B x{LBFGSB_STARTS} per branch",
    "da": "dual annealing per branch",
    "de": "DE to its stopping rule",
}


@dataclass
class BaselineSummary:
    """Medians over the seeds of one baseline on one job (inf: capped / no match / none)."""

    complete_s: float
    f_m: float
    gap_pct: float | None
    within: int
    seeds: int
    t_match_s: float

    @property
    def ok(self) -> bool:
        """The median run is within 0.1 % of the best-known f_m."""
        return self.gap_pct is not None and self.gap_pct <= 100.0 * MATCH_TOLERANCE


def summarise(runs: list[BaselineRun], f: JobFigures) -> BaselineSummary:
    """The medians of a baseline's runs on job ``f``: complete time (a capped run counts as
    infinitely long), final f_m and its gap, time to the engine's f_m within the DE budget."""
    tight = f.engine_f_m * (1 + MATCH_TOLERANCE)
    f_m = median_or_inf([r.f_m for r in runs])
    gaps = [gap(r.f_m, f.best_known) for r in runs]
    return BaselineSummary(
        complete_s=median_or_inf([math.inf if r.capped else r.seconds for r in runs]),
        f_m=f_m,
        gap_pct=gap(f_m, f.best_known),
        within=sum(g is not None and g <= 100.0 * MATCH_TOLERANCE for g in gaps),
        seeds=len(runs),
        t_match_s=median_or_inf(
            [
                t if (t := r.time_to.get(tight)) is not None and t <= f.de_budget_s else math.inf
                for r in runs
            ]
        ),
    )


def ratio_cell(seconds: float, engine_s: float, bound_s: float) -> str:
    """``seconds / engine_s`` to 3 figures, ``> bound / engine`` for an infinite time."""
    if math.isinf(seconds):
        return f"> {bound_s / engine_s:.3g}"
    return f"{seconds / engine_s:.3g}"


def de_ratio_cell(f: JobFigures) -> str:
    """DE's time-to-match / engine s, as in section ``engine``."""
    return f"> {f.de_budget_s / f.engine_s:.1f}" if f.ratio is None else f"{f.ratio:.1f}"


def best_complete(f: JobFigures) -> str:
    """The fastest complete baseline run within 0.1 % of the best-known, as 'ratio (name)'."""
    done = [
        (s.complete_s, name)
        for name, runs in f.baselines.items()
        if (s := summarise(runs, f)).ok and math.isfinite(s.complete_s)
    ]
    if not done:
        return f"none (> {f.baseline_cap_s / f.engine_s:.3g})"
    seconds, name = min(done)
    return f"{seconds / f.engine_s:.3g} ({name})"


def fastest_match(f: JobFigures) -> str:
    """The baseline with the shortest median time-to-match, as 'ratio (name)'."""
    done = [
        (s.t_match_s, name)
        for name, runs in f.baselines.items()
        if math.isfinite((s := summarise(runs, f)).t_match_s)
    ]
    if not done:
        return f"none (> {f.de_budget_s / f.engine_s:.3g})"
    seconds, name = min(done)
    return f"{seconds / f.engine_s:.3g} ({name})"


def baseline_table(f: JobFigures) -> str:
    """The table of one job in section ``baselines``: one row per baseline."""
    head = (
        "baseline",
        "complete / engine",
        "complete s per seed",
        "gap %",
        "within 0.1 %",
        "f_m per seed",
        "t-match / engine",
        "t-match s per seed",
        "evals per seed",
        "stop (seed 0)",
    )
    tight = f.engine_f_m * (1 + MATCH_TOLERANCE)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, runs in f.baselines.items():
        s = summarise(runs, f)
        cells = [
            f"{name} ({BASELINE_TITLES[name]})",
            ratio_cell(s.complete_s, f.engine_s, f.baseline_cap_s),
            ", ".join(f"{'> ' if r.capped else ''}{r.seconds:.2f}" for r in runs),
            "no feasible point"
            if s.gap_pct is not None and math.isinf(s.gap_pct)
            else fmt(s.gap_pct, "+.2f"),
            f"{'yes' if s.ok else 'no'} ({s.within}/{s.seeds})",
            ", ".join(fmt(r.f_m, ".5g", "none") for r in runs),
            ratio_cell(s.t_match_s, f.engine_s, f.de_budget_s),
            ", ".join(
                f"{t:.2f}"
                if (t := r.time_to.get(tight)) is not None and t <= f.de_budget_s
                else "-"
                for r in runs
            ),
            ", ".join(str(r.evaluations) for r in runs),
            runs[0].stop.replace("|", "/"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def baselines_section(figs: list[JobFigures], args: argparse.Namespace, total_s: float) -> str:
    """Section ``baselines`` of ``bench/RESULTS.md``: every job's off-the-shelf baselines."""
    now, cmd = run_line(args, total_s)
    names = list(figs[0].baselines)
    head = (
        "job",
        "engine s",
        "run cap s",
        "DE budget s",
        "best complete baseline / engine",
        "DE t-match / engine",
        "fastest baseline t-match / engine",
    )
    summary = "\n".join(
        ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        + [
            f"| {f.name} | {f.engine_s:.3f} | {f.baseline_cap_s:.1f} | {f.de_budget_s:.1f} | "
            f"{best_complete(f)} | {de_ratio_cell(f)} | {fastest_match(f)} |"
            for f in figs
        ]
    )
    per_job = "\n\n".join(
        f"### {f.name}\n\nengine {f.engine_s:.3f} s, f_m {fmt(f.engine_f_m, '.5g')}; "
        f"best-known f_m {fmt(f.best_known, '.5g')}; run cap {f.baseline_cap_s:.1f} s "
        f"({f.baseline_cap_s / f.engine_s:.3g} x engine); DE budget {f.de_budget_s:.1f} s; "
        f"DE t-match / engine {de_ratio_cell(f)}\n\n{baseline_table(f)}"
        for f in figs
    )
    seeds = args.baseline_seeds
    return f"""## Off-the-shelf baselines on the engine's objective (bench/baselines.py)

- Date: {now}
- Commit: {commit()}
- Machine: {machine()} (shared with other work: timings are noisy; compare rows of one run)
- Command: {cmd}
- Baselines: {", ".join(names)}; seeds 0 to {seeds - 1}.
- Run cap: min({args.complete_factor:g} x engine s, {args.complete_cap:g} s), at least the DE budget min({args.de_factor:g} x engine s, {args.de_cap:g} s).

{summary}

Every baseline minimises the same batched `F = f_m + beta P` (engine's final beta) as DE in
the sections above, through `bench.common.TimedObjective`, over the same box and every
(robot, positioner) branch pair, BLAS single-threaded:

- **cma**: one pycma `CMAEvolutionStrategy` per branch (pair), in lockstep: each generation
  asks every live instance, evaluates all their candidates in one batch and tells each its
  share; variables normalised to [0, 1] with cma's `bounds`, sigma0 0.25, default popsize
  (4 + 3 ln n), uniform random start; stops on cma's default criteria per instance.
- **cma-int**: one CMA-ES over the normalised variables and the branch as an integer variable
  (`integer_variables`, range [-0.5, branches - 0.5], initial step a quarter of it); default
  criteria.
- **lbfgsb**: `scipy.optimize.minimize(method='L-BFGS-B')` from {LBFGSB_STARTS} uniform random
  starts per branch (round-robin over the branches), the gradient by forward differences
  with the engine's step, the point and its n stencil rows evaluated as one batch (as the
  engine's SUMT); scipy's default stopping rule for each start.
- **da**: scipy `dual_annealing`, one run per branch (it has no integer variables), default
  parameters and stopping rule (`maxiter` 1000); its local search L-BFGS-B (its default) with
  the same batched gradient; the branches' runs in lockstep (one thread each, their calls
  gathered into one batch per round).
- **de**: scipy `differential_evolution` as in the sections above (same seeds) but with its
  default stopping rule (`tol` 0.01, `maxiter` 1000) and its default L-BFGS-B polish.

Columns:

- **engine s**: the engine's median time (section above, same run). **run cap s**: each
  baseline run stops there if its own stopping rule has not ended it first.
- **complete / engine**: median over the seeds of the wall time of a run to its own stopping
  rule, / engine s; `> r`: the median run hit the cap (r = cap / engine s). **complete s per
  seed**: `>` marks a capped run.
- **gap %**: (median over the seeds of the f_m of the run's best constraint-satisfying point
  (`Evaluation.feasible` on the samples) - best-known f_m) / best-known f_m (for a capped run:
  its best when the cap hit). **within 0.1 %**: that gap <= 0.1 % (and in how many seeds).
- **t-match / engine**: the oracle time-to-match exactly as DE's in the section above: the
  median over the seeds of the seconds until a constraint-satisfying point with f_m <= 1.001 x
  the engine's f_m, within the DE budget (`> r`: not within it), / engine s. It is read off the
  complete run: no baseline shares its budget out (the per-branch runs of cma and da are in
  lockstep, the L-BFGS-B starts follow a fixed order), so a run's candidates do not depend on
  its budget, and a run stopped at the target would have reached it at the same time.
- **best complete baseline / engine**: the fastest median complete run whose gap is within
  0.1 %, / engine s (`none (> r)`: no baseline's median run finished within the cap with such
  an answer); **DE t-match / engine**: section above; **fastest baseline t-match / engine**:
  the shortest median t-match of the baselines here.
- **evals**: objective rows evaluated (stencil rows included); **stop**: how seed 0's run ended
  (the optimiser's messages, counted over its instances; `cap`: the run cap).

{per_job}
"""


def write_results(
    figs: list[JobFigures], args: argparse.Namespace, total_s: float, names: list[str]
) -> None:
    """Write the sections of ``bench/RESULTS.md`` whose jobs this run has all of."""
    every = job_names()
    has_positioner = {n: load_job(n).positioner is not None for n in every}
    plain = [f for f in figs if f.positioner is None]
    placed = [f for f in figs if f.positioner is not None]
    all_plain = all(n in names for n in every if not has_positioner[n])
    all_placed = all(n in names for n in every if has_positioner[n])
    engine_written = bool(plain) and all_plain
    if engine_written:
        write_section("engine", engine_section(plain, args, total_s))
        print("wrote section engine of bench/RESULTS.md")
    elif plain:
        print("section engine kept: this run has only some of its jobs")
    if placed and all_placed:
        refs = [] if engine_written else plain
        write_section(
            "positioner",
            positioner_section(placed, refs, args, total_s, engine_written),
            after="engine",
        )
        print("wrote section positioner of bench/RESULTS.md")
    elif placed:
        print("section positioner kept: this run has only some of its jobs")
    baseline_figs = [f for f in figs if f.baselines]
    if baseline_figs and all(n in names for n in every):
        write_section(
            "baselines",
            baselines_section(baseline_figs, args, total_s),
            after="positioner",
        )
        print("wrote section baselines of bench/RESULTS.md")
    elif baseline_figs:
        print("section baselines kept: this run has only some of the jobs")


def main(argv: list[str] | None = None) -> None:
    """Parse the arguments, run the bench, print the table, write RESULTS.md."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="engine solves per job (median)")
    ap.add_argument("--jobs", nargs="+", default=None, help="job names (bench/jobs/*.json stems)")
    ap.add_argument(
        "--quick", action="store_true", help="1 repeat, baselines capped at 10 s (for development)"
    )
    ap.add_argument(
        "--de-factor",
        type=float,
        default=30.0,
        help="DE / random-search budget as a multiple of the engine's time",
    )
    ap.add_argument("--de-cap", type=float, default=60.0, help="cap on that budget, seconds")
    ap.add_argument(
        "--seeds",
        type=int,
        default=5,
        help="engine seeds whose worst gap to the best-known is reported",
    )
    ap.add_argument(
        "--de-seeds",
        type=int,
        default=3,
        help="DE runs (seeds 0 ..) whose median time to the target is reported",
    )
    ap.add_argument(
        "--baselines",
        nargs="*",
        choices=list(BASELINES),
        default=list(BASELINES),
        help="off-the-shelf baselines to run to their stopping rules (bench/baselines.py); "
        "default all, none with a bare --baselines",
    )
    ap.add_argument(
        "--baseline-seeds", type=int, default=3, help="runs (seeds 0 ..) of each baseline"
    )
    ap.add_argument(
        "--complete-factor",
        type=float,
        default=100.0,
        help="cap on a baseline's complete run as a multiple of the engine's time",
    )
    ap.add_argument(
        "--complete-cap",
        type=float,
        default=10.0,
        help="cap on that cap, seconds (a run's cap is at least the DE budget)",
    )
    ap.add_argument("--no-write", action="store_true", help="do not write bench/RESULTS.md")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats, args.de_cap = 1, min(args.de_cap, 10.0)
        args.complete_cap = min(args.complete_cap, 10.0)
    names = args.jobs or job_names()
    unknown = sorted(set(names) - set(job_names()))
    if unknown:
        ap.error(f"unknown job(s) {', '.join(unknown)}; jobs are {', '.join(job_names())}")
    best = load_best_known()
    t0 = time.perf_counter()
    figs = []
    # The baselines run with BLAS single-threaded, as engine.solve runs the engine.
    with threadpool_limits(limits=1, user_api="blas"):
        for name in names:
            print(f"{name}:", flush=True)
            figs.append(
                bench_job(
                    name,
                    args.repeats,
                    args.de_factor,
                    args.de_cap,
                    best,
                    args.seeds,
                    args.de_seeds,
                    tuple(args.baselines),
                    args.baseline_seeds,
                    args.complete_factor,
                    args.complete_cap,
                )
            )
            print(
                "  " + " | ".join(f"{h}: {c}" for h, c in zip(HEADER[5:], row(figs[-1])[5:])),
                flush=True,
            )
    total = time.perf_counter() - t0
    print()
    print(markdown_table([row(f) for f in figs]))
    for f in figs:
        if f.baselines:
            print(
                f"\n{f.name}: best complete baseline / engine {best_complete(f)}; "
                f"DE t-match / engine {de_ratio_cell(f)}"
            )
            print(baseline_table(f))
    print(f"\nbench took {total / 60:.1f} min")
    if not args.no_write:
        write_results(figs, args, total, names)


if __name__ == "__main__":
    main()
