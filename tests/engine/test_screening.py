"""Lockstep screening of the IK branches and the batched evaluation it rests on."""

from __future__ import annotations

import time
from dataclasses import replace
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from engine import solve
from engine.boundary import build_problem
from engine.kinematics.opw import OPWSolver
from engine.objective import Evaluation, evaluate
from engine.problem import Problem
from engine.screening import screen_branches
from engine.search import _refine_choice
from engine.sumt import BranchOutcome, branch_initial_placements
from engine.tuning import Tuning
from schemas.job import parse_job

ROOT = Path(__file__).resolve().parents[2]


def _problem(path: str) -> Problem:
    return build_problem(parse_job((ROOT / path).read_text()))


@pytest.fixture(scope="module")
def extended() -> Problem:
    """The paper's part with a post beside the seam: collision is active near its optima."""
    return _problem("examples/paper_extended_part.json")


@pytest.fixture(scope="module")
def bounded() -> Problem:
    """A cell with bounded x and y and fixed z, roll, pitch."""
    return _problem("bench/jobs/abb_rectangle_cell.json")


def _near(problem: Problem, n: int, seed: int) -> np.ndarray:
    X0 = branch_initial_placements(problem.coarse(8), (0,), count=1)[0][0]
    rng = np.random.default_rng(seed)
    return problem.variables.clip(X0 + rng.normal(scale=0.02, size=(n, 6)))


def test_per_row_branches_equal_one_call_per_branch(extended: Problem) -> None:
    X = _near(extended, 6, seed=1)
    branches = np.array([0, 3, 0, 5, 3, 7])
    mixed = evaluate(extended, X, branches)
    for b in np.unique(branches):
        rows = np.flatnonzero(branches == b)
        alone = evaluate(extended, X[rows], int(b))
        np.testing.assert_array_equal(mixed.q[rows], alone.q)
        np.testing.assert_array_equal(mixed.f_m[rows], alone.f_m)
        np.testing.assert_array_equal(mixed.penalty[rows], alone.penalty)
        np.testing.assert_array_equal(mixed.clearance[rows], alone.clearance)


@pytest.mark.slow
def test_stencils_of_k_rows_give_the_objective_of_plain_rows(extended: Problem) -> None:
    # The box seam's optimum buries the tool in the extended part's post (the paper's case).
    first = solve(_problem("examples/paper_box_seam.json")).best
    free = extended.variables.free
    rng = np.random.default_rng(2)
    bases = first.X + rng.normal(scale=1e-3, size=(3, 6)) * (~extended.variables.fixed)
    rows = []
    for X in bases:
        rows.append(X)
        for i in free:
            step = X.copy()
            step[i] += 1e-6
            rows.append(step)
    X = np.array(rows)
    branches = np.repeat([first.branch, first.branch, (first.branch + 1) % 8], len(free) + 1)
    plain = evaluate(extended, X, branches)
    assert np.any(plain.term("collision") > 0), "the test needs points where collision is active"
    stencil = evaluate(extended, X, branches, stencil=len(free) + 1)
    np.testing.assert_array_equal(stencil.term("collision"), plain.term("collision"))
    np.testing.assert_array_equal(stencil.total(1e3), plain.total(1e3))
    with pytest.raises(ValueError, match="stencil"):
        evaluate(extended, X[:-1], branches[:-1], stencil=len(free) + 1)


def test_screening_descends_within_bounds_and_drops_hopeless_branches(bounded: Problem) -> None:
    coarse = bounded.coarse(8)
    branches = tuple(range(8))
    starts = np.stack([X[0] for X in branch_initial_placements(coarse, branches, count=1)])
    # Two of this cell's branches reach the seam (a wrist twin pair): with one run to choose,
    # screening has to iterate on both.
    out = screen_branches(coarse, branches, starts, time.monotonic() + 60.0, 8, keep=1)
    assert [o.branch for o in out] == list(branches)
    lo, hi = bounded.variables.lower, bounded.variables.upper
    for o, X0 in zip(out, starts):
        assert o.stages == 1 and not o.timed_out
        F = [h.objective for h in o.history]
        assert all(b <= a for a, b in pairwise(F)), (o.branch, F)
        assert all(np.all(np.array(h.x) >= lo) and np.all(np.array(h.x) <= hi) for h in o.history)
        start = evaluate(coarse, X0[None], o.branch).total(o.beta)[0]
        assert o.evaluation.total(o.beta)[0] <= start
    # Most of this robot's branches cannot reach the seam from the cell's bounds: their F is
    # far above the best, and they stop early.
    final = sorted(o.evaluation.total(o.beta)[0] for o in out)
    dropped = [o for o in out if "dropped" in o.message]
    assert dropped
    assert max(o.iterations for o in out) > 0
    for o in dropped:
        assert o.iterations < 8
        assert o.evaluation.total(o.beta)[0] > final[0]  # not the one continued


def test_screening_ends_when_no_more_branches_run_than_are_continued(bounded: Problem) -> None:
    coarse = bounded.coarse(8)
    branches = tuple(range(8))
    starts = np.stack([X[0] for X in branch_initial_placements(coarse, branches, count=1)])
    out = screen_branches(coarse, branches, starts, time.monotonic() + 60.0, 8, keep=2)
    running = [o for o in out if "dropped" not in o.message]
    assert len(running) == 2 and all("2 branches left for 2 runs" in o.message for o in running)
    for o in out:  # nothing was iterated: every branch keeps its start
        assert o.iterations == 0
        np.testing.assert_array_equal(o.X, starts[o.branch])
    # With more branches left than runs, it iterates.
    out = screen_branches(coarse, (0, 4), starts[[0, 4]], time.monotonic() + 60.0, 8, keep=1)
    assert all(o.iterations > 0 for o in out)


