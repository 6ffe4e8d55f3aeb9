"""[loop] prime (issue 19): one throwaway step of the spare stack just before each tick, so that
the tick runs on warm caches. It must never change what the loop commands, and a spare stack
that fails must not stop the loop."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest
from recorded_states import recorded_states

from rt_controller.config import load_controller_config
from rt_controller.controller import AntiSwayController
from rt_controller.models import create_model
from rt_controller.priming import PrimeGuard
from runner.lockstep import RunSpec

pytestmark = pytest.mark.unit

PERIOD = 0.01


@pytest.fixture(scope="module")
def model():
    return create_model("kbc7", None, dynamics="compiled")


@pytest.fixture(scope="module")
def states(model):
    """The STATEs of a 3 s self-tuning lockstep run on sea state 6 (s1-nominal)."""
    seen = recorded_states(RunSpec("s1-nominal", duration_s=3.0, engine="mujoco"), model)
    assert len(seen) >= 290
    return seen


def _controller(model, paced: bool) -> AntiSwayController:
    c = AntiSwayController(model, load_controller_config(None, {}, model="kbc7"), "selftune", None)
    c.set_limits(-model.saturation, model.saturation)
    c.set_paced(paced)
    return c


@pytest.mark.parametrize("paced", [False, True], ids=["nrt", "paced"])
def test_priming_leaves_every_command_bit_identical(model, states, paced):
    plain, primed = _controller(model, paced), _controller(model, paced)
    for c in (plain, primed):
        c.warm_up(c.adapter.measurement(states[0]), PERIOD, steps=5)
        c.begin(resuming=False)
    assert primed._spare is not None
    for prev, st in zip(states[:1] + states[:-1], states):
        primed.keep_warm(prev, PERIOD)  # the loop's last STATE, just before the tick
        a, b = plain.update(st, PERIOD), primed.update(st, PERIOD)
        assert np.array_equal(a.efforts, b.efforts) and a.hold == b.hold
    assert np.array_equal(plain.stack.modifier.xi, primed.stack.modifier.xi)


def test_a_failing_spare_stack_is_dropped_and_the_loop_goes_on(model, states, caplog):
    c = _controller(model, False)
    c.warm_up(c.adapter.measurement(states[0]), PERIOD, steps=2)
    c.begin(resuming=False)

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    c._spare.step = broken  # type: ignore[union-attr, method-assign]
    with caplog.at_level(logging.WARNING, logger="crane-controller"):
        c.keep_warm(states[0], PERIOD)
    assert c._spare is None and "priming stops" in caplog.text
    c.keep_warm(states[1], PERIOD)  # a no-op now
    assert np.all(np.isfinite(c.update(states[1], PERIOD).efforts))


def test_the_guard_primes_only_what_fits_and_tries_again_later():
    """PrimeGuard: a priming whose last cost exceeds three quarters of the time left until it is due is
    skipped, and the estimate falls by a tenth per skip, so priming resumes; the first estimate (the
    warm-up's slowest step) keeps the coldest first ticks unprimed; the time left is read when the
    priming is decided, so a late wake-up (less time left) skips one that would have fitted."""
    calls = []
    guard = PrimeGuard(initial_cost_ns=5_000_000)
    in_2ms = lambda: time.monotonic_ns() + 2_000_000
    ran = [guard.run(in_2ms(), calls.append, k) for k in range(20)]
    # 5 ms x 0.9^12 = 1.41 ms <= 3/4 of 2 ms (less the few us since in_2ms() read the clock)
    assert ran[:12] == [False] * 12 and ran[12] and calls[0] == 12
    assert guard.primed == len(calls) and guard.skipped == ran.count(False)
    assert guard.cost_ns < 1_000_000  # a cheap call: measured, not the estimate
    slow = PrimeGuard(initial_cost_ns=0)
    assert slow.run(in_2ms(), lambda: time.sleep(0.002)) and not slow.run(in_2ms(), calls.append, "x")
    assert slow.summary()["primed"] == 1 and slow.summary()["skipped"] == 1
    late = PrimeGuard(initial_cost_ns=1_000_000)  # fits 2 ms, not the 1 ms a late wake-up leaves
    assert not late.run(time.monotonic_ns() + 1_000_000, calls.append, "y")
    assert late.run(in_2ms(), calls.append, "z") and calls[-1] == "z"


def test_the_scheduler_repeats_a_deadline_at_once_then_goes_on():
    """FixedRateScheduler.again (the loop's catch-up): the next wait() returns the last deadline
    again at once, marked repeat, with no lateness and nothing skipped; the wait after it sleeps to
    the following period's deadline as if no repeat had happened."""
    import asyncio
    import time

    from rt_controller.scheduler import FixedRateScheduler

    async def run():
        period = 5_000_000
        s = FixedRateScheduler(period, 0.001, 0.0002, lambda: None)
        first = s.start_at(time.monotonic_ns() + period)
        a = await s.wait()
        assert not s.repeat_pending
        s.again()
        assert s.repeat_pending
        b = await s.wait()
        c = await s.wait()
        return first, a, b, c

    first, a, b, c = asyncio.run(run())
    assert a.deadline_ns == first and not a.repeat
    assert b.repeat and b.deadline_ns == a.deadline_ns and b.late_us == 0.0 and b.skipped == 0
    assert not c.repeat and c.deadline_ns == first + 5_000_000 and c.now_ns >= c.deadline_ns
