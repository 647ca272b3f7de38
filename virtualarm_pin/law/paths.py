r"""Target paths: where a virtual arm's target is at time t, and how fast it moves.

A fixed target is a :class:`Fixed` path. A moving one is :class:`Waypoints` (positions, or
rotations for an orientation target, with times; ``linear`` or ``min_jerk`` in between,
rotations along the shortest arc, as slerp) or :class:`Circle`. Every path holds its first
point before its first time and its last point after its last time.

``position(t)`` gives (X*(t) [m], dX*/dt [m/s]); ``rotation(t)`` gives (R*(t), omega*(t) [rad/s],
world frame); ``acceleration(t)`` the second derivative (d2X*/dt2 [m/s^2], or d omega*/dt
[rad/s^2]: the feedforward's, :mod:`virtualarm_pin.law.feedforward`). Min-jerk time scaling on
each segment of duration T, s = (t - t_i) / T:

.. math::
    \sigma(s) = 10 s^3 - 15 s^4 + 6 s^5, \quad \dot\sigma = (30 s^2 - 60 s^3 + 30 s^4) / T,
    \quad \ddot\sigma = (60 s - 180 s^2 + 120 s^3) / T^2

(linear segments: no acceleration inside a segment; the jumps of velocity at their waypoints
are not fed forward).

A new kind of path is one class here, registered in :data:`PATHS`, and one case in
``native/paths.hpp`` (or the compiled loop refuses it by name).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import rotation_of
from virtualarm_pin.exceptions import ParameterError

INTERPOLATIONS = ("linear", "min_jerk")


#: A min-jerk segment's peak speed over its mean speed: 15/8.
MIN_JERK_PEAK = 1.875


def scaling(interpolation: str, s: Any, duration: float) -> tuple[Any, Any, Any]:
    """(sigma(s), d sigma/dt, d2 sigma/dt2) of a segment [-, 1/s, 1/s^2] (s a number or an array)."""
    if interpolation == "linear":
        return s, 1.0 / duration, 0.0
    return (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
        (60 * s - 180 * s**2 + 120 * s**3) / duration**2,
    )


@dataclass(frozen=True)
class Path:
    """Base class: a target that does not move."""

    kind: ClassVar[str] = "fixed"

    @property
    def moving(self) -> bool:
        """Whether the target ever moves."""
        return False

    @property
    def span(self) -> tuple[float, float]:
        """The times [s] between which it moves (a periodic path: its first period)."""
        return 0.0, 0.0

    def position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(X*(t) [m], dX*/dt [m/s]) of a position path."""
        raise TypeError(f"a {self.kind} path has no positions")

    def rotation(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R*(t), omega*(t) [rad/s]) of a rotation path."""
        raise TypeError(f"a {self.kind} path has no rotations")

    def acceleration(self, t: float) -> np.ndarray:
        """d2X*/dt2 [m/s^2] of a position path, d omega*/dt [rad/s^2] of a rotation path (3,)."""
        return np.zeros(3)

    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``PathSpec`` this path fills (besides its kind)."""
        return {}


@dataclass(frozen=True)
class Fixed(Path):
    """A fixed world position [m] (or a fixed rotation)."""

    point: np.ndarray

    def position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(X*, 0)."""
        return self.point, np.zeros(3)

    def rotation(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R*, 0)."""
        return self.point, np.zeros(3)

    def compiled(self) -> dict[str, Any]:
        """No fields: the task's own target is the point."""
        return {}


