r"""The control law: one subsystem per virtual arm, and their sum at the joints.

.. math::
    \tau = \sum_i \tau^i \quad (8) \qquad
    \tau^i = \delta^i - \lambda\, \partial Q/\partial\theta - B^i \dot\theta + g^i(\theta) \quad (9)
    \qquad \delta^i = \sum_{t \in \text{tasks of } i} J_t^\top W_t e_t \quad (10)

With joint limits on, each tau^i also carries its share -(1/n) dU/dtheta of the joint-limit
barrier U (:mod:`virtualarm_pin.law.limits`), which does not decay with lambda; with obstacles, the
repulsion -dU_bo/dtheta of the bodies its arm watches (:mod:`virtualarm_pin.law.obstacles`).

:class:`Subsystem` computes its own tau^i from (theta, theta_dot, lambda) with its own
``pinocchio.Data`` and needs nothing of the other subsystems: it is the reference, the unit that
runs in its own process, and, summed by :class:`SubsystemSum`, the Python path of the closed loop.
The compiled loop (``_native.cpp``) is the law's only other implementation; the tests check the
two against each other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from virtualarm_pin.law.limits import JointLimitBarrier
from virtualarm_pin.law.obstacles import Avoidance
from virtualarm_pin.law.potentials import Potential, manipulability
from virtualarm_pin.law.tasks import OrientationTask, PointTask, Task

#: mu of the damped pseudo-inverse of the velocity feedforward [m or rad].
FEEDFORWARD_DAMPING = 1e-3


@dataclass(frozen=True)
class ResolvedArm:
    """A virtual arm resolved on the model: what its subsystem needs and nothing more.

    Attributes:
        name: the arm's name.
        frame_id: the frame of its virtual end-effector in the shared model.
        tasks: what its spring pulls on (today one :class:`~virtualarm_pin.law.tasks.PointTask`).
        damping: B^i diagonal over the chain joints [N m s/rad].
        gravity_share: this arm's share of g(theta) [-].
        feedforward: with a moving target, damp theta_dot - theta_dot* instead of theta_dot
            (:meth:`Subsystem.law`).
        barrier_share: this arm's share of the joint-limit barrier's gradient (1/n) [-].
        bodies: the robot's bodies (indices into :attr:`Avoidance.bodies`) it keeps clear of
            the obstacles.

    """

    name: str
    frame_id: int
    tasks: tuple[Task, ...]
    damping: np.ndarray
    gravity_share: float
    feedforward: bool = True
    barrier_share: float = 0.0
    bodies: tuple[int, ...] = ()

    @property
    def moving(self) -> bool:
        """Whether one of its targets moves."""
        return any(task.moving for task in self.tasks)

    @property
    def point(self) -> PointTask:
        """The arm's point task (its target and axes)."""
        return next(t for t in self.tasks if isinstance(t, PointTask))

    @property
    def orientation(self) -> OrientationTask | None:
        """The arm's orientation task, if it has one."""
        return next((t for t in self.tasks if isinstance(t, OrientationTask)), None)

    def target_quaternion(self, t: float = 0.0) -> np.ndarray:
        """Its target orientation at t as a quaternion (x, y, z, w); NaN for a position-only arm."""
        task = self.orientation
        return np.full(4, np.nan) if task is None else pin.Quaternion(task.target_at(t)[0]).coeffs().copy()


