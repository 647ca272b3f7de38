"""The posture hold (``[posture] hold``, issue 35): a null space that stays put while the tasks move.

Its torque is re-computed here from Pinocchio's own Jacobians and mass matrix through Khatib's
projector (numpy's pseudo-inverse, not the law's damped solve) and gives the tasks no force; the
tank's pace is its valve; without a tank its runs are not certified, by name; bad values get one
line; on the Panda's 10 cm circle with the limits on it keeps the joints near where they started
and the hand on the circle, with the tank it needs and no more.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_q, virtualarm

from virtualarm_pin.config import SimConfig
from virtualarm_pin.exceptions import ParameterError, StabilityWarning
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.outcome import predicted
from virtualarm_pin.sim.simulation import simulate

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
PANDA_Q = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]
HAND = {"name": "hand", "at": "panda_hand", "bandwidth": 20.0}
ELBOW = {"name": "elbow", "at": "joint:panda_joint4", "target": "initial", "stiffness": 40.0, "damping": 1.0}
CIRCLE = {"circle": {"center": [0.4, 0.0, 0.5], "radius": 0.1, "normal": [1.0, 0.0, 0.0], "frequency": 0.5}}


def scenario(*arms, hold: float | None = 4.0, duration: float = 1.0, **sections) -> Scenario:
    data = {
        "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
        "initial": {"q": PANDA_Q},
        "arms": [copy.deepcopy(a) for a in arms],
        "sim": {"duration": duration, "dt": 1e-3},
        **sections,
    }
    if hold is not None:
        data["posture"] = {"hold": hold}
    return Scenario.from_dict(data, source="<posture>")


def built(*arms, **keys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        return scenario(*arms, **keys).build()


@pytest.mark.parametrize("orientation", [None, [1.0, 0.0, 0.0, 0.0]], ids=["6 rows", "9 rows"])
def test_the_hold_is_omega2_times_khatibs_null_space_projection_and_moves_no_task(orientation):
    """tau_h = omega^2 N_d^T M (theta(0) - theta), N_d = I - Jbar J over both arms' rows.

    Six rows leave the Panda one joint of self-motion; nine (a pose and the elbow) leave none,
    and the hold must then give nothing.
    """
    hand = {**HAND, "target": [0.4, 0.2, 0.5]} | ({"orientation": orientation} if orientation else {})
    arms = (hand, ELBOW)
    with_hold, without = built(*arms), built(*arms, hold=None)
    model, data = with_hold.model, with_hold.model.createData()
    rng = np.random.default_rng(35)
    for _ in range(4):
        q = random_q(with_hold.robot, rng)
        v = rng.normal(size=model.nv)
        pair = (s.subsystem_sum().evaluate(q, v, 0.0).tau for s in (with_hold, without))
        tau = next(pair) - next(pair)
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        hand, elbow = (r.frame_id for r in with_hold.resolved)
        rows = [pin.getFrameJacobian(model, data, hand, LWA)[:3]]
        rotation = with_hold.resolved[0].task_for("rotation")
        if rotation is not None:
            rows.append(rotation.jacobian(model, data))  # the orientation error's own rows
        rows.append(pin.getFrameJacobian(model, data, elbow, LWA)[:3])
        J = np.vstack(rows)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        Minv = np.linalg.inv(M)
        Jbar = Minv @ J.T @ np.linalg.pinv(J @ Minv @ J.T)
        projector = np.eye(model.nv) - Jbar @ J
        offset = pin.difference(model, q, with_hold.q0)
        expected = 4.0**2 * projector.T @ M @ offset
        scale = 4.0**2 * np.abs(M @ offset).max()
        assert np.abs(tau - expected).max() <= 1e-5 * scale, (tau, expected)
        assert (np.abs(expected).max() > 0.01 * scale) == (orientation is None)  # a null space or none
        moved = J @ Minv @ tau  # the tasks' acceleration it gives: none (an unprojected spring: 16 J offset)
        assert np.abs(moved).max() <= 1e-5 * np.abs(4.0**2 * J @ offset).max()


def test_the_tanks_pace_is_its_valve_and_no_tank_is_no_certificate():
    system = built({**HAND, "target": [0.4, 0.2, 0.5]}, ELBOW)
    q = random_q(system.robot, np.random.default_rng(1))
    law = system.subsystem_sum()
    base = built({**HAND, "target": [0.4, 0.2, 0.5]}, ELBOW, hold=None).subsystem_sum()
    v = np.zeros(system.model.nv)
    pull = law.evaluate(q, v, 0.0, pace=1.0).tau - base.evaluate(q, v, 0.0, pace=1.0).tau
    half = law.evaluate(q, v, 0.0, pace=0.5).tau - base.evaluate(q, v, 0.0, pace=0.5).tau
    closed = law.evaluate(q, v, 0.0, pace=0.0).tau - base.evaluate(q, v, 0.0, pace=0.0).tau
    assert np.abs(pull).max() > 1.0 and np.allclose(half, 0.5 * pull) and np.allclose(closed, 0.0)
    spec = system.tank_spec()
    assert spec.initial > 0, "the default rule gives the hold a tank"
    tankless = built({**HAND, "target": [0.4, 0.2, 0.5]}, passivity={"tank": False})
    certificate = predicted(tankless, SimConfig(duration=1.0, dt=1e-3))
    assert not certificate["certified"]
    assert any("posture hold" in why for why in certificate["not_certified_because"])


@pytest.mark.parametrize(
    "value, words",
    [
        (-1.0, "must be a bandwidth in [0, 100000] [rad/s]"),
        ("fast", "posture.hold"),
        (float("nan"), "bandwidth in"),
        (1e300, "bandwidth in"),
    ],
)
def test_a_bad_hold_gets_one_line(value, words):
    with pytest.raises(ParameterError, match=r"posture\.hold") as caught:
        scenario({**HAND, "target": [0.4, 0.2, 0.5]}, hold=value).build()
    assert words in str(caught.value) and "\n" not in str(caught.value)


def test_a_bad_hold_on_the_cli_exits_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        '[robot]\nurdf = "erd:panda"\ntip = "panda_hand"\n[[arms]]\nname = "hand"\nat = "panda_hand"\n'
        "target = [0.4, 0.2, 0.5]\nbandwidth = 20\n[posture]\nhold = -2\n"
    )
    out = virtualarm("info", str(path))
    assert out.returncode == 2 and "posture.hold" in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_the_compiled_loop_refuses_it_by_name():
    from virtualarm_pin import native

    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    loop, reason = native.compile_loop(built({**HAND, "target": [0.4, 0.2, 0.5]}))
    assert loop is None and "posture hold" in reason


@pytest.mark.slow
def test_the_null_space_stays_put_on_a_tracked_circle_with_the_limits_on():
    """The Panda's 10 cm circle at 0.5 Hz, limits on: with the hold the posture repeats cycle after cycle.

    Measured 2026-12-24: 0.039 rad of change over two cycles without, 0.0098 with; the hand's
    error 0.041 and 0.039 mm; the tank's lowest 2.13 of its 2.21 J.
    """
    limits = {"limits": {"joints": True, "velocity": True}}
    hand = {**HAND, "target": CIRCLE, "feedforward": True}
    runs = {}
    for hold in (None, 4.0):
        system = built(hand, hold=hold, duration=8.0, **limits)
        runs[hold] = simulate(system, duration=8.0, dt=1e-3, record_every=10, backend="auto")
        summary = runs[hold].summary()
        assert summary.certified, summary.not_certified_because  # (with the tank)
    late = runs[None].t >= 4.0
    drift, error = {}, {}
    for hold, run in runs.items():  # the posture's change over two whole cycles (4 s to 8 s, one phase)
        start, end = np.argmin(np.abs(run.t - 4.0)), np.argmin(np.abs(run.t - 8.0))
        drift[hold] = np.abs(run.q[end] - run.q[start]).max()
        error[hold] = np.sqrt(np.mean(np.sum((run.X[late, 0] - run.X_target[late, 0]) ** 2, axis=1)))
    assert drift[4.0] < 0.5 * drift[None], drift
    assert error[4.0] < 1.1 * error[None] and error[4.0] < 1e-3, error
    assert np.nanmin(runs[4.0].tank) > 0.5 * runs[4.0].tank[0], "the hold cost the tank more than half"
