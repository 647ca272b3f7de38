"""The relative task: a point pulled toward another arm's point (``target = { relative_to }``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import Check, as_vector, is_number, positive
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.site import ArmSite
from virtualarm_pin.law.tasks import LWA, PointTask
from virtualarm_pin.model.frames import frame_jacobian

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm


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
        mine = frame_jacobian(model, data, self.frame_id, LWA)[:3]
        theirs = frame_jacobian(model, data, self.other, LWA)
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
        elif not (
            isinstance(offset, (list, tuple))
            and len(offset) == 3
            and all(is_number(x) and np.isfinite(x) for x in offset)
        ):
            raise ParameterError(
                f"{where}.offset", f'must be [x, y, z], 3 finite numbers [m], or "initial", got {offset!r}'
            )
        size = len(arm.axes)
        weight = positive(
            as_vector(arm.spring_stiffness, size), size, f"{site.place}.stiffness", "stiffness", "N/m"
        )
        return cls(
            frame_id=site.frame_id,
            axes=arm.axis_indices,
            target=np.zeros(3),
            weight=weight,
            other=other,
            offset=np.asarray(offset, dtype=float),
        )


#: The task kinds of this module, in the order their fields stand in the record.
KINDS = (RelativeTask,)
