"""docker-compose.yml (issue 6): no Docker engine here, so parse it and run each service's
command line ourselves, as the suite starts plant and controller elsewhere."""
from __future__ import annotations

import json
import subprocess
import sys

import yaml

from processes import ROOT, free_port, spawned

COMPOSE = ROOT / "docker-compose.yml"


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_structure():
    c = _compose()
    assert set(c["services"]) == {"plant", "controller"}
    net = set(c["networks"])
    assert net and all(c["networks"][n].get("driver", "bridge") == "bridge" for n in net)   # user-defined network
    for name, svc in c["services"].items():
        assert set(svc["networks"]) <= net and svc["networks"]
        assert "SYS_NICE" in svc["cap_add"], name
        assert svc["ulimits"]["rtprio"] >= 80 and svc["ulimits"]["memlock"] == -1, name
        assert "kbc_key" in svc["secrets"], name
    assert c["services"]["controller"]["image"] == c["services"]["plant"]["image"]          # one image
    assert "build" in c["services"]["plant"]
    assert "IPC_LOCK" in c["services"]["controller"]["cap_add"]                              # mlockall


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
    subs = {"0.0.0.0": "127.0.0.1", "/run/secrets/kbc_key": str(key), "/runs/latest": str(tmp_path / "run"),
            f"plant:{ports['--port']}": f"127.0.0.1:{sp}"}
    plant = _local(p_cmd, subs)
    plant[plant.index("--port") + 1], plant[plant.index("--data-port") + 1] = str(sp), str(dp)
    ctrl = _local(c_cmd, subs) + ["--duration", "3", "--scenario", "level-hold"]
    with spawned(plant, tmp_path / "plant.log") as p:
        assert p.stdout.readline().startswith("LISTENING"), (tmp_path / "plant.log").read_text()
        r = subprocess.run(ctrl, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["ticks"] >= 250 and s["mode"] == "srt" and s["datagrams"]["rejected"] == 0
