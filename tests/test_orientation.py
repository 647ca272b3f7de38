"""Orientation tasks: the exact gradient of E_rot, both implementations, convergence, bad input."""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import close, random_q, robot, runs_agree

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.orientation import OrientationTask
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.sim.simulation import simulate
from virtualarm_pin.system import VirtualArmSystem
from virtualarm_pin.tools.analysis import rank_analysis

Q0 = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
HAND_DAMPING = [10.0, 10.0, 8.0, 8.0, 2.5, 2.0, 1.0]


def hand_arm(position, quaternion, **keys) -> VirtualArm:
    options = {"stiffness": 8000.0, "damping": HAND_DAMPING, "rotational_stiffness": 800.0, **keys}
    return VirtualArm(name="hand", at="panda_hand", target=list(position), orientation=quaternion, **options)


def pose_of(rob, angles) -> pin.SE3:
    data = rob.model.createData()
    pin.framesForwardKinematics(rob.model, data, rob.to_q(angles))
    return data.oMf[rob.model.getFrameId("panda_hand")].copy()


def rotation_energy(model, data, frame_id, target, k, q) -> float:
    pin.framesForwardKinematics(model, data, q)
    phi = pin.log3(data.oMf[frame_id].rotation @ target.T)
    return 0.5 * float(phi @ (k * phi))


@pytest.mark.parametrize("angle", [0.3, 2.0, 3.0, 3.13])
def test_the_torque_is_minus_the_gradient_of_the_rotation_energy(angle, rng):
    rob = robot("panda")
    model, data = rob.model, rob.model.createData()
    frame_id = model.getFrameId("panda_hand")
    k = np.array([3.0, 2.0, 1.0])
    for _ in range(3):
        q = random_q(rob, rng)
        pin.framesForwardKinematics(model, data, q)
        axis = rng.normal(size=3)
        target = pin.exp3(angle * axis / np.linalg.norm(axis)) @ data.oMf[frame_id].rotation  # |phi| = angle
        task = OrientationTask(frame_id=frame_id, weight=k, axes=(0, 1, 2), target=target)
        force, energy, _ = task.evaluate(Kinematics(model, data, q), 0.0)
        # h = 1e-5: near pi, log3 (and so E) carries rounding noise of ~1e-11, which 1/h amplifies
        h, numeric = 1e-5, np.zeros(model.nv)
        for j in range(model.nv):
            step = h * np.eye(model.nv)[j]
            plus = rotation_energy(model, data, frame_id, target, k, pin.integrate(model, q, step))
            minus = rotation_energy(model, data, frame_id, target, k, pin.integrate(model, q, -step))
            numeric[j] = (plus - minus) / (2 * h)
        assert energy == pytest.approx(rotation_energy(model, data, frame_id, target, k, q), rel=1e-12)
        assert np.abs(force + numeric).max() < 1e-6 * max(1.0, np.abs(numeric).max())


def oriented_system(rng, potential="joint_displacement") -> VirtualArmSystem:
    """Panda: a hand arm with position and orientation, a joint arm with orientation about z only."""
    rob = robot("panda")
    q0 = rob.to_angles(random_q(rob, rng))
    quaternion = pin.Quaternion(pin.exp3(rng.normal(size=3))).coeffs().tolist()
    elbow = {"orientation": "initial", "rotational_stiffness": [3.0], "rotation_axes": "z"}
    arms = [
        VirtualArm(
            name="elbow", at="joint:panda_joint4", target="initial", stiffness=5.0, damping=1.0, **elbow
        ),
        hand_arm(
            rng.uniform(-0.5, 0.5, 3), quaternion, stiffness=100.0, rotational_stiffness=[5.0, 4.0, 3.0]
        ),
    ]
    return VirtualArmSystem.build(rob, arms, q0=q0, potential=potential)


def test_the_compiled_orientation_law_equals_the_subsystems(rng):
    if not native.available():
        pytest.skip("compiled loop not built")
    system = oriented_system(rng)
    loop, reason = native.compile_loop(system)
    assert loop is not None, reason
    reference = system.subsystem_sum()
    for _ in range(5):
        q, v = random_q(system.robot, rng), rng.normal(size=7)
        got, want = loop.evaluate(q, v, 2.0, reference.gravity_total), reference.evaluate(q, v, 2.0)
        for key in native.CHECKED:
            assert close(got[key], want.value(key)), key
        R_err = want.value("R_err")
        assert np.all(np.isfinite(R_err)) and 0 < R_err.min() <= np.pi


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_compiled_and_python_runs_with_orientation_agree(integrator, rng):
    if not native.available():
        pytest.skip("compiled loop not built")
    runs = runs_agree(oriented_system(rng), duration=0.05, dt=2e-4, integrator=integrator)
    assert np.isnan(runs[0].R_target).sum() == 0 and runs[0].R_err[-1, 1] < runs[0].R_err[0, 1]


