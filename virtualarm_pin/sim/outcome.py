"""What a run's result says of it: its meta (docs/results.md) and whether H certifies it.

:func:`recorded_result` puts a run's recorded arrays and its meta together (``simulate``'s and
the live session's): the robot, the settings, what the kinds report of the system, how the run
went, H over the steps and the clamps' counts, and the certificate: H is one where nothing puts
energy in (no maximised potential, no moving target, no clamp acting), else the reasons why not;
where an energy tank ran (:mod:`~virtualarm_pin.law.tank`), H + T is, while T stays >= 0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from virtualarm_pin.config import SimConfig
from virtualarm_pin.io.record import TANK_FIELDS, EnergyWatch
from virtualarm_pin.io.result import Result
from virtualarm_pin.law.subsystem import REPORTS, TERM_KINDS
from virtualarm_pin.sim.replayed_step import replayed_safe_dt
from virtualarm_pin.sim.stability import RISE_TOLERANCE, check_step, stiffest_term
from virtualarm_pin.system import VirtualArmSystem


def recorded_result(
    system: VirtualArmSystem,
    config: SimConfig,
    arrays: dict[str, np.ndarray],
    *,
    status: str = "ok",
    backend: str,
    why_python: str,
    wall: float,
    watch: EnergyWatch,
    clamps: dict[str, Any],
    not_certified: Sequence[str] = (),
    meta: dict[str, object] | None = None,
) -> Result:
    """The result of a run's recorded arrays, with its meta (``simulate``'s, the live session's).

    ``watch`` is H over the recorded steps, ``clamps`` the clamps' counts (:func:`clamp_meta`);
    ``not_certified`` adds the reasons H is no certificate that the system does not know (a
    target or an obstacle moved by hand).
    """
    info = _run_meta(system, config, status=status, backend=backend, why_python=why_python, wall=wall)
    info |= watch.meta() | clamps
    info |= _certificate(system, info)
    info |= _measured(system, config, watch, info["certified"], arrays=arrays)
    late = _not_arrived(arrays, info.get("certified_from_s")) or _rise_since_arrival(
        config, arrays, info.get("certified_from_s")
    )
    if late is not None:  # not certified from the arrival on either
        info.pop("certified_from_s")
        info["not_certified_because"] = [*info["not_certified_because"], late]
    if watch.tank is None:  # no tank ran: no level to keep, the clock is t
        for name in TANK_FIELDS:
            arrays.pop(name, None)
    elif len(arrays["t"]):
        info["tank_clock_lag_s"] = float(arrays["t"][-1] - arrays["clock"][-1])
    if not_certified and watch.tank is None:  # (with a tank, it paid for what was moved by hand)
        info["certified"] = False
        info["not_certified_because"] = [*info["not_certified_because"], *not_certified]
        info.pop("certified_from_s", None)
    faults: Any = (meta or {}).get("node_faults") or {"count": 0}
    if faults["count"]:  # a node's command refused: what moved the arm is not the law (distributed/plant.py)
        info["certified"] = False
        info["not_certified_because"] = [
            *info["not_certified_because"],
            f"{faults['count']} node command(s) refused, the first: {faults['named'][0]}",
        ]
        info.pop("certified_from_s", None)
    return _result(system, arrays, info | (meta or {}))


def _run_meta(
    system: VirtualArmSystem, config: SimConfig, *, status: str, backend: str, why_python: str, wall: float
) -> dict[str, Any]:
    """The result's meta (docs/results.md): the robot, the settings, how the run went [s]."""
    robot = system.robot
    return {
        "robot": robot.source,
        "tip": robot.tip,
        **({"tips": list(robot.tips)} if len(robot.tips) > 1 else {}),
        **({"fixed_base": True} if robot.fixed_base else {}),
        "urdf_text": robot.urdf_text,
        "mjcf_path": robot.mjcf_path,
        "locked": robot.locked,
        "joint_limits": [
            [float(lo), float(hi)] if np.isfinite(lo) and np.isfinite(hi) else None
            for lo, hi in zip(*robot.limits())
        ],
        "limits": dataclasses.asdict(system.limits),
        **{key: value for kind in REPORTS for key, value in kind.meta(system).items()},
        **dataclasses.asdict(config),
        "potential": system.potential.kind,
        "maximize": system.potential.maximize,
        "gravity": system.model.gravity.linear.tolist(),
        "actual": system.actual,
        "status": status,
        "backend": backend,
        "backend_reason": why_python,
        "wall_s": wall,
        "out_of_reach_m": {name: over for name, (over, _) in system.beyond_reach.items()},
        "approaches": _approaches(system),
    }


