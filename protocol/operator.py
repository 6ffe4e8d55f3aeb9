"""Sans-I/O codec and receive rules of the operator channel (SPEC.md section 11): an operator
console drives the 9-DOF stack's payload rate (9-DOF paper section 3, 001_5b125b843d9ad4a2.txt)
over UDP, and the controller answers with its status.

OPERATOR (type 3, console -> controller) and STATUS (type 4, controller -> console) use the data
channel's header (section 3.1) and its rules: MessagePack body, closed key set, finite floats, at
most 1400 bytes, an HMAC tag with the domain ``KBCP/1 op`` (so that no STATE or COMMAND verifies
as an operator datagram). The session id is the console's own (random, never 0): a controller
binds the first console it accepts and refuses another (``bad_session``) until the bound one has
been silent for ``rebind_s``. Sequence numbers as section 3.5. No sockets, no clocks: the caller
passes the time.
"""

from __future__ import annotations

import hmac
from typing import Any, NamedTuple

from .codec import (
    FLAG_TAGGED,
    HEADER_BYTES,
    Field,
    _encode_datagram,
    _fields,
    _num,
    _tag,
    _uint,
    _unpack_map,
    _vec3,
    peek_header,
)
from .datachannel import SequenceTracker, StreamStats
from .errors import ProtocolError, Reason
from .limits import TAG_BYTES

TYPE_OPERATOR = 3
TYPE_STATUS = 4
DOMAIN_OPERATOR = b"KBCP/1 op\x00"
FRAME_NONE, FRAME_DECK, FRAME_WORLD = 0, 1, 2
MAX_RATE_M_S = 10.0  # |rate| per axis on the wire (a controller applies its own, smaller limits)


class OperatorInput(NamedTuple):
    """Console -> controller, at the console's rate (SPEC.md 11.2)."""

    session_id: int
    seq: int
    send_time_ns: int  # console CLOCK_MONOTONIC at send, ns
    rate: tuple[float, float, float]  # payload rate asked for, deck frame x, y, z (m/s), the paper's ẋ_d
    enable: bool  # the dead-man switch held: False means a zero rate
    press: int = 0  # frame-button presses so far (a change is one press; repeated in every datagram)
    frame: int = FRAME_NONE  # the frame of the last press: 1 deck, 2 world (0 before any press)
    tip_override: float = 0.0  # z_O of eqs. (1)-(2) (m/s); 0: the tip mapping splits ż


class OperatorStatus(NamedTuple):
    """Controller -> console (SPEC.md 11.3)."""

    session_id: int  # the console's
    seq: int
    send_time_ns: int
    t: float  # plant time of the state it describes, s
    payload: tuple[float, float, float]  # deck frame, m
    target: tuple[float, float, float]  # the desired payload, deck frame, m
    frame: int  # the frame asked for: 1 deck, 2 world
    s_wf: float  # world-frame strength S_WF, 0..1 (eqs. (30)-(32))
    deadman: bool  # the dead-man rule zeroes the rate now
    ack_seq: int  # the last OPERATOR seq applied


def _bool(v: Any, name: str) -> bool:
    if type(v) is not bool:
        raise ProtocolError(Reason.BAD_TYPE, f"{name}: expected bool, got {type(v).__name__}")
    return v


def _frame(v: Any, name: str) -> int:
    v = _uint(v, name)
    if v not in (FRAME_NONE, FRAME_DECK, FRAME_WORLD):
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: {v} (0 none, 1 deck, 2 world)")
    return v


def _rate3(v: Any, name: str) -> tuple[float, float, float]:
    r = _vec3(v, name)
    if max(abs(x) for x in r) > MAX_RATE_M_S:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: |rate| > {MAX_RATE_M_S} m/s")
    return r


def _float(v: Any, name: str) -> float:
    return _num(v, name)


def _tip(v: Any, name: str) -> float:
    x = _float(v, name)
    if abs(x) > MAX_RATE_M_S:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: |{x}| > {MAX_RATE_M_S} m/s")
    return x


