"""Gauss-Newton trajectory optimizer: 7-DOF paper eqs. (79)-(86), and the winch setpoint.

The tip (frame 6) has three coordinates but four actuators (slew, boom, jib, extension),
so setpoints x = [θ0, d1, d2, d3]_dm are found by Gauss-Newton on

    f(x) = [tip(x) − [x, y, z]_dm ; f4],   f4 = |x − x'|²   (eqs. (81)-(85); x' = last step's setpoints)
    δ = −κ ∇f(x)⁺ f(x),  |δ_j| <= δ_j,max,  x ← x + δ         (eqs. (79), (80), (86))

for up to i_max iterations or until |tip − target| < tolerance. Reading of eq. (80): ∇f
is singular at x = x' (the gradient of f4 vanishes there), so [∇f]⁻¹ is taken as the
Moore-Penrose pseudo-inverse: the minimum-norm Gauss-Newton step, which is the smallest
setpoint change, f4's purpose. Setpoints are clamped to the strokes. The winch setpoint
follows from the modified cable length: θw,dm = (l_dm + l_c(x)) / r_w (eq. (8), App. C).
The tip, its exact Jacobian and l_c come from the compiled model (2-3 us per call).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class OptimizerResult:
    x: np.ndarray          # [θ0, d1, d2, d3]_dm
    theta_w: float         # winch setpoint, rad
    error_m: float         # |tip − target| after the last iteration
    iterations: int


def _pinv_solve(Jf: np.ndarray, F: np.ndarray, J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """∇f⁺ f: a direct solve when the 4×4 system is regular; at x = x' (the f4 row vanishes)
    the pseudo-inverse is the minimum-norm solution Jᵀ(J Jᵀ)⁻¹ r of the three tip rows."""
    if np.any(Jf[3]):
        try:
            return np.linalg.solve(Jf, F)
        except np.linalg.LinAlgError:
            return np.linalg.pinv(Jf) @ F
    return J.T @ np.linalg.solve(J @ J.T, r)


class TrajectoryOptimizer:
    def __init__(self, model, cfg: dict, strokes: dict) -> None:
        self.tip = model.dyn.tip
        self.r_w = model.p.r_w
        self.kappa = cfg["kappa"]
        self.i_max = cfg["i_max"]
        self.delta_rate = np.asarray(cfg["delta_max_per_s"], dtype=float)
        self.tol = cfg["tolerance_m"]
        self.lo = np.array([-np.inf, strokes["d1"][0], strokes["d2"][0], strokes["d3"][0]])
        self.hi = np.array([np.inf, strokes["d1"][1], strokes["d2"][1], strokes["d3"][1]])

    def solve(self, x_prev: np.ndarray, target: np.ndarray, l_dm: float, roll: float, pitch: float,
              dt: float) -> OptimizerResult:
        """One control step: setpoints near ``x_prev`` whose tip reaches ``target`` (deck frame, m)."""
        x = np.array(x_prev, dtype=float)
        dmax = self.delta_rate * dt
        err, i = np.inf, 0
        for i in range(1, self.i_max + 1):
            tip, J, _ = self.tip(x, roll, pitch)
            r = tip - target
            err = float(np.linalg.norm(r))
            if err < self.tol:
                i -= 1
                break
            grad_f4 = 2.0 * (x - x_prev)
            F = np.concatenate([r, [float((x - x_prev) @ (x - x_prev))]])
            Jf = np.vstack([J, grad_f4])
            delta = -self.kappa * _pinv_solve(Jf, F, J, r)                # eq. (80), pseudo-inverse
            delta = np.clip(delta, -dmax, dmax)                            # eq. (86)
            x = np.clip(x + delta, self.lo, self.hi)                       # eq. (79)
        else:
            tip, _, _ = self.tip(x, roll, pitch)
            err = float(np.linalg.norm(tip - target))
        _, _, lc = self.tip(x, roll, pitch)
        return OptimizerResult(x, (l_dm + lc) / self.r_w, err, i)
