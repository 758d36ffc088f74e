"""One placement solve: SUMT on every IK branch, certify the best, subdivide when none is feasible.

This is what the CLI and the service's workers call (through :func:`engine.solve_job`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from engine.certify import Certificate, certify
from engine.objective import evaluate
from engine.problem import Problem
from engine.screening import screen_branches
from engine.sumt import (
    BranchOutcome,
    BranchRun,
    ProgressCallback,
    branch_initial_placements,
    run_together,
)


@dataclass
class Solution:
    """The outcome of a solve on one (sub)path.

    Attributes:
        problem: the problem solved.
        best: the chosen branch outcome (the certified one if any, else the best by penalty and
            objective, so an infeasible answer still shows what was tried).
        certificate: the fine re-check of ``best``.
        outcomes: every branch's outcome, in branch order.
        subpaths: the pieces, when the path had to be subdivided.
        timings: seconds spent in each phase, and the number of objective evaluations.
    """

    problem: Problem
    best: BranchOutcome
    certificate: Certificate
    outcomes: list[BranchOutcome]
    subpaths: list[Solution] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    certified: dict[int, Certificate] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.certificate.passed

    @property
    def status(self) -> str:
        if self.feasible:
            return "feasible"
        if self.subpaths and all(s.feasible for s in self.subpaths):
            return "subdivided"
        return "infeasible"


class PhaseProgress:
    """Maps the per-run progress of :func:`run_branch` onto one monotone fraction of the solve.

    A solve's phases take these shares of its span ``[lo, hi)``: screening every branch
    ``SCREEN_SHARE``, the refined SUMT runs ``REFINE_SHARE``, the certificate the rest; within
    a phase the runs report ``fraction`` (their stage / stages) inside it (runs side by side
    share it; a reserve run after them reports in it again). The reported fraction never goes
    back, so a dashboard's bar only moves forward.
    """

    SCREEN_SHARE = 0.25
    REFINE_SHARE = 0.65

    def __init__(self, progress: ProgressCallback | None, lo: float = 0.0, hi: float = 1.0) -> None:
        self.progress = progress
        self.lo, self.hi = lo, hi
        self.start, self.width = lo, 0.0
        self.reported = lo
        self.objective = True

    def phase(self, start: float, width: float, objective: bool = True) -> None:
        """The next runs report inside ``[start, start + width)`` of this span (0..1 units).

        ``objective=False`` withholds their objective values (screening runs on a coarse path,
        whose f_m is not comparable with the whole path's).
        """
        self.start = self.lo + (self.hi - self.lo) * start
        self.width = (self.hi - self.lo) * width
        self.objective = objective

    def __call__(self, stage: str, fraction: float, iteration: int, best: float | None) -> None:
        f = self.start + self.width * min(max(fraction, 0.0), 1.0)
        self.reported = max(self.reported, min(f, self.hi))
        if self.progress is not None:
            self.progress(stage, self.reported, iteration, best if self.objective else None)


def _rank(o: BranchOutcome) -> tuple[bool, float]:
    """Constraint-satisfying outcomes first, by objective; the others by how far they are off."""
    return (not o.penalty_free, o.objective if o.penalty_free else float(o.evaluation.penalty[0]))


def _screen_rank(o: BranchOutcome) -> float:
    """The penalised objective at the screening stage's beta: what the full SUMT continues."""
    return float(o.evaluation.total(o.beta)[0])


def _refine_choice(
    screened: list[BranchOutcome],
    count: int,
    twin: Callable[[int], int | None],
    drop_factor: float,
) -> tuple[list[BranchOutcome], list[BranchOutcome]]:
    """The branches to continue after screening, and those held in reserve.

    Viable branches are those whose screened F is within ``drop_factor`` of the best (the
    others are as hopeless as the branches screening drops). The ``count`` best of them are
    continued, skipping the wrist twin of a branch already chosen (``twin``: the solver's
    ``IKSolver.wrist_twin``, None for a branch without one; a twin has the same f_m everywhere,
    so a second run on it finds the same optimum, unless the wrist's own limits or collisions
    hold the first back). The other viable branches, skipped twins included, are the reserve,
    best first: the caller runs one when fewer than ``count`` branches were chosen and none of
    their runs met the constraints.
    """
    ranked = sorted(screened, key=_screen_rank)
    bar = drop_factor * max(_screen_rank(ranked[0]), 0.0)
    viable = [o for o in ranked if _screen_rank(o) <= bar]
    chosen: list[BranchOutcome] = []
    for o in viable:
        if len(chosen) < count and all(twin(c.branch) != o.branch for c in chosen):
            chosen.append(o)
    return chosen, [o for o in viable if o not in chosen]


def solve_single(
    problem: Problem,
    deadline: float,
    progress: ProgressCallback | None = None,
    label: str = "",
    span: tuple[float, float] = (0.0, 1.0),
) -> Solution:
    """SUMT on the IK branches from their initial locations; certify the best few.

    Every branch region is searched (sec. 7.2: one run per region between singularities), in
    two rounds so the time goes where the optima are: a screening round runs the first SUMT
    stage for a few iterations on every branch, on a coarse version of the path (at most
    ``Tuning.screen_segments`` chords); the full SUMT on the whole path then continues,
    warm-started, on the ``Tuning.refine_branches`` best screened branches of different arm
    configurations (see :func:`_refine_choice`). Branches left after screening keep their
    screened result and are reported.

    The steps: screen (:func:`_screen`), choose (:func:`_refine_choice`), refine
    (:func:`_refine`), certify (:func:`_certify_best`).

    ``progress`` gets one fraction for the whole call, within ``span`` (see
    :class:`PhaseProgress`).
    """
    t0 = time.monotonic()
    report = PhaseProgress(progress, *span)
    branches = problem.settings.branches or tuple(range(len(problem.robot.ik.branches)))
    screened = _screen(problem, branches, deadline, report, label)
    # The choice is made on the screened (coarse-path) F; then every branch is re-evaluated.
    tuning = problem.settings.tuning
    queue, reserve = _refine_choice(
        screened, tuning.refine_branches, problem.robot.ik.wrist_twin, tuning.drop_factor
    )
    _on_whole_path(problem, screened)
    by_branch = {o.branch: o for o in screened}
    incumbent = min((o.objective for o in screened if o.penalty_free), default=np.inf)
    for refined in _refine(problem, queue, reserve, deadline, incumbent, report, label):
        by_branch[refined.branch] = refined
    outcomes = [by_branch[b] for b in branches]
    t1 = time.monotonic()
    chosen, certified = _certify_best(problem, outcomes, report, label)
    t2 = time.monotonic()
    return Solution(
        problem=problem,
        best=chosen,
        certificate=certified[chosen.branch],
        outcomes=outcomes,
        timings={
            "optimise_s": t1 - t0,
            "certify_s": t2 - t1,
            "evaluations": float(sum(o.evaluations for o in outcomes)),
        },
        certified=certified,
    )


def _screen(
    problem: Problem,
    branches: tuple[int, ...],
    deadline: float,
    report: PhaseProgress,
    label: str,
) -> list[BranchOutcome]:
    """Screen every branch: its initial location (sec. 7.2; the job's own start where it gives
    one), then the first SUMT stage on the coarse path (:func:`screen_branches`), within a
    quarter of the time left. The outcomes are of the coarse path; each records its start."""
    tuning = problem.settings.tuning
    screening = problem.coarse(tuning.screen_segments)
    if problem.initial is not None:
        starts = np.repeat(problem.initial[None], len(branches), axis=0)
    else:
        starts = np.stack(
            [
                X[0]
                for X in branch_initial_placements(
                    screening,
                    branches,
                    count=1,
                    drop=(tuning.drop_factor, tuning.refine_branches),
                )
            ]
        )
    report.phase(0.0, PhaseProgress.SCREEN_SHARE, objective=False)
    screened = screen_branches(
        screening,
        branches,
        starts,
        time.monotonic() + 0.25 * (deadline - time.monotonic()),
        tuning.screen_iterations,
        tuning.refine_branches,
        report,
        label,
    )
    for o, X0 in zip(screened, starts):
        o.start = X0.copy()
    return screened


def _on_whole_path(problem: Problem, screened: list[BranchOutcome]) -> None:
    """Re-evaluate the screened outcomes on the whole path (screening's numbers are of the
    coarse path), in place, so every branch is reported on the same samples."""
    whole = evaluate(
        problem, np.stack([o.X for o in screened]), np.asarray([o.branch for o in screened])
    )
    for i, o in enumerate(screened):
        o.evaluation = whole.take([i])
        o.penalty_free = bool(o.evaluation.feasible[0])


def _refine(
    problem: Problem,
    queue: list[BranchOutcome],
    reserve: list[BranchOutcome],
    deadline: float,
    incumbent: float,
    report: PhaseProgress,
    label: str,
) -> list[BranchOutcome]:
    """The full SUMT (:class:`BranchRun`) on the chosen branches, each warm-started at its
    screened result: all of them side by side (:func:`run_together`: one objective call per
    step for all), within the time left; then, while none of the runs met the constraints and
    fewer than ``Tuning.refine_branches`` ran, the reserve's best, one at a time.
    ``incumbent``, the best feasible f_m so far, lets a run stop once it cannot win (a run
    that ends feasible becomes the others' incumbent). The refined outcomes, with their
    screening counts and history prepended."""
    runs = problem.settings.tuning.refine_branches
    chosen = queue[:runs]
    report.phase(PhaseProgress.SCREEN_SHARE, PhaseProgress.REFINE_SHARE)
    out = _refined(problem, chosen, deadline, incumbent, report, label)
    while len(out) < runs and reserve and not any(o.penalty_free for o in out):
        # The wrist twin, when its arm's run found nothing.
        share = (deadline - time.monotonic()) / (runs - len(out))
        out += _refined(
            problem, [reserve.pop(0)], time.monotonic() + share, incumbent, report, label
        )
    return out


def _refined(
    problem: Problem,
    screened: list[BranchOutcome],
    deadline: float,
    incumbent: float,
    report: PhaseProgress,
    label: str,
) -> list[BranchOutcome]:
    """The SUMT runs from the screened outcomes, side by side, with their screening counts,
    history and start carried over."""
    runs = [
        BranchRun(
            problem,
            o.branch,
            o.X,
            deadline,
            report,
            f"{label}branch {o.branch} ({problem.robot.ik.branches[o.branch]})",
            incumbent=incumbent,
            start_evaluation=o.evaluation,
        )
        for o in screened
    ]
    refined = run_together(runs) if runs else []
    for r, o in zip(refined, screened):
        r.iterations += o.iterations
        r.evaluations += o.evaluations
        r.history = o.history + r.history
        r.start = o.start
    return refined


def _certify_best(
    problem: Problem, outcomes: list[BranchOutcome], report: PhaseProgress, label: str
) -> tuple[BranchOutcome, dict[int, Certificate]]:
    """Certify the ``Tuning.certify_candidates`` best outcomes (by :func:`_rank`) in turn, up to the
    first that passes; the chosen outcome (that one, else the best by rank) and the
    certificates made, by branch."""
    certified: dict[int, Certificate] = {}
    done = PhaseProgress.SCREEN_SHARE + PhaseProgress.REFINE_SHARE
    candidates = problem.settings.tuning.certify_candidates
    for k, o in enumerate(sorted(outcomes, key=_rank)[:candidates]):
        report.phase(done + (1.0 - done) * k / candidates, 0.0)
        report(f"{label}certifying branch {o.branch}", 0.0, 0, o.objective)
        cert = certify(problem, o.X, o.branch)
        certified[o.branch] = cert
        if cert.passed:
            return o, certified
    return min(outcomes, key=_rank), certified


def solve_problem(problem: Problem, progress: ProgressCallback | None = None) -> Solution:
    """Solve, and if no single placement is feasible split the path (end of sec. 7.2).

    The path is halved at its middle frame, recursively, until every piece has a feasible
    placement or the pieces would exceed ``max_subpaths`` or be a single segment.
    """
    settings = problem.settings
    deadline = time.monotonic() + settings.time_limit_s
    whole_share = settings.tuning.whole_path_share
    whole = _solve_positioner_branches(problem, deadline, progress, span=(0.0, whole_share))
    if whole.feasible or not settings.subdivide or len(problem.frames) < 3:
        _done(progress, whole)
        return whole

    pieces: list[Solution] = []
    pending = [(0, len(problem.frames) - 1)]
    while pending:
        first, last = pending.pop(0)
        sub = problem.subpath(first, last)
        if first == 0 and last == len(problem.frames) - 1:
            result = None
        else:
            if time.monotonic() >= deadline:
                break
            label = f"frames {sub.first_frame}-{sub.first_frame + last - first}: "
            # Each piece gets half of what is left of the bar: the number of pieces is not
            # known in advance, and the bar must not go back.
            lo = 1.0 - (1.0 - whole_share) * 0.5 ** len(pieces)
            result = _solve_positioner_branches(
                sub, deadline, progress, label, span=(lo, (1.0 + lo) / 2.0)
            )
        if result is not None and result.feasible:
            pieces.append(result)
            continue
        can_split = last - first >= 2 and len(pieces) + len(pending) + 2 <= settings.max_subpaths
        if can_split:
            mid = (first + last) // 2
            pending[:0] = [(first, mid), (mid, last)]
        elif result is not None:
            pieces.append(result)
    whole.subpaths = sorted(pieces, key=lambda s: s.problem.first_frame)
    _done(progress, whole)
    return whole


def _solve_positioner_branches(
    problem: Problem,
    deadline: float,
    progress: ProgressCallback | None,
    label: str = "",
    span: tuple[float, float] = (0.0, 1.0),
) -> Solution:
    """:func:`solve_single` once per positioner branch (the down-hand solutions of a 2-axis
    table, sec. 8.1; one without a positioner), each holding its branch along the path; the
    certified one with the lowest f_m, else the best by :func:`_rank`."""
    coordination = problem.coordination
    if coordination is None or coordination.branches == 1:
        return solve_single(problem, deadline, progress, label, span)
    n = coordination.branches
    lo, hi = span
    solutions = []
    for k in range(n):
        part = (lo + (hi - lo) * k / n, lo + (hi - lo) * (k + 1) / n)
        branch_problem = replace(problem, coordination=coordination.with_branch(k))
        solutions.append(
            solve_single(branch_problem, deadline, progress, f"{label}positioner {k}: ", part)
        )
    feasible = [s for s in solutions if s.feasible]
    if feasible:
        chosen = min(feasible, key=lambda s: s.best.objective)
    else:
        chosen = min(solutions, key=lambda s: _rank(s.best))
    # The work of every positioner branch counts, not only the kept one's.
    for key in {k for s in solutions for k in s.timings}:
        chosen.timings[key] = sum(s.timings.get(key, 0.0) for s in solutions)
    return chosen


def _done(progress: ProgressCallback | None, solution: Solution) -> None:
    if progress is not None:
        progress("done", 1.0, sum(o.iterations for o in solution.outcomes), solution.best.objective)
