"""docker-compose.yml: its structure, its two command lines as host processes, and (podman,
scripts/compose-test.sh) the file for real: the image built offline, plant and controller as two
containers on the compose network, against the same commands on the host in the same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml
from processes import ROOT, free_port, spawned

from rt_controller.link import local_address_for

pytestmark = pytest.mark.process

COMPOSE = ROOT / "docker-compose.yml"


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_structure():
    c = _compose()
    assert set(c["services"]) == {"plant", "controller"}
    net = set(c["networks"])
    assert net and all(c["networks"][n].get("driver", "bridge") == "bridge" for n in net)  # user-defined network
    for name, svc in c["services"].items():
        assert set(svc["networks"]) <= net and svc["networks"]
        assert "SYS_NICE" in svc["cap_add"], name
        assert svc["ulimits"]["rtprio"] >= 80 and svc["ulimits"]["memlock"] == -1, name
        assert "kbc_key" in svc["secrets"], name
    assert c["services"]["controller"]["image"] == c["services"]["plant"]["image"]  # one image
    assert "build" in c["services"]["plant"]
    assert "IPC_LOCK" in c["services"]["controller"]["cap_add"]  # mlockall


def _local(cmd: list[str], subs: dict) -> list[str]:
    """A service's command line for this host: console script -> module, container paths and names replaced."""
    exe = {"crane-plant": "plant_server", "crane-controller": "rt_controller"}[cmd[0]]
    out = [sys.executable, "-m", exe]
    for a in cmd[1:]:
        for k, v in subs.items():
            a = a.replace(k, v)
        out.append(a)
    return out


