"""Review findings on the run log and the live view, each a case that was wrong before its fix:

* an integer field (``/planner/solver`` iterations, success, fallback) that is finite in one batch
  and NaN in the next (or the other way round) made the batched writer raise: the template layout
  of the first batch was kept for every later one;
* ``read_run`` put a scalar field called ``t_s`` in place of the time column and read a field
  called ``t_ns`` as the message's log time;
* closing the live sink waited as long as a subscribed viewer that had stopped reading stayed
  connected (the SDK's ``stop``), and with it the run's end and its metrics.json;
* a viewer that connected after t = 0 never got the reference path, nor the terrain region
  until it changed (both written once, and the server sends only to present subscribers).
"""

from __future__ import annotations

import logging

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from sphere_track.log import RunLogWriter, read_run
from sphere_track.log.live import STOP_WAIT_S, LiveSink
from sphere_track.log.loop_topics import plan_table, tick_table

NAN = float("nan")


def _plan_row(w: RunLogWriter, t: float, iterations: float, success: float = 1.0) -> None:
    """One planner step: u, Δû, Γ, ζ̄, Δu true, then success, iterations, solve_ms, step_ms,
    clf_slack, fallback (loop_topics.PLAN_COLUMNS)."""
    w.row(plan_table(), t, [0.3, 0.01], [0.0, 0.0], [1.0, 0.1], [0.0, 0.0], [0.0, 0.0],
          (success, iterations, 1.5, 2.0, NAN, 0.0), texts=("Solve_Succeeded",), arrays=(np.zeros((4, 3)),))


def _solver_messages(path: Path) -> list[dict]:
    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in
                make_reader(f, validate_crcs=True).iter_messages(topics=["/planner/solver"])]


def _viewer(sink: LiveSink):
    """A Foxglove WebSocket client of the sink's server (websockets' sync client)."""
    from websockets.sync.client import connect

    return connect(f"ws://127.0.0.1:{sink.port}", subprotocols=["foxglove.sdk.v1"], max_size=None,
                   open_timeout=5, close_timeout=0.5)


def _subscribe_all(ws, n: int) -> None:
    """Wait for ``n`` advertised channels and subscribe to all of them."""
    channels: list[int] = []
    deadline = time.monotonic() + 5
    while len(channels) < n and time.monotonic() < deadline:
        frame = ws.recv(timeout=1)
        if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
            channels += [c["id"] for c in json.loads(frame)["channels"]]
    assert len(channels) == n, channels
    ws.send(json.dumps({"op": "subscribe",
                        "subscriptions": [{"id": i + 1, "channelId": c} for i, c in enumerate(channels)]}))


@pytest.mark.parametrize("first,then", [(7.0, NAN), (NAN, 7.0)])
def test_int_field_finite_in_one_batch_and_nan_in_the_next(tmp_path: Path, first: float, then: float) -> None:
    path = tmp_path / "run.mcap"
    with RunLogWriter(path) as w:
        _plan_row(w, 0.0, first)
        w.flush()  # one batch each: the second batch's int column has the other kind
        _plan_row(w, 0.1, then)
        w.flush()
        _plan_row(w, 0.2, 3.0, success=NAN)
    got = [m["iterations"] for m in _solver_messages(path)]
    want = [None if np.isnan(v) else int(v) for v in (first, then)] + [3]
    assert got == want
    assert [m["success"] for m in _solver_messages(path)] == [1, 1, None]
    solver = read_run(path).topics["/planner/solver"]
    np.testing.assert_array_equal(solver["iterations"].to_numpy(), [first, then, 3.0])
    assert solver["t_s"].tolist() == pytest.approx([0.0, 0.1, 0.2])