@dataclass(frozen=True)
class Waypoints(Path):
    """Points (positions (k, 3) [m] or rotations (k, 3, 3)) reached at ``times`` (k,) [s]."""

    kind: ClassVar[str] = "waypoints"
    points: np.ndarray
    times: np.ndarray
    interpolation: str = "min_jerk"

    @property
    def moving(self) -> bool:
        """True when two waypoints differ."""
        return bool(np.ptp(self.points, axis=0).max() > 0)

    @property
    def span(self) -> tuple[float, float]:
        """From its first time to its last [s]."""
        return float(self.times[0]), float(self.times[-1])

    def _segment(self, t: float) -> tuple[int, float, float, float]:
        """(segment i, sigma, d sigma/dt, d2 sigma/dt2) at t, held before the start and after the end."""
        times = self.times
        if t <= times[0]:
            return 0, 0.0, 0.0, 0.0
        if t >= times[-1]:
            return len(times) - 2, 1.0, 0.0, 0.0
        i = int(np.searchsorted(times, t, side="right")) - 1
        duration = float(times[i + 1] - times[i])
        return i, *scaling(self.interpolation, (t - times[i]) / duration, duration)

    def _step(self, i: int) -> np.ndarray:
        """Segment i's displacement: a position difference [m], or the world arc [rad] of a rotation."""
        if self.points.ndim == 3:
            return pin.log3(self.points[i + 1] @ self.points[i].T)
        return self.points[i + 1] - self.points[i]

    def position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """X*(t) and its velocity."""
        if len(self.times) == 1:
            return self.points[0], np.zeros(3)
        i, sigma, rate, _ = self._segment(t)
        step = self._step(i)
        return self.points[i] + sigma * step, rate * step

    def rotation(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """R*(t) along the shortest arc between waypoints, and its world angular velocity."""
        if len(self.times) == 1:
            return self.points[0], np.zeros(3)
        i, sigma, rate, _ = self._segment(t)
        arc = self._step(i)  # world frame
        return pin.exp3(sigma * arc) @ self.points[i], rate * arc

    def acceleration(self, t: float) -> np.ndarray:
        """Sigma's second derivative times the segment's step (the arc of a rotation)."""
        if len(self.times) == 1:
            return np.zeros(3)
        i, _, _, second = self._segment(t)
        return second * self._step(i)

    def compiled(self) -> dict[str, Any]:
        """Waypoints (as rows), times and the interpolation."""
        rows = self.points.reshape(len(self.times), -1)
        return {"points": rows, "times": self.times, "min_jerk": self.interpolation == "min_jerk"}


@dataclass(frozen=True)
class Circle(Path):
    """A circle of ``radius`` [m] about ``center`` [m], in the plane normal to ``normal``.

    It turns at ``frequency`` [Hz] from ``start`` [s] on, its start point held before. The start
    point is center + radius u, with u the unit vector of normal x e, e the world axis least
    aligned with the normal; the motion turns about the normal (right hand).
    """

    kind: ClassVar[str] = "circle"
    center: np.ndarray
    radius: float
    normal: np.ndarray
    frequency: float
    start: float = 0.0

    @property
    def moving(self) -> bool:
        """Always."""
        return True

    @property
    def span(self) -> tuple[float, float]:
        """Its first turn [s]."""
        return self.start, self.start + 1.0 / self.frequency

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, w): the circle's in-plane unit vectors."""
        n = self.normal / np.linalg.norm(self.normal)
        e = np.eye(3)[int(np.argmin(np.abs(n)))]
        u = np.cross(n, e)
        u /= np.linalg.norm(u)
        return u, np.cross(n, u)

    def position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """X*(t) and its velocity."""
        u, w = self.axes
        omega = 2 * np.pi * self.frequency
        angle = omega * max(t - self.start, 0.0)
        moving = 1.0 if t > self.start else 0.0
        point = self.center + self.radius * (np.cos(angle) * u + np.sin(angle) * w)
        return point, moving * self.radius * omega * (-np.sin(angle) * u + np.cos(angle) * w)

    def acceleration(self, t: float) -> np.ndarray:
        """The centripetal acceleration -omega^2 (X* - center) once it turns [m/s^2]."""
        if t <= self.start:
            return np.zeros(3)
        return -((2 * np.pi * self.frequency) ** 2) * (self.position(t)[0] - self.center)

    def compiled(self) -> dict[str, Any]:
        """Center, radius, in-plane axes, frequency, start."""
        u, w = self.axes
        return {"center": self.center, "radius": self.radius, "u": u, "w": w, "frequency": self.frequency,
                "start": self.start}  # fmt: skip


