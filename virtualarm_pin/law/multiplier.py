r"""The multiplier lambda common to all subsystems, eqs. (17)-(19).

.. math::
    \lambda = g(s) = \frac{g_{max}}{1 + e^{-s}} \quad (17), (18) \qquad
    \dot s = -\frac{\alpha \lVert \delta \rVert}{Q(\theta)\, g'(s)} \quad (19)

with :math:`g'(s) = \lambda (1 - \lambda / g_{max}) = g_{max} e^{-|s|} / (1 + e^{-|s|})^2` (the
second form: the first cancels to 0 once lambda rounds to g_max, s >~ 37) and
:math:`\delta = \sum_i \delta^i`.
In the paper's five-joint runs :math:`\alpha = 10^{-7} g'(s)`, which cancels g'(s):
``alpha_times_gprime=True`` reads ``alpha`` that way. s only decreases, so lambda falls from
g(s0) toward 0 while the arms are away from their targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from virtualarm_pin.exceptions import ParameterError


@dataclass(frozen=True)
class Multiplier:
    """Parameters of the lambda dynamics.

    Attributes:
        gmax: upper bound of lambda [-] (lambda has the units of 1/Q times torque).
        s0: initial value of s [-].
        alpha: the gain alpha of eq. (19) [1/s], or its factor when ``alpha_times_gprime``.
        alpha_times_gprime: alpha is ``alpha * g'(s)`` (the paper's 5-joint runs).

    """

    gmax: float = 50.0
    s0: float = 0.1
    alpha: float = 1.0e-7
    alpha_times_gprime: bool = True

    def checked(self) -> Multiplier:
        """Itself, if g_max and alpha are positive and finite and s0 finite; else ParameterError."""
        for key in ("gmax", "alpha"):
            value = getattr(self, key)
            if not np.isfinite(value) or value <= 0:
                raise ParameterError(f"multiplier.{key}", f"must be positive and finite, got {value}")
        if not np.isfinite(self.s0):
            raise ParameterError("multiplier.s0", f"must be finite, got {self.s0}")
        return self

    def value(self, s: float) -> float:
        """Lambda = g(s), eq. (18) (written so that no exponential overflows)."""
        if s >= 0:
            return self.gmax / (1.0 + np.exp(-s))
        e = np.exp(s)
        return self.gmax * e / (1.0 + e)

    def slope(self, s: float) -> float:
        """g'(s) = gmax e^-|s| / (1 + e^-|s|)^2: lambda (1 - lambda / gmax) without its cancellation."""
        e = np.exp(-abs(s))
        return self.gmax * e / (1.0 + e) ** 2

    def rate(self, s: float, delta_norm: float, q_value: float) -> float:
        """ds/dt of eq. (19) [1/s] from |delta| [N m] and Q(theta) > 0.

        Where g'(s) has underflowed (lambda is 0 to machine precision) s stops moving, so
        that the run never divides by zero.
        """
        if self.alpha_times_gprime:
            return -self.alpha * delta_norm / q_value
        slope = self.slope(s)
        if slope <= 1e-300:
            return 0.0
        return -self.alpha * delta_norm / (q_value * slope)
