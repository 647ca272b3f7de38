"""Closed-loop physics: targets reached, least-squares equilibria, H never rises."""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import robot
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from virtualarm_pin.exceptions import SimulationDiverged, StabilityWarning
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.model.planar import planar_urdf
from virtualarm_pin.model.robot import load_robot
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.simulation import check_step, simulate
from virtualarm_pin.system import VirtualArmSystem


def test_fig5a_redundant_case_reaches_every_target():
    # two arms (joint 3 and the tip), l*n = 4 < m = 5: both reach the common goal
    scenario = Scenario.load("paper:fig5a")
    result = scenario.run()
    assert np.all(result.final_errors() < 0.01)
    goal = np.array(scenario.data["arms"][0]["target"])
    assert np.allclose(result.X[-1, :, :2], goal[:2], atol=0.01)


def test_over_constrained_layout_settles_at_the_weighted_least_squares_point():
    # planar3 with arms at joint 2, joint 3 and the tip: l*n = 6 > m = 3
    rob = robot("planar3")
    arms = [
        VirtualArm(
            name="j2", at="joint:joint2", target=[0.0, 1.0, 0.0], axes="xy", stiffness=[50, 20], damping=5.0
        ),
        VirtualArm(
            name="j3", at="joint:joint3", target=[-1.0, 1.5, 0.0], axes="xy", stiffness=30, damping=5.0
        ),
        VirtualArm(name="end", at="tip", target=[0.5, 0.5, 0.0], axes="xy", stiffness=[80, 60], damping=5.0),
    ]
    system = VirtualArmSystem.build(rob, arms, q0=[0.3, 0.5, 0.4])
    result = simulate(system, duration=30.0, dt=1e-3)
    q_end = rob.to_q(result.q[-1])
    out = system.subsystem_sum().evaluate(q_end, np.zeros(3), 0.0)
    start = system.subsystem_sum().evaluate(system.q0, np.zeros(3), 0.0)
    assert np.max(np.abs(result.v[-1])) < 1e-6
    # at the least-squares point the gradient of E, -sum J^T W e = -delta, vanishes ...
    assert np.linalg.norm(out.delta) < 1e-6 * np.linalg.norm(start.delta)
    # ... while the targets are not all reached (E > 0), and E is a local minimum there
    assert out.E > 0.1
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = pin.integrate(system.model, q_end, rng.normal(scale=1e-3, size=3))
        assert system.subsystem_sum().evaluate(q, np.zeros(3), 0.0).E >= out.E


def test_gravity_is_compensated_the_arm_does_not_sag():
    rob = load_robot("planar3", gravity=[0.0, -9.81, 0.0])  # gravity in the plane of motion
    arms = [
        VirtualArm(name=f"a{i}", at=at, target="initial", axes="xy", stiffness=50, damping=3.0)
        for i, at in enumerate(["joint:joint2", "link:link3@0.5", "tip"])
    ]
    system = VirtualArmSystem.build(rob, arms, q0=[0.4, 0.3, -0.2])
    result = simulate(system, duration=1.0, dt=1e-3)
    assert np.max(np.abs(result.q - result.q[0])) < 1e-10
    assert np.max(np.abs(result.tau[0])) > 1.0  # gravity torque is really there


def test_continuous_joints_are_recorded_unwrapped():
    # joint 1 of the Kinova is continuous; it starts at 3.0 rad and is pulled past pi
    rob = robot("kinova")
    q0 = [3.0, 2.0, 2.0, 0.0, 2.0, 0.0]
    data = rob.model.createData()
    pin.framesForwardKinematics(rob.model, data, rob.to_q([3.5, 2.0, 2.0, 0.0, 2.0, 0.0]))
    goal = data.oMf[rob.model.getFrameId(rob.tip)].translation
    arm = VirtualArm(
        name="end",
        at=rob.tip,
        target=list(goal),
        axes="xyz",
        stiffness=200.0,
        damping=[2.0, 2.0, 1.0, 0.05, 0.05, 0.05],
    )
    system = VirtualArmSystem.build(rob, [arm], q0=q0)
    result = simulate(system, duration=3.0, dt=min(1e-3, check_step(system, 1.0).safe_dt))
    assert np.allclose(result.q[0], q0)
    assert np.max(np.abs(np.diff(result.q[:, 0]))) < 0.1  # no 2 pi jump
    assert result.q[:, 0].max() > np.pi  # it did cross


