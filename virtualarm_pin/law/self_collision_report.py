"""What the self pairs report (law/self_collision.py's kind): summary, sweep, meta and ``info``."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.law.clearance import clearance_bound, tank_words
from virtualarm_pin.law.clearance_report import ClearanceReport, capped_info, capped_lines
from virtualarm_pin.law.self_collision import SelfRepulsion


class SelfCollisionReport(ClearanceReport):
    """The self pairs' report (the ``self_collision`` kind)."""

    kind: ClassVar[str] = "self_collision"
    info_key: ClassVar[str] = "self_collision"
    field: ClassVar[str] = "self_clearance"
    guarantee: ClassVar[str] = "self_guarantee"
    column: ClassVar[str] = "self_clearance_min"
    between: ClassVar[str] = "between the robot's bodies"
    between_runs: ClassVar[str] = "between the robot's bodies"

    @classmethod
    def meta(cls, system: Any) -> dict[str, Any]:
        """The avoidance's settings, where only the self pairs have them (the obstacles write them else)."""
        pairs_of = system.self_collision
        if pairs_of is None or system.avoidance is not None:
            return {}
        config = pairs_of.config
        return {"avoidance": {"distance": config.distance, "gain": config.gain, "self_collision": True}}

    @classmethod
    def info(cls, system: Any, start_energy: float) -> dict[str, Any]:
        """The pairs' source and count, the nearest at the start, who watches how many, the bound."""
        pairs_of = system.self_collision
        if pairs_of is None:
            return {}
        data = system.model.createData()
        pin.forwardKinematics(system.model, data, system.q0)
        start = pairs_of.start_distances(data)
        order = np.argsort(start)[:5]
        watched = {
            arm.name: len(t.pairs)
            for arm in system.resolved
            for t in arm.terms
            if isinstance(t, SelfRepulsion)
        }
        return {
            "source": pairs_of.source,
            "pairs": len(pairs_of.pairs),
            "dropped": list(pairs_of.dropped),
            "always": list(pairs_of.always),
            "distance": pairs_of.config.distance,
            "gain": pairs_of.config.gain,
            "nearest": [{"pair": pairs_of.name(int(k)), "start_clearance": float(start[k])} for k in order],
            "watched": watched,
            "H0_J": start_energy,
            "tank_J": system.tank_spec().initial,  # H may rise to H(0) + T(0)
            "clearance_bound": clearance_bound(pairs_of.config, start_energy + system.tank_spec().initial),
            **(
                capped_info(pairs_of.avoidance) if system.avoidance is None else {}
            ),  # else the obstacles say it
        }

    @classmethod
    def info_lines(cls, section: dict[str, Any]) -> list[str]:
        """The pairs, the nearest at the start, the bound."""
        if not section:
            return []
        lines = [
            f"self-collision avoidance: {section['pairs']} pairs from {section['source']}, "
            f"d0 = {section['distance']:g} m, gain {section['gain']:.4g} J"
        ]
        if section["dropped"]:
            lines.append(f"  left out, touching at the start: {', '.join(section['dropped'])}")
        if section.get("always"):
            lines.append(
                f"  left out, within d0 of each other over the range ({len(section['always'])}, sampled): "
                + ", ".join(section["always"])
            )
        lines.append("  nearest pairs at the start [m]:")
        lines += [f"    {p['pair']:<48s} {p['start_clearance']:9.4f}" for p in section["nearest"]]
        lines.append("  watched: " + ", ".join(f"{arm} {n}" for arm, n in section["watched"].items()))
        lines.append(
            f"  H(0) {section['H0_J']:.4g} J{tank_words(section)}: while H does not rise, "
            f"no self pair comes closer than "
            f"{section['clearance_bound']:.4g} m"
        )
        return lines + capped_lines(section)
