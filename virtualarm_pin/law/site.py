"""Where an arm's tasks are built: its frame, where its target is, how it approaches it.

:class:`ArmSite` is what a task kind's ``from_arm`` reads (the system being built);
:func:`target_position` resolves a target given as a position, "initial" or a point of the robot;
an ``approach = { speed, angular_speed, plan }`` table becomes a min-jerk path to the target
(:func:`approach_path`) or a path planned through the joints (:func:`planned`, :mod:`.plan`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import (
    rotation_of,
)
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.paths import MIN_JERK_PEAK, Waypoints
from virtualarm_pin.law.plan import JointPlan, goal_posture, joint_plan

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm


@dataclass(frozen=True)
class ArmSite:
    """Where an arm's tasks are built: its frame, and where things are at the start posture.

    Attributes:
        frame_id: the arm's frame in the shared model.
        start: the frame's world pose at the start posture.
        locate: the world position [m] of an ``at`` form (a target given as a point of the
            robot) at the start posture; called with (form, where).
        place: where the arm was given (``arms[2]``), for messages.
        arms: every arm's frame and its world pose at the start, by name (relative targets).
        model, q0, bounds: the shared model, the start posture and the joint bounds a planned
            approach stays within (:mod:`.plan`); plans: the arm's plan once made.

    """

    frame_id: int
    start: pin.SE3
    locate: Callable[[str, str], np.ndarray]
    place: str
    arms: Mapping[str, tuple[int, pin.SE3]] = dataclasses.field(default_factory=dict)
    model: pin.Model | None = None
    q0: np.ndarray | None = None
    bounds: tuple[np.ndarray, np.ndarray] | None = None
    plans: dict[str, JointPlan] = dataclasses.field(default_factory=dict)


#: The keys of an arm's ``approach`` table, with their units.
APPROACH_KEYS = {"speed": "m/s", "angular_speed": "rad/s"}


#: How an approach may be planned (``approach.plan``): through the joints (:mod:`.plan`).
PLANS = ("joints",)


def approach_speed(arm: VirtualArm, key: str, place: str, moving: bool) -> float | None:
    """The peak speed ``key`` of the arm's ``approach`` table [m/s or rad/s], or None.

    Raises:
        ParameterError: an unknown key, a speed not positive, or an approach to a moving target.

    """
    table = arm.approach or {}
    if arm.approach is not None and not table:
        raise ParameterError(
            f"{place}.approach", f"an empty table does nothing: give {', '.join(APPROACH_KEYS)} or plan"
        )
    unknown = sorted(set(table) - {*APPROACH_KEYS, "plan"})
    if unknown:
        raise ParameterError(
            f"{place}.approach", f"unknown key {unknown[0]!r}; valid: {', '.join(APPROACH_KEYS)}, plan"
        )
    if key not in table:
        return None
    speed = table[key]
    if not isinstance(speed, (int, float)) or isinstance(speed, bool) or not np.isfinite(speed) or speed <= 0:
        raise ParameterError(
            f"{place}.approach.{key}", f"must be a positive number [{APPROACH_KEYS[key]}], got {speed!r}"
        )
    if moving:
        raise ParameterError(f"{place}.approach", "is for a fixed target: this one is a path already")
    return float(speed)


def planned(arm: VirtualArm, site: ArmSite) -> JointPlan | None:
    """The arm's approach planned through the joints (``approach.plan = "joints"``), or None.

    Made once per arm (both its tasks follow the same plan); the goal is its point's target and,
    with an orientation, its rotation (:mod:`.plan`).

    Raises:
        ParameterError: an unknown plan, no peak speed, continuous joints, or no posture within
            the limits that reaches the goal.

    """
    plan = (arm.approach or {}).get("plan")
    if plan is None:
        return None
    where = f"{site.place}.approach"
    if plan not in PLANS:
        raise ParameterError(f"{where}.plan", f"must be one of {', '.join(map(repr, PLANS))}, got {plan!r}")
    if "joints" in site.plans:
        return site.plans["joints"]
    model, q0, bounds = site.model, site.q0, site.bounds
    if model is None or q0 is None or bounds is None:
        raise ParameterError(f"{where}.plan", "needs the model: build the arm through VirtualArmSystem.build")
    if model.nq != model.nv:
        raise ParameterError(f"{where}.plan", "plans revolute and prismatic joints only (this has others)")
    speed, turn = (approach_speed(arm, key, site.place, False) for key in APPROACH_KEYS)  # None: the joints'
    position = None if isinstance(arm.target, Mapping) else target_position(arm, site, f"{site.place}.target")
    rotation, given = None, arm.orientation  # (a bad one is refused by its task, in one line)
    if given == "initial":
        rotation = site.start.rotation
    elif given is not None and not isinstance(given, (str, Mapping)):
        rotation = rotation_of(given, f"{site.place}.orientation")
    rows = list(arm.axis_indices)
    goal = goal_posture(model, site.frame_id, q0, bounds, position, rotation, rows, where)  # theta_g
    site.plans["joints"] = made = joint_plan(model, site.frame_id, q0, goal, speed, turn)
    return made


def approach_path(
    start: np.ndarray, goal: np.ndarray, distance: float, speed: float
) -> tuple[Waypoints | None, float | None]:
    """A min-jerk path from ``start`` to ``goal`` (positions, or rotations) at peak ``speed``.

    Returns it and when it arrives [s], 15/8 ``distance`` / ``speed``; (None, None) where there is
    no way to go.
    """
    if distance <= 0:
        return None, None
    arrival = MIN_JERK_PEAK * distance / speed
    return Waypoints(points=np.stack([start, goal]), times=np.array([0.0, arrival])), arrival


def target_position(arm: VirtualArm, site: ArmSite, where: str) -> np.ndarray:
    """World target (3,) [m] of an arm: a position, "initial", or an ``at`` form."""
    start = site.start.translation.copy()
    if isinstance(arm.target, str):
        return start if arm.target == "initial" else site.locate(arm.target, where)
    target = np.asarray(arm.target, dtype=float).ravel()
    if target.size == len(arm.axes) and target.size != 3:
        start[list(arm.axis_indices)] = target
        target = start
    if target.size != 3:
        raise ParameterError(
            where, f"has {target.size} values, expected 3 (x, y, z) or one per axis ({arm.axes})"
        )
    if not np.all(np.isfinite(target)):
        raise ParameterError(where, f"is not finite: {target.tolist()}")
    return target