def _certificate(system: VirtualArmSystem, info: dict[str, Any]) -> dict[str, Any]:
    """Whether H is a certificate of the run, and if not, why (a maximised Q, a moving target, a clamp).

    Where an energy tank ran (``tank_initial_J`` in ``info``), it pays for the moving targets and
    guards and the clamps: they are no reason then (whether it held is measured, :func:`_measured`).
    """
    tank = info.get("tank_initial_J") is not None
    clamped = not tank and any(sum(info.get(k, [])) for k in ("clamp_effort_steps", "clamp_rate_steps"))
    moving = [t for a in system.resolved for t in a.tasks if t.moving]
    arrivals = [getattr(t, "arrival", None) for t in moving]
    approach = bool(moving) and all(a is not None for a in arrivals)  # planned targets only
    moves = f"an approach moves a target until t = {max(arrivals):.4g} s" if approach else "a target moves"  # type: ignore[type-var]
    others = {t.moving_reason for a in system.resolved for t in a.terms if t.moving and t not in a.tasks}
    if tank:
        moving, others = [], set()
    why = [
        reason
        for reason, found in (
            ("the potential is maximised", system.potential.maximize),
            (moves, bool(moving)),
            *((reason, True) for reason in sorted(others)),  # a guard that moves (an obstacle on a path)
            ("a torque clamp acted", clamped),
            ("the run diverged", info.get("status") == "diverged"),
        )
        if found
    ]
    out: dict[str, Any] = {"certified": not why, "not_certified_because": why}
    if approach and len(why) == 1:  # certified from the arrival on
        out["certified_from_s"] = max(arrivals)  # type: ignore[type-var]
    return out


def predicted(system: VirtualArmSystem, config: SimConfig) -> dict[str, Any]:
    """What a run of ``system`` under ``config`` is expected to say of its certificate (``info``).

    The law's assumptions (a maximised potential, moving targets and guards: a clamp's action is
    known only once run) and the step check at the start posture: where dt lets H rise there, the
    run is expected to measure it, and the stiffest term is named.
    """
    spec = system.tank_spec()
    out = _certificate(system, {"tank_initial_J": spec.initial} if spec.cap > 0 else {})
    if spec.cap > 0:
        out["tank"] = spec.describe() + (" (the scenario's)" if spec.given else " (the default rule's)")
    check = check_step(system, config.dt, integrator=config.integrator)
    if not check.ok:
        term, ratio = stiffest_term(system, system.q0)
        out["certified"] = False
        out["not_certified_because"] = [
            *out["not_certified_because"],
            f"dt = {config.dt:g} s is too long at the start posture ({check.describe()}; the "
            f"stiffest term is {term}, dt * lambda_max(B^-1 K) = {config.dt * ratio:.3g}): "
            f"use dt <= {check.safe_dt:.3g} s",
        ]
        out.pop("certified_from_s", None)
    return out


