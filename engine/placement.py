"""The placement vector Omega of eq. 2 and the user constraints on it (sec. 6.4).

Omega = (x, y, z, roll, pitch, yaw): the pose of the part frame in the robot base frame,
``[part] = Trans(x, y, z) Rz(yaw) Ry(pitch) Rx(roll)`` (today's names; the paper's eq. 2 calls
the z angle "roll" and the x angle "yaw"). User equalities fix a variable: it is removed from the
search and comes back exactly (sec. 7.1.3). User inequalities bound it (eq. 22).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from engine.transforms import Array, Index, Mask

VARIABLES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class PlacementVariables:
    """Which of the six placement variables are searched, and their bounds.

    Attributes:
        fixed: ``(6,)`` True where the user fixed the variable (an equality constraint).
        values: ``(6,)`` the fixed values (ignored where not fixed).
        lower, upper: ``(6,)`` inequality bounds (m, rad); -inf / inf where unbounded.
    """

    fixed: Mask
    values: Array
    lower: Array
    upper: Array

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
        """Full ``(..., 6)`` placements from the searched variables ``(..., n_free)``."""
        z = np.asarray(z, dtype=float)
        X = np.empty(z.shape[:-1] + (6,))
        X[...] = self._base
        X[..., self.free] = z
        return X

    def reduce(self, X: Array) -> Array:
        """The searched variables of full placements ``(..., 6)``."""
        return np.asarray(X, dtype=float)[..., self.free]

    def clip(self, X: Array) -> Array:
        """``X`` moved into the bounds, fixed variables set to their values."""
        X = np.clip(np.asarray(X, dtype=float), self.lower, self.upper)
        return np.where(self.fixed, self.values, X)

    def violation(self, X: Array) -> Array:
        """Amount (m, rad) by which each variable of ``X (..., 6)`` is outside its bounds."""
        X = np.asarray(X, dtype=float)
        return np.maximum(self.lower - X, 0.0) + np.maximum(X - self.upper, 0.0)

    def penalty(self, X: Array) -> Array:
        """User inequality penalty f_u of eq. 22: sum of squared bound violations, ``(...)``."""
        return np.sum(self.violation(X) ** 2, axis=-1)
