"""approach = { plan = "joints" }: an approach planned through the joints (law/plan.py)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import runs_agree

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.scenario import Scenario

Q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]
#: scripts/compare.py's pose target 2 (as a posture, rounded): from Q0 the wrist must turn the long
#: way round, and with the limits on a local law comes to rest short of it (docs/comparison.md).
GOAL = [0.8, -0.69, 1.26, -1.5, -0.7, 1.69, -1.64]


def goal_pose() -> tuple[list[float], list[float]]:
    """The hand's position [m] and orientation (x, y, z, w) at GOAL."""
    scenario = pose_scenario({"speed": 0.5})
    robot = scenario.build().robot
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, np.array(GOAL))
    placement = data.oMf[model.getFrameId("panda_hand")]
    return placement.translation.tolist(), pin.Quaternion(placement.rotation).coeffs().tolist()


def pose_scenario(approach, target=(0.4, 0.0, 0.5), orientation=(1.0, 0.0, 0.0, 0.0), duration=10.0):
    arm = {
        "name": "hand",
        "at": "panda_hand",
        "target": list(target),
        "orientation": list(orientation),
        "stiffness": 1200.0,
        "rotational_stiffness": 60.0,
        "damping": {"ratio": 1.0},
        "approach": {**approach, "angular_speed": 1.0} if approach else {"plan": "joints"},
    }
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
            "initial": {"q": Q0},
            "arms": [arm],
            "limits": {"joints": True, "velocity": True},
            "sim": {"duration": duration, "record_every": 10},
        }
    )


def errors(result) -> tuple[float, float]:
    """The hand's final position error [m] and angle [rad]."""
    return float(np.linalg.norm(result.X[-1, 0] - result.X_target[-1, 0])), float(
        result.arrays["R_err"][-1, 0]
    )


def test_the_planned_approach_reaches_the_pose_the_straight_one_cannot_within_the_limits():
    target, orientation = goal_pose()
    straight = pose_scenario({"speed": 0.5}, target, orientation).run()
    planned_scenario = pose_scenario({"speed": 0.5, "plan": "joints"}, target, orientation)
    planned = planned_scenario.run()
    assert errors(straight)[0] > 0.01, "the straight approach reached it: the case no longer tests the plan"
    position, angle = errors(planned)
    assert position < 1e-3 and angle < 0.01, (position, angle)
    system = planned_scenario.build()
    lower, upper = system.robot.limits()
    assert np.all(planned.q >= lower) and np.all(planned.q <= upper)  # never past a limit
    plan = system.resolved[0].task_for("position").path  # the plan's waypoints
    assert plan is not None and plan.points.shape == (101, 3)
    assert plan.times[-1] < 9.0 and planned.meta["certified"]  # with the default tank: the whole run
    assert planned.meta["tank_lowest_J"] >= 0 and planned.meta["tank_clock_lag_s"] < 0.1 * plan.times[-1]


def test_the_plan_runs_the_same_on_both_loops():
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    target, orientation = goal_pose()
    system = pose_scenario({"speed": 0.5, "plan": "joints"}, target, orientation).build()
    _, compiled = runs_agree(system, duration=0.5, dt=1e-3)
    assert compiled.meta["backend"] == "native"


@pytest.mark.parametrize(
    ("approach", "target", "message"),
    [
        (
            {"speed": 0.5, "plan": "cartesian"},
            (0.4, 0.0, 0.5),
            "arms[0].approach.plan: must be one of 'joints'",
        ),
        (
            {"speed": 0.5, "plan": "joints"},
            (2.0, 0.0, 0.5),
            "arms[0].approach: no posture within the joint limits",
        ),
    ],
)
def test_a_bad_plan_is_refused_in_one_line(tmp_path, capsys, approach, target, message):
    with pytest.raises(ParameterError, match=message.split(": ", 1)[1].replace("(", r"\(")):
        pose_scenario(approach, target).build()
    scenario = pose_scenario(approach, target)
    path = tmp_path / "s.toml"
    path.write_text(scenario_toml(scenario.data))
    assert main(["simulate", str(path), "--out", str(tmp_path / "r.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def scenario_toml(data: dict) -> str:
    """The scenario as TOML (tables of scalars, lists and inline tables: what these tests use)."""

    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = []
    for section, body in data.items():
        tables = body if isinstance(body, list) else [body]
        for table in tables:
            lines.append(f"[[{section}]]" if isinstance(body, list) else f"[{section}]")
            lines += [f"{k} = {value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def test_the_planned_approach_reaches_the_pose_on_mujoco_too():
    pytest.importorskip("mujoco", reason="MuJoCo is not installed: pip install 'virtualarm_pin[mujoco]'")
    target, orientation = goal_pose()
    scenario = pose_scenario({"speed": 0.5, "plan": "joints"}, target, orientation)
    scenario.data["sim"]["plant"] = "mujoco"
    result = scenario.run()
    assert result.meta["plant"] == "mujoco"
    position, angle = errors(result)
    assert position < 1e-3 and angle < 0.01, (position, angle)
    lower, upper = scenario.build().robot.limits()
    assert np.all(result.q >= lower) and np.all(result.q <= upper)


def test_the_plan_is_timed_at_the_joints_caps_and_no_faster():
    """``plan = "joints"`` alone: the waypoints' joint speeds and accelerations, by finite
    differences of the straight path's times, stay within SHARE of the velocity limits and of
    effort / M_jj, and one of the two caps is met (the profile is time-optimal within them)."""
    from virtualarm_pin.law.plan import SHARE, goal_posture, joint_caps, joint_plan

    target, orientation = goal_pose()
    system = pose_scenario({}, target, orientation).build()
    model, q0 = system.model, system.q0
    bounds = system.robot.limits()
    frame = system.resolved[0].frame_id
    goal = goal_posture(model, frame, q0, bounds, np.array(target), None, [0, 1, 2], "here")
    plan = joint_plan(model, frame, q0, goal, None, None)
    s = np.linspace(0.0, 1.0, len(plan.times))
    rate = np.diff(s) / np.diff(plan.times)  # s_dot on each segment
    speeds = np.abs(goal - q0)[None, :] * rate[:, None]
    assert np.all(speeds <= SHARE * model.velocityLimit * (1 + 1e-9))
    cap_rate, cap_acceleration = joint_caps(model, q0, goal)
    middle = 0.5 * (plan.times[1:] + plan.times[:-1])
    acceleration = np.abs(np.diff(rate) / np.diff(middle))
    assert acceleration.max() <= cap_acceleration * 1.05  # (finite differences of a trapezoid)
    assert rate.max() >= 0.98 * min(cap_rate, np.sqrt(cap_acceleration))  # it reaches a cap
    with_speed = joint_plan(model, frame, q0, goal, 0.05, None)  # a slow point caps it further
    assert with_speed.times[-1] > plan.times[-1]
    steps = np.linalg.norm(np.diff(with_speed.positions, axis=0), axis=1) / np.diff(with_speed.times)
    assert steps.max() <= 0.05 * (1 + 1e-9)