def running(system: VirtualArmSystem, config: SimConfig, watch: EnergyWatch, moved: Sequence[str]) -> str:
    """One line of the certificate so far, for the live page: its assumptions, what was moved, H's rises.

    With the controller's energy tank, what was moved by hand is paid from it: the line says how
    low it went. (The stiffest term is not looked for: the line is made between steps of a paced
    loop.)
    """
    tank = {} if watch.tank is None else {"tank_initial_J": watch.tank.initial}
    why = [*_certificate(system, tank)["not_certified_because"], *([] if tank else moved)]
    why += _measured(system, config, watch, not why, name_term=False).get("not_certified_because", [])
    if why:
        return "not certified: " + "; ".join(why)
    if tank:
        size, lowest = f"{watch.tank.initial:.3g} J", f"{watch.tank_lowest:.3g} J"
        return f"certified so far, with a tank of {size}: its lowest {lowest}, H <= H(0) + {size}"
    scale = abs(watch.start) if watch.start else 1.0
    return f"certified so far: H's largest rise in a step {watch.max_rise / scale:.2g} x H(0)"


def _measured(
    system: VirtualArmSystem,
    config: SimConfig,
    watch: EnergyWatch,
    assumed: bool,
    *,
    name_term: bool = True,
    arrays: dict[str, np.ndarray] | None = None,
) -> dict[str, Any]:
    """What H measured says of the certificate: the worst step's time, and whether it rose too much.

    Where the law's assumptions hold (``assumed``) a single step's rise of H above the tolerance
    (:data:`RISE_TOLERANCE`), or of all its rises together, voids the certificate; the reason
    names the step, the rise and the term stiffest there against the damping (the step check's
    ratio; ``name_term`` False: not looked for) and, where no term explains it, the fastest
    joint at the recorded sample nearest (from ``arrays``).
    """
    tolerance = RISE_TOLERANCE
    scale = abs(watch.start) if watch.start else 1.0
    rise, together = watch.max_rise / scale, watch.cumulative / scale
    when = watch.worst_step * config.dt
    out: dict[str, Any] = {
        "H_rise_tolerance": tolerance,
        "H_worst_step_t": when if watch.worst_step else None,
    }
    if watch.tank is not None:
        return out | _tank_held(config, watch, assumed)
    if not assumed or watch.start != watch.start or (rise <= tolerance and together <= tolerance):
        return out
    why = (
        f"H rose {rise:.3g} x H(0) in one step, at t = {when:.6g} s ({together:.3g} x H(0) in all), "
        f"beyond the tolerance {tolerance:.0e} ({config.integrator} at dt = {config.dt:g} s)"
    )
    if name_term and watch.worst_q is not None and np.all(np.isfinite(watch.worst_q)):
        q = watch.worst_q if len(watch.worst_q) == system.model.nq else system.robot.to_q(watch.worst_q)
        term, ratio = stiffest_term(system, q)
        out["H_worst_step_term"] = term
        why += (
            f"; the stiffest term there: {term}, dt * lambda_max(B^-1 K) = {config.dt * ratio:.3g} "
            "(H can rise beyond 2)"
        )
        if config.dt * ratio < 2 and arrays is not None:
            why += _motion(system, config, arrays, watch.worst_step)
    out |= {"certified": False, "not_certified_because": [why]}
    return out


def _motion(system: VirtualArmSystem, config: SimConfig, arrays: dict[str, np.ndarray], step: int) -> str:
    """Words for a rise no term explains: the fastest joint near ``step``, and the dt the motion needs.

    The fastest joint is that of the recorded sample nearest ``step``; the dt is the one at which
    one step replayed from the run's fastest states does not raise H. The step check linearises
    at a posture at rest; a joint turning a good part of a radian a step (a light wrist) raises H
    through the motion's own terms, which it does not describe; the replayed step does
    (:mod:`~virtualarm_pin.sim.replayed_step`; MuJoCo's integrator is not replayed).
    """
    t, v = arrays["t"], arrays["v"]
    if len(t) == 0:
        return ""
    k = int(np.argmin(np.abs(t - step * config.dt)))
    j = int(np.argmax(np.abs(v[k])))
    speed = float(abs(v[k, j]))
    safe = (
        replayed_safe_dt(system, config.integrator, config.dt, arrays, step)
        if config.plant == "pinocchio"
        else None
    )
    advice = (
        f"use dt <= {safe:.3g} s: one step replayed from the run's fastest states does not raise H there"
        if safe is not None
        else "a shorter dt keeps H from rising"
    )
    return (
        f", so no term explains it: the motion does ({system.robot.joint_names[j]} at {speed:.3g} rad/s, "
        f"{speed * config.dt:.2g} rad a step, beyond what the check's linearisation at rest describes; "
        f"{advice})"
    )


