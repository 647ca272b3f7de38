r"""The step check: the linearised closed loop against the stability region of the integrator.

About a posture theta the law is, to first order, :math:`M \ddot x = -K x - B \dot x` with

.. math::
    K = \sum_t J_t^\top W_t J_t \;+\; n \lambda\, \nabla^2 Q \;+\; \nabla^2 U, \qquad
    B = \sum_i B^i

(the task springs of eq. (10) as they are near their targets, where e -> 0; the potential's
curvature where it is known — Q2's is the identity, Q3's is left out — taken at lambda = g_max;
and every guard term's, at that posture: each term gives its own, :meth:`Term.curvature`). The
springs' geometric term, (W e) times the point's Hessian, is left out on purpose: it softens a
stretched spring at the start, and the step has to hold where the spring arrives, not where it
starts.

Two conditions make a step safe:

- *stable*: explicit integration of the linear system is stable where the spectral radius of
  its one-step map is at most 1 (for semi-implicit Euler the map itself, for RK4 its stability
  polynomial at the eigenvalues of the continuous system). :func:`check_step` finds the largest
  such step, ``critical_dt``, and asks for half of it (the margin the damping has always had
  here: dt rho(M^-1 B) <= 1).
- *H never rising* (semi-implicit Euler): one step changes the energy by about
  :math:`\Delta H \approx -dt\, \dot x^\top B \dot x + \tfrac12 dt^2\, \dot x^\top K \dot x`, the
  damping's dissipation against the step's own error, so H cannot rise while
  :math:`dt\, \lambda_{\max}(B^{-1} K) < 2`; the check asks for half of that,
  :math:`dt \le 1/\lambda_{\max}(B^{-1} K)`. A stable step beyond it lets single steps raise H
  by percents (measured on ``paper:fig3a`` with W = 3e4 and 3e5 N/m: at that step no step
  raised H, at twice it 7.6 % and 2.0 % of H(0)).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from virtualarm_pin.law.terms import Kinematics

if TYPE_CHECKING:
    from virtualarm_pin.system import VirtualArmSystem

#: safe_dt = min(DAMPING_SAFETY * critical_dt, 1 / lambda_max(B^-1 K)).
DAMPING_SAFETY = 0.5
#: The largest rise of H, relative to |H(0)|, a certified run may measure in one step and in all
#: its steps together, whatever its integrator (docs/stability.md): rounding, not the
#: integrator's truncation. Within the step check both integrators dissipate at every step
#: (measured over the test suite's 565 runs certified by their assumptions: 549 had no step that
#: rose at all, one rose 8e-17 x H(0) in a step, 4e-14 in all; the rest rose by 6e-5 to 0.08 x
#: H(0), each beyond the step check or far from its targets, where the springs' geometric term
#: stiffens them).
RISE_TOLERANCE = 1e-6
#: A step map is stable where its spectral radius is at most 1 + TOLERANCE.
TOLERANCE = 1e-9


@dataclass(frozen=True)
class StepCheck:
    """What the linearised loop says about a step dt at a posture.

    Attributes:
        dt: the step checked [s].
        rho: largest eigenvalue of M^-1 B [1/s] (the damping alone).
        omega: largest natural frequency sqrt(eig(M^-1 K)) [rad/s] (the springs alone).
        ratio: lambda_max(B^-1 K) [1/s] (semi-implicit Euler lets H rise where dt * ratio > 2).
        integrator: the integrator checked.
        stable_with_margin: whether dt / DAMPING_SAFETY is still a stable step.
        system_matrix: F = [[0, I], [-M^-1 K, -M^-1 B]] (the critical step is found from it,
            only when asked for: a bisection costs tens of eigenvalue problems).

    """

    dt: float
    rho: float
    omega: float
    ratio: float
    integrator: str
    stable_with_margin: bool
    system_matrix: np.ndarray = field(repr=False, compare=False)

    @property
    def product(self) -> float:
        """Dt * rho(M^-1 B) [-] (explicit damping alone diverges at 2)."""
        return self.dt * self.rho

    @property
    def by_springs(self) -> float:
        """The springs' bound 1 / lambda_max(B^-1 K) [s] (semi-implicit Euler; else inf)."""
        return 1.0 / self.ratio if self.integrator == "semi_implicit_euler" and self.ratio > 0 else np.inf

    @property
    def ok(self) -> bool:
        """Whether dt is within the safe step (no bisection needed)."""
        return self.stable_with_margin and self.dt <= self.by_springs

    @functools.cached_property
    def critical_dt(self) -> float:
        """The largest stable step of the linearised loop [s] (inf: no limit)."""
        return critical_step(self.system_matrix, self.integrator)

    @property
    def safe_dt(self) -> float:
        """min(DAMPING_SAFETY * critical_dt, the springs' bound) [s]."""
        return min(DAMPING_SAFETY * self.critical_dt, self.by_springs)

    @property
    def cause(self) -> str:
        """Which of the two bounds of safe_dt is the smaller: "stiffness" or "damping"."""
        return "stiffness" if self.by_springs < DAMPING_SAFETY * self.critical_dt else "damping"

    def describe(self) -> str:
        """One sentence: the stiffness and damping figures and the critical step."""
        return (
            f"springs dt*omega = {self.dt * self.omega:.3g} (omega = {self.omega:.4g} rad/s) and "
            f"dt*lambda_max(B^-1 K) = {self.dt * self.ratio:.3g} (H can rise beyond 2), damping "
            f"dt*rho(M^-1 B) = {self.product:.3g}; the linearised loop is unstable beyond dt = "
            f"{self.critical_dt:.3g} s, and its {self.cause} sets the safe step"
        )


