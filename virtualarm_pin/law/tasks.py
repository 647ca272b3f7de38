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
order is linear first). The other kinds stand in modules of their own beside this one. A new
kind of task is one module (its :class:`Task` subclasses and their ``KINDS``), one entry in
law/subsystem.py's ``TASKS``, one header in ``native/`` and one line in ``native/kinds.hpp``'s
``TASKS`` (or it is refused there by name).

Every task reads the kinematics already in a ``pinocchio.Data`` (``computeJointJacobians``
done): a subsystem evaluates its task alone.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import (
    Check,
    as_vector,
    is_table,
    positive,
)
from virtualarm_pin.law.paths import Path, Waypoints, is_path_table, parse_path
from virtualarm_pin.law.site import ArmSite, approach_path, approach_speed, planned, target_position
from virtualarm_pin.law.terms import Field, Kinematics, Term, TermOutput
from virtualarm_pin.model.frames import frame_jacobian

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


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
        return frame_jacobian(model, data, self.frame_id, LWA)[self._rows]  # type: ignore[attr-defined]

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

        None for a table that is no path (another kind's: a relation's, a plane's, ...).
        """
        if isinstance(arm.target, Mapping) and not is_path_table(arm.target):
            return None  # another kind's table (a relation's, a plane's, ...)
        place = site.place
        path = parse_path(arm.target, f"{place}.target") if isinstance(arm.target, Mapping) else None
        target = path.position(0.0)[0] if path is not None else target_position(arm, site, f"{place}.target")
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
        weight = positive(
            as_vector(arm.spring_stiffness, size), size, f"{place}.stiffness", "stiffness", "N/m"
        )
        return cls(
            frame_id=site.frame_id,
            axes=arm.axis_indices,
            target=target,
            path=path,
            weight=weight,
            arrival=arrival,
        )


#: The task kinds of this module, in the order their fields stand in the record.
KINDS = (PointTask,)
