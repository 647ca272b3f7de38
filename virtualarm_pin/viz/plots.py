"""Figures of a run, drawn the way the paper shows them (matplotlib, no display needed).

- :func:`stick_diagram`: the posture of a planar arm every so often, light to dark, with the
  base, the goal, the path of the end-effector and the virtual end-effectors and their targets;
  equal axis scales, metres (Fig. 3 and Fig. 5 of the paper).
- :func:`energy_histories`: H, V, E and lambda over time, the stability certificate drawn.
- :func:`run_panels`: for any robot, each arm's error [mm], the torques against their effort
  limits, H and its parts (and the tank), lambda and the clearance, over time, axes without offsets.
- :func:`plot_result`: a result file's panels as a PNG or an HTML page (with the summary), beside
  the stick diagram of a planar arm.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from virtualarm_pin.io.atomic import replacing, write_text
from virtualarm_pin.io.result import Result
from virtualarm_pin.model.frames import frame_named
from virtualarm_pin.model.robot import Robot

#: size of every figure [inch] and its resolution [dpi]: 6.4 x 4.8 in at 100 dpi = 640 x 480 px
FIGSIZE, DPI = (6.4, 4.8), 100


def chain_points(robot: Robot, angles: np.ndarray) -> np.ndarray:
    """World positions (samples, m + 2, 3) of the base, every joint and the tip [m]."""
    model = robot.model
    data = model.createData()
    tip = frame_named(model, robot.tip)
    out = np.empty((len(angles), model.njoints + 1, 3))
    for k, theta in enumerate(angles):
        pin.framesForwardKinematics(model, data, robot.to_q(theta))
        out[k, 0] = data.oMi[0].translation
        for j in range(1, model.njoints):
            out[k, j] = data.oMi[j].translation
        out[k, -1] = data.oMf[tip].translation
    return out


def sampled_points(result: Result, robot: Robot, most: int = 2000) -> np.ndarray:
    """:func:`chain_points` of at most ``most`` samples of a run, the last one included."""
    picks = np.unique(
        np.append(np.linspace(0, len(result.q) - 1, min(most, len(result.q))).astype(int), len(result.q) - 1)
    )
    return chain_points(robot, result.q[picks])


def is_planar(points: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether every point of the chain stays in one horizontal plane (x-y motion)."""
    return bool(np.ptp(points[..., 2]) < tol)


def _virtual_points(ax: Axes, result: Result) -> None:
    """The virtual end-effectors at the start and the end of the run, and their targets [m]."""
    virtual = [i for i in range(len(result.arm_names)) if i != result.actual]
    if not virtual:
        return
    ax.plot(
        result.X[0, virtual, 0],
        result.X[0, virtual, 1],
        "o",
        mfc="none",
        color="tab:green",
        ms=6,
        label="virtual end-effectors (start)",
        zorder=3,
    )
    ax.plot(
        result.X[-1, virtual, 0],
        result.X[-1, virtual, 1],
        "o",
        color="tab:green",
        ms=5,
        label="virtual end-effectors (end)",
        zorder=4,
    )
    targets = result.X_target[-1, virtual]
    ax.plot(
        targets[:, 0],
        targets[:, 1],
        "x",
        color="tab:purple",
        ms=8,
        mew=2,
        label="virtual targets",
        zorder=4,
    )


