"""The anti-sway stack of the 7-DOF paper (Fig. 8), one control step at a time.

    desired trajectory (97)-(99) -> trajectory modifier (63)-(78) -> Gauss-Newton optimizer
    (79)-(86) + winch setpoint (8) -> reference filter -> sliding mode controller (90)-(96)

A function of measurements and its own state only (no sockets, no clocks): the same code
runs in NRT, SRT, HRT and in tests. Time enters as the measurement's simulation time.
The reference filter and the SMC, shared with the 9-DOF paper's stack, are
rt_controller/setpoint_tracking.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import deck_frame
from .models.base import CraneModel
from .optimizer import TrajectoryOptimizer
from .setpoint_tracking import MAX_IN_FLIGHT, SetpointTracker
from .supervisor import Event, Level, Signals, Supervisor, SupervisorConfig
from .trajectory import DesiredTrajectory
from .trajectory_modifier import SwayDamper, TrajectoryModifier

__all__ = ["MAX_IN_FLIGHT", "AntiSwayStack", "Measurement", "StackOutput"]


@dataclass
class Measurement:
    """What the controller knows at a tick (from STATE): SI units, deck frame."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    f_applied: np.ndarray
    roll: float
    pitch: float
    roll_rate: float
    pitch_rate: float
    yaw: float = 0.0
    acc_world: tuple = (0.0, 0.0, 0.0)  # ship translational acceleration at the IMU (m/s², world axes)
    imu_pos: tuple = (0.0, 0.0, 0.0)  # ship surge, sway, heave at the IMU (m), as in the STATE (SPEC.md 2)


@dataclass
class StackOutput:
    efforts: np.ndarray  # actuator efforts (model.n_act) before the loop's safety clamp
    q_d: np.ndarray  # filtered setpoints (model.n_dof)
    x_d: np.ndarray  # desired tip x, y, z and cable length (deck frame)
    x_dm: np.ndarray  # modified targets (eqs. (71)-(74))
    xi: np.ndarray  # ξx, ξy, ξz, ξl (9-DOF stack: ξx, ξy, Υx, Υy, eqs. (13)-(16); ticks.csv xi_z, xi_l hold Υ)
    payload_desired: np.ndarray  # deck frame: below the desired tip by l_d (+ the model's payload_below_hook)
    payload: np.ndarray  # deck frame, from the measured q (kinematics)
    opt_error_m: float
    l8: float = math.nan  # measured cable length below the sheave
    level: int = 0  # supervisor level (supervisor.Level: 0 full, 1 frozen, 2 off)
    authority: float = 1.0  # the modification's authority, 0..1
    events: tuple = ()  # supervisor transitions in this step (supervisor.Event)
    world_strength: float = 0.0  # 9-DOF stack: S_WF, eqs. (30)-(32) (0: deck frame)


