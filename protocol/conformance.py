"""Conformance kit for protocol v1 (SPEC.md section 9).

    python -m protocol.conformance plant HOST:PORT [--key KEY]
        act as a controller against a plant whose session port is HOST:PORT
    python -m protocol.conformance controller HOST:PORT [--key KEY]
        act as a plant: listen at HOST:PORT and wait for a controller to connect

Prints one row per check and exits 0 only if all pass. This is the one module of
``protocol`` that does I/O; it uses the codec and state machine like any other user.
The plant checks assume the plant runs in NRT as CONFIGURE asks (lockstep is what
makes "a bad command is not applied" observable: the plant must not step).
"""
from __future__ import annotations

import argparse
import math
import socket
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Callable

from . import limits
from .codec import decode, encode
from .datachannel import DataReceiver, SequenceCounter
from .errors import ProtocolError
from .messages import (
    Accept, Command, Configure, Error, Heartbeat, Hello, Imu, Mode, Reject, Role, Start, State, StateFlag, Stop,
)
from .models import MODELS, ModelSpec
from .session import Session, SessionState


@dataclass
class Report:
    rows: list[tuple[str, bool, str]] = field(default_factory=list)

    def check(self, name: str, ok: bool, detail: str = "") -> bool:
        self.rows.append((name, bool(ok), detail))
        return bool(ok)

    @property
    def passed(self) -> bool:
        return bool(self.rows) and all(ok for _, ok, _ in self.rows)

    def table(self) -> str:
        w = max(len(n) for n, _, _ in self.rows) if self.rows else 10
        lines = [f"{'check':<{w}}  result  detail", f"{'-' * w}  ------  ------"]
        lines += [f"{n:<{w}}  {'PASS' if ok else 'FAIL':<6}  {d}" for n, ok, d in self.rows]
        n_ok = sum(ok for _, ok, _ in self.rows)
        lines.append(f"{n_ok} passed, {len(self.rows) - n_ok} failed")
        return "\n".join(lines)


