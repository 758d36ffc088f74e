"""The solver's tuning knobs: every constant of the search, named, typed and defaulted in one place.

A job does not set these (its options are :class:`engine.problem.SolverSettings`); they are the
engine's own choices, measured on the bench (``bench/RESULTS.md``), and a test or a benchmark may
pass other values through ``SolverSettings(tuning=Tuning(...))``. Every field says which step of
the method it tunes; none is a sentinel: where a step can be switched off the field is a bool or
an ``Optional`` that says so.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tuning:
    """Constants of the objective, the certificate, the initial location, SUMT and the search.

    Objective (:mod:`engine.objective`, :mod:`engine.constraints`):

    Attributes:
        reach_scale_m: a sample out of reach by ``residual`` costs ``(1 + residual /
            reach_scale_m) / det_floor`` in f_m: the singular barrier continued outside the
            reachable region (m).
        det_floor_ratio: ``1 / |det J|`` is capped at ``1 / (det_floor_ratio * det_ref)``.
        cost_floor: the smallest f_m used as a scale (for beta_0 and relative steps), so that a
            zero objective divides nothing by zero.
        penalty_exact_band_m: collision distances are computed exactly up to the penalised safe
            distance plus this; beyond it the scene may report a lower bound (the penalty is 0
            there either way) (m).
        stencil_guard_m: in a finite-difference stencil, a sample whose base-row clearance
            exceeds the penalised safe distance by more than this has a zero collision penalty
            in every row (a 1e-6 step moves no point that far), so only the base row is
            computed there (m).
        certify_prune_m: in the certificate, pairs whose cheap lower bound clears the safe
            distance by this much skip the exact query; the clearance per sample stays exact (m).
        max_violations: most violations a certificate lists (the worst first).

    Initial location (:func:`engine.sumt.branch_initial_placements`, sec. 7.2):

    Attributes:
        initial_samples: joint-space samples drawn per branch for its initial locations
            (besides the paper's rule).
        prescreen_segments: the first ranking round evaluates every candidate on at most this
            many chords of the path, without collision.
        prescreen_keep: the best candidates of each branch in that round that go on to the
            full (coarse) path (24: on the bench jobs, seeds 0-9, 16 give the same answers to
            1e-8 and 12 lose the best basin on two jobs).
        initial_shortlist: candidates re-ranked with collision checking, of those ranked
            without it.

    SUMT (:func:`engine.sumt.run_branch`, eq. 24):

    Attributes:
        fd_step: forward-difference step of the gradients (m or rad), unless the IK solver's
            tolerance asks for a larger one (:func:`engine.sumt.fd_step`).
        beta_growth: the penalty weight's factor from one stage to the next.
        max_stages: most SUMT stages of one run.
        inner_iterations: most L-BFGS-B iterations of one stage.
        inner_ftol: L-BFGS-B stops when an iteration lowers F by less than this, relative
            (f_m is then settled to about 0.01 %; the bench's gap column shows it).
        inner_gtol: L-BFGS-B stops when the largest projected gradient component is below this.

    Screening (:mod:`engine.screening`, the first SUMT stage on every branch in lockstep):

    Attributes:
        screen_armijo_c1: Armijo's sufficient-decrease constant c1 (eq. 3.6a).
        screen_max_step: largest step of one iteration in any variable (m or rad): a
            quasi-Newton model fitted to a few iterations is not trusted farther.
        screen_first_step: first step, before any curvature is known: the steepest-descent
            step is scaled so that its largest component is this (m or rad).
        screen_backtracks: most reductions of the step in one line search.
        drop_factor: a branch whose F is this many times the F of the branches kept stops
            screening; the search continues no branch over this factor of the best.
        screen_gtol: a branch stops when its largest projected gradient component is below
            this.
        screen_ftol: a branch stops when an iteration lowers phi by no more than this, relative
            to ``max(|phi|, 1)``.

    Search (:func:`engine.search.solve_single`, :func:`engine.search.solve_problem`):

    Attributes:
        screen_segments: screening runs on a coarse version of the path, on at most this many
            chords.
        screen_iterations: most quasi-Newton iterations of a branch's screening.
        refine_branches: the branches, of different arm configurations, the full SUMT
            continues after screening.
        certify_candidates: the best outcomes certified in turn, up to the first that passes.
        whole_path_share: share of the progress bar for the solve on the whole path;
            subdivided pieces share the rest.
    """

    reach_scale_m: float = 0.01
    det_floor_ratio: float = 1e-3
    cost_floor: float = 1e-12
    penalty_exact_band_m: float = 0.02
    stencil_guard_m: float = 1e-3
    certify_prune_m: float = 0.05
    max_violations: int = 50
    initial_samples: int = 384
    prescreen_segments: int = 2
    prescreen_keep: int = 24
    initial_shortlist: int = 8
    fd_step: float = 1e-6
    beta_growth: float = 10.0
    max_stages: int = 8
    inner_iterations: int = 60
    inner_ftol: float = 1e-6
    inner_gtol: float = 1e-5
    screen_armijo_c1: float = 1e-4
    screen_max_step: float = 0.25
    screen_first_step: float = 0.02
    screen_backtracks: int = 4
    drop_factor: float = 10.0
    screen_gtol: float = 1e-5
    screen_ftol: float = 1e-9
    screen_segments: int = 8
    screen_iterations: int = 8
    refine_branches: int = 2
    certify_candidates: int = 3
    whole_path_share: float = 0.8