def test_record_every_keeps_a_subset_without_changing_the_dynamics():
    scenario = Scenario.load("paper:fig3a")
    system = scenario.build()
    full = simulate(system, duration=0.5, dt=1e-3)
    sparse = simulate(system, duration=0.5, dt=1e-3, record_every=7)
    assert len(sparse.t) == 500 // 7 + 2 and sparse.t[-1] == pytest.approx(0.5)
    assert np.array_equal(sparse.q[:-1], full.q[::7]) and np.array_equal(sparse.q[-1], full.q[-1])


def test_rk4_and_euler_agree_as_dt_shrinks():
    system = Scenario.load("paper:fig3b").build()
    rk4 = simulate(system, duration=0.5, dt=1e-3, integrator="rk4")
    euler = simulate(system, duration=0.5, dt=1e-4, record_every=10)
    fine = simulate(system, duration=0.5, dt=2.5e-4, integrator="rk4", record_every=4)
    assert np.max(np.abs(rk4.q - fine.q)) < 1e-6  # fourth order
    assert np.max(np.abs(euler.q - fine.q)) < 5e-3  # first order


def test_divergence_stops_with_the_samples_before_it():
    rob = robot("planar5")
    arm = VirtualArm(
        name="end", at="tip", target=[0.5, 1.0, 0.0], axes="xy", stiffness=100, damping=[50, 50, 50, 50, 50]
    )
    system = VirtualArmSystem.build(rob, [arm], q0=[0.3] * 5)
    assert check_step(system, 0.01).product > 2
    with warnings.catch_warnings(record=True) as caught, pytest.raises(SimulationDiverged) as info:
        warnings.simplefilter("always")
        simulate(system, duration=50.0, dt=0.01)
    assert any(issubclass(w.category, StabilityWarning) and "use dt <=" in str(w.message) for w in caught)
    partial = info.value.result
    assert 1 < len(partial.t) < 5001 and partial.meta["status"] == "diverged"
    assert np.all(np.isfinite(partial.q)) and "diverged at t =" in str(info.value)


