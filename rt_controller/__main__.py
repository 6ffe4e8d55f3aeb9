"""crane-controller: the real-time anti-sway controller, a client of a plant speaking protocol v1.

    crane-controller --plant 127.0.0.1:47100 [--mode srt|nrt|hrt] [--rate 100] [--scenario s1-nominal]
                     [--modifier off|static|selftune] [--duration S] [--key KEY] [--out DIR]

Writes DIR/ticks.csv, DIR/hdr/*.hdr, DIR/misses.csv and DIR/summary.json (the run's result;
crane-run reads it from there); prints ``PROGRESS t duration misses`` lines on stdout and a
cyclictest-like line per second on stderr. Exit status: 0 run completed, 1 the run failed or
ended early (summary.json says why), 2 bad input (one line on stderr naming it).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path

import protocol as proto
from kbc_config import ConfigError, cli, set_override_dirs
from protocol.limits import copies_problem

from .config import load_controller_config, load_scenario_control, with_stack
from .manager import ControllerManager, RunOptions, TickHook
from .models import MODELS


def parse_hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT with a port in 1..65535, got {s!r}")
    return host, int(port)


def positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {s!r}")
    return v


def parser() -> argparse.ArgumentParser:
    ap = cli.ArgumentParser(
        prog="crane-controller", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--plant", type=parse_hostport, default=("127.0.0.1", 47100))
    ap.add_argument("--mode", choices=["nrt", "srt", "hrt"], default="srt")
    ap.add_argument("--rate", type=positive_float, default=100.0, help="control rate, Hz (up to 10000)")
    ap.add_argument("--scenario", default="s1-nominal", help="a name in configs/scenarios, or a .toml file")
    ap.add_argument("--model", choices=sorted(MODELS), default="kbc7", help="crane model (default kbc7)")
    ap.add_argument(
        "--modifier",
        choices=["off", "static", "selftune"],
        help="default: the scenario's, else configs/controller.toml",
    )
    ap.add_argument("--duration", type=positive_float, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--key")
    ap.add_argument("--key-file", type=Path, help="file holding the shared HMAC key")
    ap.add_argument(
        "--command-timeout", type=positive_float, help="plant safe-hold timeout, s (default 3 periods; NRT 1 s)"
    )
    ap.add_argument("--cpu", type=int, help="pin the loop to this CPU")
    ap.add_argument("--state-port", type=int, default=0, help="bind the STATE socket to this port (default any)")
    ap.add_argument(
        "--command-addr",
        type=parse_hostport,
        help="send COMMANDs to HOST:PORT instead of the plant's data port (an impairment proxy)",
    )
    ap.add_argument(
        "--announce-state-port",
        type=int,
        help="ask the plant to send STATE to this port (a proxy's) instead of --state-port",
    )
    ap.add_argument(
        "--recover",
        type=float,
        default=0.0,
        metavar="S",
        help="after a plant safe hold START again; after losing the plant re-handshake for up to S s",
    )
    ap.add_argument("--copies", type=int, help="send each COMMAND this many times (default: [loop] command_copies)")
    ap.add_argument(
        "--operator",
        type=parse_hostport,
        metavar="HOST:PORT",
        help="serve the operator channel here (SPEC.md 11: crane-operator drives the 9-DOF stack; same key)",
    )
    ap.add_argument("--config", type=Path, help="controller configuration (default: configs/controller.toml)")
    ap.add_argument(
        "--config-dir",
        action="append",
        default=[],
        metavar="DIR",
        help="look for configs here first (repeatable; also KBC_CONFIG_DIR)",
    )
    ap.add_argument("--out", type=Path)
    ap.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"], type=str.upper)
    return ap


def options(a: argparse.Namespace, hooks: list[TickHook] | None = None) -> RunOptions:
    """Validated RunOptions from parsed arguments (configs resolved and checked); ConfigError or
    ValueError name what is wrong."""
    set_override_dirs(a.config_dir)
    if a.copies is not None and (why := copies_problem(a.copies)) is not None:
        raise ValueError(f"--copies: {why}")
    if a.rate > 10000:
        raise ValueError(f"--rate: at most 10000 Hz (protocol/limits.py MAX_RATE_HZ), got {a.rate}")
    if a.recover < 0:
        raise ValueError(f"--recover: expected >= 0 s, got {a.recover}")
    sc = load_scenario_control(a.scenario)
    with_stack(load_controller_config(a.config, model=a.model), sc.stack)  # checked now, before anything starts
    key = None
    if a.key_file:
        key = proto.key_from_file(a.key_file)
    elif a.key:
        key = proto.key_from_text(a.key)
    return RunOptions(
        plant=a.plant,
        mode=a.mode,
        rate_hz=a.rate,
        scenario=a.scenario,
        modifier=a.modifier or sc.modifier,
        stack=sc.stack,
        duration_s=a.duration or sc.duration_s,
        key=key,
        cpu=a.cpu,
        out=a.out,
        trajectory_scale=sc.trajectory_scale,
        command_timeout_s=a.command_timeout,
        controller_config=a.config,
        model=a.model,
        payload_mass_kg=sc.payload_mass_kg,
        state_port=a.state_port,
        command_addr=a.command_addr,
        announce_state_port=a.announce_state_port,
        recover_s=a.recover,
        rmse_window=sc.rmse_window,
        copies=a.copies,
        operator=a.operator,
        hooks=list(hooks or []),
    )


def main(argv: list[str] | None = None, hooks: list[TickHook] | None = None) -> int:
    """``hooks``: called after each tick's compute (tests inject faults this way)."""
    a = parser().parse_args(argv)
    try:
        opt = options(a, hooks)
    except (ConfigError, ValueError) as exc:
        print(f"crane-controller: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=a.log_level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        import uvloop

        uvloop.install()
    except ImportError:
        logging.getLogger("crane-controller").warning("uvloop not available: asyncio's default loop")
    mgr = ControllerManager(opt)
    rc = 0
    try:
        result = asyncio.run(mgr.run())
    except (ConnectionError, TimeoutError, RuntimeError) as exc:
        logging.getLogger("crane-controller").error("%s", exc)
        result = mgr.result(0.0, error=str(exc))
    if result.error:
        rc = 1
    if a.out:
        mgr.write(a.out)
        result.write(a.out / "summary.json")
    print("SUMMARY " + json.dumps(result.to_summary()), flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
