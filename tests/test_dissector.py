"""The Wireshark dissector protocol/wireshark/kbcp.lua, on a capture of a real run.

Records loopback traffic (tshark on ``lo``, root needed) of a real plant and controller
(SRT, level-hold, 2 s, with a key), plus hand-made datagrams and frames sent by the test
itself: malformed bodies, a v1.1-style STATE with an extra key, a session frame split
over two TCP segments and an unknown message type. Then reads the capture back with
``tshark -X lua_script:kbcp.lua -T fields`` and checks what the dissector shows.
Skips when tshark is not installed or cannot capture on ``lo``.

A last test needs no capture: mutated datagrams and frames, written to a pcap file, must
never raise a Lua error, and the dissector must flag an error exactly when the reference
codec (protocol/codec.py) rejects the message.
"""

from __future__ import annotations

import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import msgpack
import pytest
from processes import CONTROLLER, ROOT, end_process, plant_process, spawned

LUA = ROOT / "protocol" / "wireshark" / "kbcp.lua"
KEY = "dissector-test-key"
TSHARK = shutil.which("tshark")

pytestmark = pytest.mark.skipif(TSHARK is None, reason="tshark is not installed (apt-get install tshark)")

HEADER = struct.Struct("!4sBBHQQqH")
SID = 0x00C0FFEE00C0FFEE  # the hand-made datagrams' session id

FIELDS = [
    "frame.number",
    "kbcp.message",
    "kbcp.version",
    "kbcp.type",
    "kbcp.session_id",
    "kbcp.seq",
    "kbcp.flags.tagged",
    "kbcp.tag",
    "kbcp.tag.status",
    "kbcp.state.t",
    "kbcp.state.q",
    "kbcp.state.flags",
    "kbcp.command.u",
    "kbcp.command.echo_seq",
    "kbcp.frame.type",
    "kbcp.frame.length",
    "kbcp.hello.model",
    "kbcp.accept.data_port",
    "kbcp.configure.state_port",
    "kbcp.unknown_key",
    "kbcp.expert.malformed",
    "kbcp.expert.unknown_type",
    "kbcp.expert.bad_tag",
    "udp.dstport",
    "tcp.dstport",
    "_ws.expert.message",
]


def _datagram(mtype: int, seq: int, body: bytes, body_len: int | None = None) -> bytes:
    return HEADER.pack(b"KBCP", 1, mtype, 0, SID, seq, 12345, len(body) if body_len is None else body_len) + body


def _state_body(**extra) -> dict:
    z3 = [0.0, 0.0, 0.0]
    return {
        "t": 1.5,
        "q": [0.1 * i for i in range(7)],
        "qd": [0.0] * 7,
        "f_applied": [1.0] * 5,
        "imu_rpy": z3,
        "imu_rpy_rate": z3,
        "imu_pos": z3,
        "imu_vel": z3,
        "imu_acc": z3,
        "payload_deck": [5.5, 0.0, -2.9],
        "payload_world": [5.5, 0.0, -2.9],
        **extra,
    }


def _frame(body: dict) -> bytes:
    payload = b"\x00" + msgpack.packb(body, use_bin_type=True)
    return struct.pack("!I", len(payload)) + payload


# hand-made UDP datagrams: name -> bytes (sent to a socket of the test's own)
CRAFTED = {
    "not_a_map": _datagram(1, 1, msgpack.packb([1, 2, 3])),
    "bin_value": _datagram(2, 2, msgpack.packb({"u": b"\x00\x01"}, use_bin_type=True)),
    "truncated": _datagram(1, 3, msgpack.packb(_state_body())[:40], body_len=200),
    "v11_state": _datagram(1, 4, msgpack.packb(_state_body(wind_speed=3.5))),
}


