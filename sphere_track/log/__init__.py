"""Run logging: every run is one MCAP file that Foxglove opens with no setup.

``RunLogWriter`` writes it (and, given sinks, feeds a live viewer the same messages:
``log.live.LiveSink``), ``read_run`` reads it back into pandas DataFrames (one per topic).
The closed loop logs rows (``log.loop_topics``): buffered in numpy columns and encoded a batch
at a time (``log.columns``), written a chunk at a time (``log.chunks``).
``log.scene`` builds the 3D view's shapes, ``log.layout`` holds the shipped Foxglove layout.
Reports are built from these files, not from in-memory state.
"""

from sphere_track.log.writer import (
    TOPIC_JOINTS,
    TOPIC_PREDICTION,
    TOPIC_REFERENCE_PATH,
    TOPIC_REFERENCE_POSE,
    TOPIC_ROBOT_POSE,
    TOPIC_ROBOT_SCENE,
    TOPIC_TERRAIN_SCENE,
    TOPIC_TF,
    RunLogWriter,
)

_READER = ("RunLog", "explode_poses", "read_run", "yaw_from_quaternion")


def __getattr__(name: str):
    """The reader's names on first use: it imports pandas (~0.25 s), which a run that only
    writes its log never needs."""
    if name in _READER:
        from sphere_track.log import reader

        return getattr(reader, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "RunLog",
    "RunLogWriter",
    "TOPIC_JOINTS",
    "TOPIC_PREDICTION",
    "TOPIC_REFERENCE_PATH",
    "TOPIC_REFERENCE_POSE",
    "TOPIC_ROBOT_POSE",
    "TOPIC_ROBOT_SCENE",
    "TOPIC_TERRAIN_SCENE",
    "TOPIC_TF",
    "explode_poses",
    "read_run",
    "yaw_from_quaternion",
]
