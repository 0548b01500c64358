"""Tests for the MCAP run log (sphere_track.log)."""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from sphere_track.log import RunLogWriter, explode_poses, read_run
from sphere_track.log import schemas as sc

REPO = Path(__file__).resolve().parents[1]
N = 120  # samples per series in the synthetic run


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _angles_close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(_wrap(np.asarray(a) - np.asarray(b)), 0.0, atol=1e-9))


@pytest.fixture
def run(tmp_path: Path) -> dict:
    """Write a synthetic run; return the in-memory series and the path."""
    rng = np.random.default_rng(0)
    t = np.arange(N) * 0.05
    robot = np.c_[np.cos(t), np.sin(t), t * 1.7]  # phi runs past pi on purpose
    ref = robot + rng.normal(0, 0.01, robot.shape)
    path_xyphi = np.c_[np.linspace(0, 5, 50), np.zeros(50), np.full(50, 0.3)]
    preds = [robot[i] + np.c_[np.arange(8) * 0.1, np.zeros(8), np.zeros(8)] for i in range(N)]
    dist = np.hypot(*(robot[:, :2] - ref[:, :2]).T)
    p = tmp_path / "run.mcap"
    meta = {"config": "planner:\n  horizon: 8\n", "git_commit": "deadbeef", "numpy": np.__version__}
    counts: dict[str, int] = {}

    def bump(topic: str) -> None:
        counts[topic] = counts.get(topic, 0) + 1

    with RunLogWriter(p, chunk_size=2048) as w:
        w.metadata("run", meta)
        w.reference_path(0.0, path_xyphi)
        bump("/reference/path")
        for i in range(N):
            w.robot_pose(t[i], *robot[i])
            w.reference_pose(t[i], *ref[i])
            w.transform(t[i], *robot[i])
            w.prediction(t[i], preds[i])
            w.scalars("/tracking/distance", t[i], {"distance": dist[i]})
            w.scalars("/planner/solver", t[i], {"iterations": i % 7, "solve_time_s": 1e-3 * i,
                                                "status": "ok"})
            for topic in ("/robot/pose", "/reference/pose", "/tf", "/planner/prediction",
                          "/tracking/distance", "/planner/solver"):
                bump(topic)
    return dict(path=p, t=t, robot=robot, ref=ref, path_xyphi=path_xyphi, preds=preds,
                dist=dist, meta=meta, counts=counts)


def test_round_trip(run: dict) -> None:
    log = read_run(run["path"])
    assert log.complete_file
    assert log.metadata == {"run": run["meta"]}
    assert set(log.topics) == set(run["counts"])

    for topic, key in (("/robot/pose", "robot"), ("/reference/pose", "ref"), ("/tf", "robot")):
        df = log.topics[topic]
        assert list(df.columns) == ["t_s", "x", "y", "phi"]
        assert np.allclose(df["t_s"], run["t"])
        assert np.allclose(df[["x", "y"]], run[key][:, :2])
        assert _angles_close(df["phi"], run[key][:, 2])

    ref_path = log.topics["/reference/path"]
    assert len(ref_path) == 1
    assert np.allclose(ref_path["poses"][0], run["path_xyphi"])

    pred = log.topics["/planner/prediction"]
    assert len(pred) == N
    for got, want in zip(pred["poses"], run["preds"]):
        assert got.shape == (8, 3)
        assert np.allclose(got[:, :2], want[:, :2]) and _angles_close(got[:, 2], want[:, 2])
    long = explode_poses(pred)
    assert len(long) == 8 * N and list(long.columns) == ["t_s", "k", "x", "y", "phi"]

    d = log.topics["/tracking/distance"]
    assert np.allclose(d["distance"], run["dist"])
    s = log.topics["/planner/solver"]
    assert list(s["iterations"]) == [i % 7 for i in range(N)]
    assert np.allclose(s["solve_time_s"], 1e-3 * np.arange(N))
    assert set(s["status"]) == {"ok"}


