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

from .linalg import solve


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


def world_hold_offset(pose, pose_lock, point) -> np.ndarray:
    """Ours, the exact six-DOF hold (not the paper's): the deck-frame displacement that puts ``point``
    (deck frame, m) back at the world position it had under ``pose_lock``: T⁻¹ T_lock p − p, with
    T = ^IMU T_D (eq. (18), ``imu_to_deck``) now. The paper's terms (24)-(29) carry the IMU's
    translation into the deck frame but not the lever arm of roll, pitch and yaw about the IMU:
    a tip 5 m above the deck moves 0.26 m sideways in a 3° roll, and a 3° yaw swings a tip 6 m out
    by 0.3 m; they stay in the paper's form (tests/test_ninedof_stages.py)."""
    p = np.ones(4)
    p[:3] = np.asarray(point, dtype=float)[:3]
    w = np.asarray(pose_lock, dtype=float) @ p
    return solve(np.asarray(pose, dtype=float), w)[:3] - p[:3]


class PaperWorldTerms:
    """The paper's world-frame compensation (30)-(32) with its terms (18)-(29); the deck-frame terms
    (11)-(12), (17) stay on whatever S_WF (our reading of (30)-(32))."""

    name = "paper"

    def __init__(self, base) -> None:
        self.base = tuple(float(v) for v in base)

    def part(self, switch, dt: float, m, tip, target, payload_z: float) -> np.ndarray:
        """S_WF (x_WF,lock − x_WF) (3, m) for the measurement ``m`` (its IMU), pass 1's ``tip``."""
        wf = world_frame_terms(m.imu_pos, (m.roll, m.pitch, m.yaw), self.base, tip)
        return switch.step(dt, wf, payload_z)

    def deck_weight(self, strength: float) -> float:
        """The weight of the deck-frame terms at S_WF = ``strength``."""
        return 1.0


class ExactWorldHold:
    """Ours: the tip target held at its world position of the lock (``world_hold_offset``), blended
    in by S_WF, the deck-frame terms out by 1 − S_WF (in world frame the payload hangs plumb below a
    tip that is still in the world, so the deck tilt's offset x_DF and the cable factor z_DF would
    move it)."""

    name = "exact"

    def __init__(self, base) -> None:
        self.base = tuple(float(v) for v in base)

    def part(self, switch, dt: float, m, tip, target, payload_z: float) -> np.ndarray:
        surge, sway, heave = m.imu_pos
        pose = imu_to_deck(surge, sway, heave, m.roll, m.pitch, m.yaw, self.base)
        s = switch.advance(dt, pose, payload_z)
        return s * world_hold_offset(pose, switch.lock, target) if s > 0.0 else np.zeros(3)

    def deck_weight(self, strength: float) -> float:
        return 1.0 - strength


WORLD_TERMS = {"paper": PaperWorldTerms, "exact": ExactWorldHold}
"""[ninedof] world_terms: the world-frame compensation's form."""
