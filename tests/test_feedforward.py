"""The feedforward of moving targets: the reference motion, recomputed independently, and tracking."""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import runs_agree

from virtualarm_pin import native
from virtualarm_pin.exceptions import StabilityWarning
from virtualarm_pin.law import feedforward
from virtualarm_pin.law.paths import Circle, Waypoints
from virtualarm_pin.scenario import Scenario

Q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]
CIRCLE = {"center": [0.4, 0.0, 0.5], "radius": 0.1, "normal": [1.0, 0.0, 0.0], "frequency": 0.5, "start": 2.0}


def circling(damping, duration: float = 6.0, backend: str = "auto", orientation=None) -> Scenario:
    arm = {
        "name": "hand",
        "at": "panda_hand",
        "target": {"circle": CIRCLE},
        "stiffness": 1200.0,
        "damping": damping,
    }
    if orientation is not None:
        arm |= {"orientation": orientation, "rotational_stiffness": 60.0}
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
            "initial": {"q": Q0},
            "arms": [arm],
            "sim": {"duration": duration, "backend": backend},
        }
    )


def test_path_accelerations_are_the_derivatives_of_their_rates():
    circle = Circle(center=np.array([0.4, 0.0, 0.5]), radius=0.1, normal=np.array([1.0, 0, 0]), frequency=0.5)
    line = Waypoints(points=np.array([[0.0, 0, 0], [0.3, -0.1, 0.2]]), times=np.array([0.0, 1.5]))
    quarter = pin.exp3(np.array([0.0, 0.0, np.pi / 2]))
    turn = Waypoints(points=np.array([np.eye(3), quarter]), times=np.array([0.0, 2.0]))
    h = 1e-6
    for t in (0.3, 0.7, 1.1):
        for path, rate in ((circle, circle.position), (line, line.position), (turn, turn.rotation)):
            numeric = (rate(t + h)[1] - rate(t - h)[1]) / (2 * h)
            assert np.allclose(path.acceleration(t), numeric, atol=1e-6), path.kind


def test_the_reference_motion_moves_the_point_with_its_target_and_spares_the_null_space():
    """Independent recomputation at one state: J theta_dot* = r, B theta_dot* in range(J^T),
    J theta_ddot* + Jdot theta_dot* = the target's acceleration, B theta_ddot* in range(J^T)
    (the acceleration in the velocity's own range: one reference motion)."""
    system = circling({"ratio": 1.0}).build()
    model, data = system.model, system.model.createData()
    arm = system.resolved[0]
    q = np.array(Q0) + 0.1
    t = 2.4
    from virtualarm_pin.law.terms import Kinematics

    kinematics = Kinematics(model, data, q, t)
    task = arm.task_for("position")
    J, r = task.jacobian(model, data, t), task.rate(model, data, t)
    B = arm.damping_at(kinematics)
    velocity, push = feedforward.weighted_inverse(J, B, r)
    assert np.allclose(J @ velocity, r, rtol=1e-4, atol=1e-6)
    assert np.allclose(B @ velocity, push) and np.allclose(
        push, J.T @ np.linalg.lstsq(J.T, push, rcond=None)[0]
    )
    motion = model.createData()
    pin.forwardKinematics(model, motion, q, velocity, np.zeros(model.nv))
    rows = task.acceleration(model, data, t, motion)
    acceleration, _ = feedforward.weighted_inverse(J, B, rows)
    pin.forwardKinematics(model, motion, q, velocity, acceleration)  # the point's acceleration, all of it
    achieved = pin.getFrameClassicalAcceleration(model, motion, arm.frame_id, pin.LOCAL_WORLD_ALIGNED).linear
    assert np.allclose(achieved, task.path.acceleration(t), rtol=1e-4, atol=1e-5)
    projected = B @ acceleration
    assert np.allclose(projected, J.T @ np.linalg.lstsq(J.T, projected, rcond=None)[0], atol=1e-9)


def test_the_reference_velocity_keeps_within_the_velocity_limits_and_is_bounded_when_singular():
    velocity = np.array([1.0, -6.0, 2.0])
    c = feedforward.velocity_scale(velocity, np.array([2.0, 3.0, np.inf]))
    assert c == pytest.approx(0.5) and np.all(np.abs(c * velocity) <= [2.0, 3.0, np.inf])
    # a rank-1 Jacobian: the damped inverse stays bounded however fast the target asks to move
    J = np.array([[1.0, 0.0], [1.0, 1e-9]])
    out, _ = feedforward.weighted_inverse(J, np.eye(2), np.array([0.0, 1.0]))
    assert np.all(np.isfinite(out)) and np.linalg.norm(out) < 10.0