def test_file_is_valid_mcap_with_foxglove_schemas(run: dict) -> None:
    with open(run["path"], "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        assert stats.message_count == sum(run["counts"].values())
        by_topic = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
        assert by_topic == run["counts"]
        # One schema per name and one channel per topic: registered once, not per message.
        assert stats.schema_count == len(summary.schemas)
        assert stats.channel_count == len(run["counts"])

        names = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name
                 for c in summary.channels}
        assert names["/robot/pose"] == "foxglove.PoseInFrame"
        assert names["/reference/pose"] == "foxglove.PoseInFrame"
        assert names["/reference/path"] == "foxglove.PosesInFrame"
        assert names["/planner/prediction"] == "foxglove.PosesInFrame"
        assert names["/tf"] == "foxglove.FrameTransform"
        assert names["/tracking/distance"] == "sphere_track.Distance"
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
        assert all(c.message_encoding == "json" for c in summary.channels.values())

        n = 0
        for _, channel, message in reader.iter_messages():  # chunk CRCs checked here
            assert message.log_time == message.publish_time
            body = json.loads(message.data, parse_constant=_reject_constant)
            ts = body["timestamp"]
            assert ts["sec"] * 1_000_000_000 + ts["nsec"] == message.log_time
            n += 1
        assert n == stats.message_count

    # Full linear pass validates chunk CRCs and the data-section CRC.
    with open(run["path"], "rb") as f:
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == n


def _reject_constant(token: str) -> None:
    raise AssertionError(f"invalid JSON constant {token}")


EPOCH_NS = 1_797_000_000_123_000_000  # a wall-clock start, 2026-12


def test_pose_message_layout(tmp_path: Path) -> None:
    p = tmp_path / "one.mcap"
    with RunLogWriter(p, epoch_ns=EPOCH_NS) as w:
        w.robot_pose(1.5, 1.0, 2.0, math.pi / 2)
        w.transform(1.5, 1.0, 2.0, math.pi / 2)
    with open(p, "rb") as f:
        msgs = {c.topic: json.loads(m.data) for _, c, m in make_reader(f).iter_messages()}
    pose = msgs["/robot/pose"]
    # the run's wall-clock start is the epoch; the simulated 1.5 s is added to it
    assert pose["timestamp"] == {"sec": 1_797_000_001, "nsec": 623_000_000}
    assert pose["frame_id"] == "world"
    assert pose["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 0.0}
    q = pose["pose"]["orientation"]
    assert np.allclose([q["x"], q["y"], q["z"], q["w"]], [0, 0, math.sqrt(0.5), math.sqrt(0.5)])
    tf = msgs["/tf"]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "robot")
    assert tf["translation"] == {"x": 1.0, "y": 2.0, "z": 0.0}


def test_non_finite_becomes_null_and_reads_as_nan(tmp_path: Path) -> None:
    p = tmp_path / "nan.mcap"
    with RunLogWriter(p) as w:
        w.scalars("/planner/uncertainty", 0.0, {"sigma": math.nan, "bound": math.inf, "k": 1})
        w.scalars("/planner/uncertainty", 0.1, {"sigma": 0.5, "bound": -math.inf, "k": 2})
        w.robot_pose(0.0, math.nan, 1.0, math.inf)
        w.prediction(0.0, np.array([[0.0, np.nan, 0.0]]))
    with open(p, "rb") as f:
        raw = [json.loads(m.data, parse_constant=_reject_constant)
               for _, _, m in make_reader(f).iter_messages()]
    assert raw[0]["sigma"] is None and raw[0]["bound"] is None

    log = read_run(p)
    u = log.topics["/planner/uncertainty"]
    assert math.isnan(u["sigma"][0]) and u["sigma"][1] == 0.5
    assert u["bound"].isna().all() and u["bound"].dtype == float
    pose = log.topics["/robot/pose"].iloc[0]
    assert math.isnan(pose["x"]) and pose["y"] == 1.0 and math.isnan(pose["phi"])
    assert math.isnan(log.topics["/planner/prediction"]["poses"][0][0, 1])


def test_close_is_idempotent_and_write_after_close_fails(tmp_path: Path) -> None:
    w = RunLogWriter(tmp_path / "c.mcap")
    w.scalars("/plant/state", 0.0, {"v": 1.0})
    w.close()
    w.close()
    with pytest.raises(ValueError):
        w.scalars("/plant/state", 0.1, {"v": 1.0})
    assert read_run(tmp_path / "c.mcap").complete_file


