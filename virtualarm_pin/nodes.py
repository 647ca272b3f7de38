"""Distributed subsystems: each virtual arm in its own process, over ZeroMQ (pyzmq).

A node (``virtualarm node SCENARIO --arm NAME --connect ENDPOINT``) builds the shared model from
the scenario itself, with its own Pinocchio data, and answers the plant's joint state of every
step with its tau^i and delta^i (eqs. (9), (10)). The plant binds a ROUTER socket; each node
connects a DEALER socket named after its arm.

Messages (one frame per step and direction, which is what keeps ten nodes within a millisecond;
headers little-endian, float64 arrays as raw bytes in the machine's order, so the numbers cross
exactly; that is little-endian on every platform Pinocchio is built for):
- node -> plant ``[b"hello", arm]``: the node is up (sent again when it comes back).
- plant -> node ``[ask]``, ask = session (8 bytes), step (int64), lambda and the node's gravity
  share (float64), then q (nq) and v (nv).
- node -> plant ``[answer]``, answer = session (8 bytes), step (int64), then tau^i and delta^i
  (nv each).
- plant -> node ``[b"stop"]``: the run is over.

A node evaluates its subsystem with the compiled law (:mod:`virtualarm_pin.native`, one arm)
where it can, else with :class:`~virtualarm_pin.controller.Subsystem`; both give eq. (9).

A node answers only the session of the plant it joined (the first session it hears); anything
else is ignored. The plant drops, for that step on, a node that is dead, misses the deadline or
sends a malformed answer (wrong session or step, wrong shape, non-finite values); its gravity
share is spread over the live nodes so that the live shares always sum to 1. A node that says
hello again is taken in at the next step.
"""

from __future__ import annotations

import secrets
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from virtualarm_pin import native
from virtualarm_pin.exceptions import StepFailed, VirtualArmError
from virtualarm_pin.system import VirtualArmSystem

HELLO, STOP = b"hello", b"stop"
DEADLINE = 0.1  # [s]
ASK = struct.Struct("<8sqdd")  # session, step, lambda, gravity share
ANSWER = struct.Struct("<8sq")  # session, step
#: Plain-int socket flags and options: pyzmq's enum arithmetic costs microseconds per call.
NOBLOCK, SNDMORE, RCVMORE = 1, 2, 13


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
    index = names.index(arm)
    answer = _subsystem_answer(system, index)
    nq, nv = system.model.nq, system.model.nv
    size = ASK.size + 8 * (nq + nv)
    socket: zmq.Socket = zmq.Context.instance().socket(zmq.DEALER)
    socket.setsockopt(zmq.IDENTITY, arm.encode())
    socket.setsockopt(zmq.LINGER, int(linger_s * 1000))
    socket.connect(connect)
    socket.send_multipart([HELLO, arm.encode()])
    session = None
    answered = 0
    try:
        while True:
            message = socket.recv()  # one frame (a frame of a longer message would be dropped)
            if message == STOP:
                return answered
            if socket.get(RCVMORE):  # not one frame: drop the whole message
                while socket.get(RCVMORE):
                    socket.recv()
                continue
            if len(message) != size:
                continue
            asker, step, lam, share = ASK.unpack_from(message)
            session = session or asker
            if asker != session:
                continue  # only ever answer the plant this node joined
            socket.send(ANSWER.pack(session, step) + answer(message[ASK.size :], lam, share))
            answered += 1
    finally:
        socket.close()


