"""virtualarm_pin: distributed feedback control of redundant arms with virtual arms.

Tsuji, Jazidie and Kaneko's method on Pinocchio: points on the joints and links of a serial
chain ("virtual end-effectors") are each pulled toward a target by their own subsystem, and the
subsystems' torques add up at the joints (eqs. (8)-(10)).

    >>> from virtualarm_pin import load_robot, VirtualArm, VirtualArmSystem, simulate
    >>> robot = load_robot("planar3")
    >>> arm = VirtualArm(name="end", at="tip", target=[0.0, 1.5, 0.0], axes="xy",
    ...                  stiffness=[300.0, 100.0], damping=[120.0, 160.0, 7.0])
    >>> system = VirtualArmSystem.build(robot, [arm], q0=[2.967146, -2.792473, -1.091282])
    >>> result = simulate(system, duration=0.01, dt=1e-3)
    >>> result.q.shape
    (11, 3)
"""

from virtualarm_pin.config import SimConfig
from virtualarm_pin.controller import Controller
from virtualarm_pin.exceptions import (
    ChainError,
    NameNotFound,
    ParameterError,
    PlacementError,
    RobotLoadError,
    ScenarioError,
    SimulationDiverged,
    StabilityWarning,
    VirtualArmError,
)
from virtualarm_pin.io.result import Result, Summary
from virtualarm_pin.law.clearance import AvoidanceConfig
from virtualarm_pin.law.limits import LimitsConfig
from virtualarm_pin.law.multiplier import Multiplier
from virtualarm_pin.law.shapes import Obstacle
from virtualarm_pin.law.subsystem import ResolvedArm, Subsystem, SubsystemSum
from virtualarm_pin.law.tank import Tank, TankSpec
from virtualarm_pin.model.arms import VirtualArm, arms_mid_link, arms_per_joint, fig5b_layout
from virtualarm_pin.model.robot import Robot, load_robot
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.simulation import simulate
from virtualarm_pin.sim.stability import check_step
from virtualarm_pin.system import VirtualArmSystem

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    """``LiveSession`` on first use: the live page's viewer is an extra (``pip install ".[live]"``)."""
    if name == "LiveSession":
        from virtualarm_pin.live.session import LiveSession

        return LiveSession
    raise AttributeError(f"module 'virtualarm_pin' has no attribute {name!r}")


__all__ = [
    "AvoidanceConfig",
    "ChainError",
    "Controller",
    "LimitsConfig",
    "LiveSession",
    "Multiplier",
    "NameNotFound",
    "Obstacle",
    "ParameterError",
    "PlacementError",
    "ResolvedArm",
    "Result",
    "Robot",
    "RobotLoadError",
    "Scenario",
    "ScenarioError",
    "SimConfig",
    "SimulationDiverged",
    "StabilityWarning",
    "Subsystem",
    "SubsystemSum",
    "Summary",
    "Tank",
    "TankSpec",
    "VirtualArm",
    "VirtualArmError",
    "VirtualArmSystem",
    "arms_mid_link",
    "arms_per_joint",
    "check_step",
    "fig5b_layout",
    "load_robot",
    "simulate",
]
