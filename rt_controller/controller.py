"""The controller process: a fixed-rate loop around the anti-sway stack, speaking protocol v1.

Scheduling (the loop holds no control maths; that is rt_controller.stack):
  * the deadlines are phase-aligned to the plant's STATE stream (first deadline
    ``phase_offset_s`` after the first STATE of the run; one host, one monotonic clock);
  * absolute deadlines on CLOCK_MONOTONIC; the loop sleeps (asyncio, uvloop: 1 ms timer
    resolution) until ``[loop] spin_margin_s`` before the deadline, then spins, draining the UDP
    socket directly so that states arriving during the spin are seen; every tick yields to
    the event loop once so the TCP session is served even at 1 kHz;
  * on an overrun the missed cycles are skipped and counted, never caught up in a burst;
  * a tick is a deadline miss when it finishes after its deadline or has no fresh state.
NRT: no clock; each STATE is answered as soon as the stack has run.
Safety: efforts are clamped to the plant's ACCEPT limits; a non-finite result is never
sent (the last good command is repeated with flag HOLD, counted, logged); no fresh state
for ``state_timeout`` periods stops commanding and is reported.
"""
from __future__ import annotations

import asyncio
import csv
import ctypes
import gc
import logging
import math
import os
import select
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import protocol as proto
from protocol import CommandFlag, Mode, Role

from .model import CraneModel
from .params import load_controller_config
from .stack import AntiSwayStack, Measurement
from .phase_lock import PhaseOffset, arrival_anchor_ns
from .ticklog import TickLog
from .timing import TickStats

log = logging.getLogger("crane-controller")
MODEL = proto.MODELS["kbc7"]


@dataclass
class RunOptions:
    plant: tuple[str, int]
    mode: str = "srt"
    rate_hz: float = 100.0
    scenario: str = "s1-nominal"
    modifier: str | None = None
    duration_s: float = 100.0
    key: bytes | None = None
    command_timeout_s: float | None = None   # default 3 control periods (issue 4), NRT 1 s
    controller_config: Path | None = None    # configs/controller.toml unless given
    state_port: int = 0                       # bind our STATE socket here (0: any)
    command_addr: tuple[str, int] | None = None   # send COMMANDs here instead of ACCEPT's data port (a proxy)
    announce_state_port: int | None = None    # tell the plant to send STATE here (a proxy) instead of state_port
    recover_s: float = 0.0                    # > 0: after a plant STOP re-START; after losing the plant re-handshake for up to this long
    rmse_window: tuple[float, float] = (5.0, 100.0)
    cpu: int | None = None
    out: Path | None = None
    progress: bool = True
    trajectory_scale: float | None = None
    stall_at_s: float | None = None          # test hook: block one tick this long (forced deadline miss)
    stall_ms: float = 0.0
    copies: int | None = None                # COMMAND copies (None: [loop] command_copies)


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
        ok = libc.mlockall(3) == 0                       # MCL_CURRENT | MCL_FUTURE
        out["mlockall"] = "granted" if ok else f"denied (errno {ctypes.get_errno()})"
    except OSError as exc:
        out["mlockall"] = f"denied ({exc})"
    gc.collect()
    gc.freeze()
    gc.disable()
    out["gc"] = "disabled in the loop (frozen heap)"
    return out


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, app: "Controller") -> None:
        self.app = app

    def datagram_received(self, data, addr) -> None:
        self.app.on_datagram(data)


class _Tcp(asyncio.Protocol):
    """The session channel of one connection; a closed old connection (gen) is ignored."""

    def __init__(self, app: "Controller", gen: int) -> None:
        self.app, self.gen = app, gen

    def data_received(self, data) -> None:
        if self.gen != self.app.gen:
            return
        self.app.session.receive_data(data)
        try:
            while (m := self.app.session.next_event()) is not None:
                self.app.on_session(m)
        except proto.ProtocolError as exc:
            log.error("session error: %s", exc)
            self.app.lost = "session protocol error"

    def connection_lost(self, exc) -> None:
        if not self.app.finished and self.gen == self.app.gen:
            self.app.lost = "plant closed the session"


