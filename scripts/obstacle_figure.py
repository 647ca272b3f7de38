"""The hyper-redundant arm threading its tip between two discs: docs/obstacles_planar5.png.

Runs examples/planar5_gap.toml (planar5, ten virtual arms, two discs; about a second compiled)
and draws, left, the arm every 2 s over the discs, their influence distance d0 (dashed) and the
tip's path; right, the clearance of the arm's points to the discs over time, with d0. Prints the
smallest clearance, the tip's final error and the largest single-step rise of H.

    python scripts/obstacle_figure.py [--out docs/obstacles_planar5.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from virtualarm_pin.scenario import Scenario

SCENARIO = Path(__file__).resolve().parent.parent / "examples" / "planar5_gap.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/obstacles_planar5.png", help="the figure [png]")
    args = parser.parse_args()
    scenario = Scenario.load(SCENARIO)
    result = scenario.run()
    d0 = scenario.data["avoidance"]["distance"]
    # the chain's joints in order: the base, joint2..joint5, the tip (arms 5-8 and 9)
    joints = [result.arm_names.index(f"joint:joint{j}") for j in range(2, 6)] + [result.actual]

    fig, (arm, clear) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    for k in np.searchsorted(result.t, np.arange(0.0, result.t[-1] + 1e-9, 2.0)):
        shade = 0.25 + 0.75 * k / (len(result.t) - 1)
        chain = np.vstack([[0.0, 0.0], result.X[k, joints, :2]])
        arm.plot(chain[:, 0], chain[:, 1], "-o", ms=3, color=plt.cm.viridis(shade), lw=1.5)
    arm.plot(result.X[:, result.actual, 0], result.X[:, result.actual, 1], "k:", lw=1, label="tip path")
    for o in scenario.data["obstacles"]:
        centre = o["position"][:2]
        arm.add_patch(plt.Circle(centre, o["radius"], color="0.5"))
        arm.add_patch(plt.Circle(centre, o["radius"] + d0, fill=False, ls="--", color="0.5"))
    arm.plot(*result.X_target[-1, result.actual, :2], "r*", ms=12, label="goal")
    arm.set_aspect("equal")
    arm.set_xlabel("x [m]")
    arm.set_ylabel("y [m]")
    arm.set_title("planar5 every 2 s (light to dark), discs and d0 (dashed)")
    arm.legend(loc="upper left", fontsize=8)
    clear.plot(result.t, result.clearance * 100, label="smallest distance of the arm's points")
    clear.axhline(d0 * 100, color="0.5", ls="--", label="d0")
    clear.set_xlabel("t [s]")
    clear.set_ylabel("clearance [cm]")
    clear.set_ylim(0, None)
    clear.legend(fontsize=8)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    error = result.final_errors()[result.actual]
    print(
        f"wrote {out}: smallest clearance {result.clearance.min() * 100:.2f} cm "
        f"(t = {result.t[np.argmin(result.clearance)]:.2f} s), tip {error * 1000:.1f} mm from the goal at "
        f"{result.t[-1]:.0f} s, largest single-step rise of H {result.meta['H_step_max_rise']:.3g} x H(0)"
    )


if __name__ == "__main__":
    main()
