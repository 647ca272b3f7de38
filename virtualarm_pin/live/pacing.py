"""A loop paced to the wall clock, and its real-time figures (issue 26; docs/live.md).

Tick k of a paced loop is due at ``start + k * period`` (wall time [s]); :meth:`Pacer.wait`
sleeps until ``spin`` before that and spins the rest (a sleep alone overshoots by up to 0.6 ms
at p99 on this VM: scripts/realtime.py), and :meth:`Pacer.done` takes the step's latency. A
tick that ends after the next one was due is a missed deadline. When the loop falls more than
``behind`` seconds behind the clock it cannot keep real time: it does not catch up in a burst
(the plant would see a jump of its clock); the clock is moved to now, the slip is counted, and
:meth:`Pacer.figures` reports the simulated speed (simulated seconds per wall second) below 1.
"""

from __future__ import annotations

import time

import numpy as np

#: The part of a period spun rather than slept [s].
SPIN = 3e-4
#: How far behind the clock the loop may fall before it slows down [s].
BEHIND = 0.05
#: How many of the last steps the latency percentiles are of.
WINDOW = 5000
#: How often the figures are measured again [s].
REFRESH = 0.5


class Pacer:
    """Paces a loop at ``period`` [s] to ``time.perf_counter``.

    Attributes:
        period: the loop's period [s] (the scenario's dt).
        misses: ticks that ended after the next tick was due, since the start.
        slips: how often the loop fell more than ``behind`` s behind and slowed down.

    """

    def __init__(self, period: float, *, spin: float = SPIN, behind: float = BEHIND) -> None:
        self.period, self.spin, self.behind = period, spin, behind
        self.misses = self.slips = self.ticks = 0
        self._latency = np.zeros(WINDOW)
        self._speed: list[tuple[float, int]] = []  # (wall time [s], ticks) once a second
        self._figures: tuple[float, dict[str, float | int]] | None = None
        self.restart()

    def restart(self) -> None:
        """Start the clock again from now (after a pause)."""
        self._start = time.perf_counter()
        self._k = 0
        self._speed = [(self._start, self.ticks)]

    def wait(self) -> None:
        """Wait until the next tick is due (sleep, then spin the last ``spin`` s)."""
        due = self._start + self._k * self.period
        now = time.perf_counter()
        if now - due > self.behind:  # it cannot keep real time: slow down, never burst
            self.slips += 1
            self._start, self._k, due = now, 0, now
        elif due - now > self.spin:
            time.sleep(due - now - self.spin)
        while time.perf_counter() < due:
            pass

    def done(self, latency: float) -> None:
        """The tick's step took ``latency`` [s]; count a miss where it ended after the next was due."""
        end = time.perf_counter()
        if end > self._start + (self._k + 1) * self.period:
            self.misses += 1
        self._latency[self.ticks % WINDOW] = latency
        self._k += 1
        self.ticks += 1
        if end - self._speed[-1][0] >= 1.0:
            self._speed = [*self._speed[-4:], (end, self.ticks)]

    def figures(self) -> dict[str, float | int]:
        """Achieved rate [Hz] and speed over the last seconds, latency percentiles [us], misses.

        Measured again at most every :data:`REFRESH` s (the percentiles sort the window).
        """
        now = time.perf_counter()
        if self._figures is not None and now - self._figures[0] < REFRESH:
            return self._figures[1]
        self._figures = (now, self._measure())
        return self._figures[1]

    def _measure(self) -> dict[str, float | int]:
        latency = self._latency[: min(self.ticks, WINDOW)] * 1e6
        (t0, k0), (t1, k1) = self._speed[0], self._speed[-1]
        now = time.perf_counter()
        if t1 - t0 < 0.5:  # less than half a second measured: the ticks since the start
            t0, k0, t1, k1 = self._start, self.ticks - self._k, now, self.ticks
        rate = (k1 - k0) / (t1 - t0) if t1 > t0 else 0.0
        percentiles = np.percentile(latency, [50, 99, 99.9]) if len(latency) else np.zeros(3)
        return {
            "rate_hz": round(rate, 1),
            "speed": round(rate * self.period, 3),
            "p50_us": round(float(percentiles[0]), 1),
            "p99_us": round(float(percentiles[1]), 1),
            "p999_us": round(float(percentiles[2]), 1),
            "max_us": round(float(latency.max()), 1) if len(latency) else 0.0,
            "misses": self.misses,
            "slips": self.slips,
            "ticks": self.ticks,
            "dt_us": round(self.period * 1e6, 1),
        }
