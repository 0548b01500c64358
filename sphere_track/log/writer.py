"""MCAP run-log writer, and the one logging path that also feeds a live viewer.

Every message is JSON (``message_encoding="json"``, ``schema_encoding="jsonschema"``) so
Foxglove opens the file without any setup.  Each message is encoded once and handed to the file
and to every sink (``sinks=``; e.g. ``sphere_track.log.live.LiveSink``, Foxglove's WebSocket
protocol), so what a live viewer sees is byte for byte what the file holds.

Two ways in, one file:

* **rows** (``row``): the closed loop's high-rate samples (``sphere_track.log.loop_topics``: six
  topics per control tick, four per planner step).  A row is one copy into a preallocated numpy
  buffer of its table (``sphere_track.log.columns``); the rows are encoded in batches (numpy and
  orjson over whole columns, byte templates for the JSON) when the buffered rows reach about one
  chunk (``chunk_size`` bytes), at ``flush``/``close``, and at ``sync`` (the loop calls it once
  per planner step) when sinks are attached or when the last batch is more than
  ``SYNC_PERIOD_S`` of wall time old.  A live viewer therefore sees a control tick at most one
  planner period (0.1 s) late; a run paced by the wall clock (the robot, ``realtime=true``)
  encodes small batches often instead of one large batch in a single 20 ms control interval; a
  simulation running flat out fills a chunk in well under that time and encodes per chunk.
* **single messages** (``robot_pose``, ``scalars``, ``scene``, ...): encoded at once with
  ``json.dumps`` and sent to the sinks at once; they join the rows in the next chunk.

Messages reach the file a chunk at a time (``sphere_track.log.chunks``), each chunk in log-time
order (equal times: in the order the topics were first written), one message per sample, with
per-topic sequence numbers, exactly as a message-by-message writer would have put them.

Times: the run's wall-clock start is the epoch.  A sample at simulated time ``t_s`` gets
``log_time = publish_time = epoch_ns + round(t_s * 1e9)`` and the same value in its
``timestamp`` field, so Foxglove shows the date and hour the run was made; the simulated time
is kept beside it: in the ``clock`` metadata record (``epoch_ns``: subtract it from a log time)
and as the ``sim_time_s`` field of every scalar message.  ``read_run`` gives ``t_s`` back.
Logs written before the clock record existed have an epoch of 0 (times started at 1970).

Non-finite floats: JSON has no literal for NaN or +/-inf, and Python's default
``json.dumps`` would emit the invalid tokens ``NaN``/``Infinity``.  Both paths write NaN, +inf
and -inf all as ``null`` (single messages through ``_num``, rows through orjson, whose rule it
is); the reader turns ``null`` in a numeric column back into NaN (the sign of an infinity is
not kept).  ``json.dumps(..., allow_nan=False)`` guards the single messages against anything
slipping past.

Crash safety: a chunk is written, and the file flushed to the OS, as soon as the messages
buffered since the last one (rows not yet encoded included) reach ``chunk_size`` bytes.  A
process killed with SIGKILL therefore loses only the chunk being built (about ``chunk_size``
bytes of messages: some 2 s of samples at the default 256 KiB, a run writing about 130 kB of
JSON per simulated second), and the reader recovers everything before it.  The default is
larger than the 64 KiB of the message-by-message writer because each batch has a fixed cost
(a few hundred numpy calls): 256 KiB batches cost the loop a third less than 64 KiB ones.  Call ``flush()`` to close the current chunk early (e.g. at a
checkpoint); it costs a little compression ratio.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from sphere_track.log import schemas as sc
from sphere_track.log.chunks import ChunkedMcap
from sphere_track.log.columns import (
    Table,
    TableSpec,
    compile_template,
    message_frame_transform,
    message_pose,
    message_pose_in_frame,
    message_poses_in_frame,
    message_scalars,
    slot,
)

WORLD_FRAME = "world"
ROBOT_FRAME = "robot"

TOPIC_REFERENCE_PATH = "/reference/path"
TOPIC_ROBOT_POSE = "/robot/pose"
TOPIC_REFERENCE_POSE = "/reference/pose"
TOPIC_TF = "/tf"
TOPIC_PREDICTION = "/planner/prediction"
TOPIC_JOINTS = "/robot/joints"          # robot -> body -> shell / pendulum (FrameTransforms)
TOPIC_ROBOT_SCENE = "/robot/scene"      # shell, axle, pendulum (SceneUpdate, frame-locked)
TOPIC_TERRAIN_SCENE = "/terrain/scene"  # regions and tiles on the ground (SceneUpdate)
_now = time.monotonic  # the wall clock of ``sync`` (a name of its own, so a test can set it)
SYNC_PERIOD_S = 0.25  # wall time after which ``sync`` encodes the buffered rows even without sinks
CLOCK_METADATA = "clock"                # metadata record: epoch_ns of the run's start
SIM_TIME_FIELD = "sim_time_s"           # simulated time, beside the wall-clock stamp

ScalarValue = float | int | str | None


def _pick_compression() -> str:
    """zstd if importable (``zstandard`` is a dependency of ``mcap``), else lz4, else none."""
    try:
        import zstandard  # noqa: F401

        return "zstd"
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401

        return "lz4"
    except ImportError:
        return ""


def _num(value: Any) -> float | None:
    """Float for JSON, or None for NaN/inf (see module docstring)."""
    f = float(value)
    return f if math.isfinite(f) else None


def _scalar(value: Any) -> ScalarValue:
    """Normalise one scalar field (numpy scalars included) to a JSON-safe value.

    bools become 0/1 so Foxglove's Plot panel can plot them.
    """
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return int(bool(value))
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _num(value)
    raise TypeError(f"scalar field must be float, int, str or None, got {type(value).__name__}")


def _log_time_s(t_s: float) -> float:
    """``t_s`` as a float, checked: MCAP times are unsigned, so a negative, NaN or infinite time
    is a caller's bug."""
    t = float(t_s)
    if not 0.0 <= t < math.inf:  # also false for NaN
        raise ValueError(f"log time must be finite and >= 0, got {t_s!r}")
    return t


