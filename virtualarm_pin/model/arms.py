"""Virtual arms: where each virtual end-effector sits, its target and its gains.

A virtual arm i is the chain cut at a point on a joint or a link (its virtual end-effector);
the actual arm is the one whose point is the tip. Each arm carries its target X^{i*}, the world
axes it controls, its stiffness W^i (one value per axis) [N/m], its velocity gain B^i (one value
per chain joint) [N m s/rad] and its share of the gravity compensation.

``at`` takes the forms of the scenario contract:
``"<frame>"`` an existing frame, ``"joint:<name>"`` a joint's origin,
``"link:<name>@<fraction>"`` a point along a link (0 at its own joint, 1 at the next joint of
the chain or, for the last link, the tip frame).
``target`` is a world position [m] (3 values, or one per controlled axis: the others are held
at the start position), ``"initial"`` (hold the start position), or an ``at`` form (the start
position of that point, held fixed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from virtualarm_pin.checks import AXES
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.model.robot import Robot


@dataclass(frozen=True)
class VirtualArm:
    """One virtual arm, as the user describes it.

    Attributes:
        name: a unique name.
        at: where the virtual end-effector sits (see the module docstring).
        target: world position [m], ``"initial"``, or an ``at`` form.
        axes: controlled world coordinates, a subset of "xyz" in that order.
        stiffness: W^i, one value per axis or one for all [N/m] (None: from ``bandwidth``).
        damping: B^i diagonal, one value per chain joint or one for all [N m s/rad]; or a table
            ``{"ratio": zeta, "floor": f}``: B^i(theta) from that damping ratio
            (:mod:`virtualarm_pin.law.damping`); None with a bandwidth: a ratio of 1.
        gravity_share: share of the gravity compensation; None: equal shares.
        orientation: target orientation of the arm's frame in the world, a unit quaternion
            (x, y, z, w), or "initial" (hold the start orientation); None: position only. Only
            for an ``at`` that is a frame or a joint.
        rotational_stiffness: K, one value per rotation axis or one for all [N m/rad].
        rotation_axes: controlled world rotation axes, a subset of "xyz" in that order.
        feedforward: with a moving target, feed its velocity forward (damp theta_dot - theta_dot*).
        approach: ``{"speed": v}`` [m/s] and/or ``{"angular_speed": w}`` [rad/s]: the target is
            reached along a min-jerk path from the start at that peak speed instead of at once
            (a planned target; H certifies the run from its arrival on).
        bandwidth: omega [rad/s] instead of ``stiffness`` and ``rotational_stiffness``: each
            task's stiffness is omega^2 times the largest eigenvalue of the point's operational-
            space inertia over its rows at the start posture, one value on all its axes
            (:mod:`virtualarm_pin.law.bandwidth`), the same response on any robot.

    A moving target is a path table (docs/scenarios.md) as ``target`` (or ``orientation``):
    ``{"waypoints": [...], "times": [...], "interpolation": "min_jerk"}`` or ``{"circle": {...}}``.

    """

    name: str
    at: str
    target: str | Sequence[float] | Mapping[str, Any]
    stiffness: float | Sequence[float] | None = None
    damping: float | Sequence[float] | Mapping[str, float] | None = None
    axes: str = "xyz"
    gravity_share: float | None = None
    orientation: str | Sequence[float] | Mapping[str, Any] | None = None
    rotational_stiffness: float | Sequence[float] = 10.0
    rotation_axes: str = "xyz"
    feedforward: bool = True
    approach: Mapping[str, float] | None = None
    bandwidth: float | None = None

    @property
    def spring_stiffness(self) -> float | Sequence[float]:
        """Its stiffness [N/m], given or chosen from its bandwidth when the system is built.

        Raises:
            ParameterError: neither was given.

        """
        if self.stiffness is None:
            raise ParameterError(
                f"{self.name}.stiffness", "missing: give a stiffness [N/m] or a bandwidth [rad/s]"
            )
        return self.stiffness

    @property
    def axis_indices(self) -> tuple[int, ...]:
        """Indices (0 = x, 1 = y, 2 = z) of the controlled axes."""
        return tuple(AXES.index(a) for a in self.axes)


def arms_per_joint(
    robot: Robot,
    *,
    stiffness: float | Sequence[float],
    damping: float | Sequence[float],
    target: str | Sequence[float] = "initial",
    axes: str = "xyz",
    skip_first: bool = False,
) -> list[VirtualArm]:
    """One virtual arm at the origin of each chain joint (``skip_first``: not the first)."""
    names = robot.joint_names[1:] if skip_first else robot.joint_names
    return [
        VirtualArm(
            name=f"joint:{j}", at=f"joint:{j}", target=target, axes=axes, stiffness=stiffness, damping=damping
        )
        for j in names
    ]


def arms_mid_link(
    robot: Robot,
    *,
    stiffness: float | Sequence[float],
    damping: float | Sequence[float],
    target: str | Sequence[float] = "initial",
    axes: str = "xyz",
) -> list[VirtualArm]:
    """One virtual arm at the middle of each link moved by a chain joint."""
    model = robot.model
    links = [
        f.name
        for f in model.frames
        if f.type.name == "BODY" and f.parentJoint > 0 and model.frames[f.parentFrame].type.name == "JOINT"
    ]
    return [
        VirtualArm(
            name=f"mid:{link}",
            at=f"link:{link}@0.5",
            target=target,
            axes=axes,
            stiffness=stiffness,
            damping=damping,
        )
        for link in links
    ]


def fig5b_layout(
    robot: Robot,
    *,
    goal: Sequence[float],
    virtual_stiffness: float = 1.0,
    tip_stiffness: float = 40.0,
    damping: Sequence[float] | float = (5.0, 3.0, 1.4, 0.5, 0.3),
    virtual_target: str = "initial",
) -> list[VirtualArm]:
    """The paper's Fig. 5(b) layout, planar axes "xy".

    Arms at every mid-link and every joint but the first, each held at ``virtual_target``
    (its start by default), and the actual arm at the tip pulled to ``goal`` [m].
    """
    mids = arms_mid_link(
        robot, stiffness=virtual_stiffness, damping=damping, target=virtual_target, axes="xy"
    )
    joints = arms_per_joint(
        robot, stiffness=virtual_stiffness, damping=damping, target=virtual_target, axes="xy", skip_first=True
    )
    tip = VirtualArm(
        name="end", at=robot.tip, target=list(goal), axes="xy", stiffness=tip_stiffness, damping=damping
    )
    return [*mids, *joints, tip]
