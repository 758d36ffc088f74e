"""The placement vector Omega of eq. 2 and the user constraints on it (sec. 6.4).

Omega = (x, y, z, roll, pitch, yaw): the pose of the part frame in the robot base frame,
``[part] = Trans(x, y, z) Rz(yaw) Ry(pitch) Rx(roll)`` (today's names; the paper's eq. 2 calls
the z angle "roll" and the x angle "yaw"). User equalities fix a variable: it is removed from the
search and comes back exactly (sec. 7.1.3). User inequalities bound it (eq. 22).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from engine.compiled import kernel
from engine.transforms import Array, Index, Mask

VARIABLES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class PlacementVariables:
    """Which of the placement variables are searched, and their bounds.

    The first six are Omega's; a positioner whose angles are decision variables (its 'free'
    mode) adds its angles at every path frame after them (:meth:`with_extra`).

    Attributes:
        fixed: ``(V,)`` True where the user fixed the variable (an equality constraint).
        values: ``(V,)`` the fixed values (ignored where not fixed).
        lower, upper: ``(V,)`` inequality bounds (m, rad); -inf / inf where unbounded.
        names: ``(V,)`` the variables' names in the job, for diagnoses.
    """

    fixed: Mask
    values: Array
    lower: Array
    upper: Array
    names: tuple[str, ...] = VARIABLES

    @property
    def count(self) -> int:
        """V, the number of variables (6, or more with a positioner's free angles)."""
        return int(self.fixed.shape[0])

    def with_extra(self, lower: Array, upper: Array, names: tuple[str, ...]) -> PlacementVariables:
        """These variables and free ones after them, bounded by ``lower``, ``upper``."""
        m = len(names)
        return PlacementVariables(
            np.concatenate([self.fixed, np.zeros(m, bool)]),
            np.concatenate([self.values, np.zeros(m)]),
            np.concatenate([self.lower, np.asarray(lower, float)]),
            np.concatenate([self.upper, np.asarray(upper, float)]),
            self.names + tuple(names),
        )

    def take(self, columns: Index) -> PlacementVariables:
        """The variables ``columns`` only (a subpath keeps its own frames' angles)."""
        return PlacementVariables(
            self.fixed[columns],
            self.values[columns],
            self.lower[columns],
            self.upper[columns],
            tuple(self.names[i] for i in np.asarray(columns).tolist()),
        )

    @classmethod
    def unconstrained(cls) -> PlacementVariables:
        return cls(np.zeros(6, bool), np.zeros(6), np.full(6, -np.inf), np.full(6, np.inf))

    @cached_property
    def free(self) -> Index:
        """Indices of the searched variables."""
        return np.flatnonzero(~self.fixed)

    @cached_property
    def _base(self) -> Array:
        """The fixed values, 0 for the searched variables."""
        return np.where(self.fixed, self.values, 0.0)

    def expand(self, z: Array) -> Array:
        """Full ``(..., V)`` placements from the searched variables ``(..., n_free)``."""
        z = np.asarray(z, dtype=float)
        X = np.empty(z.shape[:-1] + (self.count,))
        X[...] = self._base
        X[..., self.free] = z
        return X

    def reduce(self, X: Array) -> Array:
        """The searched variables of full placements ``(..., V)``."""
        return np.asarray(X, dtype=float)[..., self.free]

    def clip(self, X: Array) -> Array:
        """``X`` moved into the bounds, fixed variables set to their values."""
        X = np.clip(np.asarray(X, dtype=float), self.lower, self.upper)
        return np.where(self.fixed, self.values, X)

    def violation(self, X: Array) -> Array:
        """Amount (m, rad) by which each variable of ``X (..., V)`` is outside its bounds."""
        X = np.asarray(X, dtype=float)
        return np.maximum(self.lower - X, 0.0) + np.maximum(X - self.upper, 0.0)

    def penalty(self, X: Array) -> Array:
        """User inequality penalty f_u of eq. 22: sum of squared bound violations, ``(...)``."""
        return (self.violation(X) ** 2).sum(axis=-1)


def part_matrices(X: Array) -> Array:
    """[part(Omega)] of eq. 2 for placements ``X (B, V)`` (their first six variables),
    ``(B, 4, 4)``: ``Trans(x, y, z) R`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``,

        R = [[cy cp, cy sp sr - sy cr, cy sp cr + sy sr],
             [sy cp, sy sp sr + cy cr, sy sp cr - cy sr],
             [ -sp,        cp sr,            cp cr    ]]

    (c, s: cosine and sine of roll r, pitch p, yaw y). The same numbers as
    :func:`engine.transforms.placement_matrix`, operation for operation, in one compiled loop:
    the optimiser builds this for every small batch, where numpy's element-by-element
    assembly costs tens of array operations.
    """
    X = np.ascontiguousarray(X, dtype=float).reshape(-1, np.shape(X)[-1])
    if not X.flags.writeable:  # a read-only array would be a second compiled signature
        X = X.copy()
    out = np.empty((X.shape[0], 4, 4))
    _part_matrices(X, out)
    return out


@kernel
def _part_matrices(X: Array, out: Array) -> None:  # pragma: no cover - compiled
    """:func:`part_matrices` of ``X (B, V)`` into ``out (B, 4, 4)``."""
    for b in range(X.shape[0]):
        cr, sr = math.cos(X[b, 3]), math.sin(X[b, 3])
        cp, sp = math.cos(X[b, 4]), math.sin(X[b, 4])
        cy, sy = math.cos(X[b, 5]), math.sin(X[b, 5])
        out[b, 0, 0] = cy * cp
        out[b, 0, 1] = cy * sp * sr - sy * cr
        out[b, 0, 2] = cy * sp * cr + sy * sr
        out[b, 1, 0] = sy * cp
        out[b, 1, 1] = sy * sp * sr + cy * cr
        out[b, 1, 2] = sy * sp * cr - cy * sr
        out[b, 2, 0] = -sp
        out[b, 2, 1] = cp * sr
        out[b, 2, 2] = cp * cr
        for i in range(3):
            out[b, i, 3] = X[b, i]
            out[b, 3, i] = 0.0
        out[b, 3, 3] = 1.0
