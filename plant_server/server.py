"""The plant process: the twin behind protocol v1 (protocol/SPEC.md), on asyncio/uvloop.

One controller session at a time (a second one is refused with REJECT ``busy``). The
TCP session channel and UDP data channel are served by the event loop; physics runs in
the same thread, between socket events, so pybullet is only ever touched from one thread.

Modes (SPEC.md section 5):
  NRT  the twin steps one state period when the COMMAND answering the current STATE
       arrives; unanswered, the STATE is re-sent (same t, new seq) every
       ``command_timeout / NRT_ATTEMPTS``, and after the command timeout the plant goes to
       safe hold;
  SRT  the twin runs on the wall clock, applies the newest valid command, counts periods
       with no fresh command (LATE_COMMAND), brakes while no command came for [safety]
       stale_brake_s (still RUNNING: the next command releases them), and goes to safe
       hold after the timeout;
  HRT  as SRT, but a period without a fresh command is a fault: safe hold at once.
Safe hold: actuated joints braked, zero effort, STATE still streamed with SAFE_HOLD, STOP
sent on the session channel (reason ``command_timeout`` / ``deadline_miss``); commands
are applied again only after a new START. Brakes also hold from START until the first
valid command; on release the actuators take over the load the brakes carried (bumpless).
"""
from __future__ import annotations

import asyncio
import gc
import json
import logging
import math
import secrets
import socket
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import protocol as proto
from protocol import Mode, Role, SessionState, StateFlag
from protocol.datachannel import StreamStats
from protocol.limits import NRT_ATTEMPTS

from .config import CONFIGS, PlantConfigError, check_table, read_toml
from .ship_motion import load_ship_motion
from .twin import CraneTwin, PayloadPulse, Perturbation

log = logging.getLogger("crane-plant")
MODEL = proto.MODELS["kbc7"]
SCENARIO_PLANT = {"ship": "str", "ship_seed": "int", "mass_scale": "float", "time_constant_scale": "float",
                  "pulse_force_deck": ("vec", 3), "pulse_start_s": "float", "pulse_duration_s": "float"}


def load_scenario(name: str, scenario_dir: Path = CONFIGS / "scenarios") -> dict:
    """The [meta] and [plant] tables of a scenario file ([controller] belongs to the controller)."""
    if not name or "/" in name or name.startswith("."):
        raise PlantConfigError(f"scenario name {name!r}: expected a file name in {scenario_dir}")
    path = scenario_dir / f"{name}.toml"
    import tomllib
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise PlantConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise PlantConfigError(f"{path}: not valid TOML: {exc}") from None
    for k in ("meta", "plant"):
        if not isinstance(raw.get(k), dict):
            raise PlantConfigError(f"{path}: [{k}]: missing table")
    meta = check_table(path, "meta", raw["meta"], {"name": "str", "description": "str", "duration_s": "float"})
    return {"meta": meta, "plant": check_table(path, "plant", raw["plant"], SCENARIO_PLANT)}


def _merge(a: StreamStats, b: StreamStats) -> StreamStats:
    return StreamStats(a.received + b.received, a.lost + b.lost, a.duplicated + b.duplicated,
                       a.reordered + b.reordered, a.rejected + b.rejected)


