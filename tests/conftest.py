"""Shared fixtures: robots are loaded once per session (loading meshes takes time)."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin.robot import Robot, load_robot

#: (source, tip) of the robots the physics tests run on.
ROBOTS = {
    "planar3": ("planar3", None),
    "planar5": ("planar5", None),
    "kinova": ("erd:kinova", "j2s6s200_end_effector"),  # continuous joints
    "panda": ("erd:panda", "panda_hand"),  # fingers locked
    "ur5": ("erd:ur5", None),
}


@functools.cache
def robot(name: str) -> Robot:
    source, tip = ROBOTS[name]
    return load_robot(source, tip=tip)


def random_q(rob: Robot, rng: np.random.Generator) -> np.ndarray:
    """A random configuration inside the limits (angles of at most pi where unlimited)."""
    lower, upper = rob.limits()
    lower, upper = np.maximum(lower, -np.pi), np.minimum(upper, np.pi)
    return rob.to_q(rng.uniform(lower, upper))


def fd_point_jacobian(model: pin.Model, frame_id: int, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of a frame's world position, on the joint manifold."""
    data = model.createData()
    columns = []
    for k in range(model.nv):
        step = np.zeros(model.nv)
        step[k] = h
        positions = []
        for sign in (1, -1):
            pin.framesForwardKinematics(model, data, pin.integrate(model, q, sign * step))
            positions.append(data.oMf[frame_id].translation.copy())
        columns.append((positions[0] - positions[1]) / (2 * h))
    return np.array(columns).T


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
