"""MCAP run-log reader: one pandas DataFrame per topic.

Layout of the frames (all sorted by ``t_s``, stable, index 0..n-1):

* every topic: ``t_s`` (float seconds of simulated time: the message log time less the run's
  wall-clock epoch from the ``clock`` metadata record; logs without that record have epoch 0);
* ``foxglove.PoseInFrame`` and ``foxglove.FrameTransform``: ``x``, ``y``, ``phi``; ``phi``
  is the yaw recovered from the quaternion, wrapped to [-pi, pi];
* ``foxglove.PosesInFrame``: ``poses``, one ``(n, 3)`` float array ``[x, y, phi]`` per
  message (use ``explode_poses`` for a long-format frame);
* ``foxglove.SceneUpdate``: ``entities`` (how many); ``foxglove.FrameTransforms``:
  ``transforms`` (how many) — the 3D view's material, not data a report reads;
* anything else (the scalar series): one column per field except ``timestamp`` and
  ``sim_time_s`` (which ``t_s`` already is).  ``null``
  becomes NaN in numeric columns (the writer stores NaN/inf as null).

A file closed properly is read through its summary: each chunk the chunk indexes list is
decompressed (CRC checked) and its records walked with ``struct``, a ``Message`` made only for a
channel asked for and its JSON decoded by orjson.  The mcap package's ``iter_messages`` turns
every record of every chunk into a Python object and merges the chunks through a heap in log-time
order; on a run log that was two thirds of a read, spent mostly on topics nobody asked for.
Messages are taken in file order here and each frame is sorted by time (stable), and mcap's
log-time order breaks ties by file position, so the frames are the same
(tests/test_paper_pool.py compares them on real runs).

Files cut short (process killed before ``close``) have no summary or footer.  The summary read
then fails (as does anything it does not expect: an unknown compression, a bad CRC, a record
running past its chunk), and we re-read the file linearly, keeping every record up to the
first unreadable one.  A chunk is decoded only once it has been read whole and its CRC
checks out, so the result is exactly the messages of the complete chunks.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import orjson
import pandas as pd
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from sphere_track.log import schemas as sc
from sphere_track.numbers import is_number


CLOCK_METADATA = "clock"
SIM_TIME_FIELD = "sim_time_s"


@dataclass
class RunLog:
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # every record but "clock"
    topics: dict[str, pd.DataFrame] = field(default_factory=dict)
    # False when the file had no valid summary/footer (run killed) and was recovered.
    complete_file: bool = True
    # Wall-clock start of the run (ns since the Unix epoch); 0 for logs older than the clock record.
    epoch_ns: int = 0


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about +z) of a quaternion, in [-pi, pi]; NaN if any part is null."""
    if x is None or y is None or z is None or w is None:
        return math.nan
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _f(value: Any) -> float:
    return math.nan if value is None else float(value)


def _xyphi(position: dict[str, Any], q: dict[str, Any]) -> tuple[float, float, float]:
    phi = yaw_from_quaternion(q.get("x", 0.0), q.get("y", 0.0), q.get("z"), q.get("w"))
    return _f(position.get("x")), _f(position.get("y")), phi


def _row(schema_name: str, msg: dict[str, Any]) -> dict[str, Any]:
    """Flatten one decoded message to a row (without ``t_s``)."""
    if schema_name == sc.POSE_IN_FRAME:
        pose = msg.get("pose", {})
        x, y, phi = _xyphi(pose.get("position", {}), pose.get("orientation", {}))
        return {"x": x, "y": y, "phi": phi}
    if schema_name == sc.FRAME_TRANSFORM:
        x, y, phi = _xyphi(msg.get("translation", {}), msg.get("rotation", {}))
        return {"x": x, "y": y, "phi": phi}
    if schema_name == sc.POSES_IN_FRAME:
        rows = [
            _xyphi(p.get("position", {}), p.get("orientation", {})) for p in msg.get("poses", [])
        ]
        return {"poses": np.array(rows, dtype=float).reshape(len(rows), 3)}
    if schema_name == sc.SCENE_UPDATE:
        return {"entities": len(msg.get("entities", []))}
    if schema_name == sc.FRAME_TRANSFORMS:
        return {"transforms": len(msg.get("transforms", []))}
    return {k: v for k, v in msg.items() if k not in ("timestamp", SIM_TIME_FIELD)}


