r"""The term interface: everything that adds torque and energy to a subsystem.

A subsystem's torque, eq. (9), is a sum of terms plus its own damping and gravity share,

.. math::
    \tau^i = \sum_{k \in \text{terms of } i} f_k(\theta, t) \;-\; B^i \dot\theta \;+\; g^i(\theta)

and every term is a generalized force :math:`f_k = -\partial W_k / \partial \theta` with an energy
:math:`W_k \ge 0` that counts in H. A term's *channel* says where its energy counts:

- ``"task"``: a spring of eq. (10) (:mod:`~virtualarm_pin.law.tasks`); its force is part of
  :math:`\delta^i` (which drives the multiplier, eq. (19)) and its energy of E, eq. (13);
- ``"potential"``: the redundancy potential, :math:`f = -\lambda\, \mathrm{sign}\, \partial Q/\partial\theta`;
  its energy is the :math:`\lambda Q` of each subsystem, n of them in H's :math:`n\lambda Q` (11);
- ``"guard"``: a term that keeps the robot safe (a limit, a repulsion); its energy is in U.

A term kind also declares the arrays it records (:class:`Field`, put together into the record
schema by :mod:`virtualarm_pin.io.record`), gives its curvature for the step check
(:mod:`virtualarm_pin.sim.stability`) and may be re-targeted (the step API's ``set_target``).
Every term reads the kinematics in a :class:`Kinematics` (one ``pinocchio.Data``, ``computeJointJacobians``
done): alone, a subsystem builds its own; summed, they share one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import Check

if TYPE_CHECKING:
    from virtualarm_pin.model.mjcf import WorldGeom

#: Where a term's energy counts in H (see the module docstring).
CHANNELS = ("task", "potential", "guard")


@dataclass(frozen=True)
class Field:
    """One recorded array.

    Attributes:
        name: its key in the result file.
        shape: per-sample shape, in ``nq``, ``m``, ``n`` and numbers; a field of a term kind
            whose shape starts with ``n`` has one row per arm.
        meaning: what it holds, with its unit.
        contract: whether the result contract (docs/results.md) names it.
        dtype: its type.
        fill: a term kind's field where no term of the kind writes (an arm without one).
        combine: a term kind's per-sample field ("min": the smallest of its terms' values).
        always: a term kind's field kept in the result even where no term of its kind is in
            the system (else left out of the result).
        target: a target's value: it stays the same while the term that writes it does not move.

    """

    name: str
    shape: tuple[str | int, ...]
    meaning: str
    contract: bool = True
    dtype: type = float
    fill: float = float("nan")
    combine: str = "arm"
    always: bool = True
    target: bool = False


class Kinematics:
    """The kinematics at q in one ``pinocchio.Data``, with g(theta) and shared values computed once.

    Args:
        model, data: the model and the data the kinematics are computed in.
        q: configuration (nq,); t: the moving targets' clock [s] (their time).
        v: joint velocity (nv,) [rad/s or m/s] (the guards that damp; None: at rest).
        pace: how fast that clock runs against time [-] (the energy tank's sigma,
            :mod:`~virtualarm_pin.law.tank`: 1 but where the tank runs low): the targets' rates
            are pace times their paths'.

    """

    def __init__(
        self,
        model: pin.Model,
        data: pin.Data,
        q: np.ndarray,
        t: float = 0.0,
        v: np.ndarray | None = None,
        pace: float = 1.0,
    ) -> None:
        pin.computeJointJacobians(model, data, q)  # getFrameJacobian places its frame itself
        self.model, self.data, self.q, self.t, self.pace = model, data, q, t, pace
        self.v = np.zeros(model.nv) if v is None else v
        self._gravity: np.ndarray | None = None
        self._cache: dict[Any, Any] = {}

    def gravity(self) -> np.ndarray:
        """G(theta) (nv,) [N m]."""
        if self._gravity is None:
            self._gravity = pin.computeGeneralizedGravity(self.model, self.data, self.q).copy()
        return self._gravity

    def once(self, key: Any, compute: Callable[..., Any], *args: Any) -> Any:
        """``compute(*args)`` the first time ``key`` is asked for at this state, its value after that.

        What several subsystems share at one state (the potential Q, the joint limits' U)
        is computed once when they are summed, and by each alone.
        """
        try:
            return self._cache[key]
        except KeyError:
            value = self._cache[key] = compute(*args)
            return value


@dataclass(frozen=True)
class Build:
    """What a kind builds its terms from: the system being built.

    Attributes:
        model: the shared model, with the arms' frames; robot: the loaded chain.
        data: the kinematics at the start posture (``framesForwardKinematics`` done).
        frame_ids, names: the arms' frames and names, in scenario order.
        options: the keywords of ``VirtualArmSystem.build`` that the kinds take (``limits``, ...).
        q0: the start configuration (nq,); lam: the multiplier there.
        terms: each arm's terms built so far (its tasks, its use of Q, the kinds built before).
        tank: the energy tank's T(0) [J] (:mod:`~virtualarm_pin.law.tank`): a run may raise H
            to H(0) + T(0), and a guarantee resting on H holds for that.

    """

    model: pin.Model
    robot: Any
    data: pin.Data
    frame_ids: tuple[int, ...]
    names: tuple[str, ...]
    options: Mapping[str, Any]
    q0: np.ndarray
    lam: float
    terms: tuple[tuple[Term, ...], ...] = ()
    tank: float = 0.0


@dataclass
class Scene:
    """What a kind shows in a replay: shapes fixed in the world, shapes on the robot's bodies.

    A shape is (scene path, solid, colour 0xRRGGBB, opacity), a solid being anything with
    ``shape``, ``dimensions``, ``placement`` and ``geometry()`` (a convex shape placed in a frame).

    Attributes:
        fixed: shapes at their own placement in the world.
        moving: shapes drawn on the robot, posed and shown by ``show``.
        show: for a configuration q (nq,) at time t [s], each moving shape's (path, world pose
            (4, 4), shown).
        facts: what the replay reports of it when it is built (for tests and notebooks).

    """

    fixed: list[tuple[str, Any, int, float]]
    moving: list[tuple[str, Any, int, float]]
    show: Callable[[np.ndarray, float], list[tuple[str, np.ndarray, bool]]]
    facts: Callable[[], dict[str, Any]]


#: What a term gives at one state: its generalized force (nv,) [N m or N], its energy [J] (for
#: a potential: lambda Q) and its records, the values of its kind's fields (one arm's row, or a
#: per-sample value). A plain tuple: the Python path makes one per term and arm at every state.
TermOutput = tuple[np.ndarray, float, Mapping[str, Any]]


class Term(ABC):
    """Base class of every term (see the module docstring)."""

    #: the name of its kind (the compiled side knows the same names, or refuses them)
    kind: ClassVar[str]
    #: where its energy counts: one of CHANNELS
    channel: ClassVar[str]
    #: the recorded arrays a term of this kind writes
    fields: ClassVar[tuple[Field, ...]] = ()
    #: the scenario sections this kind reads, each with its keys' type checks (scenario.py)
    sections: ClassVar[dict[str, dict[str, Check]]] = {}
    #: which of them are arrays of tables ([[name]]), and their required keys
    arrays: ClassVar[dict[str, tuple[str, ...]]] = {}
    #: a guard that the live subsystems take over from a dropped one, each its share scaled up
    #: (a joint limit: every subsystem carries 1/n of one U); else the plant applies a
    #: dropped subsystem's guard itself (the repulsion of the bodies it watched)
    spread: ClassVar[bool] = False
    #: whether its force is minus the gradient of its energy; a kind that is not (the posture
    #: hold) is ``moving``: its work is an energy tank's, and H alone certifies nothing
    conservative: ClassVar[bool] = True
    #: the keywords of ``VirtualArmSystem.build`` it takes, beyond the system's own
    keywords: ClassVar[tuple[str, ...]] = ()
    #: the system's parts its ``build`` makes, read as attributes of the system (None while off)
    parts: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def evaluate(self, kinematics: Kinematics, lam: float) -> TermOutput:
        """Its force, energy and records at the state of ``kinematics``, multiplier ``lam``."""

    def curvature(self, kinematics: Kinematics, lam: float) -> np.ndarray | None:
        """The Hessian of its energy (nv, nv) [N m/rad] where known, else None (the step check's)."""
        return None

    def wall_stiffness(self, kinematics: Kinematics) -> np.ndarray | None:
        """The joint-space stiffness (nv, nv) [N m/rad] of the walls it can put up, None for none.

        A guard's nominal stiffness where it starts to act (a joint limit's k at its band's edge,
        the repulsion's gain/d0^2 along its bodies' Jacobians): what the torque-rate limit must
        let the torque follow (:mod:`virtualarm_pin.sim.rate_limit`).
        """
        return None

    #: what a run's summary says where a term of this kind moves (:attr:`moving`)
    moving_reason: ClassVar[str] = "a target moves"

    @property
    def moving(self) -> bool:
        """Whether it changes with time by itself (a moving target): H is then no certificate."""
        return False

    @classmethod
    def build(cls, build: Build) -> tuple[dict[str, Any], list[tuple[Term, ...]]] | None:
        """The system's parts of this kind (named in ``parts``) and each arm's terms of it.

        None for the kinds built elsewhere (the tasks, from each arm's keys; the potential).

        Raises:
            ParameterError: an option out of range for this robot, naming it.

        """
        return None

    @classmethod
    def compiled_spec(cls, terms: list[Term]) -> tuple[str, dict[str, Any]] | None:
        """The ``LoopSpec`` field and its fields, for a kind compiled as one spec for all arms.

        From the terms of this kind of the loop's arms; None where each term is compiled apart
        (the tasks) or elsewhere (the potential). A list of tables with a ``spec`` key (the
        compiled class's name) becomes a list of those specs.
        """
        return None

    @classmethod
    def options(cls, data: Mapping[str, Any], source: str) -> dict[str, Any]:
        """The keywords of ``VirtualArmSystem.build`` its sections of a scenario give (``data``).

        Raises:
            ParameterError: a value out of range, naming ``source`` and the key.

        """
        return {}

    @classmethod
    def world_geoms(cls, system: Any) -> list[WorldGeom]:
        """What a plant with contacts adds to its world for this kind: static geoms."""
        return []

    @classmethod
    def tank_need(cls, model: pin.Model, q0: np.ndarray, options: Mapping[str, Any]) -> float:
        """What the default energy tank holds for this kind's work [J] (``options``: the build's keywords)."""
        return 0.0

    @classmethod
    def compiled_refusal(cls, extension: Any) -> str | None:
        """Why the compiled ``extension`` cannot run terms of this kind (None: it can)."""
        return None


def term_fields(kinds: tuple[type[Term], ...]) -> dict[str, Field]:
    """The fields of ``kinds`` by name, each once (kinds may share a field, in the same shape)."""
    fields: dict[str, Field] = {}
    for kind in kinds:
        for f in kind.fields:
            if fields.setdefault(f.name, f) != f:
                raise ValueError(f"term kinds declare field {f.name!r} differently")
    return fields


class Combiner:
    """Puts the kinds' fields of one state together from each subsystem's records.

    A field that no subsystem writes is its fill, and a target field whose writers do not move
    is the same at every state: each is one read-only array, made once.

    Args:
        fields: the kinds' fields by name.
        writers: per subsystem (in arm order), the names of the fields its terms write.
        moving: per subsystem, whether one of its terms moves.

    """

    def __init__(self, fields: Mapping[str, Field], writers: list[set[str]], moving: list[bool]) -> None:
        self.fields, self.n = fields, len(writers)
        self._writers = {name: [i for i, w in enumerate(writers) if name in w] for name in fields}
        self._fixed = {
            name for name, f in fields.items() if f.target and not any(moving[i] for i in self._writers[name])
        }
        self._last: dict[str, np.ndarray] = {}
        self._fills: dict[str, np.ndarray] = {}
        for name, f in fields.items():
            fill = np.full((self.n, *(d for d in f.shape[1:] if isinstance(d, int))), f.fill)
            fill.setflags(write=False)
            self._fills[name] = fill

    def __call__(self, rows: list[Mapping[str, Any]]) -> dict[str, Any]:
        """The fields at one state from the subsystems' records (``rows``, in arm order)."""
        out: dict[str, Any] = {}
        for name, f in self.fields.items():
            writers = self._writers[name]
            if f.combine != "arm":  # "min" over the subsystems that write it
                out[name] = min((rows[i][name] for i in writers), default=f.fill)
                continue
            if not writers:
                out[name] = self._fills[name]
                continue
            if name in self._last:  # a fixed target's, made once
                out[name] = self._last[name]
                continue
            array = self._fills[name].copy()
            array[writers] = [rows[i][name] for i in writers]
            array.setflags(write=False)
            if name in self._fixed:
                self._last[name] = array
            out[name] = array
        return out


class Report:
    """What a term kind reports, beside its law (in a ``<kind>_report.py`` of its own).

    Its section of ``virtualarm info``, its entries of a result's meta, what the replay draws of
    it, its values of a run's summary, its columns and line of a sweep. The registry
    (law/subsystem.py's ``REPORTS``) lists one per kind that reports anything; every hook's
    default reports nothing.
    """

    #: the name of the term kind it reports on
    kind: ClassVar[str] = ""
    #: the section of ``virtualarm info`` it fills ("" for none)
    info_key: ClassVar[str] = ""

    @classmethod
    def scene(cls, result: Any, robot: Any) -> Scene | None:
        """What the replay of ``result`` (on its ``robot``) draws of this kind; None for nothing."""
        return None

    @classmethod
    def summarize(cls, result: Any) -> dict[str, Any]:
        """Its values of a run's summary, from the result (``Summary.kinds``); {} for none."""
        return {}

    @classmethod
    def summary_lines(cls, values: Mapping[str, Any]) -> list[str]:
        """What ``virtualarm simulate`` prints of its values of the summary."""
        return []

    @classmethod
    def sweep_columns(cls, values: Mapping[str, Any]) -> dict[str, Any]:
        """Its columns of a sweep's row, from its values of the run's summary."""
        return {}

    @classmethod
    def sweep_lines(cls, rows: list[dict[str, Any]]) -> list[str]:
        """What ``virtualarm sweep`` prints of its columns over the runs that went well."""
        return []

    @classmethod
    def meta(cls, system: Any) -> dict[str, Any]:
        """Its entries of a run's meta (what the replay needs of it); {} where it has none."""
        return {}

    @classmethod
    def info(cls, system: Any, start_energy: float) -> dict[str, Any]:
        """Its section of ``virtualarm info --json`` for ``system`` (H(0) = ``start_energy`` [J])."""
        return {}

    @classmethod
    def info_lines(cls, section: dict[str, Any]) -> list[str]:
        """What ``virtualarm info`` prints of its section."""
        return []

    @classmethod
    def attached(cls, system: Any) -> dict[str, list[tuple[str, tuple[float, float, float], np.ndarray]]]:
        """Boxes the live page draws with an arm's target handle, by arm name; {} for none.

        Each is (name, full sizes [m], world rotation (3, 3)), and moves with the handle.
        """
        return {}
