"""Meshes found and drawn (issue 36, item 2): ``package://`` names resolved where packages really
are (``package_dirs``, ``ROS_PACKAGE_PATH``, a package folder under another name), and a missing
mesh named in one warning.
"""

from __future__ import annotations

import warnings

import pytest
import trimesh

from virtualarm_pin import load_robot

URDF = """<robot name="boxy">
  <link name="base"/>
  <link name="arm">
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://{package}/meshes/box.stl"/></geometry></visual>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
</robot>
"""


def write_mesh(folder) -> None:
    folder.mkdir(parents=True)
    trimesh.creation.box(extents=(0.1, 0.05, 0.05)).export(folder / "box.stl")


def meshes_of(robot) -> list[str]:
    visual, _ = robot.geometry()
    return [g.meshPath for g in visual.geometryObjects if g.meshPath.endswith(".stl")]


def test_a_package_folder_under_another_name_is_found(tmp_path):
    """rtb-data's kuka_kr16: package://kuka_kr16_support/... in the folder kuka_kr16."""
    write_mesh(tmp_path / "kuka_kr16" / "meshes")
    (tmp_path / "kuka_kr16" / "urdf").mkdir()
    path = tmp_path / "kuka_kr16" / "urdf" / "kr16.urdf"
    path.write_text(URDF.format(package="kuka_kr16_support"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        robot = load_robot(str(path))
    assert meshes_of(robot) == [str(tmp_path / "kuka_kr16" / "meshes" / "box.stl")]


def test_package_dirs_and_ros_package_path_are_where_packages_are(tmp_path, monkeypatch):
    write_mesh(tmp_path / "elsewhere" / "boxy_description" / "meshes")
    (tmp_path / "robot").mkdir()
    path = tmp_path / "robot" / "boxy.urdf"
    path.write_text(URDF.format(package="boxy_description"))
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    with pytest.warns(UserWarning, match=r"mesh 'package://boxy_description/meshes/box.stl' not found"):
        assert meshes_of(load_robot(str(path))) == []
    want = [str(tmp_path / "elsewhere" / "boxy_description" / "meshes" / "box.stl")]
    assert meshes_of(load_robot(str(path), package_dirs=[tmp_path / "elsewhere"])) == want
    monkeypatch.setenv("ROS_PACKAGE_PATH", f"/nonexistent:{tmp_path / 'elsewhere'}")
    assert meshes_of(load_robot(str(path))) == want


def test_the_scenario_key_package_dirs(tmp_path):
    from virtualarm_pin.scenario import Scenario

    write_mesh(tmp_path / "pkgs" / "boxy_description" / "meshes")
    (tmp_path / "robot").mkdir()
    (tmp_path / "robot" / "boxy.urdf").write_text(URDF.format(package="boxy_description"))
    scenario = Scenario.from_dict(
        {
            "robot": {"urdf": "robot/boxy.urdf", "package_dirs": ["pkgs"]},
            "arms": [{"name": "hand", "at": "tip", "target": "initial", "stiffness": 1.0, "damping": 1.0}],
        },
        source=str(tmp_path / "s.toml"),
        base_dir=tmp_path,
    )
    assert meshes_of(scenario.load_robot()) == [
        str(tmp_path / "pkgs" / "boxy_description" / "meshes" / "box.stl")
    ]
