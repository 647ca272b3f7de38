r"""An approach planned through the joints: ``approach = { plan = "joints", speed, angular_speed }``.

An ``approach`` moves an arm's target from where its point starts to the goal along a min-jerk
path (:func:`~virtualarm_pin.law.tasks.approach_path`): a straight line, and for an orientation
the shortest arc. A local law follows that path the way the goal's shortest rotation points,
and where that way runs a joint into its limit the run comes to rest short of the goal: on
``scripts/compare.py``'s poses with the limits on, 3 of 20 (the Panda's wrist wants turning the
long way round; pink and mink miss the same three).

``plan = "joints"`` plans the approach in joint space instead: a posture theta_g inside the
joint limits (and outside the joint-limit barrier's band where it is on) that puts the arm's
point on its goal, found by damped least squares from the start posture and from seeded random
postures (:data:`SEEDS`), the one nearest the start taken; then the straight joint-space path
:math:`\theta(t) = \theta_0 + \sigma(t/T)(\theta_g - \theta_0)`, min-jerk in time, whose forward
kinematics the target follows (:data:`SAMPLES` waypoints, linear in between: the feedforward
follows its velocity). The joint box is convex, so the path stays inside the limits; T is set so
that the point's speed and turn rate peak at ``speed`` and ``angular_speed`` (15/8 of their mean
over the path). It is a planned target, as the paper's references plan virtual end-effector
motions: the run is certified from its arrival on, as for any approach. Only the arm's own goal
is planned for; the other arms' tasks are not consulted.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.paths import MIN_JERK_PEAK, scaling

#: The postures the search starts from: the start posture, then seeded random ones in the limits.
SEEDS = 40
#: Damped least squares iterations per start, its damping mu^2, and when a posture counts as on the goal.
ITERATIONS, DAMPING, REACHED = 300, 1e-4, 1e-6  # [-], [m^2], [m or rad]
#: Waypoints of the planned path.
SAMPLES = 100
#: How far inside its limits a planned posture stays where the joint-limit barrier is off [rad or m].
INSIDE = 0.02
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class JointPlan:
    """The planned approach from the start posture to the goal posture.

    Waypoint ``times`` (k,) [s], the point's ``positions`` (k, 3) [m], its frame's ``rotations`` (k, 3, 3).
    """

    times: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray


def _error(model: pin.Model, data: pin.Data, frame: int, q: np.ndarray, position, rotation, rows):
    """The goal's error (stacked position rows, then the rotation's) and its Jacobian at q."""
    pin.framesForwardKinematics(model, data, q)
    placement = data.oMf[frame]
    jacobian = pin.computeFrameJacobian(model, data, q, frame, LWA)
    error = [(position - placement.translation)[rows]] if position is not None else []
    blocks = [jacobian[:3][rows]] if position is not None else []
    if rotation is not None:
        error.append(pin.log3(rotation @ placement.rotation.T))
        blocks.append(jacobian[3:])
    return np.concatenate(error), np.vstack(blocks)


def goal_posture(
    model: pin.Model,
    frame: int,
    q0: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    position: np.ndarray | None,
    rotation: np.ndarray | None,
    rows: list[int],
    where: str,
) -> np.ndarray:
    """A posture within ``bounds`` (nq,) whose frame reaches the goal, the nearest to q0 of those found.

    Raises:
        ParameterError: none of the :data:`SEEDS` starts reaches the goal within the bounds.

    """
    data, (lower, upper) = model.createData(), bounds
    rng = np.random.default_rng(0)
    found, nearest = [], np.inf
    for k in range(SEEDS):
        q = np.clip(q0, lower, upper) if k == 0 else rng.uniform(lower, upper)
        for _ in range(ITERATIONS):
            error, jacobian = _error(model, data, frame, q, position, rotation, rows)
            if np.linalg.norm(error) < REACHED:
                break
            gram = jacobian @ jacobian.T + DAMPING * np.eye(len(error))
            q = np.clip(q + jacobian.T @ np.linalg.solve(gram, error), lower, upper)
        miss = float(np.linalg.norm(_error(model, data, frame, q, position, rotation, rows)[0]))
        nearest = min(nearest, miss)
        if miss < REACHED:
            found.append(q)
    if not found:
        why = f"the nearest found misses it by {nearest:.3g} (m and rad)"
        raise ParameterError(where, f"no posture within the joint limits reaches the goal ({why})")
    return min(found, key=lambda q: float(np.linalg.norm(q - q0)))


def joint_plan(
    model: pin.Model,
    frame: int,
    q0: np.ndarray,
    goal: np.ndarray,
    speed: float | None,
    angular_speed: float | None,
) -> JointPlan:
    """The min-jerk joint path from q0 to ``goal`` as the frame's waypoints, timed by the peak speeds."""
    data = model.createData()
    s = np.linspace(0.0, 1.0, SAMPLES + 1)
    sigma = scaling("min_jerk", s, 1.0)[0]
    positions, rotations = [], []
    for q in q0 + sigma[:, None] * (goal - q0):
        pin.framesForwardKinematics(model, data, q)
        positions.append(data.oMf[frame].translation.copy())
        rotations.append(data.oMf[frame].rotation.copy())
    positions_, rotations_ = np.array(positions), np.array(rotations)
    length = float(np.linalg.norm(np.diff(positions_, axis=0), axis=1).sum())
    turn = float(sum(np.linalg.norm(pin.log3(b @ a.T)) for a, b in itertools.pairwise(rotations_)))
    mean_speeds = [length / speed if speed else 0.0, turn / angular_speed if angular_speed else 0.0]
    duration = max(MIN_JERK_PEAK * max(mean_speeds), 1e-3)
    return JointPlan(duration * s, positions_, rotations_)
