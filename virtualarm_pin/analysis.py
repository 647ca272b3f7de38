"""Rank analysis of a layout of virtual arms: which of the paper's three cases it falls into.

The stacked Jacobian J_v (rows: every arm's controlled axes, l n in the paper; columns: the m
chain joints) at a posture decides what the equilibrium means (method page, "Meaning of the
equilibrium"):

- "redundant": rank J_v = rows <= m. Every target can be reached; where rows < m the
  redundancy left lowers Q.
- "over-constrained": rows > m, more task coordinates than joints. The end-effectors settle
  where the W-weighted sum of squared errors is least, and Q is lowered among those postures.
- "singular": rows <= m but rank J_v < rows, because of where the end-effectors sit (e.g. no
  joint between two of them). Some target coordinates cannot be moved independently; the arms
  settle at the weighted least-squares point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin import native
from virtualarm_pin.system import VirtualArmSystem

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

CONSEQUENCE = {
    "redundant": "every target can be reached; the {free} degree(s) of freedom left over lower Q.",
    "over-constrained": (
        "more task coordinates ({rows}) than joints ({dof}): the end-effectors settle where the "
        "W-weighted sum of squared errors is least, and Q is lowered among those postures."
    ),
    "singular": (
        "J_v has rank {rank} < {rows} although there are enough joints, because of where the "
        "end-effectors sit (e.g. no joint between two of them): not every target can be reached "
        "independently; the arms settle at the W-weighted least-squares point."
    ),
}


@dataclass(frozen=True)
class RankAnalysis:
    """Rank of the stacked J_v at a posture.

    Attributes:
        rank: numerical rank of J_v.
        rows: number of task coordinates, l n (the sum of every arm's axes).
        dof: number m of chain joints.
        case: "redundant", "over-constrained" or "singular".
        singular_values: of J_v, largest first [m/rad or -].
        explanation: one sentence on what the case means for the user.

    """

    rank: int
    rows: int
    dof: int
    case: str
    singular_values: tuple[float, ...]
    explanation: str

    def to_json(self) -> dict[str, object]:
        """Plain data for ``virtualarm info --json``."""
        return {
            "rank": self.rank,
            "rows": self.rows,
            "dof": self.dof,
            "case": self.case,
            "singular_values": list(self.singular_values),
            "explanation": self.explanation,
        }


def stacked_jacobian(system: VirtualArmSystem, q: np.ndarray | None = None) -> np.ndarray:
    """J_v (rows, m): every arm's point Jacobian over its axes, in arm order, at ``q``."""
    model = system.model
    data = model.createData()
    q = system.q0 if q is None else q
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    blocks = [pin.getFrameJacobian(model, data, g.frame_id, LWA)[list(g.axes)] for g in system.gains]
    return np.vstack(blocks)


def rank_analysis(
    system: VirtualArmSystem, q: np.ndarray | None = None, *, tol: float = 1e-9
) -> RankAnalysis:
    """Classify the layout of ``system`` at ``q`` (default: its start posture).

    Args:
        system: the robot and its arms.
        q: configuration (nq,); default the start posture.
        tol: singular values below ``tol`` times the largest count as zero.

    """
    jacobian = stacked_jacobian(system, q)
    rows, dof = jacobian.shape
    values = np.linalg.svd(jacobian, compute_uv=False)
    rank = int(np.sum(values > tol * max(values[0], 1e-300))) if values.size else 0
    if rows > dof:
        case = "over-constrained"
    elif rank < rows:
        case = "singular"
    else:
        case = "redundant"
    sentence = CONSEQUENCE[case].format(free=dof - rank, rows=rows, dof=dof, rank=rank)
    return RankAnalysis(
        rank=rank,
        rows=rows,
        dof=dof,
        case=case,
        singular_values=tuple(float(v) for v in values),
        explanation=sentence[0].upper() + sentence[1:],
    )


def _finite_or_none(value: float) -> float | None:
    """A limit for JSON: None where the joint is unbounded (continuous)."""
    return float(value) if np.isfinite(value) else None


def describe(system: VirtualArmSystem) -> dict[str, Any]:
    """The chain, its frames, the arms and the rank analysis, as plain data (``info --json``)."""
    model, robot = system.model, system.robot
    data = model.createData()
    pin.framesForwardKinematics(model, data, system.q0)
    lower, upper = robot.limits()
    joints = []
    for j, (name, kind) in enumerate(zip(robot.joint_names, robot.joint_kinds)):
        motion = pin.computeJointJacobian(model, data, system.q0, j + 1)[:, j]  # local frame
        axis = motion[3:] if kind != "prismatic" else motion[:3]
        joints.append(
            {
                "name": name,
                "type": kind,
                "axis": [round(float(a), 12) for a in axis],
                "lower": _finite_or_none(lower[j]),
                "upper": _finite_or_none(upper[j]),
            }
        )
    arms = []
    for arm, gains in zip(system.arms, system.gains):
        frame = model.frames[gains.frame_id]
        arms.append(
            {
                "name": arm.name,
                "at": arm.at,
                "joint": model.names[frame.parentJoint],
                "axes": arm.axes,
                "start": data.oMf[gains.frame_id].translation.tolist(),
                "target": gains.target.tolist(),
                "stiffness": gains.stiffness.tolist(),
                "gravity_share": gains.gravity_share,
            }
        )
    frames = [f.name for f in robot.model.frames if f.name != "universe"]
    reason = native.why_unsupported(system)
    return {
        "robot": robot.source,
        "tip": robot.tip,
        "joints": joints,
        "locked": robot.locked,
        "frames": frames,
        "arms": arms,
        "actual_arm": system.gains[system.actual].name,
        "loop": "python" if reason else "native",
        "loop_reason": reason or "",
        **rank_analysis(system).to_json(),
    }
