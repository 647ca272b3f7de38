"""A system: a robot, its virtual arms, the potential and the multiplier, checked and resolved.

:class:`VirtualArmSystem` is what :func:`virtualarm_pin.sim.simulation.simulate` runs. Building it
adds one frame per arm to a copy of the robot's model, resolves every target to a world
position at the start posture, and validates every gain, with errors that name the arm.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import axis_indices, unique
from virtualarm_pin.controller import Controller
from virtualarm_pin.exceptions import ParameterError, StabilityWarning
from virtualarm_pin.law.actuators import Actuators
from virtualarm_pin.law.bandwidth import with_bandwidth
from virtualarm_pin.law.brake import VelocityBrake
from virtualarm_pin.law.clamps import TorqueLimiter
from virtualarm_pin.law.damping import damping_of
from virtualarm_pin.law.feedforward import velocity_limits
from virtualarm_pin.law.limits import LimitsConfig
from virtualarm_pin.law.multiplier import Multiplier
from virtualarm_pin.law.plan import INSIDE
from virtualarm_pin.law.potentials import Potential, PotentialContext, PotentialTerm, make_potential
from virtualarm_pin.law.reach import out_of_reach, reach_lines
from virtualarm_pin.law.site import ArmSite
from virtualarm_pin.law.subsystem import TASKS, TERM_KINDS, ResolvedArm, SubsystemSum
from virtualarm_pin.law.tank import Tank, TankSpec, checked_spec, default_tank
from virtualarm_pin.law.terms import Build, Term
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.model.frames import frame_named
from virtualarm_pin.model.placement import add_arm_frame, point_on_chain
from virtualarm_pin.model.robot import Robot

#: Where gravity is compensated: by the controller's shares, or by the plant (as a Franka does).
GRAVITY_MODES = ("controller", "plant")
#: The keywords of ``VirtualArmSystem.build`` the term kinds take, and the parts they build.
KIND_KEYWORDS = frozenset(word for kind in TERM_KINDS for word in kind.keywords)
KIND_PARTS = frozenset(part for kind in TERM_KINDS for part in kind.parts)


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


def _plan_bounds(model: pin.Model, limits: LimitsConfig | None) -> tuple[np.ndarray, np.ndarray]:
    """Where a planned approach's postures stay (law/plan.py).

    Inside the position limits, and outside the joint-limit barrier's band where it is on.
    """
    inside = limits.margin + INSIDE if limits is not None and limits.joints else INSIDE
    return model.lowerPositionLimit + inside, model.upperPositionLimit - inside


def _default_posture(robot: Robot, limits: LimitsConfig | None) -> np.ndarray:
    """Zero for every joint, or, for a joint whose limits leave zero out, the nearest posture inside.

    "Inside": past the joint-limit barrier's band where it is on (and never past a quarter of the
    range); the joints so placed are named in a warning.
    """
    lower, upper = robot.limits()
    band = np.minimum(
        (limits.margin if limits is not None and limits.joints else 0.0) + INSIDE, (upper - lower) / 4
    )
    angles = np.clip(np.zeros(robot.dof), lower + band, upper - band)
    angles[(lower <= 0.0) & (upper >= 0.0)] = 0.0
    moved = [f"{n} = {a:g}" for n, a in zip(robot.joint_names, angles) if a != 0.0]
    if moved:
        warnings.warn(
            f"{robot.source}: zero is outside the limits of {len(moved)} joint(s); the default start "
            f"posture puts them nearest to it inside: {', '.join(moved)} (set [initial] q to choose)",
            stacklevel=4,
        )
    return angles


def _start_posture(
    robot: Robot, q0: Sequence[float] | None, limits: LimitsConfig | None = None
) -> np.ndarray:
    """The start configuration (nq,) from one value per chain joint, within the limits.

    The default (``q0`` None) is :func:`_default_posture`.
    """
    m = robot.dof
    angles = _default_posture(robot, limits) if q0 is None else np.asarray(q0, dtype=float)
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
            raise ParameterError(
                "initial.q", f"{robot.joint_names[j]} = {value:g} is outside its limits [{lo:g}, {hi:g}]"
            )
    return robot.to_q(angles)


def _at_tip(model: pin.Model, tip: str, frame_ids: Sequence[int]) -> int | None:
    """The index of the (last) arm whose point is the frame ``tip``; None where no arm is there."""
    tip_frame = model.frames[frame_named(model, tip)]
    found = None
    for i, frame_id in enumerate(frame_ids):
        frame = model.frames[frame_id]
        if frame.parentJoint == tip_frame.parentJoint and np.allclose(
            frame.placement.translation, tip_frame.placement.translation, atol=1e-12
        ):
            found = i
    return found


def _actual(model: pin.Model, tip: str, frame_ids: Sequence[int]) -> int:
    """The index of the actual arm: the (last) arm whose point is the tip; else the last arm."""
    found = _at_tip(model, tip, frame_ids)
    return len(frame_ids) - 1 if found is None else found


def _finished(model: pin.Model, arm: ResolvedArm, extra: tuple[Term, ...]) -> ResolvedArm:
    """The arm with the kinds' terms, and its damping resolved on the model (its branch)."""
    arm = dataclasses.replace(arm, terms=arm.terms + extra)
    return dataclasses.replace(arm, damping=arm.damping.resolved(model, arm.frame_id, arm.tasks))


