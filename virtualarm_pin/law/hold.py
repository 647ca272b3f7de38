r"""What an arm's subsystem holds while the posture stays put: its damping and its feedforward's inverses.

A damping ratio's B^i(theta) (:mod:`.damping`) needs the mass matrix and an eigenproblem, the
feedforward of a moving target (:mod:`.feedforward`) two damped inverses: functions of the
posture (and of the tasks' Jacobians there) that change little from one millisecond to the
next. A subsystem computes them at a posture theta_h and keeps them while every joint stays within
:data:`HOLD` of it (``max_j |theta_j - theta_h,j| <= HOLD``, on the joint manifold), then computes
them anew at the posture it reached: on the Panda's hand following scripts/compare.py's 10 cm
circle, at one evaluation in nine; reaching (0.4, 0.3, 0.5) from that script's start posture, at
78 of the 3,000 steps of 3 s; at rest, never. What it holds:

- B^i, symmetric positive semi-definite wherever it was computed: the damping still only
  dissipates (:math:`\dot H = -\dot\theta^\top B\dot\theta \le 0` with a B constant between
  recomputations), so H certifies the run as with a B recomputed every step;
- the feedforward's inverses as matrices: :math:`P_B = B^{-1}J^\top(JB^{-1}J^\top + \mu_B^2)^{-1}`
  and :math:`J^\top(JB^{-1}J^\top + \mu_B^2)^{-1}` (theta_dot* and B theta_dot* from the target's
  rate r), and :math:`J^\top(JM^{-1}J^\top + \mu_M^2)^{-1}` (M theta_ddot* from the rows a of the
  reference acceleration). The rates, accelerations, the drift and the Coriolis terms of the
  reference motion are computed at every evaluation.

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
        velocity: P_B (nv, k): theta_dot* = P_B r (None without a moving target).
        push: J^T (J B^-1 J^T + mu^2)^-1 (nv, k): B theta_dot* = push r.
        inertia: M P_B (nv, k): M theta_ddot* = inertia a (theta_ddot* = P_B a, the same inverse).

    """

    q: np.ndarray
    damping: np.ndarray
    velocity: np.ndarray | None = None
    push: np.ndarray | None = None
    inertia: np.ndarray | None = None

    def holds_at(self, model: pin.Model, q: np.ndarray) -> bool:
        """Whether every joint of posture ``q`` is within :data:`HOLD` of where they were computed."""
        return float(np.max(np.abs(pin.difference(model, self.q, q)), initial=0.0)) <= HOLD
