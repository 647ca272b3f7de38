"""The README's examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from virtualarm_pin.io.scenario import Scenario

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, re.S)


def test_tour_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _ = blocks("python")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.final_errors()[-1] < 0.01  # the actual arm reaches its goal
    assert result.summary().H_max_rise < 1e-6
    assert (tmp_path / "run.npz").is_file()


def test_scenario_example_is_valid(tmp_path):
    text, limits, obstacles = blocks("toml")
    path = tmp_path / "panda.toml"
    path.write_text(text.replace("duration = 5.0", "duration = 0.01"))
    result = Scenario.load(path).run()
    assert result.q.shape == (11, 7)
    path.write_text(path.read_text() + limits)  # the [limits] table of "Joint and torque limits"
    limited = Scenario.load(path).run()
    assert limited.meta["limits"]["joints"] and limited.meta["limits"]["torque_rate"] == 1000.0
    path.write_text(path.read_text() + obstacles)  # and the tables of "Obstacles"
    avoiding = Scenario.load(path).run()
    assert avoiding.meta["avoidance"] == {"distance": 0.07, "gain": 5.0} and avoiding.clearance.shape == (11,)


def test_the_two_commands_come_first():
    commands = blocks("bash")
    assert "virtualarm simulate" in commands[0] and "pip install" in commands[0]
    assert "pytest" in commands[1] and "pip install" in commands[1]
    assert README.index(commands[0]) < README.index("## ")


def test_your_own_loop_runs():
    from virtualarm_pin.sim.simulation import simulate

    _, code = blocks("python")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    ctrl, system, q = namespace["ctrl"], namespace["system"], namespace["q"]
    result = simulate(system, duration=2.0, dt=1e-3)  # the same 2 s
    assert np.array_equal(q, result.q[-1])
    assert np.array_equal(ctrl.X, result.X[-2])  # X at the last step's state
    assert ctrl.lam == result.lam[-1]
