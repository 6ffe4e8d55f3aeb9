"""Reference filter between the optimizer and the sliding mode controller (ours, not in the paper).

The SMC (eqs. (90)-(96)) needs q̇_d, q̈_d and q⃛_d of its setpoints; the optimizer's are
rate-limited steps. A critically damped second-order filter per coordinate
(configs/controller.toml [reference]) gives them smoothly. Pure and clock-free; real-time
safe after the first step of each distinct step length (one expm, cached for all filters).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from scipy.linalg import expm


class ReferenceFilter:
    """Critically damped 2nd-order filter per coordinate, exact discretisation for a held input."""

    def __init__(self, omega: float, zeta: float, x0: np.ndarray) -> None:
        self.w, self.z = omega, zeta
        self.x = np.array(x0, dtype=float)
        self.v = np.zeros_like(self.x)
        self.r_prev: np.ndarray | None = None  # set by the first input: no jerk impulse at a (re)start
        self._dt = None

    # (ω, ζ, step length) -> (Φ, Γ): one expm per distinct step for all filters, so that the
    # filter a (re)start builds does not pay an expm (~0.15 ms) in its first tick
    _CACHE: ClassVar[dict[tuple[float, float, float], tuple]] = {}

    def _matrices(self, dt: float) -> None:
        cache, key = self._CACHE, (self.w, self.z, dt)
        if key not in cache:
            A = np.array([[0.0, 1.0], [-(self.w**2), -2 * self.z * self.w]])
            B = np.array([0.0, self.w**2])
            big = np.zeros((3, 3))
            big[:2, :2], big[:2, 2] = A * dt, B * dt
            E = expm(big)
            cache[key] = (E[:2, :2], E[:2, 2])
        self._Phi, self._Gam = cache[key]
        # as Python floats: a Python scalar times an array is cheaper than a numpy scalar's
        self._Phi_f = tuple(tuple(float(v) for v in row) for row in self._Phi)
        self._Gam_f = tuple(float(v) for v in self._Gam)
        self._w2, self._c = float(self.w**2), float(2 * self.z * self.w)
        self._dt = dt

    def step(self, r: np.ndarray, dt: float):
        if dt != self._dt:
            self._matrices(dt)
        (p00, p01), (p10, p11) = self._Phi_f
        g0, g1 = self._Gam_f
        r = np.asarray(r, dtype=float)
        x = p00 * self.x + p01 * self.v + g0 * r
        v = p10 * self.x + p11 * self.v + g1 * r
        self.x, self.v = x, v
        w2, c = self._w2, self._c
        acc = w2 * (r - x) - c * v
        rd = np.zeros_like(x) if self.r_prev is None else (r - self.r_prev) / dt
        self.r_prev = r.copy()
        jerk = w2 * (rd - v) - c * acc
        return x.copy(), v.copy(), acc, jerk
