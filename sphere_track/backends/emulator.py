"""The robot's bridge, played by the simulated plant in real time, over the robot-link protocol.

It behaves as we require of the real bridge: a state frame every 20 ms whether or not anyone
listens, the newest torque command held (zero-order hold) for at most ``hold_s`` and then zeroed,
STOP latched until the next HELLO. Faults for testing the backend: packet loss in both directions,
added delay and jitter (which also reorders), a frozen state stream (the same frame, byte for byte,
resent: a stuck sensor), and a crash (the process dies without a word). All randomness comes from
one seeded generator.

The plant is any ``Backend`` (normally ``SimBackend``, with the configured terrain), so whatever the
simulator models, the emulator serves.

With a pre-shared key it speaks protocol version 2 as the bridge must: a HELLO with a valid tag
gets a CHALLENGE (a fresh nonce of the bridge's own) but changes nothing; only a START under the
derived session keys replaces the current session, so a replayed HELLO cannot take the robot from
a run. Frames that fail authentication are counted by reason and have no effect at all: they
neither move the plant nor refresh the hold time.
"""

from __future__ import annotations

import heapq
import itertools
import math
import secrets
import select
import socket
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sphere_track.backends import auth
from sphere_track.backends import protocol as p
from sphere_track.interfaces import Backend


@dataclass(frozen=True)
class Faults:
    loss: float = 0.0  # probability that any one datagram (either direction) is dropped
    delay_ms: float = 0.0  # added one-way delay, each direction
    jitter_ms: float = 0.0  # uniform +-jitter on that delay (clipped at 0); reorders when > 20 ms
    freeze_after_s: float | None = None  # session time after which the state stream freezes
    crash_after_s: float | None = None  # session time after which the bridge dies
    # the ranges (loss in [0, 1), the rest >= 0) are the command's: sphere_track.schema.bridge


