"""Joint damping from a damping ratio (``damping = { ratio }``): modes, the certificate, refusals."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import runs_agree

from virtualarm_pin import native
from virtualarm_pin.cli import main
from virtualarm_pin.law.damping import SPRING_FLOOR
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.stability import check_step

Q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]


def hand(damping, duration: float = 3.0, backend: str = "auto") -> Scenario:
    arm = {
        "name": "hand",
        "at": "panda_hand",
        "target": [0.4, 0.3, 0.5],
        "stiffness": 1200.0,
        "damping": damping,
    }
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
            "initial": {"q": Q0},
            "arms": [arm],
            "sim": {"duration": duration, "backend": backend},
        }
    )


def mass_and_stiffness(system, q):
    model = system.model
    mass = pin.crba(model, model.createData(), q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    kinematics = Kinematics(model, model.createData(), q)
    K = sum(t.curvature(kinematics, 0.0) for t in system.resolved[0].tasks)
    return mass, K, kinematics


@pytest.mark.parametrize(("ratio", "floor"), [(1.0, 0.3), (0.5, 0.05), (2.0, 1.0)])
def test_every_mode_of_the_arms_springs_is_damped_at_the_ratio(ratio, floor):
    """An independent recomputation: the modes of K against M (M-orthonormal), and B in them:
    a spring mode at 2 zeta max(omega, 0.1 omega_max), a free one at 2 zeta f omega_max."""
    system = hand({"ratio": ratio, "floor": floor}).build()
    for q in [system.q0, pin.randomConfiguration(system.model, -np.ones(7), np.ones(7))]:
        mass, K, kinematics = mass_and_stiffness(system, q)
        B = system.resolved[0].damping_at(kinematics)
        assert np.allclose(B, B.T, atol=1e-9) and np.linalg.eigvalsh(B).min() > 0  # dissipative
        inverse = np.linalg.inv(np.linalg.cholesky(mass))  # L^-1, M = L L^T
        values, vectors = np.linalg.eigh(inverse @ K @ inverse.T)
        phi = inverse.T @ vectors  # K phi = omega^2 M phi, phi^T M phi = I
        omega = np.sqrt(np.maximum(values, 0.0))
        spring = omega > 1e-6 * omega.max()  # the task's 3 modes; the other 4 are free
        assert spring.sum() == 3
        want = (
            2.0 * ratio * np.where(spring, np.maximum(omega, SPRING_FLOOR * omega.max()), floor * omega.max())
        )
        assert np.allclose(phi.T @ B @ phi, np.diag(want), rtol=1e-8, atol=1e-8 * want.max())


def test_with_a_ratio_H_never_rises_and_the_run_is_certified():
    result = hand({"ratio": 1.0}).run()
    assert result.meta["certified"] is True and result.meta["H_step_max_rise"] <= 1e-12
    error = np.linalg.norm(result.X[:, 0] - result.X_target[:, 0], axis=1)
    settled = result.t[np.flatnonzero(error >= 1e-3)[-1] + 1]
    diagonal = hand([16.4, 16.4, 13.1, 13.1, 4.1, 3.3, 1.6]).run()
    error_d = np.linalg.norm(diagonal.X[:, 0] - diagonal.X_target[:, 0], axis=1)
    assert settled < 0.5 * diagonal.t[np.flatnonzero(error_d >= 1e-3)[-1] + 1]  # 0.61 s against 1.42 s


def test_the_step_check_takes_the_ratio():
    system = hand({"ratio": 1.0}).build()
    mass, _, kinematics = mass_and_stiffness(system, system.q0)
    B = system.resolved[0].damping_at(kinematics)
    check = check_step(system, 1e-3)
    assert check.rho == pytest.approx(np.max(np.linalg.eigvals(np.linalg.solve(mass, B)).real), rel=1e-9)


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_the_compiled_loop_runs_the_ratio_as_the_python_loop(integrator):
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    scenario = hand({"ratio": 0.8, "floor": 0.2}, duration=0.3)
    scenario.data["sim"]["integrator"] = integrator
    system = scenario.build()
    python, compiled = runs_agree(system, duration=0.3, dt=1e-3, integrator=integrator)
    assert compiled.meta["backend"] == "native" and python.meta["backend"] == "python"
    assert np.ptp(python.q, axis=0).max() > 1e-2  # it moved


@pytest.mark.parametrize(
    ("damping", "message"),
    [
        ({"ratoi": 1.0}, "arms[0].damping: unknown key 'ratoi'; valid: ratio, floor"),
        ({"ratio": 0.0}, "arms[0].damping.ratio: must be positive, got 0.0"),
        ({"ratio": 1.0, "floor": 2.0}, "arms[0].damping.floor: must be in (0, 1]"),
    ],
)
def test_a_bad_damping_table_is_refused_in_one_line(tmp_path, capsys, damping, message):
    path = tmp_path / "d.toml"
    path.write_text(hand(damping).to_toml())
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_info_prints_the_damping_at_the_start_posture(tmp_path, capsys):
    path = tmp_path / "d.toml"
    path.write_text(hand({"ratio": 0.8}).to_toml())
    assert main(["info", str(path)]) == 0
    assert "damping ratio 0.8: B^i at the start, diagonal (" in capsys.readouterr().out
    assert main(["info", str(path), "--json"]) == 0
    import json

    arm = json.loads(capsys.readouterr().out)["arms"][0]
    assert arm["damping_ratio"] == 0.8 and len(arm["damping"]) == 7 and min(arm["damping"]) > 0


def test_the_ratio_is_held_while_the_posture_stays_within_hold_on_both_loops():
    """B^i is computed at a posture and kept while every joint stays within HOLD of it (law/hold.py),
    then computed anew: the same on the Python path and in the compiled loop (its HOLD is ours)."""
    from virtualarm_pin.law.hold import HOLD

    system = hand({"ratio": 1.0}).build()
    reference = system.resolved[0]
    v = np.linspace(-1.0, 1.0, 7)

    def damping_of(evaluate, q):  # B v from tau(q, v) - tau(q, 0): the law is affine in v
        return evaluate(q, np.zeros(7)) - evaluate(q, v)

    def exact(q):
        return reference.damping_at(Kinematics(system.model, system.model.createData(), q, v=v)) @ v

    python = system.subsystem_sum()
    loops = {"python": lambda q, w: python.evaluate(q, w, 0.0).tau}
    if native.available():
        assert native._native.HOLD == HOLD
        loop, _ = native.compile_loop(system)
        loops["compiled"] = lambda q, w: loop.evaluate(q, w, 0.0, python.gravity_total)["tau"]
    else:
        print(f"compiled loop not built ({native.IMPORT_ERROR}): the Python path alone")
    q0 = np.array(system.q0)
    near, far = q0.copy(), q0.copy()
    near[3] += 0.9 * HOLD
    far[3] += 1.1 * HOLD
    for name, evaluate in loops.items():
        assert np.allclose(damping_of(evaluate, q0), exact(q0), rtol=1e-9), name
        held = damping_of(evaluate, near)
        assert np.allclose(held, exact(q0), rtol=1e-9) and not np.allclose(held, exact(near), rtol=1e-6), name
        assert np.allclose(damping_of(evaluate, far), exact(far), rtol=1e-9), name  # computed anew there


def light_wrist(backend: str = "auto", duration: float = 0.3) -> Scenario:
    """erd:xarm7 with the Panda's gains (1200 N/m, 60 N m/rad): its wrist's rotation modes are
    tens of times faster than its hand's translation."""
    arm = {
        "name": "hand",
        "at": "link7",
        "target": [0.3, 0.2, 0.3],
        "orientation": "initial",
        "stiffness": 1200.0,
        "rotational_stiffness": 60.0,
        "damping": {"ratio": 1.0},
    }
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:xarm7", "tip": "link7"},
            "initial": {"q": [0.0, 0.3, 0.0, 0.9, 0.0, 0.6, 0.0]},
            "arms": [arm],
            "sim": {"duration": duration, "dt": 5e-4, "backend": backend},
        }
    )


