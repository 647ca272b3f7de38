"""``virtualarm info ROBOT`` (issue 36, item 3): a bare URDF, MJCF or erd: name, no scenario.

The joints, frames, masses, branches and the chains a tip would make are read back against
Pinocchio's own model; the mistakes it names are those planted in a file; bad input is one line.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin.exceptions import RobotLoadError
from virtualarm_pin.model.survey import survey, survey_lines

#: Two links on a base: the second without <inertial>, its joint continuous without effort.
MASSLESS = """<robot name="massless">
  <link name="base"/>
  <link name="upper"><inertial><mass value="1.0"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
    ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="lower"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="2" effort="10"/></joint>
  <joint name="elbow" type="continuous"><parent link="upper"/><child link="lower"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/></joint>
</robot>
"""

#: An MJCF arm whose bodies, joints and sites share names, with a branch at its wrist.
MJCF = """<mujoco model="shared">
  <worldbody>
    <body name="arm" pos="0 0 0.1">
      <joint name="arm" type="hinge" axis="0 0 1" range="-2 2"/>
      <inertial pos="0.15 0 0" mass="1" diaginertia="0.001 0.01 0.01"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
      <body name="wrist" pos="0.3 0 0">
        <joint name="wrist" type="hinge" axis="0 1 0" range="-1 1"/>
        <inertial pos="0 0 0" mass="0.5" diaginertia="0.001 0.001 0.001"/>
        <geom type="sphere" size="0.03"/>
        <body name="left" pos="0.05 0.02 0"><joint name="left" type="slide" axis="0 1 0" range="0 0.02"/>
          <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
          <geom type="box" size="0.01 0.01 0.01"/></body>
        <body name="right" pos="0.05 -0.02 0"><joint name="right" type="slide" axis="0 1 0" range="-0.02 0"/>
          <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
          <geom type="box" size="0.01 0.01 0.01"/><site name="right"/></body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_the_panda_is_listed_as_pinocchio_reads_it():
    facts = survey("erd:panda")
    model = pin.buildModelFromUrdf(str(_erd_path("panda")))
    assert [j["name"] for j in facts["joints"]] == list(model.names)[1:]
    assert facts["dof"] == model.nv == 9
    shoulder = facts["joints"][0]
    assert (shoulder["lower"], shoulder["upper"]) == pytest.approx(
        (model.lowerPositionLimit[0], model.upperPositionLimit[0])
    )
    assert shoulder["effort"] == pytest.approx(model.effortLimit[0])
    assert facts["mass_kg"] == pytest.approx(sum(i.mass for i in model.inertias[1:]))
    assert facts["branches"] == ["panda_joint7"]
    chains = {c["tip"]: c["joints"] for c in facts["chains"]}
    assert chains["panda_hand_tcp"] == 7 and chains["panda_leftfinger"] == 8
    assert "panda_hand" in facts["frames"]["panda_joint7"]
    assert facts["mistakes"] == []


def _erd_path(name: str):
    from virtualarm_pin.model.sources import _erd_urdf

    return _erd_urdf(name)[0]


def test_the_mistakes_planted_in_a_urdf_are_named(tmp_path):
    path = tmp_path / "massless.urdf"
    path.write_text(MASSLESS)
    facts = survey(str(path))
    mistakes = " | ".join(facts["mistakes"])
    assert "joint elbow has no mass" in mistakes.replace("the link of ", "")
    assert "mass matrix is singular" in mistakes
    assert "joint elbow has no effort limit" in mistakes
    assert "shoulder" not in mistakes  # its link has a mass and its joint every limit
    lines = survey_lines(facts)
    assert lines[0].startswith(f"robot {path}: 2 joints")
    assert any(line.startswith("check: the link of joint elbow has no mass") for line in lines)


def test_an_mjcf_file_with_shared_names_and_a_branch(tmp_path):
    path = tmp_path / "shared.xml"
    path.write_text(MJCF)
    facts = survey(str(path))
    assert [j["name"] for j in facts["joints"]] == ["arm", "wrist", "left", "right"]
    assert [j["type"] for j in facts["joints"]] == ["revolute", "revolute", "prismatic", "prismatic"]
    assert facts["branches"] == ["wrist"]
    assert {c["tip"] for c in facts["chains"]} >= {"left"}