def _unit(v: Any, name: str) -> float:
    x = _float(v, name)
    if not 0.0 <= x <= 1.0:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: {x} not in [0, 1]")
    return x


_OPERATOR_FIELDS: tuple[Field, ...] = (
    ("rate", _rate3, True),
    ("enable", _bool, True),
    ("press", _uint, False),
    ("frame", _frame, False),
    ("tip_override", _tip, False),
)
_STATUS_FIELDS: tuple[Field, ...] = (
    ("t", _float, True),
    ("payload", _vec3, True),
    ("target", _vec3, True),
    ("frame", _frame, True),
    ("s_wf", _unit, True),
    ("deadman", _bool, True),
    ("ack_seq", _uint, True),
)


def encode_operator(m: OperatorInput | OperatorStatus, key: bytes | None = None) -> bytes:
    """The datagram of ``m`` (tagged with ``key`` if given): each field checked by the validator its
    decoder uses, so nothing is sent that a receiver would refuse. Raises ProtocolError on a bad value."""
    op = isinstance(m, OperatorInput)
    fields = _OPERATOR_FIELDS if op else _STATUS_FIELDS
    body = {}
    for name, check, _ in fields:
        v = getattr(m, name)
        body[name] = check(list(v) if isinstance(v, tuple) else v, name)
    mtype = TYPE_OPERATOR if op else TYPE_STATUS
    return _encode_datagram(mtype, m.session_id, m.seq, m.send_time_ns, body, key, DOMAIN_OPERATOR)


def decode_operator(data: bytes, key: bytes | None = None) -> OperatorInput | OperatorStatus:
    """The message in ``data``; ProtocolError (with its Reason) for anything malformed, untagged
    with a key, tagged without one, or wrongly tagged: the tag is checked before the body is parsed."""
    mtype, flags, sid, seq, t_ns = peek_header(data, (TYPE_OPERATOR, TYPE_STATUS))
    end = len(data)
    if flags & FLAG_TAGGED:
        if not key:
            raise ProtocolError(Reason.UNEXPECTED_TAG, "datagram is tagged but no key is configured")
        end -= TAG_BYTES
        if not hmac.compare_digest(_tag(key, DOMAIN_OPERATOR, data[:end]), data[end:]):
            raise ProtocolError(Reason.BAD_TAG)
    elif key:
        raise ProtocolError(Reason.MISSING_TAG)
    body = _unpack_map(data[HEADER_BYTES:end], "operator datagram")
    if mtype == TYPE_OPERATOR:
        return OperatorInput(sid, seq, t_ns, **_fields(body, _OPERATOR_FIELDS, "OPERATOR"))
    return OperatorStatus(sid, seq, t_ns, **_fields(body, _STATUS_FIELDS, "STATUS"))


class OperatorReceiver:
    """The controller's side: ``accept(data, now_s)`` returns a valid OPERATOR from the bound console
    (newer than any accepted) or None, counting why in ``stats``. ``now_s``: the caller's clock (s)."""

    def __init__(self, key: bytes | None = None, rebind_s: float = 1.0) -> None:
        self.key = key
        self.rebind_s = float(rebind_s)
        self.stats = StreamStats()
        self.session_id = 0  # the bound console's (0: none yet)
        self.last_s = -float("inf")  # when the bound console's last datagram was accepted
        self._seq = SequenceTracker()
        self.latest: OperatorInput | None = None

    def accept(self, data: bytes, now_s: float) -> OperatorInput | None:
        try:
            m = decode_operator(data, self.key)
        except ProtocolError as exc:
            self.stats.rejected[exc.reason.value] += 1
            return None
        if not isinstance(m, OperatorInput):
            self.stats.rejected[Reason.UNKNOWN_TYPE.value] += 1
            return None
        if m.session_id != self.session_id:
            if self.session_id and now_s - self.last_s < self.rebind_s:
                self.stats.rejected[Reason.BAD_SESSION.value] += 1
                return None
            self.session_id, self._seq = m.session_id, SequenceTracker()  # a (new) console
        if not self._seq.check(m.seq, self.stats):
            return None
        self.stats.received += 1
        self.last_s = now_s
        self.latest = m
        return m
