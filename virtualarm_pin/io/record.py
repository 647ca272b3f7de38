"""The record of a run: one definition of its arrays, shared by both loops and the result file.

:data:`FIELDS` lists every array a closed loop writes, sample by sample, with its shape per
sample (``nq`` configuration size, ``m`` chain joints, ``n`` arms): the state, then the fields
each kind of term declares (:data:`~virtualarm_pin.law.subsystem.TERM_KINDS`), put together here.
The Python loop writes them through :meth:`Recorder.write`; the compiled loop
(:mod:`virtualarm_pin.native`) writes the same arrays by name into the same buffers and refuses a
record whose fields differ from its own list, which it puts together from its kinds the same way. During
the run ``q`` holds Pinocchio configurations (nq); :meth:`Recorder.finish` turns them into one
angle or displacement per joint (continuous joints unwrapped along time), as result files have
them (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from virtualarm_pin.checks import available_memory
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.subsystem import TERM_KINDS
from virtualarm_pin.law.terms import Field
from virtualarm_pin.model.robot import Robot

#: The state and the arms' points: the first arrays of every record.
STATE: tuple[Field, ...] = (
    Field("t", (), "time [s]"),
    Field("q", ("nq",), "joint positions [rad or m] (configurations during the run)"),
    Field("v", ("m",), "joint velocities [rad/s or m/s]"),
    Field("tau", ("m",), "applied joint torques [N m or N]"),
    Field("X", ("n", 3), "world positions of the virtual end-effectors [m]"),
)
#: The energy function and what the law is made of, after the tasks' fields.
ENERGY: tuple[Field, ...] = (
    Field("H", (), "energy function, eq. (11) [J]"),
    Field("V", (), "kinetic energy, eq. (12) [J]"),
    Field("E", (), "task-spring energy, eq. (13) [J]"),
    Field("lam", (), "the multiplier lambda"),
    Field("Q", (), "the potential Q(theta)"),
    Field("U", (), "energy of the guard terms [J] (0: none)", contract=False),
    Field("manipulability", (), "sqrt(det(J J^T)) of the actual arm over its axes"),
    Field("E_arms", ("n",), "each arm's term of E [J]", contract=False),
    Field("alive", ("n",), "which arms contributed to tau", contract=False, dtype=bool),
    Field(
        "tank", (), "the energy tank's level T [J] (docs/stability.md; only where a tank ran)", contract=False
    ),
    Field(
        "clock",
        (),
        "the moving targets' clock [s] (behind t where the tank slowed them; with a tank)",
        contract=False,
    ),
)
#: The arrays a result keeps only where an energy tank ran (law/tank.py).
TANK_FIELDS = ("tank", "clock")
#: Every recorded array: the state, the tasks' fields, the energies, the other kinds' fields
#: (each once: kinds may share a field, as the relative task the point task's X_target).
FIELDS: tuple[Field, ...] = (
    *STATE,
    *dict.fromkeys(f for kind in TERM_KINDS if kind.channel == "task" for f in kind.fields),
    *ENERGY,
    *dict.fromkeys(f for kind in TERM_KINDS if kind.channel != "task" for f in kind.fields),
)
#: Arrays the interface contract names, in file order; and the others a result may hold.
CONTRACT = tuple(f.name for f in FIELDS if f.contract)
#: The part of the machine's free memory a run's record may take.
MEMORY_SHARE = 0.5
OPTIONAL = tuple(f.name for f in FIELDS if not f.contract)


class Recorder:
    """Preallocated arrays of :data:`FIELDS` for ``samples`` samples.

    Args:
        samples: how many samples the run keeps.
        nq, m, n: configuration size, chain joints, arms.

    """

    def __init__(self, samples: int, *, nq: int, m: int, n: int) -> None:
        sizes: dict[str | int, int] = {"nq": nq, "m": m, "n": n}
        shapes = {
            f.name: (samples, *(sizes[d] if isinstance(d, str) else d for d in f.shape)) for f in FIELDS
        }
        dtypes = {f.name: np.dtype(f.dtype) for f in FIELDS}
        size = sum(int(np.prod(shapes[k])) * dtypes[k].itemsize for k in shapes)
        room = MEMORY_SHARE * available_memory()
        if size > room:
            raise ParameterError(
                "sim.record_every",
                f"the record would take {size / 1e9:.3g} GB ({samples} samples), more than half the "
                f"memory this machine has free ({room / MEMORY_SHARE / 1e9:.3g} GB): raise record_every",
            )
        self.arrays: dict[str, np.ndarray] = {k: np.empty(shapes[k], dtype=dtypes[k]) for k in shapes}
        self.arrays["alive"][:] = True
        self.count = 0

    def write(self, k: int, **values: object) -> None:
        """Sample ``k``: one value per field (the Python loop)."""
        for name, array in self.arrays.items():
            array[k] = values[name]
        self.count = k + 1

    def write_output(
        self,
        k: int,
        *,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        out: Any,
        lam: float,
        kinetic: float,
        alive: Any,
        tank: float = float("nan"),
        clock: float = float("nan"),
    ) -> None:
        """Sample ``k`` from the law's output at (q, v) (a ControlOutput), with H of eq. (11) and T [J]."""
        self.write(
            k,
            t=t,
            q=q,
            v=v,
            tau=out.tau,
            X=out.X,
            H=out.energy(kinetic, lam),  # (11) + U
            V=kinetic,  # (12)
            E=out.E,  # (13)
            lam=lam,
            Q=out.Q,
            U=out.U,
            manipulability=out.manipulability,
            E_arms=out.E_arms,
            alive=alive,
            tank=tank,
            clock=clock,
            **out.records,  # the kinds' fields
        )

    def finish(self, count: int, robot: Robot) -> dict[str, np.ndarray]:
        """The first ``count`` samples, ``q`` as one value per joint (continuous joints unwrapped).

        The arrays are handed over, not copied, where the run filled them (the recorder is done).
        """
        arrays = {name: a if count == len(a) else a[:count].copy() for name, a in self.arrays.items()}
        continuous = robot.continuous
        if continuous.any():  # (cos, sin) pairs to angles, unwrapped along time
            angles = robot.to_angles(arrays["q"])
            angles[:, continuous] = np.unwrap(angles[:, continuous], axis=0)
            arrays["q"] = angles
        return arrays


