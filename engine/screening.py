"""Screening: the first SUMT stage (eq. 24 at beta_0) on every IK branch at once, in lockstep.

Sec. 7.2 asks for one SUMT run per branch region. Most branches of a solve only have to show
that they cannot win, so :func:`engine.search.solve_single` first screens them all for a few
quasi-Newton iterations on a coarse version of the path and continues only the best. A branch's
screening run is tiny (a handful of placements on a few dozen samples), where the fixed cost of
one vectorised evaluation dominates; run one after the other, eight branches pay it eight times
per iteration. Here every branch takes its iteration together: one call to
:func:`engine.objective.evaluate` (one branch per row) evaluates every branch's trial point and
its forward-difference stencil.

The method per branch is the first stage of :func:`engine.sumt.run_branch`:

    minimise  phi(z) = (f_m + beta_0 P) / f_m0      over the free variables z, within their bounds,

with ``beta_0 = 1e3 f_m0 / segments`` and ``f_m0`` the f_m of the start (the same scaling), by
BFGS on the inverse Hessian (Nocedal and Wright, alg. 6.1; the first update scaled by
``s.y / y.y``, eq. 6.20), the bounds kept by projection (a component that would leave its box is
held at the bound), and a backtracking line search on the Armijo condition (eq. 3.6a) with
quadratic interpolation. A branch stops when its projected gradient or its last decrease is
below tolerance, when its line search fails twice, or after ``iterations`` accepted steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from engine.objective import Evaluation, evaluate
from engine.problem import Problem
from engine.sumt import BranchOutcome, Deadline, IterationRecord, ProgressCallback, beta_0, fd_step
from engine.transforms import Array
from engine.tuning import Tuning


@dataclass
class _Branch:
    """The state of one branch's run."""

    branch: int
    f_m0: float
    beta: float
    z: Array
    F: float
    g: Array
    H: Array | None = None
    iterations: int = 0
    evaluations: int = 0
    failures: int = 0
    done: str = ""
    #: The evaluation at ``z``: the stencil batch and the row of its base point that was
    #: accepted (taken out of the batch only for the outcome).
    ev: tuple[Evaluation, int] | None = None
    history: list[IterationRecord] = field(default_factory=list)


def screen_branches(
    problem: Problem,
    branches: tuple[int, ...],
    starts: Array,
    deadline: float,
    iterations: int,
    keep: int,
    progress: ProgressCallback | None = None,
    label: str = "",
) -> list[BranchOutcome]:
    """The first SUMT stage on every branch of ``branches`` from ``starts (len(branches), 6)``.

    ``keep`` is how many branches the caller continues: at the start and after every
    iteration, a branch whose penalised objective is more than ``Tuning.drop_factor`` times the
    ``keep``-th best stops (it cannot be among those continued unless it gains that factor in
    the few iterations left; its start was already the best of many candidates). Screening
    ends when no more than ``keep`` branches are left running: the caller continues those.

    Returns one :class:`BranchOutcome` per branch, in the order given, evaluated on
    ``problem``'s samples (stage 0, at that branch's beta_0). At ``deadline``
    (``time.monotonic()`` seconds) every branch keeps its last accepted iterate.
    """
    starts = np.asarray(starts, dtype=float).reshape(len(branches), -1)
    run = _Lockstep(problem, deadline)
    if run.n == 0:
        return _fixed(problem, branches, starts)
    state = run.begin(branches, starts)
    timed_out = False
    try:
        _drop_hopeless(state, keep, run.tuning.drop_factor)
        for it in range(iterations):
            running = _running(state, keep)
            if not running:
                break
            run.iteration(running)
            _drop_hopeless(state, keep, run.tuning.drop_factor)
            if progress is not None:
                best = min(s.F * s.f_m0 for s in state)
                progress(
                    f"{label}screening {len(state)} branches", (it + 1) / iterations, it + 1, best
                )
    except Deadline:
        timed_out = True
    return [run.outcome(s, timed_out) for s in state]


def _fixed(problem: Problem, branches: tuple[int, ...], starts: Array) -> list[BranchOutcome]:
    """The outcomes when every placement variable is fixed: each start, evaluated."""
    ev0 = evaluate(problem, starts, np.asarray(branches))
    beta = np.asarray(beta_0(problem, np.maximum(ev0.f_m, problem.settings.tuning.cost_floor)))
    return [
        _outcome(
            problem,
            b,
            starts[i],
            ev0.take([i]),
            beta[i],
            0,
            1,
            [],
            "every placement variable is fixed",
        )
        for i, b in enumerate(branches)
    ]


def _running(state: list[_Branch], keep: int) -> list[_Branch]:
    """The branches to iterate next; none once no more run than the caller continues.

    Then the choice is made: the full SUMT takes them from here (more coarse iterations would
    only pre-optimise), and they are marked done.
    """
    running = [s for s in state if not s.done]
    if len(running) <= keep < len(state):
        for s in running:
            s.done = f"{len(running)} branches left for {keep} runs"
        return []
    return running


