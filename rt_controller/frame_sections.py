"""The 9-DOF paper's Table 2 accounting (001_5b125b843d9ad4a2.txt, section 4.1): a run cut into
sections by the world-frame strength S_WF (eqs. (30)-(32)), with the payload's error in the deck
frame and in the world frame per section, and the actuators' mean speed.

A section is a run of ticks with S_WF = 0 (deck frame active), S_WF = 1 (world frame active) or in
between (a transition, excluded from the paper's averages). With the automated run's deck, world,
deck sequence the three non-transition sections are the paper's a, b, c (deck-frame error) and
d, e, f (world-frame error, the same spans).

Readings (ours, where the paper does not say):
- Deck-frame error: payload − desired payload (deck frame), RMSE per axis.
- World-frame error: the payload's world position (the STATE's ``payload_world``, ground truth;
  it equals eq. (18)'s ^IMU T_D applied to ``payload_deck``, tests/test_ninedof_stack.py) minus
  the desired payload on the ship at rest (deck axes = world axes), with each section's mean
  removed: world compensation holds the payload where it was when the frame locked, an offset set
  by the ship's pose at that moment and no tracking error.
- Mean actuator speed: the mean of |ḋ1|, |ḋ2|, |ḋ3| and the cable speed r_w |θ̇w| (m/s); the
  slew rate |θ̇0| (rad/s) beside it (the paper's "five crane actuators" in m/s does not say how
  it counts the slew).
Not real-time critical (summaries); a few µs per tick.
"""

from __future__ import annotations

import math

import numpy as np

from .config import stack_kind

LETTERS_DECK, LETTERS_WORLD = "abc", "def"


def _phase(s_wf: float) -> str:
    return "deck" if s_wf <= 0.0 else "world" if s_wf >= 1.0 else "transition"


