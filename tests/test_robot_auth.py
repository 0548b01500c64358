"""The authenticated robot link (protocol v2): tags, session keys, replay window, key files, and the
attacks of issue #17 played against the emulator and the backend over real UDP sockets on loopback.

A spoofer on the robot's LAN can give a datagram any source address. Loopback cannot forge source
addresses without raw sockets, so the tests send forged frames through the victim's peer's own
socket: such a datagram arrives with exactly the address the receiver expects, as a spoofed one
would. Frames from a socket on another address (127.0.0.2) test the address check on its own.
"""

from __future__ import annotations

import base64
import json
import os
import re
import socket
import stat
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from conftest import RecordingPlant, free_port, run_cli

from sphere_track.backends import auth
from sphere_track.backends import protocol as p
from sphere_track.backends.emulator import BridgeEmulator
from sphere_track.backends.keyfile import KeyFileError, load_key, write_key
from sphere_track.backends.robot import LinkConfig, RobotBackend
from sphere_track.interfaces import LinkLost
from sphere_track.log import read_run
from test_robot import (  # the emulator fixtures of the version-1 tests, reused
    CLI_LINK_TIMEOUT_MS,
    D_M_TOLERANCE,
    RUN_ARGS,
    _metrics,
    emulators,  # noqa: F401  (a fixture)
    sphere_track,
)

KEY = auth.PreSharedKey(bytes(range(1, 33)))
OTHER = auth.PreSharedKey(bytes(range(101, 133)))
GOOD_TAU = (5.0, 0.0)  # every genuine command; the plant must never see any other non-zero torque
ATTACK_TAU = 77.0
BAD_X = 999.0
STATE = p.State(7, p.FLAG_SESSION, 0.003, (1.0, 2.0, 0.5), (0.1, 0.2, 0.3, 0.4), (1.0, -1.0, 0.5, -0.5))


def _session(psk=KEY) -> auth.SessionKeys:
    return auth.derive_session(psk, b"\x01" * 16, b"\x02" * 16)


# --- primitives ----------------------------------------------------------------------------------------
def test_hkdf_is_rfc5869_test_case_1():
    prk = auth.hkdf_extract(bytes(range(13)), b"\x0b" * 22)
    assert prk.hex() == "077709362c2e32df0ddc3f0dc47bba6390b6c73bb50f9c3122ec844ad7c2b3e5"
    okm = auth.hkdf_expand(prk, bytes(range(0xF0, 0xFA)), 42)
    assert okm.hex() == ("3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c"
                         "5db02d56ecc4c5bf34007208d5b887185865")


def test_session_keys_depend_on_the_key_both_nonces_and_the_direction():
    a = _session()
    assert a == _session()  # both ends derive the same
    others = [auth.derive_session(KEY, b"\x03" * 16, b"\x02" * 16),
              auth.derive_session(KEY, b"\x01" * 16, b"\x03" * 16), _session(OTHER)]
    for o in others:
        assert o.session_id != a.session_id and o.c2b != a.c2b and o.b2c != a.b2c
    assert a.c2b != a.b2c and auth.hello_key(KEY) not in (a.c2b, a.b2c)
    assert KEY.secret().hex() not in repr(KEY) + str(KEY) + repr(a)
    with pytest.raises(TypeError):
        import pickle

        pickle.dumps(KEY)


def test_replay_window_accepts_new_and_reordered_and_rejects_replayed_and_stale():
    w = auth.ReplayWindow(size=8)
    for seq in (1, 2, 5, 3):  # 3 arrives late, inside the window
        assert w.verdict(seq) is None
        w.accept(seq)
    assert [w.verdict(s) for s in (1, 2, 3, 5)] == ["replay"] * 4
    assert w.verdict(4) is None and w.verdict(6) is None and w.verdict(0) == "stale"
    w.accept(100)  # a jump clears the window
    assert w.verdict(92) == "stale" and w.verdict(93) is None and w.verdict(100) == "replay"
    with pytest.raises(ValueError):
        w.accept(100)


# --- the version-2 wire format --------------------------------------------------------------------------
def _lookup(keys: auth.SessionKeys, direction: str = "c2b"):
    key = getattr(keys, direction)
    return lambda kind, sid, body: key if sid == keys.session_id else None


