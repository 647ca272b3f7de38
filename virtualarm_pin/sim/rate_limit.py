r"""What the torque-rate limit must allow: the law's torque rate at the start and at its walls.

A rate limit ([limits] ``torque_rate``) that the law's torque cannot follow makes the applied
torque lag the law's; the lag feeds energy into the loop (the clamp's work
:math:`\sum (\tau_{clamped} - \tau) \cdot \dot\theta\, dt`, which the loops sum and stop on once it
exceeds H(0)). :func:`rate_need` gives two figures per joint [N m/s] (docs/limits.md):

- *start*: the peak :math:`|d\tau/dt|` of the linearised loop let go from the start posture at
  rest, :math:`M \ddot x + B \dot x + K x = f_0` (K and B as in the step check, f0 the start's
  net force: the law's tau less the gravity the controller compensates), where
  :math:`\tau(t) = \tau(0) - K x - B \dot x`, so :math:`d\tau/dt = -K \dot x - B \ddot x`; over
  min(duration, 2 s), by the exact step :math:`e^{F h}`.
- *walls*: the walls the guards put up (the kinds' :meth:`Term.wall_stiffness`, S: the
  joint-limit barrier's k at the edge of its band, the repulsion's gain/d0^2 along its bodies),
  met at the speeds of that same response: the peak :math:`|S \dot x|`, the rate at which the
  torque of a wall rises when the joints meet it moving as they do.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import StabilityWarning
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.sim.stability import stiffness, total_damping

if TYPE_CHECKING:
    from virtualarm_pin.system import VirtualArmSystem

#: The longest stretch of the start's linear response looked at [s].
HORIZON = 2.0
#: Samples of the fastest mode's period the response is looked at with (the step h = 2 pi / (this omega)).
SAMPLES_PER_PERIOD = 60


@dataclass(frozen=True)
class RateNeed:
    """The torque rates [N m/s] per joint the law needs: ``start`` and ``walls`` (module docstring)."""

    start: np.ndarray
    walls: np.ndarray
    joint_names: tuple[str, ...]

    @property
    def rate(self) -> float:
        """The largest of both [N m/s]: the smallest rate limit the law can follow."""
        return float(max(self.start.max(initial=0.0), self.walls.max(initial=0.0)))

    def describe(self) -> str:
        """Both figures, each with its joint."""
        parts = []
        for what, values in (
            ("from the start posture", self.start),
            ("where its walls meet that motion", self.walls),
        ):
            if values.size and values.max() > 0:
                parts.append(f"{values.max():.3g} N m/s {what} ({self.joint_names[int(values.argmax())]})")
        return "; ".join(parts) or "none"


def rate_need(system: VirtualArmSystem, dt: float, duration: float) -> RateNeed:
    """The torque rates the law needs from the start posture of ``system`` (module docstring)."""
    model, q = system.model, system.q0
    data = model.createData()
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    lam = system.multiplier.value(system.multiplier.s0)
    out = system.subsystem_sum().evaluate(q, np.zeros(model.nv), lam)
    push = out.tau - system.controller_gravity * pin.computeGeneralizedGravity(model, data, q)
    damping = total_damping(system, q)
    kinematics = Kinematics(model, model.createData(), q)
    walls = np.zeros((model.nv, model.nv))
    for arm in system.resolved:
        for term in arm.terms:
            wall = term.wall_stiffness(kinematics)
            if wall is not None:
                walls += wall
    start, at_walls = _start_peak(
        mass, stiffness(system, q), damping, walls, push, dt, min(duration, HORIZON)
    )
    return RateNeed(start=start, walls=at_walls, joint_names=system.robot.joint_names)


def _start_peak(
    mass: np.ndarray, K: np.ndarray, B: np.ndarray, S: np.ndarray, push: np.ndarray, dt: float, horizon: float
) -> tuple[np.ndarray, np.ndarray]:
    """Peaks |K x' + B x''| and |S x'| per joint of M x'' + B x' + K x = push from rest, over ``horizon``."""
    n = len(push)
    inverse = np.linalg.inv(mass)
    F = np.zeros((2 * n + 1, 2 * n + 1))  # the state (x, x', 1): the push as a constant input
    F[:n, n : 2 * n] = np.eye(n)
    F[n : 2 * n, :n] = -inverse @ K
    F[n : 2 * n, n : 2 * n] = -inverse @ B
    F[n : 2 * n, 2 * n] = inverse @ push
    fastest = max(abs(np.linalg.eigvals(F)).max(), 1e-12)
    h = min(dt, 2.0 * math.pi / fastest / SAMPLES_PER_PERIOD)
    step = _expm(F * h)
    zeros, one = np.zeros((n, n)), np.zeros((n, 1))
    rates = np.vstack([np.hstack([zeros, K, one]) + B @ F[n : 2 * n], np.hstack([zeros, S, one])])
    z = np.zeros(2 * n + 1)
    z[-1] = 1.0
    peak = np.zeros(2 * n)
    for _ in range(math.ceil(horizon / h)):
        z = step @ z
        peak = np.maximum(peak, np.abs(rates @ z))
    return peak[:n], peak[n:]


def _expm(A: np.ndarray) -> np.ndarray:
    """e^A by scaling and squaring of its Taylor series (A small after scaling: 14 terms)."""
    norm = float(np.abs(A).sum(axis=1).max())
    halvings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0 else 0
    X = A / 2.0**halvings
    out, term = np.eye(len(A)), np.eye(len(A))
    for k in range(1, 15):
        term = term @ X / k
        out = out + term
    for _ in range(halvings):
        out = out @ out
    return out


def limit_of(system: VirtualArmSystem) -> float | None:
    """The system's torque-rate limit [N m/s], or None where it has none."""
    return system.limits.torque_rate


def warn_if_below(system: VirtualArmSystem, dt: float, duration: float) -> None:
    """A StabilityWarning where the rate limit is below what the law needs from the start."""
    rate = limit_of(system)
    if rate is None:
        return
    need = rate_need(system, dt, duration)
    if rate < need.rate:
        warnings.warn(
            f"limits.torque_rate = {rate:g} N m/s is below what this loop needs ({need.describe()}): "
            f"use torque_rate >= {need.rate:.3g} N m/s, or the clamp can feed energy into the loop",
            StabilityWarning,
            stacklevel=4,
        )


def fed_message(
    system: VirtualArmSystem, dt: float, duration: float, step: int, work: float, start: float
) -> str:
    """Why a run stopped where the rate clamp fed the loop more than H(0)."""
    need = rate_need(system, dt, duration)
    return (
        f"stopped at t = {step * dt:.6g} s (step {step}): the torque-rate clamp fed {work:.4g} J "
        f"into the loop, more than H(0) = {start:.4g} J; limits.torque_rate = {limit_of(system):g} "
        f"N m/s is too low for it ({need.describe()}; docs/limits.md)"
    )
