"""The operator's rate ẋ_d integrated to the desired payload trajectory x_d: the 9-DOF paper's
App. C, eq. (55) (001_5b125b843d9ad4a2.txt).

Eq. (55) is garbled ("x_d = (ẋ_d,i + x_d,(i−1))/2 Δt"). Our reading, from App. C's text: a trapezoid
on the rate, x_d,i = base + (ẋ_d,i + ẋ_d,i−1) Δt/2, whose base is x_d,i−1 while the first optimizer
pass's error of the last step ‖x_e‖_i−1 is below ε1, and "the trajectory before being driven out of
range", x_d,i−2, once it is not. Taken literally, x_d,i−2 of a run of rejected steps would advance
by one increment every second step (the trajectory would still grow, at half the rate); we keep the
last accepted point as the base for the whole run, so a push beyond the crane's range holds the
trajectory one increment beyond it, and the trajectory moves again as soon as the operator's rate
brings it back in range ("the crane will continue to move if the operator alters their input").

Pure and clock-free; real-time safe.
"""

from __future__ import annotations

import numpy as np

EPSILON_1 = 0.1  # m, section 4.1


class TrajectoryIntegrator:
    """x_d (3, deck frame, m, relative to where it started) from ẋ_d (3, m/s), eq. (55)."""

    def __init__(self, x0=(0.0, 0.0, 0.0), epsilon_1: float = EPSILON_1) -> None:
        self.epsilon_1 = float(epsilon_1)
        self.reset(x0)

    def reset(self, x0=(0.0, 0.0, 0.0)) -> None:
        self.x = np.array(x0, dtype=float)  # x_d,i−1: the last output
        self._base = self.x.copy()  # x_d,i−2 of our reading: the last accepted point
        self._rate = np.zeros(3)  # ẋ_d,i−1
        self.held = False  # the last step was held back (its error was at least ε1)

    def step(self, rate, dt: float, error_prev: float) -> np.ndarray:
        """One step of ``dt`` (s) at operator rate ``rate`` (3, m/s); ``error_prev``: the first
        optimizer pass's ‖x_e‖ of the last step (m). Returns x_d,i (a copy)."""
        rate = np.asarray(rate, dtype=float)
        self.held = error_prev >= self.epsilon_1
        if not self.held:
            self._base = self.x
        self.x = self._base + 0.5 * (rate + self._rate) * dt
        self._rate = rate.copy()
        return self.x.copy()