def test_a_field_named_t_ns_is_a_column_and_t_s_is_reserved(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with RunLogWriter(path) as w:
        for i in range(3):
            w.scalars("/user/clock", 0.5 * i, {"t_ns": 1000 + i, "v": float(i)})
        with pytest.raises(ValueError, match="'t_s' is reserved"):
            w.scalars("/user/clock", 2.0, {"t_s": 1.0})
    df = read_run(path).topics["/user/clock"]
    assert df["t_s"].tolist() == pytest.approx([0.0, 0.5, 1.0])  # the log's time, not the field's
    assert df["t_ns"].tolist() == [1000, 1001, 1002]
    assert df["v"].tolist() == [0.0, 1.0, 2.0]


def test_stalled_viewer_does_not_hold_the_end_of_the_run(tmp_path: Path) -> None:
    """A viewer subscribes to every topic and then never reads again; the run logs ~60 s of
    rows and closes: close returns within STOP_WAIT_S (before: as long as the viewer stayed)."""
    sink = LiveSink(port=0)
    w = RunLogWriter(tmp_path / "run.mcap", sinks=[sink])
    ticks = tick_table(0.2)
    _plan_row(w, 0.0, 1.0)
    w.row(ticks, 0.0, np.zeros(17))
    w.sync()  # every channel advertised before the viewer comes
    with _viewer(sink) as ws:
        _subscribe_all(ws, 10)
        time.sleep(0.2)
        rng = np.random.default_rng(0)
        for k in range(1, 600):  # the viewer reads nothing more: its queue and socket fill
            _plan_row(w, 0.1 * k, 5.0)
            for j in range(5):
                w.row(ticks, 0.1 * k + 0.02 * j, rng.random(17))
            w.sync()
        done = threading.Event()
        closer = threading.Thread(target=lambda: (w.close(), done.set()), daemon=True)
        t0 = time.monotonic()
        closer.start()
        closer.join(STOP_WAIT_S + 8.0)
        ws.socket.close()  # the viewer goes away (before asserting: a failure must not hang)
        assert done.is_set(), "closing the log waited on the stalled viewer"
        assert time.monotonic() - t0 < STOP_WAIT_S + 5.0
    with open(tmp_path / "run.mcap", "rb") as f:  # and the file was finished whole
        assert make_reader(f, validate_crcs=True).get_summary().statistics.message_count > 10_000


def test_a_viewer_that_connects_late_gets_the_topics_written_once(tmp_path: Path) -> None:
    """The reference path (written at t = 0) and the terrain region (written on a change) reach a
    viewer that subscribes mid-run, as the file holds them (before: never)."""
    import asyncio

    from test_live import Client

    sink = LiveSink(port=0)
    path = tmp_path / "run.mcap"
    reference = np.c_[np.linspace(0.0, 2.0, 21), np.zeros(21), np.zeros(21)]
    client = Client(sink.port, {"/reference/path", "/terrain/region", "/robot/pose"})
    started = threading.Event()

    def write() -> None:
        with RunLogWriter(path, sinks=[sink]) as w:
            w.reference_path(0.0, reference)
            w.scalars("/terrain/region", 0.0, {"region": "rubber"})
            w.robot_pose(0.0, 0.0, 0.0, 0.0)
            started.set()
            for i in range(1, 300):  # the viewer joins while this goes on (>= 3 s)
                w.robot_pose(0.02 * i, 0.01 * i, 0.0, 0.0)
                time.sleep(0.01)

    writer = threading.Thread(target=write)
    writer.start()
    assert started.wait(10)
    asyncio.run(client.run(until=time.monotonic() + 4.0, connect_by=time.monotonic() + 2.5))
    writer.join(10)
    (path_msg,) = client.of("/reference/path")
    (region,) = client.of("/terrain/region")
    assert region[1]["region"] == "rubber"
    assert len(client.of("/robot/pose")) >= 10
    with open(path, "rb") as f:
        in_file = {c.topic: (m.log_time, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages(
            topics=["/reference/path", "/terrain/region"])}
    assert in_file["/reference/path"] == path_msg and in_file["/terrain/region"] == region


def test_a_viewer_that_vanishes_leaves_the_other_viewer_served(tmp_path: Path, caplog) -> None:
    """Two viewers; one drops its connection mid-run (no close handshake): the other keeps getting
    every message, and the server finds every callback it calls for the leaving one (the
    listener that the late viewer's re-send needs must answer the SDK's whole protocol)."""
    sink = LiveSink(port=0)
    w = RunLogWriter(tmp_path / "run.mcap", sinks=[sink])
    ticks = tick_table(0.2)
    w.row(ticks, 0.0, np.zeros(17))
    w.sync()

    def drain(ws, timeout: float) -> int:
        n = 0
        try:
            while True:
                n += isinstance(ws.recv(timeout=timeout), bytes)
        except TimeoutError:
            return n

    with _viewer(sink) as leaving, _viewer(sink) as staying:
        _subscribe_all(leaving, 6)
        _subscribe_all(staying, 6)
        time.sleep(0.2)
        received = 0
        for k in range(1, 101):
            for j in range(5):
                w.row(ticks, 0.1 * k + 0.02 * j, np.full(17, float(k)))
            w.sync()
            if k == 30:
                leaving.socket.close()
            received += drain(staying, 0.005)
        deadline = time.monotonic() + 3
        while received < 100 * 5 * 6 and time.monotonic() < deadline:
            received += drain(staying, 0.2)
        w.close()
    assert received >= 100 * 5 * 6  # every tick's six topics (and the re-sent newest ones)
    assert not [r for r in caplog.records if "Callback failed" in r.getMessage()]
    # the viewer that left is no error of the run: no ERROR lines for each message it missed
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR and r.name.startswith("foxglove")], \
        [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]


def test_a_viewer_that_lags_seconds_behind_loses_no_message(tmp_path: Path) -> None:
    # the SDK's default backlog (1024 messages, ~3 s of a run) dropped the oldest messages of a
    # viewer that fell behind: in the suite, under load, a viewer got every pose but no scene
    sink = LiveSink(port=0)
    w = RunLogWriter(tmp_path / "run.mcap", sinks=[sink])
    ticks = tick_table(0.2)
    w.row(ticks, 0.0, np.zeros(17))
    w.sync()
    with _viewer(sink) as slow:
        _subscribe_all(slow, 6)
        time.sleep(0.2)
        for k in range(1, 2501):  # 15000 messages, all sent while the viewer reads nothing
            w.row(ticks, 0.02 * k, np.full(17, float(k)))
            w.sync()
        time.sleep(0.5)
        received = 0
        try:
            while True:
                received += isinstance(slow.recv(timeout=1.0), bytes)
        except TimeoutError:
            pass
        w.close()
    assert received >= 2500 * 6, received
