"""Reading only what a report uses from a run's log: five of its fourteen topics.

A run.mcap holds six 50 Hz topics, four 10 Hz ones and the 3D scenes; the report's series
(``report.series.run_series``) need the robot and reference poses, the planner's estimate and
solver records, and the reference path.  ``sphere_track.log.read_run`` decodes every message in
log-time order (a heap merge across chunks) and makes a frame per topic; here the messages of the
five topics are decoded in file order and each frame is sorted by time afterwards, stable, which is
the same order for every topic (ties keep the order they were written in, as the heap merge keeps
them).  Messages and columns are decoded by the log reader's own helpers, so the frames are those
``read_run`` gives for these topics (tests/test_paper_pool.py compares them on a real run); for
the whole report it is a third of the reading time.  (A ``topics=`` argument to ``read_run`` would
make this module a one-line call.)

Only a file closed properly is read this way (its summary present and every chunk's CRC right);
anything else, a run killed mid-write above all, goes to ``read_run``, which recovers the complete
chunks of a cut file.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from sphere_track.log import RunLog, read_run
from sphere_track.log import schemas as sc
# The log's own decoding of a message and of its columns, so the frames are read_run's by construction.
from sphere_track.log.reader import CLOCK_METADATA, _numeric_where_possible, _row
from sphere_track.report.series import POSE, REFERENCE, SOLVER, UNCERTAINTY

REFERENCE_PATH = "/reference/path"
REPORT_TOPICS = (POSE, REFERENCE, UNCERTAINTY, SOLVER, REFERENCE_PATH)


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
    topics = {t: _numeric_where_possible(pd.DataFrame.from_records(r)).sort_values("t_s", kind="stable").reset_index(drop=True)
              for t, r in rows.items()}
    return RunLog(metadata=meta, topics=topics, complete_file=True, epoch_ns=epoch_ns)


def read_report_log(path: Path) -> RunLog:
    """The report's topics of a run log (every metadata record), or, for a file that was not
    closed properly, the whole of what ``read_run`` recovers."""
    try:
        return _read_closed(Path(path))
    except Exception:  # noqa: BLE001 - not a cleanly closed file: the log's reader recovers what it can
        return read_run(path)
