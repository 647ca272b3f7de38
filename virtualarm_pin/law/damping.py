r"""An arm's joint damping B^i: one piece, whatever its kind.

:class:`Damping` is what an arm holds: parsed and checked once (:func:`damping_of`), resolved on
the model once (:meth:`Damping.resolved`: the branch it lands on), and asked for B^i at a state
(:meth:`Damping.matrix`) by the law, the step check, ``info`` and the feedforward, none of which
asks which kind it is. Two kinds: :class:`Diagonal` (``damping = [b_1, ..., b_m]`` [N m s/rad],
the paper's) and :class:`Ratio` (``damping = { ratio = 1.0 }``). The compiled loop has the same
piece (``native/damping.hpp``, filled from :meth:`Damping.compiled`).

A damping ratio. OSC users write kd = 2 sqrt(kp). Here the arm's joint damping B^i becomes a matrix of the
posture: with :math:`K_i = J^\top W J` the stiffness of its tasks (J the k stacked rows of its
tasks, W their weights) and M(theta) the mass matrix, the generalized eigenproblem
:math:`K_i \phi = \omega^2 M \phi` gives the modes of its springs (M-orthonormal), and B^i damps
each at the ratio :math:`\zeta`: a spring mode at :math:`2\zeta\max(\omega_k, c_{s,k})`, a mode the
springs leave free (the null space, :math:`\omega = 0`) at :math:`2\zeta c_n`, with
:math:`c_{s,k} = 0.01\,\omega_{\max,g(k)}` (``SPRING_FLOOR``: a mode near a singularity stays damped;
0.1, before issue 35, overdamped the modes a wrist near its singular posture leaves slow: on
erd:xarm7 a rotation mode at 0.63 rad/s damped as one at 19 rad/s crept toward 4 of scripts/compare.py's
20 poses for longer than the run, 15/20 reached with the limits on where 0.01 reaches 20/20),
:math:`\omega_{\max,g}` the fastest mode of task g and g(k) the task whose rows hold most of the
mode's eigenvector :math:`v_k` (so a light wrist's rotation, at 236 rad/s on erd:xarm7 with the
Panda's 60 N m/rad, does not lift the floor of the hand's translation, at 6-10.6 rad/s, to
23.6 rad/s and overdamp it), and :math:`c_n = f\,\omega_{\max}` (f the ``floor``, of the fastest
mode of all: the null space's damping does not slow the tasks, whose modes are M-orthogonal to it,
and holds its drift). The linearised loop of that arm alone has the
ratio exactly. Only k modes are springs: the eigenpairs :math:`(\omega_k^2, v_k)` of the k x k
matrix :math:`W^{1/2} J M^{-1} J^\top W^{1/2}` give them (:math:`M\phi_k = J^\top W^{1/2} v_k/\omega_k`),
so

.. math::
    B^i = 2\zeta \Big(c_n M + \sum_{\omega_k > 0} \frac{\max(\omega_k, c_s) - c_n}{\omega_k^2}
          (J^\top W^{1/2} v_k)(J^\top W^{1/2} v_k)^\top\Big)

(no eigenproblem of size nv; the compiled loop computes the same, ``native/damping.hpp``).
On a tree (two arms on a torso), B^i lands on the arm's own branch only (the joints from the base
to its tasks' points and those further out from them; ``branch``): an arm on the right hand does
not damp the left arm. An arm whose target is relative to another arm's point (a relative task)
damps its relation's spring modes at the ratio and leaves the relation's free modes (the motion
of both points together, which it follows) undamped; its floor damps the self-motion of its own
branch instead, c_n N with N = M - J_a^T Lambda J_a (:func:`self_motion`: zero on every motion
of its point). With the floor on the relation's free modes, the follower's damping held the
leader back: the distance between two Pandas' hands changed by 19.6 mm on a 20 cm path.
The floor f = 0.5 by default: the springs hold nothing in the null space, only this damping
slows its drift. On scripts/compare.py's 20 Panda targets, f = 0.1 let 15 runs drift past a joint
limit, 0.3 seven, 0.5 and 1.0 four (time to 1 mm: median 0.73 and 0.74 s, max 0.97 and 0.96 s); a posture
of its own (joint arms, the potential Q2) or ``[limits] joints`` holds it.
B^i is symmetric positive semi-definite (definite on its branch where f > 0), so the damping only dissipates:
:math:`\dot H = -\dot\theta^\top B \dot\theta \le 0` holds as with a constant B, and H still
certifies the run. A subsystem computes it at a posture and holds it while every joint stays
within 0.01 rad of that posture (:mod:`.hold`: a mass matrix and an eigenproblem every few
milliseconds of motion, not every step); the damping it holds is positive semi-definite as well.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import as_vector, positive
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.feedforward import damped_solve
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.model.frames import frame_jacobian

if TYPE_CHECKING:
    from virtualarm_pin.law.tasks import Task

#: c_s / omega_max: the least damping of a spring mode, relative to the fastest one.
SPRING_FLOOR = 0.01
#: A spring mode slower than this part of omega_max counts as free (the null space's damping).
FREE = 1e-6
#: The keys of a damping table, with their defaults.
KEYS = {"ratio": 1.0, "floor": 0.5}
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Damping(ABC):
    """An arm's joint damping B^i (nv, nv) [N m s/rad]: symmetric positive semi-definite."""

    #: the name of its kind (the compiled side knows the same names, or refuses them)
    kind: ClassVar[str]

    #: the velocity indices B^i lands on (a tree: the arm's branch); None: every joint
    branch: tuple[int, ...] | None = None

    #: the metric of the feedforward's reference acceleration (law/feedforward.py): "damping", the
    #: velocity's own B (one reference motion), or "mass", M (M theta_ddot* in the range of J^T)
    reference_metric: ClassVar[str]

    @abstractmethod
    def resolved(self, model: pin.Model, frame_id: int, tasks: Sequence[Task]) -> Damping:
        """The damping of the arm at ``frame_id`` with ``tasks`` on ``model`` (its branch found)."""

    @abstractmethod
    def matrix(self, kinematics: Kinematics, frame_id: int, tasks: Sequence[Task]) -> np.ndarray:
        """B^i (nv, nv) [N m s/rad] at the state of ``kinematics`` (the tasks' frames placed there)."""

    def constant(self) -> np.ndarray | None:
        """B^i where it is the same at every posture; None where it changes with the posture.

        A posture-dependent B^i is computed at a posture and held while the posture stays put
        (:mod:`.hold`).
        """
        return None

    @abstractmethod
    def damped(self, nv: int) -> np.ndarray:
        """Which joints it damps (nv,) bool (the build warns of joints no arm damps)."""

    @abstractmethod
    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``DampingSpec`` (native/damping.hpp)."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """What ``virtualarm info`` says of it beyond B^i at the start (JSON values)."""


@dataclass(frozen=True)
class Diagonal(Damping):
    """``damping = [b_1, ..., b_m]``: the paper's constant diagonal B^i [N m s/rad]."""

    values: np.ndarray
    kind: ClassVar[str] = "diagonal"
    #: a constant B: the reference acceleration in its metric is its velocity's (0.98 -> 0.025 mm
    #: RMS on a 20 cm, 1 s path against the mass's)
    reference_metric: ClassVar[str] = "damping"

    def resolved(self, model: pin.Model, frame_id: int, tasks: Sequence[Task]) -> Diagonal:
        """Itself: a diagonal lands on the joints it names."""
        return self

    def matrix(self, kinematics: Kinematics, frame_id: int, tasks: Sequence[Task]) -> np.ndarray:
        """Diag(b) [N m s/rad]."""
        return np.diag(self.values)

    def constant(self) -> np.ndarray:
        """Diag(b) [N m s/rad]: the same at every posture."""
        return np.diag(self.values)

    def damped(self, nv: int) -> np.ndarray:
        """The joints whose b_j > 0."""
        return self.values > 0

    def compiled(self) -> dict[str, Any]:
        """Its diagonal [N m s/rad]."""
        return {"kind": self.kind, "diagonal": self.values}

    def describe(self) -> dict[str, Any]:
        """No ratio."""
        return {"damping_ratio": None}


