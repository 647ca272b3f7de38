"""Robot loading: every source form, chain extraction, locking, and readable errors."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import robot

from virtualarm_pin.exceptions import ChainError, NameNotFound, RobotLoadError
from virtualarm_pin.model.planar import planar3_urdf, planar_n_urdf
from virtualarm_pin.model.robot import load_robot
from virtualarm_pin.model.sources import bundled_urdf_dir

TWO_LINK = """<robot name="two">
  <link name="base"/>
  <joint name="a" type="{kind}"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l1"><inertial><origin xyz="0.5 0 0"/><mass value="1"/>
    <inertia ixx="0.01" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>{visual}</link>
  <joint name="b" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="1 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l2"><inertial><origin xyz="0.5 0 0"/><mass value="1"/>
    <inertia ixx="0.01" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>"""


def two_link(kind: str = "revolute", visual: str = "") -> str:
    return TWO_LINK.format(kind=kind, visual=visual)


def test_bundled_files_are_the_paper_tables():
    # The files in urdf/ are what the generator writes from Tables 1 and 2.
    assert (bundled_urdf_dir() / "planar3.urdf").read_text() == planar3_urdf()
    assert (bundled_urdf_dir() / "planar5.urdf").read_text() == planar_n_urdf(5)
    rob = robot("planar3")
    inertias = rob.model.inertias
    assert [inertias[j].mass for j in (1, 2, 3)] == pytest.approx([1.0, 1.2, 0.5])
    assert [inertias[j].lever[0] for j in (1, 2, 3)] == pytest.approx([0.4, 0.75, 0.25])
    assert [inertias[j].inertia[2, 2] for j in (1, 2, 3)] == pytest.approx([0.053333, 0.225, 0.0104166])
    assert rob.joint_names == ("joint1", "joint2", "joint3") and rob.tip == "tip"
    data = rob.model.createData()
    pin.framesForwardKinematics(rob.model, data, rob.to_q([2.967146, -2.792473, -1.091282]))
    # the paper's start posture puts the tip near (1.0, 0.0)
    assert data.oMf[rob.model.getFrameId("tip")].translation[:2] == pytest.approx([1.0, 0.0], abs=0.01)
    assert len(rob.visual_model.geometryObjects) == 4  # base box + three cylinders


def test_bundled_names_resolve_after_a_plain_install(tmp_path):
    # Install the package (not editable) into a folder and load the bundled names from there,
    # away from the clone: the URDFs and scenarios must ship inside the package.
    target = tmp_path / "site"
    project = tmp_path / "source"  # the sources alone: no build products of an editable install
    shutil.copytree(
        Path(__file__).resolve().parent.parent,
        project,
        ignore=shutil.ignore_patterns(".*", "build", "*.egg-info", "*.so", "runs", "__pycache__"),
    )
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "--target",
            str(target),
            str(project),
        ],
        check=True,
        capture_output=True,
        env={**os.environ, "VIRTUALARM_NO_NATIVE": "1"},  # no second compile: a Python-only install
    )
    code = (
        "import virtualarm_pin.model.robot as r, virtualarm_pin.model.sources as f; "
        "import virtualarm_pin.scenario as s; "
        "rob = r.load_robot('planar5'); print(f.bundled_urdf_dir()); print(rob.dof); "
        "sc = s.Scenario.load('paper:fig3a'); print(sc.data['robot']['urdf']); "
        "sc.data['sim'].update(duration=0.01); print(sc.run().meta['status'])"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, check=True, capture_output=True, text=True
    ).stdout.split()
    assert out[0].startswith(str(target)) and out[1:] == ["5", "planar3", "ok"]


def test_urdf_string_and_path_give_the_same_model(tmp_path):
    path = tmp_path / "two.urdf"
    path.write_text(two_link())
    from_path, from_string = load_robot(str(path)), load_robot(two_link())
    assert from_path.joint_names == from_string.joint_names == ("a", "b")
    assert from_string.source == "<urdf string>"
    q = np.array([0.3, -0.4])
    g1 = pin.computeGeneralizedGravity(from_path.model, from_path.model.createData(), q)
    g2 = pin.computeGeneralizedGravity(from_string.model, from_string.model.createData(), q)
    assert np.allclose(g1, g2)


def _panda_path() -> str:
    from example_robot_data.robots_loader import ROBOTS, getModelPath

    loader = ROBOTS["panda"]
    relative = os.path.join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    return os.path.join(getModelPath(relative), relative)


def test_panda_fingers_locked_and_inertia_kept():
    reduced = robot("panda")
    assert reduced.dof == 7 and set(reduced.locked) == {"panda_finger_joint1", "panda_finger_joint2"}
    # a tip on a finger makes that finger part of the chain
    assert load_robot("erd:panda", tip="panda_leftfinger").dof == 8
    # the locked fingers' mass stays in the model: same total mass, same gravity torque
    full = pin.buildModelFromUrdf(_panda_path())
    total = lambda model: sum(model.inertias[j].mass for j in range(1, model.njoints))  # noqa: E731
    assert total(reduced.model) == pytest.approx(total(full), rel=1e-12)
    q7 = np.array([0.1, -0.5, 0.3, -2.0, 0.2, 1.5, 0.4])
    g_full = pin.computeGeneralizedGravity(full, full.createData(), np.concatenate([q7, [0.0, 0.0]]))
    g_reduced = pin.computeGeneralizedGravity(reduced.model, reduced.model.createData(), q7)
    assert np.allclose(g_full[:7], g_reduced, atol=1e-10)
    # geometry was reduced with the model: every visual object hangs on an existing joint
    assert len(reduced.visual_model.geometryObjects) > 5
    assert all(g.parentJoint < reduced.model.njoints for g in reduced.visual_model.geometryObjects)


def test_continuous_joints_show_one_angle():
    rob = robot("kinova")
    assert rob.joint_kinds.count("continuous") == 3 and rob.model.nq == rob.dof + 3
    angles = np.array([3.0, 2.0, 1.5, -3.0, 2.5, 0.7])
    assert np.allclose(rob.to_angles(rob.to_q(angles)), angles)


def test_missing_mesh_is_a_warning_not_a_failure():
    visual = '<visual><geometry><mesh filename="package://nowhere/missing.stl"/></geometry></visual>'
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rob = load_robot(two_link(visual=visual))
        assert rob.dof == 2 and not caught  # meshes are looked for only when the geometry is asked for
        assert len(rob.visual_model.geometryObjects) == 0
    assert any("missing.stl" in str(w.message) and "not found" in str(w.message) for w in caught)


@pytest.mark.parametrize(
    ("source", "kwargs", "error", "text"),
    [
        ("/no/such/file.urdf", {}, RobotLoadError, "does not exist"),
        ("<robot name='x'><link name='a'></robot>", {}, RobotLoadError, "malformed URDF XML"),
        ("<notarobot/>", {}, RobotLoadError, "not a URDF"),
        ("erd:no_such_robot", {}, NameNotFound, "valid example-robot-data models: a1"),
        ("erd:panda", {}, ChainError, "name the end of the chain with tip"),
        ("erd:panda", {"tip": "nope"}, NameNotFound, "frame 'nope' does not exist; valid frames:"),
        (
            "planar3",
            {"lock": {"jointX": 0.0}},
            NameNotFound,
            "joint 'jointX' does not exist; valid joints: joint1",
        ),
        ("erd:anymal", {}, ChainError, "floating base"),
        (two_link("floating"), {}, ChainError, "floating base"),
        (two_link("planar"), {}, ChainError, "multi-DoF joint"),
    ],
)
def test_bad_robots_get_one_clear_error(source, kwargs, error, text):
    with pytest.raises(error) as info:
        load_robot(source, **kwargs)
    assert text in str(info.value)
    assert "\n" not in str(info.value)


def test_user_lock_and_gravity():
    rob = load_robot("planar3", lock={"joint2": 0.5}, gravity=[0.0, -9.81, 0.0])
    assert rob.joint_names == ("joint1", "joint3") and rob.locked == {"joint2": 0.5}
    assert np.allclose(rob.model.gravity.linear, [0.0, -9.81, 0.0])


@pytest.mark.parametrize(
    "prologue",
    [
        '<!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]>',  # an external entity
        '<!DOCTYPE robot [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>',  # a bomb
        "<!DOCTYPE robot>",  # none at all: a robot file needs no DOCTYPE
    ],
)
def test_a_robot_file_with_a_doctype_is_refused_in_one_line(tmp_path, prologue):
    path = tmp_path / "arm.urdf"
    path.write_text(
        prologue
        + "\n"
        + two_link().replace('name="two"', 'name="&b;"' if "&a;" in prologue else 'name="two"')
    )
    with pytest.raises(RobotLoadError, match="files with a DOCTYPE are refused"):
        load_robot(str(path))


def test_a_mesh_outside_the_robots_folder_is_loaded_with_a_warning_naming_it(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    box = outside / "part.stl"
    box.write_bytes(b"\0" * 80 + (0).to_bytes(4, "little"))  # an STL with no faces
    folder = tmp_path / "robot"
    folder.mkdir()
    for filename in ("../elsewhere/part.stl", str(box), f"file://{box}"):
        visual = f'<visual><geometry><mesh filename="{filename}"/></geometry></visual>'
        (folder / "arm.urdf").write_text(two_link(visual=visual))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _ = load_robot(str(folder / "arm.urdf")).visual_model  # the meshes load here
        named = [str(w.message) for w in caught if "outside the robot's folder" in str(w.message)]
        assert named and str(box) in named[0], (filename, [str(w.message) for w in caught])


ONE_JOINT = """<robot name="one">
  <link name="base"/>
  <link name="arm"><inertial><origin xyz="0.15 0 0"/><mass value="1"/>
    <inertia ixx="0.001" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="3"/></joint>
  <link name="tip"/>
  <joint name="tip_joint" type="fixed"><parent link="arm"/><child link="tip"/><origin xyz="0.3 0 0"/></joint>
