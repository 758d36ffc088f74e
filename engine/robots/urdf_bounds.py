"""What an untrusted URDF may contain, checked before any parser that trusts it sees it.

pinocchio's URDF parser (urdfdom) is written for robots its users wrote themselves: it recurses
once per link of the kinematic tree (a chain of 5,000 fixed links overflows its stack and kills
the process; 3,000 pass), and it accepts documents whose links form a cycle off the root, which
the chain walk after it would follow forever. :func:`check_urdf` reads the document with the
standard library's XML parser, with DOCTYPE / ENTITY declarations refused first (no entity
expansion, no external entities) and the element nesting bounded while it parses, and checks
the link / joint graph in plain Python before pinocchio is called:

* at most :data:`MAX_LINKS` links and :data:`MAX_JOINTS` joints, at most
  :data:`MAX_XML_ELEMENTS` elements nested at most :data:`MAX_XML_DEPTH` deep;
* unique, present link and joint names; every joint's parent and child link exists;
* a tree: no link is the child of two joints, no cycle, one root, at most
  :data:`MAX_TREE_DEPTH` joints from the root to any link;
* ``base_link`` and ``tip_link`` exist, and ``tip_link`` is reachable from ``base_link`` along
  parent -> child joints.

Every refusal is an :class:`~engine.errors.InvalidJob` of field :data:`FIELD` whose message says
what the document has and what is accepted.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass

from engine.errors import InvalidJob

#: The job field a URDF comes from; every refusal names it.
FIELD = "robot.urdf"

MAX_LINKS = 1000
"""Most ``<link>`` elements accepted. pinocchio's parser recurses once per link of a chain and
overflows its stack somewhere between 3,000 (passes) and 5,000 links (segfault); 1,000 keeps a
factor of three below the last size seen to pass, and is far above any real arm (a 7-axis arm
with sensors, mounts and tool frames has a few dozen)."""

MAX_JOINTS = 1000
"""Most ``<joint>`` elements accepted; a tree of L links has L - 1 joints, so this matches
:data:`MAX_LINKS` (see there for the margin below what pinocchio survives)."""

MAX_TREE_DEPTH = 256
"""Most joints between the root link and any other link. This is what pinocchio's recursion
actually follows (a tree of 1,000 links may be 999 deep); 256 is more than ten times below the
3,000 that pass and several times the deepest real tree (humanoids: a few dozen)."""

MAX_XML_DEPTH = 64
"""Deepest element nesting accepted (``<robot>`` is depth 1). A URDF nests about 5 deep
(``robot/link/collision/geometry/mesh``), simulator extensions about 8; recursive consumers of
the tree (urdfdom's TinyXML stops at 500) are kept far from their limits."""

MAX_XML_ELEMENTS = 50_000
"""Most elements in the whole document: 1,000 links with a visual, a collision and inertial
data each plus 1,000 joints are about 20,000 elements; pinocchio builds a DOM of every one."""

#: Names listed at most in a message that lists names (the rest are counted).
_LISTED = 20


@dataclass(frozen=True)
class CheckedUrdf:
    """A URDF document that passed :func:`check_urdf`.

    Attributes:
        root: the parsed ``<robot>`` element.
        links: ``<link>`` elements by name.
        parent: for each link that has one, the parent link of its (only) parent joint.
    """

    root: ET.Element
    links: dict[str, ET.Element]
    parent: dict[str, str]


class _BoundedTreeBuilder:
    """An ``xml.etree`` parser target that builds the usual tree and refuses, while parsing,
    nesting deeper than ``max_depth`` or more than ``max_elements`` elements."""

    def __init__(self, max_depth: int, max_elements: int) -> None:
        self._builder = ET.TreeBuilder()
        self._depth = 0
        self._elements = 0
        self._max_depth = max_depth
        self._max_elements = max_elements

    def start(self, tag: str, attrs: dict[str, str]) -> ET.Element:
        self._depth += 1
        self._elements += 1
        if self._depth > self._max_depth:
            raise InvalidJob(
                FIELD,
                f"the URDF nests elements more than {self._max_depth} deep (at <{tag}>); at most "
                f"{self._max_depth} levels are accepted",
            )
        if self._elements > self._max_elements:
            raise InvalidJob(
                FIELD,
                f"the URDF has more than {self._max_elements} XML elements; at most "
                f"{self._max_elements} are accepted",
            )
        return self._builder.start(tag, attrs)

    def end(self, tag: str) -> ET.Element:
        self._depth -= 1
        return self._builder.end(tag)

    def data(self, data: str) -> None:
        self._builder.data(data)

    def close(self) -> ET.Element:
        return self._builder.close()


def _listing(names: Iterable[str]) -> str:
    """Sorted names, quoted; the first :data:`_LISTED`, then how many more."""
    ordered = sorted(names)
    shown = ", ".join(f"'{n}'" for n in ordered[:_LISTED])
    more = len(ordered) - _LISTED
    return shown + (f" and {more} more" if more > 0 else "")


def parse_urdf_xml(urdf_xml: str, max_bytes: int) -> ET.Element:
    """Parse untrusted URDF text into its ``<robot>`` element, safely.

    Refuses, in this order: more than ``max_bytes`` bytes of UTF-8; any DOCTYPE or ENTITY
    declaration (the only way to entity expansion "billion laughs" and external entities, so
    none of them reaches the parser); text that is not well-formed XML; nesting deeper than
    :data:`MAX_XML_DEPTH` or more than :data:`MAX_XML_ELEMENTS` elements (stopped while parsing,
    not after); a root element other than ``<robot>``.

    Raises:
        InvalidJob: field :data:`FIELD`, saying which of the above and the limit.
    """
    size = len(urdf_xml.encode("utf-8"))
    if size > max_bytes:
        raise InvalidJob(FIELD, f"URDF is {size} bytes; at most {max_bytes} allowed")
    if "<!DOCTYPE" in urdf_xml or "<!ENTITY" in urdf_xml:
        raise InvalidJob(FIELD, "DOCTYPE / ENTITY declarations are not allowed in a URDF")
    parser = ET.XMLParser(target=_BoundedTreeBuilder(MAX_XML_DEPTH, MAX_XML_ELEMENTS))
    try:
        parser.feed(urdf_xml)
        root = parser.close()
    except ET.ParseError as exc:
        raise InvalidJob(FIELD, f"not XML: {exc}") from None
    if root.tag != "robot":
        raise InvalidJob(FIELD, f"root element is <{root.tag}>, a URDF needs <robot>")
    return root


def _named(root: ET.Element, tag: str, limit: int) -> dict[str, ET.Element]:
    """The ``<tag>`` children of ``<robot>`` by name: at most ``limit``, each named, uniquely."""
    elements = root.findall(tag)
    if len(elements) > limit:
        raise InvalidJob(
            FIELD, f"the URDF has {len(elements)} {tag}s; at most {limit} are accepted"
        )
    named: dict[str, ET.Element] = {}
    for i, el in enumerate(elements):
        name = el.get("name")
        if not name:
            raise InvalidJob(
                FIELD, f"<{tag}> number {i + 1} has no name attribute; every {tag} needs a name"
            )
        if name in named:
            count = sum(1 for e in elements if e.get("name") == name)
            raise InvalidJob(
                FIELD, f"{tag} name '{name}' is used by {count} {tag}s; {tag} names must be unique"
            )
        named[name] = el
    return named


def _joint_ends(joints: dict[str, ET.Element], links: dict[str, ET.Element]) -> dict[str, str]:
    """Parent link by child link; refuses a joint without both ends, an end that is not a
    defined link, and a link that is the child of two joints."""
    parent: dict[str, str] = {}
    parent_joint: dict[str, str] = {}
    for name, el in joints.items():
        ends: list[str] = []
        for end in ("parent", "child"):
            ref = el.find(end)
            link = ref.get("link") if ref is not None else None
            if not link:
                raise InvalidJob(FIELD, f"joint '{name}' lacks <{end} link=...>")
            if link not in links:
                raise InvalidJob(
                    FIELD,
                    f"joint '{name}' has {end} link '{link}', which is not defined; the URDF "
                    f"defines {len(links)} links: {_listing(links)}",
                )
            ends.append(link)
        p, c = ends
        if c in parent:
            raise InvalidJob(
                FIELD,
                f"link '{c}' is the child of two joints, '{parent_joint[c]}' and '{name}'; in a "
                "URDF (a tree) each link has at most one parent joint",
            )
        parent[c] = p
        parent_joint[c] = name
    return parent


def _check_tree(links: dict[str, ET.Element], parent: dict[str, str]) -> None:
    """Refuses cycles, more or fewer than one root, and a tree deeper than MAX_TREE_DEPTH.

    ``parent`` gives each link at most one parent, so following parents from any link either
    reaches a root or enters a cycle; every link is visited once (iteratively, whatever the
    depth), and the depth of each link is the depth of its parent plus one.
    """
    depth: dict[str, int] = {}
    for start in links:
        trail: list[str] = []
        on_trail: set[str] = set()
        link = start
        while link not in depth:
            if link in on_trail:
                cycle = trail[trail.index(link) :]
                shown = " -> ".join(f"'{n}'" for n in cycle[:_LISTED])
                shown += " -> ..." if len(cycle) > _LISTED else ""
                raise InvalidJob(
                    FIELD,
                    f"the joints form a cycle of {len(cycle)} link{'s' * (len(cycle) > 1)} "
                    f"({shown} -> '{link}', "
                    "child to parent); a URDF must be a tree",
                )
            trail.append(link)
            on_trail.add(link)
            if link not in parent:
                depth[link] = 0
                trail.pop()
                break
            link = parent[link]
        for k, name in enumerate(reversed(trail)):
            depth[name] = depth[link] + k + 1
    roots = [n for n in links if n not in parent]
    if len(roots) != 1:
        raise InvalidJob(
            FIELD,
            f"the URDF has {len(roots)} root links (links without a parent joint: "
            f"{_listing(roots)}); a URDF is one tree with exactly one root",
        )
    deepest = max(depth, key=lambda n: depth[n])
    if depth[deepest] > MAX_TREE_DEPTH:
        raise InvalidJob(
            FIELD,
            f"the kinematic tree is {depth[deepest]} joints deep (from root '{roots[0]}' to link "
            f"'{deepest}'); at most {MAX_TREE_DEPTH} are accepted",
        )


def _check_reachable(parent: dict[str, str], base_link: str, tip_link: str) -> None:
    """Refuses a ``tip_link`` that ``base_link`` does not reach along parent -> child joints.

    Walks from the tip towards the root with a visited set, so it ends on any input (the tree
    checks before it refuse cycles, but this walk does not rely on them).
    """
    link = tip_link
    seen: set[str] = set()
    while link != base_link:
        seen.add(link)
        up = parent.get(link)
        if up is None or up in seen:
            raise InvalidJob(
                FIELD,
                f"no chain from '{base_link}' to '{tip_link}': walking from '{tip_link}' to "
                f"its parents ends at '{link}' without passing '{base_link}'; tip_link must be "
                "reachable from base_link along parent -> child joints",
            )
        link = up


def check_urdf(
    urdf_xml: str, base_link: str, tip_link: str, max_bytes: int = 2_000_000
) -> CheckedUrdf:
    """Parse and bound an untrusted URDF before pinocchio (or anything else) reads it.

    Args:
        urdf_xml: the document.
        base_link: the link the chain starts at (fixed to the robot's mount).
        tip_link: the link the chain ends at (the flange).
        max_bytes: most bytes of UTF-8 accepted.

    Returns:
        The parsed document, its links by name and the parent of each non-root link.

    Raises:
        InvalidJob: field :data:`FIELD`, for anything in the module docstring's list; the
            message says what the document has and what is accepted.
    """
    root = parse_urdf_xml(urdf_xml, max_bytes)
    links = _named(root, "link", MAX_LINKS)
    if not links:
        raise InvalidJob(
            FIELD,
            "the URDF defines no <link> elements; a robot needs its links "
            "and the joints between them",
        )
    joints = _named(root, "joint", MAX_JOINTS)
    for which, name in (("base_link", base_link), ("tip_link", tip_link)):
        if name not in links:
            raise InvalidJob(FIELD, f"{which} '{name}' not found; links are {_listing(links)}")
    parent = _joint_ends(joints, links)
    _check_tree(links, parent)
    _check_reachable(parent, base_link, tip_link)
    return CheckedUrdf(root=root, links=links, parent=parent)


__all__ = [
    "FIELD",
    "MAX_JOINTS",
    "MAX_LINKS",
    "MAX_TREE_DEPTH",
    "MAX_XML_DEPTH",
    "MAX_XML_ELEMENTS",
    "CheckedUrdf",
    "check_urdf",
    "parse_urdf_xml",
]
