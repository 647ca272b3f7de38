"""One bandwidth for any arm (issue 35): ``bandwidth = omega`` gives each task omega^2 lambda_max(Lambda).

Lambda is re-computed here from Pinocchio's own Jacobian and mass matrix; a single-axis arm's
spring mode is at omega exactly; the same relative step settles to 1 mm in about the same time
on four robots; bad keys get one line; ``info`` says what was chosen. And the stiffness
warning at build: a gain the step check rejects is named with the largest that dt allows.
"""

from __future__ import annotations

import copy
import re
import subprocess
import sys
import warnings

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin.exceptions import ParameterError, ScenarioError, StabilityWarning
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.stability import check_step

ROBOTS = {  # a start posture of each, away from its singular postures
    "panda": ({"urdf": "erd:panda", "tip": "panda_hand"}, [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
    "ur5": ({"urdf": "erd:ur5", "tip": "tool0"}, [0.0, -1.2, 1.6, -1.8, -1.6, 0.0]),
    "xarm7": ({"urdf": "erd:xarm7", "tip": "link7"}, [0.0, 0.3, 0.0, 0.9, 0.0, 0.6, 0.0]),
    "z1": ({"urdf": "erd:z1", "tip": "link06"}, [0.0, 1.2, -1.2, 0.0, 0.0, 0.0]),
}


def scenario(name: str, target, *, duration: float = 1.0, **arm) -> Scenario:
    robot, q0 = ROBOTS[name]
    hand = {"name": "hand", "at": robot["tip"], "target": target, "bandwidth": 20.0} | arm
    hand = {key: value for key, value in hand.items() if value is not None}  # None: left out
    return Scenario.from_dict(
        {"robot": robot, "initial": {"q": q0}, "arms": [hand], "sim": {"duration": duration, "dt": 1e-3}}
    )


def inertia(name: str, rows: list[int]) -> np.ndarray:
    """Lambda of the tip's rows, from Pinocchio directly (not the library's code)."""
    robot, _q0 = ROBOTS[name]
    system = scenario(name, "initial").build()
    model, data, q = system.model, system.model.createData(), system.q0
    frame = model.getFrameId(robot["tip"])
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)[rows]
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return np.linalg.inv(J @ np.linalg.solve(M, J.T))


@pytest.mark.parametrize("name", ["xarm7", "ur5"])
def test_each_task_gets_omega_squared_times_its_largest_operational_inertia(name):
    largest = [float(np.linalg.eigvalsh(inertia(name, rows))[-1]) for rows in ([0, 1, 2], [3, 4, 5])]
    position = scenario(name, "initial").build().arms[0]
    assert position.stiffness == pytest.approx(400.0 * largest[0], rel=1e-9)
    pose = scenario(name, "initial", orientation="initial").build()
    arm = pose.arms[0]
    assert arm.stiffness == pytest.approx(400.0 * largest[0], rel=1e-9)
    assert arm.rotational_stiffness == pytest.approx(400.0 * largest[1], rel=1e-9)
    assert arm.damping == {"ratio": 1.0}  # a ratio of 1 unless the arm gives one
    for task, rows in zip(pose.resolved[0].tasks, ([0, 1, 2], [3, 4, 5])):  # each task alone: omega and up
        weight = np.diag(task.weight)
        modes = np.sqrt(
            np.linalg.eigvalsh(np.sqrt(weight) @ np.linalg.inv(inertia(name, rows)) @ np.sqrt(weight))
        )
        assert modes[0] == pytest.approx(20.0, rel=1e-9)


def test_a_single_axis_arm_has_its_mode_at_the_bandwidth():
    """Lambda of one row is a number: the spring's one mode is omega, the modes info prints."""
    from virtualarm_pin.tools.analysis import describe

    info = describe(scenario("panda", "initial", axes="z", bandwidth=13.0).build())
    (arm,) = info["arms"]
    assert arm["bandwidth"] == 13.0 and arm["modes_rad_s"] == pytest.approx([13.0], rel=1e-6)


def settle_time(result, target) -> float:
    """The time from which the hand stays within 1 mm of ``target`` [s]."""
    error = np.linalg.norm(result.arrays["X"][:, 0] - np.asarray(target), axis=-1)
    above = np.flatnonzero(error >= 1e-3)
    assert above.size and above[-1] + 1 < len(error), "never within 1 mm"
    return float(result.arrays["t"][above[-1] + 1])


def test_the_same_bandwidth_settles_alike_on_four_robots():
    """10 cm steps along +-x, +-z from each start: the median times to 1 mm within +-25 % of theirs."""
    medians = {}
    for name in ROBOTS:
        start = np.array(scenario(name, "initial").build().resolved[0].task_for("position").target)
        times = []
        for step in ([0.1, 0, 0], [-0.1, 0, 0], [0, 0, 0.1], [0, 0, -0.1]):
            target = (start + step).tolist()
            result = scenario(name, target, duration=1.5).run()
            assert result.meta["certified"] is True
            times.append(settle_time(result, target))
        medians[name] = float(np.median(times))
    mean = np.mean(list(medians.values()))
    assert all(abs(t / mean - 1) <= 0.25 for t in medians.values()), medians


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        ({"stiffness": 100.0}, ScenarioError, "arms[0].bandwidth: give a bandwidth or a stiffness, not both"),
        ({"bandwidth": -3.0}, ParameterError, "arms[0].bandwidth: must be a number in (0, 100000] [rad/s]"),
        (
            {"bandwidth": None},
            ScenarioError,
            "arms[0]: missing required key 'stiffness' (or give a bandwidth",
        ),
        (
            {"target": {"plane": {"point": [0.4, 0, 0.4], "normal": [0, 0, 1]}}},
            ParameterError,
            "arms[0].bandwidth: only for a point target",
        ),
    ],
)
def test_bad_bandwidth_keys_say_what_and_where(change, error, message):
    data = copy.deepcopy(scenario("panda", "initial").data)
    for key, value in change.items():
        if value is None:
            data["arms"][0].pop(key)
        else:
            data["arms"][0][key] = value
    with pytest.raises(error) as raised:
        Scenario.from_dict(data).build()
    assert message in str(raised.value)


