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

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.paths import Path

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class Task(ABC):
    """Base class: an error, its Jacobian, a weight and the energy 1/2 e^T W e.

    Attributes:
        frame_id: the arm's frame in the shared model (its virtual end-effector).
        weight: W, one positive value per error coordinate (units: those of the task).
        axes: the controlled world axes (0 = x, 1 = y, 2 = z), one per error coordinate.
        path: where the target goes over time (None: it stays where it is).

    """

    kind: ClassVar[str]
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
    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``TaskSpec`` this task fills (besides kind, arm and point)."""

    @property
    def moving(self) -> bool:
        """Whether the target moves."""
        path = getattr(self, "path", None)
        return path is not None and path.moving

    def force(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> tuple[np.ndarray, float]:
        """Delta = J^T W e (nv,), eq. (10), and the energy 1/2 e^T W e [J]."""
        error = self.error(model, data, t)
        weighted = self.weight * error
        return self.jacobian(model, data, t).T @ weighted, 0.5 * float(error @ weighted)


@dataclass(frozen=True)
class PointTask(Task):
    """The paper's task: a point pulled toward a world position.

    Attributes:
        target: X^{i*}, world position (3,) [m] (where a path starts); only the controlled
            axes are used.
        weight: W^i over the controlled axes [N/m].
        path: a moving target (:mod:`virtualarm_pin.paths`); None: ``target``, fixed.

    """

    kind: ClassVar[str] = "point"
    target: np.ndarray
    path: Path | None = None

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

    def compiled(self) -> dict[str, Any]:
        """Its target [m], weights [N/m] and path."""
        return {"target": self.target, "weight": self.weight, "path": self.path}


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
    target: np.ndarray
    path: Path | None = None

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

    def compiled(self) -> dict[str, Any]:
        """Its target rotation, weights [N m/rad] and path."""
        return {"target_rotation": self.target, "weight": self.weight, "path": self.path}


#: Every task kind by its name (the compiled side must know the same names or refuse them).
TASKS: dict[str, type[Task]] = {cls.kind: cls for cls in (PointTask, OrientationTask)}