@dataclass(frozen=True)
class Ratio(Damping):
    """``damping = { ratio, floor }``: the ratio zeta [-] and the null space's floor f [-].

    Attributes:
        branch: the velocity indices B lands on (a tree: the arm's branch); None: all.
        own: where a task follows another arm's point, the velocity indices of its own point's
            branch (its floor damps that branch's self-motion, :meth:`block`); None otherwise.

    """

    ratio: float = 1.0
    floor: float = 0.5
    branch: tuple[int, ...] | None = None
    own: tuple[int, ...] | None = None
    kind: ClassVar[str] = "ratio"
    #: its B follows M on the springs' modes and only floors the self-motion, which B^-1 would
    #: amplify: the acceleration in M's metric pushes nothing in the null space (in B's, a planned
    #: pose ended 3.5 mm short, its elbow drifted; the 20 cm path tracks alike in both)
    reference_metric: ClassVar[str] = "mass"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str) -> Ratio:
        """From an arm's damping table, checked.

        Raises:
            ParameterError: an unknown key, a ratio not positive, a floor outside (0, 1].

        """
        unknown = sorted(set(table) - set(KEYS))
        if unknown:
            raise ParameterError(where, f"unknown key {unknown[0]!r}; valid: {', '.join(KEYS)}")
        values = {key: table.get(key, default) for key, default in KEYS.items()}
        for key, value in values.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
                raise ParameterError(f"{where}.{key}", f"must be a number, got {value!r}")
        if values["ratio"] <= 0:
            raise ParameterError(f"{where}.ratio", f"must be positive, got {values['ratio']}")
        if not 0 < values["floor"] <= 1:
            raise ParameterError(
                f"{where}.floor",
                f"must be in (0, 1] (a part of the largest frequency), got {values['floor']}",
            )
        return cls(float(values["ratio"]), float(values["floor"]))

    def resolved(self, model: pin.Model, frame_id: int, tasks: Sequence[Task]) -> Ratio:
        """On the branch of every point its tasks pull; ``own`` where one of them is another arm's."""
        points = [f for task in tasks for f in task.frames]
        branch = branch_of(model, points)
        follows = any(f != frame_id for f in points)
        return replace(
            self,
            branch=branch if len(branch) < model.nv else None,
            own=branch_of(model, [frame_id]) if follows else None,
        )

    def matrix(self, kinematics: Kinematics, frame_id: int, tasks: Sequence[Task]) -> np.ndarray:
        """B^i from the mass matrix and the stacked rows of its tasks (the module's formula)."""
        model, data, t = kinematics.model, kinematics.data, kinematics.t
        mass = kinematics.once("mass", mass_matrix, model, kinematics.q)
        jacobian = np.vstack([task.jacobian(model, data, t) for task in tasks])
        weights = np.concatenate([task.weight for task in tasks])
        groups = np.concatenate([np.full(len(task.weight), i) for i, task in enumerate(tasks)])
        point = frame_jacobian(model, data, frame_id, LWA)[:3] if self.own is not None else None
        return self.block(mass, jacobian, weights, point, groups)

    def block(
        self,
        mass: np.ndarray,
        jacobian: np.ndarray,
        weights: np.ndarray,
        point: np.ndarray | None = None,
        groups: np.ndarray | None = None,
    ) -> np.ndarray:
        """B (nv, nv) [N m s/rad] for the mass matrix M (nv, nv) and the arm's tasks.

        ``jacobian`` J (k, nv) and ``weights`` W (k,) are its tasks' stacked rows, K = J^T W J
        (the module's text), M and J taken on its ``branch``; ``groups`` (k,) the task of each row
        (None: one task), whose modes share a floor. With ``own``, ``point`` is its own point's
        Jacobian J_a (3, nv): the relation's free modes are left undamped and the floor damps its
        own branch's self-motion instead (:func:`self_motion`).
        """
        groups = np.zeros(len(weights), dtype=int) if groups is None else np.asarray(groups, dtype=int)
        if self.branch is None and self.own is None:  # a chain's arm: the whole of M
            return self._springs(mass, jacobian, weights, self.floor, groups)[0]
        every = tuple(range(len(mass))) if self.branch is None else self.branch
        at = np.ix_(every, every)
        out = np.zeros_like(mass)
        floor = self.floor if self.own is None else 0.0
        out[at], top = self._springs(mass[at], jacobian[:, every], weights, floor, groups)
        if self.own is not None and point is not None:
            near = np.ix_(self.own, self.own)
            motion = self_motion(mass[near], point[:, self.own])
            out[near] += 2.0 * self.ratio * self.floor * top * motion
        return out

    def _springs(
        self, mass: np.ndarray, jacobian: np.ndarray, weights: np.ndarray, floor: float, groups: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """B with the free modes at ``floor`` omega_max (the module's formula), and omega_max [rad/s].

        A spring mode's floor c_s is SPRING_FLOOR times the fastest mode of its own task (the task
        whose rows hold most of its eigenvector v_k): a light wrist's rotation does not raise the
        hand's translation floor.
        """
        root = np.sqrt(weights)[:, None] * jacobian  # W^1/2 J
        values, vectors = np.linalg.eigh(root @ np.linalg.solve(mass, root.T))  # omega^2, v_k
        omega = np.sqrt(np.maximum(values, 0.0))
        top = float(omega.max(initial=0.0))
        free = floor * top  # c_n
        spring = omega > FREE * top
        least = SPRING_FLOOR * _group_tops(omega, vectors, groups)  # c_s of each mode
        modes = root.T @ vectors[:, spring]  # M phi_k omega_k = J^T W^1/2 v_k
        weight = (np.maximum(omega[spring], least[spring]) - free) / omega[spring] ** 2
        return 2.0 * self.ratio * (free * mass + (modes * weight) @ modes.T), top

    def damped(self, nv: int) -> np.ndarray:
        """The joints of its branch."""
        damped = np.zeros(nv, dtype=bool)
        damped[list(self.branch or range(nv))] = True
        return damped

    def compiled(self) -> dict[str, Any]:
        """Its ratio, floor, branch and own branch."""
        branch, own = list(self.branch or ()), list(self.own or ())
        return {"kind": self.kind, "ratio": self.ratio, "floor": self.floor, "branch": branch, "own": own}

    def describe(self) -> dict[str, Any]:
        """Its ratio."""
        return {"damping_ratio": self.ratio}


#: Every damping kind by its name (the compiled side knows the same names or refuses them).
DAMPINGS: dict[str, type[Damping]] = {cls.kind: cls for cls in (Diagonal, Ratio)}


def damping_of(value: Any, dof: int, where: str) -> Damping:
    """An arm's ``damping`` as given (a number, one per chain joint, or a ratio's table), checked.

    Raises:
        ParameterError: a bad table (:meth:`Ratio.from_table`), a wrong size or a negative value.

    """
    if isinstance(value, Damping):
        return value
    if isinstance(value, Mapping):
        return Ratio.from_table(value, where)
    return Diagonal(positive(as_vector(value, dof), dof, where, "damping", "N m s/rad"))


def _group_tops(omega: np.ndarray, vectors: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """For each mode k, the fastest omega among the modes of its group (k,) [rad/s].

    A mode's group is the one whose rows hold most of its eigenvector (the sum of v_k's squares
    over them); ties go to the first.
    """
    share = np.zeros((int(groups.max(initial=0)) + 1, len(omega)))
    np.add.at(share, groups, vectors**2)
    owner = np.argmax(share, axis=0)
    tops = np.zeros(len(share))
    np.maximum.at(tops, owner, omega)
    return tops[owner]


def branch_of(model: pin.Model, frames: list[int]) -> tuple[int, ...]:
    """The velocity indices of the joints from the base to the frames' joints and further out."""
    carriers = {model.frames[f].parentJoint for f in frames}
    joints = [
        j
        for j in range(1, model.njoints)
        if any(j in model.supports[c] or c in model.supports[j] for c in carriers)
    ]
    return tuple(
        k for j in joints for k in range(model.joints[j].idx_v, model.joints[j].idx_v + model.joints[j].nv)
    )


def mass_matrix(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """M(theta) (nv, nv), symmetric (its own data: the kinematics' are left as they are)."""
    mass = pin.crba(model, model.createData(), q)
    return np.triu(mass) + np.triu(mass, 1).T


def self_motion(mass: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """N = M - J^T (J M^-1 J^T + mu^2)^-1 J [kg m^2]: the inertia of the motions that leave the point still.

    N v = 0 for every dynamically consistent motion of the point, v = M^-1 J^T f, so a damping
    proportional to N resists a chain's self-motion and not the point's following; N is positive
    semi-definite (mu^2 from :func:`~virtualarm_pin.law.feedforward.damped_solve`).
    """
    spread = np.linalg.solve(mass, jacobian.T)
    return mass - jacobian.T @ damped_solve(jacobian @ spread, jacobian)
