"""The anti-sway controller as ros2_control would have it: ``update(state, period)`` is its one
real-time method; a manager (rt_controller/manager.py) or the in-process runner owns the
loop, the clock and the link, and calls it.

update(): STATE -> Measurement (adapter) -> the stack (rt_controller/stack.py) -> a safe
command: efforts clamped to the plant's limits; a non-finite result is never sent (the last
good command is repeated with the HOLD flag and counted); ``nonfinite_stop_ticks`` of them
in a row is a fault (the caller sends STOP). So is a pendulum angle (rope or sling) measured
more than ``[loop] swing_fault_rad`` from hanging (0: off): no control law of this stack holds a
load swung that far (the hook's sling towards its gimbal lock), and the safe hold comes before
the plant's state goes non-finite. No sockets, no clocks: the step length comes from the
states' plant time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

import protocol as proto

from .adapter import StateAdapter
from .delay_compensation import LoopDelay, PredictionConfig
from .models.base import CraneModel
from .outcomes import Fault
from .stack import Measurement, StackOutput
from .stacks import Stack, create_stack

log = logging.getLogger("crane-controller")

MAX_STEP_PERIODS = 20
"""After skipped or stale ticks the stack steps by the plant time that passed, in whole periods,
at most this many (its filters and rate limits then advance by the time that really passed)."""


@dataclass
class ControlUpdate:
    """What one update() decided: the command to send (or a fault), and what the stack computed."""

    efforts: np.ndarray  # clamped to the plant's limits; the last good command if non-finite
    hold: bool  # the stack failed: ``efforts`` repeats the last command (flag HOLD)
    clamped: bool  # some effort was beyond the plant's limits and was clamped
    out: StackOutput | None  # None when the stack failed
    fault: Fault | None = None  # set: do not send; stop commanding (STOP the plant)


class AntiSwayController:
    """An anti-sway stack ([stack] kind: rt_controller/stacks.py) behind one real-time method, for one
    crane model and config."""

    def __init__(
        self, model: CraneModel, cfg: dict, modifier: str | None = None, trajectory_scale: float | None = None
    ) -> None:
        """Not real-time safe (builds the stack: compiled code is loaded)."""
        self.model, self.cfg = model, cfg
        self.modifier, self.trajectory_scale = modifier, trajectory_scale
        self.adapter = StateAdapter(model)
        self.stack: Stack = create_stack(model, cfg, modifier, trajectory_scale)
        self.lim_lo, self.lim_hi = -model.saturation, model.saturation
        self.last_efforts: np.ndarray | None = None
        self.nonfinite = 0  # non-finite results suppressed (in all)
        self.clamped = 0  # commands clamped to the limits
        self._span = np.asarray(model.saturation, dtype=float)  # per actuator, for the command steps
        self._step_sq = np.zeros(model.n_act)  # Σ ((u_k − u_k−1) / saturation)², over _steps ticks
        self._steps = 0
        self._nonfinite_run = 0
        self._swing_fault = float(cfg["loop"]["swing_fault_rad"])
        self._sway_idx = np.arange(model.n_dof)[model.sway]
        self._t_prev: float | None = None
        self._spare: Stack | None = None
        self.prediction = PredictionConfig.from_config(cfg["prediction"])
        self.delay = LoopDelay(self.prediction)
        self.paced = False

    def set_operator(self, msg, age_s: float) -> None:
        """A live console's latest OPERATOR (protocol.operator.OperatorInput, or None before the first)
        and its age (s), for the stack (the 9-DOF stack drives its payload with it). Real-time safe."""
        if msg is None:
            self.stack.operator_input((0.0, 0.0, 0.0), age_s, False, 0, 0, 0.0)
        else:
            self.stack.operator_input(msg.rate, age_s, msg.enable, msg.press, msg.frame, msg.tip_override)

    def set_paced(self, paced: bool) -> None:
        """Whether the plant runs on its own clock (SRT, HRT: the loop delay is measured and
        compensated, rt_controller/delay_compensation.py) or waits for each command (NRT)."""
        self.paced = bool(paced)

    # ----------------------------------------------------------- set-up (not real-time)
    def set_limits(self, lo, hi) -> None:
        """The plant's effort limits (ACCEPT u_min, u_max)."""
        self.lim_lo, self.lim_hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self._span = np.maximum(np.maximum(-self.lim_lo, self.lim_hi), 1e-12)
        self.stack.set_saturation(np.minimum(-self.lim_lo, self.lim_hi))

    def begin(self, resuming: bool) -> None:
        """A new START: the stack restarts from the first measured state, continuing its trajectory
        (``resuming``, after a safe hold) or from the start."""
        self.stack.started = False
        self.stack.resuming = resuming
        self.delay.reset()

    def warm_up(self, m: Measurement, period: float, steps: int = 200, between=None) -> None:
        """Throwaway stack steps, so that first calls (compiled-code page faults, filter matrices)
        are not paid in the loop; the real stack steps once and is restarted at its first state.
        ``between()`` runs after each step (the manager drains the socket: 200 steps took 1.2 s in a
        container, and the READY states meanwhile overflowed its receive buffer, 55 lost)."""
        self._spare = create_stack(self.model, self.cfg, self.modifier, self.trajectory_scale)
        for k in range(steps):
            self._spare.step(Measurement(m.t + k * period, *list(vars(m).values())[1:]), period, self._warm_delay())
            if between is not None:
                between()
        self.stack.step(m, period)
        self.stack.started = False

    def keep_warm(self, st: proto.State, period: float) -> None:
        """One throwaway step of the spare stack on ``st`` (a READY state, or the loop's last one just
        before a tick: [loop] prime): code and data warm, the real stack untouched. A spare stack that
        fails is dropped (logged once); priming then stops, the loop goes on. Real-time safe."""
        if self._spare is None:
            return
        try:
            self._spare.step(self.adapter.measurement(st), period, self._warm_delay())
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            log.warning("spare stack failed at t=%.3f (%s): priming stops", st.t, exc)
            self._spare = None

    def _warm_delay(self) -> int:
        return self.prediction.max_periods if self.paced and self.prediction.enabled else 0

    # ----------------------------------------------------------- the real-time method
    def update(self, st: proto.State, period: float) -> ControlUpdate:
        """One control step on STATE ``st``; ``period`` is the nominal control period (s)."""
        prev = self._t_prev
        step_dt = (
            period
            if prev is None or not self.stack.started
            else period * min(MAX_STEP_PERIODS, max(1, round((st.t - prev) / period)))
        )
        self._t_prev = st.t
        meas = self.adapter.measurement(st)
        if self._swing_fault > 0.0:  # from hanging: the plumb line's angles at the measured arm and deck tilt
            q = np.asarray(meas.q, dtype=float)
            swing = np.abs(q[self._sway_idx] - self.model.plumb_sway(q[self.model.arm], meas.roll, meas.pitch))
            if np.any(swing > self._swing_fault):  # NaN passes: the non-finite path below counts it
                why = (
                    f"a pendulum angle {float(np.max(swing)):.2f} rad from hanging at t={st.t:.3f} s "
                    f"(limit {self._swing_fault} rad): STOP sent"
                )
                log.error("FAULT %s", why)
                u = self.last_efforts if self.last_efforts is not None else np.zeros(self.model.n_act)
                return ControlUpdate(u, True, False, None, Fault("swing", why))
        d = self.delay.observe(st.cmd_rtt_ns, period) if self.paced and self.prediction.enabled else 0
        out: StackOutput | None
        try:
            out = self.stack.step(meas, step_dt, d, period)
            u = out.efforts
            ok = bool(np.all(np.isfinite(u)))
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            log.error("stack failed at t=%.3f: %s", st.t, exc)
            out, ok, u = None, False, None
        if not ok:
            self.nonfinite += 1
            self._nonfinite_run += 1
            log.error("ALARM non-finite command at t=%.3f suppressed; holding the last command", st.t)
            u = self.last_efforts if self.last_efforts is not None else np.zeros(self.model.n_act)
            if self._nonfinite_run >= self.cfg["loop"]["nonfinite_stop_ticks"]:
                # holding a command (possibly saturated) for ever is not safe: the caller STOPs
                why = f"{self._nonfinite_run} non-finite results in a row at t={st.t:.3f} s: STOP sent"
                return ControlUpdate(u, True, False, out, Fault("nonfinite", why))
        else:
            self._nonfinite_run = 0
        assert u is not None
        uc = np.clip(u, self.lim_lo, self.lim_hi)
        clamped = bool(np.any(uc != u))
        self.clamped += clamped
        if ok and self.last_efforts is not None:
            d = (uc - self.last_efforts) / self._span
            self._step_sq += d * d
            self._steps += 1
        self.last_efforts = uc
        return ControlUpdate(uc, not ok, clamped, out)

    def command_steps(self) -> list[float]:
        """Per actuator, the RMS change of the command from one tick to the next as a fraction of
        its saturation (a relay between the limits: ~1.4; a valve-friendly command: a few 0.01)."""
        n = max(1, self._steps)
        return [round(float(v), 5) for v in np.sqrt(self._step_sq / n)]

    def repeated_at(self, st: proto.State) -> bool:
        """True if ``st`` re-sends a plant time already answered (NRT re-send, SPEC.md section 5)."""
        return self.stack.started and st.t == self._t_prev and self.last_efforts is not None
