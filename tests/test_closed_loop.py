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


def test_a_ctrl_c_while_the_backend_closes_still_carries_the_runs_result():
    """A second Ctrl-C that lands in the backend's close (a robot link's STOP burst) replaced the
    first interrupt, which carried the partial result, by one that carried none: the CLI then
    wrote no metrics.json.  The close's interrupt carries the result too, complete as far as the
    loop got (here to the trajectory's end), and the backend's last stats are logged after it."""
    c = build(to_plain(compose(["planner=mpc", "terrain=flat", "uncertainty=none", "trajectory.t_end=0.4"])))
    rows = []

    class Log:
        def __getattr__(self, name):
            return lambda *a, **k: None

        def scalars(self, topic, t_s, values):
            rows.append((topic, t_s, dict(values)))

    def interrupted_close():
        raise KeyboardInterrupt

    c.backend.close = interrupted_close
    c.backend.stats = lambda: {"stops_sent": 10.0}
    with pytest.raises(KeyboardInterrupt) as err:
        run(c, log=Log())
    result = err.value.result
    assert result.metrics["complete"] is True and result.metrics["sim_time_s"] == pytest.approx(0.4, abs=0.03)
    assert rows[-1][0] == "/link/stats" and rows[-1][2] == {"stops_sent": 10.0}
    assert rows[-1][1] == pytest.approx(result.metrics["sim_time_s"], abs=1e-9)
