"""The operator's rate input ẋ_d = [ẋ, ẏ, ż] (deck frame, m/s; the 9-DOF paper's section 3,
001_5b125b843d9ad4a2.txt): its sources and the limits every source passes through.

Sources, each ``rate(t) -> (3,)`` of the run time t (s):
- ``AutomatedRate``: the paper's automated trajectory, eqs. (33)-(35) (section 4.1);
- ``RecordedRate``: a CSV of ``t, xdot, ydot, zdot`` rows (a recorded session), held between rows;
- a live console sends its rate over the operator channel; the loop hands its latest value and
  age to ``RateLimiter.step``.

``RateLimiter`` (ours: the paper's myRIO read joysticks): per-axis rate and acceleration limits,
and a dead-man rule, no input for ``deadman_s`` means a zero rate (reached within the acceleration
limit, not by a jump). Pure and clock-free; real-time safe.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class AutomatedRate:
    """Eqs. (33)-(35): the automated run's rates (m/s) at run time t (s), open intervals as printed."""

    def rate(self, t: float) -> np.ndarray:
        xd = 0.1 if 5 < t < 25 else -0.1 if (90 < t < 100 or 110 < t < 120) else 0.0  # (33)
        yd = 0.1 if 5 < t < 25 else -0.1 if (70 < t < 100 or 110 < t < 120) else 0.0  # (34)
        zd = 0.1 if (5 < t < 15 or 100 < t < 120) else -0.2 if 40 < t < 60 else 0.0  # (35)
        return np.array([xd, yd, zd])


class RecordedRate:
    """Rates from a CSV with a header ``t,xdot,ydot,zdot`` (s, m/s), each row held until the next;
    zero before the first row and after the last. Not real-time safe to build (reads the file)."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        rows = []
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            need = {"t", "xdot", "ydot", "zdot"}
            if reader.fieldnames is None or not need <= set(reader.fieldnames):
                raise ValueError(f"{path}: expected a header with t, xdot, ydot, zdot, got {reader.fieldnames}")
            for n, r in enumerate(reader, start=2):
                try:
                    rows.append([float(r[k]) for k in ("t", "xdot", "ydot", "zdot")])
                except (TypeError, ValueError):
                    raise ValueError(f"{path}, line {n}: expected numbers in t, xdot, ydot, zdot, got {r}") from None
        a = np.array(rows, dtype=float).reshape(-1, 4)
        if a.size and (not np.all(np.isfinite(a)) or np.any(np.diff(a[:, 0]) <= 0)):
            raise ValueError(f"{path}: times must be finite and strictly increasing")
        self.t, self.rates = a[:, 0], a[:, 1:]
        self.end = float(self.t[-1]) if a.size else 0.0

    def rate(self, t: float) -> np.ndarray:
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        if k < 0 or (k >= len(self.t) - 1 and t > self.end):
            return np.zeros(3)
        return self.rates[k].copy()


@dataclass(frozen=True)
class RateLimits:
    max_rate: tuple[float, float, float] = (0.5, 0.5, 0.5)  # m/s per axis
    max_accel: tuple[float, float, float] = (0.5, 0.5, 0.5)  # m/s² per axis
    deadman_s: float = 0.25  # no input this long: the rate goes to zero

    def __post_init__(self) -> None:
        if min(self.max_rate) <= 0 or min(self.max_accel) <= 0 or self.deadman_s <= 0:
            raise ValueError(f"operator limits: expected positive rates, accelerations and dead-man time, got {self}")


class RateLimiter:
    """The limits of ``RateLimits`` applied to whatever source the rate comes from."""

    def __init__(self, limits: RateLimits) -> None:
        self.limits = limits
        self._vmax = np.asarray(limits.max_rate, dtype=float)
        self._amax = np.asarray(limits.max_accel, dtype=float)
        self.rate = np.zeros(3)
        self.deadman = False  # the last step applied the dead-man rule

    def step(self, raw, dt: float, age_s: float = 0.0) -> np.ndarray:
        """The rate to integrate this step: ``raw`` (3, m/s) clipped to the rate limits, zero if the
        input is older than ``deadman_s`` (``age_s``, s), approached within the acceleration limits."""
        self.deadman = age_s > self.limits.deadman_s
        want = np.zeros(3) if self.deadman else np.clip(np.asarray(raw, dtype=float), -self._vmax, self._vmax)
        if not np.all(np.isfinite(want)):
            want = np.zeros(3)
        step = self._amax * dt
        self.rate = self.rate + np.clip(want - self.rate, -step, step)
        return self.rate.copy()
