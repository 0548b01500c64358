"""A review of the robot link's safety: cases found by trying to make the robot move when it should
not, or keep moving when it should stop. Real UDP sockets on loopback, the emulator in a thread
(in-process: a subprocess is not the point), every wait bounded."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from conftest import RecordingPlant, free_port, serving

from sphere_track.backends import protocol as p
from sphere_track.backends.emulator import BridgeEmulator
from sphere_track.backends.robot import LinkConfig, RobotBackend
from sphere_track.interfaces import LinkLost

TAU = (5.0, 0.0)
# not about the watchdog: room for a loaded 2-CPU machine (see test_robot_auth.QUIET_LINK_TIMEOUT_MS)
LINK_TIMEOUT_MS = 500.0


@pytest.fixture
def v1_bridge(sim_plant):
    """An unauthenticated (v1) emulator serving a recording plant, for a backend on ``port``."""
    port = free_port()
    plant = RecordingPlant(sim_plant())
    said: list[str] = []
    emu = BridgeEmulator(plant, bind=("127.0.0.1", 0), peer=("127.0.0.1", port), hold_s=0.1, say=said.append)
    with serving(emu, 30.0):
        yield emu, plant, port, said


def _link(port: int, emu: BridgeEmulator, **kw) -> LinkConfig:
    kw.setdefault("link_timeout_ms", LINK_TIMEOUT_MS)
    return LinkConfig(port=port, bridge_port=emu.address[1], **kw)


def test_a_second_v1_run_on_the_same_bridge_opens_a_new_session_and_drives_the_robot(v1_bridge):
    """Each run is a new process whose first frame is its HELLO; the v1 bridge tells a new session
    from a retransmitted HELLO by the HELLO's seq. Two runs must not send the same one, or the
    second run's HELLO is taken for a repeat of the first's: the STOP that ended the first run stays
    latched, the pose is not re-zeroed, and the second run "completes" with the robot ignoring it."""
    emu, plant, port, said = v1_bridge
    first = RobotBackend(_link(port, emu), R=0.4)
    first.reset(np.zeros(3))
    for _ in range(5):
        first.apply(np.array(TAU), 0.02)
    first.close()  # end of run: STOP, latched on the bridge

    second = RobotBackend(_link(port, emu), R=0.4)  # the next run: a new process, a new backend
    try:
        second.reset(np.array([1.0, 2.0, 0.0]))
        states = [second.apply(np.array((-3.0, 0.0)), 0.02) for _ in range(10)]
    finally:
        second.close()
    assert (-3.0, 0.0) in plant.taus  # the second run's torque reached the plant
    assert len(plant.resets) == 3, plant.resets  # the emulator's own, then one per run
    assert plant.resets[-1] == (1.0, 2.0, 0.0)
    assert states[-1].x[:2] == pytest.approx((1.0, 2.0), abs=0.05)  # in the second run's frame
    assert sum("session:" in line for line in said) == 2, said


def _driving(port, emu) -> RobotBackend:
    """A backend of the bridge, reset and five commands into a run (the caller closes it)."""
    be = RobotBackend(_link(port, emu), R=0.4)
    try:
        be.reset(np.zeros(3))
        for _ in range(5):
            be.apply(np.array(TAU), 0.02)
    except BaseException:
        be.close()
        raise
    return be


def test_a_run_whose_bridge_latched_stop_fails_instead_of_finishing_blind(v1_bridge):
    """A STOP the run did not send (on v1 anyone on the link can send one; a delayed STOP of an
    earlier run; a bridge's own emergency stop) leaves the bridge ignoring every command while its
    state frames keep coming, flagged STOP latched. The run must not go on as if it were driving the
    robot: it stops with LinkLost (exit 3), not with a complete run of a robot that never obeyed."""
    emu, plant, port, said = v1_bridge
    be = _driving(port, emu)
    try:
        # through the backend's own socket: the address the bridge obeys, as a v1 spoofer's would be
        be._sock.sendto(p.encode_stop(be._seq + 1000, 0.0, p.StopReason.SHUTDOWN), emu.address)
        with pytest.raises(LinkLost, match="STOP"):
            for _ in range(25):  # 0.5 s: the bridge answers within a tick or two
                be.apply(np.array(TAU), 0.02)
        assert be.stats()["bridge_stopped"] >= 1
    finally:
        be.close()
    assert any("STOP received" in line for line in said)


def test_v1_counters_wrap_mid_run_without_dropping_commands_or_states(v1_bridge):
    """Both ends' uint32 seqs pass 2^32 during the run: commands after the wrap still reach the
    plant, and states after it are still fresh (serial arithmetic, not ``>``)."""
    emu, plant, port, said = v1_bridge
    be = RobotBackend(_link(port, emu), R=0.4)
    be._seq = (1 << 32) - 4  # the HELLO is the last seq before the wrap but three
    emu._seq = (1 << 32) - 3
    try:
        be.reset(np.zeros(3))
        for k in range(15):
            be.apply(np.array((1.0 + k, 0.0)), 0.02)
        stats = be.stats()
    finally:
        be.close()
    assert be._seq < 100  # both counters did wrap
    assert emu._seq < 100
    seen = {tau[0] for tau in plant.taus}
    assert {float(1 + k) for k in range(3, 12)} <= seen, sorted(seen)  # commands across the wrap obeyed
    assert stats["frames_stale"] == 0 and stats["frames_received"] >= 10, stats


def test_a_run_whose_commands_stop_reaching_the_bridge_fails_though_state_keeps_coming(v1_bridge):
    """One-way loss: from some moment no command reaches the bridge (a firewall rule, a broken
    route one way), while its state frames still arrive. The bridge zeroes the torque after its
    hold time and says so; the run must not go on to a 'complete' end with a robot that gets none
    of its commands: LinkLost within about link_timeout_ms of the first command that was never
    acknowledged (a state echoes the newest command the bridge accepted)."""
    emu, plant, port, said = v1_bridge
    be = _driving(port, emu)
    try:
        emu._in.push = lambda *args: None  # every datagram to the bridge is lost from now on
        with pytest.raises(LinkLost, match="acknowledged"):
            for _ in range(75):  # 1.5 s: three times the link timeout
                be.apply(np.array(TAU), 0.02)
        stats = be.stats()
    finally:
        be.close()
    assert stats["frames_received"] >= 20  # state kept coming all along: only the commands were lost
    assert emu.counters.hold_expired >= 1  # and the bridge zeroed the torque on its own


def test_the_bridge_zeroes_the_torque_within_its_hold_time_when_the_host_dies_without_stop(sim_plant):
    """The host killed (SIGKILL: no STOP, no close) on the authenticated link: the bridge applies the
    last torque for at most its hold time (100 ms: five 20 ms ticks, six when the last command lands
    just after a tick), then zero, and zero it stays."""
    from sphere_track.backends import auth

    psk = auth.PreSharedKey(bytes(range(1, 33)))
    port = free_port()
    plant = RecordingPlant(sim_plant())
    emu = BridgeEmulator(plant, bind=("127.0.0.1", 0), peer=("127.0.0.1", port), hold_s=0.1, psk=psk)
    with serving(emu, 30.0):
        be = RobotBackend(_link(port, emu), R=0.4, psk=psk)
        be.reset(np.zeros(3))
        for _ in range(10):
            be.apply(np.array(TAU), 0.02)
        be._sock.close()  # the process is gone: not one more frame, not even STOP
        be._sock = None
        seen_at_death = len(plant.taus)
        deadline = time.monotonic() + 2.0
        while len(plant.taus) < seen_at_death + 20 and time.monotonic() < deadline:
            time.sleep(0.02)
    after = plant.taus[seen_at_death:]
    assert len(after) >= 20, len(after)
    driven = [k for k, tau in enumerate(after) if tau != (0.0, 0.0)]
    assert driven == list(range(len(driven))) and len(driven) <= 6, after  # a prefix of at most 6 ticks
    # at least the expiry after the death; under load (4 workers on 2 cores) a 100 ms gap between
    # two of the ten commands before it may expire the hold once more, as it should (seen once)
    assert emu.counters.hold_expired >= 1 and emu.counters.stops == 0


def test_torques_beyond_the_robots_limits_are_clamped_on_the_bridge(sim_plant):
    """The bridge, not the sender, has the last word on torque: a command past the limits (a
    backend's bug, or any v1 sender) reaches the motors clamped to them, sign kept."""
    plant = RecordingPlant(sim_plant())
    emu = BridgeEmulator(plant, bind=("127.0.0.1", 0), peer=("127.0.0.1", free_port()), tau_max=(26.0, 13.5))
    with serving(emu, 10.0):
        be = RobotBackend(_link(emu.peer[1], emu), R=0.4)
        try:
            be.reset(np.zeros(3))
            for _ in range(5):
                be.apply(np.array((1e6, -1e9)), 0.02)
        finally:
            be.close()
    driven = {tau for tau in plant.taus if tau != (0.0, 0.0)}
    assert driven == {(26.0, -13.5)}, driven


def test_a_second_ctrl_c_during_the_stop_burst_does_not_cut_it_short(v1_bridge):
    """The first Ctrl-C ends the run at the next planner step and close() sends its STOP burst (ten
    frames, 90 ms); an impatient second Ctrl-C lands in it. Every STOP must still go out (UDP may lose
    any one, and a lost STOP is the costly kind), and the interrupt then goes on its way."""
    emu, plant, port, said = v1_bridge
    be = RobotBackend(_link(port, emu), R=0.4)
    be.reset(np.zeros(3))
    for _ in range(5):
        be.apply(np.array(TAU), 0.02)

    def second_ctrl_c(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, second_ctrl_c)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.025)  # inside the burst's third pause
        with pytest.raises(KeyboardInterrupt):
            be.close()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert be.stats()["stops_sent"] == 10
    deadline = time.monotonic() + 2.0
    while emu.counters.stops < 10 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emu.counters.stops == 10
    assert be._sock is None  # and the socket is closed


def test_a_key_file_that_is_a_fifo_is_refused_at_once_rather_than_hanging_the_run(tmp_path):
    """Opening a FIFO for reading waits for a writer: a key_file pointing at one (a mistyped path,
    a process substitution) must give the one-line refusal, not a run stuck before it starts."""
    import os

    from sphere_track.backends.keyfile import KeyFileError, load_key

    fifo = tmp_path / "robot.key"
    os.mkfifo(fifo, 0o600)
    outcome: list[BaseException] = []
    reader = threading.Thread(target=lambda: outcome.append(pytest.raises(KeyFileError, load_key, fifo).value),
                              daemon=True)
    reader.start()
    reader.join(timeout=2.0)
    hung = reader.is_alive()
    if hung:  # let the blocked open() return, so the thread ends
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        reader.join(timeout=2.0)
    assert not hung, "load_key blocked on a FIFO"
    assert "not a regular file" in str(outcome[0])