def stiffness(system: VirtualArmSystem, q: np.ndarray) -> np.ndarray:
    """K (nv, nv) [N m/rad] of the linearised law at configuration q (see the module).

    Its positive part only: a direction of negative stiffness (a maximised Q2) is the motion's
    own, not a limit on the step.
    """
    model = system.model
    kinematics = Kinematics(model, model.createData(), q)
    lam = system.multiplier.gmax  # the potential's curvature at its largest
    K = np.zeros((model.nv, model.nv))
    for arm in system.resolved:  # every term's curvature (the tasks' J^T W J, n lambda Q'', U'')
        for term in arm.terms:
            curvature = term.curvature(kinematics, lam)
            if curvature is not None:
                K += curvature
    return positive_part(K)


def positive_part(K: np.ndarray) -> np.ndarray:
    """The positive semi-definite part of K's symmetric part (nv, nv)."""
    values, vectors = np.linalg.eigh(0.5 * (K + K.T))
    return (vectors * np.maximum(values, 0.0)) @ vectors.T


def total_damping(system: VirtualArmSystem, q: np.ndarray) -> np.ndarray:
    """B = sum of the arms' B^i (nv, nv) [N m s/rad] at configuration q."""
    model = system.model
    kinematics = Kinematics(model, model.createData(), q)
    return sum((arm.damping_at(kinematics) for arm in system.resolved), np.zeros((model.nv, model.nv)))


def _largest(S: np.ndarray, lower: np.ndarray) -> float:
    """The largest eigenvalue of M^-1 S, S symmetric, M = L L^T: that of L^-1 S L^-T (symmetric)."""
    half = np.linalg.solve(lower, S)
    return float(np.linalg.eigvalsh(np.linalg.solve(lower, half.T).T)[-1])


def _damped_stiffness(K: np.ndarray, B: np.ndarray) -> float:
    """lambda_max(B^-1 K) for B symmetric positive semi-definite: inf where K acts on what B leaves undamped.

    On a tree B may damp no joint of a branch that no damped arm reaches (its arms' damping stays
    on their own branches); there the springs' stiffness, if any, is undamped.
    """
    values, vectors = np.linalg.eigh(B)
    scale = max(float(values[-1]), np.finfo(float).tiny)
    kept = values > 1e-12 * scale
    if kept.all():
        return _largest(K, np.linalg.cholesky(B))
    free = vectors[:, ~kept]
    if np.abs(free.T @ K @ free).max(initial=0.0) > 1e-12 * max(float(np.abs(K).max()), np.finfo(float).tiny):
        return np.inf
    half = vectors[:, kept] / np.sqrt(values[kept])
    return float(np.linalg.eigvalsh(half.T @ K @ half)[-1]) if kept.any() else 0.0


