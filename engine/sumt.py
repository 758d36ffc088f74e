"""SUMT: the sequential unconstrained minimisation of eq. 24, from the initial location of sec. 7.2.

For one IK branch (a region of joint space bounded by singularities, in which 1/|det J| is
well behaved) the search

1. picks an initial location (:func:`branch_initial_placements`, every branch's candidates
   ranked in shared batches): the paper's rule puts the joints that
   cause no singularity in mid-travel and each singular joint half-way between its singularity
   and its limit, then solves ``[part] = [robot(q0)][tool][point(mid)]^-1`` so the middle of the
   path sits at the tool (sec. 7.2); and
2. minimises ``F = f_m + beta * P`` for ``beta = beta_0, 10 beta_0, 100 beta_0, ...`` (Fiacco and
   McCormick), each inner minimisation warm-started from the last (:func:`run_branch`, whose
   state and steps are :class:`BranchRun`).

The inner minimiser is L-BFGS-B, a quasi-Newton method like the paper's Dennis and Schnabel,
with the user's inequality bounds as box bounds, so they hold exactly at every iterate; eq. 22's
penalty is still evaluated and stays 0. The gradient is by forward differences, all n+1
placements of one gradient evaluated in one vectorised batch. An inner minimisation stops when
an iteration lowers F by less than ``inner_ftol`` relative (1e-6: f_m is then settled to about
0.01 %; the bench's gap column shows it). The constants of every step are fields of
:class:`engine.tuning.Tuning`, read from ``problem.settings.tuning``.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field

import numpy as np

from engine.constraints import Clearance
from engine.lbfgsb import compiled_routine, lbfgsb_steps, minimize_lbfgsb
from engine.objective import Evaluation, evaluate, signed_manipulability, solve_branches
from engine.problem import Problem
from engine.transforms import Array, compose_all, inverse, matrix_to_placement

ProgressCallback = Callable[[str, float, int, float | None], None]
"""progress(stage, fraction, iteration, best_objective): stage is a short human label."""


class Deadline(Exception):
    """The solve's time limit was reached inside a minimisation."""


@dataclass
class IterationRecord:
    """One accepted iterate of the inner minimiser (the data of the paper's Figures 8-11)."""

    branch: int
    stage: int
    beta: float
    iteration: int
    x: list[float]
    objective: float
    manipulability: float
    penalty: float


@dataclass
class BranchOutcome:
    """What the SUMT run on one branch ended with.

    ``penalty_free`` says that the final iterate meets every constraint on the quadrature samples
    (:attr:`Evaluation.feasible`); the certificate has the last word on feasibility.
    """

    branch: int
    X: Array
    evaluation: Evaluation
    beta: float
    stages: int
    iterations: int
    evaluations: int
    penalty_free: bool
    history: list[IterationRecord] = field(default_factory=list)
    message: str = ""
    timed_out: bool = False
    start: Array | None = None  # the initial location (sec. 7.2) the branch's search began at

    @property
    def objective(self) -> float:
        return float(self.evaluation.f_m[0])


def fd_step(problem: Problem) -> float:
    """Forward-difference step (m or rad) of the gradients for ``problem``.

    ``Tuning.fd_step``, or the square root of the IK solver's tolerance (``IKSolver.tol``, 0.0
    for a closed form) where that is larger: a numerical solver converges to ``tol`` (1e-10),
    so the objective carries noise of that order, and a step of sqrt(noise) balances it against
    the truncation error (with 1e-6 the noisy gradients of a URDF arm cost L-BFGS-B's line
    searches a third more evaluations).
    """
    return max(problem.settings.tuning.fd_step, math.sqrt(float(problem.robot.ik.tol)))


def beta_0(problem: Problem, f_m0: Array | float) -> Array | float:
    """The first stage's penalty weight for a start with objective ``f_m0``: a penalty of 1e-3
    (rad^2 or m^2 per path segment) costs as much as f_m itself."""
    return 1e3 * np.asarray(f_m0) / max(len(problem.frames) - 1, 1)


