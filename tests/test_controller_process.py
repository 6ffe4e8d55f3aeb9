"""Controller (issue 5, partial): SMC hand-checked cases, timing accounting, and the processes:
crane-run (NRT), SRT through the real plant, plant loss, and the conformance kit against the controller."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from processes import ROOT, machine_stalls, plant_process, unexplained_misses

from protocol.conformance import ControllerChecker
from rt_controller.config import load_controller_config
from rt_controller.smc import SlidingModeController, SmcGains
from rt_controller.timing import TickStats

CFG = load_controller_config()


@pytest.fixture(scope="module")
def smc(crane_model):
    return SlidingModeController(crane_model, SmcGains.from_config(CFG["smc"], crane_model))


def _ref(q):
    z = np.zeros(7)
    return q.copy(), z, z, z


def test_smc_at_equilibrium_commands_exactly_the_holding_efforts(crane_model, smc):
    """q = q_d at rest with the holding efforts applied: s1 = 0, s2 = 0, so u = γ̇ + bγ = a (eqs. (90)-(95))."""
    q = crane_model.initial_q()
    hold = crane_model.holding_efforts(q)
    out = smc.step(q, np.zeros(7), hold, _ref(q), 0.0, 0.0, 0.0, 0.0)
    assert np.abs(out.s1).max() < 1e-12 and np.abs(out.s2[:5]).max() < 1e-6
    assert out.efforts == pytest.approx(hold, rel=1e-9, abs=1e-6)


def test_smc_pushes_back_a_1_mm_boom_error(crane_model, smc):
    """e_d1 = +1 mm at rest: s1 = λe = 0.02, u1 = −kα sat(Φα s1) = −1e5; s2 = −u1/b, u2 = −kβ sat(Φβ s2) = −1e5:
    the boom command is the holding force minus 1e5 N, the other actuators unchanged."""
    q = crane_model.initial_q()
    hold = crane_model.holding_efforts(q)
    qd_ref = q.copy()
    qd_ref[1] -= 1e-3
    out = smc.step(q, np.zeros(7), hold, _ref(qd_ref), 0.0, 0.0, 0.0, 0.0)
    assert out.s1[1] == pytest.approx(0.02) and out.efforts[1] == pytest.approx(hold[1] - 1e5, rel=1e-6)
    others = [0, 2, 3, 4]
    assert out.efforts[others] == pytest.approx(hold[others], rel=1e-6, abs=1e-3)


def test_tick_stats_percentiles_and_misses():
    s = TickStats()
    for v in range(1, 1001):
        s.record("lateness", v)
    s.miss("stale_state", 1.0, 2.0)
    p = s.pct("lateness")
    assert p["p50"] == pytest.approx(500, abs=1) and p["p99"] == pytest.approx(990, abs=1) and p["max"] == 1000
    assert s.deadline_misses == 1 and s.miss_causes["stale_state"] == 1 and "Miss:1" in s.line()


@pytest.mark.process
def test_crane_run_nrt_writes_the_run_directory(tmp_path, crane_model):
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "runner.cli",
            "--scenario",
            "s1-nominal",
            "--mode",
            "nrt",
            "--duration",
            "10",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    for k in (
        "scenario",
        "mode",
        "modifier",
        "rate_hz",
        "duration_s",
        "ticks",
        "deadline_misses",
        "rmse_m",
        "timing_us",
        "datagrams",
    ):
        assert k in s
    assert set(s["rmse_m"]) == set("xyzl") and set(s["datagrams"]) >= {"sent", "received", "lost", "rejected"}
    assert all(set(v) == {"p50", "p99", "max"} for v in s["timing_us"].values())
    assert s["ticks"] >= 999 and s["datagrams"]["lost"] == 0 and s["datagrams"]["rejected"] == 0
    # bounded tracking (a diverging loop gives metres); the paper's figures are for 100 s runs
    assert all(np.isfinite(v) and v < 0.5 for v in s["rmse_m"].values()), s["rmse_m"]
    for f in (
        "ticks.csv",
        "hdr/lateness.hdr",
        "tracking.png",
        "errors.png",
        "timing.png",
        "config/kbc7.toml",
        "plant.log",
        "controller.log",
    ):
        assert (out / f).exists(), f
    rows = list(csv.DictReader(open(out / "ticks.csv")))
    u = np.array([[float(r[f"u_{n}"]) for n in ("tau_a", "F_b", "F_c", "F_d", "tau_w")] for r in rows])
    lim = np.array(crane_model.p.act_saturation)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= lim + 1e-6)  # never non-finite, never out of limits
    assert "payload RMSE" in r.stdout and "deadline misses" in r.stdout


def _controller(port, *extra, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "rt_controller", "--plant", f"127.0.0.1:{port}", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.process
@pytest.mark.timing
def test_srt_100_hz_through_the_real_plant(tmp_path):
    """SRT at 100 Hz for 5 s through the real plant: every tick made, no datagram lost, fresh
    states, and the deadline misses the machine does not explain (a stall the probe saw, or a
    long tick whose own CPU time fit in half a period: soak.stalls.machine_caused) below 1%."""

    def check(attempt: int) -> list:
        out = tmp_path / f"run{attempt}"
        with plant_process() as (_p, ports, _log), machine_stalls(12, tmp_path) as stalls:
            # 0.5 s plant timeout: a rare multi-100-ms stall of this shared machine must not end the run
            # (safe hold on timeout is tested in test_plant_server.py)
            r = _controller(
                ports["session_port"],
                "--mode",
                "srt",
                "--duration",
                "5",
                "--scenario",
                "level-hold",
                "--command-timeout",
                "0.5",
                "--out",
                str(out),
            )
        s = json.loads(r.stdout.splitlines()[-1][len("SUMMARY ") :])
        assert s["ticks"] >= 450 and s["datagrams"]["lost"] == 0, s
        problems = []
        if s["timing_us"]["state_age"]["p50"] >= 5000:  # phase-locked: fresh states
            problems.append(("state age", s["timing_us"]))
        left = unexplained_misses(out / "misses.csv", stalls())
        if len(left) > 0.01 * s["ticks"]:
            problems.append((len(left), left[:5], s["miss_causes"], s["timing_us"]))
        return problems

    _twice(check)


def _twice(check) -> None:
    """``check(attempt)`` returns the problems it found (empty: passed); a second attempt runs if
    the first found any, and the test fails only if both did. For comparisons between two SRT
    runs: a burst of steal time on this shared VM during one of them (measured: 10-40% while the
    probes ran) is a different machine for that run, and no property of the loop."""
    first = check(0)
    if first:
        second = check(1)
        if second:
            pytest.fail(f"both attempts failed: {first} then {second}")


def _srt_level_hold(out: Path, cfg, *extra: str) -> dict:
    """crane-run level-hold, SRT, 6 s, with controller file ``cfg``: its summary.json."""
    r = subprocess.run(
        [sys.executable, "-m", "runner.cli", "--scenario", "level-hold", "--mode", "srt", "--duration", "6", *extra]
        + ["--no-plots", "--controller-config", str(cfg), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.process
@pytest.mark.timing
def test_late_states_within_the_grace_are_used_not_counted_stale(tmp_path):
    """STATEs delayed 0-6 ms (proxy: state delay 3 ms, jitter 3 ms): with the default
    [loop] late_state_grace_frac = 0.55 the loop waits for a late STATE and ticks on it; with
    grace 0 the same link makes stale ticks. The rescued ticks are counted (late_states). With the
    phase trigger, whose tick comes after the STATE's usual arrival, so that a STATE is late only
    when the grace rescues it; the state trigger waits for every STATE and counts one late past
    its expected arrival + phase_margin_s (test_state_trigger_uses_each_state_sooner)."""

    run = lambda name, cfg: _srt_level_hold(tmp_path / name, cfg, "--impair", "state:delay=3ms,jitter=3ms,seed=3")

    text = (ROOT / "configs" / "controller.toml").read_text()
    assert "late_state_grace_frac = 0.55" in text and 'trigger = "state"' in text
    text = text.replace('trigger = "state"', 'trigger = "phase"')
    default = tmp_path / "phase.toml"
    default.write_text(text)
    nograce = tmp_path / "nograce.toml"
    nograce.write_text(text.replace("late_state_grace_frac = 0.55", "late_state_grace_frac = 0.0"))
    stale = lambda s: s["miss_causes"].get("stale_state", 0)

    def check(attempt: int) -> list:
        with_grace, without = run(f"grace{attempt}", default), run(f"nograce{attempt}", nograce)
        assert without["late_states"] == 0, without["late_states"]
        problems = []
        if stale(without) < 0.05 * without["ticks"]:
            problems.append(("no-grace run without stale ticks", without["miss_causes"]))
        if with_grace["late_states"] < 0.1 * with_grace["ticks"]:
            problems.append(("few late states rescued", with_grace["late_states"]))
        if stale(with_grace) > 0.3 * stale(without):
            problems.append(("grace run stale", with_grace["miss_causes"], without["miss_causes"]))
        return problems

    _twice(check)


@pytest.mark.process
@pytest.mark.timing
def test_state_trigger_uses_each_state_sooner(tmp_path):
    """[loop] trigger = "state" (the default, issue 19): the loop wakes before the STATE's expected
    arrival and computes the moment it arrives, so a STATE waits less before it is used than with
    the phase trigger, which ticks phase_offset_frac after the usual arrival; every tick still gets
    a fresh STATE, with no more stale ones than the phase trigger has, on the same clean link. Late
    STATEs are not compared: the state trigger counts one read past its expected arrival +
    phase_margin_s, the phase trigger one that came after its tick woke (CI: 12-40 against 1-14;
    design-notes §4); the state trigger's own count stays under a quarter of the ticks."""

    run = lambda name, cfg: _srt_level_hold(tmp_path / name, cfg)

    default = ROOT / "configs" / "controller.toml"
    text = default.read_text()
    assert 'trigger = "state"' in text
    phase_cfg = tmp_path / "phase.toml"
    phase_cfg.write_text(text.replace('trigger = "state"', 'trigger = "phase"'))
    age = lambda s: s["timing_us"]["state_age"]["p50"]
    stale = lambda s: s["miss_causes"].get("stale_state", 0)

    def check(attempt: int) -> list:
        phase = run(f"phase{attempt}", phase_cfg)
        state = run(f"state{attempt}", default)
        assert phase["trigger"] == "phase" and state["trigger"] == "state"
        problems = []
        if age(state) >= age(phase):
            problems.append(("state age", phase["timing_us"], state["timing_us"]))
        if state["ticks"] < 590 or stale(state) > stale(phase) + 3:
            problems.append(("stale", state["ticks"], phase["miss_causes"], state["miss_causes"]))
        if state["late_states"] > 0.25 * state["ticks"]:
            problems.append(("late states", phase["late_states"], state["late_states"]))
        return problems

    _twice(check)