def test_safe_dt_of_the_check_is_stable():
    rob = robot("planar5")
    arm = VirtualArm(
        name="end", at="tip", target=[0.5, 1.0, 0.0], axes="xy", stiffness=100, damping=[50, 50, 50, 50, 50]
    )
    system = VirtualArmSystem.build(rob, [arm], q0=[0.3] * 5)
    check = check_step(system, 0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error", StabilityWarning)
        result = simulate(system, duration=1.0, dt=check.safe_dt)
    assert result.summary().H_max_rise < 1e-3


@st.composite
def damped_setups(draw):
    links = draw(st.integers(2, 5))
    lengths = draw(st.lists(st.floats(0.2, 1.0), min_size=links, max_size=links))
    masses = draw(st.lists(st.floats(0.2, 2.0), min_size=links, max_size=links))
    q0 = draw(st.lists(st.floats(-2.0, 2.0), min_size=links, max_size=links))
    n_arms = draw(st.integers(1, 3))
    arms = []
    for i in range(n_arms):
        link = draw(st.integers(1, links))
        fraction = draw(st.floats(0.0, 1.0))
        target = draw(st.lists(st.floats(-2.0, 2.0), min_size=2, max_size=2))
        arms.append(
            VirtualArm(
                name=f"a{i}",
                at=f"link:link{link}@{fraction}",
                target=[*target, 0.0],
                axes="xy",
                stiffness=draw(st.lists(st.floats(1.0, 300.0), min_size=2, max_size=2)),
                damping=draw(st.lists(st.floats(0.5, 30.0), min_size=links, max_size=links)),
            )
        )
    if draw(st.booleans()):  # an oriented arm: the tip frame turned toward a random angle about z
        angle = draw(st.floats(-3.1, 3.1))
        arms.append(
            VirtualArm(
                name="oriented",
                at="tip",
                target="initial",
                axes="xy",
                stiffness=draw(st.floats(1.0, 100.0)),
                damping=draw(st.lists(st.floats(0.5, 30.0), min_size=links, max_size=links)),
                orientation=[0.0, 0.0, float(np.sin(angle / 2)), float(np.cos(angle / 2))],
                rotational_stiffness=draw(st.floats(0.5, 50.0)),
                rotation_axes=draw(st.sampled_from(["z", "xyz"])),
            )
        )
    potential = draw(st.sampled_from(["none", "joint_displacement"]))
    gmax = draw(st.floats(1.0, 100.0))
    return planar_urdf("random", lengths=lengths, masses=masses), q0, arms, potential, gmax


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(damped_setups())
def test_energy_function_never_rises(setup):
    urdf, q0, arms, potential, gmax = setup
    from virtualarm_pin.law.multiplier import Multiplier

    system = VirtualArmSystem.build(
        load_robot(urdf),
        arms,
        q0=q0,
        potential=potential,
        multiplier=Multiplier(gmax=gmax, s0=0.0, alpha=0.5, alpha_times_gprime=False),
    )
    dt = min(1e-3, 0.1 / check_step(system, 1.0).rho)
    result = simulate(system, duration=min(1.0, 10_000 * dt), dt=dt)
    # eq. (11): H is non-increasing up to the integration error, O(dt) of its scale per step
    assert result.summary().H_max_rise < 5e-4
    assert result.H[-1] <= result.H[0] * (1 + 1e-9)


@pytest.mark.parametrize("backend", ["native", "python"])
def test_the_certificate_sees_every_step_not_only_the_recorded_ones(backend):
    from virtualarm_pin import native

    if backend == "native" and not native.available():
        pytest.skip("compiled loop not built")
    scenario = Scenario.load("paper:fig3a")
    scenario.data["arms"][0]["stiffness"] = 3e4  # too stiff for dt = 1 ms: single steps raise H
    system = scenario.build()
    every = simulate(system, duration=0.5, dt=1e-3, backend=backend)
    sparse = simulate(system, duration=0.5, dt=1e-3, record_every=50, backend=backend)
    scale = abs(every.H[0])
    rises = np.diff(every.H)
    assert rises.max() > 0  # there is something to see
    assert every.summary().H_max_rise == pytest.approx(rises.max() / scale, rel=1e-9)
    assert every.summary().H_cumulative_rise == pytest.approx(np.maximum(rises, 0).sum() / scale, rel=1e-6)
    # sampled every 50 steps, the run's own watch still sees every step
    assert sparse.summary().H_max_rise == pytest.approx(every.summary().H_max_rise, rel=1e-9)
    assert sparse.summary().H_cumulative_rise == pytest.approx(every.summary().H_cumulative_rise, rel=1e-9)


def test_the_summary_says_how_much_of_h_is_the_constant_potential():
    """Issue 34's item 8: a run at rest keeps n lambda Q1 in H; the summary names it."""
    from virtualarm_pin.scenario import Scenario

    data = {
        "robot": {"urdf": "planar3"},
        "initial": {"q": [0.3, 0.4, 0.5]},
        "arms": [
            {
                "name": "end",
                "at": "tip",
                "target": [0.5, 1.0, 0.0],
                "axes": "xy",
                "stiffness": 50.0,
                "damping": [5.0, 4.0, 1.0],
            }
        ],
        "sim": {"duration": 2.0},
    }
    result = Scenario.from_dict(data).run()
    summary = result.summary()
    assert np.isclose(summary.H_constant_end, result.lam[-1] * result.Q[-1])
    assert summary.H_constant_end > 0.9 * summary.H_end  # at rest, H is almost all of it
    assert any("n lambda Q1" in line for line in summary.lines())
    data["potential"] = {"kind": "joint_displacement"}
    other = Scenario.from_dict(data).run().summary()
    assert np.isnan(other.H_constant_end) and not any("Q1" in line for line in other.lines())
