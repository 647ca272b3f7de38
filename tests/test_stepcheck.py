"""The step check: the linearised loop against the stability regions of the integrators."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from virtualarm_pin.exceptions import SimulationDiverged, StabilityWarning
from virtualarm_pin.scenario import Scenario, paper_names
from virtualarm_pin.sim.stability import check_step, critical_step


@pytest.mark.parametrize(("integrator", "limit"), [("semi_implicit_euler", 2.0), ("rk4", 2 * np.sqrt(2))])
def test_the_critical_step_of_an_oscillator_is_the_integrators_limit(integrator, limit):
    """x'' = -w^2 x: semi-implicit Euler is stable up to dt w = 2, RK4 up to 2 sqrt(2)."""
    for omega in (3.0, 400.0):
        F = np.array([[0.0, 1.0], [-(omega**2), 0.0]])
        assert critical_step(F, integrator) * omega == pytest.approx(limit, rel=1e-6)
    damped = np.array([[0.0, 1.0], [0.0, -50.0]])  # v' = -c v: explicit Euler stable up to dt c = 2
    assert critical_step(damped, "semi_implicit_euler") * 50.0 == pytest.approx(2.0, rel=1e-6)


def stiff_fig3a(stiffness: float) -> Scenario:
    scenario = Scenario.load("paper:fig3a")
    for arm in scenario.data["arms"]:
        arm["stiffness"] = stiffness
    return scenario


def test_a_stiff_spring_is_warned_about_with_a_safe_dt():
    """W = 3e4 N/m at 1 ms: the damping alone looks fine (dt rho = 0.31), the springs do not."""
    scenario = stiff_fig3a(3e4)
    scenario.data["sim"]["duration"] = 0.2
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario.run()
    messages = [str(w.message) for w in caught if issubclass(w.category, StabilityWarning)]
    assert len(messages) == 1 and "its stiffness sets the safe step" in messages[0], messages
    assert "dt*lambda_max(B^-1 K) = 1.59" in messages[0] and "use dt <= 0.00063 s" in messages[0]


@pytest.mark.parametrize("stiffness", [3e4, 3e5])
def test_at_the_safe_step_no_step_raises_H(stiffness):
    """The springs' bound dt <= 1/lambda_max(B^-1 K): at it H never rises; at twice it, it does."""
    scenario = stiff_fig3a(stiffness)
    scenario.data["sim"]["duration"] = 0.05
    safe = check_step(scenario.build(), 1e-3).safe_dt
    rises = []
    for dt in (safe, 2 * safe):
        scenario.data["sim"]["dt"] = dt
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", StabilityWarning)
            rises.append(Scenario.from_dict(scenario.data).run().meta["H_step_max_rise"])
    assert rises[0] == 0.0 and rises[1] > 1e-2, rises


def test_a_divergence_names_the_springs():
    scenario = stiff_fig3a(3e5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        with pytest.raises(SimulationDiverged) as info:
            scenario.run()
    message = str(info.value)
    assert "diverged at t = 0.014 s" in message and "its stiffness sets the safe step" in message
    assert "dt*omega = " in message


def test_the_bundled_scenarios_pass_their_check():
    for name in paper_names():
        scenario = Scenario.load(f"paper:{name}")
        config = scenario.sim
        assert check_step(scenario.build(), config.dt, integrator=config.integrator).ok, name


def test_a_divergence_no_step_holds_advises_no_dt(monkeypatch):
    """A diverged run whose last state no step holds was told "use dt <= 0 s"."""
    from types import SimpleNamespace

    import virtualarm_pin.sim.simulation as simulation

    scenario = Scenario.load("paper:fig3a")
    scenario.data["sim"]["duration"] = 0.01
    result, system = scenario.run(), scenario.build()
    hopeless = SimpleNamespace(ok=False, safe_dt=0.0, describe=lambda: "springs dt*omega = inf")
    monkeypatch.setattr(simulation, "check_step", lambda *a, **k: hopeless)
    said = simulation._diverged(system, scenario.sim, 5, result)
    assert "dt <=" not in said and "no step holds it" in said, said
