"""Minimal protocol peers for testing the conformance kit itself (not the product).

ToyPlant: an NRT-only plant whose joints integrate the commanded efforts as
accelerations (q'' = u / 1000), re-sending an unanswered STATE every timeout / 8.
ToyController: a PD controller on q (stateless, so a re-sent state gets the same answer). Each can be
broken on purpose (``faults``) so tests show that the kit fails a faulty peer.
Threads with blocking sockets; everything binds to 127.0.0.1 and stops on ``close()``.
"""
from __future__ import annotations

import math
import secrets
import socket
import threading
import time

import protocol as p

MODEL = p.MODELS["kbc7"]


def unchecked_decode(data: bytes):
    """What a careless peer does: parse header and body, validate nothing (for fault tests)."""
    import msgpack
    from protocol import codec
    if len(data) < codec.HEADER_BYTES:
        return None
    _m, _v, mtype, _f, sid, seq, t_ns, n = codec.HEADER.unpack_from(data)
    try:
        b = msgpack.unpackb(data[codec.HEADER_BYTES:codec.HEADER_BYTES + n])
        if mtype == codec.TYPE_COMMAND:
            return p.Command(sid, seq, t_ns, tuple(b["u"]), b["echo_seq"], b["echo_time_ns"], b["recv_time_ns"], 0)
        return p.State(sid, seq, t_ns, b["t"], tuple(b["q"]), tuple(b["qd"]), tuple(b["f_applied"]),
                       p.Imu(*(tuple(b[k]) for k in ("imu_rpy", "imu_rpy_rate", "imu_pos", "imu_vel", "imu_acc"))),
                       tuple(b["payload_deck"]), tuple(b["payload_world"]))
    except Exception:
        return None
U_MAX = (5e4, 6e5, 2e5, 1e5, 5e4)


