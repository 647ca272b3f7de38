"""Control quality on one plant: virtual arms against operational space control and JT-PD.

Every controller drives the same plant (Pinocchio's ABA, semi-implicit Euler, dt = 1 ms) on the
same tasks, with gains aimed at one closed-loop bandwidth (``--bandwidth``, 20 rad/s), on any
robot (``--robot erd:xarm7`` or a URDF path, ``--tip``, ``--q0``; START and TIPS hold four):

- ``virtual-arms-bandwidth``: one hand arm with ``bandwidth = 20`` (each task omega^2
  lambda_max(Lambda), a damping ratio of 1), on any robot; ``virtual-arms-bandwidth-approach-plan``
  the same reaching its target along ``approach = { plan = "joints" }`` at the joints' pace;
- on erd:panda also its hand-tuned variants: ``virtual-arms``, this library through the step
  API (one hand arm at 1200 N/m, the joint damping written below, no potential: the joint
  damping settles the null space), compiled;
  ``virtual-arms-approach`` the same with the target reached along a min-jerk approach at
  0.5 m/s peak (given 6 s on the position task); ``virtual-arms-ratio`` with its joint damping
  from a damping ratio of 1 (``damping = { ratio = 1.0 }``); ``virtual-arms-ratio-approach`` both;
- ``osc``: operational space control (Khatib; robosuite's form with the target's motion fed
  forward): F = Lambda (xddot* + kp e + kd (xdot* - xdot)), kp = omega^2, kd = 2 omega,
  tau = J^T F + g + a posture PD in the null space, projected by (I - J^T Jbar^T);
- ``jt-pd``: plain Jacobian-transpose PD, tau = J^T (K e + D (xdot* - xdot)) + g, K = 1200 N/m,
  D = 70 N s/m on the Panda, else omega^2 and 2 omega times the hand's mean operational inertia;
- ``pink``, ``mink``: differential IK followed by a joint PD, where importable (a line says so
  otherwise).

Tasks: ``position`` (20 hand targets, FK of postures drawn within 20-80 % of the joint ranges,
seeded; 5 s each: success within 1 mm, time to 1 mm for good, peak |tau|), ``unreachable`` (a
target 1.5 m away: peak |tau|, final speed), ``circle`` (10 cm at 0.5 Hz, ``--frequency``: RMS
over 10 s after 2 s of settling, joint travel) and ``far-circle`` (25 cm, partly out of reach:
peak |tau| with the feedforward and without); off the Panda both circles are placed about the
hand's start. Compute: wall time per controller call against Pinocchio's floor of a step in
the same process.

    python scripts/compare.py                 # every task, erd:panda
    python scripts/compare.py --task position --targets 5
    python scripts/compare.py --robot erd:ur5 --limits --task pose

Prints one table per task and one JSON line per controller and task.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin import VirtualArm, VirtualArmSystem, load_robot
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.limits import LimitsConfig
from virtualarm_pin.law.paths import Fixed, parse_path
from virtualarm_pin.law.plan import goal_posture, joint_caps, trapezoid_times

Q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]  # the start posture (the Panda's; --robot sets it)
DT = 1e-3  # [s]
STIFFNESS = 1200.0  # [N/m]: the hand's spring, about 20 rad/s on the Panda's hand
BANDWIDTH = 20.0  # [rad/s]: every controller's (--bandwidth): OSC's kp = BANDWIDTH^2, our bandwidth
PANDA = "erd:panda"
ROBOT = PANDA  # --robot: an example-robot-data name or a URDF path
#: Start postures away from the singular ones, by robot (another robot: --q0, or its ranges' middle).
START = {
    PANDA: Q0,
    "erd:ur5": [0.0, -1.2, 1.6, -1.8, -1.6, 0.0],
    "erd:xarm7": [0.0, 0.3, 0.0, 0.9, 0.0, 0.6, 0.0],
    "erd:z1": [0.0, 1.2, -1.2, 0.0, 0.0, 0.0],
}
#: Their hands, where the robot's own tip is not the hand.
TIPS = {PANDA: "panda_hand", "erd:ur5": "tool0", "erd:xarm7": "link7", "erd:z1": "link06"}
JOINT_DAMPING = [16.4, 16.4, 13.1, 13.1, 4.1, 3.3, 1.6]  # [N m s/rad]: the circle example's, scaled
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
Controller = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
BACKEND = "auto"  # the step API's backend (--backend)
LIMITS = False  # the joint limits (position and velocity) on our law (--limits)
HOLD = 0.0  # the posture hold's bandwidth [rad/s] on our law (--hold; 0: off)
SEED = 0  # the targets' draw (--seed): another seed, other targets
ROTATIONAL_STIFFNESS = 60.0  # [N m/rad]: the hand's rotational spring on the pose task
CIRCLE = {"center": [0.4, 0.0, 0.5], "radius": 0.1, "normal": [1.0, 0.0, 0.0], "frequency": 0.5, "start": 2.0}
#: A 25 cm circle whose far side ([0.95, 0, 0.4]) is out of the hand's reach.
FAR_CIRCLE = {
    "center": [0.7, 0.0, 0.4],
    "radius": 0.25,
    "normal": [0.0, 0.0, 1.0],
    "frequency": 0.5,
    "start": 2.0,
}


@dataclass(frozen=True)
class Target:
    """What the hand is sent to: ``spec`` as a VirtualArm's target (a point, or a path table),
    its position (3,) [m], velocity [m/s] and acceleration [m/s^2] at time t [s]."""

    spec: Any
    rotation: Any = None  # a fixed target orientation (3, 3), or None: position only

    @functools.cached_property
    def path(self) -> Any:
        spec = self.spec
        return parse_path(spec, "target") if isinstance(spec, dict) else Fixed(np.array(spec, dtype=float))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, rate = self.path.position(t)
        acceleration = np.zeros(3)
        circle = self.spec.get("circle") if isinstance(self.spec, dict) else None
        if circle is not None and t > circle["start"]:
            omega = 2.0 * math.pi * circle["frequency"]  # centripetal, once it turns
            acceleration = -(omega**2) * (x - np.array(circle["center"]))
        return x, rate, acceleration


def hand_jacobian(
    model: pin.Model, data: pin.Data, frame: int, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The hand's position (3,) [m] and linear Jacobian (3, nv) at q."""
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    return data.oMf[frame].translation.copy(), pin.getFrameJacobian(model, data, frame, LWA)[:3]


