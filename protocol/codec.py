"""Sans-I/O encoder and decoder for protocol v1 (SPEC.md "Wire format").

``encode(message, key=None) -> bytes`` and ``decode(data, key=None) -> message`` are
pure functions: no sockets, no clocks. Every malformed input raises
:class:`ProtocolError` with a :class:`Reason`; nothing else escapes ``decode``.

Datagrams (STATE, COMMAND) are a fixed binary header, a MessagePack map and an
optional HMAC tag. Session frames (TCP) are a 4-byte length prefix, one flags byte,
a MessagePack map and an optional tag. The tag is verified before the body is parsed,
so unauthenticated bytes never reach the MessagePack parser when a key is set.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
from collections.abc import Callable
from typing import Any

import msgpack

from . import limits
from .errors import ProtocolError, Reason
from .messages import (
    Accept,
    Bye,
    Command,
    Configure,
    Error,
    Heartbeat,
    Hello,
    Imu,
    Reject,
    Reset,
    Start,
    State,
    Stop,
)
from .models import ModelSpec

# ------------------------------------------------------------------ datagram header
HEADER = struct.Struct("!4sBBHQQqH")
"""magic, version, type, flags, session_id, seq, send_time_ns, body_len (34 bytes)."""
HEADER_BYTES = HEADER.size

TYPE_STATE = 1
TYPE_COMMAND = 2
FLAG_TAGGED = 0x0001
_KNOWN_HEADER_FLAGS = FLAG_TAGGED

FRAME_PREFIX = struct.Struct("!I")
FRAME_FLAG_TAGGED = 0x01

_U64_MAX = 2**64 - 1
_I64_MAX = 2**63 - 1

_UNPACK_LIMITS = dict(
    raw=False,
    strict_map_key=True,
    use_list=True,
    max_str_len=limits.MAX_STRING,
    max_bin_len=0,
    max_ext_len=0,
    max_array_len=max(limits.MAX_DOF, limits.MAX_LIST),
    max_map_len=32,
)

_DOMAIN_UDP = b"KBCP/1 udp\x00"
_DOMAIN_TCP = b"KBCP/1 tcp\x00"


def _tag(key: bytes, domain: bytes, data: bytes) -> bytes:
    return hmac.new(key, domain + data, hashlib.sha256).digest()[: limits.TAG_BYTES]


# ------------------------------------------------------------------ field validators
def _num(v: Any, name: str) -> float:
    t = type(v)
    if t is float:
        if not math.isfinite(v):
            raise ProtocolError(Reason.NON_FINITE, name)
        return v
    if t is int:
        return float(v)
    raise ProtocolError(Reason.BAD_TYPE, f"{name}: expected number, got {t.__name__}")


_NUM_TYPES = frozenset((float, int))


def _vec(v: Any, name: str, n: int | None = None, max_n: int = limits.MAX_DOF) -> tuple[float, ...]:
    # map()/set() keep the per-element work in C: this runs ~12 times per STATE.
    if type(v) is not list:
        raise ProtocolError(Reason.BAD_TYPE, f"{name}: expected array, got {type(v).__name__}")
    if (n is not None and len(v) != n) or not 1 <= len(v) <= max_n:
        raise ProtocolError(Reason.BAD_LENGTH, f"{name}: length {len(v)}" + (f", expected {n}" if n else ""))
    types = set(map(type, v))
    if not types <= _NUM_TYPES:
        bad = next(t for t in types if t not in _NUM_TYPES)
        raise ProtocolError(Reason.BAD_TYPE, f"{name}: element of type {bad.__name__}")
    out = tuple(map(float, v)) if int in types else tuple(v)
    if not all(map(math.isfinite, out)):
        raise ProtocolError(Reason.NON_FINITE, name)
    return out


def _vec3(v: Any, name: str) -> tuple[float, float, float]:
    return _vec(v, name, 3)  # type: ignore[return-value]


def _uint(v: Any, name: str, hi: int = _U64_MAX) -> int:
    if type(v) is not int:
        raise ProtocolError(Reason.BAD_TYPE, f"{name}: expected integer, got {type(v).__name__}")
    if not 0 <= v <= hi:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: {v}")
    return v


def _port(v: Any, name: str) -> int:
    p = _uint(v, name, 65535)
    if p == 0:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: 0")
    return p


def _rate(v: Any, name: str) -> float:
    r = _num(v, name)
    if not 0.0 < r <= limits.MAX_RATE_HZ:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}: {r}")
    return r


def _str(v: Any, name: str) -> str:
    if type(v) is not str:
        raise ProtocolError(Reason.BAD_TYPE, f"{name}: expected string, got {type(v).__name__}")
    return v


def _strlist(v: Any, name: str) -> tuple[str, ...]:
    if type(v) is not list:
        raise ProtocolError(Reason.BAD_TYPE, f"{name}: expected array of strings")
    if not 1 <= len(v) <= limits.MAX_LIST:
        raise ProtocolError(Reason.BAD_LENGTH, f"{name}: length {len(v)}")
    return tuple(_str(x, name) for x in v)


def _actvec(v: Any, name: str) -> tuple[float, ...]:
    return _vec(v, name, None, limits.MAX_ACTUATORS)


Field = tuple[str, Callable[[Any, str], Any], bool]  # wire key, validator, required

# Wire key == attribute name for every session and data field (SPEC.md tables).
_SESSION_SCHEMAS: dict[str, tuple[type, tuple[Field, ...]]] = {
    "HELLO": (
        Hello,
        (
            ("version", _uint, True),
            ("role", _str, True),
            ("model", _str, True),
            ("dof_names", _strlist, True),
            ("command_kind", _str, True),
            ("rate_hz", _num, True),  # its range is the plant's to refuse: REJECT (SPEC.md 4.2)
            ("software", _str, False),
            ("minor", _uint, False),
        ),
    ),
    "ACCEPT": (
        Accept,
        (
            ("session_id", _uint, True),
            ("answers", _str, True),
            ("data_port", _port, True),
            ("state_rate_hz", _rate, True),
            ("physics_rate_hz", _rate, True),
            ("u_min", _actvec, True),
            ("u_max", _actvec, True),
            ("minor", _uint, False),
        ),
    ),
    "REJECT": (Reject, (("reason", _str, True), ("detail", _str, False))),
    "CONFIGURE": (
        Configure,
        (
            ("mode", _str, True),
            # values, not types: a port, rate or timeout out of range is REJECTed (session.check_configure),
            # not a decode error (SPEC.md 4.2)
            ("state_port", _uint, True),
            ("state_rate_hz", _num, True),
            ("command_timeout_s", _num, True),
            ("scenario", _str, False),
        ),
    ),
    "START": (Start, ()),
    "STOP": (Stop, (("reason", _str, False),)),
    "RESET": (Reset, ()),
    "HEARTBEAT": (Heartbeat, (("counter", _uint, True), ("time_ns", _uint, False))),
    "ERROR": (Error, (("reason", _str, True), ("detail", _str, False))),
    "BYE": (Bye, (("reason", _str, False),)),
}
_OMIT_AT_DEFAULT = {"minor"}
"""Optional fields sent only when not at their default: a v1.1 message a v1 peer could not read
(it refuses unknown keys) is only ever sent to a peer that negotiated v1.1 (SPEC.md 4.4)."""
_SESSION_TYPE_OF = {cls: name for name, (cls, _) in _SESSION_SCHEMAS.items()}

_STATE_FIELDS: tuple[Field, ...] = (
    ("t", _num, True),
    ("q", _vec, True),
    ("qd", _vec, True),
    ("f_applied", _actvec, True),
    ("imu_rpy", _vec3, True),
    ("imu_rpy_rate", _vec3, True),
    ("imu_pos", _vec3, True),
    ("imu_vel", _vec3, True),
    ("imu_acc", _vec3, True),
    ("payload_deck", _vec3, True),
    ("payload_world", _vec3, True),
    ("cmd_seq", _uint, False),
    ("cmd_rtt_ns", _uint, False),
    ("flags", _uint, False),
)
_COMMAND_FIELDS: tuple[Field, ...] = (
    ("u", _actvec, True),
    ("echo_seq", _uint, True),
    ("echo_time_ns", _uint, True),
    ("recv_time_ns", _uint, True),
    ("flags", _uint, False),
)


def _fields(body: dict, schema: tuple[Field, ...], what: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    n_seen = 0
    for key, check, required in schema:
        if key in body:
            out[key] = check(body[key], key)
            n_seen += 1
        elif required:
            raise ProtocolError(Reason.MISSING_FIELD, f"{what}.{key}")
    if n_seen != len(body):
        known = {k for k, _, _ in schema}
        extra = sorted(str(k) for k in body if k not in known)
        raise ProtocolError(Reason.UNKNOWN_FIELD, f"{what}: {', '.join(extra)}")
    return out


_STATE_VECS = (
    "q",
    "qd",
    "f_applied",
    "imu_rpy",
    "imu_rpy_rate",
    "imu_pos",
    "imu_vel",
    "imu_acc",
    "payload_deck",
    "payload_world",
)
_STATE_KEYS = frozenset(k for k, _, _ in _STATE_FIELDS)
_STATE_REQUIRED = frozenset(k for k, _, r in _STATE_FIELDS if r)
_FLOAT_ONLY = frozenset((float,))


def _state_fast(body: dict) -> dict[str, Any] | None:
    """Accept a well-formed STATE body with one C-level pass over all its floats.

    Returns None when anything is unusual (ints for floats, odd lengths, missing,
    unknown or ill-typed keys): the caller then runs the per-field validators, which
    accept or raise with the precise reason. Never accepts what they would reject.
    """
    keys = body.keys()
    if not (_STATE_REQUIRED <= keys <= _STATE_KEYS):
        return None
    vs = [body[k] for k in _STATE_VECS]
    if set(map(type, vs)) != {list}:
        return None
    q = vs[0]
    n = len(q)
    if not (
        1 <= n <= limits.MAX_DOF
        and len(vs[1]) == n
        and 1 <= len(vs[2]) <= limits.MAX_ACTUATORS
        and all(len(v) == 3 for v in vs[3:])
    ):
        return None
    flat = [body["t"], *q, *vs[1], *vs[2], *vs[3], *vs[4], *vs[5], *vs[6], *vs[7], *vs[8], *vs[9]]
    if set(map(type, flat)) != _FLOAT_ONLY or not all(map(math.isfinite, flat)):
        return None
    out: dict[str, Any] = {k: tuple(v) for k, v in zip(_STATE_VECS, vs)}
    out["t"] = flat[0]
    for k in ("cmd_seq", "cmd_rtt_ns", "flags"):
        v = body.get(k, 0)
        if type(v) is not int or not 0 <= v <= _U64_MAX:
            return None
        out[k] = v
    return out


def _unpack_map(body: bytes, what: str) -> dict:
    try:
        obj = msgpack.unpackb(body, **_UNPACK_LIMITS)
    except Exception as exc:  # msgpack raises several unrelated types (ValueError, ExtraData, StackError, ...)
        raise ProtocolError(Reason.MALFORMED, f"{what}: {type(exc).__name__}") from None
    if type(obj) is not dict:
        raise ProtocolError(Reason.MALFORMED, f"{what}: body is {type(obj).__name__}, expected map")
    return obj


# ------------------------------------------------------------------ datagrams
def _encode_datagram(
    mtype: int, session_id: int, seq: int, send_time_ns: int, body: dict, key: bytes | None, domain: bytes = _DOMAIN_UDP
) -> bytes:
    if not (0 < session_id <= _U64_MAX and 0 < seq <= _U64_MAX and 0 <= send_time_ns <= _I64_MAX):
        raise ProtocolError(Reason.OUT_OF_RANGE, f"header session_id={session_id} seq={seq} t={send_time_ns}")
    try:
        payload: bytes = msgpack.packb(body, use_bin_type=True)  # type: ignore[assignment]
    except (OverflowError, ValueError, TypeError) as exc:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"body: {exc}") from None
    flags = FLAG_TAGGED if key else 0
    data = (
        HEADER.pack(limits.MAGIC, limits.PROTOCOL_VERSION, mtype, flags, session_id, seq, send_time_ns, len(payload))
        + payload
    )
    if key:
        data += _tag(key, domain, data)
    if len(data) > limits.MAX_DATAGRAM_BYTES:
        raise ProtocolError(Reason.OVERSIZED, f"{len(data)} bytes > {limits.MAX_DATAGRAM_BYTES}")
    return data


def _encode_state(m: State, key: bytes | None) -> bytes:
    imu = m.imu
    body = {
        "t": float(m.t),
        "q": list(map(float, m.q)),
        "qd": list(map(float, m.qd)),
        "f_applied": list(map(float, m.f_applied)),
        "imu_rpy": list(map(float, imu.rpy)),
        "imu_rpy_rate": list(map(float, imu.rpy_rate)),
        "imu_pos": list(map(float, imu.pos)),
        "imu_vel": list(map(float, imu.vel)),
        "imu_acc": list(map(float, imu.acc)),
        "payload_deck": list(map(float, m.payload_deck)),
        "payload_world": list(map(float, m.payload_world)),
        "cmd_seq": int(m.cmd_seq),
        "cmd_rtt_ns": int(m.cmd_rtt_ns),
        "flags": int(m.flags),
    }
    return _encode_datagram(TYPE_STATE, m.session_id, m.seq, m.send_time_ns, body, key)


def _encode_command(m: Command, key: bytes | None) -> bytes:
    body = {
        "u": list(map(float, m.u)),
        "echo_seq": int(m.echo_seq),
        "echo_time_ns": int(m.echo_time_ns),
        "recv_time_ns": int(m.recv_time_ns),
        "flags": int(m.flags),
    }
    return _encode_datagram(TYPE_COMMAND, m.session_id, m.seq, m.send_time_ns, body, key)


def peek_header(data: bytes, types: tuple[int, ...] = (TYPE_STATE, TYPE_COMMAND)) -> tuple[int, int, int, int, int]:
    """(type, flags, session_id, seq, send_time_ns) of a datagram, checking only the header; a type
    not in ``types`` (the data channel's, or the operator channel's: protocol/operator.py) is
    ``unknown_type``. Lets a receiver count another session's traffic without parsing its body.
    """
    n = len(data)
    if n < HEADER_BYTES:
        raise ProtocolError(Reason.TRUNCATED, f"{n} bytes < header {HEADER_BYTES}")
    if n > limits.MAX_DATAGRAM_BYTES:
        raise ProtocolError(Reason.OVERSIZED, f"{n} bytes > {limits.MAX_DATAGRAM_BYTES}")
    magic, version, mtype, flags, sid, seq, t_ns, body_len = HEADER.unpack_from(data)
    if magic != limits.MAGIC:
        raise ProtocolError(Reason.BAD_MAGIC)
    if version != limits.PROTOCOL_VERSION:
        raise ProtocolError(
            Reason.UNSUPPORTED_VERSION, f"datagram version {version}, we speak {limits.PROTOCOL_VERSION}"
        )
    if mtype not in types:
        raise ProtocolError(Reason.UNKNOWN_TYPE, f"datagram type {mtype}")
    if flags & ~_KNOWN_HEADER_FLAGS:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"header flags 0x{flags:04x}")
    if sid == 0:
        raise ProtocolError(Reason.BAD_SESSION, "session id 0")
    if seq == 0:
        raise ProtocolError(Reason.OUT_OF_RANGE, "seq 0")
    if t_ns < 0:
        raise ProtocolError(Reason.OUT_OF_RANGE, "send_time_ns < 0")
    expected = HEADER_BYTES + body_len + (limits.TAG_BYTES if flags & FLAG_TAGGED else 0)
    if n < expected:
        raise ProtocolError(Reason.TRUNCATED, f"{n} bytes < declared {expected}")
    if n > expected:
        raise ProtocolError(Reason.MALFORMED, f"{n - expected} trailing bytes")
    return mtype, flags, sid, seq, t_ns


def _decode_datagram(data: bytes, key: bytes | None, model: ModelSpec | None) -> State | Command:
    mtype, flags, sid, seq, t_ns = peek_header(data)
    end = len(data)
    if flags & FLAG_TAGGED:
        if not key:
            raise ProtocolError(Reason.UNEXPECTED_TAG, "datagram is tagged but no key is configured")
        end -= limits.TAG_BYTES
        if not hmac.compare_digest(_tag(key, _DOMAIN_UDP, data[:end]), data[end:]):
            raise ProtocolError(Reason.BAD_TAG)
    elif key:
        raise ProtocolError(Reason.MISSING_TAG)
    body = _unpack_map(data[HEADER_BYTES:end], "datagram")
    if mtype == TYPE_STATE:
        f = _state_fast(body) or _fields(body, _STATE_FIELDS, "STATE")
        if len(f["qd"]) != len(f["q"]):
            raise ProtocolError(Reason.BAD_LENGTH, f"qd length {len(f['qd'])} != q length {len(f['q'])}")
        if model is not None:
            if len(f["q"]) != model.n_dof:
                raise ProtocolError(Reason.BAD_LENGTH, f"q length {len(f['q'])}, {model.name} has {model.n_dof}")
            if len(f["f_applied"]) != model.n_act:
                raise ProtocolError(
                    Reason.BAD_LENGTH, f"f_applied length {len(f['f_applied'])}, expected {model.n_act}"
                )
        imu = Imu(f.pop("imu_rpy"), f.pop("imu_rpy_rate"), f.pop("imu_pos"), f.pop("imu_vel"), f.pop("imu_acc"))
        return State(session_id=sid, seq=seq, send_time_ns=t_ns, imu=imu, **f)
    f = _fields(body, _COMMAND_FIELDS, "COMMAND")
    if model is not None and len(f["u"]) != model.n_act:
        raise ProtocolError(Reason.BAD_LENGTH, f"u length {len(f['u'])}, {model.name} has {model.n_act}")
    return Command(session_id=sid, seq=seq, send_time_ns=t_ns, **f)


# ------------------------------------------------------------------ session frames
def _session_body(m: Any) -> dict:
    name = _SESSION_TYPE_OF.get(type(m))
    if name is None:
        raise ProtocolError(Reason.UNKNOWN_TYPE, f"cannot encode {type(m).__name__}")
    body: dict[str, Any] = {"type": name}
    for key, _check, _req in _SESSION_SCHEMAS[name][1]:
        v = getattr(m, key)
        if key in _OMIT_AT_DEFAULT and not v:
            continue
        body[key] = list(v) if isinstance(v, tuple) else v
    return body


def _encode_frame(m: Any, key: bytes | None) -> bytes:
    packed: bytes = msgpack.packb(_session_body(m), use_bin_type=True)  # type: ignore[assignment]
    payload = bytes([FRAME_FLAG_TAGGED if key else 0]) + packed
    if key:
        payload += _tag(key, _DOMAIN_TCP, payload)
    if len(payload) > limits.MAX_FRAME_BYTES:
        raise ProtocolError(Reason.OVERSIZED, f"frame {len(payload)} bytes")
    return FRAME_PREFIX.pack(len(payload)) + payload


def decode_frame_payload(payload: bytes, key: bytes | None = None) -> Any:
    """Decode one session frame given without its 4-byte length prefix."""
    if len(payload) < 2:
        raise ProtocolError(Reason.TRUNCATED, "frame shorter than flags + body")
    if len(payload) > limits.MAX_FRAME_BYTES:
        raise ProtocolError(Reason.OVERSIZED, f"frame {len(payload)} bytes")
    flags = payload[0]
    if flags & ~FRAME_FLAG_TAGGED:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"frame flags 0x{flags:02x}")
    end = len(payload)
    if flags & FRAME_FLAG_TAGGED:
        if not key:
            raise ProtocolError(Reason.UNEXPECTED_TAG, "frame is tagged but no key is configured")
        end -= limits.TAG_BYTES
        if end < 2 or not hmac.compare_digest(_tag(key, _DOMAIN_TCP, payload[:end]), payload[end:]):
            raise ProtocolError(Reason.BAD_TAG)
    elif key:
        raise ProtocolError(Reason.MISSING_TAG)
    body = _unpack_map(payload[1:end], "frame")
    name = body.pop("type", None)
    if type(name) is not str:
        raise ProtocolError(Reason.MISSING_FIELD if name is None else Reason.BAD_TYPE, "frame.type")
    entry = _SESSION_SCHEMAS.get(name)
    if entry is None:
        raise ProtocolError(Reason.UNKNOWN_TYPE, f"session message {name[:32]!r}")
    cls, schema = entry
    return cls(**_fields(body, schema, name))


# ------------------------------------------------------------------ public API
def encode(message: Any, key: bytes | None = None) -> bytes:
    """Wire bytes of ``message``: a whole datagram, or a whole length-prefixed frame."""
    if isinstance(message, State):
        return _encode_state(message, key)
    if isinstance(message, Command):
        return _encode_command(message, key)
    return _encode_frame(message, key)


def decode(data: bytes, key: bytes | None = None, *, model: ModelSpec | None = None) -> Any:
    """Message from one datagram, or from one complete length-prefixed frame.

    A datagram starts with the magic ``KBCP``; a frame with its length (< 2^17, so its
    first byte is 0). ``model`` additionally checks vector lengths against a crane model.
    Raises only :class:`ProtocolError`.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(Reason.BAD_TYPE, f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if data[:4] == limits.MAGIC:
        return _decode_datagram(data, key, model)
    if len(data) < FRAME_PREFIX.size:
        raise ProtocolError(Reason.TRUNCATED, f"{len(data)} bytes")
    (n,) = FRAME_PREFIX.unpack_from(data)
    if n > limits.MAX_FRAME_BYTES:
        # a datagram-sized input with neither the magic nor a plausible frame length
        raise ProtocolError(Reason.BAD_MAGIC if n > 2**24 else Reason.OVERSIZED, f"length {n}")
    if len(data) - FRAME_PREFIX.size < n:
        raise ProtocolError(Reason.TRUNCATED, f"frame declares {n} bytes, has {len(data) - 4}")
    if len(data) - FRAME_PREFIX.size > n:
        raise ProtocolError(Reason.MALFORMED, "trailing bytes after frame")
    return decode_frame_payload(data[FRAME_PREFIX.size :], key)


class FrameBuffer:
    """Splits a TCP byte stream into session messages (sans-I/O, like h11's buffer).

    ``feed(bytes)`` then iterate ``messages()``. A frame longer than
    MAX_FRAME_BYTES raises OVERSIZED before it is buffered: the connection must close.
    """

    def __init__(self, key: bytes | None = None) -> None:
        self._buf = bytearray()
        self._key = key

    def feed(self, data: bytes) -> None:
        self._buf += data

    def __len__(self) -> int:
        return len(self._buf)

    def next_message(self) -> Any | None:
        if len(self._buf) < FRAME_PREFIX.size:
            return None
        (n,) = FRAME_PREFIX.unpack_from(self._buf)
        if n > limits.MAX_FRAME_BYTES:
            raise ProtocolError(Reason.OVERSIZED, f"frame declares {n} bytes")
        if len(self._buf) < FRAME_PREFIX.size + n:
            return None
        payload = bytes(self._buf[FRAME_PREFIX.size : FRAME_PREFIX.size + n])
        del self._buf[: FRAME_PREFIX.size + n]
        return decode_frame_payload(payload, self._key)
