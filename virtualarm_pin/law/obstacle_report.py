"""What the obstacles report (law/obstacles.py's kind): replay, summary, sweep, meta and ``info``."""

from __future__ import annotations

import bisect
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from virtualarm_pin.checks import rotation_of
from virtualarm_pin.law.clearance import AvoidanceConfig, clearance_bound, tank_words
from virtualarm_pin.law.clearance_report import ClearanceReport, capped_info, capped_lines
from virtualarm_pin.law.obstacles import Avoidance, watched_bodies
from virtualarm_pin.law.paths import Path, parse_path
from virtualarm_pin.law.shapes import Obstacle, robot_bodies
from virtualarm_pin.law.terms import Scene


class ObstacleReport(ClearanceReport):
    """The obstacles' report (the ``obstacles`` kind)."""

    kind: ClassVar[str] = "obstacles"
    info_key: ClassVar[str] = "obstacles"
    field: ClassVar[str] = "clearance"
    guarantee: ClassVar[str] = "clearance_guarantee"
    column: ClassVar[str] = "clearance_min"
    between: ClassVar[str] = "to the obstacles"
    between_runs: ClassVar[str] = "to an obstacle"

    @classmethod
    def scene(cls, result: Any, robot: Any) -> Scene:
        """The obstacles in dark grey, and each body of the robot tinted red while within d0 of one.

        An obstacle on a path (the scenario's) or moved during the run (a live session's
        ``obstacle_moves`` in the meta) is posed at each sample's time.
        """
        obstacles = [
            Obstacle(
                o["name"],
                o["shape"],
                tuple(o["dimensions"]),
                pin.XYZQUATToSE3(np.r_[o["position"], o["orientation"]]),  # quaternion x y z w
            )
            for o in result.meta.get("obstacles", [])
        ]
        ever: set[str] = set()
        bodies = [b for b in robot_bodies(robot.collision_model) if b.joint > 0] if obstacles else []
        config = AvoidanceConfig(**result.meta.get("avoidance", {}))
        avoidance = Avoidance(obstacles, bodies, config)
        model, data = robot.model, robot.model.createData()
        poses = _poses_in_time(result.meta, [o.name for o in obstacles])

        def show(q: np.ndarray, t: float) -> list[tuple[str, np.ndarray, bool]]:
            pin.forwardKinematics(model, data, q)
            shown = []
            for index, pose_at in poses.items():
                placement = pose_at(t)
                avoidance.move(index, placement)
                shown.append((f"obstacles/{obstacles[index].name}", placement.homogeneous, True))
            for k, body in enumerate(bodies):
                close = bool(avoidance.body_clearance(data, k) < config.distance)
                if close:
                    ever.add(body.name)
                shown.append(
                    (f"near/{body.name}", (data.oMi[body.joint] * body.placement).homogeneous, close)
                )
            return shown

        grey = [(f"obstacles/{o.name}", o, 0x3A3A3A, 0.8) for o in obstacles]  # darker than any arm
        return Scene(
            fixed=[shape for index, shape in enumerate(grey) if index not in poses],
            moving=[shape for index, shape in enumerate(grey) if index in poses]
            + [(f"near/{b.name}", b, 0xFF2020, 0.55) for b in bodies],
            show=show,
            facts=lambda: {"obstacles": [o.name for o in obstacles], "near": sorted(ever)},
        )

    @classmethod
    def meta(cls, system: Any) -> dict[str, Any]:
        """The obstacles and the avoidance's settings (what the replay draws)."""
        return obstacles_meta(system)

    @classmethod
    def info(cls, system: Any, start_energy: float) -> dict[str, Any]:
        """The obstacles, each body's start clearance and who watches it, the clearance H(0) keeps."""
        avoidance = system.avoidance
        if avoidance is None:
            return {}
        model = system.model
        data = model.createData()
        pin.forwardKinematics(model, data, system.q0)
        watcher = {b: arm.name for arm in system.resolved for b in watched_bodies(arm.terms)}
        return {
            "list": obstacles_meta(system)["obstacles"],
            "distance": avoidance.config.distance,
            "gain": avoidance.config.gain,
            "clearance": avoidance.config.clearance,
            "bodies": [
                {
                    "name": body.name,
                    "joint": model.names[body.joint],
                    "watched_by": watcher.get(i),
                    "start_clearance": avoidance.body_clearance(data, i),
                }
                for i, body in enumerate(avoidance.bodies)
            ],
            "H0_J": start_energy,
            "tank_J": system.tank_spec().initial,  # H may rise to H(0) + T(0)
            "clearance_bound": clearance_bound(avoidance.config, start_energy + system.tank_spec().initial),
            **capped_info(avoidance),
        }

    @classmethod
    def info_lines(cls, section: dict[str, Any]) -> list[str]:
        """The obstacles, each body's start clearance and watcher, the clearance bound."""
        if not section:
            return []
        d0, gain, asked = section["distance"], section["gain"], section.get("clearance")
        chosen = f" (for a guaranteed clearance of {asked:g} m)" if asked is not None else ""
        count = len(section["list"])
        lines = [f"{count} obstacles, influence distance d0 = {d0:g} m, gain {gain:.4g} J{chosen}:"]
        for o in section["list"]:
            size = ", ".join(f"{d:g}" for d in o["dimensions"])
            position = ", ".join(f"{v:.3f}" for v in o["position"])
            lines.append(f"  {o['name']:<16s} {o['shape']} ({size}) m at ({position}) m")
        lines.append("start clearance of each body [m] (watched by):")
        for body in section["bodies"]:
            who = body["watched_by"] or "nobody: the fixed base"
            lines.append(
                f"  {body['name']:<24s} on {body['joint']:<16s} {body['start_clearance']:9.4f}  ({who})"
            )
        lines.append(
            f"  H(0) {section['H0_J']:.4g} J{tank_words(section)}: while H does not rise, "
            f"no body comes closer than "
            f"{section['clearance_bound']:.4g} m to an obstacle"
        )
        return lines + capped_lines(section)