def stick_diagram(
    ax: Axes, result: Result, points: np.ndarray, *, postures: int = 12, title: str = ""
) -> None:
    """Draw the arm every so often along its motion, start light to end dark, equal axes [m].

    Args:
        ax: where to draw.
        result: the run.
        points: :func:`chain_points` of the samples of the run.
        postures: how many postures to draw.
        title: the axes' title.

    """
    # postures evenly spaced along the motion (not in time: most of it happens early)
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=2).sum(axis=1))])
    marks = np.linspace(0.0, travel[-1], postures)
    picks = np.unique(np.minimum(np.searchsorted(travel, marks), len(points) - 1))
    shades = plt.get_cmap("Blues")(np.linspace(0.25, 1.0, len(picks)))
    for k, colour in zip(picks, shades):
        ax.plot(points[k, :, 0], points[k, :, 1], "-o", color=colour, lw=1.6, ms=2.5, zorder=2)
    actual = result.actual
    path = result.X[:, actual]
    ax.plot(path[:, 0], path[:, 1], ":", color="tab:orange", lw=1.2, label="end-effector path")
    ax.plot(*points[0, 0, :2], "ks", ms=8, label="base", zorder=3)
    goal = result.X_target[-1, actual]
    ax.plot(goal[0], goal[1], "*", color="tab:red", ms=14, label="goal", zorder=4)
    _virtual_points(ax, result)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="best")
    if title:
        ax.set_title(title, fontsize=10)


def energy_histories(axes: Sequence[Axes], result: Result, title: str = "") -> None:
    """H, V, E (top) and lambda (bottom) over time."""
    top, bottom = axes
    n = len(result.arm_names)
    top.plot(result.t, result.H, label="H = V + E + n λ Q  (11)", color="k", lw=1.6)
    top.plot(result.t, result.V, label="V, kinetic (12)", lw=1.0)
    top.plot(result.t, result.E, label="E, task springs (13)", lw=1.0)
    top.plot(result.t, n * result.lam * result.Q, label="n λ Q", lw=1.0, ls="--")
    top.set_ylabel("energy [J]")
    top.legend(fontsize=7)
    top.grid(True, lw=0.3)
    bottom.plot(result.t, result.lam, color="tab:purple")
    bottom.set_ylabel("λ")
    bottom.set_xlabel("t [s]")
    bottom.grid(True, lw=0.3)
    if title:
        top.set_title(title, fontsize=10)


def save(fig: Figure, path: str | Path) -> Path:
    """Write a figure as PNG and close it."""
    path = Path(path)
    with replacing(path) as part:
        fig.savefig(part, dpi=DPI, format="png")
    plt.close(fig)
    return path


def stick_figure(result: Result, robot: Robot, title: str = "") -> Figure:
    """A figure with the stick diagram of a planar run."""
    fig, ax = plt.subplots(figsize=FIGSIZE, layout="constrained")
    stick_diagram(ax, result, sampled_points(result, robot), title=title)
    return fig


def energy_figure(result: Result, title: str = "") -> Figure:
    """A figure with the energy function and lambda over time."""
    fig, axes = plt.subplots(2, 1, figsize=FIGSIZE, sharex=True, layout="constrained")
    energy_histories(axes, result, title=title)
    return fig


def fig4(results: dict[str, Result]) -> Figure:
    """The paper's Fig. 4: 1/2 |theta(0) - theta|^2 and the manipulability of the Fig. 3 runs."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=FIGSIZE, sharex=True, layout="constrained")
    for label, result in results.items():
        displacement = 0.5 * np.sum((result.q - result.q[0]) ** 2, axis=1)
        top.plot(result.t, displacement, label=label)
        bottom.plot(result.t, result.manipulability, label=label)
    top.set_ylabel("½ |θ(0) − θ|² [rad²]")
    bottom.set_ylabel("manipulability [m²]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    top.set_title("Fig. 4: joint displacement and manipulability", fontsize=10)
    return fig


def _errors(ax: Axes, result: Result) -> None:
    """Each arm's position error over its axes [mm], on a log scale."""
    for i, (name, axes) in enumerate(zip(result.arm_names, result.axes)):
        rows = ["xyz".index(a) for a in axes]
        error = np.linalg.norm(result.X[:, i, rows] - result.X_target[:, i, rows], axis=1)
        ax.semilogy(result.t, np.maximum(error * 1000, 1e-6), lw=1.0, label=name)
    ax.set_ylabel("error [mm]")
    ax.legend(fontsize=7, ncols=2)


