"""The anti-sway supervisor (ours, not in the papers): it watches for the modifier making things
worse and falls back, bumplessly, to a safer setting, down to no modification at all, and
returns when it is safe again. Pure and clock-free (time enters as the step length).

Levels, from most to least compensation:
  FULL    the configured modifier (self-tuning or static);
  FROZEN  self-tuning frozen, ξ relaxing to its initial values (= static);
  OFF     the modification's authority ramped to 0: the tip follows the unmodified trajectory.
The authority a ∈ [0, 1] scales the modification, x_dm' = x_d + a (x_dm − x_d), and ramps at
1/blend_s (no step in any target: bumpless both ways). At each (re)start it ramps up from 0 over
engage_s: the modification's first target (the plumb line of a tilted, accelerating deck) would
otherwise be a step of up to ~0.2 m (docs/design-notes.md §11).

Alarms (each from the stack's signals, thresholds in configs/controller.toml [supervisor]):
  saturation   an actuator's applied effort at its saturation for ``saturation_s`` in a row;
  end stop     a stroke coordinate (measured, or the optimizer's setpoint) within
               ``stroke_margin_m`` of an end it did not start at;
  sway growth  the rope's deviation from the plumb line, its amplitude over windows of
               ``sway_window_s``, growing by ``sway_growth`` for ``sway_growth_windows`` windows
               in a row above ``sway_floor_m``, or above ``sway_limit_m``;
  optimizer    the tip misses its target by more than ``optimizer_error_m`` for
               ``optimizer_error_s`` in a row (the target is out of reach);
  modification the modifier moves the tip target by more than ``modification_limit_m``;
  tracking     a stroke coordinate misses its reference (what the SMC is asked) by more than
               ``tracking_error_m`` for ``tracking_error_s`` in a row: the crane cannot follow
               what the compensation asks (0: off).
The envelope alarms (saturation, end stop, sway limit, tracking: the crane at its physical limits, where
a frozen ξ still commands the same modification) go straight to OFF; the others step one level
down, and again if still present ``escalate_s`` after the step; ``recover_s`` without alarm
steps one level up. Every transition is an Event.
Thresholds and their justification: docs/design-notes.md §7.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

ENVELOPE_ALARMS = ("saturation", "end stop", "sway limit", "tracking")  # straight to OFF


class Level(enum.IntEnum):
    FULL = 0
    FROZEN = 1
    OFF = 2


@dataclass(frozen=True)
class SupervisorConfig:
    enabled: bool
    saturation_s: float
    stroke_margin_m: float
    sway_window_s: float
    sway_growth: float
    sway_growth_windows: int
    sway_floor_m: float
    sway_limit_m: float
    optimizer_error_m: float
    optimizer_error_s: float
    modification_limit_m: float
    blend_s: float
    engage_s: float
    escalate_s: float
    recover_s: float
    tracking_error_m: float = 0.0  # 0: the tracking alarm off
    tracking_error_s: float = 1.0

    @classmethod
    def from_config(cls, cfg: dict) -> SupervisorConfig:
        return cls(**cfg)


@dataclass(frozen=True)
class Signals:
    """What the supervisor watches at one step (SI)."""

    saturated: bool  # some actuator's applied effort at its saturation
    strokes: tuple  # stroke coordinates now: ((name, value, lo, hi), ...), measured and setpoint
    sway_m: float  # horizontal deviation of the rope from the plumb line
    optimizer_error_m: float  # the optimizer's tip error after its iterations
    modification_m: float  # horizontal distance between the modified and the planned tip target
    tracking_error_m: float = 0.0  # the largest |measured − reference| of the stroke coordinates
    may_recover: bool = True  # a level may be stepped back up now (the 9-DOF stack: not in world frame)


@dataclass(frozen=True)
class Event:
    t: float
    level_from: Level
    level_to: Level
    reason: str


@dataclass(frozen=True)
class Decision:
    level: Level
    authority: float  # scale of the modification, 0..1
    tune: bool  # self-tuning allowed this step (FULL, and engaged)
    alarm: str | None  # the alarm active this step (None: none)


class Supervisor:
    def __init__(self, cfg: SupervisorConfig, tunes: bool) -> None:
        """``tunes``: the configured modifier self-tunes (else FULL and FROZEN are the same)."""
        self.cfg, self.tunes = cfg, tunes
        self.reset(0.0)

    def reset(self, t: float) -> None:
        """At a (re)start: FULL, no history; the authority ramps up from 0 over ``engage_s``."""
        self.level = Level.FULL
        self.authority = 0.0
        self._engaging = True
        self.events: list[Event] = []
        self._t_level = t
        self._t_clear = t
        self._sat_s = 0.0
        self._opt_s = 0.0
        self._trk_s = 0.0
        self._win_t = 0.0
        self._win_max = 0.0
        self._amps: list[float] = []
        self._start_ends: dict[str, tuple[bool, bool]] = {}

    def engage(self) -> None:
        """At a resume after a safe hold: the authority ramps up from 0 again over ``engage_s``
        (the modification must not step in on the held pose); level and history kept."""
        self.authority = 0.0
        self._engaging = True

    def _alarm(self, dt: float, s: Signals) -> str | None:
        c = self.cfg
        self._sat_s = self._sat_s + dt if s.saturated else 0.0
        if self._sat_s >= c.saturation_s:
            return "saturation"
        for name, v, lo, hi in s.strokes:
            start = self._start_ends.setdefault(name, (v - lo < c.stroke_margin_m, hi - v < c.stroke_margin_m))
            if (v - lo < c.stroke_margin_m and not start[0]) or (hi - v < c.stroke_margin_m and not start[1]):
                return f"end stop ({name})"
        trk = c.tracking_error_m > 0.0 and s.tracking_error_m > c.tracking_error_m
        self._trk_s = self._trk_s + dt if trk else 0.0
        if trk and self._trk_s >= c.tracking_error_s:
            return "tracking"
        self._win_max = max(self._win_max, s.sway_m)
        self._win_t += dt
        if self._win_t >= c.sway_window_s:
            self._amps = ([*self._amps, self._win_max])[-(c.sway_growth_windows + 1) :]
            self._win_t, self._win_max = 0.0, 0.0
        a = self._amps
        if s.sway_m > c.sway_limit_m:
            return "sway limit"
        if (
            len(a) == c.sway_growth_windows + 1
            and a[-1] > c.sway_floor_m
            and all(a[i + 1] > c.sway_growth * a[i] for i in range(len(a) - 1))
        ):
            return "sway growing"
        self._opt_s = self._opt_s + dt if s.optimizer_error_m > c.optimizer_error_m else 0.0
        if self._opt_s >= c.optimizer_error_s:
            return "optimizer"
        if s.modification_m > c.modification_limit_m:
            return "modification"
        return None

    def _move(self, t: float, to: Level, reason: str) -> None:
        if to == Level.FROZEN and not self.tunes:
            to = Level.OFF if self.level < to else Level.FULL  # FULL and FROZEN are the same then
        if to != self.level:
            self.events.append(Event(t, self.level, to, reason))
            self.level = to
            self._t_level = t

    def step(self, t: float, dt: float, s: Signals) -> Decision:
        """One control step at plant time ``t`` (s) of length ``dt`` (s)."""
        c = self.cfg
        if not c.enabled:
            return Decision(Level.FULL, 1.0, True, None)
        alarm = self._alarm(dt, s)
        if alarm is not None:
            self._t_clear = t
            if alarm.startswith(ENVELOPE_ALARMS) and self.level < Level.OFF:
                self._move(t, Level.OFF, alarm)
            elif self.level == Level.FULL or (self.level < Level.OFF and t - self._t_level >= c.escalate_s):
                self._move(t, Level(min(Level.OFF, self.level + 1)), alarm)
        elif (
            s.may_recover
            and self.level > Level.FULL
            and t - self._t_clear >= c.recover_s
            and t - self._t_level >= c.recover_s
        ):
            self._move(t, Level(self.level - 1), "recovered")
        target = 0.0 if self.level == Level.OFF else 1.0
        if self._engaging and target < self.authority:
            self._engaging = False  # a fallback came first: blend_s from now on
        ramp_s = c.engage_s if self._engaging else c.blend_s
        step = dt / ramp_s if ramp_s > 0 else math.inf
        self.authority = (
            min(target, self.authority + step) if target > self.authority else max(target, self.authority - step)
        )
        if self._engaging and self.authority >= 1.0:
            self._engaging = False  # engaged
        # no self-tuning while the modification engages: ξ would adapt to a partly applied one
        return Decision(self.level, self.authority, self.level == Level.FULL and not self._engaging, alarm)
