"""Loop-delay compensation (ours, not in the papers): a Smith predictor for the 7-DOF paper's SMC.

A paced plant (SRT, HRT) applies the COMMAND answering the STATE of plant time t_k to the period
[t_k, t_k+1] if it arrives before that period's boundary, else from the first boundary after its
arrival (protocol/SPEC.md section 5): with a round trip (the plant's ``cmd_rtt_ns``) of d periods
and more, the command computed now governs period k + d, and periods k ... k + d − 1 run on the
d commands already in flight. The SMC of eqs. (90)-(96) (000_b9ee4bbc174662ee.txt) with Table 8's
gains holds one such period and loses the second (docs/design-notes.md §12: with 10% of the
commands two periods late the payload drifted 0.36-0.40 m in heave). The predictor hands the SMC
the state at t_k+d instead: the measured q, q̇ and applied efforts F integrated over the d periods
with the controller's model, q̈ = M⁻¹(G(F) − a) + b̂ (b̂ the acceleration observer's bias,
rt_controller/acceleration.py), each actuator F → u_j with its first-order lag b (eq. (88)) under
the in-flight command u_j; and the reference advanced by d T with its own derivatives.

d is measured: the mean of floor(rtt / T) over the last ``window`` STATEs' reports, rounded, at
most ``max_periods``. With a plant that waits for each command (NRT, the in-process runner
without a simulated link) d = 0 and nothing changes. Pure and clock-free; real-time safe (d × 2
model evaluations per tick).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .linalg import solve

SUBSTEPS = 2  # integration steps per period (semi-implicit Euler)


@dataclass(frozen=True)
class PredictionConfig:
    enabled: bool = True
    window: int = 50  # d: the mean over this many STATEs' cmd_rtt reports
    max_periods: int = 1  # d at most

    @classmethod
    def from_config(cls, section: dict) -> PredictionConfig:
        return cls(bool(section["enabled"]), int(section["window"]), int(section["max_periods"]))


class LoopDelay:
    """The loop delay d in whole periods from the plant's ``cmd_rtt_ns`` reports (0: unknown,
    skipped): the mean of floor(rtt / T) over the last ``window``, rounded, at most ``max_periods``."""

    def __init__(self, cfg: PredictionConfig) -> None:
        self.cfg = cfg
        self._d = np.zeros(max(1, cfg.window))
        self._n = 0
        self.periods = 0

    def reset(self) -> None:
        self._d[:] = 0.0
        self._n = 0
        self.periods = 0

    def observe(self, cmd_rtt_ns: int, period_s: float) -> int:
        """One STATE's report; returns the updated d."""
        if cmd_rtt_ns > 0:
            self._d[self._n % self._d.size] = float(int(cmd_rtt_ns * 1e-9 / period_s))
            self._n += 1
            mean = float(np.mean(self._d[: min(self._n, self._d.size)]))
            self.periods = min(self.cfg.max_periods, int(mean + 0.5))
        return self.periods


def predict(model, q, qd, f, in_flight, ref: tuple, bias, period_s: float, roll: float, pitch: float):
    """The state the command computed now will meet: (q, q̇, F) integrated over len(in_flight)
    periods of ``period_s`` under the in-flight commands (oldest first, actuator efforts), with
    ``model`` (M_a, generalized_forces, actuator_b) and the observer's q̈ ``bias`` (None: none);
    the reference (q_d, q̇_d, q̈_d, q⃛_d) advanced as far. Deck tilt held (it moves little in 20 ms)."""
    d = len(in_flight)
    if d == 0:
        return q, qd, f, ref
    qs, vs, fs = np.array(q, float), np.array(qd, float), np.array(f, float)
    b = np.asarray(model.actuator_b, float)
    h = period_s / SUBSTEPS
    lag = np.exp(-b * h)
    for u in in_flight:
        for _ in range(SUBSTEPS):
            M, a = model.M_a(qs, vs, roll, pitch)
            acc = solve(M, model.generalized_forces(fs) - a)
            if bias is not None:
                acc = acc + bias
            vs = vs + acc * h
            qs = qs + vs * h
            fs = u + (fs - u) * lag
    D = d * period_s
    h2 = 0.5 * D * D
    r0, r1, r2, r3 = ref
    return qs, vs, fs, (r0 + r1 * D + r2 * h2, r1 + r2 * D + r3 * h2, r2 + r3 * D, r3)
