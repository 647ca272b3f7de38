r"""Joint damping from a damping ratio: ``damping = { ratio = 1.0 }`` on an arm.

OSC users write kd = 2 sqrt(kp). Here the arm's joint damping B^i becomes a matrix of the
posture: with :math:`K_i = \sum_t J_t^\top W_t J_t` the stiffness of its tasks and M(theta) the
mass matrix, the generalized eigenproblem :math:`K_i \phi = \omega^2 M \phi` gives the modes of
its springs (M-orthonormal :math:`\Phi`), and

.. math::
    B^i(\theta) = M \Phi \,\mathrm{diag}(2 \zeta \max(\omega_k, f\, \omega_{\max}))\, \Phi^\top M

damps every mode at the ratio :math:`\zeta` (the linearised loop of that arm alone has it exactly),
the modes the springs leave free (the null space, :math:`\omega = 0`) at the floor f of the
largest frequency. B^i is symmetric positive definite, so the damping only dissipates:
:math:`\dot H = -\dot\theta^\top B \dot\theta \le 0` holds as with a constant B, and H still
certifies the run. It is recomputed at every evaluation of the law (every step, and every stage
of RK4): a function of the state alone, as the rest of the law. The compiled loop does not have
it yet (refused by name; the Python loop runs).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from virtualarm_pin.exceptions import ParameterError

#: The keys of a damping table, with their defaults.
KEYS = {"ratio": 1.0, "floor": 0.1}


@dataclass(frozen=True)
class DampingRatio:
    """``damping = { ratio, floor }``: the ratio zeta [-] and the null space's floor f [-]."""

    ratio: float = 1.0
    floor: float = 0.1

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str) -> DampingRatio:
        """From an arm's damping table, checked.

        Raises:
            ParameterError: an unknown key, a ratio not positive, a floor outside (0, 1].

        """
        unknown = sorted(set(table) - set(KEYS))
        if unknown:
            raise ParameterError(where, f"unknown key {unknown[0]!r}; valid: {', '.join(KEYS)}")
        values = {key: table.get(key, default) for key, default in KEYS.items()}
        for key, value in values.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
                raise ParameterError(f"{where}.{key}", f"must be a number, got {value!r}")
        if values["ratio"] <= 0:
            raise ParameterError(f"{where}.ratio", f"must be positive, got {values['ratio']}")
        if not 0 < values["floor"] <= 1:
            raise ParameterError(
                f"{where}.floor",
                f"must be in (0, 1] (a part of the largest frequency), got {values['floor']}",
            )
        return cls(float(values["ratio"]), float(values["floor"]))

    def matrix(self, mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
        """B (nv, nv) [N m s/rad] for the mass matrix M and the arm's stiffness K (both (nv, nv))."""
        lower = np.linalg.cholesky(mass)
        half = np.linalg.solve(lower, stiffness)
        values, vectors = np.linalg.eigh(np.linalg.solve(lower, half.T).T)  # L^-1 K L^-T
        omega = np.sqrt(np.maximum(values, 0.0))
        omega = np.maximum(omega, self.floor * max(float(omega.max()), 0.0))
        modes = lower @ vectors  # M Phi, Phi = L^-T U
        return modes @ np.diag(2.0 * self.ratio * omega) @ modes.T
