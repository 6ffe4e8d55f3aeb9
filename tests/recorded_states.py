"""The STATEs a controller answered in an in-process lockstep run (runner/lockstep.py), for tests
that replay them into a controller of their own."""

from __future__ import annotations

from rt_controller.controller import AntiSwayController
from runner.lockstep import RunSpec, run_lockstep


def recorded_states(spec: RunSpec, model) -> list:
    """Run ``spec`` with ``model`` and return every STATE its controller's update() was given (the
    run must end without error)."""
    seen = []
    original = AntiSwayController.update

    def recording(self, st, period):
        seen.append(st)
        return original(self, st, period)

    AntiSwayController.update = recording  # type: ignore[method-assign]
    try:
        res = run_lockstep(spec, model=model)
    finally:
        AntiSwayController.update = original  # type: ignore[method-assign]
    assert res.error is None, res.error
    return seen