def test_truncated_copy_recovers_a_prefix(run: dict, tmp_path: Path) -> None:
    data = run["path"].read_bytes()
    full = read_run(run["path"]).topics["/robot/pose"]
    for frac in (0.3, 0.6, 0.95):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        log = read_run(cut)
        assert not log.complete_file
        assert log.metadata == {"run": run["meta"]}
        got = log.topics["/robot/pose"]
        # A cut inside the summary section (after the last chunk) loses no messages.
        assert 0 < len(got) <= len(full)
        if frac < 0.5:
            assert len(got) < len(full)
        assert np.allclose(got[["t_s", "x", "y"]], full[["t_s", "x", "y"]].iloc[: len(got)])


def test_garbage_and_empty_files_raise_value_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(ValueError, match="junk.mcap"):
        read_run(junk)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.mcap"):
        read_run(empty)


_CHILD = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from sphere_track.log import RunLogWriter
    w = RunLogWriter(Path(sys.argv[1]), chunk_size=512)
    w.metadata("run", {"note": "killed"})
    i = 0
    while True:
        w.robot_pose(i * 0.01, float(i), 0.0, 0.0)
        w.scalars("/tracking/distance", i * 0.01, {"distance": float(i)})
        i += 1
        if i == 300:
            print("ready", flush=True)
        if i > 300:
            time.sleep(0.001)
    """
)


def test_sigkill_mid_run_keeps_completed_chunks(tmp_path: Path) -> None:
    p = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(p)], stdout=subprocess.PIPE,
                            env=env, cwd=REPO)
    try:
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + 30.0
        line = b""
        while b"ready" not in line:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or proc.poll() is not None:
                pytest.fail("writer subprocess did not report progress in time")
            if sel.select(timeout=remaining):
                line += proc.stdout.readline()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL

    log = read_run(p)
    assert not log.complete_file
    assert log.metadata == {"run": {"note": "killed"}}
    pose = log.topics["/robot/pose"]
    # 300 iterations at 512-byte chunks is dozens of finished chunks; most must survive.
    assert len(pose) >= 200
    assert np.array_equal(pose["x"], np.arange(len(pose), dtype=float))
    assert np.allclose(pose["t_s"], np.arange(len(pose)) * 0.01)


# --- a real closed-loop run, logged and read back ---------------------------------------------

ISSUE_TOPICS = {  # issue 5, part 1: every topic a run writes, with the schema Foxglove must see
    "/robot/pose": "foxglove.PoseInFrame",
    "/reference/pose": "foxglove.PoseInFrame",
    "/reference/path": "foxglove.PosesInFrame",
    "/planner/prediction": "foxglove.PosesInFrame",
    "/tf": "foxglove.FrameTransform",
    "/tracking/distance": "sphere_track.Distance",
    "/planner/command": "sphere_track.Command",
    "/planner/uncertainty": "sphere_track.Uncertainty",
    "/planner/solver": "sphere_track.SolverStats",
    "/plant/state": "sphere_track.PlantState",
    "/terrain/region": "sphere_track.TerrainRegion",
}


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> dict:
    """A 2 s VAN-MPC run with Δv = 0.2v, logged to MCAP, with its in-memory records."""
    from sphere_track.compose import compose, to_plain
    from sphere_track.experiment import build, run as run_loop

    cfg = to_plain(compose(["planner=vanmpc", "uncertainty=dv02", "trajectory.t_end=2", "progress=false"]))
    path = tmp_path_factory.mktemp("real") / "run.mcap"
    with RunLogWriter(path) as w:
        w.metadata("run", {"config": "planner: {name: vanmpc}\n"})
        result = run_loop(build(cfg), log=w)
    return {"path": path, "rec": result.records}


def test_real_run_has_every_topic_with_foxglove_schema(real_run: dict) -> None:
    with open(real_run["path"], "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    names = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name
             for c in summary.channels}
    for topic, schema in ISSUE_TOPICS.items():
        assert names.get(topic) == schema, topic
    with open(real_run["path"], "rb") as f:  # data-section and chunk CRCs
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) > 0


def test_real_run_round_trip_equals_in_memory_series(real_run: dict) -> None:
    rec = real_run["rec"]
    log = read_run(real_run["path"])
    assert log.complete_file
    pose, ref = log.topics["/robot/pose"], log.topics["/reference/pose"]
    assert np.allclose(pose["t_s"], rec.array("t"), rtol=0, atol=1e-9)
    assert np.array_equal(pose[["x", "y"]].to_numpy(), rec.array("pose")[:, :2])  # JSON keeps every bit
    assert _angles_close(pose["phi"], rec.array("pose")[:, 2])
    assert np.array_equal(ref[["x", "y"]].to_numpy(), rec.array("ref")[:, :2])
    state = log.topics["/plant/state"]
    assert np.array_equal(state[["tau_v", "tau_r"]].to_numpy(), rec.array("tau"))
    assert np.array_equal(state[["theta", "alpha", "q_r", "beta"]].to_numpy(), rec.array("q"))
    unc = log.topics["/planner/uncertainty"]
    assert np.allclose(unc["t_s"], rec.plan_t, rtol=0, atol=1e-9)
    # the estimate held over each planner step: the first 50 Hz sample of each step carries it
    n_sub = len(rec.t) // len(rec.plan_t)
    assert np.array_equal(unc[["dv_hat", "dqr_hat"]].to_numpy(), rec.array("du_hat")[::n_sub])
    assert np.array_equal(unc[["Gamma1", "Gamma2"]].to_numpy(), rec.array("Gamma")[::n_sub])
    assert np.array_equal(unc[["dv_true", "dqr_true"]].to_numpy(), rec.array("du_true")[::n_sub])
    solver = log.topics["/planner/solver"]
    assert np.allclose(solver["step_ms"], rec.step_ms)
    d = log.topics["/tracking/distance"]["distance"].to_numpy()
    assert np.allclose(d, np.hypot(*(rec.array("pose")[:, :2] - rec.array("ref")[:, :2]).T))


def test_wall_clock_epoch_with_sim_time_beside_it(tmp_path: Path) -> None:
    p = tmp_path / "clock.mcap"
    with RunLogWriter(p, epoch_ns=EPOCH_NS) as w:
        w.scalars("/tracking/distance", 0.0, {"distance": 1.0})
        w.scalars("/tracking/distance", 2.5, {"distance": 0.5})
        w.joints(2.5, 0.4, [0.1, 0.2, 0.3, 0.4])
    with open(p, "rb") as f:
        reader = make_reader(f)
        raw = [(m.log_time, json.loads(m.data)) for _, c, m in reader.iter_messages(topics=["/tracking/distance"])]
        clock = {m.name: dict(m.metadata) for m in reader.iter_metadata()}["clock"]
    assert int(clock["epoch_ns"]) == EPOCH_NS and clock["epoch_utc"].startswith("2026-12-")
    assert [t for t, _ in raw] == [EPOCH_NS, EPOCH_NS + 2_500_000_000]
    assert [m["sim_time_s"] for _, m in raw] == [0.0, 2.5]  # simulated time beside the stamp
    log = read_run(p)
    assert log.epoch_ns == EPOCH_NS and "clock" not in log.metadata
    d = log.topics["/tracking/distance"]
    assert d["t_s"].tolist() == [0.0, 2.5] and "sim_time_s" not in d
    assert log.topics["/robot/joints"]["transforms"].tolist() == [3]


def test_logs_written_before_the_clock_record_still_read(tmp_path: Path) -> None:
    """Today's older logs: no clock record, log time = simulated time since 1970."""
    from mcap.writer import Writer

    p = tmp_path / "old.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="sphere-track/0.1.0")
        sid = w.register_schema(name=sc.POSE_IN_FRAME, encoding="jsonschema",
                                data=sc.encode_schema(sc.pose_in_frame_schema()))
        cid = w.register_channel(topic="/robot/pose", message_encoding="json", schema_id=sid)
        for i in range(3):
            t_ns = i * 20_000_000
            msg = {"timestamp": {"sec": 0, "nsec": t_ns}, "frame_id": "world",
                   "pose": {"position": {"x": 0.1 * i, "y": 0.0, "z": 0.0},
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
            w.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=json.dumps(msg).encode())
        w.add_metadata("run", {"config": "planner: {name: mpc}\n"})
        w.finish()
    log = read_run(p)
    assert log.epoch_ns == 0
    assert np.allclose(log.topics["/robot/pose"]["t_s"], [0.0, 0.02, 0.04])
    assert np.allclose(log.topics["/robot/pose"]["x"], [0.0, 0.1, 0.2])
    assert log.metadata == {"run": {"config": "planner: {name: mpc}\n"}}
