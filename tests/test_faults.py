"""Issue 6: safe states under faults, through real processes on loopback.

Each test starts its own plant / controller / proxy and ends them however it goes
(tests/processes.py). Timing assertions carry the tolerances of this shared 2-core
machine (it stalls for 50-235 ms now and then; cyclictest sees the same stalls).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import (
    CONTROLLER,
    PLANT,
    ROOT,
    free_port,
    machine_stalls,
    plant_process,
    spawned,
    stop_with_stats,
    unexplained_misses,
    wait_for_line,
    wait_for_ticks,
)

import protocol as proto
from protocol import StateFlag

pytestmark = pytest.mark.process

KEY = "fault-test-key-0123456789abcdef"


def _summary(stdout: str) -> dict:
    lines = [l for l in stdout.splitlines() if l.startswith("SUMMARY ")]
    assert lines, stdout[-2000:]
    return json.loads(lines[-1][len("SUMMARY ") :])


def _run(tmp_path, name, *args, timeout=300):
    out = tmp_path / name
    r = subprocess.run(
        [sys.executable, "-m", "runner.cli", "--out", str(out), "--no-plots", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else None
    return r, s, out


def _commands(out) -> np.ndarray:
    rows = list(csv.DictReader(open(out / "ticks.csv")))
    return np.array([[float(r[f"u_{n}"]) for n in proto.ACTUATORS] for r in rows]), rows


def test_impaired_link_nrt_tracks_as_the_clean_run(tmp_path, crane_model):
    """Issue 6's impaired link (5% loss, 2 ms +- 1 ms delay, 1% duplication and reordering, both
    directions), NRT s1-nominal for 30 s: payload RMSE within 2x the clean run's; in fact equal,
    because lockstep with re-sends (SPEC.md section 5: every timeout / 8, answered with the same
    command) turns every loss into wall time. No safe hold, every command finite and in limits."""
    base = ["--scenario", "s1-nominal", "--mode", "nrt", "--duration", "30", "--command-timeout", "0.2"]
    r0, clean, _ = _run(tmp_path, "clean", *base)
    assert r0.returncode == 0, r0.stdout + r0.stderr
    r1, imp, out = _run(
        tmp_path, "impaired", *base, "--impair", "loss=5%,delay=2ms,jitter=1ms,dup=1%,reorder=1%,seed=11"
    )
    assert r1.returncode == 0, r1.stdout + r1.stderr
    for k in "xyzl":
        assert imp["rmse_m"][k] <= 2.0 * clean["rmse_m"][k], (k, clean["rmse_m"], imp["rmse_m"])
        assert imp["rmse_m"][k] == pytest.approx(clean["rmse_m"][k], rel=1e-9, abs=1e-12), k  # deterministic
    assert imp["ticks"] == clean["ticks"] and imp["plant_stops"] == [] and imp["sessions"][-1]["starts"] == 1
    px = imp["impairment"]
    assert px["cmd"]["lost"] > 50 and px["state"]["lost"] > 50, px  # ~5% of ~3000 each way
    assert imp["replayed_commands"] >= px["cmd"]["lost"] // 2, (imp["replayed_commands"], px)
    assert imp["plant"]["safe_holds"] == {}, imp["plant"]
    u, _ = _commands(out)
    lim = np.array(crane_model.p.act_saturation)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= lim + 1e-6)
    assert imp["nonfinite_suppressed"] == 0


def _slow_round_trips(out) -> float:
    """The share of a run's commands whose round trip (the plant's cmd_rtt) exceeded a period:
    each of them governed the period after its STATE's, a loop delay of a period or more."""
    rows = list(csv.DictReader(open(out / "ticks.csv")))
    rtt = [float(r["rtt_us"]) for r in rows if r["rtt_us"] not in ("", "nan")]
    return sum(v > 10_000.0 for v in rtt) / max(1, len(rtt))