def virtual_arms(
    robot,
    target: Target,
    approach: dict[str, float] | None = None,
    damping: Any = None,
    feedforward: bool = True,
    bandwidth: float | None = None,
) -> Controller:
    """This library's law through the step API (a path target with its feedforward).

    ``bandwidth`` [rad/s]: the arm's gains from it (``bandwidth = omega``, a damping ratio of 1
    unless ``damping`` says), on any robot; else the Panda's hand-tuned 1200 N/m and 60 N m/rad.
    """
    moving = isinstance(target.spec, dict) and feedforward
    orientation = None
    if target.rotation is not None:
        orientation = pin.Quaternion(target.rotation).coeffs().tolist()
    if approach is not None and orientation is not None:
        approach = {**approach, "angular_speed": 1.0} if "speed" in approach else approach
    gains: dict[str, Any] = (
        {"bandwidth": bandwidth, "damping": damping}
        if bandwidth is not None
        else {
            "stiffness": STIFFNESS,
            "damping": JOINT_DAMPING if damping is None else damping,
            "rotational_stiffness": ROTATIONAL_STIFFNESS,
        }
    )
    arm = VirtualArm(
        "hand",
        at=robot.tip,
        target=target.spec,
        feedforward=moving,
        approach=None if moving else approach,
        orientation=orientation,
        **gains,
    )
    limits = LimitsConfig(joints=True, velocity=True) if LIMITS else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        system = VirtualArmSystem.build(robot, [arm], q0=Q0, limits=limits, hold=HOLD)
    ctrl = system.controller(backend=BACKEND)
    return lambda q, v, t: ctrl.step(q, v, DT)


