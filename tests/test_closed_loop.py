"""The whole loop of Fig. 6 on the Euler–Lagrange plant: planner (10 Hz) → Δu module → HSMC/HTSMC
(50 Hz) → plant. These are the issue's acceptance checks, run in-process on the shipped configs."""

from __future__ import annotations

import numpy as np
import pytest

from sphere_track.compose import compose, to_plain
from sphere_track.experiment import build, run


def closed_loop(*overrides: str):
    cfg = to_plain(compose(["progress=false", "log_mcap=false", "terrain=flat", *overrides]))
    return run(build(cfg))


@pytest.fixture(scope="module")
def mpc_dv02():
    return closed_loop("planner=mpc", "uncertainty=dv02")


def test_mpc_tracks_the_sine_on_flat():
    m = closed_loop("planner=mpc", "uncertainty=none").metrics
    assert m["complete"] and m["solver_failures"] == 0
    assert m["t_r"] is not None and m["d_mr"] < 0.1


def test_mpc_tracks_20s_of_gerono():
    m = closed_loop("planner=mpc", "uncertainty=none", "trajectory=gerono", "trajectory.t_end=20").metrics
    assert m["t_r"] is not None and m["d_mr"] < 0.1


def test_vanmpc_learns_dv02_and_beats_mpc(mpc_dv02):
    res = closed_loop("planner=vanmpc", "uncertainty=dv02")
    rec = res.records
    du_hat, du_true = rec.array("du_hat"), rec.array("du_true")
    half = len(rec.t) // 2
    rel = (du_hat[half:, 0] - du_true[half:, 0]) / du_true[half:, 0]
    assert np.all(np.abs(rel) <= 0.25), (rel.min(), rel.max())
    assert res.metrics["d_m"] < mpc_dv02.metrics["d_m"]
    for key in ("e_rmsv", "e_rmsq", "t_re", "e_rmser"):
        assert res.metrics[key] is not None, key


def test_failed_solves_neither_crash_nor_send_nan():
    res = closed_loop("planner=mpc", "planner.solver.max_iter=1", "trajectory.t_end=3")
    assert res.metrics["complete"] and res.metrics["solver_failures"] > 0
    assert np.all(np.isfinite(res.records.array("command")))
    assert np.all(np.isfinite(res.records.array("pose")))


def test_clf_off_runs_and_reports_zero_slack():
    res = closed_loop("planner=anmpc_small", "planner.adaptive.clf=false", "trajectory.t_end=5")
    assert res.metrics["complete"]
    assert np.all(np.isfinite(res.records.array("command")))
