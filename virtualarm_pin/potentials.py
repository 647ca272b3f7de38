r"""Potentials Q(theta) on joint space: the subtask that uses the redundancy.

The paper's three (method page, "Potentials used in the paper"), each with its gradient:

.. math::
    Q_1 = \varepsilon_1, \qquad
    Q_2 = \tfrac12 \lVert \theta(0) \ominus \theta \rVert^2 + \varepsilon_2, \qquad
    Q_3 = \sqrt{\det(J J^\top)} + \varepsilon_3

``Q2`` uses ``pin.difference`` so that continuous joints take the short way round.
``Q3`` is the manipulability of the actual arm, J its point Jacobian over the controlled axes;
the paper maximises it (``maximize=True``: the sign of the gradient term in eq. (9) flips).

Every potential reads the kinematics already in a subsystem's own ``data``
(``computeJointJacobians`` and ``updateFramePlacements`` done), so each subsystem evaluates it
alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class Potential:
    """Q1: a constant, no subtask (Takegaki-Arimoto). Base class of the others.

    Attributes:
        epsilon: the constant added to Q (keeps Q > 0) [-].
        maximize: flip the sign of the gradient term of eq. (9) (maximise Q instead).

    """

    epsilon: float = 1.0
    maximize: bool = False
    kind: str = field(default="none", init=False)

    def evaluate(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> tuple[float, np.ndarray]:
        """Return Q(q) and dQ/dtheta (nv,) from the kinematics in ``data``."""
        return self.epsilon, np.zeros(model.nv)

    @property
    def sign(self) -> float:
        """+1 for a minimised potential, -1 for a maximised one (eq. (9))."""
        return -1.0 if self.maximize else 1.0


@dataclass(frozen=True)
class JointDisplacement(Potential):
    """Q2 = 1/2 |theta(0) - theta|^2 + epsilon: stay near the start posture.

    Attributes:
        q_start: theta(0) as a Pinocchio configuration (nq,).

    """

    q_start: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kind: str = field(default="joint_displacement", init=False)

    def evaluate(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> tuple[float, np.ndarray]:
        """Q2 and its gradient -(theta(0) - theta), on the joint manifold."""
        displacement = pin.difference(model, q, self.q_start)
        return 0.5 * float(displacement @ displacement) + self.epsilon, -displacement


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (3,), broadcasting; far cheaper than np.cross."""
    return a[..., _NEXT] * b[..., _AFTER] - a[..., _AFTER] * b[..., _NEXT]


def gram_det(jacobian: np.ndarray) -> float:
    """det(J J^T) of a task Jacobian (l, m), in closed form for l <= 3."""
    gram = jacobian @ jacobian.T
    if gram.shape == (1, 1):
        return float(gram[0, 0])
    if gram.shape == (2, 2):
        return float(gram[0, 0] * gram[1, 1] - gram[0, 1] * gram[1, 0])
    if gram.shape == (3, 3):
        (a, b, c), (d, e, f), (g, h, i) = gram.tolist()
        return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return float(np.linalg.det(gram))


def manipulability(jacobian: np.ndarray) -> float:
    """sqrt(det(J J^T)) of a task Jacobian (l, m); 0 where it is rank deficient."""
    det = gram_det(jacobian)
    return float(np.sqrt(det)) if det > 0.0 else 0.0


@dataclass(frozen=True)
class Manipulability(Potential):
    r"""Q3 = sqrt(det(J J^T)) + epsilon of the actual arm's point (frame ``frame_id``, axes).

    The gradient is analytic: for a serial chain the point Hessian is
    :math:`\partial J_k / \partial \theta_j = \omega_{\min(j,k)} \times v_{\max(j,k)}` with
    :math:`\omega`, :math:`v` the angular and linear columns of the frame's world-aligned 6-D
    Jacobian, and :math:`\partial w / \partial \theta_j = w\,\mathrm{tr}((JJ^\top)^{-1}
    J\, \partial J^\top/\partial\theta_j)`.
    """

    maximize: bool = True
    frame_id: int = 0
    axes: tuple[int, ...] = (0, 1, 2)
    kind: str = field(default="manipulability", init=False)

    def evaluate(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> tuple[float, np.ndarray]:
        """Q3 and its gradient."""
        full = pin.getFrameJacobian(model, data, self.frame_id, LWA)
        jacobian = full[list(self.axes)]
        gram = jacobian @ jacobian.T
        det = gram_det(jacobian)
        if det <= 1e-24:
            return self.epsilon + (np.sqrt(det) if det > 0 else 0.0), np.zeros(model.nv)
        w = np.sqrt(det)
        m = model.nv
        j, k = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
        # hessian[j, k] = d(column k of the point Jacobian)/d theta_j, world axes (3,)
        hessian = cross(
            full[3:, np.minimum(j, k)].transpose(1, 2, 0), full[:3, np.maximum(j, k)].transpose(1, 2, 0)
        )
        weights = np.linalg.solve(gram, jacobian)  # (JJ^T)^-1 J, (l, m)
        gradient = w * np.einsum("ak,jka->j", weights, hessian[:, :, list(self.axes)])
        return w + self.epsilon, gradient


def make_potential(
    kind: str,
    *,
    epsilon: float = 1.0,
    maximize: bool | None = None,
    q_start: np.ndarray | None = None,
    frame_id: int = 0,
    axes: tuple[int, ...] = (0, 1, 2),
) -> Potential:
    """Build a potential by its scenario name: "none", "joint_displacement", "manipulability"."""
    if kind == "none":
        return Potential(epsilon=epsilon, maximize=bool(maximize))
    if kind == "joint_displacement":
        if q_start is None:
            raise ValueError("joint_displacement needs q_start")
        return JointDisplacement(epsilon=epsilon, maximize=bool(maximize), q_start=q_start)
    if kind == "manipulability":
        return Manipulability(
            epsilon=epsilon,
            maximize=True if maximize is None else maximize,
            frame_id=frame_id,
            axes=axes,
        )
    raise ValueError(f"unknown potential kind {kind!r}")