class _DelayLine:
    """Datagrams waiting out their added delay, in due order (a tie keeps arrival order)."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, bytes, tuple]] = []
        self._count = itertools.count()

    def push(self, due: float, data: bytes, addr: tuple) -> None:
        heapq.heappush(self._heap, (due, next(self._count), data, addr))

    def next_due(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def pop_due(self, now: float):
        while self._heap and self._heap[0][0] <= now:
            due, _, data, addr = heapq.heappop(self._heap)
            yield data, addr


_PENDING_MAX = 8  # HELLOs awaiting their START; a flood of replayed HELLOs only evicts the oldest
_NONCES_KEPT = 4096  # backend nonces of sessions already opened: a HELLO reusing one is a replay


@dataclass
class _Session:
    """v2: one session as the bridge holds it (pending until its START, then current)."""

    keys: auth.SessionKeys
    nonce_c: bytes
    nonce_b: bytes
    rx: auth.ReplayWindow = field(default_factory=auth.ReplayWindow)
    tx: int = 0  # last seq sent (bridge -> backend), CHALLENGE included

    def next_seq(self) -> int:
        self.tx += 1
        return self.tx


@dataclass
class BridgeCounters:
    frames_sent: int = 0
    frames_dropped_out: int = 0  # state frames the loss fault ate
    datagrams_dropped_in: int = 0  # incoming datagrams the loss fault ate
    commands: int = 0
    commands_ignored: int = 0  # stale, or arriving while STOP is latched / before a session
    hellos: int = 0  # v1 HELLO, v2 START
    challenges: int = 0  # v2: CHALLENGE frames sent
    stops: int = 0
    hold_expired: int = 0  # ticks at which the held torque had to be zeroed
    rejected: dict[str, int] = field(default_factory=dict)
    overruns: int = 0

    def as_dict(self) -> dict:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.__dict__.items()}


class BridgeEmulator:
    """Serves ``plant`` on ``bind``; sends state frames to ``peer`` (the robot backend)."""

    def __init__(
        self,
        plant: Backend,
        *,
        bind: tuple[str, int],
        peer: tuple[str, int],
        hold_s: float = 0.1,
        period_s: float = 0.02,
        tau_max: tuple[float, float] = (math.inf, math.inf),
        faults: Faults = Faults(),
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        say: Callable[[str], None] = lambda line: None,
        psk: auth.PreSharedKey | None = None,
    ) -> None:
        self.plant = plant
        self._psk = psk  # None: protocol v1
        self._hello_key = auth.hello_key(psk) if psk is not None else b""
        self._session: _Session | None = None
        self._pending: OrderedDict[bytes, _Session] = OrderedDict()
        self._used_nonces: OrderedDict[bytes, None] = OrderedDict()
        self.peer = (socket.gethostbyname(peer[0]), int(peer[1]))
        self.hold_s, self.period_s = float(hold_s), float(period_s)
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.faults = faults
        self.counters = BridgeCounters(rejected={})
        self._rng = np.random.default_rng(seed)
        self._clock = clock
        self._say = say
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self._out, self._in = _DelayLine(), _DelayLine()
        self._obs = plant.reset(np.zeros(3))
        self._seq = 0
        self._session_hello: int | None = None
        self._session_t0 = 0.0
        self._stopped = False
        self._tau = np.zeros(2)
        self._last_cmd_seq: int | None = None
        self._last_cmd_rx = -math.inf
        self._echo_seq, self._echo_rx = 0, 0.0
        self._frozen: bytes | None = None
        self._running = True
        self._opened_now = False

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def stop_serving(self) -> None:
        """Ask ``serve`` to return (from a signal handler or another thread)."""
        self._running = False

    def close(self) -> None:
        self._sock.close()

    # --- the loop ------------------------------------------------------------------------------
    def serve(self, duration_s: float | None = None) -> str:
        """Run until ``stop_serving``, ``duration_s``, or the crash fault; returns why it ended
        ("stopped", "duration", "crash")."""
        start = next_tick = self._clock()
        while self._running:
            now = self._clock()
            if duration_s is not None and now - start >= duration_s:
                return "duration"
            if self._due(self.faults.crash_after_s, now):
                self._say(f"crash fault: dying at session time {now - self._session_t0:.2f} s")
                return "crash"
            wake = min(next_tick, self._out.next_due(), self._in.next_due())
            try:
                select.select([self._sock], [], [], max(wake - now, 0.0))
            except InterruptedError:
                pass
            now = self._clock()
            self._receive(now)
            for data, addr in self._in.pop_due(now):
                self._handle(data, addr, now)
            if now >= next_tick:
                self._tick(now)
                next_tick += self.period_s
                if now - next_tick > 5 * self.period_s:  # far behind (machine stalled): re-anchor
                    self.counters.overruns += 1
                    next_tick = now + self.period_s
            for data, addr in self._out.pop_due(self._clock()):
                self._sendto(data, addr)
        return "stopped"

    def _due(self, after_s: float | None, now: float) -> bool:
        return after_s is not None and self._session_hello is not None and now - self._session_t0 >= after_s

    def _delay(self) -> float:
        f = self.faults
        jitter = self._rng.uniform(-f.jitter_ms, f.jitter_ms) if f.jitter_ms > 0 else 0.0
        return max(f.delay_ms + jitter, 0.0) / 1000.0

    def _lost(self) -> bool:
        return self.faults.loss > 0 and self._rng.random() < self.faults.loss

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(p.MAX_FRAME + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP "port unreachable" from an earlier send: nobody listens yet
                continue
            if self._lost():
                self.counters.datagrams_dropped_in += 1
                continue
            self._in.push(now + self._delay(), data, addr[:2])

    def _reject(self, reason: str) -> None:
        self.counters.rejected[reason] = self.counters.rejected.get(reason, 0) + 1

    def _handle(self, data: bytes, addr: tuple, now: float) -> None:
        if addr != self.peer:
            self._reject("source")
            return
        try:
            frame = p.decode(data) if self._psk is None else self._open_v2(data, now)
        except p.FrameError as exc:
            self._reject(exc.reason)
            return
        if frame is None:
            return
        c = self.counters
        msg = frame.payload
        if isinstance(msg, (p.Hello, p.Start)):
            c.hellos += 1
            self._echo(frame.seq, now)
            # v1: a resent HELLO of this session only needs the ack. v2: each START has a seq of its
            # own, and only the one that opened the session (see _open_v2) resets the plant
            new = frame.seq != self._session_hello if isinstance(msg, p.Hello) else self._opened_now
            if new:
                self._obs = self.plant.reset(np.asarray(msg.pose, dtype=float))
                self._session_hello, self._session_t0 = frame.seq, now
                self._stopped, self._tau, self._frozen = False, np.zeros(2), None
                self._last_cmd_seq, self._last_cmd_rx = None, now
                what = "HELLO" if isinstance(msg, p.Hello) else "authenticated START"
                self._say(f"session: {what} from {addr[0]}:{addr[1]} at pose {list(msg.pose)}")
            self._send_state(now)  # the ack, at once: reset() is waiting for it
        elif isinstance(msg, p.Stop):
            c.stops += 1
            self._echo(frame.seq, now)
            if not self._stopped:
                self._say(f"STOP received ({msg.reason.name}): torque zeroed until the next HELLO")
            self._stopped, self._tau = True, np.zeros(2)
        elif isinstance(msg, p.Command):
            if self._session_hello is None or self._stopped or (
                self._last_cmd_seq is not None and not self._newer(frame.seq, self._last_cmd_seq)
            ):  # (v2: replays never get here; this drops commands that arrive out of order)
                c.commands_ignored += 1
                return
            c.commands += 1
            self._last_cmd_seq, self._last_cmd_rx = frame.seq, now
            self._tau = np.clip([msg.tau_v, msg.tau_r], -self.tau_max, self.tau_max)
            self._echo(frame.seq, now)
        else:
            self._reject("type")

    def _newer(self, a: int, b: int) -> bool:
        return p.seq_newer(a, b) if self._psk is None else a > b  # v2 seqs are 64-bit and never wrap

    # --- protocol v2 --------------------------------------------------------------------------------
    def _key_for(self, kind: p.MsgType, session_id: int, body: bytes) -> bytes | None:
        if session_id == 0:
            return self._hello_key if kind is p.MsgType.HELLO else None
        if self._session is not None and session_id == self._session.keys.session_id:
            return self._session.keys.c2b
        if kind is p.MsgType.START:  # only START may open a pending session
            for pend in self._pending.values():
                if pend.keys.session_id == session_id:
                    return pend.keys.c2b
        return None

    def _open_v2(self, data: bytes, now: float) -> p.Frame | None:
        """Authenticate and admit one v2 frame. HELLO is answered here (CHALLENGE) and returns None;
        a START of a pending session makes it the current one (``_opened_now``)."""
        self._opened_now = False
        frame = p.decode_v2(data, self._key_for)
        if frame.type is p.MsgType.HELLO:
            self._challenge(frame.payload.nonce_c, now)
            return None
        if frame.type not in (p.MsgType.START, p.MsgType.COMMAND, p.MsgType.STOP):
            raise p.UnknownType(f"a {frame.type.name} frame is not for the bridge")
        if self._session is not None and frame.session_id == self._session.keys.session_id:
            p.admit(self._session.rx, frame)
            return frame
        pend = next(s for s in self._pending.values() if s.keys.session_id == frame.session_id)
        p.admit(pend.rx, frame)
        del self._pending[pend.nonce_c]
        self._used_nonces[pend.nonce_c] = None
        while len(self._used_nonces) > _NONCES_KEPT:
            self._used_nonces.popitem(last=False)
        self._session, self._opened_now = pend, True  # the previous session's frames are now no_session
        return frame

    def _challenge(self, nonce_c: bytes, now: float) -> None:
        if nonce_c in self._used_nonces or (self._session is not None and nonce_c == self._session.nonce_c):
            raise p.Replayed("HELLO with the nonce of a session already opened")
        pend = self._pending.get(nonce_c)
        if pend is None:  # a retransmitted HELLO gets the same nonce_b again (same session keys)
            nonce_b = secrets.token_bytes(auth.NONCE_SIZE)  # never the seeded fault RNG: it must be unguessable
            pend = _Session(auth.derive_session(self._psk, nonce_c, nonce_b), nonce_c, nonce_b)
            self._pending[nonce_c] = pend
            while len(self._pending) > _PENDING_MAX:
                self._pending.popitem(last=False)
        self.counters.challenges += 1
        frame = p.encode_v2(pend.keys.session_id, pend.next_seq(), now,
                            p.Challenge(pend.nonce_c, pend.nonce_b), pend.keys.b2c)
        if self._lost():
            self.counters.frames_dropped_out += 1
            return
        self._out.push(now + self._delay(), frame, self.peer)

    def _echo(self, seq: int, now: float) -> None:
        self._echo_seq, self._echo_rx = seq, now

    def _tick(self, now: float) -> None:
        """One 20 ms step of the plant with the held torque, then one state frame."""
        if self._session_hello is not None:
            tau = self._tau
            if not self._stopped and now - self._last_cmd_rx > self.hold_s:
                if np.any(tau != 0.0):
                    self.counters.hold_expired += 1
                tau = self._tau = np.zeros(2)
            self._obs = self.plant.apply(tau, self.period_s)
        self._send_state(now)

    def _flags(self, now: float) -> int:
        flags = 0
        if self._session_hello is not None:
            flags |= p.FLAG_SESSION
        if self._stopped:
            flags |= p.FLAG_STOPPED
        if self._session_hello is not None and now - self._last_cmd_rx > self.hold_s:
            flags |= p.FLAG_HOLD_EXPIRED
        return flags

    def _send_state(self, now: float) -> None:
        if self._psk is not None and (self._session is None or self._stopped):
            return  # v2: state is for the session's backend only, and a STOP ended the session
        if self._frozen is not None:
            frame = self._frozen
        else:
            o = self._obs
            state = p.State(self._echo_seq, self._flags(now), now - self._echo_rx,
                            tuple(o.x), tuple(o.q), tuple(o.qdot))
            if self._psk is None:
                self._seq = (self._seq + 1) % (1 << 32)
                frame = p.encode_state(self._seq, now, state)
            else:
                s = self._session
                frame = p.encode_v2(s.keys.session_id, s.next_seq(), now, state, s.keys.b2c)
            if self._due(self.faults.freeze_after_s, now):
                self._frozen = frame
                self._say(f"freeze fault: state stream frozen at session time {now - self._session_t0:.2f} s")
        if self._lost():
            self.counters.frames_dropped_out += 1
            return
        self._out.push(now + self._delay(), frame, self.peer)

    def _sendto(self, data: bytes, addr: tuple) -> None:
        try:
            self._sock.sendto(data, addr)
            self.counters.frames_sent += 1
        except OSError:  # nobody listening yet: a bridge streams regardless
            pass
