"""Joint trajectories along the path (eq. 8, 11): turns of long-range joints and limit violations.

Analytic IK gives principal joint values in (-pi, pi]. A joint whose range exceeds 2 pi (UR arms:
+-2 pi; KUKA A4/A6: +-350 deg) can reach the same pose with q + 2 pi k, and a continuous motion
through +-pi must not be read as a jump. Along one IK branch the trajectory is therefore unwrapped
(consecutive samples differ by less than pi) and then shifted by whole turns, per joint, to the
copy that violates the limits least (ties: closest to mid-range). The controller can follow that
copy without a wrap-around: it is the one an exported program commands.
"""

from __future__ import annotations

import math

import numpy as np

from engine.compiled import kernel
from engine.transforms import Array, Mask

_TURNS = np.arange(-2, 3)
#: The turns as the kernel takes them (floats, one array for every call).
_TURNS_FLOAT = _TURNS.astype(float)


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
    One compiled pass per trajectory and joint (the optimiser's batches are small, where numpy
    pays more per operation than the arithmetic costs).
    """
    return _fitted(q, lower, upper, False)[0]


def fit_trajectory(q: Array, lower: Array, upper: Array) -> tuple[Array, Mask]:
    """IK output ``q (..., S, n)`` (NaN rows where out of reach) as a trajectory: which samples
    are reachable (every joint finite) ``(..., S)``, and ``fit_turns(fill_gaps(q, reachable))``,
    in the same compiled pass (numbers identical to the two calls)."""
    return _fitted(q, lower, upper, True)


def _fitted(q: Array, lower: Array, upper: Array, fill: bool) -> tuple[Array, Mask]:
    """:func:`fit_turns` of ``q``, first with :func:`fill_gaps` where ``fill``, and the
    reachable mask (all True without ``fill``)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-2] == 0:
        return q.copy(), np.ones(q.shape[:-1], dtype=bool)
    flat = np.ascontiguousarray(q.reshape((-1,) + q.shape[-2:]))
    if not flat.flags.writeable:  # a read-only array would be a second compiled signature
        flat = flat.copy()
    out = np.empty_like(flat)
    valid = np.ones(flat.shape[:2], dtype=bool)
    # Copies of the small arrays: writeable and contiguous, one compiled signature.
    _fit_turns(
        flat,
        np.array(lower, dtype=float),
        np.array(upper, dtype=float),
        _TURNS_FLOAT,
        fill,
        out,
        valid,
    )
    return out.reshape(q.shape), valid.reshape(q.shape[:-1])


@kernel
def _fit_turns(
    q: Array, lower: Array, upper: Array, turns: Array, fill: bool, out: Array, valid: Mask
) -> None:  # pragma: no cover - compiled; tested through fit_turns
    """:func:`fit_turns` of ``q (M, S, n)`` into ``out``: where ``fill``, first the gaps
    filled as :func:`fill_gaps` does (``valid (M, S)``: every joint finite), then
    :func:`unwrap` and the turn ``turns[k]`` with the smallest key (squared violation, then
    1e-6 x the centring)."""
    M, S, n = q.shape
    for m in range(M):
        if fill:
            _fill_path(q[m], valid[m], out[m])
        else:
            for s in range(S):
                for j in range(n):
                    out[m, s, j] = q[m, s, j]
        for j in range(n):
            _unwrap_joint(out[m], j)
            shift = 2.0 * math.pi * turns[_best_turn(out[m], j, lower[j], upper[j], turns)]
            for s in range(S):
                out[m, s, j] += shift


@kernel(inline="always")
def _fill_path(q: Array, valid: Mask, out: Array) -> None:  # pragma: no cover - compiled
    """One path ``q (S, n)``: ``valid[s]`` where every joint is finite, and ``out`` each
    sample's nearest earlier valid sample (before the first one, the first; none: 0)."""
    S, n = q.shape
    first = -1
    for s in range(S):
        ok = True
        for j in range(n):
            ok = ok and math.isfinite(q[s, j])
        valid[s] = ok
        if ok and first < 0:
            first = s
    src = first
    for s in range(S):
        if valid[s]:
            src = s
        for j in range(n):
            out[s, j] = q[src, j] if src >= 0 else 0.0


@kernel(inline="always")
def _unwrap_joint(out: Array, j: int) -> None:  # pragma: no cover - compiled
    """:func:`unwrap` of joint ``j`` of one path ``out (S, n)`` in place: each step's
    multiple of 2 pi removed (a NaN sample does not shift those after it)."""
    prev = out[0, j]
    cum = 0.0
    for s in range(1, out.shape[0]):
        cur = out[s, j]
        t = np.rint((cur - prev) * (0.5 / math.pi))
        prev = cur
        if not math.isnan(t):
            cum += t
        out[s, j] = cur - (2.0 * math.pi) * cum


@kernel(inline="always")
def _best_turn(
    out: Array, j: int, lower: float, upper: float, turns: Array
) -> int:  # pragma: no cover - compiled
    """The index of the turn of joint ``j`` of one path ``out (S, n)``: of the copies that fit
    the limits the most centred; when none fits, the least squared violation (then centring)."""
    S = out.shape[0]
    lo = hi = total = out[0, j]
    for s in range(1, S):
        v = out[s, j]
        lo, hi, total = min(lo, v), max(hi, v), total + v
    mid = (lower + upper) / 2.0
    mean = total / S
    best, best_key, any_inside = 0, math.inf, False
    for k in range(turns.shape[0]):
        shift = 2.0 * math.pi * turns[k]
        if lo + shift >= lower and hi + shift <= upper:
            any_inside = True
            key = abs(mean + shift - mid) * 1e-6
            if key < best_key:
                best, best_key = k, key
    if not any_inside:  # no copy fits: weigh the violations
        for k in range(turns.shape[0]):
            shift = 2.0 * math.pi * turns[k]
            viol = 0.0
            for s in range(S):
                v = out[s, j] + shift
                d = max(lower - v, 0.0) + max(v - upper, 0.0)
                viol += d * d
            key = viol * 1e6 + abs(mean + shift - mid) * 1e-6
            if key < best_key:
                best, best_key = k, key
    return best


def limit_margin(q: Array, lower: Array, upper: Array) -> Array:
    """Distance (rad) of each joint to its nearest limit; negative when outside (eq. 11)."""
    return np.minimum(q - lower, upper - q)
