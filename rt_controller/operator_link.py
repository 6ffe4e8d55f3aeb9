"""The controller's end of the operator channel (SPEC.md section 11, protocol/operator.py): a UDP
socket the loop drains once per tick (non-blocking), the bound console's latest OPERATOR and when
it arrived, and a STATUS back to the console every few ticks. I/O only; the receive rules are
protocol.operator.OperatorReceiver's, what the input means is the 9-DOF stack's
(rt_controller/ninedof_stack.py). Real-time safe after ``bind`` (non-blocking calls only).
"""

from __future__ import annotations

import logging
import socket
import time

from protocol.errors import ProtocolError
from protocol.operator import OperatorInput, OperatorReceiver, OperatorStatus, encode_operator

log = logging.getLogger("crane-controller")


class OperatorLink:
    def __init__(self, host: str, port: int, key: bytes | None, rebind_s: float = 1.0) -> None:
        self.rx = OperatorReceiver(key, rebind_s)
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.console: tuple[str, int] | None = None  # where the bound console's datagrams came from
        self.received_ns = 0  # CLOCK_MONOTONIC of the latest accepted OPERATOR
        self._seq = 0
        self.sent = 0

    @property
    def latest(self) -> OperatorInput | None:
        return self.rx.latest

    def poll(self) -> OperatorInput | None:
        """Every datagram waiting now; the latest accepted OPERATOR (None: none yet)."""
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return self.rx.latest
            except OSError:
                return self.rx.latest
            now = time.monotonic_ns()
            if self.rx.accept(data, now / 1e9) is not None:
                self.console, self.received_ns = addr, now

    def age_s(self) -> float:
        """Seconds since the latest accepted OPERATOR (infinite before the first)."""
        return (time.monotonic_ns() - self.received_ns) / 1e9 if self.received_ns else float("inf")

    def send_status(self, t: float, payload, target, frame: int, s_wf: float, deadman: bool) -> None:
        """One STATUS to the bound console (none bound: nothing sent)."""
        if self.console is None or self.rx.latest is None:
            return
        self._seq += 1
        m = OperatorStatus(
            self.rx.session_id,
            self._seq,
            time.monotonic_ns(),
            float(t),
            (float(payload[0]), float(payload[1]), float(payload[2])),
            (float(target[0]), float(target[1]), float(target[2])),
            frame,
            min(1.0, max(0.0, float(s_wf))),
            bool(deadman),
            self.rx.latest.seq,
        )
        try:
            self.sock.sendto(encode_operator(m, self.key), self.console)
            self.sent += 1
        except (OSError, ProtocolError) as exc:
            log.warning("operator STATUS not sent: %s", exc)

    def summary(self) -> dict:
        return {"port": self.port, "status_sent": self.sent, **self.rx.stats.as_dict()}

    def close(self) -> None:
        self.sock.close()