def test_compose_commands_run_here(tmp_path):
    """The two services' command lines, host names/ports/paths substituted, as two processes."""
    c = _compose()
    p_cmd, c_cmd = c["services"]["plant"]["command"], c["services"]["controller"]["command"]
    ports = {a: p_cmd[p_cmd.index(a) + 1] for a in ("--port", "--data-port")}
    key = tmp_path / "kbc.key"
    key.write_text("compose-test-secret\n")
    sp, dp = free_port(__import__("socket").SOCK_STREAM), free_port()
    subs = {
        "0.0.0.0": "127.0.0.1",
        "/run/secrets/kbc_key": str(key),
        "/runs/latest": str(tmp_path / "run"),
        f"plant:{ports['--port']}": f"127.0.0.1:{sp}",
    }
    plant = _local(p_cmd, subs)
    plant[plant.index("--port") + 1], plant[plant.index("--data-port") + 1] = str(sp), str(dp)
    ctrl = _local(c_cmd, subs) + ["--duration", "3", "--scenario", "level-hold"]
    with spawned(plant, tmp_path / "plant.log") as p:
        assert p.stdout.readline().startswith("LISTENING"), (tmp_path / "plant.log").read_text()
        r = subprocess.run(ctrl, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["ticks"] >= 250 and s["mode"] == "srt" and s["datagrams"]["rejected"] == 0


def test_state_socket_binds_where_the_plant_is_reached():
    """The controller bound its STATE socket to the plant's host name itself: fine on loopback,
    EADDRNOTAVAIL in a container (``plant`` is the other container's address); found by the
    first container run. It binds the local address that routes to the plant."""
    assert local_address_for("127.0.0.1") == "127.0.0.1"
    assert local_address_for("localhost") == "127.0.0.1"
    assert local_address_for("no-such-plant.invalid") == "0.0.0.0"  # not resolvable (yet): the wildcard


# the container run's RMSE against the host's (same commands, same run). SRT is paced by the wall
# clock, so two runs differ: here (20 s, a quiet machine) x, y, z within 2-32 %, l within 5 %,
# but a stall of the shared CI machine is an impaired link for one of the two runs (once: container
# y 0.061 against the host's 0.030 m, z 0.036 against 0.009 m, every tick made or counted skipped).
# So the bounds are the impaired-link test's (tests/test_faults.py), either way: x, y within 2x + 5
# mm, z within 3x or 10 cm, the cable length (whose bang-bang winch loop chatters with the loop's
# timing) within 2x or 10 cm
SRT_RMSE_TOL = {"x": (2.0, 0.0, 0.005), "y": (2.0, 0.0, 0.005), "z": (3.0, 0.10, 0.0), "l": (2.0, 0.10, 0.0)}
DURATION_S, ECHO_S = 20, 5


@pytest.mark.slow
def test_compose_file_runs_in_two_containers(tmp_path):
    """scripts/compose-test.sh: base image by debootstrap and the image from host wheels (both
    cached: first run ~7 min, then ~2), podman-compose brings up the compose file's two services,
    the controller's SRT run ends by itself; its summary matches the host's same commands in the
    same run; the link between the containers and loopback measured (report.json, README)."""
    out = tmp_path / "compose"
    p = subprocess.Popen(
        ["bash", "scripts/compose-test.sh", "--duration", str(DURATION_S), "--echo", str(ECHO_S), "--out", str(out)],
        cwd=ROOT,
        env=dict(os.environ, PYTHON=sys.executable),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        stdout, stderr = p.communicate(timeout=1500)  # first run ~7 min
    except subprocess.TimeoutExpired:
        p.terminate()  # SIGTERM: the script removes its containers and networks on the way out
        stdout, stderr = p.communicate(timeout=180)
        pytest.fail(f"compose-test.sh still running after 1500 s: {stderr[-3000:]}")
    if p.returncode == 77:
        pytest.skip(stdout.strip().splitlines()[-1])
    assert p.returncode == 0, stdout[-3000:] + stderr[-5000:]
    rep = json.loads((out / "report.json").read_text())
    c, h = rep["container"], rep["host"]
    assert c["exit_code"] == 0 and h["exit_code"] == 0, (c["exit_code"], h["exit_code"])
    for where, run in (("container", c), ("host", h)):
        s = run["summary"]
        assert s["mode"] == "srt" and s["scenario"] == "s1-nominal", where
        # every period ticked, counted as skipped, or its STATE answered by a catch-up (a tick that
        # found an earlier period's STATE unused answers it too: after a stall, a burst; a stall of the
        # shared CI machine skips cycles: CI once skipped 55 of 2000 in the container), at most 10% not ticked
        n = 100 * DURATION_S
        ticks, skipped, caught = s["ticks"], s["skipped_cycles"], s["catch_ups"]
        assert ticks + skipped + caught >= n - 1 and ticks >= 0.9 * n, (where, ticks, skipped, caught)
        assert s["sim_time_s"] >= DURATION_S - 0.02, (where, s["sim_time_s"])
        assert s["plant_stops"] == [] and s["lost"] is None and len(s["sessions"]) == 1, (where, s["sessions"])
        assert s["datagrams"]["lost"] == 0 and s["datagrams"]["rejected"] == 0, (where, s["datagrams"])
        assert run["plant_stats"]["safe_holds"] == {}, (where, run["plant_stats"])  # no safe hold
        assert s["nonfinite_suppressed"] == 0 and set(s["realtime_knobs"]) >= {"sched_fifo", "mlockall"}, where
    hr, cr = h["summary"]["rmse_m"], c["summary"]["rmse_m"]
    skipped = {w: (r["summary"]["ticks"], r["summary"]["skipped_cycles"]) for w, r in (("host", h), ("container", c))}
    for k, (factor, floor, ab) in SRT_RMSE_TOL.items():
        for a, b in ((cr, hr), (hr, cr)):  # either way
            assert a[k] <= max(factor * b[k], floor) + ab, (k, "host", hr, "container", cr, "ticks, skipped", skipped)
    # the link: every echo answered on each path, loopback, across the podman network, in a container
    assert set(rep["udp_echo"]) == {"host loopback", "container -> container (podman network)", "container loopback"}
    for path, e in rep["udp_echo"].items():
        assert e["count"] >= 100 * ECHO_S - 2 and e["lost"] == 0, (path, e)
    print(stdout)  # the table (pytest -s shows it)
