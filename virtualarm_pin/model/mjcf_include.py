"""MJCF as the ecosystem writes it, made readable for Pinocchio's parser (4.x).

gymnasium-robotics' Fetch and many MuJoCo Menagerie models split a robot over files: ``<include
file="..."/>`` anywhere in the tree stands for the children of the included file's ``<mujoco>``
root, its path relative to the file that includes it. MuJoCo reads them itself (the MuJoCo plant
loads the original file); Pinocchio's MJCF parser stops at them ("No such node (body)"). So the
tree is inlined here and written, for Pinocchio alone, to a private temporary file whose
``<compiler meshdir texturedir>`` point where the original's assets are (the main file's folder,
or its ``assetdir``/``meshdir``/``texturedir`` made absolute).

Pinocchio's parser also reads only the first ``<body>`` of ``<worldbody>``: a scene whose first
body is a floor, a table or a mocap target (Fetch's, dm_control's) came out with no joint at all.
In the copy, the ``<worldbody>`` elements (and the ``<asset>`` ones, of which it also reads only
the first) are made one and the bodies are gathered under one joint-less body at the world's
origin (:data:`WORLD_BODY`), so each keeps its placement and the robot's tree is parsed wherever
it stands; free objects beside the robot are left out of the copy (the plant keeps them). A
first body without a joint is so held too: the parser drops its placement (Pinocchio's issue
2782), and a robot fixed on it, on a pedestal at z = 0.1 m, was off by that.

Where Pinocchio's parser still fails (dm_control's Jaco: an ``unordered_map::at`` from the C++),
the file is read as MuJoCo reads it: MuJoCo's own flattened XML of the compiled spec (includes,
default classes and frames resolved by MuJoCo) is what Pinocchio parses (:func:`pinocchio_reads`).
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

from lxml import etree

from virtualarm_pin.exceptions import RobotLoadError
from virtualarm_pin.model.sources import in_one_line, parse_xml

#: How deep includes may nest (a file that includes itself is refused before).
DEPTH = 16

#: What Pinocchio's MJCF parser raises on what it cannot take (IndexError: C++'s unordered_map::at).
PARSER_ERRORS = (ValueError, RuntimeError, IndexError, KeyError)

T = TypeVar("T")

#: The root elements an included file may have (``<mujocoinclude>``: MuJoCo 2's, gymnasium's kitchen).
INCLUDED_ROOTS = ("mujoco", "mujocoinclude")

#: The joint-less body at the world's origin that holds a scene's bodies in Pinocchio's copy.
WORLD_BODY = "virtualarm_world"


def included_files(file: Path, found: list[Path] | None = None) -> list[Path]:
    """``file`` and every file it includes, nested (resolved paths; what its robot is read from)."""
    found = found if found is not None else []
    found.append(file.resolve())
    root = parse_xml(file.read_bytes(), str(file), kind="MJCF", root_tag=INCLUDED_ROOTS)
    for include in root.iter("include"):
        path = (file.parent / include.get("file", "")).resolve()
        if path.is_file() and path not in found:
            included_files(path, found)
    return found


def _inline(root: etree._Element, folder: Path, seen: tuple[Path, ...], name: str) -> bool:
    """Replace every ``<include>`` under ``root`` by its file's children; whether any was there."""
    found = False
    for include in list(root.iter("include")):
        found = True
        given = include.get("file")
        if not given:
            raise RobotLoadError(f"{name}: an <include> without a file attribute")
        path = (folder / given).resolve()
        if path in seen or len(seen) > DEPTH:
            why = f"includes itself (through {seen[-1].name})"
            raise RobotLoadError(f"{name}: <include file={given!r}> {why}")
        if not path.is_file():
            raise RobotLoadError(f"{name}: <include file={given!r}>: no such file {str(path)!r}")
        included = parse_xml(path.read_bytes(), str(path), kind="MJCF", root_tag=INCLUDED_ROOTS, article="an")
        _inline(included, path.parent, (*seen, path), name)
        parent = include.getparent()
        index = parent.index(include)
        parent.remove(include)
        for offset, child in enumerate(list(included)):
            parent.insert(index + offset, child)
    return found


def _absolute_assets(root: etree._Element, folder: Path) -> None:
    """Point ``<compiler>``'s mesh and texture folders at the original's, made absolute."""
    compiler = root.find("compiler")
    if compiler is None:
        compiler = etree.Element("compiler")
        root.insert(0, compiler)
    assets = compiler.get("assetdir")
    for key in ("meshdir", "texturedir"):
        given = compiler.get(key) or assets
        compiler.set(key, str((folder / given).resolve() if given else folder.resolve()))


