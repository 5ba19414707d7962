"""A clock for a process's waits that stops while the process itself did not run.

A process whose watcher thread looks every few tens of milliseconds and finds, at one look, that
seconds have passed since the last did not run meanwhile (SIGSTOP, a starved machine, a VM
paused). What it waited for could not have reached it either, so its waits must not count that
time against the others: ``StallClock.now()`` is monotonic time less the gaps found by ``look()``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

STALL_S = 0.25  # a gap between two looks longer than this: the process did not run


class StallClock:
    def __init__(self, clock: Callable[[], float] = time.monotonic, stall_s: float = STALL_S) -> None:
        self.clock = clock
        self.stall_s = stall_s
        self.offset = 0.0  # the stalls found so far, in seconds
        self.stalls: list[float] = []
        self._last_look = clock()  # a watcher that begins later excuses the time before (``excuse``)

    def now(self) -> float:
        return self.clock() - self.offset

    def look(self) -> float:
        """The watcher's look: a gap since the previous look longer than stall_s is a stall (taken
        off the clock and returned, in seconds); 0.0 otherwise."""
        now = self.clock()
        gap = now - self._last_look
        self._last_look = now
        if gap <= self.stall_s:
            return 0.0
        self.offset += gap
        self.stalls.append(gap)
        return gap

    def excuse(self) -> None:
        """The time since the last look was spent waiting on purpose (a blocking call of our own): no stall."""
        self._last_look = self.clock()

    def to_monotonic(self, t: float) -> float:
        """A time of this clock on the monotonic clock (for a wait's deadline)."""
        return t + self.offset

    def summary(self) -> dict:
        return {"count": len(self.stalls), "total_s": float(sum(self.stalls)), "max_s": float(max(self.stalls, default=0.0))}
