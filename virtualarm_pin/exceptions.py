"""Exceptions of virtualarm_pin: one base class, specific subclasses that keep their fields.

Every error caused by what a user gave (a file, a key, a value) is a :class:`VirtualArmError`;
the command line prints its message as one line and exits with status 2.
"""

from __future__ import annotations

from collections.abc import Iterable


class VirtualArmError(Exception):
    """Base class of every error raised on purpose by virtualarm_pin."""

    def within(self, context: str) -> VirtualArmError:
        """Return this error with ``context`` (e.g. the scenario file) put before its message."""
        if not str(self).startswith(context):
            self.args = (f"{context}: {self}",)
        return self


class RobotLoadError(VirtualArmError):
    """A robot could not be loaded: missing file, malformed URDF, unknown model name."""


class ChainError(VirtualArmError):
    """The robot is not a usable serial chain (branching without a tip, floating base...)."""


class NameNotFound(VirtualArmError):
    """A joint, link or frame name that the robot does not have."""

    def __init__(self, kind: str, name: str, valid: Iterable[str], where: str = "") -> None:
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        prefix = f"{where}: " if where else ""
        super().__init__(f"{prefix}{kind} {name!r} does not exist; valid {kind}s: {', '.join(self.valid)}")


class PlacementError(VirtualArmError):
    """An ``at`` string that is not of a known form, or a link fraction outside [0, 1]."""


class ParameterError(VirtualArmError):
    """A value out of its range or of the wrong size (a gain, a share, a time step...).

    Attributes:
        where: what the value belongs to, e.g. ``fig.toml: arms[0].stiffness``.
        message: what is wrong with it.

    """

    def __init__(self, where: str, message: str) -> None:
        self.where, self.message = where, message
        super().__init__(f"{where}: {message}" if where else message)


class ScenarioError(ParameterError):
    """A scenario (or sweep) file is missing, not valid TOML, or has a bad key or type."""


class SimulationDiverged(VirtualArmError):
    """A closed-loop run produced a non-finite value; ``result`` keeps the samples before it."""

    def __init__(self, message: str, result: object) -> None:
        self.result = result
        super().__init__(message)


class ClampFedEnergy(SimulationDiverged):
    """The torque-rate clamp fed the loop more energy than H(0): the run was stopped there.

    ``result`` keeps the samples up to then (its status "stopped").
    """


class Interrupted(VirtualArmError):
    """A run ended by SIGINT or SIGTERM; ``result`` keeps the samples before it (status "interrupted")."""

    def __init__(self, message: str, result: object) -> None:
        self.result = result
        super().__init__(message)


class StepFailed(VirtualArmError):
    """A step could not be computed (e.g. no subsystem node is left).

    ``result`` keeps the run up to the step before (set by ``simulate``).
    """

    result: object = None


class NodeNotJoined(VirtualArmError):
    """A subsystem node that no plant takes in: its key refused, or no welcome in time."""


class StabilityWarning(UserWarning):
    """The time step is too large for the linearised loop (its springs or damping): see sim.stability."""
