"""The controller manager: owns the loop, the clock and the link; calls the controller's update().

ros2_control's split (hardware read/write, a controller's update(), a manager that owns the
loop): the link (rt_controller/link.py) reads STATEs and writes COMMANDs, the controller
(rt_controller/controller.py) computes, the scheduler (rt_controller/scheduler.py) keeps
time, the record (rt_controller/record.py) logs. This module holds no control maths.

Scheduling:
  * the deadlines are phase-aligned to the plant's STATE stream (first deadline
    ``phase_offset`` after the stream's phase, taken from the READY stream before START;
    one host, one monotonic clock) and follow it with a slow phase lock;
  * a tick is a deadline miss when it wakes more than a period late (cycles skipped, never
    caught up in a burst), has no fresh state (after waiting ``late_state_grace`` for a late
    one), or finishes more than a period after its deadline; HRT: any miss is a fault (STOP).
NRT: no clock; each STATE is answered as soon as the controller has run; a re-sent STATE is
answered with the command already computed (SPEC.md section 5).
Safety: no fresh state for ``state_timeout`` periods stops commanding and is reported; after
a plant safe hold, ``recover_s`` > 0 STARTs again, and after losing the plant re-handshakes.

Extension point for tests (fault injection is injected, not built in): ``hooks`` are called
after each fixed-rate tick's compute with (plant time, run time) and may block.
"""

from __future__ import annotations

import asyncio
import ctypes
import gc
import itertools
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import protocol as proto
from protocol import CommandFlag

from .config import load_controller_config, with_stack
from .controller import AntiSwayController
from .frame_sections import sections_for
from .link import LinkConfig, PlantLink
from .models import create_model
from .models.base import CraneModel
from .operator_link import OperatorLink
from .outcomes import Fault, LoopOutcome, MissCause
from .phase_lock import PhaseOffset, arrival_anchor_ns
from .priming import PrimeGuard
from .record import RunRecord, RunResult
from .scheduler import FixedRateScheduler, Tick

log = logging.getLogger("crane-controller")

TickHook = Callable[[float, float], None]
"""Called after a fixed-rate tick's compute with (plant time, run time), before the COMMAND is sent."""


@dataclass
class RunOptions:
    plant: tuple[str, int]
    mode: str = "srt"
    rate_hz: float = 100.0
    scenario: str = "s1-nominal"
    modifier: str | None = None
    stack: str | None = None  # the scenario's [controller] stack; None: the config's [stack] kind
    duration_s: float = 100.0
    key: bytes | None = None
    command_timeout_s: float | None = None  # default 3 control periods, NRT 1 s
    controller_config: Path | None = None  # configs/controller.toml unless given
    model: str = "kbc7"  # crane model (rt_controller.models.MODELS)
    payload_mass_kg: float | None = None  # the scenario's [controller] payload_mass_kg (None: the crane file's)
    state_port: int = 0  # bind our STATE socket here (0: any)
    command_addr: tuple[str, int] | None = None  # send COMMANDs here instead of ACCEPT's data port (a proxy)
    announce_state_port: int | None = None  # tell the plant to send STATE here (a proxy) instead of state_port
    recover_s: float = 0.0  # > 0: after a plant STOP re-START; after losing the plant re-handshake
    rmse_window: tuple[float, float] = (5.0, 100.0)
    cpu: int | None = None
    out: Path | None = None
    progress: bool = True
    trajectory_scale: float | None = None
    copies: int | None = None  # COMMAND copies (None: [loop] command_copies)
    operator: tuple[str, int] | None = None  # bind the operator channel here (SPEC.md 11; None: off)
    hooks: list[TickHook] = field(default_factory=list)


