"""Search the lambda parameters of the paper's Fig. 3(b) and 3(c), lost with the figure.

For each potential (joint displacement Q2, manipulability Q3 maximised) and each combination of
g_max, s0, alpha (and how alpha is read), one 60 s run of the Fig. 3 setup. Printed per run, as a
JSON line: the fold margin (the least distance of joint 3's relative angle to +-pi over the run;
below 0.3 rad counts as a fold), the tip error at 20, 40 and 60 s, and the first time from which
the tip stays within 1 cm.

    python scripts/fig3_lambda_sweep.py [--potential joint_displacement] [--workers 2]
"""

from __future__ import annotations

import argparse
import itertools
import json
from multiprocessing import Pool

import numpy as np

from virtualarm_pin.scenario import Scenario


def run(params: dict) -> dict:
    data = Scenario.load("paper:fig3a").data
    data["potential"] = {"kind": params["potential"]}
    data["multiplier"] = {k: params[k] for k in ("gmax", "s0", "alpha", "alpha_times_gprime")}
    data["sim"] = {"duration": 60.0, "dt": 0.001, "record_every": 20}
    result = Scenario.from_dict(data, source="sweep").run()
    wrapped = (result.q[:, 2] + np.pi) % (2 * np.pi) - np.pi
    error = np.linalg.norm(result.X[:, 0, :2] - result.X_target[:, 0, :2], axis=1)
    outside = np.nonzero(error >= 0.01)[0]
    settle = (
        float(result.t[outside[-1] + 1])
        if outside.size and outside[-1] + 1 < len(error)
        else (0.0 if not outside.size else float("inf"))
    )
    at = {f"error_{int(t)}s": float(error[np.searchsorted(result.t, t - 1e-9)]) for t in (20, 40, 60)}
    return {
        **params,
        "fold_margin": float(np.min(np.pi - np.abs(wrapped))),
        **at,
        "settle_1cm_s": settle,
        "lam_end": float(result.lam[-1]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--potential", choices=["joint_displacement", "manipulability"], action="append")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    grid = [
        {"potential": p, "gmax": g, "s0": s, "alpha": a, "alpha_times_gprime": atg}
        for p, g, s, (a, atg) in itertools.product(
            args.potential or ["joint_displacement", "manipulability"],
            [50.0, 100.0, 200.0, 500.0],
            [0.1, 2.0],
            [(0.01, False), (0.1, False), (1.0, False), (10.0, False), (0.1, True), (1.0, True)],
        )
    ]
    with Pool(args.workers) as pool:
        for row in pool.imap(run, grid):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
