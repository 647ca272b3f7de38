"""The URDF structure check: what a robot file must hold before Pinocchio reads it.

The rules of yourdfpy's validation (names, joint types, parent and child, limits with their
attributes, one shape per geometry), plus the numbers each attribute must hold, on the lxml tree
that loading parses anyway: no mesh library is imported, so loading a robot costs milliseconds,
not the second that importing yourdfpy (and trimesh) takes. yourdfpy stays the reference: the
tests hold this check to its verdict on fuzzed URDF texts.
"""

from __future__ import annotations

from lxml import etree

from virtualarm_pin.exceptions import RobotLoadError

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
SHAPES = ("box", "cylinder", "sphere", "mesh")
#: element -> attribute -> how many numbers it holds, where the URDF specification gives numbers.
NUMBERS: dict[str, dict[str, int]] = {
    "origin": {"xyz": 3, "rpy": 3},
    "axis": {"xyz": 3},
    "mass": {"value": 1},
    "inertia": dict.fromkeys(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), 1),
    "limit": dict.fromkeys(("lower", "upper", "effort", "velocity"), 1),
    "box": {"size": 3},
    "cylinder": {"radius": 1, "length": 1},
    "sphere": {"radius": 1},
    "mesh": {"scale": 3},
    "dynamics": {"damping": 1, "friction": 1},
    "mimic": {"multiplier": 1, "offset": 1},
    "color": {"rgba": 4},
}


def _owner(element: etree._Element) -> str:
    """Where an element is, for messages: "joint 'elbow'", "link 'base'" or its tag."""
    node: etree._Element | None = element
    while node is not None and node.tag not in ("link", "joint"):
        node = node.getparent()
    if node is None:
        return f"<{element.tag}>"
    return f"{node.tag} {node.get('name', '?')!r}"


def _numbers(element: etree._Element) -> str | None:
    """What is wrong with the numbers of ``element``'s attributes, or None."""
    for attribute, count in NUMBERS.get(str(element.tag), {}).items():
        text = element.get(attribute)
        if text is None:
            continue
        try:
            values = [float(x) for x in text.split()]
        except ValueError:
            values = []
        if len(values) != count:
            what = "a number" if count == 1 else f"{count} numbers"
            return f"<{element.tag} {attribute}> of {_owner(element)} must be {what}, got {text!r}"
    return None


def _geometry(element: etree._Element) -> str | None:
    """What is wrong with a <visual> or <collision>'s geometry, or None."""
    geometry = element.find("geometry")
    where = f"a <{element.tag}> of {_owner(element)}"
    if geometry is None:
        return f"{where} has no <geometry>"
    shapes = [child.tag for child in geometry if child.tag in SHAPES]
    if len(shapes) != 1:
        return f"{where} needs exactly one of <{'>, <'.join(SHAPES)}> in its <geometry>, has {len(shapes)}"
    return None


def _joint(joint: etree._Element) -> str | None:
    """What is wrong with a <joint>'s name, type, parent, child and limits, or None."""
    name = joint.get("name")
    if not name:
        return "a <joint> has no name"
    kind = joint.get("type")
    if kind not in JOINT_TYPES:
        return f"joint {name!r} has type {kind!r}; valid: {', '.join(JOINT_TYPES)}"
    for side in ("parent", "child"):
        element = joint.find(side)
        if element is None or not element.get("link"):
            return f"joint {name!r} has no <{side} link=...>"
    limit = joint.find("limit")
    if kind in ("revolute", "prismatic"):
        if limit is None:
            return f"joint {name!r} ({kind}) has no <limit>"
        for attribute in ("lower", "upper"):
            if limit.get(attribute) is None:
                return f"the <limit> of joint {name!r} has no {attribute!r}"
    if limit is not None:
        for attribute in ("effort", "velocity"):
            if limit.get(attribute) is None:
                return f"the <limit> of joint {name!r} has no {attribute!r}"
    return None


def check_urdf(root: etree._Element, source: str) -> None:
    """Check the structure and numbers of a parsed URDF.

    Raises:
        RobotLoadError: one line naming the element and what is wrong with it.

    """
    problem = None if root.get("name") else "the <robot> has no name"
    links, joints = root.findall("link"), root.findall("joint")  # not a <transmission>'s joints
    for link in links:
        problem = problem or (None if link.get("name") else "a <link> has no name")
        for element in (*link.iter("visual"), *link.iter("collision")):
            problem = problem or _geometry(element)
    for joint in joints:
        problem = problem or _joint(joint)
    for owner in (*links, *joints, *root.findall("material")):
        for element in owner.iter(*NUMBERS):
            problem = problem or _numbers(element)
    if problem:
        raise RobotLoadError(f"{source}: invalid URDF: {problem}")
