"""Reading only what a report uses from a run's log: five of its fourteen topics.

A run.mcap holds six 50 Hz topics, four 10 Hz ones and the 3D scenes; the report's series
(``report.series.run_series``) need the robot and reference poses, the planner's estimate and
solver records, and the reference path.  ``sphere_track.log.read_run`` decodes every message in
log-time order (a heap merge across chunks) and makes a frame per topic; here the messages of the
five topics are decoded in file order and each frame is sorted by time afterwards, stable, which is
the same order for every topic (ties keep the order they were written in, as the heap merge keeps
them).  The frames are those ``read_run`` gives for these topics (tests/test_report.py compares
them on a real run); for the whole report that is about a third of the reading time.

Only a file closed properly is read this way (its summary present and every chunk's CRC right);
anything else, a run killed mid-write above all, goes to ``read_run``, which recovers the complete
chunks of a cut file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sphere_track.log import RunLog, read_run, yaw_from_quaternion
from sphere_track.log import schemas as sc
from sphere_track.report.series import POSE, REFERENCE, SOLVER, UNCERTAINTY

REFERENCE_PATH = "/reference/path"
REPORT_TOPICS = (POSE, REFERENCE, UNCERTAINTY, SOLVER, REFERENCE_PATH)
CLOCK_METADATA = "clock"   # the run's wall-clock epoch (log/reader.py's record of that name)
_SKIP_FIELDS = ("timestamp", "sim_time_s")  # t_s is the log time; these repeat it


def _f(value: Any) -> float:
    return math.nan if value is None else float(value)


def _pose(p: dict) -> tuple[float, float, float]:
    pos, q = p.get("position", {}), p.get("orientation", {})
    return _f(pos.get("x")), _f(pos.get("y")), yaw_from_quaternion(q.get("x", 0.0), q.get("y", 0.0), q.get("z"), q.get("w"))


def _row(schema_name: str, msg: dict) -> dict:
    if schema_name == sc.POSE_IN_FRAME:
        x, y, phi = _pose(msg.get("pose", {}))
        return {"x": x, "y": y, "phi": phi}
    if schema_name == sc.POSES_IN_FRAME:
        rows = [_pose(p) for p in msg.get("poses", [])]
        return {"poses": np.array(rows, dtype=float).reshape(len(rows), 3)}
    return {k: v for k, v in msg.items() if k not in _SKIP_FIELDS}


def _numeric(df: pd.DataFrame) -> pd.DataFrame:
    """Object columns of numbers and nulls as floats (null → NaN), as the log's reader makes them."""
    for col in df.columns:
        s = df[col]
        if s.dtype != object or col == "poses":
            continue
        vals = [v for v in s if v is not None and not (isinstance(v, float) and math.isnan(v))]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            df[col] = pd.to_numeric(s.where(s.notna(), np.nan), errors="coerce").astype(float)
    return df


def _read_closed(path: Path) -> RunLog:
    from mcap.reader import make_reader

    rows: dict[str, list[dict]] = {}
    meta: dict[str, dict[str, str]] = {}
    epoch_ns = 0
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        if reader.get_summary() is None:
            raise ValueError("no summary")
        for record in reader.iter_metadata():
            if record.name == CLOCK_METADATA:
                try:
                    epoch_ns = int(record.metadata.get("epoch_ns", "0"))
                except ValueError:
                    epoch_ns = 0
            else:
                meta[record.name] = dict(record.metadata)
        for schema, channel, message in reader.iter_messages(topics=list(REPORT_TOPICS), log_time_order=False):
            if channel.message_encoding != sc.MESSAGE_ENCODING:
                continue
            row = {"t_s": (message.log_time - epoch_ns) * 1e-9}
            row.update(_row(schema.name if schema else "", json.loads(message.data)))
            rows.setdefault(channel.topic, []).append(row)
    topics = {t: _numeric(pd.DataFrame.from_records(r)).sort_values("t_s", kind="stable").reset_index(drop=True)
              for t, r in rows.items()}
    return RunLog(metadata=meta, topics=topics, complete_file=True, epoch_ns=epoch_ns)


def read_report_log(path: Path) -> RunLog:
    """The report's topics of a run log (every metadata record), or, for a file that was not
    closed properly, the whole of what ``read_run`` recovers."""
    try:
        return _read_closed(Path(path))
    except Exception:  # noqa: BLE001 - not a cleanly closed file: the log's reader recovers what it can
        return read_run(path)
