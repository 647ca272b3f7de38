r"""Obstacles (``[[obstacles]]``) and how the subsystems keep the robot clear of them (``[avoidance]``).

A *body* is one convex piece of the robot's collision geometry (a mesh is taken as its convex
hull), or an arm's point where its link has no collision geometry at all. For a body b and a
static obstacle o, :math:`d_{bo}(\theta)` is their signed distance (coal; negative: the depth of
a penetration). Within the influence distance d0 (``[avoidance] distance``) a repulsive potential
acts,

.. math::
    U_{bo} = \tfrac12 \eta \left(\tfrac{1}{d} - \tfrac{1}{d_0}\right)^2 \quad (d < d_0), \qquad
    U_{bo} = 0 \quad (d \ge d_0), \qquad \eta = \mathrm{gain}\; d_0^2 \;[\mathrm{J\,m^2}]

that is :math:`U = \tfrac{\mathrm{gain}}{2} (d_0/d - 1)^2` with ``gain`` in joules (U = gain/2 at
d = d0/2), zero with a zero slope at d0, its curvature there gain/d0^2 [N/m]. Below d0/10 it
continues by its second-order Taylor polynomial (:func:`~virtualarm_pin.law.limits.band_profile`,
the joint-limit barrier's profile), so a penetration gets a finite, growing push instead of a NaN.

With p the witness point on the body (moving with its link) and n the unit normal from the
obstacle toward p, :math:`\partial d / \partial\theta = J_p^\top n` (:math:`J_p` the linear
Jacobian of p), so the subsystem that watches b adds

.. math::
    \tau^i \mathrel{+}= -\partial U_{bo} / \partial\theta = -U'(d)\, J_p^\top n

where the distance is smooth. Every body is watched by one subsystem only (:func:`watchers`):
the first arm on its joint, else the first arm on the nearest joint further out, else nearer the
base; an arm whose joint has no collision geometry watches its own point. Each subsystem needs
only its own bodies and the obstacles. U counts in H (with the joint-limit barrier, recorded as
``U``), so with static obstacles H never rises in continuous time, and since every term is
non-negative, U_bo(d) <= H(0) for every pair: the clearance stays above
:func:`clearance_bound` (while that is above d0/10).
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import coal
import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import (
    Check,
    is_boolean,
    is_number,
    is_numbers,
    is_string,
    rotation_of,
    unique,
)
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.limits import CONTINUATION, band_profile
from virtualarm_pin.law.paths import Path, parse_path
from virtualarm_pin.law.terms import Build, Field, Kinematics, Scene, Term, TermOutput

if TYPE_CHECKING:
    from virtualarm_pin.model.mjcf import WorldGeom

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: Obstacle shapes and the keys that size them (docs/scenarios.md); capsules and cylinders along z.
SHAPES: dict[str, tuple[str, ...]] = {
    "sphere": ("radius",),
    "box": ("size",),
    "capsule": ("radius", "length"),
    "cylinder": ("radius", "length"),
}
#: GJK's tolerance [m]: tighter than coal's 1e-6, so that distances are smooth to finite differences.
GJK_TOLERANCE = 1e-9
#: The clearance guaranteed where ``[avoidance]`` sets neither clearance nor gain, as a part of d0.
DEFAULT_CLEARANCE = 0.25
#: The gain [J] the bodies' repulsion at the start is measured with, where the gain is to be chosen.
PROVISIONAL_GAIN = 1.0
#: The smallest gain chosen [J] (where the start holds almost no energy, any gain guarantees it).
MIN_GAIN = 1e-3


def is_position(value: Any) -> bool:
    """An obstacle's position: 3 numbers, or a table (a path of its centre)."""
    return isinstance(value, dict) or is_numbers(value)


def shape_geometry(shape: str, dimensions: Sequence[float], vertices: np.ndarray | None = None) -> Any:
    """The coal shape: sphere (radius), box (full sizes), capsule/cylinder (radius, length), convex."""
    if shape == "sphere":
        return coal.Sphere(dimensions[0])
    if shape == "box":
        return coal.Box(*dimensions)
    if shape == "capsule":
        return coal.Capsule(*dimensions)
    if shape == "cylinder":
        return coal.Cylinder(*dimensions)
    points = coal.StdVec_Vec3s()
    for vertex in np.asarray(vertices, dtype=float):
        points.append(vertex)
    return coal.Convex.convexHull(points, True, None)


