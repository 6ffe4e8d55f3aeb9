"""crane-impair: a user-space UDP impairment proxy between a controller and a plant
(netem is not available here). Two legs, one per direction of the data channel:

    controller --COMMAND--> [cmd leg]   --> plant data port
    controller <--STATE---- [state leg] <-- plant

The controller sends COMMANDs to the cmd leg (``crane-controller --command-addr``) and
announces the state leg as its STATE port (``--announce-state-port``); the TCP session
goes direct. Each leg applies its Impairment (impair/spec.py) through an Impairer, and
forwards from its own socket. On SIGTERM/SIGINT it prints ``STATS {json}`` and exits 0.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import time

from .impairer import Impairer
from .spec import ImpairSpecError, parse


def _hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    return host or "127.0.0.1", int(port)


class Leg(asyncio.DatagramProtocol):
    """One direction: receive, impair, forward to ``dest`` at the times the Impairer says."""

    def __init__(self, name: str, impairer: Impairer, dest: tuple[str, int]) -> None:
        self.name, self.imp, self.dest = name, impairer, dest
        self.transport: asyncio.DatagramTransport | None = None
        self.loop = asyncio.get_event_loop()

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        now = time.monotonic()
        for at, payload in self.imp.process(now, data):
            delay = at - now
            if delay <= 0.0:
                self._send(payload)
            else:
                self.loop.call_later(delay, self._send, payload)

    def _send(self, payload: bytes) -> None:
        try:
            self.transport.sendto(payload, self.dest)
        except OSError:
            self.imp.counts["send_error"] += 1

    def error_received(self, exc) -> None:          # e.g. ICMP port unreachable while a peer restarts
        self.imp.counts["send_error"] += 1


async def serve(a) -> int:
    spec = parse(a.spec)
    loop = asyncio.get_running_loop()
    legs = {}
    for name, listen, dest in (("cmd", a.listen_cmd, a.to_plant), ("state", a.listen_state, a.to_controller)):
        leg = Leg(name, Impairer(spec.direction(name), spec.seed, name), dest)
        await loop.create_datagram_endpoint(lambda leg=leg: leg, local_addr=(a.host, listen))
        legs[name] = leg
    ports = {f"{n}_port": leg.transport.get_extra_info("sockname")[1] for n, leg in legs.items()}
    print("LISTENING " + json.dumps(ports), flush=True)
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    stats = {"spec": spec.text, "seed": spec.seed, **{n: dict(leg.imp.counts) for n, leg in legs.items()}}
    print("STATS " + json.dumps(stats), flush=True)
    if a.stats:
        with open(a.stats, "w") as f:
            json.dump(stats, f, indent=2)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crane-impair", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", default="", help='e.g. "loss=5%%,delay=2ms,jitter=1ms,dup=1%%,reorder=1%%"')
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--listen-cmd", type=int, default=0, help="cmd leg port (0: any)")
    ap.add_argument("--listen-state", type=int, default=0, help="state leg port (0: any)")
    ap.add_argument("--to-plant", type=_hostport, required=True, help="plant data port HOST:PORT")
    ap.add_argument("--to-controller", type=_hostport, required=True, help="controller STATE port HOST:PORT")
    ap.add_argument("--stats", help="also write the final counters to this JSON file")
    a = ap.parse_args(argv)
    try:
        parse(a.spec)
    except ImpairSpecError as exc:
        print(f"crane-impair: {exc}", file=sys.stderr)
        return 2
    try:
        import uvloop
        uvloop.install()
    except ImportError:
        pass
    return asyncio.run(serve(a))
