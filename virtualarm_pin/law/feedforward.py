r"""The feedforward of a moving target: the reference motion an arm's damping and inertia follow.

Where an arm's target moves (and its ``feedforward`` is on), its subsystem damps the velocity
about a reference motion instead of about rest, and feeds that motion's inertia forward:

.. math::
    \tau^i \mathrel{+}= B^i \dot\theta^*_i + M\ddot\theta^*_i + C(\theta, \dot\theta^*_i)\,\dot\theta^*_i

with J_i the stacked rows of its tasks, r_i their targets' rates (de/dt = r - J theta_dot):

- **velocity**, the least-norm joint rates on the arm's branch,
  :math:`\dot\theta^* = J^\top(JJ^\top + \mu^2)^{-1} r` (issue 35: B's inverse, used before,
  moves the light wrist joints most; on the Panda's and the xarm7's 10 cm circle with the limits
  on it cost 2.8x and 5.0x the joints' travel of the least-norm rates, tracked at 0.33 and 0.84 mm
  RMS; the least-norm reference, 1.1x and 1.1x, at 0.31 and 0.18 mm), and :math:`B\dot\theta^*`
  pushes the self-motion along with the task; where it would ask a joint for more than its
  velocity limit (the model's, where it has one), solved again with that joint weighted by how far
  over it is (:func:`spread_solve`: the motion moves to the joints with room), and what is still
  over scaled down as a whole (by c <= 1);
- **acceleration**,
  :math:`\ddot\theta^* = A^{-1}J^\top(JA^{-1}J^\top + \mu_A^2)^{-1}(c^2 \dot r - \dot J\dot\theta^*)`
  (the target's acceleration as OSC feeds a*, less the drift of the reference motion), in the
  metric A its damping's kind names (``Damping.reference_metric``): a constant (diagonal) B
  takes its own, A = B, a reference consistent with its velocity (in M's, with diagonal damping a
  20 cm, 1 s path tracked at 0.92 mm RMS where B's does at 0.025 mm); a damping ratio takes
  A = M, the dynamically consistent inverse, so that :math:`M\ddot\theta^*` lies in the range of
  :math:`J^\top` (its B floors the self-motion, which B^-1 would amplify: in B's metric one of 20
  planned poses ended 3.5 mm short, its elbow drifted; the path tracks alike in both). The torque
  of both terms with the Coriolis one is the inverse dynamics of the reference motion at the
  actual posture, rnea(theta, theta_dot*, theta_ddot*) - g(theta).

The inverses are damped more as the posture nears a singularity: with :math:`\lambda_{\min},
\lambda_{\max}` the extreme eigenvalues of the Gram matrix :math:`G = S J A^{-1} J^\top S` (A = I
for the velocity) of the rows weighted by their springs (S = diag(sqrt W), so that rows in metres
and in radians count as the springs feel them: unweighted, an orientation held along a 20 cm path
switched the extra damping on where nothing is singular and tracked at 9.3 mm RMS instead of 0.19,
with a held Jacobian) and :math:`\kappa^2 = \lambda_{\min}/\lambda_{\max}`, :math:`\mu^2 =
\lambda_{\max}\,(\nu_0^2 + \nu^2 \max(0, 1 - \kappa^2/\kappa_0^2))` (``FLOOR``, ``GROWTH``,
``ONSET`` below): no unit to choose, a bounded gain at a singular stretch. (A determinant in place
of the eigenvalues, tried, damped too late: the out-of-reach circle's peak torque rose from 1.26
to 1.72 times that without the feedforward.) Where the target stops, theta_dot* = theta_ddot* = 0
and the law is the paper's again. A run with a moving target is not certified (H is no certificate
while the target moves), as before. B's inverse and M are held while the posture stays within 0.01
rad of where they were computed (:mod:`.hold`); the Jacobian, the small inverses, the rates, the
drift and the Coriolis terms are computed at every evaluation. Each arm feeds forward the inertia
of its own reference motion: two arms whose moving targets pull on the same joints both feed it
(turn ``feedforward`` off on one of them).

B may be singular: a damping ratio leaves a relation's free modes undamped, and a point that
cannot move (a joint on the base's axis) has no spring mode at all. :math:`B^{-1}` (the
acceleration's metric A = B) is then its pseudo-inverse (:func:`psd_solve`), and the push
:math:`B\dot\theta^*` is zero along what B does not damp.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

#: nu_0: the inverses' damping relative to the largest eigenvalue, away from singularities.
FLOOR = 1e-3
#: nu: how much more damping at a singularity.
GROWTH = 0.1
#: kappa_0: the inverse condition number of G below which the damping grows.
ONSET = 0.1


def damped_solve(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(G + mu^2 I)^-1 rhs, mu^2 growing as G's smallest eigenvalue falls (the module's text); 0 if G = 0."""
    values = np.linalg.eigvalsh(gram)
    if not values[-1] > 0:  # J = 0 (a point on the base's axis): no motion to invert
        return np.zeros(rhs.shape)
    top = float(values[-1])
    kappa2 = max(float(values[0]), 0.0) / top
    mu2 = top * (FLOOR**2 + GROWTH**2 * max(0.0, 1.0 - kappa2 / ONSET**2))
    return np.linalg.solve(gram + mu2 * np.eye(len(gram)), rhs)


