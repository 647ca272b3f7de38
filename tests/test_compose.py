"""Composed robots ([[robot.compose]]) and the damping of arms on a tree (issue 25).

Two erd:panda arms on one base are two independent Pandas (mass matrix, forward kinematics);
a ratio arm's damping stays on its own branch; a relative task's damping leaves the motion it
follows undamped; the dual Panda holds the distance between its hands within 2 mm while one hand
follows a 20 cm path, on both loops; bad compositions are one line.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.damping import self_motion
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.model.compose import Part, compose_urdf
from virtualarm_pin.model.robot import load_robot
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.simulation import simulate

EXAMPLE = "examples/dual_panda.toml"
TIPS = ["left_panda_hand_tcp", "right_panda_hand_tcp"]
ARM_Q = np.array([0.3, -0.3, 0.2, -2.0, 0.1, 1.8, 0.8])


@pytest.fixture(scope="module")
def dual():
    text = compose_urdf(
        [Part("erd:panda", "left_", (0.0, 0.3, 0.0)), Part("erd:panda", "right_", (0.0, -0.3, 0.0))]
    )
    return load_robot(text, tips=TIPS)


def test_two_composed_pandas_are_two_pandas(dual):
    single = load_robot("erd:panda", tip="panda_hand_tcp")
    assert dual.joint_names == tuple(f"{side}_{j}" for side in ("left", "right") for j in single.joint_names)
    q = np.r_[ARM_Q, -ARM_Q]
    mass = pin.crba(dual.model, dual.model.createData(), q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    for block, arm in ((slice(0, 7), ARM_Q), (slice(7, 14), -ARM_Q)):
        alone = pin.crba(single.model, single.model.createData(), arm)
        assert np.allclose(mass[block, block], np.triu(alone) + np.triu(alone, 1).T, atol=1e-12)
    assert np.all(mass[:7, 7:] == 0)  # on a fixed base the arms do not couple
    data, alone = dual.model.createData(), single.model.createData()
    pin.framesForwardKinematics(dual.model, data, q)
    pin.framesForwardKinematics(single.model, alone, ARM_Q)
    hand = alone.oMf[single.model.getFrameId("panda_hand_tcp")].translation
    assert np.allclose(
        data.oMf[dual.model.getFrameId("left_panda_hand_tcp")].translation, hand + np.array([0, 0.3, 0])
    )


def test_a_ratio_arms_damping_stays_on_its_own_branch(dual):
    scenario = Scenario.load(EXAMPLE)
    system = scenario.build()
    right = system.resolved[0]
    kinematics = Kinematics(system.model, system.model.createData(), system.q0)
    B = right.damping_at(kinematics)
    assert np.all(B[:7] == 0) and np.all(B[:, :7] == 0)  # the right hand damps no left joint
    assert np.all(np.linalg.eigvalsh(B[7:, 7:]) > 0)


def test_a_relative_arm_does_not_damp_the_motion_it_follows():
    """B of the follower on a motion where its hand moves with the leader's (the relation still,
    its own chain moving dynamically consistently): zero; on the relation's own motion: not."""
    system = Scenario.load(EXAMPLE).build()
    left = system.resolved[1]
    model = system.model
    data = model.createData()
    rng = np.random.default_rng(3)
    q = system.q0 + 0.1 * rng.standard_normal(model.nv)
    kinematics = Kinematics(model, data, q)
    B = left.damping_at(kinematics)
    mass = pin.crba(model, model.createData(), q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    task = left.tasks[0]
    relation = task.jacobian(model, data)  # J_a - J_b'
    mine = pin.getFrameJacobian(model, data, left.frame_id, LWA)[:3, :7]
    leader = rng.standard_normal(7)
    v = np.r_[np.zeros(7), leader]
    moving = -(relation @ v)  # what the left hand must do to keep the relation
    spread = np.linalg.solve(mass[:7, :7], mine.T)
    v[:7] = spread @ np.linalg.solve(mine @ spread, moving)  # dynamically consistent
    assert np.abs(relation @ v).max() < 1e-12
    assert np.linalg.norm(B @ v) <= 1e-4 * np.linalg.norm(B, 2) * np.linalg.norm(v)
    stretch = np.linalg.lstsq(relation, np.array([0.0, 0.0, 1.0]), rcond=None)[0]
    assert np.linalg.norm(B @ stretch) > 0.1 * np.linalg.norm(B, 2) * np.linalg.norm(stretch)
    assert np.all(np.linalg.eigvalsh(0.5 * (B + B.T)) > -1e-9 * np.linalg.norm(B, 2))  # it dissipates


def test_self_motion_is_zero_on_the_points_motions_and_psd():
    rng = np.random.default_rng(8)
    root = rng.standard_normal((7, 7))
    mass = root @ root.T + 7 * np.eye(7)
    jacobian = rng.standard_normal((3, 7))
    N = self_motion(mass, jacobian)
    motion = np.linalg.solve(mass, jacobian.T) @ rng.standard_normal(3)
    assert np.linalg.norm(N @ motion) <= 1e-5 * np.linalg.norm(N, 2) * np.linalg.norm(motion)
    assert np.allclose(N, N.T) and np.linalg.eigvalsh(N).min() > -1e-9
    assert np.linalg.matrix_rank(N, tol=1e-4 * np.linalg.norm(N, 2)) == 4  # the self-motion's 7 - 3


def test_the_dual_panda_holds_its_hands_distance_within_2_mm():
    result = Scenario.load(EXAMPLE).run()
    distance = np.linalg.norm(result.X[:, 0] - result.X[:, 1], axis=1)
    assert distance[0] == pytest.approx(0.30, abs=1e-3)
    assert np.abs(distance - distance[0]).max() <= 2e-3
    assert result.X[-1, 0, 2] - result.X[0, 0, 2] == pytest.approx(0.2, abs=2e-3)  # lifted 20 cm


@pytest.mark.skipif(not native.available(), reason="the compiled extension is not built")
def test_the_dual_panda_runs_the_same_on_both_loops():
    scenario = Scenario.load(EXAMPLE)
    system = scenario.build()
    runs = [simulate(system, duration=1.2, backend=b) for b in ("python", "native")]
    assert runs[1].meta["backend"] == "native"
    assert np.abs(runs[0].q - runs[1].q).max() <= 1e-9


@pytest.mark.parametrize(
    "parts, message",
    [
        ('[[robot.compose]]\nurdf = "erd:panda"\n', "robot.compose[0].prefix: must be a string"),
        (
            '[[robot.compose]]\nurdf = "erd:panda"\nprefix = "a_"\n' * 2,
            "the parts' prefixes must differ",
        ),
        (
            '[[robot.compose]]\nurdf = "erd:panda"\nprefix = "a_"\nscale = 2\n',
            "robot.compose[0].scale: unknown key",
        ),
        (
            '[[robot.compose]]\nurdf = "erd:panda"\nprefix = "a_"\nposition = [1, 2]\n',
            "must be 3 finite numbers",
        ),
    ],
)
def test_a_bad_composition_is_one_line_and_exit_2(tmp_path, capsys, parts, message):
    path = tmp_path / "bad.toml"
    path.write_text(
        f'[robot]\ntip = "a_panda_hand_tcp"\n{parts}[[arms]]\nname = "hand"\nat = "a_panda_hand_tcp"\n'
        'target = "initial"\nstiffness = 10.0\ndamping = 1.0\n'
    )
    assert main(["simulate", str(path), "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_compose_refuses_no_parts():
    with pytest.raises(ParameterError, match="needs at least one part"):
        compose_urdf([])