@pytest.mark.process
@pytest.mark.timing
def test_first_ticks_after_start_use_their_own_period_state(tmp_path):
    """The STATE answering START is one more in the stream than the ticks: a tick that finds an
    earlier period's STATE unused answers it and runs again at once for its own period's STATE
    (catch_ups), so the ticks after START are not one STATE behind (state age near a period, the
    command at the plant's next boundary: HRT faulted in its 4th period so, in a slow hour, and
    the phase lock's bounded steps took some 20 periods to work the backlog off)."""

    def check(attempt: int) -> list:
        out = tmp_path / f"run{attempt}"
        with plant_process() as (_p, ports, _log):
            r = _controller(
                ports["session_port"],
                *("--mode", "srt", "--duration", "1.5", "--scenario", "level-hold", "--out", str(out)),
            )
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        s = json.loads(r.stdout.splitlines()[-1][len("SUMMARY ") :])
        ages = [float(row["state_age_us"]) for row in csv.DictReader(open(out / "ticks.csv"))][1:41]
        old = [round(a) for a in ages if a > 5000.0]  # half the 10 ms period
        return [("ticks one STATE behind", old, s["catch_ups"], s["timing_us"])] if len(old) > 2 else []

    _twice(check)


@pytest.mark.process
@pytest.mark.timing
def test_controller_notices_a_killed_plant():
    with plant_process() as (proc, ports, log):
        ctrl = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rt_controller",
                "--plant",
                f"127.0.0.1:{ports['session_port']}",
                "--mode",
                "srt",
                "--duration",
                "60",
                "--scenario",
                "level-hold",
                "--command-timeout",
                "0.5",
            ],  # not 3 periods: this machine stalls for tens of ms
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            # kill the plant 2 s into the run: the controller's start-up (imports, the compiled
            # model) took 4 s here and more on a loaded CI machine, where a fixed sleep killed the
            # plant before the controller had connected
            end = time.monotonic() + 60.0
            while "START (" not in log.read_text() and time.monotonic() < end and ctrl.poll() is None:
                time.sleep(0.1)
            time.sleep(2.0)
            proc.kill()
            t_kill = time.monotonic()
            out, err = ctrl.communicate(timeout=30)
            waited = time.monotonic() - t_kill
        finally:
            if ctrl.poll() is None:
                ctrl.kill()
    s = json.loads(out.splitlines()[-1][len("SUMMARY ") :])
    assert s["lost"] in ("state stream lost", "plant closed the session"), (s.get("error"), s["sessions"])
    assert waited < 5.0 and ctrl.returncode == 1 and s["sim_time_s"] < 10  # a lost plant is a failed run