def test_info_prints_what_the_bandwidth_chose(tmp_path):
    path = tmp_path / "bandwidth.toml"
    path.write_text(scenario("xarm7", [0.3, 0.2, 0.3], orientation="initial").to_toml())
    out = subprocess.run(
        [sys.executable, "-m", "virtualarm_pin.cli", "info", str(path)], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    line = next(x for x in out.stdout.splitlines() if "bandwidth" in x)
    assert re.match(
        r"\s+bandwidth 20 rad/s: stiffness point \(.*\); orientation \(.*\) \(N/m, N m/rad\); "
        r"its modes at the start \(.*\) rad/s",
        line,
    ), line
    path.write_text(scenario("xarm7", [0.3, 0.2, 0.3], bandwidth=0.0).to_toml())
    bad = subprocess.run(
        [sys.executable, "-m", "virtualarm_pin.cli", "info", str(path)], capture_output=True, text=True
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "arms[0].bandwidth: must be a number in (0, 100000] [rad/s], got 0.0" in bad.stderr


STIFF = [  # an arm too stiff for 1 ms at its start: a diagonal damping, a ratio (its B grows with sqrt(s))
    ("panda", {"target": [0.35, 0.2, 0.45], "stiffness": 1e6, "damping": 5.0}),
    (
        "xarm7",
        {
            "target": [0.3, 0.2, 0.3],
            "orientation": "initial",
            "stiffness": 1200.0,
            "rotational_stiffness": 60.0,
            "damping": {"ratio": 1.0},
        },
    ),
]


@pytest.mark.parametrize(("name", "arm"), STIFF)
def test_a_stiffness_dt_rejects_is_named_at_build_with_the_largest_it_allows(name, arm):
    arm = dict(arm)
    data = copy.deepcopy(scenario(name, arm.pop("target"), bandwidth=None, **arm).data)
    with pytest.warns(StabilityWarning) as caught:
        system = Scenario.from_dict(data).build()
    assert not check_step(system, 1e-3).ok
    (said,) = [str(w.message) for w in caught if "its stiffness is more than dt" in str(w.message)]
    assert said.startswith("arm 'hand': its stiffness is more than dt = 0.001 s allows at the start posture")
    scale = float(re.search(r"at most ([0-9.e+-]+) x it", said).group(1))
    assert 0 < scale < 1
    for key in ("stiffness", "rotational_stiffness"):
        if key in data["arms"][0]:
            data["arms"][0][key] *= scale
    with warnings.catch_warnings():
        warnings.simplefilter("error", StabilityWarning)  # the scaled gains build without a word
        scaled = Scenario.from_dict(data).build()
    assert check_step(scaled, 1e-3).ok
    for key in ("stiffness", "rotational_stiffness"):  # and a little more is rejected again
        if key in data["arms"][0]:
            data["arms"][0][key] *= 1.02
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        assert not check_step(Scenario.from_dict(data).build(), 1e-3).ok


def test_a_direction_the_joints_cannot_move_sets_no_gain():
    """erd:double_pendulum swings in a plane: its point cannot leave it; the gain is that of the plane."""
    from virtualarm_pin import load_robot
    from virtualarm_pin.law.bandwidth import largest_inertia

    robot = load_robot("erd:double_pendulum", tip="link2")
    model, q = robot.model, robot.to_q(np.array([0.4, 0.7]))
    frame = model.getFrameId("link2")
    data = model.createData()
    J = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    values = np.linalg.eigvalsh(J @ np.linalg.solve(M, J.T))
    moving = values[values > 1e-6 * values[-1]]
    assert 0 < len(moving) < 3  # an axis it cannot move along
    assert largest_inertia(model, q, frame, [0, 1, 2]) == pytest.approx(1.0 / moving[0])
    arm = {"name": "hand", "at": "link2", "target": [0.0, 0.0, 0.0], "bandwidth": 20.0}
    with warnings.catch_warnings():
        warnings.simplefilter("error", StabilityWarning)  # nothing stiffer than dt allows
        Scenario.from_dict(
            {
                "robot": {"urdf": "erd:double_pendulum", "tip": "link2"},
                "initial": {"q": [0.4, 0.7]},
                "arms": [arm],
            },
            source="<pendulum>",
        ).build()


@pytest.mark.parametrize("name", ["panda", "z1"])
def test_a_bandwidth_dt_cannot_hold_is_fitted_to_it_at_build(name):
    """The gains of a bandwidth are the library's: too fast for dt, they are slowed until it holds them.

    (dm_control's Jaco, stretched up at the middle of its ranges, made modes of 2,700 rad/s from 20 rad/s
    and diverged at step 20.)
    """
    fast = scenario(name, "initial", bandwidth=600.0)
    with pytest.warns(StabilityWarning) as caught:
        system = fast.build()
    (said,) = [str(w.message) for w in caught if "bandwidth = 600 rad/s" in str(w.message)]
    slower = float(re.search(r"it runs at ([0-9.e+-]+) rad/s", said).group(1))
    assert 0 < slower < 600.0
    assert check_step(system, 1e-3).ok
    assert system.arms[0].bandwidth == pytest.approx(slower, rel=1e-2)
    assert not any("its stiffness is more than dt" in str(w.message) for w in caught)  # fitted, not named
    too_fast = scenario(name, "initial", bandwidth=slower * 1.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        assert too_fast.build().arms[0].bandwidth < slower * 1.05  # a little more is fitted again