def _subsystem_answer(system: VirtualArmSystem, index: int) -> Callable[[bytes, float, float], bytes]:
    """``answer(q|v bytes, lam, share) -> tau^i|delta^i bytes`` of arm ``index`` (float64, native order).

    The compiled law where it can run, else :class:`~virtualarm_pin.controller.Subsystem`.
    """
    loop = native.compile_loop(system, arms=[index])
    if loop is not None:
        return loop.answer
    subsystem = system.controller().subsystems()[index]
    nq = system.model.nq

    def answer(state: bytes, lam: float, share: float) -> bytes:
        qv = np.frombuffer(state, dtype=np.float64)
        out = subsystem.torque(qv[:nq], qv[nq:], lam, gravity_share=share)
        return out.tau.tobytes() + out.delta.tobytes()

    return answer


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
    session: bytes = field(default_factory=lambda: secrets.token_bytes(8))
    alive: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        import zmq

        self.names = [g.name for g in self.system.gains]
        self.identities = [name.encode() for name in self.names]
        self.index = {identity: i for i, identity in enumerate(self.identities)}
        self.shares = [float(g.gravity_share) for g in self.system.gains]
        self.joined = [False] * len(self.names)
        self.hellos: set[int] = set()  # arms that said hello during the step going on
        self.alive = np.zeros(len(self.names), dtype=bool)
        self.socket: zmq.Socket = zmq.Context.instance().socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a node that comes back takes its name again
        self.socket.bind(self.endpoint)
        self.poller = zmq.Poller()
        self.poller.register(self.socket, zmq.POLLIN)

    def _take(self, frames: list[bytes]) -> tuple[int, bytes] | None:
        """(arm index, answer) of a message, after handling hellos; None when not an answer."""
        index = self.index.get(frames[0])
        if index is None:
            return None
        if frames[1] == HELLO:
            self.joined[index] = True
            self.hellos.add(index)
            return None
        return index, frames[1] if len(frames) == 2 else b""

    def wait_for_nodes(self, timeout: float) -> None:
        """Block until every arm has a node, or raise NodesLost after ``timeout`` [s]."""
        end = time.monotonic() + timeout
        while not all(self.joined):
            left = end - time.monotonic()
            if left <= 0:
                missing = [n for n, j in zip(self.names, self.joined) if not j]
                raise NodesLost(f"no node joined for arm(s) {', '.join(missing)} within {timeout:g} s")
            if self.poller.poll(int(left * 1000)):
                self._take(self._receive())

    def _receive(self, flags: int = 0) -> list[bytes]:
        """One whole message, frame by frame (cheaper than recv_multipart)."""
        socket = self.socket
        frames = [socket.recv(flags)]
        while socket.get(RCVMORE):
            frames.append(socket.recv())
        return frames

    def step(self, step: int, q: np.ndarray, v: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Tau and delta summed over the nodes that answer in time (in arm order)."""
        import zmq

        live = [i for i, joined in enumerate(self.joined) if joined]
        self.hellos.clear()
        total = sum(self.shares[i] for i in live)
        state = q.tobytes() + v.tobytes()
        for i in live:
            share = self.shares[i] / total if total > 0 else 0.0
            self.socket.send(self.identities[i], SNDMORE)
            self.socket.send(ASK.pack(self.session, step, lam, share) + state)
        answers: dict[int, np.ndarray] = {}
        end = time.monotonic() + self.deadline
        nv = self.system.model.nv
        waiting = set(live)
        while waiting:
            try:
                frames = self._receive(NOBLOCK)
            except zmq.Again:
                left = end - time.monotonic()
                if left <= 0 or not self.poller.poll(max(1, int(left * 1000))):
                    break
                continue
            taken = self._take(frames)
            if taken is None or taken[0] not in waiting:
                continue
            arm, message = taken
            waiting.discard(arm)
            answer = _parse(message, self.session, step, nv)
            if answer is not None:
                answers[arm] = answer
            else:
                self.joined[arm] = False  # malformed: not trusted until it says hello again
        for arm in waiting - self.hellos:
            self.joined[arm] = False  # silent (and not restarted meanwhile): it must say hello again
        self.alive = np.zeros(len(self.names), dtype=bool)
        self.alive[list(answers)] = True
        if not answers:
            raise NodesLost(f"no subsystem answered step {step}")
        if len(answers) < len(live):
            # the shares sent assumed every joined node: re-ask the live ones with their shares
            return self.step(step, q, v, lam)
        order = sorted(answers)
        both = answers[order[0]].copy()
        for i in order[1:]:
            both += answers[i]  # a fixed order: the same sums every run
        return both[:nv], both[nv:]

    def close(self) -> None:
        """Tell the nodes to stop and close the socket."""
        for name in self.names:
            self.socket.send_multipart([name.encode(), STOP])
        self.socket.close()


def _parse(message: bytes, session: bytes, step: int, nv: int) -> np.ndarray | None:
    """(tau^i, delta^i) stacked (2 nv,) of a well-formed answer to this step, or None."""
    if len(message) != ANSWER.size + 16 * nv or ANSWER.unpack_from(message) != (session, step):
        return None
    both = np.frombuffer(message, dtype=np.float64, offset=ANSWER.size)
    return both if np.isfinite(both).all() else None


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
