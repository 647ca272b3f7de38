"""The loop's messages to the page, sent by a thread of their own: the control loop never waits.

A pipe's ``send`` blocks once the pipe is full, and a page that stops reading (a thread of it
crashed on a malformed message: time stopped at 3.52 s, every page still said "running") held
the loop there. The loop puts each message in the outbox and goes on: snapshots keep only the
newest (a stale one is dropped: the page draws the present), every other message (a recording
written, a refusal) is kept in order, and a sender thread writes them to the pipe. Where the pipe
is gone, :attr:`Outbox.closed` says so and the loop ends (writing its recording).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any


class Outbox:
    """Messages for ``conn`` (a multiprocessing connection), sent by a daemon thread.

    Attributes:
        closed: the pipe failed (the page's process is gone).
        dropped: how many snapshots were replaced by a newer one before they were sent.

    """

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.closed = False
        self.dropped = 0
        self._kept: deque[tuple] = deque()
        self._state: tuple | None = None
        self._busy = False  # a kept message is being written
        self._ready = threading.Condition()
        self._thread = threading.Thread(target=self._send_all, name="live-outbox", daemon=True)
        self._thread.start()

    def send(self, message: tuple) -> None:
        """A message the page must get (in order)."""
        with self._ready:
            self._kept.append(message)
            self._ready.notify()

    def state(self, snapshot: dict[str, Any]) -> None:
        """The newest snapshot (one not yet sent is dropped for it)."""
        with self._ready:
            self.dropped += self._state is not None
            self._state = ("state", snapshot)
            self._ready.notify()

    def flush(self, timeout: float) -> bool:
        """Wait until every kept message is sent (at most ``timeout`` [s]); whether they were."""
        with self._ready:
            return self._ready.wait_for(lambda: not (self._kept or self._busy) or self.closed, timeout)

    def _next(self) -> tuple:
        with self._ready:
            self._ready.wait_for(lambda: bool(self._kept) or self._state is not None)
            if self._kept:
                self._busy = True
                return self._kept.popleft()
            message, self._state = self._state, None
            return message  # type: ignore[return-value]

    def _send_all(self) -> None:
        while True:
            message = self._next()
            try:
                self.conn.send(message)
            except (OSError, ValueError):  # the page's process is gone (a broken or closed pipe)
                with self._ready:
                    self.closed = True
                    self._ready.notify_all()
                return
            with self._ready:
                self._busy = False
                self._ready.notify_all()
