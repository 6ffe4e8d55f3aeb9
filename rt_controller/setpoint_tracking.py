"""Setpoints to efforts, the part both papers' stacks share: reference filter -> (Smith predictor)
-> sliding mode controller (the 7-DOF paper's eqs. (90)-(96), 000_b9ee4bbc174662ee.txt; the 9-DOF
paper's stack drives its crane with the same SMC, 001_5b125b843d9ad4a2.txt section 2).

The reference filter (ours, configs/controller.toml [reference]) turns an optimizer's
rate-limited setpoints into the smooth q_d, q̇_d, q̈_d, q⃛_d the SMC differentiates; the Smith
predictor (rt_controller/delay_compensation.py) predicts the SMC's inputs over the loop delay.
Pure and clock-free; real-time safe after ``start``.
"""

from __future__ import annotations

import numpy as np

from . import delay_compensation
from .acceleration import AccelerationConfig, AccelerationObserver
from .linalg import solve
from .models.base import CraneModel
from .reference_filter import ReferenceFilter
from .smc import SlidingModeController, SmcGains

MAX_IN_FLIGHT = 4  # commands kept for the predictor (configs allow [prediction] max_periods up to this)


class SetpointTracker:
    """Raw setpoints (model.n_dof) to actuator efforts (model.n_act), one control step at a time."""

    def __init__(self, model: CraneModel, cfg: dict) -> None:
        self.model = model
        self.cfg = cfg
        self.smc = SlidingModeController(model, SmcGains.from_config(cfg["smc"], model))
        self.acceleration = AccelerationObserver(AccelerationConfig.from_config(cfg["acceleration"]))
        self.ref: ReferenceFilter | None = None
        self.saturation = np.asarray(model.saturation, dtype=float)  # the plant's limits (ACCEPT), set_saturation
        self._sent: list[np.ndarray] = []  # the last commands, oldest first (delay_compensation's in flight)

    def start(self, q_d0: np.ndarray) -> None:
        """The filter at rest at setpoints ``q_d0``; the observer and the commands in flight cleared."""
        self.ref = ReferenceFilter(self.cfg["reference"]["omega"], self.cfg["reference"]["zeta"], q_d0)
        self.acceleration.reset()
        self._sent.clear()

    def step(self, m, q: np.ndarray, raw: np.ndarray, dt: float, delay_periods: int = 0, period_s: float | None = None):
        """Efforts for raw setpoints ``raw`` at measurement ``m`` (its q as ``q``), and the filtered
        reference (q_d, q̇_d, q̈_d, q⃛_d) the SMC tracked. ``delay_periods``: the loop delay d in
        control periods of ``period_s`` (default ``dt``); 0 with a plant that waits for each command."""
        model = self.model
        assert self.ref is not None
        period = dt if period_s is None else period_s
        self.smc.set_period(period)  # the boundary layers for the loop's period (a no-op when unchanged)
        ref = self.ref.step(raw, dt)

        def qdd_of(qdd_model: np.ndarray) -> np.ndarray:
            return self.acceleration.estimate(m.t, m.qd, qdd_model)

        qs, qds, fs = q, m.qd, m.f_applied
        if 0 < delay_periods <= len(self._sent):  # the state the command will meet, d periods on
            M, a = model.M_a(q, m.qd, m.roll, m.pitch)
            qdd_of(solve(M, model.generalized_forces(m.f_applied) - a))  # the observer sees the measurement
            flight, bias = self._sent[-delay_periods:], self.acceleration.bias
            qs, qds, fs, ref = delay_compensation.predict(
                model, q, m.qd, m.f_applied, flight, ref, bias, period, m.roll, m.pitch
            )
        out = self.smc.step(qs, qds, fs, ref, m.roll, m.pitch, m.roll_rate, m.pitch_rate, qdd_of)
        self._sent.append(np.clip(out.efforts, -self.saturation, self.saturation))
        if len(self._sent) > MAX_IN_FLIGHT:
            del self._sent[0]
        return out.efforts, ref