class Controller:
    def __init__(self, opt: RunOptions, model: CraneModel | None = None) -> None:
        self.opt = opt
        self.cfg = load_controller_config(opt.controller_config)
        self.model = model or CraneModel.from_config(dynamics="compiled")
        self.stack = AntiSwayStack(self.model, self.cfg, opt.modifier, opt.trajectory_scale)
        self.session = proto.Session(Role.CONTROLLER, opt.key)
        self.stats = TickStats()
        self.rx: proto.DataReceiver | None = None
        self.latest: proto.State | None = None
        self.latest_recv_ns = 0
        self.lost: str | None = None
        self.plant_stops: list[str] = []
        self.sat = np.array(self.model.p.act_saturation)
        self.last_cmd_u: np.ndarray | None = None
        self._msgs: asyncio.Queue = asyncio.Queue()
        self.seq = proto.SequenceCounter()
        self.knobs: dict = {}
        self.finished = False
        self.loop_cfg = self.cfg["loop"]                # spin margin, phase offset, priority, stream timeout
        self.state_timeout_ticks = self.loop_cfg["state_timeout_periods"]
        self.copies = opt.copies if opt.copies is not None else self.loop_cfg["command_copies"]  # (checked)
        self.t_sim0: float | None = None   # plant time of the run's first tick: durations and logs count from it
        self.diag_counts: dict = {}
        self._diag_last: dict = {}
        self.ticklog = TickLog(opt.out / "ticks.csv" if opt.out else None, self.CSV_HEADER, opt.rmse_window)
        self.gen = 0                       # connection generation (reconnects)
        self.sessions: list[dict] = []     # one record per session: id, times (s from run start), reason it ended
        self.recoveries = 0
        self.elapsed_offset = 0.0          # simulated seconds run in earlier sessions (plant restarts)
        self.hrt_fault: str | None = None
        self.last_cmd_wall = 0.0
        self.t_wall0 = time.monotonic()
        self._t_prev: float | None = None     # plant time of the previous state the stack stepped on
        self._running_seen = False            # a STATE with RUNNING since our last START
        self._nonfinite_run = 0               # consecutive non-finite stack results
        self._start_wall = 0.0
        self.phase: PhaseOffset | None = None
        self._align: list | None = None      # (recv_ns, t_sim) of each STATE while phase-aligning
        self._spare: AntiSwayStack | None = None   # throwaway stack: warm-up, and kept warm while aligning

    # ---------------------------------------------------------------- I/O callbacks
    def on_datagram(self, data: bytes) -> None:
        if self.rx is None:
            return
        st = self.rx.receive(data)
        if st is not None:
            self.latest, self.latest_recv_ns = st, time.monotonic_ns()
            if self._align is not None:
                self._align.append((self.latest_recv_ns, st.t))

    def on_session(self, msg) -> None:
        if isinstance(msg, proto.Stop):
            log.warning("plant stopped the session: %s", msg.reason)
            self.plant_stops.append(msg.reason)
        self._msgs.put_nowait(msg)

    def _drain_udp(self) -> None:
        sock = self._udp_sock
        while True:
            try:
                data = sock.recv(65536, socket.MSG_DONTWAIT)   # whole: an oversize datagram is counted as oversized
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.on_datagram(data)

    async def _expect(self, kind, timeout: float):
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {kind.__name__.upper()} from the plant within {timeout} s")
            msg = await asyncio.wait_for(self._msgs.get(), left)
            if isinstance(msg, (proto.Reject, proto.Error)):
                raise RuntimeError(f"plant refused: {msg.reason}: {msg.detail}")
            if isinstance(msg, kind):
                return msg

    # ---------------------------------------------------------------- run
    async def run(self) -> dict:
        o = self.opt
        loop = asyncio.get_running_loop()
        period = 1.0 / o.rate_hz
        # our own socket: uvloop serves it, and the spin phase drains it directly (uvloop's
        # transport exposes only a pseudo-socket without recv()); it outlives reconnects
        self._udp_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._udp_sock.bind((o.plant[0], o.state_port))
        self._udp_sock.setblocking(False)
        self._udp, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), sock=self._udp_sock)
        self.t_wall0 = t_start = time.monotonic()
        try:
            await self._open_session(period, tries=200)
            # knobs first (mlockall faults in and locks the heap), then the warm-up absorbs first-call costs
            self.knobs = (realtime_knobs(self.loop_cfg["rt_priority"], o.cpu) if o.mode != "nrt"
                          else {"mode": "nrt: no RT knobs"})
            await self._warm_up(period)
            for k, v in self.knobs.items():
                log.info("real-time knob %s: %s", k, v)
            while True:
                why = await self._start_and_run(period)
                if why == "done":
                    self._end_session("run finished")
                    break
                if why == "hrt_fault" or not o.recover_s:
                    self._end_session(self.lost or f"plant safe hold: {self.plant_stops[-1]}")
                    if why == "plant_stop":
                        raise RuntimeError(f"plant went to safe hold: {self.plant_stops[-1]}")
                    break
                if why == "plant_stop":          # same session: hold off, then a new START
                    self.recoveries += 1
                    log.warning("recovery %d: plant in safe hold (%s); START again in %.1f s", self.recoveries,
                                self.plant_stops[-1], self.loop_cfg["recover_wait_s"])
                    await self._idle(self.loop_cfg["recover_wait_s"])
                    continue
                self._end_session(self.lost)
                log.error("plant lost (%s): stopped commanding; re-handshaking for up to %.1f s", self.lost,
                          o.recover_s)
                if not await self._reconnect(period):
                    break
                self.recoveries += 1
        finally:
            self.finished = True
            gc.enable()
            self._close_session()
            await asyncio.sleep(0.05)
            self._udp.close()
            self.ticklog.close()
        return self.summary(time.monotonic() - t_start)

    async def _open_session(self, period: float, tries: int) -> None:
        """Connect, HELLO/ACCEPT, CONFIGURE/ACCEPT: a new session (new id, new sequence numbers)."""
        o = self.opt
        loop = asyncio.get_running_loop()
        self.gen += 1
        gen = self.gen
        for attempt in range(tries):
            try:
                self._tcp, _ = await loop.create_connection(lambda: _Tcp(self, gen), *o.plant)
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            raise ConnectionError(f"plant not reachable at {o.plant[0]}:{o.plant[1]}")
        self.session = proto.Session(Role.CONTROLLER, o.key)
        self._msgs = asyncio.Queue()
        self.lost, self.latest, self.rx = None, None, None
        self._tcp.write(self.session.send(proto.Hello(proto.PROTOCOL_VERSION, "controller", "kbc7", MODEL.dof_names,
                                                      "effort", o.rate_hz, "rt_controller")))
        acc = await self._expect(proto.Accept, 10.0)
        self.rx = proto.DataReceiver(proto.State, MODEL, acc.session_id, o.key)
        self._plant_data = o.command_addr or (o.plant[0], acc.data_port)
        self.lim_lo, self.lim_hi = np.array(acc.u_min), np.array(acc.u_max)
        timeout = o.command_timeout_s or (1.0 if o.mode == "nrt" else 3 * period)
        state_port = o.announce_state_port or self._udp.get_extra_info("sockname")[1]
        self._tcp.write(self.session.send(proto.Configure(o.mode, state_port, o.rate_hz, timeout, o.scenario)))
        await self._expect(proto.Accept, 60.0)
        # the state stream counts as lost after as long as the plant waits for commands (>= 3 periods)
        self.state_timeout_ticks = max(self.loop_cfg["state_timeout_periods"], math.ceil(timeout / period))
        self.sessions.append({"session_id": f"{acc.session_id:#x}", "opened_s": self._wall(), "starts": 0,
                              "commands": 0, "ended_s": None, "end_reason": None, "last_command_s": None})
        log.info("session %#x opened (%s, %.0f Hz, command timeout %.3f s)", acc.session_id, o.mode.upper(),
                 o.rate_hz, timeout)

    def _wall(self) -> float:
        return round(time.monotonic() - self.t_wall0, 4)

    def _end_session(self, reason: str | None) -> None:
        rec = self.sessions[-1] if self.sessions else None
        if rec is not None and rec["ended_s"] is None:
            rec["ended_s"], rec["end_reason"] = self._wall(), reason
            if self.last_cmd_wall:
                rec["last_command_s"] = round(self.last_cmd_wall - self.t_wall0, 4)

    def _close_session(self) -> None:
        tcp = getattr(self, "_tcp", None)
        if tcp is None or tcp.is_closing():
            return
        try:
            if self.session.state.value == "RUNNING":
                self._tcp.write(self.session.send(proto.Stop("run finished")))
            if self.session.state.value not in ("CLOSED", "IDLE"):
                self._tcp.write(self.session.send(proto.Error("operator", "run finished")))
        except (proto.ProtocolError, AttributeError, RuntimeError):
            pass
        tcp.close()

    async def _idle(self, seconds: float) -> None:
        """Wait without commanding, keeping the STATE stream drained (uvloop serves the socket)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self.lost:
            await asyncio.sleep(0.01)

    async def _reconnect(self, period: float) -> bool:
        """Re-handshake with a plant that went away, for up to ``recover_s``; False if it stays away."""
        done = self.latest.t - self.t_sim0 if (self.latest is not None and self.t_sim0 is not None) else 0.0
        self.elapsed_offset += max(0.0, done)
        self.gen += 1                                    # the old connection's events are ignored from here
        self._close_session()
        end = time.monotonic() + self.opt.recover_s
        while time.monotonic() < end:
            try:
                await self._open_session(period, tries=1)
            except (ConnectionError, TimeoutError, RuntimeError, OSError) as exc:
                log.info("plant not back yet (%s)", exc)
                await asyncio.sleep(0.2)
                continue
            self.t_sim0 = None
            log.warning("re-handshake done: new session %s after %.2f s", self.sessions[-1]["session_id"],
                        self.sessions[-1]["opened_s"] - (self.sessions[-2]["ended_s"] or 0.0))
            return True
        self.lost = f"plant did not come back within {self.opt.recover_s} s"
        log.error("%s", self.lost)
        return False

    async def _start_and_run(self, period: float) -> str:
        """START, then the loop until the run is done or the plant is lost/stopped."""
        self.stack.started = False                      # the stack restarts from the measured configuration,
        self.stack.resuming = self.sessions[-1]["starts"] > 0   # continuing its trajectory after a safe hold
        self._stops_seen = len(self.plant_stops)
        pre: list[tuple[int, float]] = []
        if self.opt.mode != "nrt":
            # the stream's phase from the READY stream, before START: the plant's command timeout
            # (3 periods in HRT) runs from START, too short to align after it. STATEs queued during
            # the warm-up or the idle wait are read first and not taken (they were read late).
            self._drain_udp()
            n = self.loop_cfg["align_states"]
            pre = await self._collect_arrivals(n, (n + 3) * period)
        self._running_seen, self._start_wall = False, time.monotonic()
        self._tcp.write(self.session.send(proto.Start()))
        self.sessions[-1]["starts"] += 1
        if self.opt.mode == "nrt":
            return await self._run_nrt(period)
        return await self._run_fixed_rate(period, pre)

    async def _collect_arrivals(self, n: int, timeout_s: float) -> list[tuple[int, float]]:
        """(recv_ns, t_sim) of the next ``n`` STATEs (at most ``timeout_s``), recorded by
        on_datagram while this coroutine sleeps in the event loop: a busy wait here at
        SCHED_FIFO starved a plant sharing our CPU for 50-90 ms (measured)."""
        self._align = samples = []
        end = time.monotonic() + timeout_s
        shadowed = len(samples)
        while len(samples) < n and time.monotonic() < end and not self.lost:
            await asyncio.sleep(0.002)
            if len(samples) > shadowed and self._spare is not None and self.latest is not None:
                # a throwaway step per STATE keeps the stack's code and data warm up to START: after
                # the ~50 ms idle of aligning, the first live tick took 1.2-12.8 ms (15 runs; 0.5 hot)
                shadowed = len(samples)
                self._spare.step(self._measure(self.latest), 1.0 / self.opt.rate_hz)
        self._align = None
        return samples

    def _plant_stopped(self) -> bool:
        return len(self.plant_stops) > self._stops_seen

    def _not_running(self, st: proto.State) -> bool:
        """A plant that streams but never reports RUNNING after our START (it did not serve the
        session channel): counted as lost after ``[loop] start_timeout_s``, never silently run against."""
        if st.flags & proto.StateFlag.RUNNING:
            self._running_seen = True
            return False
        if self._running_seen or self._plant_stopped():
            return False
        if time.monotonic() - self._start_wall > self.loop_cfg["start_timeout_s"]:
            self.lost = f"plant not RUNNING {self.loop_cfg['start_timeout_s']} s after START"
            log.error("%s: stop commanding", self.lost)
            return True
        return False

    async def _warm_up(self, period: float, steps: int = 200) -> None:
        """Run a throwaway stack on the plant's READY-state stream before START, so that first
        calls (lazy imports, compiled-code page faults, filter matrices) are not paid in the loop."""
        end = time.monotonic() + 1.0
        while self.latest is None and time.monotonic() < end:
            self._drain_udp()
            await asyncio.sleep(0.005)
        self._spare = spare = AntiSwayStack(self.model, self.cfg, self.opt.modifier, self.opt.trajectory_scale)
        if self.latest is not None:
            meas = self._measure(self.latest)
        else:                                  # a plant that does not stream in READY: the initial configuration
            q0 = self.model.initial_q()
            meas = Measurement(0.0, q0, np.zeros(7), self.model.holding_efforts(q0), 0.0, 0.0, 0.0, 0.0)
        t0 = time.monotonic()
        for k in range(steps):
            spare.step(Measurement(meas.t + k * period, *list(vars(meas).values())[1:]), period)
        self.stack.step(meas, period)          # and the real one, then restart it at the first live state
        self.stack.started = False
        log.info("warm-up: %d stack steps in %.1f ms", steps, (time.monotonic() - t0) * 1e3)

    def _diagnose(self, late_us: float, compute_us: float, t_sim: float) -> None:
        """ros2_control-style thresholds (configs/controller.toml [diagnostics]), logged at most once a second."""
        d = self.cfg["diagnostics"]
        for name, v in (("lateness", late_us), ("compute", compute_us)):
            level = (logging.ERROR if v > d[f"error_{name}_us"] else logging.WARNING if v > d[f"warn_{name}_us"]
                     else None)
            if level is None:
                continue
            self.diag_counts[(name, level)] = self.diag_counts.get((name, level), 0) + 1
            now = time.monotonic()
            if now - self._diag_last.get(name, 0.0) >= 1.0:
                self._diag_last[name] = now
                log.log(level, "%s %.0f us over its %s threshold at t=%.2f s (%d such ticks so far)", name, v,
                        "error" if level == logging.ERROR else "warning", t_sim, self.diag_counts[(name, level)])

    def _elapsed(self, st: proto.State) -> float:
        """Simulated seconds since the run's first tick (the plant's clock may run before START)."""
        return self.elapsed_offset + (0.0 if self.t_sim0 is None else st.t - self.t_sim0)

    def _measure(self, st: proto.State) -> Measurement:
        q = np.array(st.q)
        f = np.array(st.f_applied)
        if st.flags & proto.StateFlag.SAFE_HOLD:
            # braked: the brakes, not the actuators, carry the load, and the plant presets its actuator
            # state to our first command on release; the SMC's actuator-state error (eq. (95)) is
            # taken against the holding efforts, so that first command is not a jolt
            f = self.model.holding_efforts(q, st.imu.rpy[0], st.imu.rpy[1])
        return Measurement(st.t, q, np.array(st.qd), f, st.imu.rpy[0], st.imu.rpy[1], st.imu.rpy_rate[0],
                           st.imu.rpy_rate[1], st.imu.rpy[2], (st.imu.acc[1], -st.imu.acc[0], st.imu.acc[2]))

    def _tick(self, st: proto.State, dt: float, now_ns: int, late_us: float, deadline_ns: int | None) -> None:
        """One stack step on state ``st`` and one COMMAND; timing recorded.

        The stack steps by the plant time since the previous state used (``dt`` is the
        nominal period, used for the first state and as the lower bound): after a skipped or
        stale tick its filters and rate limits advance by the time that really passed."""
        t0 = time.monotonic_ns()
        if self.t_sim0 is None:
            self.t_sim0 = st.t
        prev = self._t_prev
        # whole periods (the reference filter caches its matrices per step length)
        step_dt = dt if prev is None or not self.stack.started else dt * min(20, max(1, round((st.t - prev) / dt)))
        self._t_prev = st.t
        meas = self._measure(st)
        try:
            out = self.stack.step(meas, step_dt)
            u = out.efforts
            ok = bool(np.all(np.isfinite(u)))
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            log.error("stack failed at t=%.3f: %s", st.t, exc)
            out, ok = None, False
        flags = 0
        if not ok:
            self.stats.nonfinite += 1
            self._nonfinite_run += 1
            log.error("ALARM non-finite command at t=%.3f suppressed; holding the last command", st.t)
            u = self.last_cmd_u if self.last_cmd_u is not None else np.zeros(5)
            flags |= CommandFlag.HOLD
            if self._nonfinite_run >= self.loop_cfg["nonfinite_stop_ticks"]:
                # holding a command (possibly saturated) for ever is not safe: STOP, plant to safe hold
                self.lost = f"{self._nonfinite_run} non-finite results in a row at t={st.t:.3f} s: STOP sent"
                log.error("ALARM %s", self.lost)
                self._send_stop("fault: non-finite control output")
                return
        else:
            self._nonfinite_run = 0
        uc = np.clip(u, self.lim_lo, self.lim_hi)
        if np.any(uc != u):
            self.stats.clamped += 1
        if self.opt.stall_at_s is not None and st.t >= self.opt.stall_at_s:
            time.sleep(self.opt.stall_ms / 1e3)              # test hook: a forced deadline miss
            self.opt.stall_at_s = None
        t1 = time.monotonic_ns()
        if deadline_ns is not None and t1 > deadline_ns + int(dt * 1e9):
            flags |= CommandFlag.DEADLINE_MISSED
        cmd = proto.Command(self.rx.session_id, self.seq.next(), time.monotonic_ns(), tuple(float(x) for x in uc),
                            st.seq, st.send_time_ns, self.latest_recv_ns, int(flags))
        self._send_command(cmd)
        self.last_cmd_u = uc
        compute_us = (t1 - t0) / 1e3
        self._diagnose(late_us, compute_us, st.t)
        self.stats.record("compute", compute_us)
        self.stats.record("lateness", late_us)
        self.stats.record("state_age", (now_ns - st.send_time_ns) / 1e3)
        if st.cmd_rtt_ns:
            self.stats.record("rtt", st.cmd_rtt_ns / 1e3)
        l8 = out.l8 if out is not None else math.nan
        self.ticklog.append((self._elapsed(st), *st.payload_deck, *(out.payload_desired if out is not None else [math.nan] * 3),
                          l8, out.x_d[3] if out is not None else math.nan, *st.q,
                          *(out.q_d if out is not None else [math.nan] * 7), *uc,
                          *(out.xi if out is not None else [math.nan] * 4), late_us, compute_us,
                          (now_ns - st.send_time_ns) / 1e3, st.cmd_rtt_ns / 1e3, st.flags))

    def _replay(self, st: proto.State) -> None:
        """Answer an NRT re-send (same t, new seq: our COMMAND or its STATE was lost) with the
        command already computed for that t, without stepping the stack: a lossy link then
        costs wall time only, and the run stays bit-identical to a clean one."""
        cmd = proto.Command(self.rx.session_id, self.seq.next(), time.monotonic_ns(),
                            tuple(float(x) for x in self.last_cmd_u), st.seq, st.send_time_ns, self.latest_recv_ns, 0)
        self._send_command(cmd)
        self.stats.replayed += 1

    def _send_command(self, cmd: proto.Command) -> None:
        """One COMMAND, ``copies`` times back to back, byte-identical (the plant drops the repeats)."""
        data = proto.encode(cmd, self.opt.key)
        for _ in range(self.copies):
            self._udp.sendto(data, self._plant_data)
        self.stats.commands_sent += 1
        self.sessions[-1]["commands"] += 1
        self.last_cmd_wall = time.monotonic()

    async def _run_nrt(self, period: float) -> None:
        used = 0
        last_progress = 0.0
        while not self.lost:
            if self.latest is not None and self.latest.seq > used:
                st = self.latest
                used = st.seq
                if self._not_running(st):
                    return "lost"
                if self._elapsed(st) >= self.opt.duration_s:
                    return "done"
                if self.stack.started and st.t == self._t_prev and self.last_cmd_u is not None:
                    self._replay(st)          # a re-send of a state already answered (SPEC.md section 5)
                    continue
                now = time.monotonic_ns()
                self._tick(st, period, now, 0.0, None)
                self.stats.ticks += 1
                if self.opt.progress and time.monotonic() - last_progress > 1.0:
                    last_progress = time.monotonic()
                    print(f"PROGRESS {self._elapsed(st):.2f} {self.opt.duration_s:.2f} {self.stats.deadline_misses}",
                          flush=True)
            self._drain_udp()
            await asyncio.sleep(0)
            if self._plant_stopped():
                return "plant_stop"
        return "lost"

    async def _run_fixed_rate(self, period: float, pre: list[tuple[int, float]]) -> None:
        p_ns = int(period * 1e9)
        margin = self.loop_cfg["spin_margin_s"]
        grace_ns = int(self.loop_cfg["late_state_grace_frac"] * p_ns)
        fine_spin = min(self.loop_cfg["fine_spin_s"], 0.5 * period)
        # phase-lock to the plant's paced stream: the first deadline is phase_offset after the
        # stream's phase, the earliest recv - t_sim of [loop] align_states STATEs read before
        # START (rt_controller/phase_lock.py arrival_anchor_ns: robust to a state read late),
        # rolled on to the next period to come. A plant that does not stream before START is
        # aligned on the first two STATEs after it (the minimum skips the one answering START).
        # Each tick then stays phase_offset after its state's arrival with a slow loop (10% of
        # the error per tick, at most 0.5 ms), which also follows clock drift between hosts.
        lc = self.loop_cfg
        samples = pre or await self._collect_arrivals(2, 2.0)
        phase = PhaseOffset(p_ns, lc["phase_offset_frac"], lc["phase_offset_max_frac"],
                            int(lc["phase_margin_s"] * 1e9), lc["phase_offset_adaptive"])
        self.phase = phase
        if not samples:
            self.lost = self.lost or "no STATE within 2 s of START"
            log.error("%s: stop commanding", self.lost)
            return "lost"
        deadline = arrival_anchor_ns(samples) + phase.offset_ns
        now = time.monotonic_ns()
        if deadline <= now:
            deadline += ((now - deadline) // p_ns + 1) * p_ns
        rel = [r - int(round(t * 1e9)) for r, t in samples]
        log.info("phase aligned on %d STATEs%s: read-time spread %.0f us, first deadline in %.0f us", len(samples),
                 " before START" if pre else " after START", (max(rel) - min(rel)) / 1e3, (deadline - now) / 1e3)
        used = 0
        stale = 0
        last_line = time.monotonic()
        while not self.lost:
            if self._plant_stopped() and self.opt.recover_s:
                return "plant_stop"
            wait = (deadline - time.monotonic_ns()) / 1e9 - margin
            if wait > 0:
                await asyncio.sleep(wait)                     # coarse: the event loop (1 ms timers)
            else:
                await asyncio.sleep(0)                        # serve the session channel every tick
            self._drain_udp()
            fine = (deadline - time.monotonic_ns()) / 1e9 - fine_spin
            if fine > 0:
                time.sleep(fine)                              # fine: the kernel's timer (~0.1 ms), CPU free
            while True:                                       # spin to the deadline, draining UDP
                self._drain_udp()
                now = time.monotonic_ns()
                if now >= deadline:
                    break
            late_us = (now - deadline) / 1e3
            if now - deadline > p_ns:                        # overrun: skip, no burst catch-up
                skip = (now - deadline) // p_ns
                self.stats.skipped_cycles += skip
                self.stats.miss("late_wakeup", self.latest.t if self.latest else 0.0, now / 1e9)
                deadline += skip * p_ns
                if self.opt.mode == "hrt":
                    return self._hrt_fault("late_wakeup", self.latest.t if self.latest else 0.0)
            this_deadline = deadline
            deadline += p_ns
            self.stats.ticks += 1
            st = self.latest
            if st is not None and st.seq <= used and grace_ns:
                # no fresh STATE yet: wait up to the grace for a late one (a plant hiccup of a few
                # ms); its command still reaches the plant before its next period
                # (in the kernel, woken by the datagram: spinning here at SCHED_FIFO could starve
                # the very plant whose STATE we wait for, if it shares our CPU)
                end = this_deadline + grace_ns
                while self.latest.seq <= used:
                    rem = (end - time.monotonic_ns()) / 1e9
                    if rem <= 0:
                        break
                    select.select((self._udp_sock,), (), (), rem)
                    self._drain_udp()
                if self.latest.seq > used:
                    st, now = self.latest, time.monotonic_ns()     # its age is taken from now on
                    self.stats.late_states += 1
            if st is None or st.seq <= used:
                stale += 1
                if self.latest is not None:
                    self.stats.miss("stale_state", st.t, now / 1e9)
                    if self.opt.mode == "hrt":
                        return self._hrt_fault("stale_state", st.t)
                if stale >= self.state_timeout_ticks and self.latest is not None:
                    log.error("state stream lost: no fresh STATE for %d periods; stop commanding", stale)
                    self.lost = "state stream lost"
                if self._plant_stopped():
                    return "plant_stop"
                continue
            stale = 0
            used = st.seq
            if self._not_running(st):
                return "lost"
            phase.observe(self.latest_recv_ns, st.t)
            phase_err = this_deadline - (self.latest_recv_ns + phase.offset_ns)    # a late state pulls it later
            deadline -= max(-500_000, min(500_000, phase_err // 10))
            if not self._running_seen:
                continue        # a STATE sent before the plant took our START: its echo would be refused
            if self._elapsed(st) >= self.opt.duration_s:
                return "done"
            self._tick(st, period, now, late_us, this_deadline)
            if time.monotonic_ns() > this_deadline + p_ns:
                self.stats.miss("long_compute", st.t, now / 1e9)
                if self.opt.mode == "hrt":
                    return self._hrt_fault("long_compute", st.t)
            if self._plant_stopped() and not (st.flags & proto.StateFlag.RUNNING):
                return "plant_stop"
            if self.opt.progress and time.monotonic() - last_line > 1.0:
                last_line = time.monotonic()
                lv = self.stats.live
                print(f"PROGRESS {self._elapsed(st):.2f} {self.opt.duration_s:.2f} {self.stats.deadline_misses} "
                      f"{lv['lateness'].quantile(0.99):.0f} {lv['compute'].quantile(0.99):.0f} "
                      f"{lv['rtt'].quantile(0.99):.0f}", flush=True)
                log.info(self.stats.line())
        return "lost"

    def _send_stop(self, reason: str) -> None:
        """STOP on the session channel (plant to safe hold); a session already closing is not an error."""
        try:
            self._tcp.write(self.session.send(proto.Stop(reason)))
        except (proto.ProtocolError, RuntimeError):
            pass

    def _hrt_fault(self, cause: str, t: float) -> str:
        """HRT (protocol/SPEC.md section 5): our own missed deadline -> STOP, stop commanding."""
        self.hrt_fault = f"{cause} at t={t - (self.t_sim0 or 0.0):.3f} s"
        log.error("HRT deadline miss (%s): STOP sent, commanding stopped", self.hrt_fault)
        self._send_stop("deadline_miss")
        self.lost = f"HRT deadline miss ({self.hrt_fault})"
        return "hrt_fault"

    # ---------------------------------------------------------------- results
    def rmse(self) -> dict:
        """Payload tracking RMSE (m) over the scenario window (rt_controller/ticklog.py)."""
        return self.ticklog.rmse()

    def summary(self, wall_s: float) -> dict:
        rx = self.rx.stats if self.rx else None
        return {
            "mode": self.opt.mode, "rate_hz": self.opt.rate_hz, "ticks": self.stats.ticks,
            "deadline_misses": self.stats.deadline_misses, "miss_causes": dict(self.stats.miss_causes),
            "skipped_cycles": self.stats.skipped_cycles, "replayed_commands": self.stats.replayed,
            "command_copies": self.copies,
            "late_states": self.stats.late_states,
            "nonfinite_suppressed": self.stats.nonfinite,
            "clamped_commands": self.stats.clamped, "wall_s": wall_s,
            "diagnostics": {f"{n}_{logging.getLevelName(lv).lower()}": c for (n, lv), c in self.diag_counts.items()},
            "timing_us": {k: self.stats.pct(k) for k in ("lateness", "compute", "rtt", "state_age")},
            "datagrams": {"sent": self.stats.commands_sent, "received": rx.received if rx else 0,
                          "lost": rx.lost if rx else 0, "rejected": rx.rejected_total if rx else 0,
                          "duplicated": rx.duplicated if rx else 0, "reordered": rx.reordered if rx else 0},
            "realtime_knobs": self.knobs, "plant_stops": self.plant_stops, "lost": self.lost,
            "sim_time_s": self.ticklog.last_t, "t_wall0_monotonic": self.t_wall0, "sessions": self.sessions, "recoveries": self.recoveries,
            "hrt_fault": self.hrt_fault,
            "phase_offset_us": round(self.phase.offset_ns / 1e3, 1) if self.phase else None, "rejected_by_reason": dict(rx.rejected) if rx else {},
        }

    CSV_HEADER = (["t", "payload_x", "payload_y", "payload_z", "desired_x", "desired_y", "desired_z", "l8", "l_d"]
                  + [f"q_{n}" for n in MODEL.dof_names] + [f"qdes_{n}" for n in MODEL.dof_names]
                  + [f"u_{n}" for n in proto.ACTUATORS] + ["xi_x", "xi_y", "xi_z", "xi_l"]
                  + ["lateness_us", "compute_us", "state_age_us", "rtt_us", "flags"])

    def write(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.ticklog.close()                     # ticks.csv was streamed during the run
        self.stats.save(out / "hdr")
        with open(out / "misses.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_sim", "t_wall", "cause"])
            w.writerows(self.stats.misses)
