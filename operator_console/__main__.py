"""crane-operator: drive the 9-DOF stack's payload over the operator channel (SPEC.md section 11).

    crane-operator --controller 127.0.0.1:47300 [--key-file kbc.key]            # keyboard, terminal UI
    crane-operator --controller HOST:PORT --gamepad /dev/input/event5            # a gamepad (evdev)
    crane-operator --controller HOST:PORT --script events.csv --record s.csv     # scripted (tests)

The controller serves the channel with ``crane-controller --operator HOST:PORT`` and a config whose
``[ninedof] source = "live"``. The console sends OPERATOR at ``--rate`` Hz (default 50) and shows
each STATUS (payload, target, frame, S_WF, dead man). Stopping the console stops the payload: the
controller's dead-man rule zeroes the rate once no OPERATOR has come for ``[ninedof] deadman_s``.
``--record`` writes the rates sent as a CSV (t, xdot, ydot, zdot, ...) that ``[ninedof] source =
"recorded"`` replays; ``--status-log`` the STATUS messages as JSON lines. Keys: operator_console/keymap.py.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import secrets
import select
import socket
import sys
import time
from pathlib import Path
from typing import ClassVar

import protocol as proto
from protocol.errors import ProtocolError
from protocol.operator import OperatorInput, OperatorStatus, decode_operator, encode_operator

from .keymap import Controls


def _hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT with a port in 1..65535, got {s!r}")
    return host, int(port)


def read_script(path: Path) -> list[tuple[float, str]]:
    """(t, key) events of a CSV with a header ``t,key`` (s from the start; keys of keymap.py),
    in time order; a bad row names the file and line."""
    out = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or not {"t", "key"} <= set(reader.fieldnames):
            raise ValueError(f"{path}: expected a header with t, key, got {reader.fieldnames}")
        for n, row in enumerate(reader, start=2):
            try:
                t = float(row["t"])
            except (TypeError, ValueError):
                raise ValueError(f"{path}, line {n}: t must be a number, got {row['t']!r}") from None
            if not t >= 0 or not (row["key"] or "").strip():
                raise ValueError(f"{path}, line {n}: expected t >= 0 and a key, got {row}")
            out.append((t, row["key"].strip()))
    return sorted(out, key=lambda e: e[0])


class Console:
    """The console's I/O: one UDP socket to the controller's operator port."""

    def __init__(self, controller: tuple[str, int], key: bytes | None) -> None:
        self.addr = (socket.gethostbyname(controller[0]), controller[1])
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(self.addr)
        self.sock.setblocking(False)
        self.session_id = secrets.randbits(64) or 1
        self.seq = 0
        self.status: OperatorStatus | None = None
        self.rejected = 0
        self.received = 0

    def send(self, c: Controls) -> None:
        self.seq += 1
        m = OperatorInput(
            self.session_id,
            self.seq,
            time.monotonic_ns(),
            (c.rate[0], c.rate[1], c.rate[2]),
            c.enable,
            c.press,
            c.frame,
        )
        try:
            self.sock.send(encode_operator(m, self.key))
        except ConnectionRefusedError:
            pass  # no controller there (yet): the next datagram tries again

    def receive(self) -> OperatorStatus | None:
        """Every STATUS waiting; the latest (None: none yet)."""
        while True:
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return self.status
            try:
                m = decode_operator(data, self.key)
            except ProtocolError:
                self.rejected += 1
                continue
            if isinstance(m, OperatorStatus) and m.session_id == self.session_id:
                self.status, self.received = m, self.received + 1
            else:
                self.rejected += 1


def status_line(c: Controls, s: OperatorStatus | None) -> str:
    x, y, z = c.rate
    rate = f"rate x {x:+.2f} y {y:+.2f} z {z:+.2f} m/s" + ("" if c.enable else "  (DISABLED)")
    if s is None:
        return rate + "  | no STATUS from the controller yet"
    frame = "world" if s.frame == 2 else "deck"
    return (
        f"{rate}  | t {s.t:7.2f} s  payload {s.payload[0]:+.3f} {s.payload[1]:+.3f} {s.payload[2]:+.3f} m  "
        f"target {s.target[0]:+.3f} {s.target[1]:+.3f} {s.target[2]:+.3f}  frame {frame} S_WF {s.s_wf:.2f}"
        + ("  DEAD MAN" if s.deadman else "")
    )


def run(a: argparse.Namespace, key: bytes | None) -> int:
    console = Console(a.controller, key)
    c = Controls(step=a.step, max_rate=a.max_rate)
    script = read_script(a.script) if a.script else None
    rec = open(a.record, "w", newline="") if a.record else None
    wrec = csv.writer(rec) if rec else None
    if wrec:
        wrec.writerow(["t", "xdot", "ydot", "zdot", "enable", "press", "frame"])
    slog = open(a.status_log, "w") if a.status_log else None
    pad = _open_gamepad(a.gamepad) if a.gamepad else None
    tui = _Terminal() if script is None and pad is None and sys.stdin.isatty() else None
    period = 1.0 / a.rate
    t0 = time.monotonic()
    last_line = 0.0
    seen_status = 0
    try:
        while not c.quit:
            now = time.monotonic() - t0
            if a.duration is not None and now >= a.duration:
                break
            if script is not None:
                while script and script[0][0] <= now:
                    c.key(script.pop(0)[1])
                if not script and not c.quit and a.duration is None:
                    c.quit = True  # the script's end is the session's
            if tui is not None:
                for k in tui.keys():
                    c.key(k)
            if pad is not None:
                pad.read(c)
            if c.quit:
                break
            console.send(c)
            if wrec:
                wrec.writerow([round(now, 4), *c.rate, int(c.enable), c.press, c.frame])
            st = console.receive()
            if slog and st is not None and console.received > seen_status:
                seen_status = console.received
                slog.write(json.dumps({"t_console": round(now, 4), **st._asdict()}) + "\n")
            line = status_line(c, st)
            if tui is not None:
                tui.show(line)
            elif now - last_line >= 1.0:
                last_line = now
                print(line, flush=True)
            time.sleep(max(0.0, period - ((time.monotonic() - t0) - now)))
    finally:
        if tui is not None:
            tui.close()
        for f in (rec, slog):
            if f is not None:
                f.close()
        console.sock.close()
    print(
        f"crane-operator: sent {console.seq} OPERATOR, received {console.received} STATUS, rejected {console.rejected}"
    )
    return 0


class _Terminal:
    """Keys from a terminal in cbreak mode (no Enter needed); one status line redrawn."""

    NAMES: ClassVar[dict[str, str]] = {" ": "space"}

    def __init__(self) -> None:
        import termios
        import tty

        self.fd = sys.stdin.fileno()
        self.saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        print("a/d x  w/s y  r/f z  space stop  m frame  e enable  q quit", flush=True)

    def keys(self) -> list[str]:
        out = []
        while select.select([self.fd], [], [], 0)[0]:
            ch = os.read(self.fd, 1).decode(errors="ignore")
            out.append(self.NAMES.get(ch, ch.lower()))
        return out

    def show(self, line: str) -> None:
        sys.stdout.write("\r\x1b[2K" + line[:200])
        sys.stdout.flush()

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)
        print()


def _open_gamepad(path: str):
    """A gamepad through evdev (pip install evdev): left stick x/y and right stick y drive the rate,
    the south button (A) presses the frame button, the left shoulder (LB) is the dead man. Untested
    on machines without /dev/input (this project's CI); the mapping itself is keymap.Controls.sticks."""
    try:
        import evdev  # type: ignore[import-not-found]
    except ImportError:
        raise SystemExit("crane-operator: --gamepad needs the evdev package (pip install evdev)") from None
    dev = evdev.InputDevice(path)
    ecodes = evdev.ecodes

    class Pad:
        def __init__(self) -> None:
            self.axes = {ecodes.ABS_X: 0.0, ecodes.ABS_Y: 0.0, ecodes.ABS_RY: 0.0}
            self.info = {code: dev.absinfo(code) for code in self.axes}

        def read(self, c: Controls) -> None:
            while (ev := dev.read_one()) is not None:
                if ev.type == ecodes.EV_ABS and ev.code in self.axes:
                    i = self.info[ev.code]
                    self.axes[ev.code] = 2.0 * (ev.value - i.min) / max(1, i.max - i.min) - 1.0
                elif ev.type == ecodes.EV_KEY and ev.code == ecodes.BTN_SOUTH and ev.value == 1:
                    c.key("m")
                elif ev.type == ecodes.EV_KEY and ev.code == ecodes.BTN_TL:
                    c.enable = ev.value != 0
            c.sticks(self.axes[ecodes.ABS_X], -self.axes[ecodes.ABS_Y], -self.axes[ecodes.ABS_RY])

    return Pad()


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="crane-operator", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--controller", type=_hostport, required=True, help="the controller's --operator HOST:PORT")
    ap.add_argument("--key")
    ap.add_argument("--key-file", type=Path, help="file holding the shared HMAC key (the controller's)")
    ap.add_argument("--rate", type=float, default=50.0, help="OPERATOR datagrams per second (default 50)")
    ap.add_argument("--step", type=float, default=0.05, help="keyboard: m/s per key press (default 0.05)")
    ap.add_argument("--max-rate", type=float, default=0.5, help="m/s per axis at most (default 0.5)")
    ap.add_argument("--script", type=Path, help="CSV of t,key events instead of a keyboard (ends the session)")
    ap.add_argument("--gamepad", help="an evdev device, e.g. /dev/input/event5")
    ap.add_argument("--duration", type=float, help="end after this many seconds")
    ap.add_argument("--record", type=Path, help="write the rates sent here (CSV: t, xdot, ydot, zdot, ...)")
    ap.add_argument("--status-log", type=Path, help="write each STATUS here (JSON lines)")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    try:
        if not 1.0 <= a.rate <= 1000.0:
            raise ValueError(f"--rate: expected 1 to 1000 Hz, got {a.rate}")
        if not (0 < a.step <= a.max_rate <= 10.0):
            raise ValueError(f"--step, --max-rate: expected 0 < step <= max-rate <= 10 m/s, got {a.step}, {a.max_rate}")
        key = proto.key_from_file(a.key_file) if a.key_file else proto.key_from_text(a.key) if a.key else None
        if a.script:
            read_script(a.script)  # checked before anything is sent
        return run(a, key)
    except (ValueError, OSError) as exc:
        print(f"crane-operator: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