V2_MESSAGES = [STATE, p.Command(1.5, -2.5), p.Stop(p.StopReason.WATCHDOG), p.Start((1.0, 2.0, 3.0)),
               p.Challenge(b"a" * 16, b"b" * 16)]


@pytest.mark.parametrize("msg", V2_MESSAGES, ids=lambda m: type(m).__name__)
def test_every_v2_message_round_trips_and_nothing_else_verifies(msg):
    s = _session()
    frame = p.encode_v2(s.session_id, 42, 1.25, msg, s.c2b)
    f = p.decode_v2(frame, _lookup(s))
    assert (f.seq, f.t_s, f.payload, f.session_id) == (42, 1.25, msg, s.session_id)
    assert len(frame) == 32 + {p.State: 104, p.Command: 16, p.Stop: 1, p.Start: 24, p.Challenge: 32}[type(msg)] + 16
    with pytest.raises(p.BadTag):  # the other direction's key: no reflection
        p.decode_v2(frame, _lookup(s, "b2c"))
    with pytest.raises(p.BadTag):  # another PSK, same session id
        p.decode_v2(p.encode_v2(s.session_id, 42, 1.25, msg, _session(OTHER).c2b), _lookup(s))
    with pytest.raises(p.NoSession):
        p.decode_v2(p.encode_v2(s.session_id + 1, 42, 1.25, msg, s.c2b), _lookup(s))
    with pytest.raises(p.WrongVersion):  # versions do not mix, either way
        p.decode(frame)
    with pytest.raises(p.WrongVersion):
        p.decode_v2(p.encode_command(1, 0.0, 1.0, 1.0), _lookup(s))


def test_every_single_bit_flip_of_a_command_is_rejected():
    s = _session()
    frame = p.encode_v2(s.session_id, 9, 1.0, p.Command(3.0, -1.0), s.c2b)
    reasons: dict[str, int] = {}
    for bit in range(len(frame) * 8):
        damaged = bytearray(frame)
        damaged[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(p.FrameError) as info:
            p.decode_v2(bytes(damaged), _lookup(s))
        reasons[info.value.reason] = reasons.get(info.value.reason, 0) + 1
    # header fields that the layout checks see first fail there; every other bit fails the tag
    assert set(reasons) <= {"bad_magic", "wrong_version", "unknown_type", "bad_length", "no_session", "bad_tag"}
    assert reasons["bad_tag"] >= len(frame) * 8 - 8 * 16, reasons


def _decode_v2_or_reason(data: bytes, key_for):
    try:
        return p.decode_v2(data, key_for)
    except p.FrameError as exc:  # anything else escaping is a decoder bug
        assert exc.reason in p.REJECT_REASONS and str(exc)
        return exc


ANY_KEY = lambda kind, sid, body: b"k" * 32  # noqa: E731  (every session "exists": reach the tag check)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=700))
def test_fuzz_v2_arbitrary_bytes_never_crash_the_decoder(data):
    assert not isinstance(_decode_v2_or_reason(data, ANY_KEY), p.Frame)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(list(p.MsgType)), st.integers(0, 2**64 - 1), st.binary(min_size=0, max_size=200))
def test_fuzz_v2_well_formed_headers_with_random_tags_never_verify(kind, session_id, rest):
    size = p._PAYLOAD_V2[kind].size
    head = p._HEADER_V2.pack(p.MAGIC, p.PROTOCOL_V2, int(kind), size, session_id, 1, 0.0)
    body_and_tag = (rest * (1 + (size + p.TAG_SIZE) // max(len(rest), 1)))[: size + p.TAG_SIZE]
    out = _decode_v2_or_reason(head + body_and_tag.ljust(size + p.TAG_SIZE, b"\0"), ANY_KEY)
    assert isinstance(out, p.FrameError)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(V2_MESSAGES), st.data())
def test_fuzz_v2_any_change_to_a_frame_is_rejected(msg, data):
    s = _session()
    frame = p.encode_v2(s.session_id, 9, 1.0, msg, s.c2b)
    damaged = bytearray(frame)
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(frame) - 1))
        damaged[pos] ^= data.draw(st.integers(1, 255))
    cut = data.draw(st.sampled_from(["keep", "truncate", "extend"]))
    if cut == "truncate":
        damaged = damaged[: data.draw(st.integers(0, len(damaged) - 1))]
    elif cut == "extend":
        damaged += data.draw(st.binary(min_size=1, max_size=40))
    out = _decode_v2_or_reason(bytes(damaged), _lookup(s))
    if bytes(damaged) != frame:
        assert isinstance(out, p.FrameError), out


