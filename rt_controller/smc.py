"""Sliding mode controller through first-order actuators: 7-DOF paper eqs. (87)-(96), Table 8.

Plant model: M q̈ + a = F (eq. (56)), actuators γ̇ = −bγ + u, F = bγ (eqs. (88)-(89)).

    e   = q − q_dm                                   (96)
    s1  = ė + λ e                                    (94)
    u1  = −kα sat(Φα s1)                             (91)
    γ   = b⁻¹ (M q̈_d − M λ ė + a)                    (93)
    s2  = γ_a − (γ + b⁻¹ u1),  γ_a = F_applied / b   (95), our reading
    u2  = −kβ sat(Φβ s2)                             (92)
    u   = γ̇ + b γ + b⁻¹ u̇1 + u2                      (90)

Reading of eq. (95), printed "s2 = −u1": eqs. (90), (91), (93), (94) are the standard
backstepping design through the actuator lag (F* = M q̈_d − Mλė + a + u1 is the virtual
control of s1, γ* = F*/b), whose second surface is the actuator-state error
s2 = γ_a − γ*; with eq. (90) as printed this gives ṡ2 = −b s2 − u1 + u2, which is stable.
The plant reports the applied efforts, so γ_a is measured.

γ̇ = b⁻¹(Ṁ q̈_d + M q⃛_d − Ṁλė − Mλë + ȧ) and u̇1 = −kα Φα ṡ1 inside the boundary layer
(0 outside), with ṡ1 = ë + λė and ë = q̈ − q̈_d, q̈ estimated from the model as
M⁻¹(F_applied − a). All vectors are generalized (7): row 0 is the slew joint, whose
actuator effort is τa = −F0 / N (eq. (55)); rows 5, 6 (sway) are unactuated and dropped.
Pure: inputs in, efforts out; the model supplies M, a, Ṁ, ȧ.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sat(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -1.0, 1.0)


@dataclass(frozen=True)
class SmcGains:
    lam: np.ndarray        # λ (7)
    k_alpha: np.ndarray    # kα (7)
    phi_alpha: np.ndarray  # Φα (7)
    k_beta: np.ndarray     # kβ (7)
    phi_beta: np.ndarray   # Φβ (7)
    b: np.ndarray          # actuator constants b_i for the 7 rows (1/s); sway rows unused

    @classmethod
    def from_config(cls, cfg: dict, b5) -> "SmcGains":
        b = np.concatenate([np.asarray(b5, float), [1.0, 1.0]])
        return cls(*(np.asarray(cfg[k], float) for k in ("lambda", "k_alpha", "phi_alpha", "k_beta", "phi_beta")), b)


@dataclass
class SmcOutput:
    u_gen: np.ndarray      # generalized actuator inputs (7), eq. (90)
    efforts: np.ndarray    # actuator commands [τa, Fb, Fc, Fd, τw]
    s1: np.ndarray
    s2: np.ndarray
    qdd_est: np.ndarray


class SlidingModeController:
    def __init__(self, model, gains: SmcGains) -> None:
        self.model = model
        self.g = gains
        self.N = model.p.N

    def gen_from_efforts(self, f5) -> np.ndarray:
        """Generalized forces of actuator efforts (eq. (55))."""
        return np.array([-self.N * f5[0], f5[1], f5[2], f5[3], f5[4], 0.0, 0.0])

    def step(self, q, qd, f_applied, qd_ref, roll, pitch, roll_rate, pitch_rate) -> SmcOutput:
        """q_ref = (q_d, q̇_d, q̈_d, q⃛_d), each 7 long (sway rows: π/2, 0 and zeros)."""
        g = self.g
        qdm, qdm_d, qdm_dd, qdm_ddd = qd_ref
        F_a = self.gen_from_efforts(f_applied)
        M, a = self.model.M_a(q, qd, roll, pitch)
        qdd = np.linalg.solve(M, F_a - a)                                   # model estimate of q̈
        _, _, Md, ad = self.model.full(q, qd, qdd, roll, pitch, roll_rate, pitch_rate)
        e, ed, edd = q - qdm, qd - qdm_d, qdd - qdm_dd                       # (96)
        s1 = ed + g.lam * e                                                 # (94)
        z = g.phi_alpha * s1
        u1 = -g.k_alpha * sat(z)                                            # (91)
        s1d = edd + g.lam * ed
        u1d = np.where(np.abs(z) < 1.0, -g.k_alpha * g.phi_alpha * s1d, 0.0)
        gamma = (M @ qdm_dd - M @ (g.lam * ed) + a) / g.b                   # (93)
        gamma_d = (Md @ qdm_dd + M @ qdm_ddd - Md @ (g.lam * ed) - M @ (g.lam * edd) + ad) / g.b
        s2 = F_a / g.b - (gamma + u1 / g.b)                                  # (95), reading above
        u2 = -g.k_beta * sat(g.phi_beta * s2)                               # (92)
        u = gamma_d + g.b * gamma + u1d / g.b + u2                          # (90)
        u[5:] = 0.0
        efforts = np.array([-u[0] / self.N, u[1], u[2], u[3], u[4]])
        return SmcOutput(u, efforts, s1, s2, qdd)
