r"""The energy tank: passivity where targets move (Ferraguti, Secchi and Fantuzzi's energy tanks).

H of eq. (11) never rises while the targets stand still; a moving target, a ``set_target``, a
dragged handle, a moved obstacle, a stiffness raised or a torque clamp each put energy in. The
tank is a store T >= 0 [J] that pays for it, step by step, from what H measures:

.. math::
    T_k = \min\bigl(T_{\max},\; T_{k-1} - (H_k - H_{k-1})\bigr), \qquad T_0 = T_{\text{initial}}

so that every rise of H is paid from T and every fall of H (the damping's dissipation) fills T
back, up to its cap: :math:`H_k + T_k \le H_{k-1} + T_{k-1}`, whatever put the energy in (the
integrator's own error too). The tank then acts on what injects, never on the damping:

- the moving targets (paths, moving obstacles) run on a clock of their own, whose rate, the
  *pace* :math:`\sigma = \min(1, T / (\rho\, T_{\max}))` (``RESERVE`` rho), falls from 1 to 0 as
  the tank empties below its reserve (the larger of rho T_max and ``LEAD`` steps of what the
  last steps put in at full pace); their feedforward follows the slowed motion (its velocity
  times sigma, its acceleration times sigma^2), so the robot slows instead of gaining energy;
- a jump of a target or a raise of a stiffness (the step API's ``set_target`` and
  ``set_stiffness``, the live page's handles) costs :math:`\Delta E` at once: it goes only as far
  as the tank holds beyond its reserve, and the rest waits for the tank to fill again (the target
  moves toward the one asked for, :func:`affordable`).

Where T stays >= 0 the run is *certified with a tank*: :math:`H(t) \le H(0) + T(0)` measured, the
energy bound that stability and the clearance rest on. A tank that runs dry (T < 0 beyond the
rise tolerance: something put in more than it held faster than the valve closed) voids it.

Sizing (:func:`default_tank`): the initial level and the cap are the energy the moving targets'
fastest motion gives the robot, the kinetic energy :math:`\tfrac12\dot x^{*\top}\Lambda\dot x^*` of
each moving point at its path's peak speed with the arm's own inertia at the start, doubled for
the spring's lag (``PATH_MARGIN``); a session that moves targets by hand (the step API and the
live page) adds the energy of a 10 cm jump of every arm's position target (:data:`DRAG_REACH`).
A run whose targets stand still needs none: its certificate is H's own. The clearance a gain
guarantees (:mod:`~virtualarm_pin.law.clearance`) is for H(0) + T(0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import ParameterError

#: The part of the cap below which the pace falls from 1 to 0 and jumps wait.
RESERVE = 0.1
#: The steps of injection at full pace the reserve holds at least (the valve acts two steps late).
LEAD = 4.0
#: How fast the measured injection of a step fades from the reserve, per step.
FADE = 0.99
#: The jump of every arm's position target a hand-driven session's default tank pays for [m].
DRAG_REACH = 0.1
#: The multiple of the moving points' peak kinetic energy a default tank holds (the spring's lag).
PATH_MARGIN = 2.0
#: How many times along its span a path's speed is sampled for its peak.
PATH_SAMPLES = 400


@dataclass(frozen=True)
class TankSpec:
    """The ``[passivity] tank`` table.

    Attributes:
        initial: T(0) [J].
        cap: T_max [J], >= initial (the ``max`` key).
        given: whether the scenario set them (else :func:`default_tank`'s rule did).

    """

    initial: float
    cap: float
    given: bool = False

    def describe(self) -> str:
        """One phrase: "a tank of 3.2 J" (with its cap where it differs)."""
        cap = f" (max {self.cap:.3g} J)" if self.cap != self.initial else ""
        return f"a tank of {self.initial:.3g} J{cap}"


class TargetClock:
    """The moving targets' clock of a run: t where no tank runs, else at the tank's pace.

    Attributes:
        clock: its value at the start of the step under way [s]; start: that step's time [s];
        pace: its rate over that step (the tank's, when the step began).

    """

    def __init__(self, tank: Tank | None, dt: float) -> None:
        self.tank, self.dt = tank, dt
        self.clock = self.start = 0.0
        self.pace = 1.0 if tank is None else tank.pace

    def at(self, t: float) -> float:
        """The clock at time t [s] of the step under way (an RK4 stage's too)."""
        return self.clock + self.pace * (t - self.start)

    def tick(self, step: int) -> None:
        """Step ``step`` done: the clock moved at its pace; the next one's is what the tank holds now."""
        self.start = step * self.dt
        if self.tank is None:
            self.clock = self.start
        else:
            self.clock, self.pace = self.clock + self.pace * self.dt, self.tank.pace


def checked_spec(table: object, where: str = "passivity.tank") -> TankSpec | None:
    """The TankSpec of ``true``, ``false`` or ``{ initial = J, max = J }`` (None: the default rule).

    Raises:
        ParameterError: a key that is not ``initial`` or ``max``, a value not finite or negative,
            max below initial.

    """
    if table is True or table is None:
        return None
    if table is False:
        return TankSpec(0.0, 0.0, given=True)
    if not isinstance(table, dict):
        raise ParameterError(
            where, f"must be true, false or a table {{ initial = J, max = J }}, got {table!r}"
        )
    for key in table.keys() - {"initial", "max"}:
        raise ParameterError(f"{where}.{key}", "unknown key; valid: initial, max")
    values = {}
    for key in ("initial", "max"):
        value = table.get(key)
        if value is None:
            continue
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value < 0
        ):
            raise ParameterError(f"{where}.{key}", f"must be a finite energy >= 0 [J], got {value!r}")
        values[key] = float(value)
    if not values:
        raise ParameterError(where, "needs initial, max or both [J]")
    initial = values.get("initial", values.get("max", 0.0))
    cap = values.get("max", initial)
    if cap < initial:
        raise ParameterError(f"{where}.max", f"{cap:g} J is below initial = {initial:g} J")
    return TankSpec(initial, cap, given=True)


class Tank:
    """The tank's level along a run (see the module): accounted from H, the pace it allows.

    Args:
        spec: its initial level and cap [J].

    Attributes:
        level: T [J]; lowest: its lowest level so far [J], at step ``lowest_step`` (0: the
            start); pace: sigma in [0, 1].

    """

    def __init__(self, spec: TankSpec) -> None:
        self.spec = spec
        self.reset()

    def reset(self) -> None:
        """Full again at its initial level; no H seen yet."""
        self.level = self.lowest = self.spec.initial
        self._injection = 0.0  # what a step at full pace puts in, lately [J]
        self.pace = self._used = self._pace()  # the next step's, the one that ran
        self.steps = self.lowest_step = 0
        self._last = float("nan")

    def account(self, H: float) -> float:
        """The next step's H [J]: its rise paid from T, its fall back into T (up to the cap); returns T.

        And the pace (:meth:`_pace`): T over the reserve, where the reserve is the larger of its
        part of the cap and ``LEAD`` steps of what a step at full pace puts in, as the steps
        measure it (their rise over their pace; the largest of late, fading by ``FADE`` a step).
        The loops evaluate a state before its H is known: the valve acts two steps late, and a
        reserve of one step's rise would let the tank overdraw.
        """
        if self._last == self._last:  # not the first
            self.steps += 1
            rise = H - self._last
            self.level = min(self.spec.cap, self.level - rise)
            if self.level < self.lowest:
                self.lowest, self.lowest_step = self.level, self.steps
            per_pace = rise / self._used if rise > 0 and self._used > 0 else 0.0
            self._injection = max(per_pace, FADE * self._injection)
        self._last = H
        self._used, self.pace = self.pace, self._pace()
        return self.level

    @property
    def budget(self) -> float:
        """What a jump may take now [J]: the level above the reserve."""
        return max(0.0, self.level - RESERVE * self.spec.cap)

    def _pace(self) -> float:
        """Sigma = min(1, T / reserve), 0 where T <= 0 (the reserve: :meth:`account`)."""
        reserve = max(RESERVE * self.spec.cap, LEAD * self._injection)
        return float(min(1.0, max(0.0, self.level / reserve))) if reserve > 0 else 1.0


def default_tank(
    model: pin.Model, q0: np.ndarray, arms: Sequence[Any], by_hand: bool, extra: float = 0.0
) -> TankSpec:
    """The default rule (the module's text): the moving targets' kinetic energy and, by hand, 10 cm jumps.

    Args:
        model: the system's model.
        q0: its start configuration (nq,).
        arms: the resolved arms (their tasks' ``moving``, ``path``, ``rate``, ``jacobian``,
            ``weight``); each arm's paths are sampled over their spans for their peak speed.
        by_hand: a session whose targets are moved by hand (the step API, the live page).
        extra: what the term kinds' own work needs [J] (``Term.tank_need``: the posture hold's).

    """
    data = model.createData()
    pin.computeJointJacobians(model, data, q0)
    pin.framesForwardKinematics(model, data, q0)
    mass = pin.crba(model, data, q0)
    inverse = np.linalg.inv(np.triu(mass) + np.triu(mass, 1).T)
    level = extra
    for arm in arms:
        if by_hand:
            position = next((t for t in arm.tasks if t.target_key == "position"), None)
            if position is not None:
                level += 0.5 * float(np.max(position.weight)) * DRAG_REACH**2
        moving = [t for t in arm.tasks if t.moving]
        if not moving:
            continue
        spans = np.array([t.path.span for t in moving])
        times = np.linspace(spans[:, 0].min(), spans[:, 1].max(), PATH_SAMPLES)
        jacobian = np.vstack([t.jacobian(model, data) for t in moving])
        inertia = np.linalg.pinv(jacobian @ inverse @ jacobian.T, rcond=1e-9)  # Lambda of its rows
        rates = np.array([np.concatenate([t.rate(model, data, float(s)) for t in moving]) for s in times])
        level += PATH_MARGIN * 0.5 * float(np.max(np.einsum("ki,ij,kj->k", rates, inertia, rates)))
    return TankSpec(level, level)


def affordable(cost: Callable[[float], float], budget: float, iterations: int = 40) -> float:
    """The largest alpha in [0, 1] (bisection) with cost(alpha) <= budget [J]; cost(0) = 0, rising in alpha.

    ``cost(alpha)``: what going the part alpha of a jump (of a target, of a stiffness) puts into
    the springs at the present posture [J].
    """
    if cost(1.0) <= budget:
        return 1.0
    low, high = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if cost(mid) <= budget else (low, mid)
    return low