def test_the_cli_prints_text_and_json_and_one_line_for_a_bad_file(tmp_path):
    run = [sys.executable, "-m", "virtualarm_pin.cli", "info"]
    text = subprocess.run([*run, "erd:ur5"], capture_output=True, text=True, timeout=120)
    assert text.returncode == 0 and text.stdout.startswith("robot erd:ur5: 6 joints"), text.stderr
    assert "chains it could run" in text.stdout
    out = subprocess.run([*run, "erd:ur5", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and json.loads(out.stdout)["dof"] == 6
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    for argument in (str(bad), str(tmp_path / "missing.xml"), "erd:nonesuch"):
        failed = subprocess.run([*run, argument], capture_output=True, text=True, timeout=120)
        assert failed.returncode == 2 and failed.stderr.count("\n") == 1, (argument, failed.stderr)
        assert "Traceback" not in failed.stderr


def test_a_missing_file_is_a_robot_load_error():
    with pytest.raises(RobotLoadError, match="does not exist"):
        survey("/nonexistent/arm.xml")


def test_a_tip_whose_name_a_body_its_joint_and_a_site_share_loads_and_reaches(tmp_path):
    """dm_control names a body, its joint and its site alike: the tip is the body (issue 36, row 1)."""
    from virtualarm_pin.scenario import Scenario
    from virtualarm_pin.sim.simulation import simulate

    path = tmp_path / "shared.xml"
    path.write_text(MJCF)
    full = pin.buildModelFromMJCF(str(path))
    data = full.createData()
    pin.framesForwardKinematics(full, data, np.array([0.4, 0.3, 0.0, -0.01]))
    goal = data.oMf[full.getFrameId("right", pin.FrameType.BODY)].translation
    arm = {"name": "hand", "at": "right", "target": goal.tolist(), "stiffness": 20.0}
    arm["damping"] = {"ratio": 1.0}
    scenario = Scenario.from_dict(
        {"robot": {"mjcf": str(path), "tip": "right"}, "arms": [arm], "sim": {"duration": 4.0, "dt": 5e-4}},
        source="<shared>",
    )
    system = scenario.build()
    assert system.robot.joint_names == ("arm", "wrist", "right")
    names = [(f.name, f.type) for f in system.model.frames]
    assert ("right", pin.FrameType.BODY) in names and ("right", pin.FrameType.OP_FRAME) in names
    visual, collision = system.robot.geometry()
    assert len(visual.geometryObjects) == len(collision.geometryObjects) == 4
    result = simulate(system, duration=4.0, dt=5e-4, record_every=100)
    assert np.linalg.norm(result.X[-1, 0] - goal) < 2e-3


def test_loading_a_robot_with_a_massless_link_names_the_link_and_the_way_out(tmp_path):
    from virtualarm_pin import load_robot

    path = tmp_path / "massless.urdf"
    path.write_text(MASSLESS)
    with pytest.raises(RobotLoadError) as caught:
        load_robot(str(path))
    message = str(caught.value)
    assert "mass matrix is singular" in message and "the links of elbow have no mass" in message
    assert "[robot] lock" in message


def test_the_python_api_exports_its_classes_and_shows_the_kinds_keywords():
    import inspect
    import pydoc

    import virtualarm_pin
    from virtualarm_pin.system import KIND_KEYWORDS

    for name in ("Obstacle", "LimitsConfig", "AvoidanceConfig", "LiveSession", "VirtualArmSystem"):
        assert name in virtualarm_pin.__all__ and getattr(virtualarm_pin, name).__name__ == name
    parameters = inspect.signature(virtualarm_pin.VirtualArmSystem.build).parameters
    assert KIND_KEYWORDS <= set(parameters) and {"obstacles", "avoidance", "hold"} <= set(parameters)
    assert "hold=None" in pydoc.render_doc(virtualarm_pin.VirtualArmSystem.build)
    with pytest.raises(AttributeError, match="no attribute 'Nonesuch'"):
        virtualarm_pin.Nonesuch


def test_zero_range_limits_are_named_and_taken_as_unbounded():
    """erd:double_pendulum's URDF leaves lower and upper out: URDF's default is [0, 0]."""
    from virtualarm_pin import load_robot

    assert any("joint2 has the limits [0, 0]" in line for line in survey("erd:double_pendulum")["mistakes"])
    with pytest.warns(
        UserWarning, match=r"joints joint1, joint2 have the limits \[0, 0\].*taken as unbounded"
    ):
        robot = load_robot("erd:double_pendulum", tip="link2")
    lower, upper = robot.limits()
    assert np.all(np.isneginf(lower)) and np.all(np.isposinf(upper))
