"""A run's summary: the certificate, how close each arm came, what each kind reports of it.

``Result.summary()`` makes one; ``virtualarm simulate`` prints its ``lines()``; a sweep keeps its
values as the columns of its rows (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from virtualarm_pin.law.subsystem import REPORTS


@dataclass(frozen=True)
class Summary:
    """The numbers a run is judged by.

    Attributes:
        final_error: distance of each arm to its target at the end, over its axes [m].
        final_rotation_error: each arm's orientation error at the end [rad] (NaN: position only).
        tracking: for each arm whose target moves, (RMS, max) of its position error over the
            samples while it moves [m]. With a moving target H is no certificate.
        H_start, H_end: the energy function at t = 0 and at the end [J].
        H_max_rise: largest single-step rise of H over every step of the run (recorded or not),
            relative to |H(0)| [-].
        H_cumulative_rise: the sum of all rises of H over every step, relative to |H(0)| [-].
        certified: False where the potential is maximised, a target moves or a torque clamp
            acted (the proof covers none of them); None where the result file does not say.
        not_certified_because: why not, as the run found it.
        tracking_rotation: for each arm whose target orientation moves, (RMS, max) of its
            rotation error R_err while it moves [rad].
        wall_s: wall time of the run [s] (0 when unknown).
        backend: "native" (the compiled loop) or "python" ("" when unknown).
        backend_reason: why the Python loop ran ("" for the compiled one).
        plant: what simulated the robot ("pinocchio" or "mujoco").
        clamped: per joint where a torque clamp acted, (effort steps, rate steps).
        clamp_rate_work: the energy the rate clamp fed into the loop [J] (NaN: no rate limit).
        nodes_open: the run's TCP nodes joined without keys (``--insecure``).
        node_faults: the nodes' commands the plant refused (the first named), and how many.
        node_refusals: the nodes' hellos the plant refused (a key of another arm), and how many.
        certified_from: where H certifies the run from a time on (its approaches arrived): that
            time [s] and the largest single-step rise of H since, relative to |H| then [-].
        beyond_limits: per joint that went beyond a position limit, how many samples did.
        kinds: each kind's values (:meth:`~virtualarm_pin.law.terms.Report.summarize`), by name.
        H_constant_end: with the potential "none" (Q1 = epsilon, a constant), its part of H at the
            end, n lambda Q1 [J]: it pushes nothing, and is what stays in H of a run at rest (NaN
            with another potential, whose n lambda Q is the redundancy's energy).
        tank: where an energy tank ran (docs/stability.md), (its initial level, its lowest) [J]
            and how far the moving targets' clock ended behind t [s]; None: no tank.
        out_of_reach: per arm whose target lies beyond its chain's reach, how far [m]
            (:mod:`~virtualarm_pin.law.reach`).
        approaching: per arm whose approach had not arrived at the end: its arrival [s] and how far
            its point still was from the goal [m] (its final error is then to the moving reference).
        status: how the run ended ("ok", "diverged", "stopped", "interrupted"); t_end: its last
            recorded sample [s].

    """

    arm_names: tuple[str, ...]
    final_error: tuple[float, ...]
    H_start: float
    H_end: float
    H_max_rise: float
    certified: bool | None
    wall_s: float
    backend: str = ""
    backend_reason: str = ""
    plant: str = "pinocchio"
    final_rotation_error: tuple[float, ...] = ()
    H_cumulative_rise: float = float("nan")
    tracking: dict[str, tuple[float, float]] = field(default_factory=dict)
    clamped: dict[str, tuple[int, int]] = field(default_factory=dict)
    beyond_limits: dict[str, int] = field(default_factory=dict)
    kinds: dict[str, Any] = field(default_factory=dict)
    not_certified_because: tuple[str, ...] = ()
    clamp_rate_work: float = float("nan")
    nodes_open: bool = False
    node_faults: tuple[tuple[str, ...], int] = ((), 0)
    node_refusals: tuple[tuple[str, ...], int] = ((), 0)
    certified_from: tuple[float, float] | None = None
    tracking_rotation: dict[str, tuple[float, float]] = field(default_factory=dict)
    H_constant_end: float = float("nan")
    tank: tuple[float, float, float] | None = None
    out_of_reach: dict[str, float] = field(default_factory=dict)
    approaching: dict[str, tuple[float, float]] = field(default_factory=dict)
    status: str = "ok"
    t_end: float = 0.0

    def _certificate_lines(self) -> list[str]:
        """Why H is no certificate of the run, with the reasons as the run found them."""
        if self.certified is None:
            return ["  (whether H certifies this run is unknown: its result file does not say)"]
        if self.certified:
            if self.tank is None:
                return []
            initial, lowest, lag = self.tank
            slowed = f"; the moving targets' clock ended {lag:.3g} s behind" if lag > 1e-9 else ""
            return [
                f"  certified, with a tank of {initial:.4g} J: H + T never rose and T stayed >= 0 "
                f"(its lowest {lowest:.4g} J), so H <= H(0) + {initial:.4g} J{slowed}"
            ]
        reasons = "; ".join(self.not_certified_because) or "the reason is not recorded"
        if self.certified_from is not None:
            when, rise = self.certified_from
            return [
                f"  (H certifies the run from t = {when:.4g} s on, once the approach arrived "
                f"({reasons}): its largest single-step rise since then {rise:.3g} x H then)"
            ]
        measure = (
            ": the tracking errors above are the measure"
            if self.tracking or self.tracking_rotation
            else ": H is monitored, the energy argument does not cover it"
        )
        return [f"  (H is no certificate of this run: {reasons}{measure})"]

    def _arm_lines(self) -> list[str]:
        """Each arm's final error (and why it stays, where its target is out of reach), its tracking."""
        rotation = self.final_rotation_error or (float("nan"),) * len(self.arm_names)
        ended = f"  (the run {self.status} at t = {self.t_end:.4g} s: what follows is its last sample's)"
        out = [ended] if self.status != "ok" else []
        out += [
            f"  {name:<24s} final error {err * 1000:10.3f} mm"
            + (f", {angle:.4f} rad" if angle == angle else "")
            + (
                f" (its target out of reach by {self.out_of_reach[name]:.3g} m)"
                if name in self.out_of_reach
                else ""
            )
            + (
                f" to its moving reference: its approach arrives at t = {self.approaching[name][0]:.4g} s, "
                f"the goal still {self.approaching[name][1] * 1000:.1f} mm away"
                if name in self.approaching
                else ""
            )
            for name, err, angle in zip(self.arm_names, self.final_error, rotation)
        ]
        for name, (rms, worst) in self.tracking.items():
            out.append(
                f"  {name:<24s} tracking a moving target: RMS {rms * 1000:.3f} mm, max {worst * 1000:.3f} mm"
            )
        for name, (rms, worst) in self.tracking_rotation.items():
            out.append(f"  {name:<24s} tracking a moving orientation: RMS {rms:.4f} rad, max {worst:.4f} rad")
        return out

    def _node_lines(self) -> list[str]:
        """What the plant refused of its nodes: commands that were no law's, hellos of another arm's key."""
        out = []
        (faults, faulted), (refusals, refused) = self.node_faults, self.node_refusals
        if faulted:
            out.append(
                f"  node faults: {faulted} command(s) refused (dropped that step), the first: {faults[0]}"
            )
        if refused:
            out.append(f"  nodes refused: {refused} hello(s), the first: {refusals[0]}")
        return out

    def lines(self) -> list[str]:
        """Human-readable lines of the summary."""
        out = self._arm_lines()
        out.append(
            f"  H: start {self.H_start:.6g} J, end {self.H_end:.6g} J, "
            f"largest single-step rise {self.H_max_rise:.3g} x H(0), "
            f"all rises together {self.H_cumulative_rise:.3g} x H(0)"
        )
        if self.H_constant_end == self.H_constant_end:  # Q1 (not NaN)
            out.append(
                f"  of H at the end, {self.H_constant_end:.6g} J is n lambda Q1 (eq. (11) with the constant "
                f"Q1 = epsilon: it pushes nothing), {self.H_end - self.H_constant_end:.3g} J the rest"
            )
        for kind in REPORTS:
            out += kind.summary_lines(self.kinds)
        if self.tank is not None and not self.certified:
            out.append(f"  energy tank: {self.tank[0]:.4g} J at the start, its lowest {self.tank[1]:.4g} J")
        if self.beyond_limits:
            listing = ", ".join(f"{name} {count}" for name, count in self.beyond_limits.items())
            out.append(f"  samples beyond a joint limit: {listing}")
        if self.clamped:
            listing = ", ".join(f"{name} {e}/{r}" for name, (e, r) in self.clamped.items())
            out.append(f"  torque clamp acted (steps, effort/rate): {listing}")
            if self.clamp_rate_work == self.clamp_rate_work:
                out.append(
                    f"  the rate clamp fed {self.clamp_rate_work:.4g} J into the loop "
                    f"(H(0) {self.H_start:.4g} J)"
                )
        out += self._node_lines()
        out += self._certificate_lines()
        if self.nodes_open:
            out.append("  (the nodes' TCP endpoint was open, --insecure: anyone who reached it could join)")
        loop = f" ({self.backend} loop)" if self.backend else ""
        if self.backend == "python" and self.backend_reason:
            loop = f" (python loop: {self.backend_reason})"
        plant = f" on the {self.plant} plant" if self.plant != "pinocchio" else ""
        out.append(f"  wall time {self.wall_s:.2f} s{loop}{plant}")
        return out
