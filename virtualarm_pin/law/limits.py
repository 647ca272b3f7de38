r"""Joint and torque limits (the ``[limits]`` table): a barrier potential and the actuator's clamp.

**Joint limits** are a potential U(theta) on the joint space, as the paper treats subtasks, but
one that does not decay with lambda: it adds to the redundancy potential Q instead of replacing
it. For a joint with limits [l, u], margin d and stiffness k, x the distance to the nearer limit,

.. math::
    U_j = \tfrac{k}{2}\, d^2 \left(\tfrac{d}{x} - 1\right)^2 \quad (0 < x < d), \qquad
    U_j = 0 \quad (x \ge d)

zero inside the band [l + d, u - d], with a continuous gradient there, k its curvature at the
band's edge [N m/rad or N/m]. The rational branch would be infinite at the limit; below
x_c = d/10 U continues instead by its second-order Taylor polynomial at x_c (541 k d^2 / 2 at the
limit), so that a discrete step past the limit still gets a finite and growing push back, not a
NaN. The gradient enters tau as equal shares over
the subsystems, -(1/n) dU/dtheta each, and U counts in H (eq. (11) + U), which therefore still
never rises in continuous time: a run starting with H(0) below :meth:`JointLimitBarrier.wall`
never reaches a limit. Continuous joints have no limits and no barrier.

**Near a limit the barrier also brakes**: a joint moving toward its nearer limit inside the band
meets a drag :math:`f_j = -m_j \min(b |\dot\theta_j| / d, 1/T)\, \dot\theta_j\, s(x)` (m_j =
1/(M^-1)_jj, its effective inertia at the start posture, b the ``braking`` [-], s a smoothstep
from 0 at the band's edge to 1 at half its width), and nothing when it moves away: its kinetic
energy toward the limit falls by about :math:`e^{-b}` across the outer half of the band whatever
its speed was, so it does not reach the barrier's stiff part fast (the spike and the divergence
at 1 ms a fast entry gave); its rate is capped at 1/T (T = ``SPEED_TIME``) so that it integrates
at 1 ms however fast the joint. A drag only takes energy: :math:`\dot H` gains
:math:`f\cdot\dot\theta \le 0`, and H still certifies the run.

**Velocity limits** (``velocity = true``, the model's, the URDF's ``<limit velocity>``) are held
by the velocity brake, an implicit damping of the step that would pass them
(:mod:`virtualarm_pin.law.brake`), also a pure dissipation; and the feedforward of moving
targets keeps its reference motion within them (:mod:`virtualarm_pin.law.feedforward`).

**Torque limits** clamp what the actuators receive, not the law: |tau_j| <= effort_j (the
model's effort limits) and |tau_j(k) - tau_j(k-1)| <= rate * dt. A clamp can inject energy; the
steps on which it acted are counted per joint, and a run where it acted is not certified.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import Check, is_boolean, is_number
from virtualarm_pin.exceptions import ParameterError
from virtualarm_pin.law.terms import Build, Kinematics, Term, TermOutput

#: Where the barrier's rational branch hands over to its Taylor continuation, as a part of d.
CONTINUATION = 0.1
#: T [s]: the braking toward a limit has its rate capped at 1/T.
SPEED_TIME = 5e-3


def smoothstep(u: np.ndarray) -> np.ndarray:
    """3u^2 - 2u^3 on [0, 1], 0 below, 1 above."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def band_profile(x: np.ndarray, d: float, k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""The barrier :math:`\tfrac{k}{2} d^2 (d/x - 1)^2` for x < d (0 beyond), its slope and curvature.

    Below x_c = d/10 it continues by its second-order Taylor polynomial at x_c, so it is finite
    (541 k d^2 / 2 at x = 0) and keeps rising for x <= 0. Shared by the joint-limit barrier (x the
    distance to a limit) and the repulsion between two shapes (x their distance).

    Args:
        x: distances (any shape) [rad or m].
        d: the band's width [rad or m]: zero value and slope from there on.
        k: the curvature at x = d [N m/rad or N/m].

    """
    xc = CONTINUATION * d
    r = d / np.maximum(x, xc)
    value = 0.5 * k * d * d * (r - 1.0) ** 2
    slope = -k * d * r * r * (r - 1.0)  # = -k d^3 (d/x - 1) / x^2
    curvature = k * r**3 * (3.0 * r - 2.0)  # = k d^3 (3 d / x^4 - 2 / x^3)
    below = x < xc  # second-order Taylor continuation at x_c (curvature constant there)
    if np.any(below):
        h = x - xc
        value = np.where(below, value + slope * h + 0.5 * curvature * h * h, value)
        slope = np.where(below, slope + curvature * h, slope)
    inside = x >= d
    return tuple(np.where(inside, 0.0, a) for a in (value, slope, curvature))  # type: ignore[return-value]


@dataclass(frozen=True)
class LimitsConfig:
    """The ``[limits]`` table (everything off by default).

    Attributes:
        joints: the joint-limit barrier on.
        margin: d, the width of the band where the barrier acts [rad or m].
        stiffness: k, its curvature at the band's edge [N m/rad or N/m].
        braking: b, the drag toward a limit inside the band [-] (0: none).
        velocity: the velocity brake on the model's velocity limits (:mod:`.brake`).
        effort: clamp |tau_j| at the model's effort limits.
        torque_rate: largest |d tau_j/dt| [N m/s]; None: no rate limit.

    """

    joints: bool = False
    margin: float = 0.1
    stiffness: float = 100.0
    braking: float = 3.0
    velocity: bool = False
    effort: bool = False
    torque_rate: float | None = None

    def __post_init__(self) -> None:
        for key in ("margin", "stiffness"):
            value = getattr(self, key)
            if not np.isfinite(value) or value <= 0:
                raise ParameterError(f"limits.{key}", f"must be positive and finite, got {value}")
        if not np.isfinite(self.braking) or self.braking < 0:
            raise ParameterError("limits.braking", f"must be zero or positive and finite, got {self.braking}")
        if self.torque_rate is not None and (not np.isfinite(self.torque_rate) or self.torque_rate <= 0):
            raise ParameterError(
                "limits.torque_rate", f"must be positive and finite [N m/s], got {self.torque_rate}"
            )

    @classmethod
    def from_table(cls, table: dict[str, Any]) -> LimitsConfig:
        """From a ``[limits]`` table (keys already type-checked by the scenario schema)."""
        return cls(**table)

    @property
    def clamps(self) -> bool:
        """Whether any torque clamp is on."""
        return self.effort or self.torque_rate is not None


@dataclass(frozen=True)
class JointLimitBarrier:
    """U(theta) over the joints with position limits.

    Attributes:
        q_index, v_index: each limited joint's place in q and in v.
        lower, upper: their limits [rad or m].
        margin: d [rad or m]; stiffness: k [N m/rad or N/m].
        inertia: m_j = 1/(M^-1)_jj at the start posture, every joint (nv,) [kg m^2 or kg].
        braking: b, the drag toward a limit in the band [-].
        names: the joints' names (messages).

    """

    q_index: np.ndarray
    v_index: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    margin: float
    stiffness: float
    inertia: np.ndarray
    braking: float = 0.0
    names: tuple[str, ...] = field(default=())

    @classmethod
    def of_model(
        cls, model: pin.Model, config: LimitsConfig, q0: np.ndarray | None = None
    ) -> JointLimitBarrier:
        """The barrier of ``config``: every 1-dof joint with finite limits (where ``config.joints``).

        The inertias m_j are taken at q0 (default: the neutral configuration).

        Raises:
            ParameterError: a joint whose range is narrower than two margins (no free band).

        """
        rows = []
        for j in range(1, model.njoints if config.joints else 1):
            joint = model.joints[j]
            if joint.nq != 1:  # continuous joints (cos, sin): no limits
                continue
            lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
            if not (np.isfinite(lo) and np.isfinite(hi)):
                continue
            if hi - lo <= 2 * config.margin:
                raise ParameterError(
                    "limits.margin",
                    f"{config.margin:g} leaves no free band for joint {model.names[j]} "
                    f"(range [{lo:g}, {hi:g}]): use less than half its range",
                )
            rows.append((joint.idx_q, joint.idx_v, lo, hi, model.names[j]))
        q_index, v_index, lower, upper, names = zip(*rows) if rows else ((), (), (), (), ())
        mass = pin.crba(model, model.createData(), pin.neutral(model) if q0 is None else q0)
        return cls(
            q_index=np.array(q_index, dtype=int),
            v_index=np.array(v_index, dtype=int),
            lower=np.array(lower, dtype=float),
            upper=np.array(upper, dtype=float),
            margin=config.margin,
            stiffness=config.stiffness,
            inertia=1.0 / np.diag(np.linalg.inv(np.triu(mass) + np.triu(mass, 1).T)),
            braking=config.braking,
            names=tuple(names),
        )

    def profile(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """U_j, dU_j/dx and d2U_j/dx2 at distances x (any shape) from the nearer limit.

        Units: [J], [N m], [N m/rad] (for a prismatic joint: [J], [N], [N/m]).
        """
        return band_profile(x, self.margin, self.stiffness)

    def evaluate(self, q: np.ndarray, nv: int) -> tuple[float, np.ndarray]:
        """U(q) [J] and dU/dtheta (nv,) [N m]."""
        gradient = np.zeros(nv)
        if not self.q_index.size:
            return 0.0, gradient
        theta = q[self.q_index]
        below = theta - self.lower
        above = self.upper - theta
        lower_side = below <= above
        value, slope, _ = self.profile(np.where(lower_side, below, above))
        gradient[self.v_index] = np.where(lower_side, slope, -slope)  # dx/dtheta = +1 or -1
        return float(value.sum()), gradient

    def drag(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The braking toward a limit in the band (nv,) [N m]."""
        force = np.zeros(len(v))
        if self.braking > 0 and self.q_index.size:
            theta, speed = q[self.q_index], v[self.v_index]
            below, above = theta - self.lower, self.upper - theta
            lower_side = below <= above
            toward = np.where(lower_side, speed < 0, speed > 0)
            x = np.where(lower_side, below, above)
            s = smoothstep(2.0 * (1.0 - x / self.margin))
            m = self.inertia[self.v_index]
            rate = np.minimum(self.braking * np.abs(speed) / self.margin, 1.0 / SPEED_TIME)  # [1/s]
            force[self.v_index] = np.where(toward, -m * rate * speed * s, 0.0)
        return force

    def curvature(self, q: np.ndarray, nv: int) -> np.ndarray:
        """The diagonal of the Hessian of U (nv,) at q [N m/rad]."""
        out = np.zeros(nv)
        if self.q_index.size:
            theta = q[self.q_index]
            out[self.v_index] = self.profile(np.minimum(theta - self.lower, self.upper - theta))[2]
        return out

    def wall(self) -> float:
        """U at a limit [J]: an H(0) below it keeps every joint inside its limits (continuous time)."""
        return float(self.profile(np.zeros(1))[0][0])

    def compiled(self) -> dict[str, Any]:
        """The fields of the compiled ``JointLimitsSpec`` (besides the arms' share)."""
        return {
            "q_index": self.q_index.tolist(),
            "v_index": self.v_index.tolist(),
            "lower": self.lower,
            "upper": self.upper,
            "margin": self.margin,
            "stiffness": self.stiffness,
            "inertia": self.inertia,
            "braking": self.braking,
        }