@pytest.mark.process
def test_conformance_kit_passes_against_the_controller():
    chk = ControllerChecker("127.0.0.1", 0, None, timeout=20.0, quiet=0.2)
    res = {}
    t = threading.Thread(target=lambda: res.update(rep=chk.run()))
    t.start()
    ctrl = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rt_controller",
            "--plant",
            f"127.0.0.1:{chk.port}",
            "--mode",
            "nrt",
            "--duration",
            "1000",
            "--scenario",
            "level-hold",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        t.join(90)
    finally:
        ctrl.kill()
        ctrl.wait(10)
    assert "rep" in res and res["rep"].passed, res.get("rep") and res["rep"].table()


@pytest.mark.process
def test_crane_run_stops_both_processes_on_ctrl_c(tmp_path):
    import os
    import signal

    out = tmp_path / "run"
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "runner.cli",
            "--scenario",
            "level-hold",
            "--mode",
            "srt",
            "--duration",
            "60",
            "--out",
            str(out),
            "--no-plots",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 60
        while not (out / "pids.json").exists() and time.monotonic() < end:
            time.sleep(0.2)
        pids = json.loads((out / "pids.json").read_text())
        time.sleep(3.0)
        assert all(os.path.exists(f"/proc/{p}") for p in pids.values())
        run.send_signal(signal.SIGINT)
        run.wait(30)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 130
    time.sleep(0.5)
    alive = [
        p for p in pids.values() if os.path.exists(f"/proc/{p}") and open(f"/proc/{p}/stat").read().split()[2] != "Z"
    ]
    assert not alive, alive


