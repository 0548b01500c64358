"""Plain MPC, the shared NLP, the planner configs and the factory's validation.

Closed-loop checks run on a kinematic stand-in for the real loop (``simulate_standin``): eq. 2
integrated at 50 Hz, the command passed through the artificial module [v_d(1−ξ), q_rd − dq_r]
and a first-order lag (0.3 s on v, 0.2 s on q_r) mimicking the bottom controllers.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from sphere_track.interfaces import Observation
from sphere_track.model.kinematics import f_hat
from sphere_track.planners import make_planner
from sphere_track.trajectories import sine

R_SPHERE = 0.4
PLANNERS = ("mpc", "anmpc_small", "anmpc_large", "vanmpc", "mpc_oracle")


def planner_cfg(name: str, *overrides: str) -> dict:
    """conf/planner/<name>.yaml as composed by Hydra and checked by the schema, as a plain dict."""
    from conftest import plain_config

    from sphere_track.schema import check

    plain = plain_config(f"planner={name}", *overrides)
    check(plain)
    return plain["planner"]


@lru_cache(maxsize=None)
def sine_ref():
    return sine(0.5, 2.0, 0.25, 12 * np.pi, R_SPHERE)


def simulate_standin(planner, traj, xi_v: float = 0.0, dq_r: float = 0.0, n_steps: int | None = None) -> dict:
    """Closed loop on the kinematic stand-in; returns per-planner-step logs (arrays)."""
    dt_sim, per_step, tau = 0.02, 5, np.array([0.3, 0.2])
    lag = np.exp(-dt_sim / tau)  # exact discretisation of the first-order lag
    x, u_act = np.zeros(3), np.zeros(2)  # at rest at (0, 0), heading 0
    n = n_steps or int(round(traj.t_end / planner.dt_s))
    obs = Observation(0.0, x.copy(), np.zeros(4), np.zeros(4), u_act.copy())
    planner.reset(obs)
    log: dict[str, list] = {k: [] for k in ("t", "d", "cmd", "du_hat", "fallback", "slack", "clipped")}
    for k in range(n):
        t = k * planner.dt_s
        out = planner.step(obs, k)
        log["t"].append(t)
        log["d"].append(math.hypot(*(x[:2] - traj.x_ref(t)[:2])))
        log["cmd"].append(out.command.copy())
        log["du_hat"].append(out.du_hat.copy())
        log["fallback"].append(out.fallback)
        log["slack"].append(out.solver.clf_slack)
        log["clipped"].append(out.clipped)
        target = np.array([out.command[0] * (1.0 - xi_v), out.command[1] - dq_r])
        for _ in range(per_step):
            u_act = lag * u_act + (1.0 - lag) * target
            k1 = f_hat(x, u_act, R_SPHERE)
            k2 = f_hat(x + dt_sim / 2 * k1, u_act, R_SPHERE)
            k3 = f_hat(x + dt_sim / 2 * k2, u_act, R_SPHERE)
            k4 = f_hat(x + dt_sim * k3, u_act, R_SPHERE)
            x = x + dt_sim / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        obs = Observation((k + 1) * planner.dt_s, x.copy(), np.zeros(4), np.zeros(4), u_act.copy())
    return {k: np.asarray(v) for k, v in log.items()}


def rise_index(d: np.ndarray, threshold: float = 0.2) -> int | None:
    """Index of t_r, the first step with distance below 0.2 m (Section IV.A)."""
    below = np.nonzero(d < threshold)[0]
    return int(below[0]) if below.size else None


# --- configs and factory -------------------------------------------------------------------


@pytest.mark.parametrize("name", PLANNERS)
def test_planner_configs_compose_and_share_mpc_settings(name):
    cfg = planner_cfg(name)
    ref = planner_cfg("mpc")
    assert cfg["name"] == name
    for key in ("dt_s", "horizon", "Q", "R", "x_min", "x_max", "u_min", "u_max", "substeps", "solver"):
        assert cfg[key] == ref[key], key
    if cfg["kind"] in ("anmpc", "vanmpc"):
        assert cfg["adaptive"] == planner_cfg("vanmpc")["adaptive"]


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("horizon", -3, "planner.horizon: input should be greater than 0 (got -3)"),
        ("horizon", 0, "planner.horizon"),
        ("Q", [1.0, float("nan"), 1.0], "planner.Q[1]"),
        ("kind", "lqr", "planner.kind: 'lqr' is not one of"),
        ("solver", {"max_iter": 10, "tol": 1e-6, "bogus": 1}, "unknown key 'planner.solver.bogus'"),
        ("u_min", [2.0, -0.35], "planner.u_min must be below u_max"),
    ],
)
def test_schema_rejects_bad_planner_config(key, value, message):
    from conftest import plain_config, schema_error

    plain = plain_config("planner=mpc")
    plain["planner"][key] = value
    assert message in schema_error(plain)


def test_schema_rejects_bad_adaptive_config():
    from conftest import plain_config, schema_error

    plain = plain_config("planner=vanmpc")
    plain["planner"]["adaptive"]["gamma"] = 0.3
    assert "planner.adaptive.gamma" in schema_error(plain)
    plain = plain_config("planner=vanmpc")
    plain["planner"]["step_size"] = {"Gamma": [0.5, 0.1]}  # AN-MPC's step size on a VAN-MPC
    assert "planner.step_size" in schema_error(plain)


# --- plain MPC -----------------------------------------------------------------------------


def test_mpc_tracks_sine_on_flat_standin():
    # the NLP's tracking, with room above the sine's 0.71 m/s peak: the calibrated 0.697 m/s speed
    # bound (docs/calibration/) is below that peak by design, which is what makes MPC fail under Δu
    planner = make_planner(planner_cfg("mpc", "planner.u_max=[1.0,0.35]"), sine_ref(), R_SPHERE)
    log = simulate_standin(planner, sine_ref())
    i_r = rise_index(log["d"])
    assert i_r is not None
    assert log["d"][i_r:].mean() < 0.1
    assert log["d"].max() < 0.6  # the heading-0 start costs a bounded detour, no divergence
    assert not log["fallback"].any()
    assert np.all(np.isfinite(log["cmd"]))
    # 16d: commands inside the input box (Δû = 0)
    assert log["cmd"][:, 0].min() >= -1e-6 and log["cmd"][:, 0].max() <= 1.0 + 1e-6
    assert np.abs(log["cmd"][:, 1]).max() <= 0.35 + 1e-6


def test_failed_solve_falls_back_to_finite_command():
    cfg = planner_cfg("mpc", "planner.solver.max_iter=1")
    planner = make_planner(cfg, sine_ref(), R_SPHERE)
    log = simulate_standin(planner, sine_ref(), n_steps=5)
    assert log["fallback"].all()  # IPOPT cannot converge in one iteration
    assert np.all(np.isfinite(log["cmd"]))
    np.testing.assert_allclose(log["cmd"][0], [0.0, 0.0])  # no plan yet: stop
    assert planner._rh.failures == 5


def test_fallback_uses_shifted_previous_plan(monkeypatch):
    planner = make_planner(planner_cfg("mpc"), sine_ref(), R_SPHERE)
    obs = Observation(0.0, np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(2))
    planner.reset(obs)
    first = planner.step(obs, 0)
    assert first.solver.success and not first.fallback
    assert first.prediction.shape == (planner._rh.N + 1, 3)
    # force failures from now on: the command walks along the stored plan (every step through
    # nlp.solve: a compiled planner's fused warm step, its bit-for-bit twin, is set aside)
    monkeypatch.setattr(planner, "_fused", None)
    monkeypatch.setattr(planner._rh.nlp, "solve", _failed_solve)
    out1 = planner.step(obs, 1)
    out2 = planner.step(obs, 2)
    assert out1.fallback and out2.fallback
    U_plan = planner._rh.U_plan
    np.testing.assert_allclose(out1.command, U_plan[1])
    np.testing.assert_allclose(out2.command, U_plan[2])


def _failed_solve(*args, **kwargs):
    """What a solver that failed reports: no success and NaN primal values."""
    from sphere_track.interfaces import SolverStats
    from sphere_track.planners.mpc import NLPSolution

    n = planner_cfg("mpc")["horizon"]
    stats = SolverStats(status="Forced_Failure", success=False, iterations=0, solve_ms=0.0, clf_slack=0.0)
    return NLPSolution(X=np.full((n + 1, 3), np.nan), U=np.full((n, 2), np.nan), slack=0.0, stats=stats)


def test_oracle_matches_mpc_without_uncertainty_and_beats_it_with():
    traj = sine_ref()
    n = 150
    mpc_dv = simulate_standin(make_planner(planner_cfg("mpc"), traj, R_SPHERE), traj, xi_v=0.2, n_steps=n)
    ora_dv = simulate_standin(
        make_planner(planner_cfg("mpc_oracle"), traj, R_SPHERE, {"xi_v": 0.2, "dq_r": 0.0}), traj, xi_v=0.2, n_steps=n
    )
    assert ora_dv["d"][50:].mean() < 0.5 * mpc_dv["d"][50:].mean()
    np.testing.assert_allclose(ora_dv["du_hat"][:, 0], 0.2 * ora_dv["cmd"][:, 0])


def test_real_time_iteration_takes_one_qp_per_sample_and_tracks_like_the_full_solve():
    # planner.solver.rti: one SQP iteration from the shifted previous solution each sample, its
    # iteration cap accepted as its end (no IPOPT backup, no fallback); the interpreted solver is
    # used so that this test builds no library (the compiled one reports the same stats:
    # tests/test_compiled.py)
    full = make_planner(planner_cfg("vanmpc", "planner.solver.compiled=false"), sine_ref(), R_SPHERE)
    rti = make_planner(planner_cfg("vanmpc", "planner.solver.compiled=false", "planner.solver.rti=true"),
                       sine_ref(), R_SPHERE)
    iterations = []
    inner = rti.step

    def counted(obs, k):
        out = inner(obs, k)
        iterations.append((out.solver.iterations, out.solver.status))
        return out

    rti.step = counted
    a, b = simulate_standin(full, sine_ref(), xi_v=0.2), simulate_standin(rti, sine_ref(), xi_v=0.2)
    assert not b["fallback"].any()
    assert all(n <= 1 for n, _ in iterations), iterations[:5]
    assert {s for _, s in iterations} <= {"Maximum_Iterations_Exceeded", "Solve_Succeeded"}
    # the same tracking: mean distance after the rise within 1 cm of the full solve's
    i_r = rise_index(a["d"])
    assert i_r is not None and abs(a["d"][i_r:].mean() - b["d"][i_r:].mean()) < 0.01