def test_fifty_reachable_poses_within_a_millimetre_and_a_hundredth_of_a_radian():
    rob = robot("panda")
    lower, upper = rob.limits()
    rng = np.random.default_rng(7)
    misses = []
    for _ in range(50):
        pose = pose_of(rob, rng.uniform(lower, upper))
        system = VirtualArmSystem.build(
            rob, [hand_arm(pose.translation, pin.Quaternion(pose.rotation).coeffs().tolist())], q0=Q0
        )
        result = simulate(system, duration=10.0, dt=1e-3, record_every=100)
        error, angle = result.final_errors()[0], result.R_err[-1, 0]
        # H is watched at every step: at 8000 N/m and dt = 1 ms a few single steps rise by
        # integration error (measured: at most 5.1e-4 H(0), in 2 of the 50 runs)
        if error >= 1e-3 or angle >= 0.01 or result.summary().H_max_rise > 1e-3:
            misses.append((error, angle, result.summary().H_max_rise))
    assert not misses, misses


@pytest.mark.parametrize("plant", ["pinocchio", "mujoco"])
def test_a_pure_quarter_turn_about_the_hands_own_axis_converges(plant):
    if plant == "mujoco":
        pytest.importorskip("mujoco", reason="MuJoCo is not installed: pip install 'virtualarm_pin[mujoco]'")
    from virtualarm_pin.config import SimConfig

    rob = robot("panda")
    start = pose_of(rob, Q0)
    turned = start.rotation @ pin.exp3(np.array([0.0, 0.0, np.pi / 2]))  # about the hand's own z
    system = VirtualArmSystem.build(
        rob, [hand_arm(start.translation, pin.Quaternion(turned).coeffs().tolist())], q0=Q0
    )
    result = simulate(system, config=SimConfig(duration=5.0, plant=plant), record_every=50)
    assert result.R_err[0, 0] == pytest.approx(np.pi / 2, abs=1e-9)
    assert result.R_err[-1, 0] < 1e-3 and result.final_errors()[0] < 1e-3
    assert result.summary().H_max_rise == 0.0
    assert np.allclose(result.R_target[-1, 0], pin.Quaternion(turned).coeffs())


def test_rotation_rows_count_in_the_rank_analysis():
    rob = robot("panda")
    pose = pose_of(rob, Q0)
    quaternion = pin.Quaternion(pose.rotation).coeffs().tolist()
    full = VirtualArmSystem.build(rob, [hand_arm(pose.translation, quaternion)], q0=Q0)
    about_z = VirtualArmSystem.build(rob, [hand_arm(pose.translation, quaternion, rotation_axes="z")], q0=Q0)
    assert (rank_analysis(full).rows, rank_analysis(full).rank) == (6, 6)
    assert rank_analysis(about_z).rows == 4


def test_a_position_only_arm_records_nan_orientation():
    rob = robot("panda")
    arm = VirtualArm(name="hand", at="panda_hand", target="initial", stiffness=10.0, damping=1.0)
    result = simulate(VirtualArmSystem.build(rob, [arm], q0=Q0), duration=0.01)
    assert np.all(np.isnan(result.R_err)) and np.all(np.isnan(result.R_target))


@pytest.mark.parametrize(
    ("keys", "text"),
    [
        ({"at": "link:panda_link4@0.5"}, "orientation: a point on a link has its link's orientation"),
        ({"orientation": [0.0, 0.0, 0.0, 2.0]}, "orientation: is not a unit quaternion (norm 2)"),
        ({"orientation": [0.0, 0.0, 1.0]}, "orientation: must be a quaternion of 4 finite numbers"),
        ({"orientation": "up"}, 'orientation: must be a quaternion [x, y, z, w] or "initial"'),
        ({"rotation_axes": "zx"}, "rotation_axes: 'zx' is not a subset"),
        (
            {"rotational_stiffness": [1.0, -2.0, 3.0]},
            "rotational_stiffness: rotational stiffness must be positive",
        ),
    ],
)
def test_bad_orientation_keys_are_refused_in_one_line(tmp_path, capsys, keys, text):
    arm = {"name": "hand", "at": "panda_hand", "target": "initial", "stiffness": 10.0, "damping": 1.0}
    arm |= {"orientation": "initial"} | keys
    lines = ['[robot]\nurdf = "erd:panda"\ntip = "panda_hand"\n[initial]', f"q = {Q0}", "[[arms]]"]
    lines += [f"{k} = {_toml(v)}" for k, v in arm.items()]
    path = tmp_path / "s.toml"
    path.write_text("\n".join(lines) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err


def _toml(value) -> str:
    import json

    return json.dumps(value)


def test_orientation_needs_a_unit_quaternion_in_the_library_too():
    rob = robot("panda")
    with pytest.raises(ParameterError, match=r"arms\[0\]\.orientation: is not a unit quaternion"):
        VirtualArmSystem.build(rob, [hand_arm([0.4, 0.0, 0.5], [1.0, 1.0, 0.0, 0.0])], q0=Q0)
