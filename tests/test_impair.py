"""The impairment spec and the sans-I/O impairer (issue 6): parsing, errors, statistics, seeding;
the hostile-datagram generator and flood of crane-flood."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
from processes import ROOT

import protocol as proto
from impair import Impairer, ImpairSpecError, parse


def test_parse_the_issue_example():
    s = parse("loss=5%,delay=2ms,jitter=1ms,dup=1%,reorder=1%,corrupt=0.1%")
    for d in (s.cmd, s.state):
        assert (d.loss, d.delay, d.jitter, d.dup, d.reorder) == pytest.approx((0.05, 0.002, 0.001, 0.01, 0.01))
        assert d.corrupt == pytest.approx(0.001)
    assert s.seed == 1


def test_directions_blackouts_units_and_seed():
    s = parse("cmd:blackout=20s+1.5s, cmd:blackout=40+500ms, state:delay=250us, loss=0.1, seed=9")
    assert s.cmd.blackouts == ((20.0, 1.5), (40.0, 0.5)) and s.state.blackouts == ()
    assert s.state.delay == pytest.approx(250e-6) and s.cmd.delay == 0.0
    assert s.cmd.loss == s.state.loss == pytest.approx(0.1) and s.seed == 9
    assert parse("").cmd.clean


@pytest.mark.parametrize(
    "text, words",
    [
        ("loss=5", "probability must lie"),
        ("loss=abc", "probability"),
        ("delay=2 hours", "time"),
        ("wobble=1", "unknown key 'wobble'"),
        ("up:loss=1%", "direction must be cmd or state"),
        ("blackout=20s", "START+LENGTH"),
        ("loss", "KEY=VALUE"),
        ("cmd:seed=3", "seed is global"),
    ],
)
def test_bad_items_name_the_item(text, words):
    with pytest.raises(ImpairSpecError) as e:
        parse(text)
    assert words in str(e.value) and repr(text.split(",")[0].strip()) in str(e.value)


def _run(spec: str, n: int = 20000, direction: str = "cmd", gap: float = 0.01):
    imp = Impairer(parse(spec).direction(direction), parse(spec).seed, direction)
    out = []
    for k in range(n):
        out += [(at, k, data) for at, data in imp.process(k * gap, bytes([k % 256]) * 40)]
    return imp, out


def test_rates_match_the_spec_within_sampling_error():
    n = 20000
    imp, out = _run("loss=5%,dup=1%,reorder=1%,corrupt=2%", n)
    c = imp.counts
    # binomial 4-sigma bounds: a real error in the decision logic falls outside them
    for key, p in (("lost", 0.05), ("duplicated", 0.01 * 0.95), ("reordered", 0.01 * 0.95), ("corrupted", 0.02 * 0.95)):
        sigma = (n * p * (1 - p)) ** 0.5
        assert abs(c[key] - n * p) < 4 * sigma + 1, (key, c[key], n * p)
    assert c["out"] == n - c["lost"] + c["duplicated"]
    changed = sum(1 for _, k, d in out if d != bytes([k % 256]) * 40)
    assert c["corrupted"] <= changed <= c["corrupted"] + c["duplicated"]  # a corrupted datagram may be duplicated
    # reordering really reorders: a held datagram is delivered after its successor
    delivered = [k for _, k, _ in sorted(out)]
    inversions = sum(1 for a, b in zip(delivered, delivered[1:]) if b < a)
    assert inversions >= 0.8 * c["reordered"]


def test_delay_and_jitter_bounds():
    imp, out = _run("delay=2ms,jitter=1ms", 5000)
    lat = [at - k * 0.01 for at, k, _ in out]
    assert min(lat) >= 0.001 - 1e-12 and max(lat) <= 0.003 + 1e-12
    assert abs(sum(lat) / len(lat) - 0.002) < 5e-5


def test_blackout_counts_from_the_first_datagram():
    imp, out = _run("cmd:blackout=1s+0.5s", 300, gap=0.01)
    times = [k * 0.01 for _, k, _ in out]
    assert imp.counts["blackout"] == 50
    assert not any(1.0 <= t < 1.5 - 1e-9 for t in times) and len(out) == 250
    imp2, out2 = _run("cmd:blackout=1s+0.5s", 300, direction="state")  # the other direction is untouched
    assert len(out2) == 300


def test_same_seed_same_decisions_other_seed_different():
    a = _run("loss=10%,dup=5%,seed=3", 2000)[1]
    b = _run("loss=10%,dup=5%,seed=3", 2000)[1]
    c = _run("loss=10%,dup=5%,seed=4", 2000)[1]
    assert a == b and a != c


@pytest.mark.process
@pytest.mark.timing
def test_proxy_process_keeps_the_delay(tmp_path):
    """crane-impair on loopback: 'delay=2ms,jitter=1ms' is delivered as 1-3 ms (timer
    precision ~0.1 ms; the 1 ms timers of an event loop would shift it by up to 1 ms). The upper
    bounds widen by how much later than usual this machine's own 3 ms sleeps woke in the same
    minutes (interleaved with the datagrams): a KVM vCPU's wake-ups were 0.3-0.8 ms late in slow
    hours, which says nothing about the proxy's timers."""
    import json
    import socket
    import struct
    import subprocess
    import sys
    import time

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(2.0)
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "impair",
            "--spec",
            "delay=2ms,jitter=1ms,seed=2",
            "--to-plant",
            f"127.0.0.1:{sink.getsockname()[1]}",
            "--to-controller",
            "127.0.0.1:9",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        ports = json.loads(p.stdout.readline().split(" ", 1)[1])
        src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        lat, late = [], []
        for k in range(300):
            src.sendto(struct.pack("!d", time.monotonic()), ("127.0.0.1", ports["cmd_port"]))
            (sent,) = struct.unpack("!d", sink.recv(64))
            lat.append(time.monotonic() - sent)
            t0 = time.monotonic()
            time.sleep(0.003)
            late.append(time.monotonic() - t0 - 0.003)  # the same-run baseline: a kernel sleep's overshoot
    finally:
        p.terminate()
        out, _ = p.communicate(timeout=10)
    lat, late = sorted(lat), sorted(late)
    med = lat[len(lat) // 2]
    slow_med = max(0.0, late[len(late) // 2] - 0.0001)  # beyond a quiet machine's ~0.1 ms
    slow_p95 = max(0.0, late[int(0.95 * len(late))] - 0.0002)
    assert 0.0017 <= med <= 0.0025 + slow_med, (med, slow_med)  # mean of U(1, 3 ms) = 2 ms (+ loopback, wake-up)
    p95 = lat[int(0.95 * len(lat))]
    assert lat[3] >= 0.00095 and p95 <= 0.0034 + slow_p95, (lat[3], p95, slow_p95)
    stats = json.loads(out.split("STATS ", 1)[1])
    assert stats["cmd"]["in"] == 300 and stats["cmd"]["out"] == 300


# ---------------------------------------------------------------- crane-flood (impair/flood.py)


def test_every_hostile_kind_is_rejected_under_its_own_reason():
    """Each kind crane-flood makes is refused by a receiver of the live session, with the
    Reason it is named after, against a plant (COMMAND stream) and a controller (STATE stream)."""
    from impair.flood import KINDS, HostileDatagrams
    from protocol.datachannel import DataReceiver
    from protocol.models import MODELS

    key, sid = b"flood-test-key", 0x5EED1
    gen = HostileDatagrams(sid, key, dof=7, seed=3)
    for target, expect in (("plant", proto.Command), ("controller", proto.State)):
        rx = DataReceiver(expect, MODELS["kbc7"], sid, key)
        for kind in KINDS:
            for _ in range(50):
                assert rx.receive(gen.make(kind, target)) is None, (target, kind)
        assert dict(rx.stats.rejected) == {k: 50 for k in KINDS}, (target, rx.stats.rejected)
        # the spoofed kinds are well formed otherwise: with the right key and session they would pass
        ok = HostileDatagrams(sid, key, dof=7)._message(target, sid)
        assert rx.receive(proto.encode(ok, key)) is not None


@pytest.mark.process
def test_flood_is_bounded_in_count_and_reaches_its_targets():
    from impair.flood import HostileDatagrams, flood

    socks = {}
    for name in ("plant", "controller"):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.settimeout(0.5)
        socks[name] = s
    try:
        res = flood(HostileDatagrams(7, b"k"), {n: s.getsockname() for n, s in socks.items()}, 300, 20000.0, 5.0)
        assert res["total"] == 300 and sum(sum(v.values()) for v in res["sent"].values()) == 300
        assert res["sent"]["plant"] == res["sent"]["controller"] == {k: 25 for k in res["sent"]["plant"]}
        for name, s in socks.items():
            got = 0
            try:
                while got < 150:
                    s.recv(65536)
                    got += 1
            except TimeoutError:
                pass
            assert got == 150, name
    finally:
        for s in socks.values():
            s.close()


@pytest.mark.parametrize(
    "args, says",
    [
        (["--plant", "10.1.2.3:5000"], "not loopback"),
        (["--plant", "127.0.0.1:5000", "--kinds", "bad_magic,nonsense"], "unknown kind 'nonsense'"),
        ([], "give --plant and/or --controller"),
    ],
)
@pytest.mark.process
def test_flood_cli_refuses_what_it_should(args, says):
    r = subprocess.run(
        [sys.executable, "-m", "impair.flood", "--session-id", "0x1", "--key", "k", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2 and says in r.stderr, r.stderr