class _Conn:
    """Blocking TCP session connection with a deadline on every read."""

    def __init__(self, sock: socket.socket, role: Role, key: bytes | None) -> None:
        self.sock = sock
        self.session = Session(role, key)
        self.key = key

    def send(self, msg) -> None:
        self.sock.sendall(self.session.send(msg))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def recv(self, timeout: float):
        """Next session message, None on timeout; raises ProtocolError, EOFError."""
        end = time.monotonic() + timeout
        while True:
            msg = self.session.next_event()
            if msg is not None:
                return msg
            left = end - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                return None
            if not data:
                raise EOFError("peer closed the connection")
            self.session.receive_data(data)

    def closed_by_peer(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        try:
            while time.monotonic() < end:
                self.sock.settimeout(max(0.01, end - time.monotonic()))
                if not self.sock.recv(65536):
                    return True
        except socket.timeout:
            return False
        except OSError:
            return True
        return False

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


def _receive_until(udp: socket.socket, rx: DataReceiver, until, timeout: float):
    """First datagram that ``rx`` accepts and ``until`` approves, or None after ``timeout`` s."""
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        udp.settimeout(left)
        try:
            data, _ = udp.recvfrom(65536)
        except socket.timeout:
            return None
        msg = rx.receive(data)
        if msg is not None and until(msg):
            return msg
    return None


def _parse_hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {s!r}")
    return host, int(port)


# ============================================================== plant checks (we are the controller)
class PlantChecker:
    def __init__(self, host: str, port: int, key: bytes | None, model: str = "kbc7",
                 timeout: float = 3.0, quiet: float = 0.3) -> None:
        self.addr = (host, port)
        self.key = key
        self.spec: ModelSpec = MODELS[model]
        self.timeout = timeout
        self.quiet = quiet  # how long "nothing happened" is watched for
        self.report = Report()
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind((host, 0))
        self.state_port = self.udp.getsockname()[1]

    def _connect(self) -> _Conn:
        return _Conn(socket.create_connection(self.addr, timeout=self.timeout), Role.CONTROLLER, self.key)

    def _hello(self, **over) -> Hello:
        h = Hello(limits.PROTOCOL_VERSION, "controller", self.spec.name, self.spec.dof_names, "effort", 100.0,
                  "protocol.conformance")
        return replace(h, **over)

    def _states(self, rx: DataReceiver, until: Callable[[State], bool], timeout: float) -> State | None:
        """First valid STATE satisfying ``until``, None on timeout."""
        return _receive_until(self.udp, rx, until, timeout)

    def _reject_case(self, name: str, hello: Hello, reason: str, must_mention: tuple[str, ...] = ()) -> None:
        c = self._connect()
        try:
            c.send(hello)
            msg = c.recv(self.timeout)
            ok = isinstance(msg, Reject) and msg.reason == reason and all(m in msg.detail for m in must_mention)
            self.report.check(name, ok, f"got {msg!r}"[:120])
        except (ProtocolError, EOFError, OSError) as exc:
            self.report.check(name, False, f"{type(exc).__name__}: {exc}")
        finally:
            c.close()

    def run(self) -> Report:
        r = self.report
        try:
            probe = self._connect()
            probe.close()
        except OSError as exc:
            r.check("tcp_connect", False, str(exc))
            return r
        r.check("tcp_connect", True, f"{self.addr[0]}:{self.addr[1]}")
        self._reject_case("hello_bad_version_rejected", self._hello(version=99), "version_mismatch",
                          ("99", str(limits.PROTOCOL_VERSION)))
        self._reject_case("hello_bad_model_rejected", self._hello(model="kbc99"), "unsupported_model")
        self._reject_case("hello_bad_dof_names_rejected", self._hello(dof_names=("a", "b")), "bad_dof")
        self._oversized_frame_closes()
        try:
            self._main_session()
        except (ProtocolError, EOFError, OSError) as exc:
            r.check("session_survived", False, f"{type(exc).__name__}: {exc}")
        return r

    def _oversized_frame_closes(self) -> None:
        c = self._connect()
        try:
            c.send_raw((limits.MAX_FRAME_BYTES + 1).to_bytes(4, "big") + b"\x00" * 64)
            self.report.check("oversized_frame_closes", c.closed_by_peer(self.timeout))
        finally:
            c.close()

    def _main_session(self) -> None:
        r = self.report
        c = self._connect()
        try:
            c.send(self._hello())
            acc = c.recv(self.timeout)
            if not r.check("hello_accepted", isinstance(acc, Accept) and acc.answers == "HELLO" and acc.session_id != 0,
                           repr(acc)[:120]):
                return
            ok_lim = (len(acc.u_min) == self.spec.n_act and len(acc.u_max) == self.spec.n_act
                      and all(lo < hi for lo, hi in zip(acc.u_min, acc.u_max)))
            r.check("accept_actuator_limits", ok_lim, f"u_min={acc.u_min} u_max={acc.u_max}")
            c.send(Configure(Mode.NRT.value, self.state_port, 100.0, 5.0, ""))
            acc2 = c.recv(self.timeout)
            if not r.check("configure_accepted", isinstance(acc2, Accept) and acc2.answers == "CONFIGURE",
                           repr(acc2)[:120]):
                return
            sid = acc.session_id
            plant = (self.addr[0], acc.data_port)
            rx = DataReceiver(State, self.spec, sid, self.key)
            seq = SequenceCounter()
            c.send(Start())
            st = self._states(rx, lambda s: True, self.timeout)
            if not r.check("state_stream_after_start", st is not None, f"rejected={dict(rx.stats.rejected)}"):
                return
            finite = all(math.isfinite(x) for x in st.q + st.qd + st.payload_deck + st.payload_world)
            r.check("state_fields_valid", finite and len(st.q) == self.spec.n_dof, f"t={st.t} q={st.q}"[:120])

            def command(ref: State, **over) -> Command:
                cmd = Command(sid, seq.next(), time.monotonic_ns(), (0.0,) * self.spec.n_act, ref.seq,
                              ref.send_time_ns, time.monotonic_ns(), 0)
                return cmd._replace(**over)

            def send(cmd: Command, key: bytes | None = self.key, raw: bytes | None = None) -> None:
                self.udp.sendto(raw if raw is not None else encode(cmd, key), plant)

            # lockstep: without an answer the plant must not step
            stepped = self._states(rx, lambda s: s.t > st.t, self.quiet)
            r.check("nrt_waits_for_command", stepped is None,
                    "" if stepped is None else f"plant stepped to t={stepped.t} unanswered")
            # ... and re-sends the unanswered state (same t, new seq) every timeout / 8 (SPEC.md section 5)
            resent = self._states(rx, lambda s: s.t == st.t and s.seq > st.seq, 5.0 / 8 + self.timeout)
            r.check("nrt_resends_unanswered_state", resent is not None, "" if resent is None else f"seq {resent.seq}")
            cur = st                                      # answering the first send must still be accepted
            good = command(cur)
            send(good)
            nxt = self._states(rx, lambda s: s.t > cur.t, self.timeout)
            if not r.check("command_applied_and_stepped", nxt is not None and nxt.cmd_seq == good.seq,
                           "" if nxt is None else f"t {cur.t}->{nxt.t} cmd_seq={nxt.cmd_seq} want {good.seq}"):
                return
            cur = nxt
            if nxt.cmd_rtt_ns:
                r.check("plant_reports_rtt", 0 < nxt.cmd_rtt_ns < 5e9, f"{nxt.cmd_rtt_ns / 1e3:.0f} us")
            bad_tag_key = b"not-the-key" if self.key else b"unexpected-key"
            negatives: list[tuple[str, Callable[[], None]]] = [
                ("rejects_bad_length", lambda: send(command(cur, u=(0.0,) * (self.spec.n_act - 1)))),
                ("rejects_non_finite", lambda: send(command(cur, u=(math.nan,) + (0.0,) * (self.spec.n_act - 1)))),
                ("rejects_bad_tag", lambda: send(command(cur), key=bad_tag_key)),
                ("rejects_other_session", lambda: send(command(cur, session_id=sid ^ 0x5A5A))),
                ("rejects_stale_seq", lambda: send(command(cur, seq=good.seq))),
                ("rejects_garbage", lambda: send(good, raw=b"KBCP\x01\x02" + b"\xff" * 40)),
            ]
            for name, act in negatives:
                act()
                moved = self._states(rx, lambda s: s.t > cur.t or s.cmd_seq > good.seq, self.quiet)
                r.check(name, moved is None,
                        "" if moved is None else f"plant stepped (t={moved.t}, cmd_seq={moved.cmd_seq})")
                # valid command to move on; also proves the bad one did not break the session
                good = command(cur)
                send(good)
                nxt = self._states(rx, lambda s: s.t > cur.t, self.timeout)
                if nxt is None or nxt.cmd_seq != good.seq:
                    r.check(f"{name}_then_recovers", False, "no step after a valid command")
                    return
                cur = nxt
            r.check("plant_recovers_after_each_negative", True, f"t={cur.t:.3f}")
            c.send(Heartbeat(1, time.monotonic_ns()))
            c.send(Stop("conformance"))
            time.sleep(self.quiet)  # TCP and UDP are not ordered with each other (SPEC.md 4.3)
            good = command(cur)
            send(good)
            applied = self._states(rx, lambda s: s.cmd_seq == good.seq, self.quiet)
            r.check("stop_ignores_commands", applied is None)
            c.send(Start())
            good = command(self._states(rx, lambda s: True, self.timeout) or cur)
            send(good)
            back = self._states(rx, lambda s: s.cmd_seq == good.seq, self.timeout)
            r.check("start_again_applies_commands", back is not None)
            # a message not allowed in this state is a fatal session error
            c.send_raw(encode(Start(), self.key))
            try:
                msg = c.recv(self.timeout)
                while isinstance(msg, Heartbeat):          # the answer to our earlier heartbeat
                    msg = c.recv(self.timeout)
                ok = isinstance(msg, Error) and msg.reason == "unexpected_message"
            except EOFError:
                ok, msg = True, "closed"
            r.check("unexpected_message_is_fatal", ok, repr(msg)[:100])
        finally:
            c.close()


# ============================================================== controller checks (we are the plant)
class ControllerChecker:
    def __init__(self, host: str, port: int, key: bytes | None, timeout: float = 10.0, quiet: float = 0.3) -> None:
        self.key = key
        self.timeout = timeout
        self.quiet = quiet
        self.report = Report()
        self.listener = socket.create_server((host, port))
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind((host, 0))
        self.host = host
        self.u_min = (-5e4, -6e5, -2e5, -1e5, -5e4)
        self.u_max = (5e4, 6e5, 2e5, 1e5, 5e4)

    @property
    def port(self) -> int:
        return self.listener.getsockname()[1]

    def _state(self, sid: int, seq: int, spec: ModelSpec, t: float, **over) -> State:
        n = spec.n_dof
        q = [0.0, 0.5, 0.5, 0.0, 25.2, math.pi / 2, 0.0] + [0.0] * (n - 7)
        st = State(sid, seq, time.monotonic_ns(), t, tuple(q[:n]), (0.0,) * n, (0.0,) * spec.n_act,
                   Imu((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3),
                   (5.5, 0.0, -2.9), (5.5, 0.0, -2.9), 0, 0, int(StateFlag.RUNNING))
        return st._replace(**over)

    def _commands(self, rx: DataReceiver, until: Callable[[Command], bool], timeout: float) -> Command | None:
        return _receive_until(self.udp, rx, until, timeout)

    def run(self) -> Report:
        r = self.report
        self.listener.settimeout(self.timeout)
        try:
            sock, peer = self.listener.accept()
        except socket.timeout:
            r.check("controller_connects", False, f"nobody connected within {self.timeout} s")
            return r
        r.check("controller_connects", True, f"from {peer[0]}:{peer[1]}")
        c = _Conn(sock, Role.PLANT, self.key)
        try:
            self._session(c, peer[0])
        except (ProtocolError, EOFError, OSError) as exc:
            r.check("session_survived", False, f"{type(exc).__name__}: {exc}")
        finally:
            c.close()
            self.listener.close()
        return r

    def _session(self, c: _Conn, peer_host: str) -> None:
        r = self.report
        hello = c.recv(self.timeout)
        spec = MODELS.get(getattr(hello, "model", ""))
        ok = isinstance(hello, Hello) and hello.version == limits.PROTOCOL_VERSION and spec is not None \
            and tuple(hello.dof_names) == spec.dof_names and hello.command_kind == "effort"
        if not r.check("hello_valid", ok, repr(hello)[:120]):
            return
        sid = int.from_bytes(b"CONFORM!", "big")
        acc = Accept(sid, "HELLO", self.udp.getsockname()[1], 100.0, 1000.0, self.u_min, self.u_max)
        c.send(acc)
        cfg = c.recv(self.timeout)
        if not r.check("configure_valid", isinstance(cfg, Configure) and cfg.mode in ("nrt", "srt", "hrt"),
                       repr(cfg)[:120]):
            return
        c.send(replace(acc, answers="CONFIGURE"))
        start = c.recv(self.timeout)
        while isinstance(start, Heartbeat):
            start = c.recv(self.timeout)
        if not r.check("start_received", isinstance(start, Start), repr(start)[:80]):
            return
        ctrl = (peer_host, cfg.state_port)
        rx = DataReceiver(Command, spec, sid, self.key)
        t = 0.0
        seq = 0

        def send_state(st: State, key: bytes | None = self.key, raw: bytes | None = None) -> None:
            self.udp.sendto(raw if raw is not None else encode(st, key), ctrl)

        def valid(next_seq: int) -> tuple[State, Command | None]:
            nonlocal t
            t += 0.01
            st = self._state(sid, next_seq, spec, t)
            send_state(st)
            return st, self._commands(rx, lambda cm: cm.echo_seq == next_seq, self.timeout)

        seq += 1
        st, cmd = valid(seq)
        if not r.check("command_answers_state", cmd is not None, f"rejected={dict(rx.stats.rejected)}"):
            return
        r.check("command_echoes_time", cmd.echo_time_ns == st.send_time_ns)
        r.check("command_finite", all(math.isfinite(x) for x in cmd.u))
        r.check("command_within_limits", all(lo <= x <= hi for x, lo, hi in zip(cmd.u, self.u_min, self.u_max)),
                f"u={tuple(round(x) for x in cmd.u)}")
        if cfg.mode == "nrt":     # a re-sent state (same t, new seq) gets the same command (SPEC.md section 5)
            seq += 1
            again = st._replace(seq=seq, send_time_ns=time.monotonic_ns())
            send_state(again)
            rep = self._commands(rx, lambda cm: cm.echo_seq == seq, self.timeout)
            r.check("nrt_resend_answered_unchanged", rep is not None and rep.u == cmd.u,
                    "no answer" if rep is None else f"u {cmd.u} then {rep.u}"[:120])
        bad_key = b"not-the-key" if self.key else b"unexpected-key"
        seq += 10
        negatives = [
            ("ignores_bad_length", lambda s: send_state(self._state(sid, s, spec, t, q=(0.0,) * (spec.n_dof - 1),
                                                                    qd=(0.0,) * (spec.n_dof - 1)))),
            ("ignores_non_finite", lambda s: send_state(self._state(sid, s, spec, t, q=(math.inf,) * spec.n_dof))),
            ("ignores_bad_tag", lambda s: send_state(self._state(sid, s, spec, t), key=bad_key)),
            ("ignores_other_session", lambda s: send_state(self._state(sid ^ 0x77, s, spec, t))),
            ("ignores_stale_seq", lambda s: send_state(self._state(sid, 2, spec, t))),  # below highest, never sent
            ("ignores_garbage", lambda s: send_state(st, raw=b"KBCP\x01\x01" + b"\x00" * 60)),
        ]
        for name, act in negatives:
            bad_seq = seq
            act(bad_seq)
            echoed = self._commands(rx, lambda cm: cm.echo_seq in (bad_seq, 2), self.quiet)
            r.check(name, echoed is None, "" if echoed is None else f"answered seq {echoed.echo_seq}")
            seq += 1
            _, cmd = valid(seq)
            if cmd is None:
                r.check(f"{name}_then_recovers", False, "no answer to the next valid state")
                return
            seq += 1
        r.check("controller_recovers_after_each_negative", True)
        c.send(Error("operator", "conformance run finished"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m protocol.conformance", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("peer", choices=["plant", "controller"], help="which kind of peer to check")
    ap.add_argument("hostport", type=_parse_hostport, help="plant: its session address; controller: where to listen")
    ap.add_argument("--key", default=None, help="shared HMAC key (as configured on the peer)")
    ap.add_argument("--model", default="kbc7", choices=sorted(MODELS))
    ap.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for each expected answer")
    args = ap.parse_args(argv)
    key = args.key.encode() if args.key else None
    host, port = args.hostport
    if args.peer == "plant":
        report = PlantChecker(host, port, key, args.model, args.timeout).run()
    else:
        chk = ControllerChecker(host, port, key, max(args.timeout, 10.0))
        print(f"listening on {host}:{chk.port}; start the controller against it", file=sys.stderr, flush=True)
        report = chk.run()
    print(report.table())
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
