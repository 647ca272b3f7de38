"""MuJoCo as a second plant: the same robot simulated by MuJoCo, controlled through the step API.

The MuJoCo model is written (MJCF) from the reduced Pinocchio model of the robot, joint by joint:
each body's placement in its parent, its joint's axis, its inertia (mass, centre of mass, the
full inertia tensor: ``inertiafromgeom`` off) and the armature. So the chain reduction, the
locked joints and the inertia fused from fixed links are the loader's, and the two plants have
the same M(theta) and g(theta) by construction (the tests compare them at random postures).
What MuJoCo would add and Pinocchio's ABA does not is left out: no joint damping, friction or
joint limits, and contacts only with ``[sim] contacts = true`` (then the robot's collision
geometry becomes MuJoCo geoms, meshes MuJoCo cannot read dropped with a warning, and the
static geoms the kinds add to the world, :meth:`Term.world_geoms`). An MJCF
robot (``[robot] mjcf``) is simulated from its own file instead (see :mod:`virtualarm_pin.model.mjcf`).

Every step the controller reads MuJoCo's qpos and qvel (one angle or displacement per joint,
as the step API takes them), and tau is applied as generalized forces (``qfrc_applied``);
MuJoCo integrates at the scenario's dt with its semi-implicit Euler (tau held over the step, as
a real torque interface holds it: the same trajectory as our semi-implicit Euler), or with its
RK4 for ``integrator = "rk4"``: then the law is evaluated at each of RK4's four stages (through
MuJoCo's control callback), as our RK4 evaluates it, with lambda held over the step and s
advanced by explicit Euler (our RK4 integrates s with the rest).
In the "plant" gravity mode the bodies carry MuJoCo's own gravity compensation (``gravcomp``).
The result has the same arrays as a Pinocchio run, H, V and E computed by our model at MuJoCo's
states.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.config import SimConfig
from virtualarm_pin.controller import Controller
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.io.record import EnergyWatch, Recorder
from virtualarm_pin.law.subsystem import TERM_KINDS
from virtualarm_pin.model.mjcf import WorldGeom, chain_addresses_of, load_mujoco, plant_model
from virtualarm_pin.model.robot import Robot
from virtualarm_pin.system import VirtualArmSystem

#: Mesh files MuJoCo reads.
MESHES = (".stl", ".obj", ".msh")


def _numbers(values: Any) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(values))


def _quat(rotation: np.ndarray) -> str:
    """MuJoCo's quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(rotation)
    return _numbers([q.w, q.x, q.y, q.z])


def _joint_axis(model: pin.Model, j: int) -> tuple[str, np.ndarray]:
    """MuJoCo joint type ("hinge" or "slide") and axis of chain joint j, in its body's frame."""
    joint = model.joints[j]
    data = joint.createData()
    joint.calc(data, pin.neutral(model))
    subspace = np.array(data.S).ravel()  # (linear, angular)
    angular = np.linalg.norm(subspace[3:]) > 0.5
    return ("hinge", subspace[3:]) if angular else ("slide", subspace[:3])


def _geom(geometry: pin.GeometryObject, where: str) -> str | None:
    """A collision geometry as an MJCF geom (asset name for meshes), or None if MuJoCo cannot take it."""
    shape = geometry.geometry
    placement = geometry.placement
    pose = f'pos="{_numbers(placement.translation)}" quat="{_quat(placement.rotation)}"'
    kind = type(shape).__name__
    if kind == "Box":
        return f'<geom type="box" size="{_numbers(shape.halfSide)}" {pose}/>'
    if kind == "Sphere":
        return f'<geom type="sphere" size="{shape.radius:.17g}" {pose}/>'
    if kind in ("Cylinder", "Capsule"):
        return f'<geom type="{kind.lower()}" size="{shape.radius:.17g} {shape.halfLength:.17g}" {pose}/>'
    path = Path(geometry.meshPath)
    if path.suffix.lower() in MESHES and path.is_file():
        return f'<geom type="mesh" mesh="{geometry.name}" {pose}/>'
    warnings.warn(
        f"{where}: collision geometry {geometry.name!r} ({kind} {path.name}) left out of MuJoCo", stacklevel=3
    )
    return None


def mjcf(
    robot: Robot,
    config: SimConfig,
    *,
    gravity_compensation: str = "controller",
    world: Sequence[WorldGeom] = (),
) -> str:
    """MJCF text of the robot's reduced chain, options from ``config``; with contacts, ``world`` too."""
    model = robot.model
    contacts = config.contacts
    integrator = "RK4" if config.integrator == "rk4" else "Euler"
    gravcomp = ' gravcomp="1"' if gravity_compensation == "plant" else ""
    geoms: dict[int, list[str]] = {j: [] for j in range(model.njoints)}
    assets = []
    if contacts:
        for geometry in robot.collision_model.geometryObjects:
            text = _geom(geometry, robot.source)
            if text is not None:
                geoms[geometry.parentJoint].append(text)
                if 'type="mesh"' in text:
                    scale = _numbers(geometry.meshScale)
                    assets.append(
                        f'<mesh name="{geometry.name}" file="{geometry.meshPath}" scale="{scale}"/>'
                    )
    lines = [
        f'<mujoco model="{robot.source}">',
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{config.dt:.17g}" integrator="{integrator}" '
        f'gravity="{_numbers(model.gravity.linear)}">',
        f'    <flag contact="{"enable" if contacts else "disable"}"/>',
        "  </option>",
        f"  <asset>{''.join(assets)}</asset>",
        "  <worldbody>",
        *(f"    {g}" for g in geoms[0]),
    ]
    for name, kind, size, pos, quat in world if contacts else ():
        lines.append(
            f'    <geom name="{name}" type="{kind}" size="{_numbers(size)}" pos="{_numbers(pos)}" '
            f'quat="{_numbers(quat)}"/>'
        )
    lines += _bodies(model, 0, geoms, gravcomp, 2)
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


