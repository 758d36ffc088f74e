"""Property tests of the parsers of untrusted documents: URDF text and mesh files.

Whatever the document (random trees of links with extra edges that make cycles or second
parents, joints naming links that do not exist, junk text, truncated XML, huge attribute values;
truncated binary STL, headers that lie, junk ASCII STL, OBJ lines with bad indices), loading it
either succeeds or raises :class:`~engine.errors.InvalidJob`, never anything else, and never
hangs: each example runs under a wall-clock alarm. Generated trees stay far below the limits of
:mod:`engine.robots.urdf_bounds`, so pinocchio, which the documents that pass the checks reach,
is never asked to recurse deeply.
"""

from __future__ import annotations

import math
import signal
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine import mesh as mesh_module
from engine.errors import InvalidJob
from engine.mesh import load_mesh
from engine.robots.urdf import load_urdf_robot
from engine.robots.urdf_bounds import FIELD

#: Seconds one example may take before it counts as hanging.
HANG_S = 10.0

PROPERTY = settings(
    max_examples=60,
    deadline=3000,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


class Hung(AssertionError):
    """An example ran past :data:`HANG_S`."""


@contextmanager
def within(seconds: float) -> Iterator[None]:
    """Raise :class:`Hung` in the block if it runs longer than ``seconds`` (SIGALRM)."""

    def ring(signum: int, frame: FrameType | None) -> None:
        raise Hung(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# -------------------------------------------------------------------------------------- URDF

JOINT_TYPES = ["revolute"] * 6 + ["continuous", "fixed", "fixed", "prismatic", "floating", "x"]
NUMBERS = st.one_of(
    st.floats(-3.0, 3.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["1e400", "-0", "nan", "inf", "1_0", "", "  ", "abc", "0x10"]),
)


def number_text(draw: st.DrawFn, n: int) -> str:
    """``n`` numbers as URDF writes them, or something that is not."""
    values = [draw(NUMBERS) for _ in range(draw(st.sampled_from([n, n, n, n - 1, n + 1])))]
    return " ".join(v if isinstance(v, str) else repr(v) for v in values)


@st.composite
def urdf_documents(draw: st.DrawFn) -> tuple[str, str, str]:
    """A URDF document, its base_link and its tip_link: a random tree, then mischief; or, one
    time in three, a clean arm (a chain with mostly revolute joints) that may load."""
    clean = draw(st.integers(0, 2)) == 0
    n = draw(st.integers(7, 12) if clean else st.integers(1, 24))
    links = [f"l{i}" for i in range(n)]
    chain_bias = 1.0 if clean else draw(st.floats(0.0, 1.0))  # 1: a chain, 0: a bushy tree
    edges = []
    for i in range(1, n):
        parent = i - 1 if draw(st.floats(0.0, 1.0)) < chain_bias else draw(st.integers(0, i - 1))
        edges.append((links[parent], links[i]))
    names = [*links, "ghost"]
    dropped: set[str] = set()
    if not clean:
        # Extra joints: cycles, second parents, links that do not exist; links left out.
        pairs = st.tuples(st.sampled_from(names), st.sampled_from(names))
        edges += draw(st.lists(pairs, max_size=3))
        dropped = set(draw(st.lists(st.sampled_from(links), max_size=2)))
    parts = ['<?xml version="1.0"?>', f'<robot name="{draw(st.sampled_from(["r", "", "x y"]))}">']
    for link in links:
        if link in dropped:
            continue
        geometry = draw(
            st.sampled_from(
                [
                    "",
                    '<collision><geometry><sphere radius="0.05"/></geometry></collision>',
                    '<collision><geometry><box size="0.1 0.1 0.2"/></geometry></collision>',
                    f'<collision><geometry><cylinder radius="{number_text(draw, 1)}" '
                    'length="0.1"/></geometry></collision>',
                ]
            )
        )
        parts.append(f'<link name="{link}">{geometry}</link>')
    good_limit = '<limit lower="-3" upper="3" velocity="2" effort="1"/>'
    for k, (parent, child) in enumerate(edges):
        if clean:
            jtype = draw(st.sampled_from(["revolute"] * 4 + ["continuous", "fixed"]))
            limit, axis = good_limit, '<axis xyz="0 0 1"/>'
            xyz = " ".join(repr(draw(st.floats(-0.5, 0.5))) for _ in range(3))
            rpy = " ".join(repr(draw(st.floats(-3.2, 3.2))) for _ in range(3))
        else:
            jtype = draw(st.sampled_from(JOINT_TYPES))
            limit = draw(
                st.sampled_from(
                    [
                        good_limit,
                        "",
                        '<limit lower="1" upper="-1"/>',
                        f'<limit lower="{number_text(draw, 1)}" upper="{number_text(draw, 1)}"/>',
                    ]
                )
            )
            axis = draw(st.sampled_from(['<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', ""]))
            xyz, rpy = number_text(draw, 3), number_text(draw, 3)
        origin = f'<origin xyz="{xyz}" rpy="{rpy}"/>'
        parts.append(
            f'<joint name="j{k}" type="{jtype}"><parent link="{parent}"/>'
            f'<child link="{child}"/>{origin}{axis}{limit}</joint>'
        )
    parts.append("</robot>")
    text = "\n".join(parts)
    mischief = "none" if clean else draw(st.sampled_from(["junk", "truncate", "huge", "deep"]))
    if mischief == "junk":
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.text(max_size=40)) + text[at:]
    elif mischief == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif mischief == "huge":
        text = text.replace('name="l0"', f'name="l0" note="{"x" * 300_000}"', 1)
    elif mischief == "deep":
        depth = draw(st.integers(1, 200))
        text = text.replace("</robot>", "<a>" * depth + "</a>" * depth + "</robot>")
    if clean:
        return text, links[0], links[-1]
    base = draw(st.sampled_from([links[0], *links, "ghost"]))
    tip = draw(st.sampled_from([links[-1], *links, "ghost"]))
    return text, base, tip


@PROPERTY
@given(urdf_documents())
def test_a_urdf_loads_or_is_refused_and_never_hangs(document: tuple[str, str, str]) -> None:
    urdf, base, tip = document
    with within(HANG_S):
        try:
            robot = load_urdf_robot(urdf, base, tip)
        except InvalidJob as exc:
            assert exc.field == FIELD and exc.message
            return
    assert robot.n_joints in (6, 7)
    assert np.all(robot.lower < robot.upper)


# ------------------------------------------------------------------------------------ meshes


@st.composite
def binary_stls(draw: st.DrawFn) -> bytes:
    """A binary STL of a few triangles (any float32 coordinates), perhaps cut short, perhaps
    with a header count that lies, perhaps with bytes appended."""
    n = draw(st.integers(0, 12))
    coords = draw(st.lists(st.floats(width=32, allow_nan=True), min_size=9 * n, max_size=9 * n))
    header = draw(st.sampled_from([b"binary", b"solid lies", b""])).ljust(80, b" ")
    count = draw(st.sampled_from([n, n, n + 1, max(n - 1, 0), 2**32 - 1, 10**6]))
    body = b"".join(
        struct.pack("<3f9fH", 0.0, 0.0, 0.0, *coords[9 * i : 9 * i + 9], 0) for i in range(n)
    )
    data = header + struct.pack("<I", count) + body
    cut = draw(st.sampled_from(["none", "none", "truncate", "append"]))
    if cut == "truncate":
        data = data[: draw(st.integers(0, len(data)))]
    elif cut == "append":
        data += draw(st.binary(max_size=60))
    return data


ASCII_WORDS = st.sampled_from(
    [
        "facet",
        "normal",
        "outer",
        "loop",
        "vertex",
        "VERTEX",
        "Vertex",
        "endloop",
        "ENDLOOP",
        "endfacet",
        "endsolid",
        "junk",
        "0",
        "1",
        "-2.5",
        "1e3",
        "1e999",
        "nan",
        "inf",
        "1_0",
        "0x1p3",
        "+.5",
        "5.",
        "1e",
        "--1",
    ]
)


@st.composite
def ascii_stls(draw: st.DrawFn) -> bytes:
    """``solid`` and then tokens: well-formed facets mixed with random keywords and junk."""
    tokens = ["solid", "t"]
    for _ in range(draw(st.integers(0, 12))):
        if draw(st.booleans()):
            corners = draw(st.lists(st.floats(-1e3, 1e3), min_size=9, max_size=12))
            tokens += ["facet", "normal", "0", "0", "1", "outer", "loop"]
            for i in range(0, len(corners) - 2, 3):
                tokens += ["vertex", *(repr(c) for c in corners[i : i + 3])]
            tokens += ["endloop", "endfacet"]
        else:
            tokens += draw(st.lists(ASCII_WORDS, max_size=8))
    gaps = st.sampled_from([" ", "\n", "\r\n", "\t", "  ", "\x0b", "\x0c"])
    return "".join(t + draw(gaps) for t in tokens).encode()


OBJ_INDEX = st.one_of(
    st.integers(-6, 8).map(str),
    st.sampled_from(["1/1", "2//1", "3/1/1", "-1/2/3", "1/", "//", "x", "1.5", "\u0661", "+1"]),
)


@st.composite
def objs(draw: st.DrawFn) -> bytes:
    """Random OBJ statements: vertices (some of too few or junk numbers), faces of random
    indices (zero, negative, past the end, with texture / normal parts, junk), comments,
    other statements, line continuations, mixed line ends."""
    lines = []
    for _ in range(draw(st.integers(0, 20))):
        kind = draw(st.sampled_from(["v", "v", "v", "f", "f", "other"]))
        if kind == "v":
            count = draw(st.sampled_from([3, 3, 3, 2, 4, 6]))
            lines.append("v " + number_text(draw, count))
        elif kind == "f":
            lines.append("f " + " ".join(draw(st.lists(OBJ_INDEX, min_size=0, max_size=6))))
        else:
            lines.append(draw(st.sampled_from(["# c", "vt 0 0", "vn 0 0 1", "o x", "g", "\\"])))
    ends = st.sampled_from(["\n", "\r\n", "\r", " \\\n", "\u2028"])
    return "".join(line + draw(ends) for line in lines).encode()


MESH_FILES = st.one_of(
    binary_stls().map(lambda d: (d, "stl")),
    ascii_stls().map(lambda d: (d, "stl")),
    objs().map(lambda d: (d, "obj")),
    st.binary(max_size=300).map(lambda d: (d, "stl")),
    st.binary(max_size=300).map(lambda d: (d, "obj")),
)


@PROPERTY
@given(MESH_FILES, st.sampled_from([2, 5, 200_000]))
def test_a_mesh_file_loads_or_is_refused_and_never_hangs(
    file: tuple[bytes, str], max_triangles: int
) -> None:
    data, fmt = file
    with within(HANG_S):
        try:
            mesh = load_mesh(data, fmt, "mm", max_triangles=max_triangles, field="part.mesh")
        except InvalidJob as exc:
            assert exc.field == "part.mesh.data_base64" and exc.message
            return
    assert 0 < mesh.triangle_count <= max_triangles
    assert np.all(np.isfinite(mesh.vertices))
    assert mesh.faces.min() >= 0 and mesh.faces.max() < mesh.vertex_count
    assert isinstance(mesh.is_flat(), bool) and isinstance(mesh.warnings(), list)
    assert not math.isnan(mesh.thickness_ratio())


@PROPERTY
@given(ascii_stls(), st.sampled_from([5, 17, 64, 1 << 18]))
def test_the_fast_ascii_stl_reading_agrees_with_the_exact_one(data: bytes, block: int) -> None:
    """The numpy reading gives what the keyword-at-a-time reading gives, or hands over."""
    try:
        exact = mesh_module._ascii_stl_exact(data, None)
    except mesh_module.MeshFormatError:
        exact = None
    try:
        fast = mesh_module._ascii_stl_fast(data, None, block_size=block)
    except mesh_module._Irregular:
        return
    assert exact is not None, "the fast reading accepted what the exact one refuses"
    np.testing.assert_array_equal(fast[0], exact[0])
    np.testing.assert_array_equal(fast[1], exact[1])


@PROPERTY
@given(
    st.lists(
        st.tuples(*[st.sampled_from([0.0, 1.0, 2.0, 1.0 + 1e-12, -3.5, math.nan])] * 3),
        min_size=1,
        max_size=12,
    ),
    st.lists(st.tuples(*[st.integers(0, 11)] * 3), min_size=1, max_size=12),
)
def test_indexing_an_obj_without_its_soup_equals_indexing_the_soup(
    points: list[tuple[float, float, float]], faces: list[tuple[int, int, int]]
) -> None:
    p = np.array(points)
    f = np.array(faces) % len(points)
    lean = mesh_module._indexed_faces(p, f)
    soup = mesh_module._indexed(p[f.reshape(-1)])
    np.testing.assert_array_equal(lean.vertices, soup.vertices)
    np.testing.assert_array_equal(lean.faces, soup.faces)
