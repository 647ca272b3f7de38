"""`virtualarm reproduce` and `virtualarm plot`: the paper's checks, figures and summary."""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest

from virtualarm_pin.cli import main
from virtualarm_pin.tools.reproduce import RUNS

FIGURES = [*RUNS, "fig4", *(f"{name}_energy" for name in RUNS)]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--out", str(out)]) == 0
    return out, json.loads((out / "summary.json").read_text())


def check(summary: dict, figure: str, part: str) -> dict:
    (found,) = [c for c in summary["checks"] if c["figure"] == figure and part in c["name"]]
    return found


@pytest.mark.parametrize(
    ("figure", "part"),
    [
        ("fig3a", "tip error"),
        ("fig3a", "folds"),
        ("fig3b", "tip error"),
        ("fig3b", "no fold"),
        ("fig3c", "tip error"),
        ("fig3c", "no fold"),
        ("fig4", "1/2|q0-q|^2"),
        ("fig4", "manipulability"),
        ("fig5a", "within 1 cm"),
        ("fig5b", "tip error"),
        ("fig5b", "toward the goal"),
        ("fig5c", "tip error"),
        ("fig5c", "drawn to the base"),
        *((name, "H never rises") for name in ("fig3a", "fig3b", "fig5a", "fig5b", "fig5c")),
    ],
)
def test_paper_checks_hold(reproduced, figure, part):
    _, summary = reproduced
    found = check(summary, figure, part)
    assert found["passed"], found


def test_summary_has_every_run(reproduced):
    _, summary = reproduced
    assert set(summary["runs"]) == set(RUNS)
    for run in summary["runs"].values():
        assert {"final_q", "final_error", "H_start", "H_end", "H_max_rise", "checks"} <= set(run)
        assert run["H_end"] <= run["H_start"]


@pytest.mark.parametrize("name", FIGURES)
def test_every_figure_is_a_drawn_png(reproduced, name):
    out, _ = reproduced
    image = mpimg.imread(out / f"{name}.png")
    assert image.shape[:2] == (480, 640)
    # not blank: many distinct colours, and the plot area is not all white
    assert len(np.unique(image.reshape(-1, image.shape[2]), axis=0)) > 50
    assert np.mean(image[..., :3]) < 0.99


def test_plot_command_planar_and_spatial(tmp_path, reproduced, capsys):
    out, _ = reproduced
    planar = tmp_path / "fig5b.png"
    assert main(["plot", str(out / "runs" / "fig5b.npz"), "--out", str(planar)]) == 0
    assert mpimg.imread(planar).shape[:2] == (640, 1600)  # stick diagram beside the panels
    # a spatial robot: histories only
    scenario = tmp_path / "panda.toml"
    scenario.write_text(
        '[robot]\nurdf = "erd:panda"\ntip = "panda_hand"\n'
        "[initial]\nq = [0, -0.5, 0, -2, 0, 1.6, 0.8]\n"
        '[[arms]]\nat = "panda_hand"\ntarget = [0.4, 0.2, 0.5]\nstiffness = 50\n'
        "damping = [4, 4, 3, 3, 1, 0.5, 0.2]\n[sim]\nduration = 0.2\n"
    )
    run = tmp_path / "panda.npz"
    assert main(["simulate", str(scenario), "--out", str(run)]) == 0
    spatial = tmp_path / "panda.png"
    assert main(["plot", str(run), "--out", str(spatial)]) == 0
    assert mpimg.imread(spatial).shape[:2] == (640, 1100)
    page = tmp_path / "panda.html"
    assert main(["plot", str(run), "--out", str(page)]) == 0
    text = page.read_text()
    assert "data:image/png;base64," in text and "final error" in text


def test_the_panels_of_any_robot_with_readable_axes(tmp_path):
    """Errors per arm, torques over their limits, H and its parts, lambda: no axis offset text."""
    import matplotlib.pyplot as plt

    from virtualarm_pin.scenario import Scenario
    from virtualarm_pin.viz.plots import run_panels

    data = {
        "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
        "initial": {"q": [0, -0.5, 0, -2, 0, 1.6, 0.8]},
        "arms": [{"name": "hand", "at": "panda_hand", "target": [0.4, 0.2, 0.5], "bandwidth": 10.0}],
        "sim": {"duration": 0.3, "dt": 1e-3},
    }
    result = Scenario.from_dict(data, source="<panels>").run()
    fig = plt.figure()
    run_panels(fig, result, result.robot())
    fig.canvas.draw()
    axes = fig.axes
    labels = [ax.get_ylabel() for ax in axes]
    assert labels == ["error [mm]", "|τ| / effort limit", "energy [J]", "λ"]
    torques = axes[1].get_lines()
    assert len(torques) == 7 + 1  # a line per joint, and the limit
    assert np.allclose(torques[0].get_ydata(), np.abs(result.tau[:, 0]) / 87.0)
    assert all(ax.yaxis.get_offset_text().get_text() == "" for ax in axes)  # λ is near-constant here
    plt.close(fig)


def test_plot_of_a_missing_or_corrupt_file(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "x.png")]) == 2
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["plot", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "does not exist" in err[0] and "not a readable .npz" in err[1]


def test_reproduce_exits_1_when_a_check_fails(tmp_path, monkeypatch, capsys):
    from virtualarm_pin.tools import reproduce

    failing = {
        "name": "tip error [m] < 1 mm",
        "figure": "fig3a",
        "value": 0.5,
        "limit": 1e-3,
        "passed": False,
    }
    summary = {"runs": {}, "checks": [failing]}
    monkeypatch.setattr(reproduce, "reproduce", lambda *args, **kwargs: summary)
    assert main(["reproduce", "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "FAIL fig3a  tip error" in out and "0 checks passed, 1 failed" in out
