"""The robot link: wire format, the robot backend against a scripted bridge, and whole runs against
the emulator through the CLI. Real UDP sockets on 127.0.0.1 only; every wait is bounded."""

from __future__ import annotations

import json
import math
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from conftest import free_port, run_cli

from sphere_track.backends import protocol as p
from sphere_track.backends.robot import LinkConfig, RobotBackend
from sphere_track.interfaces import LinkLost
from sphere_track.log import read_run

EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}
RUN_ARGS = ("planner=mpc", "terrain=flat", "uncertainty=none", "progress=false")
# m. On an idle machine the two runs differ by < 1 mm (0.6549 m both, three runs on 2026-12-14);
# what separates them is real time: up to one 20 ms tick of latency, and on a busy machine late
# ticks and held torques expiring (we saw 0.06 m at a load of 5 on 2 CPUs, and 0.113 m in a CI
# rehearsal on an empty cache, while gcc built the planners' solvers). A broken link (a command
# applied to the wrong tick, a lost stream) is off by metres or fails the run.
D_M_TOLERANCE = 0.20
# The CLI runs share a small, busy machine with the rest of the suite, where we measured 100 ms gaps
# in a healthy 50 Hz stream; 200 ms keeps false alarms out and, with the 90 ms STOP burst, still
# aborts within 0.5 s of the last frame. The default 100 ms is tested in-process below.
CLI_LINK_TIMEOUT_MS = 200

STATE = p.State(7, p.FLAG_SESSION, 0.003, (1.0, 2.0, 0.5), (0.1, 0.2, 0.3, 0.4), (1.0, -1.0, 0.5, -0.5))


# --- wire format ------------------------------------------------------------------------------------
def test_every_message_round_trips():
    f = p.decode(p.encode_state(42, 1.25, STATE))
    assert (f.type, f.seq, f.t_s, f.payload) == (p.MsgType.STATE, 42, 1.25, STATE)
    assert p.decode(p.encode_command(3, 0.5, 1.5, -2.5)).payload == p.Command(1.5, -2.5)
    assert p.decode(p.encode_stop(4, 0.5, p.StopReason.WATCHDOG)).payload == p.Stop(p.StopReason.WATCHDOG)
    assert p.decode(p.encode_hello(5, 0.0, [1.0, 2.0, 3.0])).payload == p.Hello((1.0, 2.0, 3.0))
    assert len(p.encode_state(1, 0.0, STATE)) == p.HEADER_SIZE + 104 + p.CRC_SIZE
    assert p.decode(p.encode_command(2**32 + 5, 0.0, 0, 0)).seq == 5  # the counter wraps


def _recrc(frame: bytes) -> bytes:
    body = frame[: -p.CRC_SIZE]
    return body + zlib.crc32(body).to_bytes(4, "little")


@pytest.mark.parametrize(
    "make, error",
    [
        (lambda f: f[:10], p.FrameTooShort),
        (lambda f: f + bytes(600), p.FrameTooLong),
        (lambda f: b"XXXX" + f[4:], p.BadMagic),
        (lambda f: p.encode_state(1, 0.0, STATE, version=2), p.WrongVersion),
        (lambda f: f[:30] + bytes([f[30] ^ 0x01]) + f[31:], p.BadChecksum),
        (lambda f: _recrc(f[:5] + bytes([9]) + f[6:]), p.UnknownType),
        (lambda f: _recrc(f[:-8] + f[-4:]), p.BadLength),
        (lambda f: p.encode_state(1, math.nan, STATE), p.NonFiniteField),
        (lambda f: p.encode_state(1, 0.0, p.State(1, 1, 0.0, (math.inf, 0, 0), (0,) * 4, (0,) * 4)),
         p.NonFiniteField),
    ],
)
def test_each_defect_has_its_own_error(make, error):
    with pytest.raises(error) as info:
        p.decode(make(p.encode_state(1, 0.0, STATE)))
    assert isinstance(info.value, p.FrameError) and info.value.reason in p.REJECT_REASONS and str(info.value)


def _decode_or_reason(data: bytes):
    try:
        return p.decode(data)
    except p.FrameError as exc:  # anything else escaping is a decoder bug
        assert exc.reason in p.REJECT_REASONS and str(exc)
        return exc


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=700))
def test_fuzz_arbitrary_bytes_never_crash_the_decoder(data):
    _decode_or_reason(data)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from([p.MsgType.STATE, p.MsgType.COMMAND, p.MsgType.STOP, p.MsgType.HELLO]),
       st.data())
