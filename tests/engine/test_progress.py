"""The solve's progress: one fraction for the whole solve, never going back, ending at 1."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from engine import solve_job
from schemas.job import parse_job

pytestmark = pytest.mark.slow  # full solves

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("case", ["paper_flat_table", "paper_unreachable"])
def test_progress_is_monotone_and_ends_done(case: str) -> None:
    seen: list[tuple[str, float, int, float | None]] = []
    solve_job(
        parse_job((EXAMPLES / f"{case}.json").read_text()), progress=lambda *a: seen.append(a)
    )
    fractions = [f for _, f, _, _ in seen]
    assert len(seen) > 10
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert all(a <= b for a, b in itertools.pairwise(fractions))
    assert seen[-1][0] == "done" and fractions[-1] == 1.0
    stages = [s for s, _, _, _ in seen]
    assert any(s.startswith("screening 8 branches") for s in stages)
    assert any(s.startswith("certifying branch") for s in stages)
    # The bar spreads over the solve, not a jump from 0 to 1 at the end.
    assert any(0.2 < f < 0.9 for f in fractions)
    # Screening runs on a coarse path: its f_m is not the whole path's, so it is not shown.
    assert all(best is None for s, _, _, best in seen if s.startswith("screening"))
    assert seen[-1][3] is not None
