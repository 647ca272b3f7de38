"""Fixed-step integrators of the closed loop's state (q, v, s), q moved on the joint manifold.

Each takes the model, the closed-loop ``dynamics(t, q, v, s) -> (a, ds/dt)``, the time [s] and
the state, its derivatives already evaluated there, and dt [s], and returns the next state. A new
integrator is one function here, registered in :data:`INTEGRATORS` (its name in
``virtualarm_pin.config.INTEGRATORS``), and one case in
``native/loop.hpp`` (or it is refused there by name).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin

Dynamics = Callable[[float, np.ndarray, np.ndarray, float], tuple[np.ndarray, float]]
State = tuple[np.ndarray, np.ndarray, float]


def semi_implicit_euler(
    model: pin.Model,
    dynamics: Dynamics,
    t: float,
    q: np.ndarray,
    v: np.ndarray,
    s: float,
    a: np.ndarray,
    r: float,
    dt: float,
) -> State:
    """V += a dt; q = q (+) v dt; s += ds/dt dt (the velocity first: symplectic Euler)."""
    v = v + a * dt
    return pin.integrate(model, q, v * dt), v, s + r * dt


def rk4(
    model: pin.Model,
    dynamics: Dynamics,
    t: float,
    q: np.ndarray,
    v: np.ndarray,
    s: float,
    a1: np.ndarray,
    r1: float,
    dt: float,
) -> State:
    """One classical Runge-Kutta step of order 4."""
    v1 = v
    v2 = v + a1 * dt / 2
    a2, r2 = dynamics(t + dt / 2, pin.integrate(model, q, v1 * dt / 2), v2, s + r1 * dt / 2)
    v3 = v + a2 * dt / 2
    a3, r3 = dynamics(t + dt / 2, pin.integrate(model, q, v2 * dt / 2), v3, s + r2 * dt / 2)
    v4 = v + a3 * dt
    a4, r4 = dynamics(t + dt, pin.integrate(model, q, v3 * dt), v4, s + r3 * dt)
    q_next = pin.integrate(model, q, (v1 + 2 * v2 + 2 * v3 + v4) * dt / 6)
    v_next = v + (a1 + 2 * a2 + 2 * a3 + a4) * dt / 6
    return q_next, v_next, s + (r1 + 2 * r2 + 2 * r3 + r4) * dt / 6


#: Every integrator by its scenario name.
INTEGRATORS: dict[str, Callable[..., State]] = {"semi_implicit_euler": semi_implicit_euler, "rk4": rk4}
