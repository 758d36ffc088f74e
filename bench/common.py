"""Shared pieces of the placement benchmark: loading jobs, the search space, timed objectives.

The baselines minimise exactly the engine's penalised objective of eq. 24,

    F(z, b) = f_m(expand(z); b) + beta * P(expand(z); b),

with ``beta`` the engine's final penalty weight, over the free placement variables ``z`` and the
IK branch ``b`` (an integer variable: the engine searches every branch, so do the baselines):
positions within the job's bounds, angles within theirs or [-pi, pi] where the job leaves them
unbounded. On a job with a positioner whose weld is down-hand on a 2-axis table, the engine
also solves each of the two positioner branches (sec. 8.1), so ``b`` ranges over the robot's
branches times the positioner's (:func:`search_branches`), and a row is evaluated on
``replace(problem, coordination=problem.coordination.with_branch(k))``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from engine.boundary import build_problem  # noqa: E402
from engine.objective import evaluate  # noqa: E402
from engine.problem import Problem  # noqa: E402
from schemas.job import Job, parse_job  # noqa: E402

BENCH = Path(__file__).resolve().parent
JOBS_DIR = BENCH / "jobs"
BEST_KNOWN = BENCH / "best_known.json"
#: Placement variable indices that are angles (roll, pitch, yaw).
ANGLES = (3, 4, 5)


def job_names() -> list[str]:
    """Names (file stems) of every job in ``bench/jobs``, sorted."""
    return sorted(p.stem for p in JOBS_DIR.glob("*.json"))


def load_job(name: str) -> Job:
    """Parse ``bench/jobs/<name>.json``."""
    return parse_job((JOBS_DIR / f"{name}.json").read_text())


def load_problem(name: str) -> Problem:
    """The engine's numeric problem of job ``name``."""
    return build_problem(load_job(name))


def search_bounds(problem: Problem) -> np.ndarray:
    """``(n_free, 2)`` box of the free variables: the job's bounds, [-pi, pi] for open angles."""
    v = problem.variables
    lo, hi = v.lower.copy(), v.upper.copy()
    for i in ANGLES:
        if not np.isfinite(lo[i]):
            lo[i] = -np.pi
        if not np.isfinite(hi[i]):
            hi[i] = np.pi
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("a position variable is unbounded; the baselines need a finite box")
    free = v.free
    return np.column_stack([lo[free], hi[free]])


def positioner_branches(problem: Problem) -> int:
    """How many positioner branches the engine solves: 2 for down-hand on a 2-axis table, 1
    for a turntable, user-given angles or no positioner."""
    return 1 if problem.coordination is None else problem.coordination.branches


def at_positioner_branch(problem: Problem, k: int) -> Problem:
    """``problem`` holding positioner branch ``k`` (``problem`` itself without a positioner)."""
    if problem.coordination is None:
        if k != 0:
            raise ValueError(f"positioner branch {k} on a problem without a positioner")
        return problem
    if problem.coordination.branch == k:
        return problem
    return replace(problem, coordination=problem.coordination.with_branch(k))


def search_branches(problem: Problem) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The (robot, positioner) branch pairs the engine searches, as two aligned tuples: the IK
    branches of ``settings.branches`` (default all) times the positioner branches, robot
    branch fastest. Without a positioner: every robot branch, positioner branch 0."""
    robot = tuple(problem.settings.branches or range(len(problem.robot.ik.branches)))
    pairs = [(r, k) for k in range(positioner_branches(problem)) for r in robot]
    return tuple(r for r, _ in pairs), tuple(k for _, k in pairs)


RESULTS = BENCH / "RESULTS.md"


def replace_section(old: str, name: str, text: str, after: str | None = None) -> str:
    """``old`` (a RESULTS.md text) with ``text`` between the markers of section ``name``.

    A section not there yet goes right after section ``after`` where that one is there, else
    at the end.
    """
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    block = f"{begin}\n{text.rstrip()}\n{end}\n"
    if begin in old and end in old:
        a = old.index(begin)
        b = old.index(end) + len(end)
        return old[:a] + block.rstrip("\n") + old[b:]
    after_end = f"<!-- end {after} -->" if after else None
    if after_end and after_end in old:
        b = old.index(after_end) + len(after_end)
        return old[:b] + "\n\n" + block.rstrip("\n") + old[b:]
    return (old.rstrip("\n") + "\n\n" if old else "") + block


def write_section(name: str, text: str, after: str | None = None) -> None:
    """Put ``text`` into ``bench/RESULTS.md`` between the markers of section ``name``.

    The engine bench (run.py: sections ``engine`` and ``positioner``) and the service bench
    (service_latency.py) each own sections, so running one keeps the other's figures. A new
    section goes after section ``after`` (:func:`replace_section`).
    """
    old = RESULTS.read_text() if RESULTS.exists() else ""
    RESULTS.write_text(replace_section(old, name, text, after))


def load_best_known() -> dict[str, dict]:
    """``bench/best_known.json`` as a dict (empty if it does not exist yet)."""
    if BEST_KNOWN.exists():
        return json.loads(BEST_KNOWN.read_text())
    return {}


class BudgetExhausted(Exception):
    """Raised inside the objective when a baseline's time budget is spent."""