def _numeric_where_possible(df: pd.DataFrame) -> pd.DataFrame:
    """Make object columns holding only numbers/None numeric (None -> NaN)."""
    for col in df.columns:
        s = df[col]
        if s.dtype != object or col == "poses":
            continue
        vals = [v for v in s if v is not None and not (isinstance(v, float) and math.isnan(v))]
        if all(is_number(v) for v in vals):
            df[col] = pd.to_numeric(s.where(s.notna(), np.nan), errors="coerce").astype(float)
    return df


def _frames(rows: dict[str, list[dict[str, Any]]]) -> dict[str, pd.DataFrame]:
    out: dict[str, pd.DataFrame] = {}
    for topic, recs in rows.items():
        df = pd.DataFrame.from_records(recs)
        df = _numeric_where_possible(df)
        df = df.sort_values("t_s", kind="stable").reset_index(drop=True)
        out[topic] = df
    return out


def _decode(message: Message) -> dict[str, Any]:
    """The message's JSON. orjson gives the same values (both parse a number to the nearest
    double) in a fifth of the time; a NaN spelt out, which only the json module accepts (this
    writer stores null), goes to the json module."""
    try:
        return orjson.loads(message.data)
    except orjson.JSONDecodeError:
        return json.loads(message.data)


class _Collector:
    """Accumulates rows per topic and metadata from either read path."""

    def __init__(self, topics: Iterable[str] | None = None) -> None:
        self.topics = None if topics is None else set(topics)  # None: every topic
        self.rows: dict[str, list[dict[str, Any]]] = {}
        self.times: dict[str, list[int]] = {}  # log times (ns), one per row
        self.metadata: dict[str, dict[str, str]] = {}
        self.epoch_ns = 0
        self.n_messages = 0

    def message(self, schema: Schema | None, channel: Channel, message: Message) -> None:
        if channel.message_encoding != sc.MESSAGE_ENCODING:
            return  # not ours; skip rather than fail the whole run
        if self.topics is not None and channel.topic not in self.topics:
            return
        # the log time beside the row, not in it: a field may be called anything (t_ns too)
        self.rows.setdefault(channel.topic, []).append(_row(schema.name if schema else "", _decode(message)))
        self.times.setdefault(channel.topic, []).append(message.log_time)  # made relative once the clock is known
        self.n_messages += 1

    def meta(self, record: Metadata) -> None:
        if record.name == CLOCK_METADATA:
            try:
                self.epoch_ns = int(record.metadata.get("epoch_ns", "0"))
            except ValueError:
                self.epoch_ns = 0
            return
        self.metadata[record.name] = dict(record.metadata)

    def result(self, complete: bool) -> RunLog:
        for topic, recs in self.rows.items():
            for i, (row, t_ns) in enumerate(zip(recs, self.times[topic])):
                # integer ns first, one float conversion after: no precision lost to the epoch.
                # The time is t_s whatever the message holds (the writer reserves the name).
                row.pop("t_s", None)
                recs[i] = {"t_s": (t_ns - self.epoch_ns) * 1e-9, **row}
        return RunLog(metadata=self.metadata, topics=_frames(self.rows), complete_file=complete,
                      epoch_ns=self.epoch_ns)


_MESSAGE_OP, _CHUNK_OP = 0x05, 0x06  # MCAP opcodes (mcap.opcode.Opcode)
_RECORD_HEAD = struct.Struct("<BQ")        # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")     # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQII")    # opcode, length, start, end, uncompressed size, crc, len(compression)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(data, size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"chunk compression {compression!r}")