def test_each_mode_is_floored_by_the_fastest_of_its_own_task():
    """Independently: the modes of K = K_point + K_orientation against M; each belongs to the
    task holding most of its energy phi^T K_t phi; B damps it at 2 zeta max(omega, 0.1 x its
    task's fastest). The hand's translation is damped at its own omega, not at 0.1 x the wrist's."""
    system = light_wrist().build()
    model, q = system.model, system.q0
    mass = pin.crba(model, model.createData(), q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    kinematics = Kinematics(model, model.createData(), q)
    parts = [t.curvature(kinematics, 0.0) for t in system.resolved[0].tasks]
    B = system.resolved[0].damping_at(kinematics)
    inverse = np.linalg.inv(np.linalg.cholesky(mass))
    values, vectors = np.linalg.eigh(inverse @ sum(parts) @ inverse.T)
    phi = inverse.T @ vectors
    omega = np.sqrt(np.maximum(values, 0.0))
    spring = omega > 1e-6 * omega.max()
    owner = np.argmax([[p @ K @ p for K in parts] for p in phi.T], axis=1)
    tops = {g: omega[spring & (owner == g)].max() for g in set(owner[spring])}
    assert tops[1] > 10 * tops[0]  # the wrist's rotation far faster than the hand's translation
    want = np.where(
        spring, np.maximum(omega, [SPRING_FLOOR * tops.get(g, 0.0) for g in owner]), 0.5 * omega.max()
    )
    assert np.allclose(np.diag(phi.T @ B @ phi), 2.0 * want, rtol=1e-7, atol=1e-9 * want.max())
    slowest = np.argmin(np.where(spring, omega, np.inf))
    assert owner[slowest] == 0 and 0.1 * omega.max() > omega[slowest]  # the floor of all overdamped it


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_the_compiled_loop_floors_each_task_as_the_python_loop(integrator):
    if not native.available():
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")
    system = light_wrist().build()
    python, compiled = runs_agree(system, duration=0.3, dt=5e-4, integrator=integrator)
    assert compiled.meta["backend"] == "native" and np.ptp(python.q, axis=0).max() > 1e-2
