"""One robot from several (``[[robot.compose]]``): two Pandas on one base, an arm on a mobile base.

Each part is a URDF (any robot source :func:`~virtualarm_pin.model.robot.load_robot` takes) whose
links, joints and materials get the part's ``prefix``, its root link fixed to a common ``base``
link at the part's pose. Mesh paths are made absolute, so that the composed text stands alone (a
result file carries it). Transmissions and Gazebo tags are left out: they name no dynamics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from lxml import etree

from virtualarm_pin.checks import floats, is_numbers, rotation_of
from virtualarm_pin.exceptions import ParameterError, RobotLoadError
from virtualarm_pin.model.sources import absolute_meshes, read_source, validate_urdf

#: The common link every part is fixed to.
BASE = "base"


@dataclass(frozen=True)
class Part:
    """One robot of a composition.

    Attributes:
        source: a URDF path, a bundled name or ``erd:<name>``.
        prefix: put before each of its link, joint and material names (unique among the parts).
        position: its root link's place on the base [m].
        orientation: its root link's orientation on the base, a unit quaternion [x, y, z, w].

    """

    source: str
    prefix: str
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str) -> Part:
        """From a ``[[robot.compose]]`` table (``urdf``, ``prefix``, ``position``, ``orientation``).

        Raises:
            ParameterError: a missing key, a position that is not 3 finite numbers, a bad quaternion.

        """
        for key in ("urdf", "prefix"):
            if not isinstance(table.get(key), str):
                raise ParameterError(f"{where}.{key}", f"must be a string, got {table.get(key)!r}")
        unknown = sorted(set(table) - {"urdf", "prefix", "position", "orientation"})
        if unknown:
            raise ParameterError(
                f"{where}.{unknown[0]}", "unknown key (valid: urdf, prefix, position, orientation)"
            )
        given = table.get("position", [0.0, 0.0, 0.0])
        position = floats(given) if is_numbers(given) else None  # (a table, a nested list: no position)
        if position is None or position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ParameterError(
                f"{where}.position", f"must be 3 finite numbers [m], got {table.get('position')!r}"
            )
        rotation = rotation_of(table.get("orientation", [0.0, 0.0, 0.0, 1.0]), f"{where}.orientation")
        quaternion = pin.Quaternion(rotation).coeffs()
        return cls(table["urdf"], table["prefix"], tuple(position.tolist()), tuple(quaternion.tolist()))


def compose_urdf(parts: Sequence[Part], name: str = "composed") -> str:
    """The URDF text of ``parts`` fixed to one base link.

    Raises:
        RobotLoadError: a part that cannot be read, or whose root joint is not fixed to the world.
        ParameterError: no parts, or two with one prefix.

    """
    if not parts:
        raise ParameterError("robot.compose", "needs at least one part")
    prefixes = [p.prefix for p in parts]
    if len(set(prefixes)) != len(prefixes):
        raise ParameterError("robot.compose", f"the parts' prefixes must differ, got {prefixes}")
    robot = etree.Element("robot", name=name)
    etree.SubElement(robot, "link", name=BASE)
    for part in parts:
        text, base_dir, package_dirs, source = read_source(part.source)
        root = etree.fromstring(absolute_meshes(validate_urdf(text, source), base_dir, package_dirs, source))
        children = {j.find("child").get("link") for j in root.iter("joint")}
        roots = [link.get("name") for link in root.iter("link") if link.get("name") not in children]
        if len(roots) != 1:
            raise RobotLoadError(f"{source}: a part needs one root link, has {len(roots)}")
        _prefix(root, part.prefix)
        for element in root:
            if element.tag in ("link", "joint", "material"):
                robot.append(element)
        mount = etree.SubElement(robot, "joint", name=f"{part.prefix}mount", type="fixed")
        etree.SubElement(mount, "parent", link=BASE)
        etree.SubElement(mount, "child", link=part.prefix + roots[0])
        rpy = pin.rpy.matrixToRpy(pin.Quaternion(np.array(part.orientation)).toRotationMatrix())
        xyz = " ".join(f"{v:.17g}" for v in part.position)
        etree.SubElement(mount, "origin", xyz=xyz, rpy=" ".join(f"{v:.17g}" for v in rpy))
    return etree.tostring(robot, encoding="unicode")


def _prefix(root: etree._Element, prefix: str) -> None:
    """Put ``prefix`` before every link, joint and material name and every reference to one."""
    for element in root.iter("link", "joint"):
        element.set("name", prefix + element.get("name"))
    for element in root.iter("parent", "child"):
        element.set("link", prefix + element.get("link"))
    for element in root.iter("mimic"):
        element.set("joint", prefix + element.get("joint"))
    for element in root.iter("material"):
        if element.get("name"):
            element.set("name", prefix + element.get("name"))