SLOW_ROUND_TRIPS = 0.25
"""The loop delays the impaired-link claim is made for. The SMC's margin ends a little beyond one
period of loop delay (tests/test_late_commands.py, design-notes §12); on this 2-core VM the
impaired run's round trips (4 +- 2 ms of added delay, 1.3-5 ms of compute, the phase trigger's
wait) exceeded a period for 4-18% of the commands when it tracked (z 0.035-0.052 m) and for
38-86% when the machine was busy and it drifted (z 0.2-2 m, with any modifier). Beyond this
share a run measures the machine, not the link handling; such an attempt is repeated once."""


@pytest.mark.timing
def test_impaired_link_still_tracks(tmp_path, crane_model):
    """5% loss, 2 ms +- 1 ms delay, 1% duplication and reordering (both directions), SRT
    s1-nominal for 30 s: payload x, y RMSE within 2x the clean run's (z, l: see below), never a
    non-finite or out-of-limit command, and the impairments really happened and were counted;
    with 2 redundant copies of every datagram, x, y, z and l all within 2x. An attempt whose round
    trips exceeded a period for more than SLOW_ROUND_TRIPS of its commands (the machine, not the
    link, then sets the loop delay) is repeated once, and if the second is as slow the test is
    skipped, naming both; a failure within the margin fails."""
    base = ["--scenario", "s1-nominal", "--mode", "srt", "--duration", "30"]
    spec = "loss=5%,delay=2ms,jitter=1ms,dup=1%,reorder=1%,seed=11"
    lim = np.array(crane_model.p.act_saturation)
    slow = []
    for attempt in range(2):
        r0, clean, _ = _run(tmp_path, f"clean{attempt}", *base)
        assert r0.returncode == 0, r0.stdout + r0.stderr
        r1, imp, out = _run(tmp_path, f"impaired{attempt}", *base, "--impair", spec)
        assert r1.returncode == 0, r1.stdout + r1.stderr
        u, _ = _commands(out)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= lim + 1e-6)
        px = imp["impairment"]
        for leg in ("cmd", "state"):
            assert px[leg]["lost"] > 0 and px[leg]["duplicated"] > 0 and px[leg]["reordered"] > 0, px
        d = imp["datagrams"]  # the controller saw the STATE stream's damage
        assert d["lost"] > 0 and d["duplicated"] > 0 and d["reordered"] > 0, d
        pc = imp["plant"]["commands"]  # and the plant the COMMAND stream's
        assert pc["lost"] > 0 and pc["duplicated"] > 0, pc
        assert imp["nonfinite_suppressed"] == 0
        # payload position. Issue 6's 2x holds in x and y (measured 0.83-1.25x). z (the hoist,
        # through the winch loop): a lost STATE or COMMAND holds the bang-bang u2 one extra period;
        # with the acceleration observer clean z is 7.5-9.7 mm, impaired 1.2-8.8 cm over 6 runs (the
        # differenced q̇ alone diverged to 1.8-3.7 m, design-notes §10): z within 3x clean or 10 cm.
        # The cable length is the most delay-sensitive loop (the winch SMC's bang-bang u2 chatters
        # with 2-4 ms of loop delay: 1.3-6 cm against 0.5-4.6 cm clean): 2x clean or 10 cm.
        # Issue 6's 2x on every axis is asserted in NRT (test_impaired_link_nrt_tracks_as_the_clean_run)
        c, m = clean["rmse_m"], imp["rmse_m"]
        bound = {"x": 2.0 * c["x"], "y": 2.0 * c["y"], "z": max(3.0 * c["z"], 0.10), "l": max(2.0 * c["l"], 0.10)}
        over = {k: (m[k], bound[k]) for k in "xyzl" if m[k] > bound[k]}
        share = _slow_round_trips(out)
        if not over:
            break
        assert share > SLOW_ROUND_TRIPS, (over, c, m, f"slow round trips {share:.0%}")
        slow.append((share, over))
    else:
        pytest.skip(f"both attempts' round trips exceeded a period for > {SLOW_ROUND_TRIPS:.0%} of commands: {slow}")
    # with 2 redundant copies each way (SPEC.md 5, --copies 2) a datagram is lost with ~0.25%,
    # and issue 6's 2x holds in x and y (measured: misses 176 -> 10, late periods at the plant
    # 370 -> 25 per 3000); z and l within 2x clean or 6 cm (clean z 7.5-8.2 mm, copies 1.8-4.0 cm:
    # 6 cm is what 2x clean was when clean z was 3 cm, with the model's q̈)
    r2, cp, out2 = _run(tmp_path, "copies", *base, "--impair", spec, "--copies", "2")
    assert r2.returncode == 0, r2.stdout + r2.stderr
    # both copies of a command arrive with p = 0.95² = 0.9025 through 5% loss, so the plant sees a
    # repeat of ~90% of the commands sent (not of the ticks: a tick without a fresh STATE sends none);
    # 0.85 is ~10 sigma below that over 3000 commands, and a plant seeing single copies shows ~1%
    sent = cp["datagrams"]["sent"]
    assert cp["command_copies"] == 2 and cp["plant"]["commands"]["duplicated"] > 0.85 * sent, (sent, cp["plant"])
    u2, _ = _commands(out2)
    assert np.all(np.isfinite(u2)) and np.all(np.abs(u2) <= lim + 1e-6) and cp["nonfinite_suppressed"] == 0
    over = {
        k: cp["rmse_m"][k] for k in "xyzl" if cp["rmse_m"][k] > (2.0 * c[k] if k in "xy" else max(2.0 * c[k], 0.06))
    }
    if cp["deadline_misses"] >= imp["deadline_misses"] / 3:
        over["misses"] = (cp["deadline_misses"], imp["deadline_misses"])
    if over and (share := _slow_round_trips(out2)) > SLOW_ROUND_TRIPS:
        pytest.skip(f"the copies run's round trips exceeded a period for {share:.0%} of commands: {over}")
    assert not over, (over, c, cp["rmse_m"])