@dataclass
class EnergyWatch:
    """H (eq. (11)) at every step of a run, recorded or not: what the certificate is made of.

    Attributes:
        start: H(0) [J]; max_rise: its largest single-step rise [J]; cumulative: the sum of its
            rises (positive increments) [J], which a slow steady injection cannot hide in.
        worst_step: the step that rose most (0: none rose); worst_q: the configuration at its
            end (None where the loop did not give it), where the stiffest term is looked for.
        tank: the energy tank the run started with (a TankSpec, :mod:`~virtualarm_pin.law.tank`;
            None: none ran); tank_lowest: its lowest level [J], at step ``tank_lowest_step``.

    """

    start: float = float("nan")
    max_rise: float = 0.0
    cumulative: float = 0.0
    last: float = float("nan")
    steps: int = 0
    worst_step: int = 0
    worst_q: np.ndarray | None = None
    tank: Any = None
    tank_lowest: float = float("nan")
    tank_lowest_step: int = 0

    def add(self, H: float, q: np.ndarray | None = None) -> None:
        """The next step's H [J], at configuration q."""
        if self.last != self.last:  # the first
            self.start = self.last = H
            return
        self.steps += 1
        rise = H - self.last
        if rise > self.max_rise:
            self.max_rise, self.worst_step = rise, self.steps
            self.worst_q = None if q is None else np.array(q, dtype=float)
        self.cumulative += max(rise, 0.0)
        self.last = H

    def meta(self) -> dict[str, float]:
        """For the result's meta: the rises relative to |H(0)| (H(0) where it is 0: 1)."""
        scale = abs(self.start) if self.start else 1.0
        out = {"H_step_max_rise": self.max_rise / scale, "H_cumulative_rise": self.cumulative / scale}
        if self.tank is not None:
            out |= {"tank_initial_J": self.tank.initial, "tank_max_J": self.tank.cap}
            out |= {"tank_lowest_J": self.tank_lowest}
        return out

    def tank_level(self, tank: Any) -> None:
        """The energy tank's level at this step (a :class:`~virtualarm_pin.law.tank.Tank`; None: none).

        The tank the watch reports is what it held at the watch's first step: a run's T(0), or a
        live recording's level at its start (its bound is H then plus that).
        """
        if tank is None:
            return
        if self.tank is None:
            self.tank = type(tank.spec)(tank.level, tank.spec.cap, tank.spec.given)
            self.tank_lowest = tank.level
        elif tank.level < self.tank_lowest:
            self.tank_lowest, self.tank_lowest_step = tank.level, self.steps
