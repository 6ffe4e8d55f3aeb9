"""The operator channel (protocol/operator.py, SPEC.md section 11): OPERATOR and STATUS round trips,
their tags (own HMAC domain), bad input rejected with a reason, and the controller's receive rules
(bind one console, newer seq only, rebind after silence)."""

from __future__ import annotations

import msgpack
import pytest

import protocol as proto
from protocol.codec import HEADER, HEADER_BYTES
from protocol.errors import ProtocolError, Reason
from protocol.operator import (
    FRAME_WORLD,
    TYPE_OPERATOR,
    OperatorInput,
    OperatorReceiver,
    OperatorStatus,
    decode_operator,
    encode_operator,
)

pytestmark = pytest.mark.unit

KEY = b"operator-test-key"


def _op(seq=1, sid=0x1234, rate=(0.1, -0.2, 0.05), **kw):
    return OperatorInput(sid, seq, 1000 + seq, rate, kw.pop("enable", True), **kw)


def test_round_trips_with_and_without_a_key():
    m = _op(press=3, frame=FRAME_WORLD, tip_override=0.02)
    st = OperatorStatus(0x1234, 7, 99, 12.5, (6.0, 0.1, 1.2), (6.0, 0.0, 1.1), FRAME_WORLD, 0.4, False, 5)
    for key in (None, KEY):
        assert decode_operator(encode_operator(m, key), key) == m
        assert decode_operator(encode_operator(st, key), key) == st


def test_tags_are_checked_and_their_domain_is_the_operators():
    data = encode_operator(_op(), KEY)
    for bad_key, reason in ((None, Reason.UNEXPECTED_TAG), (b"other", Reason.BAD_TAG)):
        with pytest.raises(ProtocolError) as e:
            decode_operator(data, bad_key)
        assert e.value.reason is reason
    with pytest.raises(ProtocolError) as e:
        decode_operator(encode_operator(_op()), KEY)
    assert e.value.reason is Reason.MISSING_TAG
    # the same bytes tagged as a data-channel datagram (domain KBCP/1 udp) do not verify here
    from protocol.codec import _DOMAIN_UDP, _tag

    forged = data[:-16] + _tag(KEY, _DOMAIN_UDP, data[:-16])
    assert forged != data and len(data) > HEADER_BYTES + 16
    with pytest.raises(ProtocolError) as e:
        decode_operator(forged, KEY)
    assert e.value.reason is Reason.BAD_TAG
    # and an OPERATOR datagram is no data-channel datagram
    with pytest.raises(ProtocolError) as e:
        proto.decode(encode_operator(_op()))
    assert e.value.reason is Reason.UNKNOWN_TYPE


def _raw(body: dict, mtype=TYPE_OPERATOR) -> bytes:
    payload = msgpack.packb(body)
    return HEADER.pack(b"KBCP", 1, mtype, 0, 0x1234, 1, 5, len(payload)) + payload


@pytest.mark.parametrize(
    "body, reason",
    [
        ({"rate": [0.1, 0.0], "enable": True}, Reason.BAD_LENGTH),
        ({"rate": [0.1, 0.0, float("nan")], "enable": True}, Reason.NON_FINITE),
        ({"rate": [11.0, 0.0, 0.0], "enable": True}, Reason.OUT_OF_RANGE),
        ({"rate": [0.1, 0.0, 0.0], "enable": 1}, Reason.BAD_TYPE),
        ({"rate": [0.1, 0.0, 0.0]}, Reason.MISSING_FIELD),
        ({"rate": [0.1, 0.0, 0.0], "enable": True, "frame": 3}, Reason.OUT_OF_RANGE),
        ({"rate": [0.1, 0.0, 0.0], "enable": True, "boost": 1}, Reason.UNKNOWN_FIELD),
    ],
)
def test_bad_bodies_are_rejected_with_their_reason(body, reason):
    with pytest.raises(ProtocolError) as e:
        decode_operator(_raw(body))
    assert e.value.reason is reason
    rx = OperatorReceiver()
    assert rx.accept(_raw(body), 0.0) is None and rx.stats.rejected[reason.value] == 1


def test_the_receiver_binds_one_console_takes_newer_seqs_and_rebinds_after_silence():
    rx = OperatorReceiver(KEY, rebind_s=1.0)
    enc = lambda m: encode_operator(m, KEY)
    assert rx.accept(enc(_op(1)), 0.0) is not None and rx.session_id == 0x1234
    assert rx.accept(enc(_op(1)), 0.01) is None and rx.stats.duplicated == 1
    assert rx.accept(enc(_op(4)), 0.02).seq == 4 and rx.stats.lost == 2
    assert rx.accept(enc(_op(1, sid=0x99)), 0.5) is None and rx.stats.rejected["bad_session"] == 1
    assert rx.accept(encode_operator(_op(5)), 0.6) is None and rx.stats.rejected["missing_tag"] == 1
    assert rx.accept(enc(_op(1, sid=0x99)), 1.1) is not None and rx.session_id == 0x99  # 1.08 s of silence
    assert rx.latest is not None and rx.latest.session_id == 0x99 and rx.stats.received == 3
