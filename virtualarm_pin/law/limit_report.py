"""What the joint limits and the clamps report (law/limits.py's kind): their section of ``info``."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from virtualarm_pin.law.terms import Report


class LimitsReport(Report):
    """The ``[limits]`` report (the ``joint_limits`` kind)."""

    kind: ClassVar[str] = "joint_limits"
    info_key: ClassVar[str] = "limits"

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
        if barrier is not None and barrier.speed is not None:
            out["velocity"] = [float(x) if np.isfinite(x) else None for x in barrier.speed]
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
            lines.append(f"velocity limits (a drag past them): {limits} rad/s (or m/s)")
        if "effort" in section:
            lines.append("effort clamp: " + ", ".join(f"{e:g}" for e in section["effort"]) + " N m (or N)")
        if "torque_rate" in section:
            lines.append(f"torque rate limit: {section['torque_rate']:g} N m/s")
        return lines
