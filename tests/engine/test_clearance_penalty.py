"""The clearance penalty (eq. 20) in its compiled pass equals the same formula written in numpy
over the scene's distance table, bit for bit: plain rows, stencils, exact distances, carried
boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from engine.boundary import build_problem
from engine.constraints import Clearance, Trajectories
from engine.constraints.clearance import pairwise_sum
from engine.objective import trajectories
from engine.problem import Problem
from engine.sumt import branch_initial_placements
from schemas.job import parse_job

ROOT = Path(__file__).resolve().parents[2]


def _problem(path: str) -> Problem:
    return build_problem(parse_job((ROOT / path).read_text()))


def _trajectories(
    problem: Problem, X: np.ndarray, branch: np.ndarray, stencil: int = 1, exact: bool = False
) -> Trajectories:
    """What :func:`engine.objective.evaluate` hands the constraints."""
    return trajectories(problem, X, branch, stencil=stencil, exact=exact)


def _numpy_penalty(c: Clearance, t: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """eq. 20 in numpy: every pair's capped distance from the scene's table, the squared
    shortfalls below SD' summed per sample, weighted over the reachable samples."""
    settings = t.problem.settings
    sd = c.safe_distance + settings.clearance_margin
    cutoff = None if t.exact else sd + settings.tuning.penalty_exact_band_m
    B, S = t.batch, len(t.samples)
    frames = t.frames()
    carriers = None if t.carried is None else t.carried.carriers
    table = c.scene.distances(
        frames.reshape((B * S,) + frames.shape[2:]),
        t.part_poses.reshape(B * S, 4, 4),
        cutoff,
        None if carriers is None else carriers.reshape((B * S,) + carriers.shape[2:]),
    )
    columns = [table.part, table.environment, table.self_distance]
    if c.scene.carried:
        columns.append(table.carried)
    d = np.concatenate(columns, axis=1).reshape(B, S, -1)
    per_sample = np.where(t.reachable, (np.maximum(sd - d, 0.0) ** 2).sum(axis=-1), 0.0)
    return (t.weights * per_sample).sum(axis=-1), d.min(axis=-1)


def _rows(problem: Problem, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Placements scattered (0.25 m, 0.25 rad) about every branch's start, within bounds: near
    the part and the robot, where pairs come close."""
    branches = tuple(range(len(problem.robot.ik.branches)))
    starts = np.stack([X[0] for X in branch_initial_placements(problem, branches, count=1)])
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(branches), n)
    X = starts[pick] + rng.normal(scale=0.25, size=(n, starts.shape[1]))
    return problem.variables.clip(X), pick


@pytest.mark.parametrize(
    "path", ["examples/paper_extended_part.json", "bench/jobs/positioner_turntable.json"]
)
@pytest.mark.parametrize("exact", [False, True])
def test_compiled_penalty_equals_numpy_formula(path: str, exact: bool) -> None:
    problem = _problem(path)
    c = problem.constraint(Clearance)
    assert c is not None
    X, branch = _rows(problem, 48, seed=3)
    t = _trajectories(problem, X, branch, exact=exact)
    term = c.penalty(t)
    value, clearance = _numpy_penalty(c, _trajectories(problem, X, branch, exact=exact))
    assert np.count_nonzero(value) >= 3, "the test needs rows where collision is penalised"
    np.testing.assert_array_equal(term.value, value)
    np.testing.assert_array_equal(term.per_sample["clearance"], clearance)
    np.testing.assert_array_equal(term.holds, (clearance >= c.safe_distance).all(axis=-1))


def test_stencil_rows_read_their_base_row_where_it_is_far() -> None:
    problem = _problem("examples/paper_extended_part.json")
    c = problem.constraint(Clearance)
    assert c is not None
    bases, branch = _rows(problem, 4, seed=5)
    X = np.repeat(bases, 7, axis=0)
    for i in range(6):
        X[1 + i :: 7, i] += 1e-6
    branches = np.repeat(branch, 7)
    plain = c.penalty(_trajectories(problem, X, branches))
    stencil = c.penalty(_trajectories(problem, X, branches, stencil=7))
    assert np.count_nonzero(plain.value) >= 7
    np.testing.assert_array_equal(stencil.value, plain.value)
    np.testing.assert_array_equal(stencil.holds, plain.holds)


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 136, 300, 1031])
def test_pairwise_sum_is_numpys_sum(n: int) -> None:
    # Magnitudes over 11 decades: a sum in any other order differs in its last bits.
    rng = np.random.default_rng(n)
    a = rng.random(n + 5) ** 3 * 10.0 ** rng.integers(-8, 3, n + 5)
    assert pairwise_sum(a, 5, n) == a[5:].sum()