#: Eigenvalues of a damping below this part of its largest count as zero (:func:`psd_solve`).
PSD_CUTOFF = 1e-12


def psd_solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """A^+ rhs for a symmetric positive semi-definite A (its pseudo-inverse; A^-1 rhs where A is regular).

    Eigenvalues below ``PSD_CUTOFF`` of the largest count as zero; A = 0 gives zero.
    """
    values, vectors = np.linalg.eigh(matrix)
    top = float(values[-1]) if values.size else 0.0
    keep = values > PSD_CUTOFF * top if top > 0 else np.zeros(values.shape, dtype=bool)
    basis = vectors[:, keep]
    return basis @ ((basis.T @ rhs) / values[keep][:, None])


def branch_inverse(weight: np.ndarray, branch: tuple[int, ...] | None = None) -> np.ndarray:
    """A^+ (nv, nv) of the weight A, PSD; on the velocity indices ``branch`` alone, zero elsewhere.

    (An arm's damping on a tree lands on its branch only, :mod:`~virtualarm_pin.law.damping`.)
    """
    if branch is None:
        return psd_solve(weight, np.eye(len(weight)))
    inverse = np.zeros(weight.shape)
    inverse[np.ix_(branch, branch)] = psd_solve(weight[np.ix_(branch, branch)], np.eye(len(branch)))
    return inverse


def weighted_solve(
    jacobian: np.ndarray, inverse: np.ndarray, rhs: np.ndarray, stiffness: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(A^+ J^T u, J^T u) with u = S (S J A^+ J^T S + mu^2)^-1 S rhs, for ``inverse`` = A^+ (nv, nv).

    S = diag(sqrt(stiffness)): the rows weighted by their springs' stiffness W (one per row, [N/m]
    or [N m/rad]; None: all 1), so that mu's onset (:func:`damped_solve`) measures the
    conditioning the springs feel, not that of rows mixing metres and radians. Where mu = 0 the
    weighting cancels: u = (J A^+ J^T)^-1 rhs. ``rhs``: a vector (k,) or a matrix (k, c).
    """
    spread = inverse @ jacobian.T  # A^+ J^T (nv, k)
    root = np.ones(len(jacobian)) if stiffness is None else np.sqrt(stiffness)
    rows = root if rhs.ndim == 1 else root[:, None]  # S on rhs's rows
    gram = root[:, None] * (jacobian @ spread) * root[None, :]
    u = rows * damped_solve(gram, rows * rhs)
    return spread @ u, jacobian.T @ u


def weighted_inverse(
    jacobian: np.ndarray,
    weight: np.ndarray,
    rhs: np.ndarray,
    branch: tuple[int, ...] | None = None,
    stiffness: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`weighted_solve` for the weight A (nv, nv) itself (its inverse on ``branch``)."""
    return weighted_solve(jacobian, branch_inverse(weight, branch), rhs, stiffness)


#: Passes of the reference velocity's solve that weight the joints away from their velocity limits.
SPREAD_PASSES = 3


def spread_solve(
    jacobian: np.ndarray, inverse: np.ndarray, rhs: np.ndarray, stiffness: np.ndarray, limit: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`weighted_solve` (velocity, J^T u) with the joints weighted away from their limits; the weights.

    Where the solve asks joint j for more than its velocity limit, its metric is weighted by
    d_j = |theta_dot*_j| / limit_j (D A D, d_j >= 1, products over :data:`SPREAD_PASSES` passes)
    and the rows solved again, so the motion moves to the joints with room (a weighted
    least-norm, as Chan and Dubey weight joints near their limits): J theta_dot* still equals
    the rate where the redundancy allows. Returns the weights d (None: no joint was over, the
    plain solve).
    """
    velocity, push = weighted_solve(jacobian, inverse, rhs, stiffness)
    weights = None
    for _ in range(SPREAD_PASSES):
        over = np.abs(velocity) / limit
        if not over.max(initial=0.0) > 1.0:
            break
        weights = np.maximum(over, 1.0) * (1.0 if weights is None else weights)
        velocity, push = weighted_solve(jacobian, inverse / np.outer(weights, weights), rhs, stiffness)
    return velocity, push, weights


def velocity_scale(velocity: np.ndarray, limit: np.ndarray) -> float:
    """The largest c <= 1 with |c theta_dot*_j| <= limit_j on every joint (limit inf: none)."""
    over = np.abs(velocity) > limit
    return float(np.min(limit[over] / np.abs(velocity[over]))) if np.any(over) else 1.0


def velocity_limits(model: pin.Model) -> np.ndarray:
    """The model's joint velocity limits (nv,) [rad/s or m/s]; inf where it has none (zero or not finite)."""
    limit = np.array(model.velocityLimit, dtype=float)
    return np.where(np.isfinite(limit) & (limit > 0), limit, np.inf)
