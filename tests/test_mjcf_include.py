"""MJCF split over files with ``<include>`` (issue 36, item 1): gymnasium-robotics' layout.

Pinocchio's parser does not follow includes; the loader inlines them (relative to the including
file, nested, assets where the original's are) for Pinocchio, and MuJoCo reads the original. The
inlined robot is the one written out by hand; a missing or circular include is one line.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin.exceptions import RobotLoadError
from virtualarm_pin.model.mjcf import load_mjcf
from virtualarm_pin.model.survey import survey

BODY = """<mujoco>
  <body name="link1" pos="0 0 0.1">
    <joint name="j1" type="hinge" axis="0 0 1" range="-100 100"/>
    <inertial pos="0.15 0 0" mass="1" diaginertia="0.001 0.01 0.01"/>
    <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
    <include file="parts/forearm.xml"/>
  </body>
</mujoco>
"""
FOREARM = """<mujoco>
  <body name="link2" pos="0.3 0 0">
    <joint name="j2" type="hinge" axis="0 1 0" range="-100 100"/>
    <inertial pos="0.1 0 0" mass="0.5" diaginertia="0.001 0.005 0.005"/>
    <geom type="mesh" mesh="cube"/>
    <site name="tip" pos="0.2 0 0"/>
  </body>
</mujoco>
"""
MAIN = """<mujoco model="split">
  <compiler meshdir="assets"/>
  <include file="defaults.xml"/>
  <asset><mesh name="cube" file="cube.obj"/></asset>
  <worldbody>
    <include file="arm.xml"/>
  </worldbody>
</mujoco>
"""
DEFAULTS = '<mujoco><default><joint damping="0.1"/></default></mujoco>'
CUBE = "\n".join(
    [f"v {x} {y} {z}" for x in (0, 0.05) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]
    + ["f 1 2 4 3", "f 5 7 8 6", "f 1 5 6 2", "f 3 4 8 7", "f 1 3 7 5", "f 2 6 8 4"]
)


def split_robot(folder) -> str:
    (folder / "parts").mkdir()
    (folder / "assets").mkdir()
    (folder / "main.xml").write_text(MAIN)
    (folder / "defaults.xml").write_text(DEFAULTS)
    (folder / "arm.xml").write_text(BODY)
    (folder / "parts" / "forearm.xml").write_text(FOREARM)
    (folder / "assets" / "cube.obj").write_text(CUBE + "\n")
    return str(folder / "main.xml")


def test_an_included_robot_is_the_robot_written_in_one_file(tmp_path):
    robot = load_mjcf(split_robot(tmp_path), tip="tip")
    assert robot.joint_names == ("j1", "j2")
    one = tmp_path / "one.xml"
    whole = MAIN.replace('<include file="defaults.xml"/>', DEFAULTS[len("<mujoco>") : -len("</mujoco>")])
    body = BODY[len("<mujoco>") : -len("</mujoco>\n")].replace(
        '<include file="parts/forearm.xml"/>', FOREARM[len("<mujoco>") : -len("</mujoco>\n")]
    )
    one.write_text(whole.replace('<include file="arm.xml"/>', body))
    reference = load_mjcf(str(one), tip="tip")
    q = np.array([0.4, -0.3])
    for model in (robot.model, reference.model):
        assert model.nv == 2
    M = [pin.crba(m, m.createData(), q) for m in (robot.model, reference.model)]
    assert np.allclose(M[0], M[1])
    visual, _ = robot.geometry()
    meshes = [g for g in visual.geometryObjects if g.meshPath.endswith(".obj")]
    assert [g.meshPath for g in meshes] == [str(tmp_path / "assets" / "cube.obj")]
    assert survey(str(tmp_path / "main.xml"))["dof"] == 2


def test_a_missing_or_circular_include_is_one_line(tmp_path):
    path = tmp_path / "main.xml"
    path.write_text('<mujoco><worldbody><include file="gone.xml"/></worldbody></mujoco>')
    with pytest.raises(RobotLoadError, match=r"<include file='gone.xml'>: no such file"):
        load_mjcf(str(path))
    path.write_text('<mujoco><worldbody><include file="main.xml"/></worldbody></mujoco>')
    with pytest.raises(RobotLoadError, match="includes itself"):
        load_mjcf(str(path))


def test_the_included_robot_reaches_on_both_plants(tmp_path):
    from virtualarm_pin.scenario import Scenario

    pytest.importorskip("mujoco", reason="MuJoCo is the [mujoco] extra")
    path = split_robot(tmp_path)
    reference = load_mjcf(path, tip="tip")
    data = reference.model.createData()
    pin.framesForwardKinematics(reference.model, data, np.array([0.3, -0.2]))
    goal = data.oMf[reference.model.getFrameId("tip")].translation.tolist()
    for plant in ("pinocchio", "mujoco"):
        scenario = Scenario.from_dict(
            {
                "robot": {"mjcf": path, "tip": "tip"},
                "arms": [
                    {"name": "hand", "at": "tip", "target": goal, "stiffness": 30.0, "damping": [1.0, 0.5]}
                ],
                "sim": {"duration": 4.0, "dt": 1e-3, "plant": plant, "record_every": 100},
            },
            source="<split>",
        )
        result = scenario.run()
        assert np.linalg.norm(result.X[-1, 0] - goal) < 2e-3, plant
