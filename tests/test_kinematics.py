"""Virtual end-effector frames and potentials against finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import fd_point_jacobian, random_q, robot

from virtualarm_pin.exceptions import NameNotFound, PlacementError
from virtualarm_pin.law.potentials import JointDisplacement, Manipulability
from virtualarm_pin.model.placement import add_arm_frame, point_on_chain
from virtualarm_pin.model.robot import load_robot

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: per robot: attachments of every kind ("joint:", "link:...@f", an existing frame)
ATTACHMENTS = {
    "planar3": ["joint:joint2", "link:link2@0.5", "link:link3@1.0", "tip"],
    "planar5": ["joint:joint5", "link:link1@0.25", "link:link5@0.5", "tip"],
    "kinova": [
        "joint:j2s6s200_joint_4",
        "link:j2s6s200_link_3@0.5",
        "link:j2s6s200_link_6@0.7",
        "j2s6s200_end_effector",
    ],
    "panda": ["joint:panda_joint4", "link:panda_link3@0.5", "link:panda_link7@1.0", "panda_hand"],
    "ur5": ["joint:elbow_joint", "link:forearm_link@0.5", "ee_link"],
}


@pytest.mark.parametrize("name", sorted(ATTACHMENTS))
def test_frame_jacobians_match_finite_differences(name, rng):
    rob = robot(name)
    model = pin.Model(rob.model)
    ids = [add_arm_frame(model, f"a{i}", at, tip=rob.tip) for i, at in enumerate(ATTACHMENTS[name])]
    data = model.createData()
    for _ in range(3):
        q = random_q(rob, rng)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for frame_id in ids:
            jacobian = pin.getFrameJacobian(model, data, frame_id, LWA)[:3]
            assert np.max(np.abs(jacobian - fd_point_jacobian(model, frame_id, q))) < 1e-6


def test_link_fraction_is_along_the_segment_to_the_next_joint():
    rob = robot("planar3")
    model = pin.Model(rob.model)
    mid = add_arm_frame(model, "mid", "link:link2@0.25", tip=rob.tip)
    end = add_arm_frame(model, "end", "link:link3@1.0", tip=rob.tip)
    data = model.createData()
    pin.framesForwardKinematics(model, data, rob.to_q([0.0, np.pi / 2, 0.0]))
    # link 2 starts at (0.8, 0) and points along +y: a quarter of its 1.5 m
    assert data.oMf[mid].translation == pytest.approx([0.8, 0.375, 0.0], abs=1e-12)
    assert data.oMf[end].translation == pytest.approx(data.oMf[model.getFrameId("tip")].translation)


@pytest.mark.parametrize(
    ("at", "error", "text"),
    [
        ("joint:nope", NameNotFound, "joint 'nope' does not exist; valid joints: joint1, joint2, joint3"),
        ("link:nope@0.5", NameNotFound, "link 'nope' does not exist; valid links: base, link1"),
        ("link:link2@1.5", PlacementError, "link fraction 1.5 is outside [0, 1]"),
        ("link:link2@half", PlacementError, "link fraction 'half' is not a number"),
        ("link:link2", PlacementError, "must be link:<link name>@<fraction>"),
        ("link:base@0.5", PlacementError, "not moved by any chain joint"),
        ("nope", NameNotFound, "frame 'nope' does not exist; valid frames:"),
    ],
)
def test_bad_attachments(at, error, text):
    rob = robot("planar3")
    with pytest.raises(error) as info:
        point_on_chain(rob.model, at, tip=rob.tip, where="arms[0].at")
    assert text in str(info.value) and str(info.value).startswith("arms[0].at")


def fd_gradient(potential, model, q, h=1e-6):
    data = model.createData()

    def value(qq):
        pin.computeJointJacobians(model, data, qq)
        pin.updateFramePlacements(model, data)
        return potential.evaluate(model, data, qq)[0]

    grad = np.zeros(model.nv)
    for k in range(model.nv):
        step = np.zeros(model.nv)
        step[k] = h
        grad[k] = (value(pin.integrate(model, q, step)) - value(pin.integrate(model, q, -step))) / (2 * h)
    return grad


def analytic(potential, model, q):
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    return potential.evaluate(model, data, q)


@pytest.mark.parametrize("name", ["planar3", "planar5", "kinova", "panda", "ur5"])
def test_potential_gradients_match_finite_differences(name, rng):
    rob = robot(name)
    model = rob.model
    tip = model.getFrameId(rob.tip)
    axes_options = [(0, 1)] if name.startswith("planar") else [(0, 1, 2), (0, 2)]
    for axes in axes_options:
        for _ in range(3):
            q, q_start = random_q(rob, rng), random_q(rob, rng)
            for potential in (JointDisplacement(q_start=q_start), Manipulability(points=((tip, axes),))):
                _, gradient = analytic(potential, model, q)
                numeric = fd_gradient(potential, model, q)
                assert np.max(np.abs(gradient - numeric)) < 1e-6 * max(1.0, np.max(np.abs(numeric)))


def test_joint_displacement_takes_the_short_way_on_continuous_joints():
    rob = robot("kinova")
    start = np.zeros(6)
    start[0] = np.pi - 0.1
    now = start.copy()
    now[0] = -np.pi + 0.1  # 0.2 rad away across the wrap, not 2 pi - 0.2
    value, gradient = analytic(JointDisplacement(q_start=rob.to_q(start)), rob.model, rob.to_q(now))
    assert value == pytest.approx(1.0 + 0.5 * 0.2**2)
    assert gradient[0] == pytest.approx(0.2)


def test_manipulability_of_a_two_link_arm_is_l1_l2_sin_q2():
    # the textbook value for a two-link planar arm: w = l1 l2 |sin q2|; with joint 3 locked
    # straight, planar3 is a two-link arm of 0.8 and 1.5 + 0.5 m
    rob = load_robot("planar3", lock={"joint3": 0.0})
    potential = Manipulability(epsilon=0.0, points=((rob.model.getFrameId("tip"), (0, 1)),))
    q2 = 0.7
    value, _ = analytic(potential, rob.model, rob.to_q([0.3, q2]))
    assert value == pytest.approx(0.8 * 2.0 * np.sin(q2), rel=1e-12)


@pytest.mark.parametrize("q2", [0.7, 1e-4, 1e-8, 1e-10, -1e-9])
def test_manipulability_near_the_singular_posture_keeps_its_digits(q2):
    # two-link arm (planar3 with joint 3 locked straight): w = l1 l2 |sin q2|,
    # dw/dq = (0, l1 l2 cos q2 sign(q2)); the Gram determinant loses every digit at q2 ~ 1e-8
    rob = load_robot("planar3", lock={"joint3": 0.0})
    potential = Manipulability(epsilon=0.0, points=((rob.model.getFrameId("tip"), (0, 1)),))
    q = rob.to_q([0.3, q2])
    value, gradient = analytic(potential, rob.model, q)
    assert value == pytest.approx(1.6 * abs(np.sin(q2)), rel=1e-6)
    assert gradient == pytest.approx([0.0, 1.6 * np.cos(q2) * np.sign(q2)], rel=1e-6, abs=1e-9)


def test_manipulability_of_one_axis_and_of_more_axes_than_joints():
    rob = load_robot("planar3", lock={"joint3": 0.0})
    model, tip = rob.model, rob.model.getFrameId("tip")
    q = rob.to_q([0.3, 0.5])
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    row = pin.getFrameJacobian(model, data, tip, LWA)[0]
    value, gradient = analytic(Manipulability(epsilon=0.0, points=((tip, (0,)),)), model, q)
    assert value == pytest.approx(np.linalg.norm(row), rel=1e-12)  # one row: its length
    assert gradient == pytest.approx(
        fd_gradient(Manipulability(epsilon=0.0, points=((tip, (0,)),)), model, q), abs=1e-6
    )
    three = Manipulability(epsilon=0.0, points=((tip, (0, 1, 2)),))  # 3 rows, 2 joints: rank 2
    assert analytic(three, model, q)[0] == pytest.approx(0.0, abs=1e-12)
