"""The orientation task: a frame's rotation pulled toward a world rotation (``orientation``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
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
    is_target,
    positive,
    rotation_of,
)
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.paths import Path, Waypoints, parse_path
from virtualarm_pin.law.site import ArmSite, approach_path, approach_speed, planned
from virtualarm_pin.law.tasks import LWA, Task
from virtualarm_pin.law.terms import Field
from virtualarm_pin.model.frames import frame_jacobian

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm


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
        angular = frame_jacobian(model, data, self.frame_id, LWA)[3:]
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


#: The task kinds of this module, in the order their fields stand in the record.
KINDS = (OrientationTask,)
