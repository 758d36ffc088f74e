"""Off-the-shelf optimisers on the engine's own objective: the benchmark's strongest baselines.

Every baseline minimises the same batched objective as differential evolution in
``bench/run.py``, ``F(z, b) = evaluate(problem, expand(z), b).total(beta)`` at the engine's
final ``beta``, through :class:`bench.common.TimedObjective`: the free variables ``z`` in the
box of :func:`bench.common.search_bounds`, the branch ``b`` over the (robot, positioner) pairs
of :func:`bench.common.search_branches`. A runner takes the started objective and the box and
runs to its own stopping rule; :class:`~bench.common.BudgetExhausted` (raised by the objective
when its budget is spent) ends it early. The baselines (:data:`BASELINES`):

- ``cma``: one pycma ``CMAEvolutionStrategy`` per branch, run in lockstep (:func:`run_cma`);
- ``cma-int``: one CMA-ES with the branch as an integer variable (:func:`run_cma_int`);
- ``lbfgsb``: multi-start L-BFGS-B, :data:`LBFGSB_STARTS` uniform starts per branch, batched
  forward-difference gradients (:func:`run_lbfgsb`);
- ``da``: scipy's ``dual_annealing``, one run per branch, the runs in lockstep
  (:func:`run_dual_annealing`);
- ``de``: scipy's ``differential_evolution`` to its own stopping rule (:func:`run_de`).

:func:`measure` runs one of them once, to its stopping rule or a cap, and reports the wall time,
the best constraint-satisfying f_m it evaluated and when it first got to each target f_m (the
oracle time-to-match of ``bench/run.py``).
"""

from __future__ import annotations

import math
import sys
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution, dual_annealing, minimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import BudgetExhausted, TimedObjective, search_bounds, search_branches
from engine.problem import Problem
from engine.sumt import fd_step

with warnings.catch_warnings():
    # pycma warns on import when matplotlib (its plotting) is not installed.
    warnings.filterwarnings("ignore", message="Could not import matplotlib")
    import cma

#: L-BFGS-B starts per branch (uniform in the box): 4 gives every branch a few basins for
#: about the price of one CMA-ES run per branch on these jobs.
LBFGSB_STARTS = 4
#: CMA-ES initial step size, as a fraction of the box (the variables are normalised to [0, 1]).
CMA_SIGMA0 = 0.25
#: dual_annealing's local search: L-BFGS-B with scipy's default iteration cap for it,
#: min(max(6 n, 100), 1000).
DA_LOCAL_MAXITER_MIN = 100

#: A runner: minimise the started objective over the box (free variables) and every branch
#: of the objective, with this seed, until its own stopping rule; returns how it stopped.
Runner = Callable[[TimedObjective, np.ndarray, int], str]


def _rows(Z: np.ndarray, position: int) -> np.ndarray:
    """Rows ``Z`` of free variables with the branch position appended."""
    Z = np.atleast_2d(Z)
    return np.column_stack([Z, np.full(len(Z), float(position))])


