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
from dataclasses import dataclass

import numpy as np

from engine.objective import Evaluation, evaluate
from engine.problem import Problem
from engine.sumt import BranchOutcome, Deadline, IterationRecord, ProgressCallback, beta_0, fd_step
from engine.transforms import Array

#: Armijo's sufficient-decrease constant c1 (eq. 3.6a).
ARMIJO_C1 = 1e-4
#: Largest step of one iteration in any variable (m or rad): a quasi-Newton model fitted to a
#: few iterations is not trusted farther.
MAX_STEP = 0.25
#: First step, before any curvature is known: the steepest-descent step is scaled so that its
#: largest component is this (m or rad).
FIRST_STEP = 0.02
BACKTRACKS = 4
#: A branch whose F is this many times the F of the branches kept stops screening.
DROP_FACTOR = 10.0
GTOL = 1e-5
FTOL = 1e-9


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
    #: The evaluation at ``z``: the batch and row of the stencil base point that was accepted.
    ev: tuple[Evaluation, int] | None = None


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
    iteration, a branch whose penalised objective is more than ``DROP_FACTOR`` times the
    ``keep``-th best stops (it cannot be among those continued unless it gains that factor in
    the few iterations left; its start was already the best of many candidates). Screening
    ends when no more than ``keep`` branches are left running: the caller continues those.

    Returns one :class:`BranchOutcome` per branch, in the order given, evaluated on
    ``problem``'s samples (stage 0, at that branch's beta_0). At ``deadline``
    (``time.monotonic()`` seconds) every branch keeps its last accepted iterate.
    """
    variables = problem.variables
    free = variables.free
    n = len(free)
    lo, hi = variables.lower[free], variables.upper[free]
    h = fd_step(problem)
    starts = np.asarray(starts, dtype=float).reshape(len(branches), 6)
    history: dict[int, list[IterationRecord]] = {b: [] for b in branches}
    if n == 0:
        ev0 = evaluate(problem, starts, np.asarray(branches))
        beta = np.asarray(beta_0(problem, np.maximum(ev0.f_m, 1e-12)))
        return [
            _outcome(
                problem,
                b,
                starts[i],
                ev0.take([i]),
                beta[i],
                0,
                1,
                history[b],
                "every placement variable is fixed",
            )
            for i, b in enumerate(branches)
        ]

    def stencils(rows: list[_Branch], Z: Array, timed: bool = True) -> Evaluation:
        """The evaluation of the forward-difference stencils at ``Z (k, n)``, ``n + 1`` rows
        each, the base point first (``timed``: raise :class:`Deadline` past the deadline)."""
        if timed and time.monotonic() > deadline:
            raise Deadline
        pts = np.repeat(Z[:, None, :], n + 1, axis=1)
        pts[:, 1:] += np.eye(n) * h
        X = variables.expand(pts.reshape(len(rows) * (n + 1), n))
        which = np.repeat([r.branch for r in rows], n + 1)
        for r in rows:
            r.evaluations += n + 1
        return evaluate(problem, X, which, stencil=n + 1)

    def phi(rows: list[_Branch], ev: Evaluation) -> tuple[Array, Array, Evaluation]:
        """phi, its forward-difference gradient and the base rows' evaluation."""
        scale = np.repeat([r.f_m0 for r in rows], n + 1)
        betas = np.repeat([r.beta for r in rows], n + 1)
        values = ((ev.f_m + betas * ev.penalty) / scale).reshape(len(rows), n + 1)
        base = np.arange(len(rows)) * (n + 1)
        return values[:, 0], (values[:, 1:] - values[:, :1]) / h, ev.take(base)

    # The starts' stencils come first: their base rows give each branch's f_m0 and beta_0.
    state = [
        _Branch(b, 1.0, 0.0, variables.reduce(starts[i]), np.inf, np.zeros(n))
        for i, b in enumerate(branches)
    ]
    first = stencils(state, np.stack([s.z for s in state]), timed=False)
    f_m0 = np.maximum(first.f_m[:: n + 1], 1e-12)
    beta = np.asarray(beta_0(problem, f_m0))
    for s, f, b in zip(state, f_m0, beta):
        s.f_m0, s.beta = float(f), float(b)
    F, G, ev0 = phi(state, first)
    for i, (s, f, g) in enumerate(zip(state, F, G)):
        s.F, s.g, s.ev = float(f), g, (ev0, i)
    timed_out = False
    try:
        _drop_hopeless(state, keep)
        for it in range(iterations):
            running = [s for s in state if not s.done]
            # Once no more branches run than the caller continues, the choice is made: the
            # full SUMT takes them from here (more coarse iterations would only pre-optimise).
            if len(running) <= keep < len(state):
                for s in running:
                    s.done = f"{len(running)} branches left for {keep} runs"
                break
            if not running:
                break
            directions = [_direction(s, lo, hi) for s in running]
            alpha = np.ones(len(running))
            pending = list(range(len(running)))
            for _ in range(BACKTRACKS + 1):
                if not pending:
                    break
                rows = [running[i] for i in pending]
                trial = np.stack(
                    [np.clip(running[i].z + alpha[i] * directions[i], lo, hi) for i in pending]
                )
                F_t, G_t, ev_t = phi(rows, stencils(rows, trial))
                retry = []
                for j, i in enumerate(pending):
                    s = running[i]
                    step = trial[j] - s.z
                    slope = float(s.g @ step)
                    if np.isfinite(F_t[j]) and F_t[j] <= s.F + ARMIJO_C1 * slope:
                        _accept(s, trial[j], float(F_t[j]), G_t[j], lo, hi)
                        s.ev = (ev_t, j)
                        history[s.branch].append(
                            IterationRecord(
                                s.branch,
                                0,
                                s.beta,
                                s.iterations,
                                variables.expand(s.z).tolist(),
                                s.F * s.f_m0,
                                float(ev_t.f_m[j]),
                                float(ev_t.penalty[j]),
                            )
                        )
                        continue
                    # Minimiser of the quadratic through F(0), F'(0) and F(alpha) (eq. 3.57),
                    # kept within [0.1, 0.5] alpha.
                    curv = F_t[j] - s.F - slope if np.isfinite(F_t[j]) else np.inf
                    a_q = -slope * alpha[i] / (2.0 * curv) if curv > 0 else 0.1 * alpha[i]
                    alpha[i] = min(max(a_q, 0.1 * alpha[i]), 0.5 * alpha[i])
                    retry.append(i)
                pending = retry
            for i in pending:  # the line search failed: restart from steepest descent, or stop
                s = running[i]
                s.failures += 1
                s.H = None
                if s.failures >= 2:
                    s.done = "line search failed"
            _drop_hopeless(state, keep)
            if progress is not None:
                best = min(s.F * s.f_m0 for s in state)
                progress(
                    f"{label}screening {len(state)} branches", (it + 1) / iterations, it + 1, best
                )
    except Deadline:
        timed_out = True
    out = []
    for s in state:
        message = (
            "time limit reached"
            if timed_out
            else f"screened: {s.iterations} iterations" + (f" ({s.done})" if s.done else "")
        )
        assert s.ev is not None
        ev, row = s.ev
        out.append(
            _outcome(
                problem,
                s.branch,
                variables.expand(s.z),
                ev.take([row]),
                s.beta,
                s.iterations,
                s.evaluations,
                history[s.branch],
                message,
                timed_out,
            )
        )
    return out


