"""What the two clearance kinds (obstacles, self pairs) report of a run: one helper for both.

A clearance kind records a per-sample smallest distance (``clearance``, ``self_clearance``) [m];
its report gives the run's smallest and when, the clearance the run's energy guarantees (U <= H(t)
<= max H, :func:`~virtualarm_pin.law.clearance.clearance_bound`), its sweep column and line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from virtualarm_pin.law.clearance import AvoidanceConfig, clearance_bound
from virtualarm_pin.law.terms import Report


def capped_info(avoidance: Any) -> dict[str, Any]:
    """Where the chosen gain was capped to a step (sim/gain.py): ``capped`` for ``info``, else {}."""
    if avoidance.capped is None:
        return {}
    dt, gain, clearance = avoidance.capped
    chosen_gain, chosen_clearance = avoidance.chosen
    return {
        "capped": {
            "dt": dt,
            "gain": gain,
            "clearance": clearance,
            "chosen_gain": chosen_gain,
            "chosen_clearance": chosen_clearance,
        }
    }


def capped_lines(section: Mapping[str, Any]) -> list[str]:
    """``info``'s line of a gain capped to the step, if it was."""
    capped = section.get("capped")
    if not capped:
        return []
    asked = capped["chosen_clearance"]
    return [
        f"  the gain chosen for {asked if asked is not None else 'no'} m ({capped['chosen_gain']:.4g} J) is "
        f"stiffer than dt = {capped['dt']:g} s allows at the start: {capped['gain']:.4g} J, which "
        f"guarantees {guaranteed(capped['clearance'])}"
    ]


def guaranteed(clearance: float) -> str:
    """A clearance bound in words: "0.012 m", or no clearance where the bound is a penetration."""
    if clearance > 0:
        return f"a clearance of {clearance:.3g} m"
    return f"no clearance (the bound allows a penetration of {-clearance:.3g} m)"


def run_guarantee(result: Any) -> tuple[float, bool, bool] | None:
    """The clearance [m] a run's energy guarantees, whether H rose, whether certified; None: no gain.

    U <= H(t) <= max H: the bound of the run as it went.
    """
    config = AvoidanceConfig(**result.meta.get("avoidance", {}))
    if config.gain is None or result.meta.get("certified") is None:
        return None
    highest = float(np.max(result.H))
    return clearance_bound(config, highest), highest > float(result.H[0]), bool(result.meta["certified"])


def guarantee_line(bound: float, rose: bool, certified: bool) -> str:
    """The summary's line of what the energy guarantees: the bound [m], whether H rose, whether certified."""
    if not certified:
        why = "H is no certificate of this run (see below)"
    elif rose:
        why = "H rose above H(0) in this run (discrete steps); the bound is that of its largest H"
    else:
        why = "H never rose above H(0)"
    if bound > 0:
        return f"  clearance guaranteed by the energy: >= {bound * 1000:.2f} mm ({why})"
    return (
        f"  clearance guaranteed by the energy: none (its H allows {-bound * 1000:.2f} mm of "
        "penetration; [avoidance] clearance chooses a gain that guarantees one)"
    )


class ClearanceReport(Report):
    """The summary and sweep of a clearance field (its names below: ``field``, ``guarantee``, ...)."""

    #: the recorded field, the summary's key of its guarantee, the sweep's column
    field: ClassVar[str]
    guarantee: ClassVar[str]
    column: ClassVar[str]
    #: what it is the clearance of, in the summary ("to the obstacles") and the sweep's line
    between: ClassVar[str]
    between_runs: ClassVar[str]

    @classmethod
    def summarize(cls, result: Any) -> dict[str, Any]:
        """Its field's smallest recorded value [m] and its time [s], and the run's guarantee."""
        if cls.field not in result.arrays:
            return {}
        values = result.arrays[cls.field]
        k = int(np.argmin(values))
        out: dict[str, Any] = {cls.field: (float(values[k]), float(result.t[k]))}
        guarantee = run_guarantee(result)
        return out | ({cls.guarantee: guarantee} if guarantee else {})

    @classmethod
    def summary_lines(cls, values: Mapping[str, Any]) -> list[str]:
        """The smallest clearance and when, and what the energy guarantees."""
        if cls.field not in values:
            return []
        smallest, when = values[cls.field]
        lines = [f"  clearance {cls.between}: smallest {smallest * 1000:.2f} mm (t = {when:.3f} s)"]
        if cls.guarantee in values:
            lines.append(guarantee_line(*values[cls.guarantee]))
        return lines

    @classmethod
    def sweep_columns(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """Its column: the run's smallest clearance [m] (NaN where the kind is off)."""
        return {cls.column: values[cls.field][0] if cls.field in values else math.nan}

    @classmethod
    def sweep_lines(cls, rows: list[dict[str, Any]]) -> list[str]:
        """The smallest clearance over the runs."""
        values = [r[cls.column] for r in rows if not math.isnan(r.get(cls.column, math.nan))]
        if not values:
            return []
        return [f"smallest clearance {cls.between_runs} over the runs {min(values) * 1000:.1f} mm"]
