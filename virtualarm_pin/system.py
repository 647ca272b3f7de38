"""A system: a robot, its virtual arms, the potential and the multiplier, checked and resolved.

:class:`VirtualArmSystem` is what :func:`virtualarm_pin.simulation.simulate` runs. Building it
adds one frame per arm to a copy of the robot's model, resolves every target to a world
position at the start posture, and validates every gain, with errors that name the arm.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from virtualarm_pin.arms import AXES, VirtualArm, as_vector
from virtualarm_pin.controller import ResolvedArm, SubsystemSum
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.limits import JointLimitBarrier, LimitsConfig, TorqueLimiter, effort_limits
from virtualarm_pin.multiplier import Multiplier
from virtualarm_pin.obstacles import Avoidance, AvoidanceConfig, Obstacle, watchers
from virtualarm_pin.paths import parse_path
from virtualarm_pin.placement import add_arm_frame, point_on_chain
from virtualarm_pin.potentials import Potential, PotentialContext, make_potential
from virtualarm_pin.robot import Robot
from virtualarm_pin.tasks import OrientationTask, PointTask, Task

if TYPE_CHECKING:
    from virtualarm_pin.step import Controller

#: Where gravity is compensated: by the controller's shares, or by the plant (as a Franka does).
GRAVITY_MODES = ("controller", "plant")


def _positive(values: np.ndarray, size: int, where: str, what: str, unit: str) -> np.ndarray:
    if values.size != size:
        raise ParameterError(where, f"{what} has {values.size} values, expected 1 or {size}")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ParameterError(where, f"{what} must be positive and finite [{unit}], got {values.tolist()}")
    return values


def rotation_of(quaternion: Sequence[float], where: str) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w); ParameterError unless it is one."""
    values = np.asarray(quaternion, dtype=float).ravel()
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise ParameterError(
            where, f"must be a quaternion of 4 finite numbers [x, y, z, w], got {values.tolist()}"
        )
    if abs(np.linalg.norm(values) - 1.0) > 1e-6:
        raise ParameterError(
            where, f"is not a unit quaternion (norm {np.linalg.norm(values):.6g}): {values.tolist()}"
        )
    x, y, z, w = values / np.linalg.norm(values)
    return pin.Quaternion(w, x, y, z).matrix()


def _shares(arms: Sequence[VirtualArm], where: Sequence[str]) -> list[float]:
    """Gravity shares: given ones kept, the rest split equally; they must sum to 1."""
    given = [a.gravity_share for a in arms]
    for share, place in zip(given, where):
        if share is not None and (not np.isfinite(share) or share < 0):
            raise ParameterError(f"{place}.gravity_share", f"must be finite and >= 0, got {share}")
    known = sum(s for s in given if s is not None)
    free = [i for i, s in enumerate(given) if s is None]
    rest = (1.0 - known) / len(free) if free else 0.0
    shares = [rest if s is None else float(s) for s in given]
    if abs(sum(shares) - 1.0) > 1e-9 or rest < -1e-12:
        listing = ", ".join(f"{a.name}={s:g}" for a, s in zip(arms, shares))
        raise ParameterError("gravity_share", f"the shares must sum to 1, got {sum(shares):g} ({listing})")
    return shares