def _torques(ax: Axes, result: Result, robot: Robot) -> None:
    """|tau_j| over the joint's effort limit [-] where the model sets one, else |tau_j| [N m]."""
    effort = np.asarray(robot.model.effortLimit, dtype=float)
    limited = bool(np.all(np.isfinite(effort) & (effort > 0)))
    scale = effort if limited else np.ones_like(effort)
    for j, name in enumerate(robot.joint_names):
        ax.plot(result.t, np.abs(result.tau[:, j]) / scale[j], lw=0.8, label=name)
    if limited:
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_ylabel("|τ| / effort limit" if limited else "|τ| [N m]")
    ax.legend(fontsize=6, ncols=3)


def _energies(ax: Axes, result: Result) -> None:
    """H and its parts [J]; the tank's level where one ran."""
    n = len(result.arm_names)
    ax.plot(result.t, result.H, color="k", lw=1.6, label="H (11)")
    ax.plot(result.t, result.V, lw=1.0, label="V (12)")
    ax.plot(result.t, result.E, lw=1.0, label="E (13)")
    ax.plot(result.t, n * result.lam * result.Q, lw=1.0, ls="--", label="n λ Q")
    if np.any(result.U):
        ax.plot(result.t, result.U, lw=1.0, label="U (guards)")
    if "tank" in result.arrays:
        ax.plot(result.t, result.arrays["tank"], lw=1.0, ls=":", label="tank T")
    ax.set_ylabel("energy [J]")
    ax.legend(fontsize=7, ncols=2)


def _multiplier(ax: Axes, result: Result) -> None:
    """Lambda, and the smallest clearance [m] where obstacles or self pairs were watched."""
    ax.plot(result.t, result.lam, color="tab:purple", label="λ")
    ax.set_ylabel("λ")
    if "clearance" in result.arrays and np.any(np.isfinite(result.arrays["clearance"])):
        other = ax.twinx()
        other.plot(result.t, result.arrays["clearance"], color="tab:red", lw=1.0)
        other.set_ylabel("clearance [m]", color="tab:red")
        other.ticklabel_format(useOffset=False)


def run_panels(fig: Figure | Any, result: Result, robot: Robot, title: str = "") -> None:
    """Errors per arm, torques against their limits, H and its parts, λ and the clearance over time."""
    axes = fig.subplots(2, 2, sharex=True)
    _errors(axes[0, 0], result)
    _torques(axes[0, 1], result, robot)
    _energies(axes[1, 0], result)
    _multiplier(axes[1, 1], result)
    for ax in axes.flat:
        ax.grid(True, lw=0.3)
        if ax.get_yscale() == "linear":
            ax.ticklabel_format(axis="y", useOffset=False)  # no "1e-5 + 2.3" over the axis
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    if title:
        fig.suptitle(title, fontsize=10)


def plot_result(result: Result, robot: Robot, path: str | Path, title: str = "") -> Path:
    """The drawings of any run: its panels (:func:`run_panels`), beside the stick diagram of a planar arm.

    A ``.html`` path gets a page with the PNG inline and the run's summary; anything else a PNG.
    """
    points = sampled_points(result, robot)
    planar = is_planar(points)
    fig = plt.figure(figsize=(16.0, 6.4) if planar else (11.0, 6.4), layout="constrained")
    if planar:
        left, right = fig.subfigures(1, 2, width_ratios=[1, 1.6])  # type: ignore[misc]
        stick_diagram(left.subplots(), result, points, title=title)
        run_panels(right, result, robot)
    else:
        run_panels(fig, result, robot, title=title)
    path = Path(path)
    if path.suffix.lower() != ".html":
        return save(fig, path)
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=DPI, format="png")
    plt.close(fig)
    image = base64.b64encode(buffer.getvalue()).decode()
    lines = html.escape("\n".join(result.summary().lines()))
    write_text(
        path,
        f"<!doctype html><meta charset='utf-8'><title>{html.escape(title or path.stem)}</title>"
        f"<h3>{html.escape(title or path.stem)}</h3><img src='data:image/png;base64,{image}' "
        f"style='max-width:100%'><pre>{lines}</pre>",
    )
    return path
