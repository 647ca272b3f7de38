r"""The posture hold (``[posture] hold = omega``): a null space that stays put while the tasks move.

A redundant arm's tasks leave its self-motion free: the damping slows it, but nothing brings it
back, and cycle after cycle of a tracked path the joints drift into the limits' band. The hold
pulls the posture back toward where it started, theta(0), in the null space of every task of
every arm, dynamically consistent (Khatib's projector :math:`N_d = I - \bar J J`,
:math:`\bar J = M^{-1}J^\top(JM^{-1}J^\top)^{-1}`, J the stacked rows of all the tasks):

.. math::
    \tau_h = \sigma\, \omega^2\, N_d^\top M\, (\theta(0) \ominus \theta)
           = \sigma\, \omega^2\, \bigl(M - J^\top \Lambda J\bigr)\,(\theta(0) \ominus \theta)

with :math:`\Lambda = (JM^{-1}J^\top + \mu^2)^{-1}`, :math:`\mu^2` = :data:`TINY` times the
largest eigenvalue: a pseudo-inverse, not the feedforward's damped solve, whose mu near a
singularity would let the hold push on the tasks. Rows that repeat (more rows than joints) add
nothing: a zero eigenvalue's direction u has :math:`J^\top u = 0`; near a singular posture each
direction's part stays bounded (:math:`\lambda/(\lambda+\mu^2) \le 1`). :math:`M - J^\top\Lambda J`
is the inertia of the motions that leave every task still: the hold accelerates the self-motion
as a spring of bandwidth omega [rad/s] would, and gives the tasks no force
(:math:`\bar J^\top \tau_h = 0`).

Its energy. The projector depends on theta, so the pull is no gradient and has no energy of its
own: its work :math:`\dot\theta^\top\tau_h` is paid from the energy tank
(:mod:`~virtualarm_pin.law.tank`), which measures H's rise and fall as for any other injection,
and the tank's pace sigma is its valve: where the tank runs low the hold lets go (sigma -> 0) and
the law is the paper's again. Pulling back a drift gives energy and letting one go takes it, so a
tracked cycle costs the tank little (tests/test_posture.py measures it); the default tank adds
:data:`RESERVE` rad of every joint's pull, :math:`\tfrac12\omega^2 \sum_j M_{jj}(\theta(0))\,
\mathrm{RESERVE}^2` (:meth:`PostureHold.tank_need`). The damping (the arm's ratio, which damps
the self-motion by itself) is left as it is.

Every arm carries 1/n of the hold, as of the joint limits: a dropped subsystem's share goes to the
live ones. The compiled loop refuses it by name (the run falls back to the Python path).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import MAX_BANDWIDTH, Check, is_number
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.damping import mass_matrix
from virtualarm_pin.law.terms import Build, Kinematics, Term, TermOutput

#: The joint travel [rad] whose pull back the default tank pays for, on every joint at once.
RESERVE = 0.2
#: mu^2 of the tasks' inverse inertia, as a part of its largest eigenvalue (a pseudo-inverse).
TINY = 1e-10


def null_inertia(mass: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """M - J^T (J M^-1 J^T + mu^2)^-1 J (nv, nv) [kg m^2]: N_d^T M, the inertia of the tasks' null space."""
    spread = np.linalg.solve(mass, jacobian.T)
    gram = jacobian @ spread
    top = float(np.max(np.linalg.eigvalsh(gram), initial=0.0))
    if not top > 0:  # no task moves with these joints: all of M is free
        return mass
    return mass - jacobian.T @ np.linalg.solve(gram + TINY * top * np.eye(len(gram)), jacobian)


@dataclass(frozen=True)
class Hold:
    """The system's posture hold: its bandwidth and the tasks whose null space it keeps to.

    Attributes:
        omega: the self-motion's bandwidth [rad/s].
        q_ref: the posture it holds, theta(0) (nq,).
        tasks: every arm's tasks, in arm order (their rows make J).

    """

    omega: float
    q_ref: np.ndarray
    tasks: tuple[Any, ...]

    def inertia(self, kinematics: Kinematics) -> np.ndarray:
        """M - J^T Lambda J (nv, nv) [kg m^2] at the state of ``kinematics``, J every task's rows."""
        model, data, q, t = kinematics.model, kinematics.data, kinematics.q, kinematics.t
        mass = kinematics.once("mass", mass_matrix, model, q)
        pin.updateFramePlacements(model, data)  # every arm's frame, not only those placed so far
        jacobian = np.vstack([task.jacobian(model, data, t) for task in self.tasks])
        return null_inertia(mass, jacobian)

    def pull(self, kinematics: Kinematics) -> np.ndarray:
        """omega^2 (M - J^T Lambda J)(theta(0) - theta) (nv,) [N m], before the valve."""
        offset = pin.difference(kinematics.model, kinematics.q, self.q_ref)
        return self.omega**2 * (self.inertia(kinematics) @ offset)