def paper_initial_joints(problem: Problem) -> list[Array]:
    """Joint vectors of the paper's rule (sec. 7.2): mid-travel, singular joints half-way.

    A joint with a known singular value s (``RobotModel.singular_joints``) is put half-way
    between s and the nearer of its limit or the next singularity s +- pi on each side, giving
    one vector per combination of sides. Ranges over 2 pi are taken within (-pi, pi].
    """
    robot = problem.robot
    lo = np.maximum(robot.lower, -np.pi)
    hi = np.minimum(robot.upper, np.pi)
    mid = (lo + hi) / 2.0
    singular = sorted(robot.singular_joints.items())
    out = []
    for signs in np.ndindex(*(2,) * len(singular)):
        q = mid.copy()
        for (j, s), side in zip(singular, signs):
            end = min(robot.upper[j], s + np.pi) if side == 0 else max(robot.lower[j], s - np.pi)
            q[j] = (s + end) / 2.0
        out.append(q)
    return out


def initial_placements(
    problem: Problem, branch: int, count: int = 4, samples: int | None = None
) -> Array:
    """Candidate initial locations ``(count, 6)`` for ``branch``, best first.

    One branch of :func:`branch_initial_placements`.
    """
    return branch_initial_placements(problem, (branch,), count, samples)[0]


def branch_initial_placements(
    problem: Problem,
    branches: tuple[int, ...],
    count: int = 4,
    samples: int | None = None,
    drop: tuple[float, int] | None = None,
) -> list[Array]:
    """Candidate initial locations ``(count, 6)`` for each of ``branches``, best first.

    Candidate poses of the flange come from the paper's joint vectors and from a seeded sample
    of ``samples`` joint vectors per branch (default ``Tuning.initial_samples``); each pose is
    solved on the branch (so the candidate lies in that branch's region) and the part is placed
    so the middle path frame is at the tool (sec. 7.2). The placements are moved into the user's
    bounds and ranked by the penalised objective at beta = 1e3 relative weight, so a start that
    buries the part in the robot loses. The ranking runs in rounds, each on fewer candidates and
    a finer or fuller model: every candidate without collision checking on at most
    ``Tuning.prescreen_segments`` chords of the path, the best ``Tuning.prescreen_keep`` on
    ``problem``'s samples without collision (IK, |det J| and joint limits are cheap), then the
    best ``Tuning.initial_shortlist`` with it. Every branch's candidates share each round's
    evaluation (one IK branch per row).

    A placement problem has several local optima per branch region; the sample size is what
    makes the start land in the best one's basin across seeds (measured on the six bench jobs,
    seeds 0-9: 48 samples left gaps up to 16 % to the best known, 384 samples at most 1 %).

    ``drop = (factor, keep)`` tells that the caller drops every branch whose start has a
    penalised objective ``F = f_m + beta_0 P`` (``beta_0`` of that start) over ``factor`` times
    the ``keep``-th best start's, as :func:`engine.screening.screen_branches` does. The last
    round (with collision, the costly one) then runs first on the ``keep`` branches with the
    lowest lower bound of F, the same F without the collision penalty, and skips the branches
    whose bound already exceeds ``factor`` times the worst F of those: the caller would drop
    them with any of their candidates. They keep their best candidates without collision.
    """
    tuning = problem.settings.tuning
    candidates = _candidates(
        problem, branches, tuning.initial_samples if samples is None else samples
    )
    bare = problem.without(Clearance)
    rounds = [(bare.coarse(tuning.prescreen_segments), tuning.prescreen_keep)]
    if problem.scene is not None:
        rounds.append((bare, tuning.initial_shortlist))
    bounds: list[float] | None = None
    for model, keep in rounds:
        if all(len(X) <= keep for X, _ in candidates):
            continue
        order, evs = _ranked(model, candidates, branches)
        candidates = [(X[o[:keep]], m[o[:keep]]) for (X, m), o in zip(candidates, order)]
        if model is bare:  # the problem's samples without collision: F less f_ca, a lower bound
            bounds = [
                float(np.min(_start_F(problem, e.take(o[:keep])))) for e, o in zip(evs, order)
            ]
    todo = list(range(len(branches)))
    if drop is not None and bounds is not None and len(branches) > drop[1]:
        factor, keep = drop
        first = sorted(todo, key=lambda i: bounds[i])[:keep]
        worst = max(
            float(_start_F(problem, e)[0])
            for e in _last_round(problem, candidates, branches, first, count)
        )
        todo = [i for i in todo if i not in first and bounds[i] <= factor * worst]
        for i in set(range(len(branches))) - set(first) - set(todo):
            candidates[i] = (candidates[i][0][:count], candidates[i][1][:count])
    _last_round(problem, candidates, branches, todo, count)
    return [X for X, _ in candidates]


