"""The compiled closed loop against the Python reference: same law, same trajectories.

The parity cases are generated from the registries (every potential x every integrator x both
multiplier forms x record_every 1 and 7), so a kind added on the Python side is compared, or
refused by name on the compiled side, without a new test.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import warnings
import zlib
from typing import ClassVar

import numpy as np
import pytest
from conftest import close, random_q, robot
from conftest import system_for as shared_system_for

from virtualarm_pin import config, native
from virtualarm_pin.exceptions import ParameterError, SimulationDiverged
from virtualarm_pin.io.record import FIELDS, TANK_FIELDS
from virtualarm_pin.law.damping import DAMPINGS
from virtualarm_pin.law.multiplier import Multiplier
from virtualarm_pin.law.paths import PATHS
from virtualarm_pin.law.potentials import POTENTIALS, Potential
from virtualarm_pin.law.subsystem import KIND_FIELDS, TASKS
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.model.planar import planar_n_urdf
from virtualarm_pin.model.robot import JOINT_KINDS, load_robot
from virtualarm_pin.sim.integrators import INTEGRATORS
from virtualarm_pin.sim.simulation import check_step, simulate
from virtualarm_pin.system import VirtualArmSystem

if not native.available():
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"CI must build the compiled loop: {native.IMPORT_ERROR}")
    pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})", allow_module_level=True)

ROBOTS = ["planar3", "planar5", "kinova", "panda", "ur5"]


def seeded(*key: object) -> np.random.Generator:
    """A generator of its own for each test case, so that no case depends on another's draws."""
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


def system_for(name: str, potential: str, rng: np.random.Generator, **multiplier) -> VirtualArmSystem:
    return shared_system_for(
        name, potential, rng, multiplier=Multiplier(**multiplier) if multiplier else None
    )


def one_axis_system(potential: str, rng: np.random.Generator, **multiplier) -> VirtualArmSystem:
    """Planar3 whose actual arm controls x alone: the one-row manipulability."""
    rob = robot("planar3")
    arms = [
        VirtualArm(name="mid", at="link:link2@0.5", target="initial", axes="xy", stiffness=5.0, damping=2.0),
        VirtualArm(name="end", at="tip", target=[0.2, 0.0, 0.0], axes="x", stiffness=50.0, damping=[8, 6, 1]),
    ]
    return VirtualArmSystem.build(
        rob,
        arms,
        potential=potential,
        q0=rob.to_angles(random_q(rob, rng)),
        multiplier=Multiplier(**multiplier),
    )


def simple_system() -> VirtualArmSystem:
    """planar3 with its tip pulled to a point in reach."""
    rob = robot("planar3")
    arm = VirtualArm(name="tip", at=rob.tip, target=[0.3, 0.4, 0.0], stiffness=100.0, damping=5.0)
    return VirtualArmSystem.build(rob, [arm], q0=[0.3, 0.3, 0.3])


def test_every_registered_kind_is_compiled():
    """The registries and the compiled side name the same kinds (a new one must be added to both)."""
    names = native.compiled_names()
    assert set(names["task"]) == set(TASKS)
    assert set(names["potential"]) == set(POTENTIALS)
    assert set(names["integrator"]) == set(INTEGRATORS) == set(config.INTEGRATORS)
    assert set(names["joint"]) == set(JOINT_KINDS)
    assert set(names["path"]) == set(PATHS)
    assert set(names["damping"]) == {"diagonal", "ratio"} == set(DAMPINGS)
    from virtualarm_pin.native import _native  # type: ignore[attr-defined]

    assert list(_native.RECORDED) == [f.name for f in FIELDS]


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("potential", sorted(POTENTIALS))
def test_compiled_law_equals_the_independent_subsystems(name, potential):
    rng = seeded(name, potential)
    system = system_for(name, potential, rng)
    loop, reason = native.compile_loop(system)
    assert loop is not None, reason
    controller = system.subsystem_sum()
    subsystems = controller.subsystems()
    for _ in range(5):
        q, v, lam = random_q(system.robot, rng), rng.normal(size=system.robot.dof), rng.uniform(0, 50)
        got = loop.evaluate(q, v, lam, controller.gravity_total)
        outputs = [s.torque(q, v, lam) for s in subsystems]
        assert close(got["tau"], sum(o.tau for o in outputs))
        assert close(got["delta"], sum(o.delta for o in outputs))
        assert close(got["E_arms"], [o.E for o in outputs])
        reference = controller.evaluate(q, v, lam)
        for key in native.CHECKED:
            assert close(got[key], reference.value(key)), key


