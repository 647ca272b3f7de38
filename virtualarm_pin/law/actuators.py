"""What the motors give for the law's torque: the clamps, then the velocity brake.

Both act on the motors' torque, the law's tau plus g(theta) where the plant adds gravity
(``[robot] gravity_compensation = "plant"``): the torque clamp (:mod:`.clamps`) as the actuators
would, then the velocity brake (:mod:`.brake`) on the step that torque would make. The Python
loop and the step API's Python path use it; the compiled loop has the same stages
(``native/limits.hpp``'s Clamp, ``native/brake.hpp``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from virtualarm_pin.law.brake import VelocityBrake
from virtualarm_pin.law.clamps import TorqueLimiter


class Actuators:
    """The clamp and the brake of a system (either may be None: off).

    Args:
        model: the robot.
        limiter: the torque clamp, or None.
        brake: the velocity brake, or None.
        plant_gravity: whether the plant adds g(theta) to the law's tau.

    """

    def __init__(
        self,
        model: pin.Model,
        limiter: TorqueLimiter | None,
        brake: VelocityBrake | None,
        plant_gravity: bool,
    ) -> None:
        self.model, self.data = model, model.createData()
        self.limiter, self.brake, self.plant_gravity = limiter, brake, plant_gravity

    @property
    def on(self) -> bool:
        """Whether any stage acts."""
        return self.limiter is not None or self.brake is not None

    def apply(
        self, tau: np.ndarray, q: np.ndarray, v: np.ndarray, dt: float, new_step: bool = True
    ) -> np.ndarray:
        """The law's tau (nv,) [N m] as the motors give it at (q, v) for a step of dt [s].

        ``new_step``: the evaluation at a step's start (not an RK4 stage): the clamp's rate limit
        moves on and the brake acts (it brakes a semi-implicit Euler step).
        """
        gravity = pin.computeGeneralizedGravity(self.model, self.data, q) if self.plant_gravity else None
        motor = tau if gravity is None else tau + gravity
        if self.limiter is not None:
            motor = self.limiter.apply(motor, dt, new_step, v)
        if self.brake is not None and new_step:
            motor = self.brake.apply(q, v, motor, dt)
        return motor if gravity is None else motor - gravity
