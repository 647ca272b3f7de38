"""The compiled closed loop: the law's second implementation, filled from a system by name.

The extension ``virtualarm_pin.native._native`` (``bindings.cpp`` and the headers beside it,
on Pinocchio's header-only algorithms, built when the package is installed) runs whole
simulations in C++. :func:`compile_loop` fills its one ``LoopSpec`` (named fields) from a
system: the reduced serial chain joint by joint, the arms' points, their tasks, the potential,
each kind's own part (:meth:`~virtualarm_pin.law.terms.Term.compiled_spec`), the multiplier and
the run's settings. Every kind (task, potential, path, integrator, joint) is mapped onto the
compiled side by its registry name; a name the compiled side does not have is refused by name
("potential 'x' is not compiled"), and the Python loop runs, saying so. Before use, the copy is
checked against this process's Pinocchio and the Python
:class:`~virtualarm_pin.law.subsystem.SubsystemSum` at two states.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.config import SimConfig
from virtualarm_pin.law.clamps import clamp_fields
from virtualarm_pin.law.feedforward import velocity_limits
from virtualarm_pin.law.subsystem import KIND_FIELDS, TERM_KINDS, ResolvedArm, SubsystemSum

#: A :class:`~virtualarm_pin.system.VirtualArmSystem`, read by its attributes: system.py is the layer
#: above, which makes controllers (docs/architecture.md), so this module does not import it.
VirtualArmSystem = Any

try:
    import coal  # noqa: F401  # loads this environment's libcoal, which the extension links to

    from virtualarm_pin.native import _native  # type: ignore[attr-defined]
except ImportError as exc:  # the extension did not build (no compiler at install time)
    _native = None
    IMPORT_ERROR: str | None = str(exc)
else:
    IMPORT_ERROR = None

#: Largest difference allowed between the compiled and the Python evaluation at the check.
CHECK_TOLERANCE = 1e-9
#: What the check compares (the keys of the compiled ``evaluate``): the sum's and every kind's fields.
CHECKED = ("tau", "delta", "X", "E", "E_arms", "Q", "U", "manipulability", *KIND_FIELDS)


class NativeMismatch(RuntimeWarning):
    """The compiled loop disagreed with the Python reference; the Python path is used."""


def available() -> bool:
    """Whether the compiled extension is importable."""
    return _native is not None


def compiled_names() -> dict[str, tuple[str, ...]]:
    """The names the compiled side knows, per registry: task, potential, integrator, joint."""
    if _native is None:
        return {}
    return {
        "task": tuple(_native.TASKS),
        "damping": tuple(_native.DAMPINGS),
        "potential": tuple(_native.PotentialKind.__members__),
        "integrator": tuple(_native.Integrator.__members__),
        "joint": tuple(_native.JOINTS),
        "path": tuple(_native.PathKind.__members__),
    }


def why_unsupported(system: VirtualArmSystem, config: SimConfig | None = None) -> str | None:
    """Why this system (run with ``config``) cannot run compiled, naming what; None when it can."""
    if _native is None:
        return f"the compiled extension is not installed ({IMPORT_ERROR})"
    names, model = compiled_names(), system.model
    for j in range(1, model.njoints):
        kind = model.joints[j].shortname().removeprefix("JointModel")
        if kind not in names["joint"]:
            return f"joint {model.names[j]!r} ({kind}) is not compiled"
    for arm in system.resolved:
        if arm.damping.kind not in names["damping"]:
            return f"damping {arm.damping.kind!r} (arm {arm.name!r}) is not compiled"
        for task in arm.tasks:
            if task.kind not in names["task"]:
                return f"task {task.kind!r} (arm {arm.name!r}) is not compiled"
            path = getattr(task, "path", None)
            if path is not None and path.kind not in names["path"]:
                return f"path {path.kind!r} (arm {arm.name!r}) is not compiled"
    if system.potential.kind not in names["potential"]:
        return f"potential {system.potential.kind!r} is not compiled"
    integrator = (config or SimConfig()).integrator
    if integrator not in names["integrator"]:
        return f"integrator {integrator!r} is not compiled"
    present = {type(t) for arm in system.resolved for t in arm.terms}
    for kind in TERM_KINDS:
        reason = kind.compiled_refusal(_native) if kind in present else None
        if reason is not None:
            return reason
    return None


def _joint_spec(model: pin.Model, j: int, neutral: np.ndarray) -> Any:
    """Joint j as the compiled model rebuilds it (type, axis, placement, inertia)."""
    joint = model.joints[j]
    data = joint.createData()
    joint.calc(data, neutral)
    subspace = np.array(data.S).ravel()  # (linear, angular): the axis of a 1-dof joint
    inertia = model.inertias[j]
    spec = _native.JointSpec()
    spec.kind = joint.shortname().removeprefix("JointModel")
    spec.parent = int(model.parents[j])
    spec.axis = subspace[:3] + subspace[3:]
    spec.placement = model.jointPlacements[j].homogeneous
    spec.mass = float(inertia.mass)
    spec.com = np.array(inertia.lever)
    spec.inertia = np.array(inertia.inertia)
    return spec


def _point_spec(model: pin.Model, frame_id: int, axes: tuple[int, ...]) -> Any:
    """A frame's point as the compiled loop takes it: carrier joint, place in it, axes."""
    frame = model.frames[frame_id]
    spec = _native.PointSpec()
    spec.carrier = int(frame.parentJoint)
    spec.local = np.array(frame.placement.translation)
    spec.rotation = np.array(frame.placement.rotation)
    spec.axes = list(axes)
    return spec


