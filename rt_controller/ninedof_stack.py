"""The 9-DOF paper's anti-sway stack (its Fig. 3, 001_5b125b843d9ad4a2.txt), one control step at a time:

    operator rate (33)-(35) -> trajectory integrator (55) -> tip mapping (1)-(5)
      -> optimizer pass 1, limits q_max/min,1 (6)-(10): its error feeds the integrator back
      -> deck-frame (11)-(17) + world-frame (18)-(29) compensation, switched smoothly (30)-(32)
      -> optimizer pass 2, the true limits q_max/min,2 (6)-(10) + winch setpoint (7-DOF eq. (8))
      -> reference filter -> sliding mode controller (rt_controller/setpoint_tracking.py)

Each stage is its own module (their docstrings give the readings of the garbled equations); this
module only chains them. Readings of the chain, written once here:
- The payload target is x_i,payload + x_d (deck frame), x_d the integrator's output from 0. The tip
  target is x_i,tip + (x_d, y_d) horizontally and, vertically, the tip mapping's share of the
  payload's vertical step (the rest goes to the cable length l8,d): eqs. (30)-(32)'s "x_d" is
  this tip target.
- Pass 1 tracks the uncompensated tip target within the strokes less ``pass1_margin_m``; pass 2
  the compensated one within the strokes less ``pass2_margin_m`` (the paper: the true limits;
  our plant has hard end stops there, and the SMC's joint loops overshoot a setpoint held at its
  limit: a reserve, design-notes §16).
- x_tip in the world-frame terms (25), (26), (29) is pass 1's achieved tip (smooth; the measured
  tip carries the control loop's ripple).
- z_DF (17) is a factor on the cable length (deck_frame_compensation.py): l8,dm = l8,d z_DF.
- The paper's "optional digital filter" (trajectory smoother) is off: the reference filter after
  pass 2 smooths the setpoints the SMC differentiates.
- ``mode``: "selftune" adapts ξ and Υ (13)-(16); "static" holds them at their initial values;
  "off" applies no compensation (x_dm = the tip target; the paper's "no anti-sway" reference).
- Ours: the 7-DOF stack's supervisor (rt_controller/supervisor.py, [supervisor]) watches this
  stack too (saturation, end stops, sway growth, pass 2's error, the deck-frame modification) and
  scales the compensation x_dm − tip target (and z_DF − 1) by its authority, down to none; FROZEN
  freezes ξ and Υ. The world-frame part counts as compensation (it moves the tip by the ship's
  motion), not as the "modification" alarm's, which watches x_DF, y_DF only.
- Ours: ξ and Υ adapt only while S_WF = 0 (``[ninedof] adapt_frames = "deck"``; "all" the paper as
  we read it): their laws read the deck-frame error, which world frame lets grow by design.
- Ours: the 7-DOF stack's sway damper (trajectory_modifier.SwayDamper, ``[ninedof] damping_per_s``,
  ``damping_leak_s``, ``damping_limit_m``; 0 = off, shipped) adds its tip offset ȯ = c δ − o/τ from
  the rope's deviation δ from the plumb line, in both frames, scaled by the authority; not in "off".
- Ours: the winch is asked for l8,dm within the crane's l8 stroke less ``pass2_margin_m`` (the tip
  mapping's floor is l8,min / 2; a shorter rope would two-block the hook at the fall point).
- Ours: ``[ninedof] recover_in_world = false`` (shipped) bars the supervisor from stepping back up
  while S_WF > 0: a step up re-engages the world part, a jump of the tip by the whole world offset.
- Ours, off by default (tried on the hard seas, design-notes §14): ``pass2_max_rate`` limits how
  fast pass 2's setpoints move (rad/s, m/s; the error reported is then the one achieved);
  ``world_limit_m`` bounds the world-frame part (limit_world_part).
- The world-frame part comes from ``[ninedof] world_terms`` (world_frame.py WORLD_TERMS): the paper's
  terms (18)-(29), or ours, the exact hold of the tip's world position.
The Smith predictor (7-DOF stack) is shared through SetpointTracker. Pure and clock-free; real-time
safe after the first step (3×3 and small solves, the compiled tip).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from . import deck_frame
from .deck_frame_compensation import DeckFrameCompensation, DeckFrameConfig
from .frame_switch import Frame, FrameSwitch, FrameSwitchConfig
from .jib_extension_optimizer import JibExtensionConfig, JibExtensionOptimizer
from .models.base import CraneModel
from .operator_rate import AutomatedRate, RateLimiter, RateLimits, RecordedRate
from .setpoint_tracking import SetpointTracker
from .stack import Measurement, StackOutput
from .supervisor import Signals, Supervisor, SupervisorConfig
from .tip_mapping import TipMapping, TipMappingConfig
from .trajectory_integrator import TrajectoryIntegrator
from .trajectory_modifier import SwayDamper
from .world_frame import WORLD_TERMS

MODES = ("off", "static", "selftune")


def rate_source(cfg: dict):
    """The [ninedof] table's rate source: ``rate(t)`` of the run time t (s), or None for a live console."""
    src = cfg["source"]
    if src == "automated":
        return AutomatedRate()
    if src == "recorded":
        return RecordedRate(cfg["recorded_csv"])
    return None


