"""The modified RBFNN (eq. 18–21), its input (eq. 23) and the uncertainty level ζ (eq. 28),
checked against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from sphere_track.planners import rbfnn


def test_centres_lie_on_the_diagonal():
    C = rbfnn.centres(2)
    np.testing.assert_allclose(C[:, 0], [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert C.shape == (5, 4) and np.all(C == C[:, :1])


def test_metric_diagonals_eq21():
    np.testing.assert_allclose(rbfnn.metric_diagonals(0.25, 0.5), [[0.25, 0.75, 0, 0], [0, 0, 0.5, 0.5]])


def test_d2m_keeps_the_diagonal_eq19():
    np.testing.assert_allclose(rbfnn.d2m(np.array([[1.0, 2.0], [3.0, 4.0]])), [1.0, 4.0])


def test_basis_by_hand_eq20():
    # m = 1: centres −1, 0, 1; O_0 = diag(.25, .75, 0, 0), O_1 = diag(0, 0, .5, .5); b = (0.5, 1, 2)
    chi = np.array([0.5, 0.0, 0.2, -0.4])
    h = rbfnn.basis(chi, rbfnn.centres(1), rbfnn.metric_diagonals(0.25, 0.5), np.array([0.5, 1.0, 2.0]))
    # row 0: (.25·1.5² + .75·1²)/.25 = 5.25; (.25·.5²)/1 = .0625; (.25·.5² + .75·1²)/4 = .203125
    # row 1: (.5·1.2² + .5·.6²)/.25 = 3.6;  (.5·.2² + .5·.4²)/1 = .1;  (.5·.8² + .5·1.4²)/4 = .325
    expected = np.exp(-np.array([[5.25, 0.0625, 0.203125], [3.6, 0.1, 0.325]]))
    assert h.shape == (2, 3)
    np.testing.assert_allclose(h, expected, rtol=1e-12)


def test_du_hat_shapes_and_values_eq18():
    h = np.array([[1.0, 0.5, 0.0], [0.0, 0.5, 1.0]])  # h_1, h_2 over 2m+1 = 3 centres
    W_hat = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]])  # columns W_1, W_2
    Gamma = np.array([0.5, 0.1])
    du = rbfnn.du_hat(h, W_hat, Gamma)
    # Δv̂ = Γ1·h_1·W_1 = 0.5·(1 + 1) = 1;  Δq̂_r = Γ2·h_2·W_2 = 0.1·(10 + 30) = 4 (cross terms dropped)
    assert du.shape == (2,)
    np.testing.assert_allclose(du, [1.0, 4.0])


@pytest.mark.parametrize("j", [0, 3, 5, 10])
def test_zeta_at_a_centre_eq28(j):
    m = 5
    C = rbfnn.centres(m)
    zeta = rbfnn.uncertainty_level(C[j], C, rbfnn.metric_diagonals(0.5, 0.5), m)
    np.testing.assert_allclose(zeta, [(j - m) / m, (j - m) / m])


def test_zeta_sub_networks_see_their_own_components():
    m = 5
    C = rbfnn.centres(m)
    chi = np.array([0.8, 0.8, -0.4, -0.4])  # velocity residuals at level 0.8, roll at −0.4
    np.testing.assert_allclose(rbfnn.uncertainty_level(chi, C, rbfnn.metric_diagonals(0.5, 0.5), m), [0.8, -0.4])


def test_network_input_eq23_by_hand():
    x_A = np.array([0.0, 0.0, 0.0])
    x_C = np.array([0.1, 0.0, 0.05])  # predicted: 0.1 m ahead
    x_B = np.array([0.08, 0.0, 0.04])  # measured: 0.08 m, 0.01 rad less turn
    u_meas, u_cmd, du_prev = np.array([0.4, 0.1]), np.array([0.5, 0.12]), np.array([0.05, 0.0])
    raw = rbfnn.network_input_raw(x_A, x_B, x_C, u_meas, u_cmd, du_prev)
    np.testing.assert_allclose(raw, [-0.02, 0.4 - 0.5 + 0.05, -0.01, 0.1 - 0.12], atol=1e-12)


def test_heading_residual_is_wrapped():
    raw = rbfnn.network_input_raw(np.zeros(3), np.array([0, 0, np.pi - 0.1]), np.array([0, 0, -np.pi + 0.1]), np.zeros(2), np.zeros(2), np.zeros(2))
    assert raw[2] == pytest.approx(-0.2)
    assert rbfnn.wrap_angle(-np.pi) == pytest.approx(np.pi)


def test_maxabs_normaliser_running_max_and_floor():
    n = rbfnn.MaxAbsNormaliser(np.array([0.1, 0.1, 0.1, 0.1]))
    np.testing.assert_allclose(n(np.array([0.05, -0.2, 0.0, 0.1])), [0.5, -1.0, 0.0, 1.0])
    np.testing.assert_allclose(n(np.array([0.05, 0.1, 0.0, -0.4])), [0.5, 0.5, 0.0, -1.0])
    out = n(np.array([np.nan, np.inf, 0.0, 0.0]))
    assert np.all(np.isfinite(out)) and n.clipped == 2 and np.all(np.isfinite(n.scale))
