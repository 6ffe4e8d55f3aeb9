"""crane-tables: the two papers' results by one command, on the campaign engine.

    crane-tables --out DIR [--quick] [--only headline,table5,table6,kbc9-table2,kbc9-table3,kbc9-table4]
                 [--engine mujoco|pybullet] [--seeds 6,7,8] [--dask local|tcp://..] [--workers N]

Reproduces, each twice (the paper's modifier settings and ours) beside the paper's printed
numbers (../shared/seeds/000_b9ee4bbc174662ee.txt):
  headline  scenarios 1 and 2: x/y RMSE reduction of static and self-tuning against off
            (paper: s1 63% / 73%, s2 55% / 77%);
  table5    the 5 x 5 grid of mass/inertia scale x actuator time-constant scale (0.8 ... 1.2),
            static and self-tuning: the RMSE change against the ideal twin, worst cell per
            modifier (paper: +6.3% self-tuning, +56% static);
  table6    trajectory scale 0, 0.5, 1, 1.5 with the ideal twin and with +20% errors, 200 s
            runs, RMSE over the last 50 s: the self-tuning reduction against off in x, y, z, l
            (paper, ideal: 92 / 89 / 85 / 81%; +20%: 89 / 92 / 88 / 77%; our reading: those are
            the four scales' x/y-average reductions, the paper's Figs. 15-16 being unavailable).
The 9-DOF paper's Tables 2, 3 and 4 (../shared/seeds/001_5b125b843d9ad4a2.txt): kbc9-table2,
kbc9-table3, kbc9-table4, see campaigns/ninedof_tables.py.
Every cell is a mean over sea seeds (the synthetic sea state 6 of configs/ship/sea_state_6.toml,
``--seeds``) with a paired bootstrap interval; DIR gets report.md, results.csv (the engine's),
tables.csv (one row per cell) and plots. ``--quick``: fewer cells, one seed, shorter runs (a
few minutes on 2 cores; in the test suite).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

from kbc_config import cli

from . import ninedof_tables
from .engine import execute
from .spec import RunItem, base_spec
from .stats import paired_reduction

PAPER = {
    "headline": {
        ("s1-nominal", "static"): 0.63,
        ("s1-nominal", "selftune"): 0.73,
        ("s2-disturbance", "static"): 0.55,
        ("s2-disturbance", "selftune"): 0.77,
    },
    "table5_worst": {"selftune": 0.063, "static": 0.56},
    "table6": {
        ("ideal", 0.0): 0.92,
        ("ideal", 0.5): 0.89,
        ("ideal", 1.0): 0.85,
        ("ideal", 1.5): 0.81,
        ("error", 0.0): 0.89,
        ("error", 0.5): 0.92,
        ("error", 1.0): 0.88,
        ("error", 1.5): 0.77,
    },
}
"""The paper's printed numbers: reductions against off (headline, table6) and the worst RMSE
increase against the ideal twin (table5)."""

VARIANTS = {
    "paper": {
        "modifier": {"plumb": "tilt", "xy_law": "sign", "damping_per_s": 0.0, "modification_limit_m": 1.0e3},
        "supervisor": {"enabled": False},
    },
    "ours": {},
}
"""Controller settings: the paper's modifier as written (tilt plumb, sign law, no damper, no clip,
no supervisor) and ours (configs/controller.toml as it is)."""

SCALES = (0.8, 0.9, 1.0, 1.1, 1.2)
PARTS = ("headline", "table5", "table6", *ninedof_tables.PARTS)


def _item(
    table, variant, scenario, modifier, seed, engine, duration=None, window=None, traj=None, mass=1.0, tc=1.0, **labels
) -> RunItem:
    sc = {"plant": {"ship_seed": seed, "mass_scale": mass, "time_constant_scale": tc}}
    if window is not None or traj is not None:
        sc["controller"] = {}
        if window is not None:
            sc["controller"]["rmse_window_s"] = list(window)
        if traj is not None:
            sc["controller"]["trajectory_scale"] = traj
    # "off" does not depend on the modifier's settings: both variants' off runs are one run (one digest)
    ctl = {} if modifier == "off" else VARIANTS[variant]
    spec = base_spec(
        scenario=scenario,
        modifier=modifier,
        engine=engine,
        duration_s=duration,
        scenario_overrides=sc,
        controller_overrides=ctl,
    )
    return RunItem(
        {
            "table": table,
            "variant": variant,
            "scenario": scenario,
            "modifier": modifier,
            "seed": seed,
            "mass_scale": mass,
            "time_constant_scale": tc,
            **labels,
        },
        spec,
    )


def items(only: set[str], seeds: list[int], engine: str, quick: bool) -> list[RunItem]:
    out: list[RunItem] = []
    dur = 40.0 if quick else None
    if "headline" in only:
        for variant in VARIANTS:
            for scenario in ("s1-nominal",) if quick else ("s1-nominal", "s2-disturbance"):
                for mod in ("off", "static", "selftune"):
                    for seed in seeds:
                        out.append(_item("headline", variant, scenario, mod, seed, engine, dur))
    if "table5" in only:
        grid = [(1.0, 1.0), (1.2, 1.2)] if quick else [(m, t) for m in SCALES for t in SCALES]
        for variant in VARIANTS:
            for mod in ("static", "selftune"):
                for m, t in grid:
                    for seed in seeds:
                        out.append(_item("table5", variant, "s1-nominal", mod, seed, engine, dur, mass=m, tc=t))
    if "table6" in only:
        d6, w6 = (40.0, (20.0, 40.0)) if quick else (200.0, (150.0, 200.0))
        for variant in VARIANTS:
            for twin, (m, t) in (("ideal", (1.0, 1.0)), ("error", (1.2, 1.2))):
                for scale in (1.0,) if quick else (0.0, 0.5, 1.0, 1.5):
                    for mod in ("off", "selftune"):
                        for seed in seeds:
                            out.append(
                                _item(
                                    "table6",
                                    variant,
                                    "s1-nominal",
                                    mod,
                                    seed,
                                    engine,
                                    d6,
                                    w6,
                                    scale,
                                    m,
                                    t,
                                    twin=twin,
                                    trajectory_scale=scale,
                                )
                            )
    out += ninedof_tables.items(only, seeds, engine, quick)
    return out


def _xy(r: dict) -> float:
    v = r["metrics"]["rmse_xy"]
    return math.nan if v is None else v


def summarise(rows: list[dict]) -> dict[str, list[dict]]:
    by = defaultdict(list)
    for r in rows:
        by[r["labels"]["table"]].append(r)
    out: dict[str, list[dict]] = {}
    # headline: reduction of static and self-tuning vs off, per variant and scenario
    cells = []
    for variant in VARIANTS:
        for scenario in ("s1-nominal", "s2-disturbance"):
            sel = [
                r for r in by["headline"] if r["labels"]["variant"] == variant and r["labels"]["scenario"] == scenario
            ]
            if not sel:
                continue
            off = {r["labels"]["seed"]: _xy(r) for r in sel if r["labels"]["modifier"] == "off"}
            for mod in ("static", "selftune"):
                on = {r["labels"]["seed"]: _xy(r) for r in sel if r["labels"]["modifier"] == mod}
                seeds = sorted(set(off) & set(on))
                p = paired_reduction([off[s] for s in seeds], [on[s] for s in seeds])
                cells.append(
                    {
                        "variant": variant,
                        "scenario": scenario,
                        "modifier": mod,
                        "off": p.reference,
                        "rmse": p.treatment,
                        "reduction": p.reduction,
                        "ci_low": p.ci_low,
                        "ci_high": p.ci_high,
                        "seeds": p.n,
                        "paper": PAPER["headline"][(scenario, mod)],
                    }
                )
    out["headline"] = cells
    # table 5: change against the ideal twin (1.0, 1.0), same seeds
    cells = []
    for variant in VARIANTS:
        for mod in ("static", "selftune"):
            sel = [r for r in by["table5"] if r["labels"]["variant"] == variant and r["labels"]["modifier"] == mod]
            ideal = {
                r["labels"]["seed"]: _xy(r)
                for r in sel
                if r["labels"]["mass_scale"] == 1.0 and r["labels"]["time_constant_scale"] == 1.0
            }
            for m, t in sorted({(r["labels"]["mass_scale"], r["labels"]["time_constant_scale"]) for r in sel}):
                cell = {
                    r["labels"]["seed"]: _xy(r)
                    for r in sel
                    if r["labels"]["mass_scale"] == m and r["labels"]["time_constant_scale"] == t
                }
                seeds = sorted(set(ideal) & set(cell))
                p = paired_reduction([ideal[s] for s in seeds], [cell[s] for s in seeds])
                cells.append(
                    {
                        "variant": variant,
                        "modifier": mod,
                        "mass_scale": m,
                        "time_constant_scale": t,
                        "rmse": p.treatment,
                        "ideal": p.reference,
                        "change": -p.reduction,
                        "ci_low": -p.ci_high,
                        "ci_high": -p.ci_low,
                        "seeds": p.n,
                    }
                )
    out["table5"] = cells
    # table 6: self-tuning reduction vs off per trajectory scale and twin
    cells = []
    for variant in VARIANTS:
        for twin in ("ideal", "error"):
            for scale in sorted({r["labels"]["trajectory_scale"] for r in by["table6"]}):
                sel = [
                    r
                    for r in by["table6"]
                    if r["labels"]["variant"] == variant
                    and r["labels"]["twin"] == twin
                    and r["labels"]["trajectory_scale"] == scale
                ]
                off = {r["labels"]["seed"]: r for r in sel if r["labels"]["modifier"] == "off"}
                on = {r["labels"]["seed"]: r for r in sel if r["labels"]["modifier"] == "selftune"}
                seeds = sorted(set(off) & set(on))
                row = {
                    "variant": variant,
                    "twin": twin,
                    "trajectory_scale": scale,
                    "seeds": len(seeds),
                    "paper": PAPER["table6"].get((twin, scale)),
                }
                for k in ("x", "y", "z", "l", "xy"):
                    a = [off[s]["metrics"][f"rmse_{k}"] or math.nan for s in seeds]
                    b = [on[s]["metrics"][f"rmse_{k}"] or math.nan for s in seeds]
                    p = paired_reduction(a, b)
                    row[f"reduction_{k}"], row[f"ci_low_{k}"], row[f"ci_high_{k}"] = p.reduction, p.ci_low, p.ci_high
                cells.append(row)
    out["table6"] = cells
    out.update(ninedof_tables.summarise(rows))
    return out


def _pct(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{100 * v:.0f}%"


def write_report(out: Path, s: dict[str, list[dict]], ledger: dict, quick: bool, engine: str) -> None:
    L = [
        f"# crane-tables{' (quick)' if quick else ''}: the papers' results",
        "",
        f"Engine {engine}; git {ledger.get('git', {}).get('rev')}; every cell a mean over seeds of the synthetic "
        "sea state 6 with a 95% paired bootstrap interval. 7-DOF paper: `paper` = its modifier as written (tilt "
        "plumb, sign law, no damper, no clip, no supervisor); `ours` = configs/controller.toml.",
        "",
    ]
    if s["headline"]:
        L += [
            "## Scenarios 1 and 2: x/y RMSE reduction against off",
            "",
            "| scenario | modifier | paper printed | paper settings, here | our settings, here | off RMSE (m) |",
            "|---|---|---|---|---|---|",
        ]
        for scen in ("s1-nominal", "s2-disturbance"):
            for mod in ("static", "selftune"):
                c = {
                    v: next(
                        (
                            r
                            for r in s["headline"]
                            if r["variant"] == v and r["scenario"] == scen and r["modifier"] == mod
                        ),
                        None,
                    )
                    for v in VARIANTS
                }
                if not any(c.values()):
                    continue
                f = lambda r: (
                    "n/a" if r is None else f"{_pct(r['reduction'])} [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}]"
                )
                off = next(r for r in c.values() if r)["off"]
                L.append(
                    f"| {scen} | {mod} | {_pct(PAPER['headline'][(scen, mod)])} | {f(c['paper'])} | "
                    f"{f(c['ours'])} | {off:.4f} |"
                )
        L.append("")
    if s["table5"]:
        L += ["## Table 5: RMSE change against the ideal twin (mass/inertia x actuator time constants)", ""]
        for v in VARIANTS:
            for mod in ("static", "selftune"):
                cells = [c for c in s["table5"] if c["variant"] == v and c["modifier"] == mod]
                if not cells:
                    continue
                worst = max(cells, key=lambda c: c["change"] if math.isfinite(c["change"]) else -math.inf)
                L.append(
                    f"**{v} settings, {mod}**: worst {_pct(worst['change'])} at mass x{worst['mass_scale']}, "
                    f"time constants x{worst['time_constant_scale']} (paper printed: "
                    f"+{_pct(PAPER['table5_worst'][mod])})"
                )
                scales_m = sorted({c["mass_scale"] for c in cells})
                scales_t = sorted({c["time_constant_scale"] for c in cells})
                L += [
                    "",
                    "| mass \\ tc | " + " | ".join(f"x{t}" for t in scales_t) + " |",
                    "|---|" + "---|" * len(scales_t),
                ]
                for m in scales_m:
                    row = [
                        next((c for c in cells if c["mass_scale"] == m and c["time_constant_scale"] == t), None)
                        for t in scales_t
                    ]
                    L.append(
                        f"| x{m} | " + " | ".join("" if c is None else f"{100 * c['change']:+.1f}%" for c in row) + " |"
                    )
                L.append("")
    if s["table6"]:
        L += [
            "## Table 6: self-tuning reduction against off, "
            + ("last 20 s of 40 s (quick; the paper: last 50 s of 200 s)" if quick else "last 50 s of 200 s")
            + " (x, y, z, l; x/y average)",
            "",
            "| settings | twin | scale | paper printed | x | y | z | l | x/y [95% CI] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for c in s["table6"]:
            L.append(
                f"| {c['variant']} | {c['twin']} | {c['trajectory_scale']} | {_pct(c['paper'])} | "
                f"{_pct(c['reduction_x'])} | {_pct(c['reduction_y'])} | {_pct(c['reduction_z'])} | "
                f"{_pct(c['reduction_l'])} | {_pct(c['reduction_xy'])} [{_pct(c['ci_low_xy'])}, "
                f"{_pct(c['ci_high_xy'])}] |"
            )
        L.append("")
    L += ninedof_tables.report_lines(s)
    (out / "report.md").write_text("\n".join(L) + "\n")
    cols: list[str] = ["table"]
    for cells in s.values():
        for c in cells:
            cols += [k for k in c if k not in cols]
    with open(out / "tables.csv", "w", newline="") as f:  # one row per cell, one column per quantity
        w = csv.DictWriter(f, fieldnames=cols, restval="")
        w.writeheader()
        for name, cells in s.items():
            for c in cells:
                w.writerow({"table": name, **{k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in c.items()}})
    _plots(out, s)


def _plots(out: Path, s: dict[str, list[dict]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if s["table5"]:
        cells = s["table5"]
        combos = [
            (v, m)
            for v in VARIANTS
            for m in ("static", "selftune")
            if any(c["variant"] == v and c["modifier"] == m for c in cells)
        ]
        fig, axes = plt.subplots(1, len(combos), figsize=(3.6 * len(combos), 3.4), squeeze=False)
        for ax, (v, m) in zip(axes[0], combos):
            sub = [c for c in cells if c["variant"] == v and c["modifier"] == m]
            ms = sorted({c["mass_scale"] for c in sub})
            ts = sorted({c["time_constant_scale"] for c in sub})
            grid = np.full((len(ms), len(ts)), np.nan)
            for c in sub:
                grid[ms.index(c["mass_scale"]), ts.index(c["time_constant_scale"])] = 100 * c["change"]
            im = ax.imshow(grid, cmap="RdBu_r", vmin=-60, vmax=60, origin="lower")
            ax.set_xticks(range(len(ts)), [f"{t}" for t in ts])
            ax.set_yticks(range(len(ms)), [f"{x}" for x in ms])
            ax.set_xlabel("time-constant scale")
            ax.set_ylabel("mass scale")
            ax.set_title(f"{v}, {m}: RMSE change %", fontsize=9)
            fig.colorbar(im, ax=ax, shrink=0.8)
        fig.tight_layout()
        fig.savefig(out / "table5.png", dpi=90)
        plt.close(fig)
    if s["headline"] or s["table6"]:
        fig, ax = plt.subplots(figsize=(9, 3.8))
        labels, ours, paper_set, printed = [], [], [], []
        for c in [c for c in s["headline"] if c["variant"] == "ours"]:
            p = next(
                (
                    x
                    for x in s["headline"]
                    if x["variant"] == "paper" and x["scenario"] == c["scenario"] and x["modifier"] == c["modifier"]
                ),
                None,
            )
            labels.append(f"{c['scenario'].split('-')[0]} {c['modifier']}")
            ours.append(100 * c["reduction"])
            paper_set.append(100 * p["reduction"] if p else np.nan)
            printed.append(100 * c["paper"])
        for c in [c for c in s["table6"] if c["variant"] == "ours"]:
            p = next(
                (
                    x
                    for x in s["table6"]
                    if x["variant"] == "paper"
                    and x["twin"] == c["twin"]
                    and x["trajectory_scale"] == c["trajectory_scale"]
                ),
                None,
            )
            labels.append(f"T6 {c['twin']} x{c['trajectory_scale']}")
            ours.append(100 * c["reduction_xy"])
            paper_set.append(100 * p["reduction_xy"] if p else np.nan)
            printed.append(100 * (c["paper"] or np.nan))
        x = np.arange(len(labels))
        ax.bar(x - 0.27, printed, 0.27, label="paper, printed", color="0.6")
        ax.bar(x, paper_set, 0.27, label="paper settings, here")
        ax.bar(x + 0.27, ours, 0.27, label="our settings, here")
        ax.set_xticks(x, labels, rotation=45, ha="right", fontsize=8)
        ax.set_ylabel("reduction vs off (%)")
        ax.axhline(0, color="k", lw=0.8)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "reductions.png", dpi=90)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(
        prog="crane-tables", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="fewer cells, one seed, shorter runs (a few minutes)")
    ap.add_argument("--only", help=f"comma-separated: {', '.join(PARTS)} (default: all)")
    ap.add_argument("--engine", default="mujoco", choices=["mujoco", "pybullet"])
    ap.add_argument("--seeds", help="comma-separated sea seeds (default 6,7,8; --quick: 6)")
    ap.add_argument("--workers", type=int)
    ap.add_argument("--dask", metavar="local|ADDRESS")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    only: set[str] = set(a.only.split(",")) if a.only else set(PARTS)
    if only - set(PARTS):
        print(
            f"crane-tables: --only: unknown part {sorted(only - set(PARTS))[0]!r} (known: {', '.join(PARTS)})",
            file=sys.stderr,
        )
        return 2
    try:
        seeds = [int(x) for x in a.seeds.split(",")] if a.seeds else ([6] if a.quick else [6, 7, 8])
    except ValueError:
        print(f"crane-tables: --seeds: expected comma-separated integers, got {a.seeds!r}", file=sys.stderr)
        return 2
    its = items(only, seeds, a.engine, a.quick)
    rows = execute(its, a.out, a.workers, a.dask, a.quiet, name="tables" + (" quick" if a.quick else ""))
    import json

    ledger = json.loads((a.out / "ledger.json").read_text())
    s = summarise(rows)
    write_report(a.out, s, ledger, a.quick, a.engine)
    failed = sum(not r["outcome"].get("ok") for r in rows)
    print((a.out / "report.md").read_text())
    print(f"{len(rows)} runs ({failed} failed, {ledger['from_cache']} from cache): {a.out / 'report.md'}")
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
