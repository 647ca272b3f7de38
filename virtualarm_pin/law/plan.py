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
:math:`\theta(s) = \theta_0 + s(\theta_g - \theta_0)`, whose forward kinematics the target
follows (:data:`SAMPLES` waypoints, linear in between: the feedforward follows its velocity). The
joint box is convex, so the path stays inside the limits. It is timed time-optimally within caps
(:func:`trapezoid_times`: accelerate, cruise, brake in s): :math:`\dot s` within :data:`SHARE` of
every joint's velocity limit over :math:`|\Delta\theta_j|`, :math:`\ddot s` within SHARE of the
acceleration each joint's effort limit gives its largest inertia M_jj along the path
(:func:`joint_caps`), and, where ``speed`` or ``angular_speed`` is given, the point's speed and
turn rate within them: ``approach = { plan = "joints" }``
alone arrives as fast as the joints allow. It is a planned target, as the paper's references
plan virtual end-effector motions: the run is certified from its arrival on, as for any
approach. Only the arm's own goal is planned for; the other arms' tasks are not consulted.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import ParameterError

#: The postures the search starts from: the start posture, then seeded random ones in the limits.
SEEDS = 40
#: Damped least squares iterations per start, its damping mu^2, and when a posture counts as on the goal.
ITERATIONS, DAMPING, REACHED = 300, 1e-4, 1e-6  # [-], [m^2], [m or rad]
#: A start that ends this near the goal is polished with a 10^4 times smaller damping [m or rad].
POLISH = 1e-3
#: Waypoints of the planned path.
SAMPLES = 100
#: How far inside its limits a planned posture stays where the joint-limit barrier is off [rad or m].
INSIDE = 0.02
#: The share of each joint's velocity limit, and of the acceleration its effort limit allows,
#: that a planned path peaks at.
SHARE = 0.8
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
    jacobian = np.reshape(pin.computeFrameJacobian(model, data, q, frame, LWA), (6, model.nv))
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

    def descend(q: np.ndarray, damping: float, iterations: int) -> tuple[np.ndarray, float]:
        """Damped least squares from q within the bounds: the posture and its miss [m and rad]."""
        for _ in range(iterations):
            error, jacobian = _error(model, data, frame, q, position, rotation, rows)
            if np.linalg.norm(error) < REACHED:
                break
            gram = jacobian @ jacobian.T + damping * np.eye(len(error))
            q = np.clip(q + jacobian.T @ np.linalg.solve(gram, error), lower, upper)
        return q, float(np.linalg.norm(_error(model, data, frame, q, position, rotation, rows)[0]))

    for k in range(SEEDS):
        q, miss = descend(
            np.clip(q0, lower, upper) if k == 0 else rng.uniform(lower, upper), DAMPING, ITERATIONS
        )
        if REACHED <= miss < POLISH:  # near: the damping's bias is what is left
            q, miss = descend(q, DAMPING * 1e-4, ITERATIONS // 6)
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
    share: float = SHARE,
) -> JointPlan:
    """The straight joint path from q0 to ``goal``, time-optimal within the caps, as the frame's waypoints.

    The path theta(s) = q0 + s (goal - q0), s in [0, 1], is timed by a trapezoid in s (the fastest
    profile with |s_dot| and |s_ddot| capped): s_dot within ``share`` of every joint's velocity
    limit over |dtheta_j| and, where given, the point's ``speed`` [m/s] and turn rate
    ``angular_speed`` [rad/s] over their largest rates along the path; s_ddot within ``share`` of
    the acceleration each joint's effort limit gives its largest inertia M_jj along the path.
    """
    data = model.createData()
    s = np.linspace(0.0, 1.0, SAMPLES + 1)
    positions, rotations = [], []
    for q in q0 + s[:, None] * (goal - q0):
        pin.framesForwardKinematics(model, data, q)
        positions.append(data.oMf[frame].translation.copy())
        rotations.append(data.oMf[frame].rotation.copy())
    positions_, rotations_ = np.array(positions), np.array(rotations)
    rate_cap, acceleration_cap = joint_caps(model, q0, goal, share)
    ds = 1.0 / SAMPLES
    if speed:  # the point's speed |dx/ds| s_dot <= speed
        steps = np.linalg.norm(np.diff(positions_, axis=0), axis=1)
        rate_cap = min(rate_cap, speed * ds / max(float(steps.max()), 1e-12))
    if angular_speed:
        turns = [np.linalg.norm(pin.log3(b @ a.T)) for a, b in itertools.pairwise(rotations_)]
        rate_cap = min(rate_cap, angular_speed * ds / max(float(max(turns)), 1e-12))
    return JointPlan(trapezoid_times(s, rate_cap, acceleration_cap), positions_, rotations_)


def joint_caps(
    model: pin.Model, q0: np.ndarray, goal: np.ndarray, share: float = SHARE
) -> tuple[float, float]:
    """The caps of s_dot [1/s] and s_ddot [1/s^2] on the path q0 -> goal (inf: nothing bounds).

    They keep every joint within ``share`` of its velocity limit and of its effort limit over its
    largest inertia M_jj along the path (infinite or zero limits bound nothing).
    """
    data = model.createData()
    step = np.abs(goal - q0)
    inertia = np.zeros(model.nv)
    for sigma in np.linspace(0.0, 1.0, 11):
        inertia = np.maximum(inertia, np.diag(pin.crba(model, data, q0 + sigma * (goal - q0))))
    speed, effort = np.asarray(model.velocityLimit, float), np.asarray(model.effortLimit, float)
    moving = step > 0
    bounded = moving & np.isfinite(speed) & (speed > 0)
    rate = float(np.min(share * speed[bounded] / step[bounded], initial=np.inf))
    bounded = moving & np.isfinite(effort) & (effort > 0) & (inertia > 0)
    acceleration = float(np.min(share * effort[bounded] / inertia[bounded] / step[bounded], initial=np.inf))
    return rate, acceleration


def trapezoid_times(s: np.ndarray, rate: float, acceleration: float) -> np.ndarray:
    """The times [s] at which the fastest profile from rest to rest reaches each s in [0, 1].

    |s_dot| <= rate, |s_ddot| <= acceleration: accelerate, cruise at ``rate``, brake (a triangle
    where 1 is too short to reach it). Without a bound, a path of a millisecond.
    """
    if not np.isfinite(acceleration):
        acceleration = 1e6
    if not np.isfinite(rate):
        rate = 1e3
    rate = min(rate, float(np.sqrt(acceleration)))  # a triangle's peak where the cruise vanishes
    ramp, ramp_s = rate / acceleration, 0.5 * rate**2 / acceleration
    duration = 2.0 * ramp + (1.0 - 2.0 * ramp_s) / rate
    out = np.where(
        s <= ramp_s,
        np.sqrt(2.0 * s / acceleration),
        np.where(
            s <= 1.0 - ramp_s,
            ramp + (s - ramp_s) / rate,
            duration - np.sqrt(2.0 * np.maximum(1.0 - s, 0.0) / acceleration),
        ),
    )
    out[0], out[-1] = 0.0, duration
    return np.maximum.accumulate(out)