class Kinematics:
    """The kinematics at q in one ``pinocchio.Data``, with g(theta) and Q computed once.

    Every subsystem evaluated at the same state reads it: alone, a subsystem builds its own.
    """

    def __init__(self, model: pin.Model, data: pin.Data, q: np.ndarray, t: float = 0.0) -> None:
        pin.computeJointJacobians(model, data, q)  # getFrameJacobian places its frame itself
        self.model, self.data, self.q, self.t = model, data, q, t
        self._gravity: np.ndarray | None = None
        self._potential: tuple[Potential, float, np.ndarray] | None = None
        self._barrier: tuple[float, np.ndarray] | None = None

    def gravity(self) -> np.ndarray:
        """G(theta) (nv,) [N m]."""
        if self._gravity is None:
            self._gravity = pin.computeGeneralizedGravity(self.model, self.data, self.q).copy()
        return self._gravity

    def potential(self, potential: Potential) -> tuple[float, np.ndarray]:
        """Q(theta) and its term of eq. (9) per unit lambda, -sign dQ/dtheta (nv,)."""
        if self._potential is None or self._potential[0] is not potential:
            value, gradient = potential.evaluate(self.model, self.data, self.q)
            self._potential = (potential, value, -potential.sign * gradient)
        return self._potential[1], self._potential[2]

    def barrier(self, barrier: JointLimitBarrier) -> tuple[float, np.ndarray]:
        """U(theta) [J] and dU/dtheta (nv,) [N m] of the joint-limit barrier."""
        if self._barrier is None:
            self._barrier = barrier.evaluate(self.q, self.model.nv)
        return self._barrier


class SubsystemOutput(NamedTuple):
    """What a subsystem sends back.

    Attributes:
        tau: tau^i (nv,) [N m], eq. (9).
        delta: delta^i (nv,) [N m], eq. (10).
        energy: its task-spring energy E^i [J], its term of eq. (13).
        barrier: its share of the joint-limit barrier's energy and the repulsion of its bodies [J].
        clearance: its bodies' smallest distance to an obstacle [m] (inf: none).

    """

    tau: np.ndarray
    delta: np.ndarray
    energy: float
    barrier: float = 0.0
    clearance: float = np.inf


class Subsystem:
    """One virtual arm's controller, eq. (9), with its own Pinocchio data (barrier share, bodies)."""

    def __init__(
        self,
        model: pin.Model,
        arm: ResolvedArm,
        potential: Potential,
        barrier: JointLimitBarrier | None = None,
        avoidance: Avoidance | None = None,
    ) -> None:
        self.model, self.arm, self.potential, self.barrier = model, arm, potential, barrier
        self.avoidance = avoidance if arm.bodies else None
        self._data: pin.Data | None = None
        self._feedforward = arm.feedforward and arm.moving  # fixed for the arm's life

    @property
    def data(self) -> pin.Data:
        """Its own Pinocchio data, made on first use (summed subsystems share one instead)."""
        if self._data is None:
            self._data = self.model.createData()
        return self._data

    def torque(
        self, q: np.ndarray, v: np.ndarray, lam: float, gravity_share: float | None = None, t: float = 0.0
    ) -> SubsystemOutput:
        """tau^i and delta^i at (q, v) for multiplier ``lam``.

        Args:
            q: configuration (nq,).
            v: joint velocity (nv,) [rad/s or m/s].
            lam: the multiplier lambda.
            gravity_share: override of the arm's share (the plant spreads the share of a
                failed subsystem over the live ones).
            t: time [s], for moving targets.

        """
        return self.law(Kinematics(self.model, self.data, q, t), v, lam, gravity_share)

    def law(
        self, kinematics: Kinematics, v: np.ndarray, lam: float, gravity_share: float | None = None
    ) -> SubsystemOutput:
        r"""Eq. (9) from kinematics already computed at the state (see :meth:`torque`).

        With a moving target and ``feedforward``, the damping acts on
        :math:`\dot\theta - \dot\theta^*_i`, :math:`\dot\theta^*_i = J_i^\top (J_i J_i^\top +
        \mu^2 I)^{-1} r_i` the joint velocity that moves the arm's point (and frame) with its
        target (J_i its tasks' Jacobians, r_i their targets' rates, mu = FEEDFORWARD_DAMPING): the
        damping no longer drags the arm behind a moving target. It stays a dissipation about that
        reference motion, and is the paper's law again where the target stops.
        """
        arm, model, data, t = self.arm, self.model, kinematics.data, kinematics.t
        delta, energy = arm.tasks[0].force(model, data, t)  # (10)
        for task in arm.tasks[1:]:
            force, task_energy = task.force(model, data, t)
            delta, energy = delta + force, energy + task_energy
        _, push = kinematics.potential(self.potential)  # -sign dQ/dtheta
        share = arm.gravity_share if gravity_share is None else gravity_share
        if self._feedforward:
            jacobian = np.vstack([task.jacobian(model, data, t) for task in arm.tasks])
            rate = np.concatenate([task.rate(model, data, t) for task in arm.tasks])
            gram = jacobian @ jacobian.T + FEEDFORWARD_DAMPING**2 * np.eye(len(rate))
            v = v - jacobian.T @ np.linalg.solve(gram, rate)
        tau = delta + lam * push - arm.damping * v + share * kinematics.gravity()  # (9)
        if self.barrier is None and self.avoidance is None:
            return SubsystemOutput(tau=tau, delta=delta, energy=energy)
        force, barrier_energy, clearance = self.barriers(kinematics)
        return SubsystemOutput(
            tau=tau + force, delta=delta, energy=energy, barrier=barrier_energy, clearance=clearance
        )

    def barriers(self, kinematics: Kinematics) -> tuple[np.ndarray, float, float]:
        """Its terms that keep the robot safe: its barrier share and its bodies' repulsion.

        Its share of the joint-limit barrier and the repulsion of its bodies from the obstacles.

        Returns:
            -dU/dtheta of them (nv,) [N m], their energy U [J], its bodies' clearance [m] (inf: none).

        """
        force, energy, clearance = np.zeros(self.model.nv), 0.0, np.inf
        if self.barrier is not None:
            limits_energy, gradient = kinematics.barrier(self.barrier)
            force -= self.arm.barrier_share * gradient
            energy = self.arm.barrier_share * limits_energy
        if self.avoidance is not None:
            repulsion, gradient, clearance = self.avoidance.evaluate(
                self.model, kinematics.data, self.arm.bodies
            )
            force -= gradient  # -U'(d) J_p^T n per pair
            energy += repulsion
        return force, energy, clearance


