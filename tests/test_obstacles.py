"""Obstacles ([[obstacles]], [avoidance]): the repulsion on coal distances, tested as physics.

Its generalized force is the derivative of its energy (finite differences where the distance is
smooth), it changes nothing where every body is beyond d0, H with U never rises, the clearance
H(0) guarantees is where U = H(0); both loops, the step API and the nodes agree; bad obstacles
are one line and exit 2.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pinocchio as pin
import pytest
from conftest import close, runs_agree

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.clearance import AvoidanceConfig, clearance_bound
from virtualarm_pin.law.obstacle_report import ObstacleReport
from virtualarm_pin.law.obstacles import Avoidance, Repulsion, watched_bodies
from virtualarm_pin.law.paths import parse_path
from virtualarm_pin.law.shapes import SHAPES, Obstacle
from virtualarm_pin.law.subsystem import Subsystem
from virtualarm_pin.scenario import Scenario

needs_native = pytest.mark.skipif(not native.available(), reason="the compiled extension is not built")
EXAMPLE = "examples/panda_obstacle.toml"
#: One obstacle of every shape, near the Panda's links in its start posture.
EVERY_SHAPE = [
    {"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.5, 0.1, 0.6]},
    {"name": "crate", "shape": "box", "size": [0.1, 0.2, 0.05], "position": [0.2, -0.15, 0.7]},
    {
        "name": "pole",
        "shape": "capsule",
        "radius": 0.03,
        "length": 0.3,
        "position": [0.0, 0.15, 0.5],
        "orientation": [0.0, 0.7071067811865476, 0.0, 0.7071067811865476],
    },
    {"name": "drum", "shape": "cylinder", "radius": 0.04, "length": 0.1, "position": [0.45, 0.0, 0.45]},
]


def example(**changes) -> Scenario:
    """The example scenario with tables replaced (``obstacles``, ``avoidance``, ``sim``...)."""
    data = json.loads(json.dumps(Scenario.load(EXAMPLE).data))
    data.update(changes)
    return Scenario.from_dict(data, source=EXAMPLE, base_dir=Scenario.load(EXAMPLE).base_dir)


@pytest.fixture(scope="module")
def panda_every_shape():
    return example(obstacles=EVERY_SHAPE, avoidance={"distance": 0.12, "gain": 2.0}).build()


def test_every_shape_is_tested_here():
    assert {o["shape"] for o in EVERY_SHAPE} == set(SHAPES)


def test_the_repulsion_is_minus_the_gradient_of_its_energy(panda_every_shape):
    system = panda_every_shape
    avoidance, model = system.avoidance, system.model
    data = model.createData()
    bodies = range(len(avoidance.bodies))

    def energy(q):
        pin.computeJointJacobians(model, data, q)
        return avoidance.evaluate(model, data, bodies)

    rng = np.random.default_rng(15)
    acting = 0
    for _ in range(12):
        q = pin.integrate(model, system.q0, 0.25 * rng.standard_normal(model.nv))
        value, gradient, clearance = energy(q)
        acting += value > 0
        h = 1e-6
        numeric = np.array(
            [(energy(q + h * e)[0] - energy(q - h * e)[0]) / (2 * h) for e in np.eye(model.nv)]
        )
        # apart, to GJK's tolerance; in a penetration EPA's (1e-6) leaves 2e-4 of the normal's error
        tolerance = 1e-6 if clearance > 0 else 1e-3
        assert np.abs(gradient - numeric).max() <= tolerance * max(1.0, np.abs(numeric).max())
        energy(q)  # the kinematics at q again
        assert clearance == min(avoidance.body_clearance(data, b) for b in bodies)
    assert acting >= 6  # most postures had a body within d0


def test_each_subsystem_adds_the_repulsion_of_its_own_bodies(panda_every_shape):
    system = panda_every_shape
    model = system.model
    rng = np.random.default_rng(2)
    q = pin.integrate(model, system.q0, 0.1 * rng.standard_normal(model.nv))
    v = rng.standard_normal(model.nv)
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    total = 0.0
    for arm in system.resolved:
        plain = dataclasses.replace(arm, terms=tuple(t for t in arm.terms if not isinstance(t, Repulsion)))
        with_it = Subsystem(model, arm).torque(q, v, 3.0)
        without = Subsystem(model, plain).torque(q, v, 3.0)
        energy, gradient, _ = system.avoidance.evaluate(model, data, watched_bodies(arm.terms))
        assert np.allclose(with_it.tau - without.tau, -gradient, atol=1e-9)
        assert with_it.U == pytest.approx(energy)
        total += energy
    out = system.subsystem_sum().evaluate(q, v, 3.0)
    assert out.U == pytest.approx(total) and total > 0


def test_every_moving_body_is_watched_by_one_arm_and_points_stand_in_for_no_geometry(panda_every_shape):
    watched = [b for arm in panda_every_shape.resolved for b in watched_bodies(arm.terms)]
    bodies = panda_every_shape.avoidance.bodies
    assert sorted(watched) == [i for i, b in enumerate(bodies) if b.joint > 0]  # each once
    planar = Scenario.load("paper:fig5b").data
    planar["obstacles"] = [
        {"name": "disc", "shape": "cylinder", "radius": 0.1, "length": 0.1, "position": [1, 1, 0]}
    ]
    system = Scenario.from_dict(planar, source="fig5b").build()
    names = [system.avoidance.bodies[b].name for arm in system.resolved for b in watched_bodies(arm.terms)]
    assert names == [f"point of {arm.name}" for arm in system.resolved]  # no collision geometry


@pytest.mark.parametrize("backend", ["python", "native"] if native.available() else ["python"])
def test_obstacles_beyond_the_influence_distance_change_nothing(backend):
    far = [dict(o, position=[o["position"][0] + 3.0, *o["position"][1:]]) for o in EVERY_SHAPE]
    sim = {"duration": 1.0 if backend == "native" else 0.3, "dt": 0.001, "backend": backend}
    with_far = example(obstacles=far, sim=sim).run()
    data = json.loads(json.dumps(Scenario.load(EXAMPLE).data))
    del data["obstacles"], data["avoidance"]
    without = Scenario.from_dict({**data, "sim": sim}, base_dir=Scenario.load(EXAMPLE).base_dir).run()
    assert with_far.meta["backend"] == without.meta["backend"] == backend
    assert with_far.clearance.min() > 2.0 and "clearance" not in without.arrays
    for key in ("q", "v", "tau", "H"):
        assert close(with_far.arrays[key], without.arrays[key], 1e-12), key
    assert not with_far.U.any()


@pytest.mark.parametrize("backend", ["python", "native"] if native.available() else ["python"])
def test_the_hand_goes_around_the_ball_and_H_never_rises(backend):
    result = example(sim={"duration": 10.0, "dt": 0.001, "backend": backend}).run()
    assert result.meta["backend"] == backend
    assert result.clearance[0] > 0.1 and result.clearance.min() > 0.02  # kept clear on the way
    assert result.U.max() > 0.1  # the repulsion acted
    assert result.final_errors()[result.actual] < 0.01  # and the hand got there
    assert result.meta["H_step_max_rise"] <= 1e-12 and np.all(np.diff(result.H) <= 1e-9 * result.H[0])
    summary = result.summary()
    assert summary.kinds["clearance"] == (result.clearance.min(), result.t[np.argmin(result.clearance)])
    assert any("clearance to the obstacles: smallest" in line for line in summary.lines())


def test_the_clearance_that_H0_keeps_is_where_U_equals_H0():
    config = AvoidanceConfig(distance=0.1, gain=2.0)
    for energy in (0.5, 200.0, 1000.0):  # on the rational branch, below d0/10 (81 J), below 0 (541 J)
        bound = clearance_bound(config, energy)
        assert float(config.profile(np.array(bound))[0]) == pytest.approx(energy, rel=1e-9)
    assert (
        clearance_bound(config, 1000.0)
        < 0
        < clearance_bound(config, 200.0)
        < 0.01
        < clearance_bound(config, 0.5)
    )


@needs_native
def test_compiled_and_python_runs_agree_with_every_shape(panda_every_shape):
    for integrator in ("semi_implicit_euler", "rk4"):
        python, compiled = runs_agree(panda_every_shape, 1e-9, duration=0.3, dt=0.001, integrator=integrator)
        assert compiled.meta["backend"] == "native" and python.meta["backend"] == "python"
        assert python.U.max() > 0 and np.isfinite(python.clearance).all()


@needs_native
def test_compiled_and_python_agree_on_points():
    planar = Scenario.load("paper:fig5b").data
    planar["obstacles"] = [
        {"name": "disc", "shape": "cylinder", "radius": 0.3, "length": 0.1, "position": [1.2, 1.0, 0.0]}
    ]
    planar["sim"] = {"duration": 0.5, "dt": 0.0005}
    system = Scenario.from_dict(planar, source="fig5b").build()
    python, _ = runs_agree(system, 1e-9, duration=0.5, dt=0.0005)
    assert python.U.max() > 0


@needs_native
def test_the_step_api_sees_the_obstacles_on_both_backends():
    system = example().build()
    ctrls = [system.controller(backend=b) for b in ("python", "native")]
    q, v = system.robot.to_angles(system.q0[None])[0], np.zeros(system.model.nv)
    q = q + 0.05
    taus = [c.step(q, v, 0.001) for c in ctrls]
    assert np.allclose(taus[0], taus[1], atol=1e-9)


def test_the_nodes_carry_the_repulsion_of_their_bodies(tmp_path):
    from test_nodes import run_distributed

    scenario = example(sim={"duration": 0.3, "dt": 0.001})
    path = tmp_path / "obstacle.toml"
    data = dict(scenario.data, robot=dict(scenario.data["robot"]))
    path.write_text(Scenario.from_dict(data).to_toml())
    s = Scenario.load(path)
    distributed = run_distributed(s, s.build())
    local = s.run()
    assert local.U.max() > 0  # the repulsion acted
    assert np.max(np.abs(distributed.q - local.q)) <= 1e-12
    assert np.max(np.abs(distributed.clearance - local.clearance)) <= 1e-12


BAD = [
    ({"shape": "sphere", "radius": -0.1, "position": [0, 0, 1]}, "obstacles[0].radius: must be positive"),
    ({"shape": "cone", "radius": 0.1, "position": [0, 0, 1]}, "obstacles[0].shape: unknown shape 'cone'"),
    (
        {"shape": "box", "size": [0.1, 0.1, 0.1], "position": [0, 0, 1], "orientation": [0, 0, 0, 2]},
        "obstacles[0].orientation: is not a unit quaternion",
    ),
    ({"shape": "box", "size": [0.1, 0.1], "position": [0, 0, 1]}, "obstacles[0].size: must be 3 positive"),
    ({"shape": "capsule", "radius": 0.1, "position": [0, 0, 1]}, "'length' is missing"),
    ({"shape": "sphere", "radius": 0.1}, "obstacles[0]: missing required key 'position'"),
    ({"shape": "sphere", "radius": 0.1, "position": [0, 1]}, "obstacles[0].position: must be 3 finite"),
    ({"shape": "sphere", "radius": 0.1, "size": [1, 1, 1], "position": [0, 0, 1]}, "a sphere has no size"),
    (
        {"shape": "sphere", "radius": 0.1, "position": [0, 0, 1], "colour": "red"},
        "obstacles[0].colour: unknown key",
    ),
]


@pytest.mark.parametrize(("obstacle", "message"), BAD)
def test_a_bad_obstacle_is_one_line_and_exit_2(tmp_path, capsys, obstacle, message):
    data = json.loads(json.dumps(Scenario.load(EXAMPLE).data))
    data["obstacles"] = [obstacle]
    path = tmp_path / "bad.toml"
    path.write_text(Scenario(data=data).to_toml())  # written unchecked: the command checks it
    assert main(["simulate", str(path), "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "r.npz").exists()


@pytest.mark.parametrize(
    ("avoidance", "message"),
    [
        ({"distance": -0.1}, "avoidance.distance: must be positive"),
        ({"gain": 0.0}, "avoidance.gain: must be positive"),
    ],
)
def test_a_bad_avoidance_value_is_refused_naming_it(avoidance, message):
    with pytest.raises(ParameterError, match=message):
        example(avoidance=avoidance).build()


def test_a_start_inside_an_obstacle_is_refused_naming_both():
    inside = [dict(EVERY_SHAPE[0], position=[0.4, 0.0, 0.6])]  # on the hand
    with pytest.raises(ParameterError, match=r"obstacles\[0\]: 'ball' overlaps panda_hand_0 by [0-9.]+ mm"):
        example(obstacles=inside).build()


def test_repeated_obstacle_names_are_refused():
    twice = [EVERY_SHAPE[0], dict(EVERY_SHAPE[1], name="ball")]
    with pytest.raises(ParameterError, match="obstacle names must be unique, repeated: ball"):
        example(obstacles=twice).build()


def test_build_takes_the_kinds_keywords_and_refuses_others():
    """``obstacles=`` and ``avoidance=`` reach the kind through ``build``; a misspelt one: TypeError."""
    from virtualarm_pin import VirtualArm, VirtualArmSystem, load_robot

    robot = load_robot("planar3")
    arm = VirtualArm("tip", at="tip", target=[0.5, 0.5, 0.0], stiffness=100.0, damping=5.0, axes="xy")
    plain = VirtualArmSystem.build(robot, [arm], q0=[0.3, 0.3, 0.3])
    assert plain.avoidance is None and plain.barrier is None
    ball = Obstacle.from_table(EVERY_SHAPE[0] | {"position": [2.0, 2.0, 0.0]}, "test")
    config = AvoidanceConfig(distance=0.2, gain=3.0)
    system = VirtualArmSystem.build(robot, [arm], q0=[0.3, 0.3, 0.3], obstacles=[ball], avoidance=config)
    assert [o.name for o in system.avoidance.obstacles] == ["ball"]
    assert system.avoidance.config == config
    with pytest.raises(TypeError, match="unexpected keyword argument 'obstacle'"):
        VirtualArmSystem.build(robot, [arm], obstacle=[ball])
    with pytest.raises(AttributeError, match="no attribute 'avoidence'"):
        _ = system.avoidence


def test_info_lists_the_obstacles_and_each_bodys_start_clearance(capsys):
    assert main(["info", EXAMPLE]) == 0
    out = capsys.readouterr().out
    assert "1 obstacles, influence distance d0 = 0.07 m, gain 5 J:" in out
    assert "panda_hand_0" in out and "(nobody: the fixed base)" in out
    assert main(["info", EXAMPLE, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)["obstacles"]
    system = Scenario.load(EXAMPLE).build()
    data = system.model.createData()
    pin.forwardKinematics(system.model, data, system.q0)
    for i, body in enumerate(info["bodies"]):
        assert body["start_clearance"] == pytest.approx(system.avoidance.body_clearance(data, i), abs=1e-12)
    assert 0 < info["clearance_bound"] < min(b["start_clearance"] for b in info["bodies"])


def test_an_obstacle_from_a_table_keeps_its_pose():
    table = {"name": "p", "shape": "capsule", "radius": 0.1, "length": 0.4, "position": [1, 2, 3]}
    obstacle = Obstacle.from_table(
        {**table, "orientation": [0, 0, 0.7071067811865476, 0.7071067811865476]}, "o"
    )
    assert np.allclose(obstacle.placement.translation, [1, 2, 3])
    assert np.allclose(obstacle.rotation @ [1, 0, 0], [0, 1, 0])
    avoidance = Avoidance([obstacle], [], AvoidanceConfig())
    assert avoidance.base_clearance == np.inf


def test_the_hyper_redundant_arm_threads_its_tip_between_the_discs():
    scenario = Scenario.load("examples/planar5_gap.toml")
    result = scenario.run()
    upper, lower = (np.array(o["position"][:2]) for o in scenario.data["obstacles"])
    tip = result.X[:, result.actual, :2]
    crossing = np.nonzero(np.diff(np.sign(tip[:, 0] - upper[0])))[0]  # where the tip passes x of the discs
    assert crossing.size == 1
    y = tip[crossing[0], 1]
    radius = scenario.data["obstacles"][0]["radius"]
    assert lower[1] + radius < y < upper[1] - radius  # between them
    assert result.clearance.min() > 0.04 and result.final_errors()[result.actual] < 0.02
    assert result.meta["H_step_max_rise"] <= 1e-12


@needs_native
def test_a_compiled_side_built_against_another_coal_refuses_obstacles_by_name(monkeypatch):
    import coal

    monkeypatch.setattr(native._native, "COAL_VERSION", "0.0.1")
    system = example().build()
    loop, reason = native.compile_loop(system)
    assert loop is None
    assert reason == f"obstacles are not compiled for coal {coal.__version__} (the extension has 0.0.1)"


def test_the_plant_keeps_a_dropped_nodes_bodies_clear(tmp_path, monkeypatch):
    """Kill the node that watches the hand before it reaches the ball: the plant applies that
    subsystem's repulsion itself (and its barrier share), so the hand still goes around and the
    energy of the rest never rises; without it the hand went through the ball."""
    from virtualarm_pin.distributed import Plant, run_distributed
    from virtualarm_pin.tools.analysis import faults

    data = Scenario.load(EXAMPLE).data
    data["sim"] = {"duration": 1.0, "dt": 0.001}
    path = tmp_path / "obstacle.toml"
    path.write_text(Scenario.from_dict(data).to_toml())
    scenario = Scenario.load(path)
    system = scenario.build()
    watcher = next(
        a.name
        for a in system.resolved
        if "panda_hand_0" in {system.avoidance.bodies[b].name for b in watched_bodies(a.terms)}
    )
    result = run_distributed(scenario, system, kills={watcher: 0.03})
    (fault,) = faults(result)
    assert fault.arm == watcher and not result.alive[-1, result.arm_names.index(watcher)]
    assert result.clearance.min() > 0.02 and fault.H_max_rise <= 1e-9
    plain = Plant.__post_init__

    def without_takeover(self):
        plain(self)
        self._safety = []

    monkeypatch.setattr(Plant, "__post_init__", without_takeover)
    unguarded = run_distributed(scenario, system, kills={watcher: 0.03})
    assert unguarded.clearance.min() < 0  # through the ball


def hard_pull(**avoidance) -> Scenario:
    """The example with the hand pulled at 1000 N/m across the ball, d0 = 10 cm."""
    data = json.loads(json.dumps(Scenario.load(EXAMPLE).data))
    data["arms"][-1]["stiffness"] = 1000.0
    data["avoidance"] = {"distance": 0.1, **avoidance}
    data["sim"] = {"duration": 3.0, "dt": 2e-4}
    return Scenario.from_dict(data, source=EXAMPLE, base_dir=Scenario.load(EXAMPLE).base_dir)


@pytest.mark.parametrize(("asked", "kept"), [({"clearance": 0.02}, 0.02), ({}, 0.025)], ids=["asked", "d0/4"])
def test_the_clearance_asked_for_is_guaranteed_by_the_gain_chosen(asked, kept):
    """The gain chosen puts U of a pair at the clearance exactly at H(0); the run keeps it, says so."""
    scenario = hard_pull(**asked)
    system = scenario.build()
    config = system.avoidance.config
    result = scenario.run(system=system)
    assert config.clearance == pytest.approx(kept)
    assert float(config.profile(np.array(kept))[0]) == pytest.approx(result.H[0], rel=1e-9)
    assert clearance_bound(config, result.H[0]) == pytest.approx(kept, rel=1e-9)
    assert result.clearance.min() >= kept and result.H.max() <= result.H[0]
    assert result.meta["avoidance"]["clearance"] == pytest.approx(kept)
    lines = result.summary().lines()
    guarantee = f"clearance guaranteed by the energy: >= {kept * 1000:.2f} mm (H never rose above H(0))"
    assert guarantee in "\n".join(lines)
    gain_one = hard_pull(gain=1.0).run()  # the old default gain: no guarantee, and it says so
    assert "clearance guaranteed by the energy: none" in "\n".join(gain_one.summary().lines())


def test_a_gain_too_small_for_the_clearance_asked_warns_naming_the_gain_that_would():
    scenario = hard_pull(gain=1.0, clearance=0.02)
    message = r"avoidance.gain = 1 J cannot guarantee the clearance 0.02 m"
    with pytest.warns(UserWarning, match=message) as caught:
        system = scenario.build()
    would = float(str(caught[0].message).split("a gain of ")[1].split(" J")[0])
    assert would == pytest.approx(hard_pull(clearance=0.02).build().avoidance.config.gain, rel=1e-3)
    assert system.avoidance.config.gain == 1.0  # the user's gain is kept


@pytest.mark.parametrize(
    ("avoidance", "message"),
    [
        ({"clearance": 0.1}, "avoidance.clearance: must be below the influence distance 0.1 m"),
        ({"clearance": -0.01}, "avoidance.clearance: must be positive and finite"),
        ({"clearance": 0.099}, "avoidance.clearance: 0.099 m cannot be guaranteed from this start"),
    ],
)
def test_a_clearance_that_cannot_be_had_is_refused_naming_it(avoidance, message):
    data = json.loads(json.dumps(Scenario.load(EXAMPLE).data))
    data["obstacles"] = [{"name": "near", "shape": "sphere", "radius": 0.05, "position": [0.5, 0.0, 0.62]}]
    data["avoidance"] = {"distance": 0.1, **avoidance}
    with pytest.raises(ParameterError, match=message):
        Scenario.from_dict(data, source=EXAMPLE, base_dir=Scenario.load(EXAMPLE).base_dir).build()


@pytest.mark.parametrize("backend", ["python", "native"] if native.available() else ["python"])
def test_the_step_api_moves_an_obstacle_as_a_system_built_with_it_there(backend):
    """set_obstacle: the torque of a system whose obstacle was built at the new place; reset undoes it."""
    moved = [dict(o) for o in EVERY_SHAPE]
    moved[0]["position"] = [0.5, 0.05, 0.62]  # the ball nearer the arm
    moved[1]["orientation"] = [0.0, 0.0, 0.3826834323650898, 0.9238795325112867]
    avoidance = {"distance": 0.12, "gain": 2.0}
    system = example(obstacles=EVERY_SHAPE, avoidance=avoidance).build()
    there = example(obstacles=moved, avoidance=avoidance).build()
    ctrl, reference = system.controller(backend=backend), there.controller(backend=backend)
    q = system.robot.to_angles(system.q0[None])[0] + 0.05
    v = np.zeros(system.model.nv)
    before = ctrl.step(q, v, 0.001)
    ctrl.reset()
    ctrl.set_obstacle("ball", moved[0]["position"])
    ctrl.set_obstacle("crate", moved[1]["position"], moved[1]["orientation"])
    assert ctrl.moved == {"ball", "crate"}
    after = ctrl.step(q, v, 0.001)
    assert np.allclose(after, reference.step(q, v, 0.001), atol=1e-9)
    assert np.abs(after - before).max() > 1e-3  # the move changed the push
    ctrl.reset()
    assert ctrl.moved == set()
    assert np.allclose(ctrl.step(q, v, 0.001), before, atol=1e-12)


def test_a_bad_set_obstacle_is_refused_naming_it():
    from virtualarm_pin.exceptions import NameNotFound

    ctrl = example(obstacles=EVERY_SHAPE, avoidance={"distance": 0.12, "gain": 2.0}).build().controller()
    with pytest.raises(NameNotFound, match="obstacle 'rock'"):
        ctrl.set_obstacle("rock", [0.0, 0.0, 1.0])
    with pytest.raises(ParameterError, match=r"set_obstacle\('ball'\): needs 3 finite numbers"):
        ctrl.set_obstacle("ball", [0.0, np.nan, 1.0])
    with pytest.raises(ParameterError, match="is not a unit quaternion"):
        ctrl.set_obstacle("ball", [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 2.0])
    assert ctrl.moved == set()


MOVING = {
    "name": "ball",
    "shape": "sphere",
    "radius": 0.05,
    "position": {"waypoints": [[0.4, 0.4, 0.8], [0.1, 0.3, 0.55]], "times": [0.2, 1.2]},  # into the arm's way
}


def test_an_obstacle_on_a_path_pushes_as_one_built_where_it_is_then():
    """The repulsion at time t is that of the same obstacle built fixed at its path's point at t."""
    from virtualarm_pin.law.terms import Kinematics

    avoidance = {"distance": 0.12, "gain": 2.0}
    system = example(obstacles=[MOVING], avoidance=avoidance).build()
    path = system.avoidance.obstacles[0].path
    q = example(obstacles=[MOVING], avoidance=avoidance, sim={"duration": 1.5}).run().q[-1]  # near it
    acting = 0.0
    for t in (0.0, 0.5, 1.0, 1.5):
        fixed = dict(MOVING, position=path.position(t)[0].tolist())
        there = example(obstacles=[fixed], avoidance=avoidance).build()
        for arm, other in zip(system.resolved, there.resolved):
            mine = [r for r in arm.terms if isinstance(r, Repulsion)]
            theirs = [r for r in other.terms if isinstance(r, Repulsion)]
            for a, b in zip(mine, theirs):
                got = a.evaluate(Kinematics(system.model, system.model.createData(), q, t), 0.0)
                want = b.evaluate(Kinematics(there.model, there.model.createData(), q, t), 0.0)
                assert np.allclose(got[0], want[0], atol=1e-12)
                assert got[1] == pytest.approx(want[1], abs=1e-12)
                acting += got[1]
    assert acting > 0  # it came within d0 of a body on the way


