"""A subsystem node: one virtual arm's eq. (9), answering the plant step by step.

A node evaluates its subsystem with the compiled law (:mod:`virtualarm_pin.native`, one arm)
where it can, else with :class:`~virtualarm_pin.controller.Subsystem`; both give eq. (9). It
answers only the session of the plant it joined (the first session it hears); anything else is
ignored.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from virtualarm_pin import native
from virtualarm_pin.distributed.protocol import ANSWER, ASK, HELLO, RCVMORE, STOP
from virtualarm_pin.exceptions import NameNotFound
from virtualarm_pin.system import VirtualArmSystem


def run_node(system: VirtualArmSystem, arm: str, connect: str, *, linger_s: float = 0.0) -> int:
    """Serve one subsystem until the plant says stop; return the number of steps answered.

    Args:
        system: the scenario's system, built by this process.
        arm: the name of the arm this node computes.
        connect: the plant's endpoint, e.g. ``tcp://127.0.0.1:5555`` or ``ipc:///tmp/plant``.
        linger_s: how long to keep unsent answers when closing [s].

    """
    import zmq

    names = [a.name for a in system.resolved]
    if arm not in names:
        raise NameNotFound("arm", arm, names, where="--arm")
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
    loop, _ = native.compile_loop(system, arms=[index])
    if loop is not None:
        return loop.answer
    subsystem = system.subsystem_sum().subsystems()[index]
    nq = system.model.nq

    def answer(state: bytes, lam: float, share: float) -> bytes:
        qv = np.frombuffer(state, dtype=np.float64)
        out = subsystem.torque(qv[:nq], qv[nq:], lam, gravity_share=share)
        return out.tau.tobytes() + out.delta.tobytes()

    return answer
