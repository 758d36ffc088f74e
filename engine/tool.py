"""The tool on the flange: its collision solids and the exemption of the tip that follows the path.

The paper (sec. 7.1.2) exempts from the safe distance "the end of the tool which is required to
follow the path": the TCP touches the seam by definition. Here the exemption is a sphere of
radius ``tip_exempt_radius`` about the TCP: every tool capsule is cut so that no point of the kept
solid enters that sphere (a capsule that crosses it becomes up to two shorter capsules; a sphere
inside it is dropped). Boxes are kept whole: model a tip that touches the part with capsules.
"""

from __future__ import annotations

import numpy as np

from engine.transforms import Array

Segment = tuple[Array, Array]


def clip_segment_outside_sphere(
    p0: Array, p1: Array, radius: float, centre: Array, exempt: float
) -> list[Segment]:
    """Parts of segment ``p0 -> p1`` whose capsule of ``radius`` stays outside ``exempt`` of ``centre``.

    A capsule point lies within ``exempt`` of the centre exactly when its axis point lies within
    ``exempt + radius``; so the axis is cut where it enters the sphere of that radius.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    R = exempt + radius
    d = p1 - p0
    f = p0 - centre
    a = float(d @ d)
    if a < 1e-24:
        return [] if float(f @ f) < R * R else [(p0, p1)]
    b = 2.0 * float(f @ d)
    c = float(f @ f) - R * R
    disc = b * b - 4 * a * c
    if disc <= 0.0:
        return [(p0, p1)]
    sq = np.sqrt(disc)
    t1, t2 = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
    pieces: list[Segment] = []
    if t1 > 0.0:
        pieces.append((p0, p0 + min(t1, 1.0) * d))
    if t2 < 1.0:
        pieces.append((p0 + max(t2, 0.0) * d, p1))
    return pieces
