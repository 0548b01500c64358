"""The report's topics of a run log.

A run.mcap holds six 50 Hz topics, four 10 Hz ones and the 3D scenes; the report's series
(``report.series.run_series``) need the robot and reference poses, the planner's estimate and
solver records, and the reference path. ``read_run(path, topics=...)`` decodes only those
(its scan builds a message only for a channel asked for), so the frames are the ones a full
read gives (tests/test_paper_pool.py compares them on real runs), and a file cut short is
recovered the same way.
"""

from __future__ import annotations

from pathlib import Path

from sphere_track.log import RunLog, read_run
from sphere_track.report.series import POSE, REFERENCE, SOLVER, UNCERTAINTY

REFERENCE_PATH = "/reference/path"
REPORT_TOPICS = (POSE, REFERENCE, UNCERTAINTY, SOLVER, REFERENCE_PATH)


def read_report_log(path: Path) -> RunLog:
    """The report's topics of a run log, and every metadata record."""
    return read_run(path, topics=REPORT_TOPICS)