</robot>
"""


def test_a_one_joint_robot_reaches_on_both_loops(tmp_path):
    """Pinocchio gives a one-joint robot's Jacobians as (6,) vectors: the law reads them as (6, 1)."""
    from virtualarm_pin.scenario import Scenario

    path = tmp_path / "one.urdf"
    path.write_text(ONE_JOINT)
    runs = {}
    for backend in ("python", "native"):
        arm = {"name": "hand", "at": "tip", "target": [0.0, 0.3, 0.0], "axes": "xy", "stiffness": 20.0}
        scenario = Scenario.from_dict(
            {
                "robot": {"urdf": str(path)},
                "initial": {"q": [0.2]},
                "arms": [{**arm, "damping": {"ratio": 1.0}}],
                "sim": {"duration": 3.0, "dt": 1e-3, "backend": backend, "record_every": 100},
            },
            source="<one joint>",
        )
        runs[backend] = scenario.run()
    python = runs["python"]
    assert np.linalg.norm(python.X[-1, 0] - [0.0, 0.3, 0.0]) < 1e-4 and python.summary().certified
    from virtualarm_pin import native

    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR}): the Python run alone checked")
    assert runs["native"].meta["backend"] == "native"
    assert np.allclose(runs["native"].q, python.q, atol=1e-8)