def _poses_in_time(meta: dict[str, Any], names: list[str]) -> dict[int, Callable[[float], pin.SE3]]:
    """Obstacle index -> its world pose at time t [s], for those that move in a run.

    From the scenario's paths (``position = { waypoints, times }``) and the moves a live
    session recorded (``obstacle_moves``: [t, name, position, quaternion x y z w], by time).
    """
    tables = {o.get("name"): o for o in meta.get("scenario", {}).get("obstacles", []) or []}
    moves: dict[str, list[tuple[float, pin.SE3]]] = {}
    for t, name, position, quaternion in meta.get("obstacle_moves", []):
        moves.setdefault(name, []).append((float(t), pin.XYZQUATToSE3(np.r_[position, quaternion])))
    out: dict[int, Callable[[float], pin.SE3]] = {}
    for index, name in enumerate(names):
        table = tables.get(name, {})
        if name in moves:
            times = [t for t, _ in moves[name]]
            placements = [p for _, p in moves[name]]
            out[index] = _held(times, placements)
        elif isinstance(table.get("position"), dict):
            path = parse_path(table["position"], f"obstacles.{name}.position")
            rotation = rotation_of(table.get("orientation", [0, 0, 0, 1]), f"obstacles.{name}.orientation")
            out[index] = _on_path(path, rotation)
    return out


def _held(times: list[float], placements: list[pin.SE3]) -> Callable[[float], pin.SE3]:
    """The placement of the last move at or before t (the first before any)."""
    return lambda t: placements[max(bisect.bisect_right(times, t) - 1, 0)]


def _on_path(path: Path, rotation: np.ndarray) -> Callable[[float], pin.SE3]:
    """The placement of a path's centre at t, at a fixed rotation."""
    return lambda t: pin.SE3(rotation, path.position(t)[0])


def obstacles_meta(system: Any) -> dict[str, Any]:
    """A result's meta entries of a system's obstacles (what the replay draws); {} without any."""
    avoidance = system.avoidance
    if avoidance is None:
        return {}
    return {
        "obstacles": [
            {
                "name": o.name,
                "shape": o.shape,
                "dimensions": list(o.dimensions),
                "position": o.position.tolist(),
                "orientation": pin.Quaternion(o.rotation).coeffs().tolist(),
            }
            for o in avoidance.obstacles
        ],
        "avoidance": {
            "distance": avoidance.config.distance,
            "gain": avoidance.config.gain,
            **({"clearance": avoidance.config.wanted} if avoidance.config.wanted is not None else {}),
            **({"self_collision": True} if avoidance.config.self_collision else {}),
        },
    }
