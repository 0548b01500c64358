"""The calibration objective (pure): how far one MPC cell of ours is from the paper's.

For a cell with the paper's mean distance d_m*, first peak d_fp* and rise time t_r* (a number, or
None when the paper's MPC never gets within 0.2 m), and our runs over seeds s = 1..n:

    r = w_m · ln(mean_s d_m / d_m*)²  +  w_fp · ln(mean_s d_fp / d_fp*)²  +  w_t · |p − p*|

with p the share of our seeds in which t_r exists and p* = 1 if the paper's exists, else 0.
Log-ratios weigh a factor 2 too far the same as a factor 2 too short, whatever the cell's scale;
the t_r term (w_t = 1, the weight of a factor e on d_m) says whether the robot converges at all,
which the paper's text states for every MPC cell. A run with no first peak counts as d_fp = its
d_m's floor 1 cm (never happens on the paper's trajectories: every run starts 0 m off and the
reference moves away). A stage's objective is the sum over its cells.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

W_DM = 1.0
W_FP = 0.5  # the first peak is one sample of the curve: noisier than the mean, weighed half
W_TR = 1.0
FLOOR_M = 0.01


@dataclass(frozen=True)
class CellResult:
    d_m: float  # mean over seeds
    d_fp: float
    t_r_share: float  # share of seeds with a t_r
    n: int


@dataclass(frozen=True)
class Residual:
    log_dm: float
    log_fp: float
    t_r_miss: float
    value: float


def reduce_runs(runs: Sequence[Mapping]) -> CellResult:
    """Means over the seeds' metrics (each a mapping with d_m, d_fp, t_r)."""
    if not runs:
        raise ValueError("a cell needs at least one run")
    dm = [max(float(r["d_m"]), FLOOR_M) for r in runs]
    fp = [max(float(r["d_fp"]) if r.get("d_fp") is not None else FLOOR_M, FLOOR_M) for r in runs]
    tr = [r.get("t_r") is not None for r in runs]
    return CellResult(sum(dm) / len(dm), sum(fp) / len(fp), sum(tr) / len(tr), len(runs))


def residual(ours: CellResult, paper: Mapping) -> Residual:
    """The residual of one cell against the paper's indicators (a mapping with d_m, d_fp, t_r)."""
    log_dm = math.log(ours.d_m / float(paper["d_m"]))
    log_fp = math.log(ours.d_fp / float(paper["d_fp"]))
    miss = abs(ours.t_r_share - (1.0 if paper.get("t_r") is not None else 0.0))
    return Residual(log_dm, log_fp, miss, W_DM * log_dm**2 + W_FP * log_fp**2 + W_TR * miss)


def stage_objective(residuals: Sequence[Residual]) -> float:
    return float(sum(r.value for r in residuals))
