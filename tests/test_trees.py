"""Robots with several chains (issue 25, its first part): a torso with two arms, `tips`."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import close, runs_agree

from virtualarm_pin import native
from virtualarm_pin.config import SimConfig
from virtualarm_pin.exceptions import ChainError, PlacementError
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
        error = arm.task_for("position").target - data.oMf[arm.frame_id].translation
        assert np.allclose(out.delta, jac.T @ (arm.task_for("position").weight * error), atol=1e-6)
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


def test_a_tree_runs_the_same_on_the_mujoco_twin():
    """The twin nests each branch in its parent body: its mass matrix is the tree's, and a run with
    a relative task on MuJoCo is the Pinocchio plant's trajectory."""
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed")
    from virtualarm_pin.model.mjcf import compare_with_mujoco
    from virtualarm_pin.plants import mujoco as plant

    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    twin = mujoco.MjModel.from_xml_string(plant.mjcf(robot, SimConfig(plant="mujoco")))
    assert compare_with_mujoco(robot, twin, postures=5) == ""
    system = holding()
    runs = [simulate(system, config=SimConfig(duration=1.0, plant=p)) for p in ("pinocchio", "mujoco")]
    assert runs[1].meta["plant"] == "mujoco"
    assert np.abs(runs[0].q - runs[1].q).max() <= 1e-9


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
    out = capsys.readouterr().out
    assert "5 joints in a tree, tip frames left_hand, right_hand" in out
    assert "the chain of left_hand (3 joints): rank 1 of 3 rows, singular" in out
    assert "on the chain of right_hand" in out
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "r.npz")]) == 0
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario.read_text().replace('"right_hand"]', '"nowhere"]'))
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0], err


def test_info_ranks_each_tips_chain_and_names_each_arms_chains():
    """Per tip: the arms on its chain over its joints (recomputed from Pinocchio's frame Jacobians)."""
    from virtualarm_pin.tools.analysis import describe

    system = tree_system()  # left hand, right hand, the right elbow's middle
    info = describe(system)
    model = system.model
    data = model.createData()
    pin.computeJointJacobians(model, data, system.q0)
    pin.updateFramePlacements(model, data)
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    expected = {"left_hand": (["left"], [0, 1, 2]), "right_hand": (["right", "elbow"], [0, 3, 4])}
    for part in info["tip_ranks"]:
        names, columns = expected[part["tip"]]
        rows = [
            pin.getFrameJacobian(model, data, a.frame_id, LWA)[:3, columns]
            for a in system.resolved
            if a.name in names
        ]
        J = np.vstack(rows)
        assert (part["rows"], part["dof"]) == J.shape
        assert part["rank"] == np.linalg.matrix_rank(J, tol=1e-9 * np.linalg.norm(J, 2))
        assert np.allclose(part["singular_values"], np.linalg.svd(J, compute_uv=False))
    assert [a["chains"] for a in info["arms"]] == [["left_hand"], ["right_hand"], ["right_hand"]]
    assert {p["case"] for p in info["tip_ranks"]} == {
        "redundant",
        "over-constrained",
    }  # 3 rows on 3 joints; 6 on 3


def test_q3_on_a_tree_is_the_sum_over_the_tips_and_both_loops_run_it():
    """Q3 = eps + w(left hand) + w(right hand), its gradient by finite differences, on both loops."""
    from test_kinematics import analytic, fd_gradient

    from virtualarm_pin.law.potentials import manipulability

    system = tree_system(potential="manipulability")
    potential, model = system.potential, system.model
    assert [f for f, _ in potential.points] == [system.resolved[0].frame_id, system.resolved[1].frame_id]
    rng = np.random.default_rng(6)
    for _ in range(3):
        q = system.q0 + 0.3 * rng.standard_normal(model.nv)
        value, gradient = analytic(potential, model, q)
        data = model.createData()
        pin.computeJointJacobians(model, data, q)
        each = [
            manipulability(pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3])
            for f, _ in potential.points
        ]
        assert value == pytest.approx(potential.epsilon + sum(each), rel=1e-12)
        assert np.allclose(gradient, fd_gradient(potential, model, q), atol=1e-6)
    if native.available():
        python = simulate(system, config=SimConfig(duration=0.5, backend="python"))
        compiled = simulate(system, config=SimConfig(duration=0.5, backend="native"))
        assert compiled.meta["backend"] == "native"
        assert np.abs(python.q - compiled.q).max() <= 1e-9 and np.abs(python.Q - compiled.Q).max() <= 1e-9


