"""Fuzzing the command line with broken scenario, URDF and MJCF files: exit 2 and one line, or a run.

Hypothesis mutates a small valid scenario (deleted keys, wrong types, NaN, inf, huge, negative and
empty values, unknown names, duplicate arm names, the [limits], [[obstacles]] and [avoidance]
tables too) and small valid URDF
and MJCF texts (truncated, broken numbers, deleted lines, lower > upper limits, misspelt tags),
and runs ``virtualarm simulate`` on each in process: every case must end with exit status 2 and
one line on stderr, or a run (status 0, or 1 for a run that diverged, with its message), never a
traceback or a NaN result.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from virtualarm_pin.cli import main
from virtualarm_pin.io.result import Result
from virtualarm_pin.model.planar import planar_urdf

BASE = {
    "robot": {"urdf": "planar3"},
    "initial": {"q": [0.3, 0.4, 0.2]},
    "arms": [
        {
            "name": "mid",
            "at": "link:link2@0.5",
            "target": "initial",
            "axes": "xy",
            "stiffness": 5.0,
            "damping": 1.0,
        },
        {
            "name": "end",
            "at": "tip",
            "target": [0.5, 1.0, 0.0],
            "axes": "xy",
            "stiffness": [50.0, 40.0],
            "damping": [5.0, 4.0, 1.0],
            "orientation": "initial",
            "rotation_axes": "z",
            "rotational_stiffness": 2.0,
        },
    ],
    "potential": {"kind": "joint_displacement", "epsilon": 1.0},
    "multiplier": {"gmax": 10.0, "s0": 0.5, "alpha": 0.1, "alpha_times_gprime": False},
    "sim": {"duration": 0.02, "dt": 0.001},
    "limits": {"joints": True, "margin": 0.1, "stiffness": 50.0, "effort": True, "torque_rate": 1000.0},
    "obstacles": [
        {"name": "disc", "shape": "cylinder", "radius": 0.1, "length": 0.1, "position": [2.5, 2.5, 0.0]},
        {"shape": "box", "size": [0.1, 0.2, 0.1], "position": [-2.0, -2.0, 0.0], "orientation": [0, 0, 0, 1]},
    ],
    "avoidance": {"distance": 0.1, "gain": 1.0},
}
BAD_VALUES = st.sampled_from(
    [None, math.nan, math.inf, -math.inf, 1e300, -1.0, 0.0, -1e300, "", "nope", "joint:nope", [], [math.nan],
     [1.0], [1.0, 2.0], [[1.0]], {}, {"a": 1}, True, 7, "link:link9@0.5", "link:link2@2.0"]
)  # fmt: skip


def paths(data, prefix=()):
    """Every (path to a value) in the scenario data."""
    if isinstance(data, dict):
        for key, value in data.items():
            yield (*prefix, key)
            yield from paths(value, (*prefix, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield (*prefix, i)
            yield from paths(value, (*prefix, i))


PATHS = list(paths(BASE))


#: scripts/fuzz.py's longer random fuzz: VIRTUALARM_FUZZ=random, VIRTUALARM_FUZZ_SCALE examples times more.
RANDOM = os.environ.get("VIRTUALARM_FUZZ") == "random"
SCALE = int(os.environ.get("VIRTUALARM_FUZZ_SCALE", "1")) if RANDOM else 1


def FUZZ(max_examples: int):
    """Derandomized settings (the suite, CI: the same cases every run), no deadline: a case runs the CLI.

    scripts/fuzz.py runs the same tests on random draws, more of them; what it finds goes into
    the explicit examples (``MJCF_FOUND``, ...), which run every time.
    """
    return settings(
        max_examples=max_examples * SCALE,
        derandomize=not RANDOM,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


@st.composite
def mutated(draw, base=BASE, paths_of=PATHS, most: int = 3):
    """``base`` with 1 to ``most`` of its values deleted or replaced by a bad one (or an arm twice)."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, most))):
        path = draw(st.sampled_from(paths_of))
        node = data
        try:
            for key in path[:-1]:
                node = node[key]
            action = draw(st.sampled_from(["delete", "replace", "duplicate_arm"]))
            if action == "delete":
                del node[path[-1]]
            elif action == "replace":
                node[path[-1]] = draw(BAD_VALUES)
            elif isinstance(data.get("arms"), list) and data["arms"]:
                data["arms"].append(copy.deepcopy(data["arms"][0]))
        except (KeyError, IndexError, TypeError):
            pass  # the path went away with an earlier mutation
    return data


