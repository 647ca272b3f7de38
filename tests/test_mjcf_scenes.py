"""MJCF as dm_control and gymnasium-robotics write it (issue 36, item 1), in small files of our own.

Scenes whose first body is a floor or a mocap target, a second ``<asset>`` section, free objects
beside the arm, a body with several joints (Fetch's base: one Pinocchio "Composite" joint), a
mocap weld holding the hand, a tendon, a joint equality and a sensor on fingers that are locked
(welded, deleted: what referred to them would not compile), ``<mujocoinclude>``, and a
file Pinocchio's parser cannot read at all: each loads, or ends in one line naming the way out.
The zoo (tests/test_zoo.py) runs the real files where their packages are installed.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin.exceptions import ChainError
from virtualarm_pin.model import mjcf_include
from virtualarm_pin.model.mjcf import load_mjcf
from virtualarm_pin.model.sources import in_one_line
from virtualarm_pin.scenario import Scenario

ARM = """
    <body name="base" pos="0 0 0.1">{base_joints}
      <inertial pos="0 0 0" mass="2" diaginertia="0.01 0.01 0.01"/>
      <body name="link1" pos="0 0 0.05">
        <joint name="j1" type="hinge" axis="0 0 1" range="-2 2"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.001 0.01 0.01"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" material="arm"/>
        <body name="link2" pos="0.3 0 0">
          <joint name="j2" type="hinge" axis="0 1 0" range="-2 2"/>
          <inertial pos="0.1 0 0" mass="0.5" diaginertia="0.001 0.005 0.005"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" material="arm"/>
          <site name="tip" pos="0.2 0 0"/>
          <body name="finger" pos="0.2 0 0">
            <joint name="f1" type="slide" axis="0 1 0" range="0 0.04"/>
            <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
            <geom type="box" size="0.01 0.01 0.02"/>
          </body>
          <body name="finger2" pos="0.2 0 0">
            <joint name="f2" type="slide" axis="0 -1 0" range="0 0.04"/>
            <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
            <geom type="box" size="0.01 0.01 0.02"/>
          </body>
        </body>
      </body>
    </body>"""
SLIDES = """
      <joint name="slide0" type="slide" axis="1 0 0" damping="1e11"/>
      <joint name="slide1" type="slide" axis="0 1 0" damping="1e11"/>"""
SCENE = """<mujoco model="scene">
  <compiler angle="radian"/>
  <asset><texture name="grid" type="2d" builtin="checker" width="64" height="64"/></asset>
  <asset><material name="arm" rgba="0.7 0.5 0.3 1"/><material name="floor" texture="grid"/></asset>
  <worldbody>
    <body name="floor0" pos="0.8 0.7 0"><site name="target0" pos="0 0 0.5"/></body>
    <body name="mocap" mocap="true"><geom type="box" size="0.01 0.01 0.01" contype="0"/></body>
    {arm}
    <body name="cube" pos="0.4 0.4 0.05"><freejoint/><geom type="box" size="0.02 0.02 0.02"/></body>
  </worldbody>
  <equality><weld body1="mocap" body2="link2"/><joint joint1="f1" joint2="f2"/></equality>
  <sensor><jointpos joint="f1"/></sensor>
  <tendon><fixed name="grasp"><joint joint="f1" coef="0.5"/><joint joint="f2" coef="0.5"/></fixed></tendon>
  <actuator><general name="grip" tendon="grasp"/></actuator>
</mujoco>
"""


def scene(tmp_path, *, base_joints: str = "") -> str:
    path = tmp_path / "scene.xml"
    path.write_text(SCENE.format(arm=ARM.format(base_joints=base_joints)))
    return str(path)


def test_a_scene_whose_first_body_is_no_robot_loads_the_robot(tmp_path):
    """Pinocchio's parser reads only the first body of <worldbody> (it was a floor: no joint)."""
    path = scene(tmp_path)
    assert pin.buildModelFromMJCF(path).nq == 0  # what the parser makes of the file itself
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the weld the plant leaves off: tested below
        robot = load_mjcf(path, tip="tip")
    assert robot.joint_names == ("j1", "j2")
    assert not robot.model.existFrame("cube")  # a free object beside the robot: the plant's alone
    geometry = robot.visual_model  # the materials of the second <asset> are found
    assert {"link1Geom_0", "link2Geom_0"} <= {g.name for g in geometry.geometryObjects}


