"""MCAP run-log writer.

Every message is JSON (``message_encoding="json"``, ``schema_encoding="jsonschema"``) so
Foxglove opens the file without any setup.  Times are simulation time: a sample at
``t_s`` seconds gets ``log_time = publish_time = round(t_s * 1e9)`` ns and the same value
in its ``timestamp`` field.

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

import json
import math
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Callable, Mapping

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


def _ns(t_s: float) -> int:
    t = float(t_s)
    if not math.isfinite(t) or t < 0:
        # MCAP times are unsigned; a negative or NaN time is a caller bug.
        raise ValueError(f"log time must be finite and >= 0, got {t_s!r}")
    return round(t * 1e9)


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

    def __init__(self, path: Path | str, *, chunk_size: int = 64 * 1024) -> None:
        self.path = Path(path)
        self._fp: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(
            self._fp,
            chunk_size=chunk_size,
            compression=_pick_compression(),
            # Data-section CRC lets a full linear read verify the whole file.
            enable_data_crcs=True,
        )
        from sphere_track import __version__

        self._writer.start(profile="", library=f"sphere-track/{__version__}")
        self._fp.flush()
        self._schema_ids: dict[str, int] = {}  # schema name -> id
        self._channel_ids: dict[str, int] = {}  # topic -> id
        self._sequence: dict[int, int] = {}  # channel id -> next sequence number
        self._closed = False

    # -- registration ------------------------------------------------------------------

    def _channel(self, topic: str, schema_name: str, schema: Callable[[], Mapping[str, Any]]) -> int:
        """Channel id for ``topic``, registering schema and channel on first use only (the schema
        is a factory, so the per-message path builds nothing)."""
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        schema = schema()
        sid = self._schema_ids.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema_name, encoding=sc.SCHEMA_ENCODING, data=sc.encode_schema(dict(schema))
            )
            self._schema_ids[schema_name] = sid
        cid = self._writer.register_channel(
            topic=topic, message_encoding=sc.MESSAGE_ENCODING, schema_id=sid
        )
        self._channel_ids[topic] = cid
        self._sequence[cid] = 0
        return cid

    def _write(self, cid: int, t_ns: int, msg: dict[str, Any]) -> None:
        if self._closed:
            raise ValueError(f"run log {self.path} is closed")
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8")
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data, sequence=seq
        )
        # Cheap when nothing is buffered; pushes a just-finished chunk to the OS.
        self._fp.flush()

    # -- public API --------------------------------------------------------------------

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A named key/value record (e.g. "run": config YAML, git commit, versions).

        Non-string values are converted with ``str`` because MCAP metadata is str->str.
        """
        if self._closed:
            raise ValueError(f"run log {self.path} is closed")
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
        t_ns = _ns(t_s)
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
        )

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
        if "timestamp" in fields:
            raise ValueError("'timestamp' is reserved in scalar messages")
        clean = {str(k): _scalar(v) for k, v in fields.items()}
        if topic not in self._channel_ids:
            name = schema_name or sc.scalar_schema_name(topic)
            self._channel(topic, name, lambda: sc.scalar_schema(name, clean))
        cid = self._channel_ids[topic]
        t_ns = _ns(t_s)
        self._write(cid, t_ns, {"timestamp": _stamp(t_ns), **clean})

    def flush(self) -> None:
        """Close the current chunk and hand it to the OS (survives a process kill)."""
        if not self._closed:
            self._writer.flush()
            self._fp.flush()

    def close(self) -> None:
        """Write the last chunk, the summary (statistics, indexes) and the footer."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._fp.close()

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
        t_ns = _ns(t_s)
        self._write(
            cid,
            t_ns,
            {"timestamp": _stamp(t_ns), "frame_id": WORLD_FRAME, "pose": _pose(x, y, phi)},
        )

    def _poses_in_frame(self, topic: str, t_s: float, poses_xyphi: np.ndarray) -> None:
        cid = self._channel(topic, sc.POSES_IN_FRAME, sc.poses_in_frame_schema)
        t_ns = _ns(t_s)
        self._write(
            cid,
            t_ns,
            {"timestamp": _stamp(t_ns), "frame_id": WORLD_FRAME, "poses": _poses(poses_xyphi)},
        )