def value(item) -> str:
    """One TOML value (inline tables and arrays; nan and inf as TOML spells them)."""
    if isinstance(item, dict):
        return (
            "{ " + ", ".join(f"{json.dumps(k)} = {value(v)}" for k, v in item.items() if v is not None) + " }"
        )
    if isinstance(item, list):
        return "[" + ", ".join(value(v) for v in item if v is not None) + "]"
    if isinstance(item, bool):
        return "true" if item else "false"
    if isinstance(item, float) and not math.isfinite(item):
        return "nan" if math.isnan(item) else ("inf" if item > 0 else "-inf")
    return json.dumps(item)


def toml_of(data) -> str:
    """TOML text of the data, whatever its sections became (None values dropped: TOML has no null)."""
    lines = [
        f"{k} = {value(v)}" for k, v in data.items() if v is not None and not isinstance(v, (dict, list))
    ]
    for section, table in data.items():
        if isinstance(table, dict):
            lines += [f"[{section}]", *(f"{k} = {value(v)}" for k, v in table.items() if v is not None)]
        elif isinstance(table, list) and all(isinstance(t, dict) for t in table) and table:
            for entry in table:
                lines += [f"[[{section}]]", *(f"{k} = {value(v)}" for k, v in entry.items() if v is not None)]
        elif isinstance(table, list):
            lines.insert(0, f"{section} = {value(table)}")
    return "\n".join(lines) + "\n"


@FUZZ(max_examples=300)
@given(mutated())
def test_a_broken_scenario_ends_in_one_line_or_a_valid_run(tmp_path_factory, capsys, data):
    one_line_or_a_run(tmp_path_factory, capsys, data)