def _merged(root: etree._Element, tag: str) -> tuple[etree._Element | None, bool]:
    """The first of the root's ``tag`` sections, the others' children moved into it; whether any moved."""
    first, *others = root.findall(tag) or [None]
    for other in others:
        first.extend(list(other))  # type: ignore[union-attr]
        root.remove(other)
    return first, bool(others)


def _free(body: etree._Element) -> bool:
    """Whether a body moves on a free joint of its own (an object: a ball, a cube)."""
    return body.find("freejoint") is not None or any(j.get("type") == "free" for j in body.findall("joint"))


def _moves(body: etree._Element) -> bool:
    """Whether a body has a joint of its own."""
    return body.find("joint") is not None or body.find("freejoint") is not None


def _one_root_body(root: etree._Element) -> bool:
    """One ``<asset>``, one ``<worldbody>``, its bodies under :data:`WORLD_BODY`; whether anything moved.

    The children of a second section (an included file's) join the first's: Pinocchio reads only the
    first ``<asset>`` too (dm_control's materials, in the second, were "not found").
    """
    moved = _merged(root, "asset")[1]
    world, more = _merged(root, "worldbody")
    if world is None:
        return moved
    bodies = world.findall("body")
    objects = [b for b in bodies if _free(b)]
    if objects and any(b not in objects and next(b.iter("joint"), None) is not None for b in bodies):
        for body in objects:  # free objects beside a robot: the plant keeps them, the control model not
            world.remove(body)
        bodies, moved = [b for b in bodies if b not in objects], True
    if not bodies or (len(bodies) == 1 and _moves(bodies[0])):
        return moved or more  # one body that moves: the parser places it right
    holder = etree.SubElement(world, "body", name=WORLD_BODY)
    holder.extend(bodies)
    return True


def inlined_root(file: Path, name: str) -> tuple[etree._Element, bool]:
    """The XML root of ``file`` with its includes inlined, and whether it had any.

    Raises:
        RobotLoadError: malformed, or an include without a file, missing, malformed or including itself.

    """
    root = parse_xml(file.read_bytes(), name, kind="MJCF", root_tag="mujoco", article="an")
    return root, _inline(root, file.parent, (file.resolve(),), name)


def _flattened_root(file: Path, name: str, why: Exception) -> etree._Element:
    """MuJoCo's flattened XML of ``file`` (its compiled spec's), for a file Pinocchio cannot read."""
    try:
        import mujoco
    except ImportError:
        raise RobotLoadError(
            f"{name}: Pinocchio cannot read the file ({why}); MuJoCo, which reads it for Pinocchio, "
            "is not installed: pip install 'virtualarm_pin[mujoco]'"
        ) from None
    try:
        spec = mujoco.MjSpec.from_file(str(file))
        spec.compile()
        text = spec.to_xml()
    except ValueError as exc:
        raise RobotLoadError(
            f"{name}: neither Pinocchio ({why}) nor MuJoCo ({exc}) can read the file"
        ) from None
    return parse_xml(text.encode(), name, kind="MJCF", root_tag="mujoco", article="an")


@contextlib.contextmanager
def parseable(file: Path, name: str, *, flattened: Exception | None = None) -> Iterator[Path]:
    """The path Pinocchio's parser reads for ``file``: itself, or a temporary copy (module docstring).

    ``flattened``: why Pinocchio cannot read the file itself; the copy is then MuJoCo's flattened XML.

    Raises:
        RobotLoadError: as :func:`inlined_root`; with ``flattened``, a file MuJoCo cannot read either.

    """
    if flattened is not None:
        root, changed = _flattened_root(file, name, flattened), True
    else:
        root, changed = inlined_root(file, name)
    changed = _one_root_body(root) or changed
    if not changed:
        yield file
        return
    _absolute_assets(root, file.parent)
    with tempfile.TemporaryDirectory(prefix="virtualarm-mjcf-") as folder:
        inlined = Path(folder) / file.name
        inlined.write_bytes(etree.tostring(root))
        yield inlined


def pinocchio_reads(file: Path, name: str, build: Callable[[str], T]) -> tuple[T, Exception | None]:
    """``build(path)`` on the copy Pinocchio reads, and why the file itself could not be (None if it could).

    The second value is what :func:`parseable` takes as ``flattened`` to read the same copy again
    (for the geometry, after the model).

    Raises:
        RobotLoadError: as :func:`parseable`.

    """
    try:
        with parseable(file, name) as readable:
            return build(str(readable)), None
    except PARSER_ERRORS as exc:
        why: Exception = exc
    try:
        with parseable(file, name, flattened=why) as readable:
            return build(str(readable)), why
    except PARSER_ERRORS as exc:
        raise RobotLoadError(
            f"{name}: Pinocchio cannot build the model: {in_one_line(why)}; "
            f"nor from MuJoCo's reading: {in_one_line(exc)}"
        ) from None
