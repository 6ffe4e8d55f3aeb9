"""Timing only: absolute deadlines on CLOCK_MONOTONIC, a precise wake-up, overruns skipped.

The wake-up sleeps in the event loop (uvloop: 1 ms timer resolution) until ``spin_margin_s``
before the deadline, then in the kernel (time.sleep, ~0.1 ms) until ``fine_spin_s`` before
it, then spins, calling ``drain`` so that datagrams arriving meanwhile are read at once
(``../shared/notes/measured-here.md``: sleep-then-spin measured best here). Every tick passes
through the event loop once, so the session channel is served even at 1 kHz. On an overrun
the missed cycles are skipped and counted, never caught up in a burst (ros2_control's
controller manager does the same); ``again`` repeats one deadline at once, for a loop catching up a
STATE backlog within its period. No maths, no I/O of its own.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass

PHASE_STEP_LIMIT_NS = 500_000
"""Largest correction of the phase lock per tick (0.5 ms): a late state pulls the deadlines
later slowly (10% of the error per tick), which also follows clock drift between hosts."""


@dataclass(frozen=True)
class Tick:
    deadline_ns: int  # the deadline this tick was scheduled for (after skipping)
    now_ns: int  # when the wait ended
    late_us: float  # now - the deadline it woke for (before skipping), µs
    skipped: int  # whole periods skipped (an overrun); 0 normally
    repeat: bool = False  # this period's deadline again, at once (FixedRateScheduler.again)


class FixedRateScheduler:
    def __init__(self, period_ns: int, spin_margin_s: float, fine_spin_s: float, drain: Callable[[], None]) -> None:
        self.period_ns = period_ns
        self.margin = spin_margin_s
        self.fine = min(fine_spin_s, 0.5 * period_ns / 1e9)
        self.drain = drain
        self.deadline = 0
        self._again = False

    def start_at(self, first_deadline_ns: int) -> int:
        """Schedule the first tick; a deadline already past rolls on to the next period to come."""
        now = time.monotonic_ns()
        d = first_deadline_ns
        if d <= now:
            d += ((now - d) // self.period_ns + 1) * self.period_ns
        self.deadline = d
        return d

    async def sleep_until(self, t_ns: int) -> None:
        """Sleep in the event loop until about ``t_ns`` (CLOCK_MONOTONIC; 1 ms timers), draining
        UDP after; at once if it is past. Moves no deadline."""
        wait = (t_ns - time.monotonic_ns()) / 1e9
        if wait > 0:
            await asyncio.sleep(wait)
        self.drain()

    def again(self) -> None:
        """The next ``wait()`` returns the last tick's deadline again, at once, as a repeat (no
        lateness): the loop catches up a STATE backlog within one period instead of staying one
        STATE behind."""
        self._again = True

    @property
    def repeat_pending(self) -> bool:
        """``again`` was called: the next ``wait`` returns at once."""
        return self._again

    async def wait(self) -> Tick:
        """Sleep until the next deadline (see the module docstring); then advance it by one period."""
        if self._again:
            self._again = False
            await asyncio.sleep(0)  # serve the session channel
            self.drain()
            return Tick(self.deadline - self.period_ns, time.monotonic_ns(), 0.0, 0, repeat=True)
        deadline = self.deadline
        wait = (deadline - time.monotonic_ns()) / 1e9 - self.margin
        if wait > 0:
            await asyncio.sleep(wait)  # coarse: the event loop (1 ms timers)
        else:
            await asyncio.sleep(0)  # serve the session channel every tick
        self.drain()
        fine = (deadline - time.monotonic_ns()) / 1e9 - self.fine
        if fine > 0:
            time.sleep(fine)  # fine: the kernel's timer (~0.1 ms), CPU free
        while True:  # spin to the deadline, draining UDP
            self.drain()
            now = time.monotonic_ns()
            if now >= deadline:
                break
        late_us = (now - deadline) / 1e3
        skipped = 0
        if now - deadline > self.period_ns:  # overrun: skip, no burst catch-up
            skipped = (now - deadline) // self.period_ns
            deadline += skipped * self.period_ns
        self.deadline = deadline + self.period_ns
        return Tick(deadline, now, late_us, skipped)

    def correct(self, phase_err_ns: int) -> None:
        """Move the next deadlines by a tenth of ``phase_err_ns`` (bounded): the phase lock."""
        self.deadline -= max(-PHASE_STEP_LIMIT_NS, min(PHASE_STEP_LIMIT_NS, phase_err_ns // 10))
