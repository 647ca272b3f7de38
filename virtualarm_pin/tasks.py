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

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class Task(ABC):
    """Base class: an error, its Jacobian, a weight and the energy 1/2 e^T W e.

    Attributes:
        frame_id: the arm's frame in the shared model (its virtual end-effector).
        weight: W, one positive value per error coordinate (units: those of the task).
        axes: the controlled world axes (0 = x, 1 = y, 2 = z), one per error coordinate.

    """

    kind: ClassVar[str]
    frame_id: int
    weight: np.ndarray
    axes: tuple[int, ...]

    @abstractmethod
    def error(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """The error e (k,) from the kinematics in ``data``."""

    @abstractmethod
    def jacobian(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """J = -de/dtheta (k, nv) from the kinematics in ``data``."""

    @abstractmethod
    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``TaskSpec`` this task fills (besides kind, arm and point)."""

    def force(self, model: pin.Model, data: pin.Data) -> tuple[np.ndarray, float]:
        """Delta = J^T W e (nv,), eq. (10), and the energy 1/2 e^T W e [J]."""
        error = self.error(model, data)
        weighted = self.weight * error
        return self.jacobian(model, data).T @ weighted, 0.5 * float(error @ weighted)


@dataclass(frozen=True)
class PointTask(Task):
    """The paper's task: a point pulled toward a fixed world position.

    Attributes:
        target: X^{i*}, world position (3,) [m]; only the controlled axes are used.
        weight: W^i over the controlled axes [N/m].

    """

    kind: ClassVar[str] = "point"
    target: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rows", np.array(self.axes, dtype=int))

    def error(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """X* - X over the controlled axes [m] (places the arm's frame in ``data.oMf``)."""
        rows = self._rows  # type: ignore[attr-defined]
        return self.target[rows] - pin.updateFramePlacement(model, data, self.frame_id).translation[rows]

    def jacobian(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """The point's world-axis Jacobian over the controlled axes [m/rad or -]."""
        return pin.getFrameJacobian(model, data, self.frame_id, LWA)[self._rows]  # type: ignore[attr-defined]

    def compiled(self) -> dict[str, Any]:
        """Its target [m] and weights [N/m]."""
        return {"target": self.target, "weight": self.weight}


@dataclass(frozen=True)
class OrientationTask(Task):
    r"""The frame's orientation pulled toward a fixed world orientation R*.

    With R the frame's world rotation and :math:`\varphi = \log_3(R R^{*\top})` the world-frame
    rotation error (:math:`|\varphi| \le \pi`), the energy is
    :math:`E_{rot} = \tfrac12 \sum_{a} k_a \varphi_a^2` over the controlled world axes a, i.e.
    e = -phi over those axes, W = K, and

    .. math::
        J = \partial\varphi/\partial\theta = \mathrm{Jlog3}(R R^{*\top})^\top J_\omega,
        \qquad J^\top W e = -J_\omega^\top \mathrm{Jlog3}\, K \varphi = -\partial E_{rot}/\partial\theta

    with :math:`J_\omega` the angular rows (3-5) of the frame's ``LOCAL_WORLD_ALIGNED`` Jacobian.
    At :math:`|\varphi| = \pi` there are two shortest rotations and E has a kink: ``log3`` picks
    one of them and the law turns that way; either way E falls from there.

    Attributes:
        target: R*, the target world rotation (3, 3).
        weight: K over the controlled axes [N m/rad].

    """

    kind: ClassVar[str] = "orientation"
    target: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rows", np.array(self.axes, dtype=int))

    def rotation_error(self, model: pin.Model, data: pin.Data) -> tuple[np.ndarray, np.ndarray]:
        """Phi = log3(R R*^T) (3,) [rad] and R R*^T (places the frame in ``data.oMf``)."""
        difference = pin.updateFramePlacement(model, data, self.frame_id).rotation @ self.target.T
        return pin.log3(difference), difference

    def error(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """-phi over the controlled axes [rad]."""
        return -self.rotation_error(model, data)[0][self._rows]  # type: ignore[attr-defined]

    def jacobian(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """Jlog3(R R*^T)^T J_omega over the controlled axes [-]."""
        _, difference = self.rotation_error(model, data)
        angular = pin.getFrameJacobian(model, data, self.frame_id, LWA)[3:]
        return (pin.Jlog3(difference).T @ angular)[self._rows]  # type: ignore[attr-defined]

    def compiled(self) -> dict[str, Any]:
        """Its target rotation and weights [N m/rad]."""
        return {"target_rotation": self.target, "weight": self.weight}


#: Every task kind by its name (the compiled side must know the same names or refuse them).
TASKS: dict[str, type[Task]] = {cls.kind: cls for cls in (PointTask, OrientationTask)}