def test_the_reference_velocity_moves_to_the_joints_with_room():
    """One row, three joints: the plain solve asks joint 0 for 2x its limit; weighted away from
    it, the row's rate is still met exactly and joint 0 is asked for less (the others more)."""
    J, rate = np.array([[1.0, 1.0, 1.0]]), np.array([3.0])
    limit = np.array([0.5, 10.0, 10.0])
    plain, _ = feedforward.weighted_solve(J, np.eye(3), rate, np.ones(1))
    assert abs(plain[0]) == pytest.approx(1.0)  # 2x its limit
    spread, _, weights = feedforward.spread_solve(J, np.eye(3), rate, np.ones(1), limit)
    assert weights is not None and weights[0] > 1.0 and np.all(weights[1:] == 1.0)
    assert J @ spread == pytest.approx(rate, rel=1e-6)  # the rate still met (the damping is tiny here)
    assert abs(spread[0]) < 0.55 and np.all(np.abs(spread[1:]) > np.abs(plain[1:]))
    within, _, none = feedforward.spread_solve(J, np.eye(3), rate, np.ones(1), np.full(3, 10.0))
    assert none is None and np.allclose(within, plain)  # no joint over: the plain solve itself


def fast_circle(backend: str, far: bool = False, feedforward: bool = True) -> Scenario:
    """The 10 cm circle at 1 Hz (or the 25 cm one partly out of reach) with the bandwidth's gains:
    the plain reference asks some of the Panda's joints for more than their velocity limits."""
    scenario = circling({"ratio": 1.0}, duration=4.0, backend=backend)
    arm = scenario.data["arms"][0]
    arm.pop("stiffness")
    arm["bandwidth"], arm["feedforward"] = 20.0, feedforward
    path = {"center": [0.7, 0.0, 0.4], "radius": 0.25, "normal": [0.0, 0.0, 1.0]} if far else {}
    arm["target"] = {"circle": CIRCLE | {"frequency": 1.0 if not far else 0.5, "start": 1.0} | path}
    return Scenario.from_dict(scenario.data)


def test_a_fast_circle_is_tracked_with_the_reference_spread_over_the_joints():
    """Scaled down as a whole, the reference made the 1 Hz circle track at 4.3 mm RMS (OSC 1.75 in
    scripts/compare.py); spread away from the limits first, within 1 mm. Both loops alike."""
    runs = {b: fast_circle(b).run() for b in ("python", "native") if b == "python" or native.available()}
    if "native" in runs:
        assert np.allclose(runs["python"].q, runs["native"].q, atol=1e-7)
    result = runs["python"]
    after = result.t >= 2.0
    error = np.linalg.norm(result.X[after, 0] - result.X_target[after, 0], axis=1)
    assert np.sqrt(np.mean(error**2)) < 1e-3


def test_out_of_reach_the_spread_reference_stays_bounded():
    """The 25 cm circle whose far side is out of reach: peak |tau| with the feedforward within
    1.5x of the run without (issue 35's floor)."""
    peaks = []
    for fed in (True, False):
        result = fast_circle("auto", far=True, feedforward=fed).run()
        peaks.append(float(np.abs(result.tau[result.t >= 1.0]).max()))
    assert peaks[0] <= 1.5 * peaks[1], peaks


@pytest.mark.parametrize("backend", ["native", "python"])
def test_the_circle_is_tracked_within_a_millimetre_with_a_damping_ratio(backend):
    """Issue 24's figure (0.53 mm on this machine; OSC 0.66 in scripts/compare.py)."""
    if backend == "native" and not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    duration = 6.0 if backend == "native" else 3.5
    result = circling({"ratio": 1.0}, duration=duration, backend=backend).run()
    after = result.t >= 3.0
    error = np.linalg.norm(result.X[after, 0] - result.X_target[after, 0], axis=1)
    assert np.sqrt(np.mean(error**2)) < 0.8e-3


def test_the_compiled_feedforward_equals_the_python_one_with_orientation_paths():
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    turn = {"waypoints": [[1.0, 0.0, 0.0, 0.0], [0.9238795, 0.3826834, 0.0, 0.0]], "times": [0.0, 0.3]}
    for damping in ({"ratio": 1.0}, 8.0):
        system = circling(damping, orientation=turn).build()
        runs_agree(system, duration=0.3, dt=1e-3)


