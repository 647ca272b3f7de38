"""The live session's plants, stepped one dt at a time: Pinocchio's ABA or MuJoCo.

Both take the controller's tau [N m] and advance by semi-implicit Euler (v += dt a; q = q (+) dt v),
the loop ``simulate`` runs (docs/python.md); in the "plant" gravity mode each adds g(theta)
itself, as the bundled plants do.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from virtualarm_pin.config import SimConfig
from virtualarm_pin.system import VirtualArmSystem


class Plant(Protocol):
    """What the live loop steps: a state, a step under tau, a reset."""

    name: str

    def reset(self) -> None:
        """Back to the start posture, at rest."""

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(one value per joint [rad or m], velocities [rad/s or m/s])."""
        ...

    def step(self, tau: np.ndarray) -> None:
        """One step under tau [N m]."""


class PinocchioPlant:
    """ABA with semi-implicit Euler at ``dt`` [s]."""

    name = "pinocchio"

    def __init__(self, system: VirtualArmSystem, config: SimConfig) -> None:
        self.system, self.dt = system, config.dt
        self.model = system.model
        self.data = self.model.createData()
        self.gravity = system.gravity_compensation == "plant"
        self.reset()

    def reset(self) -> None:
        """Back to the start posture, at rest."""
        self.q, self.v = self.system.q0.copy(), np.zeros(self.model.nv)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(one value per joint [rad or m], velocities [rad/s or m/s])."""
        return self.system.robot.to_angles(self.q), self.v

    def step(self, tau: np.ndarray) -> None:
        """One step under tau [N m]."""
        if self.gravity:
            tau = tau + pin.computeGeneralizedGravity(self.model, self.data, self.q)
        self.v = self.v + self.dt * pin.aba(self.model, self.data, self.q, self.v, tau)
        self.q = pin.integrate(self.model, self.q, self.v * self.dt)


class MujocoPlant:
    """MuJoCo's twin of the robot (plants/mujoco.py), tau in ``qfrc_applied``, ``mj_step`` at dt."""

    name = "mujoco"

    def __init__(self, system: VirtualArmSystem, config: SimConfig) -> None:
        from virtualarm_pin.model.mjcf import chain_addresses_of, load_mujoco
        from virtualarm_pin.plants import mujoco as twin

        self.mujoco = load_mujoco()
        self.system = system
        self.model: Any = twin.build(system, config.replace(integrator="semi_implicit_euler"))
        self.model.opt.timestep = config.dt
        self.data = self.mujoco.MjData(self.model)
        self.qpos, self.dof = chain_addresses_of(system.robot.joint_names, self.model)
        self.reset()

    def reset(self) -> None:
        """Back to the start posture, at rest."""
        self.mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qpos] = self.system.robot.to_angles(self.system.q0)
        self.mujoco.mj_forward(self.model, self.data)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(one value per joint [rad or m], velocities [rad/s or m/s])."""
        return self.data.qpos[self.qpos].copy(), self.data.qvel[self.dof].copy()

    def step(self, tau: np.ndarray) -> None:
        """One step under tau [N m]."""
        self.data.qfrc_applied[self.dof] = tau
        self.mujoco.mj_step(self.model, self.data)


PLANTS: dict[str, Callable[[VirtualArmSystem, SimConfig], Plant]] = {
    "pinocchio": PinocchioPlant,
    "mujoco": MujocoPlant,
}
