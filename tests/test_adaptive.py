"""Adaptive law (eq. 25–26), CLF constraint (eq. 27), step sizes (eq. 29–30) and the AN-MPC /
VAN-MPC planners on the kinematic stand-in of test_mpc."""

from __future__ import annotations

import numpy as np
import pytest

from sphere_track.interfaces import Observation
from sphere_track.model.kinematics import f_hat_u
from sphere_track.planners import make_planner, rbfnn
from sphere_track.planners.adaptive import (
    ZetaBuffer,
    clf_value,
    composite_error,
    integrate_weights,
    variable_step_size,
    weight_rate,
)
from sphere_track.planners.mpc import ClfTerms, MPCSettings, TrackingNLP

try:  # the stand-in lives in test_mpc.py (pytest puts tests/ on sys.path)
    from test_mpc import R_SPHERE, planner_cfg, simulate_standin, sine_ref
except ImportError:  # tests/ made a package
    from tests.test_mpc import R_SPHERE, planner_cfg, simulate_standin, sine_ref

A_PAPER, B_PAPER, C_PAPER = np.array([8.0, 0.3]), np.array([0.3, 0.06]), np.array([1.5, 0.15])


def test_variable_step_size_eq30():
    np.testing.assert_allclose(variable_step_size(np.zeros(2), A_PAPER, B_PAPER, C_PAPER), [0.3, 0.06])
    np.testing.assert_allclose(variable_step_size(np.ones(2), A_PAPER, B_PAPER, C_PAPER), [1.5, 0.15])
    # below saturation: 8·0.25² + 0.3 = 0.8, 0.3·0.25² + 0.06 = 0.07875
    np.testing.assert_allclose(variable_step_size(np.array([0.25, -0.25]), A_PAPER, B_PAPER, C_PAPER), [0.8, 0.07875])


def test_zeta_buffer_mean_over_last_l_eq29():
    buf = ZetaBuffer(3)
    for z in ([1.0, 0.0], [0.0, 0.0], [0.5, 0.3], [0.5, 0.6]):
        mean = buf.push(np.array(z))
    np.testing.assert_allclose(mean, [1.0 / 3.0, 0.3])


def test_weight_rate_eq25_columns():
    E_c = np.array([0.1, -0.2, 0.05])
    F_u = np.array([[1.0, 0.0], [0.0, 0.0], [0.5, 2.0]])
    h = np.array([[1.0, 0.5], [0.2, 0.4]])  # m would be 1/2 here; only shapes matter
    W_dot = weight_rate(E_c, F_u, h, np.array([0.5, 0.1]))
    # column 1: −0.5·(0.1 + 0.025)·h_1 ; column 2: −0.1·(0.1)·h_2
    np.testing.assert_allclose(W_dot[:, 0], -0.5 * 0.125 * h[0])
    np.testing.assert_allclose(W_dot[:, 1], -0.1 * 0.1 * h[1])


def test_integrate_weights_clips_and_drops_nonfinite():
    W = np.zeros((3, 2))
    W_new, n = integrate_weights(W, np.full((3, 2), 1e3), 0.1, 5.0)
    assert n == 6 and np.all(W_new == 5.0)
    W_same, n = integrate_weights(W, np.full((3, 2), np.nan), 0.1, 5.0)
    assert n == 6 and np.all(W_same == 0.0)