def _wait_for(pred, timeout: float, what: str, interval: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _read(cap: Path, *opts: str) -> list[dict]:
    """One dict per frame that KBCP claimed (field -> list of values); no frame may show a Lua error."""
    args = [
        TSHARK,
        "-n",
        "-X",
        f"lua_script:{LUA}",
        "-o",
        "udp.try_heuristic_first:TRUE",
        "-o",
        "tcp.try_heuristic_first:TRUE",
        *opts,
        "-r",
        str(cap),
        "-T",
        "fields",
        "-E",
        "separator=\t",
        "-E",
        "occurrence=a",
        "-E",
        "aggregator=\x1f",
    ]
    for f in FIELDS:
        args += ["-e", f]
    out = subprocess.run(args, capture_output=True, text=True, errors="replace", timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = []
    for line in out.stdout.splitlines():
        cols = line.split("\t")
        row = {f: [v for v in c.split("\x1f") if v] for f, c in zip(FIELDS, cols)}
        lua_errors = [m for m in row["_ws.expert.message"] if "Lua Error" in m]
        assert not lua_errors, (row["frame.number"], lua_errors)
        if row["kbcp.message"] or row["kbcp.frame.length"]:
            rows.append(row)
    return rows


def _record(tmp: Path) -> tuple[Path, dict, dict]:
    """Capture a real run plus the hand-made traffic; returns (capture, plant ports, our ports)."""
    cap = tmp / "kbcp.pcapng"
    tmp_logs: list[Path] = []  # plant_process leaves its stderr log in /tmp: removed below
    sink_u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink_t = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    send_u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sink_u.bind(("127.0.0.1", 0))
        sink_t.bind(("127.0.0.1", 0))
        sink_t.listen(1)
        sink_t.settimeout(5)
        ours = {"udp": sink_u.getsockname()[1], "tcp": sink_t.getsockname()[1]}
        with plant_process(key=KEY) as (_plant, ports, plant_log):
            tmp_logs.append(plant_log)
            filt = (
                f"(tcp port {ports['session_port']}) or (udp port {ports['data_port']}) or "
                f"(udp port {ours['udp']}) or (tcp port {ours['tcp']})"
            )
            tlog = tmp / "tshark.log"
            with spawned(
                [TSHARK, "-n", "-i", "lo", "-f", filt, "-w", str(cap), "-a", "duration:90"],
                tlog,
                stdout=subprocess.DEVNULL,
            ) as shark:

                def capturing() -> bool:
                    if shark.poll() is not None:
                        text = tlog.read_text()
                        if "ermission" in text or "don't have" in text:
                            pytest.skip(f"tshark cannot capture on lo: {text[-500:]}")
                        raise AssertionError(f"tshark exited: {text[-2000:]}")
                    return "Capturing on" in tlog.read_text()

                _wait_for(capturing, 20, "tshark to start capturing")
                # live once a probe (not KBCP: must not be claimed) reaches the file
                _wait_for(lambda: cap.exists(), 10, "the capture file")
                size0 = cap.stat().st_size

                def probe_landed() -> bool:
                    send_u.sendto(b"probe, not KBCP", ("127.0.0.1", ours["udp"]))
                    return cap.stat().st_size > size0

                _wait_for(probe_landed, 15, "a probe datagram in the capture", interval=0.1)

                clog = tmp / "controller.log"
                with spawned(
                    CONTROLLER
                    + [
                        "--plant",
                        f"127.0.0.1:{ports['session_port']}",
                        "--mode",
                        "srt",
                        "--scenario",
                        "level-hold",
                        "--duration",
                        "2",
                        "--key",
                        KEY,
                    ],
                    clog,
                    stdout=subprocess.DEVNULL,
                ) as ctl:
                    rc = ctl.wait(90)
                assert rc == 0, clog.read_text()[-2000:]

                for data in CRAFTED.values():
                    send_u.sendto(data, ("127.0.0.1", ours["udp"]))
                # a session frame in two TCP segments, then two frames in one segment
                client = socket.create_connection(("127.0.0.1", ours["tcp"]), timeout=5)
                server, _ = sink_t.accept()
                try:
                    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    hello = _frame(
                        {
                            "type": "HELLO",
                            "version": 1,
                            "role": "controller",
                            "model": "kbc7",
                            "dof_names": ["theta0", "d1", "d2", "d3", "theta_w", "theta6", "theta7"],
                            "command_kind": "effort",
                            "rate_hz": 100.0,
                            "compression": "none",
                        }
                    )
                    client.sendall(hello[:12])
                    time.sleep(0.1)
                    client.sendall(hello[12:])
                    time.sleep(0.1)
                    client.sendall(_frame({"type": "HEARTBEAT", "counter": 7}) + _frame({"type": "PING", "nonce": 42}))
                    time.sleep(0.1)
                finally:
                    client.close()
                    server.close()
                time.sleep(0.5)  # dumpcap flushes about twice a second
                shark.send_signal(signal.SIGINT)
                try:
                    shark.wait(20)
                except subprocess.TimeoutExpired:
                    end_process(shark)
        return cap, ports, ours
    finally:
        for s in (sink_u, sink_t, send_u):
            s.close()
        for log in tmp_logs:
            log.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def capture():
    with tempfile.TemporaryDirectory(prefix="kbcp-dissector-") as d:
        tmp = Path(d)
        cap, ports, ours = _record(tmp)
        yield cap, ports, ours  # the directory (capture, logs) is removed after the module


def test_real_run_is_dissected(capture):
    cap, ports, ours = capture
    rows = _read(cap)
    run = [
        r
        for r in rows
        if ours["udp"] not in map(int, r["udp.dstport"] or [0]) and ours["tcp"] not in map(int, r["tcp.dstport"] or [0])
    ]
    states = [r for r in run if r["kbcp.message"] == ["STATE"]]
    commands = [r for r in run if r["kbcp.message"] == ["COMMAND"]]
    # 2 s at 100 Hz: ~200 each; allow for the run's start and end
    assert len(states) >= 150 and len(commands) >= 150, (len(states), len(commands))

    for group, mtype in ((states, "1"), (commands, "2")):
        sids = {r["kbcp.session_id"][0] for r in group}
        assert len(sids) == 1 and sids != {"0x0000000000000000"}, sids
        assert all(r["kbcp.version"] == ["1"] and r["kbcp.type"] == [mtype] for r in group)
        seqs = [int(r["kbcp.seq"][0]) for r in group]
        assert seqs[0] >= 1 and all(b > a for a, b in zip(seqs, seqs[1:])), seqs[:20]
        # tagged (the run has a key): flag set, 16-byte tag, not verified without the key preference
        assert all(r["kbcp.flags.tagged"] == ["1"] and len(r["kbcp.tag"][0]) == 32 for r in group)
        assert all(r["kbcp.tag.status"][0].startswith("not verified") for r in group)
        assert not any(r["kbcp.expert.malformed"] for r in group)
    assert {s["kbcp.session_id"][0] for s in states} == {c["kbcp.session_id"][0] for c in commands}

    ts = [float(r["kbcp.state.t"][0]) for r in states]
    assert all(b >= a for a, b in zip(ts, ts[1:])) and ts[-1] > 1.5, ts[-5:]
    assert all(len(r["kbcp.state.q"]) == 7 for r in states)
    assert all(len(r["kbcp.command.u"]) == 5 for r in commands)
    state_seqs = {int(r["kbcp.seq"][0]) for r in states}
    assert all(int(r["kbcp.command.echo_seq"][0]) in state_seqs for r in commands[5:-5])

    frames = [t for r in run for t in r["kbcp.frame.type"]]
    for name in ("HELLO", "ACCEPT", "CONFIGURE", "START"):
        assert name in frames, frames
    assert frames.index("HELLO") < frames.index("CONFIGURE") < frames.index("START"), frames
    assert frames.count("ACCEPT") == 2, frames
    hello = next(r for r in run if r["kbcp.frame.type"] == ["HELLO"])
    assert hello["kbcp.hello.model"] == ["kbc7"]
    accept = next(r for r in run if r["kbcp.frame.type"] == ["ACCEPT"])
    assert accept["kbcp.accept.data_port"] == [str(ports["data_port"])]
    assert not any(r["kbcp.expert.malformed"] or r["kbcp.unknown_key"] for r in run)


def test_hmac_tags_verify_with_the_key_preference(capture):
    cap, _ports, ours = capture
    tagged = [r for r in _read(cap, "-o", f"kbcp.key:{KEY}") if r["kbcp.tag"]]
    assert len(tagged) >= 300
    assert all(r["kbcp.tag.status"] == ["good"] and not r["kbcp.expert.bad_tag"] for r in tagged)
    wrong = [r for r in _read(cap, "-o", "kbcp.key:not-the-key") if r["kbcp.tag"]]
    assert len(wrong) == len(tagged)
    assert all(r["kbcp.tag.status"] == ["bad"] and r["kbcp.expert.bad_tag"] for r in wrong)


def test_hand_made_traffic_is_flagged(capture):
    cap, _ports, ours = capture
    rows = _read(cap)
    ours_u = [r for r in rows if r["udp.dstport"] == [str(ours["udp"])]]
    # the probes are not KBCP: never claimed
    by_seq = {int(r["kbcp.seq"][0]): r for r in ours_u}
    assert sorted(by_seq) == [1, 2, 3, 4], [r["kbcp.seq"] for r in ours_u]
    for seq in (1, 2, 3):  # not a map / a bin value / body cut short
        assert by_seq[seq]["kbcp.expert.malformed"], (seq, by_seq[seq])
    v11 = by_seq[4]  # a STATE with a key v1 lacks: decoded, key flagged
    assert v11["kbcp.unknown_key"] == ["wind_speed"] and not v11["kbcp.expert.malformed"]
    assert v11["kbcp.state.t"] == ["1.5"] and len(v11["kbcp.state.q"]) == 7

    ours_t = [r for r in rows if r["tcp.dstport"] == [str(ours["tcp"])]]
    frames = [t for r in ours_t for t in r["kbcp.frame.type"]]
    assert frames == ["HELLO", "HEARTBEAT", "PING"], frames  # HELLO reassembled from 2 segments
    hello = next(r for r in ours_t if r["kbcp.frame.type"] == ["HELLO"])
    assert hello["kbcp.unknown_key"] == ["compression"] and hello["kbcp.hello.model"] == ["kbc7"]
    ping = next(r for r in ours_t if "PING" in r["kbcp.frame.type"])
    assert ping["kbcp.expert.unknown_type"] and "nonce" in ping["kbcp.unknown_key"]


# ------------------------------------------------------------------ mutated messages vs the reference codec
def _ipv4(proto: int, l4: bytes) -> bytes:
    return (
        struct.pack(
            "!BBHHHBBH4s4s", 0x45, 0, 20 + len(l4), 0, 0x4000, 64, proto, 0, b"\x7f\x00\x00\x01", b"\x7f\x00\x00\x01"
        )
        + l4
    )


def _udp(payload: bytes, dport: int) -> bytes:
    return _ipv4(17, struct.pack("!HHHH", 50000, dport, 8 + len(payload), 0) + payload)


def _tcp(payload: bytes, sport: int, dport: int) -> bytes:
    return _ipv4(6, struct.pack("!HHIIBBHHH", sport, dport, 1, 1, 5 << 4, 0x18, 65535, 0, 0) + payload)


def _write_pcap(path: Path, packets: list[bytes]) -> None:
    with open(path, "wb") as f:
        f.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 101))  # LINKTYPE_RAW (IPv4)
        for i, pkt in enumerate(packets):
            f.write(struct.pack("<IIII", 1_700_000_000 + i, 0, len(pkt), len(pkt)) + pkt)


