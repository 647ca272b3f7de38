"""Shared fixtures and helpers: robots are loaded once per session (loading meshes takes time)."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from virtualarm_pin.model.arms import VirtualArm, arms_mid_link, arms_per_joint
from virtualarm_pin.model.robot import Robot, load_robot

#: (source, tip) of the robots the physics tests run on.
ROBOTS = {
    "planar3": ("planar3", None),
    "planar5": ("planar5", None),
    "kinova": ("erd:kinova", "j2s6s200_end_effector"),  # continuous joints
    "panda": ("erd:panda", "panda_hand"),  # fingers locked
    "ur5": ("erd:ur5", None),
}

#: The Panda of the scenario tests, hand at its tip, from the examples' start posture (TOML).
PANDA_SCENARIO = """
[robot]
urdf = "erd:panda"
tip = "panda_hand"

[initial]
q = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
"""


@functools.cache
def robot(name: str) -> Robot:
    source, tip = ROBOTS[name]
    return load_robot(source, tip=tip)


def random_q(rob: Robot, rng: np.random.Generator) -> np.ndarray:
    """A random configuration inside the limits (angles of at most pi where unlimited)."""
    lower, upper = rob.limits()
    lower, upper = np.maximum(lower, -np.pi), np.minimum(upper, np.pi)
    return rob.to_q(rng.uniform(lower, upper))


def fd_point_jacobian(model: pin.Model, frame_id: int, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of a frame's world position, on the joint manifold."""
    data = model.createData()
    columns = []
    for k in range(model.nv):
        step = np.zeros(model.nv)
        step[k] = h
        positions = []
        for sign in (1, -1):
            pin.framesForwardKinematics(model, data, pin.integrate(model, q, sign * step))
            positions.append(data.oMf[frame_id].translation.copy())
        columns.append((positions[0] - positions[1]) / (2 * h))
    return np.array(columns).T


def layout(name: str, rng: np.random.Generator) -> list[VirtualArm]:
    """Arms on every joint and mid-link plus the tip, random gains and targets."""
    rob = robot(name)
    axes = "xy" if name.startswith("planar") else "xyz"
    arms = [
        *arms_per_joint(rob, stiffness=1.0, damping=1.0, axes=axes),
        *arms_mid_link(rob, stiffness=1.0, damping=1.0, axes=axes),
        VirtualArm(name="end", at=rob.tip, target="initial", axes=axes, stiffness=1, damping=1),
    ]
    return [
        VirtualArm(
            name=arm.name,
            at=arm.at,
            axes=axes,
            target=list(rng.uniform(-1, 1, 3)),
            stiffness=list(rng.uniform(1, 300, len(axes))),
            damping=list(rng.uniform(0.1, 20, rob.dof)),
        )
        for arm in arms
    ]


def system_for(name: str, potential: str, rng: np.random.Generator, *, multiplier=None, **options):
    """The layout of ``name`` with random gains and targets, from a random start posture."""
    from virtualarm_pin.system import VirtualArmSystem

    rob = robot(name)
    return VirtualArmSystem.build(
        rob,
        layout(name, rng),
        potential=potential,
        q0=rob.to_angles(random_q(rob, rng)),
        multiplier=multiplier,
        **options,
    )


def virtualarm(*args: str) -> subprocess.CompletedProcess:
    """``virtualarm ARGS`` in a child process: its exit status, stdout and stderr (text)."""
    command = [sys.executable, "-m", "virtualarm_pin.cli", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


def close(a, b, tol: float = 1e-12) -> bool:
    """Equal to ``tol`` relative to the largest value of ``b`` (absolute below 1); NaN where NaN."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return False
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    return bool(np.max(np.abs(a - b), initial=0.0) <= tol * max(1.0, np.abs(b).max(initial=0.0)))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def runs_agree(system, tol: float = 1e-9, **sim):
    """The Python and the compiled run of ``system`` (``sim``: simulate's keywords), checked equal
    array by array to ``tol``; returns (python, compiled)."""
    from virtualarm_pin.sim.simulation import simulate

    python, compiled = (simulate(system, backend=b, **sim) for b in ("python", "native"))
    for key, want in python.arrays.items():
        assert close(compiled.arrays[key], want, tol), key
    return python, compiled


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def browser():
    """Headless Debian Chromium driven by Playwright (one per test module)."""
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("CI must install Debian's chromium (apt-get install chromium)")
        pytest.skip("no chromium on this machine: apt-get install chromium to run the browser tests")
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield browser
        browser.close()


# -- markers: `pytest -m "not slow and not browser and not nodes"` is the fast part ---------------

#: Modules every test of which is slow (whole runs of the CLI, servers, Dask, the comparison).
SLOW_MODULES = {"test_compare", "test_interrupts", "test_live", "test_replay", "test_reproduce", "test_sweep"}
#: Other tests of over about 3 s on 2 cores.
SLOW_TESTS = {
    "test_info_and_simulate_name_the_pairs",
    "test_hands_pulled_onto_one_point_stay_apart_and_H_never_rises",
    "test_the_srdf_pairs_are_those_pinocchio_keeps",
    "test_baxters_hands_reach_with_self_collision_on_and_H_never_rises",
    "test_a_gain_chosen_by_default_is_fitted_to_the_step_and_says_what_it_guarantees",
    "test_the_repulsion_is_minus_the_gradient_of_its_energy",
    "test_the_hand_goes_around_the_ball_and_H_never_rises",
    "test_an_obstacle_on_a_path_pushes_as_one_built_where_it_is_then",
    "test_the_clearance_asked_for_is_guaranteed_by_the_gain_chosen",
    "test_a_run_with_an_obstacle_on_a_path_is_the_same_on_both_loops_and_not_certified",
    "test_compiled_run_equals_the_python_run",
    "test_cli_backend_option_and_info",
    "test_the_workspace_sweep_with_limits_never_passes_a_limit",
    "test_compiled_and_python_runs_follow_the_same_paths",
    "test_fig3a_on_both_plants",
    "test_a_run_is_the_same_on_both_loops",
    "test_the_hand_comes_onto_the_plane_and_slides_on_it_toward_the_reach",
    "test_the_hand_comes_onto_the_line",
    "test_set_target_moves_the_plane_through_the_new_point",
    "test_a_broken_scenario_ends_in_one_line_or_a_valid_run",
    "test_the_live_page_drags_the_plane_and_the_hand_follows_it",
    "test_the_replay_draws_the_plane_through_the_arms_target",
}
#: Modules about subsystem nodes (processes, sockets, keys).
NODE_MODULES = {"test_nodes", "test_node_keys", "test_transport"}


def pytest_configure(config):
    for name, meaning in (
        ("slow", "over about 3 s on 2 cores, or a module of whole CLI runs and servers"),
        ("browser", "drives headless Chromium (Playwright)"),
        ("nodes", "starts subsystem nodes in processes of their own"),
    ):
        config.addinivalue_line("markers", f"{name}: {meaning}")


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        name = getattr(item, "originalname", item.name)
        if "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)
        if module in NODE_MODULES or "node" in name:
            item.add_marker(pytest.mark.nodes)
        if module in SLOW_MODULES or name in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