#: Arms whose damping ratio leaves B singular, with a moving target (issue 34's crash): a point
#: on the base's axis (no spring mode at all), and a relation's arm with a moving orientation of its
#: own (the relation's free modes undamped).
SINGULAR = {
    "a point that cannot move": [
        {
            "name": "j2",
            "at": "joint:panda_joint2",
            "stiffness": 100.0,
            "damping": {"ratio": 1.0},
            "target": {
                "circle": {"center": [0.4, 0.0, 0.5], "radius": 0.05, "normal": [0, 0, 1], "frequency": 0.5}
            },
        },
        {"name": "hand", "at": "panda_hand", "target": [0.4, 0.2, 0.5], "stiffness": 100.0, "damping": 2.0},
    ],
    "a relation with a moving orientation": [  # on the dual Panda (examples/dual_panda.toml)
        {
            "name": "right",
            "at": "right_panda_hand_tcp",
            "target": "initial",
            "stiffness": 1200.0,
            "damping": {"ratio": 1.0},
        },
        {
            "name": "left",
            "at": "left_panda_hand_tcp",
            "target": {"relative_to": "right"},
            "stiffness": 1200.0,
            "damping": {"ratio": 1.0},
            "rotational_stiffness": 20.0,
            "orientation": {"waypoints": [[1, 0, 0, 0], [0.9238795, 0.3826834, 0, 0]], "times": [0.0, 0.4]},
        },
    ],
}


@pytest.mark.parametrize("case", sorted(SINGULAR))
def test_a_singular_damping_with_a_moving_target_runs_on_both_loops(case):
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    import copy
    import warnings

    from virtualarm_pin.exceptions import StabilityWarning
    from virtualarm_pin.law.terms import Kinematics

    data = {
        "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
        "initial": {"q": [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]},
        "arms": copy.deepcopy(SINGULAR[case]),
    }
    if case.startswith("a relation"):
        dual = Scenario.load("examples/dual_panda.toml").data
        data |= {"robot": dual["robot"], "initial": dual["initial"]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        system = Scenario.from_dict(data).build()
        kinematics = Kinematics(system.model, system.model.createData(), system.q0)
        ratio_arm = next(a for a in system.resolved if a.damping.constant() is None)
        B = ratio_arm.damping_at(kinematics)
        assert np.linalg.matrix_rank(B) < system.model.nv  # singular, as the case says
        python, _ = runs_agree(system, 1e-8, duration=0.5, dt=5e-4)
    assert python.meta["status"] == "ok" and np.all(np.isfinite(python.tau))


def pose_path(damping, backend: str) -> Scenario:
    """The hand 20 cm along y in 1 s (min-jerk, after 0.2 s), its orientation held (issue 34)."""
    start = circling(damping).build()
    data = start.model.createData()
    pin.framesForwardKinematics(start.model, data, start.q0)
    begin = data.oMf[start.resolved[0].frame_id].translation
    end = begin + np.array([0.0, 0.2, 0.0])
    path = {"waypoints": [begin.tolist(), begin.tolist(), end.tolist()], "times": [0.0, 0.2, 1.2]}
    scenario = circling(damping, duration=1.5, backend=backend, orientation="initial")
    scenario.data["arms"][0]["target"] = path | {"interpolation": "min_jerk"}
    return Scenario.from_dict(scenario.data)


@pytest.mark.parametrize(
    "damping", [{"ratio": 1.0}, [10.0, 10.0, 8.0, 8.0, 2.5, 2.0, 1.0]], ids=["ratio", "diagonal"]
)
@pytest.mark.parametrize("backend", ["python", "native"])
def test_a_pose_path_is_tracked_within_a_fifth_of_a_millimetre(damping, backend):
    """Mu's onset on the stiffness-weighted rows (an orientation held along the path does not
    switch the singular damping on) and one reference motion (its acceleration from the
    velocity's inverse): before, 9.3 mm RMS with the ratio and 5.5 mm with diagonal damping."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        result = pose_path(damping, backend).run()
    rms, worst = result.summary().tracking["hand"]
    assert result.meta["backend"] == backend
    assert rms <= 2e-4 and worst <= 4e-4, (rms, worst)