@pytest.mark.parametrize("name", ["planar5", "kinova", "panda"])
def test_one_arm_loop_is_that_subsystem(name):
    """What a node evaluates: one arm, its own damping and gravity share (or an override)."""
    rng = seeded(name)
    system = system_for(name, "joint_displacement", rng)
    for i, subsystem in enumerate(system.subsystem_sum().subsystems()):
        loop, _ = native.compile_loop(system, arms=[i])
        q, v, lam = random_q(system.robot, rng), rng.normal(size=system.robot.dof), rng.uniform(0, 50)
        for share in (subsystem.arm.gravity_share, 0.7):
            got = loop.evaluate(q, v, lam, share)
            want = subsystem.torque(q, v, lam, gravity_share=share)
            assert close(got["tau"], want.tau) and close(got["delta"], want.delta)


def test_a_nodes_compiled_answer_equals_its_python_answer(monkeypatch):
    from virtualarm_pin.distributed import node
    from virtualarm_pin.law.limits import LimitsConfig

    rng = seeded("node")
    plain = system_for("kinova", "manipulability", rng)
    angles = plain.robot.to_angles(plain.q0)
    limits = LimitsConfig(joints=True, margin=1.5)  # wide: the barrier acts at the random state
    system = VirtualArmSystem.build(
        plain.robot, plain.arms, q0=angles, potential="manipulability", limits=limits
    )
    q, v = random_q(system.robot, rng), rng.normal(size=system.robot.dof)
    state = q.tobytes() + v.tobytes()
    asks = [(1.0,), (2.5,)]  # the spread scale: as sent without faults, and after some
    compiled = [
        [node.subsystem_answer(system, i)(state, 3.0, 0.2, *ask) for ask in asks]
        for i in range(system.n_arms)
    ]
    monkeypatch.setattr(native, "_native", None)
    for i, answers in enumerate(compiled):
        for ask, got in zip(asks, answers):
            want = node.subsystem_answer(system, i)(state, 3.0, 0.2, *ask)
            assert close(np.frombuffer(got), np.frombuffer(want)), (i, ask)
        assert not close(np.frombuffer(answers[0]), np.frombuffer(answers[1]))  # the barrier acts


PARITY = list(
    itertools.product(
        ["planar3", "planar5", "panda", "planar3-x"],
        sorted(POTENTIALS),
        sorted(INTEGRATORS),
        [True, False],
        [1, 7],
    )
)


@pytest.mark.parametrize(("name", "potential", "integrator", "times_gprime", "record_every"), PARITY)
def test_compiled_run_equals_the_python_run(name, potential, integrator, times_gprime, record_every):
    rng = seeded(name, potential)
    multiplier = {"gmax": 20.0, "s0": 1.0, "alpha": 1.0, "alpha_times_gprime": times_gprime}
    if name == "planar3-x":
        system = one_axis_system(potential, rng, **multiplier)
    else:
        system = system_for(name, potential, rng, **multiplier)
    dt = min(2e-4, 0.5 * check_step(system, 1.0).safe_dt)  # random gains can be stiff
    runs = {
        backend: simulate(
            system,
            duration=120 * dt,
            dt=dt,
            integrator=integrator,
            record_every=record_every,
            backend=backend,
        )
        for backend in ("python", "native")
    }
    python, compiled = runs["python"], runs["native"]
    assert compiled.meta["backend"] == "native" and python.meta["backend"] == "python"
    optional = {f.name for f in KIND_FIELDS.values() if not f.always}  # only where their kind is on
    assert (
        set(python.arrays) == set(compiled.arrays) == {f.name for f in FIELDS} - optional - set(TANK_FIELDS)
    )
    for key, want in python.arrays.items():
        got = compiled.arrays[key]
        assert got.shape == want.shape, key
        assert close(got, want, 1e-9), f"{key}: {np.max(np.abs(got - want))}"
    assert np.ptp(python.q, axis=0).max() > 1e-6  # the arm did move
    assert np.ptp(python.lam) > 1e-9  # and so did the multiplier


@dataclasses.dataclass(frozen=True)
class PythonOnly(Potential):
    """A potential the compiled side does not know."""

    kind: ClassVar[str] = "python_only"


def test_a_kind_the_compiled_loop_lacks_is_refused_by_name(monkeypatch, tmp_path, capsys):
    from virtualarm_pin.cli import main

    monkeypatch.setitem(POTENTIALS, "python_only", PythonOnly)
    rob = robot("planar3")
    arm = VirtualArm(name="tip", at=rob.tip, target=[0.3, 0.4, 0.0], stiffness=100.0, damping=5.0)
    system = VirtualArmSystem.build(rob, [arm], q0=[0.3, 0.3, 0.3], potential="python_only")
    assert native.compile_loop(system) == (None, "potential 'python_only' is not compiled")
    result = simulate(system, duration=0.01)
    assert result.meta["backend"] == "python"
    assert "(python loop: potential 'python_only' is not compiled)" in result.summary().lines()[-1]
    with pytest.raises(ParameterError, match="cannot run: potential 'python_only' is not compiled"):
        simulate(system, duration=0.01, backend="native")
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        '[robot]\nurdf = "planar3"\n[[arms]]\nat = "tip"\ntarget = [0.3, 0.4, 0.0]\nstiffness = 10.0\n'
        'damping = 1.0\n[potential]\nkind = "python_only"\n[sim]\nduration = 0.01\n'
    )
    assert main(["info", str(scenario)]) == 0
    assert "python loop: potential 'python_only' is not compiled" in capsys.readouterr().out
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "r.npz"), "--quiet"]) == 0
    assert "(python loop: potential 'python_only' is not compiled)" in capsys.readouterr().out


