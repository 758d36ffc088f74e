"""Mesh parsers: STL (binary, ASCII), OBJ, units, validation, box meshes."""

from __future__ import annotations

import base64
import struct

import numpy as np
import pytest

from engine import transforms
from engine.errors import InvalidJob
from engine.mesh import (
    MeshFormatError,
    TriangleMesh,
    box_mesh,
    decode_base64,
    load_mesh,
    parse_obj,
    parse_stl,
)

SIZE = (20.0, 30.0, 40.0)  # mm


def binary_stl(mesh: TriangleMesh, header: bytes = b"binary test") -> bytes:
    out = bytearray(header.ljust(80, b" ")[:80])
    out += struct.pack("<I", mesh.triangle_count)
    for tri in mesh.triangles():
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        n = n / np.linalg.norm(n)
        out += struct.pack("<12fH", *n, *tri.reshape(-1), 0)
    return bytes(out)


def ascii_stl(mesh: TriangleMesh) -> bytes:
    lines = ["solid box"]
    for tri in mesh.triangles():
        lines += ["  facet normal 0 0 0", "    outer loop"]
        lines += [f"      vertex {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in tri]
        lines += ["    endloop", "  endfacet"]
    lines.append("endsolid box")
    return "\n".join(lines).encode()


def obj_quads(size: tuple[float, float, float]) -> bytes:
    """The box as an OBJ with quads, v/vt/vn syntax and negative indices."""
    sx, sy, sz = (s / 2 for s in size)
    corners = [(x, y, z) for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)]
    text = ["# box", "o box", "mtllib box.mtl"]
    text += [f"v {x} {y} {z} 0.5 0.5 0.5" for x, y, z in corners]
    text += ["vt 0 0", "vn 0 0 1", "usemtl steel", "s off"]
    # 1-based corner ids; quads wound counter-clockwise seen from outside
    quads = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    for k, quad in enumerate(quads):
        if k % 2:
            text.append("f " + " ".join(f"{i - 9}/1/1" for i in quad))  # negative: -8 is the first
        else:
            text.append("f " + " ".join(f"{i}//1" for i in quad))
    return "\n".join(text).encode()


def same_solid(a: TriangleMesh, b: TriangleMesh) -> None:
    assert a.triangle_count == b.triangle_count == 12
    assert a.vertex_count == b.vertex_count == 8
    assert np.allclose(np.sort(a.vertices, axis=0), np.sort(b.vertices, axis=0))
    for lo_hi_a, lo_hi_b in zip(a.bounds, b.bounds):
        assert np.allclose(lo_hi_a, lo_hi_b)
    assert a.volume() == pytest.approx(b.volume())


def test_box_mesh_is_closed_and_outward() -> None:
    box = box_mesh(SIZE)
    assert box.triangle_count == 12 and box.vertex_count == 8
    assert box.is_closed()
    assert box.signed_volume() == pytest.approx(20 * 30 * 40)
    centroids = box.triangles().mean(axis=1)
    t = box.triangles()
    normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert np.all(np.einsum("ij,ij->i", normals, centroids) > 0)


def test_box_mesh_pose() -> None:
    T = transforms.homogeneous(transforms.rpy_to_matrix(0.3, -0.2, 1.0), [1.0, 2.0, 3.0])
    moved = box_mesh((1.0, 2.0, 3.0), T)
    assert moved.volume() == pytest.approx(6.0)
    assert np.allclose(moved.vertices.mean(axis=0), [1.0, 2.0, 3.0])
    assert moved.signed_volume() > 0


def test_binary_ascii_and_obj_give_the_same_box() -> None:
    box = box_mesh(SIZE)
    from_binary = parse_stl(binary_stl(box))
    from_ascii = parse_stl(ascii_stl(box))
    from_obj = parse_obj(obj_quads(SIZE))
    same_solid(from_binary, box)
    same_solid(from_ascii, box)
    same_solid(from_obj, box)
    for mesh in (from_binary, from_ascii, from_obj):
        assert mesh.is_closed()
        assert mesh.signed_volume() == pytest.approx(24000.0)


def test_binary_stl_whose_header_starts_with_solid() -> None:
    data = binary_stl(box_mesh(SIZE), header=b"solid exported by a CAD tool")
    assert parse_stl(data).is_closed()


def test_truncated_binary_stl_names_the_length() -> None:
    data = binary_stl(box_mesh(SIZE))[:-10]
    with pytest.raises(MeshFormatError, match=r"12 triangles.*684 bytes.*674 bytes"):
        parse_stl(data)
    with pytest.raises(InvalidJob) as info:
        load_mesh(data, "stl", "mm")
    assert info.value.field == "part.mesh.data_base64"
    assert "684" in info.value.message and "674" in info.value.message
    short = parse_error(b"\x00" * 40)
    assert "84" in short