class AntiSwayStack:
    """The 7-DOF paper's stack on any crane model with an arm, a winch and a rope pendulum
    (rt_controller/models/base.py). ``step`` is the one method a loop calls: real-time safe
    after the first call (no allocation beyond small numpy temporaries, no I/O)."""

    def __init__(self, model: CraneModel, cfg: dict, modifier: str | None = None, scale: float | None = None) -> None:
        self.model = model
        self.cfg = cfg
        traj = dict(cfg["trajectory"])
        if scale is not None:
            traj["scale"] = scale
        self.trajectory = DesiredTrajectory.from_config(traj)
        self.modifier = TrajectoryModifier.from_config(cfg["modifier"], modifier)
        self.damper = SwayDamper.from_config(cfg["modifier"])
        self.apparent = cfg["modifier"]["plumb"] == "apparent"
        self.optimizer = TrajectoryOptimizer(model, cfg["optimizer"], model.strokes)
        self.tracker = SetpointTracker(model, cfg)  # reference filter -> predictor -> SMC
        self.smc = self.tracker.smc
        self.started = False
        self.resuming = False  # the next start continues the trajectory (after a safe hold)
        self.t0: float | None = None  # start of the trajectory (plant time, s)
        self.tip0 = np.zeros(3)  # tip and cable length at the start: the trajectory's anchor
        self.l8_0 = 0.0
        self.x_prev = np.zeros(len(range(model.n_dof)[model.arm]))  # last arm setpoints (eq. (84)'s x')
        self.blend: tuple | None = None  # (start time, held pose - planned pose) after a resume
        self.supervisor = Supervisor(SupervisorConfig.from_config(cfg["supervisor"]), self.modifier.mode == "selftune")
        self.events: list[Event] = []  # every supervisor transition of this stack
        self._opt_error = 0.0  # last step's optimizer error and modification (the supervisor's inputs)
        self._modification = 0.0
        names = model.dof_names
        arm = list(range(model.n_dof)[model.arm])
        self._stroke_idx = [
            (k, names.index(k), arm.index(names.index(k)) if names.index(k) in arm else None, lo, hi)
            for k, (lo, hi) in model.strokes.items()
            if k in names
        ]
        self._xi0 = np.array(cfg["modifier"]["xi_initial"], dtype=float)
        self._mod_limit = cfg["modifier"]["modification_limit_m"]
        self._clipped = False  # last step's modification was clipped (the ξ law's anti-windup)

    @property
    def mode(self) -> str:
        """The modifier mode: "off", "static" or "selftune"."""
        return self.modifier.mode

    @property
    def ref(self):
        return self.tracker.ref

    def set_saturation(self, sat) -> None:
        """The plant's effort limits (ACCEPT's, per actuator): the saturation alarm and the predictor use them."""
        self.tracker.saturation = np.asarray(sat, dtype=float)

    def operator_input(self, rate, age_s: float, enable: bool, press: int, frame: int, tip_override: float) -> None:
        """The 7-DOF stack follows its planned trajectory: an operator's input is ignored."""

    def operator_state(self) -> tuple[int, bool]:
        return 1, False

    def _start_setpoints(self, q: np.ndarray) -> None:
        """Setpoints and their filter start at the measured configuration, the pendulum at rest."""
        m = self.model
        self.x_prev = q[m.arm].copy()
        self.optimizer.start_at(self.x_prev)
        q_d0 = q.copy()
        q_d0[m.sway] = m.sway_rest
        self.tracker.start(q_d0)
        self.damper.reset()

    def reset(self, m: Measurement) -> None:
        """Start the trajectory at the measured configuration (tip, cable length)."""
        q = np.asarray(m.q, dtype=float)
        self.t0 = m.t
        self.tip0, _, self.l8_0 = self.model.feedback(q, m.roll, m.pitch)
        self._start_setpoints(q)
        self.modifier.xi = np.array(self.cfg["modifier"]["xi_initial"], dtype=float)
        self.blend = None
        self.supervisor.reset(m.t)
        self.started = True

    def resume(self, m: Measurement) -> None:
        """Continue after a safe hold: the trajectory keeps its start time and anchor (a restart
        from the held pose would add the whole motion again, possibly beyond the strokes), but the
        desired tip and cable length start at the held pose and rejoin the planned path over
        ``[reference] resume_blend_s`` (the crane may have moved far during the hold: a step in
        the winch setpoint saturated every actuator). Setpoints restart at the measured
        configuration, the damper at rest, ξ kept, the modification engaging again from 0."""
        q = np.asarray(m.q, dtype=float)
        self._start_setpoints(q)
        tip, _, l8 = self.model.feedback(q, m.roll, m.pitch)
        self.blend = (m.t, np.concatenate([tip, [l8]]) - self._planned(m.t))
        self.supervisor.engage()
        self.started = True

    def _planned(self, t: float) -> np.ndarray:
        """Desired tip x, y, z and cable length (deck frame) of the trajectory, eqs. (97)-(99)."""
        pos, _ = self.trajectory.at(t - (self.t0 or 0.0))
        return np.concatenate([self.tip0 + pos[:3], [self.l8_0 + pos[3]]])

    def step(self, m: Measurement, dt: float, delay_periods: int = 0, period_s: float | None = None) -> StackOutput:
        """One control step of length ``dt`` (s) on measurement ``m``: the efforts to command.
        ``delay_periods``: the loop delay d, in control periods of ``period_s`` (default ``dt``),
        the SMC's inputs are predicted over (a Smith predictor, rt_controller/delay_compensation.py;
        0 with a plant that waits for each command)."""
        if not self.started:
            if self.t0 is not None and self.resuming:
                self.resume(m)
            else:
                self.reset(m)
        model = self.model
        q = np.asarray(m.q, dtype=float)
        x_d = self._planned(m.t)
        if self.blend is not None:  # rejoining the path after a safe hold
            s = (m.t - self.blend[0]) / self.cfg["reference"]["resume_blend_s"]
            if s < 30.0:  # (1 + s) e^-s < 1e-11 beyond
                x_d = x_d + (1.0 + s) * math.exp(-s) * self.blend[1]
        # errors for self-tuning (signs in trajectory_modifier's docstring)
        tip, payload, l8 = model.feedback(q, m.roll, m.pitch)
        e = np.array([payload[0] - x_d[0], payload[1] - x_d[1], x_d[2] - tip[2], x_d[3] - l8])
        if self.apparent:
            up = deck_frame.apparent_up(m.roll, m.pitch, m.yaw, m.acc_world, model.gravity)
        else:
            up = None
        plumb = model.plumb_sway(self.x_prev, m.roll, m.pitch, up)
        u = deck_frame.gravity_up(m.roll, m.pitch) if up is None else up
        # the rope's deviation from the plumb line (kbc9: the payload hangs l8 + l11 below the tip)
        sway = (payload - tip)[:2] + (l8 + model.payload_below_hook) * np.asarray(u)[:2]
        sig = self._signals(q, m, sway)
        dec = self.supervisor.step(m.t, dt, sig)
        if dec.tune:  # anti-windup: ξx,y held while the modification is clipped, ξz,l while an actuator saturates
            self.modifier.update(dt, m.roll, m.pitch, e, up, hold_xy=self._clipped, hold_zl=sig.saturated)
        elif self.modifier.mode == "selftune" and dec.level != Level.FULL:  # frozen: ξ relaxes to its initial values
            self.modifier.xi += (self._xi0 - self.modifier.xi) * (1.0 - math.exp(-dt / self.supervisor.cfg.blend_s))
        offset = (0.0, 0.0)
        if self.modifier.mode != "off":
            offset = self.damper.step(dt, sway)
        x_dm = self.modifier.modify(x_d, m.roll, m.pitch, plumb, up, offset, model.sway_rest)
        dxy = x_dm[:2] - x_d[:2]
        r = math.hypot(dxy[0], dxy[1])
        self._clipped = r > self._mod_limit
        if self._clipped:  # what the crane can follow: the horizontal modification is clipped
            x_dm[:2] = x_d[:2] + dxy * (self._mod_limit / r)
        if dec.authority < 1.0:  # the supervisor's fallback: scale the modification, bumplessly
            x_dm[:4] = x_d[:4] + dec.authority * (x_dm[:4] - x_d[:4])
        self._modification = float(np.hypot(*(x_dm[:2] - x_d[:2])))
        res = self.optimizer.solve(self.x_prev, x_dm[:3], x_dm[3], m.roll, m.pitch, dt)
        self._opt_error = res.error_m
        self.x_prev = res.x
        raw = np.empty(model.n_dof)
        raw[model.arm], raw[model.winch], raw[model.sway] = res.x, res.theta_w, x_dm[4:]
        efforts, ref = self.tracker.step(m, q, raw, dt, delay_periods, period_s)
        payload_desired = np.array([x_d[0], x_d[1], x_d[2] - x_d[3] - model.payload_below_hook])
        new = tuple(self.supervisor.events[len(self.events) :])
        self.events.extend(new)
        return StackOutput(
            efforts,
            ref[0],
            x_d,
            x_dm[:4],
            self.modifier.xi.copy(),
            payload_desired,
            payload,
            res.error_m,
            l8,
            int(dec.level),
            dec.authority,
            new,
        )

    def _signals(self, q: np.ndarray, m: Measurement, sway: np.ndarray) -> Signals:
        # the applied effort cannot exceed saturation − deadzone (commands are clamped to ±saturation)
        sat = bool(np.any(np.abs(m.f_applied) >= 0.98 * self.tracker.saturation))
        strokes = []
        for name, i, j, lo, hi in self._stroke_idx:
            strokes.append((name, float(q[i]), lo, hi))
            if j is not None:
                strokes.append((name + " setpoint", float(self.x_prev[j]), lo, hi))
        return Signals(sat, tuple(strokes), float(np.hypot(sway[0], sway[1])), self._opt_error, self._modification)