def _warn_undamped(model: pin.Model, arms: Sequence[ResolvedArm]) -> None:
    """Warn of the joints no arm damps (a tree's branch that only ratio arms elsewhere reach)."""
    damped = np.zeros(model.nv, dtype=bool)
    for arm in arms:
        damped |= arm.damping.damped(model.nv)
    if not damped.all():
        names = [model.names[j] for j in range(1, model.njoints) if not damped[model.joints[j].idx_v]]
        warnings.warn(
            f"no arm damps {', '.join(names)} (a damping ratio stays on its arm's branch): they move "
            "freely; put an arm on them, give one arm diagonal damping, or lock them (tip)",
            StabilityWarning,
            stacklevel=3,
        )


def _resolve(arm: VirtualArm, site: ArmSite, share: float, dof: int) -> ResolvedArm:
    """An arm resolved at its site: one task of every kind it asks for, its damping, its shares."""
    tasks = tuple(t for kind in TASKS.values() if (t := kind.from_arm(arm, site)) is not None)
    if not any(t.target_key == "position" for t in tasks):  # a table no kind takes
        tables = ", ".join(key for kind in TASKS.values() for key in kind.claims)
        raise ParameterError(f"{site.place}.target", f"a target table needs one of the keys {tables}")
    return ResolvedArm(
        name=arm.name,
        frame_id=site.frame_id,
        axes=arm.axis_indices,
        terms=tasks,
        damping=damping_of(arm.damping, dof, f"{site.place}.damping"),
        gravity_share=share,
        feedforward=arm.feedforward,
    )


def _checked_call(
    arms: Sequence[VirtualArm], where: Sequence[str] | None, gravity: str, kind_options: Mapping[str, Any]
) -> list[str]:
    """Where each arm was given (for messages), the call's arguments checked.

    Raises:
        TypeError: a keyword no kind takes.
        ParameterError: no arm, an unknown gravity mode, two arms of one name.

    """
    for word in kind_options.keys() - KIND_KEYWORDS:
        raise TypeError(f"VirtualArmSystem.build() got an unexpected keyword argument {word!r}")
    if not arms:
        raise ParameterError("arms", "a system needs at least one virtual arm")
    if gravity not in GRAVITY_MODES:
        raise ParameterError(
            "robot.gravity_compensation", f"unknown mode {gravity!r}; valid: {', '.join(GRAVITY_MODES)}"
        )
    unique((a.name for a in arms), "arms", "arm")
    return list(where) if where is not None else [f"arms[{i}]" for i in range(len(arms))]


def _framed(
    robot: Robot, arms: Sequence[VirtualArm], places: Sequence[str], q_start: np.ndarray
) -> tuple[pin.Model, pin.Data, list[int]]:
    """A copy of the robot's model with one frame per arm, its kinematics at the start, the frames."""
    model = pin.Model(robot.model)
    frame_ids = []
    for arm, place in zip(arms, places):
        axis_indices(arm.axes, f"{place}.axes")
        frame_ids.append(add_arm_frame(model, arm.name, arm.at, tip=robot.tips, where=f"{place}.at"))
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_start)
    return model, data, frame_ids


