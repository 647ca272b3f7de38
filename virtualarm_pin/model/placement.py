"""Placement: virtual end-effectors as Pinocchio frames added to the model.

Every arm gets an operational frame ``virtual_arm:<name>`` on the joint that carries its point,
so that its world position is ``data.oMf[id].translation`` and its point Jacobian is the linear
part (rows 0-2, Pinocchio's twist order is linear first) of
``getFrameJacobian(..., LOCAL_WORLD_ALIGNED)``: the world-axis velocity of that point.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import NameNotFound, PlacementError
from virtualarm_pin.model.frames import frame_named

FRAME_PREFIX = "virtual_arm:"


def _body_frames(model: pin.Model) -> list[str]:
    return [f.name for f in model.frames if f.type == pin.FrameType.BODY]


def point_on_chain(
    model: pin.Model, at: str, *, tip: str | tuple[str, ...], where: str = ""
) -> tuple[int, int, pin.SE3]:
    """Resolve an ``at`` string to (parent joint, parent frame, placement in that joint).

    Args:
        model: the chain (or tree) model.
        at: ``"<frame>"``, ``"joint:<name>"`` or ``"link:<name>@<fraction>"``.
        tip: the frame that ends the chain (the far end of the last link), or the frames that
            end a tree's chains.
        where: where ``at`` was given, for messages.

    """
    prefix = f"{where}: " if where else ""
    if at.startswith("joint:"):
        name = at[len("joint:") :]
        if not model.existJointName(name) or name == "universe":
            raise NameNotFound("joint", name, list(model.names)[1:], where=where)
        joint = model.getJointId(name)
        return joint, model.getFrameId(name, pin.FrameType.JOINT), pin.SE3.Identity()
    if at.startswith("link:"):
        name, sep, fraction_text = at[len("link:") :].rpartition("@")
        if not sep:
            raise PlacementError(f"{prefix}{at!r} must be link:<link name>@<fraction>")
        try:
            fraction = float(fraction_text)
        except ValueError:
            raise PlacementError(f"{prefix}link fraction {fraction_text!r} is not a number") from None
        if not 0.0 <= fraction <= 1.0:
            raise PlacementError(f"{prefix}link fraction {fraction} is outside [0, 1]")
        if not model.existBodyName(name):
            raise NameNotFound("link", name, _body_frames(model), where=where)
        body = model.getFrameId(name, pin.FrameType.BODY)
        joint = model.frames[body].parentJoint
        if joint == 0:
            raise PlacementError(f"{prefix}link {name!r} is not moved by any chain joint")
        end = _link_end(model, joint, (tip,) if isinstance(tip, str) else tip, prefix, name)
        return joint, body, pin.SE3(np.eye(3), fraction * end)
    if not model.existFrame(at):
        raise NameNotFound("frame", at, [f.name for f in model.frames], where=where)
    frame = model.frames[frame_named(model, at)]
    return frame.parentJoint, frame_named(model, at), frame.placement


def _link_end(model: pin.Model, joint: int, tips: tuple[str, ...], prefix: str, link: str) -> np.ndarray:
    """The far end of the link moved by ``joint``, in that joint's frame.

    Its child joint's origin, or the tip that ends it; a link that branches has none
    (PlacementError).
    """
    children = [k for k in range(joint + 1, model.njoints) if model.parents[k] == joint]
    if len(children) == 1:
        return np.asarray(model.jointPlacements[children[0]].translation)
    if len(children) > 1:
        names = ", ".join(model.names[k] for k in children)
        raise PlacementError(
            f"{prefix}link {link!r} branches (joints {names}): place the point with a frame or "
            "joint form instead"
        )
    for tip in tips:
        frame = model.frames[frame_named(model, tip)]
        if frame.parentJoint == joint:
            return np.asarray(frame.placement.translation)
    return np.asarray(model.frames[frame_named(model, tips[0])].placement.translation)


def add_arm_frame(
    model: pin.Model, name: str, at: str, *, tip: str | tuple[str, ...], where: str = ""
) -> int:
    """Add the frame of virtual arm ``name`` at ``at`` to ``model``; return its frame id."""
    joint, parent_frame, placement = point_on_chain(model, at, tip=tip, where=where)
    frame = pin.Frame(FRAME_PREFIX + name, joint, parent_frame, placement, pin.FrameType.OP_FRAME)
    return model.addFrame(frame, False)
