"""Per-tick timing accounting of the real-time loop: HDR histograms, misses, a cyclictest-like line.

Recorded per tick (µs): wake-up lateness (actual wake − deadline), stack compute time,
state age (tick time − the STATE's send time; one host, one CLOCK_MONOTONIC), round trip
(the plant's measurement, echoed in STATE.cmd_rtt_ns). Percentiles come from HDR
histograms (the hdrhistogram package, 1 µs resolution, 3 significant digits, up to 60 s).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from hdrh.histogram import HdrHistogram

FIELDS = ("lateness", "compute", "rtt", "state_age")


def _hist() -> HdrHistogram:
    return HdrHistogram(1, 60_000_000, 3)


LIVE_RATIO = 1.05  # live percentile buckets: 5% wide, 1 us .. 60 s in 366 buckets
_LIVE_LOG = math.log(LIVE_RATIO)
_LIVE_N = int(math.log(60e6) / _LIVE_LOG) + 2


class LiveQuantile:
    """O(1)-per-sample log-bucket counts for a live percentile (within 5%) on the progress line;
    the HDR histogram stays the reference for reported figures."""

    def __init__(self) -> None:
        self.counts = [0] * _LIVE_N
        self.n = 0

    def add(self, us: float) -> None:
        self.counts[min(_LIVE_N - 1, int(math.log(max(us, 1.0)) / _LIVE_LOG))] += 1
        self.n += 1

    def quantile(self, q: float) -> float:
        if not self.n:
            return 0.0
        need, acc = q * self.n, 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc >= need:
                return LIVE_RATIO ** (i + 1)
        return LIVE_RATIO**_LIVE_N


@dataclass
class TickStats:
    hist: dict = field(default_factory=lambda: {k: _hist() for k in FIELDS})
    ticks: int = 0
    deadline_misses: int = 0
    miss_causes: Counter = field(default_factory=Counter)
    skipped_cycles: int = 0
    replayed: int = 0  # NRT: re-sent states answered with the command already computed
    late_states: int = 0  # ticks run on a STATE that arrived after the tick's deadline, within the grace
    catch_ups: int = 0  # ticks that found an earlier period's STATE unused and ran again at once for this one's
    nonfinite: int = 0
    clamped: int = 0
    commands_sent: int = 0
    misses: list = field(default_factory=list)  # (sim time, wall time, cause, tick CPU time us or ""), first 10000
    _win_max: dict = field(default_factory=lambda: {k: 0.0 for k in FIELDS})
    _sum: dict = field(default_factory=lambda: {k: 0.0 for k in FIELDS})
    _n: dict = field(default_factory=lambda: {k: 0 for k in FIELDS})
    live: dict = field(default_factory=lambda: {k: LiveQuantile() for k in FIELDS})

    def record(self, name: str, us: float) -> None:
        if us >= 0:
            self.hist[name].record_value(max(1, int(us)))
            self._sum[name] += us
            self._n[name] += 1
            self.live[name].add(us)
            if us > self._win_max[name]:
                self._win_max[name] = us

    def miss(self, cause: str, t_sim: float, t_wall: float, cpu_us: float | None = None) -> None:
        """One deadline miss; ``cpu_us``: the tick's own CPU time (long_compute), which tells a
        slow computation from one the machine preempted or stole the vCPU from."""
        self.deadline_misses += 1
        self.miss_causes[cause] += 1
        if len(self.misses) < 10000:
            self.misses.append((t_sim, t_wall, cause, "" if cpu_us is None else f"{cpu_us:.0f}"))

    def pct(self, name: str) -> dict:
        h = self.hist[name]
        if h.get_total_count() == 0:
            return {"p50": None, "p99": None, "max": None}
        return {"p50": h.get_value_at_percentile(50), "p99": h.get_value_at_percentile(99), "max": h.get_max_value()}

    def line(self) -> str:
        """cyclictest-like live line from O(1) counters (HDR percentiles are pure Python and take
        milliseconds: they are computed at the end only): lateness avg and max since the last
        line, compute max since the last line, misses. Resets the window maxima."""
        lat, comp = self._win_max["lateness"], self._win_max["compute"]
        avg = self._sum["lateness"] / max(1, self._n["lateness"])
        self._win_max = {k: 0.0 for k in FIELDS}
        return (
            f"T: C:{self.ticks:8d} Lat Avg:{avg:8.1f} Max(1s):{lat:8.0f} | Comp Max(1s):{comp:6.0f} | "
            f"Miss:{self.deadline_misses} Skip:{self.skipped_cycles}"
        )

    def save(self, directory: Path) -> None:
        """Encoded HDR histograms (base64, mergeable with hdrh tools), one file per field."""
        directory.mkdir(parents=True, exist_ok=True)
        for k, h in self.hist.items():
            (directory / f"{k}.hdr").write_bytes(h.encode())
