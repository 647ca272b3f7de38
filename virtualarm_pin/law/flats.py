r"""A point kept on a plane or on a line: a tool held on a table while it wipes, a point kept on an axis.

``target = { plane = { point = [x, y, z], normal = [nx, ny, nz] } }`` or
``target = { line = { point = [x, y, z], direction = [dx, dy, dz] } }`` [m]. With N the rows of an
orthonormal basis of the directions the point may not move along (a plane: its unit normal, one
row; a line: two unit vectors normal to its direction) and :math:`p_0` the flat's point,

.. math::
    e = N (p_0 - X), \qquad J = -\partial e/\partial\theta = N J_X, \qquad
    W_{flat} = \tfrac12 k\, |e|^2 = \tfrac12 k\, d^2

with d the point's distance to the flat and k its ``stiffness`` [N/m] (one number). Its force
:math:`J^\top k e = -\partial W/\partial\theta` (eq. (10) with this e) pulls the point straight
back to the flat and leaves it free along it: the other tasks, the potential and the damping
decide where on the flat it goes. The flat is fixed in the world, so H stays a certificate; the
step API's ``set_target(name, xyz)`` moves its point to xyz (its normal or direction kept). What
it records and shows as its target (``X_target``) is the flat's point nearest the arm's point.
"""

from __future__ import annotations

import dataclasses
from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import Check, as_vector, positive
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.site import ArmSite
from virtualarm_pin.law.tasks import LWA, Task
from virtualarm_pin.law.terms import Field, Report, Scene
from virtualarm_pin.model.frames import frame_jacobian

if TYPE_CHECKING:
    from virtualarm_pin.model.arms import VirtualArm


