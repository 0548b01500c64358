"""Wire format of the robot link: one UDP datagram = one frame (see docs/robot-protocol.md).

Pure functions only (bytes in, values out): the socket code lives in ``robot.py`` and
``emulator.py``, so the format can be tested and fuzzed without a network.

Frame, little-endian::

    offset size  field
    0      4     magic        b"SPHR"
    4      1     version      PROTOCOL_VERSION
    5      1     type         MsgType
    6      2     payload_len  bytes of payload that follow the header
    8      4     seq          sender's sequence number (uint32, +1 per frame of this type)
    12     8     t_s          sender's monotonic clock (float64 s)
    20     n     payload      depends on type (below)
    20+n   4     crc32        zlib.crc32 of bytes [0, 20+n)

The version sits at a fixed offset before anything whose layout a later version might change,
so a receiver can say "wrong version" rather than "garbage".
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass

MAGIC = b"SPHR"
PROTOCOL_VERSION = 1

_HEADER = struct.Struct("<4sBBHId")
_CRC = struct.Struct("<I")
HEADER_SIZE = _HEADER.size  # 20
CRC_SIZE = _CRC.size  # 4
MAX_FRAME = 512  # no valid frame is longer; bounds what a receiver has to look at


class MsgType(enum.IntEnum):
    STATE = 1  # bridge -> backend, 50 Hz
    COMMAND = 2  # backend -> bridge: torques
    STOP = 3  # backend -> bridge: zero torque now, ignore commands until the next HELLO
    HELLO = 4  # backend -> bridge: start a session at this pose (re-zeroes odometry, clears STOP)


class StopReason(enum.IntEnum):
    SHUTDOWN = 1  # the run ended or was interrupted (close())
    WATCHDOG = 2  # the backend saw no valid state frame for link_timeout_ms


# State flags (bit field in the state payload).
FLAG_SESSION = 1 << 0  # a HELLO was accepted; pose is in the session's frame
FLAG_STOPPED = 1 << 1  # a STOP is latched: torque is zero until the next HELLO
FLAG_HOLD_EXPIRED = 1 << 2  # no command within the hold time: the bridge zeroed the torque

# Payloads. STATE: echo_seq (newest COMMAND/HELLO seq the bridge received), flags, echo_age_s (how
# long the bridge held that command before this frame: subtracting it from a round trip leaves the
# network part), pose [X, Y, phi], q [theta, alpha, q_r, beta], qdot.
_STATE = struct.Struct("<IId3d4d4d")
_COMMAND = struct.Struct("<2d")  # tau_v, tau_r (N m)
_STOP = struct.Struct("<B")  # StopReason
_HELLO = struct.Struct("<3d")  # initial pose [X, Y, phi]
_PAYLOAD = {MsgType.STATE: _STATE, MsgType.COMMAND: _COMMAND, MsgType.STOP: _STOP, MsgType.HELLO: _HELLO}
_U32 = 1 << 32


# --- errors: one subclass per reason, so a receiver can count each -------------------------------
class FrameError(ValueError):
    """A datagram that is not a valid frame. ``reason`` is a short stable counter name."""

    reason = "malformed"


class FrameTooShort(FrameError):
    reason = "too_short"


class FrameTooLong(FrameError):
    reason = "too_long"


class BadMagic(FrameError):
    reason = "bad_magic"


class WrongVersion(FrameError):
    reason = "wrong_version"


class BadChecksum(FrameError):
    reason = "bad_crc"


class UnknownType(FrameError):
    reason = "unknown_type"


class BadLength(FrameError):
    reason = "bad_length"


class NonFiniteField(FrameError):
    reason = "non_finite"


class BadField(FrameError):
    reason = "bad_field"


REJECT_REASONS = tuple(
    c.reason for c in (FrameTooShort, FrameTooLong, BadMagic, WrongVersion, BadChecksum, UnknownType,
                       BadLength, NonFiniteField, BadField)
)


# --- decoded messages ----------------------------------------------------------------------------
@dataclass(frozen=True)
class State:
    echo_seq: int
    flags: int
    echo_age_s: float
    pose: tuple[float, float, float]
    q: tuple[float, float, float, float]
    qdot: tuple[float, float, float, float]


@dataclass(frozen=True)
class Command:
    tau_v: float
    tau_r: float


@dataclass(frozen=True)
class Stop:
    reason: StopReason


@dataclass(frozen=True)
class Hello:
    pose: tuple[float, float, float]


Payload = State | Command | Stop | Hello


@dataclass(frozen=True)
class Frame:
    type: MsgType
    seq: int
    t_s: float
    payload: Payload


# --- encode ------------------------------------------------------------------------------------------
def _pack(msg_type: MsgType, seq: int, t_s: float, body: bytes, version: int = PROTOCOL_VERSION) -> bytes:
    head = _HEADER.pack(MAGIC, version, int(msg_type), len(body), seq % _U32, float(t_s))
    data = head + body
    return data + _CRC.pack(zlib.crc32(data))


def _floats(values, n: int, name: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ValueError(f"{name} needs {n} values (got {len(out)})")
    return out


def encode_state(seq: int, t_s: float, state: State, *, version: int = PROTOCOL_VERSION) -> bytes:
    body = _STATE.pack(
        state.echo_seq % _U32, state.flags % _U32, float(state.echo_age_s),
        *_floats(state.pose, 3, "pose"), *_floats(state.q, 4, "q"), *_floats(state.qdot, 4, "qdot"),
    )
    return _pack(MsgType.STATE, seq, t_s, body, version)


def encode_command(seq: int, t_s: float, tau_v: float, tau_r: float) -> bytes:
    return _pack(MsgType.COMMAND, seq, t_s, _COMMAND.pack(float(tau_v), float(tau_r)))


def encode_stop(seq: int, t_s: float, reason: StopReason) -> bytes:
    return _pack(MsgType.STOP, seq, t_s, _STOP.pack(int(reason)))


def encode_hello(seq: int, t_s: float, pose) -> bytes:
    return _pack(MsgType.HELLO, seq, t_s, _HELLO.pack(*_floats(pose, 3, "pose")))


# --- decode ------------------------------------------------------------------------------------------
def _finite(values: tuple[float, ...], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise NonFiniteField(f"{what} has a NaN or infinite field")


def decode(data: bytes) -> Frame:
    """The frame in ``data``, or a FrameError subclass naming why it is not one.

    Checks run cheapest-and-most-telling first: size, magic, version (fixed offsets in every
    version), then the CRC over the whole frame, then type, length and field values.
    """
    data = bytes(data)
    n = len(data)
    if n < HEADER_SIZE + CRC_SIZE:
        raise FrameTooShort(f"{n} bytes is shorter than a header and CRC ({HEADER_SIZE + CRC_SIZE})")
    if n > MAX_FRAME:
        raise FrameTooLong(f"{n} bytes is longer than any frame ({MAX_FRAME})")
    magic, version, msg_type, length, seq, t_s = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise BadMagic(f"magic {magic!r} is not {MAGIC!r}")
    if version != PROTOCOL_VERSION:
        raise WrongVersion(f"protocol version {version} (this end speaks {PROTOCOL_VERSION})")
    (crc,) = _CRC.unpack_from(data, n - CRC_SIZE)
    if zlib.crc32(data[: n - CRC_SIZE]) != crc:
        raise BadChecksum("CRC32 mismatch")
    try:
        kind = MsgType(msg_type)
    except ValueError:
        raise UnknownType(f"message type {msg_type} is not one of {[int(t) for t in MsgType]}") from None
    body = data[HEADER_SIZE : n - CRC_SIZE]
    layout = _PAYLOAD[kind]
    if length != len(body) or length != layout.size:
        raise BadLength(f"{kind.name} payload is {len(body)} bytes, header says {length}, "
                        f"expected {layout.size}")
    _finite((t_s,), "timestamp")
    fields = layout.unpack(body)
    payload: Payload
    if kind is MsgType.STATE:
        echo_seq, flags, echo_age = fields[0], fields[1], fields[2]
        floats = fields[2:]
        _finite(floats, "state")
        payload = State(echo_seq, flags, echo_age, tuple(fields[3:6]), tuple(fields[6:10]), tuple(fields[10:14]))
    elif kind is MsgType.COMMAND:
        _finite(fields, "command")
        payload = Command(*fields)
    elif kind is MsgType.STOP:
        try:
            payload = Stop(StopReason(fields[0]))
        except ValueError:
            raise BadField(f"stop reason {fields[0]} is unknown") from None
    else:
        _finite(fields, "hello pose")
        payload = Hello(tuple(fields))
    return Frame(kind, seq, t_s, payload)


def seq_newer(a: int, b: int) -> bool:
    """True when sequence number ``a`` comes after ``b`` (uint32 serial arithmetic, RFC 1982
    style), so a long session survives the counter wrapping."""
    diff = (a - b) % _U32
    return 0 < diff < (_U32 >> 1)


def seq_gap(a: int, b: int) -> int:
    """Frames missing between ``b`` and the newer ``a`` (0 when ``a`` follows ``b`` directly)."""
    return ((a - b) % _U32) - 1
