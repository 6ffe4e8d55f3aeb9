"""crane-plant: the pybullet twin of the 7-DOF crane, served over protocol v1.

    crane-plant [--host 127.0.0.1] [--port 47100] [--data-port 47101] [--key KEY | --key-file F]
                [--crane configs/crane/kbc7.toml] [--plant-config configs/plant.toml] [--gui]

Prints one line ``LISTENING {"session_port": .., "data_port": ..}`` on stdout once
bound (port 0 picks a free one). Logs to stderr. Ends on SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import sys
from pathlib import Path

from protocol.limits import copies_problem

from .config import CONFIGS, PlantConfigError
from .server import Plant, serve


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crane-plant", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    ap.add_argument("--port", type=int, default=47100, help="TCP session port")
    ap.add_argument("--data-port", type=int, default=47101, help="UDP data port")
    ap.add_argument("--key", help="shared HMAC key")
    ap.add_argument("--key-file", help="file holding the shared HMAC key")
    ap.add_argument("--crane", default=str(CONFIGS / "crane" / "kbc7.toml"))
    ap.add_argument("--plant-config", default=str(CONFIGS / "plant.toml"))
    ap.add_argument("--scenario-dir", default=str(CONFIGS / "scenarios"))
    ap.add_argument("--gui", action="store_true", help="pybullet GUI window to watch the run")
    ap.add_argument("--cpu", type=int, help="pin the plant to this CPU")
    ap.add_argument("--rt-priority", type=int, help="SCHED_FIFO priority (below the controller's)")
    ap.add_argument("--copies", type=int, help="send each STATE this many times (default: [pacing] state_copies)")
    ap.add_argument("--log-level", default="INFO")
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    log = logging.getLogger("crane-plant")
    if args.cpu is not None:
        try:
            import os
            os.sched_setaffinity(0, {args.cpu})
            log.info("cpu affinity: granted (cpu %d)", args.cpu)
        except (AttributeError, OSError) as exc:
            log.info("cpu affinity: denied (%s)", exc)
    if args.rt_priority:
        try:
            import os
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            log.info("SCHED_FIFO: granted (priority %d)", args.rt_priority)
        except (AttributeError, PermissionError, OSError) as exc:
            log.info("SCHED_FIFO: denied (%s)", exc)
    key = None
    if args.key_file:
        key = Path(args.key_file).read_bytes().strip()
    elif args.key:
        key = args.key.encode()
    try:
        import uvloop
        uvloop.install()
    except ImportError:
        logging.getLogger("crane-plant").warning("uvloop not available: using asyncio's default loop")
    try:
        plant = Plant(Path(args.crane), Path(args.plant_config), key, args.host, Path(args.scenario_dir), args.gui)
        copies = args.copies if args.copies is not None else plant.twin.cfg["pacing"]["state_copies"]
        if (why := copies_problem(copies)) is not None:
            where = "--copies" if args.copies is not None else f"{args.plant_config}: [pacing] state_copies"
            raise PlantConfigError(f"{where}: {why}")
        plant.copies = copies
    except PlantConfigError as exc:
        print(f"crane-plant: {exc}", file=sys.stderr)
        return 2

    async def run() -> None:
        loop = asyncio.get_running_loop()
        stop = loop.create_future()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, lambda: stop.done() or stop.set_result(None))
        task = loop.create_task(serve(plant, args.port, args.data_port))
        await asyncio.wait([task, stop], return_when=asyncio.FIRST_COMPLETED)
        task.cancel()
        stats = plant.stats.as_dict(plant.rx.stats if plant.rx else None)
        logging.getLogger("crane-plant").info("stats: %s", stats)
        print("STATS " + json.dumps(stats), flush=True)

    try:
        asyncio.run(run())
    except OSError as exc:
        print(f"crane-plant: {exc}", file=sys.stderr)
        return 2
    finally:
        plant.twin.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