# --- key files ---------------------------------------------------------------------------------------------
def test_keygen_writes_an_owner_only_key_and_refuses_to_overwrite(cli, tmp_path):
    # in-process: the file, its mode and the refusal are the point, not the process
    path = tmp_path / "robot.key"
    old_umask = os.umask(0)  # even a permissive umask must not widen the file
    try:
        code, out, err = cli("robot-keygen", "--out", str(path))
    finally:
        os.umask(old_umask)
    assert code == 0, err
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    first = path.read_text()
    assert load_key(path).bits == 256 and first.strip() not in out + err
    code, _, err = cli("robot-keygen", "--out", str(path))
    assert code == 2 and "exists" in err and len(err.strip().splitlines()) == 1
    assert path.read_text() == first
    code, _, _ = cli("robot-keygen", "--out", str(path), "--force")
    assert code == 0 and path.read_text() != first
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and sorted(os.listdir(tmp_path)) == ["robot.key"]


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660])
def test_a_key_file_others_can_read_is_refused_without_showing_it(tmp_path, mode):
    path = write_key(tmp_path / "k")
    secret = path.read_text().strip()
    path.chmod(mode)
    with pytest.raises(KeyFileError, match=f"mode {mode:04o}") as info:
        load_key(path)
    assert secret not in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("content, match", [
    (b"not hex at all\n", "hexadecimal"),
    (b"00" * 8 + b"\n", "64-bit key"),
    (b"ab" * 65, "520-bit key"),
    (b"ab" * 3000, "larger than"),
])
def test_bad_key_file_content_is_one_line_without_the_content(tmp_path, content, match):
    path = tmp_path / "k"
    path.write_bytes(content)
    path.chmod(0o600)
    with pytest.raises(KeyFileError, match=match) as info:
        load_key(path)
    assert content.strip()[:16].decode() not in str(info.value)
    with pytest.raises(KeyFileError, match="does not exist"):
        load_key(tmp_path / "missing")
    key = "5e" * 32  # the key typed where its file's path goes: the error does not print it
    with pytest.raises(KeyFileError, match="not the key") as info:
        load_key(key)
    assert key[:16] not in str(info.value)
    with pytest.raises(KeyFileError, match="not a regular file"):
        (tmp_path / "d").mkdir(mode=0o700)
        load_key(tmp_path / "d")


def test_leaving_loopback_without_a_key_is_refused_unless_insecure(tmp_path):
    from conftest import plain_config, schema_error

    from sphere_track.backends.keyfile import write_key
    from sphere_track.schema import check

    def backend(**values):
        plain = plain_config("backend=robot")
        plain["backend"].update(values)
        return plain

    assert re.search(r"backend.bridge_host=192\.0\.2\.7 leaves loopback.*key_file",
                     schema_error(backend(bridge_host="192.0.2.7")))
    assert "backend.host=0.0.0.0 leaves loopback" in schema_error(backend(host="0.0.0.0"))
    assert "robot.local leaves loopback" in schema_error(backend(bridge_host="robot.local"))
    assert check(backend(bridge_host="192.0.2.7", insecure=True)).backend.insecure
    key = write_key(tmp_path / "k")
    assert check(backend(bridge_host="192.0.2.7", key_file=str(key))).backend.key_file == str(key)
    assert check(backend(bridge_host="localhost", host="127.0.0.2")).backend.key_file is None
    assert "backend.insecure: input should be a valid boolean" in schema_error(backend(insecure="yes"))
    assert "backend.key_file: key file" in schema_error(backend(key_file=str(tmp_path / "missing")))


