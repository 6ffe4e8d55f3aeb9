"""crane-tables --quick: the 7-DOF paper's headline, Table 5 and Table 6 (issue 14) and the 9-DOF
paper's Tables 2-4 (issue 18) on the campaign engine, each with the paper's settings and ours beside
the paper's printed numbers."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.process, pytest.mark.slow]


def _quick_tables(out, parts: str) -> dict:
    """crane-tables --quick --only ``parts`` into ``out`` (2 workers); its ledger."""
    r = subprocess.run(
        [sys.executable, "-m", "campaigns.tables", "--quick", "--only", parts]
        + ["--out", str(out), "--quiet", "--workers", "2"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "ledger.json").read_text())


def test_quick_tables_end_to_end(tmp_path):
    """22 runs of 40 s (headline s1; Table 5's ideal and x1.2/x1.2 cells; Table 6 at scale 1 with
    the ideal and the +20% twin). Measured (mujoco, seed 6): ours s1 static 78%, self-tuning 78%
    (paper settings 24%, 17%; paper printed 63%, 73%); Table 5 x1.2/x1.2 ours +0.9% static,
    +1.3% self-tuning (before the SMC took the measured q̈ the crane sank into its end stops:
    +3453%); Table 6 ours 79% ideal and 79% with errors."""
    out = tmp_path / "tables"
    ledger = _quick_tables(out, "headline,table5,table6")
    for name in ("report.md", "results.csv", "tables.csv", "ledger.json", "reductions.png", "table5.png"):
        assert (out / name).stat().st_size > 0, name
    assert ledger["runs"] == 22 and ledger["failed"] == 0, ledger
    report = (out / "report.md").read_text()
    for printed in ("63%", "73%", "+56%", "+6%", "85%", "88%"):  # the paper's numbers, beside ours
        assert printed in report, printed
    cells = list(csv.DictReader(open(out / "tables.csv")))
    ours = [c for c in cells if c["variant"] == "ours"]
    head = {c["modifier"]: float(c["reduction"]) for c in ours if c["table"] == "headline"}
    assert head["static"] >= 0.6 and head["selftune"] >= 0.6, head
    t5 = [c for c in ours if c["table"] == "table5" and c["mass_scale"] == "1.2"]
    assert len(t5) == 2 and all(abs(float(c["change"])) <= 0.25 for c in t5), t5  # paper: +6% / +56%
    t6 = [c for c in ours if c["table"] == "table6"]
    assert len(t6) == 2 and all(float(c["reduction_xy"]) >= 0.6 for c in t6), t6


def test_quick_ninedof_tables_end_to_end(tmp_path):
    """crane-tables --quick --only kbc9-table2,kbc9-table3,kbc9-table4 (issue 18): 7 runs of the 9-DOF
    automated run (130 s; mujoco, seed 6): Table 2 with the paper's settings, ours, ours with the
    exact world hold, and compensation off; Tables 3-4's heavy payload in wind, self-tuning on and
    frozen, double and single pendulum. Measured on seed 6 with the SMC's kβ at 4× Table 8's and
    the sway damper on (2026-12-22; seeds 7, 8 the same directions, design-notes §14): ours a/c/e
    improvement 84/68/81%, a 0.107 m against 0.165 m off, e 0.131 m against 0.648 m off; the
    paper's reading (ξ, Υ adapting in world frame too, no damper) 63/43/33%, e 0.54 m; Table 3's
    heavy payload in wind +0.7%, Table 4's double vs single 0.16%. With the SMC's layers of design-notes
    §16 (the relay gone): ours e 0.128 m against the paper's reading 0.169 m (3 seeds: 0.105 / 0.190)."""
    out = tmp_path / "tables9"
    ledger = _quick_tables(out, "kbc9-table2,kbc9-table3,kbc9-table4")
    assert ledger["runs"] == 7 and ledger["failed"] == 0, ledger
    report = (out / "report.md").read_text()
    for printed in ("98.73%", "92.70%", "0.0546", "+0.04%", "-16.84%", "0.38%", "0.1365"):  # the paper's, beside ours
        assert printed in report, printed
    cells = list(csv.DictReader(open(out / "tables.csv")))
    t2 = {(c["variant"], c["section"]): c for c in cells if c["table"] == "kbc9-table2"}
    num = lambda v, s, k: float(t2[(v, s)][k])
    for s in "ac":
        assert num("ours", s, "improvement_pct") >= 55.0, t2[("ours", s)]
    assert num("ours", "e", "improvement_pct") >= 60.0, t2[("ours", "e")]
    # adapting ξ and Υ in world frame (the paper as we read it) lets section e's world error grow
    assert num("ours", "e", "average") < num("paper", "e", "average"), (t2[("ours", "e")], t2[("paper", "e")])
    # compensation on beats off where its mode is the right one (e: world error; a, c: deck error)
    assert num("ours", "e", "average") < 0.5 * num("ours", "e", "off_average"), t2[("ours", "e")]
    assert num("ours", "a", "average") < 0.8 * num("ours", "a", "off_average"), t2[("ours", "a")]
    # c, deck frame again after the world frame, which off never left: within 20 % of off (seed 6
    # 0.193 against 0.164 m, 3 seeds 0.158 / 0.162; before §16 0.217 against a relay-driven off's more)
    assert num("ours", "c", "average") < 1.2 * num("ours", "c", "off_average"), t2[("ours", "c")]
    t3 = [c for c in cells if c["table"] == "kbc9-table3" and c["variant"] == "ours"]
    wind = next(c for c in t3 if c["tuning"] == "selftune" and c["wind"] == "True")
    assert abs(float(wind["improvement_pct"])) <= 10.0 and wind["end_stop_reached"] == "False", wind
    t4 = [c for c in cells if c["table"] == "kbc9-table4" and c["variant"] == "ours"]
    assert len(t4) == 1 and float(t4[0]["difference_pct"]) <= 10.0, t4
