"""The robots users bring (issue 36, item 8): every fixed-base arm of example-robot-data in the zoo,
and MJCF arms as dm_control and gymnasium-robotics write them.

Each loads with the tip ``virtualarm info ROBOT`` lists for it, ``info`` runs on the bare file,
a goal-reaching run with the docs' first keys (``bandwidth`` only) reaches a point of a posture
near its start on Pinocchio's plant and on MuJoCo's, and the replay draws every visual mesh of
the model. dm_control's and gymnasium-robotics' files come from their packages, which CI installs
without their dependencies (``.ci/run``: only the XML and meshes are read). Hold-outs, kept out of
this list and tried by hand before a change is called done: erd:bravo7_no_ee (no velocity or
effort limits in its URDF), pybullet_data's kuka_iiwa and gymnasium-robotics' kitchen Franka.
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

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


#: MJCF robot -> its package, its file in the package, its tip and the joints it locks.
MJCF_ZOO: dict[str, tuple[str, str, str, dict[str, float]]] = {
    "dm_control manipulator": ("dm_control", "suite/manipulator.xml", "pinch site", {}),
    "dm_control reacher": ("dm_control", "suite/reacher.xml", "finger", {}),
    "dm_control jaco": ("dm_control", "third_party/kinova/jaco_arm.xml", "b_6", {}),
    "gymnasium fetch": (
        "gymnasium_robotics",
        "envs/assets/fetch/reach.xml",
        "robot0:grip",
        {"robot0:slide0": 0.0, "robot0:slide1": 0.0, "robot0:slide2": 0.0},
    ),
}


def mjcf_file(package: str, relative: str) -> Path:
    """A file of an installed package, found without importing it (its dependencies are not needed)."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        pytest.skip(f"{package} is not installed (.ci/run installs it: pip install --no-deps {package})")
    return Path(next(iter(spec.submodule_search_locations))) / relative


def robot_table(name: str) -> dict[str, Any]:
    """The ``[robot]`` table of a zoo robot (an erd name of ZOO or an MJCF of MJCF_ZOO)."""
    if name in ZOO:
        return {"urdf": name, "tip": ZOO[name]}
    package, relative, tip, lock = MJCF_ZOO[name]
    return {"mjcf": str(mjcf_file(package, relative)), "tip": tip, "lock": lock}


def loaded(name: str) -> Any:
    """The robot of a zoo name, loaded as a scenario loads it."""
    table = robot_table(name)
    arm = {"name": "hand", "at": table["tip"], "target": "initial", "bandwidth": 20.0}
    return Scenario.from_dict({"robot": table, "arms": [arm]}).load_robot()


def start_and_goal(name: str, tip: str) -> tuple[list[float], list[float]]:
    """The middle of the joint ranges, and the tip's position 0.3 rad further on every joint."""
    robot = loaded(name)
    lower, upper = robot.limits()
    finite = np.isfinite(lower) & np.isfinite(upper)
    start = np.where(finite, 0.5 * (lower + upper), 0.2)
    rng = np.random.default_rng(36)
    step = rng.choice([-0.3, 0.3], size=start.size)
    goal_angles = np.clip(start + step, np.where(finite, lower, -np.inf), np.where(finite, upper, np.inf))
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.to_q(goal_angles))
    return start.tolist(), data.oMf[robot.model.getFrameId(tip)].translation.tolist()


def scenario(name: str, plant: str) -> Scenario:
    table = robot_table(name)
    start, goal = start_and_goal(name, table["tip"])
    tip = table["tip"]
    return Scenario.from_dict(
        {
            "robot": table,
            "initial": {"q": start},
            "arms": [{"name": "hand", "at": tip, "target": goal, "bandwidth": 20.0}],
            "sim": {"duration": 4.0, "dt": 1e-3, "plant": plant, "record_every": 100},
        },
        source=f"<zoo {name}>",
    )


EVERY = sorted(ZOO) + sorted(MJCF_ZOO)


@pytest.mark.parametrize("name", EVERY)
def test_info_lists_the_tip_the_zoo_uses(name):
    table = robot_table(name)
    facts = survey(table.get("urdf") or table["mjcf"])
    if name in ZOO:  # a leaf, where the chains end
        assert table["tip"] in {chain["tip"] for chain in facts["chains"]}
    else:  # a site before the fingers (Fetch's grip): among the frames by joint
        assert any(table["tip"] in frames for frames in facts["frames"].values())
    assert facts["dof"] >= len(loaded(name).joint_names)


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["pinocchio", "mujoco"])
@pytest.mark.parametrize("name", EVERY)
def test_every_zoo_arm_reaches(name, plant):
    if plant == "mujoco":
        pytest.importorskip("mujoco", reason="MuJoCo is the [mujoco] extra (CI installs it)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a gain the step check trims, a mesh left out: said elsewhere
        result = scenario(name, plant).run()
    error = float(result.summary().final_error[0])
    assert error < 1e-3, f"{name} on {plant}: {error * 1000:.3f} mm"


@pytest.mark.browser
@pytest.mark.parametrize("name", EVERY)
def test_the_replay_draws_every_visual_mesh(browser, name, tmp_path):
    from test_replay import SCENE, open_page

    from virtualarm_pin.viz.replay import export_html

    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        short = scenario(name, "pinocchio")
        short.data["sim"] |= {"duration": 0.05, "record_every": 5}
        result = short.run()
        html = export_html(result, tmp_path / "zoo.html")
    left_out = [str(w.message) for w in said if "geometry left out" in str(w.message)]
    assert left_out == [], left_out
    page, errors = open_page(browser, html.as_uri())
    drawn = dict(page.evaluate(SCENE)["robot"])
    assert errors == []
    visuals = len(result.robot().visual_model.geometryObjects)
    assert visuals > 0, "no visual geometry loaded"  # dm_control's were all left out once
    assert len(drawn) == visuals and all(count >= 1 for count in drawn.values()), drawn
    page.close()
