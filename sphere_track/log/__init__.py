"""Run logging: every run is one MCAP file that Foxglove opens with no setup.

``RunLogWriter`` writes it, ``read_run`` reads it back into pandas DataFrames (one per
topic).  Reports are built from these files, not from in-memory state.
"""

from sphere_track.log.reader import RunLog, explode_poses, read_run, yaw_from_quaternion
from sphere_track.log.writer import (
    TOPIC_PREDICTION,
    TOPIC_REFERENCE_PATH,
    TOPIC_REFERENCE_POSE,
    TOPIC_ROBOT_POSE,
    TOPIC_TF,
    RunLogWriter,
)

__all__ = [
    "RunLog",
    "RunLogWriter",
    "TOPIC_PREDICTION",
    "TOPIC_REFERENCE_PATH",
    "TOPIC_REFERENCE_POSE",
    "TOPIC_ROBOT_POSE",
    "TOPIC_TF",
    "explode_poses",
    "read_run",
    "yaw_from_quaternion",
]