def _sim_ns(t_s: float) -> int:
    return round(_log_time_s(t_s) * 1e9)


class Sink(Protocol):
    """Where messages go besides the file (e.g. a live viewer). Channels are announced once, on
    first use; ``log`` gets the encoded JSON bytes and the log time in ns."""

    def add_channel(self, topic: str, schema_name: str, schema_data: bytes) -> Any: ...

    def log(self, channel: Any, data: bytes, log_time_ns: int) -> None: ...

    def close(self) -> None: ...


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _yaw_quat(phi: float) -> tuple[float | None, float | None]:
    # Rotation about +z by phi: (x, y, z, w) = (0, 0, sin(phi/2), cos(phi/2)); (qz, qw) here.
    half = 0.5 * float(phi)
    if not math.isfinite(half):
        # sin/cos of inf raise; an unknown heading is an unknown quaternion.
        return None, None
    return _num(math.sin(half)), _num(math.cos(half))


def _pose(x: float, y: float, phi: float) -> dict[str, Any]:
    return message_pose(_num(x), _num(y), *_yaw_quat(phi))


def _poses(poses_xyphi: np.ndarray) -> list[dict[str, Any]]:
    arr = np.asarray(poses_xyphi, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"poses must have shape (n, 3) [x, y, phi], got {arr.shape}")
    return [_pose(x, y, phi) for x, y, phi in arr.tolist()]


_SCENE_STAMP = {"sec": slot("sec"), "nsec": slot("nsec")}


