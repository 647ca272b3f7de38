"""Closed-loop simulation with Pinocchio's forward dynamics (ABA), headless.

State: configuration q, velocity v and the multiplier's s (eq. (19)), integrated together at
a fixed step dt by an integrator of :mod:`virtualarm_pin.sim.integrators`. Every recorded sample
(:mod:`virtualarm_pin.io.record`) holds the state, the torque applied from it, the virtual
end-effectors, and the energy function H = V + E + n lambda Q, eq. (11), with V = 1/2 v^T M v
(12) and E the task-spring energy (13).

Where it can, the whole loop runs compiled (:mod:`virtualarm_pin.native`: the same steps in
C++, writing into the same arrays); the Python loop here is the reference it is tested against.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

import virtualarm_pin.native as native
from virtualarm_pin.config import SimConfig
from virtualarm_pin.controller import Controller
from virtualarm_pin.exceptions import (
    ClampFedEnergy,
    Interrupted,
    ParameterError,
    SimulationDiverged,
    StabilityWarning,
    StepFailed,
)
from virtualarm_pin.io.record import EnergyWatch, Recorder
from virtualarm_pin.io.result import Result
from virtualarm_pin.law.actuators import Actuators
from virtualarm_pin.law.clamps import TorqueLimiter, counts_meta
from virtualarm_pin.law.subsystem import ControlOutput
from virtualarm_pin.law.tank import TargetClock
from virtualarm_pin.sim.gain import check_springs, fit_gain
from virtualarm_pin.sim.integrators import INTEGRATORS
from virtualarm_pin.sim.outcome import recorded_result
from virtualarm_pin.sim.rate_limit import fed_message, limit_of, warn_if_below
from virtualarm_pin.sim.stability import check_step
from virtualarm_pin.system import VirtualArmSystem

Progress = Callable[[float, float], None]
#: ``source(step, t, q, v, lam) -> (tau, delta, alive)``: torques computed elsewhere (nodes).
#: ``torques(step, t, q, v, lam, law)`` -> (tau, delta, alive): ``law`` is (tau, delta) of the
#: in-process law at that state (computed for H anyway), which the plant holds the nodes' sum to.
TorqueSource = Callable[
    [int, float, np.ndarray, np.ndarray, float, tuple[np.ndarray, np.ndarray]],
    tuple[np.ndarray, np.ndarray, np.ndarray],
]


def _check_config(system: VirtualArmSystem, config: SimConfig, *, nodes: bool) -> None:
    """Refuse what does not run together (ParameterError): RK4 with the velocity brake or nodes."""
    if system.limits.velocity and config.integrator != "semi_implicit_euler":
        raise ParameterError(
            "limits.velocity",
            f"the velocity brake holds a semi_implicit_euler step, not {config.integrator}'s: set "
            'sim.integrator = "semi_implicit_euler", or velocity = false',
        )
    if nodes:
        _check_nodes_config(config)


def _check_nodes_config(config: SimConfig) -> None:
    """Refuse what subsystem nodes do not run (ParameterError): RK4, the MuJoCo plant."""
    if config.integrator != "semi_implicit_euler":
        raise ParameterError("sim.integrator", "subsystem nodes run with semi_implicit_euler only")
    if config.plant != "pinocchio":
        raise ParameterError("sim.plant", "subsystem nodes run on the pinocchio plant only")


def _loop_or_controller(system: VirtualArmSystem, config: SimConfig) -> tuple[Any, Controller | None, str]:
    """(the compiled loop or None, the step API's controller for MuJoCo or None, why Python runs)."""
    if config.plant == "mujoco":
        from virtualarm_pin.plants import mujoco as mujoco_plant

        mujoco_plant.load_mujoco()  # a clear error before anything else when it is missing
        ctrl = Controller(system, backend=config.backend, tank=system.tank_spec())
        return None, ctrl, ctrl.backend_reason
    loop, why_python = _native_loop(system, config)
    return loop, None, why_python


def simulate(
    system: VirtualArmSystem,
    *,
    config: SimConfig | None = None,
    duration: float | None = None,
    dt: float | None = None,
    integrator: str | None = None,
    record_every: int | None = None,
    backend: str | None = None,
    progress: Progress | None = None,
    meta: dict[str, object] | None = None,
    torques: TorqueSource | None = None,
) -> Result:
    """Run the closed loop from the system's start posture, at rest.

    Args:
        system: robot, arms, potential and multiplier.
        config: how to simulate (:class:`~virtualarm_pin.config.SimConfig`); the keywords
            below override its fields.
        duration: simulated time [s].
        dt: the fixed step [s].
        integrator: "semi_implicit_euler" or "rk4".
        record_every: keep every k-th step (the last state is always kept); the dynamics
            do not change.
        backend: "auto" (the compiled loop of :mod:`virtualarm_pin.native` where it can run,
            else Python), "native" (fail if it cannot) or "python" (the reference path). The
            result's meta says which ran, and why.
        progress: called as ``progress(t, duration)`` about a hundred times.
        meta: extra entries for the result's ``meta`` (e.g. the scenario).
        torques: where tau and delta come from instead of the in-process controller (the
            subsystem nodes); the result then records which arms contributed (``alive``).

    Raises:
        ParameterError: a setting out of range, or "native" asked for where it cannot run.
        SimulationDiverged: a non-finite value appeared; its ``result`` keeps the samples
            up to the last finite state.
        ClampFedEnergy: the torque-rate clamp fed the loop more than H(0) (docs/limits.md);
            its ``result`` keeps the samples up to then.
        Interrupted: KeyboardInterrupt (Ctrl-C) during the run; its ``result`` keeps the samples.

    """
    config = (config or SimConfig()).replace(
        duration=duration, dt=dt, integrator=integrator, record_every=record_every, backend=backend
    )
    _check_config(system, config, nodes=torques is not None)
    fit_gain(system, config.dt, config.integrator)  # a chosen gain within what dt allows
    named = check_springs(system, config.dt, config.integrator)  # an arm stiffer than dt allows
    loop, ctrl, why_python = _loop_or_controller(system, config)
    _warn_if_unstable(system, config, named=bool(named))
    model = system.model
    recorder = Recorder(config.samples, nq=model.nq, m=model.nv, n=system.n_arms)
    watch = EnergyWatch()
    actuators = system.actuators()  # the Python loop's clamp and brake (the others keep their own)
    clamp = _Clamp(system, ctrl, loop, actuators.limiter)

    def finish(count: int, wall: float, status: str) -> Result:
        backend = ctrl.backend if ctrl is not None else ("python" if loop is None else "native")
        arrays, clamps = recorder.finish(count, system.robot), clamp.meta()
        return recorded_result(
            system,
            config,
            arrays,
            status=status,
            backend=backend,
            why_python=why_python,
            wall=wall,
            watch=watch,
            clamps=clamps,
            meta=meta,
        )

    start = time.perf_counter()
    try:
        count, bad_step = _run(system, config, (ctrl, loop, actuators), recorder, progress, torques, watch)
    except StepFailed as exc:
        samples = loop.samples if loop is not None else recorder.count
        exc.result = finish(samples, time.perf_counter() - start, "stopped")
        raise
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM where the caller turns it into one (the CLI)
        samples = loop.samples if loop is not None else recorder.count
        partial = finish(samples, time.perf_counter() - start, "interrupted")
        when = float(partial.t[-1]) if samples else 0.0
        raise Interrupted(f"interrupted at t = {when:.6g} s", partial) from None
    work = clamp.work()
    fed = bad_step >= 0 and work > abs(watch.start)
    result = finish(
        count, time.perf_counter() - start, "ok" if bad_step < 0 else "stopped" if fed else "diverged"
    )
    _raise_if_stopped(system, config, bad_step, work, watch.start, result)
    return result


def _run(
    system: VirtualArmSystem,
    config: SimConfig,
    law: tuple[Controller | None, Any, Actuators],
    recorder: Recorder,
    progress: Progress | None,
    torques: TorqueSource | None,
    watch: EnergyWatch,
) -> tuple[int, int]:
    """The run on whichever loop ``law`` holds: (samples written, the step that failed or -1).

    ``law``: the step API's controller (MuJoCo steps the robot), else the compiled loop (the
    whole run in compiled code; with nodes, all but their torques), else the Python loop with its
    torque clamp and velocity brake.
    """
    ctrl, loop, actuators = law
    report_every = max(1, config.steps // 100)
    if ctrl is not None:
        from virtualarm_pin.plants import mujoco as mujoco_plant

        return mujoco_plant.run(system, config, ctrl, recorder, progress, report_every, watch)
    if loop is not None:
        try:
            return loop.run(system.q0, recorder.arrays, progress, report_every, torques)
        finally:
            watch.start, watch.max_rise, watch.cumulative, watch.worst_step, watch.worst_q = loop.rises
            tank = system.tank_spec()
            if tank.cap > 0:
                watch.tank, (watch.tank_lowest, watch.tank_lowest_step) = tank, loop.tank_low
    return _python_loop(system, config, recorder, progress, report_every, torques, watch, actuators)


def clamp_meta(system: VirtualArmSystem, ctrl: Controller) -> dict[str, Any]:
    """Per joint, on how many steps each clamp of ``ctrl`` acted, and the rate clamp's work [J]."""
    return _Clamp(system, ctrl, None, None).meta()


def _raise_if_stopped(
    system: VirtualArmSystem, config: SimConfig, bad_step: int, work: float, start: float, result: Result
) -> None:
    """The run's end where it did not end well: the rate clamp fed it more than H(0), or it diverged."""
    if bad_step < 0:
        return
    if work > abs(start):
        raise ClampFedEnergy(fed_message(system, config.dt, config.duration, bad_step, work, start), result)
    raise SimulationDiverged(_diverged(system, config, bad_step, result), result)


@dataclasses.dataclass(frozen=True)
class _Clamp:
    """The torque clamp of whichever loop runs (MuJoCo's controller, the compiled loop, the Python one)."""

    system: VirtualArmSystem
    ctrl: Controller | None
    loop: Any
    limiter: TorqueLimiter | None

    def meta(self) -> dict[str, Any]:
        """Per joint, on how many steps each clamp acted, and the rate clamp's work [J]."""
        if not self.system.limits.clamps:
            return {}
        if self.ctrl is not None:
            out: dict[str, Any] = self.ctrl.clamp_counts()
        elif self.loop is not None:
            out = counts_meta(*self.loop.clamp_counts())
        else:
            out = counts_meta(*self.limiter.counts) if self.limiter is not None else {}
        if limit_of(self.system) is not None:
            out["clamp_rate_work_J"] = self.work()
        return out

    def work(self) -> float:
        """The energy the rate clamp has fed into the loop [J]."""
        if self.ctrl is not None:
            return self.ctrl.clamp_work
        if self.loop is not None:
            return float(self.loop.clamp_work)
        return self.limiter.rate_work if self.limiter is not None else 0.0


def _warn_if_unstable(system: VirtualArmSystem, config: SimConfig, *, named: bool = False) -> None:
    """A StabilityWarning where dt or the torque-rate limit do not suit the loop at the start posture.

    ``named``: an arm's springs were named as the cause already (:func:`check_springs`, which
    gives the same check and its dt): not said twice.
    """
    check = check_step(system, config.dt, integrator=config.integrator)
    if not check.ok and not named:
        warnings.warn(
            f"dt = {config.dt:g} s is too long for this loop at the start posture: {check.describe()}; "
            f"use dt <= {check.safe_dt:.3g} s",
            StabilityWarning,
            stacklevel=3,
        )
    warn_if_below(system, config.dt, config.duration)


def _python_loop(
    system: VirtualArmSystem,
    config: SimConfig,
    recorder: Recorder,
    progress: Progress | None,
    report_every: int,
    torques: TorqueSource | None,
    watch: EnergyWatch,
    actuators: Actuators,
) -> tuple[int, int]:
    """The reference loop; returns (samples written, step at which the state became non-finite or -1)."""
    loop = _Reference(system, config, recorder, torques, watch, actuators)
    model, dt = system.model, config.dt
    step_of = INTEGRATORS[config.integrator]
    q, v, s = system.q0.copy(), np.zeros(model.nv), float(system.multiplier.s0)
    accel, s_rate = loop.dynamics(0.0, q, v, s)
    loop.record(0, q, v, loop.watch_step(q))
    k = 0
    for step in range(1, config.steps + 1):
        loop.new_step = False
        q, v, s = step_of(model, loop.dynamics, (step - 1) * dt, q, v, s, accel, s_rate, dt)
        if not math.isfinite(float(v @ v) + float(q @ q) + s):  # any NaN or inf in the state
            return k + 1, step
        loop.step, loop.new_step = step, True
        loop.clock.tick(step)
        accel, s_rate = loop.dynamics(step * dt, q, v, s)
        kinetic = loop.watch_step(q)
        limiter = actuators.limiter
        fed = limiter is not None and limiter.rate_work > abs(watch.start)  # more than H(0): stop
        if step % config.record_every == 0 or step == config.steps or fed:
            k += 1
            loop.record(k, q, v, kinetic)
        if fed:
            return k + 1, step
        if progress is not None and step % report_every == 0:
            progress(step * dt, config.duration)
    return k + 1, -1


class _Reference:
    """The reference loop's law at each state: its evaluation, H and the tank, the record.

    ``step``: the step whose state is evaluated; ``new_step``: the evaluation at a step's start
    (not an RK4 stage), where the clamp moves on; ``clock``: the moving targets' (law/tank.py).
    """

    def __init__(
        self,
        system: VirtualArmSystem,
        config: SimConfig,
        recorder: Recorder,
        torques: TorqueSource | None,
        watch: EnergyWatch,
        actuators: Actuators,
    ) -> None:
        self.system, self.config, self.recorder, self.torques = system, config, recorder, torques
        self.watch, self.actuators = watch, actuators
        self.data = system.model.createData()
        self.controller = system.subsystem_sum()
        self.alive = np.ones(system.n_arms, dtype=bool)
        self.plant_gravity = system.gravity_compensation == "plant"  # the plant adds g(theta) to tau
        self.step, self.new_step = 0, True
        self.tank = system.tank()
        self.clock = TargetClock(self.tank, config.dt)
        self.out: ControlOutput | None = None
        self.lam = 0.0

    def dynamics(self, t: float, q: np.ndarray, v: np.ndarray, s: float) -> tuple[np.ndarray, float]:
        """(theta_ddot, s_dot) at (q, v, s), time t [s]: the law, the nodes' torques, the actuators, ABA."""
        model, config, multiplier = self.system.model, self.config, self.system.multiplier
        lam = multiplier.value(s)
        out = self.controller.evaluate(q, v, lam, self.clock.at(t), self.clock.pace)
        if self.torques is not None:
            law = (out.tau, out.delta)
            tau, delta, self.alive = self.torques(self.step, self.step * config.dt, q, v, lam, law)
            out = dataclasses.replace(out, tau=tau, delta=delta)
        if self.actuators.on:  # the clamps and the brake act on what the motors give
            tau = self.actuators.apply(out.tau, q, v, config.dt, self.new_step)
            out = dataclasses.replace(out, tau=tau)
        motor = (
            out.tau + pin.computeGeneralizedGravity(model, self.data, q) if self.plant_gravity else out.tau
        )
        self.out, self.lam = out, lam
        return pin.aba(model, self.data, q, v, motor), multiplier.rate(
            s, float(np.linalg.norm(out.delta)), out.Q
        )

    def watch_step(self, q: np.ndarray) -> float:
        """V [J] at the state just evaluated, and H there into the watch and the tank."""
        # (12): dynamics()' ABA left the bodies' velocities in data, as the forward kinematics of
        # computeKineticEnergy(model, data, q, v) would
        kinetic = pin.computeKineticEnergy(self.system.model, self.data)
        H = self.out.energy(kinetic, self.lam)  # type: ignore[union-attr]  # (11) + U, at every step
        self.watch.add(H, q)
        if self.tank is not None:  # its rise paid from the tank (law/tank.py)
            self.tank.account(H)
            self.watch.tank_level(self.tank)
        return kinetic

    def record(self, k: int, q: np.ndarray, v: np.ndarray, kinetic: float) -> None:
        """Sample ``k``: the state just evaluated, V = ``kinetic`` [J]."""
        self.recorder.write_output(
            k,
            t=self.step * self.config.dt,
            q=q,
            v=v,
            out=self.out,
            lam=self.lam,
            kinetic=kinetic,
            alive=self.alive,
            tank=float("nan") if self.tank is None else self.tank.level,
            clock=self.clock.clock,
        )


def _diverged(system: VirtualArmSystem, config: SimConfig, step: int, result: Result) -> str:
    """What went wrong: the step check at the last finite state, naming the springs or the damping."""
    last = system.robot.to_q(result.q[-1])
    check, where = (
        check_step(system, config.dt, q=last, integrator=config.integrator),
        "the last recorded state",
    )
    if check.ok:  # fine there: the start posture's check may have warned
        start = check_step(system, config.dt, integrator=config.integrator)
        if not start.ok:
            check, where = start, "the start posture"
    head = f"the run diverged at t = {step * config.dt:.6g} s (step {step}): non-finite state; "
    if not check.ok and check.safe_dt > 0 and np.isfinite(check.safe_dt):
        return head + f"at {where} {check.describe()}: use dt <= {check.safe_dt:.3g} s"
    if not check.ok:  # no step holds it (the state, or a gain, out of any scale): no dt to advise
        return (
            head
            + f"at {where} {check.describe()}: no step holds it (a target, a gain or a mass out of scale?)"
        )
    return head + _not_the_step(system, config, check.safe_dt, result)


def _not_the_step(system: VirtualArmSystem, config: SimConfig, safe: float, result: Result) -> str:
    """Why a run diverged that the step check passes: not dt, but what the last state asked for."""
    speed, torque = float(np.abs(result.v[-1]).max()), float(np.abs(result.tau[-1]).max())
    far = "; ".join(
        f"arm {name!r}'s target is {over:.3g} m beyond its reach (a target in mm, or another unit?)"
        for name, (over, _) in system.beyond_reach.items()
    )
    return (
        f"dt = {config.dt:g} s passes the step check (the linearised loop is stable up to {safe:.3g} s), "
        f"so the step is not the cause: the last recorded state moved joints at up to {speed:.3g} rad/s "
        f"under up to {torque:.3g} N m"
        + (f"; {far}" if far else " (a target, a gain or a mass far out of scale?)")
    )


def _native_loop(system: VirtualArmSystem, config: SimConfig) -> tuple[Any | None, str]:
    """The compiled loop to run and "", or None and why the Python path runs."""
    if config.backend == "python":
        return None, "asked for (backend = python)"
    loop, reason = native.compile_loop(system, config)
    if loop is None and config.backend == "native":
        raise ParameterError("sim.backend", f"the compiled loop cannot run: {reason}")
    return loop, reason