def test_fuzz_damaged_frames_are_rejected_or_exact(kind, data):
    frame = {
        p.MsgType.STATE: p.encode_state(9, 1.0, STATE),
        p.MsgType.COMMAND: p.encode_command(9, 1.0, 3.0, -1.0),
        p.MsgType.STOP: p.encode_stop(9, 1.0, p.StopReason.SHUTDOWN),
        p.MsgType.HELLO: p.encode_hello(9, 1.0, (0.0, 1.0, 2.0)),
    }[kind]
    pos = data.draw(st.integers(0, len(frame) - 1))
    flip = data.draw(st.integers(1, 255))
    damaged = bytearray(frame)
    damaged[pos] ^= flip
    if data.draw(st.booleans()):  # a corruption that also "fixes" the CRC reaches the field checks
        damaged = bytearray(_recrc(bytes(damaged)))
    out = _decode_or_reason(bytes(damaged))
    if isinstance(out, p.Frame):  # only a CRC-consistent change of a value field may pass
        assert out.type is kind


# --- the backend against a scripted bridge ---------------------------------------------------------
class ScriptedBridge(threading.Thread):
    """Answers HELLO with a state frame; after each COMMAND sends ``bad_frames(k)`` (from its own and an
    intruder's socket) and then one good frame with X = k. Stops answering after ``mute_after``."""

    BAD_X = 999.0

    def __init__(self, mute_after: int | None = None):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.intruder.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mute_after = mute_after
        self.seq = 100
        self.received: list[p.Frame] = []
        self.done = threading.Event()

    def state(self, x: float, echo: int, *, flags: int = p.FLAG_SESSION, qdot0: float = 0.0) -> p.State:
        return p.State(echo, flags, 0.001, (x, 0.0, 0.0), (0.0,) * 4, (qdot0, 0.0, 0.0, 0.0))

    def send(self, addr, frame: bytes, via=None) -> None:
        (via or self.sock).sendto(frame, addr)

    def run(self) -> None:
        commands = 0
        deadline = time.monotonic() + 10.0
        while not self.done.is_set() and time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(1024)
            except socket.timeout:
                continue
            frame = p.decode(data)
            self.received.append(frame)
            if frame.type is p.MsgType.HELLO:
                self.seq += 1
                self.send(addr, p.encode_state(self.seq, 0.0, self.state(0.0, frame.seq)))
            elif frame.type is p.MsgType.COMMAND:
                commands += 1
                if self.mute_after is not None and commands > self.mute_after:
                    continue
                bad = self.state(self.BAD_X, frame.seq, qdot0=self.BAD_X)
                good = p.encode_state(self.seq + 1, 0.0, bad)
                self.send(addr, good[:-1] + bytes([good[-1] ^ 0xFF]))                  # bad CRC
                self.send(addr, p.encode_state(self.seq + 1, 0.0, bad, version=7))     # wrong version
                nan = p.State(frame.seq, p.FLAG_SESSION, 0.0, (math.nan, 0, 0), (0,) * 4, (0,) * 4)
                self.send(addr, p.encode_state(self.seq + 1, 0.0, nan))                # NaN field
                self.send(addr, p.encode_state(self.seq + 1, 0.0, bad), via=self.intruder)  # wrong source
                self.send(addr, p.encode_state(self.seq, 0.0, bad))                    # duplicate seq
                self.send(addr, p.encode_state(self.seq - 1, 0.0, bad))                # out of order
                self.seq += 1
                self.send(addr, p.encode_state(self.seq, 0.0, self.state(float(commands), frame.seq)))

    def close(self) -> None:
        self.done.set()
        self.join(timeout=2.0)
        self.sock.close()
        self.intruder.close()


@pytest.fixture
def bridge():
    b = ScriptedBridge()
    b.start()
    yield b
    b.close()


# The in-process tests but the watchdog's own are not about the watchdog: on the shared 2-CPU
# machine, with the suite on 4 workers at a load of 5, a healthy in-process stream showed a 107 ms
# gap (test_apply_is_paced_by_the_wall_clock tripped the default 100 ms). They give it room, as
# test_robot_auth does; the watchdog test sets the default 100 ms itself.
QUIET_LINK_TIMEOUT_MS = 500.0


def _backend(bridge_port: int, **kw) -> RobotBackend:
    kw.setdefault("link_timeout_ms", QUIET_LINK_TIMEOUT_MS)
    return RobotBackend(LinkConfig(port=0, bridge_port=bridge_port, **kw), R=0.4)


