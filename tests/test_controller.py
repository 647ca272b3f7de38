"""The control law: each subsystem recomputed independently, and their sum."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import layout, random_q, robot

from virtualarm_pin.law.multiplier import Multiplier
from virtualarm_pin.model.arms import VirtualArm, fig5b_layout
from virtualarm_pin.system import VirtualArmSystem

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.mark.parametrize("name", ["planar3", "planar5", "kinova", "panda", "ur5"])
@pytest.mark.parametrize("potential", ["none", "joint_displacement", "manipulability"])
def test_sum_of_independent_subsystems_equals_the_controller(name, potential, rng):
    rob = robot(name)
    system = VirtualArmSystem.build(
        rob, layout(name, rng), potential=potential, q0=rob.to_angles(random_q(rob, rng))
    )
    controller = system.subsystem_sum()
    subsystems = controller.subsystems()
    for _ in range(5):
        q, v, lam = random_q(rob, rng), rng.normal(size=rob.dof), rng.uniform(0, 50)
        outputs = [s.torque(q, v, lam) for s in subsystems]
        total = controller.evaluate(q, v, lam)
        assert np.max(np.abs(sum(o.tau for o in outputs) - total.tau)) < 1e-12 * max(
            1, np.abs(total.tau).max()
        )
        assert np.max(np.abs(sum(o.delta for o in outputs) - total.delta)) < 1e-12 * max(
            1, np.abs(total.delta).max()
        )


@pytest.mark.parametrize("name", ["planar5", "kinova", "panda"])
def test_each_subsystem_is_eq_9_recomputed_by_hand(name, rng):
    # eq. (9)/(10) written out again from the frame's finite-difference-free pieces
    rob = robot(name)
    system = VirtualArmSystem.build(
        rob, layout(name, rng), potential="joint_displacement", q0=rob.to_angles(random_q(rob, rng))
    )
    model, data = system.model, system.model.createData()
    q, v, lam = random_q(rob, rng), rng.normal(size=rob.dof), 3.0
    pin.framesForwardKinematics(model, data, q)
    pin.computeJointJacobians(model, data, q)
    gravity = pin.computeGeneralizedGravity(model, data, q)
    theta_error = pin.difference(model, q, system.q0)
    for subsystem, arm in zip(system.subsystem_sum().subsystems(), system.resolved):
        point = arm.task_for("position")
        axes = list(point.axes)
        jac = pin.getFrameJacobian(model, data, arm.frame_id, LWA)[axes]
        force = np.diag(point.weight) @ (point.target[axes] - data.oMf[arm.frame_id].translation[axes])
        expected = (
            jac.T @ force
            - lam * (-theta_error)
            - np.diag(arm.damping.values) @ v
            + arm.gravity_share * gravity
        )
        assert np.allclose(subsystem.torque(q, v, lam).tau, expected, atol=1e-12, rtol=0)


@pytest.mark.parametrize("name", ["planar3", "kinova", "panda", "ur5"])
def test_at_target_and_rest_tau_is_gravity(name, rng):
    rob = robot(name)
    q0 = rob.to_angles(random_q(rob, rng))
    arms = [
        VirtualArm(
            name=a.name,
            at=a.at,
            target="initial",
            axes=a.axes,
            stiffness=a.stiffness,
            damping=a.damping,
            gravity_share=None,
        )
        for a in layout(name, rng)
    ]
    system = VirtualArmSystem.build(rob, arms, q0=q0, potential="joint_displacement")
    model = system.model
    gravity = pin.computeGeneralizedGravity(model, model.createData(), system.q0)
    out = system.subsystem_sum().evaluate(system.q0, np.zeros(rob.dof), lam=10.0)
    assert np.max(np.abs(out.tau - gravity)) < 1e-10
    assert out.E == pytest.approx(0.0, abs=1e-20)
    shares = [s.torque(system.q0, np.zeros(rob.dof), 10.0).tau for s in system.subsystem_sum().subsystems()]
    assert np.allclose(sum(shares), gravity, atol=1e-10)
    assert sum(g.gravity_share for g in system.resolved) == pytest.approx(1.0, abs=1e-12)


def test_given_gravity_shares_are_kept_and_the_rest_split():
    rob = robot("planar5")
    arms = fig5b_layout(rob, goal=[0.5, 1.0, 0.0])
    arms[-1] = VirtualArm(
        name="end", at="tip", target=[0.5, 1.0, 0.0], axes="xy", stiffness=40, damping=1.0, gravity_share=0.55
    )
    system = VirtualArmSystem.build(rob, arms, q0=[0.5, 0.3, 0.3, 0.3, 0.3])
    shares = [g.gravity_share for g in system.resolved]
    assert shares[-1] == 0.55 and shares[:-1] == pytest.approx([0.05] * 9)


def test_maximised_potential_flips_the_gradient_term(rng):
    rob = robot("planar3")
    arm = VirtualArm(name="end", at="tip", target="initial", axes="xy", stiffness=1, damping=1)
    up = VirtualArmSystem.build(rob, [arm], potential="manipulability", q0=[0.3, 0.5, 0.2])
    down = VirtualArmSystem.build(rob, [arm], potential="manipulability", maximize=False, q0=[0.3, 0.5, 0.2])
    zero = np.zeros(3)
    tau_up = up.subsystem_sum().evaluate(up.q0, zero, 5.0).tau
    tau_down = down.subsystem_sum().evaluate(down.q0, zero, 5.0).tau
    assert np.linalg.norm(tau_up) > 0.1 and np.allclose(tau_up, -tau_down)


def test_multiplier_law():
    mult = Multiplier(gmax=50.0, s0=0.1, alpha=1e-7, alpha_times_gprime=True)
    assert mult.value(0.0) == 25.0
    lam = mult.value(0.1)
    assert mult.slope(0.1) == pytest.approx(lam * (1 - lam / 50.0))
    # eq. (19) with alpha = 1e-7 g'(s): g'(s) cancels
    assert mult.rate(0.1, 2.0, 4.0) == pytest.approx(-1e-7 * 2.0 / 4.0)
    plain = Multiplier(gmax=50.0, alpha=0.5, alpha_times_gprime=False)
    assert plain.rate(0.1, 2.0, 4.0) == pytest.approx(-0.5 * 2.0 / (4.0 * plain.slope(0.1)))
    assert plain.rate(-800.0, 2.0, 4.0) == 0.0  # lambda has underflowed: s stops


@pytest.mark.parametrize("s", [-50.0, -5.0, 0.0, 0.3, 5.0, 36.0, 40.0, 200.0])
def test_the_slope_of_the_sigmoid_keeps_its_digits(s):
    # g'(s) = gmax e^-s / (1 + e^-s)^2, even where lambda (1 - lambda/gmax) cancels to 0
    mult = Multiplier(gmax=50.0, alpha=0.5, alpha_times_gprime=False)
    exact = 50.0 * np.exp(-abs(s)) / (1.0 + np.exp(-abs(s))) ** 2
    assert mult.slope(s) == pytest.approx(exact, rel=1e-12) and mult.slope(s) > 0
    assert mult.rate(s, 2.0, 4.0) < 0  # s still moves: lambda does not stick at gmax
