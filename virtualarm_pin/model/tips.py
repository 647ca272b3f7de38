"""Which frames of a robot's model are its chain's tips (``tip``, ``tips``; leaves by default)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import ChainError, NameNotFound
from virtualarm_pin.model.frames import frame_named


def leaf_frame_ids(model: pin.Model) -> list[int]:
    """Body frames (links) that no other body frame hangs from (a site or a joint frame may)."""
    bodies = [i for i, f in enumerate(model.frames) if i > 0 and f.type == pin.FrameType.BODY]
    inner = set()
    for i in bodies:  # the nearest body frame above each body frame has one hanging from it
        up = model.frames[i].parentFrame
        while up > 0 and model.frames[up].type != pin.FrameType.BODY:
            up = model.frames[up].parentFrame
        inner.add(up)
    return [i for i in bodies if i not in inner]


def leaf_frames(model: pin.Model) -> list[str]:
    """The names of :func:`leaf_frame_ids`."""
    return [model.frames[i].name for i in leaf_frame_ids(model)]


def _frame_depth(model: pin.Model, frame_id: int) -> int:
    depth = 0
    while frame_id > 0:
        frame_id = model.frames[frame_id].parentFrame
        depth += 1
    return depth


def pick_tips(model: pin.Model, tip: str | None, tips: Sequence[str] | None, source: str) -> list[int]:
    """Frame ids of the tips: ``tips`` (several chains) or the one of :func:`_pick_tip`."""
    if tips is None:
        return [pick_tip(model, tip, source)]
    if tip is not None:
        raise ChainError(f"{source}: give tip or tips, not both")
    if isinstance(tips, str) or not tips or len(set(tips)) != len(tips):
        raise ChainError(f"{source}: tips must be a list of distinct frame names, got {tips!r}")
    return [pick_tip(model, name, f"{source}: tips") for name in tips]


def pick_tip(model: pin.Model, tip: str | None, source: str) -> int:
    """Frame id of the tip: the named frame, or the chain's end when the tree does not branch."""
    if tip is not None:
        if not model.existFrame(tip):
            raise NameNotFound("frame", tip, [f.name for f in model.frames], where=f"{source}: tip")
        return frame_named(model, tip)
    leaves = leaf_frames(model)
    children = np.bincount(np.array(model.parents[1:], dtype=int), minlength=model.njoints)
    if np.any(children > 1):
        raise ChainError(
            f"{source}: the robot branches (leaf links: {', '.join(leaves)}); name the end of "
            'the chain with tip = "<frame>"'
        )
    if not leaves:
        raise ChainError(f"{source}: the robot has no link to end a chain")
    deepest = max(leaf_frame_ids(model), key=lambda i: _frame_depth(model, i))
    return deepest
