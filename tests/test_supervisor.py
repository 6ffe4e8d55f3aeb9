"""The anti-sway supervisor (rt_controller/supervisor.py) on synthetic signals: quiet when all is
well, each alarm fires on its own condition, fallbacks and returns are bumpless ramps, escalation
and recovery follow their timers, and a static modifier has no FROZEN level."""

from __future__ import annotations

import dataclasses
import math

import pytest

from rt_controller.config import load_controller_config
from rt_controller.supervisor import Level, Signals, Supervisor, SupervisorConfig

SHIPPED = SupervisorConfig.from_config(load_controller_config()["supervisor"])
DT = 0.01
CFG = dataclasses.replace(SHIPPED, engage_s=DT)  # the alarm tests start engaged (full authority after one step)
STROKES = (("d1", 0.5, 0.0, 2.0), ("d3", 0.0, 0.0, 1.5))  # d3 starts at its lower end (as the crane does)


def quiet(**kw) -> Signals:
    base = dict(saturated=False, strokes=STROKES, sway_m=0.05, optimizer_error_m=0.0, modification_m=0.2)
    base.update(kw)
    return Signals(**base)


def run(sup: Supervisor, seconds: float, t0: float = 0.0, make=lambda t: quiet()):
    decs = []
    for k in range(round(seconds / DT)):
        t = t0 + k * DT
        decs.append(sup.step(t, DT, make(t)))
    return decs


def test_quiet_signals_keep_full_authority():
    sup = Supervisor(CFG, tunes=True)
    decs = run(sup, 60.0)
    assert all(d.level == Level.FULL and d.authority == 1.0 and d.tune and d.alarm is None for d in decs)
    assert sup.events == []


def test_authority_ramps_in_at_each_start():
    """At a (re)start the modification engages over engage_s, from 0 (no step of the tip target
    at the start: the plumb line of a tilted, accelerating deck moved it by up to ~0.2 m at once
    and saturated Table 5's x1.2 crane into its end stops); FULL all the while, tuning once engaged."""
    assert SHIPPED.engage_s > 1.0
    for start in (0.0, 40.0):
        sup = Supervisor(SHIPPED, tunes=True)
        sup.reset(start)
        decs = run(sup, SHIPPED.engage_s + 1.0, start)
        a = [d.authority for d in decs]
        assert a[0] <= DT / SHIPPED.engage_s + 1e-12 and a[-1] == 1.0
        assert all(0.0 <= y - x <= DT / SHIPPED.engage_s + 1e-12 for x, y in zip(a, a[1:]))  # a monotone ramp
        k = next(i for i, v in enumerate(a) if v == 1.0)
        assert (k + 1) * DT == pytest.approx(SHIPPED.engage_s, abs=2 * DT)
        assert all(d.level == Level.FULL for d in decs) and sup.events == []
        # no self-tuning until engaged (ξ would adapt to a partly applied modification), then tuning
        assert all(not d.tune for d in decs[:k]) and all(d.tune for d in decs[k + 1 :])
    sup = Supervisor(SHIPPED, tunes=True)  # an envelope alarm while engaging: back down at 1/blend_s
    decs = run(sup, 2.0) + run(sup, SHIPPED.blend_s, 2.0, lambda t: quiet(saturated=True))
    a = [d.authority for d in decs]
    top = max(a)
    assert 0.0 < top < 1.0 and decs[-1].level == Level.OFF and a[-1] == 0.0
    i = a.index(top)
    assert all(0.0 <= x - y <= DT / SHIPPED.blend_s + 1e-12 for x, y in zip(a[i:], a[i + 1 :]))


def test_saturation_alarm_needs_its_duration():
    sup = Supervisor(CFG, tunes=True)
    decs = run(sup, 0.9 * CFG.saturation_s, make=lambda t: quiet(saturated=True))
    assert all(d.level == Level.FULL for d in decs)  # short saturations are normal
    sup = Supervisor(CFG, tunes=True)
    decs = run(sup, CFG.saturation_s + 0.1, make=lambda t: quiet(saturated=True))
    assert decs[-1].level == Level.OFF and sup.events[0].reason == "saturation"
    assert not decs[-1].tune


def test_end_stop_alarm_only_for_an_end_not_started_at():
    sup = Supervisor(CFG, tunes=True)
    run(sup, 5.0)  # d3 at its lower end all along: no alarm
    assert sup.level == Level.FULL
    d1_near = (("d1", 1.99, 0.0, 2.0), ("d3", 0.0, 0.0, 1.5))
    run(sup, 0.1, 5.0, lambda t: quiet(strokes=d1_near))
    assert sup.level == Level.OFF and sup.events[-1].reason == "end stop (d1)"


def test_tracking_alarm_needs_its_duration_and_is_off_at_zero():
    """Ours, [supervisor] tracking_error_m (0, off, in both shipped files; design-notes §14): a stroke
    missing its reference by more than the threshold for tracking_error_s in a row goes to OFF."""
    assert SHIPPED.tracking_error_m == 0.0
    cfg = dataclasses.replace(CFG, tracking_error_m=0.25, tracking_error_s=1.0)
    sup = Supervisor(cfg, tunes=True)
    run(sup, 0.9, 0.0, lambda t: quiet(tracking_error_m=0.3))  # not yet a second in a row
    run(sup, 0.2, 0.9, lambda t: quiet(tracking_error_m=0.1))
    run(sup, 0.9, 1.1, lambda t: quiet(tracking_error_m=0.3))
    assert sup.level == Level.FULL
    run(sup, 0.2, 2.0, lambda t: quiet(tracking_error_m=0.3))
    assert sup.level == Level.OFF and sup.events[-1].reason == "tracking"
    off = Supervisor(CFG, tunes=True)  # the shipped 0: off
    run(off, 5.0, 0.0, lambda t: quiet(tracking_error_m=5.0))
    assert off.level == Level.FULL


