"""The step API (docs/python.md): the controller in a loop written by hand, bad input, gravity modes."""

from __future__ import annotations

import zlib

import numpy as np
import pinocchio as pin
import pytest
from conftest import close, layout, random_q
from conftest import system_for as shared_system_for

from virtualarm_pin import native
from virtualarm_pin.exceptions import NameNotFound, ParameterError
from virtualarm_pin.law.multiplier import Multiplier
from virtualarm_pin.law.potentials import POTENTIALS
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.simulation import check_step, simulate
from virtualarm_pin.system import VirtualArmSystem

BACKENDS = ["native", "python"] if native.available() else ["python"]


def system_for(name: str, potential: str, **options) -> VirtualArmSystem:
    rng = np.random.default_rng(zlib.crc32(f"{name}/{potential}".encode()))
    multiplier = Multiplier(gmax=20.0, s0=1.0, alpha=1.0, alpha_times_gprime=False)
    return shared_system_for(name, potential, rng, multiplier=multiplier, **options)


def hand_loop(system: VirtualArmSystem, steps: int, dt: float, backend: str) -> np.ndarray:
    """The loop a user writes: semi-implicit Euler with pin.aba and pin.integrate around step()."""
    ctrl = system.controller(backend=backend)
    model, data = system.model, system.model.createData()
    q, v = system.q0.copy(), np.zeros(model.nv)
    angles = [system.robot.to_angles(q)]
    for _ in range(steps):
        tau = ctrl.step(system.robot.to_angles(q), v, dt)
        if system.gravity_compensation == "plant":  # the robot adds its own gravity
            tau = tau + pin.computeGeneralizedGravity(model, data, q)
        v = v + dt * pin.aba(model, data, q, v, tau)
        q = pin.integrate(model, q, v * dt)
        angles.append(system.robot.to_angles(q))
    return np.array(angles)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("potential", sorted(POTENTIALS))
@pytest.mark.parametrize("name", ["planar3", "planar5", "panda"])
def test_a_hand_written_loop_reproduces_simulate(name, potential, backend):
    system = system_for(name, potential)
    dt = min(2e-4, 0.5 * check_step(system, 1.0).safe_dt)
    steps = 300
    reference = simulate(system, duration=steps * dt, dt=dt, backend=backend)
    angles = hand_loop(system, steps, dt, backend)
    assert close(angles, reference.q, 1e-12), np.abs(angles - reference.q).max()
    assert np.ptp(reference.q, axis=0).max() > 1e-6


