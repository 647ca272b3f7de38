r"""The velocity brake: implicit damping that keeps every joint within its velocity limit.

``[limits] velocity = true`` holds the model's velocity limits (the URDF's ``<limit velocity>``)
by braking the step that would pass them. With the motors' torque tau, a semi-implicit Euler
step gives :math:`\dot\theta^+ = \dot\theta + dt\, M^{-1}(\tau - h)`; where a joint's
:math:`|\dot\theta^+_j|` would pass its limit, the brake adds a damping :math:`-D\dot\theta^+`
taken at the *next* velocity (implicit), D >= 0 diagonal on those joints, so that

.. math::
    (M + dt\, D)\, \dot\theta^+ = M\dot\theta + dt\,(\tau - h)

lands every braked joint on its limit. With f = D theta_dot+ the brake's forces, the next
velocity is :math:`\dot\theta^+ = \dot\theta^{free} - dt\, M^{-1} f`, and each joint is braked
only where it ends on its limit, and only against its motion there (f_j = 0 inside it,
f_j theta_dot+_j = |f_j| limit_j on it): a linear complementarity problem whose matrix dt M^-1 is
positive definite, so it has one solution, which projected Gauss-Seidel reaches
(:func:`brake_forces`, :data:`SWEEPS`; the joints are coupled through M^-1). The torque the motors
give is :math:`\tau - f`, whose power :math:`-\dot\theta^{+\top} D \dot\theta^+ \le 0`: the brake
only takes energy, at any dt (an implicit damping), and the certificate holds. Where a plant
other than ABA's leaves a joint past its limit, the summary names it (``beyond_velocity``).

It brakes a semi-implicit Euler step: RK4 is refused with velocity limits, and a plant of the
step API's that integrates otherwise gets an approximation of it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

#: At most this many sweeps of projected Gauss-Seidel find the brake's forces.
SWEEPS = 200
#: They stop where no sweep changes a joint's next velocity by more than this part of its limit.
TOLERANCE = 1e-9


class VelocityBrake:
    """Damping at the next velocity, on the joints that would pass their limits.

    Args:
        model: the robot.
        limit: each joint's velocity limit (nv,) [rad/s or m/s] (inf: none).

    """

    def __init__(self, model: pin.Model, limit: np.ndarray) -> None:
        self.model, self.data = model, model.createData()
        self.limit = np.asarray(limit, dtype=float)

    def apply(self, q: np.ndarray, v: np.ndarray, motor: np.ndarray, dt: float) -> np.ndarray:
        """The motors' torque (nv,) [N m] with the brake for a step of dt [s] from (q, v)."""
        model, data = self.model, self.data
        free = v + dt * pin.aba(model, data, q, v, motor)  # the next velocity without the brake
        if not np.any(np.abs(free) > self.limit):
            return motor
        inverse = pin.computeMinverse(model, data, q)
        inverse = np.triu(inverse) + np.triu(inverse, 1).T  # M^-1
        return motor - brake_forces(free, self.limit, dt * inverse)


def brake_forces(free: np.ndarray, limit: np.ndarray, response: np.ndarray) -> np.ndarray:
    """The brake's forces f (nv,) [N m]: v+ = free - response f within the limits, f_j v+_j >= 0.

    ``response`` = dt M^-1. Each joint is braked only where it ends at a limit, and only against
    its motion there (f_j = 0 inside, f_j v+_j = |f_j| limit_j on it): a linear complementarity
    problem with one solution, ``response`` being positive definite, which projected Gauss-Seidel
    sweeps (:data:`SWEEPS`) reach.
    """
    force, after = np.zeros(len(free)), free.copy()
    diagonal = np.diag(response)
    for _ in range(SWEEPS):
        moved = 0.0
        for j in np.flatnonzero((np.abs(after) > limit) | (force != 0)):
            unbraked = after[j] + diagonal[j] * force[j]  # joint j's next velocity without its own brake
            brake = (unbraked - np.clip(unbraked, -limit[j], limit[j])) / diagonal[j]
            change = brake - force[j]
            if change:
                force[j] = brake
                after -= response[:, j] * change
                moved = max(moved, abs(change) * diagonal[j] / limit[j])
        if moved < TOLERANCE:
            break
    return force
