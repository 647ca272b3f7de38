"""Every kind of the law, from one registry (tests/kinds.py), through the same checks.

- its case is in the registry (a kind added without one fails here);
- the compiled law equals the Python one at random states, every recorded field;
- a short whole run is the same on both loops, array by array;
- each of its terms' forces is minus the gradient of its energy (central finite differences on
  the joint manifold, at rest), or, for a kind that is not conservative, its terms say they move
  (their work is a tank's);
- its system's H never rises over the run, or, where a kind's work is a tank's, H never rises
  above H(0) + T(0) and the tank never runs dry;
- a kind the compiled loop refuses is refused by name (its runs take the Python path).
"""

from __future__ import annotations

import os
import warnings
import zlib

import numpy as np
import pinocchio as pin
import pytest
from conftest import close, random_q, runs_agree
from kinds import CASES, scenario

from virtualarm_pin import native
from virtualarm_pin.exceptions import StabilityWarning
from virtualarm_pin.law.damping import DAMPINGS
from virtualarm_pin.law.subsystem import REPORTS, TERM_KINDS
from virtualarm_pin.law.terms import Kinematics
from virtualarm_pin.sim.simulation import simulate

KINDS = sorted(CASES)


def needs_native() -> None:
    if not native.available():
        if os.environ.get("CI") == "true":
            raise RuntimeError(f"CI must build the compiled loop: {native.IMPORT_ERROR}")
        pytest.skip(f"compiled loop not built ({native.IMPORT_ERROR})")


def built(kind: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        return scenario(kind).build()


def refusal(kind: str) -> str | None:
    """Why the compiled loop refuses ``kind`` (None: it runs it)."""
    classes = {k.kind: k for k in TERM_KINDS}
    return classes[kind].compiled_refusal(native._native) if kind in classes else None


def kind_of(system, kind: str) -> list:
    """The terms of that kind in ``system`` (for a damping kind: the arms that hold one)."""
    if kind in DAMPINGS:
        return [a for a in system.resolved if isinstance(a.damping, DAMPINGS[kind])]
    return [t for a in system.resolved for t in a.terms if t.kind == kind]


def test_every_kind_has_a_case():
    assert {k.kind for k in TERM_KINDS} | set(DAMPINGS) == set(CASES)


def test_every_report_is_of_a_kind_and_in_the_kinds_order():
    order = [k.kind for k in TERM_KINDS]
    kinds = [report.kind for report in REPORTS]
    assert set(kinds) <= set(order) and kinds == sorted(kinds, key=order.index)


@pytest.mark.parametrize("kind", KINDS)
def test_the_case_uses_its_kind(kind):
    assert kind_of(built(kind), kind)


@pytest.mark.parametrize("kind", KINDS)
def test_the_compiled_law_equals_the_python_law_at_random_states(kind):
    needs_native()
    system = built(kind)
    loop, reason = native.compile_loop(system)
    if refusal(kind) is not None:
        assert loop is None and refusal(kind) in reason, reason
        return
    assert loop is not None, reason
    reference = system.subsystem_sum()
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    for _ in range(4):
        q = random_q(system.robot, rng) if kind != "self_collision" else system.q0
        v, lam, t = rng.normal(size=system.model.nv), rng.uniform(0, 20), rng.uniform(0, 0.3)
        got = loop.evaluate(q, v, lam, reference.gravity_total, t)
        want = reference.evaluate(q, v, lam, t)
        for key in native.CHECKED:
            assert close(got[key], want.value(key), 1e-10), key


@pytest.mark.parametrize("kind", KINDS)
def test_a_run_is_the_same_on_both_loops(kind):
    needs_native()
    system = built(kind)
    if refusal(kind) is not None:
        python = simulate(system, duration=0.2, dt=5e-4, backend="python")
    else:
        python, _ = runs_agree(system, 1e-8, duration=0.2, dt=5e-4)
    tol = 1e-9 * max(1.0, abs(python.H[0]))
    if all(t.conservative for a in system.resolved for t in a.terms):
        assert np.all(np.diff(python.H) <= tol), "H rose"
    else:  # what the tank paid: H within H(0) + T(0), the tank never dry
        initial = system.tank_spec().initial
        assert initial > 0 and np.nanmin(python.tank) >= 0
        assert np.all(python.H <= python.H[0] + initial + tol), "H rose above H(0) + T(0)"


def states(system, rng, count: int = 8) -> list[np.ndarray]:
    """Where to check a term: postures drawn over the joints' whole ranges, and the end of a short
    run of its case (where a guard's case brings the robot near what it guards)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        end = simulate(system, duration=0.5, dt=5e-4, backend="auto").q[-1]
    return [random_q(system.robot, rng) for _ in range(count)] + [end]


@pytest.mark.parametrize("kind", sorted(k.kind for k in TERM_KINDS))
def test_each_force_is_minus_the_gradient_of_its_energy(kind):
    system = built(kind)
    model, data = system.model, system.model.createData()
    rng = np.random.default_rng(zlib.crc32(kind.encode()) + 1)
    lam, h, acting = 2.0, 1e-6, 0
    for term in kind_of(system, kind):
        if not term.conservative:  # no gradient: it must say that its work is a tank's
            assert term.moving and term.evaluate(Kinematics(model, data, system.q0), lam)[1] == 0.0
            somewhere = Kinematics(model, data, random_q(system.robot, rng))
            acting += bool(np.any(term.evaluate(somewhere, lam)[0]))
            continue

        def energy(q):
            return term.evaluate(Kinematics(model, data, q), lam)[1]

        for q in states(system, rng):
            force = term.evaluate(Kinematics(model, data, q), lam)[0]
            acting += bool(np.any(force != 0))
            steps = np.eye(model.nv) * h
            numeric = np.array(
                [
                    (energy(pin.integrate(model, q, s)) - energy(pin.integrate(model, q, -s))) / (2 * h)
                    for s in steps
                ]
            )
            scale = max(1.0, np.abs(force).max())
            assert np.abs(force + numeric).max() <= 1e-5 * scale, (kind, force, -numeric)
    assert acting, f"no term of kind {kind} acted at the sampled states: the check checked nothing"
