"""What a bare robot file holds, before any scenario names a tip: ``virtualarm info ROBOT``.

:func:`survey` reads the whole model of a URDF, an MJCF file, a bundled name or ``erd:<name>``
(nothing locked, nothing reduced) and lists its joints (type, limits [rad or m], velocity
[rad/s or m/s] and effort [N m or N] limits, parent), the frames on each body, the links'
masses [kg], where the tree branches and which leaf frames would end a chain (each with its
joint count), and the mistakes it can see: links that move but have no mass (their mass matrix
is singular), joints without position, velocity or effort limits.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import RobotLoadError
from virtualarm_pin.model.mjcf_include import pinocchio_reads
from virtualarm_pin.model.robot import joint_kind
from virtualarm_pin.model.sources import in_one_line, read_source, validate_urdf
from virtualarm_pin.model.tips import leaf_frame_ids

#: File endings read as MJCF (anything else is a URDF source).
MJCF_SUFFIXES = (".xml", ".mjcf")


def full_model(source: str) -> tuple[pin.Model, str]:
    """The whole model of ``source`` and its display name (nothing locked or reduced).

    Raises:
        RobotLoadError: a missing or malformed file, a model Pinocchio cannot build.

    """
    try:
        if Path(source).suffix.lower() not in MJCF_SUFFIXES:
            text, _, _, source = read_source(source)
            validate_urdf(text, source)
            return pin.buildModelFromXML(text), source
        file = Path(source).expanduser()
        if not file.is_file():
            raise RobotLoadError(f"MJCF file {source!r} does not exist")
        return pinocchio_reads(file, source, pin.buildModelFromMJCF)[0], source
    except (ValueError, RuntimeError) as exc:
        raise RobotLoadError(f"{source}: Pinocchio cannot build the model: {in_one_line(exc)}") from None


def _limit(value: float) -> float | None:
    """A limit as a number, None where the model sets none (not finite)."""
    return float(value) if np.isfinite(value) else None


def _joints(model: pin.Model) -> list[dict[str, Any]]:
    """Every joint of the model, in its order, with its limits and parent."""
    out = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        q, v = joint.idx_q, joint.idx_v
        one = joint.nv == 1
        kind = joint_kind(joint) or joint.shortname().removeprefix("JointModel")
        bounded = one and kind != "continuous"
        lower = _limit(model.lowerPositionLimit[q]) if bounded else None
        upper = _limit(model.upperPositionLimit[q]) if bounded else None
        out.append(
            {
                "name": model.names[j],
                "type": kind,
                "parent": model.names[model.parents[j]],
                "lower": lower,
                "upper": upper,
                "velocity": _limit(model.velocityLimit[v]) if one else None,
                "effort": _limit(model.effortLimit[v]) if one else None,
                "mass": float(model.inertias[j].mass),
            }
        )
    return out


def _chains(model: pin.Model) -> list[dict[str, Any]]:
    """Each leaf frame that would end a chain, with the number of joints from the base to it."""
    out = []
    for frame in leaf_frame_ids(model):
        joints = len(model.supports[model.frames[frame].parentJoint]) - 1
        if joints:  # (a link fixed to the base ends no chain)
            out.append({"tip": model.frames[frame].name, "joints": joints})
    return out


def _mistakes(joints: list[dict[str, Any]]) -> list[str]:
    """What a run of this robot would trip on, one line each."""
    out = []
    for joint in joints:
        name = joint["name"]
        if joint["mass"] <= 0:
            out.append(
                f"the link of joint {name} has no mass (no <inertial>?): the mass matrix is singular; "
                "give it an inertial, or lock the joint"
            )
        if joint["type"] in ("revolute", "prismatic") and (joint["lower"] is None or joint["upper"] is None):
            out.append(f"joint {name} has no position limits: [limits] joints cannot guard it")
        elif joint["type"] in ("revolute", "prismatic") and joint["lower"] == joint["upper"] == 0.0:
            out.append(f"joint {name} has the limits [0, 0] (none in the file?): taken as unbounded")
        if joint["type"] in ("revolute", "continuous", "prismatic"):
            if not joint["velocity"]:
                out.append(f"joint {name} has no velocity limit: [limits] velocity cannot hold it")
            if not joint["effort"]:
                out.append(f"joint {name} has no effort limit: [limits] effort cannot clamp it")
    return out


def survey(source: str) -> dict[str, Any]:
    """What ``source`` holds (the module's text), as one JSON-ready dict.

    Raises:
        RobotLoadError: a missing or malformed file, a model Pinocchio cannot build.

    """
    model, name = full_model(source)
    joints = _joints(model)
    children: dict[str, int] = {}
    for joint in joints:
        children[joint["parent"]] = children.get(joint["parent"], 0) + 1
    frames: dict[str, list[str]] = {}
    for frame in model.frames[1:]:
        frames.setdefault(model.names[frame.parentJoint], []).append(frame.name)
    return {
        "robot": name,
        "dof": model.nv,
        "mass_kg": float(sum(j["mass"] for j in joints)),
        "joints": joints,
        "frames": frames,
        "branches": sorted(parent for parent, count in children.items() if count > 1),
        "chains": _chains(model),
        "mistakes": _mistakes(joints),
    }


def survey_lines(facts: dict[str, Any]) -> list[str]:
    """``virtualarm info ROBOT``'s text of a survey."""
    lines = [f"robot {facts['robot']}: {facts['dof']} joints, moving links {facts['mass_kg']:.4g} kg"]
    for joint in facts["joints"]:
        bounds = "unbounded" if joint["lower"] is None else f"[{joint['lower']:.4g}, {joint['upper']:.4g}]"
        speed = "-" if joint["velocity"] is None else f"{joint['velocity']:.4g}"
        effort = "-" if joint["effort"] is None else f"{joint['effort']:.4g}"
        lines.append(
            f"  {joint['name']:<24s} {joint['type']:<11s} on {joint['parent']:<20s} limits {bounds}, "
            f"velocity {speed}, effort {effort}, link {joint['mass']:.3g} kg"
        )
    lines.append("frames by joint:")
    lines += [f"  {joint}: {', '.join(names)}" for joint, names in facts["frames"].items()]
    if facts["branches"]:
        lines.append("branches at: " + ", ".join(facts["branches"]) + " (name a tip, or tips, in [robot])")
    lines.append("chains it could run (tip: joints from the base):")
    lines += [f"  tip = {chain['tip']!r}: {chain['joints']} joints" for chain in facts["chains"]]
    lines += [f"check: {line}" for line in facts["mistakes"]] or ["check: nothing amiss found"]
    return lines
