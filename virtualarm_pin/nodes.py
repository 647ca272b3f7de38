"""Distributed subsystems: each virtual arm in its own process, over ZeroMQ (pyzmq).

A node (``virtualarm node SCENARIO --arm NAME --connect ENDPOINT``) builds the shared model from
the scenario itself, with its own Pinocchio data, and answers the plant's joint state of every
step with its tau^i and delta^i (eqs. (9), (10)). The plant binds a ROUTER socket; each node
connects a DEALER socket named after its arm.

Messages (multipart, float64 arrays as raw bytes, so the numbers cross exactly):
- node -> plant ``[b"hello", arm]``: the node is up (sent again when it comes back).
- plant -> node ``[header, q, v]`` with header JSON ``{"session", "step", "lam", "share"}``.
- node -> plant ``[header, tau, delta]`` with header JSON ``{"session", "step"}``.
- plant -> node ``[b"stop"]``: the run is over.

A node answers only the session of the plant it joined (the first session it hears); anything
else is ignored. The plant drops, for that step on, a node that is dead, misses the deadline or
sends a malformed answer (wrong session or step, wrong shape, non-finite values); its gravity
share is spread over the live nodes so that the live shares always sum to 1. A node that says
hello again is taken in at the next step.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from virtualarm_pin.exceptions import StepFailed, VirtualArmError
from virtualarm_pin.system import VirtualArmSystem

HELLO, STOP = b"hello", b"stop"
DEADLINE = 0.1  # [s]


class NodesLost(StepFailed):
    """No subsystem is left to control the arm."""


def run_node(system: VirtualArmSystem, arm: str, connect: str, *, linger_s: float = 0.0) -> int:
    """Serve one subsystem until the plant says stop; return the number of steps answered.

    Args:
        system: the scenario's system, built by this process.
        arm: the name of the arm this node computes.
        connect: the plant's endpoint, e.g. ``tcp://127.0.0.1:5555`` or ``ipc:///tmp/plant``.
        linger_s: how long to keep unsent answers when closing [s].

    """
    import zmq

    names = [g.name for g in system.gains]
    if arm not in names:
        raise VirtualArmError(f"arm {arm!r} is not in the scenario; arms: {', '.join(names)}")
    subsystem = system.controller().subsystems()[names.index(arm)]
    nv = system.model.nv
    socket: zmq.Socket = zmq.Context.instance().socket(zmq.DEALER)
    socket.setsockopt(zmq.IDENTITY, arm.encode())
    socket.setsockopt(zmq.LINGER, int(linger_s * 1000))
    socket.connect(connect)
    socket.send_multipart([HELLO, arm.encode()])
    session = None
    answered = 0
    try:
        while True:
            frames = socket.recv_multipart()
            if frames[0] == STOP:
                return answered
            if len(frames) != 3:
                continue
            try:
                header = json.loads(frames[0])
                q = np.frombuffer(frames[1], dtype=np.float64)
                v = np.frombuffer(frames[2], dtype=np.float64)
            except ValueError:
                continue
            if session is None:
                session = header.get("session")
            if header.get("session") != session or v.size != nv:
                continue  # only ever answer the plant this node joined
            out = subsystem.torque(q, v, float(header["lam"]), gravity_share=float(header["share"]))
            reply = json.dumps({"session": session, "step": header["step"]}).encode()
            socket.send_multipart([reply, out.tau.tobytes(), out.delta.tobytes()])
            answered += 1
    finally:
        socket.close()


@dataclass
class Plant:
    """The plant's side: sends each step's state to the live nodes and sums their answers.

    Attributes:
        system: the system being simulated.
        endpoint: where the ROUTER socket binds (127.0.0.1 unless asked otherwise).
        deadline: how long a step waits for the answers [s].
        alive: which arms answered the last step.

    """

    system: VirtualArmSystem
    endpoint: str
    deadline: float = DEADLINE
    session: str = field(default_factory=lambda: secrets.token_hex(8))
    alive: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        import zmq

        self.names = [g.name for g in self.system.gains]
        self.shares = np.array([g.gravity_share for g in self.system.gains])
        self.joined = np.zeros(len(self.names), dtype=bool)
        self.alive = np.zeros(len(self.names), dtype=bool)
        self.socket: zmq.Socket = zmq.Context.instance().socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a node that comes back takes its name again
        self.socket.bind(self.endpoint)
        self.poller = zmq.Poller()
        self.poller.register(self.socket, zmq.POLLIN)

    def _take(self, frames: list[bytes]) -> tuple[int, list[bytes]] | None:
        """(arm index, payload) of a message, after handling hellos; None when not an answer."""
        identity, payload = frames[0].decode(errors="replace"), frames[1:]
        if identity not in self.names:
            return None
        index = self.names.index(identity)
        if payload and payload[0] == HELLO:
            self.joined[index] = True
            return None
        return index, payload

    def wait_for_nodes(self, timeout: float) -> None:
        """Block until every arm has a node, or raise NodesLost after ``timeout`` [s]."""
        end = time.monotonic() + timeout
        while not self.joined.all():
            left = end - time.monotonic()
            if left <= 0:
                missing = [n for n, j in zip(self.names, self.joined) if not j]
                raise NodesLost(f"no node joined for arm(s) {', '.join(missing)} within {timeout:g} s")
            if self.poller.poll(int(left * 1000)):
                self._take(self.socket.recv_multipart())

    def step(self, step: int, q: np.ndarray, v: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Tau and delta summed over the nodes that answer in time (in arm order)."""
        live = self.joined.copy()
        shares = np.where(live, self.shares, 0.0)
        total = shares.sum()
        shares = shares / total if total > 0 else shares
        header = {"session": self.session, "step": step, "lam": lam}
        for index in [int(i) for i in np.nonzero(live)[0]]:
            message = json.dumps({**header, "share": float(shares[index])}).encode()
            self.socket.send_multipart([self.names[index].encode(), message, q.tobytes(), v.tobytes()])
        answers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        end = time.monotonic() + self.deadline
        nv = self.system.model.nv
        while len(answers) < live.sum():
            left = end - time.monotonic()
            if left <= 0 or not self.poller.poll(max(1, int(left * 1000))):
                break
            taken = self._take(self.socket.recv_multipart())
            if taken is None:
                continue
            arm, payload = taken
            answer = _parse(payload, self.session, step, nv)
            if live[arm] and answer is not None:
                answers[arm] = answer
            elif live[arm]:
                self.joined[arm] = False  # malformed: not trusted until it says hello again
        self.alive = np.zeros(len(self.names), dtype=bool)
        self.alive[list(answers)] = True
        self.joined &= self.alive | ~live  # a silent node must say hello again
        if not answers:
            raise NodesLost(f"no subsystem answered step {step}")
        if not np.all(self.alive == live):
            # the shares sent assumed every joined node: re-ask the live ones with their shares
            return self.step(step, q, v, lam)
        order = sorted(answers)
        tau = np.sum([answers[i][0] for i in order], axis=0)
        delta = np.sum([answers[i][1] for i in order], axis=0)
        return tau, delta

    def close(self) -> None:
        """Tell the nodes to stop and close the socket."""
        for name in self.names:
            self.socket.send_multipart([name.encode(), STOP])
        self.socket.close()


