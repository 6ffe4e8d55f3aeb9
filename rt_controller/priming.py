"""When to prime the caches before a tick ([loop] prime, configs/controller.toml): timing only.

Priming (one throwaway step of the spare stack, ``AntiSwayController.keep_warm``) pays off only if it
ends before the STATE is due; a priming that overlaps the STATE's arrival delays the tick it was meant
to speed up (in HRT that can be a deadline miss). So a priming runs only when its last measured cost
fits in three quarters of the time left (``budget_ns``: at 100 Hz 2 ms with the state trigger, 3 ms
with the phase trigger; a warm priming takes 0.5-1.5 ms here); a skipped one lowers the estimate by a tenth, so
priming is tried again once the machine is quick again. The first estimate is the warm-up's slowest
step, so the loop's first ticks, the coldest, are not primed. No maths; real-time safe.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class PrimeGuard:
    def __init__(self, budget_ns: int, initial_cost_ns: int) -> None:
        self.budget_ns = int(budget_ns)
        self.cost_ns = int(initial_cost_ns)  # the last priming's wall time (or the estimate)
        self.primed = 0
        self.skipped = 0

    def run(self, prime: Callable[..., None], *args) -> bool:
        """``prime(*args)`` if its expected cost fits three quarters of the budget; True if it ran."""
        if 4 * self.cost_ns > 3 * self.budget_ns:
            self.cost_ns = self.cost_ns * 9 // 10
            self.skipped += 1
            return False
        t0 = time.monotonic_ns()
        prime(*args)
        self.cost_ns = time.monotonic_ns() - t0
        self.primed += 1
        return True

    def summary(self) -> dict:
        return {"primed": self.primed, "skipped": self.skipped, "last_cost_us": round(self.cost_ns / 1e3, 1)}
