"""The batched, columnar run log (sphere_track.log.columns, .chunks, .loop_topics) against the
one-message-at-a-time path: a real closed-loop run logged through rows must read back as the same
samples written message by message would."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import NonSeekingReader, make_reader

from sphere_track.log import RunLogWriter, read_run
from sphere_track.log.loop_topics import path_table, plan_table, tick_table

EPOCH_NS = 1_797_000_000_123_000_000


class Recorder:
    """Stands in for the writer in the loop: forwards every call and keeps a copy of it."""

    def __init__(self, target: RunLogWriter) -> None:
        self.target = target
        self.calls: list[tuple[str, tuple, dict]] = []

    def __getattr__(self, name: str):
        attr = getattr(self.target, name)

        def call(*args, **kwargs):
            copied = tuple(np.array(a, dtype=float) if isinstance(a, np.ndarray) else a for a in args)
            copied_kw = {k: tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in v)
                         for k, v in kwargs.items()}
            self.calls.append((name, copied, copied_kw))
            return attr(*args, **kwargs)

        return call


def _replay(calls: list[tuple[str, tuple, dict]], w: RunLogWriter, R: float) -> None:
    """The same samples through the writer's one-message methods, as the loop wrote them before
    rows existed (experiment._log_sample / _log_plan of that time)."""
    tick, plan, path = tick_table(R), plan_table(), path_table()
    for name, args, kw in calls:
        if name != "row":
            if name != "sync":
                getattr(w, name)(*args, **kw)
            continue
        table, t, *parts = args
        if table is path:
            w.reference_path(t, kw["arrays"][0])
            continue
        v = np.concatenate([np.atleast_1d(np.asarray(p, dtype=float)) for p in parts])
        if table is tick:
            x, ref, q, qdot, tau, u = v[0:3], v[3:6], v[6:10], v[10:14], v[14:16], v[16:17]
            w.transform(t, *x)
            w.joints(t, R, q)
            w.robot_pose(t, *x)
            w.reference_pose(t, *ref)
            w.scalars("/tracking/distance", t, {"distance": float(np.hypot(*(x[:2] - ref[:2])))})
            names = ("theta", "alpha", "q_r", "beta")
            state = {n: float(a) for n, a in zip(names, q)}
            state.update({f"{n}_dot": float(a) for n, a in zip(names, qdot)})
            state.update({"tau_v": float(tau[0]), "tau_r": float(tau[1]), "v": float(u[0])})
            w.scalars("/plant/state", t, state)
        elif table is plan:
            w.scalars("/planner/command", t, {"v_d": v[0], "q_rd": v[1]})
            w.scalars("/planner/uncertainty", t, dict(zip(
                ("dv_hat", "dqr_hat", "Gamma1", "Gamma2", "zeta_bar_v", "zeta_bar_q", "dv_true", "dqr_true"),
                v[2:10].tolist())))
            w.scalars("/planner/solver", t, {
                "status": kw["texts"][0], "success": int(v[10]), "iterations": int(v[11]),
                "solve_ms": float(v[12]), "step_ms": float(v[13]), "clf_slack": float(v[14]),
                "fallback": int(v[15])})
            w.prediction(t, kw["arrays"][0])
        else:
            raise AssertionError(f"unknown table {table.name}")


def _messages(path: Path) -> list[tuple[str, str, int, int, int, dict]]:
    """Every message in file order: topic, schema name, log time, publish time, sequence, body."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            out.append((channel.topic, schema.name, m.log_time, m.publish_time, m.sequence, json.loads(m.data)))
    return out


# Quaternion parts are computed by numpy's sin/cos in batches and by math's one at a time.
_ULP_KEYS = {"rotation", "orientation"}


def _same(a, b, path: str = "", loose: bool = False) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            _same(a[k], b[k], f"{path}.{k}", loose or k in _ULP_KEYS)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]", loose)
    elif isinstance(a, float) and loose:
        assert isinstance(b, float) and abs(a - b) <= 4e-16 * max(1.0, abs(a)), f"{path}: {a!r} != {b!r}"
    else:
        assert type(a) is type(b) and a == b, f"{path}: {a!r} != {b!r}"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> dict:
    """A 3 s VAN-MPC run (Δv = 0.2v) logged through rows, and its samples replayed
    message by message into a second file."""
    from sphere_track.compose import compose, to_plain
    from sphere_track.experiment import build, run as run_loop

    cfg = to_plain(compose(["planner=vanmpc", "uncertainty=dv02", "trajectory.t_end=3", "progress=false"]))
    d = tmp_path_factory.mktemp("columns")
    c = build(cfg)
    with RunLogWriter(d / "rows.mcap", epoch_ns=EPOCH_NS, chunk_size=16 * 1024) as w:
        rec = Recorder(w)
        run_loop(c, log=rec)
    with RunLogWriter(d / "messages.mcap", epoch_ns=EPOCH_NS, chunk_size=16 * 1024) as w:
        _replay(rec.calls, w, c.robot.R)
    return {"rows": d / "rows.mcap", "messages": d / "messages.mcap", "calls": rec.calls}


