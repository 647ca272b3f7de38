"""What the actuators give: the effort clamp and the torque-rate limit (``[limits]``).

:class:`TorqueLimiter` clamps a torque as the actuators would, and counts where it acted; a
clamp is not dissipative by itself, so the energy the rate limit feeds into the loop is
counted too (docs/limits.md). The compiled loop has the same clamp (``native/limits.hpp``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from virtualarm_pin.law.limits import LimitsConfig


class TorqueLimiter:
    """The actuator's clamp: |tau_j| <= effort_j and |tau_j - tau_j(previous step)| <= rate dt.

    ``apply(tau, dt, new_step, v)``: a new step's torque moves the reference of the rate limit
    (the first step has none); the stages of a step (RK4) are clamped about the same reference.
    ``effort_steps`` and ``rate_steps`` count, per joint, the steps on which each clamp acted;
    ``rate_work`` sums the energy the rate clamp fed into the loop, (tau_clamped - tau) . v dt
    over the steps [J]: what H gains from the clamp alone (docs/limits.md).

    Args:
        nv: number of joint velocities.
        effort: the limits (nv,) [N m or N] (inf: none), or None for no effort clamp.
        rate: the largest |d tau_j/dt| [N m/s], or None.

    """

    def __init__(self, nv: int, effort: np.ndarray | None, rate: float | None) -> None:
        self.effort, self.rate = effort, rate
        self.effort_steps = np.zeros(nv, dtype=int)
        self.rate_steps = np.zeros(nv, dtype=int)
        self.reset()

    @classmethod
    def of_system(cls, system: Any) -> TorqueLimiter:
        """The clamp ``[limits]`` asks of a system: its effort limits and its rate limit."""
        return cls(system.model.nv, system.effort, system.limits.torque_rate)

    def reset(self) -> None:
        """Forget the previous torque and the counts."""
        self.previous: np.ndarray | None = None
        self._reference: np.ndarray | None = None
        self.effort_steps[:] = 0
        self.rate_steps[:] = 0
        self.rate_work = 0.0

    @property
    def counts(self) -> tuple[np.ndarray, np.ndarray]:
        """(effort_steps, rate_steps), per joint."""
        return self.effort_steps, self.rate_steps

    def apply(
        self, tau: np.ndarray, dt: float, new_step: bool = True, v: np.ndarray | None = None
    ) -> np.ndarray:
        """The torque the actuators give for the law's ``tau`` (nv,) [N m] at a step of dt [s].

        A new step's torque is limited about the previous step's; the stages of a step
        (``new_step=False``) about the same torque as their step's first evaluation. ``v``, the
        joint velocity of the state [rad/s or m/s], counts the rate clamp's work.
        """
        if new_step:
            self._reference = self.previous
        out = tau
        if self.rate is not None and self._reference is not None:
            band = self.rate * dt
            out = np.clip(out, self._reference - band, self._reference + band)
            if new_step:
                self.rate_steps += out != tau
                if v is not None:
                    self.rate_work += float((out - tau) @ v) * dt
        if self.effort is not None:
            clipped = np.clip(out, -self.effort, self.effort)
            if new_step:
                self.effort_steps += clipped != out
            out = clipped
        if new_step:
            self.previous = out.copy()
        return out


def clamp_fields(effort: np.ndarray | None, config: LimitsConfig) -> dict[str, Any]:
    """The fields of the compiled ``ClampSpec``: the effort limits (nv,) [N m] and the rate [N m/s]."""
    fields: dict[str, Any] = {}
    if effort is not None:
        fields["effort"] = effort
    if config.torque_rate is not None:
        fields["rate"] = config.torque_rate
    return fields


def counts_meta(effort_steps: Any, rate_steps: Any) -> dict[str, list[int]]:
    """For a result's meta: per joint, on how many steps each clamp acted."""
    return {
        "clamp_effort_steps": [int(c) for c in effort_steps],
        "clamp_rate_steps": [int(c) for c in rate_steps],
    }
