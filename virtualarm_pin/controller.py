r"""The control law: one subsystem per virtual arm, and their sum at the joints.

.. math::
    \tau = \sum_i \tau^i \quad (8) \qquad
    \tau^i = \delta^i - \lambda\, \partial Q/\partial\theta - B^i \dot\theta + g^i(\theta) \quad (9)
    \qquad \delta^i = J_v^{i\top} W^i (X_v^{i*} - X_v^i) \quad (10)

:class:`Subsystem` computes its own tau^i from (theta, theta_dot, lambda) with its own
``pinocchio.Data`` over the shared model and needs nothing of the other subsystems: it is the
reference, and the unit that runs in its own process. :class:`Controller` evaluates all of them
at once for the in-process loop (one ``computeJointJacobians``, one gravity, one potential) and
must agree with the sum of the subsystems (tests check it to 1e-12).
J_v^i is the linear part of the frame's ``LOCAL_WORLD_ALIGNED`` Jacobian, rows of the controlled
axes: world-axis velocity of the point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from virtualarm_pin.potentials import Potential, cross, manipulability

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class ArmGains:
    """A virtual arm resolved on the model: what its subsystem needs and nothing more.

    Attributes:
        name: the arm's name.
        frame_id: its frame in the shared model.
        axes: controlled world axes (0 = x, 1 = y, 2 = z).
        target: X^{i*}, world position (3,) [m]; only the controlled axes are used.
        stiffness: W^i diagonal over the controlled axes [N/m].
        damping: B^i diagonal over the chain joints [N m s/rad].
        gravity_share: this arm's share of g(theta) [-].

    """

    name: str
    frame_id: int
    axes: tuple[int, ...]
    target: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    gravity_share: float


@dataclass(frozen=True)
class SubsystemOutput:
    """What a subsystem sends back: tau^i [N m] (eq. (9)) and delta^i [N m] (eq. (10))."""

    tau: np.ndarray
    delta: np.ndarray


class Subsystem:
    """One virtual arm's controller, eq. (9), with its own Pinocchio data."""

    def __init__(self, model: pin.Model, arm: ArmGains, potential: Potential) -> None:
        self.model, self.arm, self.potential = model, arm, potential
        self.data = model.createData()
        self._axes = list(arm.axes)

    def torque(
        self, q: np.ndarray, v: np.ndarray, lam: float, gravity_share: float | None = None
    ) -> SubsystemOutput:
        """tau^i and delta^i at (q, v) for multiplier ``lam``.

        Args:
            q: configuration (nq,).
            v: joint velocity (nv,) [rad/s or m/s].
            lam: the multiplier lambda.
            gravity_share: override of the arm's share (the plant spreads the share of a
                failed subsystem over the live ones).

        """
        model, data, arm = self.model, self.data, self.arm
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        error = arm.target[self._axes] - data.oMf[arm.frame_id].translation[self._axes]
        jacobian = pin.getFrameJacobian(model, data, arm.frame_id, LWA)[self._axes]
        delta = jacobian.T @ (arm.stiffness * error)  # (10)
        _, gradient = self.potential.evaluate(model, data, q)
        share = arm.gravity_share if gravity_share is None else gravity_share
        gravity = share * pin.computeGeneralizedGravity(model, data, q)
        tau = delta - lam * self.potential.sign * gradient - arm.damping * v + gravity  # (9)
        return SubsystemOutput(tau=tau, delta=delta)


@dataclass(frozen=True)
class ControlOutput:
    """The whole controller at one state.

    Attributes:
        tau: sum of the tau^i, eq. (8) [N m].
        delta: sum of the delta^i [N m].
        X: world positions of the virtual end-effectors (n, 3) [m].
        E: task-spring energy, eq. (13) [J]; E_arms: each arm's share of it (n,).
        Q: the potential Q(theta).
        manipulability: sqrt(det(J J^T)) of the actual arm over its axes.

    """

    tau: np.ndarray
    delta: np.ndarray
    X: np.ndarray
    E: float
    E_arms: np.ndarray
    Q: float
    manipulability: float