def test_starts_skip_only_the_collision_round_of_branches_screening_drops(bounded: Problem) -> None:
    # 48 candidates per branch into the collision round (the default keeps 24, where this
    # cell's skipped branches happen to keep the start the full ranking gives them).
    tuning = replace(bounded.settings.tuning, prescreen_keep=48)
    coarse = replace(bounded, settings=replace(bounded.settings, tuning=tuning)).coarse(8)
    branches = tuple(range(8))
    full = branch_initial_placements(coarse, branches, count=1)
    pruned = branch_initial_placements(coarse, branches, count=1, drop=(10.0, 2))
    same = [i for i in range(8) if np.array_equal(full[i], pruned[i])]
    assert len(same) < 8, "the test needs a cell where some branches are hopeless"
    # Every branch whose start changed is dropped by screening at its first step, with the
    # start it got and with the start the full ranking gives it; the others screen alike.
    for starts in (full, pruned):
        out = screen_branches(
            coarse, branches, np.stack([X[0] for X in starts]), time.monotonic() + 60.0, 8, keep=2
        )
        for i in set(range(8)) - set(same):
            assert out[i].iterations == 0 and "dropped" in out[i].message
        kept = {i: o for i, o in enumerate(out) if i in same}
        if starts is full:
            reference = kept
    for i, o in kept.items():
        np.testing.assert_array_equal(o.X, reference[i].X)


def test_screening_stops_at_the_deadline(bounded: Problem) -> None:
    coarse = bounded.coarse(8)
    branches = (0, 4)
    starts = np.stack([X[0] for X in branch_initial_placements(coarse, branches, count=1)])
    out = screen_branches(coarse, branches, starts, time.monotonic() - 1.0, 8, keep=2)
    assert all(o.timed_out and o.message == "time limit reached" for o in out)
    np.testing.assert_array_equal(np.stack([o.X for o in out]), starts)


def _screened(branch: int, F: float) -> BranchOutcome:
    ev = Evaluation(
        q=np.zeros((1, 2, 6)),
        reachable=np.ones((1, 2), bool),
        residual=np.zeros((1, 2)),
        det_j=np.ones((1, 2)),
        f_m=np.array([F]),
        penalties={"joint_limits": np.zeros(1)},
        feasible=np.ones(1, bool),
        per_sample={},
    )
    return BranchOutcome(branch, np.zeros(6), ev, 1.0, 1, 8, 40, True)


def test_refine_skips_wrist_twins_and_hopeless_branches() -> None:
    twin = OPWSolver.wrist_twin
    drop = Tuning().drop_factor

    def branches(outcomes: list[BranchOutcome]) -> list[int]:
        return [o.branch for o in outcomes]

    screened = [
        _screened(b, F)
        for b, F in [(0, 152.0), (1, 151.0), (2, 9e5), (4, 157.0), (5, 151.2), (6, 2e4)]
    ]
    # 1 and 5 are twins (the same f_m everywhere): the second run goes to the next arm, 0;
    # 5 and 4 wait in reserve. Branches over drop_factor x the best (2, 6) are not viable.
    chosen, reserve = _refine_choice(screened, 2, twin, drop)
    assert (branches(chosen), branches(reserve)) == ([1, 0], [5, 4])
    # Without twins (UR, URDF arms) the two best are continued.
    chosen, reserve = _refine_choice(screened, 2, lambda b: None, drop)
    assert (branches(chosen), branches(reserve)) == ([1, 5], [0, 4])
    # One viable arm: its best branch runs, its twin only if that run finds nothing.
    alone = [_screened(4, 32.0), _screened(0, 33.0), _screened(2, 1945.0), _screened(6, 2004.0)]
    chosen, reserve = _refine_choice(alone, 2, twin, drop)
    assert (branches(chosen), branches(reserve)) == ([4], [0])


def test_the_reserve_runs_only_when_the_chosen_runs_found_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """_refine runs the chosen branches side by side; the reserve's best (the wrist twin) runs
    after them, alone, only when fewer than refine_branches ran and none met the
    constraints, with the rest of the time and the best feasible f_m as its incumbent."""
    from engine import search

    problem = _problem("examples/paper_box_seam.json")
    calls: list[tuple[list[int], float]] = []
    feasible = {4: False, 0: True}

    def refined(problem, screened, deadline, incumbent, report, label):  # type: ignore[no-untyped-def]
        calls.append(([o.branch for o in screened], incumbent))
        return [
            BranchOutcome(o.branch, o.X, o.evaluation, 1.0, 1, 3, 30, feasible[o.branch])
            for o in screened
        ]

    monkeypatch.setattr(search, "_refined", refined)
    report = search.PhaseProgress(None)
    deadline = time.monotonic() + 60.0
    out = search._refine(
        problem, [_screened(4, 32.0)], [_screened(0, 33.0)], deadline, 50.0, report, ""
    )
    assert [o.branch for o in out] == [4, 0] and calls == [([4], 50.0), ([0], 50.0)]
    # The chosen run met the constraints: the twin stays in reserve.
    calls.clear()
    feasible[4] = True
    out = search._refine(
        problem, [_screened(4, 32.0)], [_screened(0, 33.0)], deadline, 50.0, report, ""
    )
    assert [o.branch for o in out] == [4] and calls == [([4], 50.0)]
    # Two chosen branches run together, in one call; the reserve is not needed.
    calls.clear()
    two = [_screened(4, 32.0), _screened(0, 33.0)]
    out = search._refine(problem, two, [_screened(5, 34.0)], deadline, 50.0, report, "")
    assert calls == [([4, 0], 50.0)]
