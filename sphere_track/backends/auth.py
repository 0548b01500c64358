"""Authentication of the robot link (protocol version 2): keyed tags, session keys, replay window.

Pure functions and small value classes over the standard library (``hmac``, ``hashlib``); no
sockets, no files (the key file lives in ``keyfile.py``). See docs/robot-protocol.md, "Version 2".

- Tags are HMAC-SHA256 truncated to 128 bits (``TAG_SIZE``), over the frame's header and payload.
- Keys come from the pre-shared key (PSK) through HKDF (RFC 5869) with SHA-256:
  ``hello_key(psk)`` tags HELLO (the only frame sent before a session exists), and
  ``derive_session(psk, nonce_c, nonce_b)`` gives, per session, one key per direction and a public
  session id. Both nonces are fresh random bytes, one from each end, so no frame of one session
  verifies in another, and a replayed HELLO opens nothing the replayer can use.
- ``ReplayWindow`` is the sliding window of RFC 4303 §3.4.3 (IPsec ESP) on 64-bit sequence numbers.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field

TAG_SIZE = 16  # bytes of HMAC-SHA256 kept: 128 bits, the floor NIST SP 800-107 allows for HMAC tags
NONCE_SIZE = 16  # bytes per side; 2 x 128 random bits make a session key repeat out of reach
KEY_MIN_BYTES = 16  # a PSK shorter than 128 bits is refused
KEY_MAX_BYTES = 64  # one SHA-256 block: longer keys are hashed by HMAC anyway, so they add nothing
SESSION_ID_SIZE = 8
REPLAY_WINDOW = 64  # frames: 1.28 s of reordering at 50 Hz is accepted; anything older is stale

_HASH = hashlib.sha256
_HASH_LEN = _HASH().digest_size
# Domain separation: a key derived here is never a key of any other protocol, nor of another version.
_SALT = b"sphere-track robot-link v2"


class PreSharedKey:
    """The PSK. Its bytes never appear in ``repr``/``str``, so a key cannot leak through a log line,
    an exception message or a config dump by accident; only ``secret()`` hands them out."""

    __slots__ = ("_key",)

    def __init__(self, key: bytes) -> None:
        key = bytes(key)
        if not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
            raise ValueError(f"a pre-shared key must have {KEY_MIN_BYTES * 8} to {KEY_MAX_BYTES * 8} bits "
                             f"(got {len(key) * 8})")
        self._key = key

    def secret(self) -> bytes:
        return self._key

    @property
    def bits(self) -> int:
        return len(self._key) * 8

    def __repr__(self) -> str:
        return f"PreSharedKey(<{self.bits} bits, redacted>)"

    __str__ = __repr__

    def __reduce__(self):  # no pickling: a key must not travel into a worker's pickle or a log
        raise TypeError("a PreSharedKey cannot be pickled")


# --- HKDF (RFC 5869) -----------------------------------------------------------------------------
def hkdf_extract(salt: bytes, ikm: bytes) -> bytes:
    """PRK = HMAC-Hash(salt, IKM) (RFC 5869 §2.2)."""
    return hmac.new(salt or bytes(_HASH_LEN), ikm, _HASH).digest()


def hkdf_expand(prk: bytes, info: bytes, length: int) -> bytes:
    """OKM = T(1) | T(2) | … truncated to ``length``, T(i) = HMAC(PRK, T(i−1) | info | i) (RFC 5869 §2.3)."""
    if not 0 < length <= 255 * _HASH_LEN:
        raise ValueError(f"HKDF can expand to 1..{255 * _HASH_LEN} bytes (asked {length})")
    out, block = b"", b""
    for i in range(1, -(-length // _HASH_LEN) + 1):
        block = hmac.new(prk, block + info + bytes([i]), _HASH).digest()
        out += block
    return out[:length]


def hello_key(psk: PreSharedKey) -> bytes:
    """The key that tags HELLO frames: fixed per PSK, since no nonce has been exchanged yet."""
    return hkdf_expand(hkdf_extract(_SALT, psk.secret()), b"hello", _HASH_LEN)


@dataclass(frozen=True)
class SessionKeys:
    """What both ends derive from the PSK and the two nonces. ``session_id`` is public (it travels in
    every header so a receiver picks the right keys); the two keys are per direction, so a frame can
    never be reflected back at its sender."""

    session_id: int
    c2b: bytes = field(repr=False)  # backend -> bridge (HELLO aside: START, COMMAND, STOP)
    b2c: bytes = field(repr=False)  # bridge -> backend (CHALLENGE, STATE)


def derive_session(psk: PreSharedKey, nonce_c: bytes, nonce_b: bytes) -> SessionKeys:
    """HKDF-Extract with salt = domain ‖ nonce_c ‖ nonce_b and IKM = PSK, then one HKDF-Expand per
    output with its own label. The nonces in the salt make every session's keys independent."""
    if len(nonce_c) != NONCE_SIZE or len(nonce_b) != NONCE_SIZE:
        raise ValueError(f"nonces must be {NONCE_SIZE} bytes")
    prk = hkdf_extract(_SALT + nonce_c + nonce_b, psk.secret())
    sid = int.from_bytes(hkdf_expand(prk, b"session id", SESSION_ID_SIZE), "little")
    return SessionKeys(
        session_id=sid or 1,  # 0 means "no session" in a header (HELLO)
        c2b=hkdf_expand(prk, b"backend to bridge", _HASH_LEN),
        b2c=hkdf_expand(prk, b"bridge to backend", _HASH_LEN),
    )


# --- tags ------------------------------------------------------------------------------------------
def tag(key: bytes, data: bytes) -> bytes:
    """HMAC-SHA256(key, data) truncated to ``TAG_SIZE`` bytes."""
    return hmac.new(key, data, _HASH).digest()[:TAG_SIZE]


def tag_ok(key: bytes, data: bytes, received: bytes) -> bool:
    """Constant-time comparison, so timing tells a forger nothing about how many bytes matched."""
    return hmac.compare_digest(tag(key, data), received)


# --- replay window -------------------------------------------------------------------------------
class ReplayWindow:
    """Sliding anti-replay window (RFC 4303 §3.4.3) over sequence numbers that start at 1 and never
    wrap (64 bits: 50 Hz for 10¹⁰ years).

    ``verdict(seq)`` only looks; ``accept(seq)`` records. A receiver calls ``verdict`` after the tag
    verified, then ``accept`` — so a forged frame can neither be counted as a replay nor move the
    window.
    """

    def __init__(self, size: int = REPLAY_WINDOW) -> None:
        if size < 1:
            raise ValueError("the replay window needs at least one slot")
        self.size = int(size)
        self.top = 0  # highest accepted seq (0: none yet)
        self._bits = 0  # bit i set: seq top − i was accepted

    def verdict(self, seq: int) -> str | None:
        """None (new), "replay" (accepted before) or "stale" (older than the window can tell)."""
        if seq <= 0:
            return "stale"
        if seq > self.top:
            return None
        back = self.top - seq
        if back >= self.size:
            return "stale"
        return "replay" if (self._bits >> back) & 1 else None

    def accept(self, seq: int) -> None:
        if self.verdict(seq) is not None:
            raise ValueError(f"seq {seq} is not acceptable")
        if seq > self.top:
            shift = seq - self.top
            self._bits = ((self._bits << shift) | 1) & ((1 << self.size) - 1) if shift < self.size else 1
            self.top = seq
        else:
            self._bits |= 1 << (self.top - seq)