class FrameSections:
    """Accumulates ticks into sections; ``summary()`` gives them and, for a deck-world-deck run, the
    paper's lettered sections and percent improvements (Table 2)."""

    def __init__(self, winch_radius: float = 1.0, t_from: float = 0.0) -> None:
        self.r_w = float(winch_radius)
        self.t_from = float(t_from)
        self.sections: list[dict] = []

    def add(self, t: float, s_wf: float, payload, desired, payload_world, qd) -> None:
        """One tick: run time ``t`` (s), S_WF, the payload and its desired position (deck frame, m), the
        payload in the world frame (m), and q̇ ([θ̇0, ḋ1, ḋ2, ḋ3, θ̇w, ...])."""
        if t < self.t_from:
            return
        phase = _phase(s_wf)
        if not self.sections or self.sections[-1]["phase"] != phase:
            self.sections.append(
                {
                    "phase": phase,
                    "t": [t, t],
                    "n": 0,
                    "dd": np.zeros(3),
                    "w": np.zeros(3),
                    "ww": np.zeros(3),
                    "v": 0.0,
                    "slew": 0.0,
                }
            )
        sec = self.sections[-1]
        p, d = np.asarray(payload, dtype=float), np.asarray(desired, dtype=float)
        ew = np.asarray(payload_world, dtype=float) - d  # up to a constant: the section's mean goes
        sec["t"][1] = t
        sec["n"] += 1
        sec["dd"] += (p - d) ** 2
        sec["w"] += ew
        sec["ww"] += ew**2
        sec["v"] += (abs(qd[1]) + abs(qd[2]) + abs(qd[3]) + self.r_w * abs(qd[4])) / 4.0
        sec["slew"] += abs(qd[0])

    def summary(self) -> dict:
        out = []
        for s in self.sections:
            n = max(1, s["n"])
            deck = np.sqrt(s["dd"] / n)
            mean = s["w"] / n
            world = np.sqrt(np.maximum(0.0, s["ww"] / n - mean**2))
            out.append(
                {
                    "phase": s["phase"],
                    "t_s": [round(s["t"][0], 3), round(s["t"][1], 3)],
                    "deck_rmse_m": [round(float(v), 5) for v in deck],
                    "deck_average_m": round(float(deck.mean()), 5),
                    "world_rmse_m": [round(float(v), 5) for v in world],
                    "world_average_m": round(float(world.mean()), 5),
                    "actuator_speed_m_s": round(s["v"] / n, 5),
                    "slew_rate_rad_s": round(s["slew"] / n, 5),
                }
            )
        res: dict = {"sections": out}
        main = [s for s in out if s["phase"] != "transition"]
        if [s["phase"] for s in main] == ["deck", "world", "deck"]:
            res["lettered"] = self._lettered(main)
            a, b, c = (s["deck_average_m"] for s in main)
            d, e, f = (s["world_average_m"] for s in main)
            res["table2"] = {
                **{k: s["deck_average_m"] for k, s in zip(LETTERS_DECK, main, strict=True)},
                **{k: s["world_average_m"] for k, s in zip(LETTERS_WORLD, main, strict=True)},
                "deck_improvement_pct": round(100.0 * (1.0 - 0.5 * (a + c) / b), 2) if b > 0 else math.nan,
                "world_improvement_pct": round(100.0 * (1.0 - e / (0.5 * (d + f))), 2) if d + f > 0 else math.nan,
                "speed_deck_m_s": round(0.5 * (main[0]["actuator_speed_m_s"] + main[2]["actuator_speed_m_s"]), 5),
                "speed_world_m_s": main[1]["actuator_speed_m_s"],
                "active_mean_m": round((a + c + e) / 3.0, 5),
                "active_pooled_m": round(self._active_pooled(), 5),
            }
        return res

    @staticmethod
    def _lettered(main: list[dict]) -> dict:
        """The paper's sections a-f (Table 2): the error frame, the compensation active, start and
        end (s), RMSE x, y, z and their average (m); improvement_pct for a, c (against b) and e
        (against the mean of d and f), as the paper computes them."""
        out: dict = {}
        for frame, letters in (("deck", LETTERS_DECK), ("world", LETTERS_WORLD)):
            for letter, sec in zip(letters, main, strict=True):
                out[letter] = {
                    "frame": frame,
                    "active": sec["phase"],
                    "t_s": sec["t_s"],
                    "rmse_m": sec[f"{frame}_rmse_m"],
                    "average_m": sec[f"{frame}_average_m"],
                }
        pct = lambda v, ref: round(100.0 * (1.0 - v / ref), 2) if ref > 0 else math.nan
        out["a"]["improvement_pct"] = pct(out["a"]["average_m"], out["b"]["average_m"])
        out["c"]["improvement_pct"] = pct(out["c"]["average_m"], out["b"]["average_m"])
        out["e"]["improvement_pct"] = pct(out["e"]["average_m"], 0.5 * (out["d"]["average_m"] + out["f"]["average_m"]))
        return out

    def _active_pooled(self) -> float:
        """Table 3's "average RMSE across sections a, e and c" (our reading: its 0.0546 m is not
        the plain mean of Table 2's a, c, e, 0.0419 m, seeds README): the RMSE per axis over the
        pooled ticks of a and c (deck-frame error) and e (world-frame error, its section mean
        removed), averaged over x, y, z. A long section weighs by its length."""
        main = [s for s in self.sections if s["phase"] != "transition"]
        a, b, c = main
        sq = a["dd"] + c["dd"] + (b["ww"] - b["w"] ** 2 / max(1, b["n"]))
        n = max(1, a["n"] + b["n"] + c["n"])
        return float(np.sqrt(np.maximum(0.0, sq) / n).mean())


def sections_for(cfg: dict, winch_radius: float, rmse_window: tuple[float, float]) -> FrameSections | None:
    """The accounting for a run of the 9-DOF stack ([stack] kind = "9dof"), from the RMSE window's
    start; None for other stacks."""
    if stack_kind(cfg) != "9dof":
        return None
    return FrameSections(winch_radius, rmse_window[0])
