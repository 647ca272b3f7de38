"""How a run is simulated (the ``[sim]`` table): defaults and validation in one place.

:class:`SimConfig` is what :func:`virtualarm_pin.sim.simulation.simulate` runs with and what
``Scenario.sim`` returns; every value is checked when it is made, with errors that name the key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from virtualarm_pin.exceptions import ParameterError

#: The integrators' names (sim/integrators.py's INTEGRATORS has one function for each).
INTEGRATORS = ("semi_implicit_euler", "rk4")
#: "auto": the compiled loop where it can run (virtualarm_pin.native), else Python; or force one of them.
BACKENDS = ("auto", "native", "python")
#: Largest run, and largest record, a configuration accepts (a typo in duration is not a week).
MAX_STEPS = 1e10
MAX_SAMPLES = 5e7
#: What simulates the robot: Pinocchio's ABA (ours), or MuJoCo (virtualarm_pin.plants.mujoco).
PLANTS = ("pinocchio", "mujoco")


@dataclass(frozen=True)
class SimConfig:
    """The ``[sim]`` table.

    Attributes:
        duration: simulated time [s] (default 20).
        dt: the fixed step [s] (default 1 ms).
        integrator: one of :data:`INTEGRATORS` (:mod:`virtualarm_pin.sim.integrators`).
        record_every: keep every k-th step (the last state is always kept).
        backend: "auto", "native" or "python".
        plant: "pinocchio" (ABA, default) or "mujoco".
        contacts: MuJoCo's collisions on (plant "mujoco" only).

    Raises:
        ParameterError: a value out of range, named ``sim.<key>``.

    """

    duration: float = 20.0
    dt: float = 1e-3
    integrator: str = "semi_implicit_euler"
    record_every: int = 1
    backend: str = "auto"
    plant: str = "pinocchio"
    contacts: bool = False

    def __post_init__(self) -> None:
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ParameterError("sim.dt", f"must be positive and finite [s], got {self.dt}")
        if not np.isfinite(self.duration) or self.duration <= 0:
            raise ParameterError("sim.duration", f"must be positive and finite [s], got {self.duration}")
        if self.dt > self.duration:
            raise ParameterError("sim.dt", f"dt = {self.dt} s is longer than the duration {self.duration} s")
        if self.duration / self.dt > MAX_STEPS:
            raise ParameterError(
                "sim.duration",
                f"{self.duration:g} s at dt = {self.dt:g} s is {self.duration / self.dt:.3g} steps, "
                f"more than {MAX_STEPS:.0e}",
            )
        if self.integrator not in INTEGRATORS:
            raise ParameterError(
                "sim.integrator", f"unknown integrator {self.integrator!r}; valid: {', '.join(INTEGRATORS)}"
            )
        if int(self.record_every) != self.record_every or self.record_every < 1:
            raise ParameterError("sim.record_every", f"must be a whole number >= 1, got {self.record_every}")
        if self.plant not in PLANTS:
            raise ParameterError("sim.plant", f"unknown plant {self.plant!r}; valid: {', '.join(PLANTS)}")
        if self.contacts and self.plant != "mujoco":
            raise ParameterError(
                "sim.contacts", 'contacts are simulated by MuJoCo only: set plant = "mujoco"'
            )
        if self.samples > MAX_SAMPLES:
            raise ParameterError(
                "sim.record_every",
                f"the run would record {self.samples:.3g} samples (more than {MAX_SAMPLES:.0e}): "
                "raise record_every",
            )
        if self.backend not in BACKENDS:
            raise ParameterError(
                "sim.backend", f"unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}"
            )

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> SimConfig:
        """From a ``[sim]`` table (keys already type-checked by the scenario schema)."""
        return cls(**{k: table[k] for k in (f.name for f in dataclasses.fields(cls)) if k in table})

    def replace(self, **changes: Any) -> SimConfig:
        """A copy with ``changes`` (None values ignored), checked again."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    @property
    def steps(self) -> int:
        """Number of steps of the run."""
        return max(1, round(self.duration / self.dt))

    @property
    def samples(self) -> int:
        """Number of recorded samples (the start, every k-th step, and the last)."""
        steps, k = self.steps, self.record_every
        return steps // k + (1 if steps % k else 0) + 1
