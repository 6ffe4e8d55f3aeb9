"""crane-operator (operator_console/, SPEC.md section 11) driving the 9-DOF stack: the key map, the
script reader, and a recorded session end to end: plant (kbc9, sea state 6) and controller (SRT,
the 9-DOF stack with [ninedof] source = "live", --operator) as processes, the console fed a scripted
key sequence. The payload target follows the keys, the frame button starts the world-frame ramp, a
spoofed datagram is refused and counted, and the dead man stops the target when the console ends."""

from __future__ import annotations

import csv
import json
import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from processes import CONTROLLER, ROOT, free_port, plant_process, spawned, wait_for_ticks

from operator_console.__main__ import read_script
from operator_console.keymap import Controls
from protocol.operator import OperatorInput, encode_operator
from rt_controller.operator_rate import RecordedRate

KEY = "operator-console-test-key"


@pytest.mark.unit
def test_the_keys_step_clamp_stop_and_toggle():
    c = Controls(step=0.05, max_rate=0.1)
    for k in ("d", "d", "d", "w", "r", "x"):  # x: not a key
        c.key(k)
    assert c.rate == [0.1, -0.05, 0.05]  # clamped at max_rate
    c.key("space")
    assert c.rate == [0.0, 0.0, 0.0]
    c.key("m")
    assert (c.press, c.frame) == (1, 2)
    c.key("m")
    assert (c.press, c.frame) == (2, 1)
    c.key("e")
    assert not c.enable
    c.sticks(0.05, -1.0, 0.5)  # x inside the deadzone; stick up = +y on the pad = towards the bow (-y deck)
    assert c.rate[0] == 0.0 and math.isclose(c.rate[1], 0.1) and 0.0 < c.rate[2] < 0.05


@pytest.mark.unit
def test_a_bad_script_names_its_line(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("t,key\n0.5,d\nsoon,d\n")
    with pytest.raises(ValueError, match=r"s\.csv, line 3: t must be a number"):
        read_script(p)
    p.write_text("time,key\n")
    with pytest.raises(ValueError, match="expected a header with t, key"):
        read_script(p)


@pytest.mark.process
@pytest.mark.slow
def test_a_recorded_session_drives_the_crane(tmp_path):
    text = (ROOT / "configs" / "controller-kbc9.toml").read_text()
    assert 'source = "automated"' in text
    cfg = tmp_path / "live.toml"
    cfg.write_text(text.replace('source = "automated"', 'source = "live"'))
    script = tmp_path / "keys.csv"
    script.write_text("t,key\n0.5,d\n0.5,d\n4.5,space\n5.0,m\n6.0,r\n8.0,space\n9.0,q\n")
    op_port = free_port()
    out = tmp_path / "run"
    with plant_process("--model", "kbc9", key=KEY) as (_plant, ports, _err):
        args = CONTROLLER + ["--model", "kbc9", "--plant", f"127.0.0.1:{ports['session_port']}", "--mode", "srt"]
        args += ["--scenario", "kbc9-automated", "--duration", "15", "--config", str(cfg), "--key", KEY]
        args += ["--operator", f"127.0.0.1:{op_port}", "--out", str(out)]
        log = tmp_path / "controller.log"
        with spawned(args, log, stdout=subprocess.DEVNULL) as ctrl:
            wait_for_ticks(log, 50, 60.0)
            # a spoofed console (wrong key) first: refused and counted, never bound
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                fake = OperatorInput(0xBAD, 1, time.monotonic_ns(), (0.5, 0.5, 0.5), True)
                s.sendto(encode_operator(fake, b"not-the-key"), ("127.0.0.1", op_port))
            t_console = time.monotonic()
            r = subprocess.run(
                [sys.executable, "-m", "operator_console", "--controller", f"127.0.0.1:{op_port}", "--key", KEY]
                + ["--script", str(script), "--record", str(tmp_path / "session.csv")]
                + ["--status-log", str(tmp_path / "status.jsonl")],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
            console_s = time.monotonic() - t_console
            ctrl.wait(timeout=60)
            text = log.read_text()
            # on sea state 6 the world frame near the rope's shortest (l8 1.5 -> 1.0 m) swings the load
            # past [loop] swing_fault_rad (0.8 rad; 0.92 rad without the fault) by 11-15 s: that fault,
            # STOP and safe hold, may end the run after the session (README "A load swung out of control")
            swung = "FAULT a pendulum angle" in text
            assert ctrl.returncode == 0 or swung, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert not swung or s.get("error", "").startswith("a pendulum angle"), s.get("error")
    op = s["operator"]
    assert op["received"] >= 0.8 * 50 * 9.0 and op["rejected_by_reason"] == {"bad_tag": 1}, op
    assert op["status_sent"] > 100, op
    rows = list(csv.DictReader(open(out / "ticks.csv")))
    t = np.array([float(x["t"]) for x in rows])
    dx = np.array([float(x["desired_x"]) for x in rows])
    dz = np.array([float(x["desired_z"]) for x in rows])
    swf = np.array([float(x["s_wf"]) for x in rows])
    # the console started about 0.5 s into the run (50 ticks); its keys in run time, roughly
    k0 = int(np.argmax(np.abs(dx - dx[0]) > 1e-6))  # the first tick the target moved: the first 'd'
    t0 = t[k0] - 0.5
    at = lambda ts: int(np.searchsorted(t, t0 + ts))
    assert abs((dx[at(4.6)] - dx[k0]) - 0.4) < 0.08, (dx[at(4.6)], dx[k0])  # 0.1 m/s for 4 s
    assert abs((dz[at(8.2)] - dz[at(5.9)]) - 0.1) < 0.03, (dz[at(8.2)], dz[at(5.9)])  # 0.05 m/s for 2 s
    assert swf[at(4.9)] == 0.0 and swf[at(8.9)] > 0.5  # the press at 5 s: S_WF ramps over 5 s
    end = at(console_s + 1.0)  # a second after the console ended: the dead man holds the target
    # (at least 0.3 s of it: the swing fault may end the run at 12-13 s, the console's end + 2.5 s)
    assert end < len(t) - 30 and np.ptp(dx[end:]) < 1e-9 and np.ptp(dz[end:]) < 1e-9
    payload_x = np.array([float(x["payload_x"]) for x in rows])
    assert abs(payload_x[at(7.0)] - dx[at(7.0)]) < 0.15  # the crane carried the payload along
    status = [json.loads(x) for x in open(tmp_path / "status.jsonl")]
    assert len(status) > 50 and status[-1]["frame"] == 2 and status[0]["frame"] == 1
    assert all(b["ack_seq"] >= a["ack_seq"] for a, b in zip(status, status[1:], strict=False))
    replay = RecordedRate(tmp_path / "session.csv")
    assert np.allclose(replay.rate(2.0), [0.1, 0.0, 0.0]) and np.allclose(replay.rate(7.0), [0.0, 0.0, 0.05])
