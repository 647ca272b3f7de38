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
(``computeJointJacobians`` done), so each subsystem evaluates it alone. A new potential is one
class here, registered in :data:`POTENTIALS`, and one class in ``_native.cpp`` (or it is refused
there by name).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.terms import Kinematics, Term, TermOutput
from virtualarm_pin.model.frames import frame_jacobian

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class PotentialContext:
    """What a potential may be built from: the start posture and the arms at the tips.

    Attributes:
        q_start: theta(0) as a Pinocchio configuration (nq,).
        points: per tip with an arm on it, that arm's frame and controlled world axes (a chain:
            the actual arm's; no arm at any tip: the actual arm's).

    """

    q_start: np.ndarray
    points: tuple[tuple[int, tuple[int, ...]], ...]


@dataclass(frozen=True)
class Potential:
    """Q1: a constant, no subtask (Takegaki-Arimoto). Base class of the others.

    Attributes:
        epsilon: the constant added to Q (keeps Q > 0) [-].
        maximize: flip the sign of the gradient term of eq. (9) (maximise Q instead).

    """

    kind: ClassVar[str] = "none"
    #: whether ``maximize`` defaults to True for this kind (the paper maximises Q3)
    maximized_by_default: ClassVar[bool] = False

    epsilon: float = 1.0
    maximize: bool = False

    @classmethod
    def create(cls, context: PotentialContext, *, epsilon: float, maximize: bool) -> Potential:
        """A potential of this kind for a system (``context``)."""
        return cls(epsilon=epsilon, maximize=maximize)

    def evaluate(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> tuple[float, np.ndarray]:
        """Return Q(q) and dQ/dtheta (nv,) from the kinematics in ``data``."""
        return self.epsilon, np.zeros(model.nv)

    def curvature(self, model: pin.Model, q: np.ndarray) -> np.ndarray | None:
        """The Hessian of Q (nv, nv) at q where it is known, else None (the step check's use)."""
        return np.zeros((model.nv, model.nv))

    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``PotentialSpec`` it fills besides kind, epsilon and sign.

        ``point`` is given as (frame id, axes) and becomes the compiled point spec.
        """
        return {}

    @property
    def sign(self) -> float:
        """+1 for a minimised potential, -1 for a maximised one (eq. (9))."""
        return -1.0 if self.maximize else 1.0


@dataclass(frozen=True)
class JointDisplacement(Potential):
    """Q2 = 1/2 |theta(0) - theta|^2 + epsilon [rad^2]: stay near the start posture.

    Attributes:
        q_start: theta(0) as a Pinocchio configuration (nq,).

    """

    kind: ClassVar[str] = "joint_displacement"
    q_start: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def create(cls, context: PotentialContext, *, epsilon: float, maximize: bool) -> Potential:
        """Q2 about the system's start posture."""
        return cls(epsilon=epsilon, maximize=maximize, q_start=context.q_start)

    def evaluate(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> tuple[float, np.ndarray]:
        """Q2 and its gradient -(theta(0) - theta), on the joint manifold."""
        displacement = pin.difference(model, q, self.q_start)
        return 0.5 * float(displacement @ displacement) + self.epsilon, -displacement

    def curvature(self, model: pin.Model, q: np.ndarray) -> np.ndarray | None:
        """The identity (exact on a chain of 1-dof joints)."""
        return np.eye(model.nv)

    def compiled(self) -> dict[str, Any]:
        """theta(0)."""
        return {"q_start": self.q_start}


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (3,), broadcasting; far cheaper than np.cross."""
    return a[..., _NEXT] * b[..., _AFTER] - a[..., _AFTER] * b[..., _NEXT]


def manipulability(jacobian: np.ndarray) -> float:
    """sqrt(det(J J^T)) of a task Jacobian (l, m), l <= m: the product of its singular values.

    From the singular values, not the Gram determinant: near a singular posture det(J J^T) is
    the difference of two numbers of the size of |J|^4 and loses every digit. Zero where l > m
    (J J^T is then singular).
    """
    l, m = jacobian.shape  # noqa: E741
    return 0.0 if l > m else float(np.prod(np.linalg.svd(jacobian, compute_uv=False)))


def manipulability_weights(jacobian: np.ndarray) -> tuple[float, np.ndarray]:
    r"""W = sqrt(det(J J^T)) and :math:`w (J J^\top)^{-1} J` (l, m), both from the SVD of J.

    With :math:`J = U \Sigma V_1^\top`: :math:`w (J J^\top)^{-1} J = U\, \mathrm{diag}(c)\, V_1^\top`,
    :math:`c_a = \prod_{b \ne a} \sigma_b`, which stays exact where a singular value vanishes.
    """
    l, m = jacobian.shape  # noqa: E741
    if l > m:
        return 0.0, np.zeros((l, m))
    u, sigma, vt = np.linalg.svd(jacobian, full_matrices=False)
    cofactors = np.array([np.prod(np.delete(sigma, a)) for a in range(l)])
    return float(np.prod(sigma)), (u * cofactors) @ vt


@dataclass(frozen=True)
class Manipulability(Potential):
    r"""Q3 = the sum over ``points`` of sqrt(det(J J^T)), + epsilon: the actual arm's, or each tip's.

    The gradient is analytic: for a serial chain the point Hessian is
    :math:`\partial J_k / \partial \theta_j = \omega_{\min(j,k)} \times v_{\max(j,k)}` with
    :math:`\omega`, :math:`v` the angular and linear columns of the frame's world-aligned 6-D
    Jacobian, and :math:`\partial w / \partial \theta_j = \mathrm{tr}(w (JJ^\top)^{-1}
    J\, \partial J^\top/\partial\theta_j)` (:func:`manipulability_weights`). On a tree the
    formula holds for each tip's point: its Jacobian's columns are zero off its support, and on
    the support the smaller index is the ancestor.
    """

    kind: ClassVar[str] = "manipulability"
    maximized_by_default: ClassVar[bool] = True
    maximize: bool = True
    points: tuple[tuple[int, tuple[int, ...]], ...] = ()

    @classmethod
    def create(cls, context: PotentialContext, *, epsilon: float, maximize: bool) -> Potential:
        """Q3 of the points at the tips (each a frame and its axes)."""
        return cls(epsilon=epsilon, maximize=maximize, points=context.points)

    def evaluate(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> tuple[float, np.ndarray]:
        """Q3 and its gradient."""
        value, gradient = self.epsilon, np.zeros(model.nv)
        for frame_id, axes in self.points:
            w, dw = self._point(model, data, frame_id, axes)
            value, gradient = value + w, gradient + dw
        return value, gradient

    @staticmethod
    def _point(
        model: pin.Model, data: pin.Data, frame_id: int, axes_: tuple[int, ...]
    ) -> tuple[float, np.ndarray]:
        """One point's sqrt(det(J J^T)) over its axes and its gradient."""
        full = frame_jacobian(model, data, frame_id, LWA)
        axes = list(axes_)
        w, weights = manipulability_weights(full[axes])
        m = model.nv
        j, k = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
        # hessian[j, k] = d(column k of the point Jacobian)/d theta_j, world axes (3,)
        hessian = cross(
            full[3:, np.minimum(j, k)].transpose(1, 2, 0), full[:3, np.maximum(j, k)].transpose(1, 2, 0)
        )
        return w, np.einsum("ak,jka->j", weights, hessian[:, :, axes])

    def curvature(self, model: pin.Model, q: np.ndarray) -> np.ndarray | None:
        """Not known in closed form: left out of the step check."""
        return None

    def compiled(self) -> dict[str, Any]:
        """The points and their axes."""
        return {"points": list(self.points)}


def potential_at(kinematics: Kinematics, potential: Potential) -> tuple[float, np.ndarray]:
    """Q(theta) and its term of eq. (9) per unit lambda, -sign dQ/dtheta (nv,): once per state."""
    return kinematics.once(id(potential), _push, potential, kinematics)


def _push(potential: Potential, kinematics: Kinematics) -> tuple[float, np.ndarray]:
    value, gradient = potential.evaluate(kinematics.model, kinematics.data, kinematics.q)
    return value, -potential.sign * gradient


@dataclass(frozen=True)
class PotentialTerm(Term):
    r"""A subsystem's use of the redundancy, :math:`-\lambda\, \mathrm{sign}\, \partial Q/\partial\theta` (9).

    Every subsystem carries one, on the same Q (computed once where they are summed); its energy
    is lambda Q, n of them in H's n lambda Q, eq. (11).

    Attributes:
        potential: the system's Q.

    """

    kind: ClassVar[str] = "potential"
    channel: ClassVar[str] = "potential"
    potential: Potential

    def evaluate(self, kinematics: Kinematics, lam: float) -> TermOutput:
        """Lambda times -sign dQ/dtheta [N m], and lambda Q (the same for every arm: once a state)."""
        return kinematics.once((id(self.potential), lam), _use, self.potential, kinematics, lam)

    def curvature(self, kinematics: Kinematics, lam: float) -> np.ndarray | None:
        """Lambda sign times the Hessian of Q, where it is known."""
        hessian = self.potential.curvature(kinematics.model, kinematics.q)
        return None if hessian is None else lam * self.potential.sign * hessian


def _use(potential: Potential, kinematics: Kinematics, lam: float) -> TermOutput:
    value, push = potential_at(kinematics, potential)
    return lam * push, lam * value, {}


#: Every potential by its scenario name (the compiled side must know the same names or refuse them).
POTENTIALS: dict[str, type[Potential]] = {
    cls.kind: cls for cls in (Potential, JointDisplacement, Manipulability)
}


def make_potential(
    kind: str, context: PotentialContext, *, epsilon: float = 1.0, maximize: bool | None = None
) -> Potential:
    """Build a potential by its scenario name (a key of :data:`POTENTIALS`).

    Raises:
        ParameterError: an unknown kind, or an epsilon that is not positive and finite.

    """
    if kind not in POTENTIALS:
        raise ParameterError("potential.kind", f"unknown potential {kind!r}; valid: {', '.join(POTENTIALS)}")
    if not np.isfinite(epsilon) or epsilon <= 0:
        raise ParameterError("potential.epsilon", f"must be positive and finite, got {epsilon}")
    cls = POTENTIALS[kind]
    return cls.create(
        context, epsilon=epsilon, maximize=cls.maximized_by_default if maximize is None else maximize
    )
