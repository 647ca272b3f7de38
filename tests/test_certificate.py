"""``certified`` is measured and assumed: no run is certified where H rose beyond the tolerance.

Issue 34's cases: erd:panda's hand at 10^6 N/m with damping 5, and a damping ratio of 0.05 at
20 kN/m, both at 1 ms: H rises in single steps by 1 % (the ratio) to tens of percent of H(0).
Each is refused its certificate with the worst step named (when, how much, the stiffest term
there), on both loops and on MuJoCo, and ``info`` expects as much before the run.
"""

from __future__ import annotations

import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

from virtualarm_pin.exceptions import StabilityWarning
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.outcome import predicted
from virtualarm_pin.sim.stability import RISE_TOLERANCE

Q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]


def panda(
    stiffness: float,
    damping,
    *,
    plant: str = "pinocchio",
    backend: str = "auto",
    target=(0.5, -0.3, 0.3),
    dt: float = 1e-3,
) -> Scenario:
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
            "initial": {"q": Q0},
            "arms": [
                {
                    "name": "hand",
                    "at": "panda_hand",
                    "target": list(target),
                    "stiffness": stiffness,
                    "damping": damping,
                }
            ],
            "sim": {"duration": 0.3, "dt": dt, "plant": plant, "backend": backend},
        }
    )


def quiet_run(scenario: Scenario):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        return scenario.run()


STIFF = [(1e6, 5.0, (0.35, 0.2, 0.45)), (2e4, {"ratio": 0.05}, (0.5, -0.3, 0.3))]


@pytest.mark.parametrize(("stiffness", "damping", "target"), STIFF)
@pytest.mark.parametrize("backend", ["python", "native"])
def test_a_run_whose_H_rises_is_not_certified_and_names_its_worst_step(stiffness, damping, target, backend):
    result = quiet_run(panda(stiffness, damping, backend=backend, target=target))
    meta = result.meta
    assert meta["backend"] == backend and meta["H_step_max_rise"] > 1e-3  # the rise is real
    assert meta["certified"] is False
    (why,) = meta["not_certified_because"]
    assert why.startswith(f"H rose {meta['H_step_max_rise']:.3g} x H(0) in one step, at t = ")
    assert 0 < meta["H_worst_step_t"] <= 0.3 and meta["H_worst_step_term"] == "arm 'hand': point"
    assert "the stiffest term there: arm 'hand': point" in why
    # the ratio's light wrist: no term's check fails there, and the reason says the motion raised H
    assert ("so no term explains it: the motion does (panda_joint" in why) == (stiffness == 2e4), why
    lines = "\n".join(result.summary().lines())
    assert "H is no certificate of this run: H rose" in lines


def advised_dt(why: str) -> float:
    found = re.search(r"use dt <= ([0-9.e+-]+) s: one step replayed from the run's fastest states", why)
    assert found, why
    return float(found.group(1))


@pytest.mark.parametrize("backend", ["python", "native"])
def test_the_dt_the_motion_asks_for_certifies_the_run(backend):
    """The ratio's run: no term's check fails, the reason's replayed dt does, and a re-run at it
    is certified with no step rising."""
    result = quiet_run(panda(*STIFF[1][:2], backend=backend, target=STIFF[1][2]))
    dt = advised_dt(result.meta["not_certified_because"][0])
    assert 1e-4 < dt < 1e-3 / 2
    again = quiet_run(panda(*STIFF[1][:2], backend=backend, target=STIFF[1][2], dt=dt))
    assert again.meta["certified"] is True, again.meta["not_certified_because"]
    assert again.meta["H_step_max_rise"] <= RISE_TOLERANCE


def test_a_replayed_step_gives_back_the_recorded_rise_of_H():
    """One step replayed from sample k - 1 at the run's dt is the run's step k: its H rise is the
    recorded H[k] - H[k-1] (the worst step's, 1.1 % of H(0)), to rounding."""
    from virtualarm_pin.sim.replayed_step import _one_step

    scenario = panda(*STIFF[1][:2], backend="python", target=STIFF[1][2])
    result = quiet_run(scenario)
    a, system = result.arrays, scenario.build()
    rise = _one_step(system, "semi_implicit_euler")
    k = round(result.meta["H_worst_step_t"] / 1e-3)
    replayed = rise(a["q"][k - 1], a["v"][k - 1], float(a["lam"][k - 1]), float(a["t"][k - 1]), 1e-3)
    assert replayed == pytest.approx(a["H"][k] - a["H"][k - 1], rel=1e-6)
    assert replayed > 1e-3 * a["H"][0]
    assert rise(a["q"][k - 1], a["v"][k - 1], float(a["lam"][k - 1]), float(a["t"][k - 1]), 1e-4) < 0


def test_the_same_on_mujoco():
    pytest.importorskip("mujoco", reason="MuJoCo is the optional extra virtualarm_pin[mujoco]")
    result = quiet_run(panda(*STIFF[0][:2], plant="mujoco", target=STIFF[0][2]))
    assert result.meta["certified"] is False and result.meta["H_worst_step_term"] == "arm 'hand': point"


def test_info_expects_the_stiff_run_uncertified():
    """(The ratio's run it does not: the linearised check finds dt lambda_max(B^-1 K) = 0.88 all
    along, where the light wrist reaches 268 rad/s, 0.27 rad a step, beyond what linearising at
    a posture holds.)"""
    scenario = panda(*STIFF[0][:2], target=STIFF[0][2])
    expected = predicted(scenario.build(), scenario.sim)
    assert expected["certified"] is False
    assert "too long at the start posture" in expected["not_certified_because"][-1]
    assert "the stiffest term is arm 'hand': point" in expected["not_certified_because"][-1]


def test_a_well_damped_run_is_certified_and_info_expects_it(tmp_path):
    scenario = panda(1200.0, {"ratio": 1.0}, target=STIFF[0][2])
    assert predicted(scenario.build(), scenario.sim)["certified"] is True
    result = scenario.run()
    assert result.meta["certified"] is True and result.meta["H_step_max_rise"] <= RISE_TOLERANCE
    path = tmp_path / "stiff.toml"
    path.write_text(panda(*STIFF[0][:2], target=STIFF[0][2]).to_toml())
    out = subprocess.run(
        [sys.executable, "-m", "virtualarm_pin.cli", "info", str(path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "certificate: not expected (dt = 0.001 s is too long at the start posture" in out


def test_a_rise_after_an_approach_arrived_takes_the_certificate_from_then_away():
    """certified_from_s holds only while no recorded sample after the arrival rose beyond the
    tolerance (times record_every): a rise of 1e-3 x H there is named, one of 1e-9 is not."""
    from virtualarm_pin.config import SimConfig
    from virtualarm_pin.sim.outcome import _rise_since_arrival

    t = np.linspace(0.0, 2.0, 201)
    H = 10.0 - t  # falling
    config = SimConfig(record_every=1)
    assert _rise_since_arrival(config, {"H": H, "t": t}, 1.0) is None
    named = {}
    for rise in (1e-3, 1e-9):
        bumped = H.copy()
        bumped[150:] = bumped[149] * (1 + rise)  # one sample up after the arrival at t = 1 s, then flat
        named[rise] = _rise_since_arrival(config, {"H": bumped, "t": t}, 1.0)
    assert named[1e-9] is None
    # relative to H at the arrival (9 J): 1e-3 x 8.5 J / 9 J
    assert named[1e-3] == "H rose 0.000946 x H in one sample after the approach arrived (t = 1 s)"