def _start_F(problem: Problem, ev: Evaluation) -> Array:
    """``F = f_m + beta_0 P`` of placements as starts of a SUMT run (``beta_0`` of each)."""
    floor = problem.settings.tuning.cost_floor
    return ev.f_m + np.asarray(beta_0(problem, np.maximum(ev.f_m, floor))) * ev.penalty


def _last_round(
    problem: Problem,
    candidates: list[tuple[Array, Array]],
    branches: tuple[int, ...],
    which: list[int],
    count: int,
) -> list[Evaluation]:
    """Rank the candidates of branches ``which`` on ``problem`` and keep their ``count`` best,
    in place; the kept candidates' evaluations, per branch of ``which``."""
    if not which:
        return []
    order, evs = _ranked(problem, [candidates[i] for i in which], tuple(branches[i] for i in which))
    for i, o in zip(which, order):
        X, m = candidates[i]
        candidates[i] = (X[o[:count]], m[o[:count]])
    return [e.take(o[:count]) for e, o in zip(evs, order)]


def _candidates(
    problem: Problem, branches: tuple[int, ...], samples: int
) -> list[tuple[Array, Array]]:
    """For each branch: placements ``(C, 6)`` from the paper's and ``samples`` random joint
    vectors posed on it, and |det J| at each candidate's pose ``(C,)``.

    Each branch draws its own vectors (seeded by the solve's seed and the branch); forward and
    inverse kinematics run for all branches in one batch.
    """
    robot = problem.robot
    paper = np.array(paper_initial_joints(problem))
    lo = np.maximum(robot.lower, -np.pi)
    hi = np.minimum(robot.upper, np.pi)
    rng = np.random.default_rng
    drawn = [  # uniform(lo, hi) to the bit, without its broadcasting of the bounds
        lo + (hi - lo) * rng(problem.settings.seed + 7919 * b).random((samples, robot.n_joints))
        for b in branches
    ]
    q_all = np.concatenate([part for d in drawn for part in (paper, d)])
    per = len(paper) + samples
    T = robot.chain.forward(q_all)
    torch = compose_all(T, problem.tcp[None]).reshape(-1, 4, 4)  # [robot][tool]
    coordination = problem.coordination
    if coordination is not None:  # sec. 8.1: the torch's approach axis along gravity
        torch = coordination.align_torch(torch)
        T = compose_all(torch, problem.tcp_inverse[None]).reshape(-1, 4, 4)
    which = np.repeat(np.asarray(branches), per)
    q_b, _ = solve_branches(problem, T[:, None], which)
    q_b = q_b[:, 0]
    point = problem.frames[len(problem.frames) // 2]
    # [part] = [robot][tool][point(mid)]^-1, eq. 1 solved for the part; with a positioner
    # eq. 29 then gives its base, at the angles the start assumes mid-path.
    placed = compose_all(torch, inverse(point)[None]).reshape(-1, 4, 4)
    if coordination is not None:
        placed = coordination.base_for(placed, coordination.start_angles())
    X_all = problem.variables.clip(problem.full_placements(matrix_to_placement(placed)))
    found = np.all(np.isfinite(q_b), axis=-1)
    measure = np.full(len(q_b), np.nan)
    measure[found] = np.abs(signed_manipulability(problem, q_b[found]))  # one call for all
    out = []
    for i in range(len(branches)):
        rows = slice(i * per, (i + 1) * per)
        ok = found[rows]
        if not np.any(ok):  # the branch is empty for every candidate: start from the raw samples
            out.append((X_all[rows], np.abs(signed_manipulability(problem, q_all[rows]))))
        else:
            out.append((X_all[rows][ok], measure[rows][ok]))
    return out


def _ranked(
    problem: Problem, candidates: list[tuple[Array, Array]], branches: tuple[int, ...]
) -> tuple[list[Array], list[Evaluation]]:
    """For each branch's candidates ``(X, measure)``, their indices by the penalised objective
    on ``problem``'s samples, best first (``measure``, |det J| at each candidate's pose, breaks
    ties), and their evaluation. Every branch's candidates go through one evaluation."""
    sizes = [len(X) for X, _ in candidates]
    ev = evaluate(
        problem, np.concatenate([X for X, _ in candidates]), np.repeat(np.asarray(branches), sizes)
    )
    cuts = np.concatenate([[0], np.cumsum(sizes)])
    out, evs = [], []
    for (_X, measure), a, b in zip(candidates, cuts[:-1], cuts[1:]):
        e = ev.take(slice(a, b))
        f_m0 = max(float(np.median(e.f_m)), problem.settings.tuning.cost_floor)
        score = e.f_m + beta_0(problem, f_m0) * e.penalty - 1e-9 * measure  # stable tie-break
        out.append(np.argsort(score, kind="stable"))
        evs.append(e)
    return out, evs


def run_branch(
    problem: Problem,
    branch: int,
    start: Array,
    deadline: float,
    progress: ProgressCallback | None = None,
    label: str = "",
    incumbent: float = np.inf,
    start_evaluation: Evaluation | None = None,
) -> BranchOutcome:
    """SUMT (eq. 24) on one IK branch from the placement ``start (6,)``.

    Stops when a stage ends with every penalty zero (feasible on the samples, and larger beta
    would not move the minimiser), after ``Tuning.max_stages`` stages, or at ``deadline``
    (``time.monotonic()`` seconds), returning the best iterate so far: on a deadline, the last
    iterate L-BFGS-B accepted in the stage it interrupted (the end of the previous stage when
    that stage accepted none).

    ``incumbent`` is the objective f_m of the best constraint-satisfying placement found so far
    (on any branch). The exterior penalty function bounds the constrained optimum from below
    (min F_beta <= f*, and it rises with beta), so a stage ending with F above the incumbent
    proves this branch cannot win and the run stops there ("pruned").

    ``start_evaluation``: ``evaluate(problem, start[None], branch)`` where the caller has it.
    """
    return BranchRun(
        problem, branch, start, deadline, progress, label, incumbent, start_evaluation
    ).run()


def run_together(runs: list[BranchRun]) -> list[BranchOutcome]:
    """The runs' stage loops (:meth:`BranchRun.stages`) side by side, their outcomes in order.

    At every step each unfinished run asks for one objective batch (a stencil of n + 1
    points); the batches of all of them are evaluated as one call, each row on its own run's
    branch, and handed back. A batch of a few rows costs mostly its call, not its rows (the
    fixed cost of the objective's numpy steps): two runs' stencils in one call take about 0.7
    of two calls. Each row's values are those of the run's own call. A run past its deadline
    gets :class:`Deadline` instead (its interrupted stage ends as :func:`run_branch`
    describes). When a run ends constraint-satisfying, its f_m becomes the incumbent of the
    others (``incumbent`` of :func:`run_branch`), as if it had run first.
    """
    outcomes: dict[int, BranchOutcome] = {}
    pending: dict[int, Array] = {}
    searches = {i: run.stages() for i, run in enumerate(runs)}

    def step(i: int, move: Callable[[], Array]) -> None:
        """Run ``i`` to its next batch (``move``: start, answer or interrupt it), or its end."""
        try:
            pending[i] = move()
        except StopIteration as stop:
            pending.pop(i, None)
            outcomes[i] = stop.value
            if stop.value.penalty_free:
                for other in runs:
                    other.incumbent = min(other.incumbent, stop.value.objective)

    for i, search in searches.items():
        step(i, search.__next__)
    while pending:
        now = time.monotonic()
        for i in [i for i in pending if now > runs[i].deadline]:
            step(i, functools.partial(searches[i].throw, Deadline()))
        if pending:
            for i, ev in _evaluate_together(runs, pending).items():
                step(i, functools.partial(searches[i].send, ev))
    return [outcomes[i] for i in range(len(runs))]


def _evaluate_together(runs: list[BranchRun], pending: dict[int, Array]) -> dict[int, Evaluation]:
    """The evaluation of each pending batch (by run), all of one size in one call (runs of one
    problem; each run counts its rows)."""
    order = sorted(pending)
    sizes = {len(pending[i]) for i in order}
    if len(order) == 1 or len(sizes) > 1:
        return {i: runs[i].evaluate_batch(pending[i]) for i in order}
    size = sizes.pop()
    first = runs[order[0]]
    X = np.concatenate([runs[i].variables.expand(pending[i]) for i in order])
    branches = np.repeat(np.asarray([runs[i].branch for i in order]), size)
    ev = evaluate(first.problem, X, branches, stencil=size)
    out = {}
    for k, i in enumerate(order):
        runs[i].evaluations += size
        out[i] = ev.take(slice(k * size, (k + 1) * size))
    return out


class BranchRun:
    """The state of one :func:`run_branch` call and its steps.

    State: the current point ``z`` of the free variables (where the next stage starts), the
    best point ``best_z`` with its evaluation ``ev`` (the end of the last completed stage, or
    the last accepted iterate of an interrupted one), the stage and its ``beta``, the counters
    (objective ``evaluations``, accepted ``iterations``) and the ``history`` of accepted
    iterates. Every objective batch reads the clock once and raises :class:`Deadline` past
    ``deadline``.
    """

    def __init__(
        self,
        problem: Problem,
        branch: int,
        start: Array,
        deadline: float,
        progress: ProgressCallback | None = None,
        label: str = "",
        incumbent: float = np.inf,
        start_evaluation: Evaluation | None = None,
    ) -> None:
        self.problem = problem
        self.tuning = problem.settings.tuning
        self.variables = problem.variables
        self.branch = branch
        self.start = start
        self.deadline = deadline
        self.progress = progress
        self.label = label
        self.incumbent = incumbent
        self.h = fd_step(problem)
        self.z = self.variables.reduce(start)
        #: The forward-difference steps ``h e_i``, one row per free variable.
        self.steps = np.eye(len(self.z)) * self.h
        self.ev = (
            start_evaluation
            if start_evaluation is not None
            else evaluate(problem, start[None], branch)
        )
        self.best_z = self.z.copy()
        #: f_m at the start: the scale of F (the first stage's F starts near 1).
        self.f_m0 = max(float(self.ev.f_m[0]), self.tuning.cost_floor)
        self.beta0 = float(beta_0(problem, self.f_m0))
        self.beta = self.beta0
        self.stage = 0
        self.evaluations = int(start_evaluation is None)
        self.iterations = 0
        self.history: list[IterationRecord] = []
        #: (F, f_m, P) of every stencil base point evaluated, by the point's bytes.
        self.cache: dict[bytes, tuple[float, float, float]] = {}
        #: The stage's stencil batches by their base point's bytes: row 0 of each is the base
        #: point's evaluation (exact: the plain evaluation of that point), taken when needed.
        self.base: dict[bytes, Evaluation] = {}
        self.bounds = self._bounds()

    def run(self) -> BranchOutcome:
        """The stage loop of eq. 24 (:meth:`stages`), each objective batch evaluated alone."""
        return run_together([self])[0]

    def stages(self) -> Generator[Array, Evaluation, BranchOutcome]:
        """The stage loop of eq. 24: ``beta = beta_0 beta_growth^k`` for ``k < max_stages``,
        each stage's minimisation warm-started at the previous stage's minimiser.

        A generator: it yields each objective batch it needs, ``zs (k, n)`` of the free
        variables (a point and its forward-difference neighbours), takes their evaluation back
        (``send``: :meth:`evaluate_batch` of them, or the same rows of a larger batch) and
        returns the outcome. The driver (:func:`run_together`) may evaluate several runs'
        batches as one; it throws :class:`Deadline` in at a yield past the run's deadline."""
        if len(self.variables.free) == 0:
            return self._fixed()
        for stage in range(self.tuning.max_stages):
            self.stage = stage
            self.beta = self.beta0 * self.tuning.beta_growth**stage
            try:
                yield from self._minimise()
            except Deadline:
                self._keep_last_accepted()
                return self._outcome("time limit reached", timed_out=True)
            self._end_stage()
            message = self._stop_reason()
            if message:
                return self._outcome(message)
        return self._outcome(
            f"penalties still {float(self.ev.penalty[0]):.3g} after {self.tuning.max_stages} stages"
        )

    def evaluate_batch(self, zs: Array) -> Evaluation:
        """The evaluation of the batch ``zs (k, n)`` (one stencil), counted."""
        self.evaluations += len(zs)
        return evaluate(self.problem, self.variables.expand(zs), self.branch, stencil=len(zs))

    def _stencil(self, zc: Array) -> Array:
        """``zc`` and its forward-difference neighbours: one batch of n + 1 points."""
        return np.concatenate([zc[None], zc + self.steps])

    def _gradient(self, zc: Array, ev: Evaluation) -> tuple[float, Array]:
        """F / f_m0 at ``zc`` (at the stage's beta) and its forward-difference gradient, from
        the evaluation of ``zc``'s :meth:`_stencil`; the base point is remembered."""
        F = ev.total(self.beta) / self.f_m0
        key = zc.tobytes()
        self.cache[key] = (float(F[0] * self.f_m0), float(ev.f_m[0]), float(ev.penalty[0]))
        self.base[key] = ev
        return float(F[0]), (F[1:] - F[0]) / self.h

    def _fun(self, zc: Array) -> tuple[float, Array]:
        """F / f_m0 at ``zc`` and its gradient, evaluated here (:class:`Deadline` past the
        deadline): the objective of :meth:`_minimise`'s scipy fallback."""
        if time.monotonic() > self.deadline:
            raise Deadline
        return self._gradient(zc, self.evaluate_batch(self._stencil(zc)))

    def _accepted(self, xk: Array) -> None:
        """L-BFGS-B accepted ``xk``: count it, record it, report progress."""
        self.iterations += 1
        F, fm, pen = self.cache.get(xk.tobytes(), (float("nan"),) * 3)
        self.history.append(
            IterationRecord(
                self.branch,
                self.stage,
                self.beta,
                self.iterations,
                self.variables.expand(xk).tolist(),
                F,
                fm,
                pen,
            )
        )
        if self.progress is not None:
            self.progress(
                self.label or f"branch {self.branch}",
                min(self.stage / self.tuning.max_stages, 1.0),
                self.iterations,
                F,
            )

    def _bounds(self) -> list[tuple[float | None, float | None]]:
        """The free variables' box for L-BFGS-B (None for an infinite side)."""
        free = self.variables.free
        return [
            (float(a) if np.isfinite(a) else None, float(b) if np.isfinite(b) else None)
            for a, b in zip(self.variables.lower[free], self.variables.upper[free])
        ]

    def _minimise(self) -> Generator[Array, Evaluation, None]:
        """The stage's inner minimisation of F at ``beta``: L-BFGS-B from ``z``, which moves to
        its minimiser (``inner_ftol`` relative decrease or ``inner_gtol`` projected gradient,
        ``inner_iterations`` at most: :class:`engine.tuning.Tuning`). Yields each point's
        stencil (see :meth:`stages`); where scipy's compiled routine is missing, scipy's
        ``minimize`` runs instead and the points are evaluated here."""
        callback = self._accepted
        maxiter, ftol, gtol = (
            self.tuning.inner_iterations,
            self.tuning.inner_ftol,
            self.tuning.inner_gtol,
        )
        if compiled_routine() is None:
            res = minimize_lbfgsb(self._fun, self.z, self.bounds, callback, maxiter, ftol, gtol)
            self.z = np.asarray(res.x)
            return
        search = lbfgsb_steps(self.z, self.bounds, callback, maxiter, ftol, gtol)
        try:
            zc = next(search)
            while True:
                ev = yield self._stencil(zc)
                zc = search.send(self._gradient(zc, ev))
        except StopIteration as stop:
            self.z = np.asarray(stop.value.x)

    def _evaluation_at(self, z: Array) -> Evaluation:
        """The evaluation at ``z``: the stage's stencil base row where L-BFGS-B evaluated it,
        else one more (counted) evaluation."""
        batch = self.base.get(z.tobytes())
        if batch is not None:
            return batch.take([0])
        self.evaluations += 1
        return evaluate(self.problem, self.variables.expand(z)[None], self.branch)

    def _end_stage(self) -> None:
        """The stage's minimiser becomes the best point (L-BFGS-B ends on a point it evaluated)."""
        self.best_z = self.z.copy()
        self.ev = self._evaluation_at(self.best_z)
        self.base.clear()

    def _keep_last_accepted(self) -> None:
        """The deadline path: the interrupted stage's last accepted iterate is the best point of
        its F, so it becomes the best point (with its evaluation: that of its stencil base, or
        once more). A stage interrupted before accepting any keeps the previous stage's end."""
        if self.history and self.history[-1].stage == self.stage:
            self.best_z = self.variables.reduce(np.asarray(self.history[-1].x))
            self.ev = self._evaluation_at(self.best_z)

    def _stop_reason(self) -> str:
        """Why the run stops after this stage ("" to go on): the constraints are met on the
        samples, or F at beta exceeds the incumbent (a lower bound on this branch's optimum
        above a feasible f_m: pruned)."""
        if self.ev.feasible[0]:
            return f"constraints met after stage {self.stage} (beta = {self.beta:.3g})"
        penalised = float(self.ev.total(self.beta)[0])
        if penalised >= self.incumbent:
            return (
                f"pruned after stage {self.stage}: penalised objective "
                f"{penalised:.6g} >= best feasible {self.incumbent:.6g}"
            )
        return ""

    def _fixed(self) -> BranchOutcome:
        """The outcome when every placement variable is fixed: the start, evaluated."""
        return BranchOutcome(
            self.branch,
            self.start.copy(),
            self.ev,
            self.beta0,
            0,
            0,
            1,
            bool(self.ev.feasible[0]),
            self.history,
            "every placement variable is fixed",
        )

    def _outcome(self, message: str, timed_out: bool = False) -> BranchOutcome:
        """The outcome at the best point."""
        return BranchOutcome(
            branch=self.branch,
            X=self.variables.expand(self.best_z),
            evaluation=self.ev,
            beta=self.beta,
            stages=self.stage + 1,
            iterations=self.iterations,
            evaluations=self.evaluations,
            penalty_free=bool(self.ev.feasible[0]),
            history=self.history,
            message=message,
            timed_out=timed_out,
        )