def test_rows_read_back_as_the_same_frames_as_messages(two_runs: dict) -> None:
    a, b = read_run(two_runs["rows"]), read_run(two_runs["messages"])
    assert a.complete_file and b.complete_file
    assert set(a.topics) == set(b.topics)
    assert {"/tf", "/robot/joints", "/robot/pose", "/reference/pose", "/tracking/distance", "/plant/state",
            "/planner/command", "/planner/uncertainty", "/planner/solver", "/planner/prediction",
            "/reference/path", "/robot/scene", "/terrain/scene"} <= set(a.topics)
    for topic, fa in a.topics.items():
        fb = b.topics[topic]
        assert len(fa) == len(fb) > 0, topic
        assert list(fa.columns) == list(fb.columns), topic
        if "poses" in fa:
            for pa, pb in zip(fa["poses"], fb["poses"]):
                assert pa.shape == pb.shape
                assert np.array_equal(pa[:, :2], pb[:, :2])  # positions: every bit
                assert np.allclose(pa[:, 2], pb[:, 2], rtol=0, atol=1e-12)  # yaw back from the quaternion
            continue
        exact = fa.drop(columns=[c for c in ("phi",) if c in fa])
        pd.testing.assert_frame_equal(exact, fb[exact.columns], check_exact=True, obj=topic)
        if "phi" in fa:
            assert np.allclose(fa["phi"], fb["phi"], rtol=0, atol=1e-12), topic


def test_rows_give_the_same_messages_stamps_and_schemas(two_runs: dict) -> None:
    ma, mb = _messages(two_runs["rows"]), _messages(two_runs["messages"])
    assert len(ma) == len(mb)
    # same topics, schemas, stamps and sequence numbers, in the same order: one message per sample
    assert [m[:5] for m in ma] == [m[:5] for m in mb]
    for x, y in zip(ma, mb):
        _same(x[5], y[5], x[0])
        body = x[5]
        ts = body.get("timestamp") or (body.get("transforms") or body.get("entities"))[0]["timestamp"]
        assert ts["sec"] * 1_000_000_000 + ts["nsec"] == x[2]
    with open(two_runs["rows"], "rb") as f:
        sa = make_reader(f).get_summary()
    with open(two_runs["messages"], "rb") as f:
        sb = make_reader(f).get_summary()
    assert {(s.name, s.encoding, s.data) for s in sa.schemas.values()} == \
        {(s.name, s.encoding, s.data) for s in sb.schemas.values()}
    assert sa.statistics.message_count == sb.statistics.message_count == len(ma)
    assert sa.statistics.channel_message_counts == sb.statistics.channel_message_counts
    assert sa.statistics.message_start_time == sb.statistics.message_start_time
    assert sa.statistics.message_end_time == sb.statistics.message_end_time
    assert sa.statistics.chunk_count > 1  # 16 KiB chunks: a 3 s run fills several
    with open(two_runs["rows"], "rb") as f:  # chunk CRCs and the data-section CRC, read linearly
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == len(ma)