def _chunk_records(f: Any, offset: int, length: int) -> bytes:
    """The decompressed records of the chunk record at ``offset`` (``length`` bytes long), its
    CRC checked."""
    f.seek(offset)
    raw = f.read(length)
    if len(raw) < _CHUNK_HEAD.size:
        raise ValueError("short chunk")
    op, _, _, _, size, crc, n_comp = _CHUNK_HEAD.unpack_from(raw, 0)
    if op != _CHUNK_OP:
        raise ValueError("chunk index points at no chunk")
    at = _CHUNK_HEAD.size
    compression = raw[at:at + n_comp].decode("utf-8")
    at += n_comp
    (n_data,) = struct.unpack_from("<Q", raw, at)
    at += 8
    data = _decompress(compression, raw[at:at + n_data], size)
    if len(data) != size or (crc != 0 and zlib.crc32(data) != crc):
        raise ValueError("chunk CRC or size mismatch")
    return data


def _read_indexed(path: Path, topics: Iterable[str] | None) -> RunLog:
    """Fast path for files closed properly: the summary's chunk indexes, each chunk's messages
    of the wanted channels only (module docstring)."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()  # raises on a missing/garbled footer
        if summary is None:
            raise ValueError("no summary")
        col = _Collector(topics)
        wanted = {cid: ch for cid, ch in summary.channels.items() if col.topics is None or ch.topic in col.topics}
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):  # file order
            if ci.message_index_offsets and not any(cid in wanted for cid in ci.message_index_offsets):
                continue  # the chunk index lists its channels: none of ours
            data = _chunk_records(f, ci.chunk_start_offset, ci.chunk_length)
            at, end = 0, len(data)
            while at < end:
                op, length = _RECORD_HEAD.unpack_from(data, at)
                body = at + _RECORD_HEAD.size
                at = body + length
                if at > end:
                    raise ValueError("record past its chunk")
                if op != _MESSAGE_OP:
                    continue  # schemas and channels: the summary has them all
                cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
                channel = wanted.get(cid)
                if channel is None:
                    continue
                col.message(summary.schemas.get(channel.schema_id), channel,
                            Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=publish_time,
                                    data=data[body + _MESSAGE_HEAD.size:at]))
        for record in reader.iter_metadata():
            col.meta(record)
    return col.result(complete=True)


def _records_until_error(f: Any) -> Iterator[Any]:
    """Records of a linear read, stopping quietly at the first unreadable byte.

    A truncated file ends in the middle of some record; depending on where the cut
    falls the mcap library raises EndOfFile, struct.error, a decompression error or a
    CRC error.  All mean the same thing here: nothing after this point is usable.
    """
    it = StreamReader(f, validate_crcs=True).records
    while True:
        try:
            record = next(it)
        except StopIteration:
            return
        except Exception:  # noqa: BLE001 - any decode failure marks the end of good data
            return
        yield record


def _read_linear(path: Path, topics: Iterable[str] | None) -> RunLog:
    col = _Collector(topics)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        for record in _records_until_error(f):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                col.meta(record)
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                col.message(schemas.get(channel.schema_id), channel, record)
    if col.n_messages == 0 and not col.metadata:
        raise ValueError(f"{path}: not a readable MCAP run log (no messages or metadata recovered)")
    return col.result(complete=False)


def read_run(path: Path | str, topics: Iterable[str] | None = None) -> RunLog:
    """Read a run log; recovers the complete chunks of a file that was cut short. ``topics``:
    decode only these (every metadata record is read either way); their frames are the ones a
    full read gives."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(path)
    try:
        return _read_indexed(path, topics)
    except Exception:  # noqa: BLE001 - any failure here means "not a complete file"
        return _read_linear(path, topics)


def explode_poses(df: pd.DataFrame) -> pd.DataFrame:
    """Long format of a PosesInFrame frame: columns ``t_s``, ``k`` (index in list), x, y, phi."""
    parts = []
    for t_s, poses in zip(df["t_s"], df["poses"]):
        n = len(poses)
        parts.append(
            pd.DataFrame(
                {"t_s": np.full(n, t_s), "k": np.arange(n), "x": poses[:, 0], "y": poses[:, 1],
                 "phi": poses[:, 2]}
            )
        )
    if not parts:
        return pd.DataFrame(columns=["t_s", "k", "x", "y", "phi"])
    return pd.concat(parts, ignore_index=True)
