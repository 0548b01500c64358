"""One run's log as the aligned 50 Hz series the indicators are computed from.

The loop samples poses at the bottom-controller rate (50 Hz) and the planner's estimate at 10 Hz;
between planner steps the bottom controllers see the last estimate (zero-order hold), and so do
the in-memory indicators.  Here the 10 Hz topics are held onto the 50 Hz pose times the same way
(the last planner message at or before each pose time), so indicators recomputed from run.mcap
equal those of metrics.json.  Times are matched in integer nanoseconds, the MCAP log time, so no
float rounding can shift a sample across a planner step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from sphere_track import metrics
from sphere_track.log import RunLog

POSE = "/robot/pose"
REFERENCE = "/reference/pose"
UNCERTAINTY = "/planner/uncertainty"
SOLVER = "/planner/solver"


@dataclass(frozen=True)
class RunSeries:
    """Everything a report needs from one run, as arrays on the 50 Hz pose times."""

    t: np.ndarray         # (n,) s
    pos: np.ndarray       # (n, 2) robot X, Y (m)
    ref: np.ndarray       # (n, 2) reference X, Y (m)
    heading: np.ndarray   # (n,) robot phi (rad)
    du_hat: np.ndarray    # (n, 2) held estimate [Δv̂, Δq̂_r] (zeros where the planner has none)
    du_true: np.ndarray   # (n, 2) held true Δu of the artificial module (zeros where unknown)
    Gamma: np.ndarray     # (n, 2) held step size Γ
    solve_ms: np.ndarray  # (m,) planner solve time per planner step (ms)
    step_ms: np.ndarray  # (m,) whole planner step time (ms), what metrics.json's planner_ms_* use
    reference_path: np.ndarray  # (k, 2) the whole reference path as logged once (may be empty)

    @property
    def adaptive(self) -> bool:
        return metrics.has_estimate(self.Gamma)

    @property
    def truth_known(self) -> bool:
        return metrics.has_truth(self.du_true)

    @property
    def distance(self) -> np.ndarray:
        return metrics.distance(self.pos, self.ref)


def _ns(df: pd.DataFrame) -> pd.Series:
    return (df["t_s"] * 1e9).round().astype("int64")


def _held(times_ns: pd.Series, df: pd.DataFrame | None, columns: list[str]) -> np.ndarray:
    """Columns of a slower topic held (zero-order) onto ``times_ns``; zeros before its first message
    or where the topic is absent (no estimate, no truth)."""
    n = len(times_ns)
    if df is None or df.empty:
        return np.zeros((n, len(columns)))
    right = pd.DataFrame({"t_ns": _ns(df)})
    for c in columns:
        right[c] = df[c].astype(float) if c in df else 0.0
    right = right.sort_values("t_ns", kind="stable").drop_duplicates("t_ns", keep="last")
    left = pd.DataFrame({"t_ns": times_ns.to_numpy()})
    merged = pd.merge_asof(left, right, on="t_ns", direction="backward", allow_exact_matches=True)
    return merged[columns].fillna(0.0).to_numpy(dtype=float)


def run_series(log: RunLog) -> RunSeries:
    """Align a run's topics on the robot pose times (pose and reference joined on exact time, so
    a file cut between the two messages of one sample drops that sample)."""
    if POSE not in log.topics or REFERENCE not in log.topics:
        raise ValueError("no /robot/pose or /reference/pose messages")
    pose, ref = log.topics[POSE].copy(), log.topics[REFERENCE].copy()
    pose["t_ns"], ref["t_ns"] = _ns(pose), _ns(ref)
    both = pose.merge(ref, on="t_ns", suffixes=("", "_ref"), how="inner").sort_values("t_ns")
    both = both.drop_duplicates("t_ns", keep="first").reset_index(drop=True)
    if both.empty:
        raise ValueError("no pose samples")
    t_ns = both["t_ns"]
    unc = log.topics.get(UNCERTAINTY)
    solver = log.topics.get(SOLVER)
    path = log.topics.get("/reference/path")
    ref_path = (np.asarray(path["poses"].iloc[0])[:, :2] if path is not None and len(path)
                else np.zeros((0, 2)))
    def solver_field(name: str) -> np.ndarray:
        return (solver[name].to_numpy(dtype=float) if solver is not None and name in solver
                else np.zeros(0))
    return RunSeries(
        t=t_ns.to_numpy(dtype=float) * 1e-9,
        pos=both[["x", "y"]].to_numpy(dtype=float),
        ref=both[["x_ref", "y_ref"]].to_numpy(dtype=float),
        heading=both["phi"].to_numpy(dtype=float),
        du_hat=_held(t_ns, unc, ["dv_hat", "dqr_hat"]),
        du_true=_held(t_ns, unc, ["dv_true", "dqr_true"]),
        Gamma=_held(t_ns, unc, ["Gamma1", "Gamma2"]),
        solve_ms=solver_field("solve_ms"),
        step_ms=solver_field("step_ms"),
        reference_path=ref_path,
    )


def indicators_of(s: RunSeries, params: metrics.MetricParams) -> dict[str, float | None]:
    """The eight indicators from the logged series, by the loop's own function."""
    return metrics.run_indicators(s.t, s.pos, s.ref, s.du_hat, s.du_true, s.Gamma, params).as_dict()


def relative_error_series(s: RunSeries, params: metrics.MetricParams) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, ε(t)) of the channel the indicators use (velocity first), or None without an estimate
    or a truth (Fig. 16)."""
    if not (s.adaptive and s.truth_known):
        return None
    for ch in (0, 1):
        mask, eps = metrics.relative_error(s.du_hat[:, ch], s.du_true[:, ch], params.relative_error_min_truth)
        if eps.size:
            return s.t[mask], eps
    return None
