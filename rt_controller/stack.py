"""The anti-sway stack of the 7-DOF paper (Fig. 8), one control step at a time.

    desired trajectory (97)-(99) -> trajectory modifier (63)-(78) -> Gauss-Newton optimizer
    (79)-(86) + winch setpoint (8) -> reference filter -> sliding mode controller (90)-(96)

A function of measurements and its own state only (no sockets, no clocks): the same code
runs in NRT, SRT, HRT and in tests. Time enters as the measurement's simulation time.
The reference filter (ours, configs/controller.toml [reference]) turns the optimizer's
rate-limited setpoints into the smooth q_d, q̇_d, q̈_d, q⃛_d the SMC differentiates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from . import kinematics as kin
from .optimizer import TrajectoryOptimizer
from .smc import SlidingModeController, SmcGains
from .trajectory import DesiredTrajectory
from .trajectory_modifier import SwayDamper, TrajectoryModifier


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
    acc_world: tuple = (0.0, 0.0, 0.0)   # ship translational acceleration at the IMU (m/s², world axes)


@dataclass
class StackOutput:
    efforts: np.ndarray            # [τa, Fb, Fc, Fd, τw] before the loop's safety clamp
    q_d: np.ndarray                # filtered setpoints (7)
    x_d: np.ndarray                # desired tip x, y, z and cable length (deck frame)
    x_dm: np.ndarray               # modified targets (eqs. (71)-(74))
    xi: np.ndarray                 # ξx, ξy, ξz, ξl
    payload_desired: np.ndarray    # deck frame: below the desired tip by l_d
    payload: np.ndarray            # deck frame, from the measured q (kinematics)
    opt_error_m: float
    l8: float = math.nan           # measured cable length below the sheave


class ReferenceFilter:
    """Critically damped 2nd-order filter per coordinate, exact discretisation for a held input."""

    def __init__(self, omega: float, zeta: float, x0: np.ndarray) -> None:
        self.w, self.z = omega, zeta
        self.x = np.array(x0, dtype=float)
        self.v = np.zeros_like(self.x)
        self.r_prev: np.ndarray | None = None    # set by the first input: no jerk impulse at a (re)start
        self._dt = None

    # (ω, ζ, step length) -> (Φ, Γ): one expm per distinct step for all filters, so that the
    # filter a (re)start builds does not pay an expm (~0.15 ms) in its first tick
    _CACHE: dict[tuple[float, float, float], tuple] = {}

    def _matrices(self, dt: float) -> None:
        cache, key = self._CACHE, (self.w, self.z, dt)
        if key not in cache:
            A = np.array([[0.0, 1.0], [-self.w**2, -2 * self.z * self.w]])
            B = np.array([0.0, self.w**2])
            big = np.zeros((3, 3))
            big[:2, :2], big[:2, 2] = A * dt, B * dt
            E = expm(big)
            cache[key] = (E[:2, :2], E[:2, 2])
        self._Phi, self._Gam = cache[key]
        self._dt = dt

    def step(self, r: np.ndarray, dt: float):
        if dt != self._dt:
            self._matrices(dt)
        P, G = self._Phi, self._Gam
        x = P[0, 0] * self.x + P[0, 1] * self.v + G[0] * r
        v = P[1, 0] * self.x + P[1, 1] * self.v + G[1] * r
        self.x, self.v = x, v
        acc = self.w**2 * (r - x) - 2 * self.z * self.w * v
        rd = np.zeros_like(self.x) if self.r_prev is None else (r - self.r_prev) / dt
        self.r_prev = np.array(r, dtype=float)
        jerk = self.w**2 * (rd - v) - 2 * self.z * self.w * acc
        return x.copy(), v.copy(), acc, jerk


class AntiSwayStack:
    def __init__(self, model, cfg: dict, modifier: str | None = None, scale: float | None = None) -> None:
        self.model = model
        self.cfg = cfg
        traj = dict(cfg["trajectory"])
        if scale is not None:
            traj["scale"] = scale
        self.trajectory = DesiredTrajectory.from_config(traj)
        self.modifier = TrajectoryModifier.from_config(cfg["modifier"], modifier)
        self.damper = SwayDamper.from_config(cfg["modifier"])
        self.apparent = cfg["modifier"]["plumb"] == "apparent"
        self.optimizer = TrajectoryOptimizer(model, cfg["optimizer"], model.p.strokes)
        self.smc = SlidingModeController(model, SmcGains.from_config(cfg["smc"], model.p.act_b))
        self.started = False
        self.resuming = False          # the next start continues the trajectory (after a safe hold)
        self.t0: float | None = None
        self.blend: tuple | None = None  # (start time, held pose - planned pose) after a resume

    def reset(self, m: Measurement) -> None:
        """Start the trajectory at the measured configuration (tip, cable length)."""
        q = np.asarray(m.q, dtype=float)
        self.t0 = m.t
        self.tip0, _, self.l8_0 = self.model.dyn.kin7(q, m.roll, m.pitch)
        self.x_prev = q[:4].copy()
        q_d0 = np.concatenate([q[:5], [math.pi / 2, 0.0]])
        self.ref = ReferenceFilter(self.cfg["reference"]["omega"], self.cfg["reference"]["zeta"], q_d0)
        self.modifier.xi = np.array(self.cfg["modifier"]["xi_initial"], dtype=float)
        self.damper.reset()
        self.blend = None
        self.started = True

    def resume(self, m: Measurement) -> None:
        """Continue after a safe hold: the trajectory keeps its start time and anchor (a restart
        from the held pose would add the whole motion again, possibly beyond the strokes), but the
        desired tip and cable length start at the held pose and rejoin the planned path over
        ``[reference] resume_blend_s`` (the crane may have moved far during the hold: a step in
        the winch setpoint saturated every actuator, and the plant presets its actuators to that
        first command). Setpoints restart at the measured configuration, the damper at rest, ξ kept."""
        q = np.asarray(m.q, dtype=float)
        self.x_prev = q[:4].copy()
        q_d0 = np.concatenate([q[:5], [math.pi / 2, 0.0]])
        self.ref = ReferenceFilter(self.cfg["reference"]["omega"], self.cfg["reference"]["zeta"], q_d0)
        self.damper.reset()
        tip, _, l8 = self.model.dyn.kin7(q, m.roll, m.pitch)
        self.blend = (m.t, np.concatenate([tip, [l8]]) - self._planned(m.t))
        self.started = True

    def _planned(self, t: float) -> np.ndarray:
        """Desired tip x, y, z and cable length (deck frame) of the trajectory, eqs. (97)-(99)."""
        pos, _ = self.trajectory.at(t - self.t0)
        return np.concatenate([self.tip0 + pos[:3], [self.l8_0 + pos[3]]])

    def step(self, m: Measurement, dt: float) -> StackOutput:
        if not self.started:
            if getattr(self, "t0", None) is not None and self.resuming:
                self.resume(m)
            else:
                self.reset(m)
        model = self.model
        q = np.asarray(m.q, dtype=float)
        x_d = self._planned(m.t)
        if self.blend is not None:                     # rejoining the path after a safe hold
            s = (m.t - self.blend[0]) / self.cfg["reference"]["resume_blend_s"]
            if s < 30.0:                               # (1 + s) e^-s < 1e-11 beyond
                x_d = x_d + (1.0 + s) * math.exp(-s) * self.blend[1]
        # errors for self-tuning (signs in trajectory_modifier's docstring)
        tip, payload, l8 = model.dyn.kin7(q, m.roll, m.pitch)
        e = np.array([payload[0] - x_d[0], payload[1] - x_d[1], x_d[2] - tip[2], x_d[3] - l8])
        if self.apparent:
            up = kin.apparent_up(m.roll, m.pitch, m.yaw, m.acc_world, model.p.g)
            R6 = model.dyn.frame6_rotation(self.x_prev, m.roll, m.pitch)
            plumb = kin.plumb_sway_angles(R6, m.roll, m.pitch, up=up)
        else:
            up, plumb = None, model.dyn.plumb_sway(self.x_prev, m.roll, m.pitch)
        self.modifier.update(dt, m.roll, m.pitch, e, up)
        offset = (0.0, 0.0)
        if self.modifier.mode != "off":
            u = kin.gravity_up(m.roll, m.pitch) if up is None else up
            offset = self.damper.step(dt, (payload - tip)[:2] + l8 * np.asarray(u)[:2])
        x_dm = self.modifier.modify(x_d, m.roll, m.pitch, plumb, up, offset)
        res = self.optimizer.solve(self.x_prev, x_dm[:3], x_dm[3], m.roll, m.pitch, dt)
        self.x_prev = res.x
        raw = np.concatenate([res.x, [res.theta_w, x_dm[4], x_dm[5]]])
        ref = self.ref.step(raw, dt)
        out = self.smc.step(q, m.qd, m.f_applied, ref, m.roll, m.pitch, m.roll_rate, m.pitch_rate)
        payload_desired = np.array([x_d[0], x_d[1], x_d[2] - x_d[3]])
        return StackOutput(out.efforts, ref[0], x_d, x_dm[:4], self.modifier.xi.copy(), payload_desired, payload,
                           res.error_m, l8)