def test_bad_frames_are_rejected_counted_and_never_observed(bridge):
    be = _backend(bridge.port)
    try:
        obs = be.reset(np.array([0.0, 0.0, 0.0]))
        seen = [obs]
        for _ in range(10):
            seen.append(be.apply(np.array([1.0, 0.5]), 0.02))
        stats = be.stats()
    finally:
        be.close()
    xs = [o.x[0] for o in seen]
    # Only good frames, in order. On a loaded machine the bridge's answer to a command can miss
    # the 20 ms tick, so a good frame may be observed twice and the last burst may still be unread.
    assert all(x == float(int(x)) and 0 <= x <= 10 for x in xs), xs
    assert xs == sorted(xs) and xs[-1] >= 9, xs
    assert all(o.u[0] == 0.0 and np.all(np.isfinite(o.q)) for o in seen)  # nothing of a bad frame
    assert seen[-1].t_s == pytest.approx(0.2)
    for reason in ("bad_crc", "wrong_version", "non_finite", "source"):
        assert 9 <= stats[f"rejected_{reason}"] <= 10, (reason, stats[f"rejected_{reason}"])
    assert 18 <= stats["frames_stale"] <= 20 and 10 <= stats["frames_received"] <= 11
    assert stats["frames_lost"] == 0
    assert stats["commands_sent"] == 10 and stats["rtt_ms_mean"] > 0
    stops = [f for f in bridge.received if f.type is p.MsgType.STOP]
    assert stops and all(f.payload.reason is p.StopReason.SHUTDOWN for f in stops)  # close() stops


def test_apply_is_paced_by_the_wall_clock(bridge):
    be = _backend(bridge.port)
    try:
        be.reset(np.zeros(3))
        t0 = time.monotonic()
        for _ in range(25):
            be.apply(np.zeros(2), 0.02)
        elapsed = time.monotonic() - t0
    finally:
        be.close()
    # 25 ticks of 20 ms: never faster than the wall clock (the point), and not held up by more
    # than a busy machine's scheduling delays (0.8 s unloaded; 1.5 s with the suite's workers)
    assert 0.48 <= elapsed <= 1.5


def test_watchdog_stops_the_bridge_and_raises_link_lost():
    b = ScriptedBridge(mute_after=3)
    b.start()
    be = _backend(b.port, link_timeout_ms=100.0)
    try:
        be.reset(np.zeros(3))
        t_last = None
        with pytest.raises(LinkLost, match=r"robot bridge at 127\.0\.0\.1:\d+ for \d+ ms") as info:
            for _ in range(50):
                be.apply(np.zeros(2), 0.02)
                t_last = time.monotonic()
        lost_after = time.monotonic() - t_last
    finally:
        be.close()
        time.sleep(0.05)
        b.close()
    assert lost_after < 0.5, info.value
    stops = [f for f in b.received if f.type is p.MsgType.STOP]
    assert len(stops) == LinkConfig().stop_repeat
    assert all(f.payload.reason is p.StopReason.WATCHDOG for f in stops)


def test_reset_gives_up_when_no_bridge_answers():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        be = _backend(silent.getsockname()[1], connect_timeout_ms=200.0)
        t0 = time.monotonic()
        with pytest.raises(LinkLost, match="no answer from the robot bridge"):
            be.reset(np.zeros(3))
        assert time.monotonic() - t0 < 1.0
        be.close()


def test_bad_backend_config_is_one_line():
    from conftest import plain_config, schema_error

    plain = plain_config("backend=robot")
    plain["backend"]["link_timeout_ms"] = -1
    assert "backend.link_timeout_ms" in schema_error(plain)
    plain = plain_config("backend=robot")
    plain["backend"]["prot"] = 1
    assert "unknown key 'backend.prot'" in schema_error(plain)


# --- whole runs against the emulator (CLI) ------------------------------------------------------------
class Emulator:
    """`sphere-track robot-emulator` as a subprocess; its stdout lines arrive on a queue."""

    def __init__(self, *args: str, duration: float = 40.0):
        self.port = free_port()  # the backend's port, where the emulator streams to (conftest: no other test gets it)
        self.proc = subprocess.Popen(
            [EXE, "robot-emulator", "--port", str(self.port), "--bridge-port", "0",
             "--duration", str(duration), *args, "terrain=flat"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        self.bridge_port = int(re.search(r"bridge on 127\.0\.0\.1:(\d+)", self.wait_for("bridge on")).group(1))

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_for(self, text: str, timeout: float = 30.0) -> str:
        end = time.monotonic() + timeout
        for line in self.seen:
            if text in line:
                return line
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=max(end - time.monotonic(), 0.01))
            except queue.Empty:
                break
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"emulator never said {text!r}; said: {''.join(self.seen)}")

    def backend_args(self) -> list[str]:
        return ["backend=robot", f"backend.port={self.port}", f"backend.bridge_port={self.bridge_port}",
                f"backend.link_timeout_ms={CLI_LINK_TIMEOUT_MS}"]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


