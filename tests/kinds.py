"""One registry of the law's kinds for the tests: a small system that uses each.

Every term kind of ``TERM_KINDS`` and every damping kind has one entry here, a scenario table that
puts it to work on a robot; tests/test_kinds.py runs each entry through the same checks (the
compiled law against the Python one at single states and over whole runs, and its terms' forces
against finite differences of their energies). A kind added to the package without an entry
here fails ``test_every_kind_has_a_case``.
"""

from __future__ import annotations

import copy
from typing import Any

from virtualarm_pin.scenario import Scenario

PANDA = {"urdf": "erd:panda", "tip": "panda_hand"}
PANDA_Q = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
HAND = {"name": "hand", "at": "panda_hand", "stiffness": 300.0, "damping": 4.0}


def _panda(*arms: dict[str, Any], **sections: Any) -> dict[str, Any]:
    return {"robot": dict(PANDA), "initial": {"q": PANDA_Q}, "arms": list(arms), **sections}


def _planar(potential: str) -> dict[str, Any]:
    return {
        "robot": {"urdf": "planar5"},
        "initial": {"q": [0.3, -0.4, 0.5, -0.2, 0.3]},
        "arms": [
            {
                "name": "mid",
                "at": "link:link2@0.5",
                "target": "initial",
                "axes": "xy",
                "stiffness": 2.0,
                "damping": 1.0,
            },
            {
                "name": "end",
                "at": "tip",
                "target": [0.5, 1.2, 0.0],
                "axes": "xy",
                "stiffness": 60.0,
                "damping": [6.0, 5.0, 4.0, 2.0, 1.0],
            },
        ],
        "potential": {"kind": potential},
    }


#: Per kind (its name in the registries), the scenario that uses it.
CASES: dict[str, dict[str, Any]] = {
    "point": _panda({**HAND, "target": [0.4, 0.3, 0.5]}),
    "orientation": _panda(
        {**HAND, "target": [0.4, 0.2, 0.5], "orientation": [1.0, 0.0, 0.0, 0.0], "rotational_stiffness": 20.0}
    ),
    "relative": _panda(
        {**HAND, "target": [0.45, 0.0, 0.5]},
        {
            "name": "elbow",
            "at": "joint:panda_joint4",
            "target": {"relative_to": "hand", "offset": "initial"},
            "stiffness": 80.0,
            "damping": 2.0,
        },
    ),
    "plane": _panda(
        {**HAND, "target": {"plane": {"point": [0.0, 0.0, 0.45], "normal": [0.0, 0.2, 1.0]}}},
        {"name": "reach", "at": "panda_hand", "target": [0.5, 0.2, 0.6], "stiffness": 40.0, "damping": 1.0},
    ),
    "line": _panda(
        {**HAND, "target": {"line": {"point": [0.4, 0.0, 0.5], "direction": [1.0, 1.0, 0.0]}}},
        {"name": "reach", "at": "panda_hand", "target": [0.5, 0.2, 0.6], "stiffness": 40.0, "damping": 1.0},
    ),
    "potential": _planar("joint_displacement"),
    "joint_limits": _panda({**HAND, "target": [0.6, 0.4, 0.3]}, limits={"joints": True}),
    "obstacles": _panda(
        {**HAND, "target": [0.4, 0.3, 0.5]},
        obstacles=[{"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.4, 0.2, 0.42]}],
        avoidance={"distance": 0.12},
    ),
    "self_collision": _panda({**HAND, "target": [0.3, 0.0, 0.3]}, avoidance={"self": True, "distance": 0.03}),
    "posture_hold": _panda(
        {**HAND, "target": [0.4, 0.3, 0.5]},
        {"name": "elbow", "at": "joint:panda_joint4", "target": "initial", "stiffness": 40.0, "damping": 1.0},
        posture={"hold": 4.0},
    ),
    "diagonal": _panda({**HAND, "target": [0.4, 0.3, 0.5]}),
    "ratio": _panda({**HAND, "target": [0.4, 0.3, 0.5], "damping": {"ratio": 1.0}}),
}
CASES["self_collision"]["robot"]["srdf"] = "erd"


def scenario(kind: str, **sim: Any) -> Scenario:
    """The scenario of ``kind`` (a fresh copy), with ``sim``'s keys in its [sim] table."""
    data = copy.deepcopy(CASES[kind])
    data["sim"] = {"duration": 0.3, "dt": 5e-4, **sim}
    return Scenario.from_dict(data, source=f"<kind {kind}>")
