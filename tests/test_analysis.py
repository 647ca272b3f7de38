"""Rank analysis of layouts (the paper's three cases) and `virtualarm info`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import robot

from virtualarm_pin.cli import main
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.system import VirtualArmSystem
from virtualarm_pin.tools.analysis import rank_analysis, stacked_jacobian


def arm(name: str, at: str) -> VirtualArm:
    return VirtualArm(name=name, at=at, target="initial", axes="xy", stiffness=1.0, damping=1.0)


LAYOUTS = {
    "redundant": ("planar3", [arm("end", "tip")], (2, 2, 3)),
    "over-constrained": (
        "planar3",
        [arm("j2", "joint:joint2"), arm("j3", "joint:joint3"), arm("end", "tip")],
        (3, 6, 3),
    ),
    # two points on the last link, no joint between them: rank 3 < 4 rows <= 5 joints
    "singular": ("planar5", [arm("mid5", "link:link5@0.5"), arm("end", "tip")], (3, 4, 5)),
}


@pytest.mark.parametrize("case", sorted(LAYOUTS))
def test_the_three_cases(case):
    name, arms, (rank, rows, dof) = LAYOUTS[case]
    system = VirtualArmSystem.build(robot(name), arms, q0=[0.3, 0.5, 0.4, 0.2, 0.1][: robot(name).dof])
    analysis = rank_analysis(system)
    assert (analysis.case, analysis.rank, analysis.rows, analysis.dof) == (case, rank, rows, dof)
    jacobian = stacked_jacobian(system)
    assert np.allclose(analysis.singular_values, np.linalg.svd(jacobian, compute_uv=False))
    assert analysis.explanation.endswith(".")


def write_scenario(path, urdf: str, arms: list[tuple[str, str]], q: list[float]) -> None:
    text = f'[robot]\nurdf = "{urdf}"\n[initial]\nq = {q}\n'
    for name, at in arms:
        text += (
            f'[[arms]]\nname = "{name}"\nat = "{at}"\ntarget = "initial"\naxes = "xy"\n'
            "stiffness = 1.0\ndamping = 1.0\n"
        )
    path.write_text(text)


@pytest.mark.parametrize(
    ("urdf", "arms", "q", "case"),
    [
        ("planar3", [("end", "tip")], [0.3, 0.5, 0.4], "redundant"),
        (
            "planar3",
            [("j2", "joint:joint2"), ("j3", "joint:joint3"), ("end", "tip")],
            [0.3, 0.5, 0.4],
            "over-constrained",
        ),
        ("planar5", [("a", "link:link5@0.3"), ("b", "tip")], [0.3, 0.5, 0.4, 0.2, 0.1], "singular"),
    ],
)
def test_info_json(tmp_path, capsys, urdf, arms, q, case):
    path = tmp_path / "layout.toml"
    write_scenario(path, urdf, arms, q)
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["case"] == case
    assert info["rows"] == 2 * len(arms) and info["dof"] == len(q)
    assert isinstance(info["rank"], int) and len(info["singular_values"]) == min(info["rows"], info["dof"])
    assert [a["name"] for a in info["arms"]] == [a[0] for a in arms]


def test_info_text(capsys):
    assert main(["info", "paper:fig5b"]) == 0
    out = capsys.readouterr().out
    assert "over-constrained" in out and "joint5" in out and "mid:link3" in out


def test_a_singular_start_posture_is_named_as_such_not_blamed_on_the_layout():
    """planar3 stretched straight (q = 0): the tip's two rows lose rank there only."""
    stretched = VirtualArmSystem.build(robot("planar3"), [arm("end", "tip")], q0=[0.0, 0.0, 0.0])
    analysis = rank_analysis(stretched)
    assert analysis.case == "singular" and analysis.posture
    text = analysis.explanation
    assert "at the start posture only" in text and "where the arms sit" in text
    assert analysis.to_json()["singular_posture"] is True
    name, arms, _ = LAYOUTS["singular"]  # the layout's: every posture
    layout = rank_analysis(VirtualArmSystem.build(robot(name), arms, q0=[0.3, 0.5, 0.4, 0.2, 0.1]))
    assert layout.case == "singular" and not layout.posture and "where the" in layout.explanation