def _radius(F: np.ndarray, dt: float, integrator: str) -> float:
    """Spectral radius of one step of dt of x' = F x (F = [[0, I], [-A, -C]])."""
    n = F.shape[0] // 2
    if integrator == "rk4":
        z = dt * np.linalg.eigvals(F)
        return float(np.max(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)))
    A, C = -F[n:, :n], -F[n:, n:]
    eye = np.eye(n)
    step = np.block([[eye - dt * dt * A, dt * (eye - dt * C)], [-dt * A, eye - dt * C]])
    return float(np.max(np.abs(np.linalg.eigvals(step))))


def critical_step(F: np.ndarray, integrator: str) -> float:
    """The largest dt [s] whose step of x' = F x has spectral radius <= 1 (inf: none)."""
    tolerance = TOLERANCE
    lo, hi = 0.0, 1e-6
    while _radius(F, hi, integrator) <= 1 + tolerance:
        lo, hi = hi, 2 * hi
        if hi > 1e3:
            return np.inf
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _radius(F, mid, integrator) <= 1 + tolerance else (lo, mid)
    return lo


def stiffest_term(system: VirtualArmSystem, q: np.ndarray) -> tuple[str, float]:
    """The term stiffest against the damping at configuration q: its name and lambda_max(B^-1 K_t) [1/s].

    Each term's curvature K_t alone against the whole damping B (semi-implicit Euler lets H rise
    where dt lambda_max(B^-1 K) > 2): which of them sets a step's limit, named "arm 'hand': point".
    """
    model = system.model
    kinematics = Kinematics(model, model.createData(), q)
    damping = total_damping(system, q)
    best = ("none", 0.0)
    for arm in system.resolved:
        for term in arm.terms:
            curvature = term.curvature(kinematics, system.multiplier.gmax)
            if curvature is None:
                continue
            ratio = _damped_stiffness(positive_part(curvature), damping)
            if ratio > best[1]:
                best = (f"arm {arm.name!r}: {term.kind}", ratio)
    return best


def check_step(
    system: VirtualArmSystem,
    dt: float,
    *,
    q: np.ndarray | None = None,
    integrator: str = "semi_implicit_euler",
) -> StepCheck:
    """Check dt [s] against the linearised loop at configuration q (default the start posture)."""
    model = system.model
    q = system.q0 if q is None else q
    mass = pin.crba(model, model.createData(), q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    return check_matrices(mass, stiffness(system, q), total_damping(system, q), dt, integrator)


def check_matrices(
    mass: np.ndarray, K: np.ndarray, damping_matrix: np.ndarray, dt: float, integrator: str
) -> StepCheck:
    """Check dt [s] against M x'' = -K x - B x' (M, K, B (nv, nv): :func:`check_step`'s matrices)."""
    A, C = np.linalg.solve(mass, K), np.linalg.solve(mass, damping_matrix)
    lower = np.linalg.cholesky(mass)
    n = len(mass)
    F = np.block([[np.zeros((n, n)), np.eye(n)], [-A, -C]])
    return StepCheck(
        dt=dt,
        rho=_largest(damping_matrix, lower),
        omega=float(np.sqrt(max(_largest(K, lower), 0.0))),
        ratio=max(_damped_stiffness(K, damping_matrix), 0.0),  # lambda_max(B^-1 K)
        integrator=integrator,
        stable_with_margin=_radius(F, dt / DAMPING_SAFETY, integrator) <= 1 + TOLERANCE,
        system_matrix=F,
    )
