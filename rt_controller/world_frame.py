"""World-frame compensation terms x_WF, y_WF, z_WF from the ship's six-DOF motion: the 9-DOF paper's
section 3.2.2, eqs. (18)-(29) (001_5b125b843d9ad4a2.txt).

Inputs as the protocol's IMU fields give them (SPEC.md section 2): surge Y_s, sway X_s, heave Z_h (m)
and roll Θ_r, pitch Φ_p, yaw Ψ_y (rad), in the paper's sign conventions; the crane's mounting
offset (x_B, y_B, z_B) from the IMU to the crane's base (deck frame, m); the tip (x_tip, y_tip,
z_tip) in the deck frame (m). Two forms, which tests/test_ninedof_stages.py checks against each
other: the transforms (18)-(24), (27)-(28) (``world_frame_terms``) and the paper's closed forms
(25), (26), (29) (``world_frame_terms_closed``). On a level ship at rest x_WF = x_B, y_WF = y_B,
z_WF = Z_h + z_B. Pure; real-time safe.
"""

from __future__ import annotations

import math

import numpy as np


def _translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_Yaw · R_Pitch · R_Roll, eqs. (20)-(22) (roll negated: the IMU is left-handed)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(-roll), math.sin(-roll)
    R = np.eye(4)
    R[:3, :3] = (
        np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        @ np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
        @ np.array([[cr, 0.0, sr], [0.0, 1.0, 0.0], [-sr, 0.0, cr]])
    )
    return R


def imu_to_deck(surge: float, sway: float, heave: float, roll: float, pitch: float, yaw: float, base) -> np.ndarray:
    """^IMU T_D, eq. (18): T_xyz,IMU (19, surge negated) · R_Yaw · R_Pitch · R_Roll · T_xyz,D (23)."""
    xb, yb, zb = (float(v) for v in base)
    return _translation(sway, -surge, heave) @ _rotation(roll, pitch, yaw) @ _translation(xb, yb, zb)


def world_frame_terms(imu_pos, imu_rpy, base, tip) -> np.ndarray:
    """[x_WF, y_WF, z_WF] by the transforms: eqs. (24) (x, y) and (27)-(28) (z). ``imu_pos`` =
    (surge, sway, heave), ``imu_rpy`` = (roll, pitch, yaw) as in the STATE; ``base``, ``tip``: see
    the module docstring."""
    surge, sway, heave = (float(v) for v in imu_pos)
    roll, pitch, yaw = (float(v) for v in imu_rpy)
    T = imu_to_deck(surge, sway, heave, roll, pitch, yaw, base)
    Rinv = _rotation(roll, pitch, yaw).T  # [R_Roll]⁻¹ [R_Pitch]⁻¹ [R_Yaw]⁻¹
    wf_xy = Rinv @ T  # (24)
    xt, yt, zt = (float(v) for v in tip)
    proj = T @ _translation(xt - zt * math.sin(roll), yt - zt * math.sin(pitch), 0.0)  # (27)
    wf_z = Rinv @ _translation(0.0, 0.0, proj[2, 3])  # (28)
    return np.array([wf_xy[0, 3], wf_xy[1, 3], wf_z[2, 3]])


def world_frame_terms_closed(imu_pos, imu_rpy, base, tip) -> np.ndarray:
    """The same terms by the paper's closed forms, eqs. (25), (26) and (29)."""
    Ys, Xs, Zh = (float(v) for v in imu_pos)
    Th, Ph, Ps = (float(v) for v in imu_rpy)
    xB, yB, zB = (float(v) for v in base)
    xt, yt, zt = (float(v) for v in tip)
    c, s = math.cos, math.sin
    x = (c(Ps) * s(Ph) * Ys + s(Ph) * s(Ps) * Xs + c(Ph) * Zh) * s(Th) + (c(Ps) * Xs - s(Ps) * Ys) * c(Th) + xB
    y = -c(Ps) * c(Ph) * Ys - s(Ps) * c(Ph) * Xs + s(Ph) * Zh + yB
    inner = (c(Th) ** 2 * zt + c(Th) * zB + (xB + xt) * s(Th) - zt) * c(Ph)
    z = c(Th) * c(Ph) * (c(Ph) ** 2 * zt + inner + (yB + yt) * s(Ph) - zt + Zh)
    return np.array([x, y, z])
