"""Clearance (eq. 21), penalised by eq. 20: the robot and its tool keep the safe distance SD from
the part, the environment and themselves.

With d the signed distance of a checked pair (negative: penetration depth), the penalty per
sample is ``P_ca = sum_pairs (SD' - d)^2`` for ``d < SD'`` and 0 beyond, ``SD' = SD +
settings.clearance_margin``. For 0 < d < SD this is the paper's ``(d - SD)^2``; inside an
obstacle it keeps growing with the depth, as the paper's ``depth^2 + SD^2`` does, but without
the kink at d = 0. ``f_ca = sum_s w_s P_ca`` over the reachable samples.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from engine.collision import CollisionScene
from engine.compiled import kernel
from engine.constraints.base import (
    Check,
    Constraint,
    FineTrajectory,
    Term,
    Trajectories,
    worst_per_run,
)
from engine.transforms import Array


class Clearance(Constraint):
    """Clearance >= SD at every sample: kind ``collision``.

    Its check also reports ``min_clearance`` (m) and ``min_clearance_where`` (the pair), and
    the clearance per fine sample.

    Attributes:
        scene: robot and tool shapes, the part, the environment, the self pairs.
        safe_distance: SD (m).
    """

    term: ClassVar[str | None] = "collision"
    kinds: ClassVar[tuple[str, ...]] = ("collision",)

    def __init__(self, scene: CollisionScene, safe_distance: float) -> None:
        self.scene = scene
        self.safe_distance = float(safe_distance)

    def _terms(
        self,
        frames: Array,
        part_poses: Array,
        cutoff: float | None,
        carriers: Array | None,
        sd: float,
    ) -> tuple[Array, Array]:
        """``P_ca`` of every sample before its weight, ``sum_pairs (SD' - d)^2`` over the pairs
        with ``d < SD'``, and its smallest distance, ``(B, S)`` each, for frames
        ``(B, S, F, 4, 4)`` (``carriers (B, S, C, 4, 4)``: the positioner's frames, or None)."""
        B, S = frames.shape[:2]
        columns, cap = self.scene.distance_columns(
            frames.reshape((B * S,) + frames.shape[2:]),
            part_poses.reshape(B * S, 4, 4),
            cutoff,
            None if carriers is None else carriers.reshape((B * S,) + carriers.shape[2:]),
        )
        part, env, selfd, carried = (np.ascontiguousarray(c) for c in columns)
        per_sample, nearest = np.empty(B * S), np.empty(B * S)
        _shortfall(part, env, selfd, carried, cap, sd, per_sample, nearest)
        return per_sample.reshape(B, S), nearest.reshape(B, S)

    def _stencil_terms(
        self, t: Trajectories, carriers: Array | None, cutoff: float | None, sd: float
    ) -> tuple[Array, Array]:
        """:meth:`_terms` of a batch of stencils: every base row, and the other rows only at
        the samples where their base row is within ``tuning.stencil_guard_m`` of the penalised
        safe distance (elsewhere they read as the base row's: every pair is farther than SD'
        there, their penalty is 0 either way)."""
        size = t.stencil
        B = t.batch
        if B % size:
            raise ValueError(f"stencil: {B} rows are not a whole number of {size}-row stencils")
        base = np.arange(0, B, size)
        part_poses = t.part_poses
        p_base, d_base = self._terms(
            t.frames_at(base),
            part_poses[base],
            cutoff,
            None if carriers is None else carriers[base],
            sd,
        )
        p, d = p_base.repeat(size, axis=0), d_base.repeat(size, axis=0)
        guard = t.problem.settings.tuning.stencil_guard_m
        near = (d_base < sd + guard).repeat(size, axis=0)
        near[base] = False
        rows, cols = np.nonzero(near)
        if rows.size:
            p_near, d_near = self._terms(
                t.frames_at(rows, cols)[:, None],
                part_poses[rows, cols][:, None],
                cutoff,
                None if carriers is None else carriers[rows, cols][:, None],
                sd,
            )
            p[rows, cols], d[rows, cols] = p_near[:, 0], d_near[:, 0]
        return p, d

    def penalty(self, t: Trajectories) -> Term:
        """f_ca of eq. 20 ``(B,)``; holds where every sample clears SD (the true one). Keeps the
        smallest distance per sample as ``clearance (B, S)``."""
        settings = t.problem.settings
        sd = self.safe_distance + settings.clearance_margin
        cutoff = None if t.exact else sd + settings.tuning.penalty_exact_band_m
        B = t.batch
        carriers = None if t.carried is None else t.carried.carriers
        if t.stencil > 1 and B > 1:
            p, clearance = self._stencil_terms(t, carriers, cutoff, sd)
        else:
            p, clearance = self._terms(t.frames(), t.part_poses, cutoff, carriers, sd)
        per_sample = np.where(t.reachable, p, 0.0)
        return Term(
            (t.weights * per_sample).sum(axis=-1),
            np.all(clearance >= self.safe_distance, axis=-1),
            {"clearance": clearance},
        )

    def check(self, t: FineTrajectory) -> Check:
        """A ``collision`` violation per run of samples closer than SD, by the largest
        shortfall (m), naming the closest pair; exact smallest distance per sample (pairs whose
        cheap lower bound clears SD by ``tuning.certify_prune_m`` cannot be the smallest and
        are not queried exactly)."""
        sd = self.safe_distance
        prune = t.problem.settings.tuning.certify_prune_m
        carriers = None if t.carried is None else t.carried.carriers
        table = self.scene.nearest(t.frames, t.part_poses, sd + prune, carriers)
        clearance = np.where(t.reachable, table.minimum, np.inf)
        columns = table.closest_index()

        def name(i: int) -> str:  # only the samples reported are named (a fine path has 1000s)
            return " | ".join(table.closest_pair(i, columns[i]))

        i_min = int(np.argmin(clearance))
        violations = worst_per_run(
            t,
            clearance < sd,
            sd - clearance,
            self.kinds[0],
            lambda i, n: (
                f"{name(i)}: clearance {clearance[i] * 1e3:.1f} mm < safe distance "
                f"{sd * 1e3:.1f} mm at {t.where(i)} ({n} samples)"
            ),
            name,
        )
        min_clearance = float(clearance[i_min])
        figures = {
            "min_clearance": min_clearance if np.isfinite(min_clearance) else None,
            "min_clearance_where": f"{name(i_min)} at {t.where(i_min)}",
        }
        return Check(violations, figures, {"clearance": clearance})


@kernel
def _shortfall(
    part: Array,
    env: Array,
    selfd: Array,
    carried: Array,
    cap: float,
    sd: float,
    per_sample: Array,
    nearest: Array,
) -> None:  # pragma: no cover - compiled; tested through Clearance.penalty
    """Per sample ``n``, of the pair distances ``part[n], env[n], selfd[n], carried[n]`` in
    that order (each ``(N, k)``; ``carried`` may have no columns), each capped at ``cap`` as
    the scene's table caps them: ``per_sample[n] = sum (sd - d)^2`` over ``d < sd`` (eq. 20,
    summed in numpy's pairwise order, :func:`pairwise_sum`) and ``nearest[n]`` the smallest
    (NaN where a distance is NaN, as ``np.min``)."""
    N = part.shape[0]
    K = part.shape[1] + env.shape[1] + selfd.shape[1] + carried.shape[1]
    squares = np.empty(K)
    for n in range(N):
        k = 0
        low = math.inf
        for group in (part, env, selfd, carried):
            for j in range(group.shape[1]):
                d = group[n, j]
                if d > cap:
                    d = cap
                if not (d >= low) and not math.isnan(low):  # smaller, or the first NaN
                    low = d
                e = sd - d
                if e <= 0.0:
                    e = 0.0
                squares[k] = e * e
                k += 1
        per_sample[n] = pairwise_sum(squares, 0, K)
        nearest[n] = low


@kernel(inline="always")
def pairwise_sum(a: Array, lo: int, n: int) -> float:  # pragma: no cover - compiled
    """``a[lo:lo + n].sum()`` in numpy's order, so a compiled loop gives the same bits as the
    numpy expression it replaces: numpy sums a contiguous run pairwise, halving it (at a
    multiple of 8) down to runs of at most 128, each summed by 8 running sums
    (:func:`_run_sum`). The halving runs on an explicit stack (numba's on-disk cache cannot
    load a recursive function)."""
    if n <= 128:
        return _run_sum(a, lo, n)
    # Post-order walk of the halving tree: nodes (start, length, children pushed), sums.
    start, length = np.empty(64, np.int64), np.empty(64, np.int64)
    state, sums = np.zeros(64, np.int64), np.empty(64)
    nodes, done = 1, 0
    start[0], length[0] = lo, n
    while nodes:
        i = nodes - 1
        if length[i] <= 128:
            sums[done] = _run_sum(a, start[i], length[i])
            done += 1
            nodes -= 1
            continue
        half = length[i] // 2
        half -= half % 8
        if state[i] < 2:
            first = state[i] == 0
            state[i] += 1
            start[nodes] = start[i] if first else start[i] + half
            length[nodes] = half if first else length[i] - half
            state[nodes] = 0
            nodes += 1
        else:
            done -= 1
            sums[done - 1] += sums[done]
            nodes -= 1
    return sums[0]


@kernel(inline="always")
def _run_sum(a: Array, lo: int, n: int) -> float:  # pragma: no cover - compiled
    """numpy's sum of a run of at most 128: in order below 8, else 8 running sums over the
    whole blocks of 8, combined pairwise, then the rest in order."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res
