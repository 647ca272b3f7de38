"""Closed-loop simulation with Pinocchio's forward dynamics (ABA), headless.

State: configuration q, velocity v and the multiplier's s (eq. (19)), integrated together at
a fixed step dt, by semi-implicit Euler (default: ``v += a dt; q = integrate(q, v dt)``) or RK4
on the joint manifold. Every recorded sample holds the state, the torque applied from it, the
virtual end-effectors, and the energy function H = V + E + n lambda Q, eq. (11), with
V = 1/2 v^T M v (12) and E the task-spring energy (13).

Where it can, the whole loop runs compiled (:mod:`virtualarm_pin.native`, the same steps in
C++, writing into the same arrays); the Python loop below is the reference it is tested against.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin import native
from virtualarm_pin.exceptions import ParameterError, SimulationDiverged, StabilityWarning, StepFailed
from virtualarm_pin.result import Result
from virtualarm_pin.system import VirtualArmSystem

INTEGRATORS = ("semi_implicit_euler", "rk4")
#: "auto": the compiled loop where it can run (native.py), else Python; or force one of them.
BACKENDS = ("auto", "native", "python")

#: Warn when dt * rho(M^-1 B) exceeds this (explicit integration diverges at 2).
STABILITY_MARGIN = 1.0

Progress = Callable[[float, float], None]
#: ``source(step, t, q, v, lam) -> (tau, delta, alive)``: torques computed elsewhere (nodes).
TorqueSource = Callable[
    [int, float, np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]
]


@dataclass(frozen=True)
class StepCheck:
    """Stability of the explicit damping at the start posture.

    Attributes:
        rho: largest eigenvalue of M(theta)^-1 B [1/s].
        product: dt * rho [-] (must stay well below 2).
        safe_dt: the step that gives dt * rho = 0.5 [s].

    """

    rho: float
    product: float
    safe_dt: float


def check_step(system: VirtualArmSystem, dt: float) -> StepCheck:
    """Dt * rho(M^-1 B) at the start posture, B the summed damping of all arms."""
    model = system.model
    data = model.createData()
    mass = pin.crba(model, data, system.q0)
    mass = np.triu(mass) + np.triu(mass, 1).T
    damping = np.sum([g.damping for g in system.gains], axis=0)
    rho = float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(mass, np.diag(damping))))))
    return StepCheck(rho=rho, product=dt * rho, safe_dt=0.5 / rho if rho > 0 else np.inf)


def simulate(
    system: VirtualArmSystem,
    *,
    duration: float,
    dt: float = 1e-3,
    integrator: str = "semi_implicit_euler",
    record_every: int = 1,
    backend: str = "auto",
    progress: Progress | None = None,
    meta: dict[str, object] | None = None,
    torques: TorqueSource | None = None,
) -> Result:
    """Run the closed loop from the system's start posture, at rest.

    Args:
        system: robot, arms, potential and multiplier.
        duration: simulated time [s].
        dt: the fixed step [s].
        integrator: "semi_implicit_euler" or "rk4".
        record_every: keep every k-th step (the last state is always kept); the dynamics
            do not change.
        backend: "auto" (the compiled loop of :mod:`virtualarm_pin.native` where it can run,
            else Python), "native" (fail if it cannot) or "python" (the reference path). The
            result's meta says which ran.
        progress: called as ``progress(t, duration)`` about a hundred times.
        meta: extra entries for the result's ``meta`` (e.g. the scenario).
        torques: where tau and delta come from instead of the in-process controller (the
            subsystem nodes); the result then records which arms contributed (``alive``).

    Raises:
        ParameterError: dt, duration, record_every, integrator or backend out of range, or
            "native" asked for where it cannot run.
        SimulationDiverged: a non-finite value appeared; its ``result`` keeps the samples
            up to the last finite state.

    """
    if not np.isfinite(dt) or dt <= 0:
        raise ParameterError("sim.dt", f"must be positive and finite [s], got {dt}")
    if not np.isfinite(duration) or duration <= 0:
        raise ParameterError("sim.duration", f"must be positive and finite [s], got {duration}")
    if dt > duration:
        raise ParameterError("sim.dt", f"dt = {dt} s is longer than the duration {duration} s")
    if integrator not in INTEGRATORS:
        raise ParameterError(
            "sim.integrator", f"unknown integrator {integrator!r}; valid: {', '.join(INTEGRATORS)}"
        )
    if torques is not None and integrator != "semi_implicit_euler":
        raise ParameterError("sim.integrator", "subsystem nodes run with semi_implicit_euler only")
    if int(record_every) != record_every or record_every < 1:
        raise ParameterError("sim.record_every", f"must be a whole number >= 1, got {record_every}")
    loop = _native_loop(system, backend)
    check = check_step(system, dt)
    if check.product > STABILITY_MARGIN:
        warnings.warn(
            f"dt = {dt:g} s with this damping gives dt*rho(M^-1 B) = {check.product:.3g} at the "
            f"start posture (rho = {check.rho:.4g} 1/s; explicit integration diverges at 2): "
            f"use dt <= {check.safe_dt:.3g} s",
            StabilityWarning,
            stacklevel=2,
        )

    model = system.model
    data = model.createData()
    controller = system.controller()
    multiplier = system.multiplier
    n = system.n_arms
    steps = max(1, round(duration / dt))
    samples = steps // record_every + (1 if steps % record_every else 0) + 1
    m = model.nv
    rec = {
        "t": np.empty(samples),
        "q": np.empty((samples, m)),
        "v": np.empty((samples, m)),
        "tau": np.empty((samples, m)),
        "X": np.empty((samples, n, 3)),
        "H": np.empty(samples),
        "V": np.empty(samples),
        "E": np.empty(samples),
        "lam": np.empty(samples),
        "Q": np.empty(samples),
        "manipulability": np.empty(samples),
        "E_arms": np.empty((samples, n)),
        "alive": np.ones((samples, n), dtype=bool),
    }
    state: dict[str, Any] = {"step": 0, "alive": np.ones(n, dtype=bool)}
    targets = np.array([g.target for g in system.gains])

    def dynamics(q: np.ndarray, v: np.ndarray, s: float):
        lam = multiplier.value(s)
        out = controller.evaluate(q, v, lam)
        if torques is not None:
            tau, delta, state["alive"] = torques(state["step"], state["step"] * dt, q, v, lam)
            out = dataclasses.replace(out, tau=tau, delta=delta)
        accel = pin.aba(model, data, q, v, out.tau)
        s_rate = multiplier.rate(s, float(np.linalg.norm(out.delta)), out.Q)
        return out, accel, s_rate, lam

    def record(k: int, t: float, q: np.ndarray, v: np.ndarray, out, lam: float) -> None:
        kinetic = pin.computeKineticEnergy(model, data, q, v)  # (12)
        rec["t"][k] = t
        rec["q"][k] = system.robot.to_angles(q)
        rec["v"][k] = v
        rec["tau"][k] = out.tau
        rec["X"][k] = out.X
        rec["V"][k] = kinetic
        rec["E"][k] = out.E
        rec["E_arms"][k] = out.E_arms
        rec["alive"][k] = state["alive"]
        rec["lam"][k] = lam
        rec["Q"][k] = out.Q
        rec["manipulability"][k] = out.manipulability
        rec["H"][k] = kinetic + out.E + n * lam * out.Q  # (11)

    def finish(count: int, wall: float, status: str) -> Result:
        arrays = {key: value[:count].copy() for key, value in rec.items()}
        continuous = system.robot.continuous
        if continuous.any():
            arrays["q"][:, continuous] = np.unwrap(arrays["q"][:, continuous], axis=0)
        arrays["X_target"] = np.broadcast_to(targets, (count, n, 3)).copy()
        info = {
            "robot": system.robot.source,
            "tip": system.robot.tip,
            "urdf_text": system.robot.urdf_text,
            "locked": system.robot.locked,
            "dt": dt,
            "duration": duration,
            "integrator": integrator,
            "record_every": record_every,
            "potential": system.potential.kind,
            "maximize": system.potential.maximize,
            "gravity": model.gravity.linear.tolist(),
            "actual": system.actual,
            "status": status,
            "backend": "python" if loop is None else "native",
            "wall_s": wall,
            **(meta or {}),
        }
        return Result(
            arrays=arrays,
            arm_names=tuple(g.name for g in system.gains),
            joint_names=system.robot.joint_names,
            axes=tuple(a.axes for a in system.arms),
            meta=info,
        )

    q, v, s = system.q0.copy(), np.zeros(m), float(multiplier.s0)
    start = time.perf_counter()
    report_every = max(1, steps // 100)
    if loop is not None:  # the whole run in compiled code (with nodes: all but their torques)
        try:
            count, bad_step = loop.run(
                q,
                s,
                steps,
                dt,
                integrator == "rk4",
                record_every,
                rec,
                progress,
                report_every,
                duration,
                torques,
            )
        except StepFailed as exc:
            exc.result = finish(loop.samples, time.perf_counter() - start, "stopped")
            raise
        result = finish(count, time.perf_counter() - start, "ok" if bad_step < 0 else "diverged")
        if bad_step >= 0:
            raise SimulationDiverged(_diverged(bad_step, dt, check), result)
        return result
    k = 0
    out, accel, s_rate, lam = dynamics(q, v, s)
    record(0, 0.0, q, v, out, lam)
    for step in range(1, steps + 1):
        state["step"] = step
        if integrator == "semi_implicit_euler":
            v = v + accel * dt
            q = pin.integrate(model, q, v * dt)
            s = s + s_rate * dt
        else:
            q, v, s = _rk4(model, dynamics, q, v, s, accel, s_rate, dt)
        if not math.isfinite(float(v @ v) + float(q @ q) + s):  # any NaN or inf in the state
            raise SimulationDiverged(
                _diverged(step, dt, check), finish(k + 1, time.perf_counter() - start, "diverged")
            )
        try:
            out, accel, s_rate, lam = dynamics(q, v, s)
        except StepFailed as exc:
            exc.result = finish(k + 1, time.perf_counter() - start, "stopped")
            raise
        if step % record_every == 0 or step == steps:
            k += 1
            record(k, step * dt, q, v, out, lam)
        if progress is not None and step % report_every == 0:
            progress(step * dt, duration)
    return finish(k + 1, time.perf_counter() - start, "ok")


def _diverged(step: int, dt: float, check: StepCheck) -> str:
    return (
        f"the run diverged at t = {step * dt:.6g} s (step {step}): non-finite state; "
        f"dt*rho(M^-1 B) at the start was {check.product:.3g}"
    )


def _native_loop(system: VirtualArmSystem, backend: str) -> Any | None:
    """The compiled loop to run, or None for the Python path."""
    if backend not in BACKENDS:
        raise ParameterError("sim.backend", f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "python":
        return None
    loop = native.compile_loop(system)
    if loop is None and backend == "native":
        reason = native.why_unsupported(system) or "its check failed"
        raise ParameterError("sim.backend", f"the compiled loop cannot run: {reason}")
    return loop


def _rk4(
    model: pin.Model, dynamics, q: np.ndarray, v: np.ndarray, s: float, a1: np.ndarray, r1: float, dt: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """One classical RK4 step on (q, v, s), with q moved on the joint manifold."""
    v1 = v
    q2 = pin.integrate(model, q, v1 * dt / 2)
    v2 = v + a1 * dt / 2
    _, a2, r2, _ = dynamics(q2, v2, s + r1 * dt / 2)
    q3 = pin.integrate(model, q, v2 * dt / 2)
    v3 = v + a2 * dt / 2
    _, a3, r3, _ = dynamics(q3, v3, s + r2 * dt / 2)
    q4 = pin.integrate(model, q, v3 * dt)
    v4 = v + a3 * dt
    _, a4, r4, _ = dynamics(q4, v4, s + r3 * dt)
    q_next = pin.integrate(model, q, (v1 + 2 * v2 + 2 * v3 + v4) * dt / 6)
    v_next = v + (a1 + 2 * a2 + 2 * a3 + a4) * dt / 6
    s_next = s + (r1 + 2 * r2 + 2 * r3 + r4) * dt / 6
    return q_next, v_next, s_next