# -- relative tasks (issue 25, section 2) ----------------------------------------------------------


def holding(offset="initial", right_target=None, damping=4.0, stiffness=300.0) -> VirtualArmSystem:
    """The left hand held at an offset from the right hand, which is pulled (or follows a path)."""
    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    _, right = hands_at([0.3, 0.6, -0.5, 0.2, 0.7])
    arms = [
        VirtualArm("right", at="right_hand", target=right_target or right, stiffness=500.0, damping=damping),
        VirtualArm(
            "left",
            at="left_hand",
            target={"relative_to": "right", "offset": offset},
            stiffness=stiffness,
            damping=damping,
        ),
    ]
    return VirtualArmSystem.build(robot, arms, q0=[0.1, 0.3, 0.4, -0.2, 0.5])


def test_a_relative_tasks_force_is_the_gradient_of_its_energy():
    """-dE/dtheta by finite differences: it lands on both arms' joints."""
    system = holding(offset=[0.0, 0.3, 0.1])
    subsystem = system.subsystem_sum().subsystems()[1]
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-1, 1, 5)
        out = subsystem.torque(q, np.zeros(5), 0.0)
        h = 1e-6
        numeric = [
            -(
                subsystem.torque(q + h * e, np.zeros(5), 0.0).E
                - subsystem.torque(q - h * e, np.zeros(5), 0.0).E
            )
            / (2 * h)
            for e in np.eye(5)
        ]
        assert np.allclose(out.delta, numeric, atol=1e-5)
        assert np.any(out.delta[[1, 2]] != 0) and np.any(out.delta[[3, 4]] != 0)


def test_the_hands_keep_their_start_offset_while_one_follows_a_path():
    """Issue 25's relative figure on the tree (the dual Panda is not composed yet): the distance
    between the hands stays within 2 mm of its start value while the right hand moves 20 cm in 3 s
    (the follower's damping drags it behind: the softer its spring, the farther)."""
    _, right = hands_at([0.1, 0.3, 0.4, -0.2, 0.5])  # where the right hand starts
    _, turned = hands_at([1.1, 0.3, 0.4, -0.2, 0.5])  # and where the torso turned 1 rad takes it
    path = {"waypoints": [right, turned], "times": [1.0, 4.0]}
    start = holding(right_target=right)
    result = simulate(
        holding(right_target=path, damping={"ratio": 1.0}, stiffness=5000.0), duration=6.0, dt=1e-3
    )
    gap = np.linalg.norm(result.X[:, 0] - result.X[:, 1], axis=1)
    assert np.abs(gap - gap[0]).max() < 2e-3
    assert np.linalg.norm(result.X[-1, 0] - result.X[0, 0]) > 0.18  # it did move, some 20 cm
    fixed = simulate(start, duration=3.0, dt=1e-3)
    assert fixed.meta["certified"] is True and fixed.meta["H_step_max_rise"] <= 1e-12


def test_the_compiled_loop_runs_a_relative_task_as_the_python_loop():
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    for damping in (4.0, {"ratio": 1.0}):
        _, compiled = runs_agree(holding(offset=[0.0, 0.35, 0.0], damping=damping), duration=0.4, dt=1e-3)
        assert compiled.meta["backend"] == "native"


@pytest.mark.parametrize(
    ("target", "message"),
    [
        (
            {"relative_to": "nobody"},
            "arms[1].target.relative_to: must name another arm (right), got 'nobody'",
        ),
        ({"relative_to": "left"}, "arms[1].target.relative_to: must name another arm (right), got 'left'"),
        (
            {"relative_to": "right", "offset": [1, 2]},
            'arms[1].target.offset: must be [x, y, z], 3 finite numbers [m], or "initial"',
        ),
        ({"relative_to": "right", "ofset": [0, 0, 0]}, "arms[1].target: unknown key 'ofset'"),
    ],
)
def test_a_bad_relative_target_is_one_line(tmp_path, capsys, target, message):
    from virtualarm_pin.cli import main
    from virtualarm_pin.scenario import Scenario

    urdf = tmp_path / "two_arms.urdf"
    urdf.write_text(two_arms())
    data = {
        "robot": {"urdf": str(urdf), "tips": ["left_hand", "right_hand"]},
        "arms": [
            {"name": "right", "at": "right_hand", "target": "initial", "stiffness": 80.0, "damping": 4.0},
            {"name": "left", "at": "left_hand", "target": target, "stiffness": 80.0, "damping": 4.0},
        ],
    }
    path = tmp_path / "bad.toml"
    path.write_text(Scenario.from_dict(data).to_toml())
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_info_shows_where_a_relative_target_is_at_the_start(tmp_path, capsys):
    from virtualarm_pin.cli import main
    from virtualarm_pin.scenario import Scenario

    urdf = tmp_path / "two_arms.urdf"
    urdf.write_text(two_arms())
    data = {
        "robot": {"urdf": str(urdf), "tips": ["left_hand", "right_hand"]},
        "initial": {"q": [0.1, 0.3, 0.4, -0.2, 0.5]},
        "arms": [
            {"name": "right", "at": "right_hand", "target": "initial", "stiffness": 80.0, "damping": 4.0},
            {
                "name": "left",
                "at": "left_hand",
                "target": {"relative_to": "right"},
                "stiffness": 80.0,
                "damping": 4.0,
            },
        ],
    }
    path = tmp_path / "relative.toml"
    path.write_text(Scenario.from_dict(data).to_toml())
    assert main(["info", str(path), "--json"]) == 0
    import json

    left = json.loads(capsys.readouterr().out)["arms"][1]
    assert np.allclose(left["target"], left["start"])  # offset "initial": where the hand starts


