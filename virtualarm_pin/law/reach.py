"""Whether an arm's target is within its chain's reach, before the run and in its summary.

The chain of a point is the joints that move it (``model.supports`` of its frame's joint). Its
reach from the first of them is at most the sum of the distances between consecutive joint
origins up to the point (fixed by the links for a revolute joint), plus the travel of each
prismatic joint (its range; unbounded: no bound at all). A target farther than that from the
first joint's origin, over the arm's controlled axes, is out of reach by the difference: the
springs then settle where the arm is stretched toward it, and the final error is that distance
or more. Paths are sampled over their span. Only the position targets of point tasks are
checked (a relation or a flat moves with the robot).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.model.robot import joint_kind

#: How far beyond the reach a target must lie to be named [m] (the sum's own rounding).
SLACK = 1e-3
#: How many points of a path are checked.
SAMPLES = 50


def chain_reach(model: pin.Model, frame_id: int, q: np.ndarray) -> tuple[np.ndarray, float]:
    """The first joint's origin (3,) [m] at posture q and the chain's reach from it [m] (inf: none)."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    joints = [j for j in model.supports[model.frames[frame_id].parentJoint] if j > 0]
    if not joints:
        return data.oMf[frame_id].translation.copy(), 0.0
    points = [data.oMi[j].translation for j in joints] + [data.oMf[frame_id].translation]
    reach = float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(points)))
    for j in joints:
        if joint_kind(model.joints[j]) == "prismatic":
            q_index = model.joints[j].idx_q
            travel = model.upperPositionLimit[q_index] - model.lowerPositionLimit[q_index]
            reach += float(travel) if np.isfinite(travel) else np.inf
    return points[0].copy(), reach


def _targets(task: Any) -> np.ndarray:
    """The world positions a point task's target takes (k, 3) [m]: its fixed one, or its path's."""
    if task.path is None:
        return task.target[None, :]
    start, end = task.path.span
    end = end if np.isfinite(end) else start + 10.0
    return np.array([task.path.position(float(t))[0] for t in np.linspace(start, end, SAMPLES)])


def out_of_reach(model: pin.Model, arms: Sequence[Any], q: np.ndarray) -> dict[str, tuple[float, float]]:
    """Per arm whose target lies beyond its chain's reach: (how far beyond [m], the reach [m])."""
    out = {}
    for arm in arms:
        task = arm.task_for("position")
        if task is None or task.kind != "point":
            continue
        origin, reach = chain_reach(model, arm.frame_id, q)
        if not np.isfinite(reach):
            continue
        rows = list(task.axes)
        distance = float(np.max(np.linalg.norm((_targets(task) - origin)[:, rows], axis=1)))
        if distance - reach > SLACK:
            out[arm.name] = (distance - reach, reach)
    return out


def reach_lines(beyond: dict[str, tuple[float, float]]) -> list[str]:
    """One line per arm out of reach."""
    return [
        f"arm {name!r}: its target is out of reach by {over:.3g} m (the chain reaches {reach:.3g} m from "
        "its first joint): the arm will stop stretched toward it"
        for name, (over, reach) in beyond.items()
    ]