@pytest.mark.timing
def test_controller_stall_in_srt_brakes_and_still_tracks(tmp_path, crane_model):
    """The controller process stopped (SIGSTOP) for 0.3 s in an SRT s1-nominal run, as when the
    host deschedules its CPU alone: the plant brakes after [safety] stale_brake_s instead of
    holding the last sliding-mode command, stays RUNNING, and the controller's first command
    releases it; no safe hold, and the payload RMSE stays near a clean run's (measured on this
    machine: clean x 0.037, y 0.037, z 0.031, l 0.0042 m; 0.25 s stall with the last command
    held: x 0.155, z 0.147, l 0.156 m; braked, 0.25-0.4 s: x 0.039, l 0.0043-0.005 m)."""
    out = tmp_path / "stall"
    args = [
        sys.executable,
        "-m",
        "runner.cli",
        "--out",
        str(out),
        "--no-plots",
        "--scenario",
        "s1-nominal",
        "--mode",
        "srt",
        "--duration",
        "30",
    ]
    pids: dict = {}
    with spawned(args, tmp_path / "run.log") as run:
        try:
            end = time.monotonic() + 120
            while not (out / "pids.json").exists() or not (out / "controller.log").exists():
                assert run.poll() is None and time.monotonic() < end, (tmp_path / "run.log").read_text()[-2000:]
                time.sleep(0.05)
            pids = json.loads((out / "pids.json").read_text())
            wait_for_ticks(out / "controller.log", 1500, 90)  # 15 s into the run
            os.kill(pids["controller"], signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(pids["controller"], signal.SIGCONT)
            stdout, _ = run.communicate(timeout=120)
        finally:
            for pid in pids.values():  # ours: never leave one stopped or orphaned
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
    assert run.returncode == 0, stdout[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"]["stale_brakes"] >= 1 and s["plant"]["safe_holds"] == {} and s["plant_stops"] == [], s["plant"]
    assert "stale-command brake" in (out / "plant.log").read_text()
    for k, bound in (("x", 0.06), ("y", 0.06), ("z", 0.05), ("l", 0.012)):
        assert s["rmse_m"][k] <= bound, (k, s["rmse_m"])
    u, rows = _commands(out)
    lim = np.array(crane_model.p.act_saturation)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= lim + 1e-6)
    # the controller's first state after the gap shows the brake (SAFE_HOLD with RUNNING)
    t = np.array([float(x["t"]) for x in rows])
    flags = np.array([int(x["flags"]) for x in rows])
    gap = int(np.argmax(np.diff(t)))
    assert np.diff(t)[gap] >= 0.25, np.diff(t)[gap]
    f = flags[gap + 1]
    assert f & StateFlag.SAFE_HOLD and f & StateFlag.RUNNING, StateFlag(int(f))
    assert not (flags[-100:] & StateFlag.SAFE_HOLD).any()  # released, and the run went on


@pytest.mark.timing
def test_command_blackout_safe_hold_then_new_start(tmp_path):
    """A command blackout longer than the plant's timeout (1.2 s vs 0.5 s): the plant enters
    safe hold within timeout + 1 period (+ this machine's slack), reports it (STOP
    command_timeout), stays held until a new START (the controller's, 1 s later), and the
    controller reports the loss."""
    r, s, out = _run(
        tmp_path,
        "blackout",
        "--scenario",
        "level-hold",
        "--mode",
        "srt",
        "--duration",
        "8",
        "--command-timeout",
        "0.5",
        "--impair",
        "cmd:blackout=3s+1.2s",
        "--recover",
        "10",
    )
    assert r.returncode == 0, r.stdout + r.stderr
    # Known open bug (closing note, stop 8): the stack may return non-finite results during the
    # blackout (the plant holds the last command for 0.5 s) or after the new START; the controller
    # then STOPs after 5 in a row and re-handshakes (one more recovery, a new session). The
    # safety properties asserted here hold on either path.
    assert "command_timeout" in s["plant_stops"], s["plant_stops"]
    assert s["plant"]["safe_holds"].get("command_timeout", 0) >= 1, s["plant"]
    assert s["recoveries"] >= 1 and any(x["starts"] >= 2 for x in s["sessions"]), s["sessions"]
    assert "plant stopped the session: command_timeout" in (out / "controller.log").read_text()
    plant_log = (out / "plant.log").read_text()
    hold = [l for l in plant_log.splitlines() if "SAFE HOLD" in l]
    assert hold and all("command_timeout" in h for h in hold), hold
    # "last valid command X s ago": the blackout began right after that command
    ago = float(hold[0].split("last valid command ")[1].split()[0])
    assert 0.5 <= ago <= 0.5 + 0.01 + 0.25, hold[0]  # timeout + 1 period (+ this machine's stalls)
    assert plant_log.count("START (SRT") >= 2  # released only by a new START
    _, rows = _commands(out)
    t = np.array([float(x["t"]) for x in rows])
    held = np.array([int(x["flags"]) & StateFlag.SAFE_HOLD != 0 for x in rows])
    running = np.array([int(x["flags"]) & StateFlag.RUNNING != 0 for x in rows])
    # the controller stopped ticking during the hold; its first tick after the new START sees
    # the brakes still on (released by its first COMMAND), and the run then continues
    gap = np.argmax(np.diff(t) > 0.5)
    assert np.diff(t)[gap] >= 0.9 and held[gap + 1] and running[gap + 1], (t[gap], t[gap + 1])
    assert running[-50:].all() and not held[-50:].any()  # and the run ends commanding again


def test_controller_killed_and_restarted_gets_a_new_session(tmp_path):
    """kill -9 the controller mid-run, start another: a new session (new id) is negotiated, and
    the plant rejects, and counts, every COMMAND of the old session sent after the restart."""
    with plant_process("--key", KEY) as (plant, ports, plant_log):
        args = [
            *CONTROLLER,
            "--plant",
            f"127.0.0.1:{ports['session_port']}",
            "--mode",
            "srt",
            "--scenario",
            "level-hold",
            "--key",
            KEY,
            "--command-timeout",
            "0.5",
        ]
        log1 = tmp_path / "c1.log"
        with spawned([*args, "--duration", "60"], log1) as c1:
            old = int(wait_for_line(log1, "session 0x", 60).split("session ")[1].split()[0], 16)
            wait_for_ticks(log1, 202, 30)  # ~2 s of commanding
            c1.send_signal(signal.SIGKILL)
            c1.wait(5)
        log2 = tmp_path / "c2.log"
        with spawned([*args, "--duration", "4"], log2) as c2:
            new = int(wait_for_line(log2, "session 0x", 60).split("session ")[1].split()[0], 16)
            wait_for_ticks(log2, 102, 30)
            # the old session's COMMANDs (right key, right format, fresh sequence numbers)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            n = 300
            for k in range(n):
                cmd = proto.Command(old, 10**6 + k, time.monotonic_ns(), (0.0, 5e5, 0.0, 0.0, 0.0), 10**6, 0, 0, 0)
                sock.sendto(proto.encode(cmd, KEY.encode()), ("127.0.0.1", ports["data_port"]))
                time.sleep(0.002)
            sock.close()
            out2, _ = c2.communicate(timeout=60)
        assert c2.returncode == 0
        s2 = _summary(out2)
        stats = stop_with_stats(plant)
    assert new != old
    assert stats["sessions"] == 2
    assert stats["commands"]["rejected_by_reason"].get("bad_session") == n, stats["commands"]
    assert s2["sessions"][0]["commands"] > 300 and s2["plant_stops"] == []


@pytest.mark.timing
def test_plant_killed_and_restarted_controller_rehandshakes(tmp_path):
    """kill -9 the plant mid-run: the controller notices within its timeout, stops commanding,
    and re-handshakes (new session) when a plant is back on the same address."""
    sport, dport = free_port(socket.SOCK_STREAM), free_port()
    pargs = [*PLANT, "--port", str(sport), "--data-port", str(dport), "--key", KEY]
    clog = tmp_path / "c.log"
    with spawned(pargs, tmp_path / "p1.log") as p1:
        assert p1.stdout.readline().startswith("LISTENING")
        with spawned(
            [
                *CONTROLLER,
                "--plant",
                f"127.0.0.1:{sport}",
                "--mode",
                "srt",
                "--scenario",
                "level-hold",
                "--key",
                KEY,
                "--command-timeout",
                "0.5",
                "--duration",
                "8",
                "--recover",
                "30",
            ],
            clog,
        ) as c:
            wait_for_ticks(clog, 302, 60)
            t_kill = time.monotonic()
            p1.send_signal(signal.SIGKILL)
            p1.wait(5)
            time.sleep(1.5)
            with spawned(pargs, tmp_path / "p2.log") as p2:
                assert p2.stdout.readline().startswith("LISTENING")
                out, _ = c.communicate(timeout=120)
                stats = stop_with_stats(p2)
    assert c.returncode == 0, out[-2000:] + clog.read_text()[-3000:]
    s = _summary(out)
    first, second = s["sessions"][0], s["sessions"][1]
    ended = s["t_wall0_monotonic"] + first["ended_s"]
    last_cmd = s["t_wall0_monotonic"] + first["last_command_s"]
    assert ended - t_kill <= 0.5 + 0.25, (ended - t_kill, first)  # noticed within its timeout
    assert last_cmd <= ended and last_cmd - t_kill <= 0.25  # and stopped commanding
    assert first["session_id"] != second["session_id"]
    assert second["commands"] > 100 and stats["commands_applied"] == second["commands"] - stats["commands"]["lost"]
    assert s["recoveries"] == 1 and "re-handshake done" in clog.read_text()


def _flood_run(tmp: Path) -> tuple[dict, dict, dict, list, list]:
    """One SRT 100 Hz run with crane-flood at both data ports: (summary, plant stats, flood
    report, unexplained misses, machine stalls)."""
    sport = free_port()
    with (
        plant_process("--key", KEY, "--cpu", "1", "--rt-priority", "70") as (plant, ports, _),
        machine_stalls(25, tmp) as stall_list,
    ):
        clog = tmp / "c.log"
        with spawned(
            [
                *CONTROLLER,
                "--plant",
                f"127.0.0.1:{ports['session_port']}",
                "--mode",
                "srt",
                "--scenario",
                "level-hold",
                "--key",
                KEY,
                "--command-timeout",
                "0.5",
                "--duration",
                "14",
                "--cpu",
                "0",
                "--state-port",
                str(sport),
                "--out",
                str(tmp / "run"),
            ],
            clog,
        ) as c:
            sid = wait_for_line(clog, "session 0x", 60).split("session ")[1].split()[0]
            wait_for_ticks(clog, 202, 60)
            fl = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "impair.flood",
                    "--plant",
                    f"127.0.0.1:{ports['data_port']}",
                    "--controller",
                    f"127.0.0.1:{sport}",
                    "--session-id",
                    sid,
                    "--key",
                    KEY,
                    "--count",
                    "10000",
                    "--rate",
                    "2000",
                    "--max-seconds",
                    "8",
                    "--seed",
                    "5",
                    "--idle",
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert fl.returncode == 0, fl.stderr
            flood = json.loads(fl.stdout.split("SENT ", 1)[1])
            out, _ = c.communicate(timeout=60)
        assert c.returncode == 0, clog.read_text()[-3000:]
        stats = stop_with_stats(plant)
        st = stall_list()
    return _summary(out), stats, flood, unexplained_misses(tmp / "run" / "misses.csv", st), st


@pytest.mark.timing
def test_flood_of_malformed_and_spoofed_datagrams(tmp_path):
    """10^4 malformed/spoofed datagrams (crane-flood, impair/flood.py) at the plant's and the
    controller's data ports during an SRT 100 Hz run, both deployed as crane-run deploys them
    (plant on CPU 1 at SCHED_FIFO 70, controller on CPU 0 at 80): every one rejected and
    counted by reason on the side that got it, neither process crashes, and the legitimate
    stream misses no deadline that a machine stall does not explain (an independent
    SCHED_FIFO sleeper per CPU logs the stalls).

    The flooder runs at SCHED_IDLE: on one machine it stands in for an attacker whose CPU
    is not ours. A receiver rejects a hostile datagram in 2-6 us (bench/bench_protocol.py;
    the plant's drain per period: p99 0.13 ms, max 0.23 ms under this flood). Measured
    here: zero unexplained misses in 41 of 43 runs; the others had one stale STATE each,
    one of them after a 12 ms physics step of the plant (p50 1.6 ms) while the
    controller's compute on the other CPU ran 4.5x its p50 too: this VM running slow,
    below the probe's stall threshold. So a run with an
    unexplained miss is repeated once; a flood that costs deadlines costs them every time."""
    for attempt in range(2):
        tmp = tmp_path / f"a{attempt}"
        tmp.mkdir()
        s, stats, flood, unexplained, st = _flood_run(tmp)
        sent = flood["sent"]
        assert flood["total"] == 10_000, flood  # 5 s at 2000/s, well inside the 8 s bound
        rej_p = stats["commands"]["rejected_by_reason"]
        rej_c = s["rejected_by_reason"]
        # the legitimate stream may add a few of its own (stale_echo: a COMMAND answering a pre-START state)
        legit = ("stale", "stale_echo")
        assert {k: v for k, v in rej_p.items() if k not in legit} == sent["plant"], (rej_p, sent["plant"])
        assert sum(v for k, v in rej_p.items() if k in legit) <= 5, rej_p
        assert {k: v for k, v in rej_c.items() if k not in legit} == sent["controller"], (rej_c, sent["controller"])
        assert stats["commands"]["received"] >= 1300 and s["datagrams"]["received"] >= 1300  # the real stream
        assert s["ticks"] >= 1300 and s["plant_stops"] == []
        if not unexplained:
            return
        first = (unexplained, st)
    pytest.fail(f"misses no machine stall explains in both runs: {first} then {(unexplained, st)}")


def _hrt_run_with_stall(tmp: Path, attempt: int):
    """One HRT run, a 60 ms stall forced into the controller's tick at plant time 2 s, with the
    machine-stall probe watching: (summary, return code, plant stats, plant log, stalls, start time)."""
    # HRT is deployed with both sides real-time: the plant at SCHED_FIFO 70 (below the controller's
    # 80 and the probe's 90), so that other work on this machine does not delay its STATEs
    with (
        plant_process("--key", KEY, "--rt-priority", "70") as (plant, ports, plant_log),
        machine_stalls(40, tmp, threshold_s=0.002) as stalls,
    ):  # HRT's budget is a few ms
        t0 = time.monotonic()
        r = subprocess.run(
            [
                sys.executable,
                str(ROOT / "tests" / "stalling_controller.py"),
                "--stall-at",
                "2.0",
                "--stall-ms",
                "60",
                "--plant",
                f"127.0.0.1:{ports['session_port']}",
                "--mode",
                "hrt",
                "--scenario",
                "level-hold",
                "--key",
                KEY,
                "--duration",
                "10",
                "--out",
                str(tmp / f"hrt{attempt}"),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        time.sleep(0.3)
        stats = stop_with_stats(plant)
        found = stalls()
    return _summary(r.stdout), r.returncode, stats, plant_log.read_text(), found, t0


@pytest.mark.timing
def test_hrt_forced_deadline_miss_puts_both_sides_in_safe_state(tmp_path):
    """HRT, a 60 ms stall injected into one controller tick: the plant goes to safe hold
    (deadline_miss) and the controller sends STOP and stops commanding (protocol/SPEC.md 5).

    HRT on this shared VM can also fault on a stall of the machine before the injected one;
    such a run is repeated (at most three times) only if the stall probe saw a machine stall
    (a 1 ms nap over 2 ms late) in it.
    A fault before the injection with no machine stall seen fails the test (it was our bug
    once: a busy wait at SCHED_FIFO after START starved the plant). Four runs in a row, each
    faulted early and each fault explained by the probe's stalls, skip the test with the
    evidence: that machine cannot hold a 100 Hz HRT loop, whatever the code (2026-12-20: stalls
    of 3-4 ms every 15-250 ms; the code CI had passed this test on failed it the same way there)."""
    for attempt in range(4):
        s, rc, stats, log_text, stalls, t0 = _hrt_run_with_stall(tmp_path, attempt)
        fault = s["hrt_fault"] or ""
        # the forced stall is in the first tick at plant time >= 2.0 s (misses.csv has plant time;
        # the fault's own time counts from the run's first tick, whenever the plant's clock started)
        misses = tmp_path / f"hrt{attempt}" / "misses.csv"
        rows = list(csv.DictReader(open(misses))) if misses.exists() else []
        injected = fault.startswith("long_compute") and any(
            r["cause"] == "long_compute" and float(r["t_sim"]) >= 2.0 for r in rows
        )
        if injected:
            break
        own = unexplained_misses(misses, stalls) if misses.exists() and fault else []
        assert stalls and not own, (
            f"HRT faulted before the injected stall, no machine stall explains it: "
            f"{s}, {own}, stalls {stalls[:5]}\n{log_text[-1500:]}"
        )
    else:
        pytest.skip(f"4 HRT runs in a row faulted early, each explained by machine stalls: {stalls[:5]}")
    assert rc == 1 and "HRT deadline miss" in s["error"], s
    # the plant is in its safe state whichever side saw the miss first (its own missed period,
    # or the controller's STOP; on a stall of this machine also its command timeout)
    assert stats["safe_holds"] or "STOP from controller deadline_miss" in log_text, (stats, log_text[-1500:])
    first = s["sessions"][0]
    assert first["last_command_s"] <= first["ended_s"] and s["sim_time_s"] < 9.0
