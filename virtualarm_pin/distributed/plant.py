"""The plant's side of a distributed run: each step's state to the live nodes, their answers summed.

The plant drops, for that step on, a node that is dead, misses the deadline or sends a
malformed answer (wrong session or step, wrong shape, non-finite values); its gravity share is
spread over the live nodes so that the live shares always sum to 1. A node that says hello again
is taken in at the next step.
"""

from __future__ import annotations

import secrets
import time
from dataclasses import dataclass, field

import numpy as np

from virtualarm_pin.distributed.protocol import ASK, HELLO, NOBLOCK, RCVMORE, SNDMORE, STOP, parse_answer
from virtualarm_pin.exceptions import StepFailed
from virtualarm_pin.system import VirtualArmSystem

DEADLINE = 0.1  # [s]


class NodesLost(StepFailed):
    """No subsystem is left to control the arm."""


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

        self.names = [g.name for g in self.system.resolved]
        self.identities = [name.encode() for name in self.names]
        self.index = {identity: i for i, identity in enumerate(self.identities)}
        scale = self.system.controller_gravity  # 0: the plant compensates gravity itself
        self.shares = [scale * float(a.gravity_share) for a in self.system.resolved]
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
            answer = parse_answer(message, self.session, step, nv)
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
