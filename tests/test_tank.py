"""The energy tank (docs/stability.md): what it pays, how it slows what injects, the certificate with it."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import PANDA_SCENARIO, close

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.tank import FADE, LEAD, RESERVE, Tank, TankSpec, checked_spec
from virtualarm_pin.scenario import Scenario

BACKENDS = ["native", "python"] if native.available() else ["python"]
HAND = (
    PANDA_SCENARIO
    + """
[[arms]]
name = "hand"
at = "panda_hand"
target = "initial"
stiffness = 500.0
damping = 2.0
"""
)
CIRCLE = "examples/panda_circle.toml"


def test_the_tank_pays_every_rise_and_takes_back_every_fall_up_to_its_cap():
    tank = Tank(TankSpec(1.0, 1.5))
    levels = [tank.account(H) for H in (10.0, 10.4, 10.2, 9.0, 9.9, 10.7)]
    # T_k = min(cap, T_k-1 - (H_k - H_k-1)), from 1: rise 0.4, fall 0.2, fall 1.2 (capped), rise 0.9, rise 0.8
    assert np.allclose(levels, [1.0, 0.6, 0.8, 1.5, 0.6, -0.2])
    assert tank.lowest == pytest.approx(-0.2) and tank.lowest_step == 5
    assert tank.pace == 0.0  # empty: the moving targets stop
    H = np.array([10.0, 10.4, 10.2, 9.0, 9.9, 10.7])
    assert np.all(np.diff(H + np.array(levels)) <= 1e-12)  # H + T never rises
    tank = Tank(TankSpec(1.0, 10.0))
    tank.account(0.0)
    assert tank.pace == 1.0 and tank.budget == 0.0  # at its reserve, 0.1 of the cap: none for jumps
    tank.account(0.5)  # a step at full pace put in 0.5 J: the reserve is 4 such steps
    assert tank.pace == pytest.approx(0.5 / max(RESERVE * 10.0, LEAD * 0.5))
    tank.account(0.5)  # nothing more: the measured injection fades
    assert tank.pace == pytest.approx(0.5 / (LEAD * 0.5 * FADE))


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"initial": -1.0}, "passivity.tank.initial: must be a finite energy >= 0 [J], got -1.0"),
        ({"initial": 2.0, "max": 1.0}, "passivity.tank.max: 1 J is below initial = 2 J"),
        ({"size": 2.0}, "passivity.tank.size: unknown key; valid: initial, max"),
        ({}, "passivity.tank: needs initial, max or both [J]"),
    ],
)
def test_a_bad_tank_is_refused_in_one_line(tmp_path, capsys, table, message):
    with pytest.raises(ParameterError) as raised:
        checked_spec(table)
    assert str(raised.value).endswith(message.split(": ", 1)[1])
    scenario = Scenario.from_text(HAND)
    scenario.data["passivity"] = {"tank": table}
    path = tmp_path / "s.toml"
    path.write_text(scenario.to_toml())
    assert main(["simulate", str(path), "--out", str(tmp_path / "r.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def pumped(backend: str, tank: TankSpec | None, seconds: float = 6.0, dt: float = 1e-3):
    """A user's loop that pumps: the target swings at the hand's natural frequency along y, and the
    stiffness is raised while the error shrinks and lowered while it grows (energy in at every half
    swing). Returns (H over the steps, the controller)."""
    system = Scenario.from_text(HAND).build()
    ctrl = system.controller(backend=backend, tank=tank)
    model, data = system.model, system.model.createData()
    q, v = system.q0.copy(), np.zeros(model.nv)
    pin.computeJointJacobians(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    J = pin.getFrameJacobian(model, data, system.resolved[0].frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    omega = np.sqrt(500.0 / np.linalg.inv(J @ np.linalg.solve(M, J.T))[1, 1])  # [rad/s]
    start = ctrl.targets[0].copy()
    angles = system.robot.to_angles
    H, last = [ctrl.energy(angles(q), v)], 0.0
    for k in range(round(seconds / dt)):
        ctrl.set_target("hand", start + np.array([0.0, 0.05 * np.sin(omega * k * dt), 0.0]))
        error = float(np.linalg.norm(ctrl.targets[0] - ctrl.X[0]))
        ctrl.set_stiffness("hand", 800.0 if error < last else 200.0)
        last = error
        tau = ctrl.step(angles(q), v, dt)
        H.append(ctrl.energy(angles(q), v))
        v = v + dt * pin.aba(model, data, q, v, tau)
        q = pin.integrate(model, q, v * dt)
    return np.array(H), ctrl


@pytest.mark.parametrize("backend", BACKENDS)
def test_pumping_at_resonance_grows_H_without_the_tank_and_not_with_it(backend):
    without, _ = pumped(backend, TankSpec(0.0, 0.0))
    H, ctrl = pumped(backend, None)  # the default tank of the step API
    T0 = ctrl.tank.spec.initial
    assert T0 > 0
    assert without.max() > H[0] + 20 * T0  # the schedule pumps: H grows without bound but the damping
    assert H.max() <= H[0] + T0 + 1e-9 * H[0]  # with the tank: H <= H(0) + T(0)
    assert ctrl.tank.lowest >= -1e-9 * H[0]
    assert np.ptp(H) > 0.2 * T0  # it moved: the tank was used, not idle


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_far_jump_goes_as_far_as_the_tank_holds_and_the_rest_follows(backend):
    system = Scenario.from_text(HAND.replace("damping = 2.0", "damping = { ratio = 1.0 }")).build()
    ctrl = system.controller(backend=backend)
    model, data = system.model, system.model.createData()
    q, v = system.q0.copy(), np.zeros(model.nv)
    start = ctrl.targets[0].copy()
    goal = start + np.array([0.0, 0.3, 0.0])  # 0.3 m: 22.5 J at 500 N/m, the tank holds 2.5
    ctrl.set_target("hand", goal)
    angles = system.robot.to_angles
    targets, levels = [], []
    for _ in range(4000):
        tau = ctrl.step(angles(q), v, 1e-3)
        targets.append(ctrl.targets[0].copy())
        levels.append(ctrl.tank.level)
        v = v + 1e-3 * pin.aba(model, data, q, v, tau)
        q = pin.integrate(model, q, v * 1e-3)
    first = np.linalg.norm(targets[0] - start)
    assert 0.01 < first < 0.3  # part of the way at once
    assert min(levels) >= -1e-9 and not ctrl.pending  # the tank never overdrawn, the rest followed
    np.testing.assert_allclose(targets[-1], goal, atol=1e-12)
    pin.framesForwardKinematics(model, data, q)
    assert np.linalg.norm(data.oMf[system.resolved[0].frame_id].translation - goal) < 0.01


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_circle_with_the_default_tank_is_certified_and_tracks_as_well(backend):
    runs = {}
    for tank in (False, None):
        scenario = Scenario.load(CIRCLE)
        scenario.data["sim"]["backend"] = backend
        if tank is False:
            scenario.data["passivity"] = {"tank": False}
        runs[tank] = scenario.run()
    rms_without = runs[False].summary().tracking["hand"][0]
    result = runs[None]
    rms = result.summary().tracking["hand"][0]
    assert rms <= 1.2 * rms_without, (rms, rms_without)
    assert result.meta["certified"] and not runs[False].meta["certified"]
    H, T = result.H, result.arrays["tank"]
    assert H.max() <= H[0] + result.meta["tank_initial_J"]
    assert np.max(np.diff(H + T)) <= 1e-9 * H[0]
    assert "certified, with a tank of" in "\n".join(result.summary().lines())


def low_tank_circle(backend: str) -> Scenario:
    scenario = Scenario.load(CIRCLE)
    scenario.data["sim"] |= {"backend": backend, "duration": 3.0}
    scenario.data["passivity"] = {"tank": {"initial": 0.05}}  # an eighth of what the rule gives
    return scenario


def test_both_loops_slow_the_target_alike_where_the_tank_runs_low():
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    python, compiled = (low_tank_circle(b).run() for b in ("python", "native"))
    for key, want in python.arrays.items():
        assert close(compiled.arrays[key], want, 1e-9), key
    lag = compiled.meta["tank_clock_lag_s"]
    assert lag > 0.05, lag  # the clock fell behind: the target slowed
    assert compiled.meta["certified"] and compiled.meta["tank_lowest_J"] >= 0


def test_the_mujoco_plant_runs_the_tank_too():
    pytest.importorskip("mujoco", reason="MuJoCo is not installed: pip install 'virtualarm_pin[mujoco]'")
    scenario = low_tank_circle("auto")
    scenario.data["sim"]["plant"] = "mujoco"
    result = scenario.run()
    assert result.meta["certified"], result.meta["not_certified_because"]
    assert result.meta["tank_clock_lag_s"] > 0.05 and result.meta["tank_lowest_J"] >= 0
    H, T = result.H, result.arrays["tank"]
    assert np.max(np.diff(H + T)) <= 1e-9 * H[0]


def test_a_tank_that_runs_dry_voids_the_certificate_and_says_when():
    """A stiff spring at too long a step raises H (the integrator's error): a small tank runs dry."""
    scenario = Scenario.from_text(
        HAND.replace("stiffness = 500.0", "stiffness = 1e6").replace("damping = 2.0", "damping = 5.0")
    )
    scenario.data["arms"][0]["target"] = [0.45, 0.05, 0.45]
    scenario.data["sim"] = {"duration": 0.05}
    scenario.data["passivity"] = {"tank": {"initial": 1.0}}
    with pytest.warns(Warning):
        result = scenario.run()
    assert not result.meta["certified"]
    (why,) = result.meta["not_certified_because"]
    assert why.startswith("the energy tank ran dry: its level fell to") and "a tank of 1 J" in why
    assert result.meta["tank_lowest_J"] < 0
