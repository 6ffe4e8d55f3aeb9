"""The bare UDP echo baseline: what a round trip over loopback costs on this machine, with
no codec, no physics and no control, measured in the same run as the soak.

    python -m soak.udp_echo server            -> prints "LISTENING <port>", echoes until SIGTERM
    python -m soak.udp_echo client PORT --rate 100 --duration S --out rtt.hdr

The client sends a 134-byte datagram (a COMMAND's size) per period (sleep to the deadline,
like an unspun loop) and records each round trip in µs in an HDR histogram; it prints
``ECHO {json}`` with p50/p99/max and the count.
"""
from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time

from hdrh.histogram import HdrHistogram

PAYLOAD_BYTES = 134


def server() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    print(f"LISTENING {s.getsockname()[1]}", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    while True:
        data, addr = s.recvfrom(2048)
        s.sendto(data, addr)


def client(port: int, rate: float, duration: float, out: str | None) -> dict:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(0.5)
    h = HdrHistogram(1, 60_000_000, 3)
    period = 1.0 / rate
    payload = bytes(PAYLOAD_BYTES)
    lost = 0
    nxt = time.monotonic()
    end = nxt + duration
    while nxt < end:
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t0 = time.monotonic_ns()
        s.sendto(payload, ("127.0.0.1", port))
        try:
            s.recv(2048)
            h.record_value(max(1, (time.monotonic_ns() - t0) // 1000))
        except socket.timeout:
            lost += 1
        nxt += period
    if out:
        with open(out, "wb") as f:
            f.write(h.encode())
    return {"count": h.get_total_count(), "lost": lost, "p50": h.get_value_at_percentile(50),
            "p99": h.get_value_at_percentile(99), "max": h.get_max_value()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m soak.udp_echo")
    ap.add_argument("role", choices=["server", "client"])
    ap.add_argument("port", type=int, nargs="?")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    if a.role == "server":
        return server()
    print("ECHO " + json.dumps(client(a.port, a.rate, a.duration, a.out)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
