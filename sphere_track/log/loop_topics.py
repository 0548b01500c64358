"""What the closed loop logs, as tables of rows (``sphere_track.log.columns``).

One control tick (50 Hz) is one row of :func:`tick_table`: the pose x = [X, Y, φ] (eq. 2), the
reference pose, the joints q = [θ, α, q_r, β] and their rates (eq. 3), the torques τ and the
measured speed v, published as /tf, /robot/joints, /robot/pose, /reference/pose,
/tracking/distance and /plant/state.  One planner step (10 Hz) is one row of :func:`plan_table`:
the command u = [v_d, q_rd], the estimate Δû with its step size Γ and ζ̄ (eq. 16f, 29, 30), the
true Δu of the artificial uncertainty (Fig. 12), the solver's statistics and the predicted poses,
published as /planner/command, /planner/uncertainty, /planner/solver and /planner/prediction.
The message layouts are those the writer's one-message methods write, so Foxglove's panels,
the shipped layout and ``read_run`` see the same topics, fields and stamps.

Only numbers and names live here: logging imports no planner and no plant.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sphere_track.log.columns import (
    Batch,
    Field,
    JointsView,
    PoseView,
    PosesView,
    ScalarView,
    TableSpec,
    TransformView,
)
from sphere_track.log.writer import (
    TOPIC_JOINTS,
    TOPIC_PREDICTION,
    TOPIC_REFERENCE_PATH,
    TOPIC_REFERENCE_POSE,
    TOPIC_ROBOT_POSE,
    TOPIC_TF,
)

JOINTS = ("theta", "alpha", "q_r", "beta")
# a tick row: pose (3), reference (3), q (4), q̇ (4), τ (2), v (1)
TICK_COLUMNS = ("x", "y", "phi", "x_ref", "y_ref", "phi_ref", *JOINTS, *(f"{n}_dot" for n in JOINTS),
                "tau_v", "tau_r", "v")
# a plan row: u (2), Δû (2), Γ (2), ζ̄ (2), Δu true (2), then the solver's numbers (6)
PLAN_COLUMNS = ("v_d", "q_rd", "dv_hat", "dqr_hat", "Gamma1", "Gamma2", "zeta_bar_v", "zeta_bar_q",
                "dv_true", "dqr_true", "success", "iterations", "solve_ms", "step_ms", "clf_slack", "fallback")


def _distance(b: Batch) -> np.ndarray:
    """Euclidean distance from the robot to the reference point (the paper's tracking error)."""
    return np.hypot(b.col("x") - b.col("x_ref"), b.col("y") - b.col("y_ref"))


@lru_cache(maxsize=8)
def tick_table(R: float) -> TableSpec:
    """The control tick's topics for a shell of radius ``R`` (m)."""
    return TableSpec("tick", TICK_COLUMNS, views=(
        TransformView(TOPIC_TF, "x", "y", "phi"),  # at the pose rate: the 3D view moves as smoothly
        JointsView(TOPIC_JOINTS, float(R), *JOINTS),  # shell rolling, lean and pendulum
        PoseView(TOPIC_ROBOT_POSE, "x", "y", "phi"),
        PoseView(TOPIC_REFERENCE_POSE, "x_ref", "y_ref", "phi_ref"),
        ScalarView("/tracking/distance", (Field("distance", derive=_distance),)),
        ScalarView("/plant/state", tuple(Field(n) for n in TICK_COLUMNS[6:])),
    ))


@lru_cache(maxsize=1)
def plan_table() -> TableSpec:
    """The planner step's topics."""
    f = Field
    return TableSpec("plan", PLAN_COLUMNS, texts=("status",), arrays=("prediction",), views=(
        ScalarView("/planner/command", (f("v_d"), f("q_rd"))),
        ScalarView("/planner/uncertainty", tuple(f(n) for n in PLAN_COLUMNS[2:10])),
        ScalarView("/planner/solver", (
            f("status", "str"), f("success", "int"), f("iterations", "int"), f("solve_ms"), f("step_ms"),
            f("clf_slack"), f("fallback", "int"))),
        PosesView(TOPIC_PREDICTION, "prediction"),
    ))


@lru_cache(maxsize=1)
def path_table() -> TableSpec:
    """The reference path, written once at the start of a run."""
    return TableSpec("reference_path", (), arrays=("path",), views=(PosesView(TOPIC_REFERENCE_PATH, "path"),))
