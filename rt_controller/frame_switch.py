"""Deck- and world-frame compensation combined, with the smooth switch between them: the 9-DOF
paper's section 3.2.3, eqs. (30)-(32) (001_5b125b843d9ad4a2.txt).

    x_dm = x_d + x_DF + S_WF (x_WF,lock − x_WF)          (30)-(32), per axis

World frame on: the current x_WF, y_WF, z_WF are locked and the strength S_WF ramps 0 → 1 over
``ramp_s`` (5 s); off: S_WF ramps 1 → 0 over ``ramp_s``. Automatic (the paper's automated run):
on when z_d + z_i,payload falls below ``z_thresh`` (−1 m: a metre below the deck), off when it rises
above; these are edges, so an operator's manual switch (``request``) holds until the next crossing.

Ours where the paper is silent: a switch back to world frame while S_WF is still ramping down keeps
the lock and ramps up from the current S_WF (the paper sets S_WF to 0 and locks anew, which would
move the tip by S_WF (x_WF,lock − x_WF) in one step); with S_WF = 0 the two are the same. Pure and
clock-free (time advances by the ``dt`` given); real-time safe.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


class Frame(Enum):
    DECK = "deck"
    WORLD = "world"


@dataclass(frozen=True)
class FrameSwitchConfig:
    ramp_s: float = 5.0  # s, 0 → 1 and 1 → 0 (section 3.2.3)
    z_thresh: float = -1.0  # m, deck frame (section 4.1)
    automatic: bool = True

    def __post_init__(self) -> None:
        if not self.ramp_s > 0:
            raise ValueError(f"frame switch: ramp_s must be > 0 s, got {self.ramp_s}")


class FrameSwitch:
    """S_WF, the locked world-frame terms and the frame asked for (``frame``)."""

    def __init__(self, cfg: FrameSwitchConfig, frame: Frame = Frame.DECK) -> None:
        self.cfg = cfg
        self.frame = frame
        self.strength = 1.0 if frame is Frame.WORLD else 0.0  # S_WF
        self.lock: np.ndarray | None = None
        self._below: bool | None = None  # z_d + z_i,payload below z_thresh at the last step
        self._pending_lock = frame is Frame.WORLD

    def request(self, frame: Frame) -> None:
        """The operator's switch (console button): held until the next threshold crossing."""
        if frame is Frame.WORLD and self.frame is Frame.DECK and self.strength == 0.0:
            self._pending_lock = True
        self.frame = frame

    def step(self, dt: float, wf, payload_z: float) -> np.ndarray:
        """Advance by ``dt`` (s) with the world-frame terms ``wf`` = [x_WF, y_WF, z_WF] (m) and the
        desired payload height ``payload_z`` = z_d + z_i,payload (m, deck frame); returns the
        world-frame part of eqs. (30)-(32), S_WF (x_WF,lock − x_WF) (3, m)."""
        self.advance(dt, wf, payload_z)
        return self.strength * (self.lock - np.asarray(wf, dtype=float))

    def advance(self, dt: float, current, payload_z: float) -> float:
        """``step`` without the paper's difference: the switching, the lock of ``current`` (any array:
        the paper's terms, or the ship's pose for the exact hold) on activation and the ramp; S_WF."""
        wf = np.asarray(current, dtype=float)
        if self.cfg.automatic:
            below = payload_z < self.cfg.z_thresh
            if self._below is not None and below != self._below:
                self.request(Frame.WORLD if below else Frame.DECK)
            elif self._below is None and below:
                self.request(Frame.WORLD)
            self._below = below
        if self._pending_lock or self.lock is None:
            self.lock = wf.copy()  # on activation: S_WF is 0, the lock is the terms now
            self._pending_lock = False
        rate = dt / self.cfg.ramp_s
        target = 1.0 if self.frame is Frame.WORLD else 0.0
        if target > self.strength:
            self.strength = min(target, self.strength + rate)
        else:
            self.strength = max(target, self.strength - rate)
        return self.strength