@dataclass(frozen=True)
class ControlOutput:
    """The whole controller at one state.

    Attributes:
        tau: sum of the tau^i, eq. (8) [N m].
        delta: sum of the delta^i [N m].
        X: world positions of the virtual end-effectors (n, 3) [m].
        E: task-spring energy, eq. (13) [J]; E_arms: each arm's share of it (n,).
        Q: the potential Q(theta).
        U: the barriers' energy: the joint-limit barrier and the obstacles' repulsion [J].
        manipulability: sqrt(det(J J^T)) of the actual arm over its axes.
        R_err: each arm's orientation error |log3(R R*^T)| (n,) [rad]; NaN for position-only arms.
        X_target, R_target: the targets at that time (n, 3) [m] and (n, 4) (quaternions x y z w,
            NaN for position-only arms).
        clearance: the robot's smallest distance to an obstacle [m] (inf: no obstacles).

    """

    tau: np.ndarray
    delta: np.ndarray
    X: np.ndarray
    E: float
    E_arms: np.ndarray
    Q: float
    U: float
    manipulability: float
    R_err: np.ndarray
    X_target: np.ndarray
    R_target: np.ndarray
    clearance: float = np.inf

    def energy(self, kinetic: float, lam: float) -> float:
        """H of eq. (11) plus the barrier's U [J], V = ``kinetic`` (12) at the same state."""
        return kinetic + self.E + len(self.E_arms) * lam * self.Q + self.U


