"""What the operator's keys and sticks mean: pure, clock-free (the console's loop calls it).

Keyboard (a terminal sees key presses, not releases, so the rate is a throttle): each press of
a/d, w/s, r/f steps the payload rate by ``step`` m/s in −x/+x, −y/+y (w: towards the bow, deck y
points to the stern), +z/−z; space stops all three; m presses the frame button (deck <-> world);
e toggles the dead-man enable; q quits. Gamepad: the left stick's x, y and the right stick's y
scaled to ``max_rate``, a button for the frame, one held as the dead man.
"""

from __future__ import annotations

from dataclasses import dataclass, field

FRAME_DECK, FRAME_WORLD = 1, 2
KEYS = {"a": (0, -1), "d": (0, 1), "w": (1, -1), "s": (1, 1), "r": (2, 1), "f": (2, -1)}


@dataclass
class Controls:
    """The console's output state: what each OPERATOR datagram carries."""

    step: float = 0.05  # m/s per key press
    max_rate: float = 0.5  # m/s per axis
    rate: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    enable: bool = True
    press: int = 0
    frame: int = 0  # the frame of the last press (0: none yet)
    quit: bool = False

    def key(self, k: str) -> None:
        """One key press (names: a d w s r f space m e q); unknown keys are ignored."""
        if k in KEYS:
            axis, sign = KEYS[k]
            v = self.rate[axis] + sign * self.step
            self.rate[axis] = round(max(-self.max_rate, min(self.max_rate, v)), 6)
        elif k == "space":
            self.rate = [0.0, 0.0, 0.0]
        elif k == "m":
            self.press += 1
            self.frame = FRAME_DECK if self.frame == FRAME_WORLD else FRAME_WORLD
        elif k == "e":
            self.enable = not self.enable
        elif k == "q":
            self.quit = True

    def sticks(self, lx: float, ly: float, ry: float, deadzone: float = 0.08) -> None:
        """Gamepad axes in [−1, 1] (left x, left y, right y; y up = positive): the rate, with a
        deadzone around centre."""

        def shape(v: float) -> float:
            v = max(-1.0, min(1.0, v))
            return 0.0 if abs(v) < deadzone else (v - deadzone * (1 if v > 0 else -1)) / (1.0 - deadzone)

        self.rate = [self.max_rate * shape(lx), -self.max_rate * shape(ly), self.max_rate * shape(ry)]