def _stencil(z: np.ndarray, box: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The forward-difference stencil at ``z`` (``z``, then ``z + h e_i``; ``- h`` where that
    would leave the box) and the signed steps."""
    steps = np.where(z + h <= box[:, 1], h, -h)
    Z = np.tile(z, (len(z) + 1, 1))
    Z[1:] += np.diag(steps)
    return Z, steps


def _cma_stop(stops: list[dict]) -> str:
    """A summary of CMA-ES termination conditions, e.g. 'tolfun x5, tolflatfitness x3'."""
    counts: dict[str, int] = {}
    for stop in stops:
        for key in stop:
            counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{k} x{v}" for k, v in sorted(counts.items()))


def run_cma(obj: TimedObjective, box: np.ndarray, seed: int, sigma0: float = CMA_SIGMA0) -> str:
    """CMA-ES, one ``cma.CMAEvolutionStrategy`` per branch, in lockstep.

    Each instance works in the free variables normalised to [0, 1] (cma's ``bounds`` option,
    its default boundary handling), from a uniform random start, with step size ``sigma0`` and
    the default population (4 + 3 ln n). Every generation asks every live instance for its
    candidates, evaluates all of them in ONE batch (each row on its instance's branch) and
    tells each instance its share. Stopping rule: cma's default termination criteria
    (``tolfun``, ``tolx``, ``tolstagnation``, ``maxiter``, ...) per instance; the run ends
    when every instance has stopped.
    """
    n, lo, width = len(box), box[:, 0], box[:, 1] - box[:, 0]
    rng = np.random.default_rng(seed)
    live = {
        b: cma.CMAEvolutionStrategy(
            rng.uniform(0.0, 1.0, n),
            sigma0,
            # cma's seed 0 means "from the clock": offset it.
            {"bounds": [0.0, 1.0], "seed": 1 + 1000 * seed + b, "verbose": -9},
        )
        for b in range(len(obj.branches))
    }
    stops: list[dict] = []
    while live:
        asked = {b: np.asarray(es.ask()) for b, es in live.items()}
        Z = np.vstack([_rows(lo + U * width, b) for b, U in asked.items()])
        F = obj(Z)
        at = 0
        for b, U in asked.items():
            live[b].tell(list(U), F[at : at + len(U)].tolist())
            at += len(U)
        for b in [b for b, es in live.items() if es.stop()]:
            stops.append(dict(live.pop(b).stop()))
    return _cma_stop(stops)


def run_cma_int(obj: TimedObjective, box: np.ndarray, seed: int, sigma0: float = CMA_SIGMA0) -> str:
    """CMA-ES, one instance over the free variables and the branch as an integer variable.

    The free variables normalised to [0, 1], the branch position in its own units within
    [-0.5, branches - 0.5] (cma's ``integer_variables`` option: integer centering and a
    minimal step on it; the objective rounds it), its initial step ``sigma0`` times the number
    of branches (a quarter of its range, as for the others). Uniform random start, default
    population (4 + 3 ln(n + 1)), one batch per generation. Stopping rule: cma's default
    termination criteria.
    """
    n, lo, width = len(box), box[:, 0], box[:, 1] - box[:, 0]
    k = len(obj.branches)
    rng = np.random.default_rng(seed)
    x0 = np.append(rng.uniform(0.0, 1.0, n), float(rng.integers(k)))
    es = cma.CMAEvolutionStrategy(
        x0,
        sigma0,
        {
            "bounds": [[0.0] * n + [-0.5], [1.0] * n + [k - 0.5]],
            "integer_variables": [n],
            "CMA_stds": [1.0] * n + [float(k)],
            "seed": 1 + 1000 * seed,
            "verbose": -9,
        },
    )
    while not es.stop():
        U = np.asarray(es.ask())
        Z = np.column_stack([lo + U[:, :n] * width, U[:, n]])
        es.tell(list(U), obj(Z).tolist())
    return _cma_stop([dict(es.stop())])


def run_lbfgsb(obj: TimedObjective, box: np.ndarray, seed: int, starts: int = LBFGSB_STARTS) -> str:
    """Multi-start L-BFGS-B: ``starts`` uniform random starts per branch.

    ``scipy.optimize.minimize(method='L-BFGS-B', bounds=box, jac=True)`` in the variables'
    own units, its gradient by forward differences with the engine's step
    (:func:`engine.sumt.fd_step`), the point and its n stencil rows evaluated as ONE batch (as
    the engine's SUMT does). The starts run one after the other, round-robin over the branches
    (start 1 of every branch, then start 2, ...). Stopping rule: scipy's defaults for each
    start (``ftol`` 2.2e-9, ``gtol`` 1e-5, 15000 iterations); the run ends after the last one.
    """
    h = fd_step(obj.problem)
    rng = np.random.default_rng(seed)
    k = len(obj.branches)
    Z0 = rng.uniform(box[:, 0], box[:, 1], size=(starts, k, len(box)))
    bounds = [tuple(b) for b in box.tolist()]
    messages: dict[str, int] = {}
    for j in range(starts):
        for b in range(k):

            def fg(z: np.ndarray, b: int = b) -> tuple[float, np.ndarray]:
                Z, steps = _stencil(z, box, h)
                F = obj(_rows(Z, b), stencil=len(Z))
                return float(F[0]), (F[1:] - F[0]) / steps

            res = minimize(fg, Z0[j, b], jac=True, method="L-BFGS-B", bounds=bounds)
            text = str(res.message).split(":")[0].lower()
            messages[text] = messages.get(text, 0) + 1
    return ", ".join(f"{m} x{c}" for m, c in sorted(messages.items()))


class _Lockstep:
    """Closed-loop optimisers (one thread each) whose objective calls share batches.

    Every worker gets an ``ask(Z, stencil)`` that hands rows to the objective and blocks; once
    every live worker waits, the main thread evaluates all their rows in ONE call of the
    objective and wakes them. A worker's sequence of calls depends only on its own answers, so
    the run is as deterministic as the workers. :class:`BudgetExhausted` in the objective is
    raised in every waiting worker (ending its optimiser) and then in the main thread.
    """

    def __init__(self, obj: TimedObjective, workers: list[Callable[..., str]]) -> None:
        self.obj = obj
        self.workers = workers
        self.cond = threading.Condition()
        self.live = set(range(len(workers)))
        self.pending: dict[int, tuple[np.ndarray, int]] = {}
        self.answers: dict[int, np.ndarray | BaseException] = {}
        self.results: dict[int, str] = {}
        self.errors: list[BaseException] = []

    def _ask(self, i: int, Z: np.ndarray, stencil: int) -> np.ndarray:
        with self.cond:
            self.pending[i] = (Z, stencil)
            self.cond.notify_all()
            self.cond.wait_for(lambda: i in self.answers)
            answer = self.answers.pop(i)
        if isinstance(answer, BaseException):
            raise answer
        return answer

    def _work(self, i: int) -> None:
        try:
            self.results[i] = self.workers[i](lambda Z, stencil=1: self._ask(i, Z, stencil))
        except BudgetExhausted:
            pass
        except BaseException as e:  # re-raised in the main thread
            self.errors.append(e)
        finally:
            with self.cond:
                self.live.discard(i)
                self.cond.notify_all()

    def run(self) -> dict[int, str]:
        """Run every worker to its end; their results by worker index."""
        threads = [
            threading.Thread(target=self._work, args=(i,), daemon=True)
            for i in range(len(self.workers))
        ]
        for t in threads:
            t.start()
        exhausted = False
        try:
            while True:
                with self.cond:
                    self.cond.wait_for(lambda: set(self.pending) >= self.live)
                    if not self.live:
                        break
                    batch = dict(self.pending)
                    self.pending.clear()
                sizes = {s for _, s in batch.values()}
                stencil = sizes.pop() if len(sizes) == 1 else 1
                try:
                    F = self.obj(np.vstack([Z for Z, _ in batch.values()]), stencil=stencil)
                    answers: dict[int, np.ndarray | BaseException] = {}
                    at = 0
                    for i, (Z, _) in batch.items():
                        answers[i] = F[at : at + len(Z)]
                        at += len(Z)
                except BaseException as e:
                    exhausted = exhausted or isinstance(e, BudgetExhausted)
                    answers = dict.fromkeys(batch, e)
                with self.cond:
                    self.answers.update(answers)
                    self.cond.notify_all()
        finally:
            for t in threads:
                t.join()
        if self.errors:
            raise self.errors[0]
        if exhausted:
            raise BudgetExhausted
        return self.results


def run_dual_annealing(obj: TimedObjective, box: np.ndarray, seed: int) -> str:
    """scipy's ``dual_annealing``, one run per branch, the runs in lockstep.

    It has no integer variables, so each branch gets its own run over the box in the
    variables' own units (default parameters: ``maxiter`` 1000, ``initial_temp`` 5230,
    ``visit`` 2.62, ``accept`` -5, random start). Its local search is its default one,
    L-BFGS-B with min(max(6 n, 100), 1000) iterations, given the batched forward-difference
    gradient of :func:`run_lbfgsb` (one batch of the point and its n stencil rows) in place of
    scipy's n single-point calls. The runs are closed loops, so each runs in a thread, and
    their objective calls are gathered into one batch per round (:class:`_Lockstep`): every
    branch advances at the same pace whatever the budget. Stopping rule: its default,
    ``maxiter`` 1000 global iterations (or ``maxfun`` 1e7) per run; the run ends when every
    branch's has.
    """
    h = fd_step(obj.problem)
    n = len(box)
    bounds = [tuple(b) for b in box.tolist()]
    seeds = np.random.SeedSequence(seed).spawn(len(obj.branches))

    def worker(b: int) -> Callable[..., str]:
        def go(ask: Callable[..., np.ndarray]) -> str:
            def f(z: np.ndarray) -> float:
                return float(ask(_rows(z, b))[0])

            def jac(z: np.ndarray) -> np.ndarray:
                Z, steps = _stencil(np.asarray(z, dtype=float), box, h)
                F = ask(_rows(Z, b), len(Z))
                return (F[1:] - F[0]) / steps

            res = dual_annealing(
                f,
                bounds,
                rng=np.random.default_rng(seeds[b]),
                minimizer_kwargs={
                    "method": "L-BFGS-B",
                    "jac": jac,
                    "bounds": bounds,
                    "options": {"maxiter": min(max(6 * n, DA_LOCAL_MAXITER_MIN), 1000)},
                },
            )
            return str(res.message[0] if isinstance(res.message, list) else res.message)

        return go

    results = _Lockstep(obj, [worker(b) for b in range(len(obj.branches))]).run()
    counts: dict[str, int] = {}
    for message in results.values():
        counts[message] = counts.get(message, 0) + 1
    return ", ".join(f"{m} x{c}" for m, c in sorted(counts.items()))


def run_de(obj: TimedObjective, box: np.ndarray, seed: int) -> str:
    """scipy's ``differential_evolution`` to its own stopping rule.

    As ``bench/run.py``'s DE (vectorised, ``updating='deferred'``, the branch an integer
    variable, default popsize 15 x variables) but with scipy's default stopping rule and
    polish: ``tol`` 0.01 (population energies' spread within 1 % of their mean), ``maxiter``
    1000, then its L-BFGS-B polish of the best point (the branch held).
    """
    k = len(obj.branches)
    bounds = np.vstack([box, [[0.0, k - 1.0]]])
    integrality = np.zeros(len(bounds), dtype=bool)
    integrality[-1] = True

    def F(x: np.ndarray) -> np.ndarray:
        return obj(np.asarray(x).T)

    res = differential_evolution(
        F,
        bounds,
        vectorized=True,
        updating="deferred",
        seed=seed,  # as bench/run.py's DE: the same seed draws the same run
        integrality=integrality,
    )
    return str(res.message)


BASELINES: dict[str, Runner] = {
    "cma": run_cma,
    "cma-int": run_cma_int,
    "lbfgsb": run_lbfgsb,
    "da": run_dual_annealing,
    "de": run_de,
}


@dataclass
class BaselineRun:
    """One run of a baseline to its stopping rule (or its cap).

    Attributes:
        name: the baseline (a key of :data:`BASELINES`).
        seed: its seed.
        seconds: wall time of the run.
        capped: the cap ended it before its stopping rule.
        stop: how it stopped (the optimiser's own words, counted over its instances).
        f_m: the lowest f_m of a constraint-satisfying point it evaluated (inf: none).
        branch: that point's robot branch; ``positioner_branch``: its positioner branch.
        time_to: seconds to first reach each target f_m with such a point.
        evaluations: rows evaluated; ``calls``: batches.
    """

    name: str
    seed: int
    seconds: float
    capped: bool
    stop: str
    f_m: float
    branch: int
    positioner_branch: int
    time_to: dict[float, float] = field(default_factory=dict)
    evaluations: int = 0
    calls: int = 0


def measure(
    problem: Problem,
    name: str,
    beta: float,
    targets: tuple[float, ...],
    cap_s: float,
    seed: int,
) -> BaselineRun:
    """Run baseline ``name`` on ``problem`` once, to its stopping rule or ``cap_s`` seconds.

    The times to the ``targets`` are those an oracle-stopped run would report: no runner
    shares its budget out (the per-branch runs of ``cma`` and ``da`` are in lockstep, the
    L-BFGS-B starts follow one another in a fixed order), so a run's sequence of candidates
    does not depend on its budget, and stopping it at the target would not change when it
    got there.
    """
    branches, positioner = search_branches(problem)
    box = search_bounds(problem)
    obj = TimedObjective(problem, branches, beta, positioner, budget_s=cap_s, targets=targets)
    obj.start()
    try:
        stop, capped = BASELINES[name](obj, box, seed), False
    except BudgetExhausted:
        stop, capped = "cap", True
    seconds = obj.elapsed()
    return BaselineRun(
        name=name,
        seed=seed,
        seconds=seconds,
        capped=capped,
        stop=stop,
        f_m=obj.feasible_f_m,
        branch=obj.feasible_branch,
        positioner_branch=obj.feasible_positioner_branch,
        time_to=dict(obj.time_to),
        evaluations=obj.evaluations,
        calls=obj.calls,
    )


def median_or_inf(values: list[float]) -> float:
    """Median of ``values`` (inf entries count as largest); inf for no values."""
    if not values:
        return math.inf
    v = sorted(values)
    m = len(v) // 2
    return v[m] if len(v) % 2 else 0.5 * (v[m - 1] + v[m])
