"""The plant's session logic, modes and safety, sans-I/O: a backend behind protocol v1.

Transports call in (``on_hello``, ``on_configure``, ``on_start``, ``on_datagram``, ...,
``period_boundary``) and get out through two callables the transport supplies:
``transmit(data, addr)`` sends a datagram, ``conn.send_stop(reason)`` a STOP on the
session channel. plant_server/server.py wraps it in asyncio sockets and a pacer; the
in-process runner (runner/lockstep.py) wires it straight to the controller. The physics
is the backend's (plant_server/backend.py); this module holds no engine code.

Modes (SPEC.md section 5):
  NRT  the backend steps one state period when the COMMAND answering the current STATE
       arrives; unanswered, the STATE is re-sent (same t, new seq) every
       ``command_timeout / NRT_ATTEMPTS``, and after the command timeout the plant goes to
       safe hold;
  SRT  the backend runs on the wall clock, applies the newest valid command, counts periods
       with no fresh command (LATE_COMMAND), brakes while no command came for [safety]
       stale_brake_s (still RUNNING: the next command releases them), and goes to safe
       hold after the timeout;
  HRT  as SRT, but a period without a fresh command is a fault: safe hold at once.
Safe hold: brakes on, zero effort, STATE still streamed with SAFE_HOLD, STOP sent on the
session channel (reason ``command_timeout`` / ``deadline_miss``); commands are applied
again only after a new START. Brakes also hold from START until the first valid command;
on release the actuators take over the load the brakes carried (bumpless).
"""

from __future__ import annotations

import gc
import logging
import secrets
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import protocol as proto
from kbc_config import load, resolve
from protocol import Mode, StateFlag
from protocol.datachannel import StreamStats
from protocol.limits import NRT_ATTEMPTS

from .backend import PlantBackend, create_backend
from .scenario import DEFAULT_PLANT, load_plant_scenario, setup_from

log = logging.getLogger("crane-plant")

SERVER_SCHEMA = {
    "pacing": {"spin_margin_s": "float", "fine_spin_s": "float", "integrate_on_command": "bool", "state_copies": "int"},
    "safety": {"stale_brake_s": "float", "session_idle_timeout_s": "float"},
}
"""configs/plant.toml: the server's settings, for any engine."""


def load_server_config(path=None) -> dict:
    return load(resolve(path or "plant.toml"), SERVER_SCHEMA)


class Connection(Protocol):
    """What the core needs of a session connection (plant_server/server.py's SessionConnection)."""

    peer: tuple[str, int]

    def send_stop(self, reason: str) -> None: ...


def _merge(a: StreamStats, b: StreamStats) -> StreamStats:
    return StreamStats(
        a.received + b.received,
        a.lost + b.lost,
        a.duplicated + b.duplicated,
        a.reordered + b.reordered,
        a.rejected + b.rejected,
    )


@dataclass
class PlantStats:
    states_sent: int = 0
    commands_applied: int = 0
    late_periods: int = 0
    stale_brakes: int = 0  # SRT: brakes applied on a stale command ([safety] stale_brake_s)
    safe_holds: Counter = field(default_factory=Counter)
    sessions: int = 0
    refused: Counter = field(default_factory=Counter)
    ended_sessions: StreamStats = field(default_factory=StreamStats)  # COMMAND counters of closed sessions

    def as_dict(self, current: StreamStats | None) -> dict:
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
        return {
            "states_sent": self.states_sent,
            "commands_applied": self.commands_applied,
            "late_periods": self.late_periods,
            "stale_brakes": self.stale_brakes,
            "safe_holds": dict(self.safe_holds),
            "sessions": self.sessions,
            "refused": dict(self.refused),
            "commands": {**tot.as_dict(), "rejected": sum(rej.values()), "rejected_by_reason": dict(rej)},
        }


