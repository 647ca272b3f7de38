r"""The clearance the energy keeps, shared by the obstacles' and the self pairs' repulsion.

Both use one profile, :math:`U = \tfrac{\mathrm{gain}}{2} (d_0/d - 1)^2` within the influence
distance d0 (``[avoidance]``, :class:`AvoidanceConfig`), and since every term of H is
non-negative, U(d) <= H(0) for every pair while H does not rise: :func:`clearance_bound` is the
smallest distance that leaves. :func:`certify` chooses the gain that makes that bound the
clearance asked for (:func:`certifying_gain`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.limits import CONTINUATION, band_profile
from virtualarm_pin.law.terms import Build, Kinematics, Term

#: The clearance guaranteed where ``[avoidance]`` sets neither clearance nor gain, as a part of d0.
DEFAULT_CLEARANCE = 0.25


#: The gain [J] the bodies' repulsion at the start is measured with, where the gain is to be chosen.
PROVISIONAL_GAIN = 1.0


#: The smallest gain chosen [J] (where the start holds almost no energy, any gain guarantees it).
MIN_GAIN = 1e-3


@dataclass(frozen=True)
class AvoidanceConfig:
    """The ``[avoidance]`` table.

    Attributes:
        distance: d0, the influence distance [m]: no effect beyond it.
        gain: the repulsion's strength [J]: U = gain/2 (d0/d - 1)^2. None: chosen when the
            system is built, the smallest that guarantees ``clearance`` (:func:`certifying_gain`).
        clearance: the distance to every obstacle [m] the energy bound must guarantee (below d0).
            None: d0/4 where ``gain`` is not given either; else only what ``gain`` gives.
        self_collision: the robot's own bodies kept apart too, with the same d0 and gain
            (``[avoidance] self``, :mod:`~virtualarm_pin.law.self_collision`).

    """

    distance: float = 0.1
    gain: float | None = None
    clearance: float | None = None
    self_collision: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.self_collision, bool):
            raise ParameterError("avoidance.self", f"must be true or false, got {self.self_collision!r}")
        for key in ("distance", "gain", "clearance"):
            value = getattr(self, key)
            if value is not None and (not np.isfinite(value) or value <= 0):
                raise ParameterError(f"avoidance.{key}", f"must be positive and finite, got {value}")
        if self.clearance is not None and self.clearance >= self.distance:
            raise ParameterError(
                "avoidance.clearance",
                f"must be below the influence distance {self.distance:g} m (no repulsion beyond it), "
                f"got {self.clearance:g} m",
            )

    @property
    def wanted(self) -> float | None:
        """The clearance to guarantee [m]: ``clearance``, d0/4 where neither it nor the gain is given."""
        if self.clearance is None and self.gain is None:
            return DEFAULT_CLEARANCE * self.distance
        return self.clearance

    def profile(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """U [J], dU/dd [N] and d2U/dd2 [N/m] at distances d [m] (a gain must be set by then)."""
        d0 = self.distance
        if self.gain is None:
            raise ValueError("the avoidance's gain is chosen when the system is built")
        return band_profile(d, d0, self.gain / (d0 * d0))


def clearance_bound(config: AvoidanceConfig, energy: float) -> float:
    """The smallest clearance [m] an H(0) = ``energy`` [J] allows (continuous time): U(d) <= H(0).

    U = gain/2 (d0/d - 1)^2 <= H(0) gives d >= d0 / (1 + sqrt(2 H(0) / gain)); below d0/10, where
    U is its Taylor continuation, the root of that quadratic (negative: a penetration that deep).
    """
    d0, gain = config.distance, config.gain
    if gain is None:
        raise ValueError("the avoidance's gain is chosen when the system is built")
    bound = d0 / (1.0 + math.sqrt(max(2.0 * energy / gain, 0.0)))
    xc = CONTINUATION * d0
    if bound >= xc:
        return bound
    value, slope, curvature = (float(a) for a in config.profile(np.array(xc)))
    # U(x_c + h) = value + slope h + curvature h^2 / 2 = energy, the root with h < 0
    return xc + (-slope - math.sqrt(slope * slope - 2.0 * curvature * (value - energy))) / curvature


def tank_words(section: Mapping[str, Any]) -> str:
    """The words of an info section's energy tank (``tank_J`` [J]), "" where it has none."""
    tank = section.get("tank_J") or 0.0
    return f" with a tank of {tank:.4g} J (H may reach H(0) + T(0); the bound holds for that)" if tank else ""


