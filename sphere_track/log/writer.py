"""MCAP run-log writer, and the one logging path that also feeds a live viewer.

Every message is JSON (``message_encoding="json"``, ``schema_encoding="jsonschema"``) so
Foxglove opens the file without any setup.  Each message is encoded once and handed to the file
and to every sink (``sinks=``; e.g. ``sphere_track.log.live.LiveSink``, Foxglove's WebSocket
protocol), so what a live viewer sees is byte for byte what the file holds.

Times: the run's wall-clock start is the epoch.  A sample at simulated time ``t_s`` gets
``log_time = publish_time = epoch_ns + round(t_s * 1e9)`` and the same value in its
``timestamp`` field, so Foxglove shows the date and hour the run was made; the simulated time
is kept beside it: in the ``clock`` metadata record (``epoch_ns``: subtract it from a log time)
and as the ``sim_time_s`` field of every scalar message.  ``read_run`` gives ``t_s`` back.
Logs written before the clock record existed have an epoch of 0 (times started at 1970).

Non-finite floats: JSON has no literal for NaN or +/-inf, and Python's default
``json.dumps`` would emit the invalid tokens ``NaN``/``Infinity``.  Every float is
therefore passed through ``_num`` which writes NaN, +inf and -inf all as ``null``; the
reader turns ``null`` in a numeric column back into NaN (the sign of an infinity is
not kept).  ``json.dumps(..., allow_nan=False)`` guards against anything slipping past.

Crash safety: the ``mcap`` writer keeps the current chunk in memory and writes it when
it exceeds ``chunk_size`` bytes.  We flush our file object after every message so each
completed chunk reaches the OS at once; a process killed with SIGKILL then loses only
the chunk still being built (at most ``chunk_size`` bytes of messages), and the reader
recovers everything before it.  Call ``flush()`` to close the current chunk early (e.g.
at a checkpoint); it costs a little compression ratio.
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
from mcap.writer import CompressionType, Writer

from sphere_track.log import schemas as sc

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
CLOCK_METADATA = "clock"                # metadata record: epoch_ns of the run's start
SIM_TIME_FIELD = "sim_time_s"           # simulated time, beside the wall-clock stamp

ScalarValue = float | int | str | None


def _pick_compression() -> CompressionType:
    """zstd if importable (``zstandard`` is a dependency of ``mcap``), else lz4, else none."""
    try:
        import zstandard  # noqa: F401

        return CompressionType.ZSTD
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401

        return CompressionType.LZ4
    except ImportError:
        return CompressionType.NONE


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


def _sim_ns(t_s: float) -> int:
    t = float(t_s)
    if not math.isfinite(t) or t < 0:
        # MCAP times are unsigned; a negative or NaN time is a caller bug.
        raise ValueError(f"log time must be finite and >= 0, got {t_s!r}")
    return round(t * 1e9)


class Sink(Protocol):
    """Where messages go besides the file (e.g. a live viewer). Channels are announced once, on
    first use; ``log`` gets the encoded JSON bytes and the log time in ns."""

    def add_channel(self, topic: str, schema_name: str, schema_data: bytes) -> Any: ...

    def log(self, channel: Any, data: bytes, log_time_ns: int) -> None: ...

    def close(self) -> None: ...


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _yaw_quat(phi: float) -> dict[str, float | None]:
    # Rotation about +z by phi: (x, y, z, w) = (0, 0, sin(phi/2), cos(phi/2)).
    half = 0.5 * float(phi)
    if not math.isfinite(half):
        # sin/cos of inf raise; an unknown heading is an unknown quaternion.
        return {"x": 0.0, "y": 0.0, "z": None, "w": None}
    return {"x": 0.0, "y": 0.0, "z": _num(math.sin(half)), "w": _num(math.cos(half))}


def _pose(x: float, y: float, phi: float) -> dict[str, Any]:
    return {
        "position": {"x": _num(x), "y": _num(y), "z": 0.0},
        "orientation": _yaw_quat(phi),
    }


def _poses(poses_xyphi: np.ndarray) -> list[dict[str, Any]]:
    arr = np.asarray(poses_xyphi, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"poses must have shape (n, 3) [x, y, phi], got {arr.shape}")
    return [_pose(x, y, phi) for x, y, phi in arr.tolist()]


class RunLogWriter:
    """Writes one run to an MCAP file; see the module docstring for the conventions."""

    def __init__(
        self,
        path: Path | str | None,
        *,
        chunk_size: int = 64 * 1024,
        epoch_ns: int | None = None,
        sinks: Sequence[Sink] = (),
    ) -> None:
        """``path`` None: no file, the sinks only. ``epoch_ns``: the run's wall-clock start
        (default: now)."""
        self.path = Path(path) if path is not None else None
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self._sinks = list(sinks)
        self._sink_channels: dict[str, list[Any]] = {}  # topic -> one handle per sink
        self._fp: IO[bytes] | None = None
        self._writer: Writer | None = None
        if self.path is not None:
            self._fp = open(self.path, "wb")
            self._writer = Writer(
                self._fp,
                chunk_size=chunk_size,
                compression=_pick_compression(),
                # Data-section CRC lets a full linear read verify the whole file.
                enable_data_crcs=True,
            )
            from sphere_track import __version__

            self._writer.start(profile="", library=f"sphere-track/{__version__}")
            # First record after the header, so a file cut short still has its clock.
            start = dt.datetime.fromtimestamp(self.epoch_ns / 1e9, tz=dt.timezone.utc)
            self._writer.add_metadata(CLOCK_METADATA, {
                "epoch_ns": str(self.epoch_ns), "epoch_utc": start.isoformat(),
                "time_base": "log_time = epoch_ns + simulated time; sim_time_s fields hold the latter",
            })
            self._fp.flush()
        self._schema_ids: dict[str, int] = {}  # schema name -> id
        self._channel_ids: dict[str, int] = {}  # topic -> id
        self._sequence: dict[int, int] = {}  # channel id -> next sequence number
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
        if self._writer is not None:
            sid = self._schema_ids.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(name=schema_name, encoding=sc.SCHEMA_ENCODING, data=data)
                self._schema_ids[schema_name] = sid
            cid = self._writer.register_channel(
                topic=topic, message_encoding=sc.MESSAGE_ENCODING, schema_id=sid
            )
        else:
            cid = len(self._channel_ids) + 1
        self._sink_channels[topic] = [k.add_channel(topic, schema_name, data) for k in self._sinks]
        self._channel_ids[topic] = cid
        self._sequence[cid] = 0
        return cid

    def _write(self, cid: int, t_ns: int, msg: dict[str, Any], topic: str) -> None:
        if self._closed:
            raise ValueError(f"run log {self.path} is closed")
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8")
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        if self._writer is not None:
            self._writer.add_message(
                channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data, sequence=seq
            )
            # Cheap when nothing is buffered; pushes a just-finished chunk to the OS.
            self._fp.flush()
        for sink, handle in zip(self._sinks, self._sink_channels[topic]):
            sink.log(handle, data, t_ns)

    # -- public API --------------------------------------------------------------------

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A named key/value record (e.g. "run": config YAML, git commit, versions).

        Non-string values are converted with ``str`` because MCAP metadata is str->str.
        """
        if self._closed:
            raise ValueError(f"run log {self.path} is closed")
        if self._writer is not None:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
            self._fp.flush()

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
        self._write(
            cid,
            t_ns,
            {
                "timestamp": _stamp(t_ns),
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": ROBOT_FRAME,
                "translation": {"x": _num(x), "y": _num(y), "z": 0.0},
                "rotation": _yaw_quat(phi),
            },
            TOPIC_TF,
        )

    def joints(self, t_s: float, R: float, q: Sequence[float]) -> None:
        """robot → body → shell / pendulum on /robot/joints from the joints q = [θ, α, q_r, β]
        (see ``sphere_track.log.scene`` for the frames)."""
        from sphere_track.log.scene import joint_transforms

        cid = self._channel(TOPIC_JOINTS, sc.FRAME_TRANSFORMS, sc.frame_transforms_schema)
        t_ns = self._ns(t_s)
        theta, alpha, q_r, beta = (_num(v) or 0.0 for v in q)
        self._write(cid, t_ns, {"transforms": joint_transforms(_stamp(t_ns), R, theta, alpha, q_r, beta)},
                    TOPIC_JOINTS)

    def scene(self, topic: str, t_s: float, build: Callable[[dict[str, int]], dict[str, Any]]) -> None:
        """A ``foxglove.SceneUpdate`` on ``topic``; ``build(stamp)`` returns the message (see
        ``sphere_track.log.scene``)."""
        cid = self._channel(topic, sc.SCENE_UPDATE, sc.scene_update_schema)
        t_ns = self._ns(t_s)
        self._write(cid, t_ns, build(_stamp(t_ns)), topic)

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
        ``schemas.SCALAR_SCHEMA_NAMES`` unless ``schema_name`` is given.  The field name
        ``timestamp`` is reserved.
        """
        if "timestamp" in fields or SIM_TIME_FIELD in fields:
            raise ValueError(f"'timestamp' and '{SIM_TIME_FIELD}' are reserved in scalar messages")
        clean = {str(k): _scalar(v) for k, v in fields.items()}
        clean[SIM_TIME_FIELD] = _num(t_s)
        if topic not in self._channel_ids:
            name = schema_name or sc.scalar_schema_name(topic)
            self._channel(topic, name, lambda: sc.scalar_schema(name, clean))
        cid = self._channel_ids[topic]
        t_ns = self._ns(t_s)
        self._write(cid, t_ns, {"timestamp": _stamp(t_ns), **clean}, topic)

    def flush(self) -> None:
        """Close the current chunk and hand it to the OS (survives a process kill)."""
        if not self._closed and self._writer is not None:
            self._writer.flush()
            self._fp.flush()

    def close(self) -> None:
        """Write the last chunk, the summary (statistics, indexes) and the footer."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._writer is not None:
                self._writer.finish()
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
        self._write(
            cid,
            t_ns,
            {"timestamp": _stamp(t_ns), "frame_id": WORLD_FRAME, "pose": _pose(x, y, phi)},
            topic,
        )

    def _poses_in_frame(self, topic: str, t_s: float, poses_xyphi: np.ndarray) -> None:
        cid = self._channel(topic, sc.POSES_IN_FRAME, sc.poses_in_frame_schema)
        t_ns = self._ns(t_s)
        self._write(
            cid,
            t_ns,
            {"timestamp": _stamp(t_ns), "frame_id": WORLD_FRAME, "poses": _poses(poses_xyphi)},
            topic,
        )