def test_an_integrator_the_compiled_loop_lacks_is_refused_by_name(monkeypatch):
    monkeypatch.setitem(INTEGRATORS, "euler_twice", INTEGRATORS["semi_implicit_euler"])
    monkeypatch.setattr(config, "INTEGRATORS", (*config.INTEGRATORS, "euler_twice"))  # its name
    result = simulate(simple_system(), duration=0.01, integrator="euler_twice")
    assert result.meta["backend_reason"] == "integrator 'euler_twice' is not compiled"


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
    # the same step; the check at the last state differs by the rounding the blow-up amplified
    assert str(caught["native"]).split("; at")[0] == str(caught["python"]).split("; at")[0]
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


@pytest.mark.parametrize("potential", sorted(POTENTIALS))
def test_every_joint_type_runs_compiled(potential):
    rng = seeded("mixed", potential)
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
    loop, reason = native.compile_loop(system)
    assert loop is not None, reason
    q, v = random_q(rob, rng), rng.normal(size=rob.dof)
    controller = system.subsystem_sum()
    got = loop.evaluate(q, v, 2.0, controller.gravity_total)
    assert close(got["tau"], sum(s.torque(q, v, 2.0).tau for s in controller.subsystems()))
    dt = min(1e-3, 0.5 * check_step(system, 1.0).safe_dt)
    python, compiled = (simulate(system, duration=200 * dt, dt=dt, backend=b) for b in ("python", "native"))
    assert close(compiled.q, python.q, 1e-9) and np.ptp(python.q, axis=0).max() > 1e-6


def test_cli_backend_option_and_info(tmp_path, capsys):
    from virtualarm_pin.cli import main
    from virtualarm_pin.io.result import Result

    runs = {}
    for backend in ("python", "native"):
        out = tmp_path / f"{backend}.npz"
        assert main(["simulate", "paper:fig3a", "--out", str(out), "--quiet", "--backend", backend]) == 0
        assert f"({backend} loop" in capsys.readouterr().out
        runs[backend] = Result.load(out)
        assert runs[backend].meta["backend"] == backend
    assert close(runs["native"].q, runs["python"].q, 1e-9)
    assert main(["info", "paper:fig3a"]) == 0
    assert "closed loop: compiled (native)" in capsys.readouterr().out


@pytest.mark.parametrize("q2", [1e-8, 1e-10])
def test_compiled_manipulability_near_the_singular_posture(q2):
    """The compiled Q3 and its push where the closed-form Gram determinant gave 0 (exact: 1.6 q2, 1.6)."""
    rob = load_robot("planar3", lock={"joint3": 0.0})
    arm = VirtualArm(name="end", at="tip", target="initial", axes="xy", stiffness=1.0, damping=1.0)
    system = VirtualArmSystem.build(rob, [arm], q0=[0.3, q2], potential="manipulability", epsilon=1.0)
    loop, reason = native.compile_loop(system)
    assert loop is not None, reason
    zero = np.zeros(2)
    with_lam, without = (loop.evaluate(system.q0, zero, lam, 1.0) for lam in (1.0, 0.0))
    assert with_lam["Q"] - 1.0 == pytest.approx(1.6 * np.sin(q2), rel=1e-6)
    assert with_lam["manipulability"] == pytest.approx(1.6 * np.sin(q2), rel=1e-6)
    push = with_lam["tau"] - without["tau"]  # -lambda * sign * dQ/dq, maximised: +dQ/dq
    assert push == pytest.approx([0.0, 1.6 * np.cos(q2)], rel=1e-6, abs=1e-9)


def test_a_plain_alpha_moves_lambda_even_from_a_large_s():
    """G'(s) without cancellation: from s0 = 40, lambda (gmax to 1e-15) no longer sticks there."""
    system = simple_system()
    system = dataclasses.replace(
        system, multiplier=Multiplier(gmax=50.0, s0=40.0, alpha=1e-15, alpha_times_gprime=False)
    )
    runs = [simulate(system, duration=0.05, backend=b) for b in ("python", "native")]
    for run in runs:  # lambda (1 - lambda/gmax) was 0 here: a zero rate, lambda fixed for ever
        assert run.lam[0] == 50.0 and run.lam[-1] < run.lam[0]
    assert close(runs[1].lam, runs[0].lam, 1e-9)
