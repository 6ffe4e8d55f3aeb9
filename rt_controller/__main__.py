"""crane-controller: the real-time anti-sway controller, a client of a plant speaking protocol v1.

    crane-controller --plant 127.0.0.1:47100 [--mode srt|nrt|hrt] [--rate 100] [--scenario s1-nominal]
                     [--modifier off|static|selftune] [--duration S] [--key KEY] [--out DIR]

Writes DIR/ticks.csv, DIR/hdr/*.hdr, DIR/misses.csv and DIR/summary.json; prints
``PROGRESS t duration misses`` lines on stdout and a cyclictest-like line per second on stderr.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
import tomllib
from pathlib import Path

from protocol.limits import copies_problem

from .controller import Controller, RunOptions
from .params import ConfigError, default_config_path

SCENARIOS = default_config_path().parent.parent / "scenarios"


def scenario_controller(name: str) -> dict:
    """The [meta] and [controller] tables of configs/scenarios/NAME.toml."""
    path = SCENARIOS / f"{name}.toml"
    try:
        tbl = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found (scenario {name!r})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    c = tbl.get("controller")
    if not isinstance(c, dict) or set(c) != {"rmse_window_s", "trajectory_scale"}:
        raise ConfigError(f"{path}: [controller]: expected keys rmse_window_s, trajectory_scale")
    w = c["rmse_window_s"]
    if not (isinstance(w, list) and len(w) == 2 and all(isinstance(x, (int, float)) for x in w) and w[0] < w[1]):
        raise ConfigError(f"{path}: [controller] rmse_window_s: expected [start, end] in s, got {w!r}")
    return {"duration_s": float(tbl["meta"]["duration_s"]), "window": (float(w[0]), float(w[1])),
            "scale": float(c["trajectory_scale"]), "description": tbl["meta"].get("description", "")}


def parse_hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {s!r}")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crane-controller", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", type=parse_hostport, default=("127.0.0.1", 47100))
    ap.add_argument("--mode", choices=["nrt", "srt", "hrt"], default="srt")
    ap.add_argument("--rate", type=float, default=100.0, help="control rate, Hz")
    ap.add_argument("--scenario", default="s1-nominal")
    ap.add_argument("--modifier", choices=["off", "static", "selftune"], help="default: configs/controller.toml")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--key")
    ap.add_argument("--key-file", type=Path, help="file holding the shared HMAC key")
    ap.add_argument("--command-timeout", type=float, help="plant safe-hold timeout, s (default 3 periods; NRT 1 s)")
    ap.add_argument("--cpu", type=int, help="pin the loop to this CPU")
    ap.add_argument("--state-port", type=int, default=0, help="bind the STATE socket to this port (default any)")
    ap.add_argument("--command-addr", type=parse_hostport,
                    help="send COMMANDs to HOST:PORT instead of the plant's data port (an impairment proxy)")
    ap.add_argument("--announce-state-port", type=int,
                    help="ask the plant to send STATE to this port (a proxy's) instead of --state-port")
    ap.add_argument("--recover", type=float, default=0.0, metavar="S",
                    help="after a plant safe hold START again; after losing the plant re-handshake for up to S s")
    ap.add_argument("--copies", type=int, help="send each COMMAND this many times (default: [loop] command_copies)")
    ap.add_argument("--config", type=Path, help="controller configuration (default: configs/controller.toml)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--stall-at", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--stall-ms", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--log-level", default="INFO")
    a = ap.parse_args(argv)
    if a.copies is not None and (why := copies_problem(a.copies)) is not None:
        ap.error(f"--copies: {why}")
    logging.basicConfig(level=a.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        sc = scenario_controller(a.scenario)
    except ConfigError as exc:
        print(f"crane-controller: {exc}", file=sys.stderr)
        return 2
    opt = RunOptions(plant=a.plant, mode=a.mode, rate_hz=a.rate, scenario=a.scenario, modifier=a.modifier,
                     duration_s=a.duration or sc["duration_s"],
                     key=a.key_file.read_bytes().strip() if a.key_file else (a.key.encode() if a.key else None), cpu=a.cpu,
                     out=a.out, trajectory_scale=sc["scale"], stall_at_s=a.stall_at, stall_ms=a.stall_ms,
                     command_timeout_s=a.command_timeout, controller_config=a.config, state_port=a.state_port,
                     command_addr=a.command_addr, announce_state_port=a.announce_state_port, recover_s=a.recover,
                     rmse_window=sc["window"], copies=a.copies)
    try:
        import uvloop
        uvloop.install()
    except ImportError:
        logging.getLogger("crane-controller").warning("uvloop not available: asyncio's default loop")
    ctrl = Controller(opt)
    rc = 0
    try:
        summary = asyncio.run(ctrl.run())
    except (ConnectionError, TimeoutError, RuntimeError) as exc:
        logging.getLogger("crane-controller").error("%s", exc)
        summary = ctrl.summary(0.0)
        summary["error"] = str(exc)
        rc = 1
    if summary.get("lost") and not summary.get("error"):
        summary["error"] = summary["lost"]
        rc = 1
    summary.update({"scenario": a.scenario, "modifier": ctrl.stack.modifier.mode, "duration_s": opt.duration_s,
                    "rmse_window_s": list(sc["window"]), "rmse_m": ctrl.rmse()})
    if a.out:
        ctrl.write(a.out)
        (a.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print("SUMMARY " + json.dumps(summary), flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
