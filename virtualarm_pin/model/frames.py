"""A frame by its name, where bodies, joints and sites may share one (MJCF writes them so).

Pinocchio's ``getFrameId(name)`` refuses a name that several frames carry ("Several frames match
the filter"); a dm_control or gymnasium MJCF names a body, its joint and its site alike. A name
means, in this order: the body (a link), the site or frame the file declares (``OP_FRAME``), a
fixed joint's frame, a joint's frame.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

#: The frame types a shared name resolves to, first the most wanted.
PREFERENCE = (
    pin.FrameType.BODY,
    pin.FrameType.OP_FRAME,
    pin.FrameType.FIXED_JOINT,
    pin.FrameType.JOINT,
    pin.FrameType.SENSOR,
)


def frame_named(model: pin.Model, name: str) -> int:
    """The id of the frame called ``name`` (:data:`PREFERENCE` where several are); nframes if none."""
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    if len(ids) <= 1:
        return ids[0] if ids else model.nframes
    return min(ids, key=lambda i: PREFERENCE.index(model.frames[i].type))


def frame_jacobian(model: pin.Model, data: pin.Data, frame: int, reference: pin.ReferenceFrame) -> np.ndarray:
    """``pin.getFrameJacobian`` as a (6, nv) matrix (on a one-joint robot Pinocchio gives a (6,) vector).

    The kinematics in ``data`` are those of ``computeJointJacobians``.
    """
    return np.reshape(pin.getFrameJacobian(model, data, frame, reference), (6, model.nv))


def joint_jacobian(model: pin.Model, data: pin.Data, joint: int, reference: pin.ReferenceFrame) -> np.ndarray:
    """``pin.getJointJacobian`` as a (6, nv) matrix (see :func:`frame_jacobian`)."""
    return np.reshape(pin.getJointJacobian(model, data, joint, reference), (6, model.nv))
