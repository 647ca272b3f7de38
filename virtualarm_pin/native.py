"""The compiled closed loop: the same control law and simulation as controller.py and simulation.py.

The extension ``virtualarm_pin._native`` (``_native.cpp``, built on Pinocchio's header-only
algorithms when the package is installed) runs whole simulations in C++. :func:`compile_loop`
describes a system's reduced serial chain to it joint by joint, rebuilds the model there, and
checks the copy against this process's Pinocchio and :class:`~virtualarm_pin.controller.Controller`
at two states before it is used; where the extension is missing, the chain holds a joint it does
not know, or the check fails, it returns None and the Python path runs (nothing else changes).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.controller import Controller, ControlOutput
from virtualarm_pin.potentials import JointDisplacement, Manipulability
from virtualarm_pin.system import VirtualArmSystem

try:
    from virtualarm_pin import _native  # type: ignore[attr-defined]
except ImportError as exc:  # the extension did not build (no compiler at install time)
    _native = None
    IMPORT_ERROR: str | None = str(exc)
else:
    IMPORT_ERROR = None

#: Joint types of a loaded chain that the compiled model knows (Pinocchio short names).
JOINTS = (
    "RX", "RY", "RZ", "RevoluteUnaligned", "RUBX", "RUBY", "RUBZ", "RevoluteUnboundedUnaligned",
    "PX", "PY", "PZ", "PrismaticUnaligned",
)  # fmt: skip

#: Largest difference allowed between the compiled and the Python evaluation at the check.
CHECK_TOLERANCE = 1e-9


class NativeMismatch(RuntimeWarning):
    """The compiled loop disagreed with the Python reference; the Python path is used."""


def available() -> bool:
    """Whether the compiled extension is importable."""
    return _native is not None


def why_unsupported(system: VirtualArmSystem) -> str | None:
    """Why this system cannot run compiled (None when it can)."""
    if _native is None:
        return f"the compiled extension is not installed ({IMPORT_ERROR})"
    model = system.model
    for j in range(1, model.njoints):
        kind = model.joints[j].shortname().removeprefix("JointModel")
        if kind not in JOINTS:
            return f"joint {model.names[j]!r} is a {kind} joint"
        if model.parents[j] != j - 1:
            return f"joint {model.names[j]!r} does not continue a serial chain"
    return None


def _joint_spec(model: pin.Model, j: int, neutral: np.ndarray) -> tuple[Any, ...]:
    """Joint j as the compiled model's constructor takes it (type, axis, placement, inertia)."""
    joint = model.joints[j]
    data = joint.createData()
    joint.calc(data, neutral)
    subspace = np.array(data.S).ravel()  # (linear, angular): the axis of a 1-dof joint
    axis = subspace[:3] + subspace[3:]
    inertia = model.inertias[j]
    return (
        joint.shortname().removeprefix("JointModel"),
        axis,
        model.jointPlacements[j].homogeneous,
        float(inertia.mass),
        np.array(inertia.lever),
        np.array(inertia.inertia),
    )


def _point(model: pin.Model, frame_id: int) -> tuple[int, np.ndarray]:
    frame = model.frames[frame_id]
    return int(frame.parentJoint), np.array(frame.placement.translation)


def compile_loop(system: VirtualArmSystem, *, arms: list[int] | None = None) -> Any | None:
    """The compiled loop of ``system`` (or of the subset ``arms``, as one subsystem node needs).

    Returns None (and warns with :class:`NativeMismatch` if the check failed) where the Python
    path must run instead.
    """
    if why_unsupported(system) is not None:
        return None
    model, potential = system.model, system.potential
    gains = [system.gains[i] for i in arms] if arms is not None else list(system.gains)
    carriers, local = zip(*(_point(model, g.frame_id) for g in gains))
    weights = np.zeros((len(gains), 3))
    for i, g in enumerate(gains):
        weights[i, list(g.axes)] = g.stiffness
    if isinstance(potential, JointDisplacement):
        kind, q_start = 1, potential.q_start
    else:
        kind, q_start = (2 if isinstance(potential, Manipulability) else 0), system.q0
    actual = system.actual if arms is None else 0  # a node records nothing of the tip
    if isinstance(potential, Manipulability):
        potential_point, potential_axes = _point(model, potential.frame_id), potential.axes
    else:
        potential_point, potential_axes = _point(model, gains[actual].frame_id), gains[actual].axes
    multiplier = system.multiplier
    loop = _native.Loop(
        [_joint_spec(model, j, pin.neutral(model)) for j in range(1, model.njoints)],
        np.array(model.armature),
        np.array(model.gravity.linear),
        list(carriers),
        np.array(local),
        np.array([g.target for g in gains]),
        weights,
        np.sum([g.damping for g in gains], axis=0),
        float(sum(g.gravity_share for g in gains)),
        kind,
        float(potential.epsilon),
        float(potential.sign),
        np.array(q_start, dtype=float),
        potential_point[0],
        potential_point[1],
        list(potential_axes),
        actual,
        list(gains[actual].axes),
        float(multiplier.gmax),
        float(multiplier.alpha),
        bool(multiplier.alpha_times_gprime),
    )
    mismatch = _check(system, loop, Controller(model, gains, potential, actual))
    if mismatch is not None:
        warnings.warn(f"compiled loop not used: {mismatch}", NativeMismatch, stacklevel=2)
        return None
    return loop


def _check(system: VirtualArmSystem, loop: Any, reference: Controller) -> str | None:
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
        for name, a, b in zip(
            ("tau", "delta", "X", "E", "E_arms", "Q", "manipulability"), got, as_tuple(want)
        ):
            if not np.allclose(a, b, rtol=CHECK_TOLERANCE, atol=CHECK_TOLERANCE):
                return f"its {name} differs from the Python controller's"
    return None


def as_tuple(out: ControlOutput) -> tuple[Any, ...]:
    """A controller output in the order the compiled ``evaluate`` returns it."""
    return (out.tau, out.delta, out.X, out.E, out.E_arms, out.Q, out.manipulability)