@dataclass(frozen=True)
class LimitShare(Term):
    """A subsystem's share of the joint-limit barrier: -share dU/dtheta, energy share U (channel "guard").

    Attributes:
        barrier: the system's barrier U (evaluated once where the subsystems are summed).
        share: this subsystem's part of it, 1/n [-].

    """

    kind: ClassVar[str] = "joint_limits"
    channel: ClassVar[str] = "guard"
    parts: ClassVar[tuple[str, ...]] = ("barrier", "effort")
    spread: ClassVar[bool] = True
    sections: ClassVar[dict[str, dict[str, Check]]] = {
        "limits": {
            "joints": (is_boolean, "true or false"),
            "margin": (is_number, "a number [rad or m]"),
            "stiffness": (is_number, "a number [N m/rad or N/m]"),
            "braking": (is_number, "a number [-] (0: no braking)"),
            "velocity": (is_boolean, "true or false"),
            "effort": (is_boolean, "true or false"),
            "torque_rate": (is_number, "a number [N m/s]"),
        }
    }
    barrier: JointLimitBarrier
    share: float

    def evaluate(self, kinematics: Kinematics, lam: float) -> TermOutput:
        """-share (dU/dtheta - the drags) [N m] and share U [J]."""
        barrier, q = self.barrier, kinematics.q
        energy, gradient = kinematics.once(id(barrier), barrier.evaluate, q, kinematics.model.nv)
        drag = kinematics.once((id(barrier), "drag"), barrier.drag, q, kinematics.v)
        return self.share * (drag - gradient), self.share * energy, {}

    @classmethod
    def build(cls, build: Build) -> tuple[dict[str, Any], list[tuple[Term, ...]]]:
        """``limits``, the barrier of the limited joints and the effort limits where they are on.

        Each of the n arms carries 1/n of the barrier.
        """
        limits = build.options.get("limits") or LimitsConfig()
        on = limits.joints
        barrier = JointLimitBarrier.of_model(build.model, limits, build.q0) if on else None
        effort = effort_limits(build.model, build.robot.joint_names) if limits.effort else None
        n = len(build.frame_ids)
        terms: list[tuple[Term, ...]] = [
            (cls(barrier, 1.0 / n),) if barrier is not None else () for _ in range(n)
        ]
        return {"limits": limits, "barrier": barrier, "effort": effort}, terms

    @classmethod
    def compiled_spec(cls, terms: list[Term]) -> tuple[str, dict[str, Any]] | None:
        """The compiled ``JointLimitsSpec``: the barrier and the loop's arms' summed shares."""
        shares = [t for t in terms if isinstance(t, LimitShare)]
        fields = shares[0].barrier.compiled() | {"share": sum(t.share for t in shares)}
        return "joint_limits", fields

    @classmethod
    def options(cls, data: Mapping[str, Any], source: str) -> dict[str, Any]:
        """``limits``: the [limits] table (everything off without it)."""
        return {"limits": LimitsConfig.from_table(dict(data.get("limits", {})))}

    def curvature(self, kinematics: Kinematics, lam: float) -> np.ndarray:
        """Share times the (diagonal) Hessian of U [N m/rad]."""
        return self.share * np.diag(self.barrier.curvature(kinematics.q, kinematics.model.nv))

    def wall_stiffness(self, kinematics: Kinematics) -> np.ndarray:
        """Share times k on each limited joint: the barrier at the edge of its band [N m/rad]."""
        diagonal = np.zeros(kinematics.model.nv)
        diagonal[self.barrier.v_index] = self.share * self.barrier.stiffness
        return np.diag(diagonal)


#: This module's kinds of term (law/subsystem.py's TERM_KINDS takes them in this order).
KINDS: tuple[type[Term], ...] = (LimitShare,)


def effort_limits(model: pin.Model, names: tuple[str, ...]) -> np.ndarray:
    """The model's effort limits (nv,) [N m or N]; infinite ones leave a joint unclamped.

    Raises:
        ParameterError: a joint whose effort limit is zero or negative (it could not move).

    """
    effort = np.array(model.effortLimit, dtype=float)
    for j, value in enumerate(effort):
        if not value > 0:
            raise ParameterError(
                "limits.effort",
                f"joint {names[j]} has effort limit {value:g} in the model: it could not move; "
                "set its <limit effort> or turn limits.effort off",
            )
    return effort
