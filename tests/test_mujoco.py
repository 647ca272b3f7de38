"""MuJoCo as the second plant, and MJCF robots (MuJoCo is in the test extra, so CI runs these)."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_q, robot

from virtualarm_pin.cli import main
from virtualarm_pin.config import SimConfig
from virtualarm_pin.exceptions import ChainError, ParameterError
from virtualarm_pin.io.result import Result
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.system import VirtualArmSystem

try:
    import mujoco
except ImportError:
    if os.environ.get("CI") == "true":
        raise RuntimeError("CI must install MuJoCo (the test extra has it)") from None
    pytest.skip("MuJoCo is not installed: pip install 'virtualarm_pin[mujoco]'", allow_module_level=True)

from virtualarm_pin.model.mjcf import compare_with_mujoco, full_mass_matrix, load_mjcf
from virtualarm_pin.plants import mujoco as mujoco_plant


def mujoco_twin(rob, config: SimConfig | None = None):
    text = mujoco_plant.mjcf(rob, config or SimConfig(plant="mujoco"))
    return mujoco.MjModel.from_xml_string(text)


@pytest.mark.parametrize("name", ["planar3", "planar5", "kinova", "panda", "ur5"])
def test_the_mujoco_model_has_our_mass_matrix_and_gravity(name, rng):
    rob = robot(name)
    assert compare_with_mujoco(rob, mujoco_twin(rob), postures=5) == ""
    model = mujoco_twin(rob)
    data, pdata = mujoco.MjData(model), rob.model.createData()
    for _ in range(3):  # and by hand, at random postures
        q = random_q(rob, rng)
        data.qpos[:] = rob.to_angles(q)
        mujoco.mj_forward(model, data)
        mass = pin.crba(rob.model, pdata, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        assert np.abs(full_mass_matrix(model, data) - mass).max() < 1e-9
        assert np.abs(data.qfrc_bias - pin.computeGeneralizedGravity(rob.model, pdata, q)).max() < 1e-9


def fig3a(integrator: str, plant: str) -> Result:
    scenario = Scenario.load("paper:fig3a")
    scenario.data["sim"].update(integrator=integrator, plant=plant)
    return scenario.run()


def test_fig3a_on_both_plants():
    for integrator, bound in (("rk4", 5e-3), ("semi_implicit_euler", 1e-12)):
        ours, theirs = fig3a(integrator, "pinocchio"), fig3a(integrator, "mujoco")
        assert theirs.meta["plant"] == "mujoco" and set(theirs.arrays) == set(ours.arrays)
        assert np.abs(ours.q - theirs.q).max() <= bound, integrator
        assert np.abs(ours.H - theirs.H).max() <= max(bound, 1e-9) * abs(ours.H[0])
        assert theirs.final_errors()[0] < 1e-3


def test_the_mujoco_plant_gets_the_clamped_torques_and_the_barrier():
    from test_limits import reaching_out

    from virtualarm_pin.law.limits import LimitsConfig
    from virtualarm_pin.sim.simulation import simulate

    system = reaching_out(
        LimitsConfig(joints=True, margin=0.15, stiffness=50.0, effort=True, torque_rate=500.0)
    )
    from virtualarm_pin.exceptions import ClampFedEnergy

    def caught(settings):  # the rate clamp feeds this loop more than H(0) by 0.342 s
        try:
            simulate(system, **settings)
        except ClampFedEnergy as exc:
            return exc.result
        raise AssertionError("the run did not stop")

    ours = caught({"duration": 1.0})
    theirs = caught({"config": SimConfig(duration=1.0, plant="mujoco")})
    assert np.abs(theirs.tau).max() <= 10.0 + 1e-12 and theirs.U.max() > 0
    assert ours.t[-1] == theirs.t[-1] < 0.5  # both stop, at the same step
    assert np.abs(ours.q - theirs.q).max() <= 1e-9
    for key in ("clamp_effort_steps", "clamp_rate_steps"):
        assert theirs.meta[key] == ours.meta[key] and sum(ours.meta[key]) > 0, key
    assert theirs.meta["clamp_rate_work_J"] == pytest.approx(ours.meta["clamp_rate_work_J"], rel=1e-9)


def reach_scenario(urdf: str, tip: str | None, q0: list[float], target: list[float]) -> Scenario:
    from virtualarm_pin.model.robot import load_robot

    rob = load_robot(urdf, tip=tip)
    damping = [1.0, 1.0, 0.8, 0.8, 0.3, 0.2, 0.05][: rob.dof]
    arms = [
        {"name": j, "at": f"joint:{j}", "target": "initial", "stiffness": 0.2, "damping": damping}
        for j in rob.joint_names
    ]
    hand_damping = [10.0, 10.0, 8.0, 8.0, 2.0, 1.0, 0.3][: rob.dof]
    arms.append(
        {"name": "hand", "at": rob.tip, "target": target, "stiffness": 200.0, "damping": hand_damping}
    )
    robot_table = {"urdf": urdf, **({"tip": tip} if tip else {})}
    return Scenario.from_dict(
        {
            "robot": robot_table,
            "initial": {"q": q0},
            "arms": arms,
            "sim": {"duration": 10.0, "plant": "mujoco"},
        }
    )


@pytest.mark.parametrize(
    ("urdf", "tip", "q0", "target"),
    [
        ("erd:panda", "panda_hand", [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8], [0.4, 0.3, 0.5]),
        ("erd:ur5", None, [0.0, -1.0, 1.0, -1.0, 0.5, 0.0], [0.35, 0.25, 0.35]),
    ],
)
def test_an_arm_per_joint_and_the_hand_reach_on_mujoco(urdf, tip, q0, target):
    result = reach_scenario(urdf, tip, q0, target).run()
    assert result.meta["plant"] == "mujoco"
    assert result.final_errors()[-1] < 0.01
    assert np.linalg.norm(result.X[0, -1] - target) > 0.1  # it had somewhere to go


def test_without_mujoco_the_plant_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["simulate", "paper:fig3a", "--out", str(tmp_path / "r.npz"), "--plant", "mujoco"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'virtualarm_pin[mujoco]'" in err[0] and "sim.plant" in err[0]


def test_cli_plant_option_and_summary(tmp_path, capsys):
    out = tmp_path / "r.npz"
    scenario = Scenario.load("paper:fig3b")
    scenario.data["sim"]["duration"] = 0.5
    path = tmp_path / "s.toml"
    path.write_text(scenario.to_toml())
    assert main(["simulate", str(path), "--out", str(out), "--plant", "mujoco", "--quiet"]) == 0
    assert "on the mujoco plant" in capsys.readouterr().out
    assert Result.load(out).meta["plant"] == "mujoco"


def test_contacts_need_mujoco_and_bring_the_collision_geometry():
    with pytest.raises(ParameterError, match=r"sim\.contacts: contacts are simulated by MuJoCo only"):
        SimConfig(contacts=True)
    rob = robot("panda")
    with_contacts = mujoco_twin(rob, SimConfig(plant="mujoco", contacts=True))
    assert with_contacts.ngeom == len(rob.collision_model.geometryObjects) and mujoco_twin(rob).ngeom == 0
    scenario = reach_scenario(
        "erd:panda", "panda_hand", [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8], [0.4, 0.3, 0.5]
    )
    scenario.data["sim"].update(contacts=True, duration=0.2)
    assert np.all(np.isfinite(scenario.run().q))


# -- MJCF robots -------------------------------------------------------------------------------

ARM7 = """<mujoco model="arm7">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.7"/>
  <default>
    <joint damping="0.5" armature="0.05" range="-2.8 2.8"/>
    <default class="wrist">
      <joint damping="0.1" armature="0.01" axis="0 1 0"/>
      <geom type="capsule" size="0.03" density="800"/>
    </default>
    <geom type="capsule" size="0.04" density="1000"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.5"/>
    <body name="link1" pos="0 0 0.1">
      <joint name="j1" axis="0 0 1"/>
      {inertial1}
      <geom fromto="0 0 0 0 0 0.3"/>
      <body name="link2" pos="0 0 0.3" quat="0.9238795 0 0.3826834 0">
        <joint name="j2" axis="0 1 0"/>
        {inertial2}
        <geom fromto="0 0 0 0 0 0.3"/>
        <body name="link3" pos="0 0 0.3">
          <joint name="j3" axis="0 0 1" pos="0 0 0.05"/>
          <geom fromto="0 0 0 0 0 0.25"/>
          <body name="link4" pos="0 0 0.25" euler="0.3 0 0">
            <joint name="j4" axis="1 0 0"/>
            <geom fromto="0 0 0 0 0.05 0.25"/>
            <body name="link5" pos="0 0.05 0.25">
              <joint name="j5" class="wrist"/>
              <geom class="wrist" fromto="0 0 0 0 0 0.15"/>
              <body name="link6" pos="0 0 0.15">
                <joint name="j6" class="wrist" axis="1 0 0"/>
                <geom class="wrist" fromto="0 0 0 0 0 0.1"/>
                <body name="link7" pos="0 0 0.1">
                  <joint name="j7" class="wrist" axis="0 0 1"/>
                  <geom class="wrist" fromto="0 0 0 0 0 0.05"/>
                  <site name="tip" pos="0 0 0.08"/>
                  {extra}
                  <body name="flange" pos="0 0 0.06"><geom type="box" size="0.03 0.03 0.01"/></body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="ball" pos="0.5 0 0.2"><freejoint/><geom type="sphere" size="0.05"/></body>
  </worldbody>
  {tail}