def _lockstep_rmse(args) -> dict:
    from runner import RunSpec, run_lockstep

    scenario, modifier, config = args
    r = run_lockstep(RunSpec(scenario, modifier, controller_config=config))
    assert r.error is None, r.error
    sup, env = r.details["supervisor"], r.details["envelope"]
    # on the nominal scenarios the supervisor stays quiet and no stroke reaches an end stop
    assert sup["transitions"] == 0, (scenario, modifier, sup["events"])
    assert not env["end_stop_reached"], (scenario, modifier, env)
    return r.rmse_m


def _nrt_rmse(
    tmp_path, modifiers: tuple[str, ...], scenario: str = "s1-nominal", config: Path | None = None
) -> list[dict]:
    """Payload RMSE of NRT runs, one per modifier, in the in-process lockstep runner on a pool of
    two processes (tests/test_runner.py shows the runner equals the two-process NRT run)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(_lockstep_rmse, [(scenario, m, config) for m in modifiers]))


_NOMINAL: dict = {}


def _nominal(scenario: str) -> list[dict]:
    """off, static, self-tuning on s1-nominal and s2-disturbance: the six runs on one pool of two
    processes, once per session (three rounds instead of two per scenario)."""
    if not _NOMINAL:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        jobs = [(sc, m, None) for sc in ("s1-nominal", "s2-disturbance") for m in ("off", "static", "selftune")]
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            for job, r in zip(jobs, pool.map(_lockstep_rmse, jobs)):
                _NOMINAL.setdefault(job[0], []).append(r)
    return _NOMINAL[scenario]


@pytest.mark.process
def test_anti_sway_on_scenario_1(tmp_path):
    """Issue 5 acceptance, s1-nominal (full sea state 6), NRT (deterministic lockstep): static and
    self-tuning cut the x/y-average payload RMSE by >= 60% against no modifier and self-tuning
    tracks z and the cable length within 5 cm; the supervisor stays at full authority and no
    stroke reaches an end stop. Measured with configs/controller.toml (apparent plumb, sway
    damper, gradient ξ law, modification clip 0.3 m, the SMC's q̈ from the acceleration observer,
    the modification engaging over 3 s): off 0.2415 m, static 0.0587 (76%; paper 63%), self-tuning
    0.0601 (75%; paper 73%), z 0.85 cm, l 0.42 cm. With a 0.5 m clip (which clips almost nothing
    on this sea, but does not hold on the family of seas, docs/design-notes.md §7) static 0.0561,
    self-tuning 0.0509: the 0.3 m clip costs self-tuning its lead over static here."""
    off, static, tuned = _nominal("s1-nominal")
    xy = lambda r: (r["x"] + r["y"]) / 2
    assert xy(tuned) <= 0.40 * xy(off) and xy(static) <= 0.40 * xy(off), (off, static, tuned)
    assert tuned["z"] < 0.05 and tuned["l"] < 0.05, tuned


@pytest.mark.process
def test_anti_sway_on_scenario_2(tmp_path):
    """Issue 5's second scenario, s2-disturbance (5 kN on x and y at 50 s for 0.5 s, RMSE from
    60 to 100 s), NRT: the paper's direction (static 55%, self-tuning 77% less x/y RMSE than no
    modifier), supervisor quiet, no end stop. Measured with the 0.3 m modification clip, the
    acceleration observer and the 3 s engagement: off 0.2633 m, static 0.0851 (68%), self-tuning
    0.0938 (64%); without the clip (and before the SMC took the measured q̈) static 0.0890,
    self-tuning 0.0714 (docs/design-notes.md §7).
    Before the gradient law clipped its error ([modifier] gradient_error_limit_m), the pulse drove
    ξ to its bounds and the crane into its end stops: self-tuning x/y 7.9 m."""
    off, static, tuned = _nominal("s2-disturbance")
    xy = lambda r: (r["x"] + r["y"]) / 2
    assert xy(tuned) <= 0.45 * xy(off) and xy(static) <= 0.45 * xy(off), (off, static, tuned)
    assert tuned["z"] < 0.05 and tuned["l"] < 0.05, tuned


@pytest.mark.process
def test_paper_modifier_alone_on_a_rolling_pitching_ship(tmp_path):
    """The paper's modifier as written (plumb = tilt, no damper), on a ship that only rolls and
    pitches: static cuts the x/y-average payload RMSE by >= 25% against off (measured 35%)."""
    cfg = (ROOT / "configs" / "controller.toml").read_text()
    cfg = cfg.replace('plumb = "apparent"', 'plumb = "tilt"').replace("damping_per_s = 1.5", "damping_per_s = 0.0")
    assert 'plumb = "tilt"' in cfg and "damping_per_s = 0.0" in cfg
    path = tmp_path / "paper.toml"
    path.write_text(cfg)
    off, static = _nrt_rmse(tmp_path, ("off", "static"), "s1-rotations", path)
    xy = lambda r: (r["x"] + r["y"]) / 2
    assert xy(static) <= 0.75 * xy(off), (off, static)
    assert static["z"] < 0.05 and static["l"] < 0.05, static


def test_diagnostics_thresholds_count_and_log(crane_model, caplog):
    """ros2_control-style thresholds: a slow tick is counted at the right level and logged once a second."""
    import logging

    from rt_controller.record import RunRecord

    d = CFG["diagnostics"]
    c = RunRecord(crane_model, None, (0.0, 1.0), d)
    with caplog.at_level(logging.WARNING, logger="crane-controller"):
        c.diagnose(d["warn_lateness_us"] + 1, 10.0, 1.0)
        c.diagnose(d["error_compute_us"] + 1, d["error_compute_us"] + 1, 1.0)
        c.diagnose(d["warn_lateness_us"] + 1, 10.0, 1.0)  # within the second: counted, not logged
    assert c.diag_counts[("lateness", logging.WARNING)] == 2 and c.diag_counts[("compute", logging.ERROR)] == 1
    assert c.diag_counts[("lateness", logging.ERROR)] == 1
    assert sum("lateness" in r.message for r in caplog.records) == 1
    assert any(r.levelno == logging.ERROR and "compute" in r.message for r in caplog.records)