@pytest.fixture
def emulators():
    started: list[Emulator] = []

    def start(*args: str) -> Emulator:
        e = Emulator(*args)
        started.append(e)
        return e

    yield start
    for e in started:
        e.stop()


def sphere_track(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


def _metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


def test_sine_run_on_the_emulator_tracks_like_the_simulator(tmp_path, emulators):
    emu = emulators()
    robot = sphere_track("run", *RUN_ARGS, "trajectory.t_end=5", *emu.backend_args(),
                         f"hydra.run.dir={tmp_path / 'robot'}")
    assert robot.returncode == 0, robot.stderr
    # after, not alongside: on a small machine a concurrent run steals the robot run's ticks
    # the simulator's run in this process (conftest.run_cli): its process is not the point
    code, _, err = run_cli("run", *RUN_ARGS, "trajectory.t_end=5", f"hydra.run.dir={tmp_path / 'sim'}")
    assert code == 0, err
    m_robot, m_sim = _metrics(tmp_path / "robot"), _metrics(tmp_path / "sim")
    assert m_robot["complete"] is True and m_robot["sim_time_s"] == pytest.approx(5.0, abs=0.05)
    assert m_robot["wall_time_s"] >= 4.9  # paced by the wall clock
    print(f"d_m robot {m_robot['d_m']:.4f} m, sim {m_sim['d_m']:.4f} m")
    log = read_run(tmp_path / "robot" / "run.mcap")
    link = log.topics["/link/stats"].iloc[-1]
    assert abs(m_robot["d_m"] - m_sim["d_m"]) <= D_M_TOLERANCE, (m_robot["d_m"], m_sim["d_m"], link.to_dict())
    assert set(read_run(tmp_path / "sim" / "run.mcap").topics) | {"/link/stats"} == set(log.topics)
    assert link["frames_received"] >= 240 and link["frames_rejected"] == 0
    print(f"rtt {link['rtt_ms_mean']:.2f} ms mean, {link['rtt_ms_max']:.2f} max; "
          f"net {link['net_rtt_ms_mean']:.2f} ms; overruns {link['tick_overruns']:.0f}")
    assert 0 < link["rtt_ms_mean"] < 40.0
    emu.stop()
    assert "STOP received (SHUTDOWN)" in emu.wait_for("STOP received", timeout=5)


def test_ten_percent_loss_completes_and_is_counted(tmp_path, emulators):
    emu = emulators("--loss", "0.1", "seed=1")
    run = sphere_track("run", *RUN_ARGS, "trajectory.t_end=4", *emu.backend_args(),
                       f"hydra.run.dir={tmp_path}")
    assert run.returncode == 0, run.stderr
    assert _metrics(tmp_path)["complete"] is True
    link = read_run(tmp_path / "run.mcap").topics["/link/stats"].iloc[-1]
    share = link["frames_lost"] / (link["frames_lost"] + link["frames_received"])
    assert 0.03 <= share <= 0.2, link.to_dict()
    emu.stop()
    counters = json.loads(emu.wait_for("counters", timeout=5).split("counters ", 1)[1])
    assert counters["frames_dropped_out"] > 0 and counters["datagrams_dropped_in"] > 0


def _lost_run(tmp_path: Path, emu: Emulator, kill_at_s: float | None) -> tuple[subprocess.CompletedProcess, float]:
    run = subprocess.Popen([EXE, "run", *RUN_ARGS, "trajectory.t_end=10", *emu.backend_args(),
                            f"hydra.run.dir={tmp_path}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env=ENV)
    try:
        if kill_at_s is not None:
            emu.wait_for("session:")
            time.sleep(kill_at_s)
            emu.proc.kill()
        out, err = run.communicate(timeout=40)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait(timeout=5)
    res = subprocess.CompletedProcess(run.args, run.returncode, out, err)
    silent = re.search(r"for (\d+) ms", err)
    assert silent, err
    return res, float(silent.group(1)) / 1000.0


def test_killed_emulator_aborts_the_run_with_exit_3_and_a_readable_log(tmp_path, emulators):
    emu = emulators()
    res, silent_s = _lost_run(tmp_path, emu, kill_at_s=2.0)
    assert res.returncode == 3, res.stderr
    assert "error: robot link lost: no valid state frame from the robot bridge" in res.stderr
    # the watchdog fired after its timeout, and with the STOP burst (10 x 10 ms) inside 0.5 s
    assert CLI_LINK_TIMEOUT_MS / 1000 <= silent_s <= 0.5 - 0.09, res.stderr
    m = _metrics(tmp_path)
    assert m["complete"] is False
    log = read_run(tmp_path / "run.mcap")
    assert log.complete_file  # closed properly, not merely recovered
    t_last = log.topics["/plant/state"]["t_s"].iloc[-1]
    assert 1.6 <= t_last <= 2.6, res.stderr
    assert m["sim_time_s"] == pytest.approx(t_last + 0.02, abs=0.03)
    assert log.topics["/link/stats"]["stops_sent"].iloc[-1] == 10  # the burst, logged after the close


def test_frozen_stream_trips_the_watchdog_and_the_emulator_gets_stop(tmp_path, emulators):
    emu = emulators("--freeze-after", "1.5")
    res, silent_s = _lost_run(tmp_path, emu, kill_at_s=None)
    assert res.returncode == 3, res.stderr
    assert CLI_LINK_TIMEOUT_MS / 1000 <= silent_s <= 0.5 - 0.09, res.stderr
    assert "STOP received (WATCHDOG)" in emu.wait_for("STOP received", timeout=5)
    log = read_run(tmp_path / "run.mcap")
    assert 1.4 <= log.topics["/plant/state"]["t_s"].iloc[-1] <= 2.2, res.stderr
    assert log.topics["/link/stats"]["frames_stale"].iloc[-1] > 0  # the repeated frame, dropped


# --- the emulator in-process: HELLO, hold time, STOP latch -------------------------------------------
def test_emulator_holds_then_zeroes_the_torque_and_latches_stop():
    from sphere_track.compose import compose, to_plain
    from sphere_track.backends.emulator import BridgeEmulator
    from sphere_track.backends.sim import make_sim_backend
    from sphere_track.model.params import RobotParams

    cfg = to_plain(compose(["terrain=flat"]))
    plant = make_sim_backend(cfg["backend"], RobotParams.from_config(cfg["robot"]), cfg["terrain"], 0)
    me = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    me.bind(("127.0.0.1", 0))
    me.settimeout(0.5)
    said: list[str] = []
    emu = BridgeEmulator(plant, bind=("127.0.0.1", 0), peer=me.getsockname(), hold_s=0.1, seed=0, say=said.append)
    server = threading.Thread(target=emu.serve, args=(5.0,), daemon=True)
    server.start()

    def newest_state(wait_s: float) -> p.State:
        end, last = time.monotonic() + wait_s, None
        while time.monotonic() < end or last is None:
            frame = p.decode(me.recvfrom(1024)[0])
            last = frame.payload
        return last

    try:
        hello = p.encode_hello(1, 0.0, (1.0, 2.0, 0.0))
        me.sendto(hello, emu.address)
        me.sendto(hello, emu.address)  # a retransmission: acknowledged, not a second reset
        s = newest_state(0.1)
        assert s.flags & p.FLAG_SESSION and s.echo_seq == 1 and s.pose[:2] == pytest.approx((1.0, 2.0), abs=0.01)
        me.sendto(p.encode_command(2, 0.0, 20.0, 0.0), emu.address)
        s = newest_state(0.06)
        assert s.echo_seq == 2 and not s.flags & p.FLAG_HOLD_EXPIRED and s.qdot[0] != 0.0
        s = newest_state(0.2)  # no command for longer than the hold time
        assert s.flags & p.FLAG_HOLD_EXPIRED and emu.counters.hold_expired == 1
        me.sendto(p.encode_stop(3, 0.0, p.StopReason.WATCHDOG), emu.address)
        me.sendto(p.encode_command(4, 0.0, 20.0, 0.0), emu.address)  # ignored: STOP is latched
        s = newest_state(0.1)
        assert s.flags & p.FLAG_STOPPED and s.echo_seq == 3
    finally:
        emu.stop_serving()
        server.join(timeout=2.0)
        emu.close()
        me.close()
    assert emu.counters.hellos == 2 and sum("session:" in line for line in said) == 1
    assert emu.counters.commands == 1 and emu.counters.commands_ignored == 1 and emu.counters.stops == 1
    assert any("STOP received (WATCHDOG)" in line for line in said)
