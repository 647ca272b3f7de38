"""The controller for any plant: the step API (docs/python.md).

A plant (our own loops, MuJoCo, a real arm's 1 kHz torque loop) calls

    ctrl = system.controller()
    tau = ctrl.step(q, v, dt)

with q and v one value per chain joint, in chain order (an angle [rad] for continuous joints
too, or a displacement [m]; [rad/s] or [m/s]). ``step`` returns tau [N m] of eq. (8) at
(q, v, lambda(s)) and then advances the multiplier's s by dt [s] with eq. (19), explicit Euler
from the same state. A plant that does ``v += dt a(q, v, tau); q = q (+) dt v`` after each call
is the bundled semi-implicit Euler loop: the same trajectory as ``simulate``. In the "plant"
gravity mode tau leaves g(theta) out (the robot compensates its own gravity).

The compiled law runs where the extension is built; otherwise (or with ``backend="python"``)
the sum of the Python subsystems does; the two give the same tau. Bad input raises a
:class:`~virtualarm_pin.exceptions.ParameterError` (or ``NameNotFound``) and leaves the state
as it was.

An energy tank (:mod:`~virtualarm_pin.law.tank`, on by default: sized for targets moved by hand)
pays at every step for what H rises by; a ``set_target`` or ``set_stiffness`` whose jump costs
more than it holds goes part of the way, and the rest at the next steps as the tank fills
(``pending`` names what waits); moving targets slow as it runs low.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pinocchio as pin

import virtualarm_pin.native as native
from virtualarm_pin.checks import floats, rotation_of
from virtualarm_pin.config import BACKENDS
from virtualarm_pin.exceptions import NameNotFound, ParameterError
from virtualarm_pin.io.record import Recorder
from virtualarm_pin.law.clamps import counts_meta
from virtualarm_pin.law.tank import Tank, TankSpec, affordable
from virtualarm_pin.law.terms import Kinematics

#: A :class:`~virtualarm_pin.system.VirtualArmSystem`, read by its attributes: system.py is the layer
#: above, which makes controllers (docs/architecture.md), so this module does not import it.
VirtualArmSystem = Any


class Controller:
    """Every subsystem of a system together, with the multiplier's state s.

    Args:
        system: the system it controls.
        backend: "auto", "native" or "python".
        tank: its energy tank (:mod:`~virtualarm_pin.law.tank`); None: the system's
            ``[passivity]`` one, else the default rule for targets moved by hand.

    Attributes:
        system: the system it controls.
        backend: "native" (the compiled law) or "python"; ``backend_reason``: why Python.
        tank: the energy tank (its ``level``, ``lowest`` [J]), None where it holds nothing.

    """

    def __init__(
        self, system: VirtualArmSystem, *, backend: str = "auto", tank: TankSpec | None = None
    ) -> None:
        if backend not in BACKENDS:
            raise ParameterError("backend", f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
        self.system = system
        self._loop, self.backend_reason = (
            (None, "asked for") if backend == "python" else native.compile_loop(system)
        )
        if self._loop is None and backend == "native":
            raise ParameterError("backend", f"the compiled loop cannot run: {self.backend_reason}")
        self.backend = "python" if self._loop is None else "native"
        self._sum = system.subsystem_sum()
        self._data = system.model.createData()
        self._index = {a.name: i for i, a in enumerate(system.resolved)}
        self._m = system.robot.dof
        index = system.robot.joints_in_q
        self._plain = system.model.nq == self._m and np.array_equal(index, np.arange(self._m))  # q is angles
        self._bound: dict[str, np.ndarray] | None = None
        # the Python path's clamp and brake (the compiled loop has its own)
        self._actuators = system.actuators() if self._loop is None else None
        self._limiter = self._actuators.limiter if self._actuators is not None else None
        self._dt = 0.0  # the last step's [s]: the rate band of the stages evaluated after it
        avoidance = system.avoidance
        self._obstacles = {o.name: i for i, o in enumerate(avoidance.obstacles)} if avoidance else {}
        self._placements = [pin.SE3(o.placement) for o in avoidance.obstacles] if avoidance else []
        #: the obstacles moved since the last reset (set_obstacle): H is no certificate then
        self.moved: set[str] = set()
        spec = tank if tank is not None else system.tank_spec(by_hand=True)
        self.tank = Tank(spec) if spec.cap > 0 else None
        #: the jumps that wait for the tank: (arm, "position" | "rotation" | "stiffness") -> the goal
        self.pending: dict[tuple[int, str], np.ndarray] = {}
        self.reset()

    # -- state --------------------------------------------------------------------------------

    @property
    def s(self) -> float:
        """The multiplier's state s (eqs. (17)-(19))."""
        return float(self._loop.s) if self._loop is not None else self._s

    @s.setter
    def s(self, value: float) -> None:
        """Put the multiplier's state at ``value`` (a loop whose delta comes from elsewhere: nodes)."""
        if self._loop is not None:
            self._loop.s = float(value)
        self._s = float(value)

    @property
    def lam(self) -> float:
        """Lambda = g(s), the multiplier the next step uses."""
        return float(self.system.multiplier.value(self.s))

    @property
    def X(self) -> np.ndarray:
        """The arms' end-effector positions (n, 3) [m] at the last step (the start before any)."""
        return np.array(self._loop.X) if self._loop is not None else self._last.X.copy()

    @property
    def targets(self) -> np.ndarray:
        """The arms' position targets (n, 3) [m] at the next step (on their paths, if moving).

        A target that moves with the robot (a relative task's: the point it follows) is where it
        was at the last step's posture (the start before any): :meth:`targets_at` gives it at q.
        """
        return self._goals(self._q)

    def targets_at(self, q: Any) -> np.ndarray:
        """The arms' position targets (n, 3) [m] with the robot at q (one value per joint)."""
        return self._goals(self._state(q, np.zeros(self._m))[0])

    def _goals(self, q: np.ndarray) -> np.ndarray:
        """Each arm's position task's goal (n, 3) [m] at posture q (nq,) (NaN: an arm without one)."""
        model, tasks = self.system.model, [a.task_for("position") for a in self._sum.arms]
        if any(task is not None and task.follows_state for task in tasks):
            pin.framesForwardKinematics(model, self._data, q)
        return np.array(
            [np.full(3, np.nan) if task is None else task.goal(model, self._data, self._t) for task in tasks]
        )

    def reset(self) -> None:
        """S back to s0, targets back to the scenario's, X to the start posture."""
        self._s = float(self.system.multiplier.s0)
        self._t = self._last_t = 0.0  # the controller's clock [s]: where moving targets are
        self._pace = 1.0  # its rate over the last step (the tank's)
        for i, arm in enumerate(self.system.resolved):
            self._sum.replace_arm(i, arm)  # the scenario's targets and paths
        if self._loop is not None:
            self._loop.reset_targets()
            self._loop.s, self._loop.time = self._s, 0.0
        if self._limiter is not None:
            self._limiter.reset()
        for index, placement in enumerate(self._placements):  # the scenario's fixed obstacles
            if self.system.avoidance.obstacles[index].path is None:  # (those on paths: placed at each t)
                self.system.avoidance.move(index, placement)
        self.moved = set()
        self.pending = {}
        if self.tank is not None:
            self.tank.reset()
        zero = np.zeros(self._m)
        self._last_lam = self.lam
        self._last = self._sum.evaluate(self.system.q0, zero, self._last_lam)
        self._q = self.system.q0  # the last step's posture (targets that move with the robot)
        if self._loop is not None:
            self._loop.pace = 1.0
            self._loop.step(self.system.q0, zero, 0.0)  # places X; s does not move with dt = 0
            self._loop.reset_clamp()  # that step is no step of the actuators

    # -- the step -----------------------------------------------------------------------------

    def step(self, q: Any, v: Any, dt: float) -> np.ndarray:
        """Tau (m,) [N m] at (q, v, lambda(s)), clamped as [limits] says; then s advances by dt [s].

        Raises:
            ParameterError: q or v of the wrong length or not finite, dt not positive.

        """
        q_config, v = self._state(q, v)
        step = floats(dt)
        if step is None or step.shape != () or not math.isfinite(step) or step <= 0:
            raise ParameterError("dt", f"must be a positive finite time step [s], got {dt!r}")
        dt = self._dt = float(step)
        self._q = q_config
        if self.pending:
            self._move_pending(q_config)
        pace = self._pace = 1.0 if self.tank is None else self.tank.pace
        self._last_t, self._t = self._t, self._t + pace * dt  # the clock that moving targets follow
        if self._loop is not None:
            self._loop.time, self._loop.pace = self._last_t, pace
            tau = self._loop.step(q_config, v, dt)
        else:
            tau = self._python_step(q_config, v, dt, pace)
        if self.tank is not None:  # H at this state, its rise paid from the tank
            self.tank.account(self._energy(q_config, v))
        return tau

    def _python_step(self, q: np.ndarray, v: np.ndarray, dt: float, pace: float) -> np.ndarray:
        """Tau of :meth:`step` on the Python path, at the clock's pace ``pace``; s advanced."""
        multiplier = self.system.multiplier
        self._last_lam = multiplier.value(self._s)
        out = self._sum.evaluate(q, v, self._last_lam, self._last_t, pace)
        self._s += dt * multiplier.rate(self._s, float(np.linalg.norm(out.delta)), out.Q)  # (19)
        if self._actuators is not None and self._actuators.on:  # the clamps; the brake foresees the step
            out = dataclasses.replace(out, tau=self._actuators.apply(out.tau, q, v, dt))
        self._last = out
        return out.tau.copy()

    def energy(self, q: Any, v: Any) -> float:
        """H of eq. (11) [J] at (q, v) with the last step's evaluation (its E, Q and lambda)."""
        return self._energy(*self._state(q, v))

    def _energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """H [J] at the configuration q (nq,) and v (nv,), as :meth:`energy`."""
        if self._loop is not None:
            return float(self._loop.step_energy(q, v))
        kinetic = pin.computeKineticEnergy(self.system.model, self._data, q, v)  # (12)
        return float(self._last.energy(kinetic, self._last_lam))

    def torque(self, q: Any, v: Any) -> np.ndarray:
        """Tau (m,) [N m] at (q, v) with the lambda of the last step; nothing advances.

        For a plant that evaluates the law inside its own step (the stages of MuJoCo's RK4).
        """
        q_config, v = self._state(q, v)
        if self._loop is not None:
            return self._loop.torque(q_config, v)
        tau = self._sum.evaluate(q_config, v, self._last_lam, self._last_t, self._pace).tau
        if self._actuators is None or not self._actuators.on:
            return tau
        return self._actuators.apply(tau, q_config, v, self._dt, False)

    @property
    def clamp_work(self) -> float:
        """The energy the torque-rate clamp has fed into the loop since the reset [J]."""
        if self._loop is not None:
            return float(self._loop.clamp_work)
        return self._limiter.rate_work if self._limiter is not None else 0.0

    def clamp_counts(self) -> dict[str, list[int]]:
        """Per joint, on how many steps since the reset the effort clamp and the rate limit acted."""
        if self._loop is not None:
            return counts_meta(*self._loop.clamp_counts())
        if self._limiter is not None:
            return counts_meta(*self._limiter.counts)
        return counts_meta([0] * self._m, [0] * self._m)

    def set_target(self, name: str, xyz: Any = None, *, orientation: Any = None) -> None:
        """New fixed targets for arm ``name``, followed from the next step on.

        Args:
            name: the arm.
            xyz: its world position target [m] (None: unchanged).
            orientation: its target orientation, a unit quaternion (x, y, z, w) (None:
                unchanged); only for an arm that has an orientation target.

        A target set this way is fixed from then on (a path it followed ends), and its jump
        gets no velocity feedforward: no impulse. With the energy tank, a jump that costs more
        than it holds goes part of the way at the next step and the rest as it fills
        (``pending``; :mod:`~virtualarm_pin.law.tank`).

        Raises:
            NameNotFound: no arm of that name.
            ParameterError: not 3 finite numbers, not a unit quaternion, an orientation for an
                arm without one, or a position for an arm that follows another (a relative
                task). Nothing changes then.

        """
        if name not in self._index:
            raise NameNotFound("arm", name, list(self._index), where="set_target")
        where = f"set_target({name!r})"
        index = self._index[name]
        target = None
        if xyz is not None:
            task = self._sum.arms[index].task_for("position")
            if task is None or not task.settable:
                kind = "no position task" if task is None else f"a {task.kind} task, whose target is not set"
                raise ParameterError(where, f"this arm has {kind}: no target to set")
        if xyz is not None:
            target = floats(xyz)
            if target is None or target.shape != (3,) or not np.all(np.isfinite(target)):
                raise ParameterError(where, f"needs 3 finite numbers (x, y, z) [m], got {xyz!r}")
        rotation = None
        if orientation is not None:
            if self._sum.arms[index].task_for("rotation") is None:
                raise ParameterError(where, "this arm has no orientation target to change")
            if floats(orientation) is None:
                raise ParameterError(
                    f"{where}.orientation", f"must be a quaternion [x, y, z, w], got {orientation!r}"
                )
            rotation = rotation_of(orientation, f"{where}.orientation")
        if target is not None:
            self._change(index, "position", target)
        if rotation is not None:
            self._change(index, "rotation", rotation)

    def set_stiffness(self, name: str, stiffness: Any) -> None:
        """New stiffness W of arm ``name``'s position spring from the next step on [N/m].

        ``stiffness``: one number (every controlled axis) or one per axis, finite and > 0. With
        the tank, a raise that costs more than it holds goes part of the way (``pending``).

        Raises:
            NameNotFound: no arm of that name.
            ParameterError: not positive finite numbers of the right count, or an arm whose
                position task is not a point's (a relation's, a plane's). Nothing changes then.

        """
        if name not in self._index:
            raise NameNotFound("arm", name, list(self._index), where="set_stiffness")
        where, index = f"set_stiffness({name!r})", self._index[name]
        task = self._sum.arms[index].task_for("position")
        if task is None or task.kind != "point":
            raise ParameterError(where, "only a point's position spring (a point task) takes a new stiffness")
        values = floats(stiffness)
        size = len(task.weight)
        if values is not None and values.shape == ():
            values = np.full(size, float(values))
        if (
            values is None
            or values.shape != (size,)
            or not np.all(np.isfinite(values))
            or np.any(values <= 0)
        ):
            raise ParameterError(where, f"needs 1 or {size} finite numbers > 0 [N/m], got {stiffness!r}")
        self._change(index, "stiffness", values)

    def set_obstacle(self, name: str, position: Any, orientation: Any = None) -> None:
        """Move obstacle ``name`` from the next step on (both backends).

        ``position`` [m] in the world; ``orientation`` a unit quaternion (x, y, z, w), None:
        unchanged. The system's obstacle moves: every controller of the system sees it, and
        :meth:`reset` puts the scenario's back. A run whose obstacles move is no certificate
        (``moved`` names them).

        Raises:
            NameNotFound: no obstacle of that name.
            ParameterError: not 3 finite numbers, or not a unit quaternion. Nothing changes then.

        """
        if name not in self._obstacles:
            raise NameNotFound("obstacle", name, list(self._obstacles), where="set_obstacle")
        where = f"set_obstacle({name!r})"
        xyz = floats(position)
        if xyz is None or xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
            raise ParameterError(where, f"needs 3 finite numbers (x, y, z) [m], got {position!r}")
        index = self._obstacles[name]
        avoidance = self.system.avoidance
        if avoidance.obstacles[index].path is not None:
            raise ParameterError(
                where, f"{name!r} follows a path (the scenario moves it): only a fixed obstacle moves here"
            )
        rotation = avoidance.obstacles[index].rotation if orientation is None else None
        if rotation is None:
            if floats(orientation) is None:
                raise ParameterError(
                    f"{where}.orientation", f"must be a quaternion [x, y, z, w], got {orientation!r}"
                )
            rotation = rotation_of(orientation, f"{where}.orientation")
        placement = pin.SE3(np.array(rotation), xyz)
        avoidance.move(index, placement)
        if self._loop is not None:
            self._loop.set_obstacle(index, placement.rotation, placement.translation)
        self.moved.add(name)

    def record(self, recorder: Recorder, k: int, t: float, q: Any, v: Any) -> None:
        """Write the last step's sample (at state q, v, time t [s]) into row ``k`` of ``recorder``."""
        q_config, v = self._state(q, v)
        if self._loop is not None:
            if self._bound is not recorder.arrays:
                self._loop.bind(recorder.arrays)
                self._bound = recorder.arrays
            self._loop.record(k, t, q_config, v)
            recorder.arrays["tank"][k] = float("nan") if self.tank is None else self.tank.level
            recorder.arrays["clock"][k] = self._last_t
            recorder.count = k + 1
            return
        kinetic = pin.computeKineticEnergy(self.system.model, self._data, q_config, v)  # (12)
        level = float("nan") if self.tank is None else self.tank.level
        recorder.write_output(  # lambda of the last step: s has moved on since
            k,
            t=t,
            q=q_config,
            v=v,
            out=self._last,
            lam=self._last_lam,
            kinetic=kinetic,
            alive=True,
            tank=level,
            clock=self._last_t,
        )

    # -- helpers ------------------------------------------------------------------------------

    def _change(self, index: int, key: str, goal: np.ndarray) -> None:
        """A new target or stiffness of arm ``index``: at once without a tank, else at the next step."""
        if self.tank is None:
            self._apply(index, key, goal)
        else:
            self.pending[(index, key)] = np.array(goal, dtype=float)

    def _move_pending(self, q: np.ndarray) -> None:
        """Each waiting jump as far as the tank holds beyond its reserve, at configuration q (nq,)."""
        model, budget = self.system.model, self.tank.budget  # type: ignore[union-attr]
        kinematics = Kinematics(model, model.createData(), q, self._t)
        for (index, key), goal in list(self.pending.items()):
            alpha, value, cost = self._afford(kinematics, index, key, goal, budget)
            if alpha > 0:
                budget -= max(cost, 0.0)
                self._apply(index, key, value)
            if alpha == 1.0:
                del self.pending[(index, key)]

    def _afford(
        self, kinematics: Kinematics, index: int, key: str, goal: np.ndarray, budget: float
    ) -> tuple[float, np.ndarray, float]:
        """(alpha, the value alpha of the way to ``goal``, what it costs [J]) within ``budget`` [J].

        The way: a straight line for a position or a stiffness, the shortest arc for a rotation;
        its cost: the arm's spring energy there less now, at the kinematics' posture.
        """
        model, lam = self.system.model, self._last_lam
        task: Any = self._sum.arms[index].task_for("rotation" if key == "rotation" else "position")
        now = float(task.evaluate(kinematics, lam)[1])
        start = task.weight if key == "stiffness" else task.goal(model, kinematics.data, self._t)

        def part(alpha: float) -> np.ndarray:
            if key == "rotation":
                return start @ pin.exp3(alpha * pin.log3(start.T @ goal))
            return start + alpha * (goal - start)

        def cost(alpha: float) -> float:
            return float(self._changed(task, key, part(alpha)).evaluate(kinematics, lam)[1]) - now

        alpha = affordable(cost, budget)
        return alpha, (goal if alpha == 1.0 else part(alpha)), cost(alpha)

    @staticmethod
    def _changed(task: Any, key: str, value: np.ndarray) -> Any:
        """The task with a new target (position, rotation) or a new stiffness."""
        return dataclasses.replace(task, weight=value) if key == "stiffness" else task.retarget(value)

    def _apply(self, index: int, key: str, value: np.ndarray) -> None:
        """Arm ``index``'s new target or stiffness, in both laws."""
        if key != "stiffness":
            self._retarget(index, key, value)
            return
        arm = self._sum.arms[index]
        task = arm.task_for("position")
        terms = tuple(self._changed(t, key, value) if t is task else t for t in arm.terms)
        self._sum.replace_arm(index, dataclasses.replace(arm, terms=terms))
        if self._loop is not None:
            self._loop.set_weight(index, value)

    def _retarget(self, index: int, key: str, target: np.ndarray) -> None:
        """A new fixed target of kind ``key`` ("position" [m] or "rotation") for arm ``index``."""
        self._sum.replace_arm(index, self._sum.arms[index].retargeted(key, target))
        if self._loop is not None:
            (self._loop.set_target if key == "position" else self._loop.set_rotation_target)(index, target)

    def _state(self, q: Any, v: Any) -> tuple[np.ndarray, np.ndarray]:
        """(Pinocchio configuration, velocity) from one value per joint each, checked.

        The common case costs a few array calls: the detailed checks run only when one fails.
        """
        q, v = floats(q), floats(v)
        shape = (self._m,)
        if q is None or v is None or q.shape != shape or v.shape != shape or not math.isfinite(q @ q + v @ v):
            self._explain(q, v)  # raises unless only the sum of squares overflowed
        return (q if self._plain else self.system.robot.to_q(q)), v

    def _explain(self, q: np.ndarray | None, v: np.ndarray | None) -> None:
        """Raise the ParameterError that names what is wrong with (q, v), if anything is."""
        robot = self.system.robot
        for name, array in (("q", q), ("v", v)):
            if array is None or array.shape != (self._m,):
                got = "not numbers" if array is None else f"shape {array.shape}"
                raise ParameterError(
                    name,
                    f"needs one value per chain joint ({self._m}: {', '.join(robot.joint_names)}), got {got}",
                )
            if not np.all(np.isfinite(array)):
                bad = robot.joint_names[int(np.flatnonzero(~np.isfinite(array))[0])]
                raise ParameterError(name, f"is not finite at joint {bad}: {array.tolist()}")
