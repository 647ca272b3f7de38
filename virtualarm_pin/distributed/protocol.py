"""The wire format between the plant and the subsystem nodes.

The plant talks to each node alone (hello, welcome, ready, answers) and broadcasts each step's
state once to every node (a copy per node, never IP multicast); :mod:`.transport` carries both,
over ZeroMQ (a ROUTER and a PUB) or Unix datagrams. Headers are little-endian, float64 arrays
raw bytes in the machine's order, so the numbers cross exactly (little-endian on every platform
Pinocchio is built for):

- node -> plant ``[b"hello", arm]``: the node is up (sent again when it comes back).
- plant -> node ``[b"welcome", session, pub]``: the plant's session (8 bytes) and where its PUB
  socket is (for TCP the node connects to that port on the host it already reaches); or
  ``[b"refused", why]``: its key may not serve that arm (the node ends, saying why).
- plant -> every node ``[b"sync" + session]``, while the run waits for its nodes; a node answers
  ``[b"ready"]`` over its DEALER once its SUB socket receives (a PUB drops what it sends before a
  subscriber is connected: counting a node in only when it is ready loses no step).
- plant -> every node ``[ask]``, ask = session (8 bytes), step and round (int64), lambda and
  the spread scale (float64: n over the live nodes, what each live node multiplies its spread
  guards by, so that they take over a dropped node's share of them, Term.spread), then each
  arm's gravity share (n float64), q (nq) and v (nv). A step is asked again (the next round) with
  the shares and scale of the nodes that answered when one did not.
- node -> plant ``[answer]``, answer = session (8 bytes), step and round (int64), then tau^i and
  delta^i (nv each).
- plant -> every node ``[b"stop"]`` (broadcast and sent to each): the run is over.

The format is internal: nodes and plant must run the same package version.
"""

from __future__ import annotations

import struct

HELLO, WELCOME, READY, SYNC, STOP = b"hello", b"welcome", b"ready", b"sync", b"stop"
REFUSED = b"refused"
ASK = struct.Struct("<8sqqdd")  # session, step, round, lambda, spread scale (then shares, q, v)
ANSWER = struct.Struct("<8sqq")  # session, step, round (then tau, delta)
#: Plain-int socket flags and options: pyzmq's enum arithmetic costs microseconds per call.
NOBLOCK, SNDMORE, EVENTS, POLLIN = 1, 2, 15, 1


def is_stale(message: bytes, session: bytes, step: int, round_: int, nv: int) -> bool:
    """Whether ``message`` is a well-formed answer of this session to an earlier step or round.

    Such an answer is ignored; any other answer that is not the one expected is malformed (the
    node is not trusted until it says hello again).
    """
    if len(message) != ANSWER.size + 16 * nv:
        return False
    asker, asked_step, asked_round = ANSWER.unpack_from(message)
    return asker == session and (asked_step, asked_round) < (step, round_)


def pub_endpoint(connect: str, published: str) -> str:
    """Where a node connects its SUB socket: the PUB's port on the host of its ``connect``."""
    if connect.startswith("tcp://") and published.startswith("tcp://"):
        host = connect[len("tcp://") :].rsplit(":", 1)[0]
        return f"tcp://{host}:{published.rsplit(':', 1)[1]}"
    return published
