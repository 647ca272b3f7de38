"""MJCF ``<include>`` inlined for Pinocchio's parser, which does not follow it.

gymnasium-robotics' Fetch and many MuJoCo Menagerie models split a robot over files: ``<include
file="..."/>`` anywhere in the tree stands for the children of the included file's ``<mujoco>``
root, its path relative to the file that includes it. MuJoCo reads them itself (the MuJoCo plant
loads the original file); Pinocchio's MJCF parser stops at them ("No such node (body)"). So the
tree is inlined here and written, for Pinocchio alone, to a private temporary file whose
``<compiler meshdir texturedir>`` point where the original's assets are (the main file's folder,
or its ``assetdir``/``meshdir``/``texturedir`` made absolute).
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

from lxml import etree

from virtualarm_pin.exceptions import RobotLoadError
from virtualarm_pin.model.sources import parse_xml

#: How deep includes may nest (a file that includes itself is refused before).
DEPTH = 16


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
        included = parse_xml(path.read_bytes(), str(path), kind="MJCF", root_tag="mujoco", article="an")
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


def inlined_root(file: Path, name: str) -> tuple[etree._Element, bool]:
    """The XML root of ``file`` with its includes inlined, and whether it had any.

    Raises:
        RobotLoadError: malformed, or an include without a file, missing, malformed or including itself.

    """
    root = parse_xml(file.read_bytes(), name, kind="MJCF", root_tag="mujoco", article="an")
    return root, _inline(root, file.parent, (file.resolve(),), name)


@contextlib.contextmanager
def parseable(file: Path, name: str) -> Iterator[Path]:
    """The path Pinocchio's parser reads for ``file``: itself, or its includes inlined in a temporary copy.

    Raises:
        RobotLoadError: as :func:`inlined_root`.

    """
    root, changed = inlined_root(file, name)
    if not changed:
        yield file
        return
    _absolute_assets(root, file.parent)
    with tempfile.TemporaryDirectory(prefix="virtualarm-mjcf-") as folder:
        inlined = Path(folder) / file.name
        inlined.write_bytes(etree.tostring(root))
        yield inlined
