"""Clearance (eq. 21), penalised by eq. 20: the robot and its tool keep the safe distance SD from
the part, the environment and themselves.

With d the signed distance of a checked pair (negative: penetration depth), the penalty per
sample is ``P_ca = sum_pairs (SD' - d)^2`` for ``d < SD'`` and 0 beyond, ``SD' = SD +
settings.clearance_margin``. For 0 < d < SD this is the paper's ``(d - SD)^2``; inside an
obstacle it keeps growing with the depth, as the paper's ``depth^2 + SD^2`` does, but without
the kink at d = 0. ``f_ca = sum_s w_s P_ca`` over the reachable samples.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from engine.collision import CollisionScene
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

    def _distances(
        self, frames: Array, part_poses: Array, cutoff: float | None, carriers: Array | None
    ) -> Array:
        """Signed distances ``(B, S, K)`` of every checked pair for frames ``(B, S, F, 4, 4)``
        (``carriers (B, S, C, 4, 4)``: the positioner's frames, or None)."""
        B, S = frames.shape[:2]
        table = self.scene.distances(
            frames.reshape((B * S,) + frames.shape[2:]),
            part_poses.reshape(B * S, 4, 4),
            cutoff,
            None if carriers is None else carriers.reshape((B * S,) + carriers.shape[2:]),
        )
        columns = [table.part, table.environment, table.self_distance]
        if self.scene.carried:
            columns.append(table.carried)
        return np.concatenate(columns, axis=1).reshape(B, S, -1)

    def _stencil_distances(
        self, t: Trajectories, carriers: Array | None, cutoff: float | None, sd: float
    ) -> Array:
        """Distances of a batch of stencils: every base row, and the other rows only at the
        samples where their base row is within ``tuning.stencil_guard_m`` of the penalised
        safe distance (elsewhere they read as the base row's: their penalty is 0 either way)."""
        size = t.stencil
        B = t.batch
        if B % size:
            raise ValueError(f"stencil: {B} rows are not a whole number of {size}-row stencils")
        base = np.arange(0, B, size)
        part_poses = t.part_poses
        d_base = self._distances(
            t.frames_at(base),
            part_poses[base],
            cutoff,
            None if carriers is None else carriers[base],
        )
        d = d_base.repeat(size, axis=0)
        guard = t.problem.settings.tuning.stencil_guard_m
        near = (d_base.min(axis=-1) < sd + guard).repeat(size, axis=0)
        near[base] = False
        rows, cols = np.nonzero(near)
        if rows.size:
            d[rows, cols] = self._distances(
                t.frames_at(rows, cols)[:, None],
                part_poses[rows, cols][:, None],
                cutoff,
                None if carriers is None else carriers[rows, cols][:, None],
            )[:, 0]
        return d

    def penalty(self, t: Trajectories) -> Term:
        """f_ca of eq. 20 ``(B,)``; holds where every sample clears SD (the true one). Keeps the
        smallest distance per sample as ``clearance (B, S)``."""
        settings = t.problem.settings
        sd = self.safe_distance + settings.clearance_margin
        cutoff = None if t.exact else sd + settings.tuning.penalty_exact_band_m
        B = t.batch
        carriers = None if t.carried is None else t.carried.carriers
        if t.stencil > 1 and B > 1:
            d = self._stencil_distances(t, carriers, cutoff, sd)
        else:
            d = self._distances(t.frames(), t.part_poses, cutoff, carriers)
        deficit = np.maximum(sd - d, 0.0)
        per_sample = np.where(t.reachable, (deficit**2).sum(axis=-1), 0.0)
        clearance = d.min(axis=-1)
        return Term(
            (t.weights * per_sample).sum(axis=-1),
            (clearance >= self.safe_distance).all(axis=-1),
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