def test_a_body_with_several_joints_is_locked_by_naming_its_joints(tmp_path):
    path = scene(tmp_path, base_joints=SLIDES)
    with pytest.raises(ChainError) as caught:
        load_mjcf(path, tip="tip")
    line = str(caught.value)
    assert "slide0, slide1 move one body" in line and "lock = {" in line and "\n" not in line
    with pytest.raises(ChainError, match="lock all of them, not only slide0"):
        load_mjcf(path, tip="tip", lock={"slide0": 0.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        robot = load_mjcf(path, tip="tip", lock={"slide0": 0.1, "slide1": -0.2})
    assert robot.joint_names == ("j1", "j2")
    assert robot.locked["slide0"] == 0.1 and robot.locked["slide1"] == -0.2  # what the plant welds
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.to_q(np.zeros(2)))
    assert np.allclose(data.oMf[robot.model.getFrameId("base")].translation, [0.1, -0.2, 0.1])


@pytest.fixture
def mujoco():
    return pytest.importorskip("mujoco", reason="MuJoCo is the [mujoco] extra (CI installs it)")


def test_the_plant_leaves_off_a_weld_on_the_chain_and_the_tendons_of_locked_joints(tmp_path, mujoco):
    path = scene(tmp_path, base_joints=SLIDES)
    lock = {"slide0": 0.0, "slide1": 0.0}
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        robot = load_mjcf(path, tip="tip", lock=lock)
    held = [str(w.message) for w in said if "leaves off" in str(w.message)]
    assert len(held) == 1 and "<weld> mocap - link2" in held[0]
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.to_q(np.array([0.8, 0.6])))
    goal = data.oMf[robot.model.getFrameId("tip")].translation.tolist()  # a posture away from the start
    scenario = Scenario.from_dict(
        {
            "robot": {"mjcf": path, "tip": "tip", "lock": lock},
            "initial": {"q": [0.3, 0.4]},
            "arms": [{"name": "hand", "at": "tip", "target": goal, "bandwidth": 10.0}],
            "sim": {"duration": 3.0, "plant": "mujoco", "record_every": 50},
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        error = float(scenario.run().summary().final_error[0])
    assert error < 1e-3  # held by the weld, the hand would stay where it started


def test_an_included_mujocoinclude_file_is_inlined(tmp_path):
    (tmp_path / "arm.xml").write_text(f"<mujocoinclude>{ARM.format(base_joints='')}</mujocoinclude>")
    main = tmp_path / "main.xml"
    main.write_text(
        '<mujoco><compiler angle="radian"/><asset><material name="arm"/></asset>'
        '<worldbody><include file="arm.xml"/></worldbody></mujoco>'
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert load_mjcf(main, tip="tip").joint_names == ("j1", "j2")


def test_a_file_pinocchio_cannot_read_is_read_as_mujoco_reads_it(tmp_path, mujoco, monkeypatch):
    """Where Pinocchio's parser fails on the file (dm_control's Jaco), MuJoCo's flattened XML is parsed."""
    path = scene(tmp_path)
    tried = []

    def parser(file: str) -> pin.Model:
        tried.append(Path(file).read_text())
        if len(tried) == 1:
            raise IndexError("unordered_map::at")  # what Pinocchio raised on the Jaco
        return pin.buildModelFromMJCF(file)

    model, why = mjcf_include.pinocchio_reads(tmp_path / "scene.xml", path, parser)
    assert isinstance(why, IndexError) and len(tried) == 2 and tried[0] != tried[1]
    assert model.nq == 4  # j1, j2, f1, f2 (the cube left out)
    assert in_one_line(
        RuntimeError("From file: x.cpp\nin function: f\nmessage:\nCannot find material grid")
    ) == ("Cannot find material grid")


def test_the_default_start_is_zero_or_the_nearest_inside_the_limits(tmp_path):
    """Fetch's torso lifts from 0.0386 m: the default start (zero) was refused and nothing ran."""
    from virtualarm_pin.law.plan import INSIDE

    path = tmp_path / "scene.xml"
    path.write_text(
        SCENE.format(arm=ARM.format(base_joints="")).replace(
            'axis="0 1 0" range="-2 2"', 'axis="0 1 0" range="0.2 1"'
        )
    )
    arm = {"name": "hand", "at": "tip", "target": "initial", "bandwidth": 10.0}
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        system = Scenario.from_dict({"robot": {"mjcf": str(path), "tip": "tip"}, "arms": [arm]}).build()
    assert np.allclose(system.q0, [0.0, 0.2 + INSIDE])
    (line,) = [str(w.message) for w in said if "default start posture" in str(w.message)]
    assert f"j2 = {0.2 + INSIDE:g}" in line and "j1" not in line