def realtime_knobs(priority: int, cpu: int | None) -> dict:
    """Try SCHED_FIFO, CPU affinity, mlockall; report what was granted (none is required)."""
    out = {}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        out["sched_fifo"] = f"granted (priority {priority})"
    except (AttributeError, PermissionError, OSError) as exc:
        out["sched_fifo"] = f"denied ({exc.__class__.__name__})"
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            out["cpu_affinity"] = f"granted (cpu {cpu})"
        except (AttributeError, OSError) as exc:
            out["cpu_affinity"] = f"denied ({exc.__class__.__name__})"
    else:
        out["cpu_affinity"] = "not requested"
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        ok = libc.mlockall(3) == 0  # MCL_CURRENT | MCL_FUTURE
        out["mlockall"] = "granted" if ok else f"denied (errno {ctypes.get_errno()})"
    except OSError as exc:
        out["mlockall"] = f"denied ({exc})"
    gc.collect()
    gc.freeze()
    gc.disable()
    out["gc"] = "disabled in the loop (frozen heap)"
    return out


class ControllerManager:
    """One run of the controller against one plant (possibly over several sessions)."""

    def __init__(self, opt: RunOptions, model: CraneModel | None = None) -> None:
        self.opt = opt
        self.cfg = with_stack(load_controller_config(opt.controller_config, model=opt.model), opt.stack)
        self.loop_cfg = self.cfg["loop"]
        self.model = model or create_model(opt.model, dynamics="compiled", payload_mass_kg=opt.payload_mass_kg)
        self.controller = AntiSwayController(self.model, self.cfg, opt.modifier, opt.trajectory_scale)
        self.controller.set_paced(opt.mode != "nrt")  # NRT: the plant waits for each command (no loop delay)
        self.period = 1.0 / opt.rate_hz
        timeout = opt.command_timeout_s or (1.0 if opt.mode == "nrt" else 3 * self.period)
        self.copies = opt.copies if opt.copies is not None else self.loop_cfg["command_copies"]
        self.link = PlantLink(
            LinkConfig(
                opt.plant,
                proto.MODELS[self.model.name],
                opt.mode,
                opt.rate_hz,
                timeout,
                opt.scenario,
                opt.key,
                opt.state_port,
                opt.command_addr,
                opt.announce_state_port,
                self.copies,
            )
        )
        self.command_timeout_s = timeout
        sections = sections_for(self.cfg, self.model.winch_radius, opt.rmse_window)
        self.record = RunRecord(self.model, opt.out, opt.rmse_window, self.cfg["diagnostics"], self.period, sections)
        # the operator channel (SPEC.md 11): a console's rate for the 9-DOF stack, STATUS every 5th tick
        self.operator = OperatorLink(*opt.operator, opt.key) if opt.operator is not None else None
        self._status_every = max(1, round(0.05 / self.period))  # ~20 Hz
        self.stats = self.record.stats
        self.tick_cpu_us = 0.0  # the last tick's compute, CPU time (us): tells our slowness from the machine's
        # the state stream counts as lost after as long as the plant waits for commands (>= 3 periods)
        self.state_timeout_ticks = max(self.loop_cfg["state_timeout_periods"], math.ceil(timeout / self.period))
        self.knobs: dict = {}
        self.t_sim0: float | None = None  # plant time of the run's first tick: durations and logs count from it
        self.elapsed_offset = 0.0  # simulated seconds run in earlier sessions (plant restarts)
        self.sessions: list[dict] = []  # one record per session: id, times (s from run start), why it ended
        self.recoveries = 0
        self.hrt_fault: str | None = None
        self.fault: Fault | None = None  # why the run stopped commanding (None: it did not)
        self.phase: PhaseOffset | None = None
        self.prime_guard: PrimeGuard | None = None
        self.warm_step_max_ns = 0  # the warm-up's slowest throwaway step (priming's first estimate)
        self.t_wall0 = time.monotonic()
        self.last_cmd_wall = 0.0
        self._stops_seen = 0
        self._running_seen = False  # a STATE with RUNNING since our last START
        self._start_wall = 0.0
        self._align: list[tuple[int, float]] | None = None  # (recv_ns, t_sim) of STATEs while phase-aligning
        self.link.on_state = self._on_state

    # ----------------------------------------------------------- helpers
    def _on_state(self, st: proto.State, recv_ns: int) -> None:
        if self._align is not None:
            self._align.append((recv_ns, st.t))

    @property
    def lost(self) -> str | None:
        f = self.fault or self.link.fault
        return None if f is None else f.detail

    def _wall(self) -> float:
        return round(time.monotonic() - self.t_wall0, 4)

    def _elapsed(self, st: proto.State) -> float:
        """Simulated seconds since the run's first tick (the plant's clock may run before START)."""
        return self.elapsed_offset + (0.0 if self.t_sim0 is None else st.t - self.t_sim0)

    def _plant_stopped(self) -> bool:
        return len(self.link.plant_stops) > self._stops_seen

    def _end_session(self, reason: str | None) -> None:
        rec = self.sessions[-1] if self.sessions else None
        if rec is not None and rec["ended_s"] is None:
            rec["ended_s"], rec["end_reason"] = self._wall(), reason
            if self.last_cmd_wall:
                rec["last_command_s"] = round(self.last_cmd_wall - self.t_wall0, 4)

    # ----------------------------------------------------------- run
    async def run(self) -> RunResult:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)  # no BLAS helper threads next to a real-time loop
        o = self.opt
        await self.link.bind()
        self.t_wall0 = t_start = time.monotonic()
        try:
            # knobs before the session opens: mlockall faults in and locks the whole heap, a long
            # syscall (seconds in a cold container) during which no STATE is read; after ACCEPT the
            # plant's READY stream would overflow the receive buffer meanwhile (counted as lost)
            k0 = time.monotonic()
            self.knobs = (
                realtime_knobs(self.loop_cfg["rt_priority"], o.cpu) if o.mode != "nrt" else {"mode": "nrt: no RT knobs"}
            )
            log.info("real-time knobs set in %.1f ms", (time.monotonic() - k0) * 1e3)
            await self._open_session(tries=200)
            await self._warm_up()  # then the warm-up absorbs first-call costs
            for k, v in self.knobs.items():
                log.info("real-time knob %s: %s", k, v)
            while True:
                why = await self._start_and_run()
                if why is LoopOutcome.DONE:
                    self._end_session("run finished")
                    break
                if why is LoopOutcome.HRT_FAULT or not o.recover_s:
                    self._end_session(self.lost or f"plant safe hold: {self.link.plant_stops[-1]}")
                    if why is LoopOutcome.PLANT_STOP:
                        raise RuntimeError(f"plant went to safe hold: {self.link.plant_stops[-1]}")
                    break
                if why is LoopOutcome.PLANT_STOP:  # same session: hold off, then a new START
                    self.recoveries += 1
                    log.warning(
                        "recovery %d: plant in safe hold (%s); START again in %.1f s",
                        self.recoveries,
                        self.link.plant_stops[-1],
                        self.loop_cfg["recover_wait_s"],
                    )
                    await self._idle(self.loop_cfg["recover_wait_s"])
                    continue
                self._end_session(self.lost)
                log.error(
                    "plant lost (%s): stopped commanding; re-handshaking for up to %.1f s", self.lost, o.recover_s
                )
                if not await self._reconnect():
                    break
                self.recoveries += 1
        finally:
            gc.enable()
            await self.link.shutdown()
            if self.operator is not None:
                self.operator.close()
            self.record.close()
        return self.result(time.monotonic() - t_start)

    async def _open_session(self, tries: int) -> None:
        acc = await self.link.open(tries)
        self.controller.set_limits(acc.u_min, acc.u_max)
        self.sessions.append(
            {
                "session_id": f"{acc.session_id:#x}",
                "opened_s": self._wall(),
                "first_start_s": None,  # the READY stream ran from opened_s to here
                "starts": 0,
                "commands": 0,
                "ended_s": None,
                "end_reason": None,
                "last_command_s": None,
            }
        )
        log.info(
            "session %#x opened (%s, %.0f Hz, command timeout %.3f s)",
            acc.session_id,
            self.opt.mode.upper(),
            self.opt.rate_hz,
            self.command_timeout_s,
        )

    async def _idle(self, seconds: float) -> None:
        """Wait without commanding, keeping the STATE stream drained (uvloop serves the socket)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self.lost:
            await asyncio.sleep(0.01)

    async def _reconnect(self) -> bool:
        """Re-handshake with a plant that went away, for up to ``recover_s``; False if it stays away."""
        latest = self.link.latest
        done = latest.t - self.t_sim0 if (latest is not None and self.t_sim0 is not None) else 0.0
        self.elapsed_offset += max(0.0, done)
        self.link.abandon()
        self.fault = None
        end = time.monotonic() + self.opt.recover_s
        while time.monotonic() < end:
            try:
                await self._open_session(tries=1)
            except (ConnectionError, TimeoutError, RuntimeError, OSError) as exc:
                log.info("plant not back yet (%s)", exc)
                await asyncio.sleep(0.2)
                continue
            self.t_sim0 = None
            log.warning(
                "re-handshake done: new session %s after %.2f s",
                self.sessions[-1]["session_id"],
                self.sessions[-1]["opened_s"] - (self.sessions[-2]["ended_s"] or 0.0),
            )
            return True
        self.fault = Fault("plant_lost", f"plant did not come back within {self.opt.recover_s} s")
        log.error("%s", self.lost)
        return False

    async def _start_and_run(self) -> LoopOutcome:
        """START, then the loop until the run is done or the plant is lost or stopped."""
        self.controller.begin(resuming=self.sessions[-1]["starts"] > 0)
        self._stops_seen = len(self.link.plant_stops)
        pre: list[tuple[int, float]] = []
        if self.opt.mode != "nrt":
            # the stream's phase from the READY stream, before START: the plant's command timeout
            # (3 periods in HRT) runs from START, too short to align after it. STATEs queued during
            # the warm-up or the idle wait are read first and not taken (they were read late).
            self.link.drain()
            n = self.loop_cfg["align_states"]
            pre = await self._collect_arrivals(n, (n + 3) * self.period)
        self._running_seen, self._start_wall = False, time.monotonic()
        self.link.start()
        self.sessions[-1]["starts"] += 1
        if self.sessions[-1]["first_start_s"] is None:
            self.sessions[-1]["first_start_s"] = self._wall()
        if self.opt.mode == "nrt":
            return await self._run_nrt()
        return await self._run_fixed_rate(pre)

    async def _collect_arrivals(self, n: int, timeout_s: float) -> list[tuple[int, float]]:
        """(recv_ns, t_sim) of the next ``n`` STATEs (at most ``timeout_s``), recorded by the link's
        state hook while this coroutine sleeps in the event loop: a busy wait here at SCHED_FIFO
        starved a plant sharing our CPU for 50-90 ms (measured)."""
        self._align = samples = []
        end = time.monotonic() + timeout_s
        shadowed = 0
        while len(samples) < n and time.monotonic() < end and not self.lost:
            await asyncio.sleep(0.002)
            if len(samples) > shadowed and self.link.latest is not None:
                # a throwaway step per STATE keeps the stack's code and data warm up to START: after
                # the ~50 ms idle of aligning, the first live tick took 1.2-12.8 ms (15 runs; 0.5 hot)
                shadowed = len(samples)
                self.controller.keep_warm(self.link.latest, self.period)
        self._align = None
        return samples

    def _not_running(self, st: proto.State) -> bool:
        """A plant that streams but never reports RUNNING after our START (it did not serve the
        session channel): counted as lost after ``[loop] start_timeout_s``, never silently run against."""
        if st.flags & proto.StateFlag.RUNNING:
            self._running_seen = True
            return False
        if self._running_seen or self._plant_stopped():
            return False
        if time.monotonic() - self._start_wall > self.loop_cfg["start_timeout_s"]:
            self.fault = Fault("not_running", f"plant not RUNNING {self.loop_cfg['start_timeout_s']} s after START")
            log.error("%s: stop commanding", self.lost)
            return True
        return False

    async def _warm_up(self, steps: int = 200) -> None:
        """Throwaway stack steps on the plant's READY-state stream before START (controller.warm_up)."""
        end = time.monotonic() + 1.0
        while self.link.latest is None and time.monotonic() < end:
            self.link.drain()
            await asyncio.sleep(0.005)
        adapter = self.controller.adapter
        meas = adapter.measurement(self.link.latest) if self.link.latest is not None else adapter.at_rest(0.0)
        t0 = time.monotonic()
        stamps = [time.monotonic_ns()]

        def between() -> None:  # after each throwaway step: its end, and the socket drained
            stamps.append(time.monotonic_ns())
            self.link.drain()

        self.controller.warm_up(meas, self.period, steps, between=between)
        self.warm_step_max_ns = max((b - a for a, b in itertools.pairwise(stamps)), default=0)
        log.info("warm-up: %d stack steps in %.1f ms", steps, (time.monotonic() - t0) * 1e3)

    # ----------------------------------------------------------- one tick
    def _tick(self, st: proto.State, now_ns: int, late_us: float, deadline_ns: int | None) -> bool:
        """controller.update on ``st``, then one COMMAND; timing recorded. False: a fault (STOP sent)."""
        t0, c0 = time.monotonic_ns(), time.thread_time_ns()
        if self.t_sim0 is None:
            self.t_sim0 = st.t
        if self.operator is not None:
            self.controller.set_operator(self.operator.poll(), self.operator.age_s())
        upd = self.controller.update(st, self.period)
        if upd.fault is not None:
            self.fault = upd.fault
            log.error("ALARM %s", upd.fault.detail)
            self.link.stop(f"fault: {upd.fault.kind}")
            return False
        for hook in self.opt.hooks:
            hook(st.t, self._elapsed(st))
        t1 = time.monotonic_ns()
        self.tick_cpu_us = (time.thread_time_ns() - c0) / 1e3  # without what the machine took from us
        flags = CommandFlag.HOLD if upd.hold else 0
        if deadline_ns is not None and t1 > deadline_ns + int(self.period * 1e9):
            flags |= CommandFlag.DEADLINE_MISSED
        self.link.send_command(upd.efforts, st, int(flags))
        if self.operator is not None and upd.out is not None and self.stats.ticks % self._status_every == 0:
            frame, deadman = self.controller.stack.operator_state()
            out = upd.out
            self.operator.send_status(st.t, st.payload_deck, out.payload_desired, frame, out.world_strength, deadman)
        self.sessions[-1]["commands"] += 1
        self.last_cmd_wall = time.monotonic()
        compute_us = (t1 - t0) / 1e3
        self.record.diagnose(late_us, compute_us, st.t)
        stats = self.stats
        stats.record("compute", compute_us)
        stats.record("lateness", late_us)
        age_us = (now_ns - st.send_time_ns) / 1e3
        stats.record("state_age", age_us)
        if st.cmd_rtt_ns:
            stats.record("rtt", st.cmd_rtt_ns / 1e3)
        self.record.log_tick(
            self._elapsed(st), st, upd.out, upd.efforts, (late_us, compute_us, age_us, st.cmd_rtt_ns / 1e3)
        )
        return True

    def _replay(self, st: proto.State) -> None:
        """Answer an NRT re-send (same t, new seq: our COMMAND or its STATE was lost) with the
        command already computed for that t, without stepping the stack: a lossy link then
        costs wall time only, and the run stays bit-identical to a clean one."""
        assert self.controller.last_efforts is not None
        self.link.send_command(self.controller.last_efforts, st, 0)
        self.sessions[-1]["commands"] += 1
        self.last_cmd_wall = time.monotonic()
        self.stats.replayed += 1

    # ----------------------------------------------------------- loops
    async def _run_nrt(self) -> LoopOutcome:
        used = 0
        last_progress = 0.0
        link = self.link
        while not self.lost:
            st = link.latest
            if st is not None and st.seq > used:
                used = st.seq
                if self._not_running(st):
                    return LoopOutcome.LOST
                if not self._running_seen:
                    continue  # a READY STATE sent before our START: the plant refuses its echo
                if self._elapsed(st) >= self.opt.duration_s:
                    return LoopOutcome.DONE
                if self.controller.repeated_at(st):
                    self._replay(st)  # a re-send of a state already answered (SPEC.md section 5)
                    continue
                if not self._tick(st, time.monotonic_ns(), 0.0, None):
                    return LoopOutcome.LOST
                self.stats.ticks += 1
                if self.opt.progress and time.monotonic() - last_progress > 1.0:
                    last_progress = time.monotonic()
                    print(
                        f"PROGRESS {self._elapsed(st):.2f} {self.opt.duration_s:.2f} {self.stats.deadline_misses}",
                        flush=True,
                    )
            link.drain()
            await asyncio.sleep(0)
            if self._plant_stopped():
                return LoopOutcome.PLANT_STOP
        return LoopOutcome.LOST

    def _miss(self, cause: MissCause, t_sim: float, now_ns: int, cpu_us: float | None = None) -> LoopOutcome | None:
        """Count a deadline miss; in HRT it is a fault: STOP, stop commanding (SPEC.md section 5)."""
        self.stats.miss(cause.value, t_sim, now_ns / 1e9, cpu_us)
        if self.opt.mode != "hrt":
            return None
        self.hrt_fault = f"{cause.value} at t={t_sim - (self.t_sim0 or 0.0):.3f} s"
        log.error("HRT deadline miss (%s): STOP sent, commanding stopped", self.hrt_fault)
        self.link.stop("deadline_miss")
        self.fault = Fault("hrt", f"HRT deadline miss ({self.hrt_fault})")
        return LoopOutcome.HRT_FAULT

    async def _run_fixed_rate(self, pre: list[tuple[int, float]]) -> LoopOutcome:
        p_ns = int(self.period * 1e9)
        lc = self.loop_cfg
        link = self.link
        grace_ns = int(lc["late_state_grace_frac"] * p_ns)
        # trigger "state": wake lead_ns before the STATE's expected arrival and compute as soon as
        # it arrives (blocked in the kernel meanwhile); "phase": tick phase_offset after it
        lead_ns = int(lc["state_lead_frac"] * p_ns) if lc["trigger"] == "state" else 0
        late_ns = int(lc["phase_margin_s"] * 1e9)  # trigger "state": later than this after the expected arrival = late
        # priming: one throwaway step of the spare stack just before each tick, so that the tick
        # itself runs on warm caches (after a period asleep its compute took 3-7x the tight loop's)
        prime_ns = int(lc["prime_lead_frac"] * p_ns) if lc["prime"] and self.period >= lc["prime_min_period_s"] else 0
        guard = PrimeGuard(self.warm_step_max_ns)  # priming that fits, only
        self.prime_guard = guard if prime_ns else None
        # phase-lock to the plant's paced stream: the first deadline is phase_offset after the
        # stream's phase, the earliest recv - t_sim of [loop] align_states STATEs read before
        # START (phase_lock.arrival_anchor_ns: robust to a state read late), rolled on to the
        # next period to come. A plant that does not stream before START is aligned on the first
        # two STATEs after it (the minimum skips the one answering START).
        samples = pre or await self._collect_arrivals(2, 2.0)
        phase = PhaseOffset(
            p_ns,
            lc["phase_offset_frac"],
            lc["phase_offset_max_frac"],
            int(lc["phase_margin_s"] * 1e9),
            lc["phase_offset_adaptive"],
        )
        self.phase = phase
        if not samples:
            self.fault = self.fault or Fault("stream_lost", "no STATE within 2 s of START")
            log.error("%s: stop commanding", self.lost)
            return LoopOutcome.LOST
        sched = FixedRateScheduler(p_ns, lc["spin_margin_s"], lc["fine_spin_s"], link.drain)

        def tick_offset_ns() -> int:  # where the deadline sits relative to a STATE's expected arrival
            return -lead_ns if lead_ns else phase.offset_ns

        first = sched.start_at(arrival_anchor_ns(samples) + tick_offset_ns())
        rel = [r - int(round(t * 1e9)) for r, t in samples]
        log.info(
            "phase aligned on %d STATEs%s: read-time spread %.0f us, first deadline in %.0f us",
            len(samples),
            " before START" if pre else " after START",
            (max(rel) - min(rel)) / 1e3,
            (first - time.monotonic_ns()) / 1e3,
        )
        used = 0
        stale = 0
        last_line = time.monotonic()
        while not self.lost:
            if self._plant_stopped() and self.opt.recover_s:
                return LoopOutcome.PLANT_STOP
            if prime_ns and not lead_ns and link.latest is not None and not sched.repeat_pending:
                # trigger "phase": prime before the deadline (not before a repeat: it runs at once)
                await sched.sleep_until(sched.deadline - prime_ns)
                guard.run(sched.deadline, self.controller.keep_warm, link.latest, self.period)
            tick: Tick = await sched.wait()
            now = tick.now_ns
            if tick.skipped:
                self.stats.skipped_cycles += tick.skipped
                if (f := self._miss(MissCause.LATE_WAKEUP, link.latest.t if link.latest else 0.0, now)) is not None:
                    return f
            this_deadline = tick.deadline_ns
            if not tick.repeat:  # a repeat is the same period again (a catch-up), not a period of its own
                self.stats.ticks += 1
            st = link.latest
            if prime_ns and lead_ns and st is not None and st.seq <= used:  # trigger "state": prime in the lead
                guard.run(this_deadline + lead_ns, self.controller.keep_warm, st, self.period)
            if st is not None and st.seq <= used and (grace_ns or lead_ns):
                # no fresh STATE yet: wait up to the grace for a late one (a plant hiccup of a few
                # ms); its command still reaches the plant before its next period. Trigger "state":
                # this is the normal wait, late only past the expected arrival + phase_margin_s
                if link.wait_fresh(used, this_deadline + lead_ns + grace_ns):
                    st, now = link.latest, time.monotonic_ns()  # its age is taken from now on
                    if not lead_ns or now > this_deadline + lead_ns + late_ns:
                        self.stats.late_states += 1
            if (st is None or st.seq <= used) and tick.repeat:
                continue  # the catch-up's own STATE is late: its period is answered already (the older STATE)
            if st is None or st.seq <= used:
                stale += 1
                if st is not None:
                    if (f := self._miss(MissCause.STALE_STATE, st.t, now)) is not None:
                        return f
                if stale >= self.state_timeout_ticks and st is not None:
                    log.error("state stream lost: no fresh STATE for %d periods; stop commanding", stale)
                    self.fault = Fault("stream_lost", "state stream lost")
                if self._plant_stopped():
                    return LoopOutcome.PLANT_STOP
                continue
            stale = 0
            used = st.seq
            if self._not_running(st):
                return LoopOutcome.LOST
            phase.observe(link.latest_recv_ns, st.t)
            # a STATE of an earlier period still unused (one more in the stream than ticks: the
            # STATE answering START, a plant's burst after a hiccup): answer it now, then run this
            # period again at once for its own STATE. Otherwise every later tick stays one STATE
            # behind (its age near a period, the command at the plant's boundary), and the phase
            # lock's bounded steps take some 20 periods to work it off
            behind = not tick.repeat and link.latest_recv_ns < this_deadline - tick_offset_ns() - p_ns // 2
            if behind:  # and the phase lock still sees it, against the period it belongs to
                sched.again()
                self.stats.catch_ups += 1
                sched.correct(this_deadline - p_ns - (link.latest_recv_ns + tick_offset_ns()))
            else:  # a late state pulls the deadlines later (trigger "state": to lead_ns before the arrival)
                sched.correct(this_deadline - (link.latest_recv_ns + tick_offset_ns()))
            if not self._running_seen:
                continue  # a STATE sent before the plant took our START: its echo would be refused
            if self._elapsed(st) >= self.opt.duration_s:
                return LoopOutcome.DONE
            # the period's end counts from the STATE's expected arrival (trigger "state": the
            # wake-up's lead is no part of it, so the deadline does not move with state_lead_frac)
            due = this_deadline + lead_ns
            if not self._tick(st, now, tick.late_us, due):
                return LoopOutcome.LOST
            if time.monotonic_ns() > due + p_ns:
                if (f := self._miss(MissCause.LONG_COMPUTE, st.t, now, self.tick_cpu_us)) is not None:
                    return f
            if self._plant_stopped() and not (st.flags & proto.StateFlag.RUNNING):
                return LoopOutcome.PLANT_STOP
            if self.opt.progress and time.monotonic() - last_line > 1.0:
                last_line = time.monotonic()
                lv = self.stats.live
                print(
                    f"PROGRESS {self._elapsed(st):.2f} {self.opt.duration_s:.2f} {self.stats.deadline_misses} "
                    f"{lv['lateness'].quantile(0.99):.0f} {lv['compute'].quantile(0.99):.0f} "
                    f"{lv['rtt'].quantile(0.99):.0f}",
                    flush=True,
                )
                log.info(self.stats.line())
        return LoopOutcome.LOST

    # ----------------------------------------------------------- results
    def rmse(self) -> dict:
        return self.record.rmse()

    def result(self, wall_s: float, error: str | None = None) -> RunResult:
        """The run's typed result; its ``details`` hold the timing, datagram and session accounting."""
        rx = self.link.rx.stats if self.link.rx else None
        s = self.stats
        details = {
            "deadline_misses": s.deadline_misses,
            "command_step_rms": self.controller.command_steps(),
            "miss_causes": dict(s.miss_causes),
            "skipped_cycles": s.skipped_cycles,
            "replayed_commands": s.replayed,
            "command_copies": self.copies,
            "late_states": s.late_states,
            "catch_ups": s.catch_ups,
            "diagnostics": self.record.diagnostics_summary(),
            "timing_us": {k: s.pct(k) for k in ("lateness", "compute", "rtt", "state_age")},
            "datagrams": {
                "sent": self.link.commands_sent,
                "received": rx.received if rx else 0,
                "lost": rx.lost if rx else 0,
                "rejected": rx.rejected_total if rx else 0,
                "duplicated": rx.duplicated if rx else 0,
                "reordered": rx.reordered if rx else 0,
            },
            "realtime_knobs": self.knobs,
            "plant_stops": self.link.plant_stops,
            "lost": self.lost,
            "t_wall0_monotonic": self.t_wall0,
            "sessions": self.sessions,
            "recoveries": self.recoveries,
            "hrt_fault": self.hrt_fault,
            "phase_offset_us": round(self.phase.offset_ns / 1e3, 1) if self.phase else None,
            "trigger": self.loop_cfg["trigger"],
            "priming": self.prime_guard.summary() if self.prime_guard is not None else None,
            "rejected_by_reason": dict(rx.rejected) if rx else {},
            "model": self.model.name,
            "envelope": self.record.envelope.summary(),
            "supervisor": self.record.supervisor_summary(),
            **({"operator": self.operator.summary()} if self.operator is not None else {}),
            **self.record.sections_summary(),
        }
        o = self.opt
        return RunResult(
            o.scenario,
            o.mode,
            self.controller.stack.mode,
            o.rate_hz,
            o.duration_s,
            (o.rmse_window[0], o.rmse_window[1]),
            self.rmse(),
            s.ticks,
            self.record.ticklog.last_t,
            self.controller.nonfinite,
            self.controller.clamped,
            error or self.lost,
            wall_s,
            details,
        )

    def write(self, out: Path) -> None:
        self.record.write(out)
