"""What the joint limits and the clamps report (law/limits.py's kind): their section of ``info``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from virtualarm_pin.law.feedforward import velocity_limits
from virtualarm_pin.law.terms import Report

#: A sample counts as beyond a velocity limit where |v_j| passes it by more than this part.
BEYOND_VELOCITY = 0.01


def samples_beyond(
    values: np.ndarray, names: Sequence[str], bounds: Sequence[tuple[float, float] | None]
) -> dict[str, int]:
    """Per joint whose column of ``values`` (T, m) leaves its (lower, upper) (None: none): the samples."""
    out = {}
    for j, (name, bound) in enumerate(zip(names, bounds)):
        if bound is None:
            continue
        count = int(np.count_nonzero((values[:, j] < bound[0]) | (values[:, j] > bound[1])))
        if count:
            out[name] = count
    return out


class LimitsReport(Report):
    """The ``[limits]`` report (the ``joint_limits`` kind)."""

    kind: ClassVar[str] = "joint_limits"
    info_key: ClassVar[str] = "limits"

    @classmethod
    def meta(cls, system: Any) -> dict[str, Any]:
        """``velocity_limits`` where the brake holds them: one per joint [rad/s or m/s] (None: none)."""
        if not system.limits.velocity:
            return {}
        limits = velocity_limits(system.model)
        return {"velocity_limits": [float(x) if np.isfinite(x) else None for x in limits]}

    @classmethod
    def summarize(cls, result: Any) -> dict[str, Any]:
        """``beyond_velocity``: per joint past its velocity limit by more than 1 %, how many samples."""
        limits = result.meta.get("velocity_limits")
        if not limits:
            return {}
        scale = 1 + BEYOND_VELOCITY
        bounds = [None if x is None else (-scale * x, scale * x) for x in limits]
        return {"beyond_velocity": samples_beyond(result.v, result.joint_names, bounds)}

    @classmethod
    def summary_lines(cls, values: Any) -> list[str]:
        """The joints the brake did not hold within 1 % of their velocity limits, if any."""
        beyond = values.get("beyond_velocity")
        if not beyond:
            return []
        listing = ", ".join(f"{name} {count}" for name, count in beyond.items())
        return [f"  samples beyond a velocity limit by more than 1 %: {listing}"]

    @classmethod
    def sweep_columns(cls, values: Any) -> dict[str, Any]:
        """``beyond_velocity``: the samples past a velocity limit by more than 1 %, all joints together."""
        return {"beyond_velocity": sum(values.get("beyond_velocity", {}).values())}

    @classmethod
    def info(cls, system: Any, start_energy: float) -> dict[str, Any]:
        """What ``[limits]`` turns on: the barrier's joints and its wall, the clamps' limits."""
        out: dict[str, Any] = {}
        barrier = system.barrier
        if barrier is not None and barrier.q_index.size:
            out["barrier"] = {
                "joints": list(barrier.names),
                "margin": barrier.margin,
                "stiffness": barrier.stiffness,
                "braking": barrier.braking,
                "wall_J": barrier.wall(),
                "H0_J": start_energy,
            }
        if system.limits.velocity:
            out["velocity"] = [float(x) if np.isfinite(x) else None for x in velocity_limits(system.model)]
        if system.effort is not None:
            out["effort"] = system.effort.tolist()
        if system.limits.torque_rate is not None:
            out["torque_rate"] = system.limits.torque_rate
        return out

    @classmethod
    def info_lines(cls, section: dict[str, Any]) -> list[str]:
        """The barrier's joints, margin, stiffness and wall against H(0); the clamps' limits."""
        lines = []
        if "barrier" in section:
            barrier = section["barrier"]
            held = "no joint can" if barrier["H0_J"] < barrier["wall_J"] else "a joint could"
            lines.append(
                f"joint-limit barrier on {', '.join(barrier['joints']) or 'no joint'}: margin "
                f"{barrier['margin']:g}, stiffness {barrier['stiffness']:g}, braking "
                f"{barrier.get('braking', 0.0):g}; U at a limit "
                f"{barrier['wall_J']:.4g} J, H(0) {barrier['H0_J']:.4g} J: while H does not rise, {held} "
                "reach its limit"
            )
        if "velocity" in section:
            limits = ", ".join("none" if x is None else f"{x:g}" for x in section["velocity"])
            lines.append(f"velocity limits (held by the brake): {limits} rad/s (or m/s)")
        if "effort" in section:
            lines.append("effort clamp: " + ", ".join(f"{e:g}" for e in section["effort"]) + " N m (or N)")
        if "torque_rate" in section:
            lines.append(f"torque rate limit: {section['torque_rate']:g} N m/s")
        return lines
