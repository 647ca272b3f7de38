"""The compiled closed loop against the Python reference: same law, same trajectories."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
from conftest import random_q, robot
from test_controller import layout

from virtualarm_pin import native
from virtualarm_pin.arms import VirtualArm
from virtualarm_pin.exceptions import ParameterError, SimulationDiverged
from virtualarm_pin.multiplier import Multiplier
from virtualarm_pin.planar import planar_n_urdf
from virtualarm_pin.robot import load_robot
from virtualarm_pin.simulation import check_step, simulate
from virtualarm_pin.system import VirtualArmSystem

if not native.available():
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"CI must build the compiled loop: {native.IMPORT_ERROR}")
    pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})", allow_module_level=True)

ROBOTS = ["planar3", "planar5", "kinova", "panda", "ur5"]
POTENTIALS = ["none", "joint_displacement", "manipulability"]


def system_for(name: str, potential: str, rng: np.random.Generator, **multiplier) -> VirtualArmSystem:
    rob = robot(name)
    return VirtualArmSystem.build(
        rob,
        layout(name, rng),
        potential=potential,
        q0=rob.to_angles(random_q(rob, rng)),
        multiplier=Multiplier(**multiplier) if multiplier else None,
    )


def simple_system() -> VirtualArmSystem:
    """planar3 with its tip pulled to a point in reach."""
    rob = robot("planar3")
    arm = VirtualArm(name="tip", at=rob.tip, target=[0.3, 0.4, 0.0], stiffness=100.0, damping=5.0)
    return VirtualArmSystem.build(rob, [arm], q0=[0.3, 0.3, 0.3])


def close(a, b, tol: float = 1e-12) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.max(np.abs(a - b), initial=0.0) <= tol * max(1.0, np.abs(b).max(initial=0.0)))


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("potential", POTENTIALS)
def test_compiled_law_equals_the_independent_subsystems(name, potential, rng):
    system = system_for(name, potential, rng)
    loop = native.compile_loop(system)
    assert loop is not None, native.why_unsupported(system)
    controller = system.controller()
    subsystems = controller.subsystems()
    for _ in range(5):
        q, v, lam = random_q(system.robot, rng), rng.normal(size=system.robot.dof), rng.uniform(0, 50)
        tau, delta, X, E, E_arms, Q, w = loop.evaluate(q, v, lam, controller.gravity_total)
        outputs = [s.torque(q, v, lam) for s in subsystems]
        assert close(tau, sum(o.tau for o in outputs))
        assert close(delta, sum(o.delta for o in outputs))
        reference = controller.evaluate(q, v, lam)
        for got, want in zip((X, E, E_arms, Q, w), native.as_tuple(reference)[2:]):
            assert close(got, want)


@pytest.mark.parametrize("name", ["planar5", "kinova", "panda"])
def test_one_arm_loop_is_that_subsystem(name, rng):
    """What a node evaluates: one arm, its own damping and gravity share (or an override)."""
    system = system_for(name, "joint_displacement", rng)
    for i, subsystem in enumerate(system.controller().subsystems()):
        loop = native.compile_loop(system, arms=[i])
        q, v, lam = random_q(system.robot, rng), rng.normal(size=system.robot.dof), rng.uniform(0, 50)
        for share in (subsystem.arm.gravity_share, 0.7):
            tau, delta, *_ = loop.evaluate(q, v, lam, share)
            want = subsystem.torque(q, v, lam, gravity_share=share)
            assert close(tau, want.tau) and close(delta, want.delta)


def test_a_nodes_compiled_answer_equals_its_python_answer(rng, monkeypatch):
    from virtualarm_pin import nodes

    system = system_for("kinova", "manipulability", rng)
    q, v = random_q(system.robot, rng), rng.normal(size=system.robot.dof)
    state = q.tobytes() + v.tobytes()
    compiled = [nodes._subsystem_answer(system, i)(state, 3.0, 0.2) for i in range(system.n_arms)]
    monkeypatch.setattr(native, "_native", None)
    for i, got in enumerate(compiled):
        want = nodes._subsystem_answer(system, i)(state, 3.0, 0.2)
        assert close(np.frombuffer(got), np.frombuffer(want))


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_compiled_run_equals_the_python_run(name, integrator, rng):
    system = system_for(name, POTENTIALS[rng.integers(3)], rng, gmax=20.0, s0=1.0, alpha=1.0)
    dt = min(2e-4, 0.5 * check_step(system, 1.0).safe_dt)  # random gains can be stiff
    runs = {
        backend: simulate(
            system, duration=250 * dt, dt=dt, integrator=integrator, record_every=7, backend=backend
        )
        for backend in ("python", "native")
    }
    python, compiled = runs["python"], runs["native"]
    assert compiled.meta["backend"] == "native" and python.meta["backend"] == "python"
    assert set(python.arrays) == set(compiled.arrays)
    for key, want in python.arrays.items():
        got = compiled.arrays[key]
        assert got.shape == want.shape, key
        assert close(got, want, 1e-9), f"{key}: {np.max(np.abs(got - want))}"
    assert np.ptp(python.arrays["q"], axis=0).max() > 1e-6  # the arm did move


def test_compiled_run_reports_divergence_with_the_samples_before_it():
    robot5 = load_robot(planar_n_urdf(5))
    arm = VirtualArm(name="tip", at=robot5.tip, target=[0.5, 0.5, 0.0], stiffness=1e4, damping=5e3)
    system = VirtualArmSystem.build(robot5, [arm], q0=[0.3] * 5)
    caught = {}
    for backend in ("python", "native"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with pytest.raises(SimulationDiverged) as info:
                simulate(system, duration=1.0, dt=0.05, backend=backend)
        caught[backend] = info.value
    assert str(caught["native"]) == str(caught["python"])
    python, compiled = caught["python"].result.arrays, caught["native"].result.arrays
    assert len(compiled["t"]) == len(python["t"]) > 1
    assert np.all(np.isfinite(compiled["q"]))
    assert close(compiled["q"][:3], python["q"][:3], 1e-9)  # before the blow-up amplifies rounding


def test_backend_errors_and_the_fallback(monkeypatch):
    system = simple_system()
    with pytest.raises(ParameterError, match=r"sim\.backend.*unknown backend 'gpu'"):
        simulate(system, duration=0.01, backend="gpu")
    monkeypatch.setattr(native, "_check", lambda *args: "its tau differs from the Python controller's")
    with pytest.warns(native.NativeMismatch, match="tau differs"):
        result = simulate(system, duration=0.01)
    assert result.meta["backend"] == "python"
    with pytest.warns(native.NativeMismatch), pytest.raises(ParameterError, match="cannot run"):
        simulate(system, duration=0.01, backend="native")


def test_without_the_extension_the_python_path_runs(monkeypatch):
    monkeypatch.setattr(native, "_native", None)
    system = simple_system()
    assert "not installed" in (native.why_unsupported(system) or "")
    assert simulate(system, duration=0.01).meta["backend"] == "python"
    with pytest.raises(ParameterError, match="cannot run: the compiled extension is not installed"):
        simulate(system, duration=0.01, backend="native")


def test_progress_is_reported_from_the_compiled_loop():
    system = simple_system()
    calls = []
    simulate(system, duration=0.1, dt=1e-3, progress=lambda t, total: calls.append((t, total)))
    assert len(calls) == 100 and calls[-1] == pytest.approx((0.1, 0.1))


MIXED_URDF = """<robot name="mixed">
  <link name="base"/>
  {links}
