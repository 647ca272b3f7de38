"""scripts/compare.py stays runnable, and its reference controllers do what their forms promise."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "compare.py"


def test_the_comparison_runs_and_its_osc_reaches_and_tracks():
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--task", "position", "--task", "circle", "--targets", "2"],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    rows = {
        (r["task"], r["controller"]): r
        for r in map(json.loads, (line for line in done.stdout.splitlines() if line.startswith("{")))
    }
    assert {c for _, c in rows} >= {"virtual-arms", "osc", "jt-pd"}
    assert rows["position", "osc"]["success"] == "2/2"  # OSC as written reaches in 5 s
    assert rows["position", "virtual-arms"]["peak_tau_median_Nm"] > 0
    assert rows["circle", "osc"]["rms_mm"] < 2.0  # with its feedforward, OSC tracks the circle
    assert rows["circle", "virtual-arms"]["rms_mm"] < 10.0
