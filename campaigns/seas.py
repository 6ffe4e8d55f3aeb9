"""crane-seas: the anti-sway stack on a family of seas, its promise checked on every one.

    crane-seas --out DIR [--quick] [--variant default|paper|...] [--family FILE] [--dask local|tcp://..]
               [--workers N] [--engine mujoco|pybullet]

Runs every sea of configs/seas/family.toml (30 seakeeping seaways: sea states 3-7, two
spectrum shapes, five headings, two speeds, two crane mountings) x trajectories (s1, s2) x
modifiers (off, static, self-tuning) x seeds, in-process (runner/lockstep.py) on the
campaign engine (process pool or Dask; cached, resumable), and writes DIR/report.md,
DIR/results.csv, DIR/seas.csv (one row per sea, trajectory and modifier: the reduction
against off with its paired bootstrap interval over seeds) and DIR/seas.png.

The promise (docs/design-notes.md §7), per sea, trajectory and modifier: the x/y payload RMSE
no worse than with the modifier off (mean over seeds), no end stop reached, no actuator
saturated for more than 1 s at a time, in any seed.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from kbc_config import ConfigError, Optional, check_table, cli, read_toml, resolve
from rt_controller.config import load_controller_config

from .engine import execute
from .spec import RunItem, base_spec, set_path
from .stats import paired_reduction

SATURATION_LIMIT_S = 1.0


@dataclass(frozen=True)
class Sea:
    id: str
    sea_state: int
    spectrum: str
    heading_deg: float
    speed_kn: float
    mounting: str
    mounting_m: tuple[float, float, float]

    def ship_overrides(self, seed: int) -> dict:
        from plant_server.seakeeping.spectra import SEA_STATES

        ss = SEA_STATES[self.sea_state]
        return {
            "sea": {
                "spectrum": self.spectrum,
                "hs_m": ss.hs_m,
                "tp_s": ss.tp_s,
                "wave_heading_deg": self.heading_deg,
                "seed": seed,
            },
            "ship": {"speed_kn": self.speed_kn},
            "mounting": dict(zip(("x_B", "y_B", "z_B"), self.mounting_m)),
        }


@dataclass
class Family:
    name: str
    path: str
    ship: str
    engine: str
    seeds: list[int]
    trajectories: list[str]
    modifiers: list[str]
    seas: list[Sea]
    quick: dict
    variants: dict[str, dict]
    model: str = "kbc7"  # the crane model of every run (rt_controller.models.MODELS)
    metric: str = "rmse_xy"  # what "no worse than off" compares (campaigns/engine.py METRICS)
    mounting_path: str = ""  # where the controller is told the crane's mounting ("": it needs not)


METRIC_TEXT = {
    "rmse_xy": "the x/y-average payload RMSE",
    "active_rmse": "the pooled RMSE of the sections whose compensation mode is the right one (9-DOF Table 3's)",
}

FAMILY_SCHEMA = {
    "family": {
        "name": "str",
        "ship": "str",
        "engine": ("enum", ("pybullet", "mujoco")),
        "seeds": ("list", "int"),
        "trajectories": ("list", "str"),
        "modifiers": ("list", ("enum", ("off", "static", "selftune"))),
        "model": Optional(("enum", ("kbc7", "kbc9")), "kbc7"),
        "metric": Optional(("enum", tuple(METRIC_TEXT)), "rmse_xy"),
        # a controller.<section>.<key> path that gets each sea's mounting [x_B, y_B, z_B] ("": none)
        "mounting_path": Optional("str", ""),
    },
    "mountings": Optional({}, {}),
    "quick": Optional(
        {
            "seas": ("list", "str"),
            "seeds": ("list", "int"),
            "trajectories": ("list", "str"),
            "duration_s": Optional("float", None),  # None: the trajectory's own
        },
        {},
    ),
    "seas": (
        "tables",
        {
            "sea_state": "int",
            "spectrum": ("enum", ("jonswap", "bretschneider", "pierson_moskowitz")),
            "heading_deg": "float",
            "speed_kn": "float",
            "mounting": "str",
        },
    ),
    "variants": Optional({}, {"default": {}}),
}


def load_family(path: str | Path | None = None) -> Family:
    """configs/seas/family.toml (or ``path``), checked; errors name file, key and expectation."""
    path = resolve(path or "seas/family.toml")
    raw = read_toml(path)
    # [mountings] and [variants] have free keys: take them as they are, check their shapes here
    mounts = raw.pop("mountings", {})
    variants = raw.pop("variants", {"default": {}})
    t = check_table(path, (), raw, {k: v for k, v in FAMILY_SCHEMA.items() if k not in ("mountings", "variants")})
    for name, m in mounts.items():
        if not (isinstance(m, list) and len(m) == 3 and all(isinstance(x, (int, float)) for x in m)):
            raise ConfigError(f"{path}: [mountings] {name}: expected [x_B, y_B, z_B] in m, got {m!r}")
    if not isinstance(variants, dict) or not all(isinstance(v, dict) for v in variants.values()):
        raise ConfigError(f"{path}: [variants]: expected tables of controller.toml overrides")
    fam = t["family"]
    fam_model = fam["model"]
    seas = []
    for i, s in enumerate(t["seas"]):
        where = f"[[seas]] #{i + 1}"
        if s["sea_state"] not in range(3, 8):
            raise ConfigError(f"{path}: {where} sea_state: expected a WMO code 3..7, got {s['sea_state']}")
        if s["mounting"] not in mounts:
            raise ConfigError(
                f"{path}: {where} mounting: {s['mounting']!r} is not in [mountings] ({', '.join(mounts)})"
            )
        m = mounts[s["mounting"]]
        sid = f"ss{s['sea_state']}-{s['spectrum']}-{s['heading_deg']:g}-{s['speed_kn']:g}kn-{s['mounting']}"
        seas.append(
            Sea(
                sid,
                s["sea_state"],
                s["spectrum"],
                s["heading_deg"],
                s["speed_kn"],
                s["mounting"],
                (float(m[0]), float(m[1]), float(m[2])),
            )
        )
    if len({s.id for s in seas}) != len(seas):
        raise ConfigError(f"{path}: [[seas]]: two seas are the same")
    quick = {k: v for k, v in (t["quick"] or {}).items() if v is not None}
    unknown = set(quick.get("seas", [])) - {s.id for s in seas}
    if unknown:
        raise ConfigError(f"{path}: [quick] seas: {sorted(unknown)[0]!r} is not a sea of the family")
    for name in variants:
        try:
            load_controller_config(None, variants[name], model=fam_model)
        except ConfigError as exc:
            raise ConfigError(f"{path}: [variants.{name}]: {exc}") from None
    return Family(
        fam["name"],
        str(path),
        fam["ship"],
        fam["engine"],
        fam["seeds"],
        fam["trajectories"],
        fam["modifiers"],
        seas,
        quick,
        variants,
        fam["model"],
        fam["metric"],
        fam["mounting_path"],
    )


def items(
    fam: Family,
    quick: bool = False,
    variant: str = "default",
    engine: str | None = None,
    duration_s: float | None = None,
    seas: list[str] | None = None,
    seeds: list[int] | None = None,
    trajectories: list[str] | None = None,
    rate_hz: float = 100.0,
) -> list[RunItem]:
    """The runs of the family (or its quick subset), for one controller variant, the controller at
    ``rate_hz``."""
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"--rate: a positive rate in Hz, got {rate_hz}")
    if variant not in fam.variants:
        raise ValueError(f"--variant {variant!r}: not in {fam.path} (known: {', '.join(fam.variants)})")
    chosen = [s for s in fam.seas if (not quick or s.id in fam.quick.get("seas", [])) and (not seas or s.id in seas)]
    seeds = seeds or (fam.quick.get("seeds", fam.seeds) if quick else fam.seeds)
    trajs = trajectories or (fam.quick.get("trajectories", fam.trajectories) if quick else fam.trajectories)
    dur = duration_s if duration_s is not None else (fam.quick.get("duration_s") if quick else None)
    out = []
    for sea in chosen:
        for traj in trajs:
            for seed in seeds:
                for mod in fam.modifiers:
                    spec = base_spec(
                        scenario=traj,
                        modifier=mod,
                        engine=engine or fam.engine,
                        duration_s=dur,
                        rate_hz=rate_hz,
                        model=fam.model,
                        scenario_overrides={"plant": {"ship": fam.ship, "ship_seed": seed}},
                        ship_overrides=sea.ship_overrides(seed),
                        controller_overrides=json.loads(json.dumps(fam.variants[variant])),
                    )
                    if fam.mounting_path:
                        set_path(spec, fam.mounting_path, list(sea.mounting_m))
                    out.append(
                        RunItem(
                            {"sea": sea.id, "trajectory": traj, "seed": seed, "modifier": mod, "variant": variant}, spec
                        )
                    )
    return out


def summarise(rows: list[dict], fam: Family) -> list[dict]:
    """One row per (sea, trajectory, modifier != off): paired reduction over seeds and the promise."""
    by: dict[tuple, dict] = {}
    for r in rows:
        lab = r["labels"]
        by.setdefault((lab["sea"], lab["trajectory"]), {}).setdefault(lab["modifier"], []).append(r)
    out = []
    for (sea, traj), mods in by.items():
        ref = {r["labels"]["seed"]: r["metrics"] for r in mods.get("off", [])}
        for mod, rs in mods.items():
            if mod == "off":
                continue
            seeds = sorted(s for s in ref if any(x["labels"]["seed"] == s for x in rs))
            tm = {r["labels"]["seed"]: r["metrics"] for r in rs}
            k = fam.metric
            a = [ref[s][k] if ref[s][k] is not None else math.nan for s in seeds]
            b = [tm[s][k] if tm[s][k] is not None else math.nan for s in seeds]
            p = paired_reduction(a, b)
            failed = [s for s in seeds if tm[s]["error"] or ref[s]["error"]]
            faulted = [s for s in seeds if tm[s]["error"]]  # this modifier's runs that ended in a fault
            ok_off = [x for x in a if math.isfinite(x)]
            stop = any(bool(tm[s]["end_stop_reached"]) for s in seeds)
            sat = max((tm[s]["saturated_max_s"] or 0.0) for s in seeds) if seeds else math.nan
            sup = sum(tm[s]["sup_transitions"] or 0 for s in seeds)
            off_stop = any(bool(ref[s]["end_stop_reached"]) for s in seeds)
            off_failed = [s for s in seeds if ref[s]["error"]]
            holds = (
                not failed
                and math.isfinite(p.reduction)
                and p.reduction >= 0.0
                and not stop
                and sat <= SATURATION_LIMIT_S
            )
            out.append(
                {
                    "sea": sea,
                    "trajectory": traj,
                    "modifier": mod,
                    "seeds": len(seeds),
                    "metric": fam.metric,
                    # paired over the seeds where both ran to the end; none: off's own mean
                    "off_rmse": p.reference if p.n else (sum(ok_off) / len(ok_off) if ok_off else math.nan),
                    "rmse": p.treatment,
                    "reduction": p.reduction,
                    "ci_low": p.ci_low,
                    "ci_high": p.ci_high,
                    "wilcoxon_p": p.wilcoxon_p,
                    "end_stop": stop,
                    "off_end_stop": off_stop,
                    "saturated_max_s": sat,
                    "supervisor_transitions": sup,
                    "failed_seeds": failed,
                    "fault_seeds": faulted,
                    "off_failed_seeds": off_failed,
                    "promise_holds": holds,
                }
            )
    out.sort(key=lambda r: r["reduction"] if math.isfinite(r["reduction"]) else -math.inf)
    return out


def write_report(
    out: Path, summary: list[dict], fam: Family, variant: str, quick: bool, ledger: dict, rate_hz: float = 100.0
) -> None:
    with open(out / "seas.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]) if summary else ["sea"])
        w.writeheader()
        for r in summary:
            w.writerow({k: (";".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()})
    lines = [
        f"# crane-seas: {fam.name}, variant `{variant}`{' (quick subset)' if quick else ''}",
        "",
        f"{len({r['sea'] for r in summary})} seas x {len({r['trajectory'] for r in summary})} trajectories, "
        f"seeds per cell: {max((r['seeds'] for r in summary), default=0)}; engine {fam.engine}; {rate_hz:g} Hz; "
        f"git {ledger.get('git', {}).get('rev', '?')}{' (dirty)' if ledger.get('git', {}).get('dirty') else ''}.",
        f"Reduction = 1 - RMSE/RMSE(off) of {METRIC_TEXT[fam.metric]}, mean over seeds; interval: paired "
        "bootstrap over seeds (95%). Promise: reduction >= 0, no end stop reached, no actuator saturated "
        f"> {SATURATION_LIMIT_S:g} s at a time (docs/design-notes.md §7).",
        "",
    ]
    for mod in sorted({r["modifier"] for r in summary}):
        rs = [r for r in summary if r["modifier"] == mod]
        red = sorted(r["reduction"] for r in rs if math.isfinite(r["reduction"]))
        med = red[len(red) // 2] if red else math.nan
        worst = min(rs, key=lambda r: r["reduction"] if math.isfinite(r["reduction"]) else -math.inf) if rs else None
        held = sum(r["promise_holds"] for r in rs)
        # the cells where the crane with compensation off stays within its envelope (no end stop, no fault)
        within = [r for r in rs if not r["off_end_stop"] and not r["off_failed_seeds"]]
        lines.append(
            f"**{mod}**: promise holds on {held} of {len(rs)} sea-trajectory cells "
            f"({sum(r['promise_holds'] for r in within)} of the {len(within)} where off reaches no end stop "
            f"and ends without a fault); {sum(bool(r['fault_seeds']) for r in rs)} cells with a run ended by a "
            f"fault (off: {sum(bool(r['off_failed_seeds']) for r in rs)}); median reduction "
            f"{100 * med:.0f}%; worst {worst['sea']} {worst['trajectory']} "
            + (
                f"{100 * worst['reduction']:.0f}% [{100 * worst['ci_low']:.0f}, {100 * worst['ci_high']:.0f}]"
                if math.isfinite(worst["reduction"])
                else "(no seed where off and it both ran to the end)"
            )
            if worst
            else f"**{mod}**: no runs"
        )
        lines.append("")
    lines += [
        "| sea | traj | modifier | off RMSE (m) | RMSE (m) | reduction [95% CI] | end stop | faults | sat. max (s) | "
        "supervisor | promise |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        ci = (
            f"{100 * r['reduction']:.0f}% [{100 * r['ci_low']:.0f}, {100 * r['ci_high']:.0f}]"
            if math.isfinite(r["reduction"])
            else "n/a"
        )
        lines.append(
            f"| {r['sea']} | {r['trajectory'].split('-')[0]} | {r['modifier']} | {r['off_rmse']:.4f} | "
            f"{r['rmse']:.4f} | {ci} | {'yes' if r['end_stop'] else 'no'}"
            f"{' (off too)' if r['off_end_stop'] else ''}{' (off: fault)' if r['off_failed_seeds'] else ''} | "
            f"{len(r['fault_seeds'])} of {r['seeds']} | {r['saturated_max_s']:.2f} | "
            f"{r['supervisor_transitions']} | {'holds' if r['promise_holds'] else '**broken**'} |"
        )
    (out / "report.md").write_text("\n".join(lines) + "\n")
    _plot(out, summary)


def _plot(out: Path, summary: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cells = sorted(
        {(r["sea"], r["trajectory"]) for r in summary},
        key=lambda c: min(r["reduction"] for r in summary if (r["sea"], r["trajectory"]) == c),
    )
    if not cells:
        return
    mods = sorted({r["modifier"] for r in summary})
    fig, ax = plt.subplots(figsize=(max(8, 0.35 * len(cells) * len(mods)), 4.5))
    x = np.arange(len(cells))
    w = 0.8 / max(1, len(mods))
    for k, mod in enumerate(mods):
        red, lo, hi = [], [], []
        for c in cells:
            r = next((r for r in summary if (r["sea"], r["trajectory"]) == c and r["modifier"] == mod), None)
            red.append(100 * r["reduction"] if r else np.nan)
            lo.append(100 * (r["reduction"] - r["ci_low"]) if r else 0)
            hi.append(100 * (r["ci_high"] - r["reduction"]) if r else 0)
        ax.bar(x + k * w, red, w, yerr=[lo, hi], capsize=2, label=mod)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x + w * (len(mods) - 1) / 2)
    ax.set_xticklabels([f"{s} {t.split('-')[0]}" for s, t in cells], rotation=75, ha="right", fontsize=7)
    ax.set_ylabel("RMSE reduction vs off (%)")
    ax.set_title("anti-sway on the family of seas (worst first; 95% paired bootstrap over seeds)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "seas.png", dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(
        prog="crane-seas", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="the family's [quick] subset (a few minutes on 2 cores)")
    ap.add_argument("--variant", default="default", help="controller variant of the family file (default, paper, ...)")
    ap.add_argument("--family", help="family file (default: the packaged seas/family.toml)")
    ap.add_argument("--engine", help="plant engine (default: the family's)")
    ap.add_argument("--seas", help="comma-separated sea ids (default: all)")
    ap.add_argument("--seeds", help="comma-separated seeds (default: the family's)")
    ap.add_argument("--trajectories", help="comma-separated scenarios (default: the family's)")
    ap.add_argument("--duration", type=float, help="simulated seconds per run (default: the trajectory's)")
    ap.add_argument("--rate", type=float, default=100.0, help="the controller's rate, Hz (default 100)")
    ap.add_argument("--workers", type=int, help="processes (default: one per core)")
    ap.add_argument("--dask", metavar="local|ADDRESS", help="run on Dask: a LocalCluster, or a scheduler address")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    try:
        fam = load_family(a.family)
        its = items(
            fam,
            a.quick,
            a.variant,
            a.engine,
            a.duration,
            a.seas.split(",") if a.seas else None,
            [int(x) for x in a.seeds.split(",")] if a.seeds else None,
            a.trajectories.split(",") if a.trajectories else None,
            a.rate,
        )
    except (ConfigError, ValueError) as exc:
        print(f"crane-seas: {exc}", file=sys.stderr)
        return 2
    if not its:
        print("crane-seas: no runs selected", file=sys.stderr)
        return 2
    if a.engine:
        fam.engine = a.engine
    rows = execute(its, a.out, a.workers, a.dask, a.quiet, name=f"seas:{fam.name}:{a.variant}")
    summary = summarise(rows, fam)
    ledger = json.loads((a.out / "ledger.json").read_text())
    write_report(a.out, summary, fam, a.variant, a.quick, ledger, a.rate)
    failed = sum(not r["outcome"].get("ok") for r in rows)
    print((a.out / "report.md").read_text().split("| sea |")[0].strip())
    print(f"report: {a.out / 'report.md'}  ({len(rows)} runs, {failed} failed)")
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
