r"""The replayed step: one step of the law from a run's own states, at a shorter dt, for H.

The step check (:mod:`~virtualarm_pin.sim.stability`) linearises the loop at a posture at rest.
Where the motion itself is fast (a light wrist turning tenths of a radian a step), H rises through
the dynamics' own velocity terms, which that linearisation does not hold. What does hold is the
step itself: from a recorded state (q, v), one step of the integrator at dt' changes H by

.. math::
    \Delta H(dt') \approx -dt'\, \dot\theta^\top B \dot\theta + c\, dt'^2 ,

the damping's dissipation against the step's error, negative for short steps and rising past
zero at some dt_0. :func:`replayed_safe_dt` finds dt_0 at the run's fastest states by bisection
and asks for half of it, the margin the step check keeps too (there, H rises beyond
dt lambda_max(B^-1 K) = 2 and the check asks for 1).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from virtualarm_pin.sim.integrators import INTEGRATORS
from virtualarm_pin.sim.stability import RISE_TOLERANCE

if TYPE_CHECKING:
    from virtualarm_pin.system import VirtualArmSystem

#: The states replayed: the recorded sample before the worst step and this many of the fastest.
PROBES = 12
#: The advice is this share of the shortest dt_0 found (as the step check asks half its bound).
SAFETY = 0.5
#: Bisection steps on dt' (a relative precision of 2^-30).
ITERATIONS = 30


def _one_step(system: VirtualArmSystem, integrator: str) -> Callable[..., float]:
    """rise(q, v, lam, t, dt) -> the change of H [J] over one step of dt [s] from (q, v) at time t.

    The law alone (no clamp, no node), the multiplier lambda held over the step.
    """
    model, data, law = system.model, system.model.createData(), system.subsystem_sum()
    plant_gravity = system.gravity_compensation == "plant"
    step_of = INTEGRATORS[integrator]

    def energy(q: np.ndarray, v: np.ndarray, lam: float, t: float) -> float:
        out = law.evaluate(q, v, lam, t, 1.0)
        return out.energy(pin.computeKineticEnergy(model, data, q, v), lam)

    def rise(q: np.ndarray, v: np.ndarray, lam: float, t: float, dt: float) -> float:
        def dynamics(time: float, q: np.ndarray, v: np.ndarray, s: float) -> tuple[np.ndarray, float]:
            tau = law.evaluate(q, v, lam, time, 1.0).tau
            if plant_gravity:
                tau = tau + pin.computeGeneralizedGravity(model, data, q)
            return pin.aba(model, data, q, v, tau), 0.0

        a, _ = dynamics(t, q, v, 0.0)
        q1, v1, _ = step_of(model, dynamics, t, q, v, 0.0, a, 0.0, dt)
        return energy(q1, v1, lam, t + dt) - energy(q, v, lam, t)

    return rise


def _probed(arrays: dict[str, np.ndarray], before: int, probes: int) -> list[int]:
    """The recorded samples to replay: ``before`` and the ``probes`` with the largest kinetic energy."""
    fastest = np.argsort(arrays["E"][:-1])[::-1][:probes]  # (the last sample has no step after it)
    return sorted({before, *(int(k) for k in fastest)})


def replayed_safe_dt(
    system: VirtualArmSystem,
    integrator: str,
    dt: float,
    arrays: dict[str, np.ndarray],
    worst_step: int,
    *,
    probes: int = PROBES,
) -> float | None:
    """SAFETY x the longest dt' [s] at which one step from none of the probed states raises H.

    A step "raises H" where it adds more than the certificate's tolerance, RISE_TOLERANCE x |H(0)|.

    Args:
        system: the system the run was made of.
        integrator: the run's integrator.
        dt: the run's step [s].
        arrays: the run's recorded arrays (``t``, ``q``, ``v``, ``lam``, ``E``, ``H``).
        worst_step: the step at which H rose most (the sample before it is replayed first).
        probes: how many of the fastest samples are replayed besides.

    Returns:
        The advice [s], or None where no replayed step at dt raises H (what rose is not the
        law's own step: a clamp, a node's delay), where even the shortest step does (no dt helps)
        or where nothing was recorded.

    """
    t, q, v, lam = arrays["t"], arrays["q"], arrays["v"], arrays["lam"]
    if len(t) < 2:
        return None
    rise = _one_step(system, integrator)
    tolerance = RISE_TOLERANCE * (abs(float(arrays["H"][0])) or 1.0)
    before = max(int(np.searchsorted(t, worst_step * dt - 0.5 * dt)) - 1, 0)
    robot, nq = system.robot, system.model.nq
    shortest = np.inf
    for k in _probed(arrays, before, probes):
        state = (q[k] if q.shape[1] == nq else robot.to_q(q[k]), v[k], float(lam[k]), float(t[k]))
        if rise(*state, dt) <= tolerance:
            continue
        lo, hi = 0.0, dt  # rise(lo) <= tolerance < rise(hi)
        for _ in range(ITERATIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if rise(*state, mid) <= tolerance else (lo, mid)
        if lo == 0.0:  # no step is short enough: the law's step does not explain the rise
            return None
        shortest = min(shortest, lo)
    return SAFETY * shortest if np.isfinite(shortest) else None