def _sited(
    robot: Robot,
    model: pin.Model,
    data: pin.Data,
    arms: Sequence[VirtualArm],
    places: Sequence[str],
    frame_ids: Sequence[int],
    q_start: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
) -> list[ResolvedArm]:
    """Each arm resolved at its site (its tasks, its damping, its gravity share), in order.

    ``data`` holds the kinematics at the start posture ``q_start``; ``bounds`` are where a planned
    approach stays.
    """

    def locate(form: str, where: str) -> np.ndarray:
        joint, _, placement = point_on_chain(model, form, tip=robot.tips, where=where)
        return (data.oMi[joint] * placement).translation.copy()

    starts = {a.name: (f, pin.SE3(data.oMf[f])) for a, f in zip(arms, frame_ids)}
    resolved = []
    for arm, place, frame_id, share in zip(arms, places, frame_ids, _shares(arms, places)):
        site = ArmSite(frame_id, starts[arm.name][1], locate, place, starts, model, q_start, bounds)
        resolved.append(_resolve(arm, site, share, robot.dof))
    return resolved


def _kinds_built(
    build: Build, resolved: Sequence[ResolvedArm], potential: Potential
) -> tuple[dict[str, Any], list[ResolvedArm]]:
    """The kinds' parts of the system and the arms finished with every kind's terms.

    Every arm uses the potential; then each kind that builds its own terms (limits, ...) builds
    them, seeing the terms built before it.
    """
    parts: dict[str, Any] = {}
    extra: list[tuple[Term, ...]] = [(PotentialTerm(potential),) for _ in resolved]
    for kind in TERM_KINDS:
        so_far = tuple(r.terms + e for r, e in zip(resolved, extra))
        built = kind.build(dataclasses.replace(build, terms=so_far))
        if built is not None:
            part, terms = built
            parts |= part
            extra = [mine + theirs for mine, theirs in zip(extra, terms)]
    return parts, [_finished(build.model, r, e) for r, e in zip(resolved, extra)]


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
        limits: the ``[limits]`` table.
        parts: what the term kinds build for the whole system, read as attributes by the names
            the kinds give them (``system.effort``: the effort limits (nv,) [N m or N], ...; None
            while that kind is off; docs/python.md).
        passivity: the energy tank ``[passivity] tank`` sets (:mod:`.law.tank`); None: the
            default rule, sized for each run (:meth:`tank`).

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
    parts: Mapping[str, Any] = field(default_factory=dict)
    passivity: TankSpec | None = None

    def __getattr__(self, name: str) -> Any:
        """A kind's part of the system by its name (see ``parts``); None while that kind is off."""
        if name in KIND_PARTS:
            return self.__dict__.get("parts", {}).get(name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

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
        where: Sequence[str] | None = None,
        tank: bool | Mapping[str, float] | None = None,
        **kind_options: Any,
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
            limits: joint and torque limits (:mod:`virtualarm_pin.law.limits`); default all off.
            where: per arm, where it was given (for messages); default ``arms[i]``.
            tank: the energy tank (:mod:`.law.tank`): ``{"initial": J, "max": J}``, False for
                none, None or True for the default rule.
            kind_options: the keywords the term kinds take (``Term.keywords``, listed on
                docs/python.md with their defaults).

        Raises:
            ParameterError: a value of the wrong size or out of range.
            NameNotFound, PlacementError: an ``at`` or target that does not resolve.
            TypeError: a keyword no kind takes.

        """
        places = _checked_call(arms, where, gravity_compensation, kind_options)
        passivity = checked_spec(tank)
        multiplier = (multiplier or Multiplier()).checked()
        q_start = _start_posture(robot, q0, limits)
        model, data, frame_ids = _framed(robot, arms, places, q_start)
        arms = [with_bandwidth(a, model, q_start, f, p) for a, f, p in zip(arms, frame_ids, places)]
        bounds = _plan_bounds(model, limits)
        resolved = _sited(robot, model, data, arms, places, frame_ids, q_start, bounds)
        actual = _actual(model, robot.tip, frame_ids)
        at_tips = [i for t in robot.tips if (i := _at_tip(model, t, frame_ids)) is not None] or [actual]
        context = PotentialContext(q_start, tuple((frame_ids[i], arms[i].axis_indices) for i in at_tips))
        q_potential = make_potential(potential, context, epsilon=epsilon, maximize=maximize)
        names, options = tuple(a.name for a in arms), {"limits": limits, **kind_options}
        need = sum(kind.tank_need(model, q_start, options) for kind in TERM_KINDS)  # the kinds' work
        start_tank = passivity or default_tank(model, q_start, resolved, by_hand=False, extra=need)  # T(0)
        build = Build(
            model,
            robot,
            data,
            tuple(frame_ids),
            names,
            options,
            q_start,
            multiplier.value(multiplier.s0),
            tank=start_tank.initial,
        )
        parts, resolved = _kinds_built(build, resolved, q_potential)
        _warn_undamped(model, resolved)
        system = cls(
            robot=robot,
            model=model,
            arms=tuple(arms),
            resolved=tuple(resolved),
            potential=q_potential,
            multiplier=multiplier,
            q0=q_start,
            actual=actual,
            gravity_compensation=gravity_compensation,
            limits=parts.pop("limits"),
            parts=parts,
            passivity=passivity,
        )
        system.__dict__["_tanks"] = {False: start_tank}  # (tank_spec: the rule's, sized once)
        system.__dict__["_tank_need"] = need
        for line in reach_lines(system.beyond_reach):
            warnings.warn(line, stacklevel=2)
        return system

    @functools.cached_property
    def beyond_reach(self) -> dict[str, tuple[float, float]]:
        """Per arm whose target lies beyond its chain's reach: (how far, the reach) [m] (law/reach.py)."""
        return out_of_reach(self.model, self.resolved, self.q0)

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
        )

    def torque_limiter(self) -> TorqueLimiter | None:
        """A fresh clamp of the actuators' torques, or None where ``[limits]`` sets none."""
        if not self.limits.clamps:
            return None
        return TorqueLimiter.of_system(self)

    def actuators(self) -> Actuators:
        """A fresh torque clamp and velocity brake, as ``[limits]`` asks (:mod:`.law.actuators`)."""
        brake = VelocityBrake(self.model, velocity_limits(self.model)) if self.limits.velocity else None
        return Actuators(self.model, self.torque_limiter(), brake, self.gravity_compensation == "plant")

    def controller(self, *, backend: str = "auto", tank: TankSpec | None = None) -> Controller:
        """The controller for any plant (the step API, docs/python.md): ``tau = ctrl.step(q, v, dt)``.

        Args:
            backend: "auto" (compiled where it can run), "native" or "python".
            tank: its energy tank (``TankSpec(initial, max)`` [J]; ``TankSpec(0, 0)``: none);
                None: ``[passivity]``'s, else the default rule for targets moved by hand.

        """
        return Controller(self, backend=backend, tank=tank)

    def tank_spec(self, *, by_hand: bool = False) -> TankSpec:
        """The tank a run starts with: the scenario's ``[passivity]``, else the default rule's.

        ``by_hand``: its targets are moved by hand (the step API, the live page).
        """
        if self.passivity is not None:
            return self.passivity
        sized = self.__dict__.setdefault("_tanks", {})  # the rule samples paths: once per system
        if by_hand not in sized:
            need = self.__dict__.get("_tank_need", 0.0)
            sized[by_hand] = default_tank(self.model, self.q0, self.resolved, by_hand, extra=need)
        return sized[by_hand]

    def tank(self, *, by_hand: bool = False) -> Tank | None:
        """A fresh energy tank for a run (:meth:`tank_spec`), or None where it holds nothing."""
        spec = self.tank_spec(by_hand=by_hand)
        return Tank(spec) if spec.cap > 0 else None

    @property
    def n_arms(self) -> int:
        """Number n of arms."""
        return len(self.resolved)


def _build_signature() -> inspect.Signature:
    """``build``'s signature with each kind's keywords (``Term.keywords``) for ``**kind_options``.

    So that ``help()`` and completion show them (default None: the kind's own default), while the
    kinds stay the registry's, not named here.
    """
    signature = inspect.signature(VirtualArmSystem.build.__func__)  # type: ignore[attr-defined]
    fixed = [p for p in signature.parameters.values() if p.kind != inspect.Parameter.VAR_KEYWORD]
    keyword = inspect.Parameter.KEYWORD_ONLY
    kinds = [inspect.Parameter(word, keyword, default=None) for word in sorted(KIND_KEYWORDS)]
    return signature.replace(parameters=[*fixed, *kinds])


VirtualArmSystem.build.__func__.__signature__ = _build_signature()  # type: ignore[attr-defined]
