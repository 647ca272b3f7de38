r"""One bandwidth for any arm: an arm's gains from ``bandwidth = omega`` [rad/s].

An arm's spring pulls its point with W (N/m) against the point's operational-space inertia

.. math::
    \Lambda = (J M^{-1} J^\top)^{-1}

(J the rows of one of its tasks at the start posture: its position axes, or its rotation axes
where it holds an orientation; M the mass matrix), so one stiffness gives a light wrist and a
heavy hand very different speeds. With ``bandwidth = omega`` each task's stiffness is the same on
all its axes,

.. math::
    W = \omega^2 \lambda_{\max}(\Lambda_p) \quad [\mathrm{N/m}], \qquad
    K = \omega^2 \lambda_{\max}(\Lambda_r) \quad [\mathrm{N\,m/rad}],

so the task's slowest mode at the start is at omega and its lighter directions are faster (each
damped at its own frequency by the damping ratio, ``damping = { ratio = 1 }`` unless the arm gives
one: :mod:`.damping` floors each task's modes by its own fastest). One value for all axes keeps
the gains the same whichever way the robot turns about its base; a gain per world axis from the
diagonal of Lambda fitted the start exactly and failed where the posture turned: on erd:xarm7 the
spin of the last joint, along world z at the start, got 0.056 N m/rad, and 0 of 20 poses were
reached (8 of 10 with these gains). The coupling of a position and an orientation task spreads the
arm's modes, which ``info`` reports (``modes_rad_s``). The gains are chosen once, at the start
posture, and held: a stiffness that followed Lambda along the motion would put energy in (a
stiffness change is paid from the energy tank, :mod:`.tank`), so the bandwidth is the start's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import AXES, MAX_BANDWIDTH, is_number
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.paths import is_path_table

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: The damping of an arm that gives a bandwidth and no damping.
DEFAULT_DAMPING = {"ratio": 1.0}
#: J M^-1 J^T's eigenvalues below this part of its largest count as singular (Lambda capped there).
SINGULAR = 1e-6


def _rows(arm: VirtualArm) -> list[int]:
    """The rows of the frame's (6, nv) Jacobian the arm controls: position axes, then rotation axes."""
    return _position_rows(arm) + _rotation_rows(arm)


def _position_rows(arm: VirtualArm) -> list[int]:
    return list(arm.axis_indices)


def _rotation_rows(arm: VirtualArm) -> list[int]:
    return [3 + AXES.index(a) for a in arm.rotation_axes] if arm.orientation is not None else []


def operational_inertia(model: pin.Model, q: np.ndarray, frame_id: int, rows: list[int]) -> np.ndarray:
    """Lambda = (J M^-1 J^T)^-1 (k, k) [kg, kg m^2] of ``rows`` of the frame's world-aligned Jacobian at q.

    Near a singular posture J M^-1 J^T's small eigenvalues are held at SINGULAR x its largest, so
    Lambda stays finite (its largest entries are then the posture's, not infinite).
    """
    values, vectors = _mobility(model, q, frame_id, rows)
    values = np.maximum(values, SINGULAR * max(float(values[-1]), np.finfo(float).tiny))
    return (vectors / values) @ vectors.T


def _mobility(
    model: pin.Model, q: np.ndarray, frame_id: int, rows: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """The eigenvalues (ascending) and eigenvectors of J M^-1 J^T of ``rows`` at q [1/kg or 1/(kg m^2)]."""
    data = model.createData()
    jacobian = np.reshape(pin.computeFrameJacobian(model, data, q, frame_id, LWA), (6, model.nv))[rows]
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    mobility = jacobian @ np.linalg.solve(mass, jacobian.T)
    return np.linalg.eigh(0.5 * (mobility + mobility.T))


def largest_inertia(model: pin.Model, q: np.ndarray, frame_id: int, rows: list[int]) -> float:
    """lambda_max(Lambda) [kg or kg m^2] over the directions the rows move: 1 / the least mobility there.

    A direction the joints cannot move at all (a planar arm's axis out of its plane; J M^-1 J^T's
    eigenvalue below SINGULAR x its largest) sets no gain: floored as in
    :func:`operational_inertia`, it made erd:double_pendulum's gain a million times too stiff.
    """
    values = _mobility(model, q, frame_id, rows)[0]
    moving = values[values > SINGULAR * max(float(values[-1]), np.finfo(float).tiny)]
    return 1.0 / float(moving[0]) if moving.size else 0.0


def with_bandwidth(arm: VirtualArm, model: pin.Model, q: np.ndarray, frame_id: int, place: str) -> VirtualArm:
    """The arm with its stiffness (and rotational stiffness, and damping) from its bandwidth.

    An arm without ``bandwidth`` is returned as it is (its ``stiffness`` required then).

    Raises:
        ParameterError: a bandwidth that is not a positive number, given with a stiffness, or on
            an arm whose target is no point (a plane, a line, a relative target: give their
            stiffness); an arm with neither.

    """
    if arm.bandwidth is None:
        for key in ("stiffness", "damping"):
            if getattr(arm, key) is None:
                raise ParameterError(f"{place}.{key}", f"missing: give a {key}, or a bandwidth [rad/s]")
        return arm
    omega = arm.bandwidth
    if not is_number(omega) or not 0 < omega <= MAX_BANDWIDTH:
        raise ParameterError(
            f"{place}.bandwidth", f"must be a number in (0, {MAX_BANDWIDTH:g}] [rad/s], got {omega!r}"
        )
    if arm.stiffness is not None:
        raise ParameterError(f"{place}.bandwidth", "give a bandwidth or a stiffness, not both")
    if isinstance(arm.target, Mapping) and not is_path_table(arm.target):
        raise ParameterError(
            f"{place}.bandwidth",
            "only for a point target (a position, a path; with or without an orientation): "
            "give a plane's, a line's or a relative target's stiffness [N/m]",
        )

    def stiffness(rows: list[int]) -> float:
        """omega^2 lambda_max(Lambda) of these rows [N/m or N m/rad], over the directions the arm moves."""
        return omega**2 * largest_inertia(model, q, frame_id, rows)

    rotation = _rotation_rows(arm)
    return dataclasses.replace(
        arm,
        stiffness=stiffness(_position_rows(arm)),
        rotational_stiffness=stiffness(rotation) if rotation else arm.rotational_stiffness,
        damping=DEFAULT_DAMPING if arm.damping is None else arm.damping,
    )


def modes(arm: VirtualArm, model: pin.Model, q: np.ndarray, frame_id: int) -> list[float]:
    """The arm's spring modes at q [rad/s], slowest first: sqrt(eig(W^1/2 J M^-1 J^T W^1/2)).

    With gains from a bandwidth, each task's alone are at the bandwidth and above.
    """
    rows = _rows(arm)
    weights = np.concatenate(
        [np.broadcast_to(np.asarray(arm.stiffness, dtype=float), (len(arm.axes),))]
        + (
            [np.broadcast_to(np.asarray(arm.rotational_stiffness, dtype=float), (len(arm.rotation_axes),))]
            if arm.orientation is not None
            else []
        )
    )
    mobility = np.linalg.inv(operational_inertia(model, q, frame_id, rows))
    root = np.sqrt(weights)
    values = np.linalg.eigvalsh(root[:, None] * mobility * root[None, :])
    return np.sqrt(np.maximum(values, 0.0)).tolist()