class RunLogWriter:
    """Writes one run to an MCAP file; see the module docstring for the conventions."""

    def __init__(
        self,
        path: Path | str | None,
        *,
        chunk_size: int = 256 * 1024,
        epoch_ns: int | None = None,
        sinks: Sequence[Sink] = (),
    ) -> None:
        """``path`` None: no file, the sinks only. ``epoch_ns``: the run's wall-clock start
        (default: now)."""
        self.path = Path(path) if path is not None else None
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self._chunk_size = int(chunk_size)
        self._sinks = list(sinks)
        self._sink_channels: dict[int, list[Any]] = {}  # channel id -> one handle per sink
        self._fp: IO[bytes] | None = None
        self._file: ChunkedMcap | None = None
        if self.path is not None:
            from sphere_track import __version__

            self._fp = open(self.path, "wb")
            self._file = ChunkedMcap(self._fp, chunk_size=chunk_size, compression=_pick_compression(),
                                     library=f"sphere-track/{__version__}")
            # First record after the header, so a file cut short still has its clock.
            start = dt.datetime.fromtimestamp(self.epoch_ns / 1e9, tz=dt.timezone.utc)
            self._file.metadata(CLOCK_METADATA, {
                "epoch_ns": str(self.epoch_ns), "epoch_utc": start.isoformat(),
                "time_base": "log_time = epoch_ns + simulated time; sim_time_s fields hold the latter",
            })
        self._schema_ids: dict[str, int] = {}  # schema name -> id
        self._channel_ids: dict[str, int] = {}  # topic -> id
        self._sequence: dict[int, int] = {}  # channel id -> next sequence number
        self._tables: dict[TableSpec, Table] = {}
        # single messages since the last commit: channel id, log time, sequence, bytes
        self._loose: list[tuple[int, int, int, bytes]] = []
        self._buffered = 0  # bytes (estimated for rows) not yet handed to the file
        self._scene_templates: dict[tuple[str, int], tuple[Any, bytes, list[str]]] = {}
        self._last_commit = _now()
        self._closed = False

    def _ns(self, t_s: float) -> int:
        return self.epoch_ns + _sim_ns(t_s)

    @property
    def live_urls(self) -> list[str]:
        """Where the live sinks serve (their ``url``), for the user to connect to."""
        return [k.url for k in self._sinks if hasattr(k, "url")]

    # -- registration ------------------------------------------------------------------

    def _channel(self, topic: str, schema_name: str, schema: Callable[[], Mapping[str, Any]]) -> int:
        """Channel id for ``topic``, registering schema and channel on first use only (the schema
        is a factory, so the per-message path builds nothing)."""
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        data = sc.encode_schema(dict(schema()))
        if self._file is not None:
            sid = self._schema_ids.get(schema_name)
            if sid is None:
                sid = self._file.schema(schema_name, sc.SCHEMA_ENCODING, data)
                self._schema_ids[schema_name] = sid
            cid = self._file.channel(topic, sc.MESSAGE_ENCODING, sid)
        else:
            cid = len(self._channel_ids) + 1
        self._sink_channels[cid] = [k.add_channel(topic, schema_name, data) for k in self._sinks]
        self._channel_ids[topic] = cid
        self._sequence[cid] = 0
        return cid

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"run log {self.path} is closed")

    def _write(self, cid: int, t_ns: int, msg: dict[str, Any], topic: str) -> None:
        self._write_bytes(cid, t_ns, json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8"))

    def _write_bytes(self, cid: int, t_ns: int, data: bytes) -> None:
        self._check_open()
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        for sink, handle in zip(self._sinks, self._sink_channels[cid]):
            sink.log(handle, data, t_ns)
        self._loose.append((cid, t_ns, seq, data))
        self._buffered += len(data)
        if self._buffered >= self._chunk_size:
            self._commit()

    # -- rows: the high-rate path ------------------------------------------------------

    def row(self, table: TableSpec, t_s: float, *values: Any, texts: Sequence[str | None] = (),
            arrays: Sequence[np.ndarray] = ()) -> None:
        """One sample of ``table`` at simulated time ``t_s``: ``values`` are its numeric columns in
        order, as any mix of numbers and 1-D arrays that concatenate to them (e.g. the pose, the
        reference and the joints as three arrays); ``texts`` and ``arrays`` its text and pose-array
        columns.  Buffered; every view of the table gets one message per row (module docstring)."""
        self._check_open()
        t = _log_time_s(t_s)
        tb = self._tables.get(table)
        if tb is None:
            tb = self._open_table(table)
        tb.add(t, values, texts, arrays)
        self._buffered += tb.row_bytes
        if self._buffered >= self._chunk_size or tb.n == tb.capacity:
            self._commit()

    def _open_table(self, spec: TableSpec) -> Table:
        cids = [self._channel(v.topic, v.schema_name, v.schema) for v in spec.views]
        tb = self._tables[spec] = Table(spec, cids, self._chunk_size)
        return tb

    def sync(self) -> None:
        """The end of a planner period (the loop calls it): with sinks, every buffered row is
        sent to them now, so a live viewer lags by at most one period; without, the rows are
        encoded now only if the last batch is older than ``SYNC_PERIOD_S`` of wall time (a paced
        run: many small batches rather than one long one inside a control interval)."""
        if self._closed:
            return
        if self._sinks or _now() - self._last_commit > SYNC_PERIOD_S:
            self._commit()

    def _commit(self) -> None:
        """Encode the buffered rows, send them to the sinks, and hand them and the single
        messages to the file in log-time order."""
        cids, times, seqs, datas = [], [], [], []
        for tb in self._tables.values():
            if tb.n == 0:
                continue
            b = tb.take(self.epoch_ns)
            msgs = tb.encode(b)
            n_views = len(tb.channel_ids)
            ids = np.tile(tb.channel_ids, b.n)
            first = np.array([self._sequence[c] for c in tb.channel_ids.tolist()], dtype=np.int64)
            for c in tb.channel_ids.tolist():
                self._sequence[c] += b.n
            seq = (first[None, :] + np.arange(b.n)[:, None]).ravel()
            t_ns = np.repeat(b.t_ns, n_views)
            if self._sinks:
                for c, t, d in zip(ids.tolist(), t_ns.tolist(), msgs):
                    for sink, handle in zip(self._sinks, self._sink_channels[c]):
                        sink.log(handle, d, t)
            cids.append(ids)
            times.append(t_ns)
            seqs.append(seq)
            datas.extend(msgs)
        if self._loose:
            c, t, q, d = zip(*self._loose)
            cids.append(np.array(c, dtype=np.int64))
            times.append(np.array(t, dtype=np.int64))
            seqs.append(np.array(q, dtype=np.int64))
            datas.extend(d)
            self._loose = []
        self._buffered = 0
        self._last_commit = _now()
        if not datas:
            return
        cid = np.concatenate(cids)
        t_ns = np.concatenate(times)
        seq = np.concatenate(seqs)
        order = np.lexsort((cid, t_ns))  # log time, then channel (first written first); stable
        if self._file is not None:
            self._file.add(cid[order], t_ns[order], seq[order], [datas[i] for i in order.tolist()])

    # -- public API --------------------------------------------------------------------

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A named key/value record (e.g. "run": config YAML, git commit, versions).

        Non-string values are converted with ``str`` because MCAP metadata is str->str.
        """
        self._check_open()
        if self._file is not None:
            self._file.metadata(name, {str(k): str(v) for k, v in data.items()})

    def reference_path(self, t_s: float, poses_xyphi: np.ndarray) -> None:
        """The whole reference path on /reference/path (meant to be written once)."""
        self._poses_in_frame(TOPIC_REFERENCE_PATH, t_s, poses_xyphi)

    def prediction(self, t_s: float, poses_xyphi: np.ndarray) -> None:
        """The planner's predicted poses over its horizon on /planner/prediction."""
        self._poses_in_frame(TOPIC_PREDICTION, t_s, poses_xyphi)

    def robot_pose(self, t_s: float, x: float, y: float, phi: float) -> None:
        self._pose_in_frame(TOPIC_ROBOT_POSE, t_s, x, y, phi)

    def reference_pose(self, t_s: float, x: float, y: float, phi: float) -> None:
        self._pose_in_frame(TOPIC_REFERENCE_POSE, t_s, x, y, phi)

    def transform(self, t_s: float, x: float, y: float, phi: float) -> None:
        """world -> robot transform on /tf, so Foxglove's 3D panel can follow the robot."""
        cid = self._channel(TOPIC_TF, sc.FRAME_TRANSFORM, sc.frame_transform_schema)
        t_ns = self._ns(t_s)
        self._write(cid, t_ns, message_frame_transform(_stamp(t_ns), WORLD_FRAME, ROBOT_FRAME, _num(x), _num(y),
                                                       *_yaw_quat(phi)), TOPIC_TF)

    def joints(self, t_s: float, R: float, q: Sequence[float]) -> None:
        """robot → body → shell / pendulum on /robot/joints from the joints q = [θ, α, q_r, β]
        (see ``sphere_track.log.scene`` for the frames)."""
        from sphere_track.log.scene import joint_transforms

        cid = self._channel(TOPIC_JOINTS, sc.FRAME_TRANSFORMS, sc.frame_transforms_schema)
        t_ns = self._ns(t_s)
        theta, alpha, q_r, beta = (_num(v) or 0.0 for v in q)
        self._write(cid, t_ns, {"transforms": joint_transforms(_stamp(t_ns), R, theta, alpha, q_r, beta)},
                    TOPIC_JOINTS)

    def scene(self, topic: str, t_s: float,
              build: Callable[[dict[str, int]], dict[str, Any]] | Mapping[str, Any]) -> None:
        """A ``foxglove.SceneUpdate`` on ``topic``: ``build(stamp)`` returns the message (see
        ``sphere_track.log.scene``), or ``build`` is the update itself, sent again and again
        (e.g. the robot's shapes): then every entity gets the message's stamp, and the update is
        encoded once, the stamps filled into its bytes at each send."""
        cid = self._channel(topic, sc.SCENE_UPDATE, sc.scene_update_schema)
        t_ns = self._ns(t_s)
        if callable(build):
            self._write(cid, t_ns, build(_stamp(t_ns)), topic)
            return
        key = (topic, id(build))
        cached = self._scene_templates.get(key)
        if cached is None or cached[0] is not build:
            stamped = {**build, "entities": [{**e, "timestamp": _SCENE_STAMP} for e in build["entities"]]}
            template, names = compile_template(stamped)
            cached = self._scene_templates[key] = (build, template, names)
        _, template, names = cached
        sec, nsec = divmod(t_ns, 1_000_000_000)
        parts = {"sec": b"%d" % sec, "nsec": b"%d" % nsec}
        self._write_bytes(cid, t_ns, template % tuple(parts[n] for n in names))

    def scalars(
        self,
        topic: str,
        t_s: float,
        fields: Mapping[str, ScalarValue],
        *,
        schema_name: str | None = None,
    ) -> None:
        """A flat message of numeric (or string) fields on ``topic``.

        The schema is built from the first message on the topic; its name comes from
        ``schemas.SCALAR_SCHEMA_NAMES`` unless ``schema_name`` is given.  The field names
        ``timestamp``, ``sim_time_s`` and ``t_s`` (the time column ``read_run`` gives every topic)
        are reserved.
        """
        reserved = [k for k in ("timestamp", SIM_TIME_FIELD, "t_s") if k in fields]
        if reserved:
            raise ValueError(f"'{reserved[0]}' is reserved in scalar messages (timestamp, {SIM_TIME_FIELD}, t_s)")
        clean = {str(k): _scalar(v) for k, v in fields.items()}
        clean[SIM_TIME_FIELD] = _num(t_s)
        if topic not in self._channel_ids:
            name = schema_name or sc.scalar_schema_name(topic)
            self._channel(topic, name, lambda: sc.scalar_schema(name, clean))
        cid = self._channel_ids[topic]
        t_ns = self._ns(t_s)
        self._write(cid, t_ns, message_scalars(_stamp(t_ns), clean), topic)

    def flush(self) -> None:
        """Close the current chunk and hand it to the OS (survives a process kill)."""
        if not self._closed:
            self._commit()
            if self._file is not None:
                self._file.flush()

    def close(self) -> None:
        """Write the last chunk, the summary (statistics, indexes) and the footer."""
        if self._closed:
            return
        try:
            self._commit()
        finally:
            self._closed = True
            try:
                if self._file is not None:
                    self._file.finish()
            finally:
                if self._fp is not None:
                    self._fp.close()
                for sink in self._sinks:
                    sink.close()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- helpers -----------------------------------------------------------------------

    def _pose_in_frame(self, topic: str, t_s: float, x: float, y: float, phi: float) -> None:
        cid = self._channel(topic, sc.POSE_IN_FRAME, sc.pose_in_frame_schema)
        t_ns = self._ns(t_s)
        self._write(cid, t_ns, message_pose_in_frame(_stamp(t_ns), WORLD_FRAME, _num(x), _num(y), *_yaw_quat(phi)),
                    topic)

    def _poses_in_frame(self, topic: str, t_s: float, poses_xyphi: np.ndarray) -> None:
        cid = self._channel(topic, sc.POSES_IN_FRAME, sc.poses_in_frame_schema)
        t_ns = self._ns(t_s)
        self._write(cid, t_ns, message_poses_in_frame(_stamp(t_ns), WORLD_FRAME, _poses(poses_xyphi)), topic)
