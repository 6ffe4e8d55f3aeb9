"""Deck-frame compensation of the 9-DOF stack: the 9-DOF paper's section 3.2.1, eqs. (11)-(17)
(001_5b125b843d9ad4a2.txt), with its ξ and Υ adaption laws.

    x_DF = (1 + ξx)(l8 + l11) tan Θr + Υx          (11)
    y_DF = (1 + ξy)(l8 + l11) tan Φp + Υy          (12)
    ξx ← ξx ∓ ρx (sign law, bounded)                (13)-(14)
    Υx ← Υx + Γx x_e                                (15)-(16)
    z_DF = 1 / (cos Θr cos Φp)                      (17)

Readings (written once, here):
- Eq. (17) is dimensionless but added to z_d in eq. (32): it is a factor on the cable length, as
  in the 7-DOF paper's eq. (66)/(74): l8,dm = l8,d z_DF (seeds README erratum). ``step`` returns it
  as ``cable_factor``.
- Signs. Eqs. (13)-(14) compare sgn(e) with sgn(tan Θr): with e = actual − desired payload position
  (deck frame), e > 0 beside tan Θr > 0 means the tip went too far, and ξ falls: stable. Eqs.
  (15)-(16) add Γ x_e; with the same e that moves the tip further the way the payload already
  erred, so we take x_e = desired − actual there, the sign that stabilises (seeds README).
- Rates. The paper's ρ = 1e-4 and Γ = 1e-3 are per step of its 100 Hz loop; here they are per
  second (ρ 0.01 /s, Γ 0.1 /s), times the step's dt, so the laws do not change with the rate.
- Bounds: ξ ∈ [−0.5, 0.5] as the 7-DOF stack's App. E reading (configs/controller.toml); Υ is
  bounded by ``upsilon_limit_m`` (ours: an offset that keeps growing against a steady push, wind
  for instance, stops at the limit instead of winding up).
Pure and clock-free; real-time safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DeckFrameConfig:
    rho_per_s: float = 1e-4 * 100.0  # ρx = ρy (section 4.1: 1e-4 per 10 ms step)
    gamma_per_s: float = 1e-3 * 100.0  # Γx = Γy (1e-3 per 10 ms step)
    xi_bounds: tuple[float, float] = (-0.5, 0.5)
    upsilon_limit_m: float = 0.5
    error_lowpass_s: float = 0.0  # ours: Υ reads the error through a first-order low-pass of this (s; 0: raw)

    def __post_init__(self) -> None:
        lo, hi = self.xi_bounds
        if (
            self.rho_per_s < 0
            or self.gamma_per_s < 0
            or not lo < 0 < hi
            or self.upsilon_limit_m < 0
            or self.error_lowpass_s < 0
        ):
            raise ValueError(f"deck-frame compensation: expected rates >= 0 and xi bounds around 0, got {self}")


@dataclass(frozen=True)
class DeckFrameTerms:
    x_df: float  # m, eq. (11)
    y_df: float  # m, eq. (12)
    cable_factor: float  # eq. (17), read as a factor on l8


def _sgn(v: float) -> int:
    return int(v > 0) - int(v < 0)


class DeckFrameCompensation:
    """ξ = [ξx, ξy] and Υ = [Υx, Υy] with their laws; ``tune`` False freezes both (self-tuning off)."""

    def __init__(self, cfg: DeckFrameConfig, xi0=(0.0, 0.0)) -> None:
        self.cfg = cfg
        self.xi = np.array(xi0, dtype=float)
        self.upsilon = np.zeros(2)
        self.error_lp: np.ndarray | None = None

    def step(self, dt: float, roll: float, pitch: float, rope: float, error, tune: bool = True) -> DeckFrameTerms:
        """One step of ``dt`` (s) at roll Θr, pitch Φp (rad), hanging length ``rope`` = l8 + l11 (m),
        payload ``error`` = actual − desired (x, y; deck frame, m)."""
        c = self.cfg
        tilt = (math.tan(roll), math.tan(pitch))
        if not tune:
            self.error_lp = None  # a low-pass restarts from the error when tuning resumes
        if tune:
            lo, hi = c.xi_bounds
            for i in range(2):
                s_e, s_t = _sgn(float(error[i])), _sgn(tilt[i])
                if s_e == s_t and s_e != 0 and self.xi[i] > lo:  # (13)-(14), first case
                    self.xi[i] = max(lo, self.xi[i] - c.rho_per_s * dt)
                elif s_e != s_t and s_e != 0 and s_t != 0 and self.xi[i] < hi:  # second case
                    self.xi[i] = min(hi, self.xi[i] + c.rho_per_s * dt)
            e = np.asarray(error, dtype=float)[:2]
            if c.error_lowpass_s > 0.0:  # ours: the steady push, not the payload's swing
                if self.error_lp is None:
                    self.error_lp = e.copy()
                self.error_lp = self.error_lp + (dt / (c.error_lowpass_s + dt)) * (e - self.error_lp)
                e = self.error_lp
            lim = c.upsilon_limit_m
            self.upsilon = np.clip(self.upsilon - c.gamma_per_s * dt * e, -lim, lim)  # (15)-(16), x_e = −error
        x_df = (1.0 + self.xi[0]) * rope * tilt[0] + self.upsilon[0]
        y_df = (1.0 + self.xi[1]) * rope * tilt[1] + self.upsilon[1]
        return DeckFrameTerms(float(x_df), float(y_df), 1.0 / (math.cos(roll) * math.cos(pitch)))