def parse_error(data: bytes) -> str:
    with pytest.raises(MeshFormatError) as info:
        parse_stl(data)
    return str(info.value)


def test_truncated_binary_starting_with_solid_still_names_the_length() -> None:
    data = binary_stl(box_mesh(SIZE), header=b"solid x")[:-1]
    assert "684" in parse_error(data)


def test_triangle_cap() -> None:
    data = binary_stl(box_mesh(SIZE))
    with pytest.raises(InvalidJob, match="12 triangles; at most 10"):
        load_mesh(data, "stl", "mm", max_triangles=10)
    with pytest.raises(InvalidJob, match="12 triangles; at most 11"):
        load_mesh(ascii_stl(box_mesh(SIZE)), "stl", "mm", max_triangles=11)
    with pytest.raises(InvalidJob, match="12 triangles; at most 11"):
        load_mesh(obj_quads(SIZE), "obj", "mm", max_triangles=11)
    assert load_mesh(data, "stl", "mm", max_triangles=12).triangle_count == 12


@pytest.mark.parametrize(
    ("units", "scale"), [("mm", 1e-3), ("cm", 1e-2), ("in", 0.0254), ("m", 1.0)]
)
def test_units_converted_to_metres(units: str, scale: float) -> None:
    mesh = load_mesh(binary_stl(box_mesh(SIZE)), "stl", units)
    lo, hi = mesh.bounds
    assert np.allclose(hi - lo, np.array(SIZE) * scale)
    assert mesh.volume() == pytest.approx(24000.0 * scale**3)
    assert mesh.is_closed()
    assert mesh.sha256 is not None and len(mesh.sha256) == 64


def test_mm_box_is_metres() -> None:
    mesh = load_mesh(obj_quads(SIZE), "obj", "mm")
    _, hi = mesh.bounds
    assert np.allclose(hi, [0.010, 0.015, 0.020])
    assert mesh.volume() == pytest.approx(2.4e-5)


def test_open_mesh_is_not_closed() -> None:
    box = box_mesh(SIZE)
    open_box = TriangleMesh(box.vertices, box.faces[:-1])
    assert not open_box.is_closed()


def test_near_duplicate_vertices_are_merged() -> None:
    text = ascii_stl(box_mesh(SIZE)).replace(b"vertex 10.0 ", b"vertex 10.000000000001 ", 3)
    mesh = parse_stl(text)
    assert mesh.vertex_count == 8 and mesh.is_closed()


def test_validation_errors() -> None:
    with pytest.raises(InvalidJob) as info:
        load_mesh(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "obj", "m")
    assert info.value.field == "part.mesh.data_base64" and "line 4" in info.value.message
    with pytest.raises(InvalidJob, match=r"no .*triangles"):
        load_mesh(b"v 0 0 0\nv 1 0 0\n", "obj", "m")
    with pytest.raises(InvalidJob, match="not finite"):
        load_mesh(b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "obj", "m")
    with pytest.raises(InvalidJob, match="degenerate"):
        load_mesh(b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "obj", "m")
    with pytest.raises(InvalidJob) as info:
        load_mesh(b"", "ply", "m", field="part.mesh")
    assert info.value.field == "part.mesh.format"
    with pytest.raises(InvalidJob) as info:
        load_mesh(b"", "stl", "furlong")
    assert info.value.field == "part.mesh.units"
    with pytest.raises(InvalidJob, match="does not start with 'solid'"):
        load_mesh(b"hello world, not a mesh" * 10, "stl", "m")
    with pytest.raises(InvalidJob, match="no 'vertex'"):
        load_mesh(b"solid empty\nendsolid empty\n", "stl", "m")


def test_decode_base64() -> None:
    data = binary_stl(box_mesh(SIZE))
    text = base64.encodebytes(data).decode()  # with line breaks
    assert decode_base64(text, "part.mesh.data_base64") == data
    with pytest.raises(InvalidJob) as info:
        decode_base64("abc$", "part.mesh.data_base64")
    assert info.value.field == "part.mesh.data_base64"
    with pytest.raises(InvalidJob, match="empty"):
        decode_base64("  \n", "f")


def test_mesh_arrays_are_read_only() -> None:
    box = box_mesh(SIZE)
    with pytest.raises(ValueError):
        box.vertices[0, 0] = 1.0
    assert box.faces.dtype == np.int64 and box.vertices.dtype == np.float64