class _Lockstep:
    """Every branch's BFGS iteration on phi (module docstring), all of them in one batch.

    Holds what the branches share: the problem, its free variables and their box, the
    forward-difference step, the deadline and the constants (``problem.settings.tuning``).
    """

    def __init__(self, problem: Problem, deadline: float) -> None:
        self.problem = problem
        self.variables = problem.variables
        free = self.variables.free
        self.n = len(free)
        self.lo, self.hi = self.variables.lower[free], self.variables.upper[free]
        self.tuning = problem.settings.tuning
        self.h = fd_step(problem)
        #: The forward-difference steps ``h e_i``, one row per free variable.
        self.steps = np.eye(self.n) * self.h
        self.deadline = deadline

    def stencils(self, rows: list[_Branch], Z: Array, timed: bool = True) -> Evaluation:
        """The evaluation of the forward-difference stencils at ``Z (k, n)``, ``n + 1`` rows
        each, the base point first (``timed``: raise :class:`Deadline` past the deadline)."""
        if timed and time.monotonic() > self.deadline:
            raise Deadline
        n = self.n
        pts = np.repeat(Z[:, None, :], n + 1, axis=1)
        pts[:, 1:] += self.steps
        X = self.variables.expand(pts.reshape(len(rows) * (n + 1), n))
        which = np.repeat([r.branch for r in rows], n + 1)
        for r in rows:
            r.evaluations += n + 1
        return evaluate(self.problem, X, which, stencil=n + 1)

    def phi(self, rows: list[_Branch], ev: Evaluation) -> tuple[Array, Array, list[int]]:
        """phi, its forward-difference gradient and the base rows' indices in ``ev``."""
        n = self.n
        scale = np.repeat([r.f_m0 for r in rows], n + 1)
        betas = np.repeat([r.beta for r in rows], n + 1)
        values = ((ev.f_m + betas * ev.penalty) / scale).reshape(len(rows), n + 1)
        base = list(range(0, len(rows) * (n + 1), n + 1))
        return values[:, 0], (values[:, 1:] - values[:, :1]) / self.h, base

    def begin(self, branches: tuple[int, ...], starts: Array) -> list[_Branch]:
        """Every branch at its start: the starts' stencils (not timed) give each branch's
        f_m0 and beta_0, then phi and its gradient there."""
        state = [
            _Branch(b, 1.0, 0.0, self.variables.reduce(starts[i]), np.inf, np.zeros(self.n))
            for i, b in enumerate(branches)
        ]
        first = self.stencils(state, np.stack([s.z for s in state]), timed=False)
        f_m0 = np.maximum(first.f_m[:: self.n + 1], self.tuning.cost_floor)
        beta = np.asarray(beta_0(self.problem, f_m0))
        for s, f, b in zip(state, f_m0, beta):
            s.f_m0, s.beta = float(f), float(b)
        F, G, base = self.phi(state, first)
        for s, f, g, row in zip(state, F, G, base):
            s.F, s.g, s.ev = float(f), g, (first, row)
        return state

    def iteration(self, running: list[_Branch]) -> None:
        """One quasi-Newton iteration of every branch of ``running``: its direction, the line
        search, and for a branch whose line search failed a restart from steepest descent
        (the second failure in a row stops it)."""
        directions = [_direction(s, self.lo, self.hi, self.tuning) for s in running]
        for i in self.line_search(running, directions):
            s = running[i]
            s.failures += 1
            s.H = None
            if s.failures >= 2:
                s.done = "line search failed"

    def line_search(self, running: list[_Branch], directions: list[Array]) -> list[int]:
        """Backtracking on the Armijo condition (eq. 3.6a), every branch's trial in one batch,
        for at most ``Tuning.screen_backtracks`` reductions of the step; the indices of the
        branches whose line search failed."""
        alpha = np.ones(len(running))
        D = np.stack(directions)
        pending = list(range(len(running)))
        for _ in range(self.tuning.screen_backtracks + 1):
            if not pending:
                break
            rows = [running[i] for i in pending]
            # z + alpha d per branch, clipped to the box: one array operation for all of them.
            trial = np.clip(
                np.stack([r.z for r in rows]) + alpha[pending, None] * D[pending], self.lo, self.hi
            )
            ev_t = self.stencils(rows, trial)
            F_t, G_t, base = self.phi(rows, ev_t)
            retry = []
            for j, i in enumerate(pending):
                s = running[i]
                slope = float(s.g @ (trial[j] - s.z))
                if np.isfinite(F_t[j]) and F_t[j] <= s.F + self.tuning.screen_armijo_c1 * slope:
                    _accept(s, trial[j], float(F_t[j]), G_t[j], self.lo, self.hi, self.tuning)
                    s.ev = (ev_t, base[j])
                    self._record(s, ev_t, base[j])
                    continue
                alpha[i] = _backtrack(float(F_t[j]), s.F, slope, float(alpha[i]))
                retry.append(i)
            pending = retry
        return pending

    def _record(self, s: _Branch, ev: Evaluation, row: int) -> None:
        """Add branch ``s``'s accepted iterate (row ``row`` of ``ev``) to its history."""
        s.history.append(
            IterationRecord(
                s.branch,
                0,
                s.beta,
                s.iterations,
                self.variables.expand(s.z).tolist(),
                s.F * s.f_m0,
                float(ev.f_m[row]),
                float(ev.penalty[row]),
            )
        )

    def outcome(self, s: _Branch, timed_out: bool) -> BranchOutcome:
        """Branch ``s``'s outcome at its last accepted iterate."""
        message = (
            "time limit reached"
            if timed_out
            else f"screened: {s.iterations} iterations" + (f" ({s.done})" if s.done else "")
        )
        assert s.ev is not None
        ev, row = s.ev
        return _outcome(
            self.problem,
            s.branch,
            self.variables.expand(s.z),
            ev.take([row]),
            s.beta,
            s.iterations,
            s.evaluations,
            s.history,
            message,
            timed_out,
        )