@dataclass(frozen=True)
class PostureHold(Term):
    """A subsystem's share of the posture hold (the module's text); its energy is the tank's."""

    kind: ClassVar[str] = "posture_hold"
    channel: ClassVar[str] = "guard"
    spread: ClassVar[bool] = True
    conservative: ClassVar[bool] = False
    keywords: ClassVar[tuple[str, ...]] = ("hold",)
    sections: ClassVar[dict[str, dict[str, Check]]] = {
        "posture": {"hold": (is_number, "a number [rad/s] (0: off)")},
    }
    moving_reason: ClassVar[str] = "the posture hold pulls (its work is no energy's: a tank pays it)"
    hold: Hold
    share: float

    @property
    def moving(self) -> bool:
        """Always: its work is the tank's, as a moving target's is (H alone is no certificate)."""
        return True

    def evaluate(self, kinematics: Kinematics, lam: float) -> TermOutput:
        """Share times sigma tau_h [N m]; no energy of its own (its work is the tank's)."""
        pull = kinematics.once(id(self.hold), self.hold.pull, kinematics)
        return self.share * kinematics.pace * pull, 0.0, {}

    @classmethod
    def build(cls, build: Build) -> tuple[dict[str, Any], list[tuple[Term, ...]]]:
        """``hold``: 1/n of it on each of the n arms, where ``hold`` > 0."""
        omega = build.options.get("hold") or 0.0
        n = len(build.frame_ids)
        if not omega:
            return {}, [() for _ in range(n)]
        tasks = tuple(t for terms in build.terms for t in terms if t.channel == "task")
        hold = Hold(float(omega), build.q0.copy(), tasks)
        return {}, [(cls(hold, 1.0 / n),) for _ in range(n)]

    @classmethod
    def options(cls, data: Mapping[str, Any], source: str) -> dict[str, Any]:
        """``hold``: ``[posture] hold`` [rad/s], 0 (off) without it."""
        omega = dict(data.get("posture", {})).get("hold", 0.0)
        return {"hold": checked_hold(omega, f"{source}: posture.hold")}

    @classmethod
    def tank_need(cls, model: pin.Model, q0: np.ndarray, options: Mapping[str, Any]) -> float:
        """What the default tank holds for it [J]: RESERVE rad of every joint's pull (the module's text)."""
        omega = options.get("hold") or 0.0
        if not omega:
            return 0.0
        diagonal = np.diag(mass_matrix(model, q0))
        return 0.5 * omega**2 * float(diagonal.sum()) * RESERVE**2

    def curvature(self, kinematics: Kinematics, lam: float) -> np.ndarray:
        """Share times omega^2 (M - J^T Lambda J) [N m/rad]: the stiffness the step check sees."""
        return self.share * self.hold.omega**2 * self.hold.inertia(kinematics)

    @classmethod
    def compiled_refusal(cls, extension: Any) -> str | None:
        """The compiled loop has no posture hold yet."""
        return "the posture hold ([posture] hold) runs on the Python path only"


def checked_hold(value: Any, where: str) -> float:
    """``hold`` as a bandwidth >= 0 [rad/s].

    Raises:
        ParameterError: not a number in [0, MAX_BANDWIDTH].

    """
    if not is_number(value) or not 0 <= value <= MAX_BANDWIDTH:
        raise ParameterError(
            where, f"must be a bandwidth in [0, {MAX_BANDWIDTH:g}] [rad/s] (0: off), got {value!r}"
        )
    return float(value)


#: This module's kinds of term (law/subsystem.py's TERM_KINDS takes them in this order).
KINDS: tuple[type[Term], ...] = (PostureHold,)