def _mutate(rng, data: bytes) -> bytes:
    b = bytearray(data)
    op = rng.randrange(4)
    if op == 0:  # flip 1..3 bits
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == 1:  # truncate
        del b[rng.randrange(1, len(b)) :]
    elif op == 2:  # overwrite a byte
        b[rng.randrange(len(b))] = rng.randrange(256)
    else:  # insert a byte
        b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
    return bytes(b)


_REJECTS = [
    "kbcp.expert.malformed",
    "kbcp.expert.header",
    "kbcp.expert.missing_field",
    "kbcp.expert.unknown_field",
    "kbcp.expert.unknown_type",
    "kbcp.expert.bad_value",
]


def test_dissector_flags_what_the_reference_codec_rejects(tmp_path):
    """Mutated datagrams and frames (fixed ports, so the dissector sees every one): no Lua
    error ever, and the dissector flags an error exactly when protocol.codec rejects."""
    import random

    from protocol import ProtocolError, codec
    from protocol.operator import decode_operator

    def reference(data: bytes) -> None:  # the data channel's codec, or the operator channel's (SPEC.md 11)
        (decode_operator if len(data) > 5 and data[5] in (3, 4) else codec.decode)(data)

    rng = random.Random(20240607)
    dport_u, dport_t = 47101, 47100  # the preferences' defaults
    bases_u = [
        _datagram(1, 5, msgpack.packb(_state_body(cmd_seq=4, cmd_rtt_ns=80_000, flags=8))),
        _datagram(
            2,
            6,
            msgpack.packb(
                {"u": [1.0, -2e5, 3e4, 0.0, 5e2], "echo_seq": 5, "echo_time_ns": 12345, "recv_time_ns": 999, "flags": 0}
            ),
        ),
        _datagram(3, 7, msgpack.packb({"rate": [0.1, -0.2, 0.0], "enable": True, "press": 2, "frame": 2})),
        _datagram(
            4,
            8,
            msgpack.packb(
                {
                    "t": 1.25,
                    "payload": [6.0, 0.1, 1.2],
                    "target": [6.0, 0.0, 1.16],
                    "frame": 1,
                    "s_wf": 0.5,
                    "deadman": False,
                    "ack_seq": 7,
                }
            ),
        ),
    ]
    bases_t = [
        _frame(b)
        for b in (
            {
                "type": "HELLO",
                "version": 1,
                "role": "controller",
                "model": "kbc7",
                "dof_names": ["theta0", "d1", "d2", "d3", "theta_w", "theta6", "theta7"],
                "command_kind": "effort",
                "rate_hz": 100.0,
                "software": "test",
            },
            {
                "type": "ACCEPT",
                "session_id": SID,
                "answers": "HELLO",
                "data_port": 47101,
                "state_rate_hz": 100.0,
                "physics_rate_hz": 1000.0,
                "u_min": [-1.0] * 5,
                "u_max": [1.0] * 5,
            },
            {
                "type": "CONFIGURE",
                "mode": "srt",
                "state_port": 40000,
                "state_rate_hz": 100.0,
                "command_timeout_s": 0.03,
                "scenario": "level-hold",
            },
            {"type": "START"},
            {"type": "STOP", "reason": "operator"},
            {"type": "HEARTBEAT", "counter": 3},
            {"type": "ERROR", "reason": "malformed", "detail": "x"},
        )
    ]
    cases = []  # (packet, codec rejects? or None: not comparable)
    for base in bases_u:
        for data in [base] + [_mutate(rng, base) for _ in range(150)]:
            try:
                reference(data)
                rejected = False
            except ProtocolError:
                rejected = True
            tagged = len(data) >= 8 and data[:4] == b"KBCP" and data[7] & 1
            cases.append((_udp(data, dport_u), None if tagged else rejected))
    for k, base in enumerate(bases_t):
        for j, data in enumerate([base] + [_mutate(rng, base) for _ in range(40)]):
            try:
                codec.decode(data)
                rejected = False
            except ProtocolError:
                rejected = True
            n = struct.unpack("!I", data[:4])[0] if len(data) >= 4 else -1
            whole = len(data) >= 5 and (n == len(data) - 4 or n > 65536) and not data[4] & 1
            # one connection each; source ports above 47100, which Wireshark's port lookup tries first
            cases.append((_tcp(data, 50000 + len(cases), dport_t), rejected if whole else None))
    cap = tmp_path / "mutated.pcap"
    _write_pcap(cap, [c[0] for c in cases])

    args = [
        TSHARK,
        "-n",
        "-X",
        f"lua_script:{LUA}",
        "-r",
        str(cap),
        "-T",
        "fields",
        "-E",
        "separator=\t",
        "-E",
        "occurrence=a",
        "-E",
        "aggregator=\x1f",
        "-e",
        "frame.number",
        "-e",
        "_ws.expert.message",
        *[a for f in _REJECTS for a in ("-e", f)],
    ]
    out = subprocess.run(args, capture_output=True, text=True, errors="replace", timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert len(lines) == len(cases)
    disagree = []
    for (pkt, rejected), line in zip(cases, lines):
        cols = line.split("\t")
        assert "Lua Error" not in cols[1], (cols[0], cols[1][:500])
        flagged = any(c for c in cols[2:])
        if rejected is not None and flagged != rejected:
            disagree.append((cols[0], "codec rejects" if rejected else "codec accepts", pkt[28:].hex()))
    import collections

    print("STATS", collections.Counter(c[1] for c in cases))
    assert not disagree, disagree[:10]
