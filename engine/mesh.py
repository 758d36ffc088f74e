"""Triangle meshes of parts: our own STL and OBJ parsers, units, validation, box meshes.

Uploaded files are untrusted, so they are parsed here with numpy and plain Python rather than
handed to Assimp (coal's loader), whose parsers have a fuzzing history (docs/architecture.md). The parsers
return coordinates in the file's own units; :func:`load_mesh` converts to metres, once, and
validates. Duplicate vertices are merged so that closedness (every edge shared by exactly two
triangles) can be checked: parts are solids, and collision checking needs to know whether an
inside test is meaningful.
"""

from __future__ import annotations

import binascii
import hashlib
import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from engine.errors import InvalidJob

#: Metres per unit, for the ``units`` of a mesh.
UNIT_SCALE: dict[str, float] = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254}
#: Vertices closer than this fraction of the mesh's largest extent are merged.
MERGE_TOLERANCE = 1e-9

_BINARY_STL_RECORD = np.dtype(
    [("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")]
)


class MeshFormatError(ValueError):
    """The bytes are not a well-formed file of the claimed format; the message says why."""


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """An indexed triangle mesh.

    Attributes:
        vertices: ``(V, 3)`` float64 coordinates; metres once loaded by :func:`load_mesh`.
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise seen from outside for a
            well-oriented solid.
        sha256: hex digest of the source file's bytes, when the mesh came from a file.
    """

    vertices: np.ndarray
    faces: np.ndarray
    sha256: str | None = None

    def __post_init__(self) -> None:
        vertices = np.array(self.vertices, dtype=np.float64, copy=True).reshape(-1, 3)
        faces = np.array(self.faces, dtype=np.int64, copy=True).reshape(-1, 3)
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)

    @property
    def triangle_count(self) -> int:
        """Number of triangles F."""
        return int(self.faces.shape[0])

    @property
    def vertex_count(self) -> int:
        """Number of vertices V."""
        return int(self.vertices.shape[0])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(min (3,), max (3,))`` of the vertices used by faces."""
        used = self.vertices[np.unique(self.faces)] if self.triangle_count else self.vertices
        if used.shape[0] == 0:
            raise ValueError("an empty mesh has no bounds")
        return used.min(axis=0), used.max(axis=0)

    def triangles(self) -> np.ndarray:
        """``(F, 3, 3)`` corner coordinates of every triangle."""
        return self.vertices[self.faces]

    def face_areas(self) -> np.ndarray:
        """``(F,)`` triangle areas."""
        t = self.triangles()
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=-1)

    def is_closed(self) -> bool:
        """True if every undirected edge is shared by exactly two triangles (watertight)."""
        if self.triangle_count == 0:
            return False
        edges = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, counts = np.unique(edges[:, 0] * self.vertex_count + edges[:, 1], return_counts=True)
        return bool(np.all(counts == 2))

    def signed_volume(self) -> float:
        """Sum of the signed volumes of tetrahedra (origin, triangle); > 0 for outward normals."""
        t = self.triangles()
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def volume(self) -> float:
        """Enclosed volume ``|signed_volume()|``; meaningful for closed, oriented meshes."""
        return abs(self.signed_volume())

    def transformed(self, T: ArrayLike) -> TriangleMesh:
        """This mesh moved by the 4x4 rigid transform ``T``."""
        T = np.asarray(T, dtype=float)
        return TriangleMesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.faces, self.sha256)


# -------------------------------------------------------------------------------------- STL


def parse_stl(data: bytes, max_triangles: int | None = None) -> TriangleMesh:
    """Parse a binary or ASCII STL file.

    Binary is recognised by its length, 84 + 50 n bytes for the n triangles its header
    announces, before anything else: some binary exporters begin the header with "solid" too.

    Args:
        data: the file's bytes.
        max_triangles: if given, refuse a binary file announcing more triangles before
            reading them.

    Returns:
        The mesh in the file's units, duplicate vertices merged, triangles with a repeated
        vertex dropped.

    Raises:
        MeshFormatError: the bytes are neither a complete binary STL nor an ASCII STL.
    """
    size = len(data)
    if size >= 84:
        n = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        expected = 84 + 50 * n
        if size == expected:
            if max_triangles is not None and n > max_triangles:
                raise MeshFormatError(
                    f"binary STL has {n} triangles; at most {max_triangles} allowed"
                )
            records = np.frombuffer(data, dtype=_BINARY_STL_RECORD, count=n, offset=84)
            return _indexed(records["vertices"].astype(np.float64).reshape(-1, 3))
        as_binary = (
            f"as binary STL, the header announces {n} triangles, which need 84 + 50 * {n} = "
            f"{expected} bytes, but the file has {size} bytes (truncated, or not binary STL)"
        )
        plausibly_binary = expected <= 2 * size
    else:
        as_binary = f"{size} bytes is shorter than a binary STL header and count (84 bytes)"
        plausibly_binary = False
    looks_ascii = data.lstrip()[:5].lower() == b"solid"
    if looks_ascii and b"\0" not in data:
        try:
            return _parse_ascii_stl(data)
        except MeshFormatError as exc:
            # A binary file may start with "solid" too; if its count is near its length, say so.
            hint = f"; {as_binary}" if plausibly_binary else ""
            raise MeshFormatError(f"not a valid STL file: {exc}{hint}") from None
    as_ascii = (
        "it has binary bytes after 'solid'" if looks_ascii else "it does not start with 'solid'"
    )
    raise MeshFormatError(f"not a valid STL file: {as_binary}; nor is it ASCII STL: {as_ascii}")


def _parse_ascii_stl(data: bytes) -> TriangleMesh:
    tokens = data.lower().split()
    keyword = np.array([t in (b"vertex", b"endloop") for t in tokens])
    marks = np.flatnonzero(keyword)
    if marks.size == 0:
        raise MeshFormatError("ASCII STL contains no 'vertex' lines")
    corners: list[np.ndarray] = []
    loop: list[list[float]] = []
    facet = 0
    for i in marks:
        if tokens[i] == b"endloop":
            facet += 1
            if len(loop) < 3:
                raise MeshFormatError(
                    f"ASCII STL facet {facet} has {len(loop)} vertices; a facet needs 3"
                )
            # Some exporters write planar polygons; fan-triangulate them.
            for j in range(1, len(loop) - 1):
                corners.append(np.array([loop[0], loop[j], loop[j + 1]]))
            loop = []
            continue
        try:
            loop.append([float(tokens[i + 1]), float(tokens[i + 2]), float(tokens[i + 3])])
        except (IndexError, ValueError):
            raise MeshFormatError(
                f"ASCII STL facet {facet + 1}: 'vertex' must be followed by three numbers"
            ) from None
    if loop:
        raise MeshFormatError(f"ASCII STL ends inside facet {facet + 1} (no 'endloop')")
    return _indexed(np.concatenate(corners).reshape(-1, 3))


# -------------------------------------------------------------------------------------- OBJ

_OBJ_INDEX = re.compile(r"^(-?\d+)(?:/-?\d*){0,2}$")


def parse_obj(data: bytes) -> TriangleMesh:
    """Parse a Wavefront OBJ file's geometry.

    Reads ``v x y z [w]`` (extra values such as vertex colours are ignored) and
    ``f i j k ...`` with ``i``, ``i/t``, ``i//n`` or ``i/t/n`` indices, 1-based or negative
    (relative to the vertices read so far); polygons are fan-triangulated. Every other
    statement (``vt``, ``vn``, ``o``, ``g``, ``usemtl``, ``l`` ...) is ignored.

    Args:
        data: the file's bytes (ASCII or UTF-8).

    Returns:
        The mesh in the file's units, duplicate vertices merged, triangles with a repeated
        vertex dropped.

    Raises:
        MeshFormatError: a malformed ``v`` or ``f`` statement, or an index out of range; the
            message gives the line number.
    """
    text = data.decode("utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    vertices: list[list[float]] = []
    triangles: list[tuple[int, int, int]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].split()
        if not line:
            continue
        if line[0] == "v":
            if len(line) < 4:
                raise MeshFormatError(f"OBJ line {lineno}: 'v' needs x y z")
            try:
                vertices.append([float(line[1]), float(line[2]), float(line[3])])
            except ValueError:
                raise MeshFormatError(
                    f"OBJ line {lineno}: 'v' coordinates must be numbers"
                ) from None
        elif line[0] == "f":
            if len(line) < 4:
                raise MeshFormatError(
                    f"OBJ line {lineno}: a face needs at least 3 vertices, got {len(line) - 1}"
                )
            polygon = [_obj_index(token, len(vertices), lineno) for token in line[1:]]
            triangles.extend(
                (polygon[0], polygon[j], polygon[j + 1]) for j in range(1, len(polygon) - 1)
            )
    if not triangles:
        return TriangleMesh(
            np.asarray(vertices, dtype=float).reshape(-1, 3), np.zeros((0, 3), dtype=np.int64)
        )
    faces = np.asarray(triangles, dtype=np.int64)
    return _indexed(np.asarray(vertices, dtype=float)[faces].reshape(-1, 3))


def _obj_index(token: str, count: int, lineno: int) -> int:
    match = _OBJ_INDEX.match(token)
    if match is None:
        raise MeshFormatError(f"OBJ line {lineno}: bad face vertex '{token}'")
    i = int(match.group(1))
    if i > 0 and i <= count:
        return i - 1
    if i < 0 and -i <= count:
        return count + i
    raise MeshFormatError(
        f"OBJ line {lineno}: vertex index {i} out of range; {count} vertices defined so far "
        "(indices are 1-based, negative counts back from the last)"
    )


# ----------------------------------------------------------------------------- indexing


def _indexed(corners: np.ndarray) -> TriangleMesh:
    """Index triangle-soup corners ``(3F, 3)``: merge equal vertices, drop collapsed triangles.

    Vertices are merged when equal after rounding to a grid of MERGE_TOLERANCE times the
    largest extent, so textual round-off in ASCII files does not open the surface. Non-finite
    coordinates are left for :func:`load_mesh` to report.
    """
    if corners.shape[0] == 0:
        return TriangleMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    finite = np.all(np.isfinite(corners))
    if finite:
        lo = corners.min(axis=0)
        extent = float(np.max(corners.max(axis=0) - lo))
        cell = extent * MERGE_TOLERANCE if extent > 0 else 1.0
        keys = np.round((corners - lo) / cell).astype(np.int64)
    else:
        keys = corners
    first, inverse = _unique_rows(keys)
    vertices = corners[first]
    faces = inverse.reshape(-1, 3)
    collapsed = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    )
    return TriangleMesh(vertices, faces[~collapsed])


def _unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Like ``np.unique(keys, axis=0, return_index=True, return_inverse=True)`` for (N, 3), faster.

    Returns:
        Index of the first occurrence of each distinct row and, per row, its distinct-row id.
    """
    order = np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0]))
    ordered = keys[order]
    starts = np.ones(len(keys), dtype=bool)
    # NaN != NaN keeps non-finite corners apart, as np.unique would.
    starts[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    group = np.cumsum(starts) - 1
    inverse = np.empty(len(keys), dtype=np.int64)
    inverse[order] = group
    # lexsort is stable, so the first row of each group is the first occurrence.
    return order[starts], inverse


# --------------------------------------------------------------------------------- loading


def decode_base64(s: str, field: str) -> bytes:
    """Decode standard base64 (RFC 4648 sec. 4) text; whitespace and line breaks are ignored.

    Args:
        s: the text.
        field: dotted path of the field it came from, for the error.

    Raises:
        InvalidJob: the text is empty or not valid base64.
    """
    compact = re.sub(r"\s+", "", s)
    if not compact:
        raise InvalidJob(field, "empty; expected the file's bytes in base64")
    try:
        return binascii.a2b_base64(compact, strict_mode=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidJob(
            field,
            f"not valid base64 ({exc}); {len(compact)} characters. Use the standard alphabet "
            "A-Z a-z 0-9 + / with '=' padding (RFC 4648 sec. 4), not the URL-safe one",
        ) from None


def load_mesh(
    data: bytes,
    format: str,
    units: str,
    max_triangles: int = 200_000,
    field: str = "part.mesh",
) -> TriangleMesh:
    """Parse, convert to metres and validate an uploaded mesh file.

    Args:
        data: the file's bytes (already base64-decoded, see :func:`decode_base64`).
        format: "stl" or "obj".
        units: the file's length unit, one of :data:`UNIT_SCALE`.
        max_triangles: refuse files with more triangles than this.
        field: dotted path of the mesh object in the job, for errors
            (``field + ".data_base64"``, ``".format"``, ``".units"``).

    Returns:
        The mesh in metres, with ``sha256`` of ``data``.

    Raises:
        InvalidJob: unknown format or units, a malformed file, too many triangles, non-finite
            coordinates, or nothing but degenerate triangles.
    """
    where = f"{field}.data_base64"
    scale = UNIT_SCALE.get(units)
    if scale is None:
        raise InvalidJob(
            f"{field}.units", f"unknown units '{units}'; known: {', '.join(UNIT_SCALE)}"
        )
    try:
        if format == "stl":
            mesh = parse_stl(data, max_triangles=max_triangles)
        elif format == "obj":
            mesh = parse_obj(data)
        else:
            raise InvalidJob(f"{field}.format", f"unknown mesh format '{format}'; known: stl, obj")
    except MeshFormatError as exc:
        raise InvalidJob(where, f"{format.upper()}: {exc}") from None
    if mesh.triangle_count > max_triangles:
        raise InvalidJob(
            where, f"mesh has {mesh.triangle_count} triangles; at most {max_triangles} allowed"
        )
    if mesh.triangle_count == 0:
        raise InvalidJob(
            where,
            f"{format.upper()} file ({len(data)} bytes) contains no (non-degenerate) triangles",
        )
    bad = ~np.isfinite(mesh.vertices)
    if bad.any():
        first = int(np.flatnonzero(bad.any(axis=1))[0])
        raise InvalidJob(
            where,
            f"{int(bad.sum())} vertex coordinates are not finite (NaN or infinity), the first at "
            f"vertex {first}",
        )
    if mesh.faces.min() < 0 or mesh.faces.max() >= mesh.vertex_count:
        raise InvalidJob(where, f"face indices out of range 0..{mesh.vertex_count - 1}")
    vertices = mesh.vertices * scale
    areas = TriangleMesh(vertices, mesh.faces).face_areas()
    extent = float(np.max(vertices.max(axis=0) - vertices.min(axis=0)))
    if not np.any(areas > (extent * MERGE_TOLERANCE) ** 2):
        raise InvalidJob(
            where,
            f"all {mesh.triangle_count} triangles are degenerate (zero area); largest extent "
            f"{extent:g} m",
        )
    return TriangleMesh(vertices, mesh.faces, hashlib.sha256(data).hexdigest())


# -------------------------------------------------------------------------------------- box

# Corners indexed by bits (x, y, z): corner i is at (+-1, +-1, +-1) / 2 with bit set = +.
_BOX_CORNERS = (
    np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float) - 0.5
)
_BOX_FACES = np.array(
    [
        [0, 2, 3],
        [0, 3, 1],  # -z
        [4, 5, 7],
        [4, 7, 6],  # +z
        [0, 1, 5],
        [0, 5, 4],  # -y
        [2, 6, 7],
        [2, 7, 3],  # +y
        [0, 4, 6],
        [0, 6, 2],  # -x
        [1, 3, 7],
        [1, 7, 5],  # +x
    ],
    dtype=np.int64,
)


def box_mesh(size: ArrayLike, pose: ArrayLike | None = None) -> TriangleMesh:
    """A closed box of 8 vertices and 12 triangles with outward normals.

    Args:
        size: full edge lengths (sx, sy, sz), each > 0.
        pose: 4x4 transform of the box centre (or any object with a ``matrix()`` method, such
            as :class:`schemas.common.Pose`); identity if omitted.

    Returns:
        The box, in the units of ``size`` and ``pose``.
    """
    s = np.asarray(size, dtype=float).reshape(3)
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"box size must be finite and positive, got {s.tolist()}")
    if pose is not None and hasattr(pose, "matrix"):
        pose = pose.matrix()
    T = np.eye(4) if pose is None else np.asarray(pose, dtype=float)
    vertices = (_BOX_CORNERS * s) @ T[:3, :3].T + T[:3, 3]
    return TriangleMesh(vertices, _BOX_FACES)