class Controller:
    r"""All subsystems of a system evaluated at once (the in-process closed loop).

    The sum of eq. (10) over the arms is the joint torque of point forces
    :math:`f_i = W^i (X^{i*} - X^i)` applied at the points :math:`p_i`. With the world-frame
    joint Jacobian (columns :math:`v_k` at the world origin and :math:`\omega_k`) and
    :math:`S_{ik} = 1` where joint k carries arm i,

    .. math::
        \sum_i J_v^{i	op} f_i = \Big[v_k \cdot \sum_i S_{ik} f_i
            + \omega_k \cdot \sum_i S_{ik}\, p_i 	imes f_i\Big]_k

    a few array products for all arms together, after one ``computeJointJacobians``. It must
    equal the sum of the independent :class:`Subsystem` torques (the tests check 1e-12).

    Args:
        model: the shared model, with the arms' frames.
        arms: the resolved arms, in scenario order.
        potential: the common potential Q.
        actual: index of the actual arm (the one whose point is the tip) in ``arms``.

    """

    def __init__(self, model: pin.Model, arms: Sequence[ArmGains], potential: Potential, actual: int) -> None:
        self.model, self.arms, self.potential, self.actual = model, list(arms), potential, actual
        self.data = model.createData()
        self.damping = np.sum([a.damping for a in self.arms], axis=0)  # B = sum B^i
        self.gravity_total = float(sum(a.gravity_share for a in self.arms))
        self.frame_ids = [a.frame_id for a in self.arms]
        self.targets = np.array([a.target for a in self.arms])  # (n, 3)
        self.weights = np.zeros((len(self.arms), 3))  # W^i on its axes, 0 elsewhere
        for i, arm in enumerate(self.arms):
            self.weights[i, list(arm.axes)] = arm.stiffness
        # support[i, k]: joint k (velocity index) moves the point of arm i (serial chain)
        parents = np.array([model.frames[f].parentJoint for f in self.frame_ids])
        self.support = (np.arange(model.nv)[None, :] < parents[:, None]).astype(float)
        # each point in its parent joint's frame, homogeneous: p_i = oMi[j(i)] l_i
        carriers, self.carrier_of = np.unique(parents, return_inverse=True)
        self.carriers = [int(j) for j in carriers]  # the joints that carry an arm
        local = np.array([model.frames[f].placement.translation for f in self.frame_ids])
        self.local = np.hstack([local, np.ones((len(local), 1))])[:, :, None]  # (n, 4, 1)
        self.wrenches = np.zeros((len(self.arms), 6))  # point force and its moment about 0
        self.actual_axes = list(self.arms[actual].axes)

    def subsystems(self) -> list[Subsystem]:
        """Independent subsystems, one per arm, each with its own data."""
        return [Subsystem(self.model, arm, self.potential) for arm in self.arms]

    def evaluate(self, q: np.ndarray, v: np.ndarray, lam: float) -> ControlOutput:
        """tau, delta and the task quantities at (q, v) for multiplier ``lam``."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)  # getFrameJacobian places its frame itself
        oMi = data.oMi
        placements = np.array([oMi[j].homogeneous for j in self.carriers])[self.carrier_of]
        positions = (placements @ self.local)[:, :3, 0]  # (n, 3)
        error = self.targets - positions
        forces = self.weights * error  # f_i, zero on uncontrolled axes
        wrenches = self.wrenches
        wrenches[:, :3] = forces
        wrenches[:, 3:] = cross(positions, forces)
        # data.J: world frame at the world origin, linear rows first; (10) summed over the arms
        delta = (data.J * (self.support.T @ wrenches).T).sum(axis=0)
        arm_energy = 0.5 * np.sum(error * forces, axis=1)  # (13), per arm
        q_value, gradient = self.potential.evaluate(model, data, q)
        gravity = self.gravity_total * pin.computeGeneralizedGravity(model, data, q)
        n = len(self.arms)
        tau = delta - n * lam * self.potential.sign * gradient - self.damping * v + gravity  # (8)
        tip_jacobian = pin.getFrameJacobian(model, data, self.frame_ids[self.actual], LWA)
        return ControlOutput(
            tau=tau,
            delta=delta,
            X=positions,
            E=float(arm_energy.sum()),
            E_arms=arm_energy,
            Q=q_value,
            manipulability=manipulability(tip_jacobian[self.actual_axes]),
        )
