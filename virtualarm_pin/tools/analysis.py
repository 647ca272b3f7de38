"""What a layout and a run tell: the rank analysis of J_v (the paper's three cases), the faults.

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

:func:`faults` reads a distributed run (with ``alive``): which subsystem dropped out when, and
how the energy function of the remaining arms behaved after it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

import virtualarm_pin.native as native
from virtualarm_pin.config import SimConfig
from virtualarm_pin.law.bandwidth import modes
from virtualarm_pin.law.subsystem import REPORTS
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.model.frames import frame_named
from virtualarm_pin.sim.outcome import predicted
from virtualarm_pin.system import VirtualArmSystem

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
    "singular posture": (
        "J_v has rank {rank} < {rows} at the start posture only (elsewhere it has rank {rows}): the "
        "start posture is singular (a chain stretched out or two axes aligned), not where the arms "
        "sit; start elsewhere ([initial] q): the springs pull the arm off it, but slowly along "
        "the lost direction."
    ),
}
#: How many postures drawn within the limits tell a singular posture from a singular layout.
POSTURES = 8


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
        posture: a "singular" case of the posture alone (full rank at other postures).

    """

    rank: int
    rows: int
    dof: int
    case: str
    singular_values: tuple[float, ...]
    explanation: str
    posture: bool = False

    def to_json(self) -> dict[str, object]:
        """Plain data for ``virtualarm info --json``."""
        return {
            "rank": self.rank,
            "rows": self.rows,
            "dof": self.dof,
            "case": self.case,
            "singular_values": list(self.singular_values),
            "explanation": self.explanation,
            "singular_posture": self.posture,
        }


def stacked_jacobian(system: VirtualArmSystem, q: np.ndarray | None = None) -> np.ndarray:
    """J_v (rows, m): every task's Jacobian, in arm order, at ``q`` (rows = the sum of k_i)."""
    model = system.model
    data = model.createData()
    pin.computeJointJacobians(model, data, system.q0 if q is None else q)
    return np.vstack([task.jacobian(model, data) for arm in system.resolved for task in arm.tasks])


def rank_analysis(
    system: VirtualArmSystem, q: np.ndarray | None = None, *, tol: float = 1e-9
) -> RankAnalysis:
    """Classify the layout of ``system`` at ``q`` (default: its start posture).

    Args:
        system: the robot and its arms.
        q: configuration (nq,); default the start posture.
        tol: singular values below ``tol`` times the largest count as zero.

    """
    analysis = classify(stacked_jacobian(system, q), tol)
    if analysis.case != "singular":
        return analysis
    lower, upper = system.robot.limits()
    lower, upper = np.maximum(lower, -np.pi), np.minimum(upper, np.pi)
    rng = np.random.default_rng(0)
    for _ in range(POSTURES):  # full rank elsewhere: the posture's, not the layout's
        elsewhere = system.robot.to_q(rng.uniform(lower, upper))
        if classify(stacked_jacobian(system, elsewhere), tol).case == "redundant":
            sentence = CONSEQUENCE["singular posture"].format(rank=analysis.rank, rows=analysis.rows)
            return dataclasses.replace(analysis, explanation=sentence, posture=True)
    return analysis


def classify(jacobian: np.ndarray, tol: float = 1e-9) -> RankAnalysis:
    """The case of a stacked Jacobian (rows: task coordinates, columns: joints)."""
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


def chains(system: VirtualArmSystem) -> dict[str, list[int]]:
    """Each tip's chain: the joints (indices 1..) from the base to it."""
    model = system.model
    return {
        tip: [j for j in model.supports[model.frames[frame_named(model, tip)].parentJoint] if j > 0]
        for tip in system.robot.tips
    }


def tip_analyses(system: VirtualArmSystem, q: np.ndarray | None = None) -> list[dict[str, object]]:
    """The rank analysis per tip of a tree: the arms on its chain, over that chain's joints.

    An arm counts for every tip whose chain holds its point's joint (an arm on a torso, for both).
    """
    model = system.model
    data = model.createData()
    pin.computeJointJacobians(model, data, system.q0 if q is None else q)
    out = []
    for tip, joints in chains(system).items():
        columns = [model.joints[j].idx_v for j in joints]
        rows = [
            task.jacobian(model, data)[:, columns]
            for arm in system.resolved
            if model.frames[arm.frame_id].parentJoint in joints
            for task in arm.tasks
        ]
        analysis = classify(np.vstack(rows) if rows else np.zeros((0, len(columns))))
        out.append({"tip": tip, "joints": [model.names[j] for j in joints], **analysis.to_json()})
    return out


def _finite_or_none(value: float) -> float | None:
    """A limit for JSON: None where the joint is unbounded (continuous)."""
    return float(value) if np.isfinite(value) else None


