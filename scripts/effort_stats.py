"""How a run's commands sit against the actuators' limits, from its ticks.csv.

    python scripts/effort_stats.py RUN_DIR [RUN_DIR ...]

Per actuator (the ticks.csv columns u_*): the share of ticks at its largest |command| (the
saturation the controller clamps to, when the run reached it) and the sign reversals per second;
and the share of ticks with any command clamped (summary.json clamped_commands / ticks).
docs/design-notes.md §14 ("The SMC's commands are at an actuator limit on most ticks").
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def effort_stats(run: Path) -> dict:
    """{"clamped": share, actuator: (share at ±max, reversals per s)} of one run directory."""
    d = np.genfromtxt(run / "ticks.csv", delimiter=",", names=True)
    names = d.dtype.names or ()
    span = float(d["t"][-1] - d["t"][0]) or 1.0
    out: dict = {}
    s = json.loads((run / "summary.json").read_text())
    out["clamped"] = s.get("clamped_commands", 0) / max(1, s["ticks"])
    for c in (n for n in names if n.startswith("u_")):
        u = d[c]
        top = float(np.abs(u).max())
        at = float(np.mean(np.abs(u) >= 0.999 * top)) if top > 0 else 0.0
        out[c[2:]] = (at, float(np.sum(np.diff(np.sign(u)) != 0)) / span)
    return out


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    for a in argv:
        if not (Path(a) / "ticks.csv").is_file() or not (Path(a) / "summary.json").is_file():
            print(f"effort_stats: {a}: expected a run directory with ticks.csv and summary.json", file=sys.stderr)
            return 2
        st = effort_stats(Path(a))
        cells = "  ".join(f"{k} {v[0] * 100:.0f}%/{v[1]:.0f}/s" for k, v in st.items() if k != "clamped")
        print(f"{a}: clamped {st['clamped'] * 100:.1f}% of ticks | at ±max / reversals: {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
