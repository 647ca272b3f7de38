"""Figures of a run, drawn the way the paper shows them (matplotlib, no display needed).

- :func:`stick_diagram`: the posture of a planar arm every so often, light to dark, with the
  base, the goal, the path of the end-effector and the virtual end-effectors and their targets;
  equal axis scales, metres (Fig. 3 and Fig. 5 of the paper).
- :func:`energy_histories`: H, V, E and lambda over time, the stability certificate drawn.
- :func:`plot_result`: both for any result file (the stick diagram only where the arm is planar).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin
from matplotlib.axes import Axes
from matplotlib.figure import Figure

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
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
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


def plot_result(result: Result, robot: Robot, path: str | Path, title: str = "") -> Path:
    """The drawings of any run in one PNG: stick diagram (planar arms) beside the histories."""
    points = sampled_points(result, robot)
    planar = is_planar(points)
    fig = plt.figure(figsize=(12.8, 4.8) if planar else FIGSIZE, layout="constrained")
    if planar:
        left, right = fig.subfigures(1, 2)  # type: ignore[misc]
        stick_diagram(left.subplots(), result, points, title=title)
        energy_histories(right.subplots(2, 1, sharex=True), result)
    else:
        energy_histories(fig.subplots(2, 1, sharex=True), result, title=title)
    return save(fig, path)
