"""Two Pandas holding a 30 cm bar while the right hand lifts it 20 cm: docs/dual_panda.png.

Runs examples/dual_panda.toml (two erd:panda arms composed on one base, 0.6 m apart; the right
hand on a min-jerk path, the left hand's target relative to it). Draws, left, the hands' height
over time with the path; right, the change of the distance between the hands [mm]. Prints the
largest change.

    python scripts/dual_panda_figure.py [--out docs/dual_panda.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from virtualarm_pin.io.result import Result
from virtualarm_pin.scenario import Scenario

SCENARIO = Path(__file__).resolve().parent.parent / "examples" / "dual_panda.toml"


def distance_change(result: Result) -> np.ndarray:
    """|X_left - X_right| minus its start value [m], per sample."""
    distance = np.linalg.norm(result.X[:, 0] - result.X[:, 1], axis=1)
    return distance - distance[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/dual_panda.png", help="the figure [png]")
    args = parser.parse_args()
    result = Scenario.load(SCENARIO).run()
    change = distance_change(result)
    largest = np.abs(change).max() * 1000
    print(f"examples/dual_panda.toml: the distance between the hands changed by at most {largest:.3f} mm")

    fig, (height, gap) = plt.subplots(1, 2, figsize=(11, 4.0))
    height.plot(result.t, result.X_target[:, 0, 2], "k--", lw=1, label="right hand's path")
    for k, name in enumerate(result.arm_names):
        height.plot(result.t, result.X[:, k, 2], lw=1.5, label=f"{name} hand")
    height.set(xlabel="t [s]", ylabel="height z [m]", title="the bar lifted 20 cm")
    height.legend(loc="lower right")
    gap.plot(result.t, change * 1000, lw=1.5)
    gap.axhline(2.0, color="grey", ls=":", lw=1)
    gap.axhline(-2.0, color="grey", ls=":", lw=1, label="the issue's 2 mm")
    gap.set(xlabel="t [s]", ylabel="change of the hands' distance [mm]", title="the bar held (30 cm)")
    gap.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