@dataclass(frozen=True)
class VirtualArmSystem:
    """A robot with virtual arms, ready to simulate.

    Attributes:
        robot: the loaded chain.
        model: a copy of the robot's model with one frame per arm.
        arms: the arms as given; ``resolved``: as resolved on the model (frames, tasks with
            world targets, gains).
        potential: the common potential Q; multiplier: the lambda dynamics.
        q0: start configuration (nq,).
        actual: index of the actual arm (the arm whose point is the tip; else the last).
        gravity_compensation: "controller" or "plant".
        limits: the ``[limits]`` table; barrier: the joint-limit barrier U when it is on;
            effort: the effort limits (nv,) [N m or N] when their clamp is on.
        avoidance: the obstacles, the robot's bodies and the repulsion (None: no obstacles).

    """

    robot: Robot
    model: pin.Model
    arms: tuple[VirtualArm, ...]
    resolved: tuple[ResolvedArm, ...]
    potential: Potential
    multiplier: Multiplier
    q0: np.ndarray
    actual: int
    gravity_compensation: str = "controller"
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    barrier: JointLimitBarrier | None = None
    effort: np.ndarray | None = None
    avoidance: Avoidance | None = None

    @classmethod
    def build(
        cls,
        robot: Robot,
        arms: Sequence[VirtualArm],
        *,
        q0: Sequence[float] | None = None,
        potential: str = "none",
        epsilon: float = 1.0,
        maximize: bool | None = None,
        multiplier: Multiplier | None = None,
        gravity_compensation: str = "controller",
        limits: LimitsConfig | None = None,
        obstacles: Sequence[Obstacle] = (),
        avoidance: AvoidanceConfig | None = None,
        where: Sequence[str] | None = None,
    ) -> VirtualArmSystem:
        """Resolve and check ``arms`` on ``robot``.

        Args:
            robot: the chain.
            arms: the virtual arms (the actual arm among them).
            q0: start posture, one angle [rad] or displacement [m] per chain joint; default 0.
            potential: "none" (Q1), "joint_displacement" (Q2) or "manipulability" (Q3).
            epsilon: the constant of Q.
            maximize: maximise Q instead (default: only for manipulability).
            multiplier: the lambda dynamics; default the paper's 5-joint values.
            gravity_compensation: "controller" (the paper's gravity shares in tau) or "plant" (the
                robot compensates its own gravity: tau leaves g(theta) out, and the bundled
                plants add it themselves, so the closed loop is the same).
            limits: joint and torque limits (:mod:`virtualarm_pin.limits`); default all off.
            obstacles: static obstacles the subsystems keep the robot clear of
                (:mod:`virtualarm_pin.obstacles`; loads the robot's collision geometry).
            avoidance: d0 and the gain of their repulsion; default d0 = 0.1 m, gain 1 J.
            where: per arm, where it was given (for messages); default ``arms[i]``.

        Raises:
            ParameterError: a value of the wrong size or out of range.
            NameNotFound, PlacementError: an ``at`` or target that does not resolve.

        """
        m = robot.dof
        places = list(where) if where is not None else [f"arms[{i}]" for i in range(len(arms))]
        if not arms:
            raise ParameterError("arms", "a system needs at least one virtual arm")
        if gravity_compensation not in GRAVITY_MODES:
            raise ParameterError(
                "robot.gravity_compensation",
                f"unknown mode {gravity_compensation!r}; valid: {', '.join(GRAVITY_MODES)}",
            )
        names = [a.name for a in arms]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ParameterError("arms", f"arm names must be unique, repeated: {', '.join(duplicates)}")
        multiplier = multiplier or Multiplier()
        for key in ("gmax", "alpha"):
            value = getattr(multiplier, key)
            if not np.isfinite(value) or value <= 0:
                raise ParameterError(f"multiplier.{key}", f"must be positive and finite, got {value}")
        if not np.isfinite(multiplier.s0):
            raise ParameterError("multiplier.s0", f"must be finite, got {multiplier.s0}")

        angles = np.zeros(m) if q0 is None else np.asarray(q0, dtype=float)
        if angles.shape != (m,):
            raise ParameterError(
                "initial.q",
                f"has {angles.size} values, the chain has {m} joints ({', '.join(robot.joint_names)})",
            )
        lower, upper = robot.limits()
        for j, (value, lo, hi) in enumerate(zip(angles, lower, upper)):
            if not np.isfinite(value):
                raise ParameterError("initial.q", f"value {j} ({robot.joint_names[j]}) is not finite")
            if value < lo - 1e-12 or value > hi + 1e-12:
                hint = " (the default start posture is zero: set [initial] q)" if q0 is None else ""
                raise ParameterError(
                    "initial.q",
                    f"{robot.joint_names[j]} = {value:g} is outside its limits [{lo:g}, {hi:g}]{hint}",
                )
        q_start = robot.to_q(angles)

        model = pin.Model(robot.model)
        frame_ids = []
        for arm, place in zip(arms, places):
            axes = arm.axes
            if not axes or any(a not in AXES for a in axes) or "".join(sorted(set(axes))) != axes:
                raise ParameterError(f"{place}.axes", f'{axes!r} is not a subset of "xyz" in that order')
            frame_ids.append(add_arm_frame(model, arm.name, arm.at, tip=robot.tip, where=f"{place}.at"))
        data = model.createData()
        pin.framesForwardKinematics(model, data, q_start)

        resolved = []
        for arm, place, frame_id, share in zip(arms, places, frame_ids, _shares(arms, places)):
            start = data.oMf[frame_id].translation.copy()
            path = parse_path(arm.target, f"{place}.target") if isinstance(arm.target, Mapping) else None
            point = PointTask(
                frame_id=frame_id,
                axes=arm.axis_indices,
                target=path.position(0.0)[0]
                if path is not None
                else cls._target(model, data, robot, arm, start, f"{place}.target"),
                path=path,
                weight=_positive(
                    as_vector(arm.stiffness, len(arm.axes)),
                    len(arm.axes),
                    f"{place}.stiffness",
                    "stiffness",
                    "N/m",
                ),
            )
            tasks: tuple[Task, ...] = (point,)
            if arm.orientation is not None:
                tasks += (cls._orientation(arm, frame_id, data.oMf[frame_id].rotation, place),)
            damping = _positive(as_vector(arm.damping, m), m, f"{place}.damping", "damping", "N m s/rad")
            resolved.append(
                ResolvedArm(
                    name=arm.name,
                    frame_id=frame_id,
                    tasks=tasks,
                    damping=damping,
                    gravity_share=share,
                    feedforward=arm.feedforward,
                    barrier_share=1.0 / len(arms),
                )
            )
        tip_id = model.getFrameId(robot.tip)
        tip_point = (model.frames[tip_id].parentJoint, model.frames[tip_id].placement.translation)
        actual = len(arms) - 1
        for i, frame_id in enumerate(frame_ids):
            frame = model.frames[frame_id]
            if frame.parentJoint == tip_point[0] and np.allclose(
                frame.placement.translation, tip_point[1], atol=1e-12
            ):
                actual = i
        context = PotentialContext(
            q_start=q_start, frame_id=frame_ids[actual], axes=arms[actual].axis_indices
        )
        q_potential = make_potential(potential, context, epsilon=epsilon, maximize=maximize)
        limits = limits or LimitsConfig()
        avoid = None
        if obstacles:
            names = [o.name for o in obstacles]
            repeated = sorted({n for n in names if names.count(n) > 1})
            if repeated:
                raise ParameterError(
                    "obstacles", f"obstacle names must be unique, repeated: {', '.join(repeated)}"
                )
            bodies, watched = watchers(model, robot.geometry()[1], frame_ids, [a.name for a in arms])
            avoid = Avoidance(obstacles, bodies, avoidance or AvoidanceConfig())
            avoid.check_start(data)
            resolved = [dataclasses.replace(r, bodies=w) for r, w in zip(resolved, watched)]
        return cls(
            robot=robot,
            model=model,
            arms=tuple(arms),
            resolved=tuple(resolved),
            potential=q_potential,
            multiplier=multiplier,
            q0=q_start,
            actual=actual,
            gravity_compensation=gravity_compensation,
            limits=limits,
            barrier=JointLimitBarrier.of_model(model, limits) if limits.joints else None,
            effort=effort_limits(model, robot.joint_names) if limits.effort else None,
            avoidance=avoid,
        )

    @staticmethod
    def _orientation(arm: VirtualArm, frame_id: int, start: np.ndarray, place: str) -> OrientationTask:
        """The orientation task of an arm: its target rotation, gain and axes, checked."""
        if arm.at.startswith("link:"):
            raise ParameterError(
                f"{place}.orientation",
                "a point on a link has its link's orientation: put the arm at a frame or a joint",
            )
        axes = arm.rotation_axes
        if not axes or any(a not in AXES for a in axes) or "".join(sorted(set(axes))) != axes:
            raise ParameterError(f"{place}.rotation_axes", f'{axes!r} is not a subset of "xyz" in that order')
        path = None
        if isinstance(arm.orientation, Mapping):
            path = parse_path(arm.orientation, f"{place}.orientation", rotation=True)
            target = path.rotation(0.0)[0]
        elif arm.orientation is None or isinstance(arm.orientation, str):
            if arm.orientation != "initial":
                raise ParameterError(
                    f"{place}.orientation",
                    f'must be a quaternion [x, y, z, w] or "initial", got {arm.orientation!r}',
                )
            target = start.copy()
        else:
            target = rotation_of(arm.orientation, f"{place}.orientation")
        weight = _positive(
            as_vector(arm.rotational_stiffness, len(axes)),
            len(axes),
            f"{place}.rotational_stiffness",
            "rotational stiffness",
            "N m/rad",
        )
        return OrientationTask(
            frame_id=frame_id,
            weight=weight,
            axes=tuple(AXES.index(a) for a in axes),
            target=target,
            path=path,
        )

    @staticmethod
    def _target(
        model: pin.Model, data: pin.Data, robot: Robot, arm: VirtualArm, start: np.ndarray, where: str
    ) -> np.ndarray:
        """World target (3,) [m] of an arm: a position, "initial", or an ``at`` form."""
        if isinstance(arm.target, str):
            if arm.target == "initial":
                return start
            joint, _, placement = point_on_chain(model, arm.target, tip=robot.tip, where=where)
            return (data.oMi[joint] * placement).translation.copy()
        target = np.asarray(arm.target, dtype=float).ravel()
        if target.size == len(arm.axes) and target.size != 3:
            full = start.copy()
            full[list(arm.axis_indices)] = target
            target = full
        if target.size != 3:
            raise ParameterError(
                where, f"has {target.size} values, expected 3 (x, y, z) or one per axis ({arm.axes})"
            )
        if not np.all(np.isfinite(target)):
            raise ParameterError(where, f"is not finite: {target.tolist()}")
        return target

    @property
    def controller_gravity(self) -> float:
        """1 where tau carries the gravity shares, 0 where the plant compensates gravity itself."""
        return 1.0 if self.gravity_compensation == "controller" else 0.0

    def subsystem_sum(
        self, arms: Sequence[ResolvedArm] | None = None, actual: int | None = None
    ) -> SubsystemSum:
        """Every subsystem (or those of ``arms``) summed at one state: the Python path of the law."""
        return SubsystemSum(
            self.model,
            self.resolved if arms is None else arms,
            self.potential,
            self.actual if actual is None else actual,
            gravity=self.controller_gravity,
            barrier=self.barrier,
            avoidance=self.avoidance,
        )

    def torque_limiter(self) -> TorqueLimiter | None:
        """A fresh clamp of the actuators' torques, or None where ``[limits]`` sets none."""
        if not self.limits.clamps:
            return None
        return TorqueLimiter(self.model.nv, self.effort, self.limits.torque_rate)

    def controller(self, *, backend: str = "auto") -> Controller:
        """The controller for any plant (the step API, interface §5): ``tau = ctrl.step(q, v, dt)``.

        Args:
            backend: "auto" (compiled where it can run), "native" or "python".

        """
        from virtualarm_pin.step import Controller

        return Controller(self, backend=backend)

    @property
    def n_arms(self) -> int:
        """Number n of arms."""
        return len(self.resolved)
