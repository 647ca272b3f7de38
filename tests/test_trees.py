"""Robots with several chains (issue 25, its first part): a torso with two arms, `tips`."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import close, runs_agree

from virtualarm_pin import native
from virtualarm_pin.exceptions import ChainError, PlacementError
from virtualarm_pin.io.config import SimConfig
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.model.robot import load_robot
from virtualarm_pin.sim.simulation import simulate
from virtualarm_pin.system import VirtualArmSystem


def _link(name: str, mass: float, length: float) -> str:
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 {length / 2}"/><mass value="{mass}"/>'
        f'<inertia ixx="{mass * length**2 / 12}" iyy="{mass * length**2 / 12}" izz="0.001" ixy="0" '
        'ixz="0" iyz="0"/></inertial></link>'
    )


def _joint(name: str, parent: str, child: str, xyz: str, axis: str) -> str:
    return (
        f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/><axis xyz="{axis}"/>'
        '<limit lower="-2.5" upper="2.5" effort="100" velocity="5"/></joint>'
    )


def two_arms() -> str:
    """A torso turning about z with two 2-link arms, a hand frame at the end of each."""
    parts = ['<robot name="two_arms"><link name="base"/>', _link("torso", 5.0, 0.5)]
    parts.append(_joint("torso_yaw", "base", "torso", "0 0 0", "0 0 1"))
    for side, y in (("left", 0.2), ("right", -0.2)):
        parts += [_link(f"{side}_upper", 1.5, 0.3), _link(f"{side}_fore", 1.0, 0.3)]
        parts.append(_joint(f"{side}_shoulder", "torso", f"{side}_upper", f"0 {y} 0.5", "0 1 0"))
        parts.append(_joint(f"{side}_elbow", f"{side}_upper", f"{side}_fore", "0 0 0.3", "0 1 0"))
        parts.append(f'<link name="{side}_hand"/>')
        parts.append(
            f'<joint name="{side}_wrist" type="fixed"><parent link="{side}_fore"/>'
            f'<child link="{side}_hand"/><origin xyz="0 0 0.3"/></joint>'
        )
    return "".join(parts) + "</robot>"


def hands_at(q: list[float]) -> list[list[float]]:
    """Where the two hands are at posture q (reachable targets)."""
    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.array(q))
    return [data.oMf[robot.model.getFrameId(t)].translation.tolist() for t in robot.tips]


def tree_system(damping=4.0, **options) -> VirtualArmSystem:
    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    left, right = hands_at([0.3, 0.6, -0.5, 0.2, 0.7])
    arms = [
        VirtualArm("left", at="left_hand", target=left, stiffness=80.0, damping=damping),
        VirtualArm("right", at="right_hand", target=right, stiffness=80.0, damping=4.0),
        VirtualArm("elbow", at="link:right_upper@0.5", target="initial", stiffness=5.0, damping=2.0),
    ]
    return VirtualArmSystem.build(robot, arms, q0=[0.1, 0.3, 0.4, -0.2, 0.5], **options)


def test_tips_keep_the_union_of_the_chains():
    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    assert robot.dof == 5 and robot.tips == ("left_hand", "right_hand") and robot.is_tree
    assert robot.joint_names == ("torso_yaw", "left_shoulder", "left_elbow", "right_shoulder", "right_elbow")
    one = load_robot(two_arms(), tip="right_hand")  # one chain: the other arm locked
    assert one.joint_names == ("torso_yaw", "right_shoulder", "right_elbow") and not one.is_tree
    with pytest.raises(ChainError, match="the robot branches"):
        load_robot(two_arms())
    with pytest.raises(ChainError, match="tip or tips, not both"):
        load_robot(two_arms(), tip="left_hand", tips=["right_hand"])


def test_a_link_that_branches_has_no_middle():
    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    arm = VirtualArm("torso", at="link:torso@0.5", target="initial", stiffness=1.0, damping=1.0)
    with pytest.raises(PlacementError, match="link 'torso' branches"):
        VirtualArmSystem.build(robot, [arm])


def test_each_arms_torque_lands_on_its_own_path_to_the_base():
    """J^T W e from finite differences of the hand's position: zero on the other arm's joints."""
    system = tree_system()
    model, data = system.model, system.model.createData()
    q = np.array([0.2, 0.4, -0.3, 0.1, 0.6])
    for index, arm in enumerate(system.resolved[:2]):
        out = system.subsystem_sum().subsystems()[index].torque(q, np.zeros(5), 0.0)
        h, jac = 1e-7, np.zeros((3, 5))
        for k in range(5):
            for sign in (1, -1):
                dq = q.copy()
                dq[k] += sign * h
                pin.framesForwardKinematics(model, data, dq)
                jac[:, k] += sign * data.oMf[arm.frame_id].translation / (2 * h)
        pin.framesForwardKinematics(model, data, q)
        error = arm.point.target - data.oMf[arm.frame_id].translation
        assert np.allclose(out.delta, jac.T @ (arm.point.weight * error), atol=1e-6)
        other = [3, 4] if index == 0 else [1, 2]
        assert np.all(out.delta[other] == 0.0)


@pytest.mark.parametrize("damping", [4.0, {"ratio": 1.0}])
def test_the_compiled_loop_runs_a_tree_as_the_python_loop(damping):
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    system = tree_system(damping)
    _, compiled = runs_agree(system, duration=0.5, dt=1e-3)
    assert compiled.meta["backend"] == "native"
    loop, _ = native.compile_loop(system)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q, v = rng.uniform(-1, 1, 5), rng.normal(size=5)
        got = loop.evaluate(q, v, 0.0, system.subsystem_sum().gravity_total)
        assert close(got["tau"], system.subsystem_sum().evaluate(q, v, 0.0).tau, 1e-10)


def test_a_tree_run_is_certified_reaches_and_replays_its_robot(tmp_path):
    result = simulate(tree_system(), duration=4.0, dt=1e-3)
    assert result.meta["certified"] is True and result.meta["H_step_max_rise"] <= 1e-12
    assert np.all(result.final_errors()[:2] < 1e-2)
    assert result.meta["tips"] == ["left_hand", "right_hand"]
    path = tmp_path / "tree.npz"
    result.save(path)
    from virtualarm_pin.io.result import Result

    assert Result.load(path).robot().tips == ("left_hand", "right_hand")


def test_the_mujoco_plant_refuses_a_tree_in_one_line():
    pytest.importorskip("mujoco", reason="MuJoCo is not installed")
    from virtualarm_pin.exceptions import ParameterError

    with pytest.raises(ParameterError, match="the MuJoCo twin is built for one chain"):
        simulate(tree_system(), config=SimConfig(duration=0.1, plant="mujoco"))


def test_a_scenario_names_its_tips_and_info_shows_them(tmp_path, capsys):
    from virtualarm_pin.cli import main

    urdf = tmp_path / "two_arms.urdf"
    urdf.write_text(two_arms())
    left, right = hands_at([0.3, 0.6, -0.5, 0.2, 0.7])
    scenario = tmp_path / "tree.toml"
    scenario.write_text(
        f'[robot]\nurdf = "{urdf}"\ntips = ["left_hand", "right_hand"]\n'
        f'[[arms]]\nname = "left"\nat = "left_hand"\ntarget = {left}\nstiffness = 80.0\ndamping = 4.0\n'
        f'[[arms]]\nname = "right"\nat = "right_hand"\ntarget = {right}\nstiffness = 80.0\ndamping = 4.0\n'
        "[sim]\nduration = 0.2\n"
    )
    assert main(["info", str(scenario)]) == 0
    assert "5 joints in a tree, tip frames left_hand, right_hand" in capsys.readouterr().out
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "r.npz")]) == 0
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario.read_text().replace('"right_hand"]', '"nowhere"]'))
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0], err
