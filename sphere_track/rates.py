"""How the planner's rate and the bottom controllers' rate must relate (Fig. 6's two loops): a
physics cross-check of the config that no field's type can express, kept free of the schema's
imports so that a run built from a config checked before needs none of them."""

from __future__ import annotations


def planner_period_error(planner_dt_s: float, control_dt_s: float) -> str | None:
    """The loop runs a whole number of bottom-controller steps per planner step."""
    ratio = planner_dt_s / control_dt_s
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        return f"planner.dt_s ({planner_dt_s}) must be a whole multiple of controller.dt_s ({control_dt_s})"
    return None