def test_nodes_run_a_tree_with_a_relative_task_as_in_process(tmp_path):
    """One node per arm (spawned): the same trajectory as the in-process loop."""
    from virtualarm_pin.distributed import run_distributed
    from virtualarm_pin.scenario import Scenario

    urdf = tmp_path / "two_arms.urdf"
    urdf.write_text(two_arms())
    _, right = hands_at([0.3, 0.6, -0.5, 0.2, 0.7])
    data = {
        "robot": {"urdf": str(urdf), "tips": ["left_hand", "right_hand"]},
        "initial": {"q": [0.1, 0.3, 0.4, -0.2, 0.5]},
        "arms": [
            {"name": "right", "at": "right_hand", "target": right, "stiffness": 80.0, "damping": 4.0},
            {
                "name": "left",
                "at": "left_hand",
                "target": {"relative_to": "right"},
                "stiffness": 300.0,
                "damping": 4.0,
            },
            {
                "name": "elbow",
                "at": "link:left_upper@0.5",
                "target": "initial",
                "stiffness": 5.0,
                "damping": 1.0,
            },
        ],
        "sim": {"duration": 0.5},
    }
    path = tmp_path / "tree.toml"
    path.write_text(Scenario.from_dict(data).to_toml())
    scenario = Scenario.load(path)
    distributed = run_distributed(scenario, scenario.build())
    local = scenario.run()
    assert distributed.alive.all() and np.max(np.abs(distributed.q - local.q)) <= 1e-12
    assert np.ptp(local.q, axis=0).max() > 1e-2


def test_a_floating_base_is_fixed_where_the_user_says_so():
    from test_robot import two_link

    with pytest.raises(ChainError, match="fixed_base = true fixes it at the origin"):
        load_robot(two_link("floating"))
    fixed = load_robot(two_link("floating"), fixed_base=True)
    assert fixed.joint_names == ("b",) and fixed.fixed_base and fixed.locked == {}
    with pytest.raises(ChainError, match="fixed_base = true loads it with its base fixed"):
        load_robot("erd:anymal", tips=["LF_FOOT", "RH_FOOT"])
    legs = load_robot("erd:anymal", fixed_base=True, tips=["LF_FOOT", "RH_FOOT"])
    assert legs.is_tree and legs.joint_names == ("LF_HAA", "LF_HFE", "LF_KFE", "RH_HAA", "RH_HFE", "RH_KFE")
    arms = [VirtualArm(f"{t}", at=t, target="initial", stiffness=50.0, damping=2.0) for t in legs.tips]
    result = simulate(VirtualArmSystem.build(legs, arms), duration=0.5, dt=1e-3)
    assert result.meta["fixed_base"] is True and result.meta["certified"] is True


TWO_ARMS_MJCF = """
<mujoco model="two_arms">
  <compiler angle="radian"/>
  <worldbody>
    <body name="torso">
      <joint name="torso_yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0.25" mass="5" diaginertia="0.1 0.1 0.01"/>
      {arms}
    </body>
  </worldbody>
</mujoco>
"""
ARM_MJCF = """
      <body name="{side}_upper" pos="0 {y} 0.5">
        <joint name="{side}_shoulder" type="hinge" axis="0 1 0" range="-2.5 2.5"/>
        <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.011 0.011 0.001"/>
        <body name="{side}_fore" pos="0 0 0.3">
          <joint name="{side}_elbow" type="hinge" axis="0 1 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.15" mass="1.0" diaginertia="0.0075 0.0075 0.001"/>
          <site name="{side}_hand" pos="0 0 0.3"/>
        </body>
      </body>
"""


