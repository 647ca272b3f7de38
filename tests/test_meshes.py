"""Meshes found and drawn (issue 36, item 2): ``package://`` names resolved where packages really
are (``package_dirs``, ``ROS_PACKAGE_PATH``, a package folder under another name), and a missing
mesh named in one warning.
"""

from __future__ import annotations

import warnings

import numpy as np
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
    with pytest.warns(
        UserWarning,
        match=r"not found: 'package://boxy_description/meshes/box.stl' \(visual of arm: left out\)",
    ):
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


def two_objects_obj() -> str:
    """An OBJ file of two boxes whose faces carry different attributes: the first normals alone
    (``f 1//1``), the second texture coordinates too (``f 9/1/7``), as pybullet_data's Panda link5 is
    written: three.js merges them into nothing ("Cannot set properties of null (setting 'uuid')")."""
    lines, normals = [], ["-1 0 0", "1 0 0", "0 -1 0", "0 1 0", "0 0 -1", "0 0 1"]
    faces = [("1 2 4 3", 1), ("5 7 8 6", 2), ("1 5 6 2", 3), ("3 4 8 7", 4), ("1 3 7 5", 5), ("2 6 8 4", 6)]
    lines += [f"vn {n}" for n in normals] + ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    for name, first, dx in (("near", 1, 0.0), ("far", 9, 0.1)):
        lines.append(f"o {name}")
        lines += [f"v {x + dx} {y} {z}" for x in (0, 0.05) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]
        for corners, normal in faces:
            ids = [int(k) + first - 1 for k in corners.split()]
            if name == "near":
                lines.append("f " + " ".join(f"{i}//{normal}" for i in ids))
            else:
                lines.append("f " + " ".join(f"{i}/{t + 1}/{normal}" for t, i in enumerate(ids)))
    return "\n".join(lines) + "\n"


def flat_stl(path) -> None:
    """A binary STL box whose facet normals are all zero."""
    import numpy as np

    mesh = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    records = np.zeros(len(mesh.faces), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    records["v"] = mesh.vertices[mesh.faces]
    path.write_bytes(b"\0" * 80 + np.uint32(len(records)).tobytes() + records.tobytes())


MESHY = """<robot name="meshy">
  <link name="base"/>
  <link name="arm">
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="meshes/two.obj"/></geometry></visual>
    <visual><origin xyz="0.2 0 0"/>
      <geometry><mesh filename="meshes/flat.stl" scale="2 2 2"/></geometry></visual>
    <visual><origin xyz="0.3 0 0"/><geometry><mesh filename="meshes/box.stl"/></geometry></visual>
  </link>
  <link name="hand">
    <inertial><mass value="0.5"/>
      <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="arm"/><child link="hand"/><origin xyz="0.4 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
</robot>
"""


def meshy(folder):
    write_mesh(folder / "meshes")
    (folder / "meshes" / "two.obj").write_text(two_objects_obj())
    flat_stl(folder / "meshes" / "flat.stl")
    (folder / "meshy.urdf").write_text(MESHY)
    return folder / "meshy.urdf"


def test_the_meshes_the_browser_cannot_take_are_converted_and_named(tmp_path):
    from virtualarm_pin.viz.meshes import drawable, why_not_drawn

    path = meshy(tmp_path)
    assert why_not_drawn(tmp_path / "meshes" / "two.obj") == "an OBJ of several objects"
    assert why_not_drawn(tmp_path / "meshes" / "flat.stl") == "an STL without normals"
    assert why_not_drawn(tmp_path / "meshes" / "box.stl") is None
    robot = load_robot(str(path))
    out = tmp_path / "converted"
    out.mkdir()
    with pytest.warns(
        UserWarning,
        match=r"2 drawn from converted copies: two.obj \(an OBJ of several objects\), "
        r"flat.stl \(an STL without normals\)",
    ):
        visual = drawable(robot.visual_model, out)
    paths = [g.meshPath for g in visual.geometryObjects]
    assert paths[2] == str(tmp_path / "meshes" / "box.stl") and all(str(out) in p for p in paths[:2])
    joined = trimesh.load(paths[0], force="mesh")
    assert len(joined.faces) == 24 and joined.bounds[1][0] == pytest.approx(0.15)  # both boxes, one mesh
    flat = trimesh.load(paths[1], force="mesh")
    assert np.allclose(np.linalg.norm(flat.face_normals, axis=1), 1.0)  # normals computed
    assert [g.meshScale.tolist() for g in visual.geometryObjects][1] == [2.0, 2.0, 2.0]  # scale kept
    assert robot.visual_model.geometryObjects[0].meshPath.endswith("two.obj")  # the robot's own untouched


@pytest.mark.browser
def test_the_replay_draws_every_visual_mesh_of_the_urdf(browser, tmp_path):
    from test_replay import SCENE, open_page

    from virtualarm_pin.scenario import Scenario
    from virtualarm_pin.viz.replay import export_html

    path = meshy(tmp_path)
    scenario = Scenario.from_dict(
        {
            "robot": {"urdf": str(path)},
            "arms": [{"name": "hand", "at": "hand", "target": "initial", "stiffness": 1.0, "damping": 1.0}],
            "sim": {"duration": 0.05, "dt": 1e-3},
        },
        source="<meshy>",
    )
    with pytest.warns(UserWarning, match="drawn from converted copies"):
        html = export_html(scenario.run(), tmp_path / "meshy.html")
    page, errors = open_page(browser, html.as_uri())
    drawn = dict(page.evaluate(SCENE)["robot"])
    assert errors == []
    assert len(drawn) == MESHY.count("<visual>") and all(count >= 1 for count in drawn.values()), drawn


def test_a_missing_visual_mesh_is_drawn_as_its_collision_geometry(tmp_path):
    """rtb-data's URDFs with a mesh folder left out: the links vanished from the replay, one warning each."""
    write_mesh(tmp_path / "meshes")
    text = MESHY.replace(
        '<visual><geometry><mesh filename="meshes/two.obj"/></geometry></visual>',
        '<visual><geometry><mesh filename="meshes/gone.obj"/></geometry></visual>'
        '<collision><origin xyz="0.1 0 0"/><geometry><box size="0.2 0.04 0.04"/></geometry></collision>'
        '<collision><geometry><mesh filename="meshes/lost.stl"/></geometry></collision>',
    ).replace("meshes/flat.stl", "meshes/box.stl")
    (tmp_path / "gone.urdf").write_text(text)
    with pytest.warns(UserWarning) as caught:
        robot = load_robot(str(tmp_path / "gone.urdf"))
        visual = robot.visual_model
    (said,) = [str(w.message) for w in caught if "not found" in str(w.message)]
    assert "2 mesh(es) not found" in said
    assert "'meshes/gone.obj' (visual of arm: drawn as its collision geometry)" in said
    assert "'meshes/lost.stl' (collision of arm: left out)" in said
    kinds = [(g.meshPath if g.meshPath.endswith(".stl") else "primitive") for g in visual.geometryObjects]
    assert kinds == ["primitive", str(tmp_path / "meshes" / "box.stl"), str(tmp_path / "meshes" / "box.stl")]
    stand_in = visual.geometryObjects[0]
    assert np.allclose(stand_in.placement.translation, [0.1, 0, 0])  # where the collision box is
    assert len(robot.collision_model.geometryObjects) == 1