def _backtrack(F_t: float, F: float, slope: float, alpha: float) -> float:
    """The next trial step after ``alpha`` failed the Armijo condition: the minimiser of the
    quadratic through phi(0) = ``F``, phi'(0) = ``slope`` and phi(alpha) = ``F_t`` (eq. 3.57),
    kept within [0.1, 0.5] alpha."""
    curv = F_t - F - slope if np.isfinite(F_t) else np.inf
    a_q = -slope * alpha / (2.0 * curv) if curv > 0 else 0.1 * alpha
    return min(max(a_q, 0.1 * alpha), 0.5 * alpha)


def _drop_hopeless(state: list[_Branch], keep: int, factor: float) -> None:
    """Stop the branches whose F is over ``factor`` times the ``keep``-th best F."""
    if len(state) <= keep:
        return
    F = sorted(s.F * s.f_m0 for s in state)
    bar = factor * F[keep - 1]
    for s in state:
        if not s.done and s.F * s.f_m0 > bar:
            s.done = f"dropped: F over {factor:g} x the {keep} best branches'"


def _projected(g: Array, z: Array, lo: Array, hi: Array) -> Array:
    """The gradient with the components that point out of the box at an active bound zeroed."""
    return np.where(((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0)), 0.0, g)


def _direction(s: _Branch, lo: Array, hi: Array, tuning: Tuning) -> Array:
    """The quasi-Newton step ``-H g`` of one branch, held at active bounds, capped (at
    ``screen_max_step``; ``screen_first_step`` without curvature)."""
    g = _projected(s.g, s.z, lo, hi)
    steepest = -g * (tuning.screen_first_step / max(float(np.abs(g).max()), 1e-300))
    if s.H is None:
        d = steepest
    else:
        d = -s.H @ g
        d = np.where(((s.z <= lo) & (d < 0)) | ((s.z >= hi) & (d > 0)), 0.0, d)
        if float(g @ d) >= 0.0:  # not a descent direction once projected
            d, s.H = steepest, None
    big = float(np.abs(d).max()) if d.size else 0.0
    cap = tuning.screen_max_step
    return d * (cap / big) if big > cap else d


def _accept(s: _Branch, z: Array, F: float, g: Array, lo: Array, hi: Array, tuning: Tuning) -> None:
    """Move branch ``s`` to ``z`` and update its inverse Hessian (BFGS, eq. 6.17); it is done
    when its projected gradient is below ``screen_gtol`` or its decrease below ``screen_ftol``
    (relative to ``max(|F|, 1)``)."""
    step, dy = z - s.z, g - s.g
    sy = float(step @ dy)
    decrease = s.F - F
    s.z, s.F, s.g = z, F, g
    s.iterations += 1
    s.failures = 0
    yy = float(dy @ dy)
    if sy > 1e-12 * math.sqrt(float(step @ step) * yy):
        H = np.eye(len(z)) * (sy / yy) if s.H is None else s.H  # eq. 6.20
        rho = 1.0 / sy
        # (I - rho s y^T) H (I - rho y s^T) + rho s s^T, multiplied out: one product H y; the
        # outer products by broadcasting (s Hy^T's transpose is Hy s^T, element for element).
        Hy = H @ dy
        sHy = step[:, None] * Hy
        s.H = H - rho * (sHy + sHy.T) + (rho * rho * float(dy @ Hy) + rho) * (step[:, None] * step)
    if float(np.abs(_projected(g, z, lo, hi)).max()) < tuning.screen_gtol:
        s.done = "gradient below tolerance"
    elif decrease <= tuning.screen_ftol * max(abs(F), 1.0):
        s.done = "no further decrease"


def _outcome(
    problem: Problem,
    branch: int,
    X: Array,
    ev: Evaluation,
    beta: float,
    iterations: int,
    evaluations: int,
    history: list[IterationRecord],
    message: str,
    timed_out: bool = False,
) -> BranchOutcome:
    return BranchOutcome(
        branch=branch,
        X=np.asarray(X, dtype=float).copy(),
        evaluation=ev,
        beta=float(beta),
        stages=1,
        iterations=iterations,
        evaluations=evaluations,
        penalty_free=bool(ev.feasible[0]),
        history=history,
        message=message,
        timed_out=timed_out,
    )