class PlantCore:
    """Session logic and pacing decisions; the backend is stepped here (module docstring)."""

    def __init__(
        self,
        engine: str = "pybullet",
        model: str = "kbc7",
        crane_file=None,
        engine_file=None,
        server_config: dict | None = None,
        key: bytes | None = None,
        backend_options: dict[str, Any] | None = None,
        initial_plant: dict | None = DEFAULT_PLANT,
    ) -> None:
        """Builds the backend for ``initial_plant`` (default: level, nominal; None: none until
        ``build``): not real-time safe."""
        self.engine, self.model, self.crane_file, self.engine_file = engine, model, crane_file, engine_file
        self.cfg = server_config or load_server_config()
        self.key = key
        self.backend_options = backend_options or {}
        self.stats = PlantStats()
        self.backend: PlantBackend | None = None
        self._setup_key: tuple | None = None
        self.transmit: Callable[[bytes, Any], None] = lambda data, addr: None
        self.data_port = 0
        self.conn: Connection | None = None
        self.rx: proto.DataReceiver | None = None
        self._seq = proto.SequenceCounter()
        self.dest: Any = None
        self.mode = Mode.SRT
        self.period = 0.01
        self.timeout = 0.03
        self.running = False  # session RUNNING and not stopped by the plant
        self.braked = True
        self.stale_braked = False  # braked by brake_if_stale (released by the next valid command)
        self.start_seq = 0
        self.last_state: proto.State | None = None
        self.pending: set[int] = set()  # NRT: seqs of the STATE(s) of the current step
        self.last_cmd: proto.Command | None = None
        self.last_cmd_wall = 0.0
        self.cmd_rtt_ns = 0
        self.fresh = False
        self.integrated = False  # SRT/HRT: this period already integrated (integrate_on_command)
        self.nrt_resends = 0
        self.copies = self.cfg["pacing"]["state_copies"]
        self.minor = 0  # the session's negotiated minor version (SPEC.md 4.4)
        self.on_configured: Callable[[], None] = lambda: None  # the server restarts its pacer here
        if initial_plant is not None:
            self.build(initial_plant)

    @property
    def twin(self) -> PlantBackend:
        assert self.backend is not None
        return self.backend

    # ------------------------------------------------------------------ backend
    def build(self, plant: dict, ship_overrides: dict | None = None) -> None:
        """A backend for the [plant] table ``plant`` and ``ship_overrides`` of its ship file
        (rebuilt only if they differ from the current ones)."""
        key = (
            tuple(sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in plant.items())),
            repr(sorted((ship_overrides or {}).items())),
        )
        if key == self._setup_key and self.backend is not None:
            self.reset_backend()
            return
        setup = setup_from(plant, ship_overrides)
        if self.backend is not None:
            self.backend.close()
        self.backend = create_backend(
            self.engine, self.model, setup, self.crane_file, self.engine_file, **self.backend_options
        )
        self._setup_key = key
        self.reset_backend()
        # the backend's long-lived objects out of the collector's sight: a full collection of
        # them in the middle of a state period would delay the STATE by milliseconds
        gc.collect()
        gc.freeze()

    def reset_backend(self) -> None:
        """The initial condition (the crane file's), brakes on."""
        self.twin.reset()
        self._brake()

    def _brake(self, stale: bool = False) -> None:
        """Brakes on, zero effort; ``stale``: applied by brake_if_stale."""
        self.twin.brake()
        self.braked, self.stale_braked = True, stale

    @property
    def steps_per_state(self) -> int:
        return max(1, round(self.period / self.twin.dt))

    # ------------------------------------------------------------------ session events
    def on_hello(self, conn: Connection, hello: proto.Hello) -> proto.Accept | proto.Reject:
        if self.conn is not None and self.conn is not conn:
            self.stats.refused["busy"] += 1
            return proto.Reject("busy", "another controller session is active")
        rej = proto.negotiate(hello, (self.model,))
        if rej is not None:
            self.stats.refused[rej.reason] += 1
            log.warning("refused HELLO: %s (%s)", rej.reason, rej.detail)
            return rej
        self.conn = conn
        self.minor = min(hello.minor, proto.PROTOCOL_MINOR)
        sid = secrets.randbits(63) | 1
        self.rx = proto.DataReceiver(proto.Command, proto.MODELS[self.model], sid, self.key)
        self._seq = proto.SequenceCounter()
        self.stats.sessions += 1
        log.info("session %#x opened by %s (%s, %.0f Hz)", sid, conn.peer, hello.software or "?", hello.rate_hz)
        return self._accept(sid, "HELLO")

    def _accept(self, sid: int, answers: str) -> proto.Accept:
        lo, hi = self.twin.effort_limits()
        return proto.Accept(
            sid,
            answers,
            self.data_port,
            1.0 / self.period,
            1.0 / self.twin.dt,
            tuple(float(x) for x in lo),
            tuple(float(x) for x in hi),
            self.minor,
        )

    def on_configure(self, conn: Connection, cfg: proto.Configure) -> proto.Accept | proto.Reject:
        rej = proto.check_configure(cfg)
        if rej is not None:
            return rej
        assert self.rx is not None
        if cfg.scenario:
            try:
                sc = load_plant_scenario(cfg.scenario)
                self.build(sc.plant)
            except ValueError as exc:  # ConfigError (a bad file) included
                return proto.Reject("out_of_range", str(exc)[:120])
            log.info("scenario %s: %s", cfg.scenario, sc.description)
        self.mode = Mode(cfg.mode)
        self.period = 1.0 / cfg.state_rate_hz
        self.timeout = cfg.command_timeout_s
        self.dest = (conn.peer[0], cfg.state_port)
        self.integrated = False
        self.on_configured()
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
        self.reset_backend()
        self.integrated = False
        log.info("RESET to the initial configuration")

    def on_session_end(self, conn: Connection, why: str) -> None:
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
        log.warning(
            "SAFE HOLD at t=%.3f s: %s (last valid command %.3f s ago)",
            self.twin.t,
            reason,
            time.monotonic() - self.last_cmd_wall,
        )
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
            self.twin.release()  # bumpless (PlantBackend.release)
            self.braked = self.stale_braked = False
        self.twin.command(cmd.u)
        if self.mode is Mode.NRT:
            self.nrt_resends = 0
            self.integrate()
            self.send_state(new_step=True)
        elif not self.integrated and cmd.echo_seq == self.last_state.seq and self.cfg["pacing"]["integrate_on_command"]:
            # the command for the coming period is here: integrate it now, in the period's
            # slack, and send the STATE at the boundary (SPEC.md section 5). The result is the
            # same as integrating at the boundary; a later command in this period (a second
            # answer to the same STATE) applies from the next period on.
            self.integrate()
            self.integrated = True

    def integrate(self) -> None:
        """One state period of physics on the command held now."""
        tw = self.twin
        for _ in range(self.steps_per_state):
            tw.step()

    def state_message(self) -> proto.State:
        """The STATE of the backend's state now (protocol/SPEC.md section 3.3), with the next seq."""
        assert self.rx is not None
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
        if (
            self.running
            and self.mode is not Mode.NRT
            and not self.fresh
            and self.last_state is not None
            and (not self.braked or self.stale_braked)
        ):
            flags |= StateFlag.LATE_COMMAND
        sp = st.ship_pos
        return proto.State(
            self.rx.session_id,
            self._seq.next(),
            time.monotonic_ns(),
            st.t,
            tuple(st.q),
            tuple(st.qd),
            tuple(st.f_applied),
            proto.Imu(
                (sp[3], sp[4], sp[5]),
                tuple(st.ship_vel[3:]),
                (sp[0], sp[1], sp[2]),
                tuple(st.ship_vel[:3]),
                tuple(st.ship_acc[:3]),
            ),
            tuple(st.payload_deck),
            tuple(st.payload_world),
            self.last_cmd.seq if self.last_cmd else 0,
            self.cmd_rtt_ns,
            int(flags),
        )

    def send_state(self, new_step: bool) -> None:
        if self.dest is None or self.rx is None:
            return
        msg = self.state_message()
        if new_step:
            self.pending = {msg.seq}
        else:
            self.pending.add(msg.seq)
        self.last_state = msg
        try:
            data = proto.encode(msg, self.key)
            for _ in range(self.copies):
                self.transmit(data, self.dest)  # byte-identical: the controller drops the repeats
            self.stats.states_sent += 1
        except (OSError, proto.ProtocolError) as exc:
            log.error("could not send STATE: %s", exc)
        self.twin.prepare()  # while the controller computes: the next period's command-free work

    # ------------------------------------------------------------------ pacing decisions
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
        if not self.integrated:  # no answer to the newest STATE yet
            self.integrate()
        self.send_state(new_step=True)
        self.fresh = False
        self.integrated = False

    def brake_if_stale(self, now: float) -> None:
        """SRT: brake when no valid command came for [safety] stale_brake_s (0: never), and stay
        RUNNING: the next valid command releases the brakes (bumpless, as after START). A held
        command is a guess that ages, and braking is what a hydraulic crane's centred valves and
        load-holding valves do (SPEC.md section 5; measurements in docs/design-notes.md)."""
        lim = self.cfg["safety"]["stale_brake_s"]
        if self.mode is Mode.SRT and self.running and not self.braked and lim > 0 and now - self.last_cmd_wall > lim:
            self._brake(stale=True)
            self.stats.stale_brakes += 1
            log.warning(
                "stale-command brake at t=%.3f s: no valid command for %.0f ms",
                self.twin.t,
                1e3 * (now - self.last_cmd_wall),
            )

    def _nrt_watchdog(self, now: float) -> None:
        if not self.running:
            if self.last_state is None or now - self.last_cmd_wall > 0.1:
                self.last_cmd_wall = now
                self.send_state(new_step=True)  # READY: keep the controller informed
            return
        waited = now - self.last_cmd_wall
        if waited > self.timeout:
            self.safe_hold("command_timeout")
            return
        if waited > self.timeout * (self.nrt_resends + 1) / NRT_ATTEMPTS:
            self.nrt_resends += 1
            self.send_state(new_step=False)  # same t, new seq: a lost datagram cannot stall

    def close(self) -> None:
        if self.backend is not None:
            self.backend.close()