@dataclass(frozen=True)
class FlatTask(Task):
    """The arm's point kept on a flat through ``point`` whose normals are the rows of ``normals``.

    Attributes:
        point: p_0, a point of the flat, world (3,) [m].
        normals: N (k, 3), orthonormal rows: the directions the point is held along.
        weight: k on each row [N/m].

    """

    kind: ClassVar[str]
    target_key: ClassVar[str] = "position"
    follows_state: ClassVar[bool] = True  # its target shown is the nearest point of the flat
    fields: ClassVar[tuple[Field, ...]] = (Field("X_target", ("n", 3), "their targets [m]", target=True),)
    #: the name of the flat's vector in its target table (the table's key is its one ``claims``)
    vector: ClassVar[str]
    point: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    normals: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3)[2:])

    def error(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """N (p_0 - X) [m] (places the arm's frame in ``data.oMf``)."""
        return self.normals @ (self.point - pin.updateFramePlacement(model, data, self.frame_id).translation)

    def jacobian(self, model: pin.Model, data: pin.Data, t: float = 0.0) -> np.ndarray:
        """N J_X [m/rad or -]."""
        return self.normals @ frame_jacobian(model, data, self.frame_id, LWA)[:3]

    def rate(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """Zero: the flat is fixed."""
        return np.zeros(len(self.normals))

    def acceleration(
        self, model: pin.Model, data: pin.Data, t: float, motion: pin.Data, scale: float = 1.0
    ) -> np.ndarray:
        """Less N times the point's drift acceleration [m/s^2]."""
        return -self.normals @ pin.getFrameClassicalAcceleration(model, motion, self.frame_id, LWA).linear

    def goal(self, model: pin.Model, data: pin.Data, t: float) -> np.ndarray:
        """The flat's point nearest the arm's point, X + N^T N (p_0 - X) [m] (its frame placed)."""
        here = data.oMf[self.frame_id].translation  # placed by error() or the caller's kinematics
        return here + self.normals.T @ (self.normals @ (self.point - here))

    def records(self, model: pin.Model, data: pin.Data, t: float) -> dict[str, Any]:
        """X_target: the flat's point nearest the arm's point [m]."""
        return {"X_target": self.goal(model, data, t)}

    def retarget(self, target: np.ndarray) -> FlatTask:
        """The flat moved through ``target`` (3,) [m], its normals kept."""
        return dataclasses.replace(self, point=np.array(target, dtype=float))

    def compiled(self) -> dict[str, Any]:
        """Its point [m], its normals (as vectors) and its weight [N/m]."""
        normals = {f"normal{i}": n for i, n in enumerate(self.normals)}
        return {"weight": self.weight, "vectors": {"point": self.point, **normals}}

    @staticmethod
    @abstractmethod
    def basis(vector: np.ndarray) -> np.ndarray:
        """The normals (rows) of this kind's flat, from its unit vector."""

    @classmethod
    def from_arm(cls, arm: VirtualArm, site: ArmSite) -> FlatTask | None:
        """``target = { <table> = { point, <vector> } }``, ``stiffness`` one number [N/m]; None otherwise.

        Raises:
            ParameterError: an unknown key, a point or vector not 3 finite numbers, a zero
                vector, a stiffness not one positive number, an approach.

        """
        table, key = arm.target, cls.claims[0]
        if not (isinstance(table, Mapping) and key in table):
            return None
        where = f"{site.place}.target"
        if set(table) != {key}:
            raise ParameterError(where, f"a {key} target has the key {key} alone")
        flat = table[key]
        where = f"{where}.{key}"
        if not isinstance(flat, Mapping) or set(flat) != {"point", cls.vector}:
            raise ParameterError(where, f"must be a table {{ point = [x, y, z], {cls.vector} = [x, y, z] }}")
        point, vector = (_three(flat[key], f"{where}.{key}") for key in ("point", cls.vector))
        length = float(np.linalg.norm(vector))
        if length < 1e-9:
            raise ParameterError(f"{where}.{cls.vector}", f"must not be zero, got {vector.tolist()}")
        if arm.approach:
            raise ParameterError(f"{site.place}.approach", f"is for a point target: this one is a {key}")
        stiffness = as_vector(arm.spring_stiffness, 1)
        weight = positive(stiffness, 1, f"{site.place}.stiffness", "stiffness", "N/m")
        normals = cls.basis(vector / length)
        return cls(
            frame_id=site.frame_id,
            axes=(0, 1, 2),
            weight=np.full(len(normals), float(weight[0])),
            point=point,
            normals=normals,
        )


def _three(value: Any, where: str) -> np.ndarray:
    """Three finite numbers [m], or ParameterError naming ``where``."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = np.zeros(0)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ParameterError(where, f"must be 3 finite numbers [x, y, z], got {value!r}")
    return array


@dataclass(frozen=True)
class PlaneTask(FlatTask):
    """The arm's point kept on a plane: one row, its unit normal."""

    kind: ClassVar[str] = "plane"
    claims: ClassVar[tuple[str, ...]] = ("plane",)
    vector: ClassVar[str] = "normal"
    keys: ClassVar[dict[str, Check]] = {}

    @staticmethod
    def basis(vector: np.ndarray) -> np.ndarray:
        """The unit normal, as one row."""
        return vector[None, :]


@dataclass(frozen=True)
class LineTask(FlatTask):
    """The arm's point kept on a line: two rows, unit vectors normal to its direction."""

    kind: ClassVar[str] = "line"
    claims: ClassVar[tuple[str, ...]] = ("line",)
    vector: ClassVar[str] = "direction"
    keys: ClassVar[dict[str, Check]] = {}

    @staticmethod
    def basis(vector: np.ndarray) -> np.ndarray:
        """Two orthonormal rows normal to the unit direction."""
        other = np.eye(3)[int(np.argmin(np.abs(vector)))]
        first = np.cross(vector, other)
        first /= np.linalg.norm(first)
        return np.array([first, np.cross(vector, first)])


#: The task kinds of this module, in the order their fields stand in the record.
KINDS = (PlaneTask, LineTask)
#: How the replay draws a flat: a plane as a square of this side, a line as a rod this long [m].
DRAWN = 1.0


@dataclass(frozen=True)
class Sheet:
    """A thin box the replay draws a flat as: full sizes [m] and its world placement."""

    dimensions: tuple[float, float, float]
    placement: pin.SE3
    shape: ClassVar[str] = "box"


class FlatReport(Report):
    """What the plane and line tasks report: their flats in a result's meta, drawn by the replay."""

    kind: ClassVar[str] = "plane"  # and "line"

    @classmethod
    def meta(cls, system: Any) -> dict[str, Any]:
        """Each flat: its arm, kind, point [m] and normals (``flats``); {} where there is none."""
        flats = [
            {"arm": arm.name, "kind": t.kind, "point": t.point.tolist(), "normals": t.normals.tolist()}
            for arm in system.resolved
            for t in arm.tasks
            if isinstance(t, FlatTask)
        ]
        return {"flats": flats} if flats else {}

    @classmethod
    def scene(cls, result: Any, robot: Any) -> Scene | None:
        """Each flat, translucent, centred on its arm's target at the start (the flat's nearest point)."""
        flats = result.meta.get("flats", [])
        if not flats:
            return None
        shapes = []
        for flat in flats:
            size, rotation = sheet_of(np.array(flat["normals"]))
            centre = result.X_target[0, result.arm_names.index(flat["arm"])]
            sheet = Sheet(size, pin.SE3(rotation, np.asarray(centre, dtype=float)))
            shapes.append((f"flats/{flat['arm']}", sheet, 0x4C9BE8, 0.3))
        names = [f["arm"] for f in flats]
        return Scene(fixed=shapes, moving=[], show=lambda q, t: [], facts=lambda: {"flats": names})

    @classmethod
    def attached(cls, system: Any) -> dict[str, list[tuple[str, tuple[float, float, float], np.ndarray]]]:
        """Each flat as a sheet on its arm's target handle (dragging the handle moves the flat)."""
        return {
            arm.name: [("flat", *sheet_of(t.normals))]
            for arm in system.resolved
            for t in arm.tasks
            if isinstance(t, FlatTask)
        }


def sheet_of(normals: np.ndarray) -> tuple[tuple[float, float, float], np.ndarray]:
    """How a flat is drawn: its full sizes [m] and the rotation of its z onto the flat's axis.

    A plane is a thin square about its normal, a line a thin rod along its direction.
    """
    along = normals[0] if len(normals) == 1 else np.cross(normals[0], normals[1])
    size = (DRAWN, DRAWN, 0.002) if len(normals) == 1 else (0.006, 0.006, DRAWN)
    return size, pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), along).matrix()