def _tank_held(config: SimConfig, watch: EnergyWatch, assumed: bool) -> dict[str, Any]:
    """What the tank says of the certificate: H + T never rose, so T >= 0 bounds H by H(0) + T(0).

    T < 0 beyond the rise tolerance (of |H(0)|, or of T(0) where larger) means the tank ran dry:
    something put in more than it held before the valve closed, and the bound is void.
    """
    spec, lowest = watch.tank, watch.tank_lowest
    floor = -RISE_TOLERANCE * max(
        abs(watch.start) if watch.start == watch.start else 0.0, spec.initial, 1e-300
    )
    out: dict[str, Any] = {"tank_lowest_t": watch.tank_lowest_step * config.dt}
    if not assumed:
        return out
    if lowest == lowest and lowest >= floor:
        return out | {"certified_with_tank_J": spec.initial}
    why = (
        f"the energy tank ran dry: its level fell to {lowest:.3g} J at t = "
        f"{watch.tank_lowest_step * config.dt:.6g} s ({spec.describe()}): what moved put in more than it held"
    )
    return out | {"certified": False, "not_certified_because": [why]}


def _rise_since_arrival(config: SimConfig, arrays: dict[str, np.ndarray], when: float | None) -> str | None:
    """Why H does not certify the run from an approach's arrival at ``when`` [s] on, or None.

    Measured on the recorded samples (a sample's rise may be record_every steps' together).
    """
    H, t = arrays["H"], arrays["t"]
    after = H[t >= when] if when is not None else H[:0]
    if after.size < 2:
        return None
    rise = max(float(np.max(np.diff(after))), 0.0) / (abs(after[0]) or 1.0)
    if not rise > RISE_TOLERANCE * config.record_every:
        return None
    return f"H rose {rise:.3g} x H in one sample after the approach arrived (t = {when:.4g} s)"


def _approaches(system: VirtualArmSystem) -> dict[str, dict[str, Any]]:
    """Each arm whose target is reached by an approach: when it arrives [s] and its goal [m]."""
    out = {}
    for arm in system.resolved:
        task: Any = arm.task_for("position")
        if task is not None and getattr(task, "arrival", None) is not None:
            out[arm.name] = {"arrival_s": float(task.arrival), "goal": np.asarray(task.target).tolist()}
    return out


def _not_arrived(arrays: dict[str, np.ndarray], when: float | None) -> str | None:
    """Why an approach's arrival at ``when`` [s] certifies nothing: the run ended before it; else None."""
    end = float(arrays["t"][-1]) if len(arrays["t"]) else 0.0
    if when is None or when <= end + 1e-12:
        return None
    return f"the approach arrives at t = {when:.4g} s, after the run's end (t = {end:.4g} s)"


def _result(system: VirtualArmSystem, arrays: dict[str, np.ndarray], info: dict[str, Any]) -> Result:
    """The result of a run from its recorded arrays and meta."""
    present = {type(term) for arm in system.resolved for term in arm.terms}
    for kind in TERM_KINDS:  # a kind's field that only its terms give
        for f in kind.fields:
            if not f.always and kind not in present:
                del arrays[f.name]
    return Result(
        arrays=arrays,
        arm_names=tuple(a.name for a in system.resolved),
        joint_names=system.robot.joint_names,
        axes=tuple(a.axes for a in system.arms),
        meta=info,
    )
