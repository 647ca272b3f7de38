"""Small checked conversions of what a user wrote, shared by every kind: a leaf module.

Each raises :class:`~virtualarm_pin.exceptions.ParameterError` naming where the value came from
(``where``, a scenario key such as ``arms[2].stiffness``), so that every kind's message has the
same shape. Nothing here imports another module of the package but the exceptions.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from virtualarm_pin.exceptions import ParameterError

#: The world axes by name, in the order a subset of them must keep ("xy", "xz", "xyz", ...).
AXES = "xyz"


def as_vector(value: float | Sequence[float], size: int) -> np.ndarray:
    """A scalar broadcast to ``size`` values, or the given values as an array."""
    array = np.atleast_1d(np.asarray(value, dtype=float))
    return np.full(size, array[0]) if array.size == 1 else array


def positive(values: np.ndarray, size: int, where: str, what: str, unit: str) -> np.ndarray:
    """``values`` if it holds ``size`` positive finite numbers [``unit``]; else ParameterError."""
    if values.size != size:
        raise ParameterError(where, f"{what} has {values.size} values, expected 1 or {size}")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ParameterError(where, f"{what} must be positive and finite [{unit}], got {values.tolist()}")
    return values


def axis_indices(axes: str, where: str) -> tuple[int, ...]:
    """The indices (0 = x, 1 = y, 2 = z) of a subset of "xyz" given in that order."""
    if not axes or any(a not in AXES for a in axes) or "".join(sorted(set(axes))) != axes:
        raise ParameterError(where, f'{axes!r} is not a subset of "xyz" in that order')
    return tuple(AXES.index(a) for a in axes)


def unique(names: Iterable[str], where: str, what: str) -> None:
    """Refuse repeated names, listing them: ``{what} names must be unique``."""
    names = list(names)
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ParameterError(where, f"{what} names must be unique, repeated: {', '.join(repeated)}")


def floats(value: Any) -> np.ndarray | None:
    """``value`` as a float array, or None where it is not numbers."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


#: The largest bandwidth taken [rad/s]: beyond it omega^2 of any inertia is no stiffness a step holds.
MAX_BANDWIDTH = 1e5

#: A scenario key's type check and the type's name for messages ("must be <name>, got ...").
Check = tuple[Callable[[Any], bool], str]


def is_number(value: Any) -> bool:
    """A TOML integer or float (not a boolean)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_numbers(value: Any) -> bool:
    """A TOML list of numbers."""
    return isinstance(value, list) and all(is_number(v) for v in value)


def is_number_or_numbers(value: Any) -> bool:
    """A number, or a list of numbers."""
    return is_number(value) or is_numbers(value)


def is_string(value: Any) -> bool:
    """A TOML string."""
    return isinstance(value, str)


def is_boolean(value: Any) -> bool:
    """A TOML boolean."""
    return isinstance(value, bool)


def is_damping(value: Any) -> bool:
    """An arm's damping: a number, a list of numbers, or a table (a damping ratio)."""
    return is_number_or_numbers(value) or isinstance(value, dict)


def is_table(value: Any) -> bool:
    """A TOML table."""
    return isinstance(value, dict)


def is_target(value: Any) -> bool:
    """A target: a list of numbers, a string (a name or a form) or a table (a path)."""
    return isinstance(value, (str, dict)) or is_numbers(value)


def rotation_of(quaternion: Sequence[float], where: str) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w); ParameterError unless it is one."""
    values = floats(quaternion)  # (a string, a table: none)
    values = None if values is None or values.dtype.kind not in "fiu" else values.ravel()
    if values is None or values.shape != (4,) or not np.all(np.isfinite(values)):
        raise ParameterError(
            where, f"must be a quaternion of 4 finite numbers [x, y, z, w], got {quaternion!r}"
        )
    if abs(np.linalg.norm(values) - 1.0) > 1e-6:
        raise ParameterError(
            where, f"is not a unit quaternion (norm {np.linalg.norm(values):.6g}): {values.tolist()}"
        )
    x, y, z, w = values / np.linalg.norm(values)
    return pin.Quaternion(w, x, y, z).matrix()


def available_memory() -> int:
    """The machine's memory available now [bytes] (its physical memory where that is not known)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (OSError, ValueError, AttributeError):
        return 1 << 34
