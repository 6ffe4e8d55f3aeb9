"""crane-run: the main job. Plant and controller as two OS processes, one scenario, one run directory.

    crane-run --scenario s1-nominal [--mode nrt|srt|hrt] [--modifier off|static|selftune]
              [--duration S] [--rate HZ] --out DIR

Starts ``python -m plant_server`` and ``python -m rt_controller`` (the commands
docker-compose.yml runs), with a fresh random HMAC key for the run, shows a progress bar
with ETA, and always ends both processes (Ctrl-C, failure). DIR receives config/ (every
TOML used and resolved.json), ticks.csv, hdr/*.hdr, misses.csv, plots (PNG),
plant.log, controller.log and summary.json.
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import signal
import sys
import time
from pathlib import Path

from protocol.limits import copies_problem

from .launch import Launcher, RunDirBusy, claim_run_dir, impair_spec_error

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def _bar(t: float, total: float, started: float, misses: int) -> str:
    frac = min(1.0, t / total) if total > 0 else 1.0
    el = time.monotonic() - started
    eta = el / frac - el if frac > 0.01 else float("nan")
    n = int(30 * frac)
    return f"\r[{'#' * n}{'.' * (30 - n)}] {t:6.1f}/{total:.0f} s sim  {el:5.1f} s wall  ETA {eta:5.1f} s  misses {misses}"


def plots(out: Path) -> list[str]:
    """PNG plots from ticks.csv: payload x, y, z and cable length vs desired; errors; timing."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    d = np.genfromtxt(out / "ticks.csv", delimiter=",", names=True)
    if d.size < 2:
        return []
    made = []
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for a, (act, des, lab) in zip(ax, (("payload_x", "desired_x", "payload x (m)"), ("payload_y", "desired_y", "payload y (m)"),
                                       ("payload_z", "desired_z", "payload z (m)"), ("l8", "l_d", "cable l8 (m)"))):
        a.plot(d["t"], d[des], "k-", lw=1.5, label="desired")
        a.plot(d["t"], d[act], "C0-", lw=0.8, label="actual")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    ax[0].legend(loc="best")
    ax[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "tracking.png", dpi=90)
    made.append("tracking.png")
    fig, ax = plt.subplots(figsize=(9, 4))
    for act, des, lab in (("payload_x", "desired_x", "x"), ("payload_y", "desired_y", "y"), ("payload_z", "desired_z", "z"),
                          ("l8", "l_d", "l")):
        ax.plot(d["t"], d[act] - d[des], lw=0.8, label=lab)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("error (m)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=90)
    made.append("errors.png")
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.5))
    for a, col in zip(ax, ("lateness_us", "compute_us", "state_age_us")):
        v = d[col][np.isfinite(d[col])]
        a.hist(np.clip(v, 0, np.percentile(v, 99.9) if v.size else 1), bins=80, log=True)
        a.set_xlabel(col.replace("_", " "))
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=90)
    made.append("timing.png")
    plt.close("all")
    return made


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crane-run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="s1-nominal")
    ap.add_argument("--mode", choices=["nrt", "srt", "hrt"], default="srt")
    ap.add_argument("--modifier", choices=["off", "static", "selftune"])
    ap.add_argument("--duration", type=float)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--command-timeout", type=float,
                    help="plant safe-hold timeout, s (default: 3 periods in HRT, 0.5 s in SRT, 1 s in NRT). SRT tolerates "
                         "late commands by definition; a lost link, not a 100 ms machine stall, should stop the crane")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--impair", metavar="SPEC", help='UDP impairment proxy, e.g. "loss=5%%,delay=2ms,jitter=1ms" '
                    "(impair/spec.py)")
    ap.add_argument("--copies", type=int, metavar="N", help="plant and controller send each datagram N times "
                    "(1..4, back to back; against loss: SPEC.md 5)")
    ap.add_argument("--recover", type=float, metavar="S", help="controller --recover S (safe hold / plant loss)")
    ap.add_argument("--controller-config", type=Path, help="controller TOML (default: configs/controller.toml)")
    a = ap.parse_args(argv)
    scen = CONFIGS / "scenarios" / f"{a.scenario}.toml"
    if not scen.exists():
        print(f"crane-run: no scenario {a.scenario!r} ({scen} not found)", file=sys.stderr)
        return 2
    if (err := impair_spec_error(a.impair)) is not None:
        print(f"crane-run: {err}", file=sys.stderr)
        return 2
    if a.copies is not None and (why := copies_problem(a.copies)) is not None:
        print(f"crane-run: --copies: {why}", file=sys.stderr)
        return 2
    ctrl_cfg = (a.controller_config or CONFIGS / "controller.toml").resolve()
    if not ctrl_cfg.exists():
        print(f"crane-run: no controller configuration {ctrl_cfg}", file=sys.stderr)
        return 2
    out = a.out.resolve()              # only now: a bad argument must not wipe an earlier run's directory
    try:
        _lock = claim_run_dir(out)     # noqa: F841  (held until exit)
    except RunDirBusy as exc:
        print(f"crane-run: {exc}", file=sys.stderr)
        return 2
    (out / "config").mkdir(parents=True)
    for f in [CONFIGS / "crane" / "kbc7.toml", ctrl_cfg, CONFIGS / "plant.toml", scen,
              *sorted((CONFIGS / "ship").glob("*.toml"))]:
        shutil.copy(f, out / "config" / f.name)
    key = secrets.token_hex(16)
    (out / "config" / "resolved.json").write_text(json.dumps(vars(a) | {"out": str(out), "hmac": "random per run"},
                                                            indent=2, default=str))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    L = Launcher(out, env)
    old_int = signal.signal(signal.SIGINT, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    summary = None
    try:
        pin = (os.cpu_count() or 1) >= 2 and a.mode != "nrt"
        # plant on CPU 1 (SCHED_FIFO 70), controller on CPU 0 (SCHED_FIFO 80): no migrations
        cmd = ["--mode", a.mode, "--rate", str(a.rate), "--scenario", a.scenario, "--out", str(out)]
        timeout = a.command_timeout or {"hrt": 3.0 / a.rate, "srt": 0.5, "nrt": 1.0}[a.mode]
        cmd += ["--command-timeout", str(timeout), "--config", str(ctrl_cfg)]
        if a.modifier:
            cmd += ["--modifier", a.modifier]
        if a.duration:
            cmd += ["--duration", str(a.duration)]
        if a.recover:
            cmd += ["--recover", str(a.recover)]
        ctrl = L.start_run(key, cmd, pin, a.impair, a.copies)
        (out / "pids.json").write_text(json.dumps(L.pids()))
        started = time.monotonic()
        tty = sys.stderr.isatty()
        for line in ctrl.stdout:
            if line.startswith("PROGRESS "):
                t, total, misses = line.split()[1:4]
                bar = _bar(float(t), float(total), started, int(misses))
                print(bar if tty else bar.strip(), end="" if tty else "\n", file=sys.stderr, flush=True)
            elif line.startswith("SUMMARY "):
                summary = json.loads(line[len("SUMMARY "):])
        ctrl.wait()
        if tty:
            print(file=sys.stderr)
        if summary is not None:
            summary["plant"] = L.stop("plant")
            if a.impair:
                summary["impairment"] = L.stop("proxy")
    except KeyboardInterrupt:
        print("\ncrane-run: interrupted; stopping both processes", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"crane-run: {exc}", file=sys.stderr)
        return 1
    finally:
        L.cleanup()
        signal.signal(signal.SIGINT, old_int)
    if summary is None:
        print(f"crane-run: the controller ended without a summary; see {out / 'controller.log'}", file=sys.stderr)
        return 1
    if not a.no_plots:
        summary["plots"] = plots(out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    r, tu, dg = summary["rmse_m"], summary["timing_us"], summary["datagrams"]
    fmt = lambda v: "   n/a" if v is None else f"{v:6.3f}"
    print(f"scenario {summary['scenario']}  mode {summary['mode']}  modifier {summary['modifier']}  "
          f"{summary['rate_hz']:.0f} Hz  {summary['sim_time_s']:.1f}/{summary['duration_s']:.0f} s  ticks {summary['ticks']}")
    print(f"payload RMSE (m)  x {fmt(r['x'])}  y {fmt(r['y'])}  z {fmt(r['z'])}  l {fmt(r['l'])}   "
          f"(window {summary['rmse_window_s'][0]:.0f}-{summary['rmse_window_s'][1]:.0f} s)")
    for k in ("lateness", "compute", "rtt", "state_age"):
        v = tu[k]
        print(f"{k:>10} us  p50 {v['p50']}  p99 {v['p99']}  max {v['max']}")
    print(f"deadline misses {summary['deadline_misses']} {summary['miss_causes']}  datagrams sent {dg['sent']} "
          f"received {dg['received']} lost {dg['lost']} rejected {dg['rejected']}")
    if summary.get("error"):
        print(f"run ended early: {summary['error']}")
    print(f"run directory: {out}")
    return 0 if not summary.get("error") else 1


if __name__ == "__main__":
    sys.exit(main())