</mujoco>
"""
EXPLICIT = {
    "inertial1": '<inertial pos="0.01 0 0.15" mass="2.0" fullinertia="0.02 0.021 0.005 0.001 0 0.0005"/>',
    "inertial2": (
        '<inertial pos="0 0.01 0.12" quat="0.98 0.1 0.1 0.1" mass="1.5" diaginertia="0.015 0.014 0.004"/>'
    ),
}


def write_arm(tmp_path, name="arm.xml", *, explicit: bool, extra: str = "", tail: str = "") -> str:
    fields = EXPLICIT if explicit else {"inertial1": "", "inertial2": ""}
    path = tmp_path / name
    path.write_text(ARM7.format(**fields, extra=extra, tail=tail))
    return str(path)


def mjcf_scenario(path: str, **robot_keys) -> Scenario:
    damping = [3.0, 3.0, 2.0, 2.0, 0.5, 0.3, 0.1]
    joints = [j for j in ("j1", "j2", "j3", "j4", "j5", "j6", "j7") if j not in robot_keys.get("lock", {})]
    return Scenario.from_dict(
        {
            "robot": {"mjcf": path, "tip": "tip", **robot_keys},
            "initial": {"q": [0.1, 0.3, 0.2, -0.5, 0.2, 0.3, 0.0][: len(joints)]},
            "arms": [
                {"name": "mid", "at": "joint:j5", "target": "initial", "stiffness": 1.0, "damping": 0.1},
                {
                    "name": "hand",
                    "at": "tip",
                    "target": [0.3, 0.2, 0.9],
                    "stiffness": 100.0,
                    "damping": damping[: len(joints)],
                },
            ],
            "sim": {"duration": 3.0},
        }
    )


@pytest.mark.parametrize("explicit", [True, False], ids=["explicit-inertials", "inertias-from-geoms"])
def test_an_mjcf_arm_runs_the_same_on_both_plants(tmp_path, explicit):
    path = write_arm(tmp_path, explicit=explicit)
    rob = load_mjcf(path, tip="tip")
    assert rob.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6", "j7")
    assert np.allclose(rob.model.gravity.linear, [0, 0, -9.7])  # the file's gravity option
    assert np.allclose(rob.model.armature, [0.05] * 4 + [0.01] * 3)  # default classes
    plant = mujoco_plant.build(mjcf_scenario(path).build(), SimConfig(plant="mujoco"))
    assert compare_with_mujoco(rob, plant, postures=5) == ""
    assert mujoco.mj_name2id(plant, mujoco.mjtObj.mjOBJ_BODY, "ball") > 0  # off the chain: kept there
    assert not rob.model.existFrame("ball")  # ... and left out of the control model
    assert np.all(plant.dof_damping[plant.jnt_dofadr[:7]] == 0.0)  # the file's damping: not in ABA
    scenario = mjcf_scenario(path)
    ours = scenario.run()
    scenario.data["sim"]["plant"] = "mujoco"
    theirs = scenario.run()
    assert np.abs(ours.q - theirs.q).max() < 1e-9 and theirs.final_errors()[-1] < 0.01
    assert Result.load(theirs.save(tmp_path / "r.npz")).robot().joint_names == rob.joint_names


def test_a_locked_mjcf_joint_is_welded_in_the_plant_too(tmp_path):
    path = write_arm(tmp_path, explicit=True)
    scenario = mjcf_scenario(path, lock={"j4": 0.4, "j2": -0.3})
    ours = scenario.run()
    scenario.data["sim"]["plant"] = "mujoco"
    theirs = scenario.run()
    assert ours.joint_names == ("j1", "j3", "j5", "j6", "j7")
    assert np.abs(ours.q - theirs.q).max() < 1e-9


BALL = (
    '<body name="ballj" pos="0 0 0.02"><joint name="wrist_ball" type="ball"/><geom size="0.01"/>'
    '<site name="tip2"/></body>'
)
TENDON = (
    '<tendon><fixed name="couple"><joint joint="j5" coef="1"/><joint joint="j6" coef="-1"/></fixed></tendon>'
)
EQUALITY = '<equality><joint joint1="j6" joint2="j7"/></equality>'


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"extra": BALL}, "joint 'wrist_ball' is a ball joint"),
        ({"tail": TENDON}, "chain joint 'j5' is driven by tendon 'couple'"),
        ({"tail": EQUALITY}, "chain joint 'j6' is driven by an equality constraint"),
    ],
)
def test_joints_an_mjcf_chain_cannot_have_are_refused_in_one_line(tmp_path, capsys, kwargs, text):
    path = write_arm(tmp_path, explicit=True, **kwargs)
    scenario = tmp_path / "s.toml"
    tip = "tip2" if "tip2" in kwargs.get("extra", "") else "tip"
    arm = f'at = "{tip}"\ntarget = "initial"\nstiffness = 1.0\ndamping = 1.0\n'
    scenario.write_text(f'[robot]\nmjcf = "{path}"\ntip = "{tip}"\n[[arms]]\n{arm}')
    assert main(["info", str(scenario)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err


def test_a_floating_base_mjcf_is_refused(tmp_path):
    path = tmp_path / "floating.xml"
    path.write_text(
        '<mujoco><worldbody><body name="base"><freejoint name="root"/><geom size="0.1"/>'
        '<body name="l1"><joint name="j1"/><geom size="0.05"/><site name="tip"/></body></body>'
        "</worldbody></mujoco>"
    )
    with pytest.raises(ChainError, match="body 'base' has a free joint"):
        load_mjcf(path, tip="tip")


def test_exactly_one_of_urdf_and_mjcf(tmp_path):
    from virtualarm_pin.exceptions import ScenarioError

    arm = {"at": "tip", "target": "initial", "stiffness": 1.0, "damping": 1.0}
    for robot_table in ({"urdf": "planar3", "mjcf": "x.xml"}, {"tip": "tip"}):
        with pytest.raises(ScenarioError, match="robot: needs exactly one of urdf, mjcf and compose"):
            Scenario.from_dict({"robot": robot_table, "arms": [arm]})


def test_the_mujoco_loop_example_runs():
    import re
    import subprocess
    from pathlib import Path

    example = Path(__file__).resolve().parent.parent / "examples" / "mujoco_loop.py"
    done = subprocess.run(
        [sys.executable, str(example), "--seconds", "10"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    (hand,) = re.findall(r"hand\s+final error\s+([0-9.]+) mm", done.stdout)
    assert float(hand) < 10.0  # the hand reaches within 1 cm, as simulate has it


# -- obstacles ---------------------------------------------------------------------------------


def test_with_contacts_the_obstacles_are_geoms_of_the_world_and_the_hand_goes_around():
    from virtualarm_pin.plants.mujoco import build

    data = Scenario.load("examples/panda_obstacle.toml").data
    data["sim"] = {"duration": 3.0, "dt": 0.001, "plant": "mujoco", "contacts": True}
    scenario = Scenario.from_dict(data, source="obstacle")
    system = scenario.build()
    model = build(system, scenario.sim)
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ball")
    assert ball >= 0 and model.geom_bodyid[ball] == 0  # static, in the world
    assert model.geom_size[ball][0] == 0.05 and np.allclose(model.geom_pos[ball], [0.218, 0.2475, 0.5439])
    result = scenario.run(system=system)
    assert result.meta["plant"] == "mujoco"
    assert result.clearance.min() > 0.02 and result.U.max() > 0.1  # the repulsion kept it clear


def test_an_mjcf_robot_gets_the_obstacles_as_geoms(tmp_path):
    from virtualarm_pin.law.obstacles import Obstacle
    from virtualarm_pin.plants.mujoco import build

    rob = load_mjcf(write_arm(tmp_path, explicit=True))
    arm = VirtualArm(name="tip", at=rob.tip, target=[0.3, 0.2, 0.4], stiffness=50.0, damping=2.0)
    box = Obstacle.from_table(
        {"name": "crate", "shape": "box", "size": [0.2, 0.1, 0.4], "position": [1, 0, 0]}, "o"
    )
    system = VirtualArmSystem.build(rob, [arm], q0=[0.1] * rob.dof, obstacles=[box])
    model = build(system, SimConfig(plant="mujoco", contacts=True))
    crate = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "crate")
    assert crate >= 0 and np.allclose(model.geom_size[crate], [0.1, 0.05, 0.2])
    assert (
        mujoco.mj_name2id(build(system, SimConfig(plant="mujoco")), mujoco.mjtObj.mjOBJ_GEOM, "crate") == -1
    )


# -- MJCF files as published: servos, springs, gravcomp, inertias left to the geoms ---------------

HOLD = {"name": "hand", "at": "tip", "target": "initial", "stiffness": 1.0, "damping": 1.0}
SERVO2 = """<mujoco model="servo2">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="a" pos="0 0 0.1">
      <joint name="s1" axis="0 1 0" stiffness="5"/>
      <inertial pos="0 0 0.15" mass="1.0" diaginertia="0.01 0.01 0.002"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
      <body name="b" pos="0 0 0.3" gravcomp="1">
        <joint name="s2" axis="0 1 0"/>
        <inertial pos="0 0 0.1" mass="0.5" diaginertia="0.004 0.004 0.001"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.02"/>
        <site name="tip" pos="0 0 0.2"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position joint="s2" kp="50" kv="2"/>
    <motor joint="s1" gear="10"/>
  </actuator>
