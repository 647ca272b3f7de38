r"""The avoidance's chosen gain fitted to the step: never stiffer than dt allows at the start.

Where ``[avoidance]`` sets neither gain nor clearance, the gain is the smallest that guarantees
d0/4 (:func:`~virtualarm_pin.law.clearance.certify`). A body that
starts near another (a pair millimetres apart) makes that gain's repulsion stiff there:
U''(d) grows as d^-4, and at 1 ms one step raised H by half of H(0) (erd:baxter, a head/elbow pair
2.2 mm apart). The stiffness is linear in the gain, :math:`K(g) = K_0 + g K_1`, and so is H(0);
:func:`fit_gain` takes the largest gain (at most the one chosen) whose step check passes at the
start posture, and the clearance it guarantees instead (:func:`~virtualarm_pin.law.clearance.clearance_bound`
with that gain's H(0)), and says so: the guarantee is smaller, and it holds.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import StabilityWarning
from virtualarm_pin.law.clearance import MIN_GAIN, clearance_bound
from virtualarm_pin.law.clearance_report import guaranteed as in_words
from virtualarm_pin.sim.stability import check_matrices, stiffness, total_damping

if TYPE_CHECKING:
    from virtualarm_pin.system import VirtualArmSystem

#: Bisection steps on log(gain) between MIN_GAIN and the gain chosen.
STEPS = 40


def shared_avoidance(system: VirtualArmSystem) -> Any:
    """The ``Avoidance`` whose config the obstacles and the self pairs share (None: neither is on)."""
    pairs = getattr(system, "self_collision", None)
    return pairs.avoidance if pairs is not None else getattr(system, "avoidance", None)


def fit_gain(system: VirtualArmSystem, dt: float, integrator: str = "semi_implicit_euler") -> None:
    """Cap the chosen gain to what dt [s] allows at the start posture (a StabilityWarning says so).

    From the gain chosen each time (fitting to another dt starts again from it); a gain given in
    ``[avoidance]``, or chosen for a clearance asked there, is left as it is (the step check
    warns of it).
    """
    avoidance = shared_avoidance(system)
    if avoidance is None or avoidance.chosen is None:
        return
    gain, clearance = avoidance.chosen
    chosen = dataclasses.replace(avoidance.config, gain=gain, clearance=clearance)
    avoidance.config, avoidance.capped = chosen, None
    model, q = system.model, system.q0
    mass = pin.crba(model, model.createData(), q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    damping = total_damping(system, q)
    (Kh, Hh), (K1, H1) = (_at(system, avoidance, chosen, g) for g in (0.5 * gain, gain))
    slope, energy_slope = (K1 - Kh) / (0.5 * gain), (H1 - Hh) / (0.5 * gain)  # K and H(0) per unit gain
    K0, H0 = K1 - gain * slope, H1 - gain * energy_slope  # (a gain of 0 is no config)

    def ok(g: float) -> bool:
        return check_matrices(mass, K0 + g * slope, damping, dt, integrator).ok

    if ok(gain) or not ok(MIN_GAIN):  # fine as chosen, or the rest is too stiff already
        avoidance.config = chosen
        return
    lo, hi = np.log(MIN_GAIN), np.log(gain)
    for _ in range(STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(float(np.exp(mid))) else (lo, mid)
    fitted = float(np.exp(lo))
    config = dataclasses.replace(chosen, gain=fitted, clearance=None)
    bound = clearance_bound(config, H0 + fitted * energy_slope + system.tank_spec().initial)  # H(0) + T(0)
    avoidance.config, avoidance.capped = config, (dt, fitted, bound)
    asked = f"{clearance:g} m" if clearance is not None else "no clearance"
    warnings.warn(
        f"avoidance.gain: the gain chosen for {asked} ({gain:.4g} J) is stiffer than dt = {dt:g} s allows "
        f"at the start posture; it is {fitted:.4g} J instead, which guarantees {in_words(bound)} (a "
        "smaller dt, or a start farther from the nearest pair, keeps the larger one)",
        StabilityWarning,
        stacklevel=3,
    )


def _at(system: VirtualArmSystem, avoidance: Any, config: Any, gain: float) -> tuple[np.ndarray, float]:
    """K (nv, nv) [N m/rad] and H(0) [J] at the start posture with the avoidance's gain set to ``gain``."""
    avoidance.config = dataclasses.replace(config, gain=gain)
    lam = system.multiplier.value(system.multiplier.s0)
    energy = system.subsystem_sum().evaluate(system.q0, np.zeros(system.model.nv), lam).energy(0.0, lam)
    return stiffness(system, system.q0), float(energy)
