"""How a command ends on a signal: Ctrl-C, a terminate (``kill PID``) and a closed terminal alike.

SIGINT, SIGTERM and SIGHUP (a closed terminal or ssh session) end ``simulate``, ``live`` and
``sweep`` the same way: what was done is written, then the command ends. While it is written,
:func:`patient` holds further signals (a second Ctrl-C said "a moment" instead of losing the file:
before, a second Ctrl-C in ``os.fsync`` gave a 30-line traceback and no file).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator

#: The signals that end a command.
ENDING = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def patient(said: Callable[[], None]) -> Iterator[None]:
    """While open, the ending signals call ``said`` instead of ending the process (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {number: signal.getsignal(number) for number in ENDING}
    for number in ENDING:
        signal.signal(number, lambda *_: said())
    try:
        yield
    finally:
        for number, handler in before.items():
            signal.signal(number, handler)
