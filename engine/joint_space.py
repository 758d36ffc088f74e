"""Joint trajectories along the path (eq. 8, 11): turns of long-range joints and limit violations.

Analytic IK gives principal joint values in (-pi, pi]. A joint whose range exceeds 2 pi (UR arms:
+-2 pi; KUKA A4/A6: +-350 deg) can reach the same pose with q + 2 pi k, and a continuous motion
through +-pi must not be read as a jump. Along one IK branch the trajectory is therefore unwrapped
(consecutive samples differ by less than pi) and then shifted by whole turns, per joint, to the
copy that violates the limits least (ties: closest to mid-range). The controller can follow that
copy without a wrap-around: it is the one an exported program commands.
"""

from __future__ import annotations

import numpy as np

from engine.transforms import Array

_TURNS = np.arange(-2, 3)


def fill_gaps(q: Array, valid: Array) -> Array:
    """Replace invalid (unreachable) samples ``(..., S, n)`` by the nearest earlier valid one.

    Leading invalid samples take the first valid one; rows with no valid sample become 0. This
    keeps unwrapping and collision queries finite; the caller masks those samples' terms.
    """
    q = np.array(q, dtype=float)
    if valid.all():  # the usual case near an optimum: nothing to fill
        return q
    S = q.shape[-2]
    idx = np.where(valid, np.arange(S), -1)
    idx = np.maximum.accumulate(idx, axis=-1)
    first = np.argmax(valid, axis=-1)
    idx = np.where(idx < 0, first[..., None], idx)
    out = np.take_along_axis(q, idx[..., None], axis=-2)
    out[~np.any(valid, axis=-1)] = 0.0
    return out


def unwrap(q: Array) -> Array:
    """``q (..., S, n)`` unwrapped along S: a step between neighbours loses its whole turns, so
    it lies within [-pi, pi] (np.unwrap's result but for exact ties, at a fraction of its
    cost on small arrays)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-2] < 2:
        return q.copy()
    turns = np.rint(np.diff(q, axis=-2) * (0.5 / np.pi))
    np.nan_to_num(turns, copy=False, nan=0.0)  # a NaN sample does not shift those after it
    out = q.copy()
    out[..., 1:, :] -= (2.0 * np.pi) * np.cumsum(turns, axis=-2)
    return out


def fit_turns(q: Array, lower: Array, upper: Array) -> Array:
    """Unwrap ``q (..., S, n)`` along S and shift each joint by 2 pi k to fit ``[lower, upper]``.

    k is chosen per joint and trajectory among -2..2 to minimise the summed squared violation
    (the joint-limit penalty, eq. 16), then the distance of the mean from mid-range. Where some
    k puts the whole trajectory inside the limits (its minimum and maximum tell), the violation
    is zero and only the centring decides; the violation sums are computed for the others only.
    """
    qu = unwrap(q)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    shift = 2.0 * np.pi * _TURNS  # (5,)
    q_min = np.min(qu, axis=-2)[..., None] + shift  # (..., n, 5)
    q_max = np.max(qu, axis=-2)[..., None] + shift
    inside = (q_min >= lower[:, None]) & (q_max <= upper[:, None])
    centre = np.abs(np.mean(qu, axis=-2)[..., None] + shift - ((lower + upper) / 2.0)[:, None])
    # Violation dominates; the centring term only breaks ties between copies that both fit.
    key = np.where(inside, 0.0, np.inf) + centre * 1e-6
    outside = ~np.any(inside, axis=-1)  # (..., n): no copy fits, weigh the violations
    if np.any(outside):
        lead, joint = np.nonzero(outside.reshape(-1, outside.shape[-1]))
        flat = qu.reshape((-1,) + qu.shape[-2:])  # (M, S, n)
        traj = flat[lead, :, joint][..., None] + shift  # (K, S, 5)
        lo, hi = lower[joint][:, None, None], upper[joint][:, None, None]
        viol = np.maximum(lo - traj, 0.0) + np.maximum(traj - hi, 0.0)
        key.reshape(-1, *key.shape[-2:])[lead, joint] = (
            np.sum(viol**2, axis=-2) * 1e6 + centre.reshape(-1, *centre.shape[-2:])[lead, joint] * 1e-6
        )
    best = np.argmin(key, axis=-1)  # (..., n)
    return qu + shift[best][..., None, :]


def limit_violation(q: Array, lower: Array, upper: Array) -> Array:
    """Amount (rad) by which each joint of ``q (..., n)`` lies outside its limits; 0 inside."""
    return np.maximum(lower - q, 0.0) + np.maximum(q - upper, 0.0)


def limit_margin(q: Array, lower: Array, upper: Array) -> Array:
    """Distance (rad) of each joint to its nearest limit; negative when outside (eq. 11)."""
    return np.minimum(q - lower, upper - q)
