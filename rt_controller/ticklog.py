"""Per-tick log of a run: streamed to ticks.csv in small batches, with the payload-tracking
RMSE accumulated on the fly, so memory stays flat over an hour-long soak (a list of
per-tick rows grows by ~50 MB per simulated hour at 100 Hz).

Row layout: Controller.CSV_HEADER; columns 1-3 payload x, y, z, 4-6 desired, 7 l8, 8 l_d.
RMSE as the 7-DOF paper defines it: payload position minus desired in the deck frame,
over the scenario's window (scenario 1: after the first 5 s).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

FLUSH_ROWS = 8  # ~0.2 ms of csv writing at a time, after the tick's COMMAND is sent: shorter than the plant's
# period of physics, so an NRT lockstep does not wait for it (50 rows took 1.3 ms, once every 50 ticks)


class TickLog:
    def __init__(self, path: Path | None, header: list[str], window: tuple[float, float]) -> None:
        self.window = window
        self._buf: list[tuple] = []
        self._f = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(path, "w", newline="")
            self._w = csv.writer(self._f)
            self._w.writerow(header)
        self._sq = [0.0, 0.0, 0.0, 0.0]
        self._n = [0, 0, 0, 0]
        self.rows = 0
        self.last_t = 0.0

    def append(self, row: tuple) -> None:
        self.rows += 1
        self.last_t = row[0]
        if self.window[0] <= row[0] <= self.window[1]:
            for i, e in enumerate((row[1] - row[4], row[2] - row[5], row[3] - row[6], row[7] - row[8])):
                if not math.isnan(e):
                    self._sq[i] += e * e
                    self._n[i] += 1
        if self._f is not None:
            self._buf.append(row)
            if len(self._buf) >= FLUSH_ROWS:
                self.flush()

    def flush(self) -> None:
        if self._f is not None and self._buf:
            self._w.writerows(self._buf)
            self._buf.clear()

    def rmse(self) -> dict:
        return {k: (math.sqrt(s / n) if n else None) for k, s, n in zip("xyzl", self._sq, self._n)}

    def close(self) -> None:
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None
