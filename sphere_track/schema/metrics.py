"""The metrics group (conf/metrics): parameters of the indicators of Section IV.A."""

from __future__ import annotations

from sphere_track.schema.types import Name, Positive, Schema


class Metrics(Schema):
    name: Name
    rise_threshold_m: Positive
    peak_prominence_m: Positive
    fluctuation_window_s: Positive
    relative_error_min_truth: Positive