def test_non_finite_numbers_and_odd_text_match_the_message_path(tmp_path: Path) -> None:
    """NaN and ±inf become null on both paths; strings with quotes, percent signs and non-ASCII
    characters are escaped alike."""
    R = 0.3
    rows, msgs = tmp_path / "rows.mcap", tmp_path / "msgs.mcap"
    samples = [
        (0.0, [1.0, 2.0, 0.5], [1.1, 2.1, -0.0], [0.1, 0.2, 0.3, 0.4], [math.nan, 1.0, math.inf, -math.inf]),
        (0.02, [math.nan, 1e-7, math.inf], [1e300, -1e-300, 3.0], [math.nan, -0.0, math.inf, 1e-5],
         [0.0, 0.0, 0.0, 0.0]),
        (0.04, [-1.5, 1e16, -math.inf], [0.0, 0.0, 0.0], [1.0, -1.0, 2.0, -2.0], [5e-324, 1.0, 2.0, 3.0]),
    ]
    calls = []
    with RunLogWriter(rows, epoch_ns=EPOCH_NS) as w:
        rec = Recorder(w)
        for t, x, ref, q, qd in samples:
            rec.row(tick_table(R), t, np.array(x), np.array(ref), np.array(q), np.array(qd),
                    np.array([math.nan, 2.0]), np.array([math.inf]))
            rec.row(plan_table(), t, np.array([math.nan, 1.0]), np.zeros(8),
                    (True, 3, math.inf, 0.5, -math.nan, False),
                    texts=('He said "50%"\n — fine\\ ok',), arrays=(np.array([[0.0, math.nan, math.inf], [1.0, 2.0, 3.0]]),))
        calls = rec.calls
    with RunLogWriter(msgs, epoch_ns=EPOCH_NS) as w:
        _replay(calls, w, R)
    ma, mb = _messages(rows), _messages(msgs)
    assert [m[:5] for m in ma] == [m[:5] for m in mb]
    for x, y in zip(ma, mb):
        _same(x[5], y[5], x[0])
    raw = rows.read_bytes()
    assert b"NaN" not in raw and b"Infinity" not in raw
    pose = read_run(rows).topics["/robot/pose"]
    assert math.isnan(pose["x"][1]) and pose["y"][1] == 1e-7 and math.isnan(pose["phi"][1])
    solver = read_run(rows).topics["/planner/solver"]
    assert solver["status"][0] == 'He said "50%"\n — fine\\ ok' and math.isnan(solver["solve_ms"][0])


class ListSink:
    """A live sink that keeps what it is sent."""

    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.got: list[tuple[str, int, bytes]] = []
        self.closed = False

    def add_channel(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        self.topics[len(self.topics)] = topic
        return len(self.topics) - 1

    def log(self, channel: int, data: bytes, log_time_ns: int) -> None:
        self.got.append((self.topics[channel], log_time_ns, data))

    def close(self) -> None:
        self.closed = True


def test_live_sink_gets_every_row_at_sync_as_the_file_holds_it(tmp_path: Path) -> None:
    sink = ListSink()
    p = tmp_path / "live.mcap"
    with RunLogWriter(p, epoch_ns=EPOCH_NS, sinks=[sink]) as w:
        for i in range(10):
            w.row(tick_table(0.3), 0.02 * i, np.full(3, i), np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(2),
                  np.ones(1))
            if i == 4:
                assert sink.got == []  # buffered until the planner period ends
                w.sync()
                assert len(sink.got) == 5 * 6 and {t for _, t, _ in sink.got} == \
                    {EPOCH_NS + round(0.02 * k * 1e9) for k in range(5)}
    assert sink.closed and len(sink.got) == 10 * 6
    with open(p, "rb") as f:
        in_file = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert sorted(sink.got) == sorted(in_file)


def test_bad_rows_are_refused_with_the_table_named(tmp_path: Path) -> None:
    with RunLogWriter(tmp_path / "bad.mcap") as w:
        with pytest.raises(ValueError, match="table tick: a row needs 17 numbers"):
            w.row(tick_table(0.3), 0.0, np.zeros(3), np.zeros(3))
        with pytest.raises(ValueError, match="finite and >= 0"):
            w.row(tick_table(0.3), -1.0, np.zeros(17))
        with pytest.raises(ValueError, match="poses must have shape"):
            w.row(plan_table(), 0.0, np.zeros(16), texts=("ok",), arrays=(np.zeros((3, 2)),))
    assert read_run(tmp_path / "bad.mcap").complete_file


def test_sync_encodes_rows_of_a_paced_run_without_sinks(tmp_path: Path, monkeypatch) -> None:
    """Without sinks, sync() leaves a fresh batch alone and encodes one older than SYNC_PERIOD_S."""
    from sphere_track.log import writer as wmod

    clock = [1000.0]
    monkeypatch.setattr(wmod, "_now", lambda: clock[0])
    w = RunLogWriter(tmp_path / "paced.mcap")
    tb = tick_table(0.3)
    w.row(tb, 0.0, np.zeros(17))
    w.sync()
    assert w._tables[tb].n == 1  # a fresh batch waits for more rows
    clock[0] += wmod.SYNC_PERIOD_S + 0.01
    w.sync()
    assert w._tables[tb].n == 0 and len(w._file._pending) == 1  # encoded, waiting for its chunk
    w.close()
    assert len(read_run(tmp_path / "paced.mcap").topics["/robot/pose"]) == 1
