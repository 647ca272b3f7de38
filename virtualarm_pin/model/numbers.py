"""A robot model's numbers checked: every placement, inertia and limit finite and meaningful."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import RobotLoadError

#: [m, kg]: the farthest a joint sits from its parent, and the heaviest body, that a robot file may
#: give (a body 1e300 m away is a typo, and its mass matrix overflows).
MAX_REACH = 1e4


def check_numbers(model: pin.Model, name: str) -> None:
    """Every placement, inertia and limit of the chain finite and meaningful; RobotLoadError if not."""
    for j in range(1, model.njoints):
        joint = model.names[j]
        inertia = model.inertias[j]
        values = np.concatenate([[inertia.mass], inertia.lever, np.ravel(inertia.inertia)])
        if not np.all(np.isfinite(values)) or inertia.mass < 0:
            raise RobotLoadError(
                f"{name}: the body moved by joint {joint!r} has a non-finite or negative inertia"
            )
        if not np.all(np.isfinite(model.jointPlacements[j].homogeneous)):
            raise RobotLoadError(f"{name}: joint {joint!r} has a non-finite origin")
        reach = float(np.linalg.norm(model.jointPlacements[j].translation))
        if reach > MAX_REACH or max(abs(inertia.mass), np.abs(inertia.lever).max()) > MAX_REACH:
            raise RobotLoadError(
                f"{name}: joint {joint!r} (its body) sits {max(reach, np.abs(inertia.lever).max()):.3g} m "
                f"from its parent or carries {inertia.mass:.3g} kg: more than {MAX_REACH:.0e} (a unit slip?)"
            )
        idx = model.joints[j].idx_q
        lower, upper = model.lowerPositionLimit[idx], model.upperPositionLimit[idx]
        if model.joints[j].nq == 1 and not lower <= upper:
            raise RobotLoadError(
                f"{name}: joint {joint!r} has its lower limit {lower:g} above its upper {upper:g}"
            )
    for frame in model.frames:
        if not np.all(np.isfinite(frame.placement.homogeneous)):
            raise RobotLoadError(f"{name}: frame {frame.name!r} has a non-finite placement")
    mass = pin.crba(model, model.createData(), pin.neutral(model))
    mass = np.triu(mass) + np.triu(mass, 1).T
    if not np.all(np.isfinite(mass)):
        raise RobotLoadError(f"{name}: the mass matrix is not finite (an inertia or a placement too large)")
    if np.linalg.eigvalsh(mass).min() <= 1e-12 * max(np.abs(mass).max(), 1e-300):
        weakest = model.names[int(np.argmin(np.diag(mass))) + 1]
        massless = [model.names[j] for j in range(1, model.njoints) if model.inertias[j].mass <= 0]
        why = (
            f"; the links of {', '.join(massless)} have no mass (no <inertial> in the file?): give them "
            "one, or lock those joints ([robot] lock)"
            if massless
            else ""
        )
        raise RobotLoadError(f"{name}: the mass matrix is singular (joint {weakest!r} moves no inertia){why}")