def osc(robot, target: Target) -> Controller:
    """Operational space control (position) with the target's acceleration and velocity fed
    forward, and a posture PD in the null space."""
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(robot.tip)
    kp = BANDWIDTH**2
    kd, null_kp = 2.0 * BANDWIDTH, 10.0
    posture = np.array(Q0)

    def control(q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        x, J = hand_jacobian(model, data, frame, q)
        goal, rate, acceleration = target.at(t)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        Minv = np.linalg.inv(M)
        wanted = acceleration + kp * (goal - x) + kd * (rate - J @ v)
        if target.rotation is not None:  # the pose: the hand's angular rows too
            angular = pin.getFrameJacobian(model, data, frame, LWA)[3:]
            error = -pin.log3(data.oMf[frame].rotation @ target.rotation.T)
            wanted = np.concatenate([wanted, kp * error - kd * angular @ v])
            J = np.vstack([J, angular])
        Lambda = np.linalg.pinv(J @ Minv @ J.T)
        force = Lambda @ wanted
        Jbar = Minv @ J.T @ Lambda
        posture_pd = M @ (null_kp * (posture - q) - 2.0 * math.sqrt(null_kp) * v)
        null = (np.eye(model.nv) - J.T @ Jbar.T) @ posture_pd
        return J.T @ force + null + pin.computeGeneralizedGravity(model, data, q)

    return control


def jt_pd(robot, target: Target) -> Controller:
    """Plain Jacobian-transpose PD (on the error and its rate) with gravity compensation.

    On the Panda the hand-tuned 1200 N/m and 70 N s/m; elsewhere K = omega^2 m and D = 2 omega m,
    m the mean of the hand's operational inertia's diagonal at the start [kg].
    """
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(robot.tip)
    stiffness, damping = (STIFFNESS, 70.0) if ROBOT == PANDA else _bandwidth_gains(robot, frame)

    def control(q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        x, J = hand_jacobian(model, data, frame, q)
        goal, rate, _ = target.at(t)
        spring = stiffness * (goal - x) + damping * (rate - J @ v)
        return J.T @ spring + pin.computeGeneralizedGravity(model, data, q)

    return control


def _bandwidth_gains(robot, frame: int) -> tuple[float, float]:
    """(omega^2 m [N/m], 2 omega m [N s/m]), m the mean diagonal of the hand's Lambda at Q0 [kg]."""
    model, data = robot.model, robot.model.createData()
    _, J = hand_jacobian(model, data, frame, np.array(Q0))
    M = pin.crba(model, data, np.array(Q0))
    M = np.triu(M) + np.triu(M, 1).T
    mass = float(np.mean(np.diag(np.linalg.inv(J @ np.linalg.solve(M, J.T)))))
    return BANDWIDTH**2 * mass, 2.0 * BANDWIDTH * mass


def virtual_arms_approaching(robot, target: Target) -> Controller:
    """The same, a fixed target reached along a min-jerk approach at 0.5 m/s peak (a planned target)."""
    return virtual_arms(robot, target, {"speed": 0.5})


def virtual_arms_ratio(robot, target: Target) -> Controller:
    """The same with its joint damping from a damping ratio of 1 (the Python loop: not compiled yet)."""
    return virtual_arms(robot, target, damping={"ratio": 1.0})


def virtual_arms_ratio_approaching(robot, target: Target) -> Controller:
    """Both: the damping ratio of 1 and the approach at 0.5 m/s peak."""
    return virtual_arms(robot, target, {"speed": 0.5}, damping={"ratio": 1.0})


#: [rad/s]: the joint PD under pink and mink, robosuite's joint position controller:
#: tau = M(q) (w^2 e + 2 w e_dot) + g(q), each joint critically damped at w. (A diagonal PD on the
#: joints' own inertias M_jj diverges at 1 ms at this bandwidth (dt rho(M^-1 K_d) = 1.9), and
#: libfranka's example gains, tuned for the real arm's rotor inertia, do too on this model.)
JOINT_BANDWIDTH = 40.0
#: The IK's task gain at dt = 1 ms: its reference closes 2 % of the error a step, 20 rad/s.
IK_GAIN = 20.0 * DT


def ik_pd(robot, ik: Callable[[float], tuple[np.ndarray, np.ndarray]]) -> Controller:
    """A differential IK's reference (q_ref, v_ref at time t) followed by a joint PD with gravity."""
    model, data = robot.model, robot.model.createData()
    kp, kd = JOINT_BANDWIDTH**2, 2.0 * JOINT_BANDWIDTH

    def control(q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        reference, rate = ik(t)
        mass = pin.crba(model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        wanted = kp * pin.difference(model, q, reference) + kd * (rate - v)
        return mass @ wanted + pin.computeGeneralizedGravity(model, data, q)

    return control


def hand_goal(target: Target, t: float) -> pin.SE3:
    """The hand's goal placement at t (the rotation of a pose, else the identity, not weighted)."""
    rotation = np.eye(3) if target.rotation is None else target.rotation
    return pin.SE3(rotation, target.at(t)[0])


def pink_pd(robot, target: Target) -> Controller:
    """pink's differential IK (a frame task, a light posture task, its default limits: the
    model's positions and velocities; QP solver daqp) integrated on its own reference, followed
    by the joint PD."""
    import pink
    from pink.tasks import FrameTask, PostureTask

    model = robot.model
    configuration = pink.Configuration(model, model.createData(), np.array(Q0))
    frame = FrameTask(
        robot.tip,
        position_cost=1.0,
        orientation_cost=0.0 if target.rotation is None else 0.5,
        gain=IK_GAIN,
        lm_damping=1e-3,
    )
    posture = PostureTask(cost=1e-3, gain=IK_GAIN)
    posture.set_target(np.array(Q0))

    def ik(t: float) -> tuple[np.ndarray, np.ndarray]:
        frame.set_target(hand_goal(target, t))
        rate = pink.solve_ik(configuration, [frame, posture], DT, solver="daqp", safety_break=False)
        configuration.integrate_inplace(rate, DT)
        return configuration.q.copy(), rate

    return ik_pd(robot, ik)


def mujoco_twin(robot) -> Any:
    """The robot as a MuJoCo model for mink: the plant's MJCF with the joint ranges and a site at the hand."""
    import mujoco

    from virtualarm_pin.config import SimConfig
    from virtualarm_pin.plants.mujoco import mjcf

    model = robot.model
    text = mjcf(robot, SimConfig(dt=DT))
    lower, upper = robot.limits()
    for j, name in enumerate(model.names[1:]):
        text = text.replace(f'<joint name="{name}"', f'<joint name="{name}" range="{lower[j]} {upper[j]}"', 1)
    frame = model.frames[model.getFrameId(robot.tip)]
    body = f'<body name="{model.names[frame.parentJoint]}"'
    head, tail = text.split(body, 1)
    tag_end = tail.index(">") + 1
    quat = pin.Quaternion(frame.placement.rotation)
    site = (
        f'<site name="{robot.tip}" pos="{" ".join(map(str, frame.placement.translation))}" '
        f'quat="{quat.w} {quat.x} {quat.y} {quat.z}"/>'
    )
    return mujoco.MjModel.from_xml_string(head + body + tail[:tag_end] + site + tail[tag_end:])


def mink_pd(robot, target: Target) -> Controller:
    """mink's differential IK on the robot's MuJoCo twin (a frame task at the hand's site, a light
    posture task, the model's position and velocity limits; daqp), followed by the joint PD."""
    import mink

    twin = mujoco_twin(robot)
    configuration = mink.Configuration(twin)
    configuration.update(np.array(Q0))
    frame = mink.FrameTask(
        robot.tip,
        "site",
        position_cost=1.0,
        orientation_cost=0.0 if target.rotation is None else 0.5,
        gain=IK_GAIN,
        lm_damping=1e-3,
    )
    posture = mink.PostureTask(twin, cost=1e-3, gain=IK_GAIN)
    posture.set_target(np.array(Q0))
    speeds = dict(zip(robot.model.names[1:], robot.model.velocityLimit))  # the URDF's, as pink takes them
    limits = [mink.ConfigurationLimit(twin), mink.VelocityLimit(twin, speeds)]

    def ik(t: float) -> tuple[np.ndarray, np.ndarray]:
        goal = hand_goal(target, t)
        frame.set_target(
            mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(goal.rotation), goal.translation)
        )
        rate = mink.solve_ik(configuration, [frame, posture], DT, "daqp", limits=limits)
        configuration.integrate_inplace(rate, DT)
        return configuration.q.copy(), rate

    return ik_pd(robot, ik)


def virtual_arms_ratio_planned(robot, target: Target) -> Controller:
    """The ratio with the approach planned through the joints (``plan = "joints"``, law/plan.py)."""
    return virtual_arms(robot, target, {"speed": 0.5, "plan": "joints"}, damping={"ratio": 1.0})


def virtual_arms_bandwidth(robot, target: Target) -> Controller:
    """One bandwidth (``bandwidth = 20``): the gains from the hand's operational inertia, ratio 1."""
    return virtual_arms(robot, target, bandwidth=BANDWIDTH)


def virtual_arms_bandwidth_planned(robot, target: Target) -> Controller:
    """One bandwidth, the approach planned through the joints (``plan = "joints"``), as fast as
    half the joints' velocity and acceleration limits allow (no point speed given)."""
    return virtual_arms(robot, target, {"plan": "joints"}, bandwidth=BANDWIDTH)


CONTROLLERS = {
    "virtual-arms-bandwidth": virtual_arms_bandwidth,
    "virtual-arms-bandwidth-approach-plan": virtual_arms_bandwidth_planned,
    "virtual-arms": virtual_arms,
    "virtual-arms-approach": virtual_arms_approaching,
    "virtual-arms-ratio": virtual_arms_ratio,
    "virtual-arms-ratio-approach": virtual_arms_ratio_approaching,
    "virtual-arms-ratio-approach-plan": virtual_arms_ratio_planned,
    "osc": osc,
    "jt-pd": jt_pd,
    "pink": pink_pd,
    "mink": mink_pd,
}
#: The controllers that need a package this project does not depend on.
OPTIONAL = {"pink": "pink", "mink": "mink"}
#: Our variants with the Panda's hand-tuned gains (1200 N/m, 60 N m/rad; the diagonal damping's
#: seven values): on another robot only the bandwidth's run.
PANDA_TUNED = [n for n in CONTROLLERS if n.startswith("virtual-arms") and "bandwidth" not in n]
#: How long each position run lasts [s]: an approach spends its first second or so on the way.
POSITION_S = {
    f"virtual-arms-{v}": 6.0
    for v in ("approach", "ratio-approach", "ratio-approach-plan", "bandwidth-approach-plan")
}


def run(
    robot, make: Callable, target: Callable[[float], np.ndarray], duration: float
) -> dict[str, np.ndarray]:
    """One run on the plant: the hand's error (T,) [m], |tau| peak per step (T,), speed (T,), the
    joints' travel per step (T,) [rad], and the farthest past a position limit [rad] and the
    largest |v_j| / its velocity limit [-]."""
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(robot.tip)
    control = make(robot, target)
    q, v = np.array(Q0), np.zeros(model.nv)
    steps = round(duration / DT)
    lower, upper = robot.limits()
    error, angle, peak, speed, travel = (np.empty(steps) for _ in range(5))
    past = 0.0  # the farthest any joint went past a position limit [rad]
    fastest = 0.0  # the largest |v_j| / v_max,j
    for k in range(steps):
        t = k * DT
        tau = control(q, v, t)
        pin.framesForwardKinematics(model, data, q)
        error[k] = np.linalg.norm(data.oMf[frame].translation - target.at(t)[0])
        if target.rotation is not None:
            angle[k] = np.linalg.norm(pin.log3(data.oMf[frame].rotation @ target.rotation.T))
        peak[k], speed[k], travel[k] = np.abs(tau).max(), np.abs(v).max(), DT * np.abs(v).sum()
        if not np.all(np.isfinite(tau)) or not np.all(np.isfinite(q)) or speed[k] > 1e3:
            error[k:], angle[k:], peak[k:], speed[k:], travel[k:] = np.nan, np.nan, np.nan, np.nan, np.nan
            break
        past = max(past, float(np.max(np.maximum(lower - q, q - upper))))
        fastest = max(fastest, float(np.max(np.abs(v) / model.velocityLimit)))
        v = v + DT * pin.aba(model, data, q, v, tau)
        q = pin.integrate(model, q, DT * v)
    if target.rotation is None:
        angle[:] = 0.0
    return {
        "error": error,
        "angle": angle,
        "peak": peak,
        "speed": speed,
        "travel": travel,  # sum_j |v_j| dt of each step [rad]
        "past": past,
        "fastest": fastest,
    }


def targets(robot, count: int, seed: int = 0, rotations: bool = False) -> list[Any]:
    """Hand positions (or poses) of postures drawn within 20-80 % of the joint ranges (seeded)."""
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(robot.tip)
    lower, upper = robot.limits()
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        q = lower + (upper - lower) * rng.uniform(0.2, 0.8, size=model.nq)
        pin.framesForwardKinematics(model, data, q)
        placement = data.oMf[frame]
        out.append(
            (placement.translation.copy(), placement.rotation.copy())
            if rotations
            else placement.translation.copy()
        )
    return out


def settled_at(error: np.ndarray, within: float = 1e-3, angle=None, within_angle: float = 0.01) -> float:
    """The time from which the error stays below ``within`` [m] (and the angle below
    ``within_angle`` [rad]) [s] (NaN: never)."""
    inside = error < within
    if angle is not None:
        inside &= angle < within_angle
    above = np.flatnonzero(~inside)
    if above.size == 0:
        return 0.0
    if above[-1] == len(error) - 1:
        return math.nan
    return float((above[-1] + 1) * DT)


def limit_bound(robot, goals: list[Any]) -> float:
    """The median time [s] the straight joint path to each goal's nearest posture found (our plan's
    goal posture) takes at the joints' full velocity and effort limits: what a run within the
    limits cannot beat along that path (another posture might be nearer; none of 40 seeds was)."""
    model, frame, q0 = robot.model, robot.model.getFrameId(robot.tip), np.array(Q0)
    lower, upper = robot.limits()
    bounds = (np.maximum(lower, -2 * np.pi), np.minimum(upper, 2 * np.pi))
    times = []
    for position, rotation in goals:
        try:
            goal = goal_posture(model, frame, q0, bounds, position, rotation, [0, 1, 2], "goal")
        except ParameterError:
            continue
        rate, acceleration = joint_caps(model, q0, goal, 1.0)
        times.append(float(trapezoid_times(np.array([1.0]), rate, acceleration)[0]))
    return round(float(np.median(times)), 3) if times else math.nan


def position_task(robot, names: list[str], count: int, pose: bool = False) -> list[dict]:
    """Step targets (positions, or poses within 1 mm and 0.01 rad): success, time, peak |tau|."""
    rows = []
    goals = targets(robot, count, seed=SEED, rotations=pose)
    bound = {"limit_bound_median_s": limit_bound(robot, goals if pose else [(g, None) for g in goals])}
    for name in names:
        times, peaks, successes, past, diverged, missed, fastest = [], [], 0, 0, 0, [], 0.0
        refused = []  # the targets whose system was refused when built (a plan that finds no posture)
        for index, goal in enumerate(goals):
            target = Target(goal[0].tolist(), goal[1]) if pose else Target(goal.tolist())
            duration = POSITION_S.get(name, 5.0) + (3.0 if pose else 0.0)
            try:
                out = run(robot, CONTROLLERS[name], target, duration)
            except ParameterError as exc:
                refused.append(index)
                missed.append(index)
                times.append(math.nan)
                print(f"({name}, target {index}: refused when built: {exc})")
                continue
            when = settled_at(out["error"], angle=out["angle"] if pose else None)
            successes += when == when
            if when != when:
                missed.append(index)
            times.append(when)
            peaks.append(np.nanmax(out["peak"]))
            past += out["past"] > 1e-6
            fastest = max(fastest, out["fastest"])
            diverged += bool(np.isnan(out["error"][-1]))
        finite = [t for t in times if t == t]
        peaks = peaks or [math.nan]
        rows.append(
            {
                "task": "pose" if pose else "position",
                "controller": name,
                "success": f"{successes}/{count}",
                "time_median_s": round(float(np.median(finite)), 3) if finite else math.nan,
                "time_max_s": round(max(finite), 3) if finite else math.nan,
                "peak_tau_median_Nm": round(float(np.median(peaks)), 1),
                "peak_tau_max_Nm": round(float(np.max(peaks)), 1),
                "past_a_limit": past,
                "velocity_over_limit_max": round(fastest, 3),  # the largest |v_j| / v_max,j of all runs
                "diverged": diverged,
                "missed": missed,  # which targets (their index among the 20)
                **bound,
                **({"refused": refused} if refused else {}),
            }
        )
    return rows


def unreachable_task(robot, names: list[str]) -> list[dict]:
    rows = []
    for name in names:
        if name.endswith("-plan"):  # a plan to where no posture reaches is refused when it is built
            continue
        out = run(robot, CONTROLLERS[name], Target([1.5, 0.0, 0.5]), 5.0)
        rows.append(
            {
                "task": "unreachable",
                "controller": name,
                "peak_tau_Nm": round(float(np.nanmax(out["peak"])), 1),
                "final_speed_rad_s": round(float(out["speed"][-1]), 4),
            }
        )
    return rows


def circle_task(robot, names: list[str]) -> list[dict]:
    own = least_norm_travel(robot, Target({"circle": CIRCLE}))
    rows = []
    for name in names:
        out = run(robot, CONTROLLERS[name], Target({"circle": CIRCLE}), 12.0)
        turning = round(2.0 / DT)
        tracking = out["error"][turning:]
        rows.append(
            {
                "task": "circle",
                "controller": name,
                "frequency_hz": CIRCLE["frequency"],
                "rms_mm": round(float(np.sqrt(np.nanmean(tracking**2))) * 1000, 3),
                "max_mm": round(float(np.nanmax(tracking)) * 1000, 3),
                "joint_travel_rad": round(float(np.nansum(out["travel"][turning:])), 2),  # in the 10 s
                "travel_per_own": round(float(np.nansum(out["travel"][turning:])) / own, 2),
                "past_a_limit": int(out["past"] > 1e-6),
                "fastest_per_limit": round(out["fastest"], 3),  # the largest |v_j| / v_max,j
            }
        )
    return rows


def least_norm_travel(robot, target: Target, duration: float = 12.0, settle: float = 2.0) -> float:
    """The task's own joint travel [rad]: the hand kept on the path kinematically by the least-norm
    rates, theta_dot = J^+ (x_dot* + 10 (x* - x)), from the start posture; sum_j |theta_dot_j| dt
    after ``settle`` s (the circle rows' window)."""
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId(robot.tip)
    q, travel = np.array(Q0), 0.0
    for k in range(round(duration / DT)):
        x, jacobian = hand_jacobian(model, data, frame, q)
        goal, rate, _ = target.at(k * DT)
        velocity = np.linalg.pinv(jacobian, rcond=1e-6) @ (rate + 10.0 * (goal - x))
        if k * DT >= settle:
            travel += DT * float(np.abs(velocity).sum())
        q = pin.integrate(model, q, DT * velocity)
    return travel


def far_circle_task(robot, names: list[str]) -> list[dict]:
    """The circle passing out of reach: peak |tau| once it turns, with the feedforward and without."""
    rows = []
    for name in names:
        if not name.startswith("virtual-arms") or "approach" in name:
            continue
        damping = {"ratio": 1.0} if "ratio" in name else None
        bandwidth = BANDWIDTH if "bandwidth" in name else None
        peaks = {}
        for feedforward in (True, False):

            def make(robot, target, feedforward=feedforward):
                return virtual_arms(
                    robot, target, damping=damping, feedforward=feedforward, bandwidth=bandwidth
                )

            out = run(robot, make, Target({"circle": FAR_CIRCLE}), 8.0)
            peaks[feedforward] = float(np.nanmax(out["peak"][round(FAR_CIRCLE["start"] / DT) :]))
        rows.append(
            {
                "task": "far-circle",
                "controller": name,
                "peak_tau_feedforward_Nm": round(peaks[True], 1),
                "peak_tau_without_Nm": round(peaks[False], 1),
                "ratio": round(peaks[True] / peaks[False], 2),
            }
        )
    return rows


def compute_task(robot, names: list[str], calls: int = 2000) -> list[dict]:
    """Wall time per controller call against Pinocchio's floor of a step (best of 3)."""
    model, data = robot.model, robot.model.createData()
    q, v, tau = np.array(Q0), np.zeros(model.nv), np.zeros(model.nv)

    def floor() -> None:
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.computeGeneralizedGravity(model, data, q)
        pin.aba(model, data, q, v, tau)

    def best(function: Callable[[], object]) -> float:
        times = []
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(calls):
                function()
            times.append((time.perf_counter() - start) / calls)
        return min(times)

    base = best(floor)
    rows = []
    for name in names:
        control = CONTROLLERS[name](robot, Target([0.4, 0.2, 0.5]))
        cost = best(lambda c=control: c(q, v, 0.0))
        rows.append(
            {
                "task": "compute",
                "controller": name,
                "us": round(cost * 1e6, 2),
                "x_floor": round(cost / base, 2),
            }
        )
    return rows


def robot_circles(robot) -> None:
    """CIRCLE and FAR_CIRCLE about another robot's hand: the 10 cm circle centred on its start, the
    25 cm one 0.3 m further out (horizontally), so its far side passes beyond where it starts."""
    global CIRCLE, FAR_CIRCLE
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, np.array(Q0))
    start = data.oMf[model.getFrameId(robot.tip)].translation.copy()
    out = np.array([start[0], start[1], 0.0])
    out = out / (np.linalg.norm(out) or 1.0)
    CIRCLE = {**CIRCLE, "center": start.tolist()}
    FAR_CIRCLE = {**FAR_CIRCLE, "center": (start + 0.3 * out).tolist()}


def load(args: argparse.Namespace):
    """The robot of --robot with its hand and start posture (Q0); the circles about it."""
    global ROBOT, Q0
    ROBOT = args.robot
    robot = load_robot(ROBOT, tip=args.tip or TIPS.get(ROBOT))
    lower, upper = robot.limits()
    middle = np.where(np.isfinite(lower) & np.isfinite(upper), 0.5 * (lower + upper), 0.0)
    Q0 = args.q0 or START.get(ROBOT, middle.tolist())
    if ROBOT != PANDA:
        robot_circles(robot)
    return robot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--task",
        action="append",
        choices=["position", "pose", "unreachable", "circle", "far-circle", "compute"],
    )
    parser.add_argument("--robot", default=PANDA, help="an example-robot-data name (erd:ur5) or a URDF path")
    parser.add_argument("--tip", help="the hand's frame (default: the robot's hand in TIPS, else its tip)")
    parser.add_argument("--q0", type=float, nargs="+", help="the start posture [rad] (default: START's)")
    parser.add_argument(
        "--bandwidth", type=float, default=20.0, help="[rad/s] every controller's (default 20)"
    )
    parser.add_argument("--frequency", type=float, default=0.5, help="the 10 cm circle's [Hz] (default 0.5)")
    parser.add_argument("--limits", action="store_true", help="our law with [limits] joints and velocity on")
    parser.add_argument("--hold", type=float, default=0.0, help="[rad/s] our posture hold's (0: off)")
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="the targets' draw (0: the documented tables)")
    parser.add_argument("--backend", choices=["auto", "native", "python"], default="auto")
    parser.add_argument("--controller", action="append", choices=list(CONTROLLERS))
    args = parser.parse_args()
    global BACKEND, LIMITS, SEED, BANDWIDTH, HOLD
    BACKEND, LIMITS, SEED, BANDWIDTH = args.backend, args.limits, args.seed, args.bandwidth
    HOLD = args.hold
    robot = load(args)
    global CIRCLE
    CIRCLE = {**CIRCLE, "frequency": args.frequency}
    names = args.controller or [n for n in CONTROLLERS if ROBOT == PANDA or n not in PANDA_TUNED]
    for name, package in OPTIONAL.items():
        try:
            __import__(package)
        except ImportError:
            if name in names:
                names.remove(name)
                print(f"({package} is not installed: its rows are left out; pip install pin-pink mink daqp)")
    tasks = args.task or ["position", "pose", "unreachable", "circle", "far-circle", "compute"]
    print(f"{ROBOT}, hand {robot.tip!r}, q0 = {np.round(Q0, 3).tolist()}, bandwidth {BANDWIDTH:g} rad/s")
    for task in tasks:
        rows = run_task(task, robot, names, args.targets)
        keys = [k for k in rows[0] if k != "task"]
        print(f"\n{task}:")
        print(" | ".join(keys))
        for row in rows:
            print(" | ".join(str(row[k]) for k in keys))
        for row in rows:
            print(json.dumps({"robot": ROBOT, "limits": LIMITS, "seed": SEED} | row))


def run_task(task: str, robot, names: list[str], targets: int) -> list[dict]:
    """One task's rows, one per controller."""
    if task in ("position", "pose"):
        return position_task(robot, names, targets, pose=task == "pose")
    if task == "unreachable":
        return unreachable_task(robot, names)
    if task == "circle":
        return circle_task(robot, names)
    if task == "far-circle":
        return far_circle_task(robot, names)
    return compute_task(robot, names)


if __name__ == "__main__":
    main()