def limit_world_part(w: np.ndarray, limit_m: float) -> np.ndarray:
    """Ours ([ninedof] world_limit_m): the world-frame part ``w`` (3, m) with its horizontal vector
    scaled back to at most ``limit_m`` and its vertical component clipped to ±``limit_m``."""
    out = np.array(w, dtype=float)
    h = math.hypot(out[0], out[1])
    if h > limit_m:
        out[:2] *= limit_m / h
    out[2] = min(max(out[2], -limit_m), limit_m)
    return out


class NineDofStack:
    """The 9-DOF paper's stack on a crane model with [θ0, d1, d2, d3] arm setpoints, a winch and a
    rope pendulum (kbc9). ``step`` is the one method a loop calls, as AntiSwayStack's."""

    def __init__(self, model: CraneModel, cfg: dict, modifier: str | None = None, scale: float | None = None) -> None:
        """``modifier``: "off", "static" or "selftune" (None: [ninedof] mode); ``scale`` multiplies the
        scripted or recorded rates (a scenario's trajectory_scale; None: 1), not a live console's."""
        self.model, self.cfg = model, cfg
        n = cfg["ninedof"]
        self.n = n
        self._mode = modifier or n["mode"]
        if self._mode not in MODES:
            raise ValueError(f"9-DOF stack: mode must be one of {MODES}, got {self._mode!r}")
        self.scale = 1.0 if scale is None else float(scale)
        self.source = rate_source(n)
        self.limits = RateLimits(tuple(n["max_rate_m_s"]), tuple(n["max_accel_m_s2"]), n["deadman_s"])
        self.opt_cfg = JibExtensionConfig(n["epsilon_2"], n["epsilon_3"], n["n_i"], n["min_iterations"])
        self.tip_cfg = TipMappingConfig(n["k1"], n["k2"], n["z_r_nominal"], n["l8_min_m"])
        lo, hi = n["xi_bounds"]
        self.deck_cfg = DeckFrameConfig(
            n["rho_per_s"], n["gamma_per_s"], (lo, hi), n["upsilon_limit_m"], n["upsilon_error_lowpass_s"]
        )
        self.switch_cfg = FrameSwitchConfig(n["ramp_s"], n["z_thresh_m"], n["automatic_switch"])
        self.base = tuple(n["base_offset_m"])
        self.world = WORLD_TERMS[n["world_terms"]](self.base)
        self._adapt_all = n["adapt_frames"] == "all"
        self._recover_in_world = bool(n["recover_in_world"])
        rate2 = np.asarray(n["pass2_max_rate"], dtype=float)
        if np.any(rate2 < 0.0):
            raise ValueError(f"[ninedof] pass2_max_rate: expected 4 rates >= 0 (0: no limit), got {list(rate2)}")
        self._rate2 = np.where(rate2 > 0.0, rate2, np.inf)
        self._rate_limited = bool(np.isfinite(self._rate2).any())
        self._world_limit = float(n["world_limit_m"])
        if self._world_limit < 0.0:
            raise ValueError(f"[ninedof] world_limit_m: expected >= 0 (0: no limit), got {self._world_limit}")
        self.damper = SwayDamper(n["damping_per_s"], n["damping_leak_s"], n["damping_limit_m"])
        s = model.strokes
        true_lo = np.array([-np.inf, s["d1"][0], s["d2"][0], s["d3"][0]])
        true_hi = np.array([np.inf, s["d1"][1], s["d2"][1], s["d3"][1]])
        m1, m2 = n["pass1_margin_m"], n["pass2_margin_m"]
        self.l8_lo, self.l8_hi = s["l8"][0] + m2, s["l8"][1] - m2  # the rope the winch is asked for
        self.lo1, self.hi1 = true_lo + m1, true_hi - m1
        self.lo2, self.hi2 = true_lo + m2, true_hi - m2
        self.optimizer = JibExtensionOptimizer(model, self.opt_cfg)
        self.tracker = SetpointTracker(model, cfg)
        self.smc = self.tracker.smc
        self.r_w = model.winch_radius
        self.started = False
        self.resuming = False
        self.supervisor = Supervisor(SupervisorConfig.from_config(cfg["supervisor"]), self._mode == "selftune")
        self.events: list = []
        self._strokes = [(k, model.dof_names.index(k), lo, hi) for k, (lo, hi) in s.items() if k in model.dof_names]
        self._opt_error = 0.0
        self._modification = 0.0
        self.live_rate = np.zeros(3)  # a live console's latest rate (m/s) and its age (s): operator_input
        self.live_age_s = math.inf
        self.live_tip = 0.0  # z_O (m/s)
        self._press = 0  # the console's frame-button presses seen
        self._frame_asked: Frame | None = None  # a press not yet applied (before the first step)
        self.t0: float | None = None

    @property
    def mode(self) -> str:
        return self._mode

    def set_saturation(self, sat) -> None:
        """The plant's effort limits (ACCEPT's, per actuator): the saturation alarm and the predictor use them."""
        self.tracker.saturation = np.asarray(sat, dtype=float)

    def operator_input(self, rate, age_s: float, enable: bool, press: int, frame: int, tip_override: float) -> None:
        """The live console's latest input (SPEC.md 11), handed over by the loop before ``step``:
        ``rate`` (3, m/s, deck frame), its age (s; the dead-man rule), the dead-man switch, the
        frame-button press count and the frame of the last press (1 deck, 2 world), z_O (m/s)."""
        self.live_rate = np.asarray(rate, dtype=float) if enable else np.zeros(3)
        self.live_age_s = float(age_s)
        self.live_tip = float(tip_override) if enable else 0.0
        if press != self._press and frame in (1, 2):
            self._press = press
            self._frame_asked = Frame.DECK if frame == 1 else Frame.WORLD

    def operator_state(self) -> tuple[int, bool]:
        """(the frame asked for: 1 deck, 2 world; the dead-man rule applying now), for the console."""
        if not self.started:
            return 1, False
        return (2 if self.switch.frame is Frame.WORLD else 1), self.limiter.deadman

    @property
    def ref(self):
        return self.tracker.ref

    def reset(self, m: Measurement) -> None:
        """Start at the measured configuration: x_d = 0, the payload and tip where they are, deck frame."""
        model = self.model
        q = np.asarray(m.q, dtype=float)
        self.t0 = m.t
        tip, payload, l8 = model.feedback(q, m.roll, m.pitch)
        self.tip0, self.payload0 = np.array(tip, dtype=float), np.array(payload, dtype=float)
        self.limiter = RateLimiter(self.limits)
        self.integrator = TrajectoryIntegrator((0.0, 0.0, 0.0), self.n["epsilon_1"])
        self.tip_map = TipMapping(self.tip_cfg, 0.5 * sum(model.strokes["d1"]), float(np.diff(model.strokes["d1"])[0]))
        self.deck = DeckFrameCompensation(self.deck_cfg, tuple(self.n["xi_initial"]))
        self.switch = FrameSwitch(self.switch_cfg, Frame.DECK)
        self.damper.reset()
        self.xd_prev = np.zeros(3)
        self.tip_z_d = float(tip[2])
        self.l8_d = float(l8)
        x = np.clip(q[model.arm], self.lo2, self.hi2)
        self.x1, self.x2 = x.copy(), x.copy()
        self.err1 = 0.0
        q_d0 = q.copy()
        q_d0[model.sway] = model.sway_rest
        self.tracker.start(q_d0)
        self.supervisor.reset(m.t)
        self.started = True

    def resume(self, m: Measurement) -> None:
        """After a safe hold: the trajectory keeps its state, the setpoints restart where the crane is."""
        model = self.model
        q = np.asarray(m.q, dtype=float)
        x = np.clip(q[model.arm], self.lo2, self.hi2)
        self.x1, self.x2 = x.copy(), x.copy()
        q_d0 = q.copy()
        q_d0[model.sway] = model.sway_rest
        self.tracker.start(q_d0)
        self.damper.reset()
        self.supervisor.engage()
        self.started = True

    def step(self, m: Measurement, dt: float, delay_periods: int = 0, period_s: float | None = None) -> StackOutput:
        """One control step of length ``dt`` (s) on measurement ``m``: the efforts to command."""
        if not self.started:
            if self.t0 is not None and self.resuming:
                self.resume(m)
            else:
                self.reset(m)
        model = self.model
        q = np.asarray(m.q, dtype=float)
        t_run = m.t - (self.t0 or 0.0)
        # operator rate (33)-(35), limited; the dead-man rule for a live console
        if self.source is not None:
            raw, age = self.source.rate(t_run) * self.scale, 0.0
        else:
            raw, age = self.live_rate, self.live_age_s  # the operator's own rate: no scenario scale
        rate = self.limiter.step(raw, dt, age)
        if self._frame_asked is not None:  # the operator's button (section 3.2.3, manual control)
            self.switch.request(self._frame_asked)
            self._frame_asked = None
        # (55): x_d, held back while pass 1's last error is at least ε1
        xd = self.integrator.step(rate, dt, self.err1)
        dz = float(xd[2] - self.xd_prev[2])
        self.xd_prev = xd
        # (1)-(5): the payload's vertical step split between tip and cable
        tip_o = self.live_tip if self.source is None and not self.limiter.deadman else 0.0
        ts = self.tip_map.step(dz / dt, dt, float(self.x2[1]), self.l8_d, tip_o)
        self.tip_z_d += ts.dz_tip
        self.l8_d += ts.dl8
        target = np.array([self.tip0[0] + xd[0], self.tip0[1] + xd[1], self.tip_z_d])
        # pass 1 (6)-(10) within q_max/min,1: its error limits the trajectory's growth
        r1 = self.optimizer.solve(self.x1, target, self.lo1, self.hi1, m.roll, m.pitch)
        self.x1, self.err1 = r1.x, r1.error_m
        # compensation (11)-(32), scaled by the supervisor's authority
        tip, payload, l8 = model.feedback(q, m.roll, m.pitch)
        payload_desired = self.payload0 + xd
        up = deck_frame.gravity_up(m.roll, m.pitch)
        sway = (payload - tip)[:2] + (l8 + model.payload_below_hook) * np.asarray(up)[:2]
        dec = self.supervisor.step(m.t, dt, self._signals(q, m, sway))
        if self._mode == "off":  # none applied; S_WF still follows the frame asked for (the sections)
            strength = self.switch.advance(dt, np.zeros(3), float(payload_desired[2]))
            x_dm, l8_dm = target, self.l8_d
        else:
            err = payload[:2] - payload_desired[:2]
            rope = l8 + model.payload_below_hook
            tune = self._mode == "selftune" and dec.tune and (self._adapt_all or self.switch.strength == 0.0)
            df = self.deck.step(dt, m.roll, m.pitch, rope, err, tune=tune)
            wf_part = self.world.part(self.switch, dt, m, r1.tip, target, float(payload_desired[2]))
            if self._world_limit > 0.0:
                wf_part = limit_world_part(wf_part, self._world_limit)
            strength = self.switch.strength
            a = dec.authority
            ad = a * self.world.deck_weight(strength)
            self._modification = math.hypot(df.x_df, df.y_df) * ad
            if a > 0.0:
                o = self.damper.step(dt, sway)
            else:  # out of authority: it starts again from rest
                self.damper.reset()
                o = self.damper.o
            x_dm = target + ad * np.array([df.x_df, df.y_df, 0.0]) + a * wf_part + a * np.array([o[0], o[1], 0.0])
            l8_dm = self.l8_d * (1.0 + ad * (df.cable_factor - 1.0))
        l8_dm = min(max(l8_dm, self.l8_lo), self.l8_hi)  # ours: never the hook into the fall point (two-block)
        # pass 2 (6)-(10) within q_max/min,2, and the winch angle for l8,dm (7-DOF eq. (8))
        r2 = self.optimizer.solve(self.x2, x_dm, self.lo2, self.hi2, m.roll, m.pitch)
        if self._rate_limited:  # ours: rate-limited setpoints; the error is the one achieved
            step = self._rate2 * dt
            x = np.clip(r2.x, self.x2 - step, self.x2 + step)
            tip2 = model.tip_jacobian(x, m.roll, m.pitch)[0]
            r2 = replace(r2, x=x, tip=np.asarray(tip2, dtype=float), error_m=float(np.linalg.norm(tip2 - x_dm)))
        self.x2, self._opt_error = r2.x, r2.error_m
        _, _, l_c = model.tip_jacobian(r2.x, m.roll, m.pitch)
        raw_q = np.empty(model.n_dof)
        raw_q[model.arm] = r2.x
        raw_q[model.winch] = (l8_dm + float(l_c)) / self.r_w
        raw_q[model.sway] = model.plumb_sway(r2.x, m.roll, m.pitch)
        efforts, ref = self.tracker.step(m, q, raw_q, dt, delay_periods, period_s)
        xi = np.array([self.deck.xi[0], self.deck.xi[1], self.deck.upsilon[0], self.deck.upsilon[1]])
        new = tuple(self.supervisor.events[len(self.events) :])
        self.events.extend(new)
        return StackOutput(
            efforts,
            ref[0],
            np.concatenate([target, [self.l8_d]]),
            np.concatenate([x_dm, [l8_dm]]),
            xi,
            payload_desired,
            payload,
            r2.error_m,
            l8,
            int(dec.level),
            dec.authority,
            new,
            world_strength=strength,
        )

    def _signals(self, q: np.ndarray, m: Measurement, sway: np.ndarray) -> Signals:
        """The supervisor's inputs (as the 7-DOF stack's): saturation, strokes measured and set, the
        rope's deviation from the plumb line, pass 2's error, the deck-frame modification, and the
        strokes' largest miss of the reference the SMC was last asked to follow."""
        sat = bool(np.any(np.abs(m.f_applied) >= 0.98 * self.tracker.saturation))
        strokes = []
        trk = 0.0
        ref = self.tracker.ref
        for name, i, lo, hi in self._strokes:
            strokes.append((name, float(q[i]), lo, hi))
            strokes.append((name + " setpoint", float(self.x2[i]), lo, hi))
            if ref is not None:
                trk = max(trk, abs(float(q[i]) - float(ref.x[i])))
        sway_m = float(np.hypot(sway[0], sway[1]))
        may_recover = self._recover_in_world or self.switch.strength == 0.0
        return Signals(sat, tuple(strokes), sway_m, self._opt_error, self._modification, trk, may_recover)
