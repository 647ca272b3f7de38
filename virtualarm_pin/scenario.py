"""Scenario files (TOML, docs/scenarios.md): parse, check every key and type, build the system.

``Scenario.load(path)`` accepts a file path or ``paper:<name>`` for the bundled scenarios of
the paper's experiments. Every problem is a :class:`ScenarioError` whose message names the file
and the key, e.g. ``fig.toml: arms[0].stiffness: must be positive and finite [N/m]``.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from virtualarm_pin.checks import Check, is_damping, is_number, is_number_or_numbers, is_numbers, is_target
from virtualarm_pin.config import SimConfig
from virtualarm_pin.exceptions import ParameterError, ScenarioError, VirtualArmError
from virtualarm_pin.io.result import Result
from virtualarm_pin.law.multiplier import Multiplier
from virtualarm_pin.law.subsystem import TASKS, TERM_KINDS
from virtualarm_pin.model.arms import VirtualArm
from virtualarm_pin.model.robot import Robot, load_robot
from virtualarm_pin.sim.gain import check_springs, fit_gain, fitted_bandwidths
from virtualarm_pin.sim.simulation import Progress, TorqueSource, simulate
from virtualarm_pin.system import VirtualArmSystem

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PAPER_PREFIX = "paper:"


def _string(value: Any) -> bool:
    return isinstance(value, str)


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _boolean(value: Any) -> bool:
    return isinstance(value, bool)


def _strings(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _tables(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, dict) for v in value)


def _tank(value: Any) -> bool:
    return isinstance(value, (bool, dict))


def _lock(value: Any) -> bool:
    return isinstance(value, dict) and all(is_number(v) for v in value.values())


#: Every key a scenario may have, with its type check and the type's name for messages.
SCHEMA: dict[str, dict[str, Check]] = {
    "robot": {
        "urdf": (_string, "a string"),
        "mjcf": (_string, "a string (the path of an MJCF file)"),
        "compose": (_tables, "a list of tables ([[robot.compose]]: urdf, prefix, position, orientation)"),
        "tip": (_string, "a string"),
        "tips": (_strings, "a list of frame names"),
        "fixed_base": (_boolean, "true or false"),
        "package_dirs": (_strings, "a list of folders"),
        "srdf": (_string, 'a string (an SRDF file, "erd" or "none")'),
        "lock": (_lock, "a table of joint name = position"),
        "gravity": (is_numbers, "a list of 3 numbers"),
        "gravity_compensation": (_string, 'a string ("controller" or "plant")'),
    },
    "initial": {"q": (is_numbers, "a list of numbers")},
    "arms": {
        "name": (_string, "a string"),
        "at": (_string, "a string"),
        "target": (is_target, "a list of numbers, a string or a path table"),
        "axes": (_string, "a string"),
        "stiffness": (is_number_or_numbers, "a number or a list of numbers"),
        "bandwidth": (is_number, "a number [rad/s]"),
        "damping": (is_damping, "a number, a list of numbers or a table { ratio = … }"),
        "gravity_share": (is_number, "a number"),
        "feedforward": (_boolean, "true or false"),
    }
    | {key: check for kind in TASKS.values() for key, check in kind.keys.items()},  # the tasks' own keys
    "potential": {
        "kind": (_string, "a string"),
        "epsilon": (is_number, "a number"),
        "maximize": (_boolean, "true or false"),
    },
    "multiplier": {
        "gmax": (is_number, "a number"),
        "s0": (is_number, "a number"),
        "alpha": (is_number, "a number"),
        "alpha_times_gprime": (_boolean, "true or false"),
    },
    "sim": {
        "duration": (is_number, "a number"),
        "dt": (is_number, "a number"),
        "integrator": (_string, "a string"),
        "record_every": (_integer, "a whole number"),
        "backend": (_string, "a string"),
        "plant": (_string, 'a string ("pinocchio" or "mujoco")'),
        "contacts": (_boolean, "true or false"),
    },
    "passivity": {"tank": (_tank, "true, false or a table { initial = J, max = J }")},
}
SCHEMA |= {section: keys for kind in TERM_KINDS for section, keys in kind.sections.items()}  # the kinds' own
REQUIRED = {"arms": ("at", "target")} | {
    section: keys for kind in TERM_KINDS for section, keys in kind.arrays.items()
}
#: The sections that are arrays of tables ([[arms]] and the kinds' own).
ARRAYS = ("arms", *(section for kind in TERM_KINDS for section in kind.arrays))


def paper_names() -> list[str]:
    """Names of the bundled scenarios (``paper:<name>``)."""
    folder = importlib.resources.files("virtualarm_pin.scenarios")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _check_table(table: Any, section: str, where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ScenarioError(where, "must be a table")
    schema = SCHEMA[section]
    for key, value in table.items():
        if key not in schema:
            raise ScenarioError(
                f"{where}.{key}", f"unknown key; valid keys of [{section}]: {', '.join(schema)}"
            )
        check, name = schema[key]
        if not check(value):
            raise ScenarioError(f"{where}.{key}", f"must be {name}, got {value!r}")
    for key in REQUIRED.get(section, ()):
        if key not in table:
            raise ScenarioError(where, f"missing required key {key!r}")
    if section == "arms":  # the gains: a stiffness and a damping, or a bandwidth
        for key in ("stiffness", "damping") if "bandwidth" not in table else ():
            if key not in table:
                raise ScenarioError(where, f"missing required key {key!r} (or give a bandwidth [rad/s])")
        if "bandwidth" in table and "stiffness" in table:
            raise ScenarioError(f"{where}.bandwidth", "give a bandwidth or a stiffness, not both")
    return table


@dataclass(frozen=True)
class Scenario:
    """A checked scenario: the data of docs/scenarios.md with defaults filled in.

    Attributes:
        data: the scenario as plain TOML data (what ``to_toml_dict`` returns).
        source: where it came from (a path or ``paper:<name>``), used in messages.
        base_dir: folder that relative URDF paths are read from.

    """

    data: dict[str, Any]
    source: str = "<scenario>"
    base_dir: Path = field(default_factory=Path.cwd)

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read a scenario file, or a bundled one given as ``paper:<name>``."""
        text_path = str(path)
        if text_path.startswith(PAPER_PREFIX):
            name = text_path[len(PAPER_PREFIX) :]
            if name not in paper_names():
                raise ScenarioError(
                    text_path,
                    f"no such bundled scenario; valid: {', '.join(PAPER_PREFIX + n for n in paper_names())}",
                )
            resource = importlib.resources.files("virtualarm_pin.scenarios") / f"{name}.toml"
            return cls.from_text(resource.read_text(), source=text_path)
        file = Path(path)
        if not file.is_file():
            raise ScenarioError(str(path), "scenario file does not exist")
        try:
            text = file.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(str(path), f"cannot read the file: {exc}") from None
        return cls.from_text(text, source=str(path), base_dir=file.resolve().parent)

    @classmethod
    def from_text(cls, text: str, *, source: str = "<scenario>", base_dir: Path | None = None) -> Scenario:
        """Parse TOML text."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(source, f"not valid TOML: {exc}") from None
        return cls.from_dict(data, source=source, base_dir=base_dir)

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], *, source: str = "<scenario>", base_dir: Path | None = None
    ) -> Scenario:
        """Check plain data (as TOML gives it) against the schema."""
        data = dict(json.loads(json.dumps(data)))  # a deep copy of plain data
        for section in data:
            if section not in SCHEMA:
                raise ScenarioError(f"{source}: {section}", f"unknown section; valid: {', '.join(SCHEMA)}")
        if "robot" not in data:
            raise ScenarioError(source, "missing section [robot]")
        if (
            isinstance(data["robot"], dict)
            and sum(k in data["robot"] for k in ("urdf", "mjcf", "compose")) != 1
        ):
            raise ScenarioError(f"{source}: robot", "needs exactly one of urdf, mjcf and compose")
        arms = data.get("arms")
        if not isinstance(arms, list) or not arms:
            raise ScenarioError(source, "needs at least one [[arms]] table")
        for section in ARRAYS[1:]:
            if section in data and not isinstance(data[section], list):
                raise ScenarioError(f"{source}: {section}", f"must be an array of tables ([[{section}]])")
        for section in SCHEMA:
            if section in ARRAYS:
                for i, entry in enumerate(data.get(section, [])):
                    _check_table(entry, section, f"{source}: {section}[{i}]")
            elif section in data:
                _check_table(data[section], section, f"{source}: {section}")
        gravity = data["robot"].get("gravity")
        if gravity is not None and (len(gravity) != 3 or not np.all(np.isfinite(gravity))):
            raise ScenarioError(
                f"{source}: robot.gravity", f"must be 3 finite numbers [m/s^2], got {gravity}"
            )
        return cls(data=data, source=source, base_dir=base_dir or Path.cwd())

    def to_toml(self) -> str:
        """The scenario as TOML text (what ``from_text`` reads back to the same data)."""

        def value(item: Any) -> str:
            if isinstance(item, dict):
                return "{ " + ", ".join(f"{json.dumps(k)} = {value(v)}" for k, v in item.items()) + " }"
            if isinstance(item, list):
                return "[" + ", ".join(value(v) for v in item) + "]"
            if isinstance(item, bool):
                return "true" if item else "false"
            if isinstance(item, float) and not np.isfinite(item):
                return "nan" if np.isnan(item) else ("inf" if item > 0 else "-inf")
            return json.dumps(item)

        lines = []
        for section, table in self.data.items():
            for entry in table if section in ARRAYS else [table]:
                lines.append(f"[[{section}]]" if section in ARRAYS else f"[{section}]")
                lines += [f"{key} = {value(item)}" for key, item in entry.items()]
        return "\n".join(lines) + "\n"

    def _robot_source(self) -> str:
        return self._source_of(self.data["robot"]["urdf"])

    def _source_of(self, urdf: str) -> str:
        """A robot source as load_robot takes it: a name or text as it is, a path from this file's folder."""
        is_name = "/" not in urdf and not urdf.endswith(".urdf")
        if urdf.startswith("erd:") or urdf.lstrip().startswith("<") or is_name:
            return urdf
        path = Path(urdf).expanduser()
        return str(path if path.is_absolute() else self.base_dir / path)

    def _composed(self) -> str:
        """The URDF text of the ``[[robot.compose]]`` parts (paths relative to this file)."""
        from virtualarm_pin.model.compose import Part, compose_urdf

        parts = []
        for i, table in enumerate(self.data["robot"]["compose"]):
            part = Part.from_table(table, f"robot.compose[{i}]")
            parts.append(dataclasses.replace(part, source=self._source_of(part.source)))
        return compose_urdf(parts)

    def _path(self, name: str) -> str:
        """A file named in the scenario, relative to its folder ("erd" and "none" as they are)."""
        path = Path(name).expanduser()
        return name if name in ("erd", "none") or path.is_absolute() else str(self.base_dir / path)

    def load_robot(self) -> Robot:
        """Load this scenario's robot; errors name this scenario."""
        robot_table = self.data["robot"]
        try:
            if "mjcf" in robot_table:
                from virtualarm_pin.model.mjcf import load_mjcf

                path = Path(robot_table["mjcf"]).expanduser()
                return load_mjcf(
                    path if path.is_absolute() else self.base_dir / path,
                    tip=robot_table.get("tip"),
                    tips=robot_table.get("tips"),
                    lock=robot_table.get("lock"),
                    gravity=robot_table.get("gravity"),
                )
            return load_robot(
                self._composed() if "compose" in robot_table else self._robot_source(),
                tip=robot_table.get("tip"),
                tips=robot_table.get("tips"),
                lock=robot_table.get("lock"),
                fixed_base=robot_table.get("fixed_base", False),
                gravity=robot_table.get("gravity"),
                srdf=self._path(robot_table["srdf"]) if "srdf" in robot_table else None,
                package_dirs=[self._path(d) for d in robot_table.get("package_dirs", [])],
            )
        except VirtualArmError as exc:
            raise exc.within(f"{self.source}: robot") from None

    def build(self, *, robot: Robot | None = None) -> VirtualArmSystem:
        """Resolve the arms on the robot (loaded unless given); errors name the scenario and key."""
        robot = robot or self.load_robot()
        arms = [
            VirtualArm(
                name=arm.get("name", f"arm{i}"),
                at=arm["at"],
                target=arm["target"],
                axes=arm.get("axes", "xyz"),
                stiffness=arm.get("stiffness"),
                damping=arm.get("damping"),
                bandwidth=arm.get("bandwidth"),
                gravity_share=arm.get("gravity_share"),
                feedforward=arm.get("feedforward", True),
                **{key: arm[key] for kind in TASKS.values() for key in kind.keys if key in arm},
            )
            for i, arm in enumerate(self.data["arms"])
        ]
        system = self._system(robot, arms)
        fit_gain(system, self.sim.dt, self.sim.integrator)  # a chosen gain within what dt allows
        slower = fitted_bandwidths(system, self.sim.dt, self.sim.integrator)  # our gains within dt
        if slower:
            arms = [dataclasses.replace(a, bandwidth=slower.get(i, a.bandwidth)) for i, a in enumerate(arms)]
            system = self._system(robot, arms)
            fit_gain(system, self.sim.dt, self.sim.integrator)
        check_springs(system, self.sim.dt, self.sim.integrator)  # an arm stiffer than dt allows, named
        return system

    def _system(self, robot: Robot, arms: list[VirtualArm]) -> VirtualArmSystem:
        """The system of these arms on the robot with the scenario's other sections."""
        potential = self.data.get("potential", {})
        multiplier = Multiplier(**self.data.get("multiplier", {}))
        try:
            options: dict[str, Any] = {}
            for kind in TERM_KINDS:  # what the kinds' own sections give
                options |= kind.options(self.data, self.source)
            return VirtualArmSystem.build(
                robot,
                arms,
                q0=self.data.get("initial", {}).get("q"),
                potential=potential.get("kind", "none"),
                epsilon=potential.get("epsilon", 1.0),
                maximize=potential.get("maximize"),
                multiplier=multiplier,
                gravity_compensation=self.data["robot"].get("gravity_compensation", "controller"),
                tank=self.data.get("passivity", {}).get("tank"),
                where=[f"{self.source}: arms[{i}]" for i in range(len(arms))],
                **options,
            )
        except ParameterError as exc:
            if exc.where.startswith(self.source):
                raise
            raise ParameterError(f"{self.source}: {exc.where}", exc.message) from None

    @property
    def sim(self) -> SimConfig:
        """The [sim] table with its defaults (20 s at 1 ms, semi-implicit Euler), checked."""
        try:
            return SimConfig.from_table(self.data.get("sim", {}))
        except ParameterError as exc:
            raise ParameterError(f"{self.source}: {exc.where}", exc.message) from None

    def run(
        self,
        *,
        progress: Progress | None = None,
        system: VirtualArmSystem | None = None,
        torques: TorqueSource | None = None,
        meta: dict[str, object] | None = None,
    ) -> Result:
        """Build (unless ``system`` is given) and simulate this scenario (``meta``: more of the result's)."""
        system = system or self.build()
        config = self.sim
        try:
            return simulate(
                system,
                config=config,
                progress=progress,
                meta={"scenario": self.data, "scenario_source": self.source, **(meta or {})},
                torques=torques,
            )
        except ParameterError as exc:
            raise ParameterError(f"{self.source}: {exc.where}", exc.message) from None
