"""Fuzzing the command line with broken scenario files: exit 2 and one line, or a valid run.

Hypothesis mutates a small valid scenario (deleted keys, wrong types, NaN, inf, huge, negative and
empty values, unknown names, duplicate arm names) and runs ``virtualarm simulate`` on it in
process: every case must end with exit status 2 and one line on stderr, or a run (status 0, or 1
for a run that diverged, with its message), never a traceback or a NaN result.
"""

from __future__ import annotations

import copy
import json
import math
import re

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from virtualarm_pin.cli import main
from virtualarm_pin.planar import planar_urdf
from virtualarm_pin.result import Result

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


def FUZZ(max_examples: int):
    """Seeded settings (CI runs the same cases every time), no deadline: a case runs the CLI."""
    return settings(
        max_examples=max_examples,
        derandomize=True,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


@st.composite
def mutated(draw):
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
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


URDF = planar_urdf("fuzz", lengths=[0.5, 0.4], masses=[1.0, 0.8])
NUMBERS = re.compile(r'(?<=")-?[0-9][0-9.e+-]*(?=["\s])')


@st.composite
def broken_urdf(draw):
    text = URDF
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
        return text.replace('lower="-31.4159" upper="31.4159"', 'lower="1.0" upper="-1.0"', 1)
    return text.replace("<joint ", "<jiont ", 1)


@FUZZ(max_examples=150)
@given(broken_urdf())
def test_a_broken_urdf_ends_in_one_line_or_a_valid_run(tmp_path_factory, capsys, text):
    folder = tmp_path_factory.mktemp("fuzz-urdf")
    (folder / "arm.urdf").write_text(text)
    scenario = {
        "robot": {"urdf": "arm.urdf"},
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
    code = main(["simulate", str(folder / "s.toml"), "--out", str(folder / "r.npz"), "--quiet"])
    err = [
        line
        for line in capsys.readouterr().err.strip().splitlines()
        if not line.startswith("virtualarm: warning:")
    ]
    event(f"exit {code}")
    if code == 2:
        assert len(err) == 1 and err[0].startswith("virtualarm: error: "), err
    else:
        assert code in (0, 1), (code, err)
        if code == 0:
            result = Result.load(folder / "r.npz")
            assert all(
                np.all(np.isfinite(a)) for k, a in result.arrays.items() if k not in ("R_err", "R_target")
            )
