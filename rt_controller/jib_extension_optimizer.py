"""The 9-DOF paper's actuator optimizer: Newton steps on the tip with two 3-actuator functions,
Jib over [θ0, d1, d2] (d3 held) and Extension over [θ0, d1, d3] (d2 held); section 3.1.2, eqs.
(6)-(10), App. D (56)-(74) (001_5b125b843d9ad4a2.txt).

    f = tip(q) − x_d,tip                          (8)
    q_i+1 = q_i − [∇_Jib]⁻¹ f   (or ∇_Extension)  (6), (7), (9), (10)

Readings:
- Eqs. (6)-(7) print "+[∇]⁻¹ f"; with f = tip − target that step climbs away from the target, and
  App. D's G_J entries are the true inverse, so the step is − (seeds README erratum).
- ∇ is the exact Jacobian of the model's tip (the model's compiled ``tip_jacobian``: App. B's
  kinematics, θ5 from the fall-angle lever at the deck's roll and pitch), not App. D's entries:
  App. D is cut off after eq. (74) (G_E33 missing) and needs ∂θ1/∂d1, ∂θ2/∂d2, which it does not give.
- The switch (section 3.1.2): Jib first unless the extension is already out (d3 > its lower
  stroke); if Jib's error is above ε2 the step is retried with Extension; iterate while the error
  is above ε3, at most n_i times (ours, ``min_iterations``: but at least this many steps; 0 = the
  paper's check before the first step, which holds the setpoints while the target creeps by less
  than ε3 per tick and then moves them in one jump, as App. E's stop did on the 7-DOF stack,
  docs/design-notes.md §15); then the setpoints are saturated to the limits and the achieved tip
  and its error reported (Fig. 4). The error that decides the switch is taken at the saturated
  setpoints (ours): unsaturated, Jib always reaches the target by driving d2 beyond its stroke, and
  Extension would never be chosen.

Pure; real-time safe (3×3 solves, the compiled tip).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from .linalg import solve

JIB_COLUMNS = (0, 1, 2)  # θ0, d1, d2 of x = [θ0, d1, d2, d3]
EXTENSION_COLUMNS = (0, 1, 3)  # θ0, d1, d3


class Function(Enum):
    JIB = "jib"
    EXTENSION = "extension"


@dataclass(frozen=True)
class JibExtensionConfig:
    epsilon_2: float = 0.1  # m: Jib's error above this retries with Extension
    epsilon_3: float = 0.001  # m: iterate while the error is above this
    n_i: int = 5  # iterations at most
    min_iterations: int = 0  # ours: steps before the ε3 stop applies (0: the paper's)

    def __post_init__(self) -> None:
        if not (self.epsilon_2 > self.epsilon_3 > 0 and self.n_i >= 1 and 0 <= self.min_iterations <= self.n_i):
            raise ValueError(
                f"optimizer: expected epsilon_2 > epsilon_3 > 0, n_i >= 1 and 0 <= min_iterations <= n_i, got {self}"
            )


@dataclass(frozen=True)
class JibExtensionResult:
    x: np.ndarray  # [θ0, d1, d2, d3] setpoints, saturated to the limits
    tip: np.ndarray  # the achieved tip (deck frame, m), x_achieved
    error_m: float  # |tip − target|, ‖x_e‖
    function: Function  # the function of the last iteration
    iterations: int


class JibExtensionOptimizer:
    """Eqs. (6)-(10) on ``model.tip_jacobian(x, roll, pitch) -> (tip, J (3×4), l_c)``."""

    def __init__(self, model, cfg: JibExtensionConfig) -> None:
        self.tip = model.tip_jacobian
        self.cfg = cfg

    def newton_step(self, x: np.ndarray, target, function: Function, roll: float, pitch: float) -> np.ndarray:
        """One step of eq. (6) (Jib) or (7) (Extension) from setpoints ``x``, unsaturated."""
        tip, J, _ = self.tip(x, roll, pitch)
        cols = list(JIB_COLUMNS if function is Function.JIB else EXTENSION_COLUMNS)
        out = np.array(x, dtype=float)
        out[cols] -= solve(J[:, cols], tip - np.asarray(target, dtype=float))
        return out

    def _error(self, x: np.ndarray, target, lo, hi, roll: float, pitch: float) -> tuple[np.ndarray, np.ndarray, float]:
        xs = np.clip(x, lo, hi)
        tip = self.tip(xs, roll, pitch)[0]
        return xs, tip, float(np.linalg.norm(tip - np.asarray(target, dtype=float)))

    def solve(self, x0, target, lo, hi, roll: float = 0.0, pitch: float = 0.0) -> JibExtensionResult:
        """Setpoints from ``x0`` (the last ones) whose tip reaches ``target`` (deck frame, m) within
        the limits ``lo``, ``hi`` (4 each; pass 1's tighter limits or pass 2's true ones)."""
        c = self.cfg
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        x = np.clip(np.asarray(x0, dtype=float), lo, hi)
        function = Function.EXTENSION if x[3] > lo[3] else Function.JIB
        xs, tip, err = self._error(x, target, lo, hi, roll, pitch)
        it = 0
        while (err > c.epsilon_3 or it < c.min_iterations) and it < c.n_i:
            it += 1
            cand = self.newton_step(xs, target, function, roll, pitch)
            cs, ctip, cerr = self._error(cand, target, lo, hi, roll, pitch)
            if function is Function.JIB and cerr > c.epsilon_2:  # retry with the extension active
                alt = self.newton_step(xs, target, Function.EXTENSION, roll, pitch)
                a_s, a_tip, a_err = self._error(alt, target, lo, hi, roll, pitch)
                function, cs, ctip, cerr = Function.EXTENSION, a_s, a_tip, a_err
            xs, tip, err = cs, ctip, cerr
        return JibExtensionResult(xs, tip, err, function, it)