def _parse(payload: list[bytes], session: str, step: int, nv: int) -> tuple[np.ndarray, np.ndarray] | None:
    """tau, delta of a well-formed answer to this step, or None."""
    if len(payload) != 3:
        return None
    try:
        header = json.loads(payload[0])
        tau = np.frombuffer(payload[1], dtype=np.float64)
        delta = np.frombuffer(payload[2], dtype=np.float64)
    except ValueError:
        return None
    if header.get("session") != session or header.get("step") != step:
        return None
    if (
        tau.shape != (nv,)
        or delta.shape != (nv,)
        or not (np.all(np.isfinite(tau)) and np.all(np.isfinite(delta)))
    ):
        return None
    return tau, delta


@dataclass(frozen=True)
class Fault:
    """A subsystem that stopped contributing during a run.

    Attributes:
        arm: its name; time: the first sample without it [s].
        H_max_rise: largest single-step rise, relative to its value at the fault, of the energy
            function of the remaining arms, V + sum of their E^i + n_live lambda Q.

    """

    arm: str
    time: float
    H_max_rise: float


def faults(result) -> list[Fault]:
    """Every arm that dropped out of ``result`` (which has ``alive``), with the H of the rest."""
    if "alive" not in result.arrays:
        return []
    alive = result.alive
    out = []
    for i, name in enumerate(result.arm_names):
        dropped = np.nonzero(alive[:-1, i] & ~alive[1:, i])[0]
        for k in dropped + 1:
            live = alive[k]
            rest = (
                result.V[k:]
                + result.E_arms[k:, live].sum(axis=1)
                + live.sum() * result.lam[k:] * result.Q[k:]
            )
            rise = float(np.max(np.diff(rest), initial=0.0))
            out.append(
                Fault(
                    arm=name, time=float(result.t[k]), H_max_rise=max(rise, 0.0) / max(abs(rest[0]), 1e-300)
                )
            )
    return out


