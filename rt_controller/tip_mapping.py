"""The operator's vertical payload rate ż_d split between the crane tip and the cable: the 9-DOF
paper's section 3.1.1, eqs. (1)-(5) (001_5b125b843d9ad4a2.txt).

The payload hangs l8 below the tip, so a payload step ż_d Δt is a tip step Δz_tip minus a cable step
Δl8. Eqs. (1)-(2), as we read them (the printed "ż_d Δt / z_R+1" is ż_d Δt / (z_R + 1)):

    Δz_tip = ż_d Δt / (z_R + 1),   Δl8 = −ż_d Δt z_R / (z_R + 1)       (no override)
    Δz_tip = z_O Δt,               Δl8 = z_O Δt − ż_d Δt               (tip override z_O, m/s)

so that Δz_tip − Δl8 = ż_d Δt in both cases. z_R is the cable-tip ratio: large, the cable does the
work; zero, the tip does it all.

Eqs. (3)-(5) are garbled (eq. (3) adds the stroke's centre d_1,c to a ratio; eq. (5)'s "otherwise"
branch 1/ln(l8) is negative below 1 m). Our reading keeps the paper's stated behaviour (section
3.1.1 and its Fig. 5) and its constants k1 = 4, k2 = 50, z_R,n = 2, l8,min = 1 m:

    z_R = (z_R,n + z_R,1) σ

- z_R,1 (eq. (4)) = min(k2, |1 / (k1 ln r)|), r = |d_1,d − d_1,c| / (d_1,s / 2) of the last boom
  setpoint, when r grew over the last step (the boom moving towards an end stop), else 0. The
  paper's ln|d_1,d − d_1,c| reaches 0 at the end stop only for its 2 m stroke; r is the same
  quantity as a fraction of the half stroke, so it does for any stroke. Near the stop z_R,1 grows
  without bound (the cable takes over); k2 caps it ("k2 acts as a limit on the cable-tip ratio").
- σ (eq. (5)) = 1 while the cable pays out or l8,d ≥ 2 l8,min; below, hauling in,
  σ = max(1/k2, ln(l8,d / l8,min) / ln 2): 1 at 2 l8,min, 1/k2 at l8,min and below, so z_R falls
  to (nearly) 0 and the tip takes over as the hook approaches the sheave ("a higher k2 allows z_R
  to more closely approach zero"). The paper's middle case (below l8,min and paying out: no
  reduction) is the first branch.

A hard floor ``l8_stop`` (default l8,min / 2) is never crossed: a cable step that would cross it is
cut there and the rest given to the tip, so the payload still follows ż_d. Pure and clock-free;
real-time safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TipMappingConfig:
    k1: float = 4.0
    k2: float = 50.0
    z_r_nominal: float = 2.0  # z_R,n
    l8_min: float = 1.0  # m
    l8_stop: float | None = None  # m; None: l8_min / 2

    def __post_init__(self) -> None:
        if not (self.k1 > 0 and self.k2 > 1 and self.z_r_nominal >= 0 and self.l8_min > 0):
            raise ValueError(f"tip mapping: expected k1 > 0, k2 > 1, z_R,n >= 0, l8,min > 0; got {self}")


@dataclass(frozen=True)
class TipStep:
    dz_tip: float  # m, this step's tip height change (deck frame)
    dl8: float  # m, this step's cable length change
    z_r: float  # the cable-tip ratio used (NaN with a tip override)


class TipMapping:
    """Eqs. (1)-(5) with the readings of the module docstring. ``d1_centre``, ``d1_stroke``: the boom
    cylinder's stroke centre and length (m)."""

    def __init__(self, cfg: TipMappingConfig, d1_centre: float, d1_stroke: float) -> None:
        self.cfg = cfg
        self.d1_centre, self.half_stroke = float(d1_centre), 0.5 * float(d1_stroke)
        self.l8_stop = cfg.l8_stop if cfg.l8_stop is not None else 0.5 * cfg.l8_min
        self._r_prev: float | None = None  # r of the step before the last
        self._l8_prev: float | None = None  # l8,d of the step before the last

    def ratio(self, d1_d: float, l8_d: float) -> float:
        """z_R from the last boom setpoint ``d1_d`` and cable setpoint ``l8_d`` (eqs. (3)-(5));
        updates the history eqs. (4)-(5) compare against."""
        c = self.cfg
        r = min(1.0, abs(d1_d - self.d1_centre) / self.half_stroke)
        z1 = 0.0
        if self._r_prev is not None and r > self._r_prev:
            ln = abs(math.log(max(r, 1e-12)))
            z1 = c.k2 if ln < 1e-12 else min(c.k2, 1.0 / (c.k1 * ln))
        sigma = 1.0
        hauling = self._l8_prev is not None and l8_d < self._l8_prev
        if hauling and l8_d < 2.0 * c.l8_min:
            frac = math.log(max(l8_d, 1e-9) / c.l8_min) / math.log(2.0)
            sigma = max(1.0 / c.k2, min(1.0, frac))
        self._r_prev, self._l8_prev = r, l8_d
        return (c.z_r_nominal + z1) * sigma

    def step(self, zd_rate: float, dt: float, d1_d: float, l8_d: float, tip_override: float = 0.0) -> TipStep:
        """This step's tip and cable changes for payload rate ``zd_rate`` (m/s, up positive) over ``dt``
        (s), at the last boom setpoint ``d1_d`` and cable setpoint ``l8_d`` (m); ``tip_override``: the
        operator's tip rate z_O (m/s), used when nonzero (eqs. (1)-(2), first cases)."""
        dz = zd_rate * dt
        if tip_override != 0.0:
            self.ratio(d1_d, l8_d)  # keep the history current
            dz_tip, dl8, z_r = tip_override * dt, tip_override * dt - dz, math.nan
        else:
            z_r = self.ratio(d1_d, l8_d)
            dz_tip, dl8 = dz / (z_r + 1.0), -dz * z_r / (z_r + 1.0)
        if l8_d + dl8 < self.l8_stop and dl8 < 0.0:  # never haul the hook into the sheave
            cut = max(0.0, l8_d - self.l8_stop) + dl8  # the part of dl8 below the floor (<= 0)
            dl8 -= cut
            dz_tip -= cut
        return TipStep(dz_tip, dl8, z_r)
