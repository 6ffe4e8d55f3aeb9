"""Protocol v1 between the crane plant and the controller (see SPEC.md).

Sans-I/O: this package encodes, decodes and tracks session state; sockets and
clocks live in the processes. The conformance kit (``python -m protocol.conformance``)
is the one module here that does I/O.
"""
from .codec import FrameBuffer, decode, encode, peek_header
from .datachannel import DataReceiver, SequenceCounter, SequenceTracker, StreamStats
from .errors import ProtocolError, Reason
from .limits import PROTOCOL_VERSION
from .messages import (
    Accept, Command, CommandFlag, Configure, Error, Heartbeat, Hello, Imu, Mode, Reject, Reset,
    Role, Start, State, StateFlag, Stop,
)
from .models import ACTUATORS, MODELS, ModelSpec
from .session import Session, SessionState, check_configure, negotiate

__all__ = [
    "ACTUATORS", "Accept", "Command", "CommandFlag", "Configure", "DataReceiver", "Error", "FrameBuffer",
    "Heartbeat", "Hello", "Imu", "MODELS", "Mode", "ModelSpec", "PROTOCOL_VERSION", "ProtocolError",
    "Reason", "Reject", "Reset", "Role", "SequenceCounter", "SequenceTracker", "Session", "SessionState",
    "Start", "State", "StateFlag", "Stop", "StreamStats", "check_configure", "decode", "encode",
    "negotiate", "peek_header",
]
