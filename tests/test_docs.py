"""The README and every page of docs/ run as written.

Every python block of every page is executed and every toml block is loaded and run; blocks are
found by name (a first line ``# example: NAME``, or ``# fragment of: NAME`` for a table that
completes the scenario NAME), never by their position on a page.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from virtualarm_pin.io.record import FIELDS
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.sim.simulation import simulate
from virtualarm_pin.tools.sweep import Sweep

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TEXT = {page.name: page.read_text() for page in PAGES}


def blocks(language: str) -> list[tuple[str, str]]:
    """(page, code) of every ``language`` block of every page."""
    return [
        (page, code)
        for page, text in TEXT.items()
        for code in re.findall(rf"```{language}\n(.*?)```", text, re.S)
    ]


def name_of(code: str) -> str | None:
    first = code.split("\n", 1)[0]
    match = re.fullmatch(r"# (?:example|fragment of): ([\w-]+)", first)
    return match.group(1) if match else None


def named(name: str, language: str = "python") -> str:
    found = [code for _, code in blocks(language) if code.startswith(f"# example: {name}\n")]
    assert len(found) == 1, f"{len(found)} {language} blocks are named {name!r}"
    return found[0]


def run_python(code: str, page: str) -> dict:
    namespace: dict = {}
    exec(compile(code, page, "exec"), namespace)
    return namespace


PYTHON = blocks("python")
TOML = blocks("toml")


def ids(found: list[tuple[str, str]]) -> list[str]:
    return [f"{page}:{name_of(code) or i}" for i, (page, code) in enumerate(found)]


@pytest.mark.parametrize(
    ("page", "code"), PYTHON, ids=[f"{p}:{name_of(c) or i}" for i, (p, c) in enumerate(PYTHON)]
)
def test_every_python_block_runs(page, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_python(code, page)


@pytest.mark.parametrize(
    ("page", "code"), TOML, ids=[f"{p}:{name_of(c) or i}" for i, (p, c) in enumerate(TOML)]
)
def test_every_toml_block_is_a_scenario_that_runs(page, code, tmp_path):
    first = code.split("\n", 1)[0]
    if first.startswith("# fragment of: "):
        code = named(name_of(code), "toml") + code  # the scenario it completes
    path = tmp_path / "scenario.toml"
    path.write_text(code)
    if re.search(r"^base = ", code, re.M):  # a sweep file: its first variant runs
        sweep = Sweep.load(path)
        _, overrides = sweep.variants()[0]
        code = Scenario.from_dict(sweep.scenario_data(overrides)).to_toml()
        path.write_text(code)
    assert "[robot]" in code, f"a toml block of {page} is neither a scenario nor a named fragment"
    scenario = Scenario.load(path)
    result = simulate(scenario.build(), config=scenario.sim, duration=0.01)
    assert np.all(np.isfinite(result.H))


def test_the_tour_reaches_its_goal(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = run_python(named("tour"), "README.md")["result"]
    assert result.final_errors()[-1] < 0.01  # the actual arm reaches its goal
    assert result.summary().H_max_rise < 1e-6
    assert (tmp_path / "run.npz").is_file()


def test_your_own_loop_is_simulate():
    namespace = run_python(named("step"), "README.md")
    ctrl, system, q = namespace["ctrl"], namespace["system"], namespace["q"]
    result = simulate(system, duration=2.0, dt=1e-3)  # the same 2 s
    assert np.array_equal(q, result.q[-1])
    assert np.array_equal(ctrl.X, result.X[-2])  # X at the last step's state
    assert ctrl.lam == result.lam[-1]


def test_the_fragments_complete_the_panda(tmp_path):
    panda = named("panda", "toml").replace("duration = 5.0", "duration = 0.01")
    fragments = {p: c for p, c in TOML if c.startswith("# fragment of: panda\n")}
    path = tmp_path / "panda.toml"
    path.write_text(panda + fragments["limits.md"])
    limited = Scenario.load(path).run()
    assert limited.meta["limits"]["joints"] and limited.meta["limits"]["torque_rate"] == 1000.0
    path.write_text(path.read_text() + fragments["obstacles.md"])
    avoiding = Scenario.load(path).run()
    assert avoiding.meta["avoidance"] == {"distance": 0.07, "gain": 5.0} and avoiding.clearance.shape == (11,)


def test_the_reference_scenario_sets_every_key_of_the_schema():
    from virtualarm_pin.scenario import SCHEMA

    text = named("reference", "toml")
    for section, keys in SCHEMA.items():
        for key in keys:
            shown = re.search(rf"^#? ?{key} =", text, re.M)
            assert shown, f"docs/scenarios.md does not show [{section}] {key}"


def test_the_results_page_lists_every_recorded_array():
    table = {row.split("|")[1].strip() for row in TEXT["results.md"].splitlines() if row.startswith("| ")}
    missing = [f.name for f in FIELDS if f.name not in table]
    assert not missing, f"docs/results.md does not list {missing}"


def test_the_two_commands_come_first():
    readme = TEXT["README.md"]
    commands = re.findall(r"```bash\n(.*?)```", readme, re.S)
    assert "virtualarm simulate" in commands[0] and "pip install" in commands[0]
    assert "pytest" in commands[1] and "pip install" in commands[1]
    assert readme.index(commands[1]) < readme.index("## ")


def test_ci_runs_the_readmes_test_command_as_written():
    commands = re.findall(r"```bash\n(.*?)```", TEXT["README.md"], re.S)
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[1].strip() in ci  # a line of .ci/run, not a part of one


def test_the_readme_is_a_front_page_that_links_every_page():
    readme = TEXT["README.md"]
    assert len(readme.splitlines()) <= 200
    for page in PAGES[1:]:
        assert f"](docs/{page.name})" in readme, f"the README does not link docs/{page.name}"
    for link in re.findall(r"\]\(((?:docs/)?[\w./-]+\.md)(?:#[\w-]+)?\)", "\n".join(TEXT.values())):
        target = ROOT / link if link.startswith(("docs/", "CHANGELOG")) else ROOT / "docs" / link
        assert target.resolve().is_file() or (ROOT / link).is_file(), f"a link to {link} leads nowhere"
