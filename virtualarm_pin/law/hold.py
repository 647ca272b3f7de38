r"""What an arm's subsystem holds while the posture stays put: its damping, and B^+ and M for its feedforward.

A damping ratio's B^i(theta) (:mod:`.damping`) needs the mass matrix and an eigenproblem, the
feedforward of a moving target (:mod:`.feedforward`) B's inverse and the mass matrix: functions of
the posture that change little from one millisecond to the next. A subsystem computes them at a
posture theta_h and keeps them while every joint stays within :data:`HOLD` of it (``max_j |theta_j
- theta_h,j| <= HOLD``, on the joint manifold), then computes them anew at the posture it reached:
on the Panda's hand following scripts/compare.py's 10 cm circle, at one evaluation in nine;
reaching (0.4, 0.3, 0.5) from that script's start posture, at 78 of the 3,000 steps of 3 s; at
rest, never. What it holds:

- B^i, symmetric positive semi-definite wherever it was computed: the damping still only
  dissipates (:math:`\dot H = -\dot\theta^\top B\dot\theta \le 0` with a B constant between
  recomputations), so H certifies the run as with a B recomputed every step;
- for the feedforward, B's pseudo-inverse :math:`B^+` (on the arm's branch), M and the inverse
  of the reference acceleration's metric (B^+ or M^-1, as the damping's kind says). The inverses
  of the tasks' rows, :math:`J^\top(JJ^\top + \mu^2)^{-1}` for the rates and
  :math:`A^{-1}J^\top(JA^{-1}J^\top + \mu^2)^{-1}` for the acceleration (k x k, k <= 6 per task), are
  computed at every evaluation from the Jacobian there, with the rates, accelerations, the
  drift and the Coriolis terms of the reference motion: held too, a Jacobian 0.01 rad old
  tracked a 20 cm path at 0.20 mm RMS where a fresh one does at 0.05 mm.

A new target (``set_target``, the step API's reset) or a new run drops what was held. The
compiled loop holds the same at the same evaluations (``native/loop.hpp``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

#: [rad, or m for a prismatic joint]: how far a joint may move before the held matrices are recomputed.
HOLD = 0.01


@dataclass(frozen=True)
class Held:
    """An arm's posture-dependent matrices, computed at posture ``q`` (nq,).

    Attributes:
        q: where they were computed.
        damping: B^i (nv, nv) [N m s/rad].
        inverse: B^+ (nv, nv), on the arm's branch (None without a moving target).
        mass: M (nv, nv) [kg m^2] (None without a moving target).
        metric: the inverse of the reference acceleration's metric (nv, nv): B^+ or M^-1, as its
            damping's kind says (``Damping.reference_metric``; None without a moving target).

    """

    q: np.ndarray
    damping: np.ndarray
    inverse: np.ndarray | None = None
    mass: np.ndarray | None = None
    metric: np.ndarray | None = None

    def holds_at(self, model: pin.Model, q: np.ndarray) -> bool:
        """Whether every joint of posture ``q`` is within :data:`HOLD` of where they were computed."""
        return float(np.max(np.abs(pin.difference(model, self.q, q)), initial=0.0)) <= HOLD
