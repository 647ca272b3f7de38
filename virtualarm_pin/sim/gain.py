r"""Gains against the step: the avoidance's chosen gain fitted to dt, the arms' springs checked.

:func:`check_springs`: where the step check rejects dt at the start posture, each arm whose own
springs are the cause is named when the system is built (``Scenario.build``; ``simulate`` asks
too), with the largest scale of its stiffness that dt allows: its tasks' weights times s,
the rest as it is, and its damping as its piece makes it of the scaled tasks (a damping ratio's
grows as sqrt(s), a diagonal's not), bisected on log s.

The avoidance's gain: never stiffer than dt allows at the start.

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
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import StabilityWarning
from virtualarm_pin.law.clearance import MIN_GAIN, clearance_bound
from virtualarm_pin.law.clearance_report import guaranteed as in_words
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.sim.stability import check_matrices, check_step, positive_part, stiffness, total_damping

if TYPE_CHECKING:
    from virtualarm_pin.system import VirtualArmSystem

#: Bisection steps on log(gain) between MIN_GAIN and the gain chosen.
STEPS = 40
#: The smallest scale of an arm's stiffness searched: below it, its springs are not the cause.
MIN_SCALE = 1e-6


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


def check_springs(system: VirtualArmSystem, dt: float, integrator: str = "semi_implicit_euler") -> list[str]:
    """Warn of each arm whose springs are stiffer than dt [s] allows at the start; the warnings' texts.

    Each names the arm, its stiffness, the largest scale s of it that passes the step check (the
    other arms and terms as they are) and that stiffness, or a dt that passes as it is. A system
    is checked once for a (dt, integrator): ``Scenario.build`` and ``simulate`` both ask.
    """
    checked = system.__dict__.setdefault("_springs_checked", {})
    if (dt, integrator) in checked:
        return checked[dt, integrator]
    checked[dt, integrator] = said = _stiff_springs(system, dt, integrator)
    for text in said:
        warnings.warn(text, StabilityWarning, stacklevel=3)
    return said


def fitted_bandwidths(
    system: VirtualArmSystem, dt: float, integrator: str = "semi_implicit_euler"
) -> dict[int, float]:
    """The bandwidths [rad/s] that dt [s] allows at the start, for the arms whose own it does not.

    By arm index, for the arms whose gains came from a bandwidth; a StabilityWarning names each.
    Those gains are the library's choice, so they are fitted as the avoidance's are: the largest
    scale s of the arm's stiffness that passes the step check (:func:`_largest_scale`) is the
    bandwidth times sqrt(s) (W grows as omega^2). A bandwidth is omega for the arm's heaviest
    direction; near a singular start (dm_control's Jaco stretched up) its lightest directions are
    then a hundred times faster, beyond what a 1 ms step holds.
    """
    check, scales = _scales(system, dt, integrator, lambda index: bool(system.arms[index].bandwidth))
    slower = {}
    for index, scale in scales.items():
        given = system.arms[index]
        omega = float(given.bandwidth)  # type: ignore[arg-type]
        slower[index] = omega * np.sqrt(scale)
        warnings.warn(
            f"arm {given.name!r}: bandwidth = {omega:g} rad/s makes springs stiffer than "
            f"dt = {dt:g} s allows at the start posture ({check.describe()}); "
            f"it runs at {slower[index]:.3g} rad/s (or use dt <= {check.safe_dt:.3g} s)",
            StabilityWarning,
            stacklevel=3,
        )
    return slower


def _stiff_springs(system: VirtualArmSystem, dt: float, integrator: str) -> list[str]:
    """The texts of :func:`check_springs` (none where the step check passes at the start)."""
    check, scales = _scales(system, dt, integrator, lambda index: True)
    said = []
    for index, scale in scales.items():
        arm = system.resolved[index]
        gains = "; ".join(
            f"{t.kind} {_values(t.weight)} -> {_values(scale * t.weight)} {_unit(t)}" for t in arm.tasks
        )
        said.append(
            f"arm {system.arms[index].name!r}: its stiffness is more than dt = {dt:g} s allows at the start "
            f"posture ({check.describe()}): at most {scale:.3g} x it ({gains}), "
            f"or use dt <= {check.safe_dt:.3g} s"
        )
    return said


def _scales(
    system: VirtualArmSystem, dt: float, integrator: str, asked: Callable[[int], bool]
) -> tuple[Any, dict[int, float]]:
    """The step check at the start, and by arm index the largest stiffness scale dt allows.

    Only the ``asked`` arms whose own springs the check rejects (none where it passes).
    """
    check = check_step(system, dt, integrator=integrator)
    if check.ok:
        return check, {}
    scales = {}
    for index, arm in enumerate(system.resolved):
        scale = _largest_scale(system, arm, dt, integrator) if arm.tasks and asked(index) else None
        if scale is not None:
            scales[index] = scale
    return check, scales


def _largest_scale(system: VirtualArmSystem, arm: Any, dt: float, integrator: str) -> float | None:
    """The largest s <= 1 (three digits) at which the arm's tasks' weights times s pass the step check.

    None where s = 1 passes, or where even MIN_SCALE does not (the rest is too stiff already).
    """
    model, q = system.model, system.q0
    kinematics = Kinematics(model, model.createData(), q)
    mass = pin.crba(model, kinematics.data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    lam = system.multiplier.gmax
    own = {id(t) for t in arm.tasks}
    others = [t.curvature(kinematics, lam) for a in system.resolved for t in a.terms if id(t) not in own]
    K_rest = sum((c for c in others if c is not None), np.zeros((model.nv, model.nv)))
    B_rest = sum((a.damping_at(kinematics) for a in system.resolved if a is not arm), np.zeros_like(K_rest))

    def ok(scale: float) -> bool:
        tasks = [dataclasses.replace(t, weight=scale * t.weight) for t in arm.tasks]
        K = K_rest + sum(t.curvature(kinematics, lam) for t in tasks)
        B = B_rest + arm.damping.matrix(kinematics, arm.frame_id, tasks)
        return check_matrices(mass, positive_part(K), B, dt, integrator).ok

    if ok(1.0) or not ok(MIN_SCALE):
        return None
    lo, hi = np.log(MIN_SCALE), 0.0
    for _ in range(STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(float(np.exp(mid))) else (lo, mid)
    scale = float(np.exp(lo))
    digits = 10.0 ** (np.floor(np.log10(scale)) - 2)
    return float(np.floor(scale / digits) * digits)  # three digits, rounded down: what is said passes


def _values(weight: np.ndarray) -> str:
    """A task's weights in words: one number where they are all one, else the list."""
    return (
        f"{weight[0]:.4g}"
        if np.all(weight == weight[0])
        else "(" + ", ".join(f"{w:.4g}" for w in weight) + ")"
    )


def _unit(task: Any) -> str:
    """The unit of a task's weights: N/m on positions, N m/rad on rotations."""
    return "N m/rad" if task.target_key == "rotation" else "N/m"
