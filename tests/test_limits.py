"""Joint and torque limits ([limits]): the barrier potential and the actuators' clamp.

The barrier is tested as physics (its gradient is the derivative of its energy, it keeps the
joints inside their limits where the same run without it crosses them, H with U never rises);
both clamps by what the actuators receive; both paths (compiled and Python) and the step API
against each other.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import PANDA_SCENARIO, close, runs_agree

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.clamps import TorqueLimiter
from virtualarm_pin.law.limits import CONTINUATION, JointLimitBarrier, LimitsConfig
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.model.planar import planar_n_urdf
from virtualarm_pin.model.robot import load_robot
from virtualarm_pin.sim.simulation import simulate
from virtualarm_pin.system import VirtualArmSystem

BACKENDS = ["python", "native"] if native.available() else ["python"]
LIMIT = 0.6  # [rad]: the tight limits of the test arm


def tight_planar3():
    """The paper's link as a 3-joint arm with limits +-0.6 rad, efforts of 10 N m, 1.5 rad/s."""
    text = planar_n_urdf(3).replace(
        'lower="-31.4159" upper="31.4159" effort="1000" velocity="100"',
        f'lower="-{LIMIT}" upper="{LIMIT}" effort="10" velocity="1.5"',
    )
    assert text.count(f'upper="{LIMIT}"') == 3
    return load_robot(text)


def reaching_out(limits: LimitsConfig | None = None) -> VirtualArmSystem:
    """Tip pulled to a point that needs joint 1 near pi/2, far beyond its limit."""
    rob = tight_planar3()
    arms = [VirtualArm(name="tip", at="tip", target=[0.0, 1.0, 0.0], axes="xy", stiffness=20.0, damping=3.0)]
    return VirtualArmSystem.build(rob, arms, q0=[0.3, 0.3, 0.3], limits=limits)


def test_the_barrier_gradient_is_the_derivative_of_its_energy():
    rob = tight_planar3()
    barrier = JointLimitBarrier.of_model(rob.model, LimitsConfig(joints=True, margin=0.2, stiffness=40.0))
    rng = np.random.default_rng(3)
    for _ in range(30):  # inside the band, in the continuation and beyond the limits
        q = rng.uniform(-LIMIT - 0.05, LIMIT + 0.05, size=3)
        value, gradient = barrier.evaluate(q, 3)
        h = 1e-7
        numeric = [
            (barrier.evaluate(q + h * e, 3)[0] - barrier.evaluate(q - h * e, 3)[0]) / (2 * h)
            for e in np.eye(3)
        ]
        assert np.allclose(gradient, numeric, rtol=1e-5, atol=1e-5 * max(1.0, abs(value)))
        second = [
            (barrier.evaluate(q + h * e, 3)[1] - barrier.evaluate(q - h * e, 3)[1])[i] / (2 * h)
            for i, e in enumerate(np.eye(3))
        ]
        assert np.allclose(barrier.curvature(q, 3), second, rtol=1e-4, atol=1e-3)
    free = barrier.evaluate(np.array([0.39, -0.39, 0.0]), 3)  # inside [l + d, u - d]
    assert free[0] == 0.0 and not free[1].any()


def test_the_barrier_profile_joins_smoothly_and_rises_toward_the_limit():
    barrier = JointLimitBarrier.of_model(
        tight_planar3().model, LimitsConfig(joints=True, margin=0.1, stiffness=5.0)
    )
    d = barrier.margin
    for x in (d, CONTINUATION * d):  # value and slope continuous at the band's edge and at x_c
        (left, right), (slope_left, slope_right), _ = barrier.profile(np.array([x - 1e-9, x + 1e-9]))
        assert abs(left - right) < 1e-6 and abs(slope_left - slope_right) < 1e-4 * max(1, abs(slope_left))
    values, slopes, _ = barrier.profile(np.linspace(-0.02, d, 200))
    assert np.all(np.diff(values) < 0) and np.all(slopes[:-1] < 0)  # falls monotonically to 0
    # at the limit U is 541 times k d^2 / 2 (the Taylor continuation from x_c = d / 10)
    assert barrier.wall() == barrier.profile(np.zeros(1))[0][0] > 500 * barrier.stiffness * d**2 / 2
    near = barrier.profile(np.array([0.99 * d]))[0][0]  # k/2 (d - x)^2 at the band's edge
    assert np.isclose(near, 0.5 * barrier.stiffness * (0.01 * d) ** 2, rtol=0.05)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_barrier_keeps_the_joints_inside_where_the_same_run_crosses_them(backend):
    free = simulate(reaching_out(), duration=4.0, dt=1e-3, backend=backend)
    assert np.max(np.abs(free.q)) > LIMIT + 0.1  # without the barrier it goes through the stop
    assert free.summary().beyond_limits
    held = simulate(
        reaching_out(LimitsConfig(joints=True, margin=0.15, stiffness=50.0)),
        duration=4.0,
        dt=1e-3,
        backend=backend,
    )
    assert np.max(np.abs(held.q)) < LIMIT
    assert not held.summary().beyond_limits
    assert held.U.max() > 0 and held.U[0] == 0.0  # it acted, and only where the band was entered
    assert held.meta["H_step_max_rise"] <= 1e-9 and held.summary().certified  # H with U never rises
    assert np.all(np.diff(held.H) <= 1e-9 * held.H[0])