def test_adaptive_law_decreases_V_on_a_scalar_toy():
    """Toy: the pose moves along X only (φ = 0, q_r = 0), so f̂ᵤ′[:, 0] = [1, 0, 0] and only the
    velocity sub-network learns. Plant X_{k+1} = X_k + dt (v_k − Δv) with a constant unknown
    Δv = 0.1; the "planner" commands v_k = v_ref + Δv̂_k − k_p E_r (the compensated command an
    MPC would send) and predicts X̂_{k+1} = X_k + dt (v_k − Δv̂_k). χ is held at 0, so h_1 is
    fixed and the ideal weights are W_1* = Δv h_1ᵀ / (Γ1 ‖h_1‖²) (Γ1 h_1 W_1* = Δv). With the
    law of eq. 25–26 the cross terms of V̇ cancel (eq. 33–34) and V of eq. 31 can only shrink:
    we check V never grows (to discretisation accuracy) and falls below 1% of its start.
    """
    m, dt, gamma, k_p, dv_true, v_ref = 5, 0.1, 0.8, 1.0, 0.1, 0.5
    Gamma = np.array([0.5, 0.1])
    C, O = rbfnn.centres(m), rbfnn.metric_diagonals(0.5, 0.5)
    h = rbfnn.basis(np.zeros(4), C, O, np.full(2 * m + 1, 0.8))
    W_star = np.zeros((2 * m + 1, 2))
    W_star[:, 0] = dv_true * h[0] / (Gamma[0] * h[0] @ h[0])
    W_hat = np.zeros_like(W_star)
    # E_e is an algebraic one-step error, E_e = dt (Δv̂ − Δv); start it at that value for Ŵ = 0
    # (a zero start would be a jump, not the dynamics V is about)
    X, E_e, E_r = 0.0, np.array([-dt * dv_true, 0.0, 0.0]), np.zeros(3)
    V = []
    for k in range(400):
        W_t = W_hat - W_star
        V.append(gamma / 2 * E_e @ E_e + (1 - gamma) / 2 * E_r @ E_r + 0.5 * np.trace(W_t.T @ W_t))
        u_i = np.array([v_ref, 0.0])
        F_u = f_hat_u(np.array([X, 0.0, 0.0]), u_i, R_SPHERE)
        W_hat, _ = integrate_weights(W_hat, weight_rate(composite_error(E_e, E_r, gamma), F_u, h, Gamma), dt, 10.0)
        dv_hat = rbfnn.du_hat(h, W_hat, Gamma)[0]
        v = v_ref + dv_hat - k_p * E_r[0]
        X_pred = X + dt * (v - dv_hat)
        X = X + dt * (v - dv_true)
        E_e = np.array([X - X_pred, 0.0, 0.0])
        E_r = np.array([X - v_ref * (k + 1) * dt, 0.0, 0.0])
    V = np.asarray(V)
    assert np.all(np.diff(V) <= 1e-3 * V[0])
    assert V[-1] < 0.01 * V[0]
    assert dv_hat == pytest.approx(dv_true, rel=0.01)


def test_clf_value_eq27_by_hand():
    E_e, E_r = np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])
    f0, xp, xr = np.array([1.0, 1.0, 0.0]), np.array([2.0, 0.0, 0.0]), np.array([0.0, 3.0, 0.0])
    # E_c = [0.08, 0.04, 0]; −E_c·f0 = −0.12; γE_e·ẋ̂ = 0.16; (1−γ)E_r·ẋ_ref = 0.12; ½E_cᵀE_c = 0.004
    assert clf_value(f0, E_e, E_r, xp, xr, 0.8, np.ones(3)) == pytest.approx(-0.12 + 0.16 + 0.12 - 0.004)


def test_soft_clf_reports_slack_and_switches_off():
    """An unsatisfiable CLF (H ≡ −1) is absorbed by the slack (s = 1) and the solve still succeeds."""
    settings = MPCSettings.from_cfg(planner_cfg("mpc"))
    nlp = TrackingNLP(settings, R_SPHERE, clf=lambda f0, Ee, Er, xp, xr: -1.0 + 0 * f0[0], clf_slack_weight=100.0)
    N, traj = settings.horizon, sine_ref()
    t = np.arange(N + 1) * settings.dt_s
    x_ref, u_ref = traj.x_ref(t), traj.u_ref(t[:-1])
    z = np.zeros(3)
    on = nlp.solve(np.zeros(3), x_ref, u_ref, np.zeros(2), 0.0, ClfTerms(z, z, z, z, True), x_ref, u_ref)
    off = nlp.solve(np.zeros(3), x_ref, u_ref, np.zeros(2), 0.0, ClfTerms(z, z, z, z, False), x_ref, u_ref)
    assert on.stats.success and on.stats.clf_slack == pytest.approx(1.0, abs=1e-4)
    assert off.stats.success and abs(off.stats.clf_slack) < 1e-4


def test_anmpc_runs_with_clf_off():
    traj = sine_ref()
    planner = make_planner(planner_cfg("anmpc_small", "planner.adaptive.clf=false"), traj, R_SPHERE)
    log = simulate_standin(planner, traj, xi_v=0.2, n_steps=120)
    assert np.all(np.isfinite(log["cmd"])) and not log["fallback"].any()
    assert np.all(log["slack"] == 0.0)
    assert log["du_hat"][-1, 0] > 0.05  # still learns the speed loss without the CLF


def test_adaptive_state_survives_a_nonfinite_measurement():
    traj = sine_ref()
    planner = make_planner(planner_cfg("vanmpc"), traj, R_SPHERE)
    obs = Observation(0.0, np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(2))
    planner.reset(obs)
    planner.step(obs, 0)
    bad = Observation(0.1, np.array([0.05, 0.05, 0.1]), np.zeros(4), np.zeros(4), np.array([np.nan, 0.0]))
    out = planner.step(bad, 1)
    assert out.clipped > 0
    assert np.all(np.isfinite(planner.W_hat)) and np.all(np.isfinite(out.du_hat))
    assert np.all(np.isfinite(out.command)) and np.all(np.isfinite(planner.normaliser_scale))
    assert out.prediction.shape == (planner._rh.N + 1, 3) and out.Gamma.shape == (2,)
