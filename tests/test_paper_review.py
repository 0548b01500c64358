"""The paper's equations written out literally, each on a small numeric case, against the code.

Every reference value here is computed from the paper's own formula (matrix products as printed,
loops over j and k, Algorithm 1/2's order of operations), not from the functions under test, so a
sign, index, transpose or ordering slip in the code fails here. Equation numbers are the LaTeX
labels the code's docstrings cite (eq2 … eq36); the printed numbers are in the comments.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from sphere_track import metrics
from sphere_track.model.kinematics import f_adaptive, f_hat, f_hat_u
from sphere_track.planners import rbfnn
from sphere_track.planners.adaptive import AdaptiveSettings, ConstantStepSize, VariableStepSize, clf_value
from sphere_track.planners.adaptive_law import AdaptiveLaw
from sphere_track.planners.mpc import MPCSettings, TrackingNLP, input_box
from sphere_track.planners.solvers import SolverSettings

R = 0.4
DT = 0.1  # the planner's period (10 Hz): the dt of eq. 26
M = 3


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def paper_f_hat(x, u):
    """eq2 (printed (1))."""
    return np.array([u[0] * math.cos(x[2]), u[0] * math.sin(x[2]), u[0] * math.tan(u[1]) / R])


def paper_F_u(x, u, eps=1e-6):
    """∂f̂/∂u by central differences (eq. 15's f̂ᵤ′, printed (8))."""
    J = np.zeros((3, 2))
    for j in range(2):
        d = np.zeros(2)
        d[j] = eps
        J[:, j] = (paper_f_hat(x, u + d) - paper_f_hat(x, u - d)) / (2 * eps)
    return J


def paper_d2m(A):
    """eq19 (printed (12)) as printed: diag(1,0)·A·[1,0]ᵀ + diag(0,1)·A·[0,1]ᵀ."""
    A = np.asarray(A)
    return (np.diag([1.0, 0.0]) @ A @ np.array([1.0, 0.0]) + np.diag([0.0, 1.0]) @ A @ np.array([0.0, 1.0]))


def paper_centre(j, m):
    return np.full(4, (j - m) / m)


def paper_O(k, o0, o1):
    """eq21 (printed (14))."""
    return np.diag([o0, 1 - o0, 0, 0]) if k == 0 else np.diag([0, 0, o1, 1 - o1])


def paper_h(chi, m, o0, o1, b):
    """eq20 (printed (13)): h_kj = exp(−‖χ − c_j‖²_{O_k} / b_j²), k = 0, 1; j = 0…2m."""
    h = np.zeros((2, 2 * m + 1))
    for k in range(2):
        Ok = paper_O(k, o0, o1)
        for j in range(2 * m + 1):
            e = chi - paper_centre(j, m)
            h[k, j] = math.exp(-(e @ Ok @ e) / b[j] ** 2)
    return h


def paper_zeta(chi, m, o0, o1):
    """eq28 (printed (20))."""
    out = []
    for k in range(2):
        Ok = paper_O(k, o0, o1)
        d = [(chi - paper_centre(j, m)) @ Ok @ (chi - paper_centre(j, m)) for j in range(2 * m + 1)]
        out.append((int(np.argmin(d)) - m) / m)
    return np.array(out)


# -- eq. 2, 15, 17 ------------------------------------------------------------------------------

def test_eq2_eq15_eq17_kinematics_and_jacobian():
    x, u, du = np.array([0.3, -0.2, 0.7]), np.array([0.55, -0.21]), np.array([0.08, -0.03])
    np.testing.assert_allclose(f_hat(x, u, R), paper_f_hat(x, u), rtol=0, atol=1e-15)
    np.testing.assert_allclose(f_hat_u(x, u, R), paper_F_u(x, u), rtol=0, atol=1e-8)
    # eq17 (printed (10)): ẋ = f̂(x, u) − f̂ᵤ′ Δu; to first order the input u − Δu in f̂ (eq. 14)
    np.testing.assert_allclose(f_adaptive(x, u, du, R), paper_f_hat(x, u) - paper_F_u(x, u) @ du, atol=1e-8)
    small = 1e-4 * du
    np.testing.assert_allclose(f_adaptive(x, u, small, R), paper_f_hat(x, u - small), atol=1e-9)
    # the symbolic branch (what the NLP integrates) is the same expression
    xs, us, ds = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("d", 2)
    fn = ca.Function("f", [xs, us, ds], [f_adaptive(xs, us, ds, R)])
    np.testing.assert_allclose(np.asarray(fn(x, u, du)).ravel(), f_adaptive(x, u, du, R), atol=1e-15)


# -- eq. 18-21, 28: the network -------------------------------------------------------------------

def test_eq18_to_eq21_network_literal():
    m, o0, o1 = M, 0.3, 0.7
    b = np.linspace(0.25, 0.55, 2 * m + 1)  # distinct widths: catches a j-index slip
    chi = np.array([0.4, -0.6, 0.15, 0.9])
    C, O = rbfnn.centres(m), rbfnn.metric_diagonals(o0, o1)
    for j in range(2 * m + 1):
        np.testing.assert_array_equal(C[j], paper_centre(j, m))
    h = rbfnn.basis(chi, C, O, b)
    np.testing.assert_allclose(h, paper_h(chi, m, o0, o1, b), rtol=1e-14)
    W = np.arange(2 * (2 * m + 1), dtype=float).reshape(2 * m + 1, 2) / 7.0 - 0.8
    Gamma = np.array([0.9, 0.13])
    # eq18: Δu = Γ d2m(h W) = Γ [h_1 W_1; h_2 W_2]
    expect = np.diag(Gamma) @ paper_d2m(h @ W)
    np.testing.assert_allclose(rbfnn.du_hat(h, W, Gamma), expect, rtol=1e-14)
    np.testing.assert_allclose(expect, Gamma * np.array([h[0] @ W[:, 0], h[1] @ W[:, 1]]), rtol=1e-14)
    np.testing.assert_allclose(rbfnn.d2m(np.array([[1.0, 2.0], [3.0, 4.0]])), paper_d2m([[1.0, 2.0], [3.0, 4.0]]))


@pytest.mark.parametrize("chi", [[0.4, -0.6, 0.15, 0.9], [-0.95, -0.2, 0.5, 0.45], [0.1, 0.1, -1.0, -0.7]])
def test_eq28_uncertainty_level_literal(chi):
    m, o0, o1 = M, 0.3, 0.7
    chi = np.array(chi)
    C, O = rbfnn.centres(m), rbfnn.metric_diagonals(o0, o1)
    np.testing.assert_array_equal(rbfnn.uncertainty_level(chi, C, O, m), paper_zeta(chi, m, o0, o1))
    s = ca.SX.sym("chi", 4)
    fn = ca.Function("z", [s], [rbfnn.uncertainty_level(s, C, O, m)])
    np.testing.assert_array_equal(np.asarray(fn(chi)).ravel(), paper_zeta(chi, m, o0, o1))


def test_eq23_network_input_literal():
    """eq23 (printed (15)) with Fig. 8's A = x_k, B = x_{k+1}, C = x(1|k)."""
    A, B, C = np.array([1.0, 2.0, 0.3]), np.array([1.4, 2.1, 0.42]), np.array([1.45, 2.2, 0.35])
    u_meas, u_cmd, du_prev = np.array([0.48, 0.11]), np.array([0.55, 0.12]), np.array([0.03, -0.004])
    d = math.dist(A[:2], B[:2]) - math.dist(A[:2], C[:2])
    expect = [d, u_meas[0] - u_cmd[0] + du_prev[0], B[2] - C[2], u_meas[1] - u_cmd[1] + du_prev[1]]
    np.testing.assert_allclose(rbfnn.network_input_raw(A, B, C, u_meas, u_cmd, du_prev), expect, atol=1e-15)


# -- Algorithms 1 and 2, eq. 23-30, one law step after another --------------------------------------

class PaperAlgorithm:
    """Algorithm 1 (AN-MPC) / Algorithm 2 (VAN-MPC) before the solve, literally, paper-exact
    (no projection, no window): χ (eq23) with a running max-abs, ζ → 𝓑 (the last l) → ζ̄ → Γ
    (eq28–30), Ŵ ← Ŵ + Ŵ̇ dt with Ŵ̇ of eq25 as printed in eq33 ([h_1; O], [O; h_2]), then
    Δû = Γ d2m(hŴ), ẋ̂_[−1] = f(x[1], u[1], Δû of the last plan) (eq17)."""

    def __init__(self, a, step, Gamma0):
        self.a, self.step = a, step
        self.W = np.zeros((2 * a.m + 1, 2))
        self.du = np.zeros(2)
        self.Gamma = np.array(Gamma0, dtype=float)
        self.scale = np.array(a.norm_floor, dtype=float)
        self.buffer: list[np.ndarray] = []

    def advance(self, x_A, x_i, x_C, u_i, u0, u1, x_ref):
        a = self.a
        raw = np.array([math.dist(x_A[:2], x_i[:2]) - math.dist(x_A[:2], x_C[:2]),
                        u_i[0] - u0[0] + self.du[0], wrap(x_i[2] - x_C[2]), u_i[1] - u0[1] + self.du[1]])
        self.scale = np.maximum(self.scale, np.abs(raw))
        chi = raw / self.scale
        if isinstance(self.step, VariableStepSize):
            self.buffer = (self.buffer + [paper_zeta(chi, a.m, a.o0, a.o1)])[-a.buffer_length:]
            zbar = np.mean(self.buffer, axis=0)
            s = self.step
            self.Gamma = np.array([min(s.a[i] * zbar[i] ** 2 + s.b[i], s.c[i]) for i in range(2)])
        h = paper_h(chi, a.m, a.o0, a.o1, a.b)
        E_e = x_i - x_C
        E_e[2] = wrap(E_e[2])
        E_r = x_i - x_ref
        E_r[2] = wrap(E_r[2])
        E_c = a.gamma * E_e + (1 - a.gamma) * E_r
        F = paper_F_u(x_i, u_i)
        zeros = np.zeros(2 * a.m + 1)
        W1dot_T = -self.Gamma[0] * E_c @ F @ np.vstack([h[0], zeros])  # eq25, row Ŵ̇_1ᵀ
        W2dot_T = -self.Gamma[1] * E_c @ F @ np.vstack([zeros, h[1]])
        self.W = np.clip(self.W + np.vstack([W1dot_T, W2dot_T]).T * DT, -a.W_clip, a.W_clip)  # eq26
        du_prev = self.du
        self.du = np.diag(self.Gamma) @ paper_d2m(h @ self.W)  # eq18 / 16f
        xdot_prev = paper_f_hat(x_C, u1) - paper_F_u(x_C, u1) @ du_prev
        return E_e, E_r, xdot_prev


def paper_settings(m=M, buffer_length=4):
    return AdaptiveSettings.from_cfg({
        "m": m, "o0": 0.4, "o1": 0.6, "b": 0.35, "gamma": 0.75, "K": [1.0, 2.0, 0.5],
        "norm_floor": [0.01, 0.05, 0.01, 0.02], "W_clip": 10.0, "buffer_length": buffer_length, "clf": True,
        "clf_slack_weight": 100.0,
        "robust": {"enabled": False, "project_du": True, "clip_command": True, "normaliser_window_s": 0.0,
                   "physical_u_min": [0.0, -0.45], "physical_u_max": [1.2, 0.45]},
    })


@pytest.mark.parametrize("kind", ["anmpc", "vanmpc"])
def test_algorithms_1_2_law_matches_the_paper_step_by_step(kind):
    a = paper_settings()
    step = (ConstantStepSize(np.array([1.0, 0.1])) if kind == "anmpc"
            else VariableStepSize(np.array([8.0, 0.3]), np.array([0.3, 0.06]), np.array([1.5, 0.15])))
    Gamma0 = step.Gamma if kind == "anmpc" else step.b
    law = AdaptiveLaw(a, step, R, DT, (np.array([-1.0, -1.0]), np.array([1.0, 1.0])), 0, Gamma0, compiled=False)
    ref = PaperAlgorithm(a, step, Gamma0)
    rng = np.random.default_rng(7)
    x = np.array([0.0, 0.0, 0.6])
    for k in range(12):
        # a robot that lags its plan (a true Δv > 0) and drifts in heading, plus noise
        u0 = np.array([0.5 + 0.1 * math.sin(k), 0.1 * math.cos(k)])
        u1 = u0 + rng.normal(0, 0.02, 2)
        x_C = x + DT * paper_f_hat(x, u0)
        x_i = x + DT * paper_f_hat(x, u0 - [0.12, 0.02]) + rng.normal(0, 0.01, 3)
        u_i = u0 - [0.12, 0.02] + rng.normal(0, 0.01, 2)
        x_ref = x_i + rng.normal(0, 0.1, 3)
        law.advance(x, x_i, x_C, u_i, u0, u1, x_ref, np.zeros(3))
        E_e, E_r, xdot_prev = ref.advance(x, x_i, x_C, u_i, u0, u1, x_ref)
        np.testing.assert_allclose(law.Gamma, ref.Gamma, rtol=1e-12, err_msg=f"Γ at step {k}")
        np.testing.assert_allclose(law.W_hat, ref.W, rtol=1e-7, atol=1e-12, err_msg=f"Ŵ at step {k}")
        np.testing.assert_allclose(law.du_hat, ref.du, rtol=1e-7, atol=1e-12, err_msg=f"Δû at step {k}")
        got = law.clf_inputs()
        np.testing.assert_allclose(got[0], E_e, atol=1e-14)
        np.testing.assert_allclose(got[1], E_r, atol=1e-14)
        np.testing.assert_allclose(got[2], xdot_prev, atol=1e-8)
        x = x_i
    assert np.abs(ref.W).max() > 1e-3  # the case exercised the update
    # a lagging robot (true Δv > 0) makes the estimate of Δv grow positive (eq17's sign)
    assert law.du_hat[0] > 0


# -- eq. 24 with 16a-16g, eq. 27 ---------------------------------------------------------------------

def test_eq24_cost_constraints_and_eq27_clf_literal():
    N, gamma, K = 4, 0.75, np.array([1.0, 2.0, 0.5])
    s = MPCSettings(dt_s=DT, horizon=N, Q=np.array([10.0, 8.0, 5.0]), R=np.array([3.0, 50.0]),
                    x_min=np.full(3, -100.0), x_max=np.full(3, 100.0), u_min=np.array([0.0, -0.35]),
                    u_max=np.array([0.7, 0.35]), substeps=2,
                    solver=SolverSettings.from_cfg({"name": "sqpmethod", "qpsol": "qrqp", "compiled": False,
                                                    "rti": False, "jit": False, "max_iter": 10, "tol": 1e-6}))
    nlp = TrackingNLP(s, R, clf=lambda f0, Ee, Er, xp, xr: clf_value(f0, Ee, Er, xp, xr, gamma, K),
                      clf_slack_weight=100.0, clf_key={"test": 1})
    d = nlp._nlp()
    fn = ca.Function("nlp", [d["x"], d["p"]], [d["f"], d["g"]])
    rng = np.random.default_rng(3)
    X = rng.normal(0, 1, (N + 1, 3))
    U = rng.uniform(0.1, 0.3, (N, 2))
    x0, x_ref, u_ref = rng.normal(0, 1, 3), rng.normal(0, 1, (N + 1, 3)), rng.uniform(0, 0.5, (N, 2))
    du = np.array([0.07, -0.02])
    E_e, E_r, xp, xr = (rng.normal(0, 0.1, 3) for _ in range(4))
    w = np.concatenate([X.ravel(), U.ravel(), [0.0]])  # column-major X (3, N+1) is row-major (N+1, 3)
    p = np.concatenate([x0, x_ref.ravel(), u_ref.ravel(), du, [0.0], E_e, E_r, xp, xr, [1.0]])
    J, g = (np.asarray(v).ravel() for v in fn(w, p))
    # eq24: Σ_{i=0}^{N} ‖x − x_ref‖²_Q + Σ_{i=0}^{N−1} ‖u − Δû − u_ref‖²_R
    J_paper = sum((X[i] - x_ref[i]) @ np.diag(s.Q) @ (X[i] - x_ref[i]) for i in range(N + 1))
    J_paper += sum((U[i] - du - u_ref[i]) @ np.diag(s.R) @ (U[i] - du - u_ref[i]) for i in range(N))
    assert J[0] == pytest.approx(J_paper, rel=1e-12)
    np.testing.assert_allclose(g[:3], X[0] - x0, atol=1e-14)  # 16b
    # 16a/16e: the shooting gaps over 0.1 s of eq17's model (a fine Euler integration as the reference)
    for i in range(N):
        x = X[i].copy()
        for _ in range(4000):
            x = x + DT / 4000 * (paper_f_hat(x, U[i]) - paper_F_u(x, U[i]) @ du)
        np.testing.assert_allclose(g[3 * (i + 1): 3 * (i + 2)], X[i + 1] - x, atol=2e-5)
    # 16g / eq27 (printed (19)): H = −E_cᵀ[f̂ − f̂ᵤ′Δû] + γE_eᵀẋ̂_[−1] + (1−γ)E_rᵀẋ_ref − ½E_cᵀKE_c ≥ 0
    E_c = gamma * E_e + (1 - gamma) * E_r
    f0 = paper_f_hat(X[0], U[0]) - paper_F_u(X[0], U[0]) @ du
    H = -E_c @ f0 + gamma * E_e @ xp + (1 - gamma) * E_r @ xr - 0.5 * E_c @ np.diag(K) @ E_c
    assert g[-1] == pytest.approx(H, abs=1e-8)
    # 16d: u ∈ [u_min + Δû, u_max + Δû]
    lo, hi = input_box(s.u_min, s.u_max, du, 0.0)
    np.testing.assert_allclose(lo, s.u_min + du)
    np.testing.assert_allclose(hi, s.u_max + du)


# -- eq. 35, 36: the references --------------------------------------------------------------------

# (eq. 35 and 36 are checked in tests/test_trajectories.py: test_sine_matches_eq35 and
# test_gerono_heading_equals_paper_atan2_form, on denser grids and tighter tolerances.)


# -- Section IV.A: the indicators ---------------------------------------------------------------------

def test_section_iva_indicators_on_a_hand_curve():
    t = np.arange(11) * 1.0
    d = np.array([0.0, 0.3, 0.6, 0.4, 0.25, 0.1, 0.15, 0.12, 0.05, 0.3, 0.1])
    pos, ref = np.column_stack([d, np.zeros(11)]), np.zeros((11, 2))
    ind = metrics.indicators(t, pos, ref)
    assert ind.t_r == 5.0  # (1) first time d falls below 0.2 m
    assert ind.d_m == pytest.approx(d.mean())  # (2)
    assert ind.d_mr == pytest.approx(d[5:].mean())  # (3) after t_r
    assert ind.d_fp == 0.6  # (4) the first peak
    du_true = np.column_stack([np.full(11, 0.1), np.zeros(11)])
    du_hat = np.column_stack([[0.0, 0.02, 0.05, 0.08, 0.11, 0.12, 0.1, 0.09, 0.1, 0.1, 0.1], np.zeros(11)])
    ind = metrics.indicators(t, pos, ref, du_hat, du_true)
    eps = (du_hat[:, 0] - 0.1) / 0.1
    assert ind.t_re == 4.0  # (7) the relative error first reaches zero (crosses it) at t = 4
    assert ind.e_rmser == pytest.approx(math.sqrt(np.mean(eps ** 2)))  # (8)