def test_each_subsystem_carries_an_equal_share_of_the_barrier():
    rob = tight_planar3()
    arms = [
        VirtualArm(name="mid", at="link:link2@0.5", target="initial", axes="xy", stiffness=5.0, damping=1.0),
        VirtualArm(name="tip", at="tip", target=[0.0, 1.0, 0.0], axes="xy", stiffness=60.0, damping=3.0),
    ]
    limits = LimitsConfig(joints=True, margin=0.15, stiffness=50.0)
    with_barrier = VirtualArmSystem.build(rob, arms, q0=[0.5, -0.55, 0.3], limits=limits)
    without = VirtualArmSystem.build(rob, arms, q0=[0.5, -0.55, 0.3])
    q, v = with_barrier.q0, np.array([0.1, -0.2, 0.3])
    U, gradient = with_barrier.barrier.evaluate(q, 3)
    assert U > 0 and np.count_nonzero(gradient) == 2
    for a, b in zip(with_barrier.subsystem_sum().subsystems(), without.subsystem_sum().subsystems()):
        got, plain = a.torque(q, v, 3.0), b.torque(q, v, 3.0)
        drag = with_barrier.barrier.drag(q, v)  # braking toward the limits it nears
        assert np.any(drag != 0.0)
        assert close(got.tau, plain.tau + 0.5 * (drag - gradient)) and np.isclose(got.U, 0.5 * U)
    total = with_barrier.subsystem_sum().evaluate(q, v, 3.0)
    assert np.isclose(total.U, U)