def describe(system: VirtualArmSystem, config: SimConfig | None = None) -> dict[str, Any]:
    """The chain, its frames, the arms, the loop that runs and the rank analysis (``info --json``)."""
    robot = system.robot
    frames = [f.name for f in robot.model.frames if f.name != "universe"]
    reason = native.why_unsupported(system, config)
    H0 = start_energy(system)
    return {
        "robot": robot.source,
        "tip": robot.tip,
        "tips": list(robot.tips),
        "joints": _joints(system),
        "locked": robot.locked,
        "frames": frames,
        "arms": _arms(system),
        "actual_arm": system.resolved[system.actual].name,
        "loop": "python" if reason else "native",
        "loop_reason": reason or "",
        "plant": (config or SimConfig()).plant,
        "gravity_compensation": system.gravity_compensation,
        **{kind.info_key: kind.info(system, H0) for kind in REPORTS if kind.info_key},
        **rank_analysis(system).to_json(),
        "tip_ranks": tip_analyses(system) if robot.is_tree else [],
        "certificate": predicted(system, config or SimConfig()),
        "out_of_reach": [
            {"arm": name, "beyond_m": over, "reach_m": reach}
            for name, (over, reach) in system.beyond_reach.items()
        ],
    }


def _joints(system: VirtualArmSystem) -> list[dict[str, Any]]:
    """Each chain joint: name, type, axis (in its own frame), limits [rad or m] (None: unbounded)."""
    model, robot = system.model, system.robot
    data = model.createData()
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
    return joints


def _arms(system: VirtualArmSystem) -> list[dict[str, Any]]:
    """Each arm at the start posture: where it is, its target, gains, gravity share and damping."""
    model = system.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, system.q0)
    kinematics = Kinematics(model, model.createData(), system.q0)
    tip_chains = chains(system)
    arms = []
    for arm, resolved in zip(system.arms, system.resolved):
        frame = model.frames[resolved.frame_id]
        damping = resolved.damping_at(kinematics)  # B^i at the start posture [N m s/rad]
        arms.append(
            {
                "name": arm.name,
                "at": arm.at,
                "joint": model.names[frame.parentJoint],
                "chains": [tip for tip, joints in tip_chains.items() if frame.parentJoint in joints],
                "axes": arm.axes,
                "start": data.oMf[resolved.frame_id].translation.tolist(),
                "target": _target(resolved.task_for("position"), model, data),
                "stiffness": _stiffness(resolved.task_for("position")),
                "gravity_share": resolved.gravity_share,
                **_bandwidth(arm, system, resolved),
                "damping": np.diag(damping).tolist(),  # its diagonal; with a ratio, B^i(q0) is full
                **resolved.damping.describe(),
            }
        )
    return arms


def start_energy(system: VirtualArmSystem) -> float:
    """H(0) [J]: eq. (11) with the guards' U at the start posture, at rest (V = 0)."""
    lam = system.multiplier.value(system.multiplier.s0)
    return system.subsystem_sum().evaluate(system.q0, np.zeros(system.model.nv), lam).energy(0.0, lam)


@dataclass(frozen=True)
class Fault:
    """A subsystem that stopped contributing during a run.

    Attributes:
        arm: its name; time: the first sample without it [s].
        H_max_rise: largest single-step rise, relative to its value at the fault, of the energy
            function of the remaining arms, V + sum of their E^i + n_live lambda Q + U (the plant
            applies a dropped arm's guard terms itself).

    """

    arm: str
    time: float
    H_max_rise: float


def faults(result) -> list[Fault]:
    """Every arm that dropped out of ``result`` (which has ``alive``), with the H of the rest."""
    if "alive" not in result.arrays:
        return []
    alive = result.alive
    out = []
    for i, name in enumerate(result.arm_names):
        dropped = np.nonzero(alive[:-1, i] & ~alive[1:, i])[0]
        for k in dropped + 1:
            live = alive[k]
            rest = (
                result.V[k:]
                + result.E_arms[k:, live].sum(axis=1)
                + live.sum() * result.lam[k:] * result.Q[k:]
                + (result.U[k:] if "U" in result.arrays else 0.0)  # the plant keeps all of U applied
            )
            rise = float(np.max(np.diff(rest), initial=0.0))
            out.append(
                Fault(
                    arm=name, time=float(result.t[k]), H_max_rise=max(rise, 0.0) / max(abs(rest[0]), 1e-300)
                )
            )
    return out


def _target(task: Any, model: pin.Model, data: pin.Data) -> list[float] | None:
    """An arm's position target at the start [m] (None: it has no position task)."""
    return None if task is None else np.asarray(task.goal(model, data, 0.0)).tolist()


def _bandwidth(arm: Any, system: VirtualArmSystem, resolved: Any) -> dict[str, Any]:
    """Where the arm's gains come from its bandwidth [rad/s]: it, each task's chosen weights, the modes."""
    if arm.bandwidth is None:
        return {}
    return {
        "bandwidth": arm.bandwidth,
        "bandwidth_weights": {task.kind: task.weight.tolist() for task in resolved.tasks},
        "modes_rad_s": [round(w, 4) for w in modes(arm, system.model, system.q0, resolved.frame_id)],
    }


def _stiffness(task: Any) -> list[float] | None:
    """Its position task's weights [N/m] (None: it has none)."""
    return None if task is None else task.weight.tolist()