@pytest.mark.parametrize("name", ["planar5", "panda"])
def test_compiled_and_python_steps_agree(name):
    if not native.available():
        pytest.skip("compiled loop not built")
    system = system_for(name, "manipulability")
    native_ctrl, python_ctrl = system.controller(backend="native"), system.controller(backend="python")
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, v = system.robot.to_angles(random_q(system.robot, rng)), rng.normal(size=system.robot.dof)
        assert close(native_ctrl.step(q, v, 1e-3), python_ctrl.step(q, v, 1e-3), 1e-10)
        assert native_ctrl.s == pytest.approx(python_ctrl.s, rel=1e-12)
        assert close(native_ctrl.X, python_ctrl.X, 1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_input_raises_and_leaves_the_state_alone(backend):
    system = Scenario.load("paper:fig3b").build()
    ctrl = system.controller(backend=backend)
    q, v = [2.967146, -2.792473, -1.091282], [0.0, 0.0, 0.0]
    ctrl.step(q, v, 1e-3)
    s, X, targets = ctrl.s, ctrl.X, ctrl.targets
    cases = [
        (
            ([1.0, 2.0], v, 1e-3),
            ParameterError,
            r"q: needs one value per chain joint \(3: joint1, joint2, joint3\)",
        ),
        ((q, [0.0] * 4, 1e-3), ParameterError, r"v: needs one value per chain joint .* shape \(4,\)"),
        (([1.0, np.nan, 0.0], v, 1e-3), ParameterError, "q: is not finite at joint joint2"),
        ((q, [0.0, np.inf, 0.0], 1e-3), ParameterError, "v: is not finite at joint joint2"),
        ((q, ["a", "b", "c"], 1e-3), ParameterError, "v: needs one value per chain joint .* not numbers"),
        ((q, v, 0.0), ParameterError, "dt: must be a positive finite time step"),
        ((q, v, np.nan), ParameterError, "dt: must be a positive finite time step"),
    ]
    for args, error, text in cases:
        with pytest.raises(error, match=text):
            ctrl.step(*args)
    with pytest.raises(NameNotFound, match="set_target: arm 'nope' does not exist; valid arms: end"):
        ctrl.set_target("nope", [0.0, 1.0, 0.0])
    for bad in ([0.0, 1.0], [0.0, np.nan, 0.0], "up"):
        with pytest.raises(ParameterError, match=r"set_target\('end'\): needs 3 finite numbers"):
            ctrl.set_target("end", bad)
    assert ctrl.s == s and np.array_equal(ctrl.X, X) and np.array_equal(ctrl.targets, targets)


@pytest.mark.parametrize("backend", BACKENDS)
def test_set_target_is_followed_from_the_next_step_and_reset_restores(backend):
    system = Scenario.load("paper:fig3b").build()
    ctrl = system.controller(backend=backend)
    q, v = system.robot.to_angles(system.q0), np.zeros(3)
    before = ctrl.step(q, v, 1e-3)
    ctrl.set_target("end", [1.0, 1.0, 0.0])
    after = ctrl.step(q, v, 1e-3)
    arm = system.resolved[0].retargeted("position", np.array([1.0, 1.0, 0.0]))
    expected = system.subsystem_sum([arm], 0).evaluate(system.q0, v, ctrl.system.multiplier.value(ctrl.s))
    assert not close(before, after) and np.allclose(ctrl.targets[0], [1.0, 1.0, 0.0])
    assert np.allclose(after[:2], expected.tau[:2], rtol=1e-3)  # lambda moved by one step only
    ctrl.reset()
    assert ctrl.s == system.multiplier.s0 and np.allclose(ctrl.targets[0], [0.0, 1.5, 0.0])
    assert close(ctrl.step(q, v, 1e-3), before)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_plant_gravity_mode_gives_the_same_closed_loop(backend):
    # planar3 with gravity in its plane, so that g(theta) matters
    from virtualarm_pin.model.robot import load_robot

    rob = load_robot("planar3", gravity=[0.0, -9.81, 0.0])
    arms = layout("planar3", np.random.default_rng(4))
    systems = {
        mode: VirtualArmSystem.build(rob, arms, q0=[0.4, 0.3, -0.2], gravity_compensation=mode)
        for mode in ("controller", "plant")
    }
    dt = min(2e-4, 0.5 * check_step(systems["plant"], 1.0).safe_dt)
    runs = {mode: simulate(s, duration=400 * dt, dt=dt, backend=backend) for mode, s in systems.items()}
    for key in ("q", "v", "H", "E", "X"):
        assert close(runs["plant"].arrays[key], runs["controller"].arrays[key], 1e-12), key
    model = systems["plant"].model
    data = model.createData()
    gravity = np.array([pin.computeGeneralizedGravity(model, data, rob.to_q(q)) for q in runs["plant"].q])
    assert close(runs["controller"].tau - runs["plant"].tau, gravity, 1e-9)  # tau leaves g out
    assert np.abs(gravity).max() > 1.0
    assert close(hand_loop(systems["plant"], 400, dt, backend), runs["controller"].q, 1e-12)


def test_the_gravity_mode_is_checked():
    with pytest.raises(ParameterError, match=r"robot\.gravity_compensation: unknown mode 'robot'"):
        system_for("planar3", "none", gravity_compensation="robot")