</mujoco>
"""


def two_plants(path: str, q0: list[float], target: list[float], **robot_keys):
    """The same scenario run on Pinocchio's ABA and on MuJoCo."""
    data = {
        "robot": {"mjcf": path, "tip": "tip", **robot_keys},
        "initial": {"q": q0},
        "arms": [{"name": "hand", "at": "tip", "target": target, "stiffness": 100.0, "damping": 1.0}],
        "sim": {"duration": 2.0},
    }
    ours = Scenario.from_dict(data).run()
    data["sim"]["plant"] = "mujoco"
    return ours, Scenario.from_dict(data).run()


def test_the_files_servos_springs_and_gravcomp_stay_out_of_the_plant(tmp_path):
    """A position servo (kp 50, kv 2), a motor, a joint spring and gravcomp: the plant drives the
    chain by our torques alone, so both plants give the same run."""
    path = tmp_path / "servo2.xml"
    path.write_text(SERVO2)
    plant = mujoco_plant.build(
        Scenario.from_dict(
            {
                "robot": {"mjcf": str(path), "tip": "tip"},
                "initial": {"q": [0.2, 0.5]},
                "arms": [HOLD],
            }
        ).build(),
        SimConfig(plant="mujoco"),
    )
    data = mujoco.MjData(plant)
    data.qpos[:], data.qvel[:], data.ctrl[:] = [0.2, 0.5], [0.3, -0.4], [0.7, 0.4]
    mujoco.mj_forward(plant, data)
    assert np.abs(data.qfrc_passive).max() == 0.0 and np.abs(data.qfrc_actuator).max() == 0.0
    ours, theirs = two_plants(str(path), [0.2, 0.5], [0.25, 0.0, 0.45])
    assert np.abs(ours.q - theirs.q).max() < 1e-9
    assert np.linalg.norm(theirs.X[-1, 0] - theirs.X_target[-1, 0]) < 0.01