class SubsystemSum:
    """Every subsystem of a system at one state, summed at the joints (eq. (8)): the Python path.

    The subsystems share one :class:`Kinematics` (one ``computeJointJacobians``, one g, one Q);
    each evaluates its own eq. (9) on it, exactly as it does alone.

    Args:
        model: the shared model, with the arms' frames.
        arms: the resolved arms, in scenario order.
        potential: the common potential Q.
        barrier: the joint-limit barrier U, if on.
        avoidance: the obstacles and the robot's bodies, if there are obstacles.
        actual: index of the actual arm (the one whose point is the tip) in ``arms``.
        gravity: 1 where tau carries the gravity shares, 0 where the plant compensates gravity
            itself (``[robot] gravity_compensation = "plant"``).

    """

    def __init__(
        self,
        model: pin.Model,
        arms: Sequence[ResolvedArm],
        potential: Potential,
        actual: int,
        *,
        gravity: float = 1.0,
        barrier: JointLimitBarrier | None = None,
        avoidance: Avoidance | None = None,
    ) -> None:
        self.model, self.arms, self.potential, self.actual = model, list(arms), potential, actual
        self.barrier, self.avoidance = barrier, avoidance
        self._base_clearance = avoidance.base_clearance() if avoidance is not None else np.inf
        self.data = model.createData()
        self._subsystems = self.subsystems()
        self._shares = [gravity * a.gravity_share for a in self.arms]
        self.gravity_total = float(sum(self._shares))
        self._targets()

    def _targets(self) -> None:
        """The targets of the arms whose targets stay put, once; which arms move or have a rotation."""
        self._X_target = np.array([a.point.target_at(0.0)[0] for a in self.arms])
        self._R_target = np.array([a.target_quaternion(0.0) for a in self.arms])
        self._moving = [i for i, a in enumerate(self.arms) if a.moving]
        self._oriented = [i for i, a in enumerate(self.arms) if a.orientation is not None]

    def subsystems(self) -> list[Subsystem]:
        """Independent subsystems, one per arm, each with its own data."""
        return [Subsystem(self.model, arm, self.potential, self.barrier, self.avoidance) for arm in self.arms]

    def replace_arm(self, index: int, arm: ResolvedArm) -> None:
        """Arm ``index`` from now on (a new target, say)."""
        self.arms[index] = arm
        self._subsystems[index] = Subsystem(self.model, arm, self.potential, self.barrier, self.avoidance)
        self._targets()

    def evaluate(self, q: np.ndarray, v: np.ndarray, lam: float, t: float = 0.0) -> ControlOutput:
        """tau, delta and the task quantities at (q, v), time t [s], for multiplier ``lam``."""
        model, data = self.model, self.data
        kinematics = Kinematics(model, data, q, t)
        outputs = [s.law(kinematics, v, lam, share) for s, share in zip(self._subsystems, self._shares)]
        oMf = data.oMf  # every arm's point task has placed its frame
        positions = np.array([oMf[a.frame_id].translation for a in self.arms])
        arm_energy = np.array([o.energy for o in outputs])
        tau, delta = outputs[0].tau, outputs[0].delta
        for o in outputs[1:]:  # (8), in arm order
            tau, delta = tau + o.tau, delta + o.delta
        X_target, R_target = self._X_target, self._R_target
        if self._moving:
            X_target, R_target = X_target.copy(), R_target.copy()
            for i in self._moving:
                X_target[i], R_target[i] = (
                    self.arms[i].point.target_at(t)[0],
                    self.arms[i].target_quaternion(t),
                )
        R_err = np.full(len(self.arms), np.nan)
        for i in self._oriented:
            R_err[i] = _rotation_error(self.arms[i], model, data, t)
        return ControlOutput(
            tau=tau,
            delta=delta,
            X=positions,
            E=float(arm_energy.sum()),  # (13)
            E_arms=arm_energy,
            Q=kinematics.potential(self.potential)[0],
            U=float(sum(o.barrier for o in outputs)),
            manipulability=manipulability(self.arms[self.actual].point.jacobian(model, data)),
            R_err=R_err,
            X_target=X_target,
            R_target=R_target,
            clearance=min(self._base_clearance, min(o.clearance for o in outputs)),
        )


def _rotation_error(arm: ResolvedArm, model: pin.Model, data: pin.Data, t: float) -> float:
    """|log3(R R*^T)| [rad] of an arm with an orientation task, else NaN."""
    task = arm.orientation
    return np.nan if task is None else float(np.linalg.norm(task.rotation_error(model, data, t)[0]))
