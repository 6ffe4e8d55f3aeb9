"""crane-run: the main job. Plant and controller as two OS processes, one scenario, one run directory.

    crane-run --scenario s1-nominal [--mode nrt|srt|hrt] [--modifier off|static|selftune]
              [--duration S] [--rate HZ] [--engine pybullet] --out DIR
    crane-run --scenario s1-nominal --in-process --out DIR       # NRT in one process (runner/lockstep.py)

Starts ``python -m plant_server`` and ``python -m rt_controller`` (the commands
docker-compose.yml runs), with a fresh random HMAC key for the run, shows a progress bar
with ETA, and always ends both processes (Ctrl-C, failure). DIR receives config/ (every
TOML used and resolved.json), ticks.csv, hdr/*.hdr, misses.csv, plots (PNG), plant.log,
controller.log and summary.json (written by the controller, read from there).

Every argument and both sides' configs are checked before DIR is touched: bad input exits
with status 2 and one line naming it; an earlier run in DIR is never lost to a run that
does not start. Exit status 1: the run started and failed (the child's own error line is
printed, and what the run wrote is left in DIR).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import secrets
import shutil
import signal
import sys
import time
from pathlib import Path

from kbc_config import ConfigError, cli, resolve, set_override_dirs
from plant_server.backend import engines
from plant_server.core import load_server_config
from plant_server.scenario import load_plant_scenario, setup_from
from protocol.limits import MAX_RATE_HZ, copies_problem
from rt_controller.config import load_controller_config, load_scenario_control, with_stack
from rt_controller.record import RunResult

from .plots import plots
from .processes import Launcher, RunDirBusy, claim_run_dir, impair_spec_error, last_error


def _bar(t: float, total: float, started: float, misses: int) -> str:
    frac = min(1.0, t / total) if total > 0 else 1.0
    el = time.monotonic() - started
    eta = el / frac - el if frac > 0.01 else float("nan")
    n = int(30 * frac)
    return (
        f"\r[{'#' * n}{'.' * (30 - n)}] {t:6.1f}/{total:.0f} s sim  {el:5.1f} s wall  ETA {eta:5.1f} s  misses {misses}"
    )


def _finite_positive(name: str):
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"expected a positive finite number, got {s!r}")
        return v

    conv.__name__ = name
    return conv


def parser() -> argparse.ArgumentParser:
    ap = cli.ArgumentParser(prog="crane-run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="s1-nominal", help="a name in configs/scenarios, or a .toml file")
    ap.add_argument("--mode", choices=["nrt", "srt", "hrt"], default="srt")
    ap.add_argument("--modifier", choices=["off", "static", "selftune"])
    ap.add_argument("--duration", type=_finite_positive("duration"), help="simulated seconds (default: the scenario's)")
    ap.add_argument("--rate", type=_finite_positive("rate"), default=100.0, help="control rate, Hz")
    ap.add_argument("--engine", default="pybullet", help="plant physics engine (default pybullet)")
    ap.add_argument("--model", default="kbc7", help="crane model (default kbc7)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--command-timeout",
        type=_finite_positive("command-timeout"),
        help="plant safe-hold timeout, s (default: 3 periods in HRT, 0.5 s in SRT, 1 s in NRT). SRT tolerates "
        "late commands by definition; a lost link, not a 100 ms machine stall, should stop the crane",
    )
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument(
        "--impair", metavar="SPEC", help='UDP impairment proxy, e.g. "loss=5%%,delay=2ms,jitter=1ms" (impair/spec.py)'
    )
    ap.add_argument(
        "--copies",
        type=int,
        metavar="N",
        help="plant and controller send each datagram N times (1..4, back to back; against loss: SPEC.md 5)",
    )
    ap.add_argument("--recover", type=float, metavar="S", help="controller --recover S (safe hold / plant loss)")
    ap.add_argument("--controller-config", type=Path, help="controller TOML (default: configs/controller.toml)")
    ap.add_argument(
        "--config-dir",
        action="append",
        default=[],
        metavar="DIR",
        help="look for configs here first (repeatable; also KBC_CONFIG_DIR)",
    )
    ap.add_argument(
        "--in-process",
        action="store_true",
        help="NRT in this process (runner/lockstep.py): the same result, no sockets, faster",
    )
    return ap


def check_inputs(a: argparse.Namespace) -> dict:
    """Everything a run will use, resolved and checked with the loaders the children use (a dry
    resolution); returns the files to copy into DIR/config. Raises ConfigError or ValueError."""
    set_override_dirs(a.config_dir)
    if a.rate > MAX_RATE_HZ:
        raise ValueError(f"--rate: at most {MAX_RATE_HZ:.0f} Hz (protocol/limits.py MAX_RATE_HZ), got {a.rate}")
    if (err := impair_spec_error(a.impair)) is not None:
        raise ValueError(f"--impair: {err}")
    if a.copies is not None and (why := copies_problem(a.copies)) is not None:
        raise ValueError(f"--copies: {why}")
    if a.recover is not None and not (a.recover >= 0 and math.isfinite(a.recover)):
        raise ValueError(f"--recover: expected a finite number >= 0 s, got {a.recover}")
    if a.engine not in engines():
        raise ValueError(f"--engine {a.engine!r}: not available here (known: {', '.join(engines())})")
    if a.in_process and (a.mode != "nrt" or a.impair or a.copies or a.recover):
        raise ValueError("--in-process: lockstep only (--mode nrt; no --impair, --copies or --recover)")
    sc = load_scenario_control(a.scenario)  # the controller's reading
    plant_sc = load_plant_scenario(a.scenario)  # the plant's reading
    setup_from(plant_sc.plant)  # and its ship file
    ctrl = with_stack(load_controller_config(a.controller_config, model=a.model), sc.stack)
    load_server_config()
    duration = a.duration or sc.duration_s
    if duration * a.rate > 1e9:
        raise ValueError(f"--duration {duration} s at {a.rate} Hz: more than 1e9 ticks")
    files = [
        resolve(f"crane/{a.model}.toml"),
        Path(ctrl["_path"]),
        resolve("plant.toml"),
        resolve(f"engines/{a.engine}.toml"),
        Path(sc.path),
    ]
    ship = plant_sc.plant["ship"]
    if ship != "level":
        files.append(Path(ship) if Path(ship).suffix else resolve(f"ship/{ship}.toml"))
    return {"files": files, "duration": duration, "controller_config": Path(ctrl["_path"])}


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    try:
        inputs = check_inputs(a)
    except (ConfigError, ValueError) as exc:
        print(f"crane-run: {exc}", file=sys.stderr)
        return 2
    out = a.out.resolve()  # only now: a bad argument must not wipe an earlier run's directory
    try:
        _lock = claim_run_dir(out)
    except RunDirBusy as exc:
        print(f"crane-run: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"crane-run: --out {a.out}: {exc.strerror}", file=sys.stderr)
        return 2
    (out / "config").mkdir(parents=True)
    for f in inputs["files"]:
        shutil.copy(f, out / "config" / Path(f).name)
    (out / "config" / "resolved.json").write_text(
        json.dumps(
            vars(a) | {"out": str(out), "hmac": "random per run", "files": [str(f) for f in inputs["files"]]},
            indent=2,
            default=str,
        )
    )
    if a.in_process:
        result = _run_in_process(a, out, inputs)
    else:
        result = _run_processes(a, out, inputs)
        if isinstance(result, int):
            return result
    if not a.no_plots:
        result.details["plots"] = plots(out)
    result.write(out / "summary.json")
    _print_summary(result.to_summary(), out)
    return 0 if not result.error else 1


def _run_in_process(a, out: Path, inputs: dict) -> RunResult:
    from .lockstep import RunSpec, run_lockstep

    tty = sys.stderr.isatty()
    started = time.monotonic()

    def progress(t: float, total: float) -> None:
        bar = _bar(t, total, started, 0)
        print(bar if tty else bar.strip(), end="" if tty else "\n", file=sys.stderr, flush=True)

    spec = RunSpec(
        a.scenario, a.modifier, a.rate, inputs["duration"], a.engine, a.model, inputs["controller_config"], out=out
    )
    result = run_lockstep(spec, progress=progress)
    if tty:
        print(file=sys.stderr)
    return result


def _run_processes(a, out: Path, inputs: dict) -> RunResult | int:
    key = secrets.token_hex(16)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if a.config_dir:
        env["KBC_CONFIG_DIR"] = os.pathsep.join([*map(str, a.config_dir), env.get("KBC_CONFIG_DIR", "")]).strip(
            os.pathsep
        )
    L = Launcher(out, env)
    old_int = signal.signal(signal.SIGINT, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    ctrl = None
    try:
        pin = (os.cpu_count() or 1) >= 2 and a.mode != "nrt"
        # plant on CPU 1 (SCHED_FIFO 70), controller on CPU 0 (SCHED_FIFO 80): no migrations
        cmd = ["--mode", a.mode, "--rate", str(a.rate), "--scenario", a.scenario, "--out", str(out), "--model", a.model]
        timeout = a.command_timeout or {"hrt": 3.0 / a.rate, "srt": 0.5, "nrt": 1.0}[a.mode]
        cmd += ["--command-timeout", str(timeout), "--config", str(inputs["controller_config"])]
        if a.modifier:
            cmd += ["--modifier", a.modifier]
        cmd += ["--duration", str(inputs["duration"])]
        if a.recover:
            cmd += ["--recover", str(a.recover)]
        ctrl = L.start_run(key, cmd, pin, a.impair, a.copies, ["--engine", a.engine, "--model", a.model])
        (out / "pids.json").write_text(json.dumps(L.pids()))
        started = time.monotonic()
        tty = sys.stderr.isatty()
        assert ctrl.stdout is not None
        for line in ctrl.stdout:
            if line.startswith("PROGRESS "):
                t, total, misses = line.split()[1:4]
                bar = _bar(float(t), float(total), started, int(misses))
                print(bar if tty else bar.strip(), end="" if tty else "\n", file=sys.stderr, flush=True)
            if L.exited("plant"):  # the plant died under the controller: end it at once
                break
        if L.exited("plant") and ctrl.poll() is None:
            L.stop("controller")
        ctrl.wait()
        if tty:
            print(file=sys.stderr)
        summary_file = out / "summary.json"
        if not summary_file.exists():
            why = last_error(out / "controller.log") or "no summary.json"
            plant_why = last_error(out / "plant.log") if L.exited("plant") else None
            print(f"crane-run: the run failed: {plant_why or why}; see {out}", file=sys.stderr)
            return 1
        result = RunResult.from_summary(json.loads(summary_file.read_text()))
        result.details["plant"] = L.stop("plant")
        if a.impair:
            result.details["impairment"] = L.stop("proxy")
        if result.error and L.exited("plant"):
            plant_why = last_error(out / "plant.log")
            if plant_why:
                result.error = f"{result.error} (plant: {plant_why})"
        return result
    except KeyboardInterrupt:
        print("\ncrane-run: interrupted; stopping both processes", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"crane-run: {exc}", file=sys.stderr)
        return 1
    finally:
        L.cleanup()
        signal.signal(signal.SIGINT, old_int)


def _print_summary(summary: dict, out: Path) -> None:
    r = summary["rmse_m"]
    tu = summary.get("timing_us", {})
    fmt = lambda v: "   n/a" if v is None else f"{v:6.3f}"
    print(
        f"scenario {summary['scenario']}  mode {summary['mode']}  modifier {summary['modifier']}  "
        f"{summary['rate_hz']:.0f} Hz  {summary['sim_time_s']:.1f}/{summary['duration_s']:.0f} s  "
        f"ticks {summary['ticks']}"
    )
    print(
        f"payload RMSE (m)  x {fmt(r['x'])}  y {fmt(r['y'])}  z {fmt(r['z'])}  l {fmt(r['l'])}   "
        f"(window {summary['rmse_window_s'][0]:.0f}-{summary['rmse_window_s'][1]:.0f} s)"
    )
    for k in ("lateness", "compute", "rtt", "state_age"):
        if k in tu:
            v = tu[k]
            print(f"{k:>10} us  p50 {v['p50']}  p99 {v['p99']}  max {v['max']}")
    if "datagrams" in summary:
        dg = summary["datagrams"]
        print(
            f"deadline misses {summary['deadline_misses']} {summary['miss_causes']}  datagrams sent {dg['sent']} "
            f"received {dg['received']} lost {dg['lost']} rejected {dg['rejected']}"
        )
    if summary.get("error"):
        print(f"run ended early: {summary['error']}")
    print(f"run directory: {out}")


if __name__ == "__main__":
    sys.exit(main())
