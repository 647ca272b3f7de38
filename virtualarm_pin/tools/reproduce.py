"""Re-run the paper's experiments from the bundled scenarios, draw their figures, check them.

``reproduce(out_dir)`` runs ``paper:fig3a`` ... ``paper:fig5c`` (in parallel processes), writes
one PNG per figure of the paper (Fig. 3(a)-(c), Fig. 4, Fig. 5(a)-(c)), one energy figure per
run (H, V, E and lambda over time), ``summary.json`` and the result files under ``runs/``.
Each check below is what the paper says of its figure, measured on the run:

- Fig. 3(a): joint 3's relative angle passes within 0.3 rad of +-pi (links 2 and 3 fold) and
  the tip reaches the goal within 1 mm.
- Fig. 3(b), 3(c): the goal within 1 cm, and joint 3 never within 0.3 rad of +-pi.
- Fig. 4: at the end, 1/2 |theta(0) - theta|^2 of 3(b) is below that of 3(a), and the
  manipulability of 3(c) above that of 3(a).
- Fig. 5(a): the actual and the virtual end-effector both within 1 cm of the common goal.
- Fig. 5(b): the tip within 1 cm; every virtual end-effector moved toward the goal side,
  measured as (X_end - X_start) . (goal - X_start) > 0 for each of them.
- Fig. 5(c): the tip within 1 cm; the virtual end-effectors end closer to the base, on average.
- Every run with a minimised potential: H never rises by more than 1e-6 H(0) in one step.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from virtualarm_pin.io.atomic import write_text
from virtualarm_pin.io.result import Result
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.viz import plots

RUNS = ("fig3a", "fig3b", "fig3c", "fig5a", "fig5b", "fig5c")
TITLES = {
    "fig3a": "Fig. 3(a): Q1, no subtask",
    "fig3b": "Fig. 3(b): Q2, joint displacement",
    "fig3c": "Fig. 3(c): Q3, manipulability (maximised)",
    "fig5a": "Fig. 5(a): a virtual arm at joint 3, same goal",
    "fig5b": "Fig. 5(b): nine virtual arms held at their start",
    "fig5c": "Fig. 5(c): nine virtual arms drawn to the base",
}
#: largest single-step rise of H, relative to H(0), still counted as integration error
H_TOLERANCE = 1e-6
FOLD = 0.3  # [rad]


@dataclass(frozen=True)
class Check:
    """One claim of the paper measured on a run.

    Attributes:
        figure: the figure it belongs to ("fig3a", "fig4", ...).
        name: what is checked.
        value: the measured number; limit: the bound it is held to.
        passed: whether it holds.

    """

    figure: str
    name: str
    value: float
    limit: float
    passed: bool

    def __post_init__(self) -> None:
        # plain Python numbers (numpy's do not go into JSON)
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "limit", float(self.limit))
        object.__setattr__(self, "passed", bool(self.passed))


def fold_margin(result: Result, joint: int = 2) -> float:
    """Least distance [rad] of a joint's relative angle to +-pi over the run."""
    wrapped = (result.q[:, joint] + np.pi) % (2 * np.pi) - np.pi
    return float(np.min(np.pi - np.abs(wrapped)))


def displacement(result: Result) -> np.ndarray:
    """1/2 |theta(0) - theta|^2 over time [rad^2]."""
    return 0.5 * np.sum((result.q - result.q[0]) ** 2, axis=1)


def _virtual(result: Result) -> list[int]:
    return [i for i in range(len(result.arm_names)) if i != result.actual]


def checks_of(name: str, result: Result) -> list[Check]:
    """The checks of one run (module docstring)."""
    tip_error = float(result.final_errors()[result.actual])
    out = []

    def add(label: str, value: float, limit: float, passed: bool) -> None:
        out.append(Check(name, label, value, limit, passed))

    if name == "fig3a":
        add("tip error [m] < 1 mm", tip_error, 1e-3, tip_error < 1e-3)
        margin = fold_margin(result)
        add("joint 3 folds: min |pi - |q3|| [rad] < 0.3", margin, FOLD, margin < FOLD)
    elif name in ("fig3b", "fig3c"):
        add("tip error [m] < 1 cm", tip_error, 1e-2, tip_error < 1e-2)
        margin = fold_margin(result)
        add("no fold: min |pi - |q3|| [rad] >= 0.3", margin, FOLD, margin >= FOLD)
    elif name == "fig5a":
        worst = float(result.final_errors().max())
        add("both end-effectors within 1 cm [m]", worst, 1e-2, worst < 1e-2)
    elif name == "fig5b":
        add("tip error [m] < 1 cm", tip_error, 1e-2, tip_error < 1e-2)
        virtual = _virtual(result)
        goal = result.X_target[-1, result.actual]
        start, end = result.X[0, virtual], result.X[-1, virtual]
        toward = np.sum((end - start) * (goal - start), axis=1)
        add(
            "every virtual end-effector moved toward the goal: min (dX . (G - X0)) [m^2] > 0",
            toward.min(),
            0.0,
            bool(np.all(toward > 0)),
        )
    elif name == "fig5c":
        add("tip error [m] < 1 cm", tip_error, 1e-2, tip_error < 1e-2)
        virtual = _virtual(result)
        base = result.X_target[0, virtual[0]]  # every virtual target is the base
        before = np.linalg.norm(result.X[0, virtual] - base, axis=1).mean()
        after = np.linalg.norm(result.X[-1, virtual] - base, axis=1).mean()
        add("body drawn to the base: mean distance end - start [m] < 0", after - before, 0.0, after < before)
    if not result.meta.get("maximize", False):
        rise = result.summary().H_max_rise
        add("H never rises: largest step rise / H(0) <= 1e-6", rise, H_TOLERANCE, rise <= H_TOLERANCE)
    return out


