"""The record of a run: one definition of its arrays, shared by both loops and the result file.

:data:`FIELDS` lists every array a closed loop writes, sample by sample, with its shape per
sample (``nq`` configuration size, ``m`` chain joints, ``n`` arms). The Python loop writes them
through :meth:`Recorder.write`; the compiled loop (``_native.cpp``) writes the same arrays by
name into the same buffers and refuses a record whose fields differ from its own list. During
the run ``q`` holds Pinocchio configurations (nq); :meth:`Recorder.finish` turns them into one
angle or displacement per joint (continuous joints unwrapped along time), as result files have
them (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from virtualarm_pin.model.robot import Robot


@dataclass(frozen=True)
class Field:
    """One recorded array.

    Attributes:
        name: its key in the result file.
        shape: per-sample shape, in ``nq``, ``m``, ``n`` and numbers.
        meaning: what it holds, with its unit.
        contract: whether the interface contract (§2) names it.

    """

    name: str
    shape: tuple[str | int, ...]
    meaning: str
    contract: bool = True
    dtype: type = float


FIELDS: tuple[Field, ...] = (
    Field("t", (), "time [s]"),
    Field("q", ("nq",), "joint positions [rad or m] (configurations during the run)"),
    Field("v", ("m",), "joint velocities [rad/s or m/s]"),
    Field("tau", ("m",), "applied joint torques [N m or N]"),
    Field("X", ("n", 3), "world positions of the virtual end-effectors [m]"),
    Field("X_target", ("n", 3), "their targets [m]"),
    Field("R_err", ("n",), "orientation error of each arm |log3(R R*^T)| [rad] (NaN: position only)"),
    Field("R_target", ("n", 4), "target orientations, quaternions x y z w (NaN: position only)"),
    Field("H", (), "energy function, eq. (11) [J]"),
    Field("V", (), "kinetic energy, eq. (12) [J]"),
    Field("E", (), "task-spring energy, eq. (13) [J]"),
    Field("lam", (), "the multiplier lambda"),
    Field("Q", (), "the potential Q(theta)"),
    Field("U", (), "energy of the barriers: joint limits and obstacles [J] (0: none)", contract=False),
    Field("manipulability", (), "sqrt(det(J J^T)) of the actual arm over its axes"),
    Field("E_arms", ("n",), "each arm's term of E [J]", contract=False),
    Field("alive", ("n",), "which arms contributed to tau", contract=False, dtype=bool),
    Field("clearance", (), "the robot's smallest distance to an obstacle [m] (inf: none)", contract=False),
)
#: Arrays the interface contract names, in file order; and the others a result may hold.
CONTRACT = tuple(f.name for f in FIELDS if f.contract)
OPTIONAL = tuple(f.name for f in FIELDS if not f.contract)


class Recorder:
    """Preallocated arrays of :data:`FIELDS` for ``samples`` samples.

    Args:
        samples: how many samples the run keeps.
        nq, m, n: configuration size, chain joints, arms.

    """

    def __init__(self, samples: int, *, nq: int, m: int, n: int) -> None:
        sizes: dict[str | int, int] = {"nq": nq, "m": m, "n": n}
        self.arrays: dict[str, np.ndarray] = {}
        for f in FIELDS:
            shape = [samples, *(sizes[d] if isinstance(d, str) else d for d in f.shape)]
            self.arrays[f.name] = np.empty(shape, dtype=f.dtype)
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
    ) -> None:
        """Sample ``k`` from the law's output at (q, v) (a ControlOutput), with H of eq. (11)."""
        self.write(
            k,
            t=t,
            q=q,
            v=v,
            tau=out.tau,
            X=out.X,
            X_target=out.X_target,
            R_err=out.R_err,
            R_target=out.R_target,
            H=out.energy(kinetic, lam),  # (11) + U
            V=kinetic,  # (12)
            E=out.E,  # (13)
            lam=lam,
            Q=out.Q,
            U=out.U,
            manipulability=out.manipulability,
            E_arms=out.E_arms,
            alive=alive,
            clearance=out.clearance,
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

    """

    start: float = float("nan")
    max_rise: float = 0.0
    cumulative: float = 0.0
    last: float = float("nan")

    def add(self, H: float) -> None:
        """The next step's H [J]."""
        if self.last != self.last:  # the first
            self.start = self.last = H
            return
        rise = H - self.last
        self.max_rise = max(self.max_rise, rise)
        self.cumulative += max(rise, 0.0)
        self.last = H

    def meta(self) -> dict[str, float]:
        """For the result's meta: the rises relative to |H(0)| (H(0) where it is 0: 1)."""
        scale = abs(self.start) if self.start else 1.0
        return {"H_step_max_rise": self.max_rise / scale, "H_cumulative_rise": self.cumulative / scale}