def test_the_drags_only_take_energy_and_act_where_they_say():
    """Braking toward a limit inside the band: f . v <= 0, else zero (velocity limits: test_brake.py)."""
    rob = tight_planar3()
    barrier = JointLimitBarrier.of_model(rob.model, LimitsConfig(joints=True, braking=3.0))
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(-LIMIT, LIMIT, 3)
        v = rng.normal(scale=3.0, size=3)
        force = barrier.drag(q, v)
        assert force @ v <= 0.0
        x = np.minimum(q + LIMIT, LIMIT - q)
        away = np.where(q + LIMIT <= LIMIT - q, v > 0, v < 0)
        quiet = (x >= barrier.margin) | away  # outside the band, or moving away from the limit
        assert np.all(force[quiet] == 0.0)
    q = np.array([LIMIT - 0.02, 0.0, 0.0])  # deep in the band, moving toward the limit: braked
    assert (
        barrier.drag(q, np.array([0.5, 0.0, 0.0]))[0] < 0.0 == barrier.drag(q, np.array([-0.5, 0.0, 0.0]))[0]
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_with_the_drags_on_H_never_rises(backend):
    limits = LimitsConfig(joints=True, margin=0.15, stiffness=50.0, braking=5.0, velocity=True)
    result = simulate(reaching_out(limits), duration=2.0, dt=1e-3, backend=backend)
    assert result.meta["H_step_max_rise"] <= 1e-12 and result.meta["certified"] is True
    assert np.all(np.abs(result.q) < LIMIT)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_effort_clamp_holds_and_is_counted(backend):
    limits = LimitsConfig(effort=True)
    result = simulate(reaching_out(limits), duration=1.0, dt=1e-3, backend=backend)
    assert np.abs(result.tau).max() <= 10.0 + 1e-12
    counts = result.meta["clamp_effort_steps"]
    assert counts[0] > 0 and result.meta["clamp_rate_steps"] == [0, 0, 0]
    summary = result.summary()
    assert not summary.certified and summary.clamped["joint1"][0] == counts[0]
    assert result.meta["certified"] is False and result.meta["not_certified_because"] == [
        "a torque clamp acted"
    ]
    assert any("torque clamp acted" in line for line in summary.lines())
    unclamped = simulate(reaching_out(), duration=1.0, dt=1e-3, backend=backend)
    assert np.abs(unclamped.tau).max() > 10.0  # the clamp had something to do
    assert unclamped.summary().certified and "clamp_effort_steps" not in unclamped.meta
    assert unclamped.meta["certified"] is True and unclamped.meta["not_certified_because"] == []


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_torque_rate_is_limited_per_step(backend):
    rate, dt = 50.0, 1e-3  # 0.3 s: at 0.369 s the clamp has fed more than H(0), and the run stops
    result = simulate(reaching_out(LimitsConfig(torque_rate=rate)), duration=0.3, dt=dt, backend=backend)
    steps = np.abs(np.diff(result.tau, axis=0))
    assert steps.max() <= rate * dt * (1 + 1e-12)
    assert result.meta["clamp_rate_steps"][0] > 0 and not result.summary().certified


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_compiled_and_python_runs_agree_with_every_limit_on(integrator):
    if not native.available():
        pytest.skip("compiled loop not built")
    limits = LimitsConfig(
        joints=True,
        margin=0.15,
        stiffness=50.0,
        effort=True,
        torque_rate=500.0,
        braking=5.0,
        velocity=integrator == "semi_implicit_euler",  # the brake holds an Euler step (RK4 refused)
    )
    runs = runs_agree(reaching_out(limits), duration=0.3, dt=1e-3, integrator=integrator)  # stops at 0.341 s
    for key in (
        "clamp_effort_steps",
        "clamp_rate_steps",
        "H_step_max_rise",
        "H_cumulative_rise",
        "clamp_rate_work_J",
    ):
        assert np.allclose(runs[1].meta[key], runs[0].meta[key], rtol=1e-9, atol=1e-12), key
    assert sum(runs[0].meta["clamp_effort_steps"]) > 0 and sum(runs[0].meta["clamp_rate_steps"]) > 0
    assert runs[0].U.max() > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_step_api_clamps_and_its_loop_reproduces_simulate(backend):
    system = reaching_out(
        LimitsConfig(joints=True, margin=0.15, stiffness=50.0, effort=True, torque_rate=500.0)
    )
    want = simulate(system, duration=0.3, dt=1e-3, backend=backend)
    ctrl = system.controller(backend=backend)

    q, v = system.q0.copy(), np.zeros(3)
    data = system.model.createData()
    for k in range(301):  # simulate evaluates the law at the start and after each of its 300 steps
        tau = ctrl.step(q, v, 1e-3)
        assert close(tau, want.tau[k], 1e-9), k
        v = v + 1e-3 * pin.aba(system.model, data, q, v, tau)
        q = pin.integrate(system.model, q, 1e-3 * v)
    counts = ctrl.clamp_counts()
    assert counts == {key: want.meta[key] for key in ("clamp_effort_steps", "clamp_rate_steps")}
    assert sum(counts["clamp_effort_steps"]) > 0 and sum(counts["clamp_rate_steps"]) > 0
    ctrl.reset()
    assert ctrl.clamp_counts() == {"clamp_effort_steps": [0, 0, 0], "clamp_rate_steps": [0, 0, 0]}


def test_the_limiter_clamps_stages_about_their_steps_reference():
    limiter = TorqueLimiter(2, np.array([10.0, 10.0]), 100.0)
    assert np.array_equal(limiter.apply(np.array([5.0, 50.0]), 0.01), [5.0, 10.0])  # no rate on the first
    assert np.array_equal(limiter.apply(np.array([9.0, -50.0]), 0.01), [6.0, 9.0])  # +-1 about (5, 10)
    assert np.array_equal(limiter.apply(np.array([0.0, 0.0]), 0.01, new_step=False), [4.0, 9.0])  # same band
    assert list(limiter.effort_steps) == [0, 1] and list(limiter.rate_steps) == [1, 1]


def write(tmp_path, limits: str) -> str:
    path = tmp_path / "limits.toml"
    path.write_text(
        PANDA_SCENARIO
        + f"""
[[arms]]
at = "panda_hand"
target = [0.4, 0.3, 0.5]
stiffness = 200.0
damping = 5.0
[sim]
duration = 0.05
[limits]
{limits}
"""
    )
    return str(path)


@pytest.mark.parametrize(
    ("limits", "message"),
    [
        ("joints = true\nmargin = -0.1", "limits.margin: must be positive and finite"),
        ("joints = true\nmargin = 2.0", "leaves no free band for joint panda_joint"),
        ("torque_rate = 0.0", "limits.torque_rate: must be positive"),
        ("stiffness = nan", "limits.stiffness: must be positive and finite"),
        ("effort = 1", "limits.effort: must be true or false"),
        ("clamp = true", "limits.clamp: unknown key"),
    ],
)
def test_bad_limits_are_refused_in_one_line(tmp_path, capsys, limits, message):
    assert main(["simulate", write(tmp_path, limits), "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_a_zero_effort_limit_is_refused_by_joint():
    text = planar_n_urdf(3).replace('effort="1000"', 'effort="0"', 1)
    rob = load_robot(text)
    arm = VirtualArm(name="tip", at="tip", target="initial", axes="xy", stiffness=1.0, damping=1.0)
    with pytest.raises(ParameterError, match="joint1 has effort limit 0"):
        VirtualArmSystem.build(rob, [arm], limits=LimitsConfig(effort=True))


def test_the_cli_summary_names_the_clamped_joints(tmp_path, capsys):
    path = write(tmp_path, "effort = true\ntorque_rate = 100.0")
    assert main(["simulate", path, "--out", str(tmp_path / "r.npz")]) == 0
    out = capsys.readouterr().out
    assert "torque clamp acted (steps, effort/rate): panda_joint" in out
    assert "the energy argument does not cover it" in out


def test_the_workspace_sweep_with_limits_never_passes_a_limit():
    """The first 40 of the 500 runs of examples/panda_workspace_limits.toml, with and without limits."""
    from pathlib import Path

    from virtualarm_pin.tools.sweep import Sweep, run_variant

    examples = Path(__file__).resolve().parent.parent / "examples"
    sweep = Sweep.load(examples / "panda_workspace_limits.toml")
    rows = {True: [], False: []}
    for run, overrides in sweep.variants()[:40]:
        data = sweep.scenario_data(overrides)
        rows[True].append(run_variant(run, data, str(examples)))
        del data["limits"]
        rows[False].append(run_variant(run, data, str(examples)))
    assert all(r["status"] == "ok" for r in rows[True] + rows[False])
    assert sum(r["beyond_limits"] > 0 for r in rows[False]) >= 3  # without the barrier some cross
    assert all(r["beyond_limits"] == 0 for r in rows[True])
    assert all(r["certified"] and r["H_max_rise"] <= 1e-9 for r in rows[True])
    reached = [sum(r["final_error_tip"] < 0.01 for r in rows[flag]) for flag in (True, False)]
    assert reached[0] >= reached[1] - 3, reached  # the barrier costs little reach


def test_info_lists_the_limits_and_whether_the_barrier_holds(tmp_path, capsys):
    path = write(tmp_path, "joints = true\neffort = true\ntorque_rate = 1000.0\nvelocity = true")
    assert main(["info", path]) == 0
    out = capsys.readouterr().out
    assert "joint-limit barrier on panda_joint1, panda_joint2" in out and "U at a limit 270.5 J" in out
    assert "braking 3;" in out
    assert "velocity limits (held by the brake): 2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61 rad/s" in out
    assert "while H does not rise, no joint can reach its limit" in out
    assert "effort clamp: 87, 87, 87, 87, 12, 12, 12 N m" in out and "torque rate limit: 1000 N m/s" in out
    assert main(["info", path, "--json"]) == 0
    limits = json.loads(capsys.readouterr().out)["limits"]
    assert limits["barrier"]["wall_J"] == pytest.approx(270.5) and 0 < limits["barrier"]["H0_J"] < 270.5


# -- the torque-rate limit and stability ---------------------------------------------------------


def panda_pulled(target, damping: float = 1.0, **limits) -> VirtualArmSystem:
    """The Panda's hand pulled at 300 N/m from the workspace example's start."""
    rob = load_robot("erd:panda", tip="panda_hand")
    arms = [VirtualArm(name="hand", at="panda_hand", target=list(target), stiffness=300.0, damping=damping)]
    q0 = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
    return VirtualArmSystem.build(rob, arms, q0=q0, limits=LimitsConfig(**limits))


@pytest.mark.parametrize("damping", [1.0, 5.0])
def test_the_start_need_is_the_peak_torque_rate_of_the_unclamped_run(damping):
    """The linearised start response against the run: the law's own |dtau/dt|, joint by joint."""
    from virtualarm_pin.sim.rate_limit import rate_need

    system = panda_pulled([0.4, 0.3, 0.5], damping, joints=True)
    result = simulate(system, duration=3.0, dt=2e-4)
    measured = np.abs(np.diff(result.tau, axis=0)).max(axis=0) / 2e-4
    need = rate_need(system, 2e-4, 3.0)
    assert need.start.max() == pytest.approx(measured.max(), rel=0.1)
    assert np.argmax(need.start) == np.argmax(measured)


UNREACHABLE = [1.5, 0.0, 0.5]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    ("barrier", "when"), [(True, 0.2262), (False, 0.6378)], ids=["barrier", "no-barrier"]
)
def test_a_rate_clamp_that_feeds_the_loop_stops_the_run_naming_torque_rate(backend, barrier, when):
    """An unreachable target at torque_rate 1000: once the clamp has fed more than H(0), stop
    (at the step measured on the Python loop: every loop stops at the same one)."""
    from virtualarm_pin.exceptions import ClampFedEnergy

    system = panda_pulled(UNREACHABLE, joints=barrier, torque_rate=1000.0)
    with pytest.raises(
        ClampFedEnergy, match=r"the torque-rate clamp fed .* limits.torque_rate = 1000"
    ) as caught:
        simulate(system, duration=3.0, dt=2e-4, backend=backend)
    result = caught.value.result
    assert result.meta["status"] == "stopped" and result.t[-1] == pytest.approx(when, abs=1e-9)
    H0, fed = result.H[0], result.meta["clamp_rate_work_J"]
    assert fed > H0 and np.all(np.isfinite(result.q))  # stopped before it ran away: H <= H(0) + what was fed
    assert result.H.max() <= H0 + fed + 1e-6 * H0
    calm = simulate(panda_pulled(UNREACHABLE, 5.0, joints=barrier, torque_rate=1000.0), duration=3.0, dt=2e-4)
    assert calm.meta["status"] == "ok"  # damped enough: the clamp acts, feeds little, the run goes on


def test_a_rate_below_the_need_warns_naming_the_rate_that_would_do(tmp_path, capsys):
    from virtualarm_pin.exceptions import ClampFedEnergy, StabilityWarning

    with pytest.warns(
        StabilityWarning, match=r"limits.torque_rate = 1000 N m/s is below .* use torque_rate >= "
    ):
        with pytest.raises(ClampFedEnergy):
            simulate(panda_pulled(UNREACHABLE, joints=True, torque_rate=1000.0), duration=3.0, dt=2e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a rate above the need: no word
        simulate(panda_pulled([0.4, 0.3, 0.5], 5.0, joints=True, torque_rate=5000.0), duration=0.5, dt=2e-4)
    path = write(tmp_path, "joints = true\ntorque_rate = 50.0")
    text = (
        open(path)
        .read()
        .replace("[0.4, 0.3, 0.5]", str(UNREACHABLE))
        .replace("damping = 5.0", "damping = 1.0")
    )
    open(path, "w").write(text.replace("duration = 0.05", "duration = 3.0\ndt = 2e-4"))
    assert main(["simulate", path, "--out", str(tmp_path / "r.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert any("limits.torque_rate = 50 N m/s is below" in line for line in err)
    assert "torque_rate" in err[-1] and "stopped at t =" in err[-1]


@pytest.mark.parametrize("backend", BACKENDS)
def test_in_plant_gravity_mode_the_effort_clamp_holds_what_the_motors_give(backend):
    """The robot adds g(theta): the motors give tau + g, and that is what stays within the effort."""
    rob = load_robot("erd:panda", tip="panda_hand")
    arms = [VirtualArm(name="hand", at="panda_hand", target=UNREACHABLE, stiffness=300.0, damping=5.0)]
    q0 = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
    system = VirtualArmSystem.build(
        rob, arms, q0=q0, limits=LimitsConfig(effort=True), gravity_compensation="plant"
    )
    result = simulate(system, duration=1.0, dt=1e-3, backend=backend)
    model, data = system.model, system.model.createData()
    motors = np.array(
        [
            tau + pin.computeGeneralizedGravity(model, data, rob.to_q(q))
            for tau, q in zip(result.tau, result.q)
        ]
    )
    assert np.all(np.abs(motors) <= system.effort * (1 + 1e-9))
    assert max(result.meta["clamp_effort_steps"]) > 0  # the clamp had something to do