def _bodies(
    model: pin.Model, parent: int, geoms: dict[int, list[str]], gravcomp: str, depth: int
) -> list[str]:
    """The MJCF bodies of the joints hanging from ``parent``, each with its subtree nested in it.

    Children in index order: Pinocchio numbers a tree depth first, as MuJoCo orders its bodies, so
    that qpos is the model's q (checked in :func:`build`).
    """
    lines = []
    for j in (c for c in range(parent + 1, model.njoints) if model.parents[c] == parent):
        placement, inertia = model.jointPlacements[j], model.inertias[j]
        kind, axis = _joint_axis(model, j)
        indent = "  " * depth
        full = np.array(inertia.inertia)
        tensor = _numbers([full[0, 0], full[1, 1], full[2, 2], full[0, 1], full[0, 2], full[1, 2]])
        lines += [
            f'{indent}<body name="{model.names[j]}" pos="{_numbers(placement.translation)}" '
            f'quat="{_quat(placement.rotation)}"{gravcomp}>',
            f'{indent}  <joint name="{model.names[j]}" type="{kind}" axis="{_numbers(axis)}" '
            f'armature="{model.armature[model.joints[j].idx_v]:.17g}" damping="0" frictionloss="0"/>',
            f'{indent}  <inertial pos="{_numbers(inertia.lever)}" mass="{inertia.mass:.17g}" '
            f'fullinertia="{tensor}"/>',
            *(f"{indent}  {g}" for g in geoms[j]),
            *_bodies(model, j, geoms, gravcomp, depth + 1),
            f"{indent}</body>",
        ]
    return lines


def build(system: VirtualArmSystem, config: SimConfig) -> Any:
    """The MuJoCo model of the system's robot (from its MJCF file for an MJCF robot)."""
    mujoco = load_mujoco()
    robot = system.robot
    world = [geom for kind in TERM_KINDS for geom in kind.world_geoms(system)] if config.contacts else []
    if robot.mjcf_path is not None:
        return plant_model(robot, config, gravity_compensation=system.gravity_compensation, world=world)
    text = mjcf(robot, config, gravity_compensation=system.gravity_compensation, world=world)
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        raise ParameterError(f"{robot.source}: sim.plant", f"MuJoCo cannot build the robot: {exc}") from None
    order = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    if order != list(robot.model.names[1:]):  # qpos must be the model's q
        raise ParameterError(f"{robot.source}: sim.plant", "the MuJoCo twin orders the joints otherwise")
    return model


def run(
    system: VirtualArmSystem,
    config: SimConfig,
    ctrl: Controller,
    recorder: Recorder,
    progress: Callable[[float, float], None] | None,
    report_every: int,
    watch: EnergyWatch,
) -> tuple[int, int]:
    """The closed loop on MuJoCo; returns (samples written, step at which it diverged or -1)."""
    mujoco = load_mujoco()
    model = build(system, config)
    data = mujoco.MjData(model)
    qpos, dof = chain_addresses_of(system.robot.joint_names, model)
    data.qpos[qpos] = system.robot.to_angles(system.q0)
    data.qvel[:] = 0.0
    dt, steps, every = config.dt, config.steps, config.record_every
    bad = mujoco.mjtWarning.mjWARN_BADQACC

    def stages(m: Any, d: Any) -> None:  # RK4: the law at each stage's state, as our RK4 has it
        d.qfrc_applied[dof] = ctrl.torque(d.qpos[qpos], d.qvel[dof])

    k = 0
    if config.integrator == "rk4":
        mujoco.set_mjcb_control(stages)
    try:
        for step in range(steps + 1):
            q, v = data.qpos[qpos], data.qvel[dof]
            if not np.isfinite(q @ q + v @ v) or data.warning[bad].number > 0:  # MuJoCo resets a bad state
                return k, step
            tau = ctrl.step(q, v, dt)  # the state's tau; lambda held over the step, s advanced (Euler)
            watch.add(ctrl.energy(q, v), q)  # H at every step
            watch.tank_level(ctrl.tank)  # (the controller's tank paid its rise)
            fed = ctrl.clamp_work > abs(watch.start)  # the rate clamp fed the loop more than H(0)
            if step % every == 0 or step == steps or fed:
                ctrl.record(recorder, k, step * dt, q, v)
                k += 1
            if fed:
                return k, step
            if step == steps:
                break
            data.qfrc_applied[dof] = tau  # semi-implicit Euler: held over the step (the stages replace it)
            mujoco.mj_step(model, data)
            if progress is not None and (step + 1) % report_every == 0:
                progress((step + 1) * dt, config.duration)
    finally:
        mujoco.set_mjcb_control(None)
    return k, -1