@dataclass
class PlantStats:
    states_sent: int = 0
    commands_applied: int = 0
    late_periods: int = 0
    stale_brakes: int = 0         # SRT: brakes applied on a stale command ([safety] stale_brake_s)
    safe_holds: Counter = field(default_factory=Counter)
    sessions: int = 0
    refused: Counter = field(default_factory=Counter)
    ended_sessions: StreamStats = field(default_factory=StreamStats)   # COMMAND counters of closed sessions

    def as_dict(self, current: "StreamStats | None") -> dict:
        """All counters; ``commands`` sums the COMMAND stream over every session (plus the open one)."""
        tot = StreamStats()
        for st in (self.ended_sessions, current):
            if st is None:
                continue
            tot.received += st.received
            tot.lost += st.lost
            tot.duplicated += st.duplicated
            tot.reordered += st.reordered
            tot.rejected.update(st.rejected)
        rej = tot.rejected + Counter({f"refused_{k}": v for k, v in self.refused.items() if k == "no_session"})
        return {"states_sent": self.states_sent, "commands_applied": self.commands_applied,
                "late_periods": self.late_periods, "stale_brakes": self.stale_brakes,
                "safe_holds": dict(self.safe_holds), "sessions": self.sessions,
                "refused": dict(self.refused),
                "commands": {**tot.as_dict(), "rejected": sum(rej.values()), "rejected_by_reason": dict(rej)}}