class ToyPlant:
    def __init__(self, key: bytes | None = None, faults: frozenset[str] = frozenset()) -> None:
        self.key, self.faults = key, faults
        self.tcp = socket.create_server(("127.0.0.1", 0))
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.port = self.tcp.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self.tcp.close()
        self.udp.close()
        self._thread.join(5)

    def _serve(self) -> None:
        self.tcp.settimeout(0.1)
        while not self._stop.is_set():
            try:
                sock, peer = self.tcp.accept()
            except (socket.timeout, OSError):
                continue
            try:
                self._session(sock, peer[0])
            except Exception:  # a faulty toy (faults=...) may crash; the session just ends
                pass
            finally:
                sock.close()

    def _session(self, sock: socket.socket, peer_host: str) -> None:
        sess = p.Session(p.Role.PLANT, self.key)
        sid = secrets.randbits(63) | 1
        rx = p.DataReceiver(p.Command, MODEL, sid, self.key)
        seq = p.SequenceCounter()
        q = [0.0, 0.5, 0.5, 0.0, 25.2, math.pi / 2, 0.0]
        qd = [0.0] * 7
        t, dt = 0.0, 0.01
        dest = None
        last: p.State | None = None
        running_since = 0  # STATE seq at START: older echoes are ignored
        pending: set[int] = set()   # seqs of the current step's STATE and its NRT re-sends
        timeout, last_wall = 1.0, time.monotonic()
        sock.settimeout(0.005)
        self.udp.settimeout(0.005)

        def send_state(flags: int) -> p.State:
            nonlocal last
            last = p.State(sid, seq.next(), time.monotonic_ns(), t, tuple(q), tuple(qd), (0.0,) * 5,
                           p.Imu((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3),
                           (q[0], 0.0, 0.0), (q[0], 0.0, 0.0), cmd_seq, cmd_rtt, flags)
            self.udp.sendto(p.encode(last, self.key), dest)
            return last

        def step_state(flags: int) -> None:
            nonlocal last_wall
            pending.clear()
            pending.add(send_state(flags).seq)
            last_wall = time.monotonic()

        cmd_seq, cmd_rtt = 0, 0
        while not self._stop.is_set():
            try:
                data = sock.recv(65536)
                if not data:
                    return
                sess.receive_data(data)
                while (msg := sess.next_event()) is not None:
                    if isinstance(msg, p.Hello):
                        rej = None if "accept_any_version" in self.faults else p.negotiate(msg)
                        if rej is not None:
                            sock.sendall(sess.send(rej))
                            return
                        sock.sendall(sess.send(p.Accept(sid, "HELLO", self.udp.getsockname()[1], 100.0, 1000.0,
                                                        tuple(-u for u in U_MAX), U_MAX)))
                    elif isinstance(msg, p.Configure):
                        dest, timeout = (peer_host, msg.state_port), msg.command_timeout_s
                        sock.sendall(sess.send(p.Accept(sid, "CONFIGURE", self.udp.getsockname()[1], 100.0, 1000.0,
                                                        tuple(-u for u in U_MAX), U_MAX)))
                    elif isinstance(msg, p.Start):
                        running_since = seq.value + 1
                        step_state(int(p.StateFlag.RUNNING))
            except socket.timeout:
                pass
            except p.ProtocolError as exc:
                sock.sendall(p.encode(p.Error(exc.reason.value, exc.detail), self.key))
                return
            if (sess.state is p.SessionState.RUNNING and last is not None and "no_resend" not in self.faults
                    and time.monotonic() - last_wall > timeout / 8 * len(pending)):
                pending.add(send_state(int(p.StateFlag.RUNNING)).seq)     # NRT re-send: same t, new seq
            try:
                data, _ = self.udp.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if "skip_checks" in self.faults:
                cmd = unchecked_decode(data)
            else:
                cmd = rx.receive(data)
            if cmd is None or sess.state is not p.SessionState.RUNNING or last is None:
                continue
            if cmd.echo_seq not in pending or cmd.echo_seq < running_since:
                continue
            cmd_seq, cmd_rtt = cmd.seq, time.monotonic_ns() - cmd.echo_time_ns
            for i in range(5):
                qd[i] += cmd.u[i] / 1000.0 * dt
                q[i] += qd[i] * dt
            t += dt
            step_state(int(p.StateFlag.RUNNING))


class ToyController:
    """Connects to a plant session port, runs PD on q at the pace of the STATE stream."""

    def __init__(self, host: str, port: int, key: bytes | None = None,
                 faults: frozenset[str] = frozenset()) -> None:
        self.addr, self.key, self.faults = (host, port), key, faults
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        for _ in range(100):
            try:
                sock = socket.create_connection(self.addr, timeout=1.0)
                break
            except OSError:
                time.sleep(0.05)
        else:
            return
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.bind(("127.0.0.1", 0))
        try:
            self._session(sock, udp)
        except (p.ProtocolError, OSError, EOFError):
            pass
        finally:
            sock.close()
            udp.close()

    def _session(self, sock: socket.socket, udp: socket.socket) -> None:
        sess = p.Session(p.Role.CONTROLLER, self.key)
        sock.sendall(sess.send(p.Hello(1, "controller", "kbc7", MODEL.dof_names, "effort", 100.0, "toy")))
        sock.settimeout(0.005)
        udp.settimeout(0.005)
        rx = None
        seq = p.SequenceCounter()
        acc = None
        answered = 0
        while not self._stop.is_set():
            try:
                data = sock.recv(65536)
                if not data:
                    return
                sess.receive_data(data)
                while (msg := sess.next_event()) is not None:
                    if isinstance(msg, p.Accept) and msg.answers == "HELLO":
                        acc = msg
                        rx = p.DataReceiver(p.State, MODEL, msg.session_id, self.key)
                        sock.sendall(sess.send(p.Configure("nrt", udp.getsockname()[1], 100.0, 1.0)))
                    elif isinstance(msg, p.Accept):
                        sock.sendall(sess.send(p.Start()))
            except socket.timeout:
                pass
            if rx is None:
                continue
            try:
                data, src = udp.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            t_recv = time.monotonic_ns()
            if "skip_checks" in self.faults:
                st = unchecked_decode(data)
            else:
                st = rx.receive(data)
            if st is None:
                continue
            target = (0.0, 0.5, 0.5, 0.0, 25.2)
            answered += 1
            u = [-(st.q[i] - target[i]) * 1e4 - st.qd[i] * 1e3 for i in range(5)]
            if "restep_on_resend" in self.faults:      # a stateful controller that steps on every STATE
                u[0] += 10.0 * answered
            u = [min(max(x, lo), hi) for x, lo, hi in zip(u, acc.u_min, acc.u_max)]
            if "unclamped" in self.faults:
                u[1] = 1e9
            cmd = p.Command(sess.session_id, seq.next(), time.monotonic_ns(), tuple(u), st.seq, st.send_time_ns,
                            t_recv, 0)
            udp.sendto(p.encode(cmd, self.key), (self.addr[0], acc.data_port))
