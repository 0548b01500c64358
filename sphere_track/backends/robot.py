"""The robot backend: torque commands to the robot's motor/IMU bridge over UDP, state frames back.

The experiment loop cannot tell it from the simulator: ``reset`` opens a session, ``apply`` sends
one torque command and returns the newest state at the next 20 ms tick of the wall clock. What the
simulator never has to do lives here: pacing, ordering and validating datagrams, measuring the
round trip, and a watchdog that stops the robot and aborts the run when the bridge goes quiet.

Single-threaded on purpose: datagrams wait in the socket buffer while the planner solves, and every
``apply`` drains the buffer before judging the link, so a slow planner step is not mistaken for a
silent bridge.

With a pre-shared key (``backend.key_file``) the link speaks protocol version 2: every frame is
authenticated, each run opens a session of its own (HELLO, CHALLENGE, START), and replays are
rejected (``auth.py``, docs/robot-protocol.md). Without one it speaks version 1, which only loopback
may use unless ``backend.insecure=true`` says otherwise.
"""

from __future__ import annotations

import logging
import math
import secrets
import select
import socket
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from sphere_track.backends import auth
from sphere_track.backends import protocol as p
from sphere_track.backends.loopback import is_loopback
from sphere_track.interfaces import LinkLost, Observation

log = logging.getLogger("sphere_track")

_RTT_WINDOW = 128  # command send times kept for matching echoes; older echoes are too late to matter


@dataclass(frozen=True)
class LinkConfig:
    """``conf/backend/robot.yaml``, checked."""

    host: str = "127.0.0.1"
    port: int = 47210
    bridge_host: str = "127.0.0.1"
    bridge_port: int = 47211
    link_timeout_ms: float = 100.0
    connect_timeout_ms: float = 3000.0
    hello_interval_ms: float = 50.0
    stop_repeat: int = 10
    stop_interval_ms: float = 10.0
    key_file: str | None = None  # pre-shared key (protocol v2); only the path is ever kept in a config
    insecure: bool = False  # allow protocol v1 (no authentication) off loopback

    @classmethod
    def from_config(cls, cfg: Mapping) -> LinkConfig:
        """From the backend group, checked by sphere_track.schema.backend.Robot (types, ranges,
        and no unauthenticated link off loopback unless ``insecure``)."""
        return cls(**{k: cfg[k] for k in cls.__dataclass_fields__ if k in cfg})


class LinkStats:
    """Counters of one session; ``as_dict`` always has the same keys (the MCAP schema is fixed by
    the first message)."""

    def __init__(self) -> None:
        self.received = 0  # valid, newer state frames
        self.lost = 0  # gaps in the bridge's sequence numbers
        self.stale = 0  # valid but not newer than the state already used (v1: also duplicates)
        # v2 adds bad_tag, replay, stale (authentic but older than the replay window) and uses
        # no_session for frames of a session this run did not open
        self.rejected: dict[str, int] = {r: 0 for r in p.REJECT_REASONS}
        self.rejected.update(source=0, no_session=0, type=0)
        self.commands_sent = 0
        self.stops_sent = 0
        self.overruns = 0  # apply() entered after its tick had already passed
        self.bridge_stopped = 0  # state frames saying a STOP is latched on the bridge
        self._rtt: list[float] = []
        self._net_rtt: list[float] = []
        self.frame_age_s = math.nan
        self.version = p.PROTOCOL_VERSION

    def rtt(self, total_s: float, net_s: float) -> None:
        self._rtt.append(total_s)
        self._net_rtt.append(net_s)

    def as_dict(self) -> dict[str, float]:
        rtt = np.asarray(self._rtt) * 1000.0
        net = np.asarray(self._net_rtt) * 1000.0
        out = {
            "frames_received": float(self.received),
            "frames_lost": float(self.lost),
            "frames_stale": float(self.stale),
            "frames_rejected": float(sum(self.rejected.values())),
            **{f"rejected_{k}": float(v) for k, v in self.rejected.items()},
            "commands_sent": float(self.commands_sent),
            "stops_sent": float(self.stops_sent),
            "tick_overruns": float(self.overruns),
            "bridge_stopped": float(self.bridge_stopped),
            # command -> first state frame that reflects it (includes the bridge's wait for its tick)
            "rtt_ms_mean": float(rtt.mean()) if rtt.size else math.nan,
            "rtt_ms_max": float(rtt.max()) if rtt.size else math.nan,
            # the same minus the bridge's hold time: the network and the two ends' processing
            "net_rtt_ms_mean": float(net.mean()) if net.size else math.nan,
            "frame_age_ms": self.frame_age_s * 1000.0,
            "protocol_version": float(self.version),
        }
        return out