def one_line_or_a_run(tmp_path_factory, capsys, data) -> None:
    """``virtualarm simulate`` on the scenario ``data``: exit 2 and one line, or a run (the module's text)."""
    folder = tmp_path_factory.mktemp("fuzz")
    path, out = folder / "s.toml", folder / "r.npz"
    path.write_text(toml_of(data))
    code = main(["simulate", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if not line.startswith("virtualarm: warning:")]
    event(f"exit {code}")
    if code == 2 and len(errors) == 1:  # the kinds of message (the key they name), for the statistics
        event(errors[0].replace(str(path), "<file>").split(", got")[0][:90])
    assert "Traceback" not in "\n".join(err)
    if code == 2:
        assert len(errors) == 1 and errors[0].startswith("virtualarm: error: "), (json.dumps(data), err)
    elif code == 1:
        assert len(errors) == 1 and "diverged" in errors[0], err
    else:
        assert code == 0, (code, err)
        result = Result.load(out)
        assert all(np.all(np.isfinite(a)) for k, a in result.arrays.items() if k not in ("R_err", "R_target"))


#: The keys and tables added since the first fuzz (issue 37's probe: 5 of 494 mutated scenarios
#: ended in a traceback: a relative target's ``offset``, a ``compose`` position that is a table).
NEWEST = {
    "robot": {
        "compose": [
            {"urdf": "planar3", "prefix": "a_", "position": [0.0, 0.0, 0.0]},
            {"urdf": "planar3", "prefix": "b_", "position": [0.0, 2.0, 0.0], "orientation": [0, 0, 0, 1]},
        ],
        "tips": ["a_tip", "b_tip"],
    },
    "arms": [
        {"name": "a", "at": "a_tip", "target": [1.0, 1.0, 0.0], "axes": "xy", "bandwidth": 10.0,
         "approach": {"speed": 1.0}, "feedforward": True},
        {"name": "b", "at": "b_tip", "target": {"relative_to": "a", "offset": [0.1, 0.0, 0.0]}, "axes": "xy",
         "stiffness": 20.0, "damping": {"ratio": 1.0}},
        {"name": "c", "at": "a_link2", "target": {"plane": {"point": [0.0, 0.5, 0.0], "normal": [0, 1, 0]}},
         "stiffness": 10.0, "damping": 1.0},
    ],
    "posture": {"hold": 2.0},
    "passivity": {"tank": {"initial": 2.0, "max": 4.0}},
    "sim": {"duration": 0.02, "dt": 0.001},
}  # fmt: skip
NEWEST_PATHS = list(paths(NEWEST))


def test_the_newest_keys_base_runs(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(toml_of(NEWEST))
    assert main(["simulate", str(path), "--out", str(tmp_path / "r.npz"), "--quiet"]) == 0, (
        capsys.readouterr().err
    )


@FUZZ(max_examples=150)
@given(mutated(NEWEST, NEWEST_PATHS, 2))
def test_the_newest_keys_broken_end_in_one_line_or_a_valid_run(tmp_path_factory, capsys, data):
    test_a_broken_scenario_ends_in_one_line_or_a_valid_run.hypothesis.inner_test(
        tmp_path_factory, capsys, data
    )


URDF = planar_urdf("fuzz", lengths=[0.5, 0.4], masses=[1.0, 0.8])
MJCF = """<mujoco model="fuzz">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link1" pos="0 0 0">
      <joint name="j1" type="hinge" axis="0 0 1" range="-170 170"/>
      <inertial pos="0.25 0 0" mass="1.0" diaginertia="0.01 0.02 0.02"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="j2" type="hinge" axis="0 0 1" range="-170 170"/>
        <inertial pos="0.2 0 0" mass="0.8" diaginertia="0.01 0.01 0.01"/>
        <body name="tip" pos="0.4 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
NUMBERS = re.compile(r'(?<=[" ])-?[0-9][0-9.e+-]*(?=["\s])')
#: Per format: the text, its limits as written and reversed, a tag to misspell, the robot key.
FORMATS = {
    "urdf": (URDF, ('lower="-31.4159" upper="31.4159"', 'lower="1.0" upper="-1.0"'), "<joint ", "urdf"),
    "mjcf": (MJCF, ('range="-170 170"', 'range="170 -170"'), "<joint ", "mjcf"),
}


@st.composite
def broken_text(draw, fmt: str):
    text, (limits, reversed_limits), tag, _ = FORMATS[fmt]
    kind = draw(st.sampled_from(["truncate", "number", "delete_line", "limits", "tag"]))
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text) - 1))]
    if kind == "number":
        spots = [m.span() for m in NUMBERS.finditer(text)]
        start, end = draw(st.sampled_from(spots))
        bad = draw(st.sampled_from(["nan", "inf", "-inf", "-1", "1e300", "0", "x", ""]))
        return text[:start] + bad + text[end:]
    if kind == "delete_line":
        lines = text.splitlines()
        del lines[draw(st.integers(0, len(lines) - 1))]
        return "\n".join(lines)
    if kind == "limits":  # lower > upper
        return text.replace(limits, reversed_limits, 1)
    return text.replace(tag, tag[:2] + tag[3] + tag[2] + tag[4:], 1)


def run_robot_text(folder, fmt: str, text: str, capsys, *, fuzzing: bool = True) -> None:
    """Simulate a small reach on the robot of ``text``: exit 2 with one line, or a finite run."""
    name = "arm.urdf" if fmt == "urdf" else "arm.xml"
    (folder / name).write_text(text)
    robot = {FORMATS[fmt][3]: name, **({"tip": "tip"} if fmt == "mjcf" else {})}
    scenario = {
        "robot": robot,
        "initial": {"q": [0.3, 0.4]},
        "arms": [
            {
                "name": "end",
                "at": "tip",
                "target": [0.3, 0.5, 0.0],
                "axes": "xy",
                "stiffness": 20.0,
                "damping": 1.0,
            }
        ],
        "sim": {"duration": 0.02, "dt": 0.001},
    }
    (folder / "s.toml").write_text(toml_of(scenario))
    here = os.getcwd()
    os.chdir(folder)  # MuJoCo writes its MUJOCO_LOG.TXT of a broken file where it runs
    try:
        code = main(["simulate", str(folder / "s.toml"), "--out", str(folder / "r.npz"), "--quiet"])
    finally:
        os.chdir(here)
    err = [
        line
        for line in capsys.readouterr().err.strip().splitlines()
        if not line.startswith("virtualarm: warning:")
    ]
    if fuzzing:  # the kinds of message, for the statistics
        event(f"exit {code}")
        if code == 2 and len(err) == 1:
            event(err[0].replace(str(folder), "<dir>").split(", got")[0][:90])
    if code == 2:
        assert len(err) == 1 and err[0].startswith("virtualarm: error: "), err
    else:
        assert code in (0, 1), (code, err)
        if code == 0:
            result = Result.load(folder / "r.npz")
            assert all(
                np.all(np.isfinite(a)) for k, a in result.arrays.items() if k not in ("R_err", "R_target")
            )


@FUZZ(max_examples=150)
@given(broken_text("urdf"))
def test_a_broken_urdf_ends_in_one_line_or_a_valid_run(tmp_path_factory, capsys, text):
    run_robot_text(tmp_path_factory.mktemp("fuzz-urdf"), "urdf", text, capsys)


def test_the_mjcf_base_text_runs(tmp_path, capsys):
    """The unbroken MJCF arm runs (so that what the fuzzing breaks is the mutation's doing)."""
    need_mujoco()
    run_robot_text(tmp_path, "mjcf", MJCF, capsys, fuzzing=False)
    assert (tmp_path / "r.npz").exists()


def need_mujoco() -> None:
    try:
        import mujoco  # noqa: F401
    except ImportError:
        if os.environ.get("CI") == "true":
            raise RuntimeError("CI must install MuJoCo (the test extra has it)") from None
        pytest.skip("MuJoCo is not installed (MJCF files are checked against it): pip install '.[mujoco]'")


#: Every broken MJCF the fuzzing ever found a traceback with: run first, every time.
MJCF_FOUND = [
    MJCF.replace('<body name="link2" pos="0.5 0 0">', '<body name="link2" pos="0 1e300 0">'),  # LinAlgError
]


@FUZZ(max_examples=150)
@given(broken_text("mjcf"))
@example(MJCF_FOUND[0])
def test_a_broken_mjcf_ends_in_one_line_or_a_valid_run(tmp_path_factory, capsys, text):
    need_mujoco()
    run_robot_text(tmp_path_factory.mktemp("fuzz-mjcf"), "mjcf", text, capsys)


def yourdfpy_refuses(text: str) -> bool:
    """yourdfpy's verdict on a URDF text (load and validate, no meshes): the reference."""
    import io
    import logging

    import yourdfpy

    logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)
    try:
        return not yourdfpy.URDF.load(
            io.BytesIO(text.encode()), build_scene_graph=False, load_meshes=False
        ).validate()
    except Exception:
        return True


def ours_refuses(text: str) -> bool:
    from virtualarm_pin.exceptions import RobotLoadError
    from virtualarm_pin.model.sources import validate_urdf

    try:
        validate_urdf(text, "<fuzz>")
    except RobotLoadError:
        return True
    return False


@FUZZ(max_examples=300)
@given(broken_text("urdf"))
def test_the_urdf_check_refuses_whatever_yourdfpy_refuses(text):
    """Our check (no mesh library imported) is at least as strict as yourdfpy's validation."""
    theirs, ours = yourdfpy_refuses(text), ours_refuses(text)
    event(f"yourdfpy {'refuses' if theirs else 'accepts'}, ours {'refuses' if ours else 'accepts'}")
    assert ours or not theirs, text


def test_the_urdf_check_accepts_what_yourdfpy_accepts_among_the_bundled_models():
    from virtualarm_pin.model.sources import _erd_urdf, bundled_urdf_dir

    texts = [p.read_text() for p in sorted(bundled_urdf_dir().glob("*.urdf"))]
    texts += [_erd_urdf(name)[0].read_text() for name in ("panda", "ur5", "kinova")]
    for text in [*texts, URDF]:
        assert not yourdfpy_refuses(text) and not ours_refuses(text)