def spawn_nodes(source: str, names: list[str], endpoint: str) -> dict[str, subprocess.Popen]:
    """Start one ``virtualarm node`` process per arm on ``endpoint``."""
    return {
        name: subprocess.Popen(
            [
                sys.executable,
                "-m",
                "virtualarm_pin.cli",
                "node",
                source,
                "--arm",
                name,
                "--connect",
                endpoint,
            ],
            stdout=subprocess.DEVNULL,
        )
        for name in names
    }


def stop_processes(processes: dict[str, subprocess.Popen]) -> None:
    """End the node processes and wait for them."""
    for process in processes.values():
        if process.poll() is None:
            process.terminate()
    for process in processes.values():
        try:
            process.wait(timeout=5)
        except Exception:
            process.kill()
            process.wait()


def run_distributed(
    scenario,
    system: VirtualArmSystem,
    *,
    spawn: bool = True,
    endpoint: str | None = None,
    kills: dict[str, float] | None = None,
    deadline: float = DEADLINE,
    join_timeout: float = 60.0,
    progress=None,
):
    """Simulate ``scenario`` with every subsystem in a node process; return the Result.

    Args:
        scenario: the scenario (nodes load it from ``scenario.source``).
        system: its system, built by the plant.
        spawn: start the nodes here (on 127.0.0.1); otherwise wait for nodes started by hand.
        endpoint: where the plant binds; default a free port on 127.0.0.1.
        kills: arm name -> simulated time [s] at which that node's process is killed.
        deadline: how long a step waits for the nodes [s].
        join_timeout: how long to wait for every arm to have a node [s].
        progress: as for ``simulate``.

    Raises:
        NodesLost: no node left (its ``result`` keeps the run up to then).

    """
    from virtualarm_pin.meshcat_server import free_port

    endpoint = endpoint or f"tcp://127.0.0.1:{free_port()}"
    plant = Plant(system, endpoint, deadline=deadline)
    names = [g.name for g in system.gains]
    kills = dict(kills or {})
    for name in kills:
        if name not in names:
            raise VirtualArmError(f"--kill {name}: no such arm; arms: {', '.join(names)}")
    processes = spawn_nodes(scenario.source, names, endpoint) if spawn else {}
    try:
        plant.wait_for_nodes(join_timeout)

        def source(step: int, t: float, q: np.ndarray, v: np.ndarray, lam: float):
            for name in [n for n, at in kills.items() if t >= at - 1e-12]:
                process = processes.get(name)
                if process is not None and process.poll() is None:
                    process.kill()
                    process.wait()
                del kills[name]
            tau, delta = plant.step(step, q, v, lam)
            return tau, delta, plant.alive.copy()

        return scenario.run(system=system, progress=progress, torques=source)
    finally:
        plant.close()
        stop_processes(processes)