def bounding_sphere(
    shape: str, dimensions: Sequence[float], vertices: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """A sphere around the shape in its own frame: centre (3,) [m] and radius [m] (the broad phase)."""
    d = dimensions
    if shape == "convex":
        points = np.asarray(vertices, dtype=float)
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        return centre, float(np.max(np.linalg.norm(points - centre, axis=1)))
    if shape == "sphere":
        radius = d[0]
    elif shape == "box":
        radius = 0.5 * math.hypot(*d)
    elif shape == "capsule":
        radius = d[0] + 0.5 * d[1]
    else:  # cylinder
        radius = math.hypot(d[0], 0.5 * d[1])
    return np.zeros(3), float(radius)


@dataclass(frozen=True)
class AvoidanceConfig:
    """The ``[avoidance]`` table.

    Attributes:
        distance: d0, the influence distance [m]: no effect beyond it.
        gain: the repulsion's strength [J]: U = gain/2 (d0/d - 1)^2. None: chosen when the
            system is built, the smallest that guarantees ``clearance`` (:func:`certifying_gain`).
        clearance: the distance to every obstacle [m] the energy bound must guarantee (below d0).
            None: d0/4 where ``gain`` is not given either; else only what ``gain`` gives.
        self_collision: the robot's own bodies kept apart too, with the same d0 and gain
            (``[avoidance] self``, :mod:`~virtualarm_pin.law.self_collision`).

    """

    distance: float = 0.1
    gain: float | None = None
    clearance: float | None = None
    self_collision: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.self_collision, bool):
            raise ParameterError("avoidance.self", f"must be true or false, got {self.self_collision!r}")
        for key in ("distance", "gain", "clearance"):
            value = getattr(self, key)
            if value is not None and (not np.isfinite(value) or value <= 0):
                raise ParameterError(f"avoidance.{key}", f"must be positive and finite, got {value}")
        if self.clearance is not None and self.clearance >= self.distance:
            raise ParameterError(
                "avoidance.clearance",
                f"must be below the influence distance {self.distance:g} m (no repulsion beyond it), "
                f"got {self.clearance:g} m",
            )

    @property
    def wanted(self) -> float | None:
        """The clearance to guarantee [m]: ``clearance``, d0/4 where neither it nor the gain is given."""
        if self.clearance is None and self.gain is None:
            return DEFAULT_CLEARANCE * self.distance
        return self.clearance

    def profile(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """U [J], dU/dd [N] and d2U/dd2 [N/m] at distances d [m] (a gain must be set by then)."""
        d0 = self.distance
        if self.gain is None:
            raise ValueError("the avoidance's gain is chosen when the system is built")
        return band_profile(d, d0, self.gain / (d0 * d0))


@dataclass(frozen=True)
class Solid:
    """A convex shape placed in a frame: what coal measures distances between.

    Attributes:
        name: its name (messages, the replay).
        shape: one of :data:`SHAPES`, or "convex" (a mesh's hull).
        dimensions: radius; or a box's full edge lengths (x, y, z); or radius and length [m]
            (empty for a convex).
        placement: its pose in its frame: the world's for an obstacle, its joint's for a body.
        vertices: a convex's mesh vertices in its own frame (k, 3) [m], else None.
        joint: the joint whose frame it is in (0: the world, or the robot's fixed base).

    """

    name: str
    shape: str
    dimensions: tuple[float, ...]
    placement: pin.SE3
    vertices: np.ndarray | None = None
    joint: int = 0

    def geometry(self) -> Any:
        """Its coal shape."""
        return shape_geometry(self.shape, self.dimensions, self.vertices)

    def bound(self) -> tuple[np.ndarray, float]:
        """Its bounding sphere: centre in its frame (3,) [m], radius [m]."""
        centre, radius = bounding_sphere(self.shape, self.dimensions, self.vertices)
        return self.placement.act(centre), radius

    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``ShapeSpec``."""
        centre, radius = self.bound()
        return {
            "spec": "ShapeSpec",
            "shape": self.shape,
            "dimensions": list(self.dimensions),
            "vertices": np.zeros((0, 3)) if self.vertices is None else self.vertices,
            "rotation": self.placement.rotation,
            "position": self.placement.translation,
            "joint": self.joint,
            "centre": centre,
            "bound": radius,
        }


@dataclass(frozen=True)
class Obstacle(Solid):
    """An obstacle placed in the world: static, or its centre on a ``path`` (its placement: at t = 0)."""

    path: Path | None = None

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str) -> Obstacle:
        """From an ``[[obstacles]]`` table (types already checked by the scenario schema).

        Raises:
            ParameterError: an unknown shape, a missing or non-positive size, a position that is
                not 3 finite numbers, an orientation that is not a unit quaternion.

        """
        shape = table.get("shape")
        if shape not in SHAPES:
            raise ParameterError(f"{where}.shape", f"unknown shape {shape!r}; valid: {', '.join(SHAPES)}")
        dimensions: list[float] = []
        for key in SHAPES[shape]:
            if key not in table:
                raise ParameterError(
                    where, f"a {shape} needs {' and '.join(SHAPES[shape])}; {key!r} is missing"
                )
            value = np.atleast_1d(np.asarray(table[key], dtype=float))
            size = 3 if key == "size" else 1
            if value.shape != (size,) or not np.all(np.isfinite(value)) or np.any(value <= 0):
                unit = "3 positive finite numbers (full edge lengths)" if size == 3 else "positive and finite"
                raise ParameterError(f"{where}.{key}", f"must be {unit} [m], got {table[key]!r}")
            dimensions += value.tolist()
        extra = sorted(k for k in ("radius", "size", "length") if k in table and k not in SHAPES[shape])
        if extra:
            raise ParameterError(
                f"{where}.{extra[0]}", f"a {shape} has no {extra[0]} (it takes {', '.join(SHAPES[shape])})"
            )
        path = None
        if isinstance(table.get("position"), dict):  # a path of its centre, as a target's
            path = parse_path(table["position"], f"{where}.position")
            position = path.position(0.0)[0]
        else:
            position = np.asarray(table.get("position", [np.nan]), dtype=float).ravel()
            if position.shape != (3,) or not np.all(np.isfinite(position)):
                raise ParameterError(
                    f"{where}.position",
                    f"must be 3 finite numbers [m] or a path, got {table.get('position')!r}",
                )
        rotation = rotation_of(table.get("orientation", [0.0, 0.0, 0.0, 1.0]), f"{where}.orientation")
        return cls(str(table["name"]), shape, tuple(dimensions), pin.SE3(rotation, position), path=path)

    def mujoco_geom(self) -> tuple[str, list[float], np.ndarray, np.ndarray]:
        """As MuJoCo takes it: geom type, size (half extents), position, quaternion (w x y z)."""
        d = self.dimensions
        if self.shape == "sphere":
            size = [d[0]]
        elif self.shape == "box":
            size = [x / 2 for x in d]
        else:  # capsule, cylinder: radius and half length
            size = [d[0], d[1] / 2]
        q = pin.Quaternion(self.rotation)
        return self.shape, size, self.position, np.array([q.w, q.x, q.y, q.z])

    @property
    def position(self) -> np.ndarray:
        """Its centre in the world (3,) [m]."""
        return self.placement.translation

    @property
    def rotation(self) -> np.ndarray:
        """Its orientation in the world (3, 3)."""
        return self.placement.rotation


@dataclass(frozen=True)
class Body(Solid):
    """A convex piece of the robot that a subsystem keeps clear of the obstacles (on ``joint``).

    Its name is the collision geometry's, or ``point of <arm>`` for an arm's point.
    """


def body_of(geometry: pin.GeometryObject) -> Body | None:
    """The body of a collision geometry object; None for another shape (with a warning unless on the base)."""
    shape = geometry.geometry
    kind = type(shape).__name__
    common = {
        "name": geometry.name,
        "joint": int(geometry.parentJoint),
        "placement": pin.SE3(geometry.placement),
    }
    if kind == "Sphere":
        return Body(shape="sphere", dimensions=(float(shape.radius),), **common)
    if kind == "Box":
        return Body(shape="box", dimensions=tuple(float(x) for x in 2.0 * shape.halfSide), **common)
    if kind in ("Capsule", "Cylinder"):
        return Body(
            shape=kind.lower(), dimensions=(float(shape.radius), 2.0 * float(shape.halfLength)), **common
        )
    if kind.startswith("BVHModel"):
        return Body(shape="convex", dimensions=(), vertices=np.array(shape.vertices(), dtype=float), **common)
    if kind.startswith("Convex"):
        return Body(shape="convex", dimensions=(), vertices=np.array(shape.points(), dtype=float), **common)
    if geometry.parentJoint > 0:  # on the fixed base (a floor plane, say) it cannot move anyway
        warnings.warn(
            f"collision geometry {geometry.name}: a {kind} is not kept clear of obstacles", stacklevel=2
        )
    return None


def robot_bodies(collision: pin.GeometryModel) -> list[Body]:
    """The bodies of a collision model, in its order (shapes GJK lacks left out, see :func:`body_of`)."""
    return [b for g in collision.geometryObjects if (b := body_of(g)) is not None]


def watchers(
    model: pin.Model, collision: pin.GeometryModel, frame_ids: Sequence[int], arm_names: Sequence[str]
) -> tuple[list[Body], list[tuple[int, ...]]]:
    """The robot's bodies and, per arm, the indices of those its subsystem watches.

    Every moving body is watched by one arm: the first arm on its joint, else the first arm on
    the nearest joint further out on its branch, else the nearest one toward the base (else, on
    a branch without arms, the last arm). An arm whose joint has no
    collision geometry watches its own point (a sphere of radius 0). Bodies on the fixed base
    (joint 0) are in the list, watched by nobody (they count in the clearance only).
    """
    bodies = robot_bodies(collision)
    carriers = [int(model.frames[f].parentJoint) for f in frame_ids]
    with_geometry = {b.joint for b in bodies}
    watched: list[list[int]] = [[] for _ in frame_ids]
    for index, body in enumerate(bodies):
        if body.joint == 0:
            continue
        outward = [j for j in carriers if body.joint in model.supports[j]]  # on its branch, further out
        inward = [j for j in carriers if j in model.supports[body.joint]]
        joint = min(outward) if outward else max(inward) if inward else max(carriers)
        watched[carriers.index(joint)].append(index)
    for i, (frame_id, joint, name) in enumerate(zip(frame_ids, carriers, arm_names)):
        if joint not in with_geometry:
            placement = pin.SE3(model.frames[frame_id].placement)
            bodies.append(Body(f"point of {name}", "sphere", (0.0,), placement, joint=joint))
            watched[i].append(len(bodies) - 1)
    return bodies, [tuple(w) for w in watched]


class Avoidance:
    """The obstacles and the robot's bodies: distances, the repulsion U and its gradient.

    Args:
        obstacles: the static obstacles.
        bodies: the robot's bodies (:func:`watchers`).
        config: d0 and the gain.

    """

    def __init__(
        self, obstacles: Sequence[Obstacle], bodies: Sequence[Body], config: AvoidanceConfig
    ) -> None:
        self.obstacles, self.bodies, self.config = tuple(obstacles), tuple(bodies), config
        self._obstacle_shapes = [(o.geometry(), coal.Transform3s(o.rotation, o.position)) for o in obstacles]
        self._body_shapes = [b.geometry() for b in bodies]
        self._request = coal.DistanceRequest()
        self._request.gjk_tolerance = GJK_TOLERANCE
        self._result = coal.DistanceResult()
        self._base = [i for i, b in enumerate(bodies) if b.joint == 0]
        self._body_bounds = [b.bound() for b in bodies]
        self._obstacle_bounds = [o.bound() for o in obstacles]
        self._paths = [(i, o.path, o.rotation) for i, o in enumerate(obstacles) if o.path is not None]
        self._time = 0.0  # where the obstacles on paths are

    @property
    def moving(self) -> bool:
        """Whether an obstacle follows a path."""
        return bool(self._paths)

    def at(self, t: float) -> None:
        """The obstacles on paths where they are at time t [s]."""
        if t != self._time:
            for index, path, rotation in self._paths:
                self.move(index, pin.SE3(rotation, path.position(t)[0]))
            self._time = t

    @classmethod
    def of_robot(
        cls,
        model: pin.Model,
        collision: pin.GeometryModel,
        frame_ids: Sequence[int],
        arm_names: Sequence[str],
        obstacles: Sequence[Obstacle],
        config: AvoidanceConfig | None,
        data: pin.Data,
    ) -> tuple[Avoidance, list[tuple[int, ...]]]:
        """The avoidance of a robot with arms at ``frame_ids``, and which bodies each arm watches.

        Raises:
            ParameterError: repeated obstacle names; a body inside an obstacle in the start
                posture (kinematics in ``data``).

        """
        unique((o.name for o in obstacles), "obstacles", "obstacle")
        bodies, watched = watchers(model, collision, frame_ids, arm_names)
        avoidance = cls(obstacles, bodies, config or AvoidanceConfig())
        avoidance.check_start(data)
        return avoidance, watched

    def move(self, index: int, placement: pin.SE3) -> None:
        """Obstacle ``index`` at ``placement`` in the world from now on (the step API's set_obstacle)."""
        obstacle = dataclasses.replace(self.obstacles[index], placement=pin.SE3(placement))
        self.obstacles = (*self.obstacles[:index], obstacle, *self.obstacles[index + 1 :])
        geometry = self._obstacle_shapes[index][0]
        self._obstacle_shapes[index] = (geometry, coal.Transform3s(obstacle.rotation, obstacle.position))
        self._obstacle_bounds[index] = obstacle.bound()
        self.__dict__.pop("base_clearance", None)  # the fixed base's, measured again when asked

    def pair(self, data: pin.Data, body: int, obstacle: int) -> tuple[float, np.ndarray, np.ndarray]:
        """Signed distance d [m], witness point p on the body (3,) [m] and normal n (obstacle to p)."""
        b = self.bodies[body]
        pose = data.oMi[b.joint] * b.placement
        shape, placement = self._obstacle_shapes[obstacle]
        result = self._result
        result.clear()
        d = coal.distance(
            self._body_shapes[body],
            coal.Transform3s(pose.rotation, pose.translation),
            shape,
            placement,
            self._request,
            result,
        )
        return float(d), result.getNearestPoint1().copy(), -np.asarray(result.normal, dtype=float)

    def body_clearance(self, data: pin.Data, body: int) -> float:
        """The body's smallest distance to any obstacle [m] (inf without obstacles)."""
        return min((self.pair(data, body, o)[0] for o in range(len(self.obstacles))), default=math.inf)

    @functools.cached_property
    def base_clearance(self) -> float:
        """The fixed base's smallest distance to any obstacle [m] (static: computed from any data)."""
        data = pin.Data(pin.Model())
        return min((self.body_clearance(data, b) for b in self._base), default=math.inf)

    def check_start(self, data: pin.Data) -> None:
        """Refuse a start posture (kinematics in ``data``) where a body is inside an obstacle.

        Raises:
            ParameterError: naming the obstacle, the body and the depth.

        """
        for o, obstacle in enumerate(self.obstacles):
            for b, body in enumerate(self.bodies):
                d = self.pair(data, b, o)[0]
                if d < 0:
                    raise ParameterError(
                        f"obstacles[{o}]",
                        f"{obstacle.name!r} overlaps {body.name} by {-d * 1000:.1f} mm in the start posture: "
                        "move it, or start the robot clear of it",
                    )

    def evaluate(
        self, model: pin.Model, data: pin.Data, bodies: Sequence[int]
    ) -> tuple[float, np.ndarray, float]:
        """U [J] and dU/dtheta (nv,) [N m] of ``bodies``, and their clearance [m].

        ``data`` holds the kinematics (``computeJointJacobians`` done). The broad phase: the
        distance of two bounding spheres is a lower bound of the pair's; pairs are taken in the
        order of that bound, each computed exactly while its bound is below d0 (it may push) or
        below the smallest distance found so far (it may be the clearance), so the clearance is
        exact and most pairs far apart cost no GJK.
        """
        gradient = np.zeros(model.nv)
        energy, clearance = 0.0, math.inf
        d0 = self.config.distance
        candidates = []
        for body in bodies:
            centre, radius = self._body_bounds[body]
            world = data.oMi[self.bodies[body].joint].act(centre)
            for obstacle, (other, other_radius) in enumerate(self._obstacle_bounds):
                bound = float(np.linalg.norm(world - other)) - radius - other_radius
                candidates.append((bound, body, obstacle))
        near = []
        for bound, body, obstacle in sorted(candidates):
            if bound >= d0 and bound >= clearance:
                break
            d, p, n = self.pair(data, body, obstacle)
            clearance = min(clearance, d)
            if d < d0:
                near.append((d, p, n, self.bodies[body].joint))
        if near:
            values, slopes, _ = self.config.profile(np.array([d for d, *_ in near]))
            energy = float(values.sum())
            for slope, (_, p, n, joint) in zip(slopes, near):
                gradient += slope * (n @ point_jacobian(model, data, joint, p))  # U'(d) J_p^T n
        return energy, gradient, clearance

    def curvature(self, model: pin.Model, data: pin.Data, bodies: Sequence[int]) -> np.ndarray:
        """U''(d) J_p^T n n^T J_p summed over the pairs within d0 (nv, nv) [N m/rad]: the step check's."""
        K = np.zeros((model.nv, model.nv))
        for body in bodies:
            for obstacle in range(len(self.obstacles)):
                d, p, n = self.pair(data, body, obstacle)
                if d < self.config.distance:
                    row = n @ point_jacobian(model, data, self.bodies[body].joint, p)
                    K += float(self.config.profile(np.array(d))[2]) * np.outer(row, row)
        return K


@dataclass(frozen=True)
class Repulsion(Term):
    """The repulsion of the bodies a subsystem watches, -U'(d) J_p^T n per pair within d0 (channel "guard").

    It records ``clearance``: its bodies' and the fixed base's smallest distance to an obstacle [m].

    Attributes:
        avoidance: the obstacles and the robot's bodies.
        bodies: the indices (into ``avoidance.bodies``) of the bodies this subsystem watches.

    """

    kind: ClassVar[str] = "obstacles"
    channel: ClassVar[str] = "guard"
    fields: ClassVar[tuple[Field, ...]] = (
        Field(
            "clearance",
            (),
            "the robot's smallest distance to an obstacle [m] (inf: none)",
            contract=False,
            fill=math.inf,
            combine="min",
            always=False,
        ),
    )
    info_key: ClassVar[str] = "obstacles"
    keywords: ClassVar[tuple[str, ...]] = ("obstacles", "avoidance")
    parts: ClassVar[tuple[str, ...]] = ("avoidance",)
    sections: ClassVar[dict[str, dict[str, Check]]] = {
        "obstacles": {
            "name": (is_string, "a string"),
            "shape": (
                is_string,
                'a string ("sphere", "box", "capsule" or "cylinder")',
            ),
            "radius": (is_number, "a number [m]"),
            "size": (is_numbers, "a list of 3 numbers [m]"),
            "length": (is_number, "a number [m]"),
            "position": (is_position, "a list of 3 numbers [m], or a path table"),
            "orientation": (is_numbers, "a quaternion [x, y, z, w]"),
        },
        "avoidance": {
            "distance": (is_number, "a number [m]"),
            "gain": (is_number, "a number [J]"),
            "clearance": (is_number, "a number [m]"),
            "self": (is_boolean, "true or false"),
        },
    }
    arrays: ClassVar[dict[str, tuple[str, ...]]] = {"obstacles": ("shape", "position")}
    avoidance: Avoidance
    bodies: tuple[int, ...]

    moving_reason: ClassVar[str] = "an obstacle moves"

    @property
    def moving(self) -> bool:
        """Whether an obstacle follows a path (H is then no certificate)."""
        return self.avoidance.moving

    def evaluate(self, kinematics: Kinematics, lam: float) -> TermOutput:
        """-dU/dtheta of its bodies [N m], their U [J] and their clearance [m]."""
        self.avoidance.at(kinematics.t)
        energy, gradient, clearance = self.avoidance.evaluate(kinematics.model, kinematics.data, self.bodies)
        return -gradient, energy, {"clearance": min(clearance, self.avoidance.base_clearance)}

    @classmethod
    def build(cls, build: Build) -> tuple[dict[str, Any], list[tuple[Term, ...]]]:
        """``avoidance`` (the obstacles, the robot's bodies) and each arm's repulsion of its bodies.

        Raises:
            ParameterError: repeated obstacle names, a body inside an obstacle at the start.

        """
        obstacles = build.options.get("obstacles") or ()
        if not obstacles:
            return {"avoidance": None}, [() for _ in build.frame_ids]
        config = build.options.get("avoidance") or AvoidanceConfig()
        collision = build.robot.geometry()[1]
        avoidance, watched = Avoidance.of_robot(
            build.model,
            collision,
            build.frame_ids,
            build.names,
            obstacles,
            config if config.gain is not None else dataclasses.replace(config, gain=PROVISIONAL_GAIN),
            build.data,
        )
        terms: list[tuple[Term, ...]] = [(cls(avoidance, bodies),) if bodies else () for bodies in watched]
        if config.wanted is not None and not config.self_collision:  # else the self pairs' build does
            certify(avoidance, config, build, terms)
        return {"avoidance": avoidance}, terms

    @classmethod
    def compiled_spec(cls, terms: list[Term]) -> tuple[str, dict[str, Any]] | None:
        """The compiled ``AvoidanceSpec``: the obstacles, the fixed base's bodies and those the arms watch."""
        repulsions = [t for t in terms if isinstance(t, Repulsion)]
        avoidance = repulsions[0].avoidance
        watched = sorted({b for t in repulsions for b in t.bodies})
        base = [i for i, b in enumerate(avoidance.bodies) if b.joint == 0]  # the clearance counts them
        return "avoidance", {
            "obstacles": [o.compiled() for o in avoidance.obstacles],
            "paths": [o.path for o in avoidance.obstacles],
            "bodies": [avoidance.bodies[i].compiled() for i in base + watched],
            "distance": avoidance.config.distance,
            "gain": avoidance.config.gain,
        }

    @classmethod
    def compiled_refusal(cls, extension: Any) -> str | None:
        """Built without libcoal, or against another coal than the one loaded (a linked library)."""
        if not extension.HAS_COAL:
            return "obstacles are not compiled (the extension was built without libcoal)"
        if extension.COAL_VERSION != coal.__version__:  # its classes must be the headers'
            built = extension.COAL_VERSION
            return f"obstacles are not compiled for coal {coal.__version__} (the extension has {built})"
        return None

    @classmethod
    def scene(cls, result: Any, robot: Any) -> Scene:
        """The obstacles in dark grey, and each body of the robot tinted red while within d0 of one.

        An obstacle on a path (the scenario's) or moved during the run (a live session's
        ``obstacle_moves`` in the meta) is posed at each sample's time.
        """
        obstacles = [
            Obstacle(
                o["name"],
                o["shape"],
                tuple(o["dimensions"]),
                pin.XYZQUATToSE3(np.r_[o["position"], o["orientation"]]),  # quaternion x y z w
            )
            for o in result.meta.get("obstacles", [])
        ]
        ever: set[str] = set()
        bodies = [b for b in robot_bodies(robot.collision_model) if b.joint > 0] if obstacles else []
        config = AvoidanceConfig(**result.meta.get("avoidance", {}))
        avoidance = Avoidance(obstacles, bodies, config)
        model, data = robot.model, robot.model.createData()
        poses = _poses_in_time(result.meta, [o.name for o in obstacles])

        def show(q: np.ndarray, t: float) -> list[tuple[str, np.ndarray, bool]]:
            pin.forwardKinematics(model, data, q)
            shown = []
            for index, pose_at in poses.items():
                placement = pose_at(t)
                avoidance.move(index, placement)
                shown.append((f"obstacles/{obstacles[index].name}", placement.homogeneous, True))
            for k, body in enumerate(bodies):
                close = bool(avoidance.body_clearance(data, k) < config.distance)
                if close:
                    ever.add(body.name)
                shown.append(
                    (f"near/{body.name}", (data.oMi[body.joint] * body.placement).homogeneous, close)
                )
            return shown

        grey = [(f"obstacles/{o.name}", o, 0x3A3A3A, 0.8) for o in obstacles]  # darker than any arm
        return Scene(
            fixed=[shape for index, shape in enumerate(grey) if index not in poses],
            moving=[shape for index, shape in enumerate(grey) if index in poses]
            + [(f"near/{b.name}", b, 0xFF2020, 0.55) for b in bodies],
            show=show,
            facts=lambda: {"obstacles": [o.name for o in obstacles], "near": sorted(ever)},
        )

    @classmethod
    def summarize(cls, result: Any) -> dict[str, Any]:
        """``clearance``: the smallest recorded distance to an obstacle [m] and its time [s]."""
        if "clearance" not in result.arrays:
            return {}
        k = int(np.argmin(result.clearance))
        values: dict[str, Any] = {"clearance": (float(result.clearance[k]), float(result.t[k]))}
        guarantee = run_guarantee(result)
        return values | ({"clearance_guarantee": guarantee} if guarantee else {})

    @classmethod
    def summary_lines(cls, values: Mapping[str, Any]) -> list[str]:
        """The smallest clearance and when."""
        if "clearance" not in values:
            return []
        smallest, when = values["clearance"]
        lines = [f"  clearance to the obstacles: smallest {smallest * 1000:.2f} mm (t = {when:.3f} s)"]
        if "clearance_guarantee" in values:
            lines.append(guarantee_line(*values["clearance_guarantee"]))
        return lines

    @classmethod
    def sweep_columns(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """``clearance_min`` [m] (NaN without obstacles)."""
        return {"clearance_min": values["clearance"][0] if "clearance" in values else float("nan")}

    @classmethod
    def sweep_lines(cls, rows: list[dict[str, Any]]) -> list[str]:
        """The smallest clearance over the runs."""
        clearances = [
            r["clearance_min"] for r in rows if r.get("clearance_min", math.nan) == r.get("clearance_min")
        ]
        if not clearances:
            return []
        return [f"smallest clearance to an obstacle over the runs {min(clearances) * 1000:.1f} mm"]

    @classmethod
    def world_geoms(cls, system: Any) -> list[WorldGeom]:
        """Every obstacle as a static geom of the plant's world.

        Raises:
            ParameterError: an obstacle on a path (a static geom cannot follow it).

        """
        obstacles = system.avoidance.obstacles if system.avoidance is not None else ()
        for i, o in enumerate(obstacles):
            if o.path is not None:
                raise ParameterError(
                    f"obstacles[{i}].position",
                    f"{o.name!r} follows a path: MuJoCo's contacts take static obstacles (contacts = false)",
                )
        return [(o.name, *o.mujoco_geom()) for o in obstacles]

    @classmethod
    def meta(cls, system: Any) -> dict[str, Any]:
        """The obstacles and the avoidance's settings (what the replay draws)."""
        return obstacles_meta(system)

    @classmethod
    def options(cls, data: Mapping[str, Any], source: str) -> dict[str, Any]:
        """``obstacles`` (each [[obstacles]] table; unnamed ones obstacle0, ...) and ``avoidance``."""
        obstacles = [
            Obstacle.from_table({"name": f"obstacle{i}", **table}, f"{source}: obstacles[{i}]")
            for i, table in enumerate(data.get("obstacles", []))
        ]
        table = dict(data.get("avoidance", {}))
        if "self" in table:
            table["self_collision"] = table.pop("self")
        return {"obstacles": obstacles, "avoidance": AvoidanceConfig(**table)}

    @classmethod
    def info(cls, system: Any, start_energy: float) -> dict[str, Any]:
        """The obstacles, each body's start clearance and who watches it, the clearance H(0) keeps."""
        avoidance = system.avoidance
        if avoidance is None:
            return {}
        model = system.model
        data = model.createData()
        pin.forwardKinematics(model, data, system.q0)
        watcher = {b: arm.name for arm in system.resolved for b in watched_bodies(arm.terms)}
        return {
            "list": obstacles_meta(system)["obstacles"],
            "distance": avoidance.config.distance,
            "gain": avoidance.config.gain,
            "clearance": avoidance.config.clearance,
            "bodies": [
                {
                    "name": body.name,
                    "joint": model.names[body.joint],
                    "watched_by": watcher.get(i),
                    "start_clearance": avoidance.body_clearance(data, i),
                }
                for i, body in enumerate(avoidance.bodies)
            ],
            "H0_J": start_energy,
            "clearance_bound": clearance_bound(avoidance.config, start_energy),
        }

    @classmethod
    def info_lines(cls, section: dict[str, Any]) -> list[str]:
        """The obstacles, each body's start clearance and watcher, the clearance bound."""
        if not section:
            return []
        d0, gain, asked = section["distance"], section["gain"], section.get("clearance")
        chosen = f" (for a guaranteed clearance of {asked:g} m)" if asked is not None else ""
        count = len(section["list"])
        lines = [f"{count} obstacles, influence distance d0 = {d0:g} m, gain {gain:.4g} J{chosen}:"]
        for o in section["list"]:
            size = ", ".join(f"{d:g}" for d in o["dimensions"])
            position = ", ".join(f"{v:.3f}" for v in o["position"])
            lines.append(f"  {o['name']:<16s} {o['shape']} ({size}) m at ({position}) m")
        lines.append("start clearance of each body [m] (watched by):")
        for body in section["bodies"]:
            who = body["watched_by"] or "nobody: the fixed base"
            lines.append(
                f"  {body['name']:<24s} on {body['joint']:<16s} {body['start_clearance']:9.4f}  ({who})"
            )
        lines.append(
            f"  H(0) {section['H0_J']:.4g} J: while H does not rise, no body comes closer than "
            f"{section['clearance_bound']:.4g} m to an obstacle"
        )
        return lines

    def curvature(self, kinematics: Kinematics, lam: float) -> np.ndarray:
        """U''(d) J_p^T n n^T J_p of its pairs within d0 [N m/rad]."""
        self.avoidance.at(kinematics.t)
        return self.avoidance.curvature(kinematics.model, kinematics.data, self.bodies)

    def wall_stiffness(self, kinematics: Kinematics) -> np.ndarray:
        """gain/d0^2 J_p^T J_p summed over its bodies (at their origins, every direction) [N m/rad]."""
        model, data = kinematics.model, kinematics.data
        config = self.avoidance.config
        assert config.gain is not None
        out = np.zeros((model.nv, model.nv))
        for b in self.bodies:
            body = self.avoidance.bodies[b]
            point = (data.oMi[body.joint] * body.placement).translation
            jacobian = point_jacobian(model, data, body.joint, point)
            out += jacobian.T @ jacobian
        return config.gain / config.distance**2 * out


def watched_bodies(terms: Sequence[Term]) -> tuple[int, ...]:
    """The bodies (indices into the avoidance's bodies) that the repulsion terms among ``terms`` watch."""
    return tuple(b for t in terms if isinstance(t, Repulsion) for b in t.bodies)


def point_jacobian(model: pin.Model, data: pin.Data, joint: int, p: np.ndarray) -> np.ndarray:
    """The linear Jacobian (3, nv) of the world point p moving with ``joint`` [m/rad or -]."""
    J = pin.getJointJacobian(model, data, joint, LWA)
    return J[:3] - pin.skew(p - data.oMi[joint].translation) @ J[3:]  # v_p = v_o + omega x r


def clearance_bound(config: AvoidanceConfig, energy: float) -> float:
    """The smallest clearance [m] an H(0) = ``energy`` [J] allows (continuous time): U(d) <= H(0).

    U = gain/2 (d0/d - 1)^2 <= H(0) gives d >= d0 / (1 + sqrt(2 H(0) / gain)); below d0/10, where
    U is its Taylor continuation, the root of that quadratic (negative: a penetration that deep).
    """
    d0, gain = config.distance, config.gain
    if gain is None:
        raise ValueError("the avoidance's gain is chosen when the system is built")
    bound = d0 / (1.0 + math.sqrt(max(2.0 * energy / gain, 0.0)))
    xc = CONTINUATION * d0
    if bound >= xc:
        return bound
    value, slope, curvature = (float(a) for a in config.profile(np.array(xc)))
    # U(x_c + h) = value + slope h + curvature h^2 / 2 = energy, the root with h < 0
    return xc + (-slope - math.sqrt(slope * slope - 2.0 * curvature * (value - energy))) / curvature


def certify(
    avoidance: Avoidance, config: AvoidanceConfig, build: Build, terms: Sequence[Sequence[Term]]
) -> None:
    """Choose the gain that guarantees ``config.wanted`` (none given), or warn that the given one cannot.

    ``terms`` are the terms (per arm) whose energy scales with the gain (read from ``avoidance``);
    every other term of ``build`` counts as the rest of H(0).

    Where neither gain nor clearance is given and the start is too close for d0/4, the clearance
    asked is halved until it can be guaranteed (to d0/1000; then the gain is PROVISIONAL_GAIN).

    Raises:
        ParameterError: a clearance asked for that the bodies' start already breaks.

    """
    kinematics = Kinematics(build.model, build.model.createData(), build.q0)
    mine = {id(t) for arm in terms for t in arm}
    rest = float(
        sum(t.evaluate(kinematics, build.lam)[1] for arm in build.terms for t in arm if id(t) not in mine)
    )
    measured = avoidance.config.gain  # the gain the terms were built with
    assert measured is not None
    unit = float(sum(t.evaluate(kinematics, build.lam)[1] for arm in terms for t in arm)) / measured
    wanted = config.wanted
    assert wanted is not None
    needed = certifying_gain(config, wanted, rest, unit)
    while needed is None and config.clearance is None and wanted > 1e-3 * config.distance:
        wanted /= 2  # the default's clearance, from a start nearer than d0/4
        needed = certifying_gain(config, wanted, rest, unit)
    if needed is None and config.clearance is not None:
        raise ParameterError(
            "avoidance.clearance",
            f"{wanted:g} m cannot be guaranteed from this start: the robot's bodies start too close to "
            "the obstacles (or, with self = true, to each other); ask for a smaller clearance, or set "
            "the gain",
        )
    if config.gain is None:
        gain, clearance = (PROVISIONAL_GAIN, None) if needed is None else (max(needed, MIN_GAIN), wanted)
        avoidance.config = dataclasses.replace(config, gain=gain, clearance=clearance)
    elif needed is not None and config.gain < needed:
        warnings.warn(
            f"avoidance.gain = {config.gain:g} J cannot guarantee the clearance {wanted:g} m from "
            f"this start (H(0) = {rest + unit * config.gain:.4g} J): a gain of {needed:.4g} J would",
            stacklevel=3,
        )


def run_guarantee(result: Any) -> tuple[float, bool, bool] | None:
    """The clearance [m] a run's energy guarantees, whether H rose, whether certified; None: no gain.

    U <= H(t) <= max H: the bound of the run as it went.
    """
    config = AvoidanceConfig(**result.meta.get("avoidance", {}))
    if config.gain is None or result.meta.get("certified") is None:
        return None
    highest = float(np.max(result.H))
    return clearance_bound(config, highest), highest > float(result.H[0]), bool(result.meta["certified"])


def guarantee_line(bound: float, rose: bool, certified: bool) -> str:
    """The summary's line of what the energy guarantees: the bound [m], whether H rose, whether certified."""
    if not certified:
        why = "H is no certificate of this run (see below)"
    elif rose:
        why = "H rose above H(0) in this run (discrete steps); the bound is that of its largest H"
    else:
        why = "H never rose above H(0)"
    if bound > 0:
        return f"  clearance guaranteed by the energy: >= {bound * 1000:.2f} mm ({why})"
    return (
        f"  clearance guaranteed by the energy: none (its H allows {-bound * 1000:.2f} mm of "
        "penetration; [avoidance] clearance chooses a gain that guarantees one)"
    )


def certifying_gain(config: AvoidanceConfig, clearance: float, rest: float, unit: float) -> float | None:
    """The smallest gain [J] whose energy bound keeps every body ``clearance`` [m] clear, or None.

    H(0) = ``rest`` (every other term's energy at the start [J]) + gain ``unit`` (the repulsion's
    energy at the start per unit gain [-]), and a pair's U = gain phi(d) never exceeds H(0) while H
    does not rise: phi(clearance) gain >= rest + unit gain is the condition. None where no gain
    meets it (the bodies start as close as that already).
    """
    phi = float(dataclasses.replace(config, gain=1.0).profile(np.array(clearance))[0])  # U per unit gain
    return rest / (phi - unit) if phi > unit else None


def _poses_in_time(meta: dict[str, Any], names: list[str]) -> dict[int, Callable[[float], pin.SE3]]:
    """Obstacle index -> its world pose at time t [s], for those that move in a run.

    From the scenario's paths (``position = { waypoints, times }``) and the moves a live
    session recorded (``obstacle_moves``: [t, name, position, quaternion x y z w], by time).
    """
    tables = {o.get("name"): o for o in meta.get("scenario", {}).get("obstacles", []) or []}
    moves: dict[str, list[tuple[float, pin.SE3]]] = {}
    for t, name, position, quaternion in meta.get("obstacle_moves", []):
        moves.setdefault(name, []).append((float(t), pin.XYZQUATToSE3(np.r_[position, quaternion])))
    out: dict[int, Callable[[float], pin.SE3]] = {}
    for index, name in enumerate(names):
        table = tables.get(name, {})
        if name in moves:
            times = [t for t, _ in moves[name]]
            placements = [p for _, p in moves[name]]
            out[index] = _held(times, placements)
        elif isinstance(table.get("position"), dict):
            path = parse_path(table["position"], f"obstacles.{name}.position")
            rotation = rotation_of(table.get("orientation", [0, 0, 0, 1]), f"obstacles.{name}.orientation")
            out[index] = _on_path(path, rotation)
    return out


def _held(times: list[float], placements: list[pin.SE3]) -> Callable[[float], pin.SE3]:
    """The placement of the last move at or before t (the first before any)."""
    return lambda t: placements[max(bisect.bisect_right(times, t) - 1, 0)]


def _on_path(path: Path, rotation: np.ndarray) -> Callable[[float], pin.SE3]:
    """The placement of a path's centre at t, at a fixed rotation."""
    return lambda t: pin.SE3(rotation, path.position(t)[0])


def obstacles_meta(system: Any) -> dict[str, Any]:
    """A result's meta entries of a system's obstacles (what the replay draws); {} without any."""
    avoidance = system.avoidance
    if avoidance is None:
        return {}
    return {
        "obstacles": [
            {
                "name": o.name,
                "shape": o.shape,
                "dimensions": list(o.dimensions),
                "position": o.position.tolist(),
                "orientation": pin.Quaternion(o.rotation).coeffs().tolist(),
            }
            for o in avoidance.obstacles
        ],
        "avoidance": {
            "distance": avoidance.config.distance,
            "gain": avoidance.config.gain,
            **({"clearance": avoidance.config.wanted} if avoidance.config.wanted is not None else {}),
            **({"self_collision": True} if avoidance.config.self_collision else {}),
        },
    }


#: This module's kinds of term (law/subsystem.py's TERM_KINDS takes them in this order).
KINDS: tuple[type[Term], ...] = (Repulsion,)
