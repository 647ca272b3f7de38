"""Scenario files and the command line: every bad input gets one clear line and exit 2."""

from __future__ import annotations

import copy
import re
import subprocess
import sys

import numpy as np
import pytest

from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import (
    ChainError,
    NameNotFound,
    ParameterError,
    PlacementError,
    RobotLoadError,
    ScenarioError,
)
from virtualarm_pin.io.result import Result
from virtualarm_pin.scenario import Scenario, paper_names

GOOD = """
[robot]
urdf = "planar3"
[initial]
q = [0.3, 0.4, 0.2]
[[arms]]
name = "end"
at = "tip"
target = [0.5, 1.2, 0.0]
axes = "xy"
stiffness = [100.0, 100.0]
damping = [20.0, 15.0, 2.0]
[sim]
duration = 0.05
dt = 0.001
"""


def write(tmp_path, text: str, name: str = "scenario.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    status = main(args)
    out, err = capsys.readouterr()
    return status, out, err


def test_good_scenario_end_to_end(tmp_path, capsys):
    path = write(tmp_path, GOOD)
    out = tmp_path / "run.npz"
    status, stdout, stderr = run_cli(["simulate", str(path), "--out", str(out)], capsys)
    assert status == 0, stderr
    result = Result.load(out)
    assert result.q.shape == (51, 3) and result.X.shape == (51, 1, 3) and result.t[0] == 0.0
    assert result.t[-1] == pytest.approx(0.05)
    assert list(result.arm_names) == ["end"] and list(result.joint_names) == ["joint1", "joint2", "joint3"]
    for key in ("v", "tau", "X_target", "H", "V", "E", "lam", "Q", "manipulability"):
        assert np.all(np.isfinite(getattr(result, key)))
    assert "final error" in stdout and "largest single-step rise" in stdout


def test_console_script_runs_a_bundled_scenario(tmp_path):
    # the installed `virtualarm` command, as a user types it
    out = tmp_path / "fig3a.npz"
    proc = subprocess.run(
        ["virtualarm", "simulate", "paper:fig3a", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    result = Result.load(out)
    assert result.final_errors()[0] < 1e-3
    assert "end" in proc.stdout


def test_result_files_are_uncompressed_unless_asked_and_load_either_way(tmp_path, capsys):
    import zipfile

    path = write(tmp_path, GOOD)
    files = {flag: tmp_path / f"run{flag}.npz" for flag in ("", "--compress")}
    for flag, out in files.items():
        status, _, stderr = run_cli(
            ["simulate", str(path), "--out", str(out), *([flag] if flag else [])], capsys
        )
        assert status == 0, stderr
    kinds = {flag: {i.compress_type for i in zipfile.ZipFile(out).infolist()} for flag, out in files.items()}
    assert kinds == {"": {zipfile.ZIP_STORED}, "--compress": {zipfile.ZIP_DEFLATED}}
    plain, packed = (Result.load(out) for out in files.values())
    assert plain.arrays.keys() == packed.arrays.keys()
    for key, array in plain.arrays.items():
        assert np.array_equal(array, packed.arrays[key], equal_nan=True), key
    assert files[""].stat().st_size > files["--compress"].stat().st_size


def test_simulating_imports_no_mesh_library():
    """Loading and simulating a URDF robot needs neither yourdfpy nor trimesh (a second to import)."""
    code = (
        "import sys\n"
        "from virtualarm_pin.cli import main\n"
        "assert main(['info', 'paper:fig3b']) == 0\n"
        "from virtualarm_pin.model.robot import load_robot\n"
        "load_robot('erd:panda', tip='panda_hand')\n"
        "heavy = ('yourdfpy', 'trimesh', 'meshcat', 'matplotlib', 'dask', 'zmq')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"


def test_every_paper_scenario_parses_and_builds():
    assert {"fig3a", "fig3b", "fig3c", "fig5a", "fig5b", "fig5c"} <= set(paper_names())
    for name in paper_names():
        system = Scenario.load(f"paper:{name}").build()
        assert system.n_arms >= 1


def replace(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new)


BAD = [
    # (scenario text or None for a missing file, expected exception, message part)
    (None, ScenarioError, "scenario file does not exist"),
    ("[robot\nurdf = 1", ScenarioError, "not valid TOML"),
    (replace('axes = "xy"', 'axes = "xy"\nstifness = 3'), ScenarioError, "arms[0].stifness: unknown key"),
    (GOOD + "\n[solver]\nx = 1\n", ScenarioError, "solver: unknown section"),
    (replace("duration = 0.05", 'duration = "long"'), ScenarioError, "sim.duration: must be a number"),
    (replace('urdf = "planar3"', 'urdf = "missing/robot.urdf"'), RobotLoadError, "does not exist"),
    (replace('urdf = "planar3"', 'urdf = "bad.urdf"'), RobotLoadError, "malformed URDF XML"),
    (replace('urdf = "planar3"', 'urdf = "erd:pandaa"'), NameNotFound, "valid example-robot-data models"),
    (replace('urdf = "planar3"', 'urdf = "erd:panda"'), ChainError, "name the end of the chain"),
    (
        replace('urdf = "planar3"', 'urdf = "planar3"\ntip = "hand"'),
        NameNotFound,
        "frame 'hand' does not exist; valid frames:",
    ),
    (
        replace('at = "tip"', 'at = "joint:joint9"'),
        NameNotFound,
        "arms[0].at: joint 'joint9' does not exist; valid joints: joint1",
    ),
    (
        replace('at = "tip"', 'at = "link:link9@0.5"'),
        NameNotFound,
        "link 'link9' does not exist; valid links:",
    ),
    (replace('at = "tip"', 'at = "tipp"'), NameNotFound, "frame 'tipp' does not exist; valid frames:"),
    (replace('at = "tip"', 'at = "link:link2@1.2"'), PlacementError, "link fraction 1.2 is outside [0, 1]"),
    (replace('axes = "xy"', 'axes = "xw"'), ParameterError, "arms[0].axes: 'xw' is not a subset of \"xyz\""),
    (replace('axes = "xy"', 'axes = "yx"'), ParameterError, "arms[0].axes: 'yx' is not a subset"),
    (
        replace("stiffness = [100.0, 100.0]", "stiffness = [100.0, 100.0, 5.0]"),
        ParameterError,
        "arms[0].stiffness: stiffness has 3 values, expected 1 or 2",
    ),
    (
        replace("damping = [20.0, 15.0, 2.0]", "damping = [20.0, 15.0]"),
        ParameterError,
        "arms[0].damping: damping has 2 values, expected 1 or 3",
    ),
    (
        replace("stiffness = [100.0, 100.0]", "stiffness = [100.0, -1.0]"),
        ParameterError,
        "stiffness must be positive and finite [N/m]",
    ),
    (
        replace("stiffness = [100.0, 100.0]", "stiffness = [100.0, inf]"),
        ParameterError,
        "stiffness must be positive and finite [N/m]",
    ),
    (
        replace("damping = [20.0, 15.0, 2.0]", "damping = [20.0, 0.0, 2.0]"),
        ParameterError,
        "damping must be positive and finite [N m s/rad]",
    ),
    (
        replace('axes = "xy"', 'axes = "xy"\ngravity_share = 0.4'),
        ParameterError,
        "the shares must sum to 1, got 0.4",
    ),
    (
        replace('axes = "xy"', 'axes = "xy"\ngravity_share = [0.4]'),
        ScenarioError,
        "gravity_share: must be a number",
    ),
    (
        replace("q = [0.3, 0.4, 0.2]", "q = [0.3, 0.4]"),
        ParameterError,
        "initial.q: has 2 values, the chain has 3 joints",
    ),
    (
        replace("q = [0.3, 0.4, 0.2]", "q = [0.3, 0.4, 40.0]"),
        ParameterError,
        "joint3 = 40 is outside its limits",
    ),
    (
        replace("target = [0.5, 1.2, 0.0]", "target = [0.5, nan, 0.0]"),
        ParameterError,
        "arms[0].target: is not finite",
    ),
    (
        replace("target = [0.5, 1.2, 0.0]", "target = [0.5, 1.2, 0.0, 1.0]"),
        ParameterError,
        "has 4 values, expected 3",
    ),
    (replace("dt = 0.001", "dt = 0.0"), ParameterError, "sim.dt: must be positive and finite [s]"),
    (replace("dt = 0.001", "dt = -0.1"), ParameterError, "sim.dt: must be positive"),
    (replace("duration = 0.05", "duration = 0.0"), ParameterError, "sim.duration: must be positive"),
    (replace("dt = 0.001", "dt = 0.1"), ParameterError, "is longer than the duration"),
    (
        GOOD + '\n[potential]\nkind = "banana"\n',
        ParameterError,
        "potential.kind: unknown potential 'banana'; valid: none",
    ),
    (
        replace("dt = 0.001", 'dt = 0.001\nintegrator = "euler"'),
        ParameterError,
        "sim.integrator: unknown integrator 'euler'; valid: semi_implicit_euler, rk4",
    ),
    (
        replace('[[arms]]\nname = "end"\nat = "tip"\n', '[[arms]]\nname = "end"\n'),
        ScenarioError,
        "arms[0]: missing required key 'at'",
    ),
    (GOOD.split("[[arms]]")[0], ScenarioError, "needs at least one [[arms]] table"),
    (
        replace('urdf = "planar3"', 'urdf = "planar3"\ngravity = [0.0, 9.81]'),
        ScenarioError,
        "robot.gravity: must be 3",
    ),
]


@pytest.mark.parametrize(("text", "error", "message"), BAD, ids=[b[2][:40] for b in BAD])
def test_bad_input_library_and_cli(tmp_path, capsys, text, error, message):
    (tmp_path / "bad.urdf").write_text("<robot name='x'><link name='a'></robot>")
    path = tmp_path / "scenario.toml" if text is None else write(tmp_path, text)
    with pytest.raises(error) as info:
        Scenario.load(path).run()
    assert message in str(info.value) and "scenario.toml" in str(info.value)
    status, _, stderr = run_cli(["simulate", str(path), "--out", str(tmp_path / "r.npz")], capsys)
    assert status == 2
    lines = [line for line in stderr.splitlines() if not line.startswith("virtualarm: warning:")]
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in stderr
    assert not (tmp_path / "r.npz").exists()


def test_unknown_command_line_option_is_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "x.toml"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--out" in err


def test_python_module_entry_point():
    proc = subprocess.run(
        [sys.executable, "-m", "virtualarm_pin.cli", "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "simulate" in proc.stdout


def test_to_toml_reads_back_to_the_same_data():
    for name in paper_names():
        scenario = Scenario.load(f"paper:{name}")
        assert Scenario.from_text(scenario.to_toml()).data == scenario.data
    locked = Scenario.from_text(GOOD.replace('urdf = "planar3"', 'urdf = "planar3"\nlock = { joint2 = 0.5 }'))
    assert Scenario.from_text(locked.to_toml()).data == locked.data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["arms"][0].update(approach={}), "approach: an empty table does nothing"),
        (
            lambda d: d["arms"][1].update(target={"relative_to": "a", "offset": ["x", 0, 0]}),
            "target.offset: must be [x, y, z], 3 finite numbers [m]",
        ),
        (
            lambda d: d["arms"][1].update(target={"relative_to": "a", "offset": [[0.1], 0, 0]}),
            "target.offset: must be [x, y, z]",
        ),
        (lambda d: d["robot"]["compose"][1].update(position={"x": 1}), "position: must be 3 finite"),
        (lambda d: d["robot"]["compose"][1].update(orientation="up"), "orientation: must be a quaternion"),
    ],
)
def test_the_newest_keys_are_checked_in_one_line(change, message):
    """Issue 37's fuzz: a relative offset, a compose position, an empty approach (ignored before)."""
    from test_fuzz import NEWEST

    data = copy.deepcopy(NEWEST)
    change(data)
    with pytest.raises(ParameterError, match=re.escape(message)):
        Scenario.from_dict(data).build()


def test_a_summary_claims_no_arrival_the_run_did_not_reach():
    """A 3 s run whose approach arrives at 13.58 s was "certified from t = 13.58 s on", and its
    final error (to the moving reference) read as if the hand were at its goal."""
    data = {
        "robot": {"urdf": "planar3"},
        "initial": {"q": [0.3, 0.4, 0.2]},
        "arms": [
            {"name": "end", "at": "tip", "target": [1.0, 1.5, 0.0], "axes": "xy", "bandwidth": 10.0,
             "approach": {"speed": 0.05}},
        ],
        "passivity": {"tank": False},
        "sim": {"duration": 1.0},
    }  # fmt: skip
    result = Scenario.from_dict(data).run()
    arrival = result.meta["approaches"]["end"]["arrival_s"]
    assert arrival > 1.0 and "certified_from_s" not in result.meta
    assert any("after the run's end" in why for why in result.meta["not_certified_because"])
    (line,) = [x for x in result.summary().lines() if "final error" in x]
    gap = np.linalg.norm(result.X[-1, 0, :2] - np.array([1.0, 1.5]))
    assert f"its approach arrives at t = {arrival:.4g} s, the goal still {gap * 1000:.1f} mm away" in line