#: Every path kind by its name (the compiled side must know the same names or refuse them).
PATHS: dict[str, type[Path]] = {cls.kind: cls for cls in (Fixed, Waypoints, Circle)}


#: The keys a position path's table may have (its kinds': waypoints, a circle).
PATH_KEYS = frozenset({"waypoints", "times", "interpolation", "circle"})


def is_path_table(table: Any) -> bool:
    """Whether a target's table is a path's (any of its keys a path's): else another task kind's."""
    return isinstance(table, dict) and bool(PATH_KEYS & set(table))


def parse_path(table: Any, where: str, *, rotation: bool = False) -> Path:
    """A path from its scenario table (docs/scenarios.md); ParameterError naming the key otherwise.

    Position paths: ``{ waypoints = [[x, y, z], ...], times = [...], interpolation = "min_jerk" }``
    or ``{ circle = { center, radius, normal, frequency, start } }``. Rotation paths (an
    arm's orientation): waypoints of unit quaternions [x, y, z, w].
    """
    if not isinstance(table, dict):
        raise ParameterError(where, f"must be a path table, got {table!r}")
    if "circle" in table and not rotation:
        if set(table) != {"circle"}:
            raise ParameterError(where, "a circle path has the key circle alone")
        return _circle(table["circle"], f"{where}.circle")
    if set(table) - {"waypoints", "times", "interpolation"} or not {"waypoints", "times"} <= set(table):
        keys = "waypoints, times[, interpolation]" + ("" if rotation else " (or circle)")
        raise ParameterError(where, f"a path needs the keys {keys}, got {', '.join(sorted(table))}")
    interpolation = table.get("interpolation", "min_jerk")
    if interpolation not in INTERPOLATIONS:
        raise ParameterError(
            f"{where}.interpolation", f"unknown {interpolation!r}; valid: {', '.join(INTERPOLATIONS)}"
        )
    times = _floats(table["times"], f"{where}.times", ndim=1)
    if times.size == 0 or np.any(np.diff(times) <= 0):
        raise ParameterError(
            f"{where}.times", f"must be one or more increasing times [s], got {times.tolist()}"
        )
    width = 4 if rotation else 3
    points = _floats(table["waypoints"], f"{where}.waypoints", ndim=2)
    if points.shape != (times.size, width):
        raise ParameterError(
            f"{where}.waypoints",
            f"needs one {'quaternion [x, y, z, w]' if rotation else 'point [x, y, z]'} per time "
            f"({times.size}), got shape {points.shape}",
        )
    if rotation:
        points = np.array([rotation_of(p, f"{where}.waypoints[{i}]") for i, p in enumerate(points)])
    return Waypoints(points=points, times=times, interpolation=interpolation)


def _floats(value: Any, where: str, *, ndim: int) -> np.ndarray:

    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(where, f"must be numbers, got {value!r}") from None
    if array.ndim != ndim or not np.all(np.isfinite(array)):
        raise ParameterError(
            where, f"must be {'a list' if ndim == 1 else 'a list of lists'} of finite numbers"
        )
    return array


def _circle(table: Any, where: str) -> Circle:

    keys = {"center", "radius", "normal", "frequency", "start"}
    if (
        not isinstance(table, dict)
        or set(table) - keys
        or not {"center", "radius", "normal", "frequency"} <= set(table)
    ):
        raise ParameterError(where, "needs center [m], radius [m], normal, frequency [Hz] (and start [s])")
    center = _floats(table["center"], f"{where}.center", ndim=1)
    normal = _floats(table["normal"], f"{where}.normal", ndim=1)
    if center.shape != (3,) or normal.shape != (3,) or np.linalg.norm(normal) == 0:
        raise ParameterError(where, "center and normal must be 3 numbers each, the normal not zero")
    values = {
        k: float(_floats([table.get(k, 0.0)], f"{where}.{k}", ndim=1)[0])
        for k in ("radius", "frequency", "start")
    }
    if values["radius"] <= 0 or values["frequency"] <= 0 or values["start"] < 0:
        raise ParameterError(where, f"radius and frequency must be positive, start >= 0, got {values}")
    return Circle(center=center, normal=normal, **values)
