"""The SMC's commands against what a valve could follow (rt_controller/smc.py, design-notes §15).

With Table 8's boundary layers at 100 Hz (the family variant ``table8``) the commands jump between
the actuators' limits from one tick to the next (a relay: Φβ = 1e4 for s2, and s1 loops of 364-481
/s on the light rows); the shipped layers, sized to loop rates of 10 /s and 50 /s, hold the crane as
well with commands that change by a small fraction of their range per tick. Both measured, in
process, on the same ship, by the controller's own ``command_step_rms`` (summary.json)."""

from __future__ import annotations

import pytest

from kbc_config import read_toml, resolve
from runner.lockstep import RunSpec, run_lockstep

pytestmark = pytest.mark.unit


def _table8() -> dict:
    return read_toml(resolve("seas/family.toml"))["variants"]["table8"]


@pytest.mark.parametrize("scenario", ["level-hold", "s1-nominal"])
def test_table8_layers_command_a_relay_and_the_shipped_ones_do_not(scenario):
    runs = {}
    for name, ov in (("table8", _table8()), ("shipped", {})):
        r = run_lockstep(RunSpec(scenario, duration_s=15.0, engine="mujoco", controller_overrides=ov))
        assert r.error is None, (name, r.error)
        runs[name] = r
    steps = {k: max(r.details["command_step_rms"]) for k, r in runs.items()}
    clamped = {k: r.clamped_commands / r.ticks for k, r in runs.items()}
    assert steps["table8"] > 0.5, (steps, clamped)  # the relay, measured: half the range per tick or more
    assert steps["shipped"] < 0.2 and clamped["shipped"] <= clamped["table8"], (steps, clamped)
    for axis in ("x", "y", "z"):  # and the payload is held as well (within 25 % or 5 mm)
        a, b = runs["table8"].rmse_m[axis], runs["shipped"].rmse_m[axis]
        assert b <= max(1.25 * a, a + 0.005), (axis, runs["table8"].rmse_m, runs["shipped"].rmse_m)