def test_cli_refuses_bad_keys_and_unauthenticated_lan_with_exit_2(cli, tmp_path):
    # in-process (the console script's own exit codes: tests/test_cli.py)
    key = write_key(tmp_path / "k")
    key.chmod(0o644)
    secret = key.read_text().strip()
    cases = [
        ["run", "backend=robot", f"backend.key_file={key}"],
        ["run", "backend=robot", "backend.bridge_host=192.0.2.7"],
        ["robot-emulator", "--key-file", str(key), "--duration", "1"],
        ["robot-emulator", "--bridge-host", "0.0.0.0", "--duration", "1"],
    ]
    for args in cases:
        code, out, err = cli(*args)
        assert code == 2, (args, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err, err
        assert secret not in out + err


# --- attacks over real sockets, in-process ----------------------------------------------------------------------
class TappedBackend(RobotBackend):
    """The robot backend, keeping a copy of every frame it sends (what a sniffer would capture)."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.sent: list[bytes] = []

    def _send(self, frame: bytes, track=None) -> None:
        self.sent.append(frame)
        super()._send(frame, track)


class TappedEmulator(BridgeEmulator):
    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.sent: list[bytes] = []

    def _sendto(self, data: bytes, addr) -> None:
        self.sent.append(data)
        super()._sendto(data, addr)


@pytest.fixture
def keyed_bridge(sim_plant):
    """An emulator with KEY serving a recording plant on loopback, for a backend on ``port``."""
    port = free_port()
    plant = RecordingPlant(sim_plant())
    emu = TappedEmulator(plant, bind=("127.0.0.1", 0), peer=("127.0.0.1", port), hold_s=0.1, psk=KEY)
    server = threading.Thread(target=emu.serve, args=(30.0,), daemon=True)
    server.start()
    yield emu, plant, port
    emu.stop_serving()
    server.join(timeout=2.0)
    emu.close()


# The attack tests are not about the watchdog; on this shared 2-CPU machine we saw 108 ms gaps in a
# healthy in-process stream at a load of 7, so they give it room. The flood test sets its own.
QUIET_LINK_TIMEOUT_MS = 500.0
FLOOD_LINK_TIMEOUT_MS = 400.0


def _link(port: int, emu: BridgeEmulator, **kw) -> LinkConfig:
    kw.setdefault("link_timeout_ms", QUIET_LINK_TIMEOUT_MS)
    return LinkConfig(port=port, bridge_port=emu.address[1], **kw)


def _kind(frame: bytes) -> p.MsgType:
    return p.MsgType(frame[5])


def _drive(be: RobotBackend, ticks: int) -> list:
    return [be.apply(np.array(GOOD_TAU), 0.02) for _ in range(ticks)]


def _rejected(emu: BridgeEmulator, reason: str) -> int:
    return emu.counters.rejected.get(reason, 0)


def _drive_until(be: RobotBackend, done, max_ticks: int = 100) -> None:
    """Keep the run going (at least 5 ticks) until the emulator thread has caught up with what was
    injected, bounded: on a loaded machine it may lag the backend by more than a tick or two."""
    for k in range(max_ticks):
        be.apply(np.array(GOOD_TAU), 0.02)
        if k >= 4 and done():
            return


def _wait_for(done, timeout_s: float = 2.0) -> None:
    end = time.monotonic() + timeout_s
    while not done() and time.monotonic() < end:
        time.sleep(0.01)


def test_forged_flipped_replayed_spoofed_and_cross_run_commands_never_reach_the_plant(keyed_bridge):
    emu, plant, port = keyed_bridge
    be = TappedBackend(_link(port, emu), R=0.4, psk=KEY)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.2", 0))  # another host on the "LAN": right frames, wrong address
    try:
        be.reset(np.zeros(3))
        _drive(be, 100)  # well past the 64-frame window (70 left a margin of a frame or two), so the first commands are stale by now
        commands = [f for f in be.sent if _kind(f) is p.MsgType.COMMAND]
        sid, bridge = be._keys.session_id, emu.address
        spoof = be._sock  # arrives from the backend's own address, as a spoofed datagram would
        wrong_key = _session(OTHER).c2b
        forged = [p.encode_v2(sid, be._seq + 100 + i, 0.0, p.Command(ATTACK_TAU, ATTACK_TAU), wrong_key)
                  for i in range(5)]
        forged += [p.encode_v2(sid, be._seq + 200 + i, 0.0, p.Stop(p.StopReason.SHUTDOWN), wrong_key)
                   for i in range(3)]  # nobody else may stop the robot either
        flipped = []
        for i, pos in enumerate((33, 40, 47, 50, 63)):  # torque bytes and tag bytes of a fresh command
            f = bytearray(commands[-1 - i])
            f[pos] ^= 0x10
            flipped.append(bytes(f))
        for frame in forged + flipped + commands[-5:] + commands[:5]:
            spoof.sendto(frame, bridge)
        for frame in commands[-3:] + forged[:2]:  # 5 frames from the wrong address
            intruder.sendto(frame, bridge)
        _drive_until(be, lambda: _rejected(emu, "source") >= 5 and _rejected(emu, "stale") >= 5)
        assert not emu._stopped and emu.counters.stops == 0
        assert _rejected(emu, "bad_tag") == len(forged) + len(flipped)
        assert _rejected(emu, "replay") == 5 and _rejected(emu, "stale") == 5
        assert _rejected(emu, "source") == 5
        be.close()
        run1 = list(be.sent)

        # the next run (a new backend on the same port), with the whole first run replayed into it
        be2 = TappedBackend(_link(port, emu), R=0.4, psk=KEY)
        be2.reset(np.array([1.0, 0.0, 0.0]))
        for frame in run1:
            be2._sock.sendto(frame, bridge)
        n_hello = sum(_kind(f) is p.MsgType.HELLO for f in run1)
        _drive_until(be2, lambda: _rejected(emu, "no_session") >= len(run1) - n_hello)
        assert not emu._stopped, "a replayed STOP of the first run stopped the second"
        assert _rejected(emu, "no_session") == len(run1) - n_hello
        assert _rejected(emu, "replay") == 5 + n_hello  # the old HELLO's nonce is known: replay
        stats2 = be2.stats()
        be2.close()
        sent = be.stats()["commands_sent"] + stats2["commands_sent"]
    finally:
        intruder.close()
        be.close()
    _wait_for(lambda: emu.counters.stops >= 2 * LinkConfig().stop_repeat)
    assert emu.counters.commands == sent  # every genuine command, and nothing else
    assert emu.counters.stops == 2 * LinkConfig().stop_repeat  # only the two genuine bursts
    assert plant.torques_seen() <= {GOOD_TAU, (0.0, 0.0)}, plant.torques_seen()
    assert len(plant.resets) == 3  # the emulator's start, and one per run: no replay reset the pose


def test_forged_and_replayed_states_are_counted_and_never_observed(keyed_bridge):
    emu, plant, port = keyed_bridge
    be = RobotBackend(_link(port, emu), R=0.4, psk=KEY)
    try:
        be.reset(np.zeros(3))
        # the first five states must be older than the replay window (64) when they come back, by a
        # margin: after 70 ticks the newest accepted seq was ~70, and a bridge a tick or two behind
        # on a loaded machine left the fifth inside it (a replay, not stale: 6 and 4 where 5 and 5)
        _drive(be, 100)
        states = [f for f in emu.sent if _kind(f) is p.MsgType.STATE]
        sid, me = be._keys.session_id, be.address
        spoof = emu._sock  # from the bridge's own address
        bad = p.State(0, p.FLAG_SESSION, 0.0, (BAD_X, 0.0, 0.0), (0.0,) * 4, (BAD_X, 0.0, 0.0, 0.0))
        forged = [p.encode_v2(sid, 10**6 + i, 0.0, bad, _session(OTHER).b2c) for i in range(5)]
        flipped = [bytes(f[:40]) + bytes([f[40] ^ 0x01]) + bytes(f[41:]) for f in states[-5:]]
        for frame in forged + flipped + states[-5:] + states[:5]:
            spoof.sendto(frame, me)
        seen = _drive(be, 5)
        stats = be.stats()
        be.close()
        # the next run: the first run's state frames belong to a session it does not have
        be2 = RobotBackend(_link(port, emu), R=0.4, psk=KEY)
        be2.reset(np.zeros(3))
        for frame in states:
            emu._sock.sendto(frame, me)
        seen += _drive(be2, 5)
        stats2 = be2.stats()
        be2.close()
    finally:
        be.close()
    assert all(o.x[0] != BAD_X and o.qdot[0] != BAD_X for o in seen)
    assert stats["rejected_bad_tag"] == 10 and stats["rejected_replay"] == 5 and stats["rejected_stale"] == 5
    assert stats["frames_stale"] == 0  # none of them got as far as being compared with the newest
    assert stats2["rejected_no_session"] == len(states) and stats2["rejected_replay"] == 0


def test_wrong_key_gets_no_session_and_no_torque(keyed_bridge):
    emu, plant, port = keyed_bridge
    be = RobotBackend(_link(port, emu, connect_timeout_ms=300.0), R=0.4, psk=OTHER)
    t0 = time.monotonic()
    with pytest.raises(LinkLost, match="no answer from the robot bridge .* to HELLO within 300 ms .*same key"):
        be.reset(np.zeros(3))
    waited = time.monotonic() - t0
    be.close()
    print(f"wrong key: LinkLost after {waited * 1000:.0f} ms (connect_timeout_ms 300)")
    assert waited < 0.6
    assert _rejected(emu, "bad_tag") >= 5 and emu.counters.challenges == 0
    assert plant.taus == [] and len(plant.resets) == 1  # no session: the plant never even stepped


def test_the_handshake_and_a_run_survive_30_percent_loss(sim_plant):
    port = free_port()
    plant = RecordingPlant(sim_plant())
    from sphere_track.backends.emulator import Faults

    emu = BridgeEmulator(plant, bind=("127.0.0.1", 0), peer=("127.0.0.1", port), psk=KEY,
                         faults=Faults(loss=0.3), seed=3)
    server = threading.Thread(target=emu.serve, args=(20.0,), daemon=True)
    server.start()
    be = RobotBackend(_link(port, emu), R=0.4, psk=KEY)
    try:
        be.reset(np.zeros(3))
        _drive(be, 50)
        stats = be.stats()
    finally:
        be.close()
        emu.stop_serving()
        server.join(timeout=2.0)
        emu.close()
    assert emu.counters.datagrams_dropped_in > 0 and emu.counters.frames_dropped_out > 0
    assert len(plant.resets) == 2  # lost CHALLENGEs and STARTs retried, the pose reset once
    assert stats["frames_lost"] > 0 and stats["frames_rejected"] == 0  # loss is not an attack


def test_a_run_completes_under_a_flood_of_forgeries_and_the_watchdog_trips_once_valid_frames_stop(keyed_bridge):
    emu, plant, port = keyed_bridge
    # not the default 100 ms: three busy threads share the GIL here, on a small shared machine
    be = TappedBackend(_link(port, emu, link_timeout_ms=FLOOD_LINK_TIMEOUT_MS), R=0.4, psk=KEY)
    done = threading.Event()
    sent = {"bridge": 0, "backend": 0}

    def flood(sock, dest, frames, key) -> None:
        rng = np.random.default_rng(1)
        end = time.monotonic() + 15.0
        while not done.is_set() and time.monotonic() < end:
            sid = be._keys.session_id if be._keys else 0
            junk = p.encode_v2(sid, int(rng.integers(1, 2**40)), 0.0, frames(rng), key)
            try:
                sock.sendto(junk, dest)
                if frames is _forged_command and be.sent:  # and replays of what the backend sent
                    sock.sendto(be.sent[int(rng.integers(len(be.sent)))], dest)
            except OSError:
                return
            sent["bridge" if frames is _forged_command else "backend"] += 1
            time.sleep(0.001)

    try:
        be.reset(np.zeros(3))
        threads = [
            threading.Thread(target=flood, args=(be._sock, emu.address, _forged_command, _session(OTHER).c2b), daemon=True),
            threading.Thread(target=flood, args=(emu._sock, be.address, _forged_state, _session(OTHER).b2c), daemon=True),
        ]
        for t in threads:
            t.start()
        seen = _drive(be, 100)  # 2 s under the flood: must complete
        emu.stop_serving()  # the bridge goes quiet; only forgeries arrive now
        t_quiet = time.monotonic()
        with pytest.raises(LinkLost, match="no valid state frame"):
            _drive(be, 100)
        tripped_after = time.monotonic() - t_quiet
        stats = be.stats()
    finally:
        done.set()
        be.close()
    print(f"flood: {sent} forged frames; watchdog tripped {tripped_after * 1000:.0f} ms after the bridge went quiet")
    assert sent["bridge"] > 300 and sent["backend"] > 300
    assert stats["rejected_bad_tag"] > 300 and stats["frames_received"] >= 90
    assert _rejected(emu, "bad_tag") > 300 and _rejected(emu, "replay") + _rejected(emu, "stale") > 100
    # forgeries kept nothing alive: the timeout, the 90 ms STOP burst, and scheduling slack
    assert FLOOD_LINK_TIMEOUT_MS / 1000 <= tripped_after < FLOOD_LINK_TIMEOUT_MS / 1000 + 0.09 + 0.4, tripped_after
    assert all(o.x[0] != BAD_X for o in seen)
    assert plant.torques_seen() <= {GOOD_TAU, (0.0, 0.0)}, plant.torques_seen()


def _forged_command(rng) -> p.Command:
    return p.Command(ATTACK_TAU, float(rng.normal()))


def _forged_state(rng) -> p.State:
    return p.State(0, p.FLAG_SESSION, 0.0, (BAD_X, 0.0, 0.0), (0.0,) * 4, (0.0,) * 4)


# --- whole runs through the CLI ---------------------------------------------------------------------------------
def test_keyed_emulator_run_tracks_like_the_simulator_and_leaks_no_key(tmp_path, emulators):  # noqa: F811
    key = write_key(tmp_path / "robot.key")
    secret = bytes.fromhex(key.read_text())
    emu = emulators("--key-file", str(key))
    assert "protocol v2, authenticated" in emu.wait_for("bridge on")
    run_dir = tmp_path / "robot"
    robot = sphere_track("run", *RUN_ARGS, "trajectory.t_end=5", *emu.backend_args(),
                         f"backend.key_file={key}", f"hydra.run.dir={run_dir}")
    assert robot.returncode == 0, robot.stderr
    # the simulator's run in this process (conftest.run_cli): its process is not the point
    code, _, err = run_cli("run", *RUN_ARGS, "trajectory.t_end=5", f"hydra.run.dir={tmp_path / 'sim'}")
    assert code == 0, err
    m_robot, m_sim = _metrics(run_dir), _metrics(tmp_path / "sim")
    print(f"keyed run: d_m robot {m_robot['d_m']:.4f} m, sim {m_sim['d_m']:.4f} m")
    assert m_robot["complete"] is True and abs(m_robot["d_m"] - m_sim["d_m"]) <= D_M_TOLERANCE
    link = read_run(run_dir / "run.mcap").topics["/link/stats"].iloc[-1]
    assert link["protocol_version"] == 2 and link["frames_rejected"] == 0 and link["frames_received"] >= 240
    emu.stop()
    counters = json.loads(emu.wait_for("counters", timeout=5).split("counters ", 1)[1])
    assert counters["challenges"] >= 1 and counters["rejected"] == {}

    # key hygiene: the path may be recorded, the key in no form anywhere in the run dir or the output
    assert str(key) in (run_dir / ".hydra" / "config.yaml").read_text()
    forms = [secret, secret.hex().encode(), secret.hex().upper().encode(), base64.b64encode(secret),
             secret.hex()[:32].encode()]
    files = [f for f in run_dir.rglob("*") if f.is_file()]
    assert {"run.mcap", "metrics.json", "config.yaml"} <= {f.name for f in files}
    for f in files:
        data = f.read_bytes()
        assert not any(form in data for form in forms), f"key material in {f}"
    said = (robot.stdout + robot.stderr + "".join(emu.seen)).encode()
    assert not any(form in said for form in forms)


def test_wrong_key_run_exits_3_without_torque(tmp_path, emulators):  # noqa: F811
    key, other = write_key(tmp_path / "k1"), write_key(tmp_path / "k2")
    emu = emulators("--key-file", str(key))
    t0 = time.monotonic()
    res = sphere_track("run", *RUN_ARGS, "trajectory.t_end=5", *emu.backend_args(), f"backend.key_file={other}",
                       f"backend.connect_timeout_ms={CLI_LINK_TIMEOUT_MS}", f"hydra.run.dir={tmp_path / 'run'}")
    elapsed = time.monotonic() - t0
    assert res.returncode == 3, res.stderr
    assert "error: robot link lost: no answer from the robot bridge" in res.stderr and "HELLO" in res.stderr
    print(f"wrong key: exit 3 after {elapsed:.2f} s of process time (handshake budget {CLI_LINK_TIMEOUT_MS} ms)")
    emu.stop()
    counters = json.loads(emu.wait_for("counters", timeout=5).split("counters ", 1)[1])
    assert counters["rejected"].get("bad_tag", 0) >= 2
    assert counters["commands"] == 0 and counters["hellos"] == 0 and counters["challenges"] == 0
    assert "session:" not in "".join(emu.seen)
    assert Path(tmp_path / "run" / "metrics.json").exists() is False or _metrics(tmp_path / "run")["complete"] is False