HOLDOUT = """<mujoco model="geoms">
  <compiler angle="radian"/>
  <option gravity="0 0 0"/>
  <asset><mesh name="prism" file="prism.stl"/></asset>
  <default>
    <joint armature="0.1" damping="2"/>
    <default class="light"><joint armature="0.02" damping="0.5"/><geom density="500"/></default>
  </default>
  <worldbody>
    <body name="base"><geom type="box" size="0.1 0.1 0.02"/>
      <body name="l1" pos="0 0 0.05">
        <joint name="a1" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04"/>
        <geom type="box" pos="0.05 0 0.15" size="0.02 0.03 0.05"/>
        <body name="l2" pos="0 0 0.3" euler="0 0.3 0">
          <joint name="a2" axis="0 1 0"/>
          <geom type="cylinder" fromto="0 0 0 0.25 0 0" size="0.03"/>
          <body name="l3" pos="0.25 0 0" childclass="light">
            <joint name="a3" axis="0 1 0" pos="0.01 0 0"/>
            <geom type="mesh" mesh="prism"/>
            <geom type="sphere" pos="0.2 0 0" size="0.03" mass="0.3"/>
            <site name="tip" pos="0.22 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def write_prism(path) -> None:
    """A binary STL prism (8 faces) MuJoCo takes the inertia of."""
    import struct

    verts = 0.01 * np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 10], [4, 0, 10], [0, 4, 10]], float)
    faces = [(0, 2, 1), (3, 4, 5), (0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (2, 0, 3), (2, 3, 5)]
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", len(faces)))
        for a, b, c in faces:
            normal = np.cross(verts[b] - verts[a], verts[c] - verts[a])
            normal /= np.linalg.norm(normal)
            f.write(struct.pack("<12fH", *normal, *verts[a], *verts[b], *verts[c], 0))


def test_an_arm_whose_inertias_mujoco_computes_from_its_geoms_takes_them(tmp_path):
    """Boxes, capsules, a cylinder, a mesh, a geom with a mass; armature and damping in default
    classes; zero gravity: Pinocchio's parser gets other inertias, the chain takes MuJoCo's."""
    write_prism(tmp_path / "prism.stl")
    path = tmp_path / "geoms.xml"
    path.write_text(HOLDOUT)
    parsed = pin.buildModelFromMJCF(str(path))
    rob = load_mjcf(path, tip="tip")
    assert np.allclose(rob.model.armature, [0.1, 0.1, 0.02]) and np.allclose(rob.model.gravity.linear, 0.0)
    assert any(  # the parser's inertias are not MuJoCo's: taken, not compared equal by luck
        not np.allclose(parsed.inertias[parsed.getJointId(n)].mass, rob.model.inertias[i + 1].mass)
        or not np.allclose(parsed.inertias[parsed.getJointId(n)].inertia, rob.model.inertias[i + 1].inertia)
        for i, n in enumerate(rob.joint_names)
    )
    plant = mujoco_plant.build(
        Scenario.from_dict(
            {
                "robot": {"mjcf": str(path), "tip": "tip"},
                "arms": [HOLD],
            }
        ).build(),
        SimConfig(plant="mujoco"),
    )
    assert compare_with_mujoco(rob, plant, postures=6) == ""
    ours, theirs = two_plants(str(path), [0.3, -0.4, 0.6], [0.3, 0.2, 0.4])
    assert np.abs(ours.q - theirs.q).max() < 1e-9


def test_info_names_the_plant(tmp_path, capsys):
    path = tmp_path / "servo2.xml"
    path.write_text(SERVO2)
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        f'[robot]\nmjcf = "{path}"\ntip = "tip"\n[[arms]]\nat = "tip"\ntarget = "initial"\nstiffness = 1.0\n'
        'damping = 1.0\n[sim]\nplant = "mujoco"\n'
    )
    assert main(["info", str(scenario)]) == 0
    assert "plant: mujoco (gravity compensated by the controller)" in capsys.readouterr().out
    assert main(["info", str(scenario), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plant"] == "mujoco"


def test_the_damping_ratio_the_feedforward_and_the_drags_run_the_same_on_both_plants():
    """Issue 24's terms (a ratio, a circle with its feedforward, limits with braking and velocity
    drags) on MuJoCo: the trajectory of the Pinocchio plant."""
    from test_feedforward import circling

    runs = {}
    for plant in ("pinocchio", "mujoco"):
        scenario = circling({"ratio": 1.0}, duration=3.0)
        scenario.data["sim"]["plant"] = plant
        scenario.data["limits"] = {"joints": True, "velocity": True}
        runs[plant] = scenario.run()
    ours, theirs = runs["pinocchio"], runs["mujoco"]
    assert theirs.meta["plant"] == "mujoco"
    assert np.abs(ours.q - theirs.q).max() <= 1e-9
    after = ours.t >= 2.5
    error = np.linalg.norm(theirs.X[after, 0] - theirs.X_target[after, 0], axis=1)
    assert error.max() < 5e-3  # it follows the circle there too
