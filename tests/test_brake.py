"""The velocity brake: every joint within its velocity limit, and only energy taken.

Issue 34: on erd:panda with ``damping = { ratio = 1 }`` and ``[limits] joints = true, velocity =
true``, 20 pose targets ran past a velocity limit in every run, up to 24x (the drag past the
limit was too weak on the light wrist). The brake is an implicit damping of the step that would
pass them: checked here against an independent solution of its complementarity problem, and in
runs on both loops and on MuJoCo.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_q, robot, runs_agree

from virtualarm_pin.exceptions import ParameterError, StabilityWarning
from virtualarm_pin.law.brake import VelocityBrake, brake_forces
from virtualarm_pin.law.feedforward import velocity_limits
from virtualarm_pin.scenario import Scenario

Q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]


def enumerated(free: np.ndarray, limit: np.ndarray, response: np.ndarray) -> np.ndarray:
    """The brake's forces by trying every pattern of joints at +limit, -limit or free (3^nv)."""
    n = len(free)
    for pattern in itertools.product((0, 1, -1), repeat=n):
        side = np.array(pattern, dtype=float)
        on = side != 0
        force = np.zeros(n)
        if on.any():
            force[on] = np.linalg.solve(response[np.ix_(on, on)], free[on] - side[on] * limit[on])
        after = free - response @ force
        inside = np.all(np.abs(after[~on]) <= limit[~on] * (1 + 1e-9))
        if inside and np.all(force[on] * side[on] >= -1e-9):
            return force
    raise AssertionError("no pattern solves it")


def test_the_brakes_forces_are_the_one_solution_and_only_take_energy(rng):
    """Projected Gauss-Seidel against enumeration, at random postures, velocities and torques."""
    model = robot("panda").model
    data = model.createData()
    limit = velocity_limits(model)
    braked = 0
    for _ in range(30):
        q = pin.randomConfiguration(model)
        v, tau = rng.normal(size=model.nv) * limit * 0.8, rng.normal(size=model.nv) * 100.0
        free = v + 1e-3 * pin.aba(model, data, q, v, tau)
        inverse = pin.computeMinverse(model, data, q)
        response = 1e-3 * (np.triu(inverse) + np.triu(inverse, 1).T)
        force = brake_forces(free, limit, response)
        after = free - response @ force
        assert np.all(np.abs(after) <= limit * (1 + 1e-6)), np.abs(after) / limit
        assert np.all(force * after >= -1e-12)  # each joint's brake resists its motion: f . v+ >= 0
        np.testing.assert_allclose(force, enumerated(free, limit, response), atol=1e-6 * np.abs(force).max())
        braked += bool(np.any(force))
    assert braked >= 20  # the draws do reach the limits


def test_the_brake_is_the_motors_torque_the_plant_steps_within_the_limits(rng):
    model = robot("panda").model
    data = model.createData()
    brake = VelocityBrake(model, velocity_limits(model))
    for _ in range(10):
        q = random_q(robot("panda"), rng)
        v, tau = rng.normal(size=model.nv), rng.normal(size=model.nv) * 200.0
        braked = brake.apply(q, v, tau, 1e-3)
        after = v + 1e-3 * pin.aba(model, data, q, v, braked)
        assert np.all(np.abs(after) <= brake.limit * (1 + 1e-6))
        assert (braked - tau) @ after <= 1e-12  # power of the brake <= 0
    calm = np.zeros(model.nv)
    assert np.array_equal(brake.apply(np.array(Q0), calm, calm, 1e-3), calm)  # nothing to brake


def pose_scenario(
    goal: pin.SE3, *, plant: str = "pinocchio", backend: str = "auto", approach=None
) -> Scenario:
    arm = {
        "name": "hand",
        "at": "panda_hand",
        "target": goal.translation.tolist(),
        "orientation": pin.Quaternion(goal.rotation).coeffs().tolist(),
        "stiffness": 1200.0,  # scripts/compare.py's gains
        "rotational_stiffness": 60.0,
        "damping": {"ratio": 1.0},
    }
    if approach is not None:
        arm["approach"] = approach
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
            "initial": {"q": Q0},
            "arms": [arm],
            "limits": {"joints": True, "velocity": True},
            "sim": {"duration": 9.0, "plant": plant, "backend": backend, "record_every": 1},
        }
    )


def poses(count: int, seed: int = 0) -> list[pin.SE3]:
    """The hand's poses at postures drawn within 20-80 % of the joint ranges (scripts/compare.py's)."""
    rob = robot("panda")
    model, data = rob.model, rob.model.createData()
    lower, upper = rob.limits()
    rng = np.random.default_rng(seed)
    frame = model.getFrameId("panda_hand")
    out = []
    for _ in range(count):
        pin.framesForwardKinematics(
            model, data, lower + (upper - lower) * rng.uniform(0.2, 0.8, size=model.nq)
        )
        out.append(data.oMf[frame].copy())
    return out


def fastest(result) -> float:
    """The largest |v_j| / its velocity limit over the run."""
    return float(np.max(np.abs(result.v) / np.array(result.meta["velocity_limits"])))


#: scripts/compare.py's planned approach (with the feedforward on: the acceleration of a ratio's
#: reference motion in M's metric; in B's, one of the 20 ended 3.5 mm short, its elbow drifted)
PLANNED = {"speed": 0.5, "angular_speed": 1.0, "plan": "joints"}


def test_twenty_poses_keep_within_their_velocity_limits_and_the_planned_reach_all():
    """No joint above 1.05x its limit in any run, jumped to or planned; planned, 20/20 within
    1 mm and 0.01 rad; no divergence; H certifies the jumped runs (the brake takes energy only)."""
    jumped, planned, reached = [], [], 0
    for goal in poses(20):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", StabilityWarning)
            direct = pose_scenario(goal, backend="native").run()
            plan = pose_scenario(goal, backend="native", approach=PLANNED).run()
        jumped.append(fastest(direct))
        planned.append(fastest(plan))
        assert direct.meta["certified"] is True, direct.meta["not_certified_because"]
        assert not direct.summary().kinds.get("beyond_velocity")
        reached += plan.final_errors()[0] < 1e-3 and plan.R_err[-1, 0] < 0.01
    assert max(jumped) <= 1.05 and max(planned) <= 1.05, (jumped, planned)
    assert min(jumped) > 0.99  # the jumps do reach their limits: the brake holds them
    assert reached == 20


def test_both_loops_brake_alike_and_mujoco_holds_the_limits_too():
    goal = poses(1, seed=3)[0]
    scenario = pose_scenario(goal)
    scenario.data["sim"]["duration"] = 0.3
    system = Scenario.from_dict(scenario.data).build()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        python, _ = runs_agree(system, 1e-7, duration=0.3, dt=1e-3)
    assert fastest(python) == pytest.approx(1.0, abs=1e-6)  # braked on its limit
    pytest.importorskip("mujoco", reason="MuJoCo is the optional extra virtualarm_pin[mujoco]")
    scenario.data["sim"]["plant"] = "mujoco"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        on_mujoco = Scenario.from_dict(scenario.data).run()
    assert 0.99 < fastest(on_mujoco) <= 1.05


def test_rk4_with_velocity_limits_is_refused_in_one_line():
    scenario = pose_scenario(poses(1)[0])
    scenario.data["sim"]["integrator"] = "rk4"
    with pytest.raises(
        ParameterError, match=r"limits\.velocity: the velocity brake holds a semi_implicit_euler step"
    ):
        Scenario.from_dict(scenario.data).run()