</robot>"""


def mixed_chain_urdf() -> str:
    """Every joint type the compiled model knows: unaligned revolute and continuous, prismatic."""
    joints = [
        ("revolute", "0 0.6 0.8"),
        ("prismatic", "1 0 0"),
        ("continuous", "0.6 0 0.8"),
        ("prismatic", "0 0.6 0.8"),
        ("revolute", "0 1 0"),
        ("continuous", "0 0 1"),
    ]
    parts, parent = [], "base"
    for i, (kind, axis) in enumerate(joints, start=1):
        limit = '<limit lower="-1" upper="1" effort="10" velocity="1"/>' if kind != "continuous" else ""
        parts.append(
            f'<link name="l{i}"><inertial><origin xyz="0.1 0.02 0"/><mass value="{0.5 + 0.1 * i}"/>'
            '<inertia ixx="0.01" ixy="0.001" ixz="0" iyy="0.02" iyz="0" izz="0.015"/></inertial></link>'
            f'<joint name="j{i}" type="{kind}"><parent link="{parent}"/><child link="l{i}"/>'
            f'<origin xyz="0.2 0 0.05" rpy="0.1 0 0.2"/><axis xyz="{axis}"/>{limit}</joint>'
        )
        parent = f"l{i}"
    return MIXED_URDF.format(links="\n  ".join(parts))


@pytest.mark.parametrize("potential", POTENTIALS)
def test_every_joint_type_runs_compiled(potential, rng):
    rob = load_robot(mixed_chain_urdf())
    kinds = {rob.model.joints[j].shortname() for j in range(1, rob.model.njoints)}
    assert {"JointModelRevoluteUnaligned", "JointModelPX", "JointModelRevoluteUnboundedUnaligned"} <= kinds
    arms = [
        VirtualArm(
            name=f"a{i}",
            at=f"joint:j{i}",
            target=list(rng.uniform(-0.5, 0.5, 3)),
            stiffness=20.0,
            damping=0.5,
        )
        for i in range(2, 7)
    ]
    system = VirtualArmSystem.build(rob, arms, q0=[0.1, 0.05, 0.3, -0.05, 0.2, 1.0], potential=potential)
    loop = native.compile_loop(system)
    assert loop is not None
    q, v = random_q(rob, rng), rng.normal(size=rob.dof)
    controller = system.controller()
    tau, *_ = loop.evaluate(q, v, 2.0, controller.gravity_total)
    assert close(tau, sum(s.torque(q, v, 2.0).tau for s in controller.subsystems()))
    dt = min(1e-3, 0.5 * check_step(system, 1.0).safe_dt)
    python, compiled = (simulate(system, duration=200 * dt, dt=dt, backend=b) for b in ("python", "native"))
    assert close(compiled.q, python.q, 1e-9) and np.ptp(python.q, axis=0).max() > 1e-6


def test_cli_backend_option_and_info(tmp_path, capsys):
    from virtualarm_pin.cli import main
    from virtualarm_pin.result import Result

    runs = {}
    for backend in ("python", "native"):
        out = tmp_path / f"{backend}.npz"
        assert main(["simulate", "paper:fig3a", "--out", str(out), "--quiet", "--backend", backend]) == 0
        assert f"({backend} loop)" in capsys.readouterr().out
        runs[backend] = Result.load(out)
        assert runs[backend].meta["backend"] == backend
    assert close(runs["native"].q, runs["python"].q, 1e-9)
    assert main(["info", "paper:fig3a"]) == 0
    assert "closed loop: compiled (native)" in capsys.readouterr().out
