"""Targets out of reach named before the run and in its summary (issue 36, item 4).

The reach is checked against the chain's geometry re-computed here from Pinocchio's joint
placements; a target 2 m from the Panda is named at build, in ``info`` and on the arm's summary
line; one within reach is not.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pinocchio as pin
import pytest
from conftest import virtualarm

from virtualarm_pin.law.reach import chain_reach
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.simulation import simulate

PANDA_Q = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]


def panda(target, axes=None) -> Scenario:
    arm = {"name": "hand", "at": "panda_hand", "target": target, "bandwidth": 20.0}
    if axes:
        arm["axes"] = axes
    return Scenario.from_dict(
        {
            "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
            "initial": {"q": PANDA_Q},
            "arms": [arm],
            "sim": {"duration": 1.0, "dt": 1e-3},
        },
        source="<reach>",
    )


def test_the_reach_is_the_sum_of_the_links_from_the_first_joint():
    system = panda([0.4, 0.0, 0.5]).build()
    model = system.model
    frame = system.resolved[0].frame_id
    origin, reach = chain_reach(model, frame, system.q0)
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))  # another posture: the same links
    points = [data.oMi[j].translation for j in range(1, 8)] + [data.oMf[frame].translation]
    expected = sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(points))
    assert reach == pytest.approx(expected, rel=1e-9)
    assert origin == pytest.approx([0.0, 0.0, 0.333])
    for q in (system.q0, pin.neutral(model)):  # no posture puts the hand beyond it
        pin.framesForwardKinematics(model, data, q)
        assert np.linalg.norm(data.oMf[frame].translation - origin) <= reach


def test_a_target_out_of_reach_is_named_at_build_and_in_the_summary():
    with pytest.warns(UserWarning, match=r"arm 'hand': its target is out of reach by 1\.0\d m"):
        system = panda([2.0, 0.0, 0.5]).build()
    over, _ = system.beyond_reach["hand"]
    result = simulate(system, duration=1.0, dt=1e-3, record_every=50)
    assert result.meta["out_of_reach_m"] == {"hand": pytest.approx(over)}
    line = next(line for line in result.summary().lines() if "final error" in line)
    assert f"out of reach by {over:.3g} m" in line
    assert result.summary().final_error[0] >= over  # the springs cannot bring it closer


def test_a_target_within_reach_is_not_named_even_beyond_it_on_a_free_axis():
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        assert panda([0.4, 0.0, 0.5]).build().beyond_reach == {}
        assert panda([0.5, 0.0, 5.0], axes="xy").build().beyond_reach == {}  # z is left free


def test_info_names_it(tmp_path):
    path = tmp_path / "far.toml"
    path.write_text(
        '[robot]\nurdf = "erd:panda"\ntip = "panda_hand"\n[initial]\nq = [0, -0.3, 0, -2, 0, 1.8, 0.8]\n'
        '[[arms]]\nname = "hand"\nat = "panda_hand"\n'
        "target = [0.0, 2.0, 0.5]\nstiffness = 100\ndamping = 5\n"
    )
    out = virtualarm("info", str(path))
    assert out.returncode == 0 and "arm 'hand''s target is out of reach by" in out.stdout, out.stderr


def test_a_target_in_millimetres_diverges_with_a_message_that_blames_it_not_dt():
    from virtualarm_pin.exceptions import SimulationDiverged

    scenario = panda([400.0, 0.0, 500.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        system = scenario.build()
    with pytest.raises(SimulationDiverged) as caught:
        simulate(system, duration=1.0, dt=1e-3)
    message = str(caught.value)
    assert "dt = 0.001 s passes the step check" in message and "the step is not the cause" in message
    assert "beyond its reach (a target in mm" in message
    assert "use dt <=" not in message
