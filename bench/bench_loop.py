"""The control loop end to end (issue 19): NRT speed, SRT latency, 1 kHz misses, each beside a
baseline measured in the same run.

    python bench/bench_loop.py [--engine mujoco] [--reps 2] [--nrt-duration 30] [--srt-duration 15]
                               [--khz-duration 10] [--only nrt,srt,khz] [--json out.json]

1. NRT, ``s1-nominal``: two OS processes (``crane-run --mode nrt``) against the in-process lockstep
   runner (``runner.run_lockstep``, the compiled model already built), interleaved ``--reps`` times;
   real-time factor = simulated s / the loop's wall s (summary.json ``wall_s``: start-up excluded).
2. SRT 100 Hz, ``s1-nominal``: the four loop variants ``[loop] trigger`` phase/state × ``prime``
   on/off, interleaved: state age (STATE sent → used), round trip (STATE sent → COMMAND at the
   plant), compute, misses, payload RMSE; baseline: a bare UDP echo of a STATE's size between two
   processes (bench_protocol's echo server), p50/p99, measured between the runs. Target:
   round-trip p99 <= echo p99 + compute p99 + 100 µs.
3. SRT 1 kHz, ``level-hold``: ticks missed, by cause, and how many long-compute misses used at most
   half a period of CPU (soak.stalls.machine_caused: the machine's, not ours).

Not a test: a shared 2-core VM's speed changes by 2x within minutes, which is why every figure has
its baseline or its alternative beside it from the same minutes. Run it alone.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
from _stats import pct
from bench_protocol import KEY, make_state, server

import protocol as p
from soak.stalls import machine_caused

ROOT = Path(__file__).resolve().parent.parent
CONTROLLER_TOML = ROOT / "configs" / "controller.toml"


def crane_run(out: Path, *args: str) -> dict:
    """One ``crane-run`` (two processes); its summary.json."""
    cmd = [sys.executable, "-c", "import sys; from runner.cli import main; sys.exit(main())", "--out", str(out)]
    r = subprocess.run([*cmd, "--no-plots", *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"bench: crane-run {' '.join(args)} failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    return json.loads((out / "summary.json").read_text())


def variant_config(tmp: Path, trigger: str, prime: bool) -> Path:
    """configs/controller.toml with ``[loop] trigger`` and ``prime`` set."""
    text = CONTROLLER_TOML.read_text()
    for key, value in (("trigger", f'"{trigger}"'), ("prime", str(prime).lower())):
        text, n = re.subn(rf"^{key} = \S+", f"{key} = {value}", text, count=1, flags=re.M)
        if n != 1:
            raise SystemExit(f"bench: {CONTROLLER_TOML} has no line '{key} = ...'")
    path = tmp / f"controller-{trigger}-{'prime' if prime else 'noprime'}.toml"
    path.write_text(text)
    return path


def echo_rtt(n: int = 3000) -> dict:
    """Bare UDP echo of a STATE-sized datagram to another process (blocking on both ends), µs."""
    q, proc_q = mp.Queue(), mp.Queue()
    proc = mp.Process(target=server, args=(q, KEY, proc_q), daemon=True)
    proc.start()
    try:
        bare_port, _ = q.get(timeout=10)
        cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cli.bind(("127.0.0.1", 0))
        cli.settimeout(1.0)
        sample = p.encode(make_state(seq=1), KEY)
        out = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            cli.sendto(sample, ("127.0.0.1", bare_port))
            cli.recvfrom(2048)
            out.append((time.perf_counter_ns() - t0) / 1e3)
            time.sleep(0.001)  # the loop's pace, not a burst: each echo wakes a sleeping peer
        cli.sendto(b"quit", ("127.0.0.1", bare_port))
        proc_q.get(timeout=10)
    finally:
        proc.join(5)
        if proc.is_alive():
            proc.kill()
    return pct(out)


def nrt(engine: str, reps: int, duration: float, tmp: Path) -> dict:
    from rt_controller.models import create_model
    from runner.lockstep import RunSpec, run_lockstep

    model = create_model("kbc7", None, dynamics="compiled")
    spec = RunSpec("s1-nominal", duration_s=duration, engine=engine)
    run_lockstep(RunSpec("s1-nominal", duration_s=2.0, engine=engine), model=model)  # warm
    two, one, rmse = [], [], {}
    for k in range(reps):
        s = crane_run(tmp / f"nrt-{k}", "--scenario", "s1-nominal", "--mode", "nrt", "--engine", engine,
                      "--duration", str(duration))  # fmt: skip
        two.append(duration / s["wall_s"])
        rmse["two processes"] = s["rmse_m"]
        t0 = time.perf_counter()
        r = run_lockstep(spec, model=model)
        one.append(duration / (time.perf_counter() - t0))
        rmse["in process"] = r.rmse_m
        print(f"  rep {k + 1}: two processes {two[-1]:.1f}x, in process {one[-1]:.1f}x real time")
    res = {"two_process_x": two, "in_process_x": one, "ratio": [b / a for a, b in zip(two, one)], "rmse_m": rmse}
    print(
        f"NRT s1-nominal {duration:.0f} s ({engine}): two processes {min(two):.1f}-{max(two):.1f}x real time, "
        f"in process {min(one):.1f}-{max(one):.1f}x (in process / two processes "
        f"{min(res['ratio']):.2f}-{max(res['ratio']):.2f}; target >= 20x and <= 1.5)"
    )
    same = rmse["two processes"] == rmse["in process"]
    print(f"  payload RMSE x/y/z {fmt_rmse(rmse['in process'])} m, two processes {'the same' if same else 'DIFFERENT'}")
    return res


def fmt_rmse(r: dict) -> str:
    return "/".join(f"{r[k]:.4f}" for k in "xyz")


def srt(reps: int, duration: float, tmp: Path) -> dict:
    variants = [(t, pr) for t in ("phase", "state") for pr in (False, True)]
    cfgs = {v: variant_config(tmp, *v) for v in variants}
    rows: dict = {f"{t}{'+prime' if pr else ''}": [] for t, pr in variants}
    echoes = []
    for k in range(reps):
        echoes.append(echo_rtt())
        for (t, pr), cfg in cfgs.items():
            name = f"{t}{'+prime' if pr else ''}"
            s = crane_run(tmp / f"srt-{name}-{k}", "--scenario", "s1-nominal", "--mode", "srt",
                          "--duration", str(duration), "--controller-config", str(cfg))  # fmt: skip
            rows[name].append(s)
    echoes.append(echo_rtt())
    echo = {q: sorted(e[q] for e in echoes) for q in ("p50", "p99")}
    print(
        f"SRT 100 Hz s1-nominal {duration:.0f} s, {reps} runs each (interleaved); bare UDP echo between "
        f"them p50 {echo['p50'][0]:.0f}-{echo['p50'][-1]:.0f} p99 {echo['p99'][0]:.0f}-{echo['p99'][-1]:.0f} us"
    )
    print(f"  {'variant':<13} {'state age p50/p99':>19} {'round trip p50/p99':>19} {'compute p50/p99':>17}"
          f" {'misses':>6}  {'rt p99 - bound':>14}  payload RMSE x/y/z (m)")  # fmt: skip
    out: dict = {"echo_us": echoes, "runs": {}}
    for name, ss in rows.items():
        out["runs"][name] = [{"timing_us": s["timing_us"], "misses": s["deadline_misses"], "rmse_m": s["rmse_m"]}
                             for s in ss]  # fmt: skip
        for s, e in zip(ss, echoes):
            t = s["timing_us"]
            bound = e["p99"] + t["compute"]["p99"] + 100
            print(
                f"  {name:<13} {t['state_age']['p50']:>9.0f} / {t['state_age']['p99']:<7.0f}"
                f" {t['rtt']['p50']:>9.0f} / {t['rtt']['p99']:<7.0f} {t['compute']['p50']:>7.0f} / "
                f"{t['compute']['p99']:<7.0f} {s['deadline_misses']:>6}  {t['rtt']['p99'] - bound:>+12.0f}us"
                f"  {fmt_rmse(s['rmse_m'])}"
            )
    return out


def khz(duration: float, tmp: Path) -> dict:
    s = crane_run(tmp / "khz", "--scenario", "level-hold", "--mode", "srt", "--rate", "1000",
                  "--duration", str(duration))  # fmt: skip
    with open(tmp / "khz" / "misses.csv") as f:
        misses = list(csv.DictReader(f))
    ours = [m for m in misses if not machine_caused(m, [], 0.001)]
    t = s["timing_us"]
    ticks = s["ticks"]
    res = {"ticks": ticks, "misses": len(misses), "causes": s.get("miss_causes", {}), "not_machine": len(ours),
           "timing_us": t}  # fmt: skip
    print(
        f"SRT 1 kHz level-hold {duration:.0f} s: {len(misses)} of {ticks} ticks missed "
        f"({100 * len(misses) / max(ticks, 1):.2f} %; {res['causes']}); not explained by the tick's CPU time: "
        f"{len(ours)} ({100 * len(ours) / max(ticks, 1):.2f} %; target <= 0.1 %); compute p50/p99 "
        f"{t['compute']['p50']:.0f}/{t['compute']['p99']:.0f} us"
    )
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", default="mujoco", help="NRT part's plant engine (default mujoco)")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--nrt-duration", type=float, default=30.0)
    ap.add_argument("--srt-duration", type=float, default=15.0)
    ap.add_argument("--khz-duration", type=float, default=10.0)
    ap.add_argument("--only", default="nrt,srt,khz", help="comma-separated parts")
    ap.add_argument("--json")
    a = ap.parse_args()
    parts = set(a.only.split(","))
    if parts - {"nrt", "srt", "khz"}:
        ap.error(f"--only {a.only!r}: expected parts of nrt,srt,khz")
    res: dict = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "nrt" in parts:
            res["nrt"] = nrt(a.engine, a.reps, a.nrt_duration, tmp)
        if "srt" in parts:
            res["srt"] = srt(a.reps, a.srt_duration, tmp)
        if "khz" in parts:
            res["khz"] = khz(a.khz_duration, tmp)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
