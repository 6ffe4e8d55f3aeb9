"""The in-process lockstep runner: a plant backend and the controller in one process, no sockets.

    result = run_lockstep(RunSpec("s1-nominal", modifier="static"))
    result.rmse_m["x"]

The plant side is plant_server's PlantCore (the same session logic, brakes and STATE
building as the plant process), the controller side rt_controller's AntiSwayController
(the same adapter and stack as the controller process) and RunRecord (the same ticks.csv);
between them the datagrams are encoded and decoded by protocol/ as on the wire, only not
sent. An NRT run here therefore equals the two-process NRT run in every ticks.csv column that
does not measure time (tests/test_runner.py checks s1-nominal and s2-disturbance). It is
several times cheaper (no processes, no handshake, no syscalls), so campaigns run on it.
Not real-time: lockstep only.

``RunSpec.late_commands`` simulates what a paced plant does with commands that miss their
period boundary (SPEC.md section 5): a period runs on the newest command that has arrived,
commands are delayed by whole periods or lost, and the STATEs report the round trip
(cmd_rtt_ns). Their LATE_COMMAND flag here marks a period that ran on an older command, which
is more than a paced plant flags (only a period in which no command arrived at all, design-notes
§12); the controller does not read it. Seeded: the SMC's delay margin is
measured on a family of links as reproducibly as the rest of a campaign
(docs/design-notes.md §12).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import protocol as proto
from plant_server.core import PlantCore
from plant_server.scenario import load_plant_scenario
from rt_controller.config import load_controller_config, load_scenario_control, with_stack
from rt_controller.controller import AntiSwayController
from rt_controller.frame_sections import sections_for
from rt_controller.models import create_model
from rt_controller.models.base import CraneModel
from rt_controller.record import RunRecord, RunResult


@dataclass
class RunSpec:
    """One run: a scenario (name or .toml path) with overrides of its tables and of the controller's."""

    scenario: str = "s1-nominal"
    modifier: str | None = None  # off | static | selftune (None: the controller config's)
    rate_hz: float = 100.0
    duration_s: float | None = None  # None: the scenario's
    engine: str = "pybullet"
    model: str = "kbc7"
    controller_config: str | Path | None = None
    controller_overrides: dict[str, Any] = field(default_factory=dict)  # {"modifier": {"damping_per_s": 0.0}}
    scenario_overrides: dict[str, Any] = field(default_factory=dict)  # {"plant": {"ship_seed": 3}}
    ship_overrides: dict[str, Any] = field(default_factory=dict)  # {"sea": {"hs_m": 2.0}} on the ship TOML
    crane_file: str | Path | None = None
    engine_file: str | Path | None = None
    out: Path | None = None  # write ticks.csv and summary.json here
    late_commands: tuple[float, float, float, int] | None = None  # (p 1 period, p 2, p lost, seed): a paced link


class _LateLink:
    """Which command governs each period of a paced plant whose link delays each command by
    d whole periods (d = 1 with probability ``p1``, 2 with ``p2``, else 0; SPEC.md section 5: a
    command that arrives before a period's boundary governs the period of the STATE it answers,
    one that arrives later the first period after its arrival) or loses it (``p_lost``):
    independent and seeded. The newest command that has arrived governs; none yet: the last one
    held. ``rtt_ns(period)``: what the plant reports as cmd_rtt_ns of the newest arrival."""

    def __init__(self, p1: float, p2: float, p_lost: float, seed: int) -> None:
        if not (0.0 <= p1 and 0.0 <= p2 and p1 + p2 <= 1.0 and 0.0 <= p_lost <= 1.0):
            raise ValueError(f"late_commands: probabilities in [0, 1] (p1 + p2 <= 1), got {p1}, {p2}, {p_lost}")
        self.p1, self.p2, self.p_lost = p1, p2, p_lost
        self.rng = random.Random(seed)
        self.k = 0
        self.pending: list[tuple[int, int, tuple]] = []  # (period it governs from, index, command)
        self.held: tuple[int, tuple] | None = None
        self.delay_periods = 0  # of the newest arrival
        self.flag_next = False
        self.late = self.lost = 0

    def applied(self, u) -> tuple:
        k, u = self.k, tuple(u)
        self.k += 1
        r = self.rng.random()
        if r < self.p_lost:
            self.lost += 1
        else:
            r = self.rng.random()
            d = 2 if r < self.p2 else 1 if r < self.p2 + self.p1 else 0
            self.pending.append((k + d, k, u))
        arrived = [c for c in self.pending if c[0] <= k]
        if arrived:
            newest = max(arrived, key=lambda c: c[1])
            self.pending = [c for c in self.pending if c[1] > newest[1]]
            if self.held is None or newest[1] > self.held[0]:
                self.held = (newest[1], newest[2])
                self.delay_periods = newest[0] - newest[1]
        if self.held is None:  # the first command: the brakes release on it
            self.held = (k, u)
        self.flag_next = self.held[0] != k
        self.late += self.flag_next
        return self.held[1]

    def rtt_ns(self, period_s: float) -> int:
        return int((self.delay_periods + 0.5) * period_s * 1e9)


class _Conn:
    """The session connection the plant core talks to: the runner itself."""

    peer: tuple[str, int] = ("in-process", 0)

    def __init__(self) -> None:
        self.stops: list[str] = []

    def send_stop(self, reason: str) -> None:
        self.stops.append(reason)