class Plant:
    """Session logic and pacing; transports call in, the twin is stepped here."""

    def __init__(self, crane_file: Path, plant_file: Path | None, key: bytes | None, host: str,
                 scenario_dir: Path = CONFIGS / "scenarios", gui: bool = False) -> None:
        self.crane_file, self.plant_file, self.key, self.host = crane_file, plant_file, key, host
        self.scenario_dir, self.gui = scenario_dir, gui
        self.stats = PlantStats()
        self.twin: CraneTwin | None = None
        self._twin_key = None
        self.udp: asyncio.DatagramTransport | None = None
        self.udp_sock: socket.socket | None = None   # the same socket, read directly by drain()
        self.conn: SessionConnection | None = None
        self.rx: proto.DataReceiver | None = None
        self._seq = proto.SequenceCounter()
        self.dest = None
        self.mode = Mode.SRT
        self.period = 0.01
        self.timeout = 0.03
        self.running = False          # session RUNNING and not stopped by the plant
        self.braked = True
        self.stale_braked = False     # braked by brake_if_stale (released by the next valid command)
        self.start_seq = 0
        self.last_state: proto.State | None = None
        self.pending: set[int] = set()  # NRT: seqs of the STATE(s) of the current step
        self.last_cmd: proto.Command | None = None
        self.last_cmd_wall = 0.0
        self.cmd_rtt_ns = 0
        self.fresh = False
        self.integrated = False       # SRT/HRT: this period already integrated (integrate_on_command)
        self.nrt_resends = 0
        self.copies: int | None = None  # STATE copies (None: [pacing] state_copies)
        self._task: asyncio.Task | None = None
        self.build_twin({"ship": "level", "ship_seed": 0, "mass_scale": 1.0, "time_constant_scale": 1.0,
                         "pulse_force_deck": (0.0, 0.0, 0.0), "pulse_start_s": math.inf, "pulse_duration_s": 0.0})

    # ------------------------------------------------------------------ twin
    def build_twin(self, sc: dict) -> None:
        key = tuple(sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in sc.items()))
        if key == self._twin_key and self.twin is not None:
            self.reset_twin()
            return
        if self.twin is not None:
            self.twin.close()
        ship = load_ship_motion(sc["ship"], seed=sc["ship_seed"])
        self.twin = CraneTwin(self.crane_file, ship, self.plant_file,
                              Perturbation(sc["mass_scale"], sc["time_constant_scale"]),
                              PayloadPulse(tuple(sc["pulse_force_deck"]), sc["pulse_start_s"], sc["pulse_duration_s"]),
                              gui=self.gui)
        self._twin_key = key
        self.reset_twin()
        # the twin's long-lived objects out of the collector's sight: a full collection of
        # them in the middle of a state period would delay the STATE by milliseconds
        gc.collect()
        gc.freeze()

    def reset_twin(self) -> None:
        tw = self.twin
        init = tw.crane["initial"]
        q = np.array([init["theta0"], init["d1"], init["d2"], init["d3"], 0.0, init["theta6"], init["theta7"]])
        dep = tw.dependent(q)
        lc = tw.geo.rope_length(dep["theta1"], dep["theta2"], q[3], dep["theta5"])
        q[4] = (init["l8"] + lc) / tw.geo.r_w                  # θw from l8 = r_w θw − l_c (eq. (8))
        tw.reset(q)
        self._brake()

    def _brake(self, stale: bool = False) -> None:
        """Brakes on, zero effort (the twin's hold); ``stale``: applied by brake_if_stale."""
        self.twin.set_hold(True)
        self.braked, self.stale_braked = True, stale

    @property
    def steps_per_state(self) -> int:
        return max(1, round(self.period / self.twin.dt))

    # ------------------------------------------------------------------ session events
    def on_hello(self, conn: "SessionConnection", hello: proto.Hello) -> proto.Accept | proto.Reject:
        if self.conn is not None and self.conn is not conn:
            self.stats.refused["busy"] += 1
            return proto.Reject("busy", "another controller session is active")
        rej = proto.negotiate(hello, ("kbc7",))
        if rej is not None:
            self.stats.refused[rej.reason] += 1
            log.warning("refused HELLO: %s (%s)", rej.reason, rej.detail)
            return rej
        self.conn = conn
        sid = secrets.randbits(63) | 1
        self.rx = proto.DataReceiver(proto.Command, MODEL, sid, self.key)
        self._seq = proto.SequenceCounter()
        self.stats.sessions += 1
        log.info("session %#x opened by %s (%s, %.0f Hz)", sid, conn.peer, hello.software or "?", hello.rate_hz)
        return self._accept(sid, "HELLO")

    def _accept(self, sid: int, answers: str) -> proto.Accept:
        sat = self.twin.act.saturation
        return proto.Accept(sid, answers, self.udp.get_extra_info("sockname")[1], 1.0 / self.period,
                            1.0 / self.twin.dt, tuple(-sat), tuple(sat))

    def on_configure(self, conn, cfg: proto.Configure) -> proto.Accept | proto.Reject:
        rej = proto.check_configure(cfg)
        if rej is not None:
            return rej
        if cfg.scenario:
            try:
                sc = load_scenario(cfg.scenario, self.scenario_dir)
            except PlantConfigError as exc:
                return proto.Reject("out_of_range", str(exc)[:120])
            self.build_twin(sc["plant"])
            log.info("scenario %s: %s", cfg.scenario, sc["meta"]["description"])
        self.mode = Mode(cfg.mode)
        self.period = 1.0 / cfg.state_rate_hz
        self.timeout = cfg.command_timeout_s
        self.dest = (conn.peer[0], cfg.state_port)
        self._restart_pacer()
        return self._accept(self.rx.session_id, "CONFIGURE")

    def on_start(self) -> None:
        self.running = True
        self._brake()
        self.start_seq = self._seq.value + 1
        self.last_cmd, self.fresh, self.nrt_resends = None, False, 0
        self.integrated = False
        self.last_cmd_wall = time.monotonic()
        log.info("START (%s, state %.0f Hz, timeout %.3f s)", self.mode.value.upper(), 1 / self.period, self.timeout)
        self.send_state(new_step=True)

    def on_stop(self, reason: str = "") -> None:
        self.running = False
        self._brake()
        log.info("STOP from controller %s", reason)

    def on_reset(self) -> None:
        self.running = False
        self.reset_twin()
        self.integrated = False
        log.info("RESET to the initial configuration")

    def on_session_end(self, conn, why: str) -> None:
        if conn is not self.conn:
            return
        if self.rx is not None:
            self.stats.ended_sessions = _merge(self.stats.ended_sessions, self.rx.stats)
        self.conn, self.rx, self.dest = None, None, None
        self.running = False
        self._brake()
        log.info("session ended (%s): safe hold", why)

    def safe_hold(self, reason: str) -> None:
        """Brakes on, zero effort, tell the controller; commands only after a new START."""
        if not self.running:
            return
        self.running = False
        self._brake()
        self.stats.safe_holds[reason] += 1
        log.warning("SAFE HOLD at t=%.3f s: %s (last valid command %.3f s ago)", self.twin.t, reason,
                    time.monotonic() - self.last_cmd_wall)
        if self.conn is not None:
            self.conn.send_stop(reason)

    # ------------------------------------------------------------------ data channel
    def on_datagram(self, data: bytes) -> None:
        if self.rx is None:
            self.stats.refused["no_session"] += 1
            return
        cmd = self.rx.receive(data)
        if cmd is None or not self.running:
            return
        if self.last_state is None or cmd.echo_seq < self.start_seq or cmd.echo_seq > self.last_state.seq:
            self.rx.stats.rejected["stale_echo"] += 1
            return
        if self.mode is Mode.NRT and cmd.echo_seq not in self.pending:
            self.rx.stats.rejected["stale_echo"] += 1
            return
        now_ns = time.monotonic_ns()
        self.cmd_rtt_ns = max(0, now_ns - cmd.echo_time_ns)
        self.last_cmd, self.last_cmd_wall, self.fresh = cmd, now_ns / 1e9, True
        self.stats.commands_applied += 1
        if self.braked:
            # bumpless: the actuators take over the load the brakes carried (not the first command:
            # a sliding mode controller's output chatters between its limits, and presetting to a
            # saturated first command dropped the boom after a safe hold)
            self.twin.act.preset_output(self.twin.brake_efforts())
            self.twin.set_hold(False)
            self.braked = self.stale_braked = False
        self.twin.command(cmd.u)
        if self.mode is Mode.NRT:
            self.nrt_resends = 0
            self.integrate()
            self.send_state(new_step=True)
        elif (not self.integrated and cmd.echo_seq == self.last_state.seq
              and self.twin.cfg["pacing"]["integrate_on_command"]):
            # the command for the coming period is here: integrate it now, in the period's
            # slack, and send the STATE at the boundary (SPEC.md section 5). The result is the
            # same as integrating at the boundary; a later command in this period (a second
            # answer to the same STATE) applies from the next period on.
            self.integrate()
            self.integrated = True

    def integrate(self) -> None:
        """One state period of physics on the command held now."""
        for _ in range(self.steps_per_state):
            self.twin.step()

    def send_state(self, new_step: bool) -> None:
        if self.dest is None or self.rx is None:
            return
        st = self.twin.state()
        flags = 0
        if self.braked or st.hold:
            flags |= StateFlag.SAFE_HOLD
        if st.saturated:
            flags |= StateFlag.SATURATED
        if self.running:
            flags |= StateFlag.RUNNING
        if st.disturbance:
            flags |= StateFlag.DISTURBANCE
        if self.running and self.mode is not Mode.NRT and not self.fresh and self.last_state is not None \
                and (not self.braked or self.stale_braked):
            flags |= StateFlag.LATE_COMMAND
        sp = st.ship_pos
        msg = proto.State(
            self.rx.session_id, self._seq.next(), time.monotonic_ns(), st.t, tuple(st.q), tuple(st.qd),
            tuple(st.f_applied),
            proto.Imu((sp[3], sp[4], sp[5]), tuple(st.ship_vel[3:]), (sp[0], sp[1], sp[2]), tuple(st.ship_vel[:3]),
                      tuple(st.ship_acc[:3])),
            tuple(st.payload_deck), tuple(st.payload_world),
            self.last_cmd.seq if self.last_cmd else 0, self.cmd_rtt_ns, int(flags))
        if new_step:
            self.pending = {msg.seq}
        else:
            self.pending.add(msg.seq)
        self.last_state = msg
        try:
            data = proto.encode(msg, self.key)
            for _ in range(self.copies or self.twin.cfg["pacing"]["state_copies"]):
                self.udp.sendto(data, self.dest)     # byte-identical: the controller drops the repeats
            self.stats.states_sent += 1
        except (OSError, proto.ProtocolError) as exc:
            log.error("could not send STATE: %s", exc)

    # ------------------------------------------------------------------ pacing
    def _restart_pacer(self) -> None:
        self.integrated = False
        if self._task is not None:
            self._task.cancel()
        self._task = asyncio.get_running_loop().create_task(self._pace())

    async def _pace(self) -> None:
        """SRT/HRT: one state period per tick on absolute deadlines; NRT: the command watchdog."""
        period = self.period
        nxt = time.monotonic() + period
        while True:
            # coarse sleep, then spin the last [pacing] spin_margin_s (uvloop timers have 1 ms resolution)
            # (always one pass through the event loop per period, so that commands and the
            # session channel are served even at 1 kHz), then a kernel sleep to [pacing]
            # fine_spin_s before it (~0.1 ms precision, CPU free), then spin
            pc = self.twin.cfg["pacing"]
            delay = nxt - time.monotonic() - pc["spin_margin_s"]
            await asyncio.sleep(max(0.0, delay))
            fine = nxt - time.monotonic() - min(pc["fine_spin_s"], 0.5 * period)
            if fine > 0:
                time.sleep(fine)
            while time.monotonic() < nxt:
                pass
            # commands that arrived while we slept in the kernel or spun are applied before this
            # period's check (the event loop would serve them only after it: the HRT deadline
            # was 1.5 ms before the period, and SRT flagged such commands LATE)
            self.drain()
            now = time.monotonic()
            if now - nxt > period:                              # overrun: skip, do not burst
                nxt += period * math.floor((now - nxt) / period)
            nxt += period
            self.period_boundary(now)

    def period_boundary(self, now: float) -> None:
        """The work of one period boundary at wall time ``now`` (s, CLOCK_MONOTONIC); the
        pacer calls it, tests call it directly. SRT/HRT: count a period without a fresh
        command (HRT: safe hold), time out, integrate the period unless the command
        answering the newest STATE already did (integrate_on_command), send the STATE.
        NRT: the command watchdog."""
        if self.dest is None:
            return
        if self.mode is Mode.NRT:
            self._nrt_watchdog(now)
            return
        if self.running and (not self.braked or self.stale_braked):
            if not self.fresh:
                self.stats.late_periods += 1
                if self.mode is Mode.HRT:
                    self.safe_hold("deadline_miss")
        if self.running and now - self.last_cmd_wall > self.timeout:
            self.safe_hold("command_timeout")
        self.brake_if_stale(now)
        if not self.integrated:                           # no answer to the newest STATE yet
            self.integrate()
        self.send_state(new_step=True)
        self.fresh = False
        self.integrated = False

    def brake_if_stale(self, now: float) -> None:
        """SRT: brake when no valid command came for [safety] stale_brake_s (0: never), and stay
        RUNNING: the next valid command releases the brakes (bumpless, as after START). A held
        command is a guess that ages; a sliding-mode output held for tens of periods (a
        controller stalled for 0.25 s) drove the winch 0.15 m off, and braking is what a
        hydraulic crane's centred valves and load-holding valves do (SPEC.md section 5)."""
        lim = self.twin.cfg["safety"]["stale_brake_s"]
        if (self.mode is Mode.SRT and self.running and not self.braked and lim > 0
                and now - self.last_cmd_wall > lim):
            self._brake(stale=True)
            self.stats.stale_brakes += 1
            log.warning("stale-command brake at t=%.3f s: no valid command for %.0f ms", self.twin.t,
                        1e3 * (now - self.last_cmd_wall))

    def drain(self) -> None:
        """Handle every datagram waiting on the data socket now (non-blocking)."""
        sock = self.udp_sock
        while sock is not None:
            try:
                data = sock.recv(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("UDP error: %s", exc)
                return
            try:
                self.on_datagram(data)
            except Exception:                          # never let one datagram take the plant down
                log.exception("datagram handling failed")

    def _nrt_watchdog(self, now: float) -> None:
        if not self.running:
            if self.last_state is None or now - self.last_cmd_wall > 0.1:
                self.last_cmd_wall = now
                self.send_state(new_step=True)            # READY: keep the controller informed
            return
        waited = now - self.last_cmd_wall
        if waited > self.timeout:
            self.safe_hold("command_timeout")
            return
        if waited > self.timeout * (self.nrt_resends + 1) / NRT_ATTEMPTS:
            self.nrt_resends += 1
            self.send_state(new_step=False)               # same t, new seq: a lost datagram cannot stall


class DataProtocol(asyncio.DatagramProtocol):
    def __init__(self, plant: Plant) -> None:
        self.plant = plant

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            self.plant.on_datagram(data)
        except Exception:                                  # never let one datagram take the plant down
            log.exception("datagram handling failed")

    def error_received(self, exc) -> None:
        log.debug("UDP error: %s", exc)


class SessionConnection(asyncio.Protocol):
    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.session = proto.Session(Role.PLANT, plant.key)
        self.transport = None
        self.peer = ("?", 0)

    def connection_made(self, transport) -> None:
        self.transport = transport
        self.peer = transport.get_extra_info("peername")[:2]

    def _send(self, msg) -> None:
        self.transport.write(self.session.send(msg))

    def send_stop(self, reason: str) -> None:
        try:
            if self.session.state is SessionState.RUNNING:
                self._send(proto.Stop(reason))
        except proto.ProtocolError:
            pass

    def data_received(self, data: bytes) -> None:
        self.session.receive_data(data)
        try:
            while (msg := self.session.next_event()) is not None:
                self._handle(msg)
        except proto.ProtocolError as exc:
            log.warning("session error from %s: %s", self.peer, exc)
            try:
                self.transport.write(proto.encode(proto.Error(exc.reason.value, exc.detail[:100]), self.plant.key))
            except proto.ProtocolError:
                pass
            self.transport.close()

    def _handle(self, msg) -> None:
        p = self.plant
        if isinstance(msg, proto.Hello):
            self._send(p.on_hello(self, msg))
            if self.session.state is SessionState.CLOSED:
                self.transport.close()
        elif isinstance(msg, proto.Configure):
            self._send(p.on_configure(self, msg))
        elif isinstance(msg, proto.Start):
            if self.session.state is SessionState.RUNNING and p.conn is self:
                p.on_start()
        elif isinstance(msg, proto.Stop):
            p.on_stop(msg.reason)
        elif isinstance(msg, proto.Reset):
            p.on_reset()
        elif isinstance(msg, proto.Heartbeat):
            self._send(proto.Heartbeat(msg.counter, time.monotonic_ns()))
        elif isinstance(msg, proto.Error):
            log.info("controller sent ERROR %s: %s", msg.reason, msg.detail)
            self.transport.close()

    def connection_lost(self, exc) -> None:
        self.plant.on_session_end(self, "connection closed" if exc is None else str(exc))


async def serve(plant: Plant, port: int, data_port: int, ready=None) -> None:
    loop = asyncio.get_running_loop()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((plant.host, data_port))
    sock.setblocking(False)
    udp, _ = await loop.create_datagram_endpoint(lambda: DataProtocol(plant), sock=sock)
    plant.udp, plant.udp_sock = udp, sock
    server = await loop.create_server(lambda: SessionConnection(plant), plant.host, port)
    ports = {"session_port": server.sockets[0].getsockname()[1], "data_port": udp.get_extra_info("sockname")[1]}
    log.info("listening on %s: session %d, data %d", plant.host, ports["session_port"], ports["data_port"])
    print("LISTENING " + json.dumps(ports), flush=True)
    if ready is not None:
        ready(ports)
    async with server:
        await server.serve_forever()
