"""The loop to copy: a scenario's controller driving a MuJoCo simulation, called by hand.

    python examples/mujoco_loop.py [SCENARIO] [--seconds 10]

Loads a scenario (default: examples/panda8.toml, erd:panda with 8 virtual arms), builds the
same robot in MuJoCo, then at 1 kHz reads MuJoCo's joint state, asks the controller for tau
(``ctrl.step``) and applies it as generalized forces. Prints each arm's final distance to its
target. On a real arm the three lines in the loop are the whole integration: read q and v,
``tau = ctrl.step(q, v, dt)``, send tau (with ``gravity_compensation = "plant"`` for a robot
that compensates its own gravity, as a Franka does).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np

from virtualarm_pin import Scenario, SimConfig
from virtualarm_pin.plants.mujoco import build, chain_addresses_of

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("scenario", nargs="?", default=str(Path(__file__).with_name("panda8.toml")))
parser.add_argument("--seconds", type=float, default=10.0, help="simulated time [s]")
args = parser.parse_args()

system = Scenario.load(args.scenario).build()
dt = 0.001  # [s]: a 1 kHz loop
model = build(system, SimConfig(plant="mujoco", dt=dt))  # the same robot, in MuJoCo
data = mujoco.MjData(model)
qpos, dof = chain_addresses_of(system.robot.joint_names, model)  # our joints in MuJoCo's vectors
data.qpos[qpos] = system.robot.to_angles(system.q0)

ctrl = system.controller()  # every subsystem, compiled where it can be
for _ in range(round(args.seconds / dt)):
    tau = ctrl.step(data.qpos[qpos], data.qvel[dof], dt)  # q [rad], v [rad/s] -> tau [N m]
    data.qfrc_applied[dof] = tau
    mujoco.mj_step(model, data)

print(f"{args.scenario}: {args.seconds:g} s on MuJoCo, {ctrl.backend} law")
for arm, x, target in zip(system.resolved, ctrl.X, ctrl.targets):
    axes = list(arm.axes)
    print(f"  {arm.name:<12s} final error {np.linalg.norm(x[axes] - target[axes]) * 1000:8.3f} mm")