@dataclass
class TimedObjective:
    """The penalised objective F(z, b), batched, recording the best value over time.

    Attributes:
        problem: the placement problem.
        branches: the IK branches searched; the last column of a call's ``Z`` is the position
            of the branch in this tuple (rounded), the others are the free variables.
        positioner: the positioner branch of each entry of ``branches`` (the same length; see
            :func:`search_branches`); empty: the problem's own (``problem.coordination.branch``,
            or no positioner).
        beta: penalty weight of eq. 24.
        budget_s: wall-clock seconds after :meth:`start` at which a call raises
            :class:`BudgetExhausted` (checked before each batch).
        targets: f_m values to reach; ``time_to`` records when a call first got to one with
            a constraint-satisfying point (``Evaluation.feasible``: reachable, within the
            joint limits, clear by SD on the samples), as the engine's answer is. A point that
            still carries a penalty can have a lower F at a finite beta (the exterior penalty
            bounds the constrained optimum from below) and does not count.
        checkpoints: times (s after start) at which to record the best F so far.

    Besides the best F (``best_*``), it keeps the best constraint-satisfying point evaluated
    (``feasible_*``: the lowest f_m among the rows with ``Evaluation.feasible``), the answer a
    baseline hands back, and counts the rows (``evaluations``) and batches (``calls``).
    """

    problem: Problem
    branches: tuple[int, ...]
    beta: float
    positioner: tuple[int, ...] = ()
    budget_s: float = float("inf")
    targets: tuple[float, ...] = ()
    checkpoints: tuple[float, ...] = ()
    t0: float = 0.0
    best_F: float = float("inf")
    best_z: np.ndarray | None = None
    best_f_m: float = float("nan")
    best_penalty: float = float("nan")
    best_branch: int = -1
    best_positioner_branch: int = -1
    feasible_f_m: float = float("inf")
    feasible_z: np.ndarray | None = None
    feasible_branch: int = -1
    feasible_positioner_branch: int = -1
    time_to: dict[float, float] = field(default_factory=dict)
    evaluations: int = 0
    calls: int = 0
    at_checkpoint: dict[float, float] = field(default_factory=dict)
    _problems: dict[int, Problem] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.positioner and len(self.positioner) != len(self.branches):
            raise ValueError("positioner must give one positioner branch per robot branch")

    def start(self) -> None:
        """Start the clock."""
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        """Seconds since :meth:`start`."""
        return time.perf_counter() - self.t0

    def __call__(self, Z: np.ndarray, stencil: int = 1) -> np.ndarray:
        """F for rows ``Z (B, n_free + 1)`` (free variables, branch position): ``(B,)``.

        The rows are evaluated in one batch, each on its own branch (as the engine's
        screening does); with positioner branches, one batch per positioner branch.
        ``stencil``: ``Z`` is made of forward-difference stencils of this many consecutive
        rows, each on one branch (``evaluate``'s ``stencil``: the same terms, less collision
        work in the rows near their base row).
        """
        now = self.elapsed()
        self._checkpoint(now)
        if now > self.budget_s:
            raise BudgetExhausted
        Z = np.atleast_2d(Z)
        which = np.clip(np.rint(Z[:, -1]), 0, len(self.branches) - 1).astype(int)
        X = self.problem.variables.expand(Z[:, :-1])
        robot = np.asarray(self.branches)[which]
        if not self.positioner:
            ev = evaluate(self.problem, X, robot, stencil=stencil)
            F, f_m, pen, ok = ev.total(self.beta), ev.f_m, ev.penalty, ev.feasible
        else:
            pos = np.asarray(self.positioner)[which]
            F, f_m, pen = (np.empty(len(Z)) for _ in range(3))
            ok = np.zeros(len(Z), dtype=bool)
            for k in np.unique(pos):
                rows = pos == k
                ev = evaluate(self._at(int(k)), X[rows], robot[rows], stencil=stencil)
                F[rows], f_m[rows], pen[rows] = ev.total(self.beta), ev.f_m, ev.penalty
                ok[rows] = ev.feasible
        self.evaluations += len(Z)
        self.calls += 1
        i = int(np.argmin(F))
        if F[i] < self.best_F:
            self.best_F = float(F[i])
            self.best_z = Z[i, :-1].copy()
            self.best_branch = self.branches[int(which[i])]
            self.best_positioner_branch = self._positioner_of(int(which[i]))
            self.best_f_m = float(f_m[i])
            self.best_penalty = float(pen[i])
        if np.any(ok):
            j = int(np.flatnonzero(ok)[np.argmin(f_m[ok])])
            if f_m[j] < self.feasible_f_m:
                self.feasible_f_m = float(f_m[j])
                self.feasible_z = Z[j, :-1].copy()
                self.feasible_branch = self.branches[int(which[j])]
                self.feasible_positioner_branch = self._positioner_of(int(which[j]))
        if self.targets and np.any(ok):
            best_ok = float(np.min(f_m[ok]))
            for target in self.targets:
                if target not in self.time_to and best_ok <= target:
                    self.time_to[target] = self.elapsed()
        return F

    def _positioner_of(self, position: int) -> int:
        """The positioner branch of entry ``position`` of ``branches``."""
        if self.positioner:
            return self.positioner[position]
        return 0 if self.problem.coordination is None else self.problem.coordination.branch

    def _at(self, k: int) -> Problem:
        """The problem holding positioner branch ``k`` (built once)."""
        if k not in self._problems:
            self._problems[k] = at_positioner_branch(self.problem, k)
        return self._problems[k]

    def _checkpoint(self, now: float) -> None:
        for c in self.checkpoints:
            if c not in self.at_checkpoint and now >= c:
                self.at_checkpoint[c] = self.best_F

    def finish(self) -> None:
        """Record the checkpoints not yet passed with the final best (the run ended earlier)."""
        for c in self.checkpoints:
            self.at_checkpoint.setdefault(c, self.best_F)