def fig4_checks(results: dict[str, Result]) -> list[Check]:
    """The checks of Fig. 4 (the three Fig. 3 runs compared)."""
    a, b, c = (results[k] for k in ("fig3a", "fig3b", "fig3c"))
    disp_a, disp_b = displacement(a)[-1], displacement(b)[-1]
    manip_a, manip_c = a.manipulability[-1], c.manipulability[-1]
    return [
        Check("fig4", "final 1/2|q0-q|^2: 3(b) - 3(a) [rad^2] < 0", disp_b - disp_a, 0.0, disp_b < disp_a),
        Check(
            "fig4", "final manipulability: 3(c) - 3(a) [m^2] > 0", manip_c - manip_a, 0.0, manip_c > manip_a
        ),
    ]


def _run(name: str, path: str) -> str:
    """Run one bundled scenario in a worker process and save its result."""
    Scenario.load(f"paper:{name}").run().save(path)
    return name


def run_all(
    out_dir: Path, names: Sequence[str] = RUNS, *, workers: int = 2, report: Callable[[str], None] = print
) -> dict[str, Result]:
    """Run the scenarios (``workers`` processes), save them under ``out_dir/runs``."""
    runs = out_dir / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    paths = {name: runs / f"{name}.npz" for name in names}
    if workers <= 1:
        for name in names:
            _run(name, str(paths[name]))
            report(f"  {name} done")
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_run, name, str(paths[name])) for name in names]
            for done, future in enumerate(as_completed(futures), 1):
                report(f"  {future.result()} done ({done}/{len(names)})")
    return {name: Result.load(paths[name]) for name in names}


def reproduce(
    out_dir: str | Path, *, workers: int = 2, report: Callable[[str], None] = print
) -> dict[str, Any]:
    """Re-run every experiment, write the figures and ``summary.json``; return the summary."""
    out = Path(out_dir)
    report(f"running {len(RUNS)} experiments on {workers} worker(s)...")
    results = run_all(out, RUNS, workers=workers, report=report)
    runs: dict[str, Any] = {}
    all_checks: list[dict[str, Any]] = []
    for name, result in results.items():
        robot = result.robot()
        plots.save(plots.stick_figure(result, robot, TITLES[name]), out / f"{name}.png")
        plots.save(
            plots.energy_figure(result, f"{TITLES[name]}: stability certificate"), out / f"{name}_energy.png"
        )
        s = result.summary()
        checks = checks_of(name, result)
        runs[name] = {
            "final_q": result.q[-1].tolist(),
            "final_error": dict(zip(result.arm_names, s.final_error)),
            "H_start": s.H_start,
            "H_end": s.H_end,
            "H_max_rise": s.H_max_rise,
            "certified": s.certified,
            "wall_s": s.wall_s,
            "checks": [asdict(c) for c in checks],
        }
        all_checks += [asdict(c) for c in checks]
    plots.save(plots.fig4({k: results[k] for k in ("fig3a", "fig3b", "fig3c")}), out / "fig4.png")
    all_checks += [asdict(c) for c in fig4_checks(results)]
    summary = {"runs": runs, "checks": all_checks}
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


def table(summary: dict) -> list[str]:
    """The summary as lines of a table."""
    lines = [f"{'run':<6} {'tip error [mm]':>14} {'H(0) [J]':>10} {'H(end) [J]':>11} {'max rise/H0':>11}"]
    for name, run in summary["runs"].items():
        tip = list(run["final_error"].values())[-1] if name != "fig5a" else max(run["final_error"].values())
        lines.append(
            f"{name:<6} {tip * 1000:14.3f} {run['H_start']:10.4g} {run['H_end']:11.4g} "
            f"{run['H_max_rise']:11.2g}"
        )
    lines.append("")
    for check in summary["checks"]:
        mark = "ok  " if check["passed"] else "FAIL"
        lines.append(f"{mark} {check['figure']:<6} {check['name']}: {check['value']:.4g}")
    return lines