def run_lockstep(
    spec: RunSpec, model: CraneModel | None = None, progress: Callable[[float, float], None] | None = None
) -> RunResult:
    """Run ``spec`` to its end (or until a fault) and return its result; ``model``: a compiled
    crane model to reuse (building one costs a cached-library load); ``progress(t, duration)``
    is called about once per simulated second. BLAS is limited to one thread meanwhile."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _run(spec, model, progress)


def _run(spec: RunSpec, model: CraneModel | None, progress: Callable[[float, float], None] | None) -> RunResult:
    wall0 = time.monotonic()
    sc = load_scenario_control(spec.scenario, spec.scenario_overrides)
    plant_sc = load_plant_scenario(spec.scenario, spec.scenario_overrides)
    cfg = load_controller_config(spec.controller_config, spec.controller_overrides, model=spec.model)
    cfg = with_stack(cfg, sc.stack)
    if model is None:
        model = create_model(spec.model, spec.crane_file, dynamics="compiled", payload_mass_kg=sc.payload_mass_kg)
    elif sc.payload_mass_kg is not None and model.params.masses["payload"] != sc.payload_mass_kg:
        raise ValueError(
            f"the model given holds a {model.params.masses['payload']} kg payload, the scenario's "
            f"[controller] payload_mass_kg {sc.payload_mass_kg} kg"
        )
    duration = spec.duration_s if spec.duration_s is not None else sc.duration_s
    period = 1.0 / spec.rate_hz

    core = PlantCore(spec.engine, spec.model, spec.crane_file, spec.engine_file, key=None, initial_plant=None)
    ctrl = AntiSwayController(model, cfg, spec.modifier or sc.modifier, sc.trajectory_scale)
    link = _LateLink(*spec.late_commands) if spec.late_commands is not None else None
    ctrl.set_paced(link is not None)
    sections = sections_for(cfg, model.winch_radius, sc.rmse_window)
    record = RunRecord(model, spec.out, sc.rmse_window, period_s=period, sections=sections)
    wire: list[bytes] = []
    core.transmit = lambda data, addr: wire.append(data)
    conn = _Conn()
    error: str | None = None
    ticks = 0
    try:
        core.build(plant_sc.plant, spec.ship_overrides)
        acc = core.on_hello(
            conn,
            proto.Hello(
                proto.PROTOCOL_VERSION,
                "controller",
                model.name,
                model.dof_names,
                "effort",
                spec.rate_hz,
                "runner.lockstep",
            ),
        )
        if isinstance(acc, proto.Reject):
            raise ValueError(f"plant refused the model: {acc.reason}: {acc.detail}")
        acc2 = core.on_configure(conn, proto.Configure("nrt", 1, spec.rate_hz, 1.0, ""))
        if isinstance(acc2, proto.Reject):
            raise ValueError(f"plant refused the configuration: {acc2.reason}: {acc2.detail}")
        ctrl.set_limits(acc.u_min, acc.u_max)
        rx = proto.DataReceiver(proto.State, proto.MODELS[model.name], acc.session_id, None)
        seq = proto.SequenceCounter()
        ctrl.begin(resuming=False)
        core.on_start()
        t_sim0: float | None = None
        next_progress = 1.0
        while True:
            if not wire:
                error = f"the plant sent no STATE (stops: {conn.stops})"
                break
            st = rx.receive(wire.pop())
            wire.clear()
            if st is None:
                error = f"the plant's STATE was refused: {dict(rx.stats.rejected)}"
                break
            if link is not None:
                late = proto.StateFlag.LATE_COMMAND if link.flag_next else 0
                st = st._replace(flags=st.flags | late, cmd_rtt_ns=link.rtt_ns(period))
            if t_sim0 is None:
                t_sim0 = st.t
            elapsed = st.t - t_sim0
            if elapsed >= duration:
                break
            t0 = time.perf_counter_ns()
            upd = ctrl.update(st, period)
            compute_us = (time.perf_counter_ns() - t0) / 1e3
            if upd.fault is not None:
                error = upd.fault.detail
                core.on_stop(f"fault: {upd.fault.kind}")
                break
            flags = proto.CommandFlag.HOLD if upd.hold else 0
            cmd = proto.Command(
                acc.session_id,
                seq.next(),
                time.monotonic_ns(),
                tuple(float(x) for x in (upd.efforts if link is None else link.applied(upd.efforts))),
                st.seq,
                st.send_time_ns,
                time.monotonic_ns(),
                int(flags),
            )
            ticks += 1
            record.log_tick(elapsed, st, upd.out, upd.efforts, (0.0, compute_us, float("nan"), float("nan")))
            record.stats.record("compute", compute_us)
            core.on_datagram(proto.encode(cmd, None))
            if progress is not None and elapsed >= next_progress:
                next_progress = elapsed + 1.0
                progress(elapsed, duration)
    finally:
        plant_stats = core.stats.as_dict(core.rx.stats if core.rx else None)
        core.close()
        record.close()
    record.stats.ticks = ticks
    details = {
        "engine": spec.engine,
        "model": model.name,
        "in_process": True,
        "command_step_rms": ctrl.command_steps(),
        "late_commands": None if link is None else {"late": link.late, "lost": link.lost},
        "plant": plant_stats,
        "plant_stops": conn.stops,
        "timing_us": {"compute": record.stats.pct("compute")},
        "envelope": record.envelope.summary(),
        "supervisor": record.supervisor_summary(),
        **record.sections_summary(),
    }
    result = RunResult(
        spec.scenario,
        "nrt",
        ctrl.stack.mode,
        spec.rate_hz,
        duration,
        sc.rmse_window,
        record.rmse(),
        ticks,
        record.ticklog.last_t,
        ctrl.nonfinite,
        ctrl.clamped,
        error,
        time.monotonic() - wall0,
        details,
    )
    if spec.out is not None:
        record.write(spec.out)
        result.write(spec.out / "summary.json")
    return result
