"""scripts/compare.py stays runnable, and its reference controllers do what their forms promise."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "compare.py"


def rows_of(*args: str) -> dict[tuple[str, str], dict]:
    """The script's JSON rows by (task, controller)."""
    done = subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=600, check=True
    )
    lines = (line for line in done.stdout.splitlines() if line.startswith("{"))
    return {(r["task"], r["controller"]): r for r in map(json.loads, lines)}


def test_the_comparison_runs_and_its_osc_reaches_and_tracks():
    rows = rows_of("--task", "position", "--task", "circle", "--targets", "2")
    assert {c for _, c in rows} >= {"virtual-arms", "osc", "jt-pd"}
    assert rows["position", "osc"]["success"] == "2/2"  # OSC as written reaches in 5 s
    assert rows["position", "virtual-arms"]["peak_tau_median_Nm"] > 0
    assert rows["circle", "osc"]["rms_mm"] < 2.0  # with its feedforward, OSC tracks the circle
    assert rows["circle", "virtual-arms"]["rms_mm"] < 10.0


def test_pink_and_mink_followed_by_the_joint_pd_reach_and_agree():
    """The differential IKs of pink (on Pinocchio) and mink (on the MuJoCo twin) solve the same
    problem: the same figures (the extra ``compare``, which CI installs)."""
    for package in ("pink", "mink"):
        pytest.importorskip(package, reason=f"{package} is not installed (pip install pin-pink mink daqp)")
    controllers = ("--controller", "pink", "--controller", "mink")
    rows = rows_of("--task", "position", "--targets", "2", *controllers)
    pink, mink = rows["position", "pink"], rows["position", "mink"]
    assert pink["success"] == "2/2" and pink["past_a_limit"] == 0
    assert pink["time_median_s"] == pytest.approx(mink["time_median_s"], abs=2e-3)
    assert pink["peak_tau_max_Nm"] == pytest.approx(mink["peak_tau_max_Nm"], rel=1e-2)


def test_the_comparison_runs_on_another_robot_with_one_bandwidth(tmp_path):
    """``--robot erd:ur5``: its hand and start from the script's table, every gain from 20 rad/s;
    our bandwidth arm and OSC both reach; the same robot as a URDF file gives the same rows."""
    from virtualarm_pin import load_robot

    reach = ("--task", "position", "--targets", "2", "--controller", "virtual-arms-bandwidth")
    rows = rows_of("--robot", "erd:ur5", *reach, "--controller", "osc")
    assert rows["position", "virtual-arms-bandwidth"]["success"] == "2/2"
    assert rows["position", "osc"]["success"] == "2/2"
    assert {r["robot"] for r in rows.values()} == {"erd:ur5"}
    path = tmp_path / "ur5.urdf"
    path.write_text(load_robot("erd:ur5").urdf_text)
    start = ("--q0", "0", "-1.2", "1.6", "-1.8", "-1.6", "0", "--tip", "tool0")
    again = rows_of("--robot", str(path), *start, *reach)["position", "virtual-arms-bandwidth"]
    assert again["time_median_s"] == rows["position", "virtual-arms-bandwidth"]["time_median_s"]