def test_a_run_with_an_obstacle_on_a_path_is_the_same_on_both_loops_and_not_certified():
    scenario = example(obstacles=[MOVING], avoidance={"distance": 0.12, "gain": 2.0}, sim={"duration": 1.5})
    runs = {}
    for backend in ["python", "native"] if native.available() else ["python"]:
        scenario.data["sim"] = {"duration": 1.5, "backend": backend}
        runs[backend] = scenario.run()
    python = runs["python"]
    assert python.meta["certified"] is False and "an obstacle moves" in python.meta["not_certified_because"]
    assert python.U.max() > 0  # it came within d0 of the arm
    if "native" in runs:
        assert runs["native"].meta["backend"] == "native"
        assert np.abs(runs["native"].q - python.q).max() <= 1e-9
        assert np.abs(runs["native"].clearance - python.clearance).max() <= 1e-9


def test_the_replay_poses_an_obstacle_on_a_path_where_the_path_is_at_each_sample():
    result = example(
        obstacles=[MOVING], avoidance={"distance": 0.12, "gain": 2.0}, sim={"duration": 1.5}
    ).run()
    scene = ObstacleReport.scene(result, result.robot())
    assert "obstacles/ball" not in [path for path, *_ in scene.fixed]
    path = parse_path(MOVING["position"], "ball")
    q = result.robot().to_q(result.q[0])
    for t in (0.0, 0.7, 1.5):
        pose = dict((p, pose) for p, pose, _ in scene.show(q, t))["obstacles/ball"]
        np.testing.assert_allclose(pose[:3, 3], path.position(t)[0], atol=1e-12)


def test_an_obstacle_on_a_path_is_refused_where_it_cannot_move(tmp_path, capsys):
    system = example(obstacles=[MOVING], avoidance={"distance": 0.12, "gain": 2.0}).build()
    with pytest.raises(ParameterError, match="follows a path"):
        system.controller().set_obstacle("ball", [0.0, 0.0, 1.0])
    with pytest.raises(ParameterError, match="MuJoCo's contacts take static obstacles"):
        Repulsion.world_geoms(system)
    bad = dict(MOVING, position={"waypoints": [[0.7, 0.3, 0.6]]})
    data = json.loads(json.dumps(Scenario.load(EXAMPLE).data))
    data["obstacles"] = [bad]
    path = tmp_path / "bad.toml"
    path.write_text(Scenario(data=data).to_toml())
    assert main(["simulate", str(path), "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "obstacles[0].position: a path needs the keys" in err, err