def _path_spec(path: Any) -> Any:
    """A target path (None: fixed) as the compiled loop takes it."""
    spec = _native.PathSpec()
    if path is not None:
        spec.kind = _native.PathKind.__members__[path.kind]
        for name, value in path.compiled().items():
            setattr(spec, name, value)
    return spec


def _fill(spec: Any, model: pin.Model, fields: dict[str, Any]) -> Any:
    """Set named fields on a compiled spec, converting what the compiled side takes otherwise.

    A ``point`` given as (frame id, axes), a ``path``, and a list of tables with a ``spec`` key
    (a compiled class's name) are made into those specs.
    """
    for name, value in fields.items():
        if name in ("point", "other"):
            value = _point_spec(model, *value)
        elif name == "points":
            value = [_point_spec(model, *point) for point in value]
        elif name == "path":
            value = _path_spec(value)
        elif name == "paths":
            value = [_path_spec(path) for path in value]
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            value = [_fill(getattr(_native, item["spec"])(), model, _without(item, "spec")) for item in value]
        setattr(spec, name, value)
    return spec


def _without(table: dict[str, Any], key: str) -> dict[str, Any]:
    return {k: v for k, v in table.items() if k != key}


def loop_spec(system: VirtualArmSystem, config: SimConfig, arms: list[ResolvedArm], actual: int) -> Any:
    """The compiled ``LoopSpec`` of ``arms`` of ``system`` run with ``config``."""
    model, potential, multiplier = system.model, system.potential, system.multiplier
    spec = _native.LoopSpec()
    spec.joints = [_joint_spec(model, j, pin.neutral(model)) for j in range(1, model.njoints)]
    spec.armature = np.array(model.armature)
    spec.gravity = np.array(model.gravity.linear)
    spec.arms = [_point_spec(model, a.frame_id, a.axes) for a in arms]
    spec.tasks = [
        _fill(
            _native.TaskSpec(),
            model,
            {"kind": task.kind, "arm": i, "point": (task.frame_id, task.axes)} | task.compiled(),
        )
        for i, arm in enumerate(arms)
        for task in arm.tasks
    ]
    spec.damping = [
        _fill(_native.DampingSpec(), model, {**a.damping.compiled(), "feedforward": a.feedforward})
        for a in arms
    ]
    spec.velocity_limit = velocity_limits(model)
    spec.brake = system.limits.velocity
    spec.gravity_total = system.controller_gravity * float(sum(a.gravity_share for a in arms))
    spec.actual = actual
    spec.potential = _fill(
        _native.PotentialSpec(),
        model,
        {
            "kind": _native.PotentialKind.__members__[potential.kind],
            "epsilon": float(potential.epsilon),
            "sign": float(potential.sign),
        }
        | potential.compiled(),
    )
    for kind in TERM_KINDS:  # the kinds compiled as one spec for all arms
        terms = [t for a in arms for t in a.terms if isinstance(t, kind)]
        part = kind.compiled_spec(terms) if terms else None
        if part is not None:
            name, fields = part
            setattr(spec, name, _fill(type(getattr(spec, name))(), model, fields))
    spec.clamp = _fill(_native.ClampSpec(), model, clamp_fields(system.effort, system.limits))
    spec.multiplier = _fill(
        _native.MultiplierSpec(),
        model,
        {k: getattr(multiplier, k) for k in ("gmax", "s0", "alpha", "alpha_times_gprime")},
    )
    spec.sim = _sim_spec(system, config)
    return spec


