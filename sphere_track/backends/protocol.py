"""Wire format of the robot link: one UDP datagram = one frame (see docs/robot-protocol.md).

Pure functions only (bytes in, values out): the socket code lives in ``robot.py`` and
``emulator.py``, so the format can be tested and fuzzed without a network. Two versions:
version 1 (CRC-32, no authentication: loopback only) and version 2 (keyed tags, sessions; below).

Version 1 frame, little-endian::

    offset size  field
    0      4     magic        b"SPHR"
    4      1     version      PROTOCOL_VERSION
    5      1     type         MsgType
    6      2     payload_len  bytes of payload that follow the header
    8      4     seq          sender's sequence number (uint32, +1 per frame of this type)
    12     8     t_s          sender's monotonic clock (float64 s)
    20     n     payload      depends on type (below)
    20+n   4     crc32        zlib.crc32 of bytes [0, 20+n)

Version 2 frame (``encode_v2``/``decode_v2``)::

    offset size  field
    0      4     magic        b"SPHR"
    4      1     version      2
    5      1     type         MsgType
    6      2     payload_len
    8      8     session_id   0 in HELLO; else the session's public id (auth.derive_session)
    16     8     seq          uint64, per session and direction, from 1, never wraps
    24     8     t_s          sender's monotonic clock (float64 s)
    32     n     payload
    32+n   16    tag          HMAC-SHA256(key, bytes [0, 32+n)) truncated to 128 bits

The version sits at a fixed offset before anything whose layout a later version might change,
so a receiver can say "wrong version" rather than "garbage".
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from sphere_track.backends import auth

MAGIC = b"SPHR"
PROTOCOL_VERSION = 1  # the unauthenticated version, kept for loopback
PROTOCOL_V2 = 2  # authenticated

_HEADER = struct.Struct("<4sBBHId")
_CRC = struct.Struct("<I")
HEADER_SIZE = _HEADER.size  # 20
CRC_SIZE = _CRC.size  # 4
_HEADER_V2 = struct.Struct("<4sBBHQQd")
HEADER_V2_SIZE = _HEADER_V2.size  # 32
TAG_SIZE = auth.TAG_SIZE  # 16
MAX_FRAME = 512  # no valid frame is longer; bounds what a receiver has to look at


class MsgType(enum.IntEnum):
    STATE = 1  # bridge -> backend, 50 Hz
    COMMAND = 2  # backend -> bridge: torques
    STOP = 3  # backend -> bridge: zero torque now, ignore commands until the next HELLO
    HELLO = 4  # backend -> bridge: start a session at this pose (re-zeroes odometry, clears STOP); v2: a nonce
    CHALLENGE = 5  # v2, bridge -> backend: the backend's nonce echoed and the bridge's own
    START = 6  # v2, backend -> bridge: first frame of the new session, at this pose (what v1's HELLO does)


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
_HELLO_V2 = struct.Struct(f"<{auth.NONCE_SIZE}s")  # nonce_c
_CHALLENGE = struct.Struct(f"<{auth.NONCE_SIZE}s{auth.NONCE_SIZE}s")  # nonce_c (echo), nonce_b
_PAYLOAD_V2 = {MsgType.STATE: _STATE, MsgType.COMMAND: _COMMAND, MsgType.STOP: _STOP,
               MsgType.HELLO: _HELLO_V2, MsgType.CHALLENGE: _CHALLENGE, MsgType.START: _HELLO}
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


class NoSession(FrameError):
    """v2: the header names a session this end does not have (another run's, or none yet)."""

    reason = "no_session"


class BadTag(FrameError):
    """v2: the tag does not verify: a wrong key, a forgery, or any changed bit."""

    reason = "bad_tag"


class Replayed(FrameError):
    """v2: an authentic frame whose seq was already accepted in this session."""

    reason = "replay"


class StaleFrame(FrameError):
    """v2: an authentic frame older than the replay window can vouch for."""

    reason = "stale"


REJECT_REASONS = tuple(
    c.reason for c in (FrameTooShort, FrameTooLong, BadMagic, WrongVersion, BadChecksum, UnknownType,
                       BadLength, NonFiniteField, BadField, NoSession, BadTag, Replayed, StaleFrame)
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


@dataclass(frozen=True)
class HelloNonce:
    """v2 HELLO: the backend's fresh nonce."""

    nonce_c: bytes


@dataclass(frozen=True)
class Challenge:
    """v2 CHALLENGE: the backend's nonce echoed (binds the answer to that HELLO) and the bridge's."""

    nonce_c: bytes
    nonce_b: bytes


@dataclass(frozen=True)
class Start:
    """v2 START: the session's first backend frame, at this pose."""

    pose: tuple[float, float, float]


Payload = State | Command | Stop | Hello | HelloNonce | Challenge | Start


@dataclass(frozen=True)
class Frame:
    type: MsgType
    seq: int
    t_s: float
    payload: Payload
    session_id: int = 0  # v2 only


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


def _state_body(state: State) -> bytes:
    return _STATE.pack(
        state.echo_seq % _U32, state.flags % _U32, float(state.echo_age_s),
        *_floats(state.pose, 3, "pose"), *_floats(state.q, 4, "q"), *_floats(state.qdot, 4, "qdot"),
    )


def encode_state(seq: int, t_s: float, state: State, *, version: int = PROTOCOL_VERSION) -> bytes:
    return _pack(MsgType.STATE, seq, t_s, _state_body(state), version)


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
    """The version-1 frame in ``data``, or a FrameError subclass naming why it is not one.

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
    kind = _kind(msg_type, _PAYLOAD)
    body = data[HEADER_SIZE : n - CRC_SIZE]
    _check_length(kind, length, body, _PAYLOAD)
    return Frame(kind, seq, _timestamp(t_s), _payload(kind, _PAYLOAD[kind].unpack(body)))


def _kind(msg_type: int, layouts: dict) -> MsgType:
    try:
        kind = MsgType(msg_type)
    except ValueError:
        kind = None
    if kind not in layouts:
        raise UnknownType(f"message type {msg_type} is not one of {[int(t) for t in layouts]}") from None
    return kind


def _check_length(kind: MsgType, length: int, body: bytes, layouts: dict) -> None:
    size = layouts[kind].size
    if length != len(body) or length != size:
        raise BadLength(f"{kind.name} payload is {len(body)} bytes, header says {length}, expected {size}")


def _timestamp(t_s: float) -> float:
    _finite((t_s,), "timestamp")
    return t_s


def _payload(kind: MsgType, fields: tuple) -> Payload:
    """The message from its unpacked fields; value checks (NaN, unknown enum) here, for both versions."""
    if kind is MsgType.STATE:
        _finite(fields[2:], "state")
        return State(fields[0], fields[1], fields[2], tuple(fields[3:6]), tuple(fields[6:10]), tuple(fields[10:14]))
    if kind is MsgType.COMMAND:
        _finite(fields, "command")
        return Command(*fields)
    if kind is MsgType.STOP:
        try:
            return Stop(StopReason(fields[0]))
        except ValueError:
            raise BadField(f"stop reason {fields[0]} is unknown") from None
    if kind is MsgType.CHALLENGE:
        return Challenge(*fields)
    if len(fields) == 1:  # v2 HELLO: the nonce
        return HelloNonce(fields[0])
    _finite(fields, "pose")
    return Start(tuple(fields)) if kind is MsgType.START else Hello(tuple(fields))


# --- version 2: authenticated frames ---------------------------------------------------------------
_U64 = 1 << 64


def _body_v2(payload: Payload) -> tuple[MsgType, bytes]:
    if isinstance(payload, State):
        return MsgType.STATE, _state_body(payload)
    if isinstance(payload, Command):
        return MsgType.COMMAND, _COMMAND.pack(float(payload.tau_v), float(payload.tau_r))
    if isinstance(payload, Stop):
        return MsgType.STOP, _STOP.pack(int(payload.reason))
    if isinstance(payload, HelloNonce):
        return MsgType.HELLO, _HELLO_V2.pack(_nonce(payload.nonce_c))
    if isinstance(payload, Challenge):
        return MsgType.CHALLENGE, _CHALLENGE.pack(_nonce(payload.nonce_c), _nonce(payload.nonce_b))
    if isinstance(payload, Start):
        return MsgType.START, _HELLO.pack(*_floats(payload.pose, 3, "pose"))
    raise TypeError(f"{type(payload).__name__} is not a version-2 message")


def _nonce(value: bytes) -> bytes:
    if len(value) != auth.NONCE_SIZE:
        raise ValueError(f"a nonce is {auth.NONCE_SIZE} bytes (got {len(value)})")
    return bytes(value)


def encode_v2(session_id: int, seq: int, t_s: float, payload: Payload, key: bytes) -> bytes:
    """One version-2 frame carrying ``payload``, tagged with ``key`` (auth.hello_key for HELLO, else
    the session key of the sender's direction)."""
    if not 0 <= session_id < _U64 or not 0 < seq < _U64:
        raise ValueError(f"session_id must be a uint64 and seq in [1, 2^64) (got {session_id}, {seq})")
    kind, body = _body_v2(payload)
    head = _HEADER_V2.pack(MAGIC, PROTOCOL_V2, int(kind), len(body), session_id, seq, float(t_s))
    data = head + body
    return data + auth.tag(key, data)


# Given a v2 frame's type, session id and raw payload: the key its tag must verify under, or None
# when this end has no such session. The payload is there for CHALLENGE, whose key the backend can
# only derive from the bridge's nonce inside it.
KeyLookup = Callable[[MsgType, int, bytes], "bytes | None"]


def decode_v2(data: bytes, key_for: KeyLookup) -> Frame:
    """The version-2 frame in ``data`` whose tag verifies, or a FrameError subclass naming why not.

    Order: size, magic, version, type and length (layout only: nothing in them is trusted yet), then
    the session (NoSession), then the tag over header and payload (BadTag), and only then the values.
    Replay is the receiver's session state (auth.ReplayWindow), checked after this returns.
    """
    data = bytes(data)
    n = len(data)
    if n > MAX_FRAME:
        raise FrameTooLong(f"{n} bytes is longer than any frame ({MAX_FRAME})")
    # magic and version first (5 bytes, the same in every version): a v1 peer, whose frames can be
    # shorter than any v2 frame, is then told "wrong version", not "too short"
    if n >= 5 and data[:4] != MAGIC:
        raise BadMagic(f"magic {data[:4]!r} is not {MAGIC!r}")
    if n >= 5 and data[4] != PROTOCOL_V2:
        raise WrongVersion(f"protocol version {data[4]} (this end speaks {PROTOCOL_V2})")
    if n < HEADER_V2_SIZE + TAG_SIZE:
        raise FrameTooShort(f"{n} bytes is shorter than a v2 header and tag ({HEADER_V2_SIZE + TAG_SIZE})")
    _, _, msg_type, length, session_id, seq, t_s = _HEADER_V2.unpack_from(data, 0)
    kind = _kind(msg_type, _PAYLOAD_V2)
    body = data[HEADER_V2_SIZE : n - TAG_SIZE]
    _check_length(kind, length, body, _PAYLOAD_V2)
    key = key_for(kind, session_id, body)
    if key is None:
        raise NoSession(f"{kind.name} for session {session_id:016x}, which this end does not have")
    if not auth.tag_ok(key, data[: n - TAG_SIZE], data[n - TAG_SIZE :]):
        raise BadTag(f"{kind.name} tag does not verify")
    return Frame(kind, seq, _timestamp(t_s), _payload(kind, _PAYLOAD_V2[kind].unpack(body)), session_id)


def admit(window: auth.ReplayWindow, frame: Frame) -> None:
    """Record an authentic frame in the receiver's replay window, or raise Replayed / StaleFrame."""
    verdict = window.verdict(frame.seq)
    if verdict == "replay":
        raise Replayed(f"{frame.type.name} seq {frame.seq} was already received in this session")
    if verdict == "stale":
        raise StaleFrame(f"{frame.type.name} seq {frame.seq} is older than the replay window "
                         f"(newest {window.top}, window {window.size})")
    window.accept(frame.seq)


def seq_newer(a: int, b: int) -> bool:
    """True when sequence number ``a`` comes after ``b`` (uint32 serial arithmetic, RFC 1982
    style), so a long session survives the counter wrapping."""
    diff = (a - b) % _U32
    return 0 < diff < (_U32 >> 1)


def seq_gap(a: int, b: int) -> int:
    """Frames missing between ``b`` and the newer ``a`` (0 when ``a`` follows ``b`` directly)."""
    return ((a - b) % _U32) - 1
