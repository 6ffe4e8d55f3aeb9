"""Deck and world frames, for any crane on the ship: gravity in the deck frame, the apparent
gravity of an accelerating deck, and the deck-to-world rotation.

7-DOF paper (../shared/seeds/000_b9ee4bbc174662ee.txt) section 3.3, eqs. (37)-(42); 9-DOF
paper (001_5b125b843d9ad4a2.txt) eqs. (19)-(22). Deck frame: X to port, Y to the stern,
Z up; roll Θr positive port side up, pitch Φp positive bow down, yaw positive bow to port.
Functions taking ``o`` accept a math namespace (numbers by default, or the CasADi
namespace of a model's kinematics, which builds its equations of motion with them).
Pure; real-time safe.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

_NUM = SimpleNamespace(sin=math.sin, cos=math.cos, vec=lambda *xs: np.array(xs, dtype=float))


def gravity_up(roll, pitch, o=_NUM):
    """Unit vector opposite to gravity in the deck frame, eq. (42) divided by g.

    Roll Θr positive port side up, pitch Φp positive bow down (section 3.3).
    Potential energy is U_i = m_i g (up · p_i), eq. (54).
    """
    return o.vec(o.sin(roll) * o.cos(pitch), o.sin(pitch), o.cos(roll) * o.cos(pitch))


def apparent_up(roll, pitch, yaw, acc_world, g) -> np.ndarray:
    """Unit 'up' of the apparent gravity in the deck frame: the direction a plumb line hangs
    when its pivot accelerates by acc_world (m/s², world axes x = sway, y = −surge, z = heave,
    9-DOF eq. (19)). Ours, not in the papers: with acc_world = 0 it is gravity_up (eq. (42))."""
    fx, fy, fz = acc_world[0], acc_world[1], g + acc_world[2]
    # ^W R_D^T f_world, world_rotation's product written out (R^T = R_y(Θ) R_x(−Φ) R_z(−Ψ))
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    ax, ay = cy * fx + sy * fy, -sy * fx + cy * fy  # R_z(−Ψ)
    by, bz = cp * ay + sp * fz, -sp * ay + cp * fz  # R_x(−Φ)
    dx, dz = cr * ax + sr * bz, -sr * ax + cr * bz  # R_y(Θ)
    n = math.sqrt(dx * dx + by * by + dz * dz)
    return np.array((dx / n, by / n, dz / n))


def world_rotation(roll, pitch, yaw) -> np.ndarray:
    """^W R_D = R_z(Ψ) R_x(Φ) R_y(-Θ): deck-frame vectors to world frame, eqs. (37)-(40) / 9-DOF (20)-(22)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(-roll),
        math.sin(-roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    Ry = np.array([[cr, 0, sr], [0, 1, 0], [-sr, 0, cr]])
    return Rz @ Rx @ Ry
