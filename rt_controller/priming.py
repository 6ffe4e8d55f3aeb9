"""When to prime the caches before a tick ([loop] prime, configs/controller.toml): timing only.

Priming (one throwaway step of the spare stack, ``AntiSwayController.keep_warm``) pays off only if it
ends before the STATE is due; a priming that overlaps the STATE's arrival delays the tick it was meant
to speed up (in HRT that can be a deadline miss; with the state trigger a STATE read after a
priming that overran its arrival counts as late). So a priming runs only when its last measured cost
fits in three quarters of the time left until ``due_ns``, read when it is decided: a wake-up that
came late leaves less (at 100 Hz at most 3 ms with either trigger;
a warm priming takes 0.5-1.5 ms here). A skipped one lowers the estimate by a tenth, so priming is
tried again once the machine is quick again. The first estimate is the warm-up's slowest
step, so the loop's first ticks, the coldest, are not primed. No maths; real-time safe.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class PrimeGuard:
    def __init__(self, initial_cost_ns: int) -> None:
        self.cost_ns = int(initial_cost_ns)  # the last priming's wall time (or the estimate)
        self.primed = 0
        self.skipped = 0

    def run(self, due_ns: int, prime: Callable[..., None], *args) -> bool:
        """``prime(*args)`` if its expected cost fits three quarters of the time left until ``due_ns``
        (CLOCK_MONOTONIC, ns: the STATE's expected arrival or the deadline); True if it ran."""
        t0 = time.monotonic_ns()
        if 4 * self.cost_ns > 3 * (due_ns - t0):
            self.cost_ns = self.cost_ns * 9 // 10
            self.skipped += 1
            return False
        prime(*args)
        self.cost_ns = time.monotonic_ns() - t0
        self.primed += 1
        return True

    def summary(self) -> dict:
        return {"primed": self.primed, "skipped": self.skipped, "last_cost_us": round(self.cost_ns / 1e3, 1)}
