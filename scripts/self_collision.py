"""Self-collision avoidance on erd:baxter (issue 25's acceptance): both hands to random targets.

Baxter with both arms (``tips = ["left_gripper", "right_gripper"]``, its SRDF's pairs), from its
arms untucked (``ARM_Q0``), one virtual arm on each gripper (``STIFFNESS``, a damping ratio of 1) and the
joint limits on. Each run's pair of hand targets is the forward kinematics of a posture drawn
uniformly within the joint limits (seeded), kept where every self pair is at least d0 apart in it
(a pair of targets the robot can hold with the avoidance on: "reachable"). Each run lasts
``--duration`` s (10) on the compiled loop, with self-collision avoidance on and off:

- on: each hand within 1 cm at the end, H never rising (beyond 1e-9 J, rounding), no self pair
  closer than d0/2 (the recorded ``self_clearance``);
- off: the runs that bring two bodies of a self pair into contact (coal, at every 10th step).

``--crossing`` keeps only targets with each hand beyond the middle on the other arm's side, so
that the arms must pass each other (the avoidance at work; a local law may be held there).

    python scripts/self_collision.py              # 20 runs, both settings
    python scripts/self_collision.py --runs 5 --check   # and the Python loop against the compiled

Prints a table and one JSON line per setting.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pinocchio as pin

from virtualarm_pin import VirtualArm, VirtualArmSystem, load_robot
from virtualarm_pin.law.limits import LimitsConfig
from virtualarm_pin.law.obstacles import AvoidanceConfig
from virtualarm_pin.law.self_collision import SelfCollision
from virtualarm_pin.sim.simulation import simulate

TIPS = ("left_gripper", "right_gripper")
STIFFNESS = 300.0  # [N/m] on each hand
D0 = 0.1  # [m]: the avoidance's influence distance (its default)
REACHED = 0.01  # [m]
#: The start: each arm untucked (Rethink's neutral: shoulder down, elbow and wrist bent) [rad].
ARM_Q0 = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]


def robot() -> object:
    """erd:baxter's two arms with its SRDF."""
    return load_robot("erd:baxter", tips=list(TIPS), srdf="erd")


def targets(
    baxter: object, pairs: SelfCollision, runs: int, seed: int, crossing: bool = False
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``runs`` pairs of hand targets: FK of random postures within the limits, every pair d0 apart.

    ``crossing``: only those with the left hand right of the middle and the right hand left of it
    (y < -5 cm and y > 5 cm): the arms must pass each other.
    """
    model = baxter.model  # type: ignore[attr-defined]
    data = model.createData()
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < runs:
        q = lower + rng.random(model.nq) * (upper - lower)
        pin.framesForwardKinematics(model, data, q)
        hands = tuple(data.oMf[model.getFrameId(t)].translation.copy() for t in TIPS)
        if crossing and not (hands[0][1] < -0.05 and hands[1][1] > 0.05):
            continue
        if pairs.start_distances(data).min() < D0:
            continue
        out.append(hands)
    return out


def system(baxter: object, goal: tuple[np.ndarray, np.ndarray], on: bool) -> VirtualArmSystem:
    """The two hand arms toward ``goal``, the limits on, self-collision avoidance ``on``."""
    arms = [
        VirtualArm(name=tip, at=tip, target=x.tolist(), stiffness=STIFFNESS, damping={"ratio": 1.0})
        for tip, x in zip(TIPS, goal)
    ]
    return VirtualArmSystem.build(
        baxter,  # type: ignore[arg-type]
        arms,
        q0=ARM_Q0 + ARM_Q0,
        limits=LimitsConfig(joints=True, velocity=True),
        avoidance=AvoidanceConfig(distance=D0, self_collision=on),
    )


def contact(pairs: SelfCollision, model: pin.Model, q: np.ndarray) -> bool:
    """Whether two bodies of a self pair touch anywhere along ``q`` (every 10th sample; coal, exact
    through the broad phase)."""
    data = model.createData()
    every = range(len(pairs.pairs))
    for qk in q[::10]:
        pin.computeJointJacobians(model, data, qk)
        if pairs.evaluate(model, data, every)[2] <= 0:
            return True
    return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--duration", type=float, default=10.0, help="[s] per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--check", action="store_true", help="the Python loop against the compiled, per run")
    parser.add_argument("--crossing", action="store_true", help="targets that make the arms pass each other")
    args = parser.parse_args()
    baxter = robot()
    reference = system(baxter, (np.zeros(3), np.zeros(3)), True).self_collision
    goals = targets(baxter, reference, args.runs, args.seed, args.crossing)
    rows = {True: [], False: []}
    for k, goal in enumerate(goals):
        for on in (True, False):
            sys_ = system(baxter, goal, on)
            start = time.perf_counter()
            result = simulate(sys_, duration=args.duration, backend="native")
            wall = time.perf_counter() - start
            errors = np.linalg.norm(result.X[-1] - np.array(goal), axis=1)
            row = {
                "run": k,
                "errors_mm": (errors * 1000).round(2).tolist(),
                "reached": bool(errors.max() < REACHED),
                "H_rise_J": float(np.max(np.diff(result.H))),
                "wall_s": round(wall, 2),
            }
            if on:
                row["self_clearance_mm"] = float(result.self_clearance.min() * 1000)
            else:
                row["contact"] = contact(reference, sys_.model, result.q)
            if args.check and on:
                python = simulate(sys_, duration=args.duration, backend="python")
                row["loops_differ"] = float(np.abs(python.q - result.q).max())
            rows[on].append(row)
            print(json.dumps({"self": on, **row}), flush=True)
    on, off = rows[True], rows[False]
    count = len(reference.pairs)
    print(f"\n{len(goals)} pairs of targets, {args.duration:g} s each, erd:baxter, {count} SRDF pairs")
    print(
        f"  avoidance on : reached {sum(r['reached'] for r in on)}/{len(on)}, "
        f"largest H rise {max(r['H_rise_J'] for r in on):.2e} J, "
        f"smallest self clearance {min(r['self_clearance_mm'] for r in on):.1f} mm (d0/2 = {D0 * 500:g} mm)"
    )
    print(
        f"  avoidance off: reached {sum(r['reached'] for r in off)}/{len(off)}, "
        f"runs with two bodies in contact {sum(r['contact'] for r in off)}/{len(off)}"
    )
    if args.check:
        print(f"  Python against compiled: largest |q| difference {max(r['loops_differ'] for r in on):.2e}")


if __name__ == "__main__":
    main()
