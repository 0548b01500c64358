"""The live view: Foxglove's WebSocket protocol on loopback, fed by the same writer as run.mcap.

A real WebSocket client (the ``websockets`` package, subprotocol ``foxglove.sdk.v1`` that the
official foxglove-sdk server speaks) connects, reads the advertised channels, subscribes and
receives the messages; the MCAP file is read back by the ``mcap`` package's own reader.  Only
127.0.0.1; every wait is bounded."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_port
from test_robot import Emulator
import websockets
from mcap.reader import make_reader

from sphere_track.log import RunLogWriter
from sphere_track.log.live import LiveError, LiveSink

SUBPROTOCOL = "foxglove.sdk.v1"
EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}


class Client:
    """A Foxglove WebSocket client: collects serverInfo, advertised channels, and the messages of
    every channel it subscribed to, decoded from the binary MessageData frames (opcode 1,
    subscription id u32, log time u64, payload)."""

    def __init__(self, port: int, want: set[str]) -> None:
        self.port, self.want = port, want
        self.server_info: dict = {}
        self.channels: dict[int, dict] = {}   # channel id -> advertised channel
        self.subs: dict[int, int] = {}        # subscription id -> channel id
        self.messages: list[tuple[str, int, dict]] = []  # (topic, log time ns, message)

    async def run(self, until: float, connect_by: float) -> None:
        while True:  # the run's server comes up a moment after the process starts
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL],
                                              open_timeout=2)
                break
            except (OSError, websockets.exceptions.InvalidHandshake, asyncio.TimeoutError):
                if time.monotonic() > connect_by:
                    raise AssertionError(f"no live server on 127.0.0.1:{self.port}") from None
                await asyncio.sleep(0.1)
        async with ws:
            assert ws.subprotocol == SUBPROTOCOL
            while time.monotonic() < until:
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=max(until - time.monotonic(), 0.01))
                except (asyncio.TimeoutError, websockets.exceptions.ConnectionClosed):
                    break
                if isinstance(frame, str):
                    await self._control(ws, json.loads(frame))
                elif frame[0] == 1:
                    sub, t_ns = struct.unpack_from("<IQ", frame, 1)
                    topic = self.channels[self.subs[sub]]["topic"]
                    self.messages.append((topic, t_ns, json.loads(frame[13:])))

    async def _control(self, ws, msg: dict) -> None:
        if msg.get("op") == "serverInfo":
            self.server_info = msg
        elif msg.get("op") == "advertise":
            new = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                if ch["topic"] in self.want:
                    sid = len(self.subs) + 1
                    self.subs[sid] = ch["id"]
                    new.append({"id": sid, "channelId": ch["id"]})
            if new:
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))

    def of(self, topic: str) -> list[tuple[int, dict]]:
        return [(t, m) for tp, t, m in self.messages if tp == topic]

    @property
    def advertised(self) -> set[str]:
        return {c["topic"] for c in self.channels.values()}


def test_writer_feeds_file_and_live_sink_the_same_bytes(tmp_path):
    sink = LiveSink(port=0)
    assert sink.url.startswith("ws://127.0.0.1:")
    client = Client(sink.port, {"/robot/pose", "/tracking/distance"})
    epoch = time.time_ns()
    path = tmp_path / "run.mcap"

    def write() -> None:
        with RunLogWriter(path, epoch_ns=epoch, sinks=[sink]) as w:
            w.robot_pose(0.0, 0.0, 0.0, 0.0)  # advertises the channel before the client subscribes
            w.scalars("/tracking/distance", 0.0, {"distance": 0.5})
            time.sleep(1.0)  # the client connects, sees the channels, subscribes
            for i in range(1, 51):
                w.robot_pose(0.02 * i, 0.01 * i, 0.0, 0.1)
                w.scalars("/tracking/distance", 0.02 * i, {"distance": 0.5 - 0.001 * i})
                time.sleep(0.005)
            time.sleep(0.3)

    t = threading.Thread(target=write)
    t.start()
    asyncio.run(client.run(until=time.monotonic() + 3.0, connect_by=time.monotonic() + 2.0))
    t.join(timeout=10)
    assert client.server_info.get("op") == "serverInfo"
    adv = {c["topic"]: c for c in client.channels.values()}
    assert adv["/robot/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert adv["/robot/pose"]["encoding"] == "json" and adv["/robot/pose"]["schemaEncoding"] == "jsonschema"
    poses = client.of("/robot/pose")
    assert len(poses) >= 40, len(poses)
    with open(path, "rb") as f:
        in_file = {m.log_time: json.loads(m.data) for _, c, m in make_reader(f).iter_messages(topics=["/robot/pose"])}
    for t_ns, msg in poses:  # what the viewer got is what the file holds, stamp for stamp
        assert in_file[t_ns] == msg
        assert msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"] == t_ns
    assert abs(poses[-1][0] - epoch - 1_000_000_000) < 1_000  # epoch + 1.0 s of simulated time


def test_port_in_use_is_a_one_line_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(LiveError, match="cannot serve the live view on 127.0.0.1"):
            LiveSink(port=s.getsockname()[1])


def _run_live(args: list[str], port: int, want: set[str], watch_s: float,
              connect_after: Path | None = None) -> tuple[Client, subprocess.CompletedProcess]:
    """The run with its live view, watched by a client; with ``connect_after``, the client
    connects 1 s after that file appears (the run's channels made by then, see below)."""
    proc = subprocess.Popen([EXE, "run", *args, "live=true", f"live_port={port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    client = Client(port, want)
    try:
        if connect_after is not None:
            deadline = time.monotonic() + 60
            while not connect_after.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
        asyncio.run(client.run(until=time.monotonic() + watch_s, connect_by=time.monotonic() + 60))
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    return client, subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


WANT = {"/robot/pose", "/tf", "/robot/joints", "/robot/scene", "/terrain/scene", "/tracking/distance"}


def test_live_emulator_run_is_received_by_a_websocket_client(tmp_path):
    emu = Emulator(duration=60.0)  # tests/test_robot.py's emulator process
    port = free_port(socket.SOCK_STREAM)
    try:
        client, res = _run_live(
            ["planner=mpc", "terrain=flat", "uncertainty=none", "progress=false", "trajectory.t_end=6",
             "backend=robot", f"backend.port={emu.port}", f"backend.bridge_port={emu.bridge_port}",
             "backend.link_timeout_ms=200", f"hydra.run.dir={tmp_path}"],
            # a client that connected within ms of the server's start, while the run made its
            # channels, had its subscription to /robot/scene refused by the SDK ("attempted to
            # subscribe to unknown channel: 2", run.log; 2 of ~10 CI rehearsals): not this test's point
            port, WANT, watch_s=30, connect_after=tmp_path / "run.mcap")
    finally:
        emu.stop()
    assert res.returncode == 0, res.stderr
    assert f"ws://127.0.0.1:{port}" in res.stderr  # the user is told where to connect
    assert WANT <= client.advertised
    poses = client.of("/robot/pose")
    # a robot run is paced by its 50 Hz link: seconds of poses arrive while it goes on
    assert len(poses) >= 100, len(poses)
    assert client.of("/robot/scene") and client.of("/robot/joints") and len(client.of("/tf")) >= 100
    # wall-clock stamps: the run's start as the epoch, not 1970
    assert abs(poses[-1][0] / 1e9 - time.time()) < 120
    pos = poses[-1][1]["pose"]["position"]
    assert set(pos) == {"x", "y", "z"} and all(isinstance(v, float) for v in pos.values())
    # the file, read by the mcap package's reader, has the channels the viewer was offered
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        n_pose = sum(n for cid, n in summary.statistics.channel_message_counts.items()
                     if summary.channels[cid].topic == "/robot/pose")
    assert client.advertised <= topics
    assert n_pose == 300  # 6 s at 50 Hz, all of them in the file whatever the viewer saw
    assert json.loads((tmp_path / "metrics.json").read_text())["complete"] is True


def test_realtime_simulation_is_paced_and_watched_live(tmp_path):
    port = free_port(socket.SOCK_STREAM)
    client, res = _run_live(
        ["planner=mpc", "terrain=rubber", "progress=false", "trajectory.t_end=3", "realtime=true",
         "log_mcap=false", f"hydra.run.dir={tmp_path}"], port, WANT, watch_s=20)
    assert res.returncode == 0, res.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["wall_time_s"] >= 2.9  # paced: never faster than simulated time
    assert len(client.of("/robot/pose")) >= 50
    assert client.of("/terrain/scene")  # the ground is re-sent, so a viewer that joins late has it
    assert not (tmp_path / "run.mcap").exists()  # live only: log_mcap=false writes no file


def test_taken_live_port_is_bad_input_before_the_run(cli, tmp_path):
    # in-process (the console script's own exit codes: tests/test_cli.py); the port is taken by a
    # real listening socket all the same
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code, _, err = cli("run", "planner=mpc", "trajectory.t_end=1", "progress=false", "--live",
                           f"live_port={port}", f"hydra.run.dir={tmp_path}")
    assert code == 2, err
    assert f"live_port={port}" in err and "is taken" in err and "Traceback" not in err
    assert not (tmp_path / "run.mcap").exists()


def test_live_sweep_on_one_port_is_refused(cli, tmp_path):
    code, _, err = cli("run", "-m", "--live", "planner=mpc,vanmpc", "trajectory.t_end=1",
                       f"hydra.sweep.dir={tmp_path / 's'}")
    assert code == 2 and "live_port=0" in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()
