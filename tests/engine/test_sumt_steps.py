"""The named steps of the SUMT run and of screening (engine/sumt.py, engine/screening.py).

``BranchRun`` holds one branch's SUMT state; a deadline before L-BFGS-B accepts anything keeps
the start. ``_backtrack`` is screening's step reduction after a failed Armijo test (eq. 3.57).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from engine import sumt
from engine.boundary import build_problem
from engine.objective import evaluate
from engine.screening import _backtrack
from schemas.job import parse_job

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_a_deadline_before_any_accepted_iterate_keeps_the_start(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem = build_problem(parse_job((EXAMPLES / "paper_box_seam.json").read_text()))
    start = sumt.branch_initial_placements(problem, (0,), count=1)[0][0]
    ticks = itertools.count()
    monkeypatch.setattr(sumt.time, "monotonic", lambda: float(next(ticks)))
    run = sumt.BranchRun(problem, 0, start, deadline=-1.0)
    outcome = run.run()
    assert outcome.timed_out and outcome.message == "time limit reached"
    assert outcome.history == [] and outcome.iterations == 0 and outcome.stages == 1
    np.testing.assert_allclose(outcome.X, start, rtol=0, atol=0)
    again = evaluate(problem, start[None], 0)
    assert float(outcome.evaluation.f_m[0]) == float(again.f_m[0])
    assert outcome.evaluations == 1  # the start's own evaluation; no batch ran


def test_backtrack_takes_the_quadratic_minimiser_within_a_tenth_to_a_half() -> None:
    # phi(a) = 1 - a + a^2: phi(0) = 1, phi'(0) = -1, minimiser 0.5 (F(1) = 1 fails Armijo).
    assert _backtrack(1.0, 1.0, -1.0, 1.0) == pytest.approx(0.5)
    # phi(a) = 1 - a + 4 a^2: minimiser 1/8, inside [0.1, 0.5].
    assert _backtrack(4.0, 1.0, -1.0, 1.0) == pytest.approx(0.125)
    # A very curved phi: the minimiser 1/200 is held at a tenth of the step.
    assert _backtrack(100.0, 1.0, -1.0, 1.0) == pytest.approx(0.1)
    # A non-finite trial: a tenth.
    assert _backtrack(float("nan"), 1.0, -1.0, 2.0) == pytest.approx(0.2)
    assert _backtrack(float("inf"), 1.0, -1.0, 2.0) == pytest.approx(0.2)


def test_the_run_reads_its_constants_from_the_settings_tuning() -> None:
    """SUMT's constants are ``problem.settings.tuning``'s: one stage of at most two L-BFGS-B
    iterations, at a forward-difference step of 1e-4, when the tuning says so."""
    from dataclasses import replace

    from engine.tuning import Tuning

    problem = build_problem(parse_job((EXAMPLES / "paper_box_seam.json").read_text()))
    tuning = Tuning(max_stages=1, inner_iterations=2, fd_step=1e-4)
    tuned = replace(problem, settings=replace(problem.settings, tuning=tuning))
    assert sumt.fd_step(tuned) == 1e-4 and sumt.fd_step(problem) == 1e-6
    start = sumt.branch_initial_placements(tuned, (0,), count=1)[0][0]
    outcome = sumt.run_branch(tuned, 0, start, deadline=float("inf"))
    assert outcome.stages == 1 and 1 <= outcome.iterations <= 2


def _box_seam_runs(problem, branches, deadline=float("inf"), incumbent=float("inf")):  # type: ignore[no-untyped-def]
    starts = sumt.branch_initial_placements(problem, branches, count=1)
    return [
        sumt.BranchRun(problem, b, X[0], deadline, incumbent=incumbent)
        for b, X in zip(branches, starts)
    ]


def _same_outcome(a: sumt.BranchOutcome, b: sumt.BranchOutcome) -> None:
    np.testing.assert_array_equal(a.X, b.X)
    assert a.objective == b.objective and a.message == b.message
    assert (a.iterations, a.evaluations, a.stages) == (b.iterations, b.evaluations, b.stages)
    assert [r.x for r in a.history] == [r.x for r in b.history]


def test_runs_side_by_side_answer_as_each_alone_in_fewer_calls(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """run_together evaluates the runs' stencils in one call per step: every run ends where it
    ends alone, bit for bit (each row's values do not depend on the batch around it), with
    as many calls as the longest run makes alone."""
    problem = build_problem(parse_job((EXAMPLES / "paper_box_seam.json").read_text()))
    calls = itertools.count()
    real = sumt.evaluate

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        next(calls)
        return real(*args, **kwargs)

    monkeypatch.setattr(sumt, "evaluate", counted)
    alone, alone_calls = [], []
    for run in _box_seam_runs(problem, (0, 1)):
        before = next(calls)
        alone.append(run.run())
        alone_calls.append(next(calls) - before - 1)
    runs = _box_seam_runs(problem, (0, 1))
    before = next(calls)
    together = sumt.run_together(runs)
    together_calls = next(calls) - before - 1
    for a, b in zip(alone, together):
        _same_outcome(a, b)
    assert min(alone_calls) > 3
    assert together_calls == max(alone_calls) < sum(alone_calls)


def test_a_run_past_its_deadline_stops_while_the_other_goes_on() -> None:
    problem = build_problem(parse_job((EXAMPLES / "paper_box_seam.json").read_text()))
    late, on_time = _box_seam_runs(problem, (0, 1))
    late.deadline = -1.0
    outcomes = sumt.run_together([late, on_time])
    assert outcomes[0].timed_out and outcomes[0].message == "time limit reached"
    assert outcomes[0].evaluations == 1 and outcomes[0].iterations == 0  # its start only
    assert not outcomes[1].timed_out and outcomes[1].iterations > 0
    _same_outcome(outcomes[1], _box_seam_runs(problem, (1,))[0].run())


def test_a_feasible_run_becomes_the_incumbent_of_the_runs_beside_it() -> None:
    """A run that ends meeting the constraints lowers the incumbent of the others to its f_m,
    as the best feasible f_m of a run before them would be."""
    problem = build_problem(parse_job((EXAMPLES / "paper_box_seam.json").read_text()))
    runs = _box_seam_runs(problem, (0, 1))
    outcomes = sumt.run_together(runs)
    feasible = [o.objective for o in outcomes if o.penalty_free]
    assert feasible, "the box seam has a feasible branch among 0 and 1"
    for run in runs:
        assert run.incumbent == min(feasible)
