"""The wire format between the plant and the subsystem nodes.

One frame per step and direction, which is what keeps ten nodes within a millisecond; headers
little-endian, float64 arrays as raw bytes in the machine's order, so the numbers cross exactly
(that is little-endian on every platform Pinocchio is built for):

- node -> plant ``[b"hello", arm]``: the node is up (sent again when it comes back).
- plant -> node ``[ask]``, ask = session (8 bytes), step (int64), lambda and the node's gravity
  share (float64), then q (nq) and v (nv).
- node -> plant ``[answer]``, answer = session (8 bytes), step (int64), then tau^i and delta^i
  (nv each).
- plant -> node ``[b"stop"]``: the run is over.

The format is internal: nodes and plant must run the same package version.
"""

from __future__ import annotations

import struct

import numpy as np

HELLO, STOP = b"hello", b"stop"
ASK = struct.Struct("<8sqdd")  # session, step, lambda, gravity share
ANSWER = struct.Struct("<8sq")  # session, step
#: Plain-int socket flags and options: pyzmq's enum arithmetic costs microseconds per call.
NOBLOCK, SNDMORE, RCVMORE = 1, 2, 13


def parse_answer(message: bytes, session: bytes, step: int, nv: int) -> np.ndarray | None:
    """(tau^i, delta^i) stacked (2 nv,) of a well-formed answer to this step, or None."""
    if len(message) != ANSWER.size + 16 * nv or ANSWER.unpack_from(message) != (session, step):
        return None
    both = np.frombuffer(message, dtype=np.float64, offset=ANSWER.size)
    return both if np.isfinite(both).all() else None