def certify(avoidance: Any, config: AvoidanceConfig, build: Build, terms: Sequence[Sequence[Term]]) -> None:
    """Choose the gain that guarantees ``config.wanted`` (none given), or warn that the given one cannot.

    ``avoidance``: what holds the config the terms were built with (the obstacles' ``Avoidance``,
    whose config the self pairs share); its ``config`` gets the gain chosen.

    ``terms`` are the terms (per arm) whose energy scales with the gain (read from ``avoidance``);
    every other term of ``build`` counts as the rest of H(0), and the energy tank's T(0) with it
    (H may rise to H(0) + T(0) where targets move).

    Where neither gain nor clearance is given and the start is too close for d0/4, the clearance
    asked is halved until it can be guaranteed (to d0/1000; then the gain is PROVISIONAL_GAIN).

    Raises:
        ParameterError: a clearance asked for that the bodies' start already breaks.

    """
    kinematics = Kinematics(build.model, build.model.createData(), build.q0)
    mine = {id(t) for arm in terms for t in arm}
    rest = build.tank + float(  # the energy a run may reach besides the gain's: H(0)'s rest, T(0)
        sum(t.evaluate(kinematics, build.lam)[1] for arm in build.terms for t in arm if id(t) not in mine)
    )
    measured = avoidance.config.gain  # the gain the terms were built with
    assert measured is not None
    unit = float(sum(t.evaluate(kinematics, build.lam)[1] for arm in terms for t in arm)) / measured
    wanted = config.wanted
    assert wanted is not None
    needed = certifying_gain(config, wanted, rest, unit)
    while needed is None and config.clearance is None and wanted > 1e-3 * config.distance:
        wanted /= 2  # the default's clearance, from a start nearer than d0/4
        needed = certifying_gain(config, wanted, rest, unit)
    if needed is None and config.clearance is not None:
        raise ParameterError(
            "avoidance.clearance",
            f"{wanted:g} m cannot be guaranteed from this start: the robot's bodies start too close to "
            "the obstacles (or, with self = true, to each other); ask for a smaller clearance, or set "
            "the gain",
        )
    if config.gain is None:
        gain, clearance = (PROVISIONAL_GAIN, None) if needed is None else (max(needed, MIN_GAIN), wanted)
        avoidance.config = dataclasses.replace(config, gain=gain, clearance=clearance)
        if config.clearance is None:  # the default's: sim/gain.py fits it to the step (not one asked for)
            avoidance.chosen = (gain, clearance)
    elif needed is not None and config.gain < needed:
        warnings.warn(
            f"avoidance.gain = {config.gain:g} J cannot guarantee the clearance {wanted:g} m from "
            f"this start (H(0) + T(0) = {rest + unit * config.gain:.4g} J): a gain of {needed:.4g} J would",
            stacklevel=3,
        )


def certifying_gain(config: AvoidanceConfig, clearance: float, rest: float, unit: float) -> float | None:
    """The smallest gain [J] whose energy bound keeps every body ``clearance`` [m] clear, or None.

    H(0) = ``rest`` (every other term's energy at the start [J]) + gain ``unit`` (the repulsion's
    energy at the start per unit gain [-]), and a pair's U = gain phi(d) never exceeds H(0) while H
    does not rise: phi(clearance) gain >= rest + unit gain is the condition. None where no gain
    meets it (the bodies start as close as that already).
    """
    phi = float(dataclasses.replace(config, gain=1.0).profile(np.array(clearance))[0])  # U per unit gain
    return rest / (phi - unit) if phi > unit else None
