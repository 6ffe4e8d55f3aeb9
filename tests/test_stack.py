"""The assembled anti-sway stack (rt_controller/stack.py) around (re)starts, without sockets:
no jerk impulse from the reference filter, and a resume after a safe hold that starts at the
held pose (no setpoint step) and rejoins the planned path."""

from __future__ import annotations

import numpy as np
import pytest

from rt_controller.config import load_controller_config
from rt_controller.reference_filter import ReferenceFilter
from rt_controller.stack import AntiSwayStack, Measurement

pytestmark = pytest.mark.unit


def _at_rest(model, t: float, q) -> Measurement:
    q = np.asarray(q, dtype=float)
    return Measurement(t, q, np.zeros(7), model.holding_efforts(q), 0.0, 0.0, 0.0, 0.0)


def test_reference_filter_first_step_has_no_jerk_impulse():
    """A filter started at x0 and fed r != x0 (a resume onto a moved setpoint) must not report
    the finite difference (r - x0)/dt as input rate: its jerk stays at the filter's own scale
    w^3 |r - x0|, not w^2 |r - x0| / dt."""
    w, dt, step = 30.0, 0.001, 0.5  # 1 kHz: the impulse is 33x the scale
    f = ReferenceFilter(w, 1.0, np.zeros(3))
    _x, _v, _a, jerk = f.step(np.full(3, step), dt)
    assert np.all(np.abs(jerk) <= 2 * w**3 * step), jerk
    assert np.all(np.abs(jerk) < 0.1 * w**2 * step / dt)  # what the impulse was
    _x, _v, _a, jerk2 = f.step(np.full(3, step), dt)  # later steps: held input, smooth
    assert np.all(np.abs(jerk2) <= 2 * w**3 * step)


def test_resume_starts_at_the_held_pose_and_rejoins_the_plan(crane_model):
    """After a safe hold during which the crane moved off its path, the desired tip and cable
    length start exactly at the measured pose and return to the planned trajectory over
    [reference] resume_blend_s; the first command is near the holding efforts, not a
    saturated jolt (the plant hands the brakes' load to the actuators on release)."""
    cfg = load_controller_config()
    stack = AntiSwayStack(crane_model, cfg, "static")
    q0 = crane_model.initial_q()
    dt = 0.01
    for k in range(300):  # 3 s of the trajectory, crane at rest
        stack.step(_at_rest(crane_model, k * dt, q0), dt)
    planned = stack._planned(3.0)
    held = q0.copy()
    held[1:5] += (0.15, -0.2, 0.1, -1.0)  # the hold moved boom, jib, extension, winch
    stack.started, stack.resuming = False, True
    out = stack.step(_at_rest(crane_model, 3.0, held), dt)
    tip, _payload, l8 = crane_model.dyn.kin7(held, 0.0, 0.0)
    assert np.allclose(out.x_d, np.concatenate([tip, [l8]]), atol=1e-9)  # no step in any setpoint
    assert np.linalg.norm(out.x_d - planned) > 0.1  # and the pose really moved
    sat = np.array(crane_model.p.act_saturation)
    assert np.all(np.abs(out.efforts) < sat), out.efforts
    T = cfg["reference"]["resume_blend_s"]
    out = stack.step(_at_rest(crane_model, 3.0 + 15 * T, held), dt)
    assert np.allclose(out.x_d, stack._planned(3.0 + 15 * T), atol=1e-4)  # back on the plan


@pytest.mark.parametrize("rate,layer_period,bound", [(100.0, 0.0, 0.02), (1000.0, 0.0, 0.003), (1000.0, 0.01, 0.001)])
def test_stack_tracks_the_moving_trajectory_at_100_hz_and_1_khz(crane_model, rate, layer_period, bound):
    """Lockstep in one process (the twin on a level deck, the stack at ``rate``), the
    trajectory moving (eqs. (97)-(99), scale 1), modifier off, 3 s: the boom, jib and
    extension follow their filtered setpoints: within 2 cm at 100 Hz (measured 3.2 mm), 3 mm at 1 kHz
    with the shipped boundary layers (measured 2.5 mm: their loops are 10 /s and 50 /s at any rate)
    and 1 mm with the layers scaled to the period ([smc] layer_period_s = 0.01: 0.25 mm; design-notes
    §15). With App. E's 1 mm stop fixed instead of scaled with dt, the 1 kHz reference became a
    staircase and the boom fell 0.25 m behind in 3 s."""
    from twins import pybullet_twin

    from plant_server.ship_motion import LevelDeck

    cfg = load_controller_config(overrides={"smc": {"layer_period_s": layer_period}})
    stack = AntiSwayStack(crane_model, cfg, "off", 1.0)
    tw = pybullet_twin(ship=LevelDeck())
    sat = np.array(crane_model.p.act_saturation)
    q0 = crane_model.initial_q()
    worst = 0.0
    try:
        tw.reset(q0, efforts=crane_model.holding_efforts(q0))
        dt = 1.0 / rate
        n = max(1, round(dt / tw.dt))
        for k in range(int(3.0 * rate)):
            s = tw.state()
            out = stack.step(Measurement(s.t, s.q, s.qd, s.f_applied, 0.0, 0.0, 0.0, 0.0), dt)
            tw.command(np.clip(out.efforts, -sat, sat))
            for _ in range(n):
                tw.step()
            if s.t > 0.5:
                worst = max(worst, float(np.max(np.abs(s.q[1:4] - out.q_d[1:4]))))
    finally:
        tw.close()
    assert worst < bound, worst
