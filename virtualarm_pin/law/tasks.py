r"""Tasks of the virtual arms: what a subsystem's spring pulls on.

A task has an error :math:`e(\theta) \in \mathbb{R}^k`, a Jacobian
:math:`J = -\partial e / \partial \theta \in \mathbb{R}^{k \times n_v}`, a weight
:math:`W = \mathrm{diag}(w_1 \dots w_k) > 0` and the energy :math:`\tfrac12 e^\top W e`. Its
generalized force is the exact negative gradient of that energy,

.. math::
    \delta = J^\top W e = -\partial\, (\tfrac12 e^\top W e) / \partial\theta \quad (10)

so every task counts in E (eq. (13)) and H (eq. (11)) as it is.

:class:`PointTask` is the paper's: :math:`e = X^* - X`, J the world-axis point Jacobian over the
controlled axes (rows 0-2 of the frame's ``LOCAL_WORLD_ALIGNED`` Jacobian: Pinocchio's twist
order is linear first). A new kind of task is one class here, registered in :data:`TASKS`, and one
class in ``_native.cpp`` (or it is refused there by name).

Every task reads the kinematics already in a ``pinocchio.Data`` (``computeJointJacobians``
done): a subsystem evaluates its task alone.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import (
    Check,
    as_vector,
    axis_indices,
    is_number_or_numbers,
    is_string,
    is_table,
    is_target,
    positive,
    rotation_of,
)
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.paths import MIN_JERK_PEAK, Path, Waypoints, is_path_table, parse_path
from virtualarm_pin.law.plan import JointPlan, goal_posture, joint_plan
from virtualarm_pin.law.terms import Field, Kinematics, Term, TermOutput

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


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


@dataclass(frozen=True)
class Task(Term, ABC):
    """Base class: an error, its Jacobian, a weight and the energy 1/2 e^T W e (channel "task").

    Attributes:
        frame_id: the arm's frame in the shared model (its virtual end-effector).
        weight: W, one positive value per error coordinate (units: those of the task).
        axes: the controlled world axes (0 = x, 1 = y, 2 = z), one per error coordinate.
        path: where the target goes over time (None: it stays where it is).

    """

    kind: ClassVar[str]
    channel: ClassVar[str] = "task"
    #: the kind of target ``retarget`` takes ("position" [m] or "rotation"), as the step API names it
    target_key: ClassVar[str]
    #: the [[arms]] keys of this kind beyond every arm's, with their type checks (scenario.py)
    keys: ClassVar[dict[str, Check]] = {}
    frame_id: int
    weight: np.ndarray
    axes: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rows", np.array(self.axes, dtype=int))

    @abstractmethod
    def error(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """The error e (k,) at time t [s] from the kinematics in ``data``."""

    @abstractmethod
    def jacobian(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """J = -de/dtheta (k, nv) from the kinematics in ``data``."""

    @abstractmethod
    def rate(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """The target's part r of de/dt = r - J theta_dot (k,): zero for a fixed target."""

    @abstractmethod
    def acceleration(
        self, model: pin.Model, data: pin.Data, t: float, motion: pin.Data, scale: float = 1.0
    ) -> np.ndarray:
        """The rows a (k,) of J theta_ddot* = a, the reference motion's acceleration.

        ``scale`` times the target's part of d2e/dt2, less the drift Jdot theta_dot*
        (``motion``: the forward kinematics of the reference motion (q, theta_dot*, 0),
        :mod:`virtualarm_pin.law.feedforward`).
        """

    @abstractmethod
    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``TaskSpec`` this task fills (besides kind, arm and point)."""

    @abstractmethod
    def records(self, model: pin.Model, data: pin.Data, t: float) -> dict[str, Any]:
        """Its arm's row of its kind's fields at time t [s] (the frame placed in ``data``)."""

    @abstractmethod
    def retarget(self, target: np.ndarray) -> Task:
        """The same task with a new fixed target (a path it followed ends)."""

    @classmethod
    @abstractmethod
    def from_arm(cls, arm: VirtualArm, site: ArmSite) -> Task | None:
        """The task of this kind of ``arm`` from its keys, checked; None where the arm asks for none.

        Raises:
            ParameterError: a key of this kind out of range, naming ``site.place`` and the key.

        """

    @abstractmethod
    def goal(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """Where its target is at time t [s], with the frames placed in ``data``.

        A world position (3,) [m] for a ``position`` task, a world rotation (3, 3) for a
        ``rotation`` task: what the step API's ``targets``, ``info`` and the live page show.
        """

    #: whether its target moves with the state (another arm's point): recorded at every sample
    follows_state: ClassVar[bool] = False
    #: whether the step API's ``set_target`` (and a dragged handle) may give it a new target
    settable: ClassVar[bool] = True
    #: the keys of an arm's ``target`` table that make the table this kind's
    claims: ClassVar[tuple[str, ...]] = ()

    @property
    def frames(self) -> tuple[int, ...]:
        """The frames whose points it pulls (its arm's; a relation's other arm's too): its branch."""
        return (self.frame_id,)

    @property
    def moving(self) -> bool:
        """Whether the target moves."""
        path = getattr(self, "path", None)
        return path is not None and path.moving

    def evaluate(self, kinematics: Kinematics, lam: float) -> TermOutput:
        """Delta = J^T W e (nv,), eq. (10), the energy 1/2 e^T W e [J] and its records (no lambda)."""
        model, data, t = kinematics.model, kinematics.data, kinematics.t
        error = self.error(model, data, t)
        weighted = self.weight * error
        force = self.jacobian(model, data, t).T @ weighted
        return force, 0.5 * float(error @ weighted), self.records(model, data, t)

    def curvature(self, kinematics: Kinematics, lam: float) -> np.ndarray:
        """J^T W J: the spring near its target (the geometric term left out, see the step check)."""
        J = self.jacobian(kinematics.model, kinematics.data, kinematics.t)
        return J.T @ (self.weight[:, None] * J)


@dataclass(frozen=True)
class PointTask(Task):
    """The paper's task: a point pulled toward a world position.

    Attributes:
        target: X^{i*}, world position (3,) [m] (where a path starts); only the controlled
            axes are used.
        weight: W^i over the controlled axes [N/m].
        path: a moving target (:mod:`virtualarm_pin.law.paths`); None: ``target``, fixed.
        arrival: where the path is an ``approach``, when it reaches ``target`` [s].

    """

    kind: ClassVar[str] = "point"
    target_key: ClassVar[str] = "position"
    claims: ClassVar[tuple[str, ...]] = ("waypoints", "circle")  # a path's
    keys: ClassVar[dict[str, Check]] = {
        "approach": (is_table, "a table: { speed = … } [m/s] and/or { angular_speed = … } [rad/s]"),
    }
    fields: ClassVar[tuple[Field, ...]] = (Field("X_target", ("n", 3), "their targets [m]", target=True),)
    target: np.ndarray
    path: Path | None = None
    arrival: float | None = None

    def target_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """X*(t) [m] and dX*/dt [m/s]."""
        return self.path.position(t) if self.path is not None else (self.target, np.zeros(3))

    def error(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """X* - X over the controlled axes [m] (places the arm's frame in ``data.oMf``)."""
        rows = self._rows  # type: ignore[attr-defined]
        target = self.target_at(t)[0] if self.path is not None else self.target
        return target[rows] - pin.updateFramePlacement(model, data, self.frame_id).translation[rows]

    def jacobian(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """The point's world-axis Jacobian over the controlled axes [m/rad or -]."""
        return pin.getFrameJacobian(model, data, self.frame_id, LWA)[self._rows]  # type: ignore[attr-defined]

    def rate(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """DX*/dt over the controlled axes [m/s]."""
        return self.target_at(t)[1][self._rows]  # type: ignore[attr-defined]

    def acceleration(
        self, model: pin.Model, data: pin.Data, t: float, motion: pin.Data, scale: float = 1.0
    ) -> np.ndarray:
        """Scale times d2X*/dt2 less the point's drift acceleration, over the controlled axes [m/s^2]."""
        target = self.path.acceleration(t) if self.path is not None else np.zeros(3)
        drift = pin.getFrameClassicalAcceleration(model, motion, self.frame_id, LWA).linear
        return (scale * target - drift)[self._rows]  # type: ignore[attr-defined]

    def compiled(self) -> dict[str, Any]:
        """Its target [m], weights [N/m] and path."""
        return {"target": self.target, "weight": self.weight, "path": self.path}

    def goal(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """X*(t) [m]."""
        return self.target_at(t)[0]

    def records(self, model: pin.Model, data: pin.Data, t: float) -> dict[str, Any]:
        """X_target: X*(t) [m]."""
        return {"X_target": self.target if self.path is None else self.target_at(t)[0]}

    def retarget(self, target: np.ndarray) -> PointTask:
        """Pulled toward the world position ``target`` (3,) [m] from now on."""
        return dataclasses.replace(self, target=np.array(target, dtype=float), path=None)

    @classmethod
    def from_arm(cls, arm: VirtualArm, site: ArmSite) -> PointTask | None:
        """Every arm's: ``target`` (a position, "initial", a point of the robot, a path), ``stiffness``.

        None for a table that is no path (another kind's: :class:`RelativeTask`'s, ...).
        """
        if isinstance(arm.target, Mapping) and not is_path_table(arm.target):
            return None  # another kind's table (relative_to, plane, ...)
        place = site.place
        path = parse_path(arm.target, f"{place}.target") if isinstance(arm.target, Mapping) else None
        target = path.position(0.0)[0] if path is not None else _position(arm, site, f"{place}.target")
        speed = approach_speed(arm, "speed", place, path is not None)
        arrival = None
        plan = planned(arm, site)
        if plan is not None:  # the forward kinematics of a joint-space path (law/plan.py)
            points = np.vstack([plan.positions[:-1], target])
            path, arrival = Waypoints(points, plan.times, "linear"), float(plan.times[-1])
        elif speed is not None:  # a min-jerk path from where the point starts, at that peak speed
            start = site.start.translation.copy()
            gap = float(np.linalg.norm((target - start)[list(arm.axis_indices)]))
            path, arrival = approach_path(start, target, gap, speed)
        size = len(arm.axes)
        weight = positive(as_vector(arm.stiffness, size), size, f"{place}.stiffness", "stiffness", "N/m")
        return cls(
            frame_id=site.frame_id,
            axes=arm.axis_indices,
            target=target,
            path=path,
            weight=weight,
            arrival=arrival,
        )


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
    speed, turn = (approach_speed(arm, key, site.place, False) for key in APPROACH_KEYS)
    if speed is None and turn is None:
        raise ParameterError(where, "a plan needs speed [m/s] and/or angular_speed [rad/s]")
    position = None if isinstance(arm.target, Mapping) else _position(arm, site, f"{site.place}.target")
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


def _position(arm: VirtualArm, site: ArmSite, where: str) -> np.ndarray:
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


@dataclass(frozen=True)
class OrientationTask(Task):
    r"""The frame's orientation pulled toward a world orientation R*.

    With R the frame's world rotation and :math:`\varphi = \log_3(R R^{*\top})` the world-frame
    rotation error (:math:`|\varphi| \le \pi`), the energy is
    :math:`E_{rot} = \tfrac12 \sum_{a} k_a \varphi_a^2` over the controlled world axes a, i.e.
    e = -phi over those axes, W = K, and

    .. math::
        J = \partial\varphi/\partial\theta = \mathrm{Jlog3}(R R^{*\top})^\top J_\omega,
        \qquad J^\top W e = -J_\omega^\top \mathrm{Jlog3}\, K \varphi = -\partial E_{rot}/\partial\theta

    with :math:`J_\omega` the angular rows (3-5) of the frame's ``LOCAL_WORLD_ALIGNED`` Jacobian.
    At :math:`|\varphi| = \pi` there are two shortest rotations and E has a kink: ``log3`` picks
    one of them and the law turns that way; either way E falls from there. A moving R*(t) with
    world angular velocity :math:`\omega^*` adds :math:`\mathrm{Jlog3}\, \omega^*` to de/dt
    (:meth:`rate`).

    Attributes:
        target: R*, the target world rotation (3, 3) (where a path starts).
        weight: K over the controlled axes [N m/rad].
        path: a moving target (rotations); None: ``target``, fixed.

    """

    kind: ClassVar[str] = "orientation"
    target_key: ClassVar[str] = "rotation"
    keys: ClassVar[dict[str, Check]] = {
        "orientation": (is_target, 'a quaternion [x, y, z, w], "initial" or a path table'),
        "rotational_stiffness": (is_number_or_numbers, "a number or a list of numbers"),
        "rotation_axes": (is_string, "a string"),
    }
    fields: ClassVar[tuple[Field, ...]] = (
        Field("R_err", ("n",), "orientation error of each arm |log3(R R*^T)| [rad] (NaN: position only)"),
        Field(
            "R_target", ("n", 4), "target orientations, quaternions x y z w (NaN: position only)", target=True
        ),
    )
    target: np.ndarray
    path: Path | None = None
    arrival: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "_quaternion", pin.Quaternion(self.target).coeffs().copy())

    def target_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """R*(t) and its world angular velocity [rad/s]."""
        return self.path.rotation(t) if self.path is not None else (self.target, np.zeros(3))

    def rotation_error(
        self, model: pin.Model, data: pin.Data, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Phi = log3(R R*^T) (3,) [rad] and R R*^T (places the frame in ``data.oMf``)."""
        target = self.target_at(t)[0] if self.path is not None else self.target
        difference = pin.updateFramePlacement(model, data, self.frame_id).rotation @ target.T
        return pin.log3(difference), difference

    def error(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """-phi over the controlled axes [rad]."""
        return -self.rotation_error(model, data, t)[0][self._rows]  # type: ignore[attr-defined]

    def jacobian(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """Jlog3(R R*^T)^T J_omega over the controlled axes [-]."""
        _, difference = self.rotation_error(model, data, t)
        angular = pin.getFrameJacobian(model, data, self.frame_id, LWA)[3:]
        return (pin.Jlog3(difference).T @ angular)[self._rows]  # type: ignore[attr-defined]

    def rate(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """Jlog3(R R*^T) omega* over the controlled axes [rad/s]."""
        _, omega = self.target_at(t)
        _, difference = self.rotation_error(model, data, t)
        return (pin.Jlog3(difference) @ omega)[self._rows]  # type: ignore[attr-defined]

    def acceleration(
        self, model: pin.Model, data: pin.Data, t: float, motion: pin.Data, scale: float = 1.0
    ) -> np.ndarray:
        """Jlog3 d omega*/dt (times ``scale``) less Jlog3^T times the drift [rad/s^2].

        The drift is the frame's angular acceleration in ``motion``; the rate of Jlog3 itself is
        left out.
        """
        target = self.path.acceleration(t) if self.path is not None else np.zeros(3)
        _, difference = self.rotation_error(model, data, t)
        drift = pin.getFrameClassicalAcceleration(model, motion, self.frame_id, LWA).angular
        jlog = pin.Jlog3(difference)
        return (jlog @ (scale * target) - jlog.T @ drift)[self._rows]  # type: ignore[attr-defined]

    def compiled(self) -> dict[str, Any]:
        """Its target rotation, weights [N m/rad] and path."""
        return {"target_rotation": self.target, "weight": self.weight, "path": self.path}

    def goal(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """R*(t) (3, 3)."""
        return self.target_at(t)[0]

    def records(self, model: pin.Model, data: pin.Data, t: float) -> dict[str, Any]:
        """R_err: |log3(R R*^T)| [rad]; R_target: R*(t) as a quaternion (x, y, z, w)."""
        angle = float(np.linalg.norm(self.rotation_error(model, data, t)[0]))
        if self.path is None:
            return {"R_err": angle, "R_target": self._quaternion}  # type: ignore[attr-defined]
        return {"R_err": angle, "R_target": pin.Quaternion(self.target_at(t)[0]).coeffs()}

    def retarget(self, target: np.ndarray) -> OrientationTask:
        """Turned toward the world rotation ``target`` (3, 3) from now on."""
        return dataclasses.replace(self, target=np.array(target, dtype=float), path=None)

    @classmethod
    def from_arm(cls, arm: VirtualArm, site: ArmSite) -> OrientationTask | None:
        """From ``orientation`` (quaternion, "initial", path), ``rotational_stiffness``, ``rotation_axes``."""
        if arm.orientation is None:
            return None
        place = site.place
        if arm.at.startswith("link:"):
            raise ParameterError(
                f"{place}.orientation",
                "a point on a link has its link's orientation: put the arm at a frame or a joint",
            )
        axes = axis_indices(arm.rotation_axes, f"{place}.rotation_axes")
        path = None
        if isinstance(arm.orientation, Mapping):
            path = parse_path(arm.orientation, f"{place}.orientation", rotation=True)
            target = path.rotation(0.0)[0]
        elif isinstance(arm.orientation, str):
            if arm.orientation != "initial":
                raise ParameterError(
                    f"{place}.orientation",
                    f'must be a quaternion [x, y, z, w] or "initial", got {arm.orientation!r}',
                )
            target = site.start.rotation.copy()
        else:
            target = rotation_of(arm.orientation, f"{place}.orientation")
        speed = approach_speed(arm, "angular_speed", place, path is not None)
        arrival = None
        plan = planned(arm, site)
        if plan is not None:  # the forward kinematics of a joint-space path (law/plan.py)
            points = np.concatenate([plan.rotations[:-1], target[None]])
            path, arrival = Waypoints(points, plan.times, "linear"), float(plan.times[-1])
        elif speed is not None:  # a min-jerk turn from the start orientation, at that peak rate
            start = site.start.rotation.copy()
            path, arrival = approach_path(
                start, target, float(np.linalg.norm(pin.log3(target @ start.T))), speed
            )
        weight = positive(
            as_vector(arm.rotational_stiffness, len(axes)),
            len(axes),
            f"{place}.rotational_stiffness",
            "rotational stiffness",
            "N m/rad",
        )
        return cls(
            frame_id=site.frame_id, weight=weight, axes=axes, target=target, path=path, arrival=arrival
        )


@dataclass(frozen=True)
class RelativeTask(PointTask):
    """A point pulled toward another arm's point plus an offset fixed in that arm's frame.

    Two hands holding one object: :math:`e = (X_b + R_b d) - X_a` over the controlled axes, with
    b' = X_b + R_b d a point of b's body, so :math:`J = J_a - J_{b'}` and the force W e pulls a
    toward b' and b' toward a: its torque lands on both chains, its energy 1/2 e^T W e counts in
    E, and H stays a certificate (the relation does not move with time).

    Attributes:
        other: the other arm's frame (b) in the shared model.
        offset: d, in b's frame [m].

    """

    kind: ClassVar[str] = "relative"
    keys: ClassVar[dict[str, Check]] = {}
    follows_state: ClassVar[bool] = True
    settable: ClassVar[bool] = False
    claims: ClassVar[tuple[str, ...]] = ("relative_to",)
    other: int = 0
    offset: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def anchor(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """B' = X_b + R_b d, world [m] (places b's frame in ``data.oMf``)."""
        return pin.updateFramePlacement(model, data, self.other).act(self.offset)

    def error(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """B' - X_a over the controlled axes [m]."""
        rows = self._rows  # type: ignore[attr-defined]
        here = pin.updateFramePlacement(model, data, self.frame_id).translation
        return (self.anchor(model, data) - here)[rows]

    def jacobian(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """J_a - J_b' over the controlled axes [m/rad or -]."""
        mine = pin.getFrameJacobian(model, data, self.frame_id, LWA)[:3]
        theirs = pin.getFrameJacobian(model, data, self.other, LWA)
        lever = data.oMf[self.other].rotation @ self.offset  # b' - X_b
        shifted = theirs[:3] - pin.skew(lever) @ theirs[3:]  # the linear Jacobian of b'
        return (mine - shifted)[self._rows]  # type: ignore[attr-defined]

    def rate(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """Zero: the relation does not move with time."""
        return np.zeros(len(self.axes))

    def acceleration(
        self, model: pin.Model, data: pin.Data, t: float, motion: pin.Data, scale: float = 1.0
    ) -> np.ndarray:
        """The drift of b' less that of X_a, over the controlled axes [m/s^2]."""
        lever = data.oMf[self.other].rotation @ self.offset
        velocity = pin.getFrameVelocity(model, motion, self.other, LWA).angular
        theirs = pin.getFrameClassicalAcceleration(model, motion, self.other, LWA)
        anchored = (
            theirs.linear + np.cross(theirs.angular, lever) + np.cross(velocity, np.cross(velocity, lever))
        )
        mine = pin.getFrameClassicalAcceleration(model, motion, self.frame_id, LWA).linear
        return (anchored - mine)[self._rows]  # type: ignore[attr-defined]

    def compiled(self) -> dict[str, Any]:
        """Its weights [N/m], the other arm's point and the offset [m]."""
        return {"weight": self.weight, "other": (self.other, (0, 1, 2)), "offset": self.offset}

    @property
    def frames(self) -> tuple[int, ...]:
        """Its arm's frame and the other arm's."""
        return (self.frame_id, self.other)

    def goal(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """B' [m], the point it follows."""
        return self.anchor(model, data)

    def records(self, model: pin.Model, data: pin.Data, t: float) -> dict[str, Any]:
        """X_target: b' [m]."""
        return {"X_target": self.anchor(model, data)}

    def retarget(self, target: np.ndarray) -> PointTask:
        """A fixed world position from now on: the arm leaves the relation."""
        return PointTask(
            frame_id=self.frame_id, axes=self.axes, weight=self.weight, target=np.array(target, dtype=float)
        )

    @property
    def moving(self) -> bool:
        """False: the relation does not move with time."""
        return False

    @classmethod
    def from_arm(cls, arm: VirtualArm, site: ArmSite) -> RelativeTask | None:
        """``target = { relative_to = "<arm>", offset = [x, y, z] | "initial" }``; None otherwise.

        Raises:
            ParameterError: an unknown arm, the arm itself, a bad offset, an approach.

        """
        table = arm.target
        if not (isinstance(table, Mapping) and "relative_to" in table):
            return None
        where = f"{site.place}.target"
        unknown = sorted(set(table) - {"relative_to", "offset"})
        if unknown:
            raise ParameterError(where, f"unknown key {unknown[0]!r}; valid: relative_to, offset")
        name = table["relative_to"]
        if name == arm.name or name not in site.arms:
            others = ", ".join(n for n in site.arms if n != arm.name) or "none"
            raise ParameterError(f"{where}.relative_to", f"must name another arm ({others}), got {name!r}")
        if arm.approach:
            raise ParameterError(f"{site.place}.approach", "is for a fixed target: this one is relative")
        other, start = site.arms[name]
        offset = table.get("offset", "initial")
        if offset == "initial":  # where this arm's point is in the other's frame at the start
            offset = start.actInv(site.start.translation)
        elif not (isinstance(offset, (list, tuple)) and len(offset) == 3):
            raise ParameterError(f"{where}.offset", f'must be [x, y, z] [m] or "initial", got {offset!r}')
        size = len(arm.axes)
        weight = positive(as_vector(arm.stiffness, size), size, f"{site.place}.stiffness", "stiffness", "N/m")
        return cls(
            frame_id=site.frame_id,
            axes=arm.axis_indices,
            target=np.zeros(3),
            weight=weight,
            other=other,
            offset=np.asarray(offset, dtype=float),
        )


#: The task kinds of this module, in the order their fields stand in the record.
KINDS = (PointTask, OrientationTask, RelativeTask)
