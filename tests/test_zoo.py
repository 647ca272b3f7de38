"""The robots users bring (issue 36, item 8): every fixed-base arm of example-robot-data in the zoo.

Each loads with the tip ``virtualarm info ROBOT`` lists for it, ``info`` runs on the bare file,
a goal-reaching run with the docs' first keys (``bandwidth`` only) reaches a point of a posture
near its start on Pinocchio's plant and on MuJoCo's, and the replay draws every visual mesh of
the model. Hold-outs, kept out of this list and tried by hand before a change is called done:
erd:bravo7_no_ee (no velocity or effort limits in its URDF) and pybullet_data's kuka_iiwa.
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin import load_robot
from virtualarm_pin.model.survey import survey
from virtualarm_pin.scenario import Scenario

#: Robot -> the tip of its arm (one of the chain ends ``info ROBOT`` lists).
ZOO = {
    "erd:panda": "panda_hand_tcp",
    "erd:ur3": "tool0",
    "erd:ur5": "tool0",
    "erd:ur10": "tool0",
    "erd:kinova": "j2s6s200_end_effector",
    "erd:xarm7": "link_eef",
    "erd:z1": "gripperMover",
    "erd:talos_arm": "gripper_left_motor_double_link",
    "erd:tiago_no_hand": "wrist_ft_tool_link",
    "erd:finger_edu": "finger_tip_link",
    "erd:double_pendulum": "link2",
}


def start_and_goal(name: str, tip: str) -> tuple[list[float], list[float]]:
    """The middle of the joint ranges, and the tip's position 0.3 rad further on every joint."""
    robot = load_robot(name, tip=tip)
    lower, upper = robot.limits()
    finite = np.isfinite(lower) & np.isfinite(upper)
    start = np.where(finite, 0.5 * (lower + upper), 0.2)
    rng = np.random.default_rng(36)
    step = rng.choice([-0.3, 0.3], size=start.size)
    goal_angles = np.clip(start + step, np.where(finite, lower, -np.inf), np.where(finite, upper, np.inf))
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.to_q(goal_angles))
    return start.tolist(), data.oMf[robot.model.getFrameId(tip)].translation.tolist()


def scenario(name: str, tip: str, plant: str) -> Scenario:
    start, goal = start_and_goal(name, tip)
    return Scenario.from_dict(
        {
            "robot": {"urdf": name, "tip": tip},
            "initial": {"q": start},
            "arms": [{"name": "hand", "at": tip, "target": goal, "bandwidth": 20.0}],
            "sim": {"duration": 4.0, "dt": 1e-3, "plant": plant, "record_every": 100},
        },
        source=f"<zoo {name}>",
    )


@pytest.mark.parametrize("name", sorted(ZOO))
def test_info_lists_the_tip_the_zoo_uses(name):
    facts = survey(name)
    assert ZOO[name] in {chain["tip"] for chain in facts["chains"]}
    assert facts["dof"] >= len(load_robot(name, tip=ZOO[name]).joint_names)


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["pinocchio", "mujoco"])
@pytest.mark.parametrize("name", sorted(ZOO))
def test_every_zoo_arm_reaches(name, plant):
    if plant == "mujoco":
        pytest.importorskip("mujoco", reason="MuJoCo is the [mujoco] extra (CI installs it)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a gain the step check trims, a mesh left out: said elsewhere
        result = scenario(name, ZOO[name], plant).run()
    error = float(result.summary().final_error[0])
    assert error < 1e-3, f"{name} on {plant}: {error * 1000:.3f} mm"


@pytest.mark.browser
@pytest.mark.parametrize("name", sorted(ZOO))
def test_the_replay_draws_every_visual_mesh(browser, name, tmp_path):
    from test_replay import SCENE, open_page

    from virtualarm_pin.viz.replay import export_html

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        short = scenario(name, ZOO[name], "pinocchio")
        short.data["sim"] |= {"duration": 0.05, "record_every": 5}
        result = short.run()
        html = export_html(result, tmp_path / "zoo.html")
    page, errors = open_page(browser, html.as_uri())
    drawn = dict(page.evaluate(SCENE)["robot"])
    assert errors == []
    visuals = len(result.robot().visual_model.geometryObjects)
    assert len(drawn) == visuals and all(count >= 1 for count in drawn.values()), drawn
    page.close()