def test_an_mjcf_tree_loads_with_tips_and_runs_the_same_on_both_plants(tmp_path):
    pytest.importorskip("mujoco", reason="MuJoCo is not installed")
    arms = "".join(ARM_MJCF.format(side=s, y=y) for s, y in (("left", 0.2), ("right", -0.2)))
    path = tmp_path / "two_arms.xml"
    path.write_text(TWO_ARMS_MJCF.format(arms=arms))
    scenario = tmp_path / "tree.toml"
    scenario.write_text(
        '[robot]\nmjcf = "two_arms.xml"\ntips = ["left_hand", "right_hand"]\n'
        "[initial]\nq = [0.1, 0.3, 0.4, -0.2, 0.5]\n"
        '[[arms]]\nname = "right"\nat = "right_hand"\ntarget = [0.3, -0.2, 0.7]\nstiffness = 200.0\n'
        "damping = 3.0\n"
        '[[arms]]\nname = "left"\nat = "left_hand"\ntarget = { relative_to = "right" }\n'
        "stiffness = 200.0\ndamping = 3.0\n[sim]\nduration = 1.0\n"
    )
    from virtualarm_pin.scenario import Scenario

    s = Scenario.load(scenario)
    robot = s.load_robot()
    assert robot.is_tree and robot.tips == ("left_hand", "right_hand") and robot.dof == 5
    ours = s.run()
    s.data["sim"]["plant"] = "mujoco"
    theirs = s.run()
    assert theirs.meta["plant"] == "mujoco"
    assert np.abs(ours.q - theirs.q).max() <= 1e-9


def test_one_ratio_arm_on_one_branch_leaves_the_other_undamped_and_runs():
    """Its B lands on its branch only: the step check takes a B with an undamped branch."""
    from virtualarm_pin.sim.stability import check_step

    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    _, right = hands_at([0.3, 0.6, -0.5, 0.2, 0.7])
    arm = VirtualArm("right", at="right_hand", target=right, stiffness=80.0, damping={"ratio": 1.0})
    from virtualarm_pin.exceptions import StabilityWarning

    with pytest.warns(StabilityWarning, match="no arm damps left_shoulder, left_elbow"):
        system = VirtualArmSystem.build(robot, [arm], q0=[0.1, 0.3, 0.4, -0.2, 0.5])
    check = check_step(system, 1e-3)
    assert np.isfinite(check.ratio)  # the springs act on the damped branch only
    result = simulate(system, config=SimConfig(duration=2.0))
    assert np.linalg.norm(result.X[-1, 0] - right) < 0.01
    assert np.max(np.diff(result.H)) <= 1e-9  # the undamped branch moves, and nothing adds energy


def test_the_compiled_feedforward_on_a_tree_equals_the_python_one():
    """A moving target on one branch (the reference motion's Coriolis and drift, passed over a
    branching chain): both loops, and at random states the compiled law equals the Python one."""
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    robot = load_robot(two_arms(), tips=["left_hand", "right_hand"])
    left, right = hands_at([0.3, 0.6, -0.5, 0.2, 0.7])
    circle = {"center": list(left), "radius": 0.05, "normal": [0.0, 0.0, 1.0], "frequency": 1.0}
    arms = [
        VirtualArm("left", at="left_hand", target={"circle": circle}, stiffness=80.0, damping={"ratio": 1.0}),
        VirtualArm("right", at="right_hand", target=right, stiffness=80.0, damping=4.0),
    ]
    system = VirtualArmSystem.build(robot, arms, q0=[0.1, 0.3, 0.4, -0.2, 0.5])
    python, _ = runs_agree(system, duration=0.5, dt=1e-3)
    assert np.ptp(python.q[:, 1], axis=0) > 1e-2  # the left arm follows its circle
    loop, _ = native.compile_loop(system)
    rng = np.random.default_rng(7)
    for t in (0.1, 0.37):
        q, v = rng.uniform(-1, 1, 5), rng.normal(size=5)
        got = loop.evaluate(q, v, 0.0, system.subsystem_sum().gravity_total, t)
        assert close(got["tau"], system.subsystem_sum().evaluate(q, v, 0.0, t).tau, 1e-10)