def _sim_spec(system: VirtualArmSystem, config: SimConfig) -> Any:
    """The compiled ``SimSpec``: integrator, dt [s], duration [s], steps, recording, gravity, tank [J]."""
    spec = _native.SimSpec()
    spec.integrator = _native.Integrator.__members__[config.integrator]
    spec.dt, spec.duration, spec.steps = config.dt, config.duration, config.steps
    spec.record_every = config.record_every
    spec.plant_gravity = system.gravity_compensation == "plant"
    tank = system.tank_spec()  # the run's energy tank (law/tank.py)
    spec.tank_initial, spec.tank_cap = tank.initial, tank.cap
    return spec


def compile_loop(
    system: VirtualArmSystem, config: SimConfig | None = None, *, arms: list[int] | None = None
) -> tuple[Any | None, str]:
    """The compiled loop of ``system`` (or of the subset ``arms``, as one subsystem node needs).

    Returns:
        (the loop, "") or, where the Python path must run instead, (None, why). A failed check
        also warns with :class:`NativeMismatch`.

    """
    config = config or SimConfig()
    reason = why_unsupported(system, config)
    if reason is not None:
        return None, reason
    chosen = [system.resolved[i] for i in arms] if arms is not None else list(system.resolved)
    actual = system.actual if arms is None else 0  # a node records nothing of the tip
    loop = _native.Loop(loop_spec(system, config, chosen, actual))
    mismatch = _check(system, loop, system.subsystem_sum(chosen, actual))
    if mismatch is not None:
        warnings.warn(f"compiled loop not used: {mismatch}", NativeMismatch, stacklevel=2)
        return None, f"its check failed ({mismatch})"
    loop.release()  # what the check's states left held (law/hold.py): the run starts afresh
    return loop, ""


def _check(system: VirtualArmSystem, loop: Any, reference: SubsystemSum) -> str | None:
    """Compare the compiled model and law with Pinocchio and the Python controller at two states."""
    model = system.model
    data = model.createData()
    rng = np.random.default_rng(0)
    for scale in (0.0, 0.3):
        q = pin.integrate(model, system.q0, scale * rng.standard_normal(model.nv))
        v = scale * rng.standard_normal(model.nv)
        lam = 0.5 * system.multiplier.gmax
        tau = rng.standard_normal(model.nv)
        accel = pin.aba(model, data, q, v, tau)
        if not np.allclose(loop.aba(q, v, tau), accel, rtol=CHECK_TOLERANCE, atol=CHECK_TOLERANCE):
            return "its forward dynamics differ from Pinocchio's (a model feature it does not copy)"
        want = reference.evaluate(q, v, lam)
        got = loop.evaluate(q, v, lam, reference.gravity_total)
        for name in CHECKED:
            if not np.allclose(
                got[name], want.value(name), rtol=CHECK_TOLERANCE, atol=CHECK_TOLERANCE, equal_nan=True
            ):
                return f"its {name} differs from the Python controller's"
    return None