class RobotBackend:
    """``Backend`` over UDP. No socket exists until ``reset`` (``build`` also runs at validation)."""

    def __init__(self, link: LinkConfig, R: float, clock: Callable[[], float] = time.monotonic,
                 psk: auth.PreSharedKey | None = None) -> None:
        self.link = link
        self._psk = psk  # None: protocol v1
        self._keys: auth.SessionKeys | None = None  # v2: this run's session, once the bridge answered
        self._nonce_c: bytes | None = None  # v2: the nonce of the HELLO being answered
        self._rx_window = auth.ReplayWindow()
        self._challenge_keys: auth.SessionKeys | None = None
        self._R = float(R)
        self._clock = clock
        self._sock: socket.socket | None = None
        self._bridge: tuple[str, int] | None = None
        # v1: a random start, so the HELLO of this run (a new process) never has the seq of the last
        # run's: the bridge takes a HELLO with its session's seq for a retransmission, and the last
        # run's STOP would stay latched (v2 tells sessions apart by nonces and numbers each from 1)
        self._seq = secrets.randbits(32)
        self._sent: OrderedDict[int, float] = OrderedDict()
        self._echo_seen = -1
        self._last_seq: int | None = None
        self._newest: p.State | None = None
        self._last_valid = 0.0
        self._t0 = 0.0
        self._deadline = 0.0
        self._ticks = 0
        self._t_s = 0.0
        self._stopped = True
        self._bridge_halted = False  # a state of this session says a STOP is latched on the bridge
        self._unacked_since: float | None = None  # when the oldest command no state has echoed yet was sent
        self._stats = LinkStats()
        self._warned: set[str] = set()

    # --- Backend -------------------------------------------------------------------------------
    @property
    def version(self) -> int:
        return p.PROTOCOL_V2 if self._psk is not None else p.PROTOCOL_VERSION

    def reset(self, pose: np.ndarray) -> Observation:
        """Open the socket and a session at ``pose``; returns the bridge's first state of it.

        v1: HELLO(pose) until the bridge echoes it. v2: HELLO(nonce_c) until a CHALLENGE that echoes
        nonce_c and verifies under the session keys it implies (so the bridge holds the key too),
        then START(pose) under those keys until a STATE of the session echoes a START."""
        self._open()
        pose = np.asarray(pose, dtype=float).reshape(3)
        self._stats = LinkStats()
        self._stats.version = self.version
        self._last_seq, self._newest, self._echo_seen = None, None, -1
        self._keys, self._rx_window = None, auth.ReplayWindow()
        self._bridge_halted, self._unacked_since = False, None
        if self._psk is not None:
            self._seq = 0  # v2 numbers each session from 1 (v1 must not: its bridge tells HELLOs apart by seq)
        start = self._clock()
        give_up = start + self.link.connect_timeout_ms / 1000.0
        # v1: one HELLO, retransmitted unchanged: the same seq lets the bridge tell a repeat from a
        # new session, so a lost acknowledgement never resets the robot's pose twice. v2: the same
        # nonce plays that part for HELLO; each START is a new frame (a new seq, or the replay window
        # would take the repeat for a replay), and the bridge resets the pose for the first only.
        if self._psk is None:
            hello_seq = self._next_seq()
            hello = p.encode_hello(hello_seq, start, pose)
            acks = {hello_seq}
        else:
            self._nonce_c = secrets.token_bytes(auth.NONCE_SIZE)
            hello_seq = 1  # HELLO has no session to number it in; the nonce is what makes it unique
            hello = p.encode_v2(0, hello_seq, start, p.HelloNonce(self._nonce_c), auth.hello_key(self._psk))
            acks = set()
        next_send = start
        while True:
            now = self._clock()
            if now >= next_send:
                if self._psk is None or self._keys is None:
                    self._send(hello, track=hello_seq if self._psk is None else None)
                else:
                    seq = self._next_seq()
                    self._send(p.encode_v2(self._keys.session_id, seq, now, p.Start(tuple(pose)), self._keys.c2b),
                               track=seq)
                    acks.add(seq % (1 << 32))
                next_send = now + self.link.hello_interval_ms / 1000.0
            had_session = self._keys is not None
            self._wait_readable(min(next_send, give_up) - now)
            self._drain(self._clock(), need_session=False)
            if self._keys is not None and not had_session:
                next_send = self._clock()  # the CHALLENGE came: START at once
            s = self._newest
            if s is not None and s.flags & p.FLAG_SESSION and s.echo_seq in acks:
                break
            if self._clock() >= give_up:
                self._close_socket()
                if self._psk is None:
                    what, hint = "", ("is it running? backend.bridge_host/bridge_port; "
                                      "a bridge with a key file needs backend.key_file")
                elif self._keys is None:  # a bridge cannot answer a HELLO whose tag it cannot verify
                    what, hint = " to HELLO", ("is it running, with the same key? backend.bridge_host/bridge_port/"
                                               "key_file; a wrong key is counted as bad_tag on the bridge")
                else:
                    what, hint = " to START after its CHALLENGE", "a lossy link? backend.connect_timeout_ms"
                raise LinkLost(f"no answer from the robot bridge at {self._bridge_name()}{what} within "
                               f"{self.link.connect_timeout_ms:.0f} ms ({hint})")
        self._nonce_c = None
        self._stopped = False
        self._t0 = self._deadline = self._last_valid = self._clock()
        self._ticks, self._t_s = 0, 0.0
        return self._observe(self._newest)

    def apply(self, tau: np.ndarray, dt_s: float) -> Observation:
        """Send ``tau`` now, then return the newest valid state at the next tick (t0 + n·dt)."""
        if self._sock is None or self._stopped:
            raise LinkLost("apply() without an open session (reset() first)")
        tau = np.asarray(tau, dtype=float).reshape(2)
        now = self._clock()
        self._drain(now)
        self._watchdog(now)
        if not np.all(np.isfinite(tau)):
            # a non-finite torque never leaves this machine: the bridge gets STOP, the run fails
            self._stop_burst(p.StopReason.SHUTDOWN)
            raise FloatingPointError(f"non-finite torque {tau.tolist()} at t = {self._t_s:.3f} s")
        seq = self._next_seq()
        self._send(self._encode(seq, now, p.Command(float(tau[0]), float(tau[1]))), track=seq)
        self._stats.commands_sent += 1
        if self._unacked_since is None:
            self._unacked_since = now
        # Fixed deadlines (no re-anchoring) keep t_s equal to the wall time since reset, so the
        # reference is sampled when the robot is really there; a late call just returns at once.
        self._deadline += float(dt_s)
        if now > self._deadline:
            self._stats.overruns += 1
        while True:
            now = self._clock()
            remaining = self._deadline - now
            if remaining <= 0:
                break
            bark = self._last_valid + self.link.link_timeout_ms / 1000.0 - now
            self._wait_readable(min(remaining, max(bark, 0.0) + 1e-4))
            now = self._clock()
            self._drain(now)
            self._watchdog(now)
        self._ticks += 1
        self._t_s = self._ticks * float(dt_s)
        return self._observe(self._newest)

    def close(self) -> None:
        """STOP the robot (also on Ctrl-C and after errors: the loop calls this in ``finally``)."""
        if self._sock is None:
            return
        try:
            if not self._stopped:
                self._stop_burst(p.StopReason.SHUTDOWN)
        finally:
            self._close_socket()

    def stats(self) -> dict[str, float]:
        if self._newest is not None:
            self._stats.frame_age_s = self._clock() - self._last_valid
        return self._stats.as_dict()

    # --- link ----------------------------------------------------------------------------------
    def _open(self) -> None:
        self._close_socket()
        try:
            info = socket.getaddrinfo(self.link.bridge_host, self.link.bridge_port, socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise LinkLost(f"cannot resolve robot bridge host {self.link.bridge_host!r}: {exc}") from None
        self._bridge = info[0][4][:2]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.link.host, self.link.port))
        except OSError as exc:
            sock.close()
            raise LinkLost(f"cannot bind {self.link.host}:{self.link.port} for the robot link: {exc}") from None
        sock.setblocking(False)
        self._sock = sock

    def _close_socket(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    @property
    def address(self) -> tuple[str, int]:
        """Where this end listens (useful with ``port: 0``)."""
        if self._sock is None:
            raise RuntimeError("no socket before reset()")
        return self._sock.getsockname()[:2]

    def _bridge_name(self) -> str:
        host, port = self._bridge or (self.link.bridge_host, self.link.bridge_port)
        return f"{host}:{port}"

    def _next_seq(self) -> int:
        # v1 wraps at 2^32 (serial arithmetic); v2 counts per session from 1 and never wraps (64 bits)
        self._seq = (self._seq + 1) % (1 << 32) if self._psk is None else self._seq + 1
        return self._seq

    def _encode(self, seq: int, t_s: float, msg: p.Command | p.Stop) -> bytes:
        if self._psk is None:
            if isinstance(msg, p.Command):
                return p.encode_command(seq, t_s, msg.tau_v, msg.tau_r)
            return p.encode_stop(seq, t_s, msg.reason)
        return p.encode_v2(self._keys.session_id, seq, t_s, msg, self._keys.c2b)

    def _key_for(self, kind: p.MsgType, session_id: int, body: bytes) -> bytes | None:
        """v2: the key a frame from the bridge must verify under (see protocol.KeyLookup)."""
        if self._keys is not None and session_id == self._keys.session_id:
            return self._keys.b2c
        if kind is p.MsgType.CHALLENGE and self._keys is None and self._nonce_c is not None \
                and body[: auth.NONCE_SIZE] == self._nonce_c:
            keys = auth.derive_session(self._psk, self._nonce_c, body[auth.NONCE_SIZE :])
            if keys.session_id == session_id:
                self._challenge_keys = keys  # adopted only once the tag has verified under them
                return keys.b2c
        return None

    def _send(self, frame: bytes, track: int | None = None) -> None:
        """Send one frame; ``track`` = its seq when its echo should yield a round-trip time."""
        if track is not None:
            self._sent[track % (1 << 32)] = self._clock()  # STATE echoes the low 32 bits of a seq
            while len(self._sent) > _RTT_WINDOW:
                self._sent.popitem(last=False)
        try:
            self._sock.sendto(frame, self._bridge)
        except OSError as exc:  # e.g. no route: the watchdog will report the silence
            self._warn("send", f"sending to the robot bridge {self._bridge_name()} failed: {exc}")

    def _wait_readable(self, timeout_s: float) -> None:
        if timeout_s > 0:
            select.select([self._sock], [], [], timeout_s)

    def _drain(self, now: float, need_session: bool = True) -> None:
        """Read every pending datagram; keep the newest valid state frame, count the rest."""
        while True:
            try:
                data, addr = self._sock.recvfrom(p.MAX_FRAME + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ICMP errors surface here on some systems
                self._warn("recv", f"receiving from the robot bridge failed: {exc}")
                return
            self._accept(data, addr[:2], now, need_session)

    def _accept(self, data: bytes, addr: tuple[str, int], now: float, need_session: bool) -> None:
        st = self._stats
        if addr != self._bridge:
            st.rejected["source"] += 1
            self._warn("source", f"ignoring datagrams from {addr[0]}:{addr[1]} (the bridge is {self._bridge_name()})")
            return
        try:
            frame = p.decode(data) if self._psk is None else self._open_v2(data)
        except p.FrameError as exc:
            st.rejected[exc.reason] += 1
            self._warn(exc.reason, f"rejected a frame from the robot bridge: {exc}")
            return
        if frame is None:
            return
        if frame.type is not p.MsgType.STATE:
            st.rejected["type"] += 1
            self._warn("type", f"the robot bridge sent a {frame.type.name} frame; only STATE is expected")
            return
        state: p.State = frame.payload
        if need_session and not state.flags & p.FLAG_SESSION:
            st.rejected["no_session"] += 1
            self._warn("no_session", "the robot bridge reports no session (did it restart?)")
            return
        if self._last_seq is not None:
            newer = p.seq_newer(frame.seq, self._last_seq) if self._psk is None else frame.seq > self._last_seq
            if not newer:
                st.stale += 1
                return
            st.lost += p.seq_gap(frame.seq, self._last_seq) if self._psk is None else frame.seq - self._last_seq - 1
        self._last_seq = frame.seq
        self._newest = state
        self._last_valid = now
        st.received += 1
        if state.flags & p.FLAG_STOPPED and not self._stopped:
            st.bridge_stopped += 1
            self._bridge_halted = True  # the bridge ignores our commands now: _watchdog ends the run
        sent = self._sent.get(state.echo_seq)
        if sent is not None and state.echo_seq != self._echo_seen:
            self._echo_seen = state.echo_seq
            self._unacked_since = None  # the bridge accepted a frame of ours: commands get through
            st.rtt(now - sent, max(now - sent - state.echo_age_s, 0.0))

    def _open_v2(self, data: bytes) -> p.Frame | None:
        """Decode, authenticate and admit a v2 frame; a verified CHALLENGE for our HELLO opens the
        session (and returns None: it is not a state)."""
        self._challenge_keys = None
        frame = p.decode_v2(data, self._key_for)
        if self._challenge_keys is not None:
            self._keys, self._rx_window = self._challenge_keys, auth.ReplayWindow()
            self._challenge_keys = None
        p.admit(self._rx_window, frame)
        if frame.type is p.MsgType.CHALLENGE:
            return None  # the session's first frame, or a retransmission of it: nothing to observe
        return frame

    def _watchdog(self, now: float) -> None:
        if self._bridge_halted:
            # a STOP this run did not send (anyone's on v1, a late one of an earlier run, the bridge's
            # own): every command is ignored from now on, so going on would only record a robot that
            # no longer obeys
            self._lose(p.StopReason.SHUTDOWN,
                       f"the robot bridge at {self._bridge_name()} reports a latched STOP at t = {self._t_s:.2f} s "
                       f"that this run did not send, and ignores its commands;")
        silent = now - self._last_valid
        if silent * 1000.0 > self.link.link_timeout_ms:
            self._lose(p.StopReason.WATCHDOG,
                       f"no valid state frame from the robot bridge at {self._bridge_name()} for {silent * 1000:.0f} ms "
                       f"(backend.link_timeout_ms={self.link.link_timeout_ms:.0f}) at t = {self._t_s:.2f} s;")
        unacked = now - self._unacked_since if self._unacked_since is not None else 0.0
        if unacked * 1000.0 > self.link.link_timeout_ms:
            # state still arrives, but no state echoes a command: none reaches the bridge (a one-way
            # loss), which has zeroed the torque; going on would record a robot that gets no commands
            self._lose(p.StopReason.WATCHDOG,
                       f"no command acknowledged by the robot bridge at {self._bridge_name()} for {unacked * 1000:.0f} ms "
                       f"(backend.link_timeout_ms={self.link.link_timeout_ms:.0f}) at t = {self._t_s:.2f} s, though its "
                       f"state frames arrive: are frames to it blocked?")

    def _lose(self, reason: p.StopReason, why: str) -> None:
        """The link is lost: the STOP burst, the socket closed, and LinkLost saying why."""
        n = self._stop_burst(reason)
        self._close_socket()
        raise LinkLost(f"{why} sent {n} STOP frames")

    def _stop_burst(self, reason: p.StopReason) -> int:
        """STOP, repeated: UDP may lose any one datagram, and a lost STOP is the costly kind."""
        self._stopped = True
        if self._psk is not None and self._keys is None:
            return 0  # no session was opened, so the bridge drives nothing of ours
        interrupted: KeyboardInterrupt | None = None
        for i in range(self.link.stop_repeat):
            try:
                self._send(self._encode(self._next_seq(), self._clock(), p.Stop(reason)))
                self._stats.stops_sent += 1
                if i + 1 < self.link.stop_repeat:
                    time.sleep(self.link.stop_interval_ms / 1000.0)
            except KeyboardInterrupt as exc:  # a second Ctrl-C: finish the burst (90 ms), then stop
                interrupted = exc
        if interrupted is not None:
            raise interrupted
        return self.link.stop_repeat

    def _warn(self, key: str, message: str) -> None:
        # once per kind and session: the counters in stats() carry the totals
        if key not in self._warned:
            self._warned.add(key)
            log.warning("%s (further ones are only counted in /link/stats)", message)

    def _observe(self, s: p.State) -> Observation:
        q = np.array(s.q, dtype=float)
        qdot = np.array(s.qdot, dtype=float)
        return Observation(
            t_s=self._t_s,
            x=np.array(s.pose, dtype=float),
            q=q,
            qdot=qdot,
            u=np.array([self._R * qdot[0], q[2]]),
        )


def make_robot_backend(cfg: Mapping, R: float) -> RobotBackend:
    """The backend; reads the key file now, so a bad one fails validation (exit 2), not the run."""
    from sphere_track.backends.keyfile import load_key

    link = LinkConfig.from_config(cfg)
    psk = load_key(link.key_file) if link.key_file is not None else None
    if psk is None and link.insecure and not (is_loopback(link.host) and is_loopback(link.bridge_host)):
        log.warning("backend.insecure=true: the robot link is unauthenticated (protocol v1) off loopback")
    return RobotBackend(link, R, psk=psk)