def _drop_hopeless(state: list[_Branch], keep: int) -> None:
    """Stop the branches whose F is over ``DROP_FACTOR`` times the ``keep``-th best F."""
    if len(state) <= keep:
        return
    F = sorted(s.F * s.f_m0 for s in state)
    bar = DROP_FACTOR * F[keep - 1]
    for s in state:
        if not s.done and s.F * s.f_m0 > bar:
            s.done = f"dropped: F over {DROP_FACTOR:g} x the {keep} best branches'"


def _projected(g: Array, z: Array, lo: Array, hi: Array) -> Array:
    """The gradient with the components that point out of the box at an active bound zeroed."""
    return np.where(((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0)), 0.0, g)


def _direction(s: _Branch, lo: Array, hi: Array) -> Array:
    """The quasi-Newton step ``-H g`` of one branch, held at active bounds, capped."""
    g = _projected(s.g, s.z, lo, hi)
    steepest = -g * (FIRST_STEP / max(float(np.max(np.abs(g))), 1e-300))
    if s.H is None:
        d = steepest
    else:
        d = -s.H @ g
        d = np.where(((s.z <= lo) & (d < 0)) | ((s.z >= hi) & (d > 0)), 0.0, d)
        if float(g @ d) >= 0.0:  # not a descent direction once projected
            d, s.H = steepest, None
    big = float(np.max(np.abs(d))) if d.size else 0.0
    return d * (MAX_STEP / big) if big > MAX_STEP else d


def _accept(s: _Branch, z: Array, F: float, g: Array, lo: Array, hi: Array) -> None:
    """Move branch ``s`` to ``z`` and update its inverse Hessian (BFGS, eq. 6.17)."""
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
        # (I - rho s y^T) H (I - rho y s^T) + rho s s^T, multiplied out: one product H y.
        Hy = H @ dy
        s.H = (
            H
            - rho * (np.outer(step, Hy) + np.outer(Hy, step))
            + (rho * rho * float(dy @ Hy) + rho) * np.outer(step, step)
        )
    if float(np.max(np.abs(_projected(g, z, lo, hi)))) < GTOL:
        s.done = "gradient below tolerance"
    elif decrease <= FTOL * max(abs(F), 1.0):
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
        penalty_free=bool(ev.satisfied(problem.safe_distance)[0]),
        history=history,
        message=message,
        timed_out=timed_out,
    )