def test_growing_sway_fires_a_single_swing_does_not():
    w = CFG.sway_window_s
    grow = lambda t: quiet(sway_m=0.1 * 1.5 ** (t / w) * abs(math.sin(2.0 * t)))  # +50% per window
    sup = Supervisor(CFG, tunes=True)
    run(sup, w * (CFG.sway_growth_windows + 4), make=grow)
    assert sup.events and sup.events[0].reason == "sway growing"
    # one pulse-driven swing (scenario 2's 5 kN): a jump, then decay -> no alarm
    pulse = lambda t: quiet(sway_m=(1.4 * math.exp(-(t - 20.0) / 15.0) if t > 20.0 else 0.05) * abs(math.sin(2 * t)))
    sup = Supervisor(CFG, tunes=True)
    run(sup, 80.0, make=pulse)
    assert sup.events == []


def test_fallback_and_return_are_ramps_and_follow_the_timers():
    sup = Supervisor(CFG, tunes=True)
    bad = lambda t: quiet(modification_m=CFG.modification_limit_m + 1.0)
    decs = run(sup, CFG.escalate_s + 1.0, make=bad)  # FULL -> FROZEN at once, OFF after escalate_s
    assert [e.level_to for e in sup.events] == [Level.FROZEN, Level.OFF]
    assert sup.events[1].t - sup.events[0].t == pytest.approx(CFG.escalate_s, abs=2 * DT)
    a = [d.authority for d in decs]
    steps = [abs(y - x) for x, y in zip(a, a[1:])]
    assert max(steps) <= DT / CFG.blend_s + 1e-12  # never a step: a ramp at 1/blend_s
    decs = run(sup, CFG.blend_s + 0.5, decs and len(decs) * DT, make=bad)
    assert decs[-1].authority == 0.0 and decs[-1].level == Level.OFF
    t = (len(decs) + round((CFG.escalate_s + 1.0) / DT)) * DT
    decs = run(sup, 2 * CFG.recover_s + CFG.blend_s + 1.0, t)  # all well again: OFF -> FROZEN -> FULL
    assert [e.level_to for e in sup.events[2:]] == [Level.FROZEN, Level.FULL]
    assert sup.events[2].t - t == pytest.approx(CFG.recover_s, abs=2 * DT)
    assert decs[-1].authority == 1.0 and decs[-1].tune
    a = [d.authority for d in decs]
    assert max(abs(y - x) for x, y in zip(a, a[1:])) <= DT / CFG.blend_s + 1e-12


def test_envelope_alarms_go_straight_to_off():
    """At the crane's limits a frozen ξ still commands the same modification: saturation, an end
    stop or the sway limit take the authority away at once (ramped), without a FROZEN step."""
    d2 = lambda v: {"strokes": (("d2", v, 0.0, 0.6),)}
    for start, near in (
        ({}, dict(saturated=True)),
        ({}, dict(sway_m=CFG.sway_limit_m + 0.1)),
        (d2(0.3), d2(0.6 - CFG.stroke_margin_m / 2)),  # d2 starts mid-stroke, then nears its upper end
    ):
        sup = Supervisor(CFG, tunes=True)
        run(sup, 1.0, make=lambda t, start=start: quiet(**start))
        run(sup, CFG.saturation_s + 0.2, 1.0, make=lambda t, near=near: quiet(**near))
        assert [e.level_to for e in sup.events] == [Level.OFF], (near, sup.events)


def test_static_modifier_has_no_frozen_level():
    sup = Supervisor(CFG, tunes=False)
    run(sup, 0.2, make=lambda t: quiet(optimizer_error_m=10.0, modification_m=10.0))
    assert [e.level_to for e in sup.events] == [Level.OFF]


def test_disabled_supervisor_never_acts():
    off = SupervisorConfig(**{**CFG.__dict__, "enabled": False})
    sup = Supervisor(off, tunes=True)
    decs = run(sup, 10.0, make=lambda t: quiet(saturated=True, sway_m=10.0))
    assert all(d.authority == 1.0 and d.level == Level.FULL for d in decs)


def test_no_step_back_up_while_recovery_is_barred():
    """``may_recover`` False (the 9-DOF stack in world frame with ``[ninedof] recover_in_world =
    false``) holds a fallen level however long the signals stay quiet; True lets it recover."""
    sup = Supervisor(CFG, tunes=False)
    run(sup, 0.2, make=lambda t: quiet(modification_m=CFG.modification_limit_m + 1.0))
    assert [e.level_to for e in sup.events] == [Level.OFF]
    run(sup, 2 * CFG.recover_s, 0.2, make=lambda t: quiet(may_recover=False))
    assert sup.level == Level.OFF and len(sup.events) == 1
    t = 0.2 + 2 * CFG.recover_s
    run(sup, 0.5, t)  # the quiet time already served counts: recovery at the first allowed tick
    assert [e.level_to for e in sup.events] == [Level.OFF, Level.FULL]
