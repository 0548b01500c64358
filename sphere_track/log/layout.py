"""The Foxglove layout that ships with sphere-track (``foxglove_layout.json``, package data).

A 3D panel following the robot (its shell, axle and pendulum on the joint frames, the ground's
regions and tiles, the reference path and the planner's predicted horizon) beside five Plot
panels: the distance to the reference, v_d against the measured v, the estimate Δv̂ against the
true Δu, VAN-MPC's step size Γ, and the planner's time per step. It is Foxglove's exported
layout format (``configById`` + ``layout``), which "Import from file…" in the layout menu reads.
``topics_of`` lists the topics it reads, so a test can hold it to what a run writes.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

LAYOUT_FILE = "foxglove_layout.json"


def layout_text() -> str:
    return resources.files("sphere_track.log").joinpath(LAYOUT_FILE).read_text(encoding="utf-8")


def layout() -> dict[str, Any]:
    return json.loads(layout_text())


def plot_paths(data: dict[str, Any]) -> list[str]:
    """Every message path of the Plot panels, e.g. ``/tracking/distance.distance``."""
    return [p["value"] for key, cfg in data["configById"].items() if key.startswith("Plot!")
            for p in cfg.get("paths", [])]


def topics_of(data: dict[str, Any]) -> set[str]:
    """Every topic the layout reads: the 3D panels' topic settings and the plotted paths' topics."""
    out = {t for key, cfg in data["configById"].items() if key.startswith("3D!") for t in cfg.get("topics", {})}
    out |= {path.split(".", 1)[0] for path in plot_paths(data)}
    return out


def panels_in_tree(node: Any) -> list[str]:
    """The panel ids the mosaic tree (``layout``) places, left to right."""
    if isinstance(node, str):
        return [node]
    return panels_in_tree(node["first"]) + panels_in_tree(node["second"])
