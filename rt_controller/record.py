"""The record of a run: ticks.csv (streamed), timing histograms, misses, sessions, diagnostics,
and the typed result that ``summary.json`` is written from.

Both the two-process controller (rt_controller/manager.py) and the in-process runner
(runner/lockstep.py) log through ``RunRecord.log_tick`` and return a ``RunResult``, so their
ticks.csv have the same columns and, in NRT, the same values in every column that does not
measure time. ``log_tick`` is real-time safe (a row appended to a small buffer; the CSV is
written every ticklog.FLUSH_ROWS rows).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import protocol as proto

from .envelope import Envelope
from .frame_sections import FrameSections
from .models.base import CraneModel
from .stack import StackOutput
from .ticklog import TickLog
from .timing import TickStats

log = logging.getLogger("crane-controller")

TIMING_COLUMNS = ("lateness_us", "compute_us", "state_age_us", "rtt_us")
"""ticks.csv columns that measure time (every other column is determined by the run)."""


def tick_header(model: CraneModel) -> list[str]:
    """ticks.csv columns for ``model`` (joint and actuator names from the model)."""
    return (
        ["t", "payload_x", "payload_y", "payload_z", "desired_x", "desired_y", "desired_z", "l8", "l_d"]
        + [f"q_{n}" for n in model.dof_names]
        + [f"qdes_{n}" for n in model.dof_names]
        + [f"u_{n}" for n in model.actuator_names]
        + ["xi_x", "xi_y", "xi_z", "xi_l", "sup_level", "sup_authority", "s_wf"]
        + list(TIMING_COLUMNS)
        + ["flags"]
    )


@dataclass
class RunResult:
    """What a run determined (the same for the in-process and the two-process run of an NRT
    scenario) and, in ``details``, what depends on how it ran (timing, datagrams, sessions).
    ``summary.json`` is ``to_summary()``."""

    scenario: str
    mode: str
    modifier: str
    rate_hz: float
    duration_s: float
    rmse_window_s: tuple[float, float]
    rmse_m: dict[str, float | None]
    ticks: int
    sim_time_s: float
    nonfinite_suppressed: int = 0
    clamped_commands: int = 0
    error: str | None = None
    wall_s: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)

    def to_summary(self) -> dict:
        d = asdict(self)
        details = d.pop("details")
        d["rmse_window_s"] = list(self.rmse_window_s)
        if d["error"] is None:
            d.pop("error")
        return {**d, **details}

    @classmethod
    def from_summary(cls, s: dict) -> RunResult:
        core = {
            k: s[k] for k in ("scenario", "mode", "modifier", "rate_hz", "duration_s", "rmse_m", "ticks", "sim_time_s")
        }
        known = set(core) | {"rmse_window_s", "nonfinite_suppressed", "clamped_commands", "error", "wall_s"}
        return cls(
            **core,
            rmse_window_s=tuple(s["rmse_window_s"]),
            nonfinite_suppressed=s.get("nonfinite_suppressed", 0),
            clamped_commands=s.get("clamped_commands", 0),
            error=s.get("error"),
            wall_s=s.get("wall_s", 0.0),
            details={k: v for k, v in s.items() if k not in known},
        )

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_summary(), indent=2))


class RunRecord:
    """ticks.csv, timing statistics, misses and diagnostics of one run (not the sessions: the manager's)."""

    def __init__(
        self,
        model: CraneModel,
        out: Path | None,
        rmse_window: tuple[float, float],
        diagnostics: dict | None = None,
        period_s: float = 0.01,
        sections: FrameSections | None = None,
    ) -> None:
        """``sections``: the 9-DOF stack's Table 2 accounting (rt_controller/frame_sections.py), or None."""
        self.model = model
        self.out = out
        self.header = tick_header(model)
        self.ticklog = TickLog(out / "ticks.csv" if out else None, self.header, rmse_window)
        self.stats = TickStats()
        self.thresholds = diagnostics
        self.diag_counts: dict = {}
        self._diag_last: dict = {}
        self._nan_dof = [math.nan] * model.n_dof
        self.envelope = Envelope(model, period_s)
        self.period = period_s
        self.supervisor_events: list[dict] = []
        self.below_full_ticks = 0
        self.sections = sections

    def log_tick(self, t: float, st: proto.State, out: StackOutput | None, u: np.ndarray, timing: tuple) -> None:
        """One ticks.csv row: run time ``t`` (s), the STATE, the stack's output, the command sent and
        ``timing`` = (lateness, compute, state age, round trip) in µs (NaN where not measured)."""
        if out is not None:
            self.envelope.observe(st, out.payload_desired, out.l8)
        else:
            self.envelope.observe(st)
        if out is not None:
            row = (
                t,
                *st.payload_deck,
                *out.payload_desired,
                out.l8,
                out.x_d[3],
                *st.q,
                *out.q_d,
                *u,
                *out.xi,
                out.level,
                out.authority,
                out.world_strength,
                *timing,
                st.flags,
            )
            if out.events:
                for ev in out.events:
                    self.supervisor_events.append(
                        {
                            "t": round(t, 4),
                            "from": ev.level_from.name.lower(),
                            "to": ev.level_to.name.lower(),
                            "reason": ev.reason,
                        }
                    )
                    log.warning(
                        "supervisor: %s -> %s at t=%.2f s (%s)", ev.level_from.name, ev.level_to.name, t, ev.reason
                    )
            if out.level:
                self.below_full_ticks += 1
            if self.sections is not None:
                self.sections.add(t, out.world_strength, st.payload_deck, out.payload_desired, st.payload_world, st.qd)
        else:
            row = (
                t,
                *st.payload_deck,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                *st.q,
                *self._nan_dof,
                *u,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                *timing,
                st.flags,
            )
        self.ticklog.append(row)

    def diagnose(self, late_us: float, compute_us: float, t_sim: float) -> None:
        """ros2_control-style thresholds (configs/controller.toml [diagnostics]), logged at most once a second."""
        d = self.thresholds
        if d is None:
            return
        for name, v in (("lateness", late_us), ("compute", compute_us)):
            level = (
                logging.ERROR if v > d[f"error_{name}_us"] else logging.WARNING if v > d[f"warn_{name}_us"] else None
            )
            if level is None:
                continue
            self.diag_counts[(name, level)] = self.diag_counts.get((name, level), 0) + 1
            now = time.monotonic()
            if now - self._diag_last.get(name, 0.0) >= 1.0:
                self._diag_last[name] = now
                log.log(
                    level,
                    "%s %.0f us over its %s threshold at t=%.2f s (%d such ticks so far)",
                    name,
                    v,
                    "error" if level == logging.ERROR else "warning",
                    t_sim,
                    self.diag_counts[(name, level)],
                )

    def supervisor_summary(self) -> dict:
        """Transitions of the stack's supervisor (rt_controller/supervisor.py) and time spent below FULL."""
        return {
            "transitions": len(self.supervisor_events),
            "events": self.supervisor_events[:200],
            "below_full_s": round(self.below_full_ticks * self.period, 4),
        }

    def sections_summary(self) -> dict:
        """{"frame_sections": ..., "sections": the paper's a-f} for a 9-DOF stack run
        (rt_controller/frame_sections.py; "sections" only for a deck-world-deck run), else {}."""
        if self.sections is None:
            return {}
        fs = self.sections.summary()
        return {"frame_sections": fs, **({"sections": fs.pop("lettered")} if "lettered" in fs else {})}

    def diagnostics_summary(self) -> dict:
        return {f"{n}_{logging.getLevelName(lv).lower()}": c for (n, lv), c in self.diag_counts.items()}

    def rmse(self) -> dict:
        """Payload tracking RMSE (m) over the scenario window (rt_controller/ticklog.py)."""
        return self.ticklog.rmse()

    def close(self) -> None:
        self.ticklog.close()

    def write(self, out: Path) -> None:
        """ticks.csv (closed), hdr/*.hdr and misses.csv in ``out``."""
        out.mkdir(parents=True, exist_ok=True)
        self.ticklog.close()
        self.stats.save(out / "hdr")
        with open(out / "misses.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_sim", "t_wall", "cause", "cpu_us"])
            w.writerows(self.stats.misses)
